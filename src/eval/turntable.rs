//! The bench's turntable step, simulated on the array under evaluation
//! (Table I, the geometry comparison and `blind` all take it).

use crate::core::calibration::Calibration;
use crate::core::pipeline::{Frame, Front};
use crate::sim::{ArraySim, Flow};
use nalgebra::Vector2;

/// Samples per turntable step (5 s at 100 Hz).
const TURNTABLE_SAMPLES: usize = 500;

/// The bench's turntable step on this very array, as `flowshadow calibrate
/// --turntable` does it: a copy of `array` with its own noise (`seed`) in
/// one 6.5 m/s flow turned through 360 deg in 5 deg steps.
pub(super) fn turntable_sweep(
    array: &ArraySim,
    seed: u64,
    cal: &Calibration,
    window: usize,
) -> crate::core::turntable::Turntable {
    let mut sim = array.clone();
    sim.reseed(seed);
    let n = sim.geometry().len();
    let mut steps = vec![];
    let mut frame = Frame::new(n);
    for k in 0..72 {
        let h = crate::core::angle::wrap_deg(5.0 * k as f64);
        let flows = [Flow::deg(h, 6.5)];
        sim.settle(&flows);
        let mut front = Front::new(cal.clone(), window);
        let mut sum = vec![Vector2::zeros(); n];
        for _ in 0..TURNTABLE_SAMPLES {
            sim.step_into(&flows, &mut frame);
            if let Some(rs) = front.push(&frame) {
                for r in rs {
                    sum[r.index] += r.b;
                }
            }
        }
        for (i, s) in sum.iter().enumerate() {
            steps.push(crate::core::turntable::Step {
                index: i,
                heading_rad: h.to_radians(),
                mean: *s / TURNTABLE_SAMPLES as f64,
            });
        }
    }
    crate::core::turntable::Turntable::fit(&steps, n)
}
