//! MAVLink 2 message signing (`[link] signing_key_file`, `require_signed`).
//!
//! The key is 32 bytes, written in the file as 64 hex digits (whitespace
//! and a trailing newline allowed; the same secret a ground station or the
//! autopilot is given, e.g. ArduPilot's `SETUP_SIGNING` or pymavlink's
//! `setup_signing`). With a key:
//! - every frame we send is signed (MAVLink 2; the signature's timestamp is
//!   the spec's 10 us units since 2015, strictly increasing);
//! - a signed frame whose signature does not verify, or whose timestamp is
//!   not newer than the last from the same link, system and component (a
//!   replay), is dropped and counted;
//! - `require_signed = true` also drops unsigned frames and MAVLink 1.
//!
//! The frames are the engine's, already encoded: [`Signing::sign`] sets the
//! signed flag, recomputes the CRC (which covers the flags) and has the
//! `mavlink` crate's [`mavlink::SigningData`] fill in the signature.

use super::{parse_frames, raw_bytes, Msg, Raw};
use std::sync::atomic::{AtomicU64, Ordering};

/// Why a key cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum SigningError {
    /// The file.
    #[error("{path}")]
    Read {
        /// The file.
        path: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// Not 64 hex digits.
    #[error("{path}: a signing key is 32 bytes written as 64 hex digits ({why})")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        why: String,
    },
}

/// Parse a key: 64 hex digits, whitespace ignored.
pub fn parse_key(text: &str) -> Result<[u8; 32], String> {
    let hex: String = text.chars().filter(|c| !c.is_whitespace()).collect();
    if hex.len() != 64 {
        return Err(format!("{} digits", hex.len()));
    }
    let mut key = [0u8; 32];
    for (i, b) in key.iter_mut().enumerate() {
        *b = u8::from_str_radix(hex.get(2 * i..2 * i + 2).unwrap_or(""), 16)
            .map_err(|_| format!("{:?} is not hex", hex.get(2 * i..2 * i + 2).unwrap_or("")))?;
    }
    Ok(key)
}

/// The key from a file.
pub fn read_key(path: &str) -> Result<[u8; 32], SigningError> {
    let text = std::fs::read_to_string(path).map_err(|source| SigningError::Read {
        path: path.to_string(),
        source,
    })?;
    parse_key(&text).map_err(|why| SigningError::Format {
        path: path.to_string(),
        why,
    })
}

/// Signing and checking on one link.
pub struct Signing {
    data: mavlink::SigningData,
    require_signed: bool,
    rejected: AtomicU64,
}

/// MAVLink 2's incompatibility flag "signed".
const IFLAG_SIGNED: u8 = 0x01;

impl Signing {
    /// With `key`; `require_signed` drops unsigned frames too.
    pub fn new(key: [u8; 32], link_id: u8, require_signed: bool) -> Self {
        let cfg = mavlink::SigningConfig::new(key, link_id, true, !require_signed);
        Self {
            data: mavlink::SigningData::from_config(cfg),
            require_signed,
            rejected: AtomicU64::new(0),
        }
    }

    /// Frames dropped: a bad signature, a replayed timestamp, or unsigned
    /// under `require_signed`.
    pub fn rejected(&self) -> u64 {
        self.rejected.load(Ordering::Relaxed)
    }

    /// Whether an incoming frame may be read.
    pub fn accept(&self, raw: &Raw) -> bool {
        let ok = match raw {
            Raw::V1(_) => !self.require_signed,
            Raw::V2(m) => self.data.verify_signature(m),
        };
        if !ok {
            self.rejected.fetch_add(1, Ordering::Relaxed);
        }
        ok
    }

    /// `raw` signed (a MAVLink 1 frame cannot be, and goes as it is).
    pub fn sign(&self, raw: &Raw) -> Raw {
        let Raw::V2(m) = raw else {
            return super::copy(raw);
        };
        let mut bytes = raw_bytes(raw).to_vec();
        if bytes.len() < 12 {
            return super::copy(raw);
        }
        if bytes[2] & IFLAG_SIGNED != 0 {
            // Signed already (by whom?): drop the old signature.
            bytes.truncate(bytes.len() - 13);
        }
        bytes[2] |= IFLAG_SIGNED;
        let n = bytes.len();
        let extra = <Msg as mavlink::Message>::extra_crc(m.message_id());
        let crc = mavlink::calculate_crc(&bytes[1..n - 2], extra);
        bytes[n - 2..].copy_from_slice(&crc.to_le_bytes());
        bytes.extend([0u8; 13]);
        match parse_frames(&bytes).0.into_iter().next() {
            Some(Raw::V2(mut signed)) => {
                self.data.sign_message(&mut signed);
                Raw::V2(signed)
            }
            _ => super::copy(raw),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec;
    use mavlink::MavHeader;

    const KEY: [u8; 32] = [7; 32];

    #[test]
    fn keys_are_64_hex_digits() {
        let hex = "0707070707070707070707070707070707070707070707070707070707070707";
        assert_eq!(parse_key(&format!("{hex}\n")), Ok(KEY));
        assert_eq!(parse_key(&format!("{} {}", &hex[..32], &hex[32..])), Ok(KEY));
        assert!(parse_key(&hex[..62]).unwrap_err().contains("62 digits"));
        assert!(parse_key(&format!("{}zz", &hex[..62]))
            .unwrap_err()
            .contains("not hex"));
        let e = read_key("/nonexistent/key").unwrap_err().to_string();
        assert_eq!(e, "/nonexistent/key");
    }

    #[test]
    fn what_we_sign_verifies_and_a_tampered_or_replayed_frame_does_not() {
        let ours = Signing::new(KEY, 1, true);
        let theirs = Signing::new(KEY, 2, true);
        let raw = codec::encode(
            MavHeader {
                system_id: 1,
                component_id: 191,
                sequence: 3,
            },
            &codec::heartbeat(),
        );
        let signed = ours.sign(&raw);
        let bytes = raw_bytes(&signed).to_vec();
        assert_eq!(bytes.len(), raw_bytes(&raw).len() + 13);
        // Still a valid frame (CRC), and the same message.
        let back = parse_frames(&bytes).0;
        assert_eq!(back.len(), 1);
        assert_eq!(codec::decode(&back[0]), codec::decode(&raw));
        assert!(theirs.accept(&back[0]));
        // The same frame again: a replay.
        assert!(!theirs.accept(&back[0]));
        // Another key.
        let stranger = Signing::new([8; 32], 3, false);
        assert!(!stranger.accept(&ours.sign(&raw)));
        // A flipped bit in the signature.
        let mut bad = raw_bytes(&ours.sign(&raw)).to_vec();
        *bad.last_mut().unwrap() ^= 1;
        assert!(!theirs.accept(&parse_frames(&bad).0[0]));
        // Unsigned: only without require_signed.
        assert!(!theirs.accept(&raw));
        assert!(Signing::new(KEY, 4, false).accept(&raw));
        assert_eq!(theirs.rejected(), 3);
    }
}
