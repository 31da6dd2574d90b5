//! `track2`: the two flows tracked over time, for when flow 1 (the
//! vehicle's motion) is not known.
//!
//! `fit2` and Method 2 judge every window alone. In flight the wind was
//! known a moment ago and changes slowly; with the wind held, finding flow
//! 1 is the problem `fit1` solves (the forward model is symmetric in its
//! flows, so `fit1` told the wind fits the motion). The tracker keeps that
//! memory.
//!
//! ## Seeded: the wind held
//! A few **hypotheses** (at most [`TrackOptions::max_hypotheses`]), each a
//! wind in the array frame held as a vector `w` (m/s, toward) with its
//! covariance `P`, the motion (flow 1) last fitted beside it, and a score:
//! the discounted sum (memory [`TrackOptions::memory_s`]) of what the
//! hypothesis failed to explain. Per window, for each:
//! 1. **Predict.** The wind walks: `P += q^2 dt I`, `q` =
//!    [`TrackOptions::wind_walk`] m/s per square-root second. Flow 1 is
//!    free: it may change at any moment.
//! 2. **Flow 1, the wind held:** `fit1` told the hypothesis's wind fits
//!    flow 1 with its full global search, so an abrupt change of the
//!    motion is found in the next window. Its residual `chi2` is the
//!    hypothesis's misfit.
//! 3. **The wind, flow 1 held:** `fit1` told that flow 1 fits the wind
//!    (Levenberg-Marquardt from the held wind): a measurement `z` with its
//!    covariance `R` (the fit's, through `v u(phi)`, a floor
//!    [`TrackOptions::meas_floor_mps`], times
//!    [`TrackOptions::meas_inflation`]: windows overlap and gusts outlast
//!    them). Within [`TrackOptions::gate`] of `d2 = (z - w)^T (P + R)^-1 (z
//!    - w)` it updates the wind (a Kalman step).
//! 4. **Score** `+= chi2 / s2 + min(d2, gate)`, `s2` the residual variance
//!    the hypotheses share (the best one's, at least 1).
//!
//! A hypothesis given by a seed ([`Track2::seed`], the service's last
//! wind) or by flow 1 told is **trusted**: no candidate is offered beside
//! it, since in 13-26 % of windows a wrong pair fits the readings better
//! than the truth and would take over. It is **lost** when, in more than
//! half of the windows lately (time constant 0.2 s), its wind measurement
//! falls outside the gate or fit2's blind answer explains the window
//! better than it by an F statistic over [`TrackOptions::lost_f`]. Then
//! the cold answer below is reported ([`Track2::carried`] is false), and
//! fit2's answer is offered every window as a candidate hypothesis (unless
//! one holds its wind already), starting [`TrackOptions::birth_penalty`]
//! behind the best, another taking over once better by
//! [`TrackOptions::switch_margin`]. With [`TrackOptions::trust_s`] set, one
//! that stands as the best with its wind in the gate that long is trusted
//! again; by default (`None`) none is (on Table I's set points the
//! trusted candidates did worse than the cold basins), until flow 1 is
//! told or the tracker seeded again.
//!
//! **One flow or two.** `fit0` fits one flow beside;
//! `d = ln(chi2 one flow / chi2 best hypothesis)`, clamped to +-3 and
//! smoothed (0.3 s), switches to two flows above 0.5 and back below -0.5.
//! A hypothesis whose flow 1 is slower than
//! [`TrackOptions::min_motion_mps`] is one flow: the wind. One flow is
//! reported `phi2` when it is the held wind's (within 30 deg and 30 %),
//! else `phi1`, as `fit2` gives a single flow.
//!
//! ## Cold: fit2's basins carried
//! With nothing trusted, every distinct minimum of fit2's two-flow search
//! is a **basin**, carried from window to window by Levenberg-Marquardt
//! from where it was and scored by the discounted sum of its residuals; a
//! minimum no basin holds joins behind the best. The best basin is
//! reported (fit2's labels: flow 1 the weaker) while fit2 chose two flows
//! in most windows lately, else fit2's one flow. Where the readings are
//! ambiguous this carries the candidates instead of choosing at each
//! window.
//!
//! ## Flow 1 known
//! `fit1` told flow 1 measures the wind, which updates the one hypothesis
//! kept (reset to the measurement after [`TrackOptions::reseed_s`] outside
//! the gate): the tracker is seeded all along. [`Track2::turn`] turns the
//! state with the vehicle's yaw while the attitude is still known.
//!
//! ## Uncertainty
//! The wind's covariance is `P` plus the last window's measurement
//! covariance (not inflated: windows in one configuration of the flows
//! share a bias no averaging removes). `P` grows by `q^2 dt` in every
//! window that brings no evidence, so the accuracy falls with the time
//! since the loss. Flow 1's is its fit's. Cold, fit2's covariance.

