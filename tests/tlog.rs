//! The tlog reader, writer and merge on the real recordings in
//! `tests/fixtures/`, whole and deliberately damaged.
//!
//! The exact counts below were first taken with an independent reader,
//! pymavlink 2.4.50 (`tests/python/count_tlog.py`), and agree with it
//! message for message. The one difference is in naming: pymavlink's
//! ardupilotmega dialect does not know LINK_NODE_STATUS (8),
//! TIME_ESTIMATE_TO_TARGET (380), EVENT (410), CURRENT_EVENT_SEQUENCE (411)
//! and CURRENT_MODE (436), and reports them as UNKNOWN_<id> without a CRC
//! check; the MAVLink definitions bundled with the `mavlink` 0.21 crate
//! have them in common.xml, so here they are known, CRC-checked (all
//! frames pass) and decoded. So neither fixture has an unknown id for us;
//! unknown ids are tested by inserting made-up frames.

use flowshadow::io::tlog::{self, TlogReader, TlogRecord, TlogStats, TlogWriter};
use flowshadow::sim::rng::Rng;
use mavlink::dialects::ardupilotmega::{MavMessage, WIND_COV_DATA};
use mavlink::{MavHeader, MavlinkVersion, Message};
use std::collections::BTreeMap;
use std::path::Path;

const ARDUPILOT: &str = "tests/fixtures/ardupilot-copter-wind5-from270.tlog";
const PX4: &str = "tests/fixtures/px4-sih-quadx-onboard.tlog";

fn fixture(name: &str) -> Vec<u8> {
    std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join(name)).unwrap()
}

const ARDUPILOT_COUNTS: &[(&str, u64)] = &[
    ("AHRS2", 2026),
    ("ATTITUDE", 4092),
    ("ATTITUDE_QUATERNION", 2046),
    ("AUTOPILOT_VERSION", 1),
    ("BATTERY_STATUS", 205),
    ("COMMAND_ACK", 54),
    ("EKF_STATUS_REPORT", 407),
    ("EXTENDED_SYS_STATE", 409),
    ("GLOBAL_POSITION_INT", 2046),
    ("GPS_GLOBAL_ORIGIN", 2),
    ("GPS_RAW_INT", 1023),
    ("HEARTBEAT", 213),
    ("HOME_POSITION", 2),
    ("LOCAL_POSITION_NED", 1654),
    ("NAV_CONTROLLER_OUTPUT", 1023),
    ("PARAM_VALUE", 57),
    ("POSITION_TARGET_LOCAL_NED", 842),
    ("RAW_IMU", 2046),
    ("SCALED_IMU", 2046),
    ("SCALED_PRESSURE", 2046),
    ("SERVO_OUTPUT_RAW", 2046),
    ("SIMSTATE", 2046),
    ("SIM_STATE", 2046),
    ("STATUSTEXT", 50),
    ("SYSTEM_TIME", 205),
    ("SYS_STATUS", 409),
    ("TIMESYNC", 20),
    ("VFR_HUD", 2046),
    ("WIND", 1654),
];
const ARDUPILOT_TOTAL: u64 = 32762;
const ARDUPILOT_FIRST_US: u64 = 1_797_061_093_690_932;
const ARDUPILOT_LAST_US: u64 = 1_797_061_300_651_556;

