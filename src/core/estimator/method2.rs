//! The paper's Method 2: both headings, blind.
//!
//! 1. First phi1: the `theta_n` furthest from the mean of all `theta_n`.
//! 2. Predict flow 1's response `B'_n = (1 - k*occ_n(phi1)) * u(phi1)`.
//! 3. `dB_n = B_n - B'_n`.
//! 4. Decompose into x and y.
//! 5. `phi2 = atan2(sum dB_y, sum dB_x)`.
//! 6. Repeat 2-5 with phi2 as the input flow, to improve phi1.
//!
//! ## Readings of the ambiguous points
//! - Readings are normalised by the array maximum (the paper's `||B_max||`).
//!   The predicted responses have amplitude 1 in those units under the
//!   literal `unit` amplitude (then no speed is given); under `matched` (the
//!   default) flow 1 starts at the outlier's magnitude over its response
//!   ratio, and both amplitudes are then fitted by least squares at the
//!   current headings. The final least-squares amplitudes, scaled back to
//!   calibrated units, give v1 and v2 through the speed law.
//! - "The mean of all `theta_n`" is the circular mean, the heading of the sum
//!   of the unit vectors `u(theta_n)`; distances are wrapped differences.
//! - Step 6 runs `refine` times (the paper: once). Pass 1 re-estimates phi1
//!   from the residual after removing flow 2; each later pass re-estimates
//!   phi2 from the new phi1, then phi1 from the new phi2.
//! - Which flow is flow 1 ([`Labels`]): `outlier` (literal, default) calls
//!   flow 1 the flow seeded by the outlier whisker. `weaker` fits both
//!   amplitudes by least squares to the final headings and calls the weaker
//!   one flow 1 (in the paper's tests, and in flight below the wind speed,
//!   the drone's motion is the weaker flow).
//! - There is no step 3 (whisker removal) in the paper's Method 2: all
//!   whiskers are used.

use super::{
    check, heading_of, ls_amplitudes, Amplitude, ArrayModel, Estimate, EstimateError, Estimator, Flow1,
    Labels, Method, MethodOptions, Reading,
};
use crate::core::angle::{diff_deg, heading_deg, unit, wrap_deg};
use crate::core::geometry::WhiskerSet;
use nalgebra::Vector2;

/// The paper's Method 2.
#[derive(Debug, Clone)]
pub struct Method2 {
    model: ArrayModel,
    options: MethodOptions,
    occ: Vec<f64>,
}

impl Method2 {
    /// Method 2 for this array.
    pub fn new(model: ArrayModel, options: MethodOptions) -> Self {
        let n = model.geometry.len();
        Self {
            model,
            options,
            occ: vec![0.0; n],
        }
    }

    /// Heading (deg) of the residual after removing a flow at `phi_deg`
    /// with amplitude `a` (in normalised units).
    fn residual_heading(
        &mut self,
        readings: &[Reading],
        scale: f64,
        phi_deg: f64,
        a: f64,
    ) -> Result<f64, EstimateError> {
        let m = &self.model;
        let phi = phi_deg.to_radians();
        m.shadow.occlusions(&m.geometry, phi, &mut self.occ);
        let u = unit(phi);
        let mut sum = Vector2::zeros();
        for r in readings {
            sum += r.b * scale - u * (a * m.shadow.ratio(self.occ[r.index]));
        }
        heading_of(&sum, 1.0)
    }
}

impl Estimator for Method2 {
    fn method(&self) -> Method {
        Method::Method2
    }