use super::fit::{Fit, FitKind, Uncertainty};
use super::{check, ArrayModel, Estimate, EstimateError, Estimator, Flow1, Method, Reading};
use crate::core::angle::{heading_rad, unit, wrap_deg};
use nalgebra::{Matrix2, Matrix4, Vector2};

/// Settings of the tracker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackOptions {
    /// Random walk of the wind, m/s per square-root second (1 sigma).
    pub wind_walk: f64,
    /// Gate of the wind's innovation, chi-square with 2 degrees of freedom.
    pub gate: f64,
    /// Memory of the hypotheses' scores, s.
    pub memory_s: f64,
    /// Most hypotheses carried.
    pub max_hypotheses: usize,
    /// A new hypothesis starts this far behind the best score.
    pub birth_penalty: f64,
    /// Another hypothesis takes over when better by this.
    pub switch_margin: f64,
    /// Hypotheses further than this behind the best are dropped.
    pub prune: f64,
    /// Flow 1 slower than this, m/s, is no second flow.
    pub min_motion_mps: f64,
    /// Floor of a wind measurement's 1 sigma per axis, m/s.
    pub meas_floor_mps: f64,
    /// Flow 1 known but its wind outside the gate this long, s: the
    /// tracker starts again from it.
    pub reseed_s: f64,
    /// A hypothesis is lost while the blind fit explains the window better
    /// than it by this F statistic (or its wind is outside the gate) in
    /// more than half of the windows lately.
    pub lost_f: f64,
    /// The wind measured in one window, its covariance times this: the
    /// windows overlap (the moving average) and gusts last longer than a
    /// window, so one is not independent of the next.
    pub meas_inflation: f64,
    /// A candidate reported this long with its wind in the gate becomes
    /// trusted as a seed is, s (`None`: only seeds and flow 1 told are).
    pub trust_s: Option<f64>,
}

impl Default for TrackOptions {
    fn default() -> Self {
        Self {
            wind_walk: 0.1,
            gate: 16.0,
            memory_s: 1.0,
            max_hypotheses: 4,
            birth_penalty: 8.0,
            switch_margin: 4.0,
            prune: 60.0,
            min_motion_mps: 1.0,
            meas_floor_mps: 0.15,
            reseed_s: 0.5,
            lost_f: 1000.0,
            meas_inflation: 20.0,
            trust_s: None,
        }
    }
}

/// Time constant of a hypothesis's gate average, s.
const LOST_TAU_S: f64 = 0.2;

/// The smoothing time constant of the one/two-flow statistic, s.
const CHOICE_TAU_S: f64 = 0.3;
/// The statistic switches to two flows above this, back below minus it.
const CHOICE_ON: f64 = 0.5;

