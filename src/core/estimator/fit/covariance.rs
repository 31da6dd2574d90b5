//! The uncertainty of the fits: the Gauss-Newton covariance, inflated and
//! floored ([`Uncertainty`](super::Uncertainty)); fit2's mixture over the
//! minima and labels the readings cannot tell apart; and the Fisher
//! information of the forward model ([`fisher`]), whose inverse is the
//! Cramer-Rao bound.

use super::{Fit, Solution};
use crate::core::angle::{unit, wrap_deg};
use crate::core::estimator::forward::ForwardModel;
use nalgebra::{Matrix4, Vector2, Vector4};
use std::f64::consts::PI;

/// A covariance of fitted parameters carried to output order: `map` holds
/// (parameter index, output index, scale) for each output given; the rest
/// stays zero.
pub(super) fn project(raw: &Matrix4<f64>, map: &[(usize, usize, f64)]) -> Matrix4<f64> {
    let mut c = Matrix4::zeros();
    for &(a, oa, ka) in map {
        for &(b, ob, kb) in map {
            c[(oa, ob)] = raw[(a, b)] * ka * kb;
        }
    }
    c
}

/// Estimates `(phi1, phi2, v1, v2)` with the two flows' labels the other
/// way round.
fn flip(mu: &Vector4<f64>) -> Vector4<f64> {
    Vector4::new(mu[1], mu[0], mu[3], mu[2])
}

/// A covariance of `(phi1, phi2, v1, v2)` with the two flows' labels the
/// other way round.
pub fn swap_flows(c: &Matrix4<f64>) -> Matrix4<f64> {
    let p = [1usize, 0, 3, 2];
    Matrix4::from_fn(|a, b| c[(p[a], p[b])])
}

/// Mixture components of fit2's covariance lighter than this (relative to
/// the best solution) are left out.
const AMBIGUITY: f64 = 1e-3;

/// The standard normal distribution function (Abramowitz and Stegun
/// 7.1.26 for erf; absolute error under 1.5e-7).
fn normal_cdf(x: f64) -> f64 {
    let z = x.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.327_591_1 * z);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736 + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let erf = 1.0 - poly * (-z * z).exp();
    if x >= 0.0 {
        0.5 * (1.0 + erf)
    } else {
        0.5 * (1.0 - erf)
    }
}

impl Fit {
    /// Covariance of the fitted parameters, `[phi_a, v_a, phi_b, v_b]`, in
    /// rad and m/s, raw (not inflated): `s^2 (J^T J)^-1`.
    /// `free` flows (two parameters each); `moved` of those parameters the
    /// fit moved (one fewer with phi1 pinned): the residual variance is
    /// `rss / (m - moved)`.
    pub(super) fn raw_cov(&self, s: &Solution, free: usize, moved: usize) -> Matrix4<f64> {
        let p = 2 * free;
        let m = self.obs.len();
        let s2 = if m > moved {
            s.rss / (m - moved) as f64
        } else {
            0.0
        };
        let mut out = Matrix4::zeros();
        // By Cholesky: J^T J is positive semi-definite, and the general
        // inverse of a numerically singular one (fit2 with a whisker out)
        // gave variances of -1e13, read as sigma 0 (tests/whiskers_out.rs).
        if let Some(inv) = s.jtj.cholesky().map(|c| c.inverse()) {
            for a in 0..p {
                for b in 0..p {
                    out[(a, b)] = inv[(a, b)] * s2;
                }
            }
        } else {
            for a in 0..p {
                out[(a, a)] = f64::INFINITY;
            }
        }
        out
    }

