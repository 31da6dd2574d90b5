//! MAVLink telemetry logs (`.tlog`): a streaming reader, a writer, and a
//! merge that inserts frames into a copy of a log.
//!
//! ## Format
//! A tlog is a sequence of records, nothing before, between or after them:
//! - an 8-byte **big-endian** timestamp, microseconds of UNIX time (when the
//!   recorder got the frame);
//! - one MAVLink frame, as it came off the link:
//!   - MAVLink 1: `0xFE`, len, seq, sysid, compid, msgid, payload, CRC (2);
//!   - MAVLink 2: `0xFD`, len, incompat flags, compat flags, seq, sysid,
//!     compid, msgid (3, little-endian), payload, CRC (2), then a 13-byte
//!     signature when incompat flags has `0x01` (signed). The `mavlink`
//!     crate also knows a `0x02` flag (32-bit system id, 3 more header
//!     bytes); it is read too. Any other incompat flag makes the frame
//!     unreadable (the MAVLink rule), so it is not taken for a frame.
//!
//! ## What is read, skipped and counted
//! Frames are checked against the `ardupilotmega` dialect (which includes
//! `common`): the CRC covers the header and payload plus the message's
//! CRC_EXTRA byte. A frame whose CRC matches is a [`TlogRecord`], counted
//! per message name in [`TlogStats::by_name`]; its payload is decoded into
//! [`TlogRecord::message`] (`None`, counted in
//! [`TlogStats::undecodable`], if the payload holds e.g. an unknown enum
//! value). Nothing else in the input is fatal, and nothing panics:
//! - a frame whose message id the dialect does not know cannot be
//!   CRC-checked (there is no CRC_EXTRA for it): it is skipped and counted
//!   per id in [`TlogStats::unknown_ids`] ("unknown message id N"), or handed
//!   out with `name: None` under [`TlogReader::keep_unknown`];
//! - a frame of a known id with a wrong CRC is skipped and counted in
//!   [`TlogStats::bad_crc`] (per id in [`TlogStats::bad_crc_ids`]: many
//!   under one id rather means a dialect that differs from ours);
//! - bytes that are not part of a record are counted in
//!   [`TlogStats::garbage_bytes`];
//! - a last record cut short is counted in
//!   [`TlogStats::truncated_tail_bytes`].
//!
//! Every input byte lands in exactly one of record bytes, skipped-frame
//! bytes, garbage and truncated tail ([`TlogStats::bytes`] is their sum).
//!
//! ## Resynchronisation
//! Let `L` be the median timestamp of the last three records read (of the
//! last one while there are fewer; none at the start; after a time jump,
//! see 3., counting starts again). A timestamp `t` is *in the window* if
//! there is no `L` yet, or `L - 60 s <= t <= L + 1 h` ([`WINDOW_BACK_US`],
//! [`WINDOW_FORWARD_US`]). The median keeps one record whose timestamp was
//! damaged but still fell in the window from dragging the window along.
//! At each position the reader looks at `timestamp + frame`:
//! 1. magic `0xFE`/`0xFD`, allowed flags, the whole frame present, `t` in
//!    the window and a good CRC: a record, taken at once - unless what
//!    follows is not plausibly a record start (see 2.) and a record with a
//!    good CRC starts inside this one (the 16-bit CRC of damaged bytes
//!    matches by chance one time in 65536);
//! 2. the same but a bad CRC or an unknown id: taken as a damaged or
//!    unknown frame (skipped whole, counted) only if what follows it is
//!    *plausibly a record start* - the end of the input, or a timestamp in
//!    the window of `t` followed by a magic byte and allowed flags - and no
//!    record as in 1. starts inside it (a damaged length byte can land on
//!    a later record boundary by chance);
//! 3. `t` outside the window but a good CRC (a clock step on the recorder,
//!    or a log made of appended sessions): taken, and counted in
//!    [`TlogStats::time_jumps`], only if the next record is also one with a
//!    good CRC and a timestamp in the window of `t` (or the input ends);
//! 4. anything else is garbage: the reader moves on to the next position
//!    that has a magic byte 8 bytes further on, counting the bytes passed.
//!
//! At the end of the input, an incomplete record that starts plausibly (a
//! timestamp, or the start of one, in the window, then a magic byte) and is
//! followed by no complete frame with a good CRC is the truncated tail.
//!
//! So a flipped byte costs the one record it hits: counted as a bad-CRC
//! frame, as garbage, or as an unknown id when it hits the message id (a
//! flip in the low timestamp bytes, which no CRC covers, goes unnoticed).
//! Inserted garbage costs nothing but the garbage, and a cut costs the
//! record it cuts. An unknown-id frame right before garbage is itself taken
//! for garbage: nothing vouches for its length.

use mavlink::consts;
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MavHeader, MavlinkVersion, Message};
use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::io::{Read, Write};
use std::path::Path;

/// Bytes of the timestamp before each frame.
pub const TIMESTAMP_LEN: usize = 8;

/// The longest record: timestamp and the longest (signed, 32-bit sysid)
/// MAVLink 2 frame.
pub const MAX_RECORD_LEN: usize = TIMESTAMP_LEN + consts::MAX_FRAME_SIZE;

/// How far (us) a timestamp may go back from `L` (about the last record's
/// time, see the module docs) and still be in the window.
pub const WINDOW_BACK_US: u64 = 60 * 1_000_000;

/// How far (us) a timestamp may go forward from `L` (about the last
/// record's time, see the module docs) and still be in the window.
pub const WINDOW_FORWARD_US: u64 = 3600 * 1_000_000;

/// Size of the reader's buffer; it must hold two longest records.
const BUF_LEN: usize = 64 * 1024;