/// One hypothesis of the two flows.
#[derive(Debug, Clone, Copy)]
struct Hyp {
    /// The wind, array frame, m/s.
    wind: Vector2<f64>,
    /// Its covariance.
    p: Matrix2<f64>,
    /// Flow 1 (heading rad, speed), and its fit's covariance of (phi deg, v).
    motion: Option<(f64, f64)>,
    motion_cov: Matrix2<f64>,
    /// Discounted misfit.
    score: f64,
    /// The last window's misfit (chi2) and dof.
    chi2: f64,
    dof: u32,
    /// Since when the wind was outside the gate with flow 1 known.
    missed_us: Option<u64>,
    /// How often its wind fell outside the gate lately (an exponential
    /// average of 0 and 1, time constant [`LOST_TAU_S`]).
    gated: f64,
    /// Trusted: seeded, told, or reported for [`TrackOptions::trust_s`]
    /// with its wind in the gate. No candidate is offered beside a trusted hypothesis
    /// until it is lost (`gated` above one half).
    trusted: bool,
    /// Reported, in the gate, since.
    good_since_us: Option<u64>,
    /// The last window's wind innovation.
    last_d2: f64,
    /// The last window's wind measurement covariance (not inflated).
    last_r: Matrix2<f64>,
}

/// The tracker (`track2`).
pub struct Track2 {
    fit0: Fit,
    fit1: Fit,
    fit2: Fit,
    options: TrackOptions,
    hyps: Vec<Hyp>,
    /// Index of the hypothesis reported.
    best: usize,
    last_t: Option<u64>,
    /// The one/two-flow statistic and the choice.
    stat: f64,
    two: bool,
    /// Cold: the two-flow basins carried, the reported one, and the
    /// smoothed share of windows in which fit2 chose two flows.
    basins: Vec<cold::Basin>,
    basin: usize,
    two_share: f64,
    /// The last estimate was carried from a trusted state (a seed, or flow
    /// 1 told), and names the wind: not fit2's labels.
    carried: bool,
}

/// A wind measurement from a fit's flow 2: the vector and its covariance.
fn wind_of(e: &Estimate, floor: f64, inflation: f64) -> Option<(Vector2<f64>, Matrix2<f64>)> {
    let (phi, v) = (e.phi2_deg?.to_radians(), e.v2_mps?);
    let u = e.uncertainty?;
    // (phi2 deg, v2) -> (phi2 rad, v2).
    let d = Matrix2::new(std::f64::consts::PI / 180.0, 0.0, 0.0, 1.0);
    let c = d * block(&u.cov, 1, 3) * d;
    let (s, co) = phi.sin_cos();
    // d(v u(phi)) / d(phi, v).
    let j = Matrix2::new(-v * s, co, v * co, s);
    let r = (j * c * j.transpose() + Matrix2::identity() * floor * floor) * inflation;
    r.iter().all(|x| x.is_finite()).then_some((unit(phi) * v, r))
}

/// Flow 1 and its covariance (phi deg, v) from a fit1 told the wind.
fn motion_of(e: &Estimate) -> Option<((f64, f64), Matrix2<f64>)> {
    let (phi, v) = (e.phi2_deg?.to_radians(), e.v2_mps?);
    let c = e.uncertainty.map_or_else(Matrix2::zeros, |u| block(&u.cov, 1, 3));
    Some(((phi, v), c))
}

/// The 2x2 block of a 4x4 covariance at rows and columns `i` and `j`.
fn block(c: &Matrix4<f64>, i: usize, j: usize) -> Matrix2<f64> {
    Matrix2::new(c[(i, i)], c[(i, j)], c[(j, i)], c[(j, j)])
}

/// Write `m` as the 2x2 block of `c` at rows and columns `i` and `j`.
fn set_block(c: &mut Matrix4<f64>, i: usize, j: usize, m: &Matrix2<f64>) {
    c[(i, i)] = m[(0, 0)];
    c[(i, j)] = m[(0, 1)];
    c[(j, i)] = m[(1, 0)];
    c[(j, j)] = m[(1, 1)];
}

impl Hyp {
    /// A hypothesis of this wind (covariance `p`) and flow 1, nothing
    /// scored yet.
    fn new(
        wind: Vector2<f64>,
        p: Matrix2<f64>,
        motion: Option<(f64, f64)>,
        motion_cov: Matrix2<f64>,
        trusted: bool,
    ) -> Self {
        Self {
            wind,
            p,
            motion,
            motion_cov,
            score: 0.0,
            chi2: 0.0,
            dof: 1,
            missed_us: None,
            gated: 0.0,
            trusted,
            good_since_us: None,
            last_d2: 0.0,
            last_r: Matrix2::zeros(),
        }
    }
}

