//! The bodies of the fuzz targets, one function per target.
//!
//! Included as a plain module by every target in `fuzz_targets/` and by the
//! regression test `tests/fuzz_regressions.rs`, which replays the inputs
//! kept in `fuzz/regressions/<target>/` through the same functions on
//! stable Rust. See `fuzz/README.md`.
//!
//! Every function takes any bytes. Besides "no panic, no overflow, no
//! hang", each checks what the code under it promises (the asserts below
//! say which promise); a broken promise is a crash like any other.

use arbitrary::{Arbitrary, Unstructured};
use flowshadow::core::calibration::{Calibration, CalibrationFile, MIN_Z_MT};
use flowshadow::core::estimator::Method;
use flowshadow::core::geometry::Geometry;
use flowshadow::core::pipeline::{Frame, FullScale};
use flowshadow::io::config::{Config, ConfigFile, ServiceMethod, WindMessages};
use flowshadow::io::recording::{ArrayReader, EstimateWriter, Phi1Track};
use flowshadow::io::tlog::{self, TlogReader, TlogRecord, TlogStats};
use flowshadow::link::codec;
use flowshadow::link::{dialect, parse_frames, raw_bytes, Msg, Raw};
use flowshadow::sensor::tle493d::{self, reg, Range, Tle493d, Tle493dConfig};
use flowshadow::service::core::Core;
use flowshadow::service::engine::Engine;
use flowshadow::service::Clock;
use mavlink::{MavHeader, Message};
use num_traits::FromPrimitive;
use std::io::Read;

// ---------------------------------------------------------------------------
// mavlink_input
// ---------------------------------------------------------------------------

/// A value for a field of an array frame: mostly what a TLE493D can give,
/// sometimes any `f64` (NaN, infinities, huge).
#[derive(Arbitrary, Debug, Clone, Copy)]
enum Val {
    Lsb(i16),
    Any(f64),
}

impl Val {
    fn mt(self) -> f64 {
        match self {
            Val::Lsb(l) => f64::from(l.clamp(-2048, 2047)) * tle493d::LSB_FULL_MT,
            Val::Any(v) => v,
        }
    }
}

/// An array frame as a source would hand it to the engine.
#[derive(Arbitrary, Debug)]
struct FrameSpec {
    dt_us: u32,
    back: bool,
    samples: Vec<Option<[Val; 3]>>,
    full_scale: Vec<Option<([Val; 3], [bool; 3])>>,
}

/// A float field: often an ordinary value, sometimes NaN or infinite.
#[derive(Arbitrary, Debug, Clone, Copy)]
enum F {
    Small(i8),
    Any(f32),
    Nan,
    Inf(bool),
}

impl F {
    fn get(self) -> f32 {
        match self {
            F::Small(v) => f32::from(v) / 10.0,
            F::Any(v) => v,
            F::Nan => f32::NAN,
            F::Inf(neg) => {
                if neg {
                    f32::NEG_INFINITY
                } else {
                    f32::INFINITY
                }
            }
        }
    }
}

/// A message of the dialect with arbitrary fields, encoded by the codec.
#[derive(Arbitrary, Debug)]
enum MsgSpec {
    Heartbeat {
        mavtype: u8,
        autopilot: u8,
        base_mode: u8,
        custom_mode: u32,
        system_status: u8,
    },
    Attitude([F; 6], u32),
    GlobalPositionInt {
        lat: i32,
        lon: i32,
        alt: i32,
        relative_alt: i32,
        v: [i16; 3],
        hdg: u16,
    },
    LocalPositionNed([F; 6]),
    CommandLong {
        params: [F; 7],
        command: u16,
        target_system: u8,
        target_component: u8,
    },
    CommandAck {
        command: u16,
        result: u8,
    },
    /// COMMAND_ACK of any command number (the codec's own raw encoder).
    RawCommandAck {
        command: u16,
        result: u8,
        target_system: u8,
        target_component: u8,
    },
    EkfStatusReport([F; 5], u16),
    GpsRawInt {
        fix_type: u8,
        vel: u16,
        satellites: u8,
    },
    EstimatorStatus(u16),
    Wind([F; 3]),
    WindCov([F; 8]),
    ParamValue(Vec<u8>, F),
    NamedValue(Vec<u8>, F),
    StatusText(Vec<u8>),
}

fn chars<const N: usize>(b: &[u8]) -> mavlink::types::CharArray<N> {
    let mut a = [0u8; N];
    for (d, s) in a.iter_mut().zip(b) {
        *d = *s;
    }
    mavlink::types::CharArray::new(a)
}

