//! The serial bridge (`source = "serial"`): a microcontroller (the paper's
//! Arduino) reads the array and streams lines; this module parses them into
//! [`Frame`]s.
//!
//! ## Line protocol, version 1
//! ASCII, one sentence per line, NMEA style:
//! ```text
//! $<body>*<HH>\r\n
//! ```
//! - `<HH>`: the XOR of every byte of `<body>` (between `$` and `*`), two hex
//!   digits (sent upper case; either case accepted). Mandatory.
//! - `<body>`: comma-separated fields, the first naming the sentence. No
//!   field contains `$` or `*`. A line is at most [`MAX_LINE`] bytes.
//! - `\r` is optional. Bytes before the last `$` of a line are ignored (so a
//!   line glued to a partial one still parses); a line without `$` is bad.
//!
//! Sentences:
//! - **Hello** `FSH,<protocol>,<firmware>,<whiskers>`: sent at start-up and
//!   every 10 s. `<protocol>` is 1; `<firmware>` free text; `<whiskers>` how
//!   many whiskers the frames carry. Example:
//!   `$FSH,1,arduino_whisker_array 0.1.0,4*0F`.
//! - **Frame** `FSF,<seq>,<t_us>,<id>:<bx>:<by>:<bz>,...`: one reading of the
//!   array. `<seq>` counts frames (u32, wraps); `<t_us>` is the device's
//!   `micros()` at the start of the reading (wraps; kept for reference
//!   only); then one field per whisker: its id and the raw field in
//!   integer **microtesla** (`raw_lsb * 130` at full range), or `<id>:-`
//!   when that whisker gave no sample. Example:
//!   `$FSF,17,1234567,1:13000:-6500:130000,2:-,3:0:0:0,4:1300:0:-1300*7F`.
//! - **Status** `FSS,<id>|-,<text>`: a free-text message about whisker `<id>`
//!   (or the device, `-`), e.g. `$FSS,2,no ACK at 0x35*47`. The text may
//!   contain commas.
//!
//! ## Reading
//! [`parse_line`] is pure: a line to a [`Line`] or a [`LineError`].
//! [`SerialReader::run`] reads any `AsyncRead` (a
//! [`tokio_serial::SerialStream`] from [`open`]), stamps each frame with
//! its [`Clock`] when the line arrives (device time kept in the counters),
//! sends frames on an mpsc channel, and counts and skips bad lines: a bad
//! line is never fatal. It ends at end of input, on an I/O error, or when
//! the frame receiver is dropped.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use tokio::io::{AsyncBufRead, AsyncBufReadExt, AsyncRead, BufReader};
use tokio::sync::mpsc;

use super::Clock;
use crate::core::geometry::Geometry;
use crate::core::pipeline::Frame;

/// The protocol version this parser speaks.
pub const PROTOCOL_VERSION: u32 = 1;
/// Longest accepted line, bytes (without the line end).
pub const MAX_LINE: usize = 512;
/// The default baud rate: exact on a 16 MHz AVR, and enough for 4 whiskers
/// at 200 frames/s (about 110 bytes a frame).
pub const DEFAULT_BAUD: u32 = 250_000;

/// A device hello.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Hello {
    /// Protocol version.
    pub protocol: u32,
    /// Firmware name and version.
    pub firmware: String,
    /// Whiskers per frame.
    pub whiskers: u32,
}

/// A frame as the device sent it.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceFrame {
    /// Frame counter.
    pub seq: u32,
    /// Device time, microseconds (its own clock, wrapping).
    pub device_time_us: u64,
    /// Whisker id and raw (bx, by, bz) in mT, or `None`, in line order.
    pub whiskers: Vec<(u32, Option<[f64; 3]>)>,
}

/// A status message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Status {
    /// The whisker it is about, or `None` for the device.
    pub id: Option<u32>,
    /// The text.
    pub text: String,
}

/// One parsed line.
#[derive(Debug, Clone, PartialEq)]
pub enum Line {
    /// `FSH`.
    Hello(Hello),
    /// `FSF`.
    Frame(DeviceFrame),
    /// `FSS`.
    Status(Status),
}