/// The 2x2 rotation turning a vector by `a` rad (from +x toward +y).
fn rot(a: f64) -> Matrix2<f64> {
    let (s, c) = a.sin_cos();
    Matrix2::new(c, -s, s, c)
}

impl Track2 {
    /// A tracker for this array, default settings.
    pub fn new(model: ArrayModel) -> Self {
        Self::with_options(model, TrackOptions::default())
    }

    /// A tracker with these settings.
    pub fn with_options(model: ArrayModel, options: TrackOptions) -> Self {
        Self {
            fit0: Fit::new(FitKind::Zero, model.clone()),
            fit1: Fit::new(FitKind::One, model.clone()),
            fit2: Fit::new(FitKind::Two, model),
            options,
            hyps: Vec::new(),
            best: 0,
            last_t: None,
            stat: 0.0,
            two: true,
            basins: Vec::new(),
            basin: 0,
            two_share: 1.0,
            carried: false,
        }
    }

    /// The settings.
    pub fn options(&self) -> &TrackOptions {
        &self.options
    }

    /// Forget everything: the next window starts cold.
    pub fn reset(&mut self) {
        self.hyps.clear();
        self.best = 0;
        self.last_t = None;
        self.stat = 0.0;
        self.two = true;
        self.basins.clear();
        self.basin = 0;
        self.two_share = 1.0;
        self.carried = false;
    }

    /// Seed at `t_us` from a wind known elsewhere: array frame, toward,
    /// m/s, its 1 sigma per axis; and flow 1 when known (heading rad,
    /// speed). Every other hypothesis, and the cold basins, are dropped;
    /// the wind walks from `t_us` on.
    pub fn seed(&mut self, t_us: u64, wind: Vector2<f64>, sigma_mps: f64, flow1: Option<(f64, f64)>) {
        if !(wind.iter().all(|x| x.is_finite()) && sigma_mps.is_finite()) {
            return;
        }
        self.basins.clear();
        self.basin = 0;
        self.two_share = 1.0;
        let p = Matrix2::identity() * sigma_mps.max(self.options.meas_floor_mps).powi(2);
        self.hyps = vec![Hyp::new(wind, p, flow1, Matrix2::zeros(), true)];
        self.best = 0;
        self.two = true;
        self.stat = CHOICE_ON;
        self.last_t = Some(t_us);
    }

    /// The array turned by `dyaw_rad` (clockwise seen from above, as yaw):
    /// a flow fixed in the world turns by `-dyaw_rad` in the array frame.
    /// The wind and flow 1 of every hypothesis turn with it.
    pub fn turn(&mut self, dyaw_rad: f64) {
        if !dyaw_rad.is_finite() {
            return;
        }
        let r = rot(-dyaw_rad);
        for h in &mut self.hyps {
            h.wind = r * h.wind;
            h.p = r * h.p * r.transpose();
            if let Some((phi, _)) = h.motion.as_mut() {
                *phi -= dyaw_rad;
            }
        }
    }

    /// The wind held by the reported hypothesis, array frame, and its
    /// covariance.
    pub fn wind(&self) -> Option<(Vector2<f64>, Matrix2<f64>)> {
        self.hyps.get(self.best).map(|h| (h.wind, h.p))
    }

    /// Hypotheses carried now.
    pub fn hypotheses(&self) -> usize {
        self.hyps.len()
    }

    /// Whether the last estimate was carried from a trusted state (a seed,
    /// or flow 1 told) and names the wind by continuity. `false` when it is
    /// the cold answer, under fit2's labels (flow 1 the weaker), or one
    /// flow that is not the held wind: its `phi1` is then not known to be
    /// the motion.
    pub fn carried(&self) -> bool {
        self.carried
    }