impl MsgSpec {
    fn encode(&self, header: MavHeader) -> Raw {
        use dialect::*;
        let msg = match self {
            MsgSpec::Heartbeat {
                mavtype,
                autopilot,
                base_mode,
                custom_mode,
                system_status,
            } => Msg::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: *custom_mode,
                mavtype: MavType::from_u8(*mavtype).unwrap_or(MavType::MAV_TYPE_QUADROTOR),
                autopilot: MavAutopilot::from_u8(*autopilot).unwrap_or(MavAutopilot::MAV_AUTOPILOT_PX4),
                base_mode: MavModeFlag::from_bits_retain(*base_mode),
                system_status: MavState::from_u8(*system_status).unwrap_or_default(),
                mavlink_version: 3,
            }),
            MsgSpec::Attitude(f, t) => Msg::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: *t,
                roll: f[0].get(),
                pitch: f[1].get(),
                yaw: f[2].get(),
                rollspeed: f[3].get(),
                pitchspeed: f[4].get(),
                yawspeed: f[5].get(),
            }),
            MsgSpec::GlobalPositionInt {
                lat,
                lon,
                alt,
                relative_alt,
                v,
                hdg,
            } => Msg::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: 0,
                lat: *lat,
                lon: *lon,
                alt: *alt,
                relative_alt: *relative_alt,
                vx: v[0],
                vy: v[1],
                vz: v[2],
                hdg: *hdg,
            }),
            MsgSpec::LocalPositionNed(f) => Msg::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: 0,
                x: f[0].get(),
                y: f[1].get(),
                z: f[2].get(),
                vx: f[3].get(),
                vy: f[4].get(),
                vz: f[5].get(),
            }),
            MsgSpec::CommandLong {
                params,
                command,
                target_system,
                target_component,
            } => Msg::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: params[0].get(),
                param2: params[1].get(),
                param3: params[2].get(),
                param4: params[3].get(),
                param5: params[4].get(),
                param6: params[5].get(),
                param7: params[6].get(),
                command: MavCmd::from_u16(*command).unwrap_or(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL),
                target_system: *target_system,
                target_component: *target_component,
                confirmation: 0,
            }),
            MsgSpec::CommandAck { command, result } => Msg::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::from_u16(*command).unwrap_or(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL),
                result: MavResult::from_u8(*result).unwrap_or_default(),
            }),
            MsgSpec::RawCommandAck {
                command,
                result,
                target_system,
                target_component,
            } => {
                return codec::command_ack(header, *command, *result, *target_system, *target_component);
            }
            MsgSpec::EkfStatusReport(f, flags) => Msg::EKF_STATUS_REPORT(EKF_STATUS_REPORT_DATA {
                velocity_variance: f[0].get(),
                pos_horiz_variance: f[1].get(),
                pos_vert_variance: f[2].get(),
                compass_variance: f[3].get(),
                terrain_alt_variance: f[4].get(),
                flags: EkfStatusFlags::from_bits_retain(*flags),
            }),
            MsgSpec::GpsRawInt {
                fix_type,
                vel,
                satellites,
            } => Msg::GPS_RAW_INT(GPS_RAW_INT_DATA {
                fix_type: GpsFixType::from_u8(*fix_type).unwrap_or_default(),
                vel: *vel,
                satellites_visible: *satellites,
                ..Default::default()
            }),
            MsgSpec::EstimatorStatus(flags) => Msg::ESTIMATOR_STATUS(ESTIMATOR_STATUS_DATA {
                flags: EstimatorStatusFlags::from_bits_retain(*flags),
                ..Default::default()
            }),
            MsgSpec::Wind(f) => Msg::WIND(WIND_DATA {
                direction: f[0].get(),
                speed: f[1].get(),
                speed_z: f[2].get(),
            }),
            MsgSpec::WindCov(f) => Msg::WIND_COV(WIND_COV_DATA {
                time_usec: 0,
                wind_x: f[0].get(),
                wind_y: f[1].get(),
                wind_z: f[2].get(),
                var_horiz: f[3].get(),
                var_vert: f[4].get(),
                wind_alt: f[5].get(),
                horiz_accuracy: f[6].get(),
                vert_accuracy: f[7].get(),
            }),
            MsgSpec::ParamValue(name, v) => Msg::PARAM_VALUE(PARAM_VALUE_DATA {
                param_value: v.get(),
                param_id: chars(name),
                ..Default::default()
            }),
            MsgSpec::NamedValue(name, v) => Msg::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                time_boot_ms: 0,
                value: v.get(),
                name: chars(name),
            }),
            MsgSpec::StatusText(text) => Msg::STATUSTEXT(STATUSTEXT_DATA {
                severity: MavSeverity::MAV_SEVERITY_INFO,
                text: chars(text),
            }),
        };
        codec::encode(header, &msg)
    }
}

/// A frame built byte by byte: any payload (cut, padded, any command
/// number) under a message id, with the right CRC, MAVLink 1 or 2.
#[derive(Arbitrary, Debug)]
struct HandFrame {
    v1: bool,
    /// An id the engine reads, or (when past the list) this value itself.
    id: u32,
    payload: Vec<u8>,
}

const READ_IDS: [u32; 16] = [
    0, 22, 24, 30, 32, 33, 75, 76, 77, 168, 193, 230, 231, 251, 253, 11,
];

