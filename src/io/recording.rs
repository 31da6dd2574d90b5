//! The CSV formats: array recordings, phi1 inputs and estimates.
//!
//! ## Array recording (`array.csv`)
//! - Header `time_us,b1x,b1y,b1z,b2x,...`: a column `b<id><axis>` belongs to
//!   the whisker with that `id` in the config; each whisker has all three.
//! - Raw Hall readings in mT; `time_us` an integer, never decreasing.
//! - Lines starting with `#` are comments; blank lines are ignored.
//! - All three fields of a whisker empty: that whisker gave no sample then.
//! - The clock of `time_us` may be stated by a comment before the first
//!   row ([`StampClock`]): `# clock: unix_us` (UNIX microseconds, the
//!   tlog's clock: `flowshadow run --record-array` writes it), or
//!   `# clock_offset_us: N` (a stamp plus `N` is UNIX microseconds).
//!   Without either, the clock is unstated (recordings by older versions,
//!   and `flowshadow record`: microseconds from the source's start).
//!
//! ## phi1 input (`phi1.csv`)
//! Header `time_us,phi1_deg` with an optional `v1_mps` column (`v1_mps`
//! may be empty). Each row holds until the next one. A row whose
//! `phi1_deg` is empty says flow 1 is unknown from its time on, until a
//! later row gives it again (its `v1_mps` must be empty too).
//!
//! ## Estimates (`est.csv`)
//! Header `time_us,method,phi1_deg,phi2_deg,v1_mps,v2_mps`, with an empty
//! field for what the method does not give; optionally a last `whiskers`
//! column listing the ids used.

use crate::core::estimator::{Estimate, Flow1};
use crate::core::geometry::Geometry;
use crate::core::pipeline::Frame;
use std::io::{BufRead, Write};

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// I/O failure.
    #[error("{path}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The header is wrong.
    #[error("{path}: header: {reason}")]
    Header {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// Whisker columns that the config does not have.
    #[error("{path}: whisker columns not in the array config: {}", columns.join(", "))]
    UnknownColumns {
        /// The file.
        path: String,
        /// The columns.
        columns: Vec<String>,
    },
    /// A malformed row.
    #[error("{path}:{line}: {reason}")]
    Malformed {
        /// The file.
        path: String,
        /// 1-based line number.
        line: u64,
        /// What is wrong.
        reason: String,
    },
}

/// Bad rows skipped under `--skip-bad`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Skipped {
    /// How many.
    pub count: u64,
    /// The first one's `file:line: reason`.
    pub first: Option<String>,
}

impl Skipped {
    fn note(&mut self, e: RecordingError) {
        self.count += 1;
        if self.first.is_none() {
            self.first = Some(e.to_string());
        }
    }
}

/// The clock of an array recording's `time_us`, as its comments before
/// the first row state it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StampClock {
    /// Not stated.
    #[default]
    Unstated,
    /// UNIX microseconds (`# clock: unix_us`).
    Unix,
    /// A stamp plus this is UNIX microseconds (`# clock_offset_us: N`).
    Offset(i64),
}

/// The comment `# clock: unix_us`.
pub const UNIX_CLOCK_COMMENT: &str = "clock: unix_us";

impl StampClock {
    /// The clock a comment (without its `#`) states, if it states one.
    pub fn from_comment(text: &str) -> Option<Self> {
        let (key, value) = text.split_once(':')?;
        match (key.trim(), value.trim()) {
            ("clock", "unix_us") => Some(Self::Unix),
            ("clock_offset_us", v) => v.parse().ok().map(Self::Offset),
            _ => None,
        }
    }

    /// The offset from a stamp to UNIX microseconds, when stated.
    pub fn unix_offset_us(self) -> Option<i64> {
        match self {
            Self::Unstated => None,
            Self::Unix => Some(0),
            Self::Offset(n) => Some(n),
        }
    }
}

/// Line reader shared by the CSV readers: comments, blank lines, numbering.
struct Lines<R> {
    inner: R,
    path: String,
    line: u64,
    bytes: Vec<u8>,
    buf: String,
    /// Content lines returned so far.
    content: u64,
    /// The clock stated by a comment before the second content line (the
    /// first row after the header).
    clock: StampClock,
}

