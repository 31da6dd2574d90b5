//! Tests of the tlog reader, writer and merge.

use super::resync::{in_window, prefix_in_window};
use super::*;
use mavlink::dialects::ardupilotmega::{HEARTBEAT_DATA, WIND_COV_DATA};
use mavlink::{Message, MessageData};
use proptest::prelude::*;
use std::io::Read;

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