const PX4_COUNTS: &[(&str, u64)] = &[
    ("ALTITUDE", 639),
    ("ATTITUDE", 6392),
    ("ATTITUDE_QUATERNION", 3197),
    ("ATTITUDE_TARGET", 639),
    ("BATTERY_STATUS", 32),
    ("COMMAND_ACK", 1),
    ("COMMAND_LONG", 7),
    // pymavlink: UNKNOWN_411.
    ("CURRENT_EVENT_SEQUENCE", 21),
    // pymavlink: UNKNOWN_436.
    ("CURRENT_MODE", 32),
    ("DISTANCE_SENSOR", 639),
    ("ESTIMATOR_STATUS", 64),
    // pymavlink: UNKNOWN_410.
    ("EVENT", 23),
    ("EXTENDED_SYS_STATE", 319),
    ("GLOBAL_POSITION_INT", 3197),
    ("GPS_RAW_INT", 511),
    ("HEARTBEAT", 201),
    ("HIGHRES_IMU", 3197),
    ("HOME_POSITION", 32),
    // pymavlink: UNKNOWN_8.
    ("LINK_NODE_STATUS", 64),
    ("LOCAL_POSITION_NED", 1918),
    ("MISSION_CURRENT", 64),
    ("ODOMETRY", 1918),
    ("OPEN_DRONE_ID_LOCATION", 64),
    ("OPEN_DRONE_ID_SYSTEM", 64),
    ("PING", 64),
    ("POSITION_TARGET_GLOBAL_INT", 505),
    ("POSITION_TARGET_LOCAL_NED", 639),
    ("SCALED_PRESSURE", 64),
    ("SERVO_OUTPUT_RAW", 639),
    ("SYSTEM_TIME", 64),
    ("SYS_STATUS", 319),
    ("TIMESYNC", 639),
    // pymavlink: UNKNOWN_380.
    ("TIME_ESTIMATE_TO_TARGET", 31),
    ("VFR_HUD", 639),
    ("VIBRATION", 32),
    ("WIND_COV", 320),
];
const PX4_TOTAL: u64 = 27190;
const PX4_FIRST_US: u64 = 1_797_063_606_224_086;
const PX4_LAST_US: u64 = 1_797_063_674_959_987;

fn accounted(s: &TlogStats) -> u64 {
    s.record_bytes + s.skipped_frame_bytes + s.garbage_bytes + s.truncated_tail_bytes
}

fn check_clean(bytes: &[u8], counts: &[(&str, u64)], total: u64, first: u64, last: u64) -> Vec<TlogRecord> {
    let (recs, s) = tlog::read_slice(bytes);
    let want: BTreeMap<&str, u64> = counts.iter().copied().collect();
    assert_eq!(s.by_name, want);
    assert_eq!(s.records, total);
    assert_eq!(want.values().sum::<u64>(), total);
    assert_eq!(recs.len() as u64, total);
    assert!(s.is_clean(), "{s}");
    assert!(s.unknown_ids.is_empty());
    assert_eq!(
        (s.v1_records, s.signed_records, s.undecodable, s.time_jumps),
        (0, 0, 0, 0)
    );
    assert_eq!(s.first_time_us, Some(first));
    assert_eq!(s.last_time_us, Some(last));
    assert_eq!(recs.first().unwrap().time_us, first);
    assert_eq!(recs.last().unwrap().time_us, last);
    assert_eq!(s.bytes, bytes.len() as u64);
    assert_eq!(s.record_bytes, bytes.len() as u64);
    assert!(recs
        .iter()
        .all(|r| r.version == MavlinkVersion::V2 && r.message.is_some()));
    assert!(recs.windows(2).all(|p| p[0].time_us <= p[1].time_us));
    recs
}

fn senders(recs: &[TlogRecord]) -> BTreeMap<(u32, u8), u64> {
    let mut m = BTreeMap::new();
    for r in recs {
        *m.entry((r.header.system_id, r.header.component_id)).or_default() += 1;
    }
    m
}

#[test]
fn ardupilot_counts() {
    let recs = check_clean(
        &fixture(ARDUPILOT),
        ARDUPILOT_COUNTS,
        ARDUPILOT_TOTAL,
        ARDUPILOT_FIRST_US,
        ARDUPILOT_LAST_US,
    );
    assert_eq!(senders(&recs), BTreeMap::from([((1, 1), ARDUPILOT_TOTAL)]));
    // The decoded values agree with pymavlink's too: WIND over the last
    // half of its messages (count_tlog.py: 5.4655530, -89.7202985).
    let wind: Vec<(f64, f64)> = recs
        .iter()
        .filter_map(|r| match &r.message {
            Some(MavMessage::WIND(w)) => Some((f64::from(w.speed), f64::from(w.direction))),
            _ => None,
        })
        .collect();
    let half = &wind[wind.len() / 2..];
    let n = half.len() as f64;
    let speed = half.iter().map(|w| w.0).sum::<f64>() / n;
    let dir = half.iter().map(|w| w.1).sum::<f64>() / n;
    assert!((speed - 5.465_553_0).abs() < 1e-6, "{speed}");
    assert!((dir - -89.720_298_5).abs() < 1e-6, "{dir}");
}

