//! The live refinement in simulated flight (`flowshadow demo --refine`):
//! the service's core fed the simulated array on the demo's vehicle, as
//! fast as the machine goes, three times over the same frames and telemetry:
//!
//! - **bench**: the array's own bench calibration (the paper's, taken on
//!   the simulated array before the flight), no refinement;
//! - **refining**: a nominal calibration, what an owner without a wind
//!   tunnel has (each whisker's zero taken on the ground, as `calibrate
//!   --zero` does, and the design's axes and gain), with `[calibration]
//!   refine_in_flight`;
//! - **nominal**: the nominal calibration as it is.
//!
//! The wind out ([`Core::wind_out`], 5 Hz) of each is scored against the
//! vehicle's true wind.

use super::median;
use crate::core::calibration::{Calibration, CalibrationFile};
use crate::core::flight_cal::WhiskerFit;
use crate::core::pipeline::Frame;
use crate::io::config::Config;
use crate::link::codec::Incoming;
use crate::service::core::Core;
use crate::sim::vehicle::{Flight, VehicleConfig};
use crate::sim::ArraySim;
use nalgebra::{Matrix2, Vector2, Vector3};

/// Frames of still air averaged for the ground zero (2 s at 100 Hz).
pub const ZERO_FRAMES: usize = 200;

/// One scored wind: when (s from the start of the flight), the error
/// (m/s) and the direction error (deg, absolute) of each run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scored {
    /// Seconds into the flight.
    pub t_s: f64,
    /// The bench run's wind error, m/s (NaN when it gave none).
    pub bench_mps: f64,
    /// The bench run's direction error, deg.
    pub bench_deg: f64,
    /// The refining run's wind error, m/s (NaN when it gave none).
    pub refining_mps: f64,
    /// The refining run's direction error, deg.
    pub refining_deg: f64,
    /// The nominal calibration without refinement: wind error, m/s.
    pub nominal_mps: f64,
}

/// What a refinement flight gave.
#[derive(Debug, Clone)]
pub struct RefineOutcome {
    /// Every wind scored, at 5 Hz.
    pub scored: Vec<Scored>,
    /// The refining run's counts.
    pub stats: crate::core::refine::RefineStats,
    /// The calibration it ended with, as a file.
    pub refined: CalibrationFile,
    /// Per whisker: the nominal matrix's and the refined one's relative
    /// distance (Frobenius) to the bench's.
    pub matrix_error: Vec<(f64, f64)>,
}

/// One row of the curve: a span of the flight and each run's mean error.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurveRow {
    /// Start of the span, s.
    pub from_s: f64,
    /// End of the span, s.
    pub to_s: f64,
    /// Bench: mean wind error, m/s.
    pub bench_mps: f64,
    /// Bench: median direction error, deg.
    pub bench_deg: f64,
    /// Refining: mean wind error, m/s.
    pub refining_mps: f64,
    /// Refining: median direction error, deg.
    pub refining_deg: f64,
    /// Nominal, not refined: mean wind error, m/s.
    pub nominal_mps: f64,
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v
        .filter(|x| x.is_finite())
        .fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 {
        f64::NAN
    } else {
        s / n as f64
    }
}

impl RefineOutcome {
    /// The curve in spans of `bin_s` seconds.
    pub fn curve(&self, bin_s: f64) -> Vec<CurveRow> {
        let end = self.scored.last().map_or(0.0, |s| s.t_s);
        let mut out = vec![];
        let mut from = 0.0;
        while from < end {
            let to = from + bin_s;
            let span: Vec<&Scored> = self
                .scored
                .iter()
                .filter(|s| s.t_s >= from && s.t_s < to)
                .collect();
            out.push(CurveRow {
                from_s: from,
                to_s: to,
                bench_mps: mean(span.iter().map(|s| s.bench_mps)),
                bench_deg: median(span.iter().map(|s| s.bench_deg).collect()),
                refining_mps: mean(span.iter().map(|s| s.refining_mps)),
                refining_deg: median(span.iter().map(|s| s.refining_deg).collect()),
                nominal_mps: mean(span.iter().map(|s| s.nominal_mps)),
            });
            from = to;
        }
        out
    }

    /// Each run's mean wind error from `from_s` on, m/s: (bench,
    /// refining, nominal).
    pub fn means_from(&self, from_s: f64) -> (f64, f64, f64) {
        let after = || self.scored.iter().filter(move |s| s.t_s >= from_s);
        (
            mean(after().map(|s| s.bench_mps)),
            mean(after().map(|s| s.refining_mps)),
            mean(after().map(|s| s.nominal_mps)),
        )
    }
}

