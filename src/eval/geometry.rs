//! The geometry comparison (`--geometry`): the 2x2, a 3x3 and a
//! 7-whisker hexagon on the same two-flow cells, each with its own
//! calibration and turntable correction.

use super::cells::{run_cell, Acc, Cell, CostAcc, Engines};
use super::turntable::turntable_sweep;
use super::{calibrated, rms, EvalOptions};
use crate::core::estimator::ModelParams;
use crate::core::geometry::Geometry;
use crate::sim::rng::Rng;
use serde::Serialize;

/// One geometry at one |alpha| in the comparison.
#[derive(Debug, Clone, Serialize)]
pub struct GeometryCell {
    /// |alpha|, deg.
    pub alpha_deg: f64,
    /// Method 1 phi2 RMSE.
    pub m1_phi2: f64,
    /// Method 2 phi1, phi2 RMSE.
    pub m2: (f64, f64),
    /// fit1 phi2 RMSE.
    pub fit1_phi2: f64,
    /// fit2 phi1, phi2 RMSE.
    pub fit2: (f64, f64),
    /// Share of fit2 estimates with two flows.
    pub fit2_two: f64,
    /// fit2 v2 RMSE.
    pub fit2_v2: f64,
}

/// One geometry in the comparison.
#[derive(Debug, Clone, Serialize)]
pub struct GeometryResult {
    /// Name.
    pub name: String,
    /// Whiskers.
    pub whiskers: usize,
    /// Per |alpha|.
    pub cells: Vec<GeometryCell>,
    /// Smallest |alpha| from which on fit2 resolves every larger one.
    pub smallest_alpha_deg: Option<f64>,
}

/// The |alpha| values of the geometry comparison, deg.
pub const GEOMETRY_ALPHAS: [f64; 8] = [10.0, 15.0, 20.0, 30.0, 45.0, 60.0, 90.0, 135.0];

/// "Resolvable": fit2's RMSE of both headings under this, deg.
pub const RESOLVED_DEG: f64 = 10.0;

/// The arrays compared by `--geometry`.
pub fn compared_geometries() -> Vec<(String, Geometry)> {
    vec![
        ("2x2".into(), Geometry::default_2x2()),
        ("3x3".into(), Geometry::grid(3, 3, 35.0, 15.0).expect("valid")),
        ("hex7".into(), Geometry::hex7(35.0, 15.0).expect("valid")),
    ]
}

/// Compare arrays on the same flows: phi1 in {0, 15}, +-alpha for every
/// [`GEOMETRY_ALPHAS`], (v1, v2) in {(5.2, 8.3), (6.5, 7.3)}; every 5th
/// sample scored (non-overlapping filter windows).
pub(super) fn run(
    opts: &EvalOptions,
    rng: &mut Rng,
    wake: ModelParams,
    trials: usize,
) -> Vec<GeometryResult> {
    let mut out = vec![];
    for (name, g) in compared_geometries() {
        let mut config = opts.config.clone();
        config.geometry = g.clone();
        let (mut sim, cal) = calibrated(g.clone(), opts.sim, rng);
        let window = config.file.signal.window;
        let mut eng = Engines::new(&config, &cal, wake);
        eng.set_turntable(turntable_sweep(&sim, rng.next_u64(), &cal, window));
        let mut cost = CostAcc::default();
        let mut cells = vec![];
        for alpha in GEOMETRY_ALPHAS {
            let mut acc = Acc::default();
            for phi1 in [0.0, 15.0] {
                for sign in [1.0, -1.0] {
                    for (v1, v2) in [(5.2, 8.3), (6.5, 7.3)] {
                        let phi2 = crate::core::angle::wrap_deg(phi1 + sign * alpha);
                        let cell = Cell { phi1, phi2, v1, v2 };
                        run_cell(
                            &mut sim, &cal, window, &mut eng, cell, trials, 5, false, &mut acc, &mut cost,
                            None,
                        );
                    }
                }
            }
            cells.push(GeometryCell {
                alpha_deg: alpha,
                m1_phi2: rms(&acc.m1_phi2),
                m2: (rms(&acc.m2_phi1), rms(&acc.m2_phi2)),
                fit1_phi2: rms(&acc.f1_phi2),
                fit2: (rms(&acc.f2_phi1), rms(&acc.f2_phi2)),
                fit2_two: acc.f2_two as f64 / acc.f2_phi1.len().max(1) as f64,
                fit2_v2: rms(&acc.f2_v2),
            });
        }
        let ok = |c: &GeometryCell| c.fit2.0 < RESOLVED_DEG && c.fit2.1 < RESOLVED_DEG;
        let mut smallest = None;
        for c in cells.iter().rev() {
            if ok(c) {
                smallest = Some(c.alpha_deg);
            } else {
                break;
            }
        }
        out.push(GeometryResult {
            name,
            whiskers: g.len(),
            cells,
            smallest_alpha_deg: smallest,
        });
    }
    out
}
