//! The reader's checks (see "Resynchronisation" in the module docs): the
//! window of plausible timestamps, what plausibly starts a record, and
//! the verdict on the bytes at the reader's position.

use super::frame::{crc_ok, header_of, is_magic, layout, Layout, NotFrame};
use super::{TIMESTAMP_LEN, WINDOW_BACK_US, WINDOW_FORWARD_US};
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MavHeader, Message};
use std::collections::HashMap;

/// The message ids of the dialect seen so far: CRC_EXTRA and name.
#[derive(Debug, Default)]
pub(super) struct Dialect {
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
pub(super) struct Clock {
    /// Oldest first.
    t: [u64; 3],
    n: usize,
}

impl Clock {
    /// `L`: the median of the last three, the last while fewer.
    pub(super) fn reference(&self) -> Option<u64> {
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

    pub(super) fn push(&mut self, t: u64) {
        if self.n < 3 {
            self.t[self.n] = t;
            self.n += 1;
        } else {
            self.t = [self.t[1], self.t[2], t];
        }
    }

    /// After a time jump: only the new time counts.
    pub(super) fn reset(&mut self, t: u64) {
        *self = Self { t: [t, 0, 0], n: 1 };
    }
}

pub(super) fn in_window(t: u64, last: Option<u64>) -> bool {
    match last {
        None => true,
        Some(l) => (l.saturating_sub(WINDOW_BACK_US)..=l.saturating_add(WINDOW_FORWARD_US)).contains(&t),
    }
}

/// Could the big-endian `prefix` (fewer than 8 bytes) begin a timestamp
/// in the window?
pub(super) fn prefix_in_window(prefix: &[u8], last: Option<u64>) -> bool {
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
pub(super) struct Candidate {
    pub(super) time_us: u64,
    pub(super) layout: Layout,
    pub(super) header: MavHeader,
    pub(super) msg_id: u32,
    pub(super) name: Option<&'static str>,
    pub(super) crc_ok: bool,
}

impl Candidate {
    pub(super) fn len(&self) -> usize {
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
pub(super) enum Verdict {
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
pub(super) fn judge(b: &[u8], eof: bool, last: Option<u64>, dialect: &mut Dialect) -> Verdict {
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
