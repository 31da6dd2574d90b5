//! `fit0`, `fit1` and `fit2`, from readings to an [`Estimate`]; fit2's
//! choice between one flow and two (the F test of the module docs).

use super::coarse::SPEED_LADDER;
use super::covariance::project;
use super::{Fit, Solution, Uncertainty};
use crate::core::angle::wrap_deg;
use crate::core::estimator::{check, Estimate, EstimateError, Flow1, Method, Reading};
use crate::core::geometry::WhiskerSet;
use nalgebra::Vector4;
use std::f64::consts::PI;

impl Fit {
    /// One flow (`fit0`) from a guess: Levenberg-Marquardt from `phi_rad`,
    /// `v_mps` only, without the global search. For tracking a flow that
    /// moves little from one frame to the next; the caller should run the
    /// full search
    /// ([`Estimator::estimate`](crate::core::estimator::Estimator::estimate) as
    /// `fit0`) now and then, as the service does at `[service] rule_hz`.
    pub fn fit0_near(
        &mut self,
        readings: &[Reading],
        phi_rad: f64,
        v_mps: f64,
    ) -> Result<Estimate, EstimateError> {
        check(readings)?;
        if !(phi_rad.is_finite() && v_mps.is_finite()) {
            return Err(EstimateError::NonFinite);
        }
        self.prepare(readings);
        if self.obs.iter().all(|v| *v == 0.0) {
            return Err(EstimateError::NoSignal);
        }
        let s = self.refine(Vector4::new(phi_rad, v_mps.max(0.0), 0.0, 0.0), 1);
        Ok(self.one_flow_estimate(Method::Fit0, &s))
    }

    /// `fit2`'s distinct local minima of its last two-flow search,
    /// `(phi1 deg, phi2 deg, v1, v2)` under its labels (flow 1 the weaker),
    /// each with its weighted residual sum of squares, the best first.
    pub fn last_minima(&self) -> Vec<(Vector4<f64>, f64)> {
        let mut out: Vec<(Vector4<f64>, f64)> = vec![];
        let mut alts: Vec<&Solution> = self
            .alts
            .iter()
            .filter(|s| s.rss.is_finite() && s.theta.iter().all(|v| v.is_finite()))
            .collect();
        alts.sort_by(|a, b| a.rss.total_cmp(&b.rss));
        for s in alts {
            let (mu, _) = self.labelled(s);
            if !out.iter().any(|(o, _)| super::covariance::same_minimum(o, &mu)) {
                out.push((mu, s.rss));
            }
        }
        out
    }

    /// Two flows (`fit2`'s model) from a guess `(phi1 deg, phi2 deg, v1,
    /// v2)`: Levenberg-Marquardt from it only, without the global search
    /// or the one-flow choice. The minimum under fit2's labels, its
    /// weighted residual sum of squares and degrees of freedom.
    pub fn fit2_near(
        &mut self,
        readings: &[Reading],
        guess: Vector4<f64>,
    ) -> Result<(Vector4<f64>, f64, u32), EstimateError> {
        check(readings)?;
        if readings.len() < 3 {
            return Err(EstimateError::TooFewWhiskers(readings.len()));
        }
        if !guess.iter().all(|v| v.is_finite()) {
            return Err(EstimateError::NonFinite);
        }
        self.prepare(readings);
        if self.obs.iter().all(|v| *v == 0.0) {
            return Err(EstimateError::NoSignal);
        }
        let theta = Vector4::new(
            guess[0].to_radians(),
            guess[2].max(0.0),
            guess[1].to_radians(),
            guess[3].max(0.0),
        );
        let s = self.refine(theta, 2);
        let (mu, _) = self.labelled(&s);
        Ok((mu, s.rss, (self.obs.len().saturating_sub(4)).max(1) as u32))
    }

    fn used(&self) -> WhiskerSet {
        let mut used = WhiskerSet::default();
        self.idx.iter().for_each(|&i| used.insert(i));
        used
    }

    fn one_flow_estimate(&self, method: Method, s: &Solution) -> Estimate {
        let raw = self.raw_cov(s, 1, 2);
        // theta (phi, v) -> output (phi1 deg, v1).
        let map = [(0usize, 0usize, 180.0 / PI), (1, 2, 1.0)];
        let c = project(&raw, &map);
        let cov = self.finish_cov(c, [true, false, true, false], [s.theta[1], 0.0]);
        let m = self.obs.len();
        Estimate {
            method,
            phi1_deg: Some(wrap_deg(s.theta[0].to_degrees())),
            phi2_deg: None,
            v1_mps: Some(s.theta[1]),
            v2_mps: None,
            used: self.used(),
            uncertainty: Some(Uncertainty {
                cov,
                flows: 1,
                rss: s.rss,
                dof: (m - 2) as u32,
                two_flow_f: None,
                zpen: s.zpen,
            }),
        }
    }

    pub(super) fn fit0(&mut self, readings: &[Reading]) -> Result<Estimate, EstimateError> {
        self.prepare(readings);
        if self.obs.iter().all(|v| *v == 0.0) {
            return Err(EstimateError::NoSignal);
        }
        // The ladder too: the service's triangle and rule meet one flow of
        // 10-14 m/s relative airflow, past the response's peak.
        let s = self.solve_one_with(&SPEED_LADDER);
        Ok(self.one_flow_estimate(Method::Fit0, &s))
    }

