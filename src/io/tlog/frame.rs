//! MAVLink framing: where the parts of a frame are, its header fields and
//! its CRC; and the public checks and serialiser built on them.

use super::TlogError;
use mavlink::consts;
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MavHeader, MavlinkVersion, Message};

/// Where the parts of a frame are, from its first bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Layout {
    pub(super) version: MavlinkVersion,
    /// Header bytes after the magic (5, 9 or 12).
    header_len: usize,
    payload_len: usize,
    pub(super) signed: bool,
    sysid32: bool,
    /// The whole frame.
    pub(super) total: usize,
}

impl Layout {
    fn crc_offset(&self) -> usize {
        1 + self.header_len + self.payload_len
    }
}

/// Why the first bytes are not the start of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum NotFrame {
    /// Not enough bytes to tell.
    Short,
    /// No magic byte, or incompat flags we cannot read.
    Invalid,
}

pub(super) fn is_magic(b: u8) -> bool {
    b == mavlink::MAV_STX || b == mavlink::MAV_STX_V2
}

pub(super) fn layout(frame: &[u8]) -> Result<Layout, NotFrame> {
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
pub(super) fn header_of(frame: &[u8], l: &Layout) -> (MavHeader, u32) {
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

pub(super) fn payload_of<'a>(frame: &'a [u8], l: &Layout) -> &'a [u8] {
    &frame[1 + l.header_len..l.crc_offset()]
}

pub(super) fn crc_ok(frame: &[u8], l: &Layout, extra: u8) -> bool {
    let at = l.crc_offset();
    let want = u16::from_le_bytes([frame[at], frame[at + 1]]);
    mavlink::calculate_crc(&frame[1..at], extra) == want
}

/// Length of the frame that starts `bytes` (magic first), from its first
/// three bytes; `None` if they are not the start of a frame we can read.
pub fn frame_len(bytes: &[u8]) -> Option<usize> {
    layout(bytes).ok().map(|l| l.total)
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
