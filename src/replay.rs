//! `flowshadow replay`: the service against a recorded flight.
//!
//! The recorded vehicle is played into the **same service code as `run`**
//! ([`crate::service::spawn_with`]) over an in-memory transport, on a
//! virtual clock: a single-threaded tokio runtime with paused time, which
//! jumps to the next timer whenever every task is idle. So the whole
//! service (link task, engine with its schedule, sim source at 100 Hz) runs
//! as fast as the machine allows, deterministically, on the log's clock.
//!
//! - The vehicle is the system of the first autopilot HEARTBEAT; only its
//!   frames are played (a ground station's or a recorder's are not).
//! - **Truth**: `--wind-ned`, or else ArduPilot SITL's SIM_WIND_SPD and
//!   SIM_WIND_DIR parameters in the log (PARAM_VALUE; SIM_WIND_DIR is the
//!   direction the wind comes **from**).
//! - **The autopilot's own estimate**, when the log has one: ArduPilot's WIND
//!   (direction **from**, speed) or PX4's WIND_COV (toward north, east).
//! - **Scores**, over the armed part of the flight (the whole log when it
//!   never arms): median and p90 direction and speed error against the truth,
//!   and the time from arming until the estimate's 5 s rolling median errors
//!   stay within 10 deg and 1 m/s for the rest of the flight.
//! - `--serve` plays the vehicle live instead, at the recorded pace, as if it
//!   were the autopilot.

use crate::io::config::{Config, SourceKind};
use crate::io::tlog::{TlogReader, TlogRecord, TlogStats};
use crate::link::{dialect, parse_frames, raw_bytes, LinkError, MemTransport, Msg, Raw, Transport};
use crate::service::{self, CancellationToken, Clock};
use nalgebra::Vector2;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Why a replay failed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The tlog.
    #[error(transparent)]
    Tlog(#[from] crate::io::tlog::TlogError),
    /// Nothing to replay.
    #[error("{0}")]
    Empty(String),
    /// The service would not start.
    #[error(transparent)]
    Service(#[from] service::ServiceError),
    /// I/O.
    #[error("{0}")]
    Io(String),
    /// The array recording.
    #[error(transparent)]
    Recording(#[from] crate::io::recording::RecordingError),
    /// The array recording's stamps are not on the log's clock, and no
    /// comment states their clock.
    #[error(
        "{path}: its stamps ({rec}) are not on the log's clock ({log}, UNIX time) and it does not state its clock \
         (no `# clock: unix_us` or `# clock_offset_us: N` comment; a recording by an older version, or by `flowshadow record`?): \
         record the array on the log's clock with `flowshadow run --record-tlog flight.tlog --record-array rec.csv`, \
         or say where the recording starts in the log with --array-offset SECONDS \
         (--array-offset 0 plays its first frame at the log's first record, as older versions did)"
    )]
    ArrayClock {
        /// The recording.
        path: String,
        /// Its span, s.
        rec: String,
        /// The log's span, s.
        log: String,
    },
    /// The array recording and the log do not overlap.
    #[error("{path}: the recording ({rec}) does not overlap the log ({log}), both on the log's clock (UNIX time): {hint}")]
    ArrayOutside {
        /// The recording.
        path: String,
        /// Its span on the log's clock, s.
        rec: String,
        /// The log's span, s.
        log: String,
        /// What to do.
        hint: String,
    },
    /// The array recording has no frames.
    #[error("{0}: the array recording has no frames")]
    ArrayEmpty(String),
}

/// A span of UNIX (or other) microseconds, in seconds, for messages.
fn span_s(from_us: i64, to_us: i64) -> String {
    format!("{:.3} s to {:.3} s", from_us as f64 / 1e6, to_us as f64 / 1e6)
}

/// A recorded flight, read whole.
pub struct Flight {
    /// Every record.
    pub records: Vec<TlogRecord>,
    /// What the reader counted and skipped.
    pub stats: TlogStats,
    /// The vehicle's system id.
    pub system: u32,
    /// The stretches of the log between steps back of the recorder's
    /// clock ([`continuous_stretches`]), in order; one when it never
    /// stepped back.
    pub stretches: Vec<Stretch>,
}