impl HandFrame {
    fn bytes(&self, seq: u8, sys: u8, comp: u8) -> Vec<u8> {
        let id = match READ_IDS.get(self.id as usize) {
            Some(&i) => i,
            None => self.id & 0xFF_FFFF,
        };
        let payload = &self.payload[..self.payload.len().min(255)];
        let extra = <Msg as Message>::extra_crc(id);
        let mut b = if self.v1 {
            vec![mavlink::MAV_STX, payload.len() as u8, seq, sys, comp, id as u8]
        } else {
            let [i0, i1, i2, _] = id.to_le_bytes();
            vec![
                mavlink::MAV_STX_V2,
                payload.len() as u8,
                0,
                0,
                seq,
                sys,
                comp,
                i0,
                i1,
                i2,
            ]
        };
        b.extend_from_slice(payload);
        let crc = mavlink::calculate_crc(&b[1..], extra);
        b.extend_from_slice(&crc.to_le_bytes());
        b
    }
}

/// One thing that happens to the engine.
#[derive(Arbitrary, Debug)]
enum Event {
    /// Bytes off the link: whatever frames they hold.
    Bytes(Vec<u8>),
    Hand {
        sys: u8,
        comp: u8,
        frame: HandFrame,
    },
    Msg {
        sys: u8,
        comp: u8,
        msg: MsgSpec,
    },
    Frame(FrameSpec),
    Housekeeping,
    Heartbeat,
    SourceSays(String),
    /// The link's clock: forward, back, or anywhere.
    Forward(u32),
    Back(u32),
    Jump(u64),
}

/// How the engine is set up.
#[derive(Arbitrary, Debug)]
struct Setup {
    method: u8,
    named_values: bool,
    external_wind: bool,
    wind_messages: u8,
    system_id: u8,
    target_system: u8,
    target_component: u8,
    max_airflow_mps: u8,
}

fn engine_config(s: &Setup) -> Config {
    let mut f = ConfigFile::default();
    let methods = [
        ServiceMethod::Auto,
        ServiceMethod::Triangle,
        ServiceMethod::Method1,
        ServiceMethod::Method2,
        ServiceMethod::Fit1,
        ServiceMethod::Fit2,
        ServiceMethod::Fit,
    ];
    f.service.method = methods[usize::from(s.method) % methods.len()];
    f.service.named_values = s.named_values;
    f.service.external_wind = s.external_wind;
    f.service.max_airflow_mps = f64::from(s.max_airflow_mps % 32);
    let wm = [
        WindMessages::Auto,
        WindMessages::WindCov,
        WindMessages::Wind,
        WindMessages::Both,
    ];
    f.output.wind_messages = wm[usize::from(s.wind_messages) % wm.len()];
    f.link.system_id = s.system_id % 4;
    f.link.target_system = s.target_system % 4;
    f.link.target_component = s.target_component % 3;
    Config::from_file(f, "<fuzz>").unwrap_or_else(|_| Config::default_config())
}

struct Rig {
    engine: Engine,
    out: tokio::sync::mpsc::Receiver<Raw>,
    snapshot: tokio::sync::watch::Receiver<flowshadow::service::engine::Snapshot>,
    n: usize,
    t_us: u64,
    frame_t_us: u64,
}

impl Rig {
    fn new(config: &Config) -> Self {
        let cal = Calibration::identity(&config.geometry, 5.5);
        let core = Core::new(config, cal);
        let (tx, out) = tokio::sync::mpsc::channel(64);
        let (engine, snapshot, _state) = Engine::new(config, core, Clock::start(), tx);
        Self {
            engine,
            out,
            snapshot,
            n: config.geometry.len(),
            t_us: 0,
            frame_t_us: 0,
        }
    }

    fn feed_bytes(&mut self, bytes: &[u8]) {
        let (frames, _skipped) = parse_frames(bytes);
        for raw in &frames {
            self.engine.on_raw(self.t_us, raw);
        }
        self.drain();
    }

    /// What the engine queued: every frame it sends must be one whole,
    /// valid frame that our own decoder reads.
    fn drain(&mut self) {
        while let Ok(raw) = self.out.try_recv() {
            let bytes = raw_bytes(&raw);
            let (back, skipped) = parse_frames(bytes);
            assert_eq!(
                back.len(),
                1,
                "a frame the engine sends does not parse back: {bytes:02x?}"
            );
            assert_eq!(
                skipped, 0,
                "a frame the engine sends has extra bytes: {bytes:02x?}"
            );
            let _ = codec::decode(&back[0]);
        }
        let s = self.snapshot.borrow();
        assert!(s.statustexts.len() <= 64);
        assert!(s.latencies_us.len() <= 4096);
    }