    fn predict(&mut self, t_us: u64) -> f64 {
        // A step back in time is no time.
        let dt = self.last_t.map_or(0.0, |t0| t_us.saturating_sub(t0) as f64 / 1e6);
        self.last_t = Some(t_us.max(self.last_t.unwrap_or(0)));
        let q = self.options.wind_walk.powi(2) * dt;
        let decay = (-dt / self.options.memory_s.max(1e-3)).exp();
        for h in &mut self.hyps {
            h.p += Matrix2::identity() * q;
            h.score *= decay;
        }
        dt
    }

    /// A Kalman step of `h`'s wind by the measurement `(z, r)`; the
    /// innovation's `d2`.
    fn update(h: &mut Hyp, z: &Vector2<f64>, r: &Matrix2<f64>, gate: f64) -> f64 {
        let s = h.p + r;
        let Some(si) = s.try_inverse() else {
            return f64::INFINITY;
        };
        let y = z - h.wind;
        let d2 = (y.transpose() * si * y)[(0, 0)];
        if d2 < gate {
            let k = h.p * si;
            h.wind += k * y;
            h.p = (Matrix2::identity() - k) * h.p;
            h.p = (h.p + h.p.transpose()) * 0.5;
        }
        d2
    }

    fn told(&mut self, t_us: u64, rs: &[Reading], f1: Flow1) -> Result<Estimate, EstimateError> {
        self.predict(t_us);
        let e = self.fit1.estimate(rs, Some(f1))?;
        let Some((z, r)) = wind_of(&e, self.options.meas_floor_mps, self.options.meas_inflation) else {
            return Ok(Estimate {
                method: Method::Track2,
                ..e
            });
        };
        let motion = Some((f1.phi1_rad, e.v1_mps.unwrap_or(0.0)));
        // Flow 1 is known: one hypothesis, the best, carries on.
        if !self.hyps.is_empty() {
            let h = self.hyps[self.best];
            self.hyps = vec![h];
        }
        self.best = 0;
        let gate = self.options.gate;
        let reseed_us = (self.options.reseed_s * 1e6) as u64;
        match self.hyps.first_mut() {
            None => self.hyps.push(Hyp::new(z, r, motion, Matrix2::zeros(), true)),
            Some(h) => {
                h.last_r = r / self.options.meas_inflation;
                let d2 = Self::update(h, &z, &r, gate);
                if d2 < gate {
                    h.missed_us = None;
                } else {
                    let since = *h.missed_us.get_or_insert(t_us);
                    if t_us.saturating_sub(since) >= reseed_us {
                        h.wind = z;
                        h.p = r;
                        h.missed_us = None;
                    }
                }
                h.motion = motion;
                h.score = 0.0;
                h.trusted = true;
                h.gated = 0.0;
            }
        }
        self.two = true;
        self.stat = CHOICE_ON;
        self.carried = true;
        Ok(self.report(e, None))
    }

    /// What a hypothesis's wind explains of this window: flow 1 fitted
    /// with the wind held, then the wind measured with that flow 1 held.
    fn explain(&mut self, h: &mut Hyp, rs: &[Reading]) -> Option<Estimate> {
        let v = h.wind.norm();
        let held = Flow1 {
            phi1_rad: heading_rad(&h.wind),
            v1_mps: Some(v),
        };
        let e = self.fit1.estimate(rs, Some(held)).ok()?;
        let ((phi1, v1), c) = motion_of(&e)?;
        let u = e.uncertainty?;
        h.motion = Some((phi1, v1));
        h.motion_cov = c;
        h.chi2 = u.rss;
        h.dof = u.dof.max(1);
        let told = Flow1 {
            phi1_rad: phi1,
            v1_mps: Some(v1),
        };
        let w = if v > 1e-3 {
            self.fit1.fit1_near(rs, told, held.phi1_rad, v)
        } else {
            self.fit1.estimate(rs, Some(told))
        };
        let d2 = match w
            .ok()
            .and_then(|w| wind_of(&w, self.options.meas_floor_mps, self.options.meas_inflation))
        {
            Some((z, r)) => {
                h.last_r = r / self.options.meas_inflation;
                Self::update(h, &z, &r, self.options.gate)
            }
            None => f64::INFINITY,
        };
        h.score += d2.min(self.options.gate);
        h.last_d2 = d2;
        Some(e)
    }

