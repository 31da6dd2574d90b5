//! Step 1 of the fit: the coarse global search in velocity space over a
//! grid of headings (every pair of them for two flows), its candidates
//! scored in reading space, and the best few distinct ones refined by
//! Levenberg-Marquardt.

use super::{best_of, best_variance, Fit, Solution};
use crate::core::angle::unit;
use nalgebra::{Vector2, Vector4};
use std::f64::consts::{PI, TAU};

/// Multiples of the velocity-space speeds tried in reading space by the
/// coarse search: beyond the response's peak a reading understates its
/// speed.
const SCALES: [f64; 6] = [0.7, 1.0, 1.3, 1.7, 2.2, 2.8];

/// Absolute speeds (m/s) the coarse searches of `fit0` and `fit1` also
/// try at every heading. The velocity-space speed and its [`SCALES`] are misled where
/// readings are past the response's peak: there a little turbulence moves
/// a reading far down the falling branch, or reverses it (the compression
/// turns the response negative), and the inverse response maps it to a
/// wrong velocity. A ladder over the sensor's range (2..14 m/s, past the
/// peak) scored in reading space puts a start on the right branch.
pub(super) const SPEED_LADDER: [f64; 7] = [2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0];

impl Fit {
    fn grid_len(&self) -> usize {
        ((360.0 / self.options.grid_deg).round() as usize).max(8)
    }

    fn grid_columns(&mut self) {
        let g = self.grid_len();
        let m = self.obs.len();
        // The columns depend only on the model, the grid and which
        // whiskers read: kept while those stay the same.
        if self.cols_idx != self.idx || self.cols.len() != g * m {
            self.cols.resize(g * m, 0.0);
            for k in 0..g {
                let u = unit(k as f64 * TAU / g as f64);
                for (j, &i) in self.idx.iter().enumerate() {
                    let f = self.model.factor(i, k as f64 * TAU / g as f64).0;
                    self.cols[k * m + 2 * j] = f * u.x;
                    self.cols[k * m + 2 * j + 1] = f * u.y;
                }
            }
            self.cols_idx.clone_from(&self.idx);
            self.gram.clear();
        }
        self.cy.resize(g, 0.0);
        self.nn.resize(g, 0.0);
        for k in 0..g {
            let col = &self.cols[k * m..(k + 1) * m];
            let (mut cy, mut nn) = (0.0, 0.0);
            for (a, y) in col.chunks_exact(2).zip(self.vobs.chunks_exact(2)) {
                cy += a[0] * y[0] + a[1] * y[1];
                nn += a[0] * a[0] + a[1] * a[1];
            }
            self.cy[k] = cy;
            self.nn[k] = nn;
        }
    }

    /// Reading-space negative log-likelihood (x2, up to a constant) of the
    /// known flows plus `v_a` times grid column `a` plus `v_b` times column
    /// `b` (coarse search).
    /// Also returns the candidate's z terms when the coarse search scores z
    /// (`z_coarse`), else 0.
    fn coarse_rss(&self, a: usize, va: f64, b: Option<(usize, f64)>) -> (f64, f64) {
        let m = self.obs.len();
        let ca = &self.cols[a * m..(a + 1) * m];
        let cb = b.map(|(b, vb)| (&self.cols[b * m..(b + 1) * m], vb));
        let law = self.model.speed_law();
        if self.options.speed_error == 0.0 && law.exponent == 2.0 {
            return self.coarse_rss_quadratic(ca, va, cb);
        }
        let (mut rss, mut zpen) = (0.0, 0.0);
        // Equal weights: the log-variances are the same for every
        // candidate and are left out (only rankings use this).
        let equal = self.options.speed_error == 0.0;
        for j in 0..m / 2 {
            let mut v = self.fixed[j] + Vector2::new(ca[2 * j], ca[2 * j + 1]) * va;
            if let Some((cb, vb)) = cb {
                v += Vector2::new(cb[2 * j], cb[2 * j + 1]) * vb;
            }
            let s = v.norm();
            let g = if s > 1e-12 { self.model.curve(s).0 / s } else { 0.0 };
            let (rx, ry) = (self.obs[2 * j] - v.x * g, self.obs[2 * j + 1] - v.y * g);
            let var = self.var_at(s);
            rss += (rx * rx + ry * ry) / var;
            if !equal {
                rss += 2.0 * var.ln();
            }
            if self.z_coarse {
                zpen += self.z_term(j, s);
            }
        }
        (rss, zpen)
    }