    fn frame(&mut self, f: &FrameSpec) {
        self.frame_t_us = if f.back {
            self.frame_t_us.saturating_sub(u64::from(f.dt_us))
        } else {
            self.frame_t_us.saturating_add(u64::from(f.dt_us))
        };
        let mut frame = Frame::new(self.n);
        frame.time_us = self.frame_t_us;
        for (slot, s) in frame.samples.iter_mut().zip(&f.samples) {
            *slot = s.map(|v| v.map(Val::mt));
        }
        // As long as the array, or shorter (a source that does not know).
        frame.full_scale = f
            .full_scale
            .iter()
            .take(self.n)
            .map(|o| {
                o.map(|(raw, axes)| FullScale {
                    raw_mt: raw.map(Val::mt),
                    axes,
                })
            })
            .collect();
        self.engine.on_frame(&frame);
        self.drain();
    }
}

/// Bytes off the link into the service engine: first all of `data` as a
/// datagram (MAVLink 1 and 2 frames, garbage skipped), then the same bytes
/// read as a script of events (frames from bytes, hand-built frames with
/// good CRCs, the dialect's messages with arbitrary fields, array frames,
/// housekeeping, clock steps back and forth).
pub fn mavlink_input(data: &[u8]) {
    // One engine for both readings (building its core is most of the cost).
    let mut u = Unstructured::new(data);
    let config = match Setup::arbitrary(&mut u) {
        Ok(setup) => engine_config(&setup),
        Err(_) => Config::default_config(),
    };
    let mut rig = Rig::new(&config);
    rig.feed_bytes(data);
    let mut seq = 0u8;
    for _ in 0..256 {
        let Ok(ev) = Event::arbitrary(&mut u) else { break };
        seq = seq.wrapping_add(1);
        match ev {
            Event::Bytes(b) => rig.feed_bytes(&b),
            Event::Hand { sys, comp, frame } => rig.feed_bytes(&frame.bytes(seq, sys, comp)),
            Event::Msg { sys, comp, msg } => {
                let h = MavHeader {
                    system_id: u32::from(sys),
                    component_id: comp,
                    sequence: seq,
                };
                let raw = msg.encode(h);
                rig.engine.on_raw(rig.t_us, &raw);
                rig.drain();
            }
            Event::Frame(f) => rig.frame(&f),
            Event::Housekeeping => {
                rig.engine.housekeeping();
                rig.drain();
            }
            Event::Heartbeat => {
                rig.engine.heartbeat();
                rig.drain();
            }
            Event::SourceSays(text) => {
                rig.engine.on_source_event(&text);
                rig.drain();
            }
            Event::Forward(d) => rig.t_us = rig.t_us.saturating_add(u64::from(d)),
            Event::Back(d) => rig.t_us = rig.t_us.saturating_sub(u64::from(d)),
            Event::Jump(t) => rig.t_us = t,
        }
    }
}

// ---------------------------------------------------------------------------
// tlog_reader
// ---------------------------------------------------------------------------

/// A reader that hands out at most `step` bytes a call, and says
/// `Interrupted` every third call (as a pipe or a signal may).
struct Trickle<'a> {
    data: &'a [u8],
    step: usize,
    calls: u32,
}

impl Read for Trickle<'_> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.calls += 1;
        if self.calls % 3 == 0 {
            return Err(std::io::ErrorKind::Interrupted.into());
        }
        let n = self.step.min(buf.len()).min(self.data.len());
        buf[..n].copy_from_slice(&self.data[..n]);
        self.data = &self.data[n..];
        Ok(n)
    }
}

fn read_all<R: Read>(mut r: TlogReader<R>) -> (Vec<TlogRecord>, TlogStats) {
    let mut out = vec![];
    while let Some(rec) = r.next_record().expect("reading from memory cannot fail") {
        out.push(rec);
    }
    (out, r.into_stats())
}