impl<R: BufRead> Lines<R> {
    fn new(inner: R, path: &str) -> Self {
        Self {
            inner,
            path: path.to_string(),
            line: 0,
            bytes: Vec::new(),
            buf: String::new(),
            content: 0,
            clock: StampClock::Unstated,
        }
    }

    /// Next content line (without comments, blank lines or line ends). A
    /// line that is not UTF-8 is a malformed line, with its number.
    fn next_line(&mut self) -> Result<Option<&str>, RecordingError> {
        loop {
            self.bytes.clear();
            let n = self
                .inner
                .read_until(b'\n', &mut self.bytes)
                .map_err(|source| RecordingError::Io {
                    path: self.path.clone(),
                    source,
                })?;
            if n == 0 {
                return Ok(None);
            }
            self.line += 1;
            self.buf.clear();
            match std::str::from_utf8(&self.bytes) {
                Ok(t) => self.buf.push_str(t),
                Err(_) => return Err(self.malformed("the line is not UTF-8 text")),
            }
            let t = self.buf.trim();
            if let Some(c) = t.strip_prefix('#') {
                if self.content < 2 {
                    if let Some(k) = StampClock::from_comment(c) {
                        self.clock = k;
                    }
                }
                continue;
            }
            if t.is_empty() {
                continue;
            }
            self.content += 1;
            let start = self.buf.len() - self.buf.trim_start().len();
            let end = start + t.len();
            return Ok(Some(&self.buf[start..end]));
        }
    }

    fn malformed(&self, reason: impl Into<String>) -> RecordingError {
        RecordingError::Malformed {
            path: self.path.clone(),
            line: self.line,
            reason: reason.into(),
        }
    }
}

fn parse_f64(s: &str) -> Option<f64> {
    s.parse::<f64>().ok().filter(|v| v.is_finite())
}

/// Streaming reader of an array recording.
pub struct ArrayReader<R> {
    lines: Lines<R>,
    /// For each CSV column after `time_us`: (geometry index, axis).
    columns: Vec<(usize, usize)>,
    /// Geometry indices present in the file.
    present: Vec<bool>,
    /// Whisker ids, geometry order.
    ids: Vec<u32>,
    last_time: Option<u64>,
    skip_bad: bool,
    skipped: Skipped,
    fields: Vec<Option<f64>>,
}

impl<R: BufRead> ArrayReader<R> {
    /// Read the header. `path` names the file in errors.
    pub fn new(inner: R, path: &str, geometry: &Geometry, skip_bad: bool) -> Result<Self, RecordingError> {
        let mut lines = Lines::new(inner, path);
        let header_err = |reason: String| RecordingError::Header {
            path: path.to_string(),
            reason,
        };
        let header = lines
            .next_line()?
            .ok_or_else(|| header_err("the file is empty".into()))?
            .to_string();
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        if names[0] != "time_us" {
            return Err(header_err(format!(
                "the first column must be time_us, not {:?}",
                names[0]
            )));
        }
        let mut columns = Vec::with_capacity(names.len() - 1);
        let mut unknown = Vec::new();
        let mut seen = vec![[false; 3]; geometry.len()];
        for name in &names[1..] {
            let parsed = name.strip_prefix('b').filter(|r| r.len() >= 2).and_then(|r| {
                // Not `split_at`: a name ending in a multi-byte character
                // is a bad column, not a panic.
                let (id, axis) = r.split_at_checked(r.len() - 1)?;
                let axis = match axis {
                    "x" => 0,
                    "y" => 1,
                    "z" => 2,
                    _ => return None,
                };
                id.parse::<u32>().ok().map(|id| (id, axis))
            });
            let Some((id, axis)) = parsed else {
                return Err(header_err(format!(
                    "column {name:?} is not time_us or b<id><x|y|z>"
                )));
            };
            match geometry.index_of(id) {
                Some(i) => {
                    if seen[i][axis] {
                        return Err(header_err(format!("column {name} appears twice")));
                    }
                    seen[i][axis] = true;
                    columns.push((i, axis));
                }
                None => {
                    unknown.push(name.to_string());
                    columns.push((usize::MAX, axis));
                }
            }
        }
        if !unknown.is_empty() {
            return Err(RecordingError::UnknownColumns {
                path: path.to_string(),
                columns: unknown,
            });
        }
        let mut present = vec![false; geometry.len()];
        for (i, s) in seen.iter().enumerate() {
            match s.iter().filter(|&&b| b).count() {
                0 => {}
                3 => present[i] = true,
                _ => {
                    let id = geometry.id(i);
                    return Err(header_err(format!(
                        "whisker {id} needs all of b{id}x, b{id}y, b{id}z"
                    )));
                }
            }
        }
        let n = columns.len();
        Ok(Self {
            lines,
            columns,
            present,
            ids: geometry.whiskers().iter().map(|w| w.id).collect(),
            last_time: None,
            skip_bad,
            skipped: Skipped::default(),
            fields: vec![None; n],
        })
    }