/// Why a tlog could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum TlogError {
    /// The file could not be opened.
    #[error("{path}")]
    Open {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// Reading or writing failed.
    #[error("tlog I/O: {0}")]
    Io(#[from] std::io::Error),
    /// Bytes given to the writer are not one whole MAVLink frame.
    #[error("not one whole MAVLink frame: {0}")]
    BadFrame(String),
    /// A message could not be serialised.
    #[error("cannot serialise {name}: {reason}")]
    Encode {
        /// The message name.
        name: &'static str,
        /// What the serialiser said.
        reason: String,
    },
    /// Frames to insert were not in time order.
    #[error("frames to insert go back in time ({time_us} us after {last_us} us)")]
    Unordered {
        /// The offending timestamp.
        time_us: u64,
        /// The one before it.
        last_us: u64,
    },
}

/// One record of a tlog: a timestamp and a MAVLink frame.
#[derive(Debug, Clone, PartialEq)]
pub struct TlogRecord {
    /// The recorder's timestamp, microseconds of UNIX time.
    pub time_us: u64,
    /// Byte offset of the record (its timestamp) in the input.
    pub offset: u64,
    /// Sender and sequence number.
    pub header: MavHeader,
    /// MAVLink 1 or 2.
    pub version: MavlinkVersion,
    /// Message id.
    pub msg_id: u32,
    /// Message name; `None` for an id the dialect does not know (only
    /// handed out under [`TlogReader::keep_unknown`]; its CRC is unchecked).
    pub name: Option<&'static str>,
    /// A MAVLink 2 frame with a signature (not verified: no key).
    pub signed: bool,
    /// The frame bytes, magic to CRC (and signature).
    pub raw: Vec<u8>,
    /// The decoded message; `None` for an unknown id or a payload that
    /// does not decode.
    pub message: Option<MavMessage>,
}

/// What a reader has read and skipped so far.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TlogStats {
    /// Records with a good CRC (frames of unknown ids are never counted
    /// here, even when handed out).
    pub records: u64,
    /// Those per message name.
    pub by_name: BTreeMap<&'static str, u64>,
    /// Records that are MAVLink 1 frames.
    pub v1_records: u64,
    /// Records that are signed MAVLink 2 frames.
    pub signed_records: u64,
    /// Records whose payload did not decode (kept, with `message: None`).
    pub undecodable: u64,
    /// Frames of message ids the dialect does not know, per id.
    pub unknown_ids: BTreeMap<u32, u64>,
    /// Frames of known ids with a bad CRC, skipped.
    pub bad_crc: u64,
    /// Those per message id.
    pub bad_crc_ids: BTreeMap<u32, u64>,
    /// Bytes that belong to no record, skipped.
    pub garbage_bytes: u64,
    /// Bytes of an incomplete last record.
    pub truncated_tail_bytes: u64,
    /// Records taken although their timestamp was outside the window.
    pub time_jumps: u64,
    /// Bytes of records handed out (timestamps included; unknown-id
    /// frames too under [`TlogReader::keep_unknown`]).
    pub record_bytes: u64,
    /// Bytes of skipped bad-CRC frames (timestamps included), and of
    /// unknown-id frames unless handed out.
    pub skipped_frame_bytes: u64,
    /// All bytes consumed: the sum of the four byte counts above.
    pub bytes: u64,
    /// Timestamp of the first record.
    pub first_time_us: Option<u64>,
    /// Timestamp of the last record.
    pub last_time_us: Option<u64>,
}

impl TlogStats {
    /// Frames of unknown message ids, all ids together.
    pub fn unknown_frames(&self) -> u64 {
        self.unknown_ids.values().sum()
    }

    /// Count of records of message `name`.
    pub fn count(&self, name: &str) -> u64 {
        self.by_name.get(name).copied().unwrap_or(0)
    }

    /// Nothing was skipped: no unknown ids, bad CRCs, garbage or tail.
    pub fn is_clean(&self) -> bool {
        self.unknown_ids.is_empty()
            && self.bad_crc == 0
            && self.garbage_bytes == 0
            && self.truncated_tail_bytes == 0
    }

    /// One line per kind of thing skipped, e.g. `unknown message id 12345:
    /// 3 frames`; empty when [`is_clean`](Self::is_clean).
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        for (id, n) in &self.unknown_ids {
            out.push(format!("unknown message id {id}: {n} frames skipped"));
        }
        for (id, n) in &self.bad_crc_ids {
            out.push(format!("message id {id}: {n} frames with a bad CRC skipped"));
        }
        if self.garbage_bytes > 0 {
            out.push(format!("{} garbage bytes skipped", self.garbage_bytes));
        }
        if self.truncated_tail_bytes > 0 {
            out.push(format!(
                "truncated last record ({} bytes)",
                self.truncated_tail_bytes
            ));
        }
        out
    }
}

impl fmt::Display for TlogStats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} records", self.records)?;
        if self.v1_records > 0 {
            write!(f, " ({} MAVLink 1)", self.v1_records)?;
        }
        if self.signed_records > 0 {
            write!(f, " ({} signed)", self.signed_records)?;
        }
        if self.undecodable > 0 {
            write!(f, ", {} not decodable", self.undecodable)?;
        }
        if self.time_jumps > 0 {
            write!(f, ", {} time jumps", self.time_jumps)?;
        }
        for p in self.problems() {
            write!(f, "; {p}")?;
        }
        Ok(())
    }
}

/// Where the parts of a frame are, from its first bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Layout {
    version: MavlinkVersion,
    /// Header bytes after the magic (5, 9 or 12).
    header_len: usize,
    payload_len: usize,
    signed: bool,
    sysid32: bool,
    /// The whole frame.
    total: usize,
}

impl Layout {
    fn crc_offset(&self) -> usize {
        1 + self.header_len + self.payload_len
    }
}

/// Why the first bytes are not the start of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum NotFrame {
    /// Not enough bytes to tell.
    Short,
    /// No magic byte, or incompat flags we cannot read.
    Invalid,
}

fn is_magic(b: u8) -> bool {
    b == mavlink::MAV_STX || b == mavlink::MAV_STX_V2
}