/// Any bytes as a `.tlog`, through what `replay --tlog` uses: the streaming
/// reader (whole, and in small reads), the flight's summaries, and the merge
/// that `run --record-tlog` relies on.
pub fn tlog_reader(data: &[u8]) {
    let (records, stats) = tlog::read_slice(data);
    // The module's promise: every byte is counted exactly once.
    assert_eq!(stats.bytes, data.len() as u64, "{stats:?}");
    assert_eq!(
        stats.bytes,
        stats.record_bytes + stats.skipped_frame_bytes + stats.garbage_bytes + stats.truncated_tail_bytes,
        "{stats:?}"
    );
    assert_eq!(stats.records, records.len() as u64);
    let mut end = 0u64;
    for r in &records {
        // Records are where they say they are, in order, byte for byte.
        assert!(r.offset >= end, "records overlap at {}", r.offset);
        let at = r.offset as usize;
        let ts = &data[at..at + tlog::TIMESTAMP_LEN];
        assert_eq!(u64::from_be_bytes(ts.try_into().unwrap()), r.time_us);
        let f = at + tlog::TIMESTAMP_LEN;
        assert_eq!(&data[f..f + r.raw.len()], &r.raw[..]);
        assert!(tlog::check_frame(&r.raw).is_ok());
        assert_eq!(tlog::frame_len(&r.raw), Some(r.raw.len()));
        assert!(
            r.name.is_some(),
            "a record without a name is only handed out under keep_unknown"
        );
        end = f as u64 + r.raw.len() as u64;
        // What replay does with each record.
        let _ = parse_frames(&r.raw);
    }
    let _ = stats.to_string();
    let _ = stats.problems();
    assert_eq!(stats.is_clean(), stats.problems().is_empty());

    // How the bytes arrive must not change what is read.
    let step = usize::from(data.first().copied().unwrap_or(0) % 64) + 1;
    let trickle = Trickle { data, step, calls: 0 };
    let (again, stats2) = read_all(TlogReader::new(trickle));
    // (Compared without the decoded messages: NaN fields are never equal.)
    let key = |r: &TlogRecord| {
        (
            r.offset,
            r.time_us,
            r.msg_id,
            r.name,
            r.raw.clone(),
            r.message.is_some(),
        )
    };
    assert!(
        again.iter().map(key).eq(records.iter().map(key)),
        "reading in {step}-byte pieces changed the records"
    );
    assert_eq!(
        stats2, stats,
        "reading in {step}-byte pieces changed the statistics"
    );

    // Unknown ids handed out: the same records with good CRCs, and more.
    let (all, stats3) = read_all(TlogReader::new(data).keep_unknown(true));
    assert_eq!(stats3.bytes, data.len() as u64);
    assert!(all.len() >= records.len());

    // The summaries replay makes of a flight.
    let system = records.iter().find_map(|r| match &r.message {
        Some(Msg::HEARTBEAT(h))
            if h.autopilot != dialect::MavAutopilot::MAV_AUTOPILOT_INVALID
                && h.mavtype != dialect::MavType::MAV_TYPE_GCS =>
        {
            Some(r.header.system_id)
        }
        _ => None,
    });
    if let Some(system) = system {
        let mut continuous = records.clone();
        let stretches = flowshadow::replay::continuous_stretches(&mut continuous);
        assert_eq!(stretches.is_empty(), records.is_empty());
        let flight = flowshadow::replay::Flight {
            records: continuous,
            stats: stats.clone(),
            system,
            stretches,
        };
        let _ = flight.sim_wind();
        let _ = flight.autopilot_wind();
        let _ = flight.armed();
        if let Some((t0, t1)) = flight.span() {
            assert!(t0 <= t1);
            let _ = flight.shift_at(t0);
        }
    }

    // The merge: the log's own frames put back in, in time order.
    let mut frames: Vec<(u64, Vec<u8>)> = records
        .iter()
        .take(8)
        .map(|r| (r.time_us, r.raw.clone()))
        .collect();
    frames.sort_by_key(|f| f.0);
    let mut out = Vec::new();
    if let Ok(m) = tlog::insert_frames(data, frames.clone(), &mut out) {
        assert_eq!(m.inserted, frames.len() as u64);
        let (merged, _) = tlog::read_slice(&out);
        let _ = merged.len();
    }
}

// ---------------------------------------------------------------------------
// csv_inputs
// ---------------------------------------------------------------------------

/// Any bytes as the CSV inputs of `estimate`: an array recording (the part
/// before the first NUL byte, or all) and a phi1 file (the part after it,
/// or all), read with and without `--skip-bad`, then run through the
/// offline pipeline as `flowshadow estimate` does.
pub fn csv_inputs(data: &[u8]) {
    let (array, phi1) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, data),
    };
    let config = Config::default_config();
    let g = &config.geometry;

    let mut track = None;
    for skip_bad in [false, true] {
        let Ok((mut t, skipped)) = Phi1Track::read(phi1, "phi1.csv", skip_bad) else {
            continue;
        };
        if !skip_bad {
            assert_eq!(skipped.count, 0);
        }
        track = Some(t.clone());
        let len = t.len();
        assert_eq!(t.is_empty(), len == 0);
        // Looked up in time order, as estimate does.
        for k in 0..16u64 {
            if let Some(f) = t.at(k * 1_000_003) {
                assert!(f.phi1_rad.is_finite());
                assert!(f.v1_mps.is_none_or(|v| v.is_finite() && v >= 0.0));
            }
        }
    }

    for skip_bad in [false, true] {
        // A small buffer, so lines cross the reader's refills.
        let r = std::io::BufReader::with_capacity(7, array);
        let Ok(mut reader) = ArrayReader::new(r, "array.csv", g, skip_bad) else {
            continue;
        };
        let absent = reader.absent_whiskers(g);
        let mut frame = Frame::new(g.len());
        let mut last = 0u64;
        while let Ok(true) = reader.next_frame(&mut frame) {
            assert_eq!(frame.samples.len(), g.len());
            assert!(
                frame.time_us >= last,
                "time went back: {} after {last}",
                frame.time_us
            );
            last = frame.time_us;
            for (i, s) in frame.samples.iter().enumerate() {
                if let Some(s) = s {
                    assert!(s[0].is_finite() && s[1].is_finite(), "whisker {i}: {s:?}");
                    assert!(!absent.contains(&g.id(i)));
                }
            }
        }
        let _ = reader.skipped();
    }

    // `estimate`: the pipeline over the whole recording.
    for (method, with_phi1) in [(Method::Single, false), (Method::Auto, true)] {
        let r = std::io::BufReader::new(array);
        let Ok(mut reader) = ArrayReader::new(r, "array.csv", g, true) else {
            break;
        };
        let mut pipeline = config.pipeline(Calibration::identity(g, 5.5), method);
        let mut writer = EstimateWriter::new(std::io::sink(), true).expect("a sink");
        let mut t = track.clone().filter(|_| with_phi1);
        let _ = flowshadow::io::offline::estimate(&mut reader, &mut pipeline, t.as_mut(), &mut writer, g);
    }
}