/// Read a tlog and find the vehicle.
pub fn load(path: &Path) -> Result<Flight, ReplayError> {
    let mut reader = TlogReader::open(path)?;
    let mut records = vec![];
    while let Some(r) = reader.next_record()? {
        records.push(r);
    }
    let stats = reader.into_stats();
    let stretches = continuous_stretches(&mut records);
    let steps = stretches.len().saturating_sub(1);
    if steps > 0 {
        tracing::warn!(
            "{}: the recorder's clock stepped back {steps} time(s); replayed as continuous from each step",
            path.display()
        );
    }
    let system = records
        .iter()
        .find_map(|r| match &r.message {
            Some(Msg::HEARTBEAT(h))
                if h.autopilot != dialect::MavAutopilot::MAV_AUTOPILOT_INVALID
                    && h.mavtype != dialect::MavType::MAV_TYPE_GCS =>
            {
                Some(r.header.system_id)
            }
            _ => None,
        })
        .ok_or_else(|| ReplayError::Empty(format!("{}: no autopilot HEARTBEAT", path.display())))?;
    Ok(Flight {
        records,
        stats,
        system,
        stretches,
    })
}

/// A step back of the recorder's clock larger than this is a clock step,
/// not records out of order, us.
pub const STEP_BACK_US: u64 = 1_000_000;

/// Make the log's stamps continuous across steps back of the recorder's
/// clock (a ground station whose wall clock NTP set back): every record
/// after a step is shifted forward so the log goes on from where it was,
/// instead of everything after it playing at once. Returns the steps.
/// Steps forward are kept (they cannot be told from a link that was quiet).
pub fn continuous_stamps(records: &mut [TlogRecord]) -> usize {
    continuous_stretches(records).len().saturating_sub(1)
}

/// A stretch of a log between steps back of the recorder's clock: its
/// stamps as recorded, and the shift [`continuous_stamps`] added to them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stretch {
    /// The earliest stamp as recorded, us.
    pub from_us: u64,
    /// The latest stamp as recorded, us.
    pub to_us: u64,
    /// Added to its stamps, us.
    pub shift_us: u64,
}

/// [`continuous_stamps`], returning the stretches (none for no records).
pub fn continuous_stretches(records: &mut [TlogRecord]) -> Vec<Stretch> {
    let (mut shift, mut newest) = (0u64, None::<u64>);
    let mut stretches: Vec<Stretch> = vec![];
    for r in records.iter_mut() {
        let raw = r.time_us;
        let t = raw.saturating_add(shift);
        let stepped = newest.is_some_and(|n| t + STEP_BACK_US < n);
        if stepped {
            shift += newest.unwrap_or(t) - t;
        }
        match stretches.last_mut() {
            Some(s) if !stepped => {
                s.from_us = s.from_us.min(raw);
                s.to_us = s.to_us.max(raw);
            }
            _ => stretches.push(Stretch {
                from_us: raw,
                to_us: raw,
                shift_us: shift,
            }),
        }
        r.time_us = raw.saturating_add(shift);
        newest = Some(newest.map_or(r.time_us, |n: u64| n.max(r.time_us)));
    }
    stretches
}

impl Flight {
    /// The vehicle's records (its system, not our component 191).
    pub fn vehicle(&self) -> impl Iterator<Item = &TlogRecord> {
        self.records
            .iter()
            .filter(move |r| r.header.system_id == self.system && r.header.component_id != 191)
    }

    /// The simulated wind from ArduPilot SITL's parameters, toward (N, E).
    pub fn sim_wind(&self) -> Option<Vector2<f64>> {
        let (mut spd, mut dir) = (None, None);
        for r in &self.records {
            if let Some(Msg::PARAM_VALUE(p)) = &r.message {
                match p.param_id.to_str().unwrap_or("").trim_end_matches('\0') {
                    "SIM_WIND_SPD" => spd = Some(p.param_value as f64),
                    "SIM_WIND_DIR" => dir = Some(p.param_value as f64),
                    _ => {}
                }
            }
        }
        Some(crate::core::frames::wind_from(spd?, dir?))
    }

