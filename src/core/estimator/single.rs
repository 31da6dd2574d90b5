//! `single`: one flow, net heading.
//!
//! 1. The net heading `phi0` is that of the sum of all whisker vectors.
//! 2. The occlusion of each whisker at `phi0` picks the least-shadowed
//!    whiskers (those whose occlusion equals the smallest in the array).
//! 3. The heading is that of their summed vectors; the speed comes from their
//!    mean magnitude, divided by the response ratio `1 - k*occ` at the final
//!    heading, through the speed law.
//!
//! Output: `phi1_deg` and `v1_mps` hold the one flow.

use super::{check, heading_of, ArrayModel, Estimate, EstimateError, Estimator, Flow1, Method, Reading};
use crate::core::geometry::WhiskerSet;
use nalgebra::Vector2;

/// The single-flow estimator.
#[derive(Debug, Clone)]
pub struct Single {
    model: ArrayModel,
    occ: Vec<f64>,
}

impl Single {
    /// A single-flow estimator for this array.
    pub fn new(model: ArrayModel) -> Self {
        let n = model.geometry.len();
        Self {
            model,
            occ: vec![0.0; n],
        }
    }
}

impl Estimator for Single {
    fn method(&self) -> Method {
        Method::Single
    }

    fn estimate(&mut self, readings: &[Reading], _flow1: Option<Flow1>) -> Result<Estimate, EstimateError> {
        check(readings)?;
        let m = &self.model;
        let total: Vector2<f64> = readings.iter().map(|r| r.b).sum();
        let scale = readings.iter().map(|r| r.b.norm()).fold(0.0, f64::max);
        let phi0 = heading_of(&total, scale)?.to_radians();
        m.shadow.occlusions(&m.geometry, phi0, &mut self.occ);
        let min_occ = readings
            .iter()
            .map(|r| self.occ[r.index])
            .fold(f64::INFINITY, f64::min);
        let mut used = WhiskerSet::default();
        let mut sum = Vector2::zeros();
        for r in readings.iter().filter(|r| self.occ[r.index] <= min_occ + 1e-9) {
            used.insert(r.index);
            sum += r.b;
        }
        let phi_deg = heading_of(&sum, scale)?;
        m.shadow
            .occlusions(&m.geometry, phi_deg.to_radians(), &mut self.occ);
        let mut mag = 0.0;
        for r in readings.iter().filter(|r| used.contains(r.index)) {
            mag += r.b.norm() / m.shadow.ratio(self.occ[r.index]).max(1e-6);
        }
        mag /= used.count() as f64;
        Ok(Estimate {
            method: Method::Single,
            phi1_deg: Some(phi_deg),
            phi2_deg: None,
            v1_mps: Some(m.speed_law.speed(mag)),
            v2_mps: None,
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

    #[test]
    fn recovers_one_flow_heading_and_speed() {
        let model = default_model();
        let mut est = Single::new(model.clone());
        for deg in (-180..180).step_by(5) {
            let deg = deg as f64;
            let a = model.speed_law.magnitude(6.5);
            let rs = model_readings(&model, &[(deg, a)]);
            let e = est.estimate(&rs, None).unwrap();
            assert!(diff_deg(e.phi1_deg.unwrap(), deg).abs() < 1e-9, "{deg}: {e:?}");
            assert!((e.v1_mps.unwrap() - 6.5).abs() < 1e-9, "{deg}: {e:?}");
            assert!(e.used.count() >= 2, "{deg}: {e:?}");
        }
    }

    #[test]
    fn zero_signal_is_an_error_not_a_nan() {
        let mut est = Single::new(default_model());
        let rs: Vec<Reading> = (0..4).map(|index| Reading::xy(index, Vector2::zeros())).collect();
        assert_eq!(est.estimate(&rs, None), Err(EstimateError::NoSignal));
        assert_eq!(
            est.estimate(&rs[..1], None),
            Err(EstimateError::TooFewWhiskers(1))
        );
    }
}
