//! Experiment 1, sensor characterisation: two whiskers far apart (each
//! alone), one flow at 6.5 m/s through 0-350 deg in 10 deg steps, two trials
//! of 50 samples per heading. The RMSE is over every filtered sample's
//! `theta` (paper: 5.22 deg); the RMSE of the trial means is reported too.

use super::{calibrated, rms, trial, EvalOptions};
use crate::core::angle::{diff_deg, heading_deg};
use crate::sim::rng::Rng;
use crate::sim::scenario::sensor_geometry;
use crate::sim::Flow;
use serde::Serialize;

/// The paper's single-sensor heading RMSE, deg.
pub const PAPER_SENSOR_RMSE: f64 = 5.22;

/// Sensor characterisation.
#[derive(Debug, Clone, Serialize)]
pub struct SensorResult {
    /// RMSE over filtered samples, deg.
    pub rmse_deg: f64,
    /// RMSE of the trial means, deg.
    pub trial_mean_rmse_deg: f64,
    /// The paper's figure.
    pub paper_deg: f64,
    /// (true, estimated) per trial mean, whisker 1, for plots.
    #[serde(skip)]
    pub points: Vec<(f64, f64)>,
}

/// Run the experiment.
pub(super) fn run(opts: &EvalOptions, rng: &mut Rng) -> SensorResult {
    let (mut sim, cal) = calibrated(sensor_geometry(), opts.sim, rng);
    let (mut errs, mut mean_errs, mut points) = (vec![], vec![], vec![]);
    for k in 0..36 {
        let truth = crate::core::angle::wrap_deg(10.0 * k as f64);
        for _ in 0..2 {
            let mut sums = [nalgebra::Vector2::zeros(); 2];
            trial(&mut sim, &cal, &[Flow::deg(truth, 6.5)], 5, |avg| {
                for (i, a) in avg.iter().enumerate() {
                    errs.push(diff_deg(heading_deg(a), truth));
                    sums[i] += a / a.norm();
                }
            });
            for (i, s) in sums.iter().enumerate() {
                let m = heading_deg(s);
                mean_errs.push(diff_deg(m, truth));
                if i == 0 {
                    points.push((truth, m));
                }
            }
        }
    }
    SensorResult {
        rmse_deg: rms(&errs),
        trial_mean_rmse_deg: rms(&mean_errs),
        paper_deg: PAPER_SENSOR_RMSE,
        points,
    }
}