// ---------------------------------------------------------------------------
// toml_inputs
// ---------------------------------------------------------------------------

fn check_calibration(text: &str, g: &Geometry) {
    let Ok(cal) = Calibration::parse(text, "cal.toml", g) else {
        return;
    };
    assert_eq!(cal.whiskers.len(), g.len());
    assert!(cal.speed_mps.is_finite() && cal.speed_mps > 0.0);
    for w in &cal.whiskers {
        // A calibration that loads maps any finite reading to a finite one.
        assert!(w.offset.iter().all(|v| v.is_finite()), "{w:?}");
        assert!(w.matrix.iter().all(|v| v.is_finite()), "{w:?}");
        if let Some(z) = w.z {
            assert!(z.offset_mt.is_finite() && z.gain_mt.is_finite(), "{w:?}");
            assert!(z.gain_mt.abs() >= MIN_Z_MT, "{w:?}");
        }
    }
    // Written back and read again: the same calibration.
    let file: CalibrationFile = toml::from_str(text).expect("parsed once");
    let again = Calibration::parse(&file.to_toml(), "again.toml", g).expect("a calibration's own TOML loads");
    assert!(again == cal, "the calibration changed when written back");
    let _ = cal.z_summary();
}

/// Any bytes as the two TOML files: a config (parsed and validated, written
/// back, and, when valid, a service core built from it) and a calibration
/// (against the default 2x2 array and a 7-whisker hex one).
pub fn toml_inputs(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    if let Ok(config) = Config::parse(&text, "fuzz.toml") {
        // What `config` writes must load again, unchanged.
        let written = config.to_toml();
        let again = Config::parse(&written, "again.toml")
            .unwrap_or_else(|e| panic!("a valid config's own TOML is refused: {e}\n{written}"));
        assert_eq!(again.to_toml(), written, "the config changed when written back");
        assert_eq!(again.geometry, config.geometry);
        // A valid config starts a service: the core and the offline pipeline.
        let cal = Calibration::identity(&config.geometry, 5.5);
        let mut core = Core::new(&config, cal.clone());
        let mut frame = Frame::new(config.geometry.len());
        for (i, s) in frame.samples.iter_mut().enumerate() {
            *s = Some([i as f64 * 0.3, 1.0 - i as f64 * 0.2, 0.0]);
        }
        for k in 0..config.file.signal.window.min(8) as u64 + 1 {
            frame.time_us = k * 10_000;
            let _ = core.on_frame(&frame);
        }
        let mut pipeline = config.pipeline(cal, config.file.estimator.method);
        let _ = pipeline.push(&frame, None);
    }
    check_calibration(&text, &Geometry::default_2x2());
    if let Ok(hex) = Geometry::hex7(35.0, 15.0) {
        check_calibration(&text, &hex);
    }
}

// ---------------------------------------------------------------------------
// serial_lines
// ---------------------------------------------------------------------------