    /// Inflate and floor a covariance in output order `(phi1 deg, phi2
    /// deg, v1, v2)`; `present` says which outputs were fitted.
    pub(super) fn finish_cov(
        &self,
        mut c: Matrix4<f64>,
        present: [bool; 4],
        speeds: [f64; 2],
    ) -> Matrix4<f64> {
        let o = &self.options;
        c *= o.cov_scale * o.cov_scale;
        for k in 0..4 {
            if !present[k] {
                for j in 0..4 {
                    c[(k, j)] = 0.0;
                    c[(j, k)] = 0.0;
                }
                continue;
            }
            c[(k, k)] += if k < 2 {
                o.heading_floor_deg * o.heading_floor_deg
            } else {
                (o.speed_floor * speeds[k - 2]).powi(2)
            };
        }
        c
    }

    /// A two-flow solution in output order `(phi1 deg, phi2 deg, v1, v2)`
    /// under fit2's labels (flow 1 the weaker), and its raw covariance.
    pub(super) fn labelled(&self, s: &Solution) -> (Vector4<f64>, Matrix4<f64>) {
        let raw = self.raw_cov(s, 2, 4);
        let (ia, ib) = if s.theta[1] > s.theta[3] { (2, 0) } else { (0, 2) };
        // theta index -> output index and scale.
        let map = [
            (ia, 0usize, 180.0 / PI),
            (ib, 1, 180.0 / PI),
            (ia + 1, 2, 1.0),
            (ib + 1, 3, 1.0),
        ];
        let c = project(&raw, &map);
        let mu = Vector4::new(
            wrap_deg(s.theta[ia].to_degrees()),
            wrap_deg(s.theta[ib].to_degrees()),
            s.theta[ia + 1],
            s.theta[ib + 1],
        );
        (mu, c)
    }

    /// fit2's estimate and covariance, honest about what the readings
    /// cannot tell apart. The estimate is the best solution; the covariance
    /// is that of a mixture about it ([`AMBIGUITY`]): every other local
    /// minimum of the search, weighted by its likelihood against the best
    /// (`exp(-((nll_k - nll_best) / s^2 + zpen_k - zpen_best) / 2)`, `s^2` the best fit's residual
    /// variance, at least the configured noise, inflated by `cov_scale^2`
    /// as the Jacobian's covariance is), and, for each, the same
    /// flows with the labels the other way round, weighted by the chance
    /// that the weaker fitted flow is in fact the stronger one (its speeds'
    /// difference over its sigma, Gaussian).
    pub(super) fn ambiguous_cov(&self, best: &Solution) -> (Vector4<f64>, Matrix4<f64>) {
        let o = &self.options;
        let m = self.obs.len();
        let (mu0, c0) = self.labelled(best);
        let floors = |c: Matrix4<f64>, mu: &Vector4<f64>| self.finish_cov(c, [true; 4], [mu[2], mu[3]]);
        // The noise variance the covariance itself is scaled by.
        let s2 = (best.rss / (m as f64 - 4.0).max(1.0)).max(1.0) * o.cov_scale * o.cov_scale;
        let finite = |s: &Solution| s.nll.is_finite() && s.theta.iter().all(|v| v.is_finite());
        if !finite(best) {
            return (mu0, floors(c0, &mu0));
        }
        // Distinct minima (the search's starts often meet in one), the best
        // first.
        let mut minima: Vec<(f64, Vector4<f64>, Matrix4<f64>)> = vec![(1.0, mu0, c0)];
        for s in self.alts.iter().filter(|s| finite(s)) {
            let (mu, c) = self.labelled(s);
            // An alternative the Jacobian cannot bound (a flow at zero speed
            // has no heading) would make every sigma infinite: left out.
            if !c.iter().all(|v| v.is_finite()) {
                continue;
            }
            if minima
                .iter()
                .any(|(_, m2, _)| same_minimum(&mu, m2) || same_minimum(&flip(&mu), m2))
            {
                continue;
            }
            // The z terms carry their own scale (see Solution::score).
            let d = (s.nll - best.nll) / s2 + (s.zpen - best.zpen);
            let w = (-d.max(0.0) / 2.0).exp();
            if w > AMBIGUITY {
                minima.push((w, mu, c));
            }
        }
        let mut parts: Vec<(f64, Vector4<f64>, Matrix4<f64>)> = vec![];
        for (w, mu, c) in minima {
            let full = floors(c, &mu);
            let var = full[(2, 2)] + full[(3, 3)] - 2.0 * full[(2, 3)];
            let p = if var > 0.0 {
                normal_cdf(-(mu[3] - mu[2]) / var.sqrt())
            } else {
                0.0
            };
            parts.push((w * (1.0 - p), mu, c));
            parts.push((w * p, flip(&mu), swap_flows(&c)));
        }
        let total: f64 = parts.iter().map(|p| p.0).sum();
        if !(total > 0.0) {
            return (mu0, floors(c0, &mu0));
        }
        let mut within = Matrix4::zeros();
        let mut spread = Matrix4::zeros();
        for (w, mu, c) in &parts {
            let w = w / total;
            within += c * w;
            let mut d = mu - mu0;
            d[0] = wrap_deg(d[0]);
            d[1] = wrap_deg(d[1]);
            spread += d * d.transpose() * w;
        }
        (mu0, floors(within, &mu0) + spread)
    }
}