    /// A hypothesis from fit2's blind answer, when it gives two flows.
    fn birth(e: &Estimate, floor: f64) -> Option<Hyp> {
        let (z, r) = wind_of(e, floor, 1.0)?;
        let motion = e.phi1_deg.zip(e.v1_mps).map(|(p, v)| (p.to_radians(), v));
        let c = e.uncertainty.map_or_else(Matrix2::zeros, |u| block(&u.cov, 0, 2));
        // fit2's covariance of one window, at least a floor: the windows
        // after decide.
        let p = r * 4.0 + Matrix2::identity() * 0.25;
        Some(Hyp::new(z, p, motion, c, false))
    }

    fn blind(&mut self, t_us: u64, rs: &[Reading]) -> Result<Estimate, EstimateError> {
        let dt = self.predict(t_us);
        self.carried = false;
        // Candidates: fit2's answer of this window (none with two whiskers:
        // the held wind goes on with fit1).
        let blind = self.fit2.estimate(rs, None);
        let settled = self.hyps.get(self.best).is_some_and(|h| h.trusted);
        let born = blind
            .as_ref()
            .ok()
            .filter(|_| !settled)
            .and_then(|b| Self::birth(b, self.options.meas_floor_mps));
        if let Some(mut n) = born {
            let held = self.hyps.iter().any(|h| {
                let s = h.p + n.p;
                s.try_inverse().is_some_and(|si| {
                    let y = n.wind - h.wind;
                    (y.transpose() * si * y)[(0, 0)] < self.options.gate
                })
            });
            if !held {
                let best = self.hyps.iter().map(|h| h.score).fold(f64::INFINITY, f64::min);
                n.score = if best.is_finite() {
                    best + self.options.birth_penalty
                } else {
                    0.0
                };
                self.hyps.push(n);
            }
        }
        if self.hyps.is_empty() {
            return Ok(self.cold(rs, dt, blind?));
        }
        // Every hypothesis on this window.
        let mut hyps = std::mem::take(&mut self.hyps);
        let mut fits: Vec<Option<Estimate>> = Vec::with_capacity(hyps.len());
        for h in hyps.iter_mut() {
            fits.push(self.explain(h, rs));
        }
        let s2 = hyps
            .iter()
            .zip(&fits)
            .filter(|(_, f)| f.is_some())
            .map(|(h, _)| h.chi2 / f64::from(h.dof))
            .fold(f64::INFINITY, f64::min)
            .max(1.0);
        // What the blind fit explains beyond each hypothesis, as an F
        // statistic: the readings left its wind behind (the flows changed
        // at once, or the hypothesis is wrong) when large.
        let alt = blind
            .as_ref()
            .ok()
            .and_then(|b| b.uncertainty)
            .map(|u| (u.rss, u.dof.max(1)));
        let a = 1.0 - (-dt / LOST_TAU_S).exp();
        for (h, f) in hyps.iter_mut().zip(&fits) {
            h.score += match f {
                Some(_) => h.chi2 / s2,
                None => self.options.prune,
            };
            let f_stat = match (alt, f) {
                (Some((rss, dof)), Some(_)) => {
                    let extra = h.dof.saturating_sub(dof).max(1);
                    ((h.chi2 - rss).max(0.0) / f64::from(extra)) / (rss / f64::from(dof)).max(1e-300)
                }
                // No blind answer to compare with: no evidence either way.
                (None, Some(_)) => 0.0,
                (_, None) => f64::INFINITY,
            };
            let out = !(h.last_d2 < self.options.gate && f_stat < self.options.lost_f);
            h.gated += (f64::from(u8::from(out)) - h.gated) * a;
            if h.gated > 0.5 {
                h.trusted = false;
                h.good_since_us = None;
            }
        }
        // The reported one, with hysteresis.
        let current = self.best.min(hyps.len() - 1);
        let (mut best, mut best_score) = (current, hyps[current].score);
        for (i, h) in hyps.iter().enumerate() {
            if h.score + self.options.switch_margin < best_score {
                best = i;
                best_score = h.score;
            }
        }
        // Keep the best few, without duplicates.
        let mut order: Vec<usize> = (0..hyps.len()).collect();
        order.sort_by(|&a, &b| {
            (a != best)
                .cmp(&(b != best))
                .then(hyps[a].score.total_cmp(&hyps[b].score))
        });
        let mut kept: Vec<usize> = Vec::new();
        for &i in &order {
            let h = &hyps[i];
            if i != best && h.score > best_score + self.options.prune {
                continue;
            }
            let dup = kept.iter().any(|&k| (hyps[k].wind - h.wind).norm() < 0.3);
            if dup || kept.len() >= self.options.max_hypotheses.max(1) {
                continue;
            }
            kept.push(i);
        }
        let fit = fits[best];
        self.hyps = kept.iter().map(|&i| hyps[i]).collect();
        self.best = 0;
        // A candidate earns trust by standing in the gate, when asked to.
        if let Some(trust_s) = self.options.trust_s {
            let h = &mut self.hyps[0];
            if h.gated < 0.2 {
                let since = *h.good_since_us.get_or_insert(t_us);
                if t_us.saturating_sub(since) as f64 / 1e6 >= trust_s {
                    h.trusted = true;
                }
            } else {
                h.good_since_us = None;
            }
            for h in self.hyps.iter_mut().skip(1) {
                h.good_since_us = None;
            }
        }
        // One flow or two.
        let one = self.fit0.estimate(rs, None).ok();
        let h = self.hyps[0];
        if let Some(u) = one.and_then(|o| o.uncertainty) {
            let d = (u.rss.max(1e-12) / h.chi2.max(1e-12)).ln().clamp(-3.0, 3.0);
            let a = if dt > 0.0 {
                1.0 - (-dt / CHOICE_TAU_S).exp()
            } else {
                1.0
            };
            self.stat += (d - self.stat) * a;
            if self.stat > CHOICE_ON {
                self.two = true;
            } else if self.stat < -CHOICE_ON {
                self.two = false;
            }
        }
        // Cold, nothing trusted: fit2's basins, carried.
        if !h.trusted {
            return Ok(self.cold(rs, dt, blind?));
        }
        let slow = h.motion.is_none_or(|m| m.1 < self.options.min_motion_mps);
        match (fit, self.two && !slow) {
            (Some(e), true) => {
                self.carried = true;
                Ok(self.report(e, Some(h.motion_cov)))
            }
            (_, _) => {
                let e = self.one_flow(one, blind.as_ref().ok());
                // One flow named the held wind is carried; one that is not
                // is a flow nothing names.
                self.carried = e.as_ref().is_some_and(|e| e.phi2_deg.is_some());
                e.ok_or(EstimateError::NoSignal)
            }
        }
    }

