//! The paper's Method 1: phi1 known, solve for phi2.
//!
//! 1. Predict flow 1's response `B'_n = A1 * (1 - k*occ_n(phi1)) * u(phi1)`.
//! 2. `dB_n = B_n - B'_n`.
//! 3. "Remove whisker data where %occ = 0".
//! 4. Decompose `dB_n` into x and y.
//! 5. `phi2 = atan2(sum dB_y, sum dB_x)`.
//!
//! ## Readings of the ambiguous points
//! - **Amplitude `A1`** ([`Flow1Amplitude`]). The paper normalises by the
//!   array maximum and gives no amplitude, so the literal reading (`unit`) is
//!   `A1 = 1` in units where the largest whisker reads 1. When v1 is known
//!   (`speed`, and `auto` with v1) the readings stay in calibrated units and
//!   `A1 = (v1 / speed_mps)^2` through the speed law, which is what flow 1
//!   alone would make an unshadowed whisker read. `auto` (default) uses
//!   `speed` when v1 is known, else `matched` (below).
//! - **Step 3** ([`Step3`]). Occlusion from flow 2 is not known before phi2
//!   is, so the `%occ` of step 3 is flow 1's. The literal reading
//!   (`drop_unshadowed`, default) drops the whiskers flow 1 leaves
//!   unshadowed, whose residual carries the largest error from a wrong `A1`;
//!   the shadowed ones, where flow 1 reads only `1 - k`, keep mostly flow 2.
//!   Headings such as 26 deg leave every whisker of the 2x2 unshadowed; then
//!   all are kept. `keep_all` skips the step.
//!
//! ## Speeds
//! In calibrated units the residual of the kept whiskers is
//! `A2 * sum (1 - k*occ_n(phi2)) * u(phi2)` under the paper's additive model,
//! so `v2` comes from `A2` through the speed law. In `unit` mode no speed is
//! given. `v1` is passed through when known.
//!
//! - **`matched`** (default without v1): `A1` starts as the least-squares
//!   amplitude of one flow at phi1; then the secant method finds the `A1` at
//!   which the joint least-squares amplitude of flow 1, at phi1 and at the
//!   phi2 that `A1` leaves in the residual, is `A1` again (30 steps at most).
//!
//! ## Where it cannot recover the headings
//! Under the paper's own (additive) model with the right `A1` (v1 known) the
//! subtraction is exact and phi2 is recovered for every phi1 and alpha.
//! Without v1, `matched` recovers phi2 within 5 deg when phi1 is along an
//! array axis, and at phi1 = 15 deg for |alpha| >= 90; where flow 1 barely
//! shadows the 2x2 (phi1 near 30 or 60 deg off an axis) and alpha = 45 it
//! settles on a wrong amplitude and misses by up to 80 deg. `unit` is worse
//! everywhere but at a few cells. `cargo test method1 -- --nocapture`
//! prints both grids.

use super::{
    check, heading_of, ls_amplitude, ls_amplitudes, Amplitude, ArrayModel, Estimate, EstimateError,
    Estimator, Flow1, Method, MethodOptions, Reading, Step3,
};
use crate::core::angle::unit;
use crate::core::geometry::WhiskerSet;
use nalgebra::Vector2;

/// The paper's Method 1.
#[derive(Debug, Clone)]
pub struct Method1 {
    model: ArrayModel,
    options: MethodOptions,
    occ: Vec<f64>,
}

impl Method1 {
    /// Method 1 for this array.
    pub fn new(model: ArrayModel, options: MethodOptions) -> Self {
        let n = model.geometry.len();
        Self {
            model,
            options,
            occ: vec![0.0; n],
        }
    }
}

/// Which whiskers step 3 keeps, given flow 1's occlusions.
pub(crate) fn step3_keep(step3: Step3, readings: &[Reading], occ: &[f64]) -> WhiskerSet {
    let mut keep = WhiskerSet::default();
    for r in readings {
        if step3 == Step3::KeepAll || occ[r.index] > 1e-9 {
            keep.insert(r.index);
        }
    }
    if keep.count() == 0 {
        readings.iter().for_each(|r| keep.insert(r.index));
    }
    keep
}

/// Secant steps of the amplitude match.
const MATCH_STEPS: usize = 30;

impl Method1 {
    /// Step 2-5: heading of the summed residual after removing flow 1 with
    /// amplitude `a1` from the `used` whiskers (occlusions in `self.occ`).
    fn residual(
        &self,
        readings: &[Reading],
        used: WhiskerSet,
        scale: f64,
        u1: Vector2<f64>,
        a1: f64,
    ) -> Vector2<f64> {
        let m = &self.model;
        readings
            .iter()
            .filter(|r| used.contains(r.index))
            .map(|r| r.b * scale - u1 * (a1 * m.shadow.ratio(self.occ[r.index])))
            .sum()
    }