#[test]
fn px4_counts() {
    let recs = check_clean(&fixture(PX4), PX4_COUNTS, PX4_TOTAL, PX4_FIRST_US, PX4_LAST_US);
    // PX4 is 1/1, the recorder 254/191 (69 HEARTBEATs and one
    // SET_MESSAGE_INTERVAL COMMAND_LONG); 255/190 sends HEARTBEATs of a
    // ground station (type 6), which PX4 forwards to this link.
    assert_eq!(
        senders(&recs),
        BTreeMap::from([((1, 1), 27052), ((254, 191), 70), ((255, 190), 68)])
    );
}

#[test]
fn streams_from_a_file_like_from_a_slice() {
    let bytes = fixture(PX4);
    let mut r = TlogReader::open(&Path::new(env!("CARGO_MANIFEST_DIR")).join(PX4)).unwrap();
    let n = r.by_ref().map(Result::unwrap).count() as u64;
    assert_eq!(n, PX4_TOTAL);
    assert_eq!(r.stats(), &tlog::read_slice(&bytes).1);
    assert!(TlogReader::open(Path::new("no/such.tlog")).is_err());
}

/// Which original records overlap any of `offsets`.
fn damaged(recs: &[TlogRecord], offsets: &[usize]) -> Vec<usize> {
    let mut out: Vec<usize> = offsets
        .iter()
        .map(|&o| recs.partition_point(|r| r.offset as usize <= o) - 1)
        .collect();
    out.dedup();
    out
}

/// Every original record not in `lost` is read back the same, in order.
fn assert_intact_survive(
    orig: &[TlogRecord],
    lost: &[usize],
    got: &[TlogRecord],
    shift: impl Fn(u64) -> u64,
) {
    let mut it = got.iter();
    for (i, o) in orig.iter().enumerate() {
        if lost.contains(&i) {
            continue;
        }
        let found = it.by_ref().find(|g| g.offset == shift(o.offset));
        let g = found.unwrap_or_else(|| panic!("record {i} at {} lost", o.offset));
        // (Raw bytes, not messages: some hold NaN, never equal to itself.)
        assert_eq!((g.time_us, &g.raw), (o.time_us, &o.raw), "record {i}");
        assert_eq!(g.message.is_some(), o.message.is_some());
    }
}