/// The nominal calibration of `sim`'s array: each whisker's zero in still
/// air (as `calibrate --zero` takes it), the design's axes, and the
/// design's gain at the calibration speed (the Hall gain less the
/// sensor's compression at one unit).
pub fn nominal_calibration(sim: &mut ArraySim) -> CalibrationFile {
    let n = sim.geometry().len();
    let mut frame = Frame::new(n);
    let mut sum = vec![[0.0; 3]; n];
    for _ in 0..ZERO_FRAMES {
        sim.step_into(&[], &mut frame);
        for (s, x) in sum.iter_mut().zip(&frame.samples) {
            if let Some(x) = x {
                for a in 0..3 {
                    s[a] += x[a] / ZERO_FRAMES as f64;
                }
            }
        }
    }
    let p = sim.params();
    let gain = p.gain_mt * (1.0 - p.nonlinearity);
    let whisker = (0..n)
        .map(|i| {
            let mut r = WhiskerFit {
                offset: Vector2::new(sum[i][0], sum[i][1]),
                response: Matrix2::identity() * gain,
                speed_scale: 1.0,
                bz0: sum[i][2],
                z_gain: None,
                heading: [0.0; 4],
            }
            .readings(sim.geometry().id(i));
            // The nominal law: no speed scale of its own.
            r.speed_scale = None;
            r
        })
        .collect();
    CalibrationFile {
        speed_mps: p.calibration_speed_mps,
        whisker,
    }
}

/// Fly the demo's vehicle in `vehicle`'s wind for `seconds` with the array
/// of `seed`; `config` is the service's (its `[calibration]` settings are
/// used for the refining run, `refine_in_flight` set).
pub fn fly(config: &Config, vehicle: &VehicleConfig, seed: u64, seconds: f64) -> RefineOutcome {
    let g = &config.geometry;
    let mut sim = ArraySim::new(g.clone(), config.file.sim.params, seed);
    let bench = Calibration::from_file(&sim.calibrate(crate::sim::scenario::CALIBRATION_SAMPLES), g)
        .expect("the simulated array calibrates");
    let nominal =
        Calibration::from_file(&nominal_calibration(&mut sim), g).expect("the nominal calibration derives");
    let mut plain = config.clone();
    plain.file.calibration.refine_in_flight = false;
    let mut refining = config.clone();
    refining.file.calibration.refine_in_flight = true;
    let mut cores = [
        Core::new(&plain, bench.clone()),
        Core::new(&refining, nominal.clone()),
        Core::new(&plain, nominal.clone()),
    ];
    let mut flight = Flight::new(vehicle);
    let wind = Vector3::new(vehicle.wind_ned[0], vehicle.wind_ned[1], 0.0);
    let mount_yaw = config.file.service.mount_yaw_deg.to_radians();
    let mut frame = Frame::new(g.len());
    let mut scored = vec![];
    let frames = (seconds * 100.0).round() as u64;
    for k in 0..frames {
        let t_us = k * 10_000;
        let t_s = k as f64 / 100.0;
        let truth = flight.step(t_s, 0.01);
        super::flying::array_frame(&mut sim, &truth, &wind, mount_yaw, t_us, &mut frame);
        let mut errs = [(f64::NAN, f64::NAN); 3];
        for (c, e) in cores.iter_mut().zip(errs.iter_mut()) {
            if k % 4 == 0 {
                c.on_incoming(t_us, &Incoming::Attitude(truth.attitude));
                c.on_incoming(t_us, &Incoming::LocalVelocity(truth.v_ned));
            }
            c.on_frame(&frame);
            if k % 20 == 19 {
                if let Some(w) = c.wind_out(t_us) {
                    let est = Vector2::new(w.north, w.east);
                    let d = crate::core::angle::diff_deg(
                        crate::core::frames::from_deg(&est),
                        crate::core::frames::from_deg(&truth.wind_ne),
                    );
                    *e = ((est - truth.wind_ne).norm(), d.abs());
                }
            }
        }
        if k % 20 == 19 {
            scored.push(Scored {
                t_s,
                bench_mps: errs[0].0,
                bench_deg: errs[0].1,
                refining_mps: errs[1].0,
                refining_deg: errs[1].1,
                nominal_mps: errs[2].0,
            });
        }
    }
    let r = cores[1].refining().expect("the refining run refines");
    let refined = r.file();
    let cal = cores[1].calibration();
    let rel = |m: &Matrix2<f64>, b: &Matrix2<f64>| (m - b).norm() / b.norm();
    let matrix_error = bench
        .whiskers
        .iter()
        .zip(&nominal.whiskers)
        .zip(&cal.whiskers)
        .map(|((b, n), c)| (rel(&n.matrix, &b.matrix), rel(&c.matrix, &b.matrix)))
        .collect();
    RefineOutcome {
        scored,
        stats: r.stats(),
        refined,
        matrix_error,
    }
}