    /// The autopilot's own wind estimates: (time us, toward N/E), and whose.
    pub fn autopilot_wind(&self) -> (Vec<(u64, Vector2<f64>)>, &'static str) {
        let mut ardu = vec![];
        let mut px4 = vec![];
        for r in self.vehicle() {
            match &r.message {
                Some(Msg::WIND(w)) => ardu.push((
                    r.time_us,
                    crate::core::frames::wind_from(w.speed as f64, w.direction as f64),
                )),
                Some(Msg::WIND_COV(w)) if w.wind_x.is_finite() => {
                    px4.push((r.time_us, Vector2::new(w.wind_x as f64, w.wind_y as f64)))
                }
                _ => {}
            }
        }
        if ardu.len() >= px4.len() {
            (ardu, "ArduPilot WIND")
        } else {
            (px4, "PX4 WIND_COV")
        }
    }

    /// First armed and last armed HEARTBEAT times.
    pub fn armed(&self) -> Option<(u64, u64)> {
        let mut t: Option<(u64, u64)> = None;
        for r in self.vehicle() {
            if let Some(Msg::HEARTBEAT(h)) = &r.message {
                if h.base_mode
                    .contains(dialect::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
                {
                    t = Some((t.map_or(r.time_us, |x| x.0), r.time_us));
                }
            }
        }
        t
    }

    /// The shift [`continuous_stamps`] gave the log's stamps around
    /// `unix_us` (as recorded): that of the earliest stretch whose stamps
    /// span it, else of the latest one starting before it (0 before the
    /// log). A recorder whose clock was read once, at its start (the array
    /// recorder's), takes the shift of the stretch it started in.
    pub fn shift_at(&self, unix_us: u64) -> u64 {
        let s = &self.stretches;
        s.iter()
            .find(|s| s.from_us <= unix_us && unix_us <= s.to_us)
            .or_else(|| s.iter().rev().find(|s| s.from_us <= unix_us))
            .map_or(0, |s| s.shift_us)
    }

    /// Earliest and latest vehicle record times (a damaged log may hold a
    /// record out of order: times are never assumed sorted).
    pub fn span(&self) -> Option<(u64, u64)> {
        let t0 = self.vehicle().map(|r| r.time_us).min()?;
        let t1 = self.vehicle().map(|r| r.time_us).max()?;
        Some((t0, t1))
    }
}

/// One of our estimates, as the autopilot received it.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Log time, us (Unix).
    pub time_us: u64,
    /// Method code (FS_METHOD: 1 triangle, 2 Method 1, 3 Method 2).
    pub method: f32,
    /// Wind toward (N, E).
    pub wind_ne: Vector2<f64>,
    /// `horiz_accuracy`.
    pub accuracy: f64,
    /// The WIND_COV frame, as sent.
    pub frame: Vec<u8>,
}

/// Errors of a stream of estimates against the truth.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Score {
    /// Estimates scored.
    pub n: usize,
    /// Median direction error, deg.
    pub dir_median: f64,
    /// 90th percentile direction error, deg.
    pub dir_p90: f64,
    /// Median speed error, m/s.
    pub speed_median: f64,
    /// 90th percentile speed error, m/s.
    pub speed_p90: f64,
    /// Seconds from the window's start until the estimate stays within
    /// 10 deg and 1 m/s.
    pub converge_s: Option<f64>,
}