/// Why a line is bad.
#[derive(Debug, Clone, thiserror::Error, PartialEq, Eq)]
pub enum LineError {
    /// Longer than [`MAX_LINE`].
    #[error("line longer than {MAX_LINE} bytes")]
    TooLong,
    /// Not ASCII.
    #[error("line is not ASCII")]
    NotAscii,
    /// No `$`.
    #[error("no '$' start")]
    NoStart,
    /// No `*HH` at the end.
    #[error("no '*HH' checksum at the end")]
    NoChecksum,
    /// The checksum does not match.
    #[error("checksum {stated:02X} does not match the computed {computed:02X}")]
    Checksum {
        /// In the line.
        stated: u8,
        /// Computed.
        computed: u8,
    },
    /// Unknown sentence.
    #[error("unknown sentence {0:?}")]
    UnknownSentence(String),
    /// Wrong number of fields.
    #[error("{sentence}: expected {expected} fields, got {got}")]
    FieldCount {
        /// The sentence.
        sentence: &'static str,
        /// Expected (at least).
        expected: usize,
        /// Got.
        got: usize,
    },
    /// A field does not parse.
    #[error("field {index} ({what}): {text:?} is not valid")]
    Field {
        /// 1-based field index (the sentence name is 0).
        index: usize,
        /// What it should be.
        what: &'static str,
        /// The text.
        text: String,
    },
    /// A whisker appears twice in a frame.
    #[error("whisker {0} appears twice")]
    DuplicateId(u32),
    /// A whisker the config does not have.
    #[error("whisker {0} is not in the array config")]
    UnknownId(u32),
    /// A protocol version this parser does not speak.
    #[error("protocol version {0} (this reader speaks {PROTOCOL_VERSION})")]
    Version(u32),
}

/// XOR of the bytes.
pub fn checksum(body: &[u8]) -> u8 {
    body.iter().fold(0, |a, b| a ^ b)
}

/// `$<body>*HH` (without the line end).
pub fn sentence(body: &str) -> String {
    format!("${body}*{:02X}", checksum(body.as_bytes()))
}

fn field<T: std::str::FromStr>(fields: &[&str], index: usize, what: &'static str) -> Result<T, LineError> {
    fields[index].parse().map_err(|_| LineError::Field {
        index,
        what,
        text: fields[index].to_string(),
    })
}

fn whisker_field(index: usize, text: &str) -> Result<(u32, Option<[f64; 3]>), LineError> {
    let bad = || LineError::Field {
        index,
        what: "<id>:<bx>:<by>:<bz> in uT, or <id>:-",
        text: text.to_string(),
    };
    let mut parts = text.split(':');
    let id: u32 = parts.next().and_then(|s| s.parse().ok()).ok_or_else(bad)?;
    let rest: Vec<&str> = parts.collect();
    match rest.as_slice() {
        ["-"] => Ok((id, None)),
        [x, y, z] => {
            let mut b = [0.0; 3];
            for (v, s) in b.iter_mut().zip([x, y, z]) {
                let ut: i32 = s.parse().map_err(|_| bad())?;
                *v = f64::from(ut) / 1000.0;
            }
            Ok((id, Some(b)))
        }
        _ => Err(bad()),
    }
}

/// Which axes of a reading (mT, as the protocol's `raw_lsb * 130` uT)
/// sit at the ADC's full scale ([`at_full_scale`](super::at_full_scale)
/// of the raw LSB: 2047 is 266.110 mT, -2048 is -266.240 mT), or beyond.
pub fn saturated(b_mt: &[f64; 3]) -> [bool; 3] {
    b_mt.map(|v| super::at_full_scale((v / 0.130).round().clamp(-2048.0, 2047.0) as i16))
}