    /// `fit1` with flow 1 known, heading and speed (`known`), from a guess
    /// of the free flow: Levenberg-Marquardt from `phi_rad`, `v_mps` only,
    /// without the global search (for a tracker whose free flow moves
    /// little between frames). Without `known.v1_mps` it is
    /// [`Estimator::estimate`](crate::core::estimator::Estimator::estimate) as `fit1`.
    pub fn fit1_near(
        &mut self,
        readings: &[Reading],
        known: Flow1,
        phi_rad: f64,
        v_mps: f64,
    ) -> Result<Estimate, EstimateError> {
        check(readings)?;
        if !(phi_rad.is_finite() && v_mps.is_finite() && known.phi1_rad.is_finite()) {
            return Err(EstimateError::NonFinite);
        }
        self.fit1_from(readings, known, Some((phi_rad, v_mps.max(0.0))))
    }

    pub(super) fn fit1(&mut self, readings: &[Reading], f1: Flow1) -> Result<Estimate, EstimateError> {
        self.fit1_from(readings, f1, None)
    }

    fn fit1_from(
        &mut self,
        readings: &[Reading],
        f1: Flow1,
        start: Option<(f64, f64)>,
    ) -> Result<Estimate, EstimateError> {
        self.prepare(readings);
        let m = self.obs.len();
        let phi1 = f1.phi1_rad;
        let (s, cov, v1) = match f1.v1_mps {
            Some(v1) => {
                self.subtract(phi1, v1);
                let s = match start {
                    Some((phi, v)) => self.refine(Vector4::new(phi, v, 0.0, 0.0), 1),
                    None => self.solve_one_with(&SPEED_LADDER),
                };
                let raw = self.raw_cov(&s, 1, 2);
                let map = [(0usize, 1usize, 180.0 / PI), (1, 3, 1.0)];
                let c = project(&raw, &map);
                let cov = self.finish_cov(c, [false, true, false, true], [v1, s.theta[1]]);
                (s, cov, v1)
            }
            None => {
                // v1 unknown: fit (v1, phi2, v2) with phi1 held, as a
                // two-flow fit whose phi1 step is pinned.
                let sol = self.solve_pinned(phi1);
                // Three parameters moved (v1, phi2, v2): with two whiskers'
                // four readings, dividing by m - 4 left the floors alone.
                let raw = self.raw_cov(&sol, 2, 3);
                let map = [(1usize, 2usize, 1.0), (2, 1, 180.0 / PI), (3, 3, 1.0)];
                let c = project(&raw, &map);
                let cov = self.finish_cov(c, [false, true, true, true], [sol.theta[1], sol.theta[3]]);
                let v1 = sol.theta[1];
                let sol = Solution {
                    theta: Vector4::new(sol.theta[2], sol.theta[3], 0.0, 0.0),
                    ..sol
                };
                (sol, cov, v1)
            }
        };
        Ok(Estimate {
            method: Method::Fit1,
            phi1_deg: Some(wrap_deg(phi1.to_degrees())),
            phi2_deg: Some(wrap_deg(s.theta[0].to_degrees())),
            v1_mps: Some(v1),
            v2_mps: Some(s.theta[1]),
            used: self.used(),
            uncertainty: Some(Uncertainty {
                cov,
                flows: 2,
                rss: s.rss,
                dof: (m - if f1.v1_mps.is_some() { 2 } else { 3 }) as u32,
                two_flow_f: None,
                zpen: s.zpen,
            }),
        })
    }

    pub(super) fn fit2(&mut self, readings: &[Reading]) -> Result<Estimate, EstimateError> {
        if readings.len() < 3 {
            return Err(EstimateError::TooFewWhiskers(readings.len()));
        }
        self.prepare(readings);
        if self.obs.iter().all(|v| *v == 0.0) {
            return Err(EstimateError::NoSignal);
        }
        let m = self.obs.len();
        let one = self.solve_one();
        let two = self.solve_two();
        // Both residuals under the two-flow solution's weights.
        self.set_weights(&two.theta, 2);
        let rss1 = self.evaluate(&one.theta, 1, false);
        let rss2 = self.evaluate(&two.theta, 2, false);
        let f_stat = ((rss1 - rss2).max(0.0) / 2.0) / (rss2 / (m - 4) as f64).max(1e-300);
        if self.options.select && !(f_stat > self.options.two_flow_f) {
            let mut e = self.one_flow_estimate(Method::Fit2, &one);
            if let Some(u) = e.uncertainty.as_mut() {
                u.two_flow_f = Some(f_stat);
            }
            return Ok(e);
        }
        let (mu, cov) = self.ambiguous_cov(&two);
        Ok(Estimate {
            method: Method::Fit2,
            phi1_deg: Some(mu[0]),
            phi2_deg: Some(mu[1]),
            v1_mps: Some(mu[2]),
            v2_mps: Some(mu[3]),
            used: self.used(),
            uncertainty: Some(Uncertainty {
                cov,
                flows: 2,
                rss: two.rss,
                dof: (m - 4) as u32,
                two_flow_f: Some(f_stat),
                zpen: two.zpen,
            }),
        })
    }
}