    fn estimate(&mut self, readings: &[Reading], _flow1: Option<Flow1>) -> Result<Estimate, EstimateError> {
        check(readings)?;
        let max = readings.iter().map(|r| r.b.norm()).fold(0.0, f64::max);
        if !(max > 0.0) {
            return Err(EstimateError::NoSignal);
        }
        let scale = 1.0 / max;
        let matched = self.options.amplitude != Amplitude::Unit;
        // Step 1: the theta furthest from the circular mean.
        let mean: Vector2<f64> = readings
            .iter()
            .filter(|r| r.b.norm() > 0.0)
            .map(|r| r.b / r.b.norm())
            .sum();
        let mean_deg = heading_of(&mean, 1.0)?;
        let outlier = readings
            .iter()
            .filter(|r| r.b.norm() > 0.0)
            .max_by(|a, b| {
                let da = diff_deg(heading_deg(&a.b), mean_deg).abs();
                let db = diff_deg(heading_deg(&b.b), mean_deg).abs();
                da.total_cmp(&db)
            })
            .ok_or(EstimateError::NoSignal)?;
        let mut phi1 = heading_deg(&outlier.b);
        let m = &self.model;
        // Its amplitude: the outlier's magnitude over its response ratio.
        let mut a1 = if matched {
            let occ = m.shadow.occlusion(&m.geometry, outlier.index, phi1.to_radians());
            outlier.b.norm() * scale / m.shadow.ratio(occ).max(1e-6)
        } else {
            1.0
        };
        let mut a2 = 1.0;
        // Steps 2-5, then 6.
        let mut phi2 = self.residual_heading(readings, scale, phi1, a1)?;
        for pass in 0..self.options.refine {
            if pass > 0 {
                phi2 = self.residual_heading(readings, scale, phi1, a1)?;
            }
            if matched {
                if let Some((_, b)) =
                    ls_amplitudes(&self.model, readings, scale, phi1.to_radians(), phi2.to_radians())
                {
                    a2 = b.max(0.0);
                }
            }
            phi1 = self.residual_heading(readings, scale, phi2, a2)?;
            if matched {
                if let Some((a, _)) =
                    ls_amplitudes(&self.model, readings, scale, phi1.to_radians(), phi2.to_radians())
                {
                    a1 = a.max(0.0);
                }
            }
        }
        let amps = ls_amplitudes(&self.model, readings, scale, phi1.to_radians(), phi2.to_radians());
        let (mut v1, mut v2) = match (matched, amps) {
            (true, Some((a, b))) => {
                let law = &self.model.speed_law;
                (
                    Some(law.speed(a.max(0.0) * max)),
                    Some(law.speed(b.max(0.0) * max)),
                )
            }
            _ => (None, None),
        };
        if self.options.labels == Labels::Weaker {
            if let Some((a, b)) = amps {
                if a > b {
                    std::mem::swap(&mut phi1, &mut phi2);
                    std::mem::swap(&mut v1, &mut v2);
                }
            }
        }
        let mut used = WhiskerSet::default();
        readings.iter().for_each(|r| used.insert(r.index));
        Ok(Estimate {
            method: Method::Method2,
            phi1_deg: Some(wrap_deg(phi1)),
            phi2_deg: Some(wrap_deg(phi2)),
            v1_mps: v1,
            v2_mps: v2,
            used,
            uncertainty: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::estimator::testutil::*;

    /// Errors of Method 2 over the paper's grid on the paper's own model,
    /// at the Table I speeds (v1 6.5, v2 8.3).
    fn grid(opts: MethodOptions) -> Vec<(f64, f64, f64, f64)> {
        let model = default_model();
        let mut est = Method2::new(model.clone(), opts);
        let mut out = vec![];
        for phi1 in (0..360).step_by(15) {
            for alpha in [45.0, -45.0, 90.0, -90.0, 135.0, -135.0] {
                let phi1 = phi1 as f64;
                let phi2 = phi1 + alpha;
                let (a1, a2) = (model.speed_law.magnitude(6.5), model.speed_law.magnitude(8.3));
                let rs = model_readings(&model, &[(phi1, a1), (phi2, a2)]);
                let e = est.estimate(&rs, None).unwrap();
                out.push((
                    phi1,
                    alpha,
                    diff_deg(e.phi1_deg.unwrap(), phi1),
                    diff_deg(e.phi2_deg.unwrap(), phi2),
                ));
            }
        }
        out
    }

    #[test]
    fn golden_grid_on_the_paper_model() {
        // Printed for the record (cargo test -- --nocapture): the paper's
        // heuristic is far from exact even on its own noise-free model.
        for amplitude in [Amplitude::Unit, Amplitude::Matched] {
            let g = grid(MethodOptions {
                amplitude,
                ..Default::default()
            });
            for alpha in [45.0, 90.0, 135.0] {
                let v: Vec<_> = g.iter().filter(|r| r.1.abs() == alpha).collect();
                let rms = |k: usize| {
                    (v.iter()
                        .map(|r| if k == 0 { r.2 * r.2 } else { r.3 * r.3 })
                        .sum::<f64>()
                        / v.len() as f64)
                        .sqrt()
                };
                eprintln!("method2 {amplitude:?} |alpha| {alpha}: phi1 rms {:.1} deg, phi2 rms {:.1} deg over phi1 0..345", rms(0), rms(1));
            }
        }
        let g = grid(MethodOptions::default());
        // Where it works: phi1 = 0 (the paper's array orientation), alpha
        // +-90 and +-135, both headings within 25 deg and labelled right.
        for r in g.iter().filter(|r| r.0 == 0.0 && r.1.abs() >= 90.0) {
            assert!(r.2.abs() < 25.0 && r.3.abs() < 25.0, "{r:?}");
        }
        // Where it cannot: at phi1 = 30 deg, alpha = +-135 the outlier whisker
        // is not dominated by flow 1 and a heading is off by more than 45 deg.
        for r in g.iter().filter(|r| r.0 == 30.0 && r.1.abs() == 135.0) {
            assert!(r.2.abs().max(r.3.abs()) > 45.0, "{r:?}");
        }
        // The literal unit amplitude is worse than the matched one.
        let unit = grid(MethodOptions {
            amplitude: Amplitude::Unit,
            ..Default::default()
        });
        let ss = |g: &[(f64, f64, f64, f64)]| g.iter().map(|r| r.2 * r.2 + r.3 * r.3).sum::<f64>();
        assert!(ss(&g) < ss(&unit));
    }

    #[test]
    fn labels_weaker_names_the_weaker_flow_one() {
        let model = default_model();
        let opts = MethodOptions {
            labels: Labels::Weaker,
            ..Default::default()
        };
        let mut est = Method2::new(model.clone(), opts);
        let mut lit = Method2::new(model.clone(), MethodOptions::default());
        // Flow 1 weaker at 0 deg, flow 2 stronger at 135 deg: the literal
        // outlier labels and the weaker-flow labels agree.
        let rs = model_readings(&model, &[(0.0, 1.4), (135.0, 2.3)]);
        let a = est.estimate(&rs, None).unwrap();
        let b = lit.estimate(&rs, None).unwrap();
        assert!(diff_deg(a.phi1_deg.unwrap(), 0.0).abs() < 15.0, "{a:?}");
        assert_eq!(a.phi1_deg, b.phi1_deg);
        // Swap which flow is stronger: weaker labels follow the strength.
        let rs = model_readings(&model, &[(0.0, 2.3), (135.0, 1.4)]);
        let a = est.estimate(&rs, None).unwrap();
        let (p1, p2) = (a.phi1_deg.unwrap(), a.phi2_deg.unwrap());
        assert!(diff_deg(p1, 135.0).abs() < diff_deg(p2, 135.0).abs(), "{a:?}");
        assert_eq!(a.used.count(), 4);
    }
}