fn layout(frame: &[u8]) -> Result<Layout, NotFrame> {
    let magic = *frame.first().ok_or(NotFrame::Short)?;
    let payload_len = usize::from(*frame.get(consts::PAYLOAD_LEN_OFFSET).ok_or(NotFrame::Short)?);
    if magic == mavlink::MAV_STX {
        let header_len = consts::v1::HEADER_SIZE;
        return Ok(Layout {
            version: MavlinkVersion::V1,
            header_len,
            payload_len,
            signed: false,
            sysid32: false,
            total: 1 + header_len + payload_len + consts::CHECKSUM_SIZE,
        });
    }
    if magic != mavlink::MAV_STX_V2 {
        return Err(NotFrame::Invalid);
    }
    let flags = *frame
        .get(consts::v2::INCOMPAT_FLAGS_OFFSET)
        .ok_or(NotFrame::Short)?;
    if flags & !consts::v2::SUPPORTED_IFLAGS != 0 {
        return Err(NotFrame::Invalid);
    }
    let signed = flags & consts::v2::IFLAG_SIGNED != 0;
    let sysid32 = flags & consts::v2::IFLAG_SYSID32 != 0;
    let header_len = consts::v2::MIN_HEADER_SIZE
        + if sysid32 {
            consts::v2::SYSID32_EXTRA_HEADER_SIZE
        } else {
            0
        };
    let sig = if signed { consts::v2::SIGNATURE_SIZE } else { 0 };
    Ok(Layout {
        version: MavlinkVersion::V2,
        header_len,
        payload_len,
        signed,
        sysid32,
        total: 1 + header_len + payload_len + consts::CHECKSUM_SIZE + sig,
    })
}

/// Header fields of a whole frame (`frame.len() >= l.total`).
fn header_of(frame: &[u8], l: &Layout) -> (MavHeader, u32) {
    match l.version {
        MavlinkVersion::V1 => (
            MavHeader {
                sequence: frame[2],
                system_id: u32::from(frame[3]),
                component_id: frame[4],
            },
            u32::from(frame[5]),
        ),
        MavlinkVersion::V2 => {
            // After len, incompat, compat: seq, sysid (1 or 4), compid, msgid (3).
            let (system_id, rest) = if l.sysid32 {
                (u32::from_le_bytes([frame[5], frame[6], frame[7], frame[8]]), 9)
            } else {
                (u32::from(frame[5]), 6)
            };
            let header = MavHeader {
                sequence: frame[4],
                system_id,
                component_id: frame[rest],
            };
            let id = u32::from_le_bytes([frame[rest + 1], frame[rest + 2], frame[rest + 3], 0]);
            (header, id)
        }
    }
}

fn payload_of<'a>(frame: &'a [u8], l: &Layout) -> &'a [u8] {
    &frame[1 + l.header_len..l.crc_offset()]
}

fn crc_ok(frame: &[u8], l: &Layout, extra: u8) -> bool {
    let at = l.crc_offset();
    let want = u16::from_le_bytes([frame[at], frame[at + 1]]);
    mavlink::calculate_crc(&frame[1..at], extra) == want
}

/// Length of the frame that starts `bytes` (magic first), from its first
/// three bytes; `None` if they are not the start of a frame we can read.
pub fn frame_len(bytes: &[u8]) -> Option<usize> {
    layout(bytes).ok().map(|l| l.total)
}

/// The message ids of the dialect seen so far: CRC_EXTRA and name.
#[derive(Debug, Default)]
struct Dialect {
    known: HashMap<u32, (u8, &'static str)>,
}

impl Dialect {
    fn lookup(&mut self, id: u32) -> Option<(u8, &'static str)> {
        if let Some(k) = self.known.get(&id) {
            return Some(*k);
        }
        // Only known ids are cached, so garbage cannot grow the map.
        let m = MavMessage::default_message_from_id(id)?;
        let k = (MavMessage::extra_crc(id), m.message_name());
        self.known.insert(id, k);
        Some(k)
    }
}

fn be_u64(b: &[u8]) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[..8]);
    u64::from_be_bytes(a)
}

/// The last (up to) three record timestamps. The window is centred on
/// their median, so that one record with a damaged timestamp that still
/// fell in the window does not move it.
#[derive(Debug, Clone, Copy, Default)]
struct Clock {
    /// Oldest first.
    t: [u64; 3],
    n: usize,
}

impl Clock {
    /// `L`: the median of the last three, the last while fewer.
    fn reference(&self) -> Option<u64> {
        match self.n {
            0 => None,
            1 | 2 => Some(self.t[self.n - 1]),
            _ => {
                let mut s = self.t;
                s.sort_unstable();
                Some(s[1])
            }
        }
    }

    fn push(&mut self, t: u64) {
        if self.n < 3 {
            self.t[self.n] = t;
            self.n += 1;
        } else {
            self.t = [self.t[1], self.t[2], t];
        }
    }

    /// After a time jump: only the new time counts.
    fn reset(&mut self, t: u64) {
        *self = Self { t: [t, 0, 0], n: 1 };
    }
}

fn in_window(t: u64, last: Option<u64>) -> bool {
    match last {
        None => true,
        Some(l) => (l.saturating_sub(WINDOW_BACK_US)..=l.saturating_add(WINDOW_FORWARD_US)).contains(&t),
    }
}

/// Could the big-endian `prefix` (fewer than 8 bytes) begin a timestamp
/// in the window?
fn prefix_in_window(prefix: &[u8], last: Option<u64>) -> bool {
    let Some(l) = last else { return true };
    if prefix.is_empty() {
        return true;
    }
    let free_bits = 8 * (TIMESTAMP_LEN - prefix.len()) as u32;
    let p = prefix.iter().fold(0u64, |a, &b| (a << 8) | u64::from(b));
    let lo_t = p << free_bits;
    let hi_t = lo_t | ((1u64 << free_bits) - 1);
    lo_t <= l.saturating_add(WINDOW_FORWARD_US) && hi_t >= l.saturating_sub(WINDOW_BACK_US)
}