    /// [`coarse_rss`](Self::coarse_rss) in the common case, equal weights
    /// and the quadratic speed law, without a division or a power per
    /// whisker: `g(s) / s = s (1 - c d^2) / ((1 - c) v_cal^2)` with `d =
    /// s^2 / v_cal^2`, and the model's z is `d^2`. The log-variances are
    /// the same for every candidate and are left out (only rankings use
    /// this).
    #[inline]
    fn coarse_rss_quadratic(&self, ca: &[f64], va: f64, cb: Option<(&[f64], f64)>) -> (f64, f64) {
        let m = self.obs.len();
        let vc = self.model.speed_law().speed_mps;
        let c = self.model.wake().compression;
        let inv_vc2 = 1.0 / (vc * vc);
        let gain = inv_vc2 / (1.0 - c);
        let (obs, fixed) = (&self.obs[..m], &self.fixed[..m / 2]);
        let (mut sq, mut zpen) = (0.0, 0.0);
        for j in 0..m / 2 {
            let (mut vx, mut vy) = (fixed[j].x + ca[2 * j] * va, fixed[j].y + ca[2 * j + 1] * va);
            if let Some((cb, vb)) = cb {
                vx += cb[2 * j] * vb;
                vy += cb[2 * j + 1] * vb;
            }
            let s2 = vx * vx + vy * vy;
            let s = s2.sqrt();
            let d = s2 * inv_vc2;
            let g = if s > 1e-12 {
                s * gain * (1.0 - c * d * d)
            } else {
                0.0
            };
            let (rx, ry) = (obs[2 * j] - vx * g, obs[2 * j + 1] - vy * g);
            sq += rx * rx + ry * ry;
            if self.z_coarse {
                let a = self.zobs[j];
                if !a.is_nan() {
                    let b = if s > 0.0 { d * d } else { 0.0 } + 1.0;
                    let r = 2.0 * (a - b) / ((a + b) * self.options.z_sigma);
                    zpen += r * r;
                }
            }
        }
        (sq / (self.options.noise * self.options.noise), zpen)
    }

    /// The residual variance (per observation, at least 1: the configured
    /// noise) that candidates fitting `free` flows share when they are
    /// ranked: that of the best (bx, by) fit among `xy` (their `rss` or
    /// coarse scores). The (bx, by) scores are divided by it, so that the
    /// z terms weigh against the readings' actual scatter, not the
    /// nominal noise.
    /// With `speed_error > 0` the scores hold `ln sigma^2` terms, and the
    /// weights already carry the scale: 1.
    fn rank_scale(&self, xy: impl Iterator<Item = f64>, free: usize) -> f64 {
        if self.options.speed_error > 0.0 {
            return 1.0;
        }
        let dof = (self.obs.len() as f64 - 2.0 * free as f64).max(1.0);
        best_variance(xy.map(|v| v / dof))
    }

    /// One free flow: at every grid heading the velocity-space speed and
    /// multiples of it ([`SCALES`], for readings beyond the response peak)
    /// scored in reading space; then LM from the best 3 distinct headings.
    pub(super) fn solve_one(&mut self) -> Solution {
        self.solve_one_with(&[])
    }