    /// `matched`: the flow-1 amplitude `a` at which the joint least-squares
    /// amplitude of flow 1, at phi1 and at the phi2 that `a` gives, is `a`
    /// again. Solved by the secant method from the one-flow amplitude.
    fn match_amplitude(&self, readings: &[Reading], used: WhiskerSet, scale: f64, phi1: f64, a0: f64) -> f64 {
        let u1 = unit(phi1);
        let g = |a: f64| -> Option<f64> {
            let sum = self.residual(readings, used, scale, u1, a);
            if sum.norm() < 1e-12 {
                return None;
            }
            let phi2 = sum.y.atan2(sum.x);
            ls_amplitudes(&self.model, readings, scale, phi1, phi2).map(|(a1, _)| a1.max(0.0) - a)
        };
        let (mut a, mut b) = (a0, a0);
        let Some(mut ga) = g(a) else { return a0 };
        b += ga;
        let Some(mut gb) = g(b) else { return a0 };
        for _ in 0..MATCH_STEPS {
            if gb.abs() < 1e-10 || (gb - ga).abs() < 1e-15 {
                break;
            }
            let c = (b - gb * (b - a) / (gb - ga)).clamp(0.0, 10.0);
            (a, ga) = (b, gb);
            b = c;
            match g(b) {
                Some(v) => gb = v,
                None => break,
            }
        }
        b
    }
}

impl Estimator for Method1 {
    fn method(&self) -> Method {
        Method::Method1
    }