/// Two labelled minima `(phi1 deg, phi2 deg, v1, v2)` are one: headings
/// within 1 deg, speeds within 0.05 m/s (the search's starts often meet
/// in one).
pub(super) fn same_minimum(a: &Vector4<f64>, b: &Vector4<f64>) -> bool {
    (0..2).all(|k| wrap_deg(a[k] - b[k]).abs() < 1.0) && (2..4).all(|k| (a[k] - b[k]).abs() < 0.05)
}

/// Fisher information of the forward model's readings (calibrated units)
/// for the flows `(heading_rad, speed)`, parameters ordered
/// `[phi_1, v_1, phi_2, v_2, ...]` over the flows whose `free` flag is set,
/// under a noise covariance `noise` (2N x 2N, whisker-major `[bx, by]`):
/// `J^T noise^-1 J`. `None` when `noise` is singular.
pub fn fisher(
    model: &ForwardModel,
    flows: &[(f64, f64)],
    free: &[bool],
    noise: &nalgebra::DMatrix<f64>,
) -> Option<nalgebra::DMatrix<f64>> {
    let n = model.geometry().len();
    let p = 2 * free.iter().filter(|f| **f).count();
    let mut j = nalgebra::DMatrix::zeros(2 * n, p);
    for i in 0..n {
        let vel: Vector2<f64> = flows
            .iter()
            .map(|&(phi, v)| unit(phi) * (v * model.factor(i, phi).0))
            .sum();
        let sp = vel.norm();
        let (g, dg) = model.curve(sp);
        let (a, b, nv) = if sp > 1e-9 {
            (g / sp, dg - g / sp, vel / sp)
        } else {
            (0.0, 0.0, Vector2::zeros())
        };
        let m = nalgebra::Matrix2::new(
            a + b * nv.x * nv.x,
            b * nv.x * nv.y,
            b * nv.x * nv.y,
            a + b * nv.y * nv.y,
        );
        let mut col = 0;
        for (f, &(phi, v)) in flows.iter().enumerate() {
            if !free[f] {
                continue;
            }
            let (s, c) = phi.sin_cos();
            let (fa, dfa) = model.factor(i, phi);
            let dphi = m * Vector2::new(v * (dfa * c - fa * s), v * (dfa * s + fa * c));
            let dv = m * Vector2::new(fa * c, fa * s);
            j[(2 * i, col)] = dphi.x;
            j[(2 * i + 1, col)] = dphi.y;
            j[(2 * i, col + 1)] = dv.x;
            j[(2 * i + 1, col + 1)] = dv.y;
            col += 2;
        }
    }
    let inv = noise.clone().try_inverse()?;
    Some(j.transpose() * inv * j)
}