/// Any bytes as the Arduino's serial stream: each line through the pure
/// parser (a frame line written back must parse to the same frame), then
/// the whole stream through the reader task the service runs.
pub fn serial_lines(data: &[u8]) {
    use flowshadow::sensor::serial::{self, Line, SerialReader};
    let g = Geometry::default_2x2();
    for line in data.split(|&b| b == b'\n') {
        let text = String::from_utf8_lossy(line);
        match serial::parse_line(&text) {
            Ok(Line::Frame(df)) => {
                let back = serial::format_frame(&df);
                assert_eq!(serial::parse_line(&back), Ok(Line::Frame(df.clone())), "{back}");
                if let Ok(f) = df.to_frame(&g, 7) {
                    assert_eq!(f.samples.len(), g.len());
                }
                for (_, b) in &df.whiskers {
                    if let Some(b) = b {
                        let _ = serial::saturated(b);
                    }
                }
            }
            Ok(Line::Hello(h)) => {
                let _ = h.firmware.len();
            }
            Ok(Line::Status(s)) => {
                let _ = s.text.len();
            }
            Err(e) => {
                let _ = e.to_string();
            }
        }
    }

    // The same bytes, line by line, through the reader's handler.
    let mut t = 0u64;
    let mut reader = SerialReader::new(g.clone(), move || {
        t += 1000;
        t
    });
    for line in data.split(|&b| b == b'\n') {
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        if let Some(f) = reader.handle_line(line, line.len() > serial::MAX_LINE) {
            assert_eq!(f.samples.len(), g.len());
        }
    }
    let _ = reader.counters().snapshot();

    // And as the service reads a port: the async reader task.
    let rt = tokio::runtime::Builder::new_current_thread()
        .build()
        .expect("a runtime");
    rt.block_on(async {
        let (frames_tx, mut frames_rx) = tokio::sync::mpsc::channel::<Frame>(4);
        let (events_tx, mut events_rx) = tokio::sync::mpsc::channel(4);
        let mut t = 0u64;
        let reader = SerialReader::new(g.clone(), move || {
            t += 1000;
            t
        })
        .with_events(events_tx);
        let counters = reader.counters();
        let consume = async {
            let mut n = 0u64;
            while let Some(f) = frames_rx.recv().await {
                assert_eq!(f.samples.len(), g.len());
                n += 1;
                while let Ok(e) = events_rx.try_recv() {
                    let _ = e.status_text();
                }
            }
            n
        };
        let (end, n) = tokio::join!(reader.run(data, frames_tx), consume);
        assert!(matches!(end, serial::SerialEnd::Eof), "{end:?}");
        let s = counters.snapshot();
        assert_eq!(s.frames, n);
        // Every line is one of these.
        assert_eq!(
            s.frames + s.bad_lines + s.hellos + s.status_lines,
            s.lines,
            "{s:?}"
        );
    });
}

// ---------------------------------------------------------------------------
// tle493d_decode
// ---------------------------------------------------------------------------

#[derive(Debug, Clone, Copy, PartialEq)]
struct BusError(embedded_hal::i2c::ErrorKind);

impl embedded_hal::i2c::Error for BusError {
    fn kind(&self) -> embedded_hal::i2c::ErrorKind {
        self.0
    }
}

/// A scripted I2C bus: a register file per address that keeps what is
/// written, and a script (the fuzz input) that says, transfer by transfer,
/// whether it fails and how, what the data registers hold, and which bits
/// of a read flip. Once the script runs out every transfer fails, so every
/// loop over the bus ends.
struct ScriptBus<'a> {
    u: Unstructured<'a>,
    regs: std::collections::HashMap<u8, [u8; reg::MAP_LEN]>,
}

impl embedded_hal::i2c::ErrorType for ScriptBus<'_> {
    type Error = BusError;
}

impl embedded_hal::i2c::I2c for ScriptBus<'_> {
    fn transaction(
        &mut self,
        address: u8,
        operations: &mut [embedded_hal::i2c::Operation<'_>],
    ) -> Result<(), Self::Error> {
        use embedded_hal::i2c::{ErrorKind, NoAcknowledgeSource, Operation};
        let nack = BusError(ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address));
        if self.u.is_empty() {
            return Err(nack);
        }
        let verdict: u8 = self.u.arbitrary().map_err(|_| nack)?;
        match verdict {
            0..=7 => return Err(nack),
            8..=9 => return Err(BusError(ErrorKind::NoAcknowledge(NoAcknowledgeSource::Data))),
            10 => return Err(BusError(ErrorKind::ArbitrationLoss)),
            11 => return Err(BusError(ErrorKind::Bus)),
            12 => return Err(BusError(ErrorKind::Other)),
            _ => {}
        }
        let corrupt = verdict < 48;
        let regs = self.regs.entry(address).or_insert([0; reg::MAP_LEN]);
        for op in operations.iter_mut() {
            match op {
                Operation::Write(bytes) => {
                    if let Some((&first, rest)) = bytes.split_first() {
                        if rest.is_empty() {
                            // A mux's control byte, or a register pointer.
                            regs[0] = first;
                        }
                        for (k, v) in rest.iter().enumerate() {
                            if let Some(r) = regs.get_mut(usize::from(first) + k) {
                                *r = *v;
                            }
                        }
                    }
                }
                Operation::Read(buf) => {
                    for (k, b) in buf.iter_mut().enumerate() {
                        let kept = regs.get(k).copied().unwrap_or(0);
                        // The data registers (0x00..=0x06) come from the script.
                        let mut v = if k < reg::SAMPLE_LEN {
                            self.u.arbitrary().unwrap_or(0xFF)
                        } else {
                            kept
                        };
                        if corrupt {
                            v ^= self.u.arbitrary::<u8>().unwrap_or(0);
                        }
                        *b = v;
                    }
                }
            }
        }
        Ok(())
    }
}

fn check_sample(s: &tle493d::Sample, range: Range) {
    let lsb = range.lsb_mt();
    for (r, b) in s.raw.iter().zip(s.b_mt) {
        assert!((-2048..=2047).contains(r), "{s:?}");
        assert!(b.is_finite() && b.abs() <= 2048.0 * lsb, "{s:?}");
    }
    assert!(s.temp_c.is_finite(), "{s:?}");
    assert!(s.frame <= 3, "{s:?}");
    let _ = s.saturated();
}

