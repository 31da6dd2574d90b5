//! The reading-space model the fit minimises: the observations of one
//! call (`prepare`), the weight of each reading, the z terms, and the
//! model's weighted residuals and their Jacobian (`evaluate`).

use super::Fit;
use crate::core::angle::unit;
use crate::core::estimator::Reading;
use nalgebra::{Vector2, Vector4};

impl Fit {
    pub(super) fn prepare(&mut self, readings: &[Reading]) {
        self.obs.clear();
        self.vobs.clear();
        self.zobs.clear();
        self.idx.clear();
        self.fixed.clear();
        for r in readings {
            let mut r = *r;
            if let Some(t) = &self.turntable {
                r.b = t.apply(r.index, r.b);
            }
            let w = self.model.velocity_of(&r.b);
            self.obs.push(r.b.x);
            self.obs.push(r.b.y);
            self.vobs.push(w.x);
            self.vobs.push(w.y);
            let z = r.z.filter(|z| z.is_finite() && self.options.z_sigma > 0.0);
            self.zobs.push(z.map_or(f64::NAN, |z| z.max(0.0) + 1.0));
            self.idx.push(r.index);
            self.fixed.push(Vector2::zeros());
        }
        // 0.9 x the peak: the z reading's own excess (a whisker's
        // oscillation adds to its mean square tilt) stays below it.
        let near_peak = self.model.z_of(0.9 * self.model.peak_speed()) + 1.0;
        self.z_coarse = self.zobs.iter().any(|&a| a >= near_peak);
        let m = self.obs.len();
        self.pred.resize(m, 0.0);
        self.res.resize(m, 0.0);
        self.jac.resize(m, [0.0; 4]);
        let w = 1.0 / self.options.noise;
        self.wt = vec![w; m / 2];
        self.ln_var = 0.0;
    }

    /// Variance of a reading at local speed `s`.
    pub(super) fn var_at(&self, s: f64) -> f64 {
        let o = &self.options;
        if o.speed_error == 0.0 {
            return o.noise * o.noise;
        }
        let dg = self.model.curve(s).1;
        o.noise * o.noise + (o.speed_error * s * dg).powi(2)
    }

    /// The z term of whisker `j` at model local speed `s` (0 without z):
    /// see [`FitOptions::z_sigma`](super::FitOptions::z_sigma).
    #[inline]
    pub(super) fn z_term(&self, j: usize, s: f64) -> f64 {
        let a = self.zobs[j];
        if a.is_nan() {
            return 0.0;
        }
        let b = self.model.z_of(s) + 1.0;
        let r = 2.0 * (a - b) / ((a + b) * self.options.z_sigma);
        r * r
    }

    /// The z terms of every used whisker at `theta`.
    pub(super) fn z_penalty(&self, theta: &Vector4<f64>, free: usize) -> f64 {
        if self.zobs.iter().all(|z| z.is_nan()) {
            return 0.0;
        }
        (0..self.idx.len())
            .map(|j| self.z_term(j, self.velocity(j, theta, free).norm()))
            .sum()
    }

    /// Local velocity of the model at used whisker `j`.
    fn velocity(&self, j: usize, theta: &Vector4<f64>, free: usize) -> Vector2<f64> {
        let i = self.idx[j];
        let mut v = self.fixed[j];
        for f in 0..free {
            let (phi, sp) = (theta[2 * f], theta[2 * f + 1]);
            v += unit(phi) * (sp * self.model.factor(i, phi).0);
        }
        v
    }

    /// Weights from the model's local speeds at `theta`.
    pub(super) fn set_weights(&mut self, theta: &Vector4<f64>, free: usize) {
        self.ln_var = 0.0;
        for j in 0..self.idx.len() {
            let var = self.var_at(self.velocity(j, theta, free).norm());
            self.wt[j] = 1.0 / var.sqrt();
            self.ln_var += 2.0 * var.ln();
        }
    }

    /// A known flow: part of the model, and subtracted from the velocity
    /// space observations of the coarse search.
    pub(super) fn subtract(&mut self, phi: f64, v: f64) {
        let u = unit(phi);
        for (k, &i) in self.idx.iter().enumerate() {
            let f = self.model.factor(i, phi).0 * v;
            self.vobs[2 * k] -= f * u.x;
            self.vobs[2 * k + 1] -= f * u.y;
            self.fixed[k] += u * f;
        }
    }

    /// Residual sum of squares in reading space and (optionally) the
    /// Jacobian of the model at `theta` with `free` free flows on top of
    /// the known ones.
    pub(super) fn evaluate(&mut self, theta: &Vector4<f64>, free: usize, with_jac: bool) -> f64 {
        let mut rss = 0.0;
        // Each free flow's heading's sine and cosine, once for all whiskers.
        let mut sc = [(0.0, 0.0); 2];
        for (f, sc) in sc.iter_mut().enumerate().take(free) {
            *sc = theta[2 * f].sin_cos();
        }
        for (j, &i) in self.idx.iter().enumerate() {
            let mut vel = self.fixed[j];
            // dV/dtheta, columns per parameter.
            let mut dvx = [0.0; 4];
            let mut dvy = [0.0; 4];
            for f in 0..free {
                let (phi, v) = (theta[2 * f], theta[2 * f + 1]);
                let (fa, dfa) = self.model.factor(i, phi);
                let (s, c) = sc[f];
                vel += Vector2::new(c, s) * (fa * v);
                if with_jac {
                    dvx[2 * f] = v * (dfa * c - fa * s);
                    dvy[2 * f] = v * (dfa * s + fa * c);
                    dvx[2 * f + 1] = fa * c;
                    dvy[2 * f + 1] = fa * s;
                }
            }
            let sp = vel.norm();
            let (g, dg) = self.model.curve(sp);
            let (px, py) = if sp > 1e-12 {
                (vel.x * g / sp, vel.y * g / sp)
            } else {
                (0.0, 0.0)
            };
            self.pred[2 * j] = px;
            self.pred[2 * j + 1] = py;
            let w = self.wt[j];
            if with_jac {
                // db/dV = (g/s) I + (g' - g/s) n n^T, n = V/|V|.
                let (a, bb, n) = if sp > 1e-9 {
                    (g / sp, dg - g / sp, vel / sp)
                } else {
                    (0.0, 0.0, Vector2::zeros())
                };
                let m = [
                    [a + bb * n.x * n.x, bb * n.x * n.y],
                    [bb * n.x * n.y, a + bb * n.y * n.y],
                ];
                let mut jx = [0.0; 4];
                let mut jy = [0.0; 4];
                for k in 0..2 * free {
                    jx[k] = w * (m[0][0] * dvx[k] + m[0][1] * dvy[k]);
                    jy[k] = w * (m[1][0] * dvx[k] + m[1][1] * dvy[k]);
                }
                self.jac[2 * j] = jx;
                self.jac[2 * j + 1] = jy;
            }
            let (rx, ry) = (w * (self.obs[2 * j] - px), w * (self.obs[2 * j + 1] - py));
            self.res[2 * j] = rx;
            self.res[2 * j + 1] = ry;
            rss += rx * rx + ry * ry;
        }
        rss
    }
}
