//! Experiment 3, spacing: pairs at 30..50 mm, fully occluded, 6.5 m/s.

use super::{calibrated, trial, EvalOptions};
use crate::sim::rng::Rng;
use crate::sim::scenario::{spacing_geometry, SPACINGS};
use crate::sim::Flow;
use serde::Serialize;

/// Spacing point.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct SpacingPoint {
    /// Spacing, mm.
    pub spacing_mm: f64,
    /// Response ratio at full occlusion.
    pub ratio: f64,
}

/// Run the experiment.
pub(super) fn run(opts: &EvalOptions, rng: &mut Rng) -> Vec<SpacingPoint> {
    let (mut sim, cal) = calibrated(spacing_geometry(), opts.sim, rng);
    let mut sums = vec![(0.0, 0.0); SPACINGS.len()];
    for _ in 0..opts.trials.max(1) {
        trial(&mut sim, &cal, &[Flow::deg(0.0, 6.5)], 5, |avg| {
            for (k, s) in sums.iter_mut().enumerate() {
                s.0 += avg[2 * k].norm();
                s.1 += avg[2 * k + 1].norm();
            }
        });
    }
    SPACINGS
        .iter()
        .zip(sums)
        .map(|(&spacing_mm, (up, down))| SpacingPoint {
            spacing_mm,
            ratio: down / up,
        })
        .collect()
}
