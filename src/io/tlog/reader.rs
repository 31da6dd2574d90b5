//! The streaming reader.

use super::frame::payload_of;
use super::resync::{judge, Candidate, Clock, Dialect, Verdict};
use super::{TlogError, TlogRecord, TlogStats, MAX_RECORD_LEN, TIMESTAMP_LEN};
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MavlinkVersion, Message};
use std::io::Read;
use std::path::Path;

/// Size of the reader's buffer; it must hold two longest records.
const BUF_LEN: usize = 64 * 1024;

/// Streaming tlog reader over any [`Read`] (a `&[u8]` too). Only I/O
/// errors are errors; see the module docs for what is skipped.
pub struct TlogReader<R> {
    inner: R,
    buf: Vec<u8>,
    start: usize,
    end: usize,
    eof: bool,
    clock: Clock,
    keep_unknown: bool,
    dialect: Dialect,
    stats: TlogStats,
}

impl TlogReader<std::fs::File> {
    /// Open a tlog file.
    pub fn open(path: &Path) -> Result<Self, TlogError> {
        let f = std::fs::File::open(path).map_err(|source| TlogError::Open {
            path: path.display().to_string(),
            source,
        })?;
        Ok(Self::new(f))
    }
}

impl<R: Read> TlogReader<R> {
    /// A reader of `inner`, from its current position.
    pub fn new(inner: R) -> Self {
        Self {
            inner,
            buf: vec![0; BUF_LEN],
            start: 0,
            end: 0,
            eof: false,
            clock: Clock::default(),
            keep_unknown: false,
            dialect: Dialect::default(),
            stats: TlogStats::default(),
        }
    }

    /// Also hand out frames of unknown message ids (with `name: None`,
    /// `message: None`, CRC unchecked) instead of skipping them. They are
    /// still counted in [`TlogStats::unknown_ids`], not in `records`.
    pub fn keep_unknown(mut self, keep: bool) -> Self {
        self.keep_unknown = keep;
        self
    }

    /// What was read and skipped so far.
    pub fn stats(&self) -> &TlogStats {
        &self.stats
    }

    /// The statistics, giving up the reader.
    pub fn into_stats(self) -> TlogStats {
        self.stats
    }

    /// Buffer at least `want` bytes, unless the input ends first.
    fn fill(&mut self, want: usize) -> Result<(), TlogError> {
        while self.end - self.start < want && !self.eof {
            if self.buf.len() - self.start < want {
                self.buf.copy_within(self.start..self.end, 0);
                self.end -= self.start;
                self.start = 0;
            }
            match self.inner.read(&mut self.buf[self.end..]) {
                Ok(0) => self.eof = true,
                Ok(n) => self.end += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(TlogError::Io(e)),
            }
        }
        Ok(())
    }

    fn consume(&mut self, n: usize) {
        self.start += n;
        self.stats.bytes += n as u64;
    }

    /// The next record, `None` at the end of the input.
    pub fn next_record(&mut self) -> Result<Option<TlogRecord>, TlogError> {
        loop {
            self.fill(2 * MAX_RECORD_LEN)?;
            if self.start == self.end {
                return Ok(None);
            }
            let b = &self.buf[self.start..self.end];
            let offset = self.stats.bytes;
            match judge(b, self.eof, self.clock.reference(), &mut self.dialect) {
                Verdict::Garbage(n) => {
                    self.stats.garbage_bytes += n as u64;
                    self.consume(n);
                }
                Verdict::Truncated => {
                    let n = self.end - self.start;
                    self.stats.truncated_tail_bytes += n as u64;
                    self.consume(n);
                }
                Verdict::Skip(c) if c.name.is_some() => {
                    self.stats.bad_crc += 1;
                    *self.stats.bad_crc_ids.entry(c.msg_id).or_default() += 1;
                    self.stats.skipped_frame_bytes += c.len() as u64;
                    self.consume(c.len());
                }
                Verdict::Skip(c) => {
                    *self.stats.unknown_ids.entry(c.msg_id).or_default() += 1;
                    if !self.keep_unknown {
                        self.stats.skipped_frame_bytes += c.len() as u64;
                        self.consume(c.len());
                        continue;
                    }
                    let rec = self.make_record(&c, offset);
                    self.stats.record_bytes += c.len() as u64;
                    self.consume(c.len());
                    return Ok(Some(rec));
                }
                Verdict::Record(c, jump) => {
                    let rec = self.make_record(&c, offset);
                    let s = &mut self.stats;
                    s.records += 1;
                    if let Some(name) = c.name {
                        *s.by_name.entry(name).or_default() += 1;
                    }
                    s.v1_records += u64::from(c.layout.version == MavlinkVersion::V1);
                    s.signed_records += u64::from(c.layout.signed);
                    s.undecodable += u64::from(rec.message.is_none());
                    s.time_jumps += u64::from(jump);
                    s.record_bytes += c.len() as u64;
                    s.first_time_us.get_or_insert(c.time_us);
                    s.last_time_us = Some(c.time_us);
                    if jump {
                        self.clock.reset(c.time_us);
                    } else {
                        self.clock.push(c.time_us);
                    }
                    self.consume(c.len());
                    return Ok(Some(rec));
                }
            }
        }
    }

    fn make_record(&self, c: &Candidate, offset: u64) -> TlogRecord {
        let from = self.start + TIMESTAMP_LEN;
        let raw = self.buf[from..from + c.layout.total].to_vec();
        let message = if c.crc_ok {
            MavMessage::parse(c.layout.version, c.msg_id, payload_of(&raw, &c.layout)).ok()
        } else {
            None
        };
        TlogRecord {
            time_us: c.time_us,
            offset,
            header: c.header,
            version: c.layout.version,
            msg_id: c.msg_id,
            name: c.name,
            signed: c.layout.signed,
            raw,
            message,
        }
    }
}

impl<R: Read> Iterator for TlogReader<R> {
    type Item = Result<TlogRecord, TlogError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_record().transpose()
    }
}

/// Read a whole in-memory tlog: the records and the statistics.
pub fn read_slice(bytes: &[u8]) -> (Vec<TlogRecord>, TlogStats) {
    let mut r = TlogReader::new(bytes);
    let mut out = Vec::new();
    // Reading a slice cannot fail.
    while let Ok(Some(rec)) = r.next_record() {
        out.push(rec);
    }
    (out, r.into_stats())
}
