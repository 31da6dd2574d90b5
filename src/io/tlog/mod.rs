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
//!
//! ## Where each part is
//! - this file: the record, the statistics and the errors;
//! - `frame`: MAVLink framing (layout, header, CRC), [`frame_len`],
//!   [`check_frame`], [`encode_v2`];
//! - `resync`: the checks above, judging the bytes at a position;
//! - `reader`: the streaming [`TlogReader`] and [`read_slice`];
//! - `writer`: [`TlogWriter`];
//! - `merge`: [`insert_frames`].

mod frame;
mod merge;
mod reader;
mod resync;
mod writer;

pub use frame::{check_frame, encode_v2, frame_len};
pub use merge::{insert_frames, MergeStats};
pub use reader::{read_slice, TlogReader};
pub use writer::TlogWriter;

use mavlink::consts;
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MavHeader, MavlinkVersion};
use std::collections::BTreeMap;
use std::fmt;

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

#[cfg(test)]
mod tests;
