//! Step 2 of the fit: Levenberg-Marquardt in reading space, on headings
//! and speeds together, from a start the coarse search found; speeds are
//! kept in `0..=cap`, and one parameter may be held (fit1 without v1).

use super::{Fit, Solution};
use nalgebra::{Matrix4, Vector4};

impl Fit {
    /// The bound of each free flow's speed when fitting `free` flows.
    fn speed_cap(&self, free: usize) -> f64 {
        if free == 2 {
            self.max_speed
        } else {
            f64::INFINITY
        }
    }

    /// `theta`'s speeds held to [`speed_cap`](Self::speed_cap) (a NaN
    /// stays NaN).
    fn capped(&self, mut theta: Vector4<f64>, free: usize) -> Vector4<f64> {
        let cap = self.speed_cap(free);
        for f in 0..free {
            if theta[2 * f + 1] > cap {
                theta[2 * f + 1] = cap;
            }
        }
        theta
    }

    fn normal_equations(&self, free: usize) -> (Matrix4<f64>, Vector4<f64>) {
        let p = 2 * free;
        let mut jtj = Matrix4::identity();
        let mut g = Vector4::zeros();
        for a in 0..p {
            for b in 0..p {
                jtj[(a, b)] = 0.0;
            }
        }
        for (k, row) in self.jac.iter().enumerate() {
            let r = self.res[k];
            for a in 0..p {
                g[a] += row[a] * r;
                for b in a..p {
                    jtj[(a, b)] += row[a] * row[b];
                }
            }
        }
        for a in 0..p {
            for b in 0..a {
                jtj[(a, b)] = jtj[(b, a)];
            }
        }
        (jtj, g)
    }

    /// Levenberg-Marquardt from `theta`.
    pub(super) fn refine(&mut self, theta: Vector4<f64>, free: usize) -> Solution {
        let theta = self.capped(theta, free);
        self.set_weights(&theta, free);
        let mut s = self.lm(theta, free);
        if self.options.speed_error > 0.0 {
            self.set_weights(&s.theta, free);
            s = self.lm(s.theta, free);
        }
        // lm's z terms are already at its final theta.
        Solution {
            nll: s.rss + self.ln_var,
            ..s
        }
    }

    /// Levenberg-Marquardt at fixed weights.
    fn lm(&mut self, theta: Vector4<f64>, free: usize) -> Solution {
        self.lm_pinned(theta, free, None)
    }

    /// The normal equations with parameter `pinned` (if any) held: its
    /// Jacobian column zeroed and a unit diagonal, so its step is exactly 0.
    fn normal_pinned(&mut self, free: usize, pinned: Option<usize>) -> (Matrix4<f64>, Vector4<f64>) {
        if let Some(k) = pinned {
            self.jac.iter_mut().for_each(|r| r[k] = 0.0);
        }
        let (mut jtj, g) = self.normal_equations(free);
        if let Some(k) = pinned {
            jtj[(k, k)] = 1.0;
        }
        (jtj, g)
    }

    /// Levenberg-Marquardt at fixed weights, parameter `pinned` (if any)
    /// held at its value in `theta`.
    pub(super) fn lm_pinned(
        &mut self,
        mut theta: Vector4<f64>,
        free: usize,
        pinned: Option<usize>,
    ) -> Solution {
        let p = 2 * free;
        // Speeds stay in 0..=cap (steps are clipped to it), the start too.
        let cap = self.speed_cap(free);
        theta = self.capped(theta, free);
        let mut rss = self.evaluate(&theta, free, true);
        let mut lambda = 1e-3;
        // Whether the prediction and Jacobian buffers are at `theta`: each
        // trial point is evaluated with its Jacobian, so an accepted step
        // needs no second evaluation.
        let mut at_theta = true;
        for _ in 0..40 {
            let (jtj, g) = self.normal_pinned(free, pinned);
            let mut accepted = false;
            let mut small = false;
            for _ in 0..12 {
                let mut a = jtj;
                for k in 0..p {
                    a[(k, k)] += lambda * jtj[(k, k)].max(1e-9);
                }
                let Some(step) = a.cholesky().map(|c| c.solve(&g)) else {
                    lambda *= 10.0;
                    continue;
                };
                let mut t = theta + step;
                for f in 0..free {
                    t[2 * f + 1] = t[2 * f + 1].max(0.0).min(cap);
                }
                let rn = self.evaluate(&t, free, true);
                at_theta = false;
                if rn <= rss {
                    small = rss - rn <= 1e-12 * rss.max(1e-300) || step.norm() < 1e-10;
                    theta = t;
                    rss = rn;
                    at_theta = true;
                    lambda = (lambda / 3.0).max(1e-10);
                    accepted = true;
                    break;
                }
                lambda *= 8.0;
            }
            if !accepted || small {
                break;
            }
        }
        if !at_theta {
            rss = self.evaluate(&theta, free, true);
        }
        let (jtj, _) = self.normal_pinned(free, pinned);
        Solution {
            theta,
            rss,
            jtj,
            nll: rss + self.ln_var,
            zpen: self.z_penalty(&theta, free),
        }
    }
}