#[test]
fn flipped_bytes_cost_only_their_records() {
    for name in [ARDUPILOT, PX4] {
        let bytes = fixture(name);
        let (orig, _) = tlog::read_slice(&bytes);
        // Hit each part of a record: timestamp (high and low bytes), magic,
        // length, incompat flags, message id, payload, CRC.
        let picks = [
            (100, 0),
            (2000, 7),
            (5000, 8),
            (9000, 9),
            (12000, 10),
            (15000, 15),
            (20000, 20),
        ];
        let mut offsets: Vec<usize> = picks.iter().map(|&(i, k)| orig[i].offset as usize + k).collect();
        let last_crc = |i: usize| (orig[i].offset as usize) + 8 + orig[i].raw.len() - 1;
        offsets.push(last_crc(25000));
        let mut bad = bytes.clone();
        for &o in &offsets {
            bad[o] ^= 0x5A;
        }
        let (got, s) = tlog::read_slice(&bad);
        let lost = damaged(&orig, &offsets);
        assert_eq!(lost.len(), offsets.len());
        assert!(got.len() >= orig.len() - lost.len(), "{name}: {s}");
        assert!(got.len() <= orig.len());
        assert_intact_survive(&orig, &lost, &got, |o| o);
        assert!(s.bad_crc + s.garbage_bytes > 0);
        assert_eq!(accounted(&s), bad.len() as u64);
        assert_eq!(s.bytes, bad.len() as u64);
        assert_eq!(s.truncated_tail_bytes, 0);
        // The low timestamp byte is not covered by the CRC: that record is
        // read, with the damaged time. All the others are lost: those hit in
        // the high timestamp byte, magic, length and flags as garbage, those
        // hit in the id, payload and CRC as whole skipped frames.
        assert_eq!(got.len(), orig.len() - lost.len() + 1, "{name}: {s}");
        let len = |i: usize| 8 + orig[i].raw.len() as u64;
        assert_eq!(
            s.garbage_bytes,
            len(100) + len(5000) + len(9000) + len(12000),
            "{name}: {s}"
        );
        assert_eq!(s.skipped_frame_bytes, len(15000) + len(20000) + len(25000));
        assert_eq!(s.bad_crc + s.unknown_frames(), 3);
        // A flipped id byte makes another id: ArduPilot's GLOBAL_POSITION_INT
        // (33) became GPS_INJECT_DATA (123), a bad CRC; PX4's ODOMETRY (331)
        // became 273, which no dialect has: an unknown id.
        let (crc_ids, unknown): (Vec<u32>, Vec<u32>) = if name == ARDUPILOT {
            (vec![orig[20000].msg_id, 123, orig[25000].msg_id], vec![])
        } else {
            (vec![orig[20000].msg_id, orig[25000].msg_id], vec![273])
        };
        let mut crc_ids = crc_ids;
        crc_ids.sort();
        assert_eq!(
            s.bad_crc_ids.keys().copied().collect::<Vec<_>>(),
            crc_ids,
            "{name}: {s}"
        );
        assert_eq!(
            s.unknown_ids.keys().copied().collect::<Vec<_>>(),
            unknown,
            "{name}: {s}"
        );
    }
}

#[test]
fn truncation_mid_packet_is_the_tail() {
    let bytes = fixture(ARDUPILOT);
    let (orig, _) = tlog::read_slice(&bytes);
    // Cut inside the timestamp, the header, the payload and the CRC.
    for (i, k) in [(30000, 3), (30001, 10), (30002, 25), (orig.len() - 1, 0)] {
        let r = &orig[i];
        let within = if k == 0 { 8 + r.raw.len() - 1 } else { k };
        let cut = r.offset as usize + within;
        let (got, s) = tlog::read_slice(&bytes[..cut]);
        assert_eq!(got.len(), i, "cut at {cut}");
        assert_eq!(s.truncated_tail_bytes, within as u64);
        assert_eq!((s.garbage_bytes, s.bad_crc), (0, 0));
        assert_eq!(accounted(&s), cut as u64);
        assert_eq!(got.last().unwrap().raw, orig[i - 1].raw);
    }
}

/// A frame of a message id no dialect here knows (12345).
fn unknown_frame(seq: u8) -> Vec<u8> {
    let mut f = vec![0xFD, 4, 0, 0, seq, 1, 1];
    f.extend_from_slice(&12345u32.to_le_bytes()[..3]);
    f.extend_from_slice(&[1, 2, 3, 4]);
    let crc = mavlink::calculate_crc(&f[1..], 77);
    f.extend_from_slice(&crc.to_le_bytes());
    f
}

