//! `flowshadow calibrate --from-flight`: a flight's MAVLink log and the
//! array recording made beside it (`run --record-tlog --record-array`, one
//! clock) into the solver's samples ([`crate::core::flight_cal`]), and its
//! answer into a calibration file.
//!
//! - The recording is placed on the log by its stamps, as `replay --array`
//!   does ([`crate::replay::align_array`]): a recording with no stamps on
//!   the log's clock, or outside the log, is that error.
//! - Samples: the frames in consecutive 0.1 s stretches; per whisker the
//!   mean raw reading when every frame of the stretch had one, unsaturated.
//!   Attitude (yaw unwrapped) and velocity (LOCAL_POSITION_NED, else
//!   GLOBAL_POSITION_INT) are interpolated to the stretch's middle; a
//!   stretch more than 0.5 s from telemetry on either side is left out.
//! - The answer is written as the calibration file format: each whisker's
//!   readings as a bench would have taken them (`zero`, `plus_x`, ... at
//!   `speed_mps`) and its `speed_scale`, under a comment block saying where
//!   it came from; the caller writes it atomically
//!   ([`crate::io::calibration_file::write_atomic`]).

use crate::core::calibration::{Calibration, CalibrationFile};
use crate::core::estimator::forward::ForwardModel;
use crate::core::flight_cal::stretch::{Stretch, Stretches};
use crate::core::flight_cal::{self, Sample, Solution, SolveError, Start, WhiskerFit};
use crate::core::frames::Attitude;
use crate::core::pipeline::Frame;
use crate::io::config::Config;
use crate::link::codec::{decode, Incoming};
use crate::replay::ReplayError;
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

/// Length of a sample, us.
pub const SAMPLE_US: u64 = 100_000;
/// Largest gap to telemetry on either side of a sample, us.
pub const MAX_TELEMETRY_GAP_US: u64 = 500_000;