/// Do `bytes` plausibly start a record, relative to `last`? Short input
/// counts only at the end of the stream.
fn start_plausible(bytes: &[u8], last: Option<u64>, eof: bool) -> bool {
    if bytes.len() < TIMESTAMP_LEN {
        return eof && prefix_in_window(bytes, last);
    }
    if !in_window(be_u64(bytes), last) {
        return false;
    }
    match layout(&bytes[TIMESTAMP_LEN..]) {
        Ok(_) => true,
        Err(NotFrame::Short) => eof,
        Err(NotFrame::Invalid) => false,
    }
}

/// A whole `timestamp + frame` at the start of some bytes.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    time_us: u64,
    layout: Layout,
    header: MavHeader,
    msg_id: u32,
    name: Option<&'static str>,
    crc_ok: bool,
}

impl Candidate {
    fn len(&self) -> usize {
        TIMESTAMP_LEN + self.layout.total
    }
}

fn candidate(bytes: &[u8], dialect: &mut Dialect) -> Result<Candidate, NotFrame> {
    if bytes.len() <= TIMESTAMP_LEN {
        return Err(NotFrame::Short);
    }
    let frame = &bytes[TIMESTAMP_LEN..];
    let l = layout(frame)?;
    if frame.len() < l.total {
        return Err(NotFrame::Short);
    }
    let (header, msg_id) = header_of(frame, &l);
    let known = dialect.lookup(msg_id);
    Ok(Candidate {
        time_us: be_u64(bytes),
        layout: l,
        header,
        msg_id,
        name: known.map(|k| k.1),
        crc_ok: known.is_some_and(|k| crc_ok(frame, &l, k.0)),
    })
}

/// What to do with the bytes at the reader's position.
#[derive(Debug)]
enum Verdict {
    /// A record (`jump`: its timestamp was outside the window).
    Record(Candidate, bool),
    /// A whole frame of an unknown id, or of a known id with a bad CRC.
    Skip(Candidate),
    /// That many bytes of garbage.
    Garbage(usize),
    /// The rest is an incomplete last record.
    Truncated,
}

/// From `b[1..]` on, how many bytes to the next position with a magic byte
/// 8 bytes on (or to the last 8 bytes, which cannot be judged yet).
fn to_next_magic(b: &[u8]) -> usize {
    let found = b
        .iter()
        .enumerate()
        .skip(TIMESTAMP_LEN + 1)
        .find(|(_, &x)| is_magic(x))
        .map(|(i, _)| i - TIMESTAMP_LEN);
    found
        .unwrap_or_else(|| b.len().saturating_sub(TIMESTAMP_LEN))
        .max(1)
}

/// Does a complete record with a good CRC and a timestamp in the window
/// start at some `b[k..]`, `from <= k < to`?
fn good_record_in(b: &[u8], from: usize, to: usize, last: Option<u64>, dialect: &mut Dialect) -> bool {
    (from..to.min(b.len())).any(|k| {
        b.get(k + TIMESTAMP_LEN).is_some_and(|&m| is_magic(m))
            && candidate(&b[k..], dialect).is_ok_and(|c| c.crc_ok && in_window(c.time_us, last))
    })
}

/// Judge the bytes at the position. Unless `eof`, `b` holds at least two
/// longest records.
fn judge(b: &[u8], eof: bool, last: Option<u64>, dialect: &mut Dialect) -> Verdict {
    match candidate(b, dialect) {
        Err(NotFrame::Short) => {
            // Only at the end of the stream. A complete frame with a good
            // CRC further on, whatever its time, means this is not the last
            // record but garbage before it.
            if !good_record_in(b, 1, b.len(), None, dialect) && start_plausible(b, last, true) {
                Verdict::Truncated
            } else {
                Verdict::Garbage(1)
            }
        }
        Err(NotFrame::Invalid) => Verdict::Garbage(to_next_magic(b)),
        Ok(c) => {
            let rest = &b[c.len()..];
            if in_window(c.time_us, last) {
                // The frame's length is trusted if it leads to a plausible
                // record start, or if it swallows no good record. (A 16-bit
                // CRC also matches damaged bytes, one time in 65536.)
                let leads_on = start_plausible(rest, Some(c.time_us), eof);
                if c.crc_ok && (leads_on || !good_record_in(b, 1, c.len(), last, dialect)) {
                    return Verdict::Record(c, false);
                }
                // Bad CRC or unknown id: both are needed.
                if !c.crc_ok && leads_on && !good_record_in(b, 1, c.len(), last, dialect) {
                    return Verdict::Skip(c);
                }
            } else if c.crc_ok {
                let confirmed = if rest.is_empty() {
                    eof
                } else {
                    candidate(rest, dialect).is_ok_and(|n| n.crc_ok && in_window(n.time_us, Some(c.time_us)))
                };
                if confirmed {
                    return Verdict::Record(c, true);
                }
            }
            Verdict::Garbage(to_next_magic(b))
        }
    }
}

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

/// Check that `frame` is exactly one MAVLink frame (framing only: the CRC
/// is not checked, so frames of other dialects can be written too).
pub fn check_frame(frame: &[u8]) -> Result<(), TlogError> {
    match layout(frame) {
        Ok(l) if l.total == frame.len() => Ok(()),
        Ok(l) => Err(TlogError::BadFrame(format!(
            "{} bytes, but its header makes it {}",
            frame.len(),
            l.total
        ))),
        Err(NotFrame::Short) => Err(TlogError::BadFrame(format!("only {} bytes", frame.len()))),
        Err(NotFrame::Invalid) => Err(TlogError::BadFrame(
            "no 0xFE/0xFD magic, or MAVLink 2 incompat flags this reader cannot read".into(),
        )),
    }
}