    fn estimate(&mut self, readings: &[Reading], flow1: Option<Flow1>) -> Result<Estimate, EstimateError> {
        check(readings)?;
        let f1 = flow1.ok_or(EstimateError::NeedsPhi1)?;
        let max = readings.iter().map(|r| r.b.norm()).fold(0.0, f64::max);
        if !(max > 0.0) {
            return Err(EstimateError::NoSignal);
        }
        let phi1 = f1.phi1_rad;
        let (scale, mut a1, calibrated, matched) = match (self.options.amplitude, f1.v1_mps) {
            (Amplitude::Speed | Amplitude::Auto, Some(v1)) => {
                (1.0, self.model.speed_law.magnitude(v1), true, false)
            }
            (Amplitude::Speed, None) => return Err(EstimateError::NeedsV1),
            (Amplitude::Unit, _) => (1.0 / max, 1.0, false, false),
            (Amplitude::Matched | Amplitude::Auto, _) => {
                let a = ls_amplitude(&self.model, readings, 1.0 / max, phi1).max(0.0);
                (1.0 / max, a, false, true)
            }
        };
        let m = &self.model;
        m.shadow.occlusions(&m.geometry, phi1, &mut self.occ);
        let u1 = unit(phi1);
        let used = step3_keep(self.options.step3, readings, &self.occ);
        if matched {
            a1 = self.match_amplitude(readings, used, scale, phi1, a1);
        }
        let sum = self.residual(readings, used, scale, u1, a1);
        let phi2_deg = heading_of(&sum, max * scale)?;
        let m = &self.model;
        let v2_mps = calibrated.then(|| {
            m.shadow
                .occlusions(&m.geometry, phi2_deg.to_radians(), &mut self.occ);
            let weight: f64 = used.indices().map(|i| m.shadow.ratio(self.occ[i])).sum();
            m.speed_law.speed(sum.norm() / weight.max(1e-9))
        });
        Ok(Estimate {
            method: Method::Method1,
            phi1_deg: Some(crate::core::angle::wrap_deg(phi1.to_degrees())),
            phi2_deg: Some(phi2_deg),
            v1_mps: f1.v1_mps,
            v2_mps,
            used,
            uncertainty: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::angle::diff_deg;
    use crate::core::estimator::testutil::*;

    const ALPHAS: [f64; 6] = [45.0, -45.0, 90.0, -90.0, 135.0, -135.0];

    #[test]
    fn recovers_phi2_exactly_on_the_paper_model_with_v1() {
        let model = default_model();
        for step3 in [Step3::DropUnshadowed, Step3::KeepAll] {
            let opts = MethodOptions {
                step3,
                ..Default::default()
            };
            let mut est = Method1::new(model.clone(), opts);
            for phi1 in (0..360).step_by(15) {
                for alpha in ALPHAS {
                    for (v1, v2) in [(5.2, 7.3), (6.5, 8.3), (6.5, 7.3)] {
                        let phi1 = phi1 as f64;
                        let phi2 = phi1 + alpha;
                        let (a1, a2) = (model.speed_law.magnitude(v1), model.speed_law.magnitude(v2));
                        let rs = model_readings(&model, &[(phi1, a1), (phi2, a2)]);
                        let f1 = Flow1 {
                            phi1_rad: phi1.to_radians(),
                            v1_mps: Some(v1),
                        };
                        let e = est.estimate(&rs, Some(f1)).unwrap();
                        let err = diff_deg(e.phi2_deg.unwrap(), phi2);
                        assert!(err.abs() < 1e-6, "{step3:?} phi1 {phi1} alpha {alpha}: {err}");
                        assert!((e.v2_mps.unwrap() - v2).abs() < 1e-6, "{e:?}");
                        assert_eq!(e.v1_mps, Some(v1));
                    }
                }
            }
        }
    }

    #[test]
    fn without_v1_matched_recovers_and_unit_is_printed() {
        // No v1: `auto` fits flow 1's amplitude (matched); the literal unit
        // amplitude is printed for the record and is far worse.
        let model = default_model();
        let mut matched = Method1::new(model.clone(), MethodOptions::default());
        let mut unit = Method1::new(
            model.clone(),
            MethodOptions {
                amplitude: Amplitude::Unit,
                ..Default::default()
            },
        );
        let mut worst_unit: f64 = 0.0;
        for phi1 in (0..360).step_by(15) {
            for alpha in ALPHAS {
                let phi1 = phi1 as f64;
                let phi2 = phi1 + alpha;
                let (a1, a2) = (model.speed_law.magnitude(6.5), model.speed_law.magnitude(8.3));
                let rs = model_readings(&model, &[(phi1, a1), (phi2, a2)]);
                let f1 = Some(Flow1 {
                    phi1_rad: phi1.to_radians(),
                    v1_mps: None,
                });
                let e = matched.estimate(&rs, f1).unwrap();
                let err = diff_deg(e.phi2_deg.unwrap(), phi2);
                if err.abs() > 0.5 {
                    eprintln!("method1 matched: phi1 {phi1:5.1} alpha {alpha:6.1} phi2 error {err:7.2} deg");
                }
                // Exact where flow 1 shadows the array (phi1 near the axes);
                // see the module docs for where it is not.
                if phi1 % 90.0 == 0.0 || (phi1 % 90.0 == 15.0 && alpha.abs() >= 90.0) {
                    assert!(err.abs() < 5.0, "matched phi1 {phi1} alpha {alpha}: {err}");
                }
                assert!(e.v2_mps.is_none());
                let u = unit.estimate(&rs, f1).unwrap();
                let err_u = diff_deg(u.phi2_deg.unwrap(), phi2);
                if phi1 <= 15.0 {
                    eprintln!("method1 unit: phi1 {phi1:5.1} alpha {alpha:6.1} phi2 error {err_u:7.2} deg");
                }
                worst_unit = worst_unit.max(err_u.abs());
            }
        }
        assert!(
            worst_unit > 10.0,
            "unit amplitude was expected to be approximate: {worst_unit}"
        );
    }

    #[test]
    fn needs_phi1() {
        let model = default_model();
        let mut est = Method1::new(model.clone(), MethodOptions::default());
        let rs = model_readings(&model, &[(0.0, 1.0)]);
        assert_eq!(est.estimate(&rs, None), Err(EstimateError::NeedsPhi1));
        let opts = MethodOptions {
            amplitude: Amplitude::Speed,
            ..Default::default()
        };
        let mut est = Method1::new(model, opts);
        let f1 = Flow1 {
            phi1_rad: 0.0,
            v1_mps: None,
        };
        assert_eq!(est.estimate(&rs, Some(f1)), Err(EstimateError::NeedsV1));
    }

    #[test]
    fn step3_drops_flow1_unshadowed_whiskers() {
        let model = default_model();
        let mut est = Method1::new(model.clone(), MethodOptions::default());
        let rs = model_readings(&model, &[(0.0, 1.0), (90.0, 1.5)]);
        let e = est
            .estimate(
                &rs,
                Some(Flow1 {
                    phi1_rad: 0.0,
                    v1_mps: Some(5.5),
                }),
            )
            .unwrap();
        // Flow 1 toward +x shadows 2 (behind 1) and 4 (behind 3).
        assert_eq!(e.used.ids(&model.geometry), "2 4");
        // At 26 deg every whisker is unshadowed: all are kept.
        let rs = model_readings(&model, &[(26.0, 1.0), (116.0, 1.5)]);
        let e = est
            .estimate(
                &rs,
                Some(Flow1 {
                    phi1_rad: 26f64.to_radians(),
                    v1_mps: Some(5.5),
                }),
            )
            .unwrap();
        assert_eq!(e.used.count(), 4);
    }
}