    /// [`solve_one`](Self::solve_one) with `extra` absolute speeds (m/s)
    /// tried at every grid heading beside the multiples of the
    /// velocity-space speed.
    pub(super) fn solve_one_with(&mut self, extra: &[f64]) -> Solution {
        self.grid_columns();
        let g = self.grid_len();
        // Every (heading, speed) candidate, `per` speeds a heading.
        let per = SCALES.len() + extra.len();
        let speeds = |v0: f64| SCALES.iter().map(move |&sc| v0 * sc).chain(extra.iter().copied());
        let mut coarse = std::mem::take(&mut self.coarse);
        coarse.clear();
        let mut heads: Vec<(usize, f64)> = Vec::with_capacity(g);
        for k in 0..g {
            if !(self.nn[k] > 0.0 && self.cy[k] > 0.0) {
                continue;
            }
            let v0 = self.cy[k] / self.nn[k];
            heads.push((k, v0));
            coarse.extend(speeds(v0).map(|v| self.coarse_rss(k, v, None)));
        }
        let s2 = self.rank_scale(coarse.iter().map(|c| c.0), 1);
        // The best speed at each heading, the headings best first.
        let mut scored: Vec<(f64, usize, f64)> = Vec::with_capacity(heads.len());
        for (h, &(k, v0)) in heads.iter().enumerate() {
            let best = speeds(v0)
                .zip(&coarse[h * per..(h + 1) * per])
                .map(|(v, &(xy, z))| (xy / s2 + z, v))
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .expect("scales");
            scored.push((best.0, k, best.1));
        }
        self.coarse = coarse;
        scored.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut starts: Vec<(usize, f64)> = vec![];
        for &(_, k, v) in &scored {
            let far = starts.iter().all(|&(s, _)| {
                let d = s.abs_diff(k);
                d.min(g - d) > 2
            });
            if far {
                starts.push((k, v));
            }
            if starts.len() == 3 {
                break;
            }
        }
        if starts.is_empty() {
            starts.push((0, 0.0));
        }
        let sols: Vec<Solution> = starts
            .into_iter()
            .map(|(k, v)| self.refine(Vector4::new(k as f64 * TAU / g as f64, v, 0.0, 0.0), 1))
            .collect();
        let s2 = self.rank_scale(sols.iter().map(|s| s.rss), 1);
        best_of(&sols, s2).expect("at least one start")
    }

    /// Two free flows: grid over pairs, then LM from the best few.
    pub(super) fn solve_two(&mut self) -> Solution {
        self.grid_columns();
        let yy: f64 = self.vobs.iter().map(|v| v * v).sum();
        let g = self.grid_len();
        let m = self.obs.len();
        const KEEP: usize = 6;
        if self.gram.len() != g * g {
            self.gram.resize(g * g, 0.0);
            for a in 0..g {
                let ca_col = &self.cols[a * m..(a + 1) * m];
                for b in (a + 1)..g {
                    let cb_col = &self.cols[b * m..(b + 1) * m];
                    self.gram[a * g + b] = ca_col.iter().zip(cb_col).map(|(x, y)| x * y).sum();
                }
            }
        }
        let mut top: [(f64, usize, usize, f64, f64); KEEP] = [(f64::INFINITY, 0, 0, 0.0, 0.0); KEEP];
        for a in 0..g {
            let (na, ca) = (self.nn[a], self.cy[a]);
            for b in (a + 1)..g {
                let mab = self.gram[a * g + b];
                let (nb, cb) = (self.nn[b], self.cy[b]);
                let det = na * nb - mab * mab;
                if !(det > 1e-9 * na * nb) {
                    continue;
                }
                // det > 0: a speed is negative exactly when its numerator
                // is, so only pairs with both positive pay the divisions.
                let (num_a, num_b) = (nb * ca - mab * cb, na * cb - mab * ca);
                if num_a < 0.0 || num_b < 0.0 {
                    continue;
                }
                let mut va = num_a / det;
                let mut vb = num_b / det;
                let mut r = yy - va * ca - vb * cb;
                let cap = self.max_speed;
                if va > cap || vb > cap {
                    // Past the bound: the best pair of speeds in the box,
                    // one of them at the bound (the residual is convex in
                    // the speeds, its free minimum outside the box).
                    let res = |a: f64, b: f64| {
                        yy - 2.0 * (a * ca + b * cb) + a * a * na + b * b * nb + 2.0 * a * b * mab
                    };
                    let b_at = ((cb - cap * mab) / nb).clamp(0.0, cap);
                    let a_at = ((ca - cap * mab) / na).clamp(0.0, cap);
                    let (ra, rb) = (res(cap, b_at), res(a_at, cap));
                    (va, vb, r) = if ra <= rb {
                        (cap, b_at, ra)
                    } else {
                        (a_at, cap, rb)
                    };
                }
                if r < top[KEEP - 1].0 {
                    // Keep distinct candidates: replace a near neighbour if better.
                    let near = |t: &(f64, usize, usize, f64, f64)| {
                        let d = |x: usize, y: usize| {
                            let d = x.abs_diff(y);
                            d.min(g - d)
                        };
                        d(t.1, a) <= 2 && d(t.2, b) <= 2
                    };
                    let pos = top.iter().position(near);
                    match pos {
                        Some(p) if top[p].0 <= r => continue,
                        Some(p) => top[p] = (r, a, b, va, vb),
                        None => top[KEEP - 1] = (r, a, b, va, vb),
                    }
                    top.sort_by(|x, y| x.0.total_cmp(&y.0));
                }
            }
        }
        let step = TAU / g as f64;
        self.alts.clear();
        // Speeds of each kept pair: the velocity-space ones, or multiples
        // (beyond the peak), scored in reading space, as (xy, z, speed a,
        // speed b).
        let mut cands: Vec<(f64, f64, f64, f64)> = vec![];
        for t in top.iter().filter(|t| t.0.is_finite()) {
            for &sa in &SCALES {
                for &sb in &SCALES {
                    let (va, vb) = ((t.3 * sa).min(self.max_speed), (t.4 * sb).min(self.max_speed));
                    let (xy, z) = self.coarse_rss(t.1, va, Some((t.2, vb)));
                    cands.push((xy, z, va, vb));
                }
            }
        }
        let s2 = self.rank_scale(cands.iter().map(|c| c.0), 2);
        let per_pair = SCALES.len() * SCALES.len();
        for (n, t) in top.iter().filter(|t| t.0.is_finite()).enumerate() {
            let (_, _, va, vb) = cands[n * per_pair..(n + 1) * per_pair]
                .iter()
                .copied()
                .min_by(|a, b| (a.0 / s2 + a.1).total_cmp(&(b.0 / s2 + b.1)))
                .expect("scales");
            let theta = Vector4::new(t.1 as f64 * step, va, t.2 as f64 * step, vb);
            let s = self.refine(theta, 2);
            self.alts.push(s);
        }
        let s2 = self.rank_scale(self.alts.iter().map(|s| s.rss), 2);
        match best_of(&self.alts, s2) {
            Some(b) => b,
            // No pair with both speeds positive: one flow and a zero one.
            None => {
                let s = self.solve_one();
                let theta = Vector4::new(s.theta[0], s.theta[1], s.theta[0] + PI / 2.0, 0.0);
                self.refine(theta, 2)
            }
        }
    }

