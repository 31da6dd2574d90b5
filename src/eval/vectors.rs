//! The 2x2's mean calibrated vectors under one flow and two, for
//! `--plot`'s `array_vectors.svg`.

use super::{calibrated, trial, EvalOptions, WhiskerVector, SAMPLES};
use crate::core::geometry::Geometry;
use crate::sim::rng::Rng;
use crate::sim::Flow;

/// Run the experiment.
pub(super) fn run(opts: &EvalOptions, rng: &mut Rng) -> [Vec<WhiskerVector>; 2] {
    let g = Geometry::default_2x2();
    let (mut sim, cal) = calibrated(g.clone(), opts.sim, rng);
    let cases = [
        vec![Flow::deg(0.0, 6.5)],
        vec![Flow::deg(0.0, 6.5), Flow::deg(90.0, 8.3)],
    ];
    cases.map(|flows| {
        let mut sums = vec![nalgebra::Vector2::zeros(); g.len()];
        trial(&mut sim, &cal, &flows, 5, |avg| {
            for (s, a) in sums.iter_mut().zip(avg) {
                *s += a / SAMPLES as f64;
            }
        });
        g.positions()
            .iter()
            .zip(sums)
            .map(|(p, v)| ((p.x, p.y), (v.x, v.y)))
            .collect()
    })
}