    /// One flow: the wind's, labelled `phi2`, when it is the held wind
    /// (within 30 deg and the speed within 30 %), else `phi1` as `fit2`
    /// gives a single flow.
    fn one_flow(&self, one: Option<Estimate>, blind: Option<&Estimate>) -> Option<Estimate> {
        let Some(o) = one else {
            return blind.map(|b| Estimate {
                method: Method::Track2,
                ..*b
            });
        };
        let (Some(phi), Some(v)) = (o.phi1_deg, o.v1_mps) else {
            return Some(Estimate {
                method: Method::Track2,
                ..o
            });
        };
        let h = &self.hyps[self.best];
        let wv = h.wind.norm();
        let wphi = heading_rad(&h.wind).to_degrees();
        let is_wind =
            crate::core::angle::diff_deg(phi, wphi).abs() < 30.0 && (v - wv).abs() < 0.3 * wv.max(1.0);
        if !is_wind {
            return Some(Estimate {
                method: Method::Track2,
                ..o
            });
        }
        // The one flow's (phi, v) moved to flow 2's rows.
        let mut cov = Matrix4::zeros();
        if let Some(u) = o.uncertainty {
            set_block(&mut cov, 1, 3, &block(&u.cov, 0, 2));
        }
        Some(Estimate {
            method: Method::Track2,
            phi1_deg: None,
            v1_mps: None,
            phi2_deg: Some(phi),
            v2_mps: Some(v),
            uncertainty: o.uncertainty.map(|u| Uncertainty { cov, ..u }),
            ..o
        })
    }

