//! `track2` cold: fit2's basins carried from window to window (the
//! module docs of [`super`], "Cold").

use super::{Track2, CHOICE_TAU_S};
use crate::core::angle::wrap_deg;
use crate::core::estimator::fit::Uncertainty;
use crate::core::estimator::{Estimate, Estimator, Method, Reading};
use nalgebra::Vector4;

/// A basin of fit2's two-flow model, carried from window to window.
#[derive(Debug, Clone, Copy)]
pub(super) struct Basin {
    /// `(phi1 deg, phi2 deg, v1, v2)`, fit2's labels.
    mu: Vector4<f64>,
    score: f64,
}

impl Track2 {
    /// Cold: every distinct minimum fit2 found is a basin, carried from
    /// window to window by Levenberg-Marquardt from where it was, scored
    /// by the discounted sum of its residuals; the best basin is reported
    /// (hysteresis [`TrackOptions::switch_margin`]) while fit2 chose two
    /// flows in most windows lately, else fit2's one flow.
    pub(super) fn cold(&mut self, rs: &[Reading], dt: f64, blind: Estimate) -> Estimate {
        let o = self.options;
        let decay = (-dt / o.memory_s.max(1e-3)).exp();
        let a = if dt > 0.0 {
            1.0 - (-dt / CHOICE_TAU_S).exp()
        } else {
            1.0
        };
        let two_now = if blind.phi2_deg.is_some() { 1.0 } else { 0.0 };
        self.two_share += (two_now - self.two_share) * a;
        let minima = self.fit2.last_minima();
        // The reported basin, before any is carried (some may not be).
        let current = self.basins.get(self.basin).map(|b| b.mu);
        // Carry every basin to this window.
        let mut carried: Vec<(Basin, f64, u32)> = vec![];
        for b in std::mem::take(&mut self.basins) {
            if let Ok((mu, rss, dof)) = self.fit2.fit2_near(rs, b.mu) {
                carried.push((
                    Basin {
                        mu,
                        score: b.score * decay,
                    },
                    rss,
                    dof,
                ));
            }
        }
        let s2 = carried
            .iter()
            .map(|c| c.1 / f64::from(c.2))
            .chain(
                minima
                    .first()
                    .map(|m| m.1 / f64::from(((rs.len() * 2).saturating_sub(4)).max(1) as u32)),
            )
            .fold(f64::INFINITY, f64::min)
            .max(1.0);
        for c in carried.iter_mut() {
            c.0.score += c.1 / s2;
        }
        // New basins: fit2's minima no basin holds, behind the best.
        let close = |x: &Vector4<f64>, y: &Vector4<f64>| {
            (0..2).all(|k| crate::core::angle::diff_deg(x[k], y[k]).abs() < 5.0)
                && (2..4).all(|k| (x[k] - y[k]).abs() < 0.5)
        };
        let best_score = carried.iter().map(|c| c.0.score).fold(f64::INFINITY, f64::min);
        for (mu, rss) in minima.iter().take(3) {
            if carried.iter().any(|c| close(&c.0.mu, mu)) {
                continue;
            }
            let score = if best_score.is_finite() {
                best_score
                    + o.birth_penalty
                    + (rss / s2 - carried.iter().map(|c| c.1 / s2).fold(f64::INFINITY, f64::min)).max(0.0)
            } else {
                rss / s2
            };
            carried.push((Basin { mu: *mu, score }, *rss, 1));
        }
        // Merge basins that met, keep the best few; the reported one with
        // hysteresis.
        carried.sort_by(|x, y| x.0.score.total_cmp(&y.0.score));
        let mut kept: Vec<Basin> = vec![];
        for (b, _, _) in carried {
            if kept.len() < o.max_hypotheses.max(2) + 2 && !kept.iter().any(|k| close(&k.mu, &b.mu)) {
                kept.push(b);
            }
        }
        self.basins = kept;
        self.basin = 0;
        if let Some(cur) = current {
            if let Some(i) = self.basins.iter().position(|b| close(&b.mu, &cur)) {
                if self.basins[i].score <= self.basins[0].score + o.switch_margin {
                    self.basin = i;
                }
            }
        }
        let two = if self.two {
            self.two_share > 0.4
        } else {
            self.two_share > 0.6
        };
        self.two = two;
        match (self.basins.get(self.basin), two) {
            (Some(b), true) => Estimate {
                method: Method::Track2,
                phi1_deg: Some(wrap_deg(b.mu[0])),
                phi2_deg: Some(wrap_deg(b.mu[1])),
                v1_mps: Some(b.mu[2]),
                v2_mps: Some(b.mu[3]),
                // fit2's covariance of this window when it chose two flows:
                // what one window leaves uncertain, the ambiguity among
                // minima included; none when it chose one (its covariance
                // says nothing of a second flow).
                uncertainty: blind
                    .uncertainty
                    .filter(|u| u.flows == 2)
                    .map(|u| Uncertainty { flows: 2, ..u }),
                ..blind
            },
            _ if blind.phi2_deg.is_none() => Estimate {
                method: Method::Track2,
                ..blind
            },
            _ => match self.fit0.estimate(rs, None) {
                Ok(e) => Estimate {
                    method: Method::Track2,
                    ..e
                },
                Err(_) => Estimate {
                    method: Method::Track2,
                    ..blind
                },
            },
        }
    }
}