/// Any bytes as TLE493D register contents: every 7-byte piece decoded as a
/// sample (both ranges), every 23-byte piece as a register map for the
/// parity helpers, then a scripted bus under the driver, the array reader
/// (mux and several sensors) and the probe.
pub fn tle493d_decode(data: &[u8]) {
    for chunk in data.chunks_exact(reg::SAMPLE_LEN) {
        let s: &[u8; reg::SAMPLE_LEN] = chunk.try_into().unwrap();
        for range in [Range::Full, Range::Short] {
            match tle493d::decode_sample::<BusError>(s, range) {
                Ok(sample) => {
                    assert!(tle493d::bus_parity_ok(s));
                    check_sample(&sample, range);
                }
                Err(e) => {
                    let _ = e.to_string();
                    let _ = e.needs_reinit();
                }
            }
        }
    }
    for chunk in data.chunks_exact(reg::MAP_LEN + 2) {
        let map: &[u8; reg::MAP_LEN] = chunk[..reg::MAP_LEN].try_into().unwrap();
        let (a, b) = (chunk[reg::MAP_LEN], chunk[reg::MAP_LEN + 1]);
        let c = tle493d::with_config_parity(map, a);
        // CP is not counted in its own parity: setting it is stable.
        assert_eq!(tle493d::with_config_parity(map, c), c);
        let m = tle493d::with_fuse_parity(a, b);
        assert_eq!(tle493d::with_fuse_parity(m, b), m);
    }

    let mut u = Unstructured::new(data);
    let Ok((addr, range, low_power, attempts, stuck)) = <(u8, bool, bool, u8, u8)>::arbitrary(&mut u) else {
        return;
    };
    let addresses = [0x35, 0x22, 0x78, 0x44, 0x36];
    let sensor = Tle493dConfig {
        address: addresses[usize::from(addr) % addresses.len()],
        range: if range { Range::Short } else { Range::Full },
        mode: if low_power {
            tle493d::Mode::LowPower
        } else {
            tle493d::Mode::MasterControlled
        },
        init_attempts: u32::from(attempts % 5),
        stuck_limit: u32::from(stuck % 10),
    };
    let script = u.take_rest();
    let bus = |data| ScriptBus {
        u: Unstructured::new(data),
        regs: Default::default(),
    };

    // The driver alone.
    let mut i2c = bus(script);
    let mut d = Tle493d::new(sensor);
    for _ in 0..64 {
        if !d.is_initialised() {
            match d.init(&mut i2c) {
                Ok(info) => {
                    let _ = (info.type_bits(), info.hardware_version());
                    assert!(d.is_initialised());
                }
                Err(e) => {
                    let _ = e.to_string();
                    let _ = e.is_address_nack();
                    assert!(!d.is_initialised());
                }
            }
        }
        match d.read(&mut i2c) {
            Ok(s) => check_sample(&s, sensor.range),
            Err(e) => {
                if e.needs_reinit() {
                    d.invalidate();
                }
            }
        }
        if i2c.u.is_empty() {
            break;
        }
    }
    let _ = d.hangups();

    // The array reader: three whiskers behind the mux.
    use flowshadow::sensor::array::{self, ReaderConfig, WhiskerChannel};
    let whiskers = [(1, 0), (2, 3), (3, 7)].map(|(id, channel)| WhiskerChannel { id, channel });
    let config = ReaderConfig {
        sensor,
        dead_after: u32::from(stuck % 4),
        retry_dead_us: u64::from(attempts) * 1000,
        deselect_after_cycle: range,
        ..ReaderConfig::default()
    };
    let clock = flowshadow::sensor::SteppingClock::new(0, 700);
    if let Ok(mut reader) = array::ArrayReader::new(bus(script), &whiskers, config, clock) {
        let mut events = vec![];
        for _ in 0..24 {
            let f = reader.cycle(&mut events);
            assert_eq!(f.samples.len(), whiskers.len());
            for s in f.samples.iter().flatten() {
                assert!(s.iter().all(|v| v.is_finite() || v.is_nan()));
            }
            if reader.bus().u.is_empty() {
                break;
            }
        }
        assert_eq!(reader.status().len(), whiskers.len());
        for e in &events {
            let _ = e.status_text();
        }
    }

    // The probe, over the same script.
    let mut clock = flowshadow::sensor::SteppingClock::new(0, 250);
    let pc = flowshadow::sensor::probe::ProbeConfig {
        sensor,
        channels: vec![0, 3, 7],
        rate_duration_us: 5_000,
        max_reads: 16,
        ..flowshadow::sensor::probe::ProbeConfig::default()
    };
    let report =
        flowshadow::sensor::probe::probe(&mut bus(script), &mut clock, Some(&Geometry::default_2x2()), &pc);
    let _ = report.ok();
}