    /// Ids of config whiskers the file has no columns for.
    pub fn absent_whiskers(&self, geometry: &Geometry) -> Vec<u32> {
        (0..geometry.len())
            .filter(|&i| !self.present[i])
            .map(|i| geometry.id(i))
            .collect()
    }

    /// Rows skipped so far (only under `skip_bad`).
    pub fn skipped(&self) -> &Skipped {
        &self.skipped
    }

    /// The clock of `time_us` the comments state: known once the first
    /// frame is read (the comments before it count, whether before or
    /// after the header line).
    pub fn clock(&self) -> StampClock {
        self.lines.clock
    }

    /// Read the next frame into `frame`; `false` at the end of the file.
    pub fn next_frame(&mut self, frame: &mut Frame) -> Result<bool, RecordingError> {
        loop {
            match self.parse_row(frame) {
                Ok(more) => return Ok(more),
                Err(e @ RecordingError::Malformed { .. }) if self.skip_bad => self.skipped.note(e),
                Err(e) => return Err(e),
            }
        }
    }

    fn parse_row(&mut self, frame: &mut Frame) -> Result<bool, RecordingError> {
        let Some(line) = self.lines.next_line()? else {
            return Ok(false);
        };
        let mut it = line.split(',');
        let t = it.next().unwrap_or("").trim();
        let time_us: u64 = match t.parse() {
            Ok(v) => v,
            Err(_) => {
                let r = format!("time_us {t:?} is not a whole number of microseconds");
                return Err(self.lines.malformed(r));
            }
        };
        let mut count = 0;
        for (k, field) in it.enumerate() {
            if k >= self.fields.len() {
                count = k + 1;
                continue;
            }
            count = k + 1;
            let f = field.trim();
            self.fields[k] = if f.is_empty() {
                None
            } else {
                match parse_f64(f) {
                    Some(v) => Some(v),
                    None => {
                        let r = format!("column {}: {f:?} is not a finite number", k + 2);
                        return Err(self.lines.malformed(r));
                    }
                }
            };
        }
        if count != self.fields.len() {
            let r = format!("{} columns, the header has {}", count + 1, self.fields.len() + 1);
            return Err(self.lines.malformed(r));
        }
        if let Some(last) = self.last_time {
            if time_us < last {
                let r = format!("time goes backwards ({time_us} after {last})");
                return Err(self.lines.malformed(r));
            }
        }
        for s in frame.samples.iter_mut() {
            *s = Some([f64::NAN; 3]);
        }
        // Recordings do not keep which samples were at full scale.
        frame.full_scale.fill(None);
        // Fill, counting empty axes per whisker.
        let mut empty = [0u8; crate::core::geometry::MAX_WHISKERS];
        for (k, &(i, axis)) in self.columns.iter().enumerate() {
            match self.fields[k] {
                Some(v) => {
                    if let Some(s) = frame.samples[i].as_mut() {
                        s[axis] = v;
                    }
                }
                None => empty[i] += 1,
            }
        }
        for (i, sample) in frame.samples.iter_mut().enumerate() {
            let z_only = empty[i] == 1 && sample.is_some_and(|s| s[2].is_nan());
            if !self.present[i] || empty[i] == 3 {
                *sample = None;
            } else if empty[i] != 0 && !z_only {
                let r = format!(
                    "whisker {}: bx or by is empty (only bz may be, or all three)",
                    self.ids[i]
                );
                return Err(self.lines.malformed(r));
            }
        }
        frame.time_us = time_us;
        self.last_time = Some(time_us);
        Ok(true)
    }
}

