//! The forward model's calibration as a bench user does it (section 5): the
//! compression from a speed sweep of one whisker alone, then the wake from
//! the occlusion and spacing experiments.

use super::occlusion::OcclusionResult;
use super::spacing::SpacingPoint;
use super::{calibrated, trial, EvalOptions};
use crate::core::estimator::{ModelParams, SpeedPoint, WakePoint};
use crate::sim::rng::Rng;
use crate::sim::scenario::sensor_geometry;
use crate::sim::Flow;
use serde::Serialize;

/// The forward model's calibration from this run's bench data.
#[derive(Debug, Clone, Serialize)]
pub struct WakeFit {
    /// The fitted wake.
    pub fitted: ModelParams,
    /// RMS residual of the fit (ratio units).
    pub rms: f64,
    /// Points used.
    pub points: usize,
    /// The wake the fits ran with.
    pub used: ModelParams,
    /// The speed sweep the compression was fitted to.
    pub sweep: Vec<SpeedPoint>,
}

/// The bench points of the occlusion and spacing runs.
pub fn wake_points(occlusion: &[OcclusionResult], spacing: &[SpacingPoint]) -> Vec<WakePoint> {
    let mut pts: Vec<WakePoint> = occlusion.iter().flat_map(|o| o.wake_points.clone()).collect();
    pts.extend(spacing.iter().map(|p| WakePoint {
        spacing_mm: p.spacing_mm,
        angle_deg: 0.0,
        ratio: p.ratio,
    }));
    pts
}

/// Speed of the occlusion and spacing runs, m/s (the paper's 6.5).
pub const BENCH_SPEED: f64 = 6.5;

/// Speeds of the speed sweep, m/s.
pub const SWEEP_SPEEDS: [f64; 7] = [2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0];

/// The speed sweep: one whisker alone (the sensor geometry), flow toward
/// 0 deg at each of [`SWEEP_SPEEDS`], mean calibrated magnitude, as a wind
/// tunnel with an anemometer measures it.
pub(super) fn sweep(opts: &EvalOptions, rng: &mut Rng) -> Vec<SpeedPoint> {
    let (mut sim, cal) = calibrated(sensor_geometry(), opts.sim, rng);
    SWEEP_SPEEDS
        .iter()
        .map(|&v| {
            let (mut sum, mut n) = (0.0, 0.0);
            for _ in 0..opts.trials.max(1) {
                trial(&mut sim, &cal, &[Flow::deg(0.0, v)], 5, |avg| {
                    sum += avg[0].norm() + avg[1].norm();
                    n += 2.0;
                });
            }
            SpeedPoint {
                speed_mps: v,
                magnitude: sum / n,
            }
        })
        .collect()
}

/// Fit the wake to the bench points (see [`wake_points`]).
pub(super) fn calibrate(
    opts: &EvalOptions,
    occlusion: &[OcclusionResult],
    spacing: &[SpacingPoint],
    sweep: &[SpeedPoint],
) -> WakeFit {
    let pts = wake_points(occlusion, spacing);
    let d = opts.config.geometry.diameter_mm();
    let law = crate::core::signal::SpeedLaw {
        exponent: opts.config.file.signal.speed_exponent,
        speed_mps: opts.sim.calibration_speed_mps,
    };
    let base = opts.config.file.model;
    let with_c = ModelParams {
        compression: base.calibrate_compression(sweep, &law),
        ..base
    };
    let fitted = with_c
        .calibrate_from(&pts, d, &law, BENCH_SPEED)
        .unwrap_or(with_c);
    let rms = (pts
        .iter()
        .map(|p| (fitted.pair_ratio(p.spacing_mm, p.angle_deg, d, &law, BENCH_SPEED) - p.ratio).powi(2))
        .sum::<f64>()
        / pts.len().max(1) as f64)
        .sqrt();
    WakeFit {
        fitted,
        rms,
        points: pts.len(),
        used: if opts.calibrate_wake { fitted } else { base },
        sweep: sweep.to_vec(),
    }
}