#[test]
fn garbage_between_records_costs_nothing_else() {
    for name in [ARDUPILOT, PX4] {
        let bytes = fixture(name);
        let (orig, _) = tlog::read_slice(&bytes);
        let mut rng = Rng::new(20);
        let random: Vec<u8> = (0..300).map(|_| rng.next_u64() as u8).collect();
        // A timestamp in the window and a magic, but no frame after them.
        let mut fake = orig[600].time_us.to_be_bytes().to_vec();
        fake.extend_from_slice(&[0xFD, 0x30, 0, 0, 0, 1, 1, 30, 0, 0, 0x11]);
        // (before which record, what), in record order.
        let chunks: Vec<(usize, Vec<u8>)> = vec![
            (1, random),
            (500, vec![0xFD; 40]),
            (601, vec![0xFE; 7]),
            (4601, fake),
            (9000, b"ERROR: link reset\n".to_vec()),
            (orig.len() - 1, vec![0; 3]),
        ];
        let mut bad = Vec::new();
        let mut inserted = Vec::new(); // (original offset, bytes inserted before it)
        let mut total = 0usize;
        let mut from = 0usize;
        for (i, chunk) in &chunks {
            let i = *i;
            let o = orig[i].offset as usize;
            bad.extend_from_slice(&bytes[from..o]);
            bad.extend_from_slice(chunk);
            total += chunk.len();
            inserted.push((o, total));
            from = o;
        }
        bad.extend_from_slice(&bytes[from..]);
        // Trailing garbage too.
        bad.extend_from_slice(b"\xfd\xfd\xfe trailing");
        total += 12;
        let (got, s) = tlog::read_slice(&bad);
        assert_eq!(got.len(), orig.len(), "{name}: {s}");
        let shift = |o: u64| {
            let before = inserted
                .iter()
                .rev()
                .find(|(at, _)| *at as u64 <= o)
                .map_or(0, |x| x.1);
            o + before as u64
        };
        assert_intact_survive(&orig, &[], &got, shift);
        assert_eq!(
            s.garbage_bytes + s.truncated_tail_bytes,
            total as u64,
            "{name}: {s}"
        );
        assert_eq!(s.bad_crc, 0);
        assert_eq!(accounted(&s), bad.len() as u64);
    }
}

#[test]
fn damaged_and_unknown_frames_between_records_are_counted() {
    let bytes = fixture(PX4);
    let (orig, _) = tlog::read_slice(&bytes);
    // A copy of a record with a broken CRC, between two records.
    let i = 700;
    let mut broken = bytes[orig[i].offset as usize..orig[i + 1].offset as usize].to_vec();
    let n = broken.len();
    broken[n - 1] ^= 1;
    let o = orig[i + 1].offset as usize;
    let mut bad = bytes[..o].to_vec();
    bad.extend_from_slice(&broken);
    bad.extend_from_slice(&bytes[o..]);
    // Unknown-id frames inserted at their times.
    let ins: Vec<(u64, Vec<u8>)> = (0..25u8)
        .map(|k| (orig[1000 * k as usize].time_us, unknown_frame(k)))
        .collect();
    let mut with_unknown = Vec::new();
    let m = tlog::insert_frames(&bad[..], ins, &mut with_unknown).unwrap();
    assert_eq!((m.copied, m.inserted), (PX4_TOTAL, 25));
    assert_eq!(m.log.bad_crc, 1, "dropped in the copy");
    let (got, s) = tlog::read_slice(&with_unknown);
    assert_eq!(got.len() as u64, PX4_TOTAL);
    assert_eq!(s.unknown_ids, BTreeMap::from([(12345, 25)]));
    assert_eq!(s.problems(), ["unknown message id 12345: 25 frames skipped"]);
    assert_eq!((s.bad_crc, s.garbage_bytes), (0, 0));
    assert_eq!(s.by_name, tlog::read_slice(&bytes).1.by_name);
    // And read straight, the bad-CRC copy is a counted, skipped frame.
    let (got, s) = tlog::read_slice(&bad);
    assert_eq!(got.len() as u64, PX4_TOTAL);
    assert_eq!(s.bad_crc, 1);
    assert_eq!(s.bad_crc_ids.get(&orig[i].msg_id), Some(&1));
    assert_eq!(s.skipped_frame_bytes, n as u64);
}