/// Writes array recordings.
pub struct ArrayWriter<W: Write> {
    out: W,
}

impl<W: Write> ArrayWriter<W> {
    /// Write the header for `geometry`.
    pub fn new(mut out: W, geometry: &Geometry) -> std::io::Result<Self> {
        write!(out, "time_us")?;
        for w in geometry.whiskers() {
            write!(out, ",b{0}x,b{0}y,b{0}z", w.id)?;
        }
        writeln!(out)?;
        Ok(Self { out })
    }

    /// Write a comment line.
    pub fn comment(&mut self, text: &str) -> std::io::Result<()> {
        for line in text.lines() {
            writeln!(self.out, "# {line}")?;
        }
        Ok(())
    }

    /// Write one frame (mT with 4 decimals, 0.1 uT). A z that is not
    /// finite (none, or at full scale) is written empty, and read back as
    /// NaN; a whisker whose x or y is not finite is written as no sample.
    pub fn write(&mut self, frame: &Frame) -> std::io::Result<()> {
        self.write_at(frame, frame.time_us)
    }

    /// Write one frame stamped `time_us` instead of its own time (a
    /// recorder converting the stamps to another clock).
    pub fn write_at(&mut self, frame: &Frame, time_us: u64) -> std::io::Result<()> {
        write!(self.out, "{time_us}")?;
        for s in &frame.samples {
            match s {
                Some([x, y, z]) if x.is_finite() && y.is_finite() => {
                    write!(self.out, ",{x:.4},{y:.4},")?;
                    if z.is_finite() {
                        write!(self.out, "{z:.4}")?;
                    }
                }
                _ => write!(self.out, ",,,")?,
            }
        }
        writeln!(self.out)
    }

    /// Flush.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }

    /// The inner writer.
    pub fn into_inner(self) -> W {
        self.out
    }

    /// The inner writer, mutably (e.g. to sync a file to disk).
    pub fn inner_mut(&mut self) -> &mut W {
        &mut self.out
    }
}

/// One row of a phi1 input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phi1Row {
    /// From this time on.
    pub time_us: u64,
    /// Flow 1 heading, degrees; `None`: flow 1 is unknown from `time_us`
    /// on (an empty `phi1_deg` field), until a later row gives it again.
    pub phi1_deg: Option<f64>,
    /// Flow 1 speed, m/s (always `None` when `phi1_deg` is).
    pub v1_mps: Option<f64>,
}

/// A phi1 input, read whole, looked up in time order.
#[derive(Debug, Clone, Default)]
pub struct Phi1Track {
    rows: Vec<Phi1Row>,
    cursor: usize,
}

impl Phi1Track {
    /// Read a phi1 CSV. Returns the track and the rows skipped.
    pub fn read<R: BufRead>(inner: R, path: &str, skip_bad: bool) -> Result<(Self, Skipped), RecordingError> {
        let mut lines = Lines::new(inner, path);
        let header_err = |reason: String| RecordingError::Header {
            path: path.to_string(),
            reason,
        };
        let header = lines
            .next_line()?
            .ok_or_else(|| header_err("the file is empty".into()))?
            .to_string();
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        let has_v1 = match names.as_slice() {
            ["time_us", "phi1_deg"] => false,
            ["time_us", "phi1_deg", "v1_mps"] => true,
            _ => {
                return Err(header_err(format!(
                    "expected time_us,phi1_deg[,v1_mps], got {header:?}"
                )))
            }
        };
        let mut rows: Vec<Phi1Row> = Vec::new();
        let mut skipped = Skipped::default();
        while let Some(line) = lines.next_line()? {
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            let row = (|| {
                if fields.len() != names.len() {
                    return Err(format!(
                        "{} columns, the header has {}",
                        fields.len(),
                        names.len()
                    ));
                }
                let time_us: u64 = fields[0]
                    .parse()
                    .map_err(|_| format!("time_us {:?} is not a whole number of microseconds", fields[0]))?;
                let phi1_deg = if fields[1].is_empty() {
                    None
                } else {
                    let p = parse_f64(fields[1])
                        .ok_or_else(|| format!("phi1_deg {:?} is not a finite number", fields[1]))?;
                    Some(p)
                };
                let v1_mps = if has_v1 && !fields[2].is_empty() {
                    let v = parse_f64(fields[2])
                        .ok_or_else(|| format!("v1_mps {:?} is not a finite number", fields[2]))?;
                    if v < 0.0 {
                        return Err(format!("v1_mps {v} is negative"));
                    }
                    Some(v)
                } else {
                    None
                };
                if let (None, Some(v)) = (phi1_deg, v1_mps) {
                    return Err(format!(
                        "v1_mps {v} with an empty phi1_deg (flow 1 unknown): leave v1_mps empty too"
                    ));
                }
                if let Some(last) = rows.last() {
                    if time_us < last.time_us {
                        return Err(format!("time goes backwards ({time_us} after {})", last.time_us));
                    }
                }
                Ok(Phi1Row {
                    time_us,
                    phi1_deg,
                    v1_mps,
                })
            })();
            match row {
                Ok(r) => rows.push(r),
                Err(reason) => {
                    let e = lines.malformed(reason);
                    if skip_bad {
                        skipped.note(e);
                    } else {
                        return Err(e);
                    }
                }
            }
        }
        Ok((Self { rows, cursor: 0 }, skipped))
    }

