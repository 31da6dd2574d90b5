//! Experiment 2, occlusion: a pair at 35 mm (the paper's wind tunnel) and
//! 30 mm (its fan), flow at 6.5 m/s over -30..30 deg in 5 deg steps,
//! repeated with the roles of the whiskers swapped; `|B_down| / |B_up|`
//! (means over the trial) against the paper's `%occ`, with a least-squares
//! line (paper: slope 0.8).

use super::{calibrated, trial, EvalOptions};
use crate::core::estimator::WakePoint;
use crate::core::shadow::pair_occlusion;
use crate::sim::rng::Rng;
use crate::sim::scenario::pair_geometry;
use crate::sim::Flow;
use serde::Serialize;

/// The paper's occlusion slope.
pub const PAPER_SLOPE: f64 = 0.8;

/// One occlusion experiment.
#[derive(Debug, Clone, Serialize)]
pub struct OcclusionResult {
    /// Pair spacing, mm.
    pub spacing_mm: f64,
    /// (%occ as a fraction, response ratio), one per heading and role.
    pub points: Vec<(f64, f64)>,
    /// Fitted slope, as in `1 - slope*occ`.
    pub slope: f64,
    /// Fitted intercept.
    pub intercept: f64,
    /// The same points as bench measurements for the wake fit.
    pub wake_points: Vec<WakePoint>,
}

/// Least-squares line `y = a + b x`; returns (a, b).
fn fit_line(points: &[(f64, f64)]) -> (f64, f64) {
    let n = points.len() as f64;
    let (sx, sy) = points.iter().fold((0.0, 0.0), |(a, b), p| (a + p.0, b + p.1));
    let (mx, my) = (sx / n, sy / n);
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let b = sxy / sxx;
    (my - b * mx, b)
}

/// Run the experiment at one spacing.
pub(super) fn run(opts: &EvalOptions, rng: &mut Rng, spacing_mm: f64) -> OcclusionResult {
    let (mut sim, cal) = calibrated(pair_geometry(spacing_mm), opts.sim, rng);
    let d = sim.geometry().diameter_mm();
    let mut points = vec![];
    let mut wake_points = vec![];
    for k in -6..=6 {
        let phi = 5.0 * k as f64;
        let occ = pair_occlusion(spacing_mm, phi.to_radians(), d);
        // Whisker 1 upstream (flow toward phi), then 2 upstream (toward phi + 180).
        for (heading, up, down) in [(phi, 0, 1), (phi + 180.0, 1, 0)] {
            let (mut su, mut sd) = (0.0, 0.0);
            for _ in 0..opts.trials.max(1) {
                trial(&mut sim, &cal, &[Flow::deg(heading, 6.5)], 5, |avg| {
                    su += avg[up].norm();
                    sd += avg[down].norm();
                });
            }
            points.push((occ, sd / su));
            wake_points.push(WakePoint {
                spacing_mm,
                angle_deg: phi,
                ratio: sd / su,
            });
        }
    }
    let (a, b) = fit_line(&points);
    OcclusionResult {
        spacing_mm,
        points,
        slope: -b,
        intercept: a,
        wake_points,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_fit() {
        let (a, b) = fit_line(&[(0.0, 1.0), (1.0, 0.2), (0.5, 0.6)]);
        assert!((a - 1.0).abs() < 1e-12 && (b + 0.8).abs() < 1e-12);
    }
}