fn pct(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// Score estimates `(time, wind)` against `truth` within `[t0, t1]`.
pub fn score(est: &[(u64, Vector2<f64>)], truth: Vector2<f64>, t0: u64, t1: u64) -> Score {
    let inside: Vec<&(u64, Vector2<f64>)> = est.iter().filter(|e| e.0 >= t0 && e.0 <= t1).collect();
    let errs: Vec<(u64, f64, f64)> = inside
        .iter()
        .map(|(t, w)| {
            let d = if truth.norm() > 0.5 {
                crate::core::angle::diff_deg(
                    crate::core::frames::toward_deg(w),
                    crate::core::frames::toward_deg(&truth),
                )
                .abs()
            } else {
                0.0
            };
            (*t, d, (w.norm() - truth.norm()).abs())
        })
        .collect();
    let mut dirs: Vec<f64> = errs.iter().map(|e| e.1).collect();
    let mut spds: Vec<f64> = errs.iter().map(|e| e.2).collect();
    // Converged: from the first time on which the median errors over every
    // later 5 s window stay within 10 deg and 1 m/s (single outliers of a
    // 5 Hz stream do not count, a wrong estimate held for seconds does).
    let rolling: Vec<(u64, bool)> = (0..errs.len())
        .map(|i| {
            let t = errs[i].0;
            let from = errs.partition_point(|e| e.0 + 5_000_000 < t);
            let mut d: Vec<f64> = errs[from..=i].iter().map(|e| e.1).collect();
            let mut v: Vec<f64> = errs[from..=i].iter().map(|e| e.2).collect();
            (t, pct(&mut d, 0.5) <= 10.0 && pct(&mut v, 0.5) <= 1.0)
        })
        .collect();
    let converge_s = match rolling.iter().rposition(|r| !r.1) {
        None => rolling.first().map(|r| r.0.saturating_sub(t0) as f64 / 1e6),
        Some(i) => rolling.get(i + 1).map(|r| r.0.saturating_sub(t0) as f64 / 1e6),
    };
    Score {
        n: errs.len(),
        dir_median: pct(&mut dirs, 0.5),
        dir_p90: pct(&mut dirs, 0.9),
        speed_median: pct(&mut spds, 0.5),
        speed_p90: pct(&mut spds, 0.9),
        converge_s,
    }
}

/// What a replay did.
pub struct Report {
    /// The flight.
    pub flight: Flight,
    /// The truth, and where it came from.
    pub truth: Option<(Vector2<f64>, &'static str)>,
    /// Our estimates.
    pub ours: Vec<Estimate>,
    /// The autopilot's, and whose.
    pub theirs: (Vec<(u64, Vector2<f64>)>, &'static str),
    /// Our score and theirs, when there is a truth.
    pub scores: Option<(Score, Option<Score>)>,
    /// Seconds of log.
    pub log_s: f64,
    /// Seconds of wall time.
    pub wall_s: f64,
    /// How the array recording was aligned, with `--array`.
    pub alignment: Option<Alignment>,
}

/// How an array recording plays against a log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Alignment {
    /// A frame stamped `s` plays at `s + shift_us` on the replay's clock
    /// (us from the log's first vehicle record); before 0 it is dropped.
    pub shift_us: i64,
    /// Where its first frame falls, s from the log's first record.
    pub start_s: f64,
    /// By its stamps (`false`: by `--array-offset`).
    pub by_stamps: bool,
}

/// Align the array recording at `path` with `flight`.
///
/// - `offset_s` given (`--array-offset`): the recording's first frame
///   plays that many seconds after the log's first vehicle record.
/// - Otherwise by the stamps: a frame stamped `T` in UNIX us (per its
///   `# clock: unix_us` or `# clock_offset_us: N` comment) plays at log
///   time `T` (moved as the log's own stamps were by
///   [`continuous_stamps`], for the stretch of the log the recording
///   started in); frames before the log's start are dropped. A recording
///   that states no clock is taken as UNIX when its stamps overlap the log
///   as recorded, and is an error otherwise ([`ReplayError::ArrayClock`]:
///   recordings by older versions and by `flowshadow record` count from
///   0).
/// - A recording that does not overlap the log is an error
///   ([`ReplayError::ArrayOutside`]).
pub fn align_array(
    flight: &Flight,
    path: &Path,
    geometry: &crate::core::geometry::Geometry,
    offset_s: Option<f64>,
) -> Result<Alignment, ReplayError> {
    let p = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|e| ReplayError::Io(format!("{p}: {e}")))?;
    let mut reader =
        crate::io::recording::ArrayReader::new(std::io::BufReader::new(file), &p, geometry, true)?;
    let mut frame = crate::core::pipeline::Frame::new(geometry.len());
    let mut span: Option<(u64, u64)> = None;
    while reader.next_frame(&mut frame)? {
        span = Some((span.map_or(frame.time_us, |s| s.0), frame.time_us));
    }
    let (first, last) = span.ok_or_else(|| ReplayError::ArrayEmpty(p.clone()))?;
    let (t0, t1) = flight
        .span()
        .ok_or_else(|| ReplayError::Empty("no vehicle records".into()))?;
    let (first, last, t0, t1) = (first as i64, last as i64, t0 as i64, t1 as i64);
    let log = span_s(t0, t1);
    let shift_us = match offset_s {
        Some(x) => {
            if !x.is_finite() {
                return Err(ReplayError::Io(
                    "--array-offset must be a number of seconds".into(),
                ));
            }
            (x * 1e6).round() as i64 - first
        }
        None => {
            let to_unix = match reader.clock().unix_offset_us() {
                Some(n) => n,
                None => {
                    let overlaps = flight
                        .stretches
                        .iter()
                        .any(|s| first <= s.to_us as i64 && last >= s.from_us as i64);
                    if !overlaps {
                        return Err(ReplayError::ArrayClock {
                            path: p,
                            rec: span_s(first, last),
                            log,
                        });
                    }
                    0
                }
            };
            let moved = flight.shift_at((first + to_unix).max(0) as u64) as i64;
            to_unix + moved - t0
        }
    };
    let (a, b) = (first + shift_us, last + shift_us);
    if b < 0 || a > t1 - t0 {
        let hint = match offset_s {
            Some(o) => format!(
                "--array-offset {o} puts it there; the log is {:.1} s long",
                (t1 - t0) as f64 / 1e6
            ),
            None => "was it recorded in another flight? Record both together with `flowshadow run --record-tlog flight.tlog --record-array rec.csv`, \
                 or say where the recording starts in the log with --array-offset SECONDS"
                .into(),
        };
        return Err(ReplayError::ArrayOutside {
            path: p,
            rec: span_s(a + t0, b + t0),
            log,
            hint,
        });
    }
    Ok(Alignment {
        shift_us,
        start_s: a as f64 / 1e6,
        by_stamps: offset_s.is_none(),
    })
}

/// Settings of an offline replay.
pub struct ReplayOptions {
    /// The tlog.
    pub tlog: PathBuf,
    /// A recording CSV to use instead of the simulated array.
    pub array: Option<PathBuf>,
    /// With `array`: its first frame this many seconds after the log's
    /// first record, instead of by its stamps ([`align_array`]).
    pub array_offset_s: Option<f64>,
    /// Record the array frames played (simulated or from `array`) to this
    /// recording CSV, stamped on the log's clock.
    pub record_array: Option<PathBuf>,
    /// The wind toward (N, E), overriding the log's truth.
    pub wind_ned: Option<[f64; 2]>,
    /// The config.
    pub config: Config,
}

/// Replay a recorded flight through the service, offline.
pub fn run(opts: ReplayOptions) -> Result<Report, ReplayError> {
    let start = std::time::Instant::now();
    let flight = load(&opts.tlog)?;
    let truth = match opts.wind_ned {
        Some(w) => Some((Vector2::new(w[0], w[1]), "--wind-ned")),
        None => flight.sim_wind().map(|w| (w, "SIM_WIND_SPD/DIR in the log")),
    };
    let mut config = opts.config.clone();
    match &opts.array {
        Some(p) => {
            config.file.source.kind = SourceKind::Replay;
            config.file.source.path = Some(p.display().to_string());
        }
        None => {
            config.file.source.kind = SourceKind::Sim;
            let w = truth.map(|t| t.0).unwrap_or_else(Vector2::zeros);
            config.file.sim.wind_ned = [w.x, w.y];
        }
    }
    let (t0, t1) = flight
        .span()
        .ok_or_else(|| ReplayError::Empty("no vehicle records".into()))?;
    let alignment = match &opts.array {
        Some(p) => Some(align_array(&flight, p, &config.geometry, opts.array_offset_s)?),
        None => None,
    };
    let array_tap = match &opts.record_array {
        Some(p) => {
            let note = format!(
                "flowshadow replay --record-array, on the clock of {}",
                opts.tlog.display()
            );
            let r = service::recorder::ArrayRecorder::create(p, &config.geometry, t0, &note)
                .map_err(|e| ReplayError::Io(format!("{}: {e}", p.display())))?
                .without_sync();
            Some(Box::new(r) as Box<dyn service::recorder::FrameTap>)
        }
        None => None,
    };
    let frames: Vec<(u64, Raw)> = flight
        .vehicle()
        .filter_map(|r| {
            parse_frames(&r.raw)
                .0
                .into_iter()
                .next()
                .map(|raw| (r.time_us.saturating_sub(t0), raw))
        })
        .collect();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .start_paused(true)
        .build()
        .map_err(|e| ReplayError::Io(e.to_string()))?;
    let ours = rt.block_on(async move {
        let shutdown = CancellationToken::new();
        let (svc, player) = MemTransport::pair(4096);
        let mut once = Some(svc);
        let connect = move || {
            let t = once.take();
            async move { t.ok_or(LinkError::Closed) }
        };
        let record = service::Recorders {
            tlog: None,
            array: array_tap,
        };
        let clock = Clock::start();
        let cfg = config.clone();
        let running =
            service::spawn_with_source(&config, clock, shutdown.clone(), record, connect, move |s| {
                match alignment {
                    // The recording, by its alignment; the calibration from
                    // `[service] calibration`.
                    Some(a) => {
                        let path = cfg.file.source.path.clone().unwrap_or_default();
                        let src = service::source::ReplaySource::new(&path, &cfg, clock).aligned(a.shift_us);
                        s.tasks.push(tokio::spawn(service::source::Source::run(
                            src,
                            s.frames,
                            s.events,
                            s.shutdown.clone(),
                        )));
                        Ok(None)
                    }
                    None => {
                        service::spawn_source(&cfg, clock, s.frames, s.events, s.vehicle, s.shutdown, s.tasks)
                    }
                }
            })?;
        let out = play(&player, frames, t0, Clock::start()).await;
        shutdown.cancel();
        running.join().await;
        Ok::<_, ReplayError>(out)
    })?;
    let theirs = flight.autopilot_wind();
    let window = flight.armed().unwrap_or((t0, t1));
    // The autopilot flew in the log's wind: its estimate is scored against
    // the log's truth only (`--wind-ned` moves our simulated array, not it).
    let log_truth = flight.sim_wind();
    let scores = truth.map(|(w, _)| {
        let o: Vec<(u64, Vector2<f64>)> = ours.iter().map(|e| (e.time_us, e.wind_ne)).collect();
        let a = score(&o, w, window.0, window.1);
        let b = match log_truth {
            Some(lt) if !theirs.0.is_empty() => Some(score(&theirs.0, lt, window.0, window.1)),
            _ => None,
        };
        (a, b)
    });
    Ok(Report {
        flight,
        truth,
        ours,
        theirs,
        scores,
        log_s: t1.saturating_sub(t0) as f64 / 1e6,
        wall_s: start.elapsed().as_secs_f64(),
        alignment,
    })
}

/// Play `frames` (`(offset us, frame)`) into the link at their pace on the
/// runtime's clock (a frame out of order goes at once), and collect the
/// WIND_COVs sent back (stamped `t0 + offset`). The recorded rates stay as
/// recorded, so SET_MESSAGE_INTERVAL is left unanswered, as some links do.
async fn play<T: Transport>(link: &T, frames: Vec<(u64, Raw)>, t0: u64, clock: Clock) -> Vec<Estimate> {
    let mut ours = vec![];
    let mut method = f32::NAN;
    let mut collect = |raw: Raw, ours: &mut Vec<Estimate>| {
        if let Ok(m) = <Msg as mavlink::Message>::parse(raw.version(), raw.message_id(), raw.payload()) {
            match m {
                Msg::WIND_COV(w) if w.wind_x.is_finite() => ours.push(Estimate {
                    time_us: t0 + clock.now_us(),
                    method,
                    wind_ne: Vector2::new(w.wind_x as f64, w.wind_y as f64),
                    accuracy: w.horiz_accuracy as f64,
                    frame: raw_bytes(&raw).to_vec(),
                }),
                Msg::NAMED_VALUE_FLOAT(n) if n.name.to_str().unwrap_or("").starts_with("FS_METHOD") => {
                    method = n.value
                }
                _ => {}
            }
        }
    };
    let feed = async {
        for (off, raw) in &frames {
            tokio::time::sleep(Duration::from_micros(off.saturating_sub(clock.now_us()))).await;
            let _ = link.send(raw).await;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    };
    tokio::pin!(feed);
    loop {
        tokio::select! {
            _ = &mut feed => break,
            r = link.recv() => match r {
                Ok(raw) => collect(raw, &mut ours),
                Err(_) => break,
            },
        }
    }
    ours
}

/// `--serve`: play the recorded vehicle live on `link` at `rate` times the
/// recorded pace, answering SET_MESSAGE_INTERVAL with COMMAND_ACK. Returns
/// the frames received.
pub async fn serve<T: Transport>(link: &T, flight: &Flight, rate: f64, shutdown: CancellationToken) -> u64 {
    let Some((t0, _)) = flight.span() else { return 0 };
    let start = tokio::time::Instant::now();
    let mut received = 0u64;
    let mut seq = 0u8;
    let vehicle: Vec<&TlogRecord> = flight.vehicle().collect();
    let mut i = 0;
    loop {
        let next = vehicle
            .get(i)
            .map(|r| start + Duration::from_secs_f64(r.time_us.saturating_sub(t0) as f64 / 1e6 / rate));
        tokio::select! {
            _ = shutdown.cancelled() => return received,
            _ = async { match next { Some(t) => tokio::time::sleep_until(t).await, None => std::future::pending().await } } => {
                if let Some(raw) = parse_frames(&vehicle[i].raw).0.into_iter().next() {
                    let _ = link.send(&raw).await;
                }
                i += 1;
                if i >= vehicle.len() {
                    return received;
                }
            }
            r = link.recv() => {
                let Ok(raw) = r else { continue };
                received += 1;
                if let Ok(Msg::COMMAND_LONG(c)) = <Msg as mavlink::Message>::parse(raw.version(), raw.message_id(), raw.payload()) {
                    if c.command == dialect::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL {
                        let ack = Msg::COMMAND_ACK(dialect::COMMAND_ACK_DATA {
                            command: c.command,
                            result: dialect::MavResult::MAV_RESULT_ACCEPTED,
                        });
                        seq = seq.wrapping_add(1);
                        let h = mavlink::MavHeader { system_id: flight.system, component_id: 1, sequence: seq };
                        let _ = link.send(&crate::link::codec::encode(h, &ack)).await;
                    }
                }
            }
        }
    }
}

/// A UDP transport bound to an address of ours (port 0 allowed), answering
/// whoever sent last: `--serve udpin:HOST:PORT` prints the port it got.
pub struct UdpServe {
    socket: tokio::net::UdpSocket,
    peer: std::sync::Mutex<Option<std::net::SocketAddr>>,
    pending: tokio::sync::Mutex<std::collections::VecDeque<Raw>>,
}

impl UdpServe {
    /// Bind.
    pub async fn bind(addr: &str) -> std::io::Result<Self> {
        Ok(Self {
            socket: tokio::net::UdpSocket::bind(addr).await?,
            peer: std::sync::Mutex::new(None),
            pending: tokio::sync::Mutex::new(Default::default()),
        })
    }

    /// Where it listens.
    pub fn local_addr(&self) -> std::io::Result<std::net::SocketAddr> {
        self.socket.local_addr()
    }
}

impl Transport for UdpServe {
    async fn recv(&self) -> Result<Raw, LinkError> {
        let mut pending = self.pending.lock().await;
        let mut buf = vec![0u8; 65_536];
        loop {
            if let Some(r) = pending.pop_front() {
                return Ok(r);
            }
            let (n, from) = self
                .socket
                .recv_from(&mut buf)
                .await
                .map_err(|e| LinkError::Recv(e.to_string()))?;
            if let Ok(mut p) = self.peer.lock() {
                *p = Some(from);
            }
            pending.extend(parse_frames(&buf[..n]).0);
        }
    }

    async fn send(&self, frame: &Raw) -> Result<(), LinkError> {
        let peer = self.peer.lock().ok().and_then(|p| *p);
        match peer {
            Some(p) => self
                .socket
                .send_to(raw_bytes(frame), p)
                .await
                .map(|_| ())
                .map_err(|e| LinkError::Send(e.to_string())),
            None => Ok(()),
        }
    }
}