    /// From rows (sorted by time).
    pub fn from_rows(rows: Vec<Phi1Row>) -> Self {
        Self { rows, cursor: 0 }
    }

    /// Flow 1 at `time_us`: the last row at or before it; `None` before the
    /// first row, and while the last row says flow 1 is unknown (an empty
    /// `phi1_deg`). Lookups must come in non-decreasing time order (the
    /// cursor only moves forward).
    pub fn at(&mut self, time_us: u64) -> Option<Flow1> {
        while self.cursor + 1 < self.rows.len() && self.rows[self.cursor + 1].time_us <= time_us {
            self.cursor += 1;
        }
        let r = self.rows.get(self.cursor)?;
        if r.time_us > time_us {
            return None;
        }
        r.phi1_deg.map(|p| Flow1 {
            phi1_rad: p.to_radians(),
            v1_mps: r.v1_mps,
        })
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// No rows.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }
}

/// Writes the estimates CSV.
pub struct EstimateWriter<W: Write> {
    out: W,
    with_whiskers: bool,
}

impl<W: Write> EstimateWriter<W> {
    /// Write the header.
    pub fn new(mut out: W, with_whiskers: bool) -> std::io::Result<Self> {
        write!(out, "time_us,method,phi1_deg,phi2_deg,v1_mps,v2_mps")?;
        if with_whiskers {
            write!(out, ",whiskers")?;
        }
        writeln!(out)?;
        Ok(Self { out, with_whiskers })
    }

    /// Write one estimate.
    pub fn write(&mut self, time_us: u64, e: &Estimate, geometry: &Geometry) -> std::io::Result<()> {
        write!(self.out, "{time_us},{}", e.method.name())?;
        // Headings rounded to 3 decimals stay in (-180, 180]: -179.9996
        // rounds to 180.000, not -180.000.
        let heading = |h: f64| {
            let r = (h * 1000.0).round() / 1000.0;
            if r <= -180.0 {
                r + 360.0
            } else {
                r
            }
        };
        for v in [
            e.phi1_deg.map(heading),
            e.phi2_deg.map(heading),
            e.v1_mps,
            e.v2_mps,
        ] {
            match v {
                Some(v) => write!(self.out, ",{v:.3}")?,
                None => write!(self.out, ",")?,
            }
        }
        if self.with_whiskers {
            write!(self.out, ",{}", e.used.ids(geometry))?;
        }
        writeln!(self.out)
    }

    /// Flush.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reader(text: &str, skip: bool) -> Result<ArrayReader<&[u8]>, RecordingError> {
        ArrayReader::new(text.as_bytes(), "rec.csv", &Geometry::default_2x2(), skip)
    }

    const HEADER: &str = "time_us,b1x,b1y,b1z,b2x,b2y,b2z,b3x,b3y,b3z,b4x,b4y,b4z\n";

    fn read_all(r: &mut ArrayReader<&[u8]>) -> Result<Vec<Frame>, RecordingError> {
        let mut f = Frame::new(4);
        let mut out = vec![];
        while r.next_frame(&mut f)? {
            out.push(f.clone());
        }
        Ok(out)
    }