    /// The estimate of the reported hypothesis from a fit that fitted flow
    /// 1 beside it (`e`: flow 1 as `e`'s flow 2 when `motion_cov` is
    /// given, i.e. blind; as `e`'s flow 1 when told): the wind is the
    /// tracked one, with the tracker's covariance.
    fn report(&self, e: Estimate, motion_cov: Option<Matrix2<f64>>) -> Estimate {
        let h = &self.hyps[self.best];
        let v2 = h.wind.norm();
        let phi2 = heading_rad(&h.wind);
        // (w_x, w_y) -> (phi deg, v).
        let (s, c) = phi2.sin_cos();
        let near_zero = v2 <= 1e-9;
        let j = if !near_zero {
            Matrix2::new(
                -s / v2 * 180.0 / std::f64::consts::PI,
                c / v2 * 180.0 / std::f64::consts::PI,
                c,
                s,
            )
        } else {
            Matrix2::zeros()
        };
        // The tracked wind's covariance, and what one window's
        // measurement leaves uncertain beside it: windows in one
        // configuration of the flows share a bias that no averaging over
        // them removes.
        let mut pw = j * (h.p + h.last_r) * j.transpose();
        if near_zero {
            // No heading to speak of: any; the speed as uncertain as the
            // vector.
            pw = Matrix2::new(180.0 * 180.0, 0.0, 0.0, 0.5 * (h.p + h.last_r).trace());
        }
        let (phi1, v1, c1) = match motion_cov {
            Some(c1) => (e.phi2_deg, e.v2_mps, c1),
            None => (
                e.phi1_deg,
                e.v1_mps,
                e.uncertainty.map_or_else(Matrix2::zeros, |u| block(&u.cov, 0, 2)),
            ),
        };
        let mut cov = Matrix4::zeros();
        set_block(&mut cov, 0, 2, &c1);
        set_block(&mut cov, 1, 3, &pw);
        Estimate {
            method: Method::Track2,
            phi1_deg: phi1.map(wrap_deg),
            v1_mps: v1,
            phi2_deg: Some(wrap_deg(phi2.to_degrees())),
            v2_mps: Some(v2),
            used: e.used,
            uncertainty: e.uncertainty.map(|u| Uncertainty {
                cov,
                flows: 2,
                two_flow_f: None,
                ..u
            }),
        }
    }

    /// One window at `t_us`: flow 1 from `flow1` when known, else tracked.
    pub fn step(
        &mut self,
        t_us: u64,
        readings: &[Reading],
        flow1: Option<Flow1>,
    ) -> Result<Estimate, EstimateError> {
        check(readings)?;
        match flow1 {
            // With or without v1 (fit1 then fits it).
            Some(f1) => self.told(t_us, readings, f1),
            None => self.blind(t_us, readings),
        }
    }
}

impl Estimator for Track2 {
    fn method(&self) -> Method {
        Method::Track2
    }

    /// Without a time, windows are taken 10 ms apart (100 Hz).
    fn estimate(&mut self, readings: &[Reading], flow1: Option<Flow1>) -> Result<Estimate, EstimateError> {
        let t = self.last_t.map_or(0, |t| t + 10_000);
        self.step(t, readings, flow1)
    }

    fn estimate_at(
        &mut self,
        t_us: u64,
        readings: &[Reading],
        flow1: Option<Flow1>,
    ) -> Result<Estimate, EstimateError> {
        self.step(t_us, readings, flow1)
    }
}

mod cold;
#[cfg(test)]
mod tests;