/// Parse one line (with or without its line end).
pub fn parse_line(line: &str) -> Result<Line, LineError> {
    let line = line.trim_end_matches(['\r', '\n']);
    if line.len() > MAX_LINE {
        return Err(LineError::TooLong);
    }
    if !line.is_ascii() {
        return Err(LineError::NotAscii);
    }
    let start = line.rfind('$').ok_or(LineError::NoStart)?;
    let s = &line[start + 1..];
    let star = s.rfind('*').ok_or(LineError::NoChecksum)?;
    let (body, hh) = (&s[..star], &s[star + 1..]);
    if hh.len() != 2 {
        return Err(LineError::NoChecksum);
    }
    let stated = u8::from_str_radix(hh, 16).map_err(|_| LineError::NoChecksum)?;
    let computed = checksum(body.as_bytes());
    if stated != computed {
        return Err(LineError::Checksum { stated, computed });
    }
    let fields: Vec<&str> = body.split(',').collect();
    match fields[0] {
        "FSH" => {
            if fields.len() != 4 {
                return Err(LineError::FieldCount {
                    sentence: "FSH",
                    expected: 4,
                    got: fields.len(),
                });
            }
            Ok(Line::Hello(Hello {
                protocol: field(&fields, 1, "protocol version")?,
                firmware: fields[2].to_string(),
                whiskers: field(&fields, 3, "whisker count")?,
            }))
        }
        "FSF" => {
            if fields.len() < 3 {
                return Err(LineError::FieldCount {
                    sentence: "FSF",
                    expected: 3,
                    got: fields.len(),
                });
            }
            let seq = field(&fields, 1, "frame counter")?;
            let device_time_us = field(&fields, 2, "device time, us")?;
            let mut whiskers: Vec<(u32, Option<[f64; 3]>)> = Vec::with_capacity(fields.len() - 3);
            for (i, f) in fields.iter().enumerate().skip(3) {
                let w = whisker_field(i, f)?;
                if whiskers.iter().any(|(id, _)| *id == w.0) {
                    return Err(LineError::DuplicateId(w.0));
                }
                whiskers.push(w);
            }
            Ok(Line::Frame(DeviceFrame {
                seq,
                device_time_us,
                whiskers,
            }))
        }
        "FSS" => {
            let mut parts = body.splitn(3, ',');
            let (_, id, text) = (parts.next(), parts.next(), parts.next());
            let (Some(id), Some(text)) = (id, text) else {
                return Err(LineError::FieldCount {
                    sentence: "FSS",
                    expected: 3,
                    got: fields.len(),
                });
            };
            let id = match id {
                "-" => None,
                s => Some(s.parse().map_err(|_| LineError::Field {
                    index: 1,
                    what: "whisker id or -",
                    text: s.to_string(),
                })?),
            };
            Ok(Line::Status(Status {
                id,
                text: text.to_string(),
            }))
        }
        other => Err(LineError::UnknownSentence(other.to_string())),
    }
}

impl DeviceFrame {
    /// The frame in geometry order, stamped `time_us`; whiskers the line
    /// does not mention are `None`. An axis at the sensor's full scale
    /// ([`saturated`]) is treated as the I2C reader treats it
    /// ([`unsaturated`](super::unsaturated)).
    pub fn to_frame(&self, geometry: &Geometry, time_us: u64) -> Result<Frame, LineError> {
        let mut frame = Frame::new(geometry.len());
        frame.time_us = time_us;
        for (id, b) in &self.whiskers {
            let i = geometry.index_of(*id).ok_or(LineError::UnknownId(*id))?;
            match b {
                Some(b) => frame.set_sample(i, *b, saturated(b)),
                None => frame.samples[i] = None,
            }
        }
        Ok(frame)
    }
}

/// The frame line for `frame` (the firmware's side; for tests and
/// simulators). Values are rounded to whole microtesla.
pub fn format_frame(f: &DeviceFrame) -> String {
    let mut body = format!("FSF,{},{}", f.seq, f.device_time_us);
    for (id, b) in &f.whiskers {
        match b {
            Some(b) => {
                let ut = b.map(|v| (v * 1000.0).round() as i64);
                body.push_str(&format!(",{id}:{}:{}:{}", ut[0], ut[1], ut[2]));
            }
            None => body.push_str(&format!(",{id}:-")),
        }
    }
    sentence(&body)
}

/// Live counters of a reader (shared; read them any time).
#[derive(Debug, Default)]
pub struct SerialCounters {
    /// Non-empty lines read.
    pub lines: AtomicU64,
    /// Frames sent on.
    pub frames: AtomicU64,
    /// Bad lines skipped.
    pub bad_lines: AtomicU64,
    /// Hello lines.
    pub hellos: AtomicU64,
    /// Status lines.
    pub status_lines: AtomicU64,
    /// Frames missing by the device's counter (lost or corrupted lines).
    pub missed_frames: AtomicU64,
    /// Whisker samples with an axis at full scale ([`saturated`]).
    pub saturated: AtomicU64,
    /// Device time of the newest frame, microseconds.
    pub last_device_time_us: AtomicU64,
    /// Events not delivered (the receiver lagged or was gone).
    pub events_dropped: AtomicU64,
}

/// A snapshot of [`SerialCounters`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SerialStats {
    /// Non-empty lines read.
    pub lines: u64,
    /// Frames sent on.
    pub frames: u64,
    /// Bad lines skipped.
    pub bad_lines: u64,
    /// Hello lines.
    pub hellos: u64,
    /// Status lines.
    pub status_lines: u64,
    /// Frames missing by the device's counter.
    pub missed_frames: u64,
    /// Whisker samples with an axis at full scale.
    pub saturated: u64,
    /// Device time of the newest frame, microseconds.
    pub last_device_time_us: u64,
    /// Events not delivered.
    pub events_dropped: u64,
}