    #[test]
    fn the_clock_is_stated_by_a_comment_before_the_first_row() {
        let row = "5,1,2,3,4,5,6,7,8,9,10,11,12\n";
        let clock = |text: String| {
            let mut r = reader(&text, false).unwrap();
            read_all(&mut r).unwrap();
            r.clock()
        };
        assert_eq!(clock(format!("{HEADER}{row}")), StampClock::Unstated);
        assert_eq!(
            clock(format!("{HEADER}# clock: unix_us\n{row}")),
            StampClock::Unix
        );
        assert_eq!(
            clock(format!("# clock: unix_us\n{HEADER}{row}")),
            StampClock::Unix
        );
        assert_eq!(
            clock(format!("{HEADER}#clock_offset_us: -1500\n{row}")),
            StampClock::Offset(-1500)
        );
        // After the first row, or not a clock: not stated.
        assert_eq!(
            clock(format!("{HEADER}{row}# clock: unix_us\n{row}")),
            StampClock::Unstated
        );
        assert_eq!(
            clock(format!("{HEADER}# clock: gps_us\n{row}")),
            StampClock::Unstated
        );
        assert_eq!(
            clock(format!("{HEADER}# clock_offset_us: x\n{row}")),
            StampClock::Unstated
        );
        assert_eq!(StampClock::Offset(7).unix_offset_us(), Some(7));
        assert_eq!(StampClock::Unix.unix_offset_us(), Some(0));
    }

    #[test]
    fn reads_frames_comments_and_gaps() {
        let text = format!("# made by hand\n{HEADER}0,1,2,3,4,5,6,7,8,9,10,11,12\n# mid comment\n\n10000,1,2,3,,,,7,8,9,10,11,12\n");
        let mut r = reader(&text, false).unwrap();
        let frames = read_all(&mut r).unwrap();
        assert_eq!(frames.len(), 2);
        assert_eq!(frames[0].samples[3], Some([10.0, 11.0, 12.0]));
        assert_eq!(frames[1].time_us, 10000);
        assert_eq!(frames[1].samples[1], None);
    }

    #[test]
    fn bad_rows_name_file_and_line() {
        let cases = [
            (
                "0,1,2,3,4,5,6,7,8,9,10,11\n",
                "rec.csv:2: 12 columns, the header has 13",
            ),
            (
                "0,1,2,x,4,5,6,7,8,9,10,11,12\n",
                "rec.csv:2: column 4: \"x\" is not a finite number",
            ),
            (
                "0,1,2,NaN,4,5,6,7,8,9,10,11,12\n",
                "rec.csv:2: column 4: \"NaN\" is not a finite number",
            ),
            (
                "-5,1,2,3,4,5,6,7,8,9,10,11,12\n",
                "rec.csv:2: time_us \"-5\" is not a whole number of microseconds",
            ),
            (
                "0,1,,3,4,5,6,7,8,9,10,11,12\n",
                "rec.csv:2: whisker 1: bx or by is empty (only bz may be, or all three)",
            ),
        ];
        for (row, msg) in cases {
            let text = format!("{HEADER}{row}");
            let e = read_all(&mut reader(&text, false).unwrap()).unwrap_err();
            assert_eq!(e.to_string(), msg);
        }
        let text = format!("{HEADER}20,1,2,3,4,5,6,7,8,9,10,11,12\n10,1,2,3,4,5,6,7,8,9,10,11,12\n");
        let e = read_all(&mut reader(&text, false).unwrap()).unwrap_err();
        assert_eq!(e.to_string(), "rec.csv:3: time goes backwards (10 after 20)");
    }

    #[test]
    fn non_utf8_is_a_bad_row_with_its_line() {
        let mut bytes = format!("{HEADER}0,1,2,3,4,5,6,7,8,9,10,11,12\n").into_bytes();
        bytes.extend_from_slice(b"10,1,2,\xff,4,5,6,7,8,9,10,11,12\n20,1,2,3,4,5,6,7,8,9,10,11,12\n");
        let g = Geometry::default_2x2();
        let mut r = ArrayReader::new(&bytes[..], "rec.csv", &g, false).unwrap();
        let e = read_all(&mut r).unwrap_err();
        assert_eq!(e.to_string(), "rec.csv:3: the line is not UTF-8 text");
        let mut r = ArrayReader::new(&bytes[..], "rec.csv", &g, true).unwrap();
        assert_eq!(read_all(&mut r).unwrap().len(), 2);
        assert_eq!(r.skipped().count, 1);
    }