/// Serialise a message as a MAVLink 2 frame (payload trailing zeros
/// trimmed, unsigned), with the `mavlink` crate's serialiser.
pub fn encode_v2(header: MavHeader, message: &MavMessage) -> Result<Vec<u8>, TlogError> {
    let mut out = Vec::with_capacity(consts::MAX_FRAME_SIZE);
    mavlink::write_versioned_msg(&mut out, MavlinkVersion::V2, header, message).map_err(|e| {
        TlogError::Encode {
            name: message.message_name(),
            reason: e.to_string(),
        }
    })?;
    Ok(out)
}

/// Writes tlog records.
pub struct TlogWriter<W: Write> {
    out: W,
    records: u64,
}

impl<W: Write> TlogWriter<W> {
    /// A writer to `out` (a tlog has no header).
    pub fn new(out: W) -> Self {
        Self { out, records: 0 }
    }

    /// Write one record: the timestamp, then `frame` (one whole MAVLink
    /// frame, see [`check_frame`]).
    pub fn write_frame(&mut self, time_us: u64, frame: &[u8]) -> Result<(), TlogError> {
        check_frame(frame)?;
        self.out.write_all(&time_us.to_be_bytes())?;
        self.out.write_all(frame)?;
        self.records += 1;
        Ok(())
    }

    /// Write a record read from a tlog, unchanged.
    pub fn write_record(&mut self, record: &TlogRecord) -> Result<(), TlogError> {
        self.write_frame(record.time_us, &record.raw)
    }

    /// Serialise `message` from `header` as MAVLink 2 and write it.
    pub fn write_message(
        &mut self,
        time_us: u64,
        header: MavHeader,
        message: &MavMessage,
    ) -> Result<(), TlogError> {
        let frame = encode_v2(header, message)?;
        self.write_frame(time_us, &frame)
    }

    /// Records written.
    pub fn records(&self) -> u64 {
        self.records
    }

    /// Flush.
    pub fn flush(&mut self) -> Result<(), TlogError> {
        Ok(self.out.flush()?)
    }

    /// The inner writer.
    pub fn into_inner(self) -> W {
        self.out
    }
}

/// What [`insert_frames`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct MergeStats {
    /// Records copied from the log (unknown-id frames included).
    pub copied: u64,
    /// Frames inserted.
    pub inserted: u64,
    /// The log reader's statistics (what was dropped).
    pub log: TlogStats,
}