/// Why the in-flight calibration failed.
#[derive(Debug, thiserror::Error)]
pub enum FlightCalError {
    /// The log or the recording.
    #[error(transparent)]
    Replay(#[from] ReplayError),
    /// The start calibration.
    #[error("--start: {0}")]
    Start(String),
    /// The flight cannot determine the calibration.
    #[error(transparent)]
    Solve(#[from] SolveError),
}

/// What to calibrate from.
#[derive(Debug, Clone)]
pub struct FlightCalOptions {
    /// The flight's MAVLink log.
    pub tlog: PathBuf,
    /// The array recording on the log's clock.
    pub array: PathBuf,
    /// A calibration to refine, or a `calibrate --zero` file.
    pub start: Option<PathBuf>,
    /// The config: `[array]`, `[model]`, `[signal]`, `mount_yaw_deg`.
    pub config: Config,
    /// The solver's settings.
    pub solve: flight_cal::Options,
}

/// The answer.
#[derive(Debug, Clone)]
pub struct FlightCalReport {
    /// The solver's answer.
    pub solution: Solution,
    /// The calibration file.
    pub file: CalibrationFile,
    /// The file's text, with its comment block.
    pub text: String,
    /// Samples made from the flight.
    pub samples: usize,
    /// Where the recording's first frame fell, s into the log.
    pub start_s: f64,
}

/// Linear interpolation in a time series, `None` beyond the gap limit.
fn interpolate<T: Copy>(series: &[(i64, T)], t: i64, lerp: impl Fn(&T, &T, f64) -> T) -> Option<T> {
    let i = series.partition_point(|s| s.0 <= t);
    if i == 0 || i == series.len() {
        return None;
    }
    let (a, b) = (&series[i - 1], &series[i]);
    if (t - a.0) as u64 > MAX_TELEMETRY_GAP_US || (b.0 - t) as u64 > MAX_TELEMETRY_GAP_US {
        return None;
    }
    let f = if b.0 > a.0 {
        (t - a.0) as f64 / (b.0 - a.0) as f64
    } else {
        0.0
    };
    Some(lerp(&a.1, &b.1, f))
}

/// The vehicle's attitude (yaw unwrapped) and NED velocity
/// (LOCAL_POSITION_NED, else GLOBAL_POSITION_INT) over a log, times in us
/// from `t0_us`.
#[derive(Debug, Clone, Default)]
pub struct Track {
    att: Vec<(i64, Attitude)>,
    vel: Vec<(i64, Vector3<f64>)>,
}

impl Track {
    /// The track of `flight`'s vehicle records.
    pub fn of(flight: &crate::replay::Flight, t0_us: u64) -> Self {
        let mut att: Vec<(i64, Attitude)> = vec![];
        let mut local: Vec<(i64, Vector3<f64>)> = vec![];
        let mut global: Vec<(i64, Vector3<f64>)> = vec![];
        for r in flight.vehicle() {
            let t = r.time_us as i64 - t0_us as i64;
            for raw in crate::link::parse_frames(&r.raw).0 {
                match decode(&raw) {
                    Incoming::Attitude(a) if a.is_finite() => {
                        // Unwrap the yaw so that it interpolates across +-pi.
                        let mut a = a;
                        if let Some(&(_, prev)) = att.last() {
                            a.yaw = prev.yaw + crate::core::angle::wrap_rad(a.yaw - prev.yaw);
                        }
                        att.push((t, a));
                    }
                    Incoming::LocalVelocity(v) if v.iter().all(|x| x.is_finite()) => local.push((t, v)),
                    Incoming::GlobalPosition { v_ned, .. } if v_ned.iter().all(|x| x.is_finite()) => {
                        global.push((t, v_ned))
                    }
                    _ => {}
                }
            }
        }
        let vel = if local.is_empty() { global } else { local };
        Self { att, vel }
    }

    /// Attitude and velocity interpolated to `t_us`; `None` more than
    /// [`MAX_TELEMETRY_GAP_US`] from a record on either side.
    pub fn at(&self, t_us: i64) -> Option<(Attitude, Vector3<f64>)> {
        let a = interpolate(&self.att, t_us, |a, b, f| Attitude {
            roll: a.roll + (b.roll - a.roll) * f,
            pitch: a.pitch + (b.pitch - a.pitch) * f,
            yaw: a.yaw + (b.yaw - a.yaw) * f,
        })?;
        let v = interpolate(&self.vel, t_us, |a, b, f| a + (b - a) * f)?;
        Some((a, v))
    }
}

/// The flight's samples: the array's frames on the log's clock with the
/// vehicle's state. Times are us from the log's first vehicle record.
pub fn samples(
    tlog: &Path,
    array: &Path,
    config: &Config,
) -> Result<(Vec<Sample>, crate::replay::Alignment), FlightCalError> {
    let flight = crate::replay::load(tlog)?;
    let geometry = &config.geometry;
    let alignment = crate::replay::align_array(&flight, array, geometry, None)?;
    let (t0, _) = flight
        .span()
        .ok_or_else(|| ReplayError::Empty("no vehicle records".into()))?;
    let track = Track::of(&flight, t0);
    let mount = config.file.service.mount_yaw_deg.to_radians();
    let p = array.display().to_string();
    let file = std::fs::File::open(array).map_err(|e| ReplayError::Io(format!("{p}: {e}")))?;
    let mut reader =
        crate::io::recording::ArrayReader::new(std::io::BufReader::new(file), &p, geometry, true)
            .map_err(ReplayError::from)?;
    let mut frame = Frame::new(geometry.len());
    let mut stretches = Stretches::new(geometry.len(), SAMPLE_US);
    let mut out = vec![];
    let close = |s: Stretch, out: &mut Vec<Sample>| {
        let mid = s.middle_us(SAMPLE_US);
        let Some((a, v)) = track.at(mid) else { return };
        out.push(Sample {
            time_us: mid.max(0) as u64,
            raw: s.raw,
            r_an: a.r_na(mount).transpose(),
            v_ned: v,
        });
    };
    while reader.next_frame(&mut frame).map_err(ReplayError::from)? {
        let t = frame.time_us as i64 + alignment.shift_us;
        if t < 0 {
            continue;
        }
        if let Some(s) = stretches.push(t, &frame) {
            close(s, &mut out);
        }
    }
    if let Some(s) = stretches.finish() {
        close(s, &mut out);
    }
    Ok((out, alignment))
}

/// The start from a file: a whole calibration to refine, or a zero-only
/// file's offsets.
pub fn start_of(path: &Path, config: &Config) -> Result<(Start, f64), FlightCalError> {
    let p = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| FlightCalError::Start(format!("{p}: {e}")))?;
    let file = CalibrationFile::parse(&text, &p).map_err(|e| FlightCalError::Start(e.to_string()))?;
    if file.whisker.iter().all(|w| w.plus_x.is_none()) {
        let mut offsets = vec![];
        for i in 0..config.geometry.len() {
            let id = config.geometry.id(i);
            let w = file.whisker.iter().find(|w| w.id == id).ok_or_else(|| {
                FlightCalError::Start(format!("{p}: whisker {id} of the array has no zero reading"))
            })?;
            offsets.push(w.zero);
        }
        return Ok((Start::Offsets(offsets), file.speed_mps));
    }
    let cal = Calibration::from_file(&file, &config.geometry)
        .map_err(|e| FlightCalError::Start(format!("{p}: {e}")))?;
    let fits = cal
        .whiskers
        .iter()
        .map(|w| {
            WhiskerFit::of_cal(w)
                .ok_or_else(|| FlightCalError::Start(format!("{p}: whisker {}: singular matrix", w.id)))
        })
        .collect::<Result<Vec<_>, FlightCalError>>()?;
    Ok((Start::Calibration(fits), cal.speed_mps))
}

/// The calibration file of a solution: each whisker's readings as a bench
/// at `speed_mps` would have seen them.
pub fn to_file(sol: &Solution, speed_mps: f64) -> CalibrationFile {
    let whisker = sol.whiskers.iter().map(|w| w.fit.readings(w.id)).collect();
    CalibrationFile { speed_mps, whisker }
}

/// The whisker lines of a report: gain, axes, speed scale, residual.
pub fn whisker_lines(sol: &Solution) -> Vec<String> {
    sol.whiskers
        .iter()
        .map(|w| {
            let a = &w.fit.response;
            let (gx, gy) = (a.column(0).norm(), a.column(1).norm());
            let ax = a[(1, 0)].atan2(a[(0, 0)]).to_degrees();
            let ay = (a[(1, 1)].atan2(a[(0, 1)]).to_degrees() - 90.0 + 180.0).rem_euclid(360.0) - 180.0;
            format!(
                "whisker {}: offset ({:.2}, {:.2}) mT +-{:.3}; response x {gx:.3} mT at {ax:+.1} deg, y {gy:.3} mT at {ay:+.1} deg (+-{:.2} %); speed scale {:.3} +-{:.3}; heading harmonics 3rd {:.1} deg, 4th {:.1} deg; Bz {}; residual {:.3} mT rms ({:.1} % of full response) over {} samples",
                w.id,
                w.fit.offset.x,
                w.fit.offset.y,
                w.offset_sigma_mt,
                100.0 * w.response_sigma_rel,
                w.fit.speed_scale,
                w.speed_scale_sigma,
                w.fit.heading[0].hypot(w.fit.heading[1]).to_degrees(),
                w.fit.heading[2].hypot(w.fit.heading[3]).to_degrees(),
                match w.fit.z_gain {
                    Some(g) => format!("{g:+.2} mT at the calibration speed"),
                    None => "not used".into(),
                },
                w.rms_mt,
                100.0 * w.rms_rel,
                w.samples
            )
        })
        .collect()
}

/// The wind lines of a report, and the gusts'.
pub fn wind_lines(sol: &Solution) -> Vec<String> {
    sol.winds
        .iter()
        .map(|w| {
            format!(
                "wind from {:.1} s: {:.2} m/s from {:.1} deg (toward N {:+.2} +-{:.2}, E {:+.2} +-{:.2} m/s), {} samples",
                w.from_us as f64 / 1e6,
                w.wind_ne.norm(),
                crate::core::frames::from_deg(&w.wind_ne),
                w.wind_ne.x,
                w.sigma_ne.x,
                w.wind_ne.y,
                w.sigma_ne.y,
                w.samples
            )
        })
        .chain(std::iter::once(if sol.gust_share > 0.0 {
            format!(
                "gusts: {:.1} % of the airflow (their size, RMS over the 0.1 s stretches), solved per stretch",
                100.0 * sol.gust_share
            )
        } else {
            "gusts: left to the whiskers' noise (not solved)".to_string()
        }))
        .collect()
}

/// Calibrate from a flight.
pub fn run(opts: &FlightCalOptions) -> Result<FlightCalReport, FlightCalError> {
    let (samples, alignment) = samples(&opts.tlog, &opts.array, &opts.config)?;
    let (start, speed_mps) = match &opts.start {
        Some(p) => start_of(p, &opts.config)?,
        None => (Start::Nothing, crate::core::signal::SpeedLaw::default().speed_mps),
    };
    let cal = Calibration::identity(&opts.config.geometry, speed_mps);
    let model = opts.config.model(&cal);
    let fm = ForwardModel::new(model.geometry.clone(), model.wake, model.speed_law);
    let solution = flight_cal::solve(&fm, &samples, &start, &opts.solve)?;
    let file = to_file(&solution, speed_mps);
    let mut text = String::new();
    text.push_str("# flowshadow calibrate --from-flight\n");
    text.push_str(&format!(
        "# tlog: {}\n# array: {} (from {:.1} s into the log)\n",
        opts.tlog.display(),
        opts.array.display(),
        alignment.start_s
    ));
    text.push_str(&format!(
        "# start: {}\n",
        opts.start
            .as_ref()
            .map_or("none (nominal axes)".to_string(), |p| p.display().to_string())
    ));
    text.push_str(&format!("# coverage: {}\n", solution.coverage.summary()));
    text.push_str(&format!("# condition number {:.3e}\n", solution.condition));
    for l in wind_lines(&solution)
        .iter()
        .chain(whisker_lines(&solution).iter())
    {
        text.push_str(&format!("# {l}\n"));
    }
    text.push_str(&file.to_toml());
    Ok(FlightCalReport {
        samples: samples.len(),
        start_s: alignment.start_s,
        solution,
        file,
        text,
    })
}