    #[test]
    fn headings_stay_in_range_when_rounded() {
        let g = Geometry::default_2x2();
        let mut w = EstimateWriter::new(Vec::new(), false).unwrap();
        let e = Estimate {
            method: crate::core::estimator::Method::Single,
            phi1_deg: Some(-179.9996),
            phi2_deg: None,
            v1_mps: None,
            v2_mps: None,
            used: Default::default(),
            uncertainty: None,
        };
        w.write(1, &e, &g).unwrap();
        let text = String::from_utf8(w.out).unwrap();
        assert!(text.ends_with("1,single,180.000,,,\n"), "{text}");
    }

    #[test]
    fn skip_bad_counts_and_goes_on() {
        let text = format!("{HEADER}0,1,2,3,4,5,6,7,8,9,10,11,12\nbad\n20,1,2,3,4,5,6,7,8,9,10,11,12\n10,1,2,3,4,5,6,7,8,9,10,11,12\n");
        let mut r = reader(&text, true).unwrap();
        let frames = read_all(&mut r).unwrap();
        assert_eq!(frames.len(), 2);
        assert_eq!(r.skipped().count, 2);
        assert_eq!(
            r.skipped().first.as_deref(),
            Some("rec.csv:3: time_us \"bad\" is not a whole number of microseconds")
        );
    }

    #[test]
    fn header_errors_list_columns() {
        let e = reader("time_us,b1x,b1y,b1z,b9x,b9y,b9z,b7x\n", false)
            .err()
            .unwrap();
        assert_eq!(
            e.to_string(),
            "rec.csv: whisker columns not in the array config: b9x, b9y, b9z, b7x"
        );
        let e = reader("t,b1x\n", false).err().unwrap();
        assert!(e.to_string().contains("first column must be time_us"), "{e}");
        let e = reader("time_us,b1x,b1y\n", false).err().unwrap();
        assert!(
            e.to_string().contains("whisker 1 needs all of b1x, b1y, b1z"),
            "{e}"
        );
        let e = reader("time_us,foo\n", false).err().unwrap();
        assert!(e.to_string().contains("\"foo\""), "{e}");
        // Found by fuzzing (fuzz/regressions/csv_inputs): a name ending in
        // a multi-byte character panicked.
        let e = reader("time_us,bb\u{2cd}\n", false).err().unwrap();
        assert!(e.to_string().contains("is not time_us or b<id>"), "{e}");
        let e = reader("", false).err().unwrap();
        assert_eq!(e.to_string(), "rec.csv: header: the file is empty");
        let r = reader("time_us,b1x,b1y,b1z,b2x,b2y,b2z\n", false).unwrap();
        assert_eq!(r.absent_whiskers(&Geometry::default_2x2()), vec![3, 4]);
    }

    #[test]
    fn writer_round_trips() {
        let g = Geometry::default_2x2();
        let mut w = ArrayWriter::new(Vec::new(), &g).unwrap();
        let mut f = Frame::new(4);
        f.time_us = 5;
        f.samples = vec![
            Some([1.0, -2.0, 3.5]),
            None,
            Some([0.0; 3]),
            Some([0.1, 0.2, 0.3]),
        ];
        w.write(&f).unwrap();
        let bytes = w.into_inner();
        let mut r = ArrayReader::new(&bytes[..], "x", &g, false).unwrap();
        let mut back = Frame::new(4);
        assert!(r.next_frame(&mut back).unwrap());
        assert_eq!(back, f);
    }