    /// fit1 without v1: flow 1's heading pinned, its speed and flow 2 free.
    /// Returns the solution in two-flow order `[phi1, v1, phi2, v2]`.
    pub(super) fn solve_pinned(&mut self, phi1: f64) -> Solution {
        // Flow 1's speed: near the velocity-space least-squares value, and
        // a ladder of speeds; at each, flow 2 as in fit1 with v1 known; the
        // best start goes to LM with v1 free.
        let (orig, fixed0) = (self.vobs.clone(), self.fixed.clone());
        let u = unit(phi1);
        let (mut n1, mut c1) = (0.0, 0.0);
        for (j, &i) in self.idx.iter().enumerate() {
            let f = self.model.factor(i, phi1).0;
            let (ax, ay) = (f * u.x, f * u.y);
            n1 += ax * ax + ay * ay;
            c1 += ax * orig[2 * j] + ay * orig[2 * j + 1];
        }
        let v1_ls = (c1 / n1.max(1e-300)).max(0.1);
        let tries = [0.7, 1.0, 1.4].map(|sc| v1_ls * sc);
        let mut sols: Vec<(f64, Solution)> = vec![];
        for v1 in tries.into_iter().chain([2.0, 4.0, 6.0, 8.0, 11.0]) {
            self.vobs.clone_from(&orig);
            self.fixed.clone_from(&fixed0);
            self.subtract(phi1, v1);
            sols.push((v1, self.solve_one()));
        }
        self.vobs = orig;
        self.fixed = fixed0;
        let s2 = self.rank_scale(sols.iter().map(|s| s.1.rss), 2);
        let (v1, s1) = sols
            .into_iter()
            .min_by(|a, b| a.1.score(s2).total_cmp(&b.1.score(s2)))
            .expect("scales");
        let theta = Vector4::new(phi1, v1, s1.theta[0], s1.theta[1]);
        // LM with phi1 pinned.
        self.set_weights(&theta, 2);
        self.lm_pinned(theta, 2, Some(0))
    }
}