/// Copy the tlog `log` to `out`, inserting `frames` (`(time_us, frame)`, in
/// non-decreasing time order) at their timestamps: a merge of two
/// time-ordered streams, an inserted frame going after the log's records
/// of the same time.
///
/// Records with a good CRC and frames of unknown message ids are copied
/// byte for byte; bad-CRC frames, garbage and a truncated tail are dropped
/// (counted in [`MergeStats::log`]).
pub fn insert_frames<R, W, I>(log: R, frames: I, out: W) -> Result<MergeStats, TlogError>
where
    R: Read,
    W: Write,
    I: IntoIterator<Item = (u64, Vec<u8>)>,
{
    let mut reader = TlogReader::new(log).keep_unknown(true);
    let mut writer = TlogWriter::new(out);
    let mut frames = frames.into_iter().peekable();
    let mut last_insert: Option<u64> = None;
    let mut stats = MergeStats::default();
    let mut insert = |writer: &mut TlogWriter<W>, (t, frame): (u64, Vec<u8>)| -> Result<(), TlogError> {
        if let Some(last_us) = last_insert.filter(|&l| t < l) {
            return Err(TlogError::Unordered { time_us: t, last_us });
        }
        last_insert = Some(t);
        writer.write_frame(t, &frame)
    };
    while let Some(rec) = reader.next_record()? {
        while let Some(f) = frames.next_if(|f| f.0 < rec.time_us) {
            insert(&mut writer, f)?;
            stats.inserted += 1;
        }
        writer.write_record(&rec)?;
        stats.copied += 1;
    }
    for f in frames {
        insert(&mut writer, f)?;
        stats.inserted += 1;
    }
    writer.flush()?;
    stats.log = reader.into_stats();
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::{HEARTBEAT_DATA, WIND_COV_DATA};
    use mavlink::MessageData;
    use proptest::prelude::*;

    fn hdr(seq: u8) -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: seq,
        }
    }

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())
    }

    fn wind_cov(t: u64) -> MavMessage {
        MavMessage::WIND_COV(WIND_COV_DATA {
            time_usec: t,
            wind_x: 1.5,
            wind_y: -2.0,
            ..Default::default()
        })
    }

    /// A MAVLink 2 frame built by hand: any id, flags, CRC extra.
    fn v2_frame(id: u32, flags: u8, payload: &[u8], extra: u8) -> Vec<u8> {
        let mut f = vec![0xFD, payload.len() as u8, flags, 0, 7, 42, 200];
        f.extend_from_slice(&id.to_le_bytes()[..3]);
        f.extend_from_slice(payload);
        let crc = mavlink::calculate_crc(&f[1..], extra);
        f.extend_from_slice(&crc.to_le_bytes());
        if flags & 1 != 0 {
            f.extend_from_slice(&[9u8; 13]);
        }
        f
    }

    fn log_of(frames: &[(u64, Vec<u8>)]) -> Vec<u8> {
        let mut w = TlogWriter::new(Vec::new());
        for (t, f) in frames {
            w.write_frame(*t, f).unwrap();
        }
        w.into_inner()
    }

    const T0: u64 = 1_700_000_000_000_000;

    #[test]
    fn layouts() {
        let v2 = encode_v2(hdr(0), &heartbeat()).unwrap();
        assert_eq!(frame_len(&v2), Some(v2.len()));
        let mut v1 = Vec::new();
        mavlink::write_versioned_msg(&mut v1, MavlinkVersion::V1, hdr(0), &heartbeat()).unwrap();
        assert_eq!(v1.len(), 8 + 9);
        assert_eq!(frame_len(&v1), Some(v1.len()));
        assert_eq!(frame_len(&[0xFD, 3, 0x04]), None, "unknown incompat flag");
        assert_eq!(frame_len(&[0xFD, 3]), None, "too short to tell");
        assert_eq!(frame_len(&[0x55, 3, 0]), None);
        let signed = v2_frame(0, 1, &[0; 9], 50);
        assert_eq!(frame_len(&signed), Some(12 + 9 + 13));
        assert!(check_frame(&signed).is_ok());
        assert!(check_frame(&signed[..20]).is_err());
    }

    #[test]
    fn window() {
        assert!(in_window(5, None));
        assert!(in_window(T0 - WINDOW_BACK_US, Some(T0)));
        assert!(!in_window(T0 - WINDOW_BACK_US - 1, Some(T0)));
        assert!(in_window(T0 + WINDOW_FORWARD_US, Some(T0)));
        assert!(!in_window(T0 + WINDOW_FORWARD_US + 1, Some(T0)));
        let be = T0.to_be_bytes();
        for n in 0..8 {
            assert!(prefix_in_window(&be[..n], Some(T0)), "{n}");
        }
        assert!(!prefix_in_window(&[0xFF], Some(T0)));
        assert!(!prefix_in_window(&[0, 0, 0], Some(T0)));
        assert!(prefix_in_window(&[0xFF], None));
    }

    #[test]
    fn reads_v1_v2_signed_and_undecodable() {
        let mut v1 = Vec::new();
        mavlink::write_versioned_msg(&mut v1, MavlinkVersion::V1, hdr(3), &heartbeat()).unwrap();
        let signed = v2_frame(0, 1, &[0; 9], HEARTBEAT_DATA::EXTRA_CRC);
        // HEARTBEAT with type 200, which MavType does not have.
        let bad_enum = v2_frame(0, 0, &[0, 0, 0, 0, 200, 0, 0, 0, 3], HEARTBEAT_DATA::EXTRA_CRC);
        let v2 = encode_v2(hdr(4), &wind_cov(9)).unwrap();
        let bytes = log_of(&[
            (T0, v1.clone()),
            (T0 + 1, signed.clone()),
            (T0 + 2, bad_enum),
            (T0 + 3, v2),
        ]);
        let (recs, s) = read_slice(&bytes);
        assert_eq!(recs.len(), 4);
        assert_eq!(recs[0].version, MavlinkVersion::V1);
        assert_eq!(recs[0].header, hdr(3));
        assert_eq!(recs[0].raw, v1);
        assert!(recs[1].signed);
        assert_eq!(recs[1].raw, signed);
        assert_eq!(recs[1].header.system_id, 42);
        assert_eq!(recs[2].name, Some("HEARTBEAT"));
        assert!(recs[2].message.is_none());
        assert_eq!(recs[3].message, Some(wind_cov(9)));
        assert_eq!(recs[3].offset, (3 * 8 + v1.len() + signed.len() + 21) as u64);
        assert_eq!(s.records, 4);
        assert_eq!(s.v1_records, 1);
        assert_eq!(s.signed_records, 1);
        assert_eq!(s.undecodable, 1);
        assert_eq!(s.count("HEARTBEAT"), 3);
        assert!(s.is_clean());
        assert_eq!(s.bytes, bytes.len() as u64);
        assert_eq!((s.first_time_us, s.last_time_us), (Some(T0), Some(T0 + 3)));
    }

    #[test]
    fn sysid32_round_trip() {
        let h = MavHeader {
            system_id: 70_000,
            component_id: 5,
            sequence: 1,
        };
        let f = encode_v2(h, &heartbeat()).unwrap();
        let (recs, s) = read_slice(&log_of(&[(T0, f)]));
        assert!(s.is_clean());
        assert_eq!(recs[0].header, h);
        assert_eq!(recs[0].message, Some(heartbeat()));
    }

    #[test]
    fn unknown_ids_are_counted_and_skipped() {
        let hb = encode_v2(hdr(0), &heartbeat()).unwrap();
        let unknown = v2_frame(12345, 0, &[1, 2, 3], 0);
        assert!(MavMessage::default_message_from_id(12345).is_none());
        let frames = [
            (T0, hb.clone()),
            (T0 + 1, unknown.clone()),
            (T0 + 2, unknown.clone()),
            (T0 + 3, hb.clone()),
            (T0 + 4, unknown.clone()),
        ];
        let bytes = log_of(&frames);
        let (recs, s) = read_slice(&bytes);
        assert_eq!(recs.len(), 2);
        assert_eq!(s.unknown_ids, BTreeMap::from([(12345, 3)]));
        assert_eq!(
            s.problems(),
            vec!["unknown message id 12345: 3 frames skipped".to_string()]
        );
        assert_eq!(s.garbage_bytes, 0);
        assert_eq!(s.skipped_frame_bytes, 3 * (8 + unknown.len() as u64));
        // Handed out on request.
        let mut r = TlogReader::new(&bytes[..]).keep_unknown(true);
        let all: Vec<_> = r.by_ref().map(Result::unwrap).collect();
        assert_eq!(all.len(), 5);
        assert_eq!(all[1].name, None);
        assert_eq!(all[1].msg_id, 12345);
        assert_eq!(all[1].raw, unknown);
        assert_eq!(r.stats().records, 2);
        assert_eq!(r.stats().record_bytes, bytes.len() as u64);
    }

    #[test]
    fn unknown_id_without_a_plausible_follower_is_garbage() {
        let hb = encode_v2(hdr(0), &heartbeat()).unwrap();
        let unknown = v2_frame(12345, 0, &[1, 2, 3], 0);
        let mut bytes = log_of(&[(T0, hb.clone()), (T0 + 1, unknown.clone())]);
        bytes.extend_from_slice(b"noise!!!!!!");
        bytes.extend(log_of(&[(T0 + 2, hb)]));
        let (recs, s) = read_slice(&bytes);
        assert_eq!(recs.len(), 2);
        assert!(s.unknown_ids.is_empty());
        assert_eq!(s.garbage_bytes, 8 + unknown.len() as u64 + 11);
    }

    #[test]
    fn bad_crc_then_truncated_tail() {
        let a = encode_v2(hdr(0), &wind_cov(1)).unwrap();
        let mut b = a.clone();
        b[14] ^= 0x40;
        let bytes = log_of(&[
            (T0, a.clone()),
            (T0 + 1, b),
            (T0 + 2, a.clone()),
            (T0 + 3, a.clone()),
        ]);
        let cut = bytes.len() - 5;
        let (recs, s) = read_slice(&bytes[..cut]);
        assert_eq!(recs.len(), 2);
        assert_eq!(s.bad_crc, 1);
        assert_eq!(s.bad_crc_ids, BTreeMap::from([(231, 1)]));
        assert_eq!(s.truncated_tail_bytes, (8 + a.len() - 5) as u64);
        assert_eq!(s.bytes, cut as u64);
        // Cut inside the timestamp, too.
        let (recs, s) = read_slice(&bytes[..bytes.len() - a.len() - 3]);
        assert_eq!(recs.len(), 2);
        assert_eq!(s.truncated_tail_bytes, 5);
    }

    #[test]
    fn damaged_length_landing_on_a_record_boundary() {
        // Found by the flips proptest: a WIND_COV's length 16 ^ 0x41 = 81
        // makes it span exactly the two records after it.
        let w = |t| encode_v2(hdr(0), &wind_cov(t)).unwrap();
        let frames = [
            (T0, w(1)),
            (T0 + 1, w(2)),
            (T0 + 2, heartbeat_frame()),
            (T0 + 3, w(4)),
        ];
        assert_eq!(
            (frames[0].1.len(), frames[1].1.len(), frames[2].1.len()),
            (28, 28, 21)
        );
        let mut bytes = log_of(&frames);
        bytes[8 + 1] ^= 0x41;
        assert_eq!(8 + 12 + (16 ^ 0x41), 36 + 36 + 29);
        let (recs, s) = read_slice(&bytes);
        assert_eq!(
            recs.iter().map(|r| r.time_us).collect::<Vec<_>>(),
            [T0 + 1, T0 + 2, T0 + 3]
        );
        assert_eq!((s.bad_crc, s.garbage_bytes), (0, 36));
    }

    fn heartbeat_frame() -> Vec<u8> {
        encode_v2(hdr(0), &heartbeat()).unwrap()
    }

    #[test]
    fn time_jump_is_followed() {
        let a = encode_v2(hdr(0), &heartbeat()).unwrap();
        let later = T0 + 10 * WINDOW_FORWARD_US;
        let bytes = log_of(&[
            (T0, a.clone()),
            (T0 + 1, a.clone()),
            (later, a.clone()),
            (later + 1, a.clone()),
            (3, a.clone()),
        ]);
        let (recs, s) = read_slice(&bytes);
        assert_eq!(recs.len(), 5);
        assert_eq!(s.time_jumps, 2);
        assert!(s.is_clean());
        // A lone record out of the window, between two in it (a flipped
        // high timestamp byte), is not confirmed by the next: garbage.
        let bytes = log_of(&[(T0, a.clone()), (later, a.clone()), (T0 + 2, a.clone())]);
        let (recs, s) = read_slice(&bytes);
        assert_eq!(recs.len(), 2);
        assert_eq!(s.time_jumps, 0);
        assert_eq!(s.garbage_bytes, 8 + a.len() as u64);
    }

    #[test]
    fn garbage_at_start_and_between() {
        let a = encode_v2(hdr(0), &heartbeat()).unwrap();
        let mut bytes = vec![0xFD; 30];
        bytes.extend(log_of(&[(T0, a.clone())]));
        bytes.extend([0xFE, 0, 0, 0, 0, 0, 0, 0, 0, 0xFD, 0xFE, 1, 2]);
        bytes.extend(log_of(&[(T0 + 5, a.clone())]));
        let (recs, s) = read_slice(&bytes);
        assert_eq!(recs.len(), 2);
        assert_eq!(s.garbage_bytes, 30 + 13);
        assert_eq!(s.bytes, bytes.len() as u64);
    }

    #[test]
    fn writer_round_trip_and_merge() {
        let frames: Vec<(u64, Vec<u8>)> = (0..20u8)
            .map(|i| (T0 + 1000 * u64::from(i), encode_v2(hdr(i), &heartbeat()).unwrap()))
            .collect();
        let log = log_of(&frames);
        let (recs, _) = read_slice(&log);
        let mut w = TlogWriter::new(Vec::new());
        for r in &recs {
            w.write_record(r).unwrap();
        }
        assert_eq!(w.records(), 20);
        assert_eq!(w.into_inner(), log);
        // Insert at the start, between, on a tie, and after the end.
        let ins: Vec<(u64, Vec<u8>)> = [T0 - 1, T0 + 1500, T0 + 2000, T0 + 99_000]
            .iter()
            .map(|&t| (t, encode_v2(hdr(0), &wind_cov(t)).unwrap()))
            .collect();
        let mut out = Vec::new();
        let m = insert_frames(&log[..], ins.clone(), &mut out).unwrap();
        assert_eq!((m.copied, m.inserted), (20, 4));
        let (merged, s) = read_slice(&out);
        assert_eq!(s.records, 24);
        assert_eq!(s.count("WIND_COV"), 4);
        assert!(merged.windows(2).all(|p| p[0].time_us <= p[1].time_us));
        let names: Vec<_> = merged.iter().map(|r| r.name.unwrap()).collect();
        assert_eq!(names[0], "WIND_COV");
        assert_eq!(names[3], "WIND_COV", "T0+1500 after T0+1000");
        assert_eq!(
            &names[4..6],
            ["HEARTBEAT", "WIND_COV"],
            "tie: after the log's own"
        );
        assert_eq!(names[23], "WIND_COV");
        let back = insert_frames(
            &log[..],
            vec![(T0 + 5, ins[0].1.clone()), (T0, ins[0].1.clone())],
            Vec::new(),
        );
        assert!(matches!(back, Err(TlogError::Unordered { .. })));
        let bad = insert_frames(&log[..], vec![(T0, vec![0xFD, 1])], Vec::new());
        assert!(matches!(bad, Err(TlogError::BadFrame(_))));
    }

    #[test]
    fn merge_keeps_unknown_drops_garbage() {
        let hb = encode_v2(hdr(0), &heartbeat()).unwrap();
        let unknown = v2_frame(12345, 0, &[1, 2, 3], 0);
        let mut log = log_of(&[(T0, hb.clone()), (T0 + 1, unknown.clone())]);
        log.extend([1, 2, 3]);
        let clean = log_of(&[(T0 + 2, hb.clone())]);
        log.extend(&clean);
        let mut out = Vec::new();
        let m = insert_frames(&log[..], Vec::new(), &mut out).unwrap();
        assert_eq!(
            m.copied, 2,
            "the unknown frame is not confirmed: garbage follows it"
        );
        assert_eq!(m.log.garbage_bytes, 8 + unknown.len() as u64 + 3);
        let log = log_of(&[(T0, hb.clone()), (T0 + 1, unknown), (T0 + 2, hb)]);
        let mut out = Vec::new();
        let m = insert_frames(&log[..], Vec::new(), &mut out).unwrap();
        assert_eq!(m.copied, 3);
        assert_eq!(out, log);
    }

    #[test]
    fn reads_through_a_trickling_reader() {
        /// Hands out one byte per read.
        struct Trickle<'a>(&'a [u8]);
        impl Read for Trickle<'_> {
            fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
                if self.0.is_empty() || buf.is_empty() {
                    return Ok(0);
                }
                buf[0] = self.0[0];
                self.0 = &self.0[1..];
                Ok(1)
            }
        }
        let frames: Vec<(u64, Vec<u8>)> = (0..300u64)
            .map(|i| (T0 + i, encode_v2(hdr(i as u8), &wind_cov(i)).unwrap()))
            .collect();
        let log = log_of(&frames);
        let mut r = TlogReader::new(Trickle(&log));
        let n = r.by_ref().map(Result::unwrap).count();
        assert_eq!(n, 300);
        assert_eq!(r.stats(), &read_slice(&log).1);
    }

    fn accounted(s: &TlogStats) -> u64 {
        s.record_bytes + s.skipped_frame_bytes + s.garbage_bytes + s.truncated_tail_bytes
    }

    proptest! {
        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..4000)) {
            let (recs, s) = read_slice(&bytes);
            prop_assert_eq!(s.bytes, bytes.len() as u64);
            prop_assert_eq!(accounted(&s), bytes.len() as u64);
            prop_assert_eq!(recs.len() as u64, s.records);
        }

        #[test]
        fn magic_rich_bytes_never_panic(
            bytes in proptest::collection::vec(prop_oneof![Just(0xFDu8), Just(0xFEu8), Just(0u8), any::<u8>()], 0..3000),
            keep in any::<bool>(),
        ) {
            let mut r = TlogReader::new(&bytes[..]).keep_unknown(keep);
            while let Some(rec) = r.next_record().unwrap() {
                prop_assert!(rec.raw.len() <= consts::MAX_FRAME_SIZE);
            }
            prop_assert_eq!(accounted(r.stats()), bytes.len() as u64);
        }

        #[test]
        fn valid_records_survive_garbage_between(
            gaps in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..40), 1..12),
        ) {
            let mut bytes = Vec::new();
            for (i, g) in gaps.iter().enumerate() {
                let f = encode_v2(hdr(i as u8), &wind_cov(i as u64)).unwrap();
                bytes.extend(log_of(&[(T0 + i as u64, f)]));
                bytes.extend(g);
            }
            let (recs, s) = read_slice(&bytes);
            prop_assert_eq!(recs.len(), gaps.len());
            prop_assert_eq!(accounted(&s), bytes.len() as u64);
        }

        /// Random flips in a clean log. A record whose bytes were hit may
        /// be lost; so may a good record between two hit ones (which of two
        /// disagreeing timestamps is right cannot always be told). Every
        /// other record is read intact.
        #[test]
        fn flips_cost_only_the_records_they_hit(
            n in 2usize..40,
            flips in proptest::collection::vec((any::<prop::sample::Index>(), 1u8..=255), 1..6),
        ) {
            let frames: Vec<(u64, Vec<u8>)> = (0..n)
                .map(|i| {
                    let m = if i % 3 == 0 { heartbeat() } else { wind_cov(i as u64 * 7) };
                    (T0 + 20_000 * i as u64, encode_v2(hdr(i as u8), &m).unwrap())
                })
                .collect();
            let clean = log_of(&frames);
            let (orig, _) = read_slice(&clean);
            let mut bad = clean.clone();
            let mut hit = vec![false; n];
            for (at, x) in &flips {
                let o = at.index(bad.len());
                bad[o] ^= x;
                hit[orig.partition_point(|r| r.offset as usize <= o) - 1] = true;
            }
            let (got, s) = read_slice(&bad);
            prop_assert_eq!(accounted(&s), bad.len() as u64);
            prop_assert!(got.len() <= n);
            for (i, o) in orig.iter().enumerate() {
                let exposed = hit[i] || (i > 0 && hit[i - 1] && hit.get(i + 1).copied().unwrap_or(true));
                if !exposed {
                    let found = got.iter().any(|g| g.offset == o.offset && g.raw == o.raw);
                    prop_assert!(found, "record {} of {} lost; hit {:?}: {} flips {:?} offsets {:?} got {:?}", i, n, hit, s, flips.iter().map(|(a, x)| (a.index(bad.len()), *x)).collect::<Vec<_>>(), orig.iter().map(|r| r.offset).collect::<Vec<_>>(), got.iter().map(|r| r.offset).collect::<Vec<_>>());
                }
            }
        }
    }
}