    /// A z left out (NaN: at full scale) is written empty and read back as
    /// NaN, the whisker's (bx, by) kept; a whisker whose x or y is not
    /// finite is written as no sample.
    #[test]
    fn a_missing_z_round_trips_as_empty() {
        let g = Geometry::default_2x2();
        let mut w = ArrayWriter::new(Vec::new(), &g).unwrap();
        let mut f = Frame::new(4);
        f.samples = vec![
            Some([1.0, -2.0, f64::NAN]),
            None,
            Some([0.0; 3]),
            Some([0.1, f64::NAN, 0.3]),
        ];
        w.write(&f).unwrap();
        let bytes = w.into_inner();
        let text = String::from_utf8(bytes.clone()).unwrap();
        assert_eq!(
            text.lines().nth(1),
            Some("0,1.0000,-2.0000,,,,,0.0000,0.0000,0.0000,,,")
        );
        let mut r = ArrayReader::new(&bytes[..], "x", &g, false).unwrap();
        let mut back = Frame::new(4);
        assert!(r.next_frame(&mut back).unwrap());
        let b = back.samples[0].unwrap();
        assert_eq!((b[0], b[1]), (1.0, -2.0));
        assert!(b[2].is_nan());
        assert_eq!(back.samples[1..], [None, Some([0.0; 3]), None]);
    }

    #[test]
    fn phi1_track_holds_rows() {
        let text = "time_us,phi1_deg,v1_mps\n100,10,5.2\n200,20,\n";
        let (mut t, s) = Phi1Track::read(text.as_bytes(), "p.csv", false).unwrap();
        assert_eq!(s.count, 0);
        assert_eq!(t.at(50), None);
        let f = t.at(150).unwrap();
        assert!((f.phi1_rad.to_degrees() - 10.0).abs() < 1e-12);
        assert_eq!(f.v1_mps, Some(5.2));
        assert_eq!(t.at(250).unwrap().v1_mps, None);
        let e = Phi1Track::read("time_us,phi\n".as_bytes(), "p.csv", false).unwrap_err();
        assert!(e.to_string().starts_with("p.csv: header"), "{e}");
        let e = Phi1Track::read("time_us,phi1_deg\n5,abc\n".as_bytes(), "p.csv", false).unwrap_err();
        assert_eq!(e.to_string(), "p.csv:2: phi1_deg \"abc\" is not a finite number");
    }

    #[test]
    fn phi1_track_empty_heading_is_unknown_until_given_again() {
        // Known from 100, unknown from 300 (both fields empty, with spaces),
        // known again from 500; a two-column file the same.
        let text = "time_us,phi1_deg,v1_mps\n100,10,5\n200,20,6\n300, , \n400,,\n500,-30,7\n";
        let (mut t, s) = Phi1Track::read(text.as_bytes(), "p.csv", false).unwrap();
        assert_eq!((s.count, t.len()), (0, 5));
        let deg = |f: Option<Flow1>| f.map(|f| (f.phi1_rad.to_degrees().round(), f.v1_mps));
        assert_eq!(deg(t.at(99)), None);
        assert_eq!(deg(t.at(100)), Some((10.0, Some(5.0))));
        assert_eq!(deg(t.at(299)), Some((20.0, Some(6.0))));
        assert_eq!(deg(t.at(300)), None);
        assert_eq!(deg(t.at(450)), None);
        assert_eq!(deg(t.at(499)), None);
        assert_eq!(deg(t.at(500)), Some((-30.0, Some(7.0))));
        assert_eq!(deg(t.at(10_000)), Some((-30.0, Some(7.0))));
        let text = "time_us,phi1_deg\n0,45\n1000,\n2000,90\n";
        let (mut t, _) = Phi1Track::read(text.as_bytes(), "p.csv", false).unwrap();
        assert_eq!(deg(t.at(500)), Some((45.0, None)));
        assert_eq!(deg(t.at(1500)), None);
        assert_eq!(deg(t.at(2500)), Some((90.0, None)));
        // An unknown heading with a speed is an error, and skipped with
        // --skip-bad (the row before then holds on).
        let text = "time_us,phi1_deg,v1_mps\n0,45,5\n1000,,5.5\n";
        let e = Phi1Track::read(text.as_bytes(), "p.csv", false).unwrap_err();
        assert_eq!(
            e.to_string(),
            "p.csv:3: v1_mps 5.5 with an empty phi1_deg (flow 1 unknown): leave v1_mps empty too"
        );
        let (mut t, s) = Phi1Track::read(text.as_bytes(), "p.csv", true).unwrap();
        assert_eq!((s.count, t.len()), (1, 1));
        assert_eq!(deg(t.at(1500)), Some((45.0, Some(5.0))));
    }
}