#[test]
fn writer_reproduces_the_fixtures() {
    for name in [ARDUPILOT, PX4] {
        let bytes = fixture(name);
        let (recs, _) = tlog::read_slice(&bytes);
        let mut w = TlogWriter::new(Vec::new());
        for r in &recs {
            w.write_record(r).unwrap();
        }
        assert_eq!(w.records(), recs.len() as u64);
        assert_eq!(w.into_inner(), bytes, "{name}");
        // Re-serialised messages decode to the same message; those without
        // extension fields come out byte for byte as the autopilot sent them.
        let mut w = TlogWriter::new(Vec::new());
        for r in &recs {
            w.write_message(r.time_us, r.header, r.message.as_ref().unwrap())
                .unwrap();
        }
        let again = w.into_inner();
        let (back, s) = tlog::read_slice(&again);
        assert!(s.is_clean());
        assert_eq!(back.len(), recs.len());
        let mut identical = 0;
        for (a, b) in recs.iter().zip(&back) {
            assert_eq!((a.time_us, a.header), (b.time_us, b.header));
            // Debug, not ==: some fields are NaN.
            assert_eq!(format!("{:?}", a.message), format!("{:?}", b.message));
            if matches!(
                a.name,
                Some("ATTITUDE" | "WIND" | "WIND_COV" | "LOCAL_POSITION_NED")
            ) {
                assert_eq!(a.raw, b.raw, "{:?}", a.name);
                identical += 1;
            }
        }
        assert!(identical > 1000);
    }
}

fn wind_cov_frame(t: u64, seq: u8) -> Vec<u8> {
    let h = MavHeader {
        system_id: 1,
        component_id: 191,
        sequence: seq,
    };
    let m = MavMessage::WIND_COV(WIND_COV_DATA {
        time_usec: t,
        wind_x: 0.1,
        wind_y: 5.0,
        ..Default::default()
    });
    assert_eq!(m.message_id(), 231);
    tlog::encode_v2(h, &m).unwrap()
}

#[test]
fn insert_wind_cov_into_the_fixtures() {
    for (name, total, first, last) in [
        (ARDUPILOT, ARDUPILOT_TOTAL, ARDUPILOT_FIRST_US, ARDUPILOT_LAST_US),
        (PX4, PX4_TOTAL, PX4_FIRST_US, PX4_LAST_US),
    ] {
        let bytes = fixture(name);
        let (orig, orig_stats) = tlog::read_slice(&bytes);
        // 5 Hz from before the first record to after the last.
        let ins: Vec<(u64, Vec<u8>)> = (0..)
            .map(|k: u64| first - 1_000_000 + 200_000 * k)
            .take_while(|&t| t <= last + 1_000_000)
            .enumerate()
            .map(|(k, t)| (t, wind_cov_frame(t, k as u8)))
            .collect();
        let n = ins.len() as u64;
        let mut out = Vec::new();
        let m = tlog::insert_frames(&bytes[..], ins.clone(), &mut out).unwrap();
        assert_eq!((m.copied, m.inserted), (total, n));
        assert!(m.log.is_clean());
        let (merged, s) = tlog::read_slice(&out);
        assert_eq!(s.records, total + n);
        assert_eq!(s.count("WIND_COV"), orig_stats.count("WIND_COV") + n);
        assert!(merged.windows(2).all(|p| p[0].time_us <= p[1].time_us));
        assert_eq!(s.first_time_us, Some(first - 1_000_000));
        // The log's own records, in order, untouched; ours at their times.
        let (ours, theirs): (Vec<_>, Vec<_>) = merged.iter().partition(|r| {
            r.header.component_id == 191 && r.name == Some("WIND_COV") && r.header.system_id == 1
        });
        let theirs: Vec<_> = theirs.into_iter().cloned().collect();
        let mine: Vec<_> = ours.iter().map(|r| (r.time_us, r.raw.clone())).collect();
        assert_eq!(mine, ins);
        assert_eq!(theirs.len() as u64, total);
        assert!(theirs
            .iter()
            .zip(&orig)
            .all(|(a, b)| (a.time_us, &a.raw) == (b.time_us, &b.raw)));
    }
}