impl SerialCounters {
    /// Their values now.
    pub fn snapshot(&self) -> SerialStats {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        SerialStats {
            lines: g(&self.lines),
            frames: g(&self.frames),
            bad_lines: g(&self.bad_lines),
            hellos: g(&self.hellos),
            status_lines: g(&self.status_lines),
            missed_frames: g(&self.missed_frames),
            saturated: g(&self.saturated),
            last_device_time_us: g(&self.last_device_time_us),
            events_dropped: g(&self.events_dropped),
        }
    }
}

/// What the reader saw besides frames (sent with `try_send`: dropped when
/// the receiver lags).
#[derive(Debug, Clone, PartialEq)]
pub enum SerialEvent {
    /// The device said hello.
    Hello(Hello),
    /// A status line.
    Status(Status),
    /// A bad line was skipped.
    BadLine {
        /// 1-based line number.
        line: u64,
        /// Why.
        error: LineError,
    },
    /// A whisker's saturation episode started or grew (see
    /// [`Saturation`](super::Saturation)).
    Saturated {
        /// Whisker id.
        id: u32,
        /// The axes at full scale in the episode so far.
        axes: String,
    },
    /// A whisker's saturation episode ended.
    InRange {
        /// Whisker id.
        id: u32,
    },
}

impl SerialEvent {
    /// The text for the log and a STATUSTEXT, for the events the vehicle
    /// should hear of (a device status line, saturation); `None` for the
    /// rest.
    pub fn status_text(&self) -> Option<String> {
        match self {
            SerialEvent::Status(st) => {
                let who = st
                    .id
                    .map(|i| format!("whisker {i}"))
                    .unwrap_or_else(|| "array".into());
                Some(format!("flowshadow: {who}: {}", st.text))
            }
            SerialEvent::Saturated { id, axes } => {
                Some(super::SaturationChange::Saturated(axes.clone()).text(*id))
            }
            SerialEvent::InRange { id } => Some(super::SaturationChange::InRange.text(*id)),
            SerialEvent::Hello(_) | SerialEvent::BadLine { .. } => None,
        }
    }
}

/// Why [`SerialReader::run`] ended.
#[derive(Debug)]
pub enum SerialEnd {
    /// End of input.
    Eof,
    /// The frame receiver was dropped.
    FramesClosed,
    /// Reading failed (e.g. the device was unplugged).
    Io(std::io::Error),
}

/// Reads the line protocol into frames.
pub struct SerialReader<C> {
    geometry: Geometry,
    clock: C,
    counters: Arc<SerialCounters>,
    events: Option<mpsc::Sender<SerialEvent>>,
    line_no: u64,
    last_seq: Option<u32>,
    /// Per whisker (geometry order).
    saturation: Vec<super::Saturation>,
}

/// Frame counter jumps larger than this are a device restart, not losses.
const MAX_GAP: u32 = 10_000;

impl<C: Clock> SerialReader<C> {
    /// A reader for `geometry`, stamping frames with `clock`.
    pub fn new(geometry: Geometry, clock: C) -> Self {
        Self {
            saturation: vec![super::Saturation::default(); geometry.len()],
            geometry,
            clock,
            counters: Arc::default(),
            events: None,
            line_no: 0,
            last_seq: None,
        }
    }

    /// Also report hellos, status and bad lines here.
    pub fn with_events(mut self, events: mpsc::Sender<SerialEvent>) -> Self {
        self.events = Some(events);
        self
    }

    /// The live counters.
    pub fn counters(&self) -> Arc<SerialCounters> {
        self.counters.clone()
    }

    fn event(&self, e: SerialEvent) {
        if let Some(tx) = &self.events {
            if tx.try_send(e).is_err() {
                self.counters.events_dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    fn bad(&self, error: LineError) {
        self.counters.bad_lines.fetch_add(1, Ordering::Relaxed);
        self.event(SerialEvent::BadLine {
            line: self.line_no,
            error,
        });
    }

    /// Handle one line (without its end); a frame to send on, if it was one.
    pub fn handle_line(&mut self, bytes: &[u8], overlong: bool) -> Option<Frame> {
        let time_us = self.clock.now_us();
        self.line_no += 1;
        self.counters.lines.fetch_add(1, Ordering::Relaxed);
        if overlong {
            self.bad(LineError::TooLong);
            return None;
        }
        let Ok(text) = std::str::from_utf8(bytes) else {
            self.bad(LineError::NotAscii);
            return None;
        };
        let parsed = parse_line(text).and_then(|line| match line {
            Line::Frame(df) => df
                .to_frame(&self.geometry, time_us)
                .map(|f| (Line::Frame(df), Some(f))),
            Line::Hello(h) if h.protocol != PROTOCOL_VERSION => Err(LineError::Version(h.protocol)),
            other => Ok((other, None)),
        });
        match parsed {
            Err(e) => {
                self.bad(e);
                None
            }
            Ok((Line::Frame(df), frame)) => {
                if let Some(last) = self.last_seq {
                    let gap = df.seq.wrapping_sub(last).wrapping_sub(1);
                    if gap > 0 && gap < MAX_GAP {
                        self.counters
                            .missed_frames
                            .fetch_add(u64::from(gap), Ordering::Relaxed);
                    }
                }
                self.last_seq = Some(df.seq);
                for (id, b) in &df.whiskers {
                    let (Some(b), Some(i)) = (b, self.geometry.index_of(*id)) else {
                        continue;
                    };
                    let sat = saturated(b);
                    if sat.contains(&true) {
                        self.counters.saturated.fetch_add(1, Ordering::Relaxed);
                    }
                    match self.saturation[i].observe(sat, time_us) {
                        Some(super::SaturationChange::Saturated(axes)) => {
                            self.event(SerialEvent::Saturated { id: *id, axes })
                        }
                        Some(super::SaturationChange::InRange) => {
                            self.event(SerialEvent::InRange { id: *id })
                        }
                        None => {}
                    }
                }
                self.counters
                    .last_device_time_us
                    .store(df.device_time_us, Ordering::Relaxed);
                frame
            }
            Ok((Line::Hello(h), _)) => {
                self.counters.hellos.fetch_add(1, Ordering::Relaxed);
                self.last_seq = None;
                self.event(SerialEvent::Hello(h));
                None
            }
            Ok((Line::Status(s), _)) => {
                self.counters.status_lines.fetch_add(1, Ordering::Relaxed);
                self.event(SerialEvent::Status(s));
                None
            }
        }
    }

    /// Read lines until the input ends, fails, or the frame receiver goes.
    pub async fn run<R: AsyncRead + Unpin>(mut self, reader: R, frames: mpsc::Sender<Frame>) -> SerialEnd {
        let mut reader = BufReader::new(reader);
        let mut buf = Vec::with_capacity(MAX_LINE);
        loop {
            let overlong = match next_line(&mut reader, &mut buf).await {
                Ok(Some(o)) => o,
                Ok(None) => return SerialEnd::Eof,
                Err(e) => return SerialEnd::Io(e),
            };
            let trimmed = buf.strip_suffix(b"\r").unwrap_or(&buf);
            if trimmed.is_empty() && !overlong {
                continue;
            }
            if let Some(frame) = self.handle_line(trimmed, overlong) {
                if frames.send(frame).await.is_err() {
                    return SerialEnd::FramesClosed;
                }
                self.counters.frames.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// The next line into `buf` (without `\n`); `Some(true)` when it was longer
/// than [`MAX_LINE`] (its bytes dropped), `None` at end of input.
async fn next_line<R: AsyncBufRead + Unpin>(r: &mut R, buf: &mut Vec<u8>) -> std::io::Result<Option<bool>> {
    buf.clear();
    let mut overlong = false;
    let mut any = false;
    loop {
        let (used, done) = {
            let avail = r.fill_buf().await?;
            if avail.is_empty() {
                return Ok(any.then_some(overlong));
            }
            any = true;
            let (chunk, done) = match avail.iter().position(|&b| b == b'\n') {
                Some(i) => (&avail[..i], Some(i + 1)),
                None => (avail, None),
            };
            if !overlong {
                if buf.len() + chunk.len() > MAX_LINE + 1 {
                    overlong = true;
                    buf.clear();
                } else {
                    buf.extend_from_slice(chunk);
                }
            }
            (done.unwrap_or(avail.len()), done.is_some())
        };
        r.consume(used);
        if done {
            return Ok(Some(overlong));
        }
    }
}

/// Open a serial port at `baud`, 8N1, no flow control. Call it inside a
/// tokio runtime with I/O enabled.
pub fn open(path: &str, baud: u32) -> tokio_serial::Result<tokio_serial::SerialStream> {
    use tokio_serial::SerialPortBuilderExt;
    tokio_serial::new(path, baud)
        .data_bits(tokio_serial::DataBits::Eight)
        .parity(tokio_serial::Parity::None)
        .stop_bits(tokio_serial::StopBits::One)
        .flow_control(tokio_serial::FlowControl::None)
        .open_native_async()
}

#[cfg(test)]
mod tests {
    use super::super::SteppingClock;
    use super::*;
    use std::time::Duration;
    use tokio::io::AsyncWriteExt;

    fn g() -> Geometry {
        Geometry::default_2x2()
    }

    #[test]
    fn checksums_match_the_documented_examples() {
        // The module docs' examples, checked here so they stay right.
        assert_eq!(
            sentence("FSH,1,arduino_whisker_array 0.1.0,4"),
            "$FSH,1,arduino_whisker_array 0.1.0,4*0F"
        );
        assert_eq!(
            sentence("FSF,17,1234567,1:13000:-6500:130000,2:-,3:0:0:0,4:1300:0:-1300"),
            "$FSF,17,1234567,1:13000:-6500:130000,2:-,3:0:0:0,4:1300:0:-1300*7F"
        );
        assert_eq!(sentence("FSS,2,no ACK at 0x35"), "$FSS,2,no ACK at 0x35*47");
        // By hand: "FSS,-,x": F 0x46 ^ S 0x53 = 0x15; ^ S 0x53 = 0x46;
        // ^ ',' 0x2C = 0x6A; ^ '-' 0x2D = 0x47; ^ ',' = 0x6B; ^ 'x' 0x78 = 0x13.
        assert_eq!(sentence("FSS,-,x"), "$FSS,-,x*13");
    }

    /// An axis at the ADC's full scale (raw 2047 or -2048, sent as x 130
    /// uT): Bx or By there and the whisker sits out the frame, Bz alone
    /// and its z is NaN; one LSB short of it is a reading. Counted.
    #[test]
    fn full_scale_axes_are_left_out_and_counted() {
        let (tx, mut rx) = mpsc::channel(16);
        // One line a second.
        let mut r = SerialReader::new(g(), SteppingClock::new(0, 1_000_000)).with_events(tx);
        let line =
            sentence("FSF,1,0,1:266110:0:1000,2:100:-200:-266240,3:265980:-265980:265980,4:0:-266240:0");
        let f = r.handle_line(line.as_bytes(), false).expect("a frame");
        assert_eq!(f.samples[0], None);
        let b = f.samples[1].expect("in plane in range");
        assert_eq!((b[0], b[1]), (0.1, -0.2));
        assert!(b[2].is_nan());
        assert_eq!(f.samples[2], Some([265.98, -265.98, 265.98]));
        assert_eq!(f.samples[3], None);
        assert_eq!(r.counters().snapshot().saturated, 3);
        let mut texts = vec![];
        while let Ok(e) = rx.try_recv() {
            texts.push(e.status_text().unwrap());
        }
        assert_eq!(
            texts,
            [
                "whisker 1: Bx at full scale",
                "whisker 2: Bz at full scale",
                "whisker 4: By at full scale"
            ]
        );
        // In range from now on: the episodes end IN_RANGE_AFTER_US (10 s)
        // after the first line in range, one event each.
        let ok = sentence("FSF,2,0,1:0:0:0,2:0:0:0,3:0:0:0,4:0:0:0");
        for k in 0..=super::super::IN_RANGE_AFTER_US / 1_000_000 {
            assert!(r.handle_line(ok.as_bytes(), false).is_some());
            let mut n = 0;
            while let Ok(e) = rx.try_recv() {
                assert!(matches!(e, SerialEvent::InRange { .. }), "{e:?}");
                n += 1;
            }
            assert_eq!(n, if k == 10 { 3 } else { 0 }, "line {k}");
        }
        assert_eq!(r.counters().snapshot().saturated, 3);
    }

    #[test]
    fn parses_each_sentence() {
        let l = parse_line("$FSF,17,1234567,1:13000:-6500:130000,2:-,3:0:0:0,4:1300:0:-1300*7F\r\n").unwrap();
        let Line::Frame(df) = l else { panic!() };
        assert_eq!((df.seq, df.device_time_us), (17, 1_234_567));
        assert_eq!(df.whiskers[0], (1, Some([13.0, -6.5, 130.0])));
        assert_eq!(df.whiskers[1], (2, None));
        let f = df.to_frame(&g(), 42).unwrap();
        assert_eq!(f.time_us, 42);
        assert_eq!(f.samples[1], None);
        assert_eq!(f.samples[3], Some([1.3, 0.0, -1.3]));
        // Lower-case checksum, partial junk before the '$', whiskers missing
        // from the line, in another order.
        let l = parse_line(&format!(
            "garbage{}",
            sentence("FSF,1,2,4:1:2:3").to_lowercase().replace("fsf", "FSF")
        ))
        .unwrap();
        let Line::Frame(df) = l else { panic!() };
        let f = df.to_frame(&g(), 0).unwrap();
        assert_eq!(f.samples, vec![None, None, None, Some([0.001, 0.002, 0.003])]);

        assert_eq!(
            parse_line("$FSH,1,arduino_whisker_array 0.1.0,4*0F"),
            Ok(Line::Hello(Hello {
                protocol: 1,
                firmware: "arduino_whisker_array 0.1.0".into(),
                whiskers: 4
            }))
        );
        assert_eq!(
            parse_line(&sentence("FSS,-,boot, 4 sensors")),
            Ok(Line::Status(Status {
                id: None,
                text: "boot, 4 sensors".into()
            }))
        );
        assert_eq!(
            parse_line("$FSS,2,no ACK at 0x35*47"),
            Ok(Line::Status(Status {
                id: Some(2),
                text: "no ACK at 0x35".into()
            }))
        );
        // Round trip of the encoder.
        let df = DeviceFrame {
            seq: 9,
            device_time_us: 99,
            whiskers: vec![(1, Some([0.13, -266.24, 0.0])), (3, None)],
        };
        assert_eq!(parse_line(&format_frame(&df)), Ok(Line::Frame(df)));
    }

    #[test]
    fn bad_lines_have_typed_errors() {
        use LineError::*;
        let e = |s: &str| parse_line(s).unwrap_err();
        assert_eq!(e("FSF,1,2*00"), NoStart);
        assert_eq!(e("$FSF,1,2"), NoChecksum);
        assert_eq!(e("$FSF,1,2*Z1"), NoChecksum);
        assert_eq!(e("$FSF,1,2*1"), NoChecksum);
        assert!(matches!(e("$FSF,1,2*00"), Checksum { stated: 0, .. }));
        assert_eq!(e(&sentence("FSX,1")), UnknownSentence("FSX".into()));
        assert!(matches!(
            e(&sentence("FSH,1,x")),
            FieldCount { sentence: "FSH", .. }
        ));
        assert!(matches!(
            e(&sentence("FSF,1")),
            FieldCount { sentence: "FSF", .. }
        ));
        assert!(matches!(e(&sentence("FSF,x,2")), Field { index: 1, .. }));
        assert!(matches!(e(&sentence("FSF,1,2,1:2:3")), Field { index: 3, .. }));
        assert!(matches!(
            e(&sentence("FSF,1,2,1:2:3:4.5")),
            Field { index: 3, .. }
        ));
        assert!(matches!(
            e(&sentence("FSF,1,2,1:-,2:1:2:3:4")),
            Field { index: 4, .. }
        ));
        assert_eq!(e(&sentence("FSF,1,2,1:-,1:1:2:3")), DuplicateId(1));
        assert!(matches!(e(&sentence("FSS,x,hi")), Field { index: 1, .. }));
        assert_eq!(e(&format!("${}*00", "A".repeat(600))), TooLong);
        assert_eq!(e("$FSF,1,2,1:-*\u{e9}\u{e9}"), NotAscii);
        let Line::Frame(df) = parse_line(&sentence("FSF,1,2,9:-")).unwrap() else {
            panic!()
        };
        assert_eq!(df.to_frame(&g(), 0), Err(UnknownId(9)));
        assert_eq!(e(&sentence("FSF,1")).to_string(), "FSF: expected 3 fields, got 2");
    }

    fn good(seq: u32) -> String {
        sentence(&format!(
            "FSF,{seq},{},1:1000:0:0,2:2000:0:0,3:-,4:4000:0:0",
            seq * 5000
        ))
    }

    #[tokio::test]
    async fn the_reader_counts_and_skips_bad_lines() {
        let input = [
            sentence("FSH,1,test,4"),
            good(1),
            "$FSF,2,garbage*00".to_string(), // bad checksum
            good(2),
            String::new(), // blank: ignored
            "no dollar".to_string(),
            "x".repeat(2000), // overlong
            good(5),          // 3 and 4 lost
            sentence("FSS,3,no ACK at 0x35"),
            sentence("FSF,6,1,7:-"), // unknown whisker
            sentence("FSH,2,future,4"),
            good(6),
        ]
        .join("\r\n")
            + "\r\n"
            + &good(7)[..10]; // cut off at the end
        let (tx, mut rx) = mpsc::channel(64);
        let (etx, mut erx) = mpsc::channel(64);
        let reader = SerialReader::new(g(), SteppingClock::new(1_000, 1)).with_events(etx);
        let counters = reader.counters();
        let end = reader.run(input.as_bytes(), tx).await;
        assert!(matches!(end, SerialEnd::Eof), "{end:?}");
        let mut frames = Vec::new();
        while let Ok(f) = rx.try_recv() {
            frames.push(f);
        }
        assert_eq!(frames.len(), 4);
        assert_eq!(frames[0].samples[0], Some([1.0, 0.0, 0.0]));
        assert_eq!(frames[0].samples[2], None);
        assert!(frames.windows(2).all(|w| w[1].time_us > w[0].time_us));
        let s = counters.snapshot();
        assert_eq!(
            s,
            SerialStats {
                lines: 12,
                frames: 4,
                bad_lines: 6,
                hellos: 1,
                status_lines: 1,
                missed_frames: 2,
                saturated: 0,
                last_device_time_us: 30_000,
                events_dropped: 0,
            }
        );
        let mut events = Vec::new();
        while let Ok(e) = erx.try_recv() {
            events.push(e);
        }
        assert!(matches!(&events[0], SerialEvent::Hello(h) if h.firmware == "test"));
        let bad: Vec<&LineError> = events
            .iter()
            .filter_map(|e| match e {
                SerialEvent::BadLine { error, .. } => Some(error),
                _ => None,
            })
            .collect();
        assert!(matches!(bad[0], LineError::Checksum { .. }));
        assert_eq!(bad[1], &LineError::NoStart);
        assert_eq!(bad[2], &LineError::TooLong);
        assert_eq!(bad[3], &LineError::UnknownId(7));
        assert_eq!(bad[4], &LineError::Version(2));
        assert_eq!(bad[5], &LineError::NoChecksum);
    }

    #[tokio::test]
    async fn the_reader_stops_when_the_receiver_goes() {
        let input = format!("{}\n{}\n", good(1), good(2));
        let (tx, rx) = mpsc::channel(1);
        drop(rx);
        let end = SerialReader::new(g(), SteppingClock::new(0, 1))
            .run(input.as_bytes(), tx)
            .await;
        assert!(matches!(end, SerialEnd::FramesClosed));
    }

    #[cfg(unix)]
    #[tokio::test]
    async fn the_reader_runs_over_a_pseudo_terminal() {
        let (mut master, slave) = tokio_serial::SerialStream::pair().expect("a pty pair");
        let (tx, mut rx) = mpsc::channel(64);
        let reader = SerialReader::new(g(), SteppingClock::new(0, 10));
        let counters = reader.counters();
        let task = tokio::spawn(reader.run(slave, tx));
        let mut text = String::new();
        for seq in 1..=20u32 {
            text.push_str(&good(seq));
            text.push_str("\r\n");
            if seq % 5 == 0 {
                text.push_str("$FSF,0,noise*00\r\n");
            }
        }
        // In pieces, as a UART delivers them.
        for chunk in text.as_bytes().chunks(37) {
            master.write_all(chunk).await.unwrap();
            master.flush().await.unwrap();
        }
        let mut got = Vec::new();
        while got.len() < 20 {
            let f = tokio::time::timeout(Duration::from_secs(5), rx.recv())
                .await
                .expect("frames arrive")
                .expect("reader alive");
            got.push(f);
        }
        assert!(got.iter().all(|f| f.samples[1] == Some([2.0, 0.0, 0.0])));
        let s = counters.snapshot();
        assert_eq!((s.frames, s.bad_lines, s.missed_frames), (20, 4, 0));
        // Unplugged: the reader ends (EIO or end of input), it does not hang.
        drop(master);
        let end = tokio::time::timeout(Duration::from_secs(5), task)
            .await
            .expect("the reader ends")
            .unwrap();
        assert!(matches!(end, SerialEnd::Io(_) | SerialEnd::Eof), "{end:?}");
    }
}
