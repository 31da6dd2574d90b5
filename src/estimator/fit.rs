//! `fit0`, `fit1`, `fit2`: nonlinear least squares on the physical
//! [forward model](super::forward), with a covariance for every output.
//!
//! ## The fit
//! 1. **Coarse global search** in velocity space (`w_n`, m/s, the readings
//!    through the inverse response curve), where the model is
//!    `w_n = sum_f v_f F_n(phi_f) u(phi_f)`: linear in the speeds at fixed
//!    headings. Over a grid of headings (`grid_deg`, 5 deg; every pair of
//!    them for two flows) the speeds are the linear least-squares solution
//!    and the residual is exact (for fit2, at speeds within its bound, the
//!    best pair of bounded speeds). This avoids the local minima a
//!    shadowed array has plenty of.
//! 2. **Levenberg-Marquardt** in reading space (calibrated units, where the
//!    sensor's compression is modelled exactly) from the best few distinct
//!    grid points, on headings and speeds together, with the analytic
//!    Jacobian of the tabulated model; speeds are kept >= 0, and in fit2's
//!    two-flow fit at most [`FitOptions::max_flow_mps`].
//!
//! Variants:
//! - `fit0`: one flow, `(phi1, v1)`; its coarse search also scores the
//!   ladder of absolute speeds (`SPEED_LADDER`, see `fit1`).
//! - `fit1`: flow 1 known (`phi1`, and `v1`, e.g. from telemetry), flow 2
//!   fitted, `(phi2, v2)`. Without v1 it fits v1 too. With v1 its coarse
//!   search also scores a ladder of absolute speeds (`SPEED_LADDER`) at
//!   every heading, so that readings past the response's peak do not send
//!   every start onto the wrong branch.
//! - `fit2`: blind, `(phi1, phi2, v1, v2)`. **Labels**: flow 1 is the weaker
//!   flow (`v1 <= v2`), as in the paper's tests where the drone's motion was
//!   the weaker flow.
//!
//! ## One flow or two (`fit2`)
//! `fit2` also fits one flow and keeps the two-flow model only when it
//! explains clearly more than the extra parameters would by chance: the
//! F statistic `F = ((RSS1 - RSS2) / 2) / (RSS2 / (m - 4))` (`m` = 2 x the
//! whiskers used) must exceed `two_flow_f`. Otherwise the estimate is one
//! flow (`phi1`, `v1`; `phi2`, `v2` empty), so a single flow is not split in
//! two. The threshold was set on the simulator (docs/science.md).
//!
//! ## Where fit2's error comes from (the 2x2, window 5)
//! On noisy simulator frames at alpha >= 90 deg the global search almost
//! never misses (`fit2_errors_are_ambiguity_not_search_failures`: its
//! two-flow solution costs more than LM started at the truth in < 1 % of
//! frames). The large errors are wrong minima that fit the readings
//! *better* than the truth's own basin: with 8 readings and 4 unknowns the
//! split into two flows rests on the shadowing pattern alone, and a few
//! percent of per-whisker error (wake turbulence, each whisker's angular
//! drag bias) moves the best split far. No search or weighting fixes that;
//! averaging over more frames (`average`, opt-in) helps only partly, since
//! part of the error is a per-whisker bias that does not average out.
//!
//! ## The z readings (Bz)
//! Where the calibration has them ([`crate::calibration`]), each reading
//! also carries `z`, the magnet's tilt squared as Bz sees it (1.0 at the
//! calibration speed). The model's is [`ForwardModel::z_of`] at the local
//! speed. Unlike (bx, by), z keeps rising past the response's peak, so it
//! tells a fast flow from the slow one that reads the same in-plane. It
//! does not place a minimum (LM fits (bx, by) alone: z also holds the
//! whisker's oscillation and Bz's drift, which the model leaves out); it
//! ranks them: candidates and minima are compared by `nll / s2 + zpen`,
//! `s2` the (bx, by) residual variance they share (the best one's, at
//! least the configured noise), `zpen` the bounded z terms of
//! [`FitOptions::z_sigma`]. The coarse search scores z only when a z
//! reading is near or past the response's peak.
//!
//! ## Uncertainty
//! The Gauss-Newton covariance `s^2 (J^T J)^-1` with `s^2 = RSS / (m - p)`
//! from the fit's own residual, inflated by `cov_scale` and combined in
//! quadrature with floors for what a residual cannot see (a whole flow's
//! heading wobbling, gusts moving a whole flow's speed): `heading_floor_deg`
//! and `speed_floor` (a fraction of the speed). All three were fitted on the
//! simulator so that the 95 % interval covers the truth 95 % of the time
//! (docs/science.md; `cargo test coverage`). Known inputs (fit1's phi1, v1)
//! have zero variance.

use super::forward::ForwardModel;
use super::{check, ArrayModel, Estimate, EstimateError, Estimator, Flow1, Method, Reading};
use crate::angle::{unit, wrap_deg};
use crate::geometry::WhiskerSet;
use crate::turntable::Turntable;
use nalgebra::{Matrix4, Vector2, Vector4};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::f64::consts::{PI, TAU};

/// Settings of the fit estimators (`[fit]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FitOptions {
    /// Coarse grid step, deg.
    pub grid_deg: f64,
    /// Inflation of the Gauss-Newton covariance (fitted on the simulator).
    pub cov_scale: f64,
    /// Heading floor, deg (1 sigma), added in quadrature.
    pub heading_floor_deg: f64,
    /// Speed floor, fraction of the speed (1 sigma), added in quadrature.
    pub speed_floor: f64,
    /// `fit2` reports two flows when the F statistic exceeds this.
    pub two_flow_f: f64,
    /// `fit2`: choose between one and two flows (else always two).
    pub select: bool,
    /// Noise floor of a reading, calibrated units (1 sigma per axis).
    pub noise: f64,
    /// Relative error of the model's local speed (1 sigma): a reading's
    /// sigma is `sqrt(noise^2 + (speed_error * s * g'(s))^2)` at the model's
    /// local speed `s`, so readings past the response's peak, where `g`
    /// is steep and falling, weigh little.
    pub speed_error: f64,
    /// Spread (1 sigma) of the relative difference `(a - b) / ((a + b) / 2)`,
    /// `a = z + 1`, `b = z_model + 1`, of a whisker's calibrated z reading
    /// `z` against the model's `z_model` ([`ForwardModel::z_of`]); 0 = the
    /// fits ignore z, and so does the service's range guard. For small
    /// differences it is `ln(a / b)`; it is
    /// bounded (by 2), so one whisker's odd z cannot outweigh the rest
    /// without bound. Loose on purpose:
    /// the z reading also holds the whisker's oscillation (its mean square
    /// tilt exceeds the square of its mean tilt, most in a wake) and any
    /// drift of Bz with temperature, which the model leaves out. So z does
    /// not place a minimum; it ranks them: it tells 13 m/s past the
    /// response's peak from 2 m/s that reads the same in (bx, by).
    pub z_sigma: f64,
    /// `fit2` only, opt-in and temporal: fit the mean of the readings of
    /// the last `average` calls (a longer moving average on top of the
    /// `[signal]` window, as a tracker with static flows could use); 1 =
    /// off, every estimate from its own readings. The history restarts when
    /// the set of whiskers changes, or on [`Fit::reset`].
    pub average: usize,
    /// `fit2` only: the fastest a flow of a two-flow fit may be, m/s; 0 =
    /// the response's zero speed ([`ForwardModel::zero_speed`], 14.6 m/s
    /// with the shipped model; none without compression). Velocities add,
    /// so two flows nearly opposite each other cancel, and unbounded a
    /// family of ever faster, ever more opposite pairs reads about as the
    /// truth does. Raise it if the drone's own airspeed can pass the
    /// array's range with the wind behind it (the local airflow then stays
    /// in range); fit2's one-flow fit, fit0 and fit1 are unbounded.
    pub max_flow_mps: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            grid_deg: 5.0,
            cov_scale: 1.3,
            heading_floor_deg: 3.0,
            speed_floor: 0.07,
            two_flow_f: 5.0,
            select: true,
            noise: 0.03,
            speed_error: 0.0,
            z_sigma: 0.5,
            average: 1,
            max_flow_mps: 0.0,
        }
    }
}

impl FitOptions {
    /// Check ranges (for configs).
    pub fn validate(&self) -> Result<(), String> {
        let ok = |v: f64, lo: f64, hi: f64| v.is_finite() && (lo..=hi).contains(&v);
        for (name, v, lo, hi) in [
            ("grid_deg", self.grid_deg, 0.5, 30.0),
            ("cov_scale", self.cov_scale, 0.01, 100.0),
            ("heading_floor_deg", self.heading_floor_deg, 0.0, 90.0),
            ("speed_floor", self.speed_floor, 0.0, 1.0),
            ("two_flow_f", self.two_flow_f, 0.0, 1e6),
            ("noise", self.noise, 1e-6, 10.0),
            ("speed_error", self.speed_error, 0.0, 10.0),
            ("z_sigma", self.z_sigma, 0.0, 100.0),
            ("max_flow_mps", self.max_flow_mps, 0.0, 1000.0),
        ] {
            if !ok(v, lo, hi) {
                return Err(format!("[fit] {name} must be in {lo}..={hi}, got {v}"));
            }
        }
        if self.max_flow_mps > 0.0 && self.max_flow_mps < 1.0 {
            return Err(format!(
                "[fit] max_flow_mps must be 0 (the response's zero speed) or at least 1 m/s, got {}",
                self.max_flow_mps
            ));
        }
        if !(1..=10_000).contains(&self.average) {
            return Err(format!(
                "[fit] average must be in 1..=10000, got {}",
                self.average
            ));
        }
        Ok(())
    }
}

/// The uncertainty of a fit estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Uncertainty {
    /// Covariance of `(phi1 deg, phi2 deg, v1 m/s, v2 m/s)`, inflated and
    /// floored as documented; rows of what the estimate does not give, or
    /// was given, are zero.
    pub cov: Matrix4<f64>,
    /// Flows in the selected model (1 or 2).
    pub flows: u8,
    /// Residual sum of squares of the selected model, (m/s)^2.
    pub rss: f64,
    /// Observations minus parameters.
    pub dof: u32,
    /// `fit2`: the F statistic of two flows over one.
    pub two_flow_f: Option<f64>,
    /// The z terms at the estimate ([`FitOptions::z_sigma`]; 0 without z):
    /// to compare two fits of the same readings as the fits rank their
    /// minima, `rss / s2 + zpen` ([`Uncertainty::rank`]).
    pub zpen: f64,
}

/// The residual variance per degree of freedom (at least 1) that fits of
/// the same readings share when ranked: the best one's.
pub fn shared_scale(fits: &[&Uncertainty]) -> f64 {
    best_variance(fits.iter().map(|u| u.rss / f64::from(u.dof.max(1))))
}

/// The smallest finite of residual variances per degree of freedom, at
/// least 1 (the configured noise); 1 if none is finite.
fn best_variance(vars: impl Iterator<Item = f64>) -> f64 {
    let best = vars.filter(|v| v.is_finite()).fold(f64::INFINITY, f64::min);
    if best.is_finite() {
        best.max(1.0)
    } else {
        1.0
    }
}

impl Uncertainty {
    /// The ranking score of this fit among fits of the same readings,
    /// `rss / s2 + zpen`, with `s2` the residual variance they share
    /// ([`shared_scale`]).
    pub fn rank(&self, s2: f64) -> f64 {
        self.rss / s2 + self.zpen
    }

    /// 1-sigma of phi1, deg.
    pub fn sigma_phi1_deg(&self) -> f64 {
        self.cov[(0, 0)].max(0.0).sqrt()
    }
    /// 1-sigma of phi2, deg.
    pub fn sigma_phi2_deg(&self) -> f64 {
        self.cov[(1, 1)].max(0.0).sqrt()
    }
    /// 1-sigma of v1, m/s.
    pub fn sigma_v1_mps(&self) -> f64 {
        self.cov[(2, 2)].max(0.0).sqrt()
    }
    /// 1-sigma of v2, m/s.
    pub fn sigma_v2_mps(&self) -> f64 {
        self.cov[(3, 3)].max(0.0).sqrt()
    }
}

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
const SPEED_LADDER: [f64; 7] = [2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0];

/// A covariance of fitted parameters carried to output order: `map` holds
/// (parameter index, output index, scale) for each output given; the rest
/// stays zero.
fn project(raw: &Matrix4<f64>, map: &[(usize, usize, f64)]) -> Matrix4<f64> {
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

/// Which fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FitKind {
    /// One flow.
    Zero,
    /// Flow 1 known.
    One,
    /// Both blind.
    Two,
}

/// A solved fit, in fit order (not yet labelled).
#[derive(Debug, Clone, Copy)]
struct Solution {
    /// `[phi_a, v_a, phi_b, v_b]` of the free flows (b unused for one).
    theta: Vector4<f64>,
    /// Weighted residual sum of squares (chi^2).
    rss: f64,
    /// `J^T J` at the solution (unused rows identity).
    jtj: Matrix4<f64>,
    /// Negative log-likelihood (x2, less constants) of the (bx, by)
    /// readings: `rss + sum ln sigma^2`.
    nll: f64,
    /// The z terms at the solution ([`FitOptions::z_sigma`]).
    zpen: f64,
}

impl Solution {
    /// Ranking score among minima: the (bx, by) part over the residual
    /// variance `s2` the candidates share (see [`Fit::rank_scale`]), plus
    /// the z terms, which carry their own scale.
    fn score(&self, s2: f64) -> f64 {
        self.nll / s2 + self.zpen
    }
}

/// The best of `sols` by [`Solution::score`] at `s2`.
fn best_of(sols: &[Solution], s2: f64) -> Option<Solution> {
    sols.iter()
        .copied()
        .min_by(|a, b| a.score(s2).total_cmp(&b.score(s2)))
}

/// The fit estimators.
#[derive(Debug, Clone)]
pub struct Fit {
    kind: FitKind,
    model: ForwardModel,
    options: FitOptions,
    /// Observations (calibrated readings), `[bx, by]` per used whisker.
    obs: Vec<f64>,
    /// The same in velocity space (coarse search).
    vobs: Vec<f64>,
    /// `z + 1` of the calibrated z reading of each used whisker (z below 0
    /// taken as 0; NaN: none, or z off).
    zobs: Vec<f64>,
    /// Whether a z reading says its whisker is near or past the response's
    /// peak: only then does the coarse search score z (below it the
    /// velocity-space speeds are on the right branch already, and z would
    /// only cost time).
    z_coarse: bool,
    /// The coarse search's scores, reused between calls.
    coarse: Vec<(f64, f64)>,
    /// Velocity of the known flows at each used whisker.
    fixed: Vec<Vector2<f64>>,
    /// Whisker index of each observation pair.
    idx: Vec<usize>,
    /// Grid columns: `cols[g * m + k]`.
    cols: Vec<f64>,
    /// The whiskers (`idx`) `cols` was built for.
    cols_idx: Vec<usize>,
    /// Upper bound of each flow's speed in a two-flow fit, m/s (infinite:
    /// none): [`FitOptions::max_flow_mps`] for fit2. Two free flows nearly
    /// opposite each other cancel, and without a bound a family of ever
    /// faster, ever more opposite pairs (up to 64 m/s in the test
    /// `fit2_speeds_stay_within_the_arrays_range`) reads about as the truth
    /// does. One free flow (fit0, fit1, fit2's one-flow fit) is unbounded:
    /// past the range is what the service's range guard must see.
    max_speed: f64,
    /// The grid columns' dot products, `gram[a * g + b]` (`a < b`), for
    /// the pair search; built on first use for `cols`, empty until then.
    gram: Vec<f64>,
    /// `a_g . y` and `|a_g|^2`.
    cy: Vec<f64>,
    nn: Vec<f64>,
    pred: Vec<f64>,
    /// Weighted residuals.
    res: Vec<f64>,
    jac: Vec<[f64; 4]>,
    /// Weight (1 / sigma) of each used whisker.
    wt: Vec<f64>,
    /// Sum of `ln sigma^2` over the observations.
    ln_var: f64,
    /// `fit2` with `average > 1`: the last inputs, oldest first.
    history: VecDeque<Vec<Reading>>,
    /// The turntable heading correction applied to every input.
    turntable: Option<Turntable>,
    /// `fit2`: every local minimum its last two-flow search reached.
    alts: Vec<Solution>,
}

impl Fit {
    /// A fit estimator for this array.
    pub fn new(kind: FitKind, model: ArrayModel) -> Self {
        let forward = ForwardModel::new(model.geometry.clone(), model.wake, model.speed_law);
        let mut f = Self::with_forward(kind, forward, model.fit);
        f.turntable = model.turntable;
        f
    }

    /// A fit estimator on an existing forward model.
    pub fn with_forward(kind: FitKind, model: ForwardModel, options: FitOptions) -> Self {
        let max_speed = match kind {
            FitKind::Two if options.max_flow_mps > 0.0 => options.max_flow_mps,
            FitKind::Two => model.zero_speed(),
            _ => f64::INFINITY,
        };
        Self {
            kind,
            model,
            options,
            obs: vec![],
            vobs: vec![],
            zobs: vec![],
            z_coarse: false,
            coarse: vec![],
            fixed: vec![],
            idx: vec![],
            cols: vec![],
            cols_idx: vec![],
            max_speed,
            gram: vec![],
            cy: vec![],
            nn: vec![],
            pred: vec![],
            res: vec![],
            jac: vec![],
            wt: vec![],
            ln_var: 0.0,
            history: VecDeque::new(),
            turntable: None,
            alts: vec![],
        }
    }

    /// Correct every input by this turntable calibration (see
    /// [`crate::turntable`]): the forward model expects readings along the
    /// local flow.
    pub fn set_turntable(&mut self, turntable: Option<Turntable>) {
        self.turntable = turntable;
    }

    /// Forget the readings kept for `average` (a new run of frames).
    pub fn reset(&mut self) {
        self.history.clear();
    }

    /// `fit2`'s input under `average`: the mean of the last `average`
    /// inputs with this input's whiskers, per whisker.
    fn averaged(&mut self, readings: &[Reading]) -> Vec<Reading> {
        let same = |h: &Vec<Reading>| {
            h.len() == readings.len() && h.iter().zip(readings).all(|(a, b)| a.index == b.index)
        };
        if !self.history.back().is_none_or(same) {
            self.history.clear();
        }
        self.history.push_back(readings.to_vec());
        while self.history.len() > self.options.average {
            self.history.pop_front();
        }
        let n = self.history.len() as f64;
        let mut mean: Vec<Reading> = readings
            .iter()
            .map(|r| Reading {
                b: Vector2::zeros(),
                z: r.z.map(|_| 0.0),
                ..*r
            })
            .collect();
        for h in &self.history {
            for (m, r) in mean.iter_mut().zip(h) {
                m.b += r.b / n;
                // z only when every input of the history has it.
                m.z = m.z.zip(r.z).map(|(a, z)| a + z / n);
            }
        }
        mean
    }

    /// The forward model.
    pub fn forward(&self) -> &ForwardModel {
        &self.model
    }

    /// The options.
    pub fn options(&self) -> &FitOptions {
        &self.options
    }

    /// The bound of each flow's speed in fit2's two-flow fit, m/s
    /// ([`FitOptions::max_flow_mps`] resolved; infinite for fit0 and fit1,
    /// or without compression).
    pub fn two_flow_bound(&self) -> f64 {
        self.max_speed
    }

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

    /// One flow (`fit0`) from a guess: Levenberg-Marquardt from `phi_rad`,
    /// `v_mps` only, without the global search. For tracking a flow that
    /// moves little from one frame to the next; the caller should run the
    /// full search ([`Estimator::estimate`] as `fit0`) now and then, as the
    /// service does at `[service] rule_hz`.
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

    fn grid_len(&self) -> usize {
        ((360.0 / self.options.grid_deg).round() as usize).max(8)
    }

    fn prepare(&mut self, readings: &[Reading]) {
        self.obs.clear();
        self.vobs.clear();
        self.zobs.clear();
        self.idx.clear();
        self.fixed.clear();
        for r in readings {
            let mut r = *r;
            if let Some(t) = &self.turntable {
                t.apply(std::slice::from_mut(&mut r));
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
    fn var_at(&self, s: f64) -> f64 {
        let o = &self.options;
        if o.speed_error == 0.0 {
            return o.noise * o.noise;
        }
        let dg = self.model.curve(s).1;
        o.noise * o.noise + (o.speed_error * s * dg).powi(2)
    }

    /// The z term of whisker `j` at model local speed `s` (0 without z):
    /// see [`FitOptions::z_sigma`].
    #[inline]
    fn z_term(&self, j: usize, s: f64) -> f64 {
        let a = self.zobs[j];
        if a.is_nan() {
            return 0.0;
        }
        let b = self.model.z_of(s) + 1.0;
        let r = 2.0 * (a - b) / ((a + b) * self.options.z_sigma);
        r * r
    }

    /// The z terms of every used whisker at `theta`.
    fn z_penalty(&self, theta: &Vector4<f64>, free: usize) -> f64 {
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
    fn set_weights(&mut self, theta: &Vector4<f64>, free: usize) {
        self.ln_var = 0.0;
        for j in 0..self.idx.len() {
            let var = self.var_at(self.velocity(j, theta, free).norm());
            self.wt[j] = 1.0 / var.sqrt();
            self.ln_var += 2.0 * var.ln();
        }
    }

    /// A known flow: part of the model, and subtracted from the velocity
    /// space observations of the coarse search.
    fn subtract(&mut self, phi: f64, v: f64) {
        let u = unit(phi);
        for (k, &i) in self.idx.iter().enumerate() {
            let f = self.model.factor(i, phi).0 * v;
            self.vobs[2 * k] -= f * u.x;
            self.vobs[2 * k + 1] -= f * u.y;
            self.fixed[k] += u * f;
        }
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

    /// Residual sum of squares in reading space and (optionally) the
    /// Jacobian of the model at `theta` with `free` free flows on top of
    /// the known ones.
    fn evaluate(&mut self, theta: &Vector4<f64>, free: usize, with_jac: bool) -> f64 {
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
    fn refine(&mut self, theta: Vector4<f64>, free: usize) -> Solution {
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
    fn lm_pinned(&mut self, mut theta: Vector4<f64>, free: usize, pinned: Option<usize>) -> Solution {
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
    fn solve_one(&mut self) -> Solution {
        self.solve_one_with(&[])
    }

    /// [`solve_one`](Self::solve_one) with `extra` absolute speeds (m/s)
    /// tried at every grid heading beside the multiples of the
    /// velocity-space speed.
    fn solve_one_with(&mut self, extra: &[f64]) -> Solution {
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
    fn solve_two(&mut self) -> Solution {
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

    /// Covariance of the fitted parameters, `[phi_a, v_a, phi_b, v_b]`, in
    /// rad and m/s, raw (not inflated): `s^2 (J^T J)^-1`.
    fn raw_cov(&self, s: &Solution, free: usize) -> Matrix4<f64> {
        let p = 2 * free;
        let m = self.obs.len();
        let s2 = if m > p { s.rss / (m - p) as f64 } else { 0.0 };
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
    fn finish_cov(&self, mut c: Matrix4<f64>, present: [bool; 4], speeds: [f64; 2]) -> Matrix4<f64> {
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

    fn used(&self) -> WhiskerSet {
        let mut used = WhiskerSet::default();
        self.idx.iter().for_each(|&i| used.insert(i));
        used
    }

    fn one_flow_estimate(&self, method: Method, s: &Solution) -> Estimate {
        let raw = self.raw_cov(s, 1);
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

    fn fit0(&mut self, readings: &[Reading]) -> Result<Estimate, EstimateError> {
        self.prepare(readings);
        if self.obs.iter().all(|v| *v == 0.0) {
            return Err(EstimateError::NoSignal);
        }
        // The ladder too: the service's triangle and rule meet one flow of
        // 10-14 m/s relative airflow, past the response's peak.
        let s = self.solve_one_with(&SPEED_LADDER);
        Ok(self.one_flow_estimate(Method::Fit0, &s))
    }

    fn fit1(&mut self, readings: &[Reading], f1: Flow1) -> Result<Estimate, EstimateError> {
        self.prepare(readings);
        let m = self.obs.len();
        let phi1 = f1.phi1_rad;
        let (s, cov, v1) = match f1.v1_mps {
            Some(v1) => {
                self.subtract(phi1, v1);
                let s = self.solve_one_with(&SPEED_LADDER);
                let raw = self.raw_cov(&s, 1);
                let map = [(0usize, 1usize, 180.0 / PI), (1, 3, 1.0)];
                let c = project(&raw, &map);
                let cov = self.finish_cov(c, [false, true, false, true], [v1, s.theta[1]]);
                (s, cov, v1)
            }
            None => {
                // v1 unknown: fit (v1, phi2, v2) with phi1 held, as a
                // two-flow fit whose phi1 step is pinned.
                let sol = self.solve_pinned(phi1);
                let raw = self.raw_cov(&sol, 2);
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

    /// fit1 without v1: flow 1's heading pinned, its speed and flow 2 free.
    /// Returns the solution in two-flow order `[phi1, v1, phi2, v2]`.
    fn solve_pinned(&mut self, phi1: f64) -> Solution {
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

    /// A two-flow solution in output order `(phi1 deg, phi2 deg, v1, v2)`
    /// under fit2's labels (flow 1 the weaker), and its raw covariance.
    fn labelled(&self, s: &Solution) -> (Vector4<f64>, Matrix4<f64>) {
        let raw = self.raw_cov(s, 2);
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
    fn ambiguous_cov(&self, best: &Solution) -> (Vector4<f64>, Matrix4<f64>) {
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
        // The same two flows, in either order.
        let close = |a: &Vector4<f64>, b: &Vector4<f64>| {
            (0..2).all(|k| wrap_deg(a[k] - b[k]).abs() < 1.0) && (2..4).all(|k| (a[k] - b[k]).abs() < 0.05)
        };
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
                .any(|(_, m2, _)| close(&mu, m2) || close(&flip(&mu), m2))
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

    fn fit2(&mut self, readings: &[Reading]) -> Result<Estimate, EstimateError> {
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

impl Estimator for Fit {
    fn method(&self) -> Method {
        match self.kind {
            FitKind::Zero => Method::Fit0,
            FitKind::One => Method::Fit1,
            FitKind::Two => Method::Fit2,
        }
    }

    fn estimate(&mut self, readings: &[Reading], flow1: Option<Flow1>) -> Result<Estimate, EstimateError> {
        check(readings)?;
        match self.kind {
            FitKind::Zero => self.fit0(readings),
            FitKind::One => {
                let f1 = flow1.ok_or(EstimateError::NeedsPhi1)?;
                self.fit1(readings, f1)
            }
            FitKind::Two if self.options.average > 1 => {
                let mean = self.averaged(readings);
                self.fit2(&mean)
            }
            FitKind::Two => self.fit2(readings),
        }
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::angle::diff_deg;
    use crate::estimator::testutil::default_model;

    /// The simulated default 2x2 (seed `seed`), its calibration, and the
    /// fits' model of it.
    fn simulated_2x2(seed: u64) -> (crate::sim::ArraySim, crate::calibration::Calibration, ArrayModel) {
        let config = crate::config::Config::default_config();
        let mut sim =
            crate::sim::ArraySim::new(config.geometry.clone(), crate::sim::SimParams::default(), seed);
        let cal = crate::calibration::Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
        let model = crate::pipeline::Pipeline::model(&config, &cal);
        (sim, cal, model)
    }

    /// A fit of `kind` on `model`, and the same with the z readings off.
    fn with_and_without_z(kind: FitKind, model: ArrayModel) -> (Fit, Fit) {
        let mut no_z = model.clone();
        no_z.fit.z_sigma = 0.0;
        (Fit::new(kind, model), Fit::new(kind, no_z))
    }

    /// Six settled trials of 40 frames of each cell `(phi1, alpha, v1, v2)`
    /// (deg, m/s) through the calibrated pipeline: `f(cell, readings)` on
    /// every window-5 input.
    fn on_sim_cells(
        seed: u64,
        cells: &[(f64, f64, f64, f64)],
        mut f: impl FnMut(&ArrayModel, (f64, f64, f64, f64), &[Reading]),
    ) {
        use crate::pipeline::{Frame, Front};
        use crate::sim::Flow;
        let (mut sim, cal, model) = simulated_2x2(seed);
        let mut frame = Frame::new(4);
        for &(phi1, alpha, v1, v2) in cells {
            let flows = [Flow::deg(phi1, v1), Flow::deg(phi1 + alpha, v2)];
            for _ in 0..6 {
                sim.settle(&flows);
                let mut front = Front::new(cal.clone(), 5);
                for _ in 0..40 {
                    sim.step_into(&flows, &mut frame);
                    if let Some(rs) = front.push(&frame) {
                        f(&model, (phi1, alpha, v1, v2), rs);
                    }
                }
            }
        }
    }

    fn readings(model: &ForwardModel, flows: &[(f64, f64)]) -> Vec<Reading> {
        let f: Vec<(f64, f64)> = flows.iter().map(|&(d, v)| (d.to_radians(), v)).collect();
        model
            .response(&f)
            .into_iter()
            .enumerate()
            .map(|(index, b)| Reading::xy(index, b))
            .collect()
    }

    #[test]
    fn the_turntable_correction_reaches_the_fit() {
        let am = default_model();
        let mut plain = Fit::new(FitKind::Zero, am.clone());
        let fm = plain.forward().clone();
        // Every whisker reads 4 deg sin(3 h) off its local flow angle h.
        let mut c = vec![0.0; 2 * crate::turntable::HARMONICS + 1];
        c[6] = 4f64.to_radians();
        let t = Turntable {
            whiskers: vec![Some(c); 4],
        };
        let mut corrected = Fit::new(
            FitKind::Zero,
            ArrayModel {
                turntable: Some(t.clone()),
                ..am
            },
        );
        let (mut worst_plain, mut worst_corrected) = (0.0f64, 0.0f64);
        for k in 0..24 {
            let phi = 15.0 * k as f64 + 5.0;
            let mut rs = readings(&fm, &[(phi, 6.5)]);
            for r in &mut rs {
                let h = r.b.y.atan2(r.b.x);
                r.b = unit(h + t.error(r.index, h)) * r.b.norm();
            }
            let e = |f: &mut Fit| diff_deg(f.estimate(&rs, None).unwrap().phi1_deg.unwrap(), phi).abs();
            worst_plain = worst_plain.max(e(&mut plain));
            worst_corrected = worst_corrected.max(e(&mut corrected));
        }
        assert!(worst_plain > 3.0, "{worst_plain}");
        assert!(worst_corrected < 0.01, "{worst_corrected}");
        // And through `set_turntable`.
        plain.set_turntable(Some(t));
        let mut rs = readings(&fm, &[(35.0, 6.5)]);
        for r in &mut rs {
            let h = r.b.y.atan2(r.b.x);
            r.b = unit(h + 4f64.to_radians() * (3.0 * h).sin()) * r.b.norm();
        }
        let e = plain.estimate(&rs, None).unwrap();
        assert!(diff_deg(e.phi1_deg.unwrap(), 35.0).abs() < 0.01, "{e:?}");
    }

    #[test]
    fn fit0_near_tracks_from_a_guess() {
        let am = default_model();
        let mut f0 = Fit::new(FitKind::Zero, am);
        let fm = f0.forward().clone();
        for phi in (0..360).step_by(30) {
            let phi = phi as f64 + 7.0;
            for v in [3.0, 6.5, 10.0] {
                let rs = readings(&fm, &[(phi, v)]);
                // 15 deg and 20 % off, as between two frames of a turning
                // vehicle and more.
                let e = f0.fit0_near(&rs, (phi + 15.0).to_radians(), v * 0.8).unwrap();
                assert_eq!(e.method, Method::Fit0);
                assert!(diff_deg(e.phi1_deg.unwrap(), phi).abs() < 1e-4, "{phi} {v} {e:?}");
                assert!((e.v1_mps.unwrap() - v).abs() < 1e-4, "{phi} {v} {e:?}");
                let full = f0.estimate(&rs, None).unwrap();
                let (a, b) = (e.uncertainty.unwrap(), full.uncertainty.unwrap());
                assert!((a.rss - b.rss).abs() <= 1e-9 * b.rss.max(1e-12), "{a:?} {b:?}");
            }
        }
        let rs = readings(&fm, &[(10.0, 5.0)]);
        assert_eq!(
            f0.fit0_near(&rs, f64::NAN, 5.0).unwrap_err(),
            EstimateError::NonFinite
        );
        assert!(f0.fit0_near(&rs[..1], 0.0, 5.0).is_err());
    }

    #[test]
    fn golden_exact_recovery_on_the_forward_model() {
        let am = default_model();
        let mut f0 = Fit::new(FitKind::Zero, am.clone());
        let mut f1 = Fit::new(FitKind::One, am.clone());
        let mut f2 = Fit::new(FitKind::Two, am.clone());
        let fm = f0.forward().clone();
        for phi in (0..360).step_by(20) {
            let phi = phi as f64 + 3.0;
            let rs = readings(&fm, &[(phi, 6.5)]);
            let e = f0.estimate(&rs, None).unwrap();
            assert!(diff_deg(e.phi1_deg.unwrap(), phi).abs() < 1e-4, "{phi} {e:?}");
            assert!((e.v1_mps.unwrap() - 6.5).abs() < 1e-5);
            // fit2 does not split one flow in two.
            let e = f2.estimate(&rs, None).unwrap();
            assert_eq!(e.uncertainty.unwrap().flows, 1, "{phi} {e:?}");
            assert!(e.phi2_deg.is_none());
            for alpha in [45.0, -45.0, 90.0, -90.0, 135.0, -135.0] {
                let phi2 = phi + alpha;
                let rs = readings(&fm, &[(phi, 5.2), (phi2, 8.3)]);
                let f = Flow1 {
                    phi1_rad: phi.to_radians(),
                    v1_mps: Some(5.2),
                };
                let e = f1.estimate(&rs, Some(f)).unwrap();
                assert!(
                    diff_deg(e.phi2_deg.unwrap(), phi2).abs() < 1e-4,
                    "{phi} {alpha} {e:?}"
                );
                assert!((e.v2_mps.unwrap() - 8.3).abs() < 1e-4, "{e:?}");
                // Without v1, and blind: speeds whose sum stays below the
                // response's peak (11 m/s here); beyond it these searches
                // can miss.
                let rs = readings(&fm, &[(phi, 4.0), (phi2, 6.0)]);
                let e = f1.estimate(&rs, Some(Flow1 { v1_mps: None, ..f })).unwrap();
                assert!(
                    diff_deg(e.phi2_deg.unwrap(), phi2).abs() < 1e-3,
                    "no v1 {phi} {alpha} {e:?}"
                );
                assert!((e.v1_mps.unwrap() - 4.0).abs() < 1e-3, "{e:?}");
                let e = f2.estimate(&rs, None).unwrap();
                assert_eq!(e.uncertainty.unwrap().flows, 2, "{phi} {alpha} {e:?}");
                assert!(
                    diff_deg(e.phi1_deg.unwrap(), phi).abs() < 1e-3,
                    "{phi} {alpha} {e:?}"
                );
                assert!(
                    diff_deg(e.phi2_deg.unwrap(), phi2).abs() < 1e-3,
                    "{phi} {alpha} {e:?}"
                );
                assert!((e.v1_mps.unwrap() - 4.0).abs() < 1e-3 && (e.v2_mps.unwrap() - 6.0).abs() < 1e-3);
            }
        }
    }

    /// Past the response's peak: 6.5 and 8.3 m/s 45 deg apart put the
    /// upstream whiskers at 13.7 m/s (peak 11.1), where the velocity-space
    /// speed misleads the coarse search; fit1 still recovers flow 2 from
    /// the model's own readings (without [`SPEED_LADDER`] it missed 64 of
    /// these 192).
    #[test]
    fn fit1_past_the_response_peak() {
        let am = default_model();
        let mut f1 = Fit::new(FitKind::One, am);
        let fm = f1.forward().clone();
        assert!(fm.peak_speed() < 12.0, "{}", fm.peak_speed());
        let mut missed = vec![];
        // Upstream local speeds 13.7-14.4 m/s: past the peak, short of the
        // response's zero (14.6 m/s), beyond which it reverses and these
        // searches can still miss.
        let cases = [
            (6.5, 8.3, 45.0),
            (6.5, 9.0, 45.0),
            (5.2, 9.5, 45.0),
            (5.2, 9.5, 30.0),
        ];
        for (v1, v2, a) in cases {
            for k in 0..24 {
                let phi = 15.0 * k as f64 + 2.0;
                for alpha in [a, -a] {
                    let phi2 = phi + alpha;
                    let hint = Some(Flow1 {
                        phi1_rad: phi.to_radians(),
                        v1_mps: Some(v1),
                    });
                    let rs = readings(&fm, &[(phi, v1), (phi2, v2)]);
                    let e = f1.estimate(&rs, hint).unwrap();
                    let ok = diff_deg(e.phi2_deg.unwrap(), phi2).abs() < 1e-3
                        && (e.v2_mps.unwrap() - v2).abs() < 1e-3;
                    if !ok {
                        missed.push((v1, v2, phi, alpha, e.phi2_deg, e.v2_mps));
                    }
                }
            }
        }
        assert!(missed.is_empty(), "{} missed: {missed:?}", missed.len());
    }

    /// The simulator's hardest fit1 cell: 6.5 + 8.3 m/s at 45 deg, every
    /// whisker near or past the response's peak; with and without the z
    /// readings, on the same frames.
    #[test]
    fn fit1_noisy_cell_past_the_peak() {
        use crate::pipeline::{Frame, Front};
        use crate::sim::Flow;
        let (mut sim, cal, model) = simulated_2x2(23);
        let (mut fit1, mut fit1_xy) = with_and_without_z(FitKind::One, model);
        let mut frame = Frame::new(4);
        let (mut errs, mut errs_xy) = (vec![], vec![]);
        for alpha in [45.0, -45.0] {
            let flows = [Flow::deg(0.0, 6.5), Flow::deg(alpha, 8.3)];
            let hint = Some(Flow1 {
                phi1_rad: 0.0,
                v1_mps: Some(6.5),
            });
            for _ in 0..8 {
                sim.settle(&flows);
                let mut front = Front::new(cal.clone(), 5);
                for step in 0..44 {
                    sim.step_into(&flows, &mut frame);
                    let Some(rs) = front.push(&frame) else { continue };
                    if step % 4 == 0 {
                        assert!(rs.iter().all(|r| r.z.is_some()));
                        let e = fit1.estimate(rs, hint).unwrap();
                        errs.push(diff_deg(e.phi2_deg.unwrap(), alpha));
                        let e = fit1_xy.estimate(rs, hint).unwrap();
                        errs_xy.push(diff_deg(e.phi2_deg.unwrap(), alpha));
                    }
                }
            }
        }
        let score = |errs: &[f64]| {
            let rmse = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
            let wrong = errs.iter().filter(|e| e.abs() > 20.0).count() as f64 / errs.len() as f64;
            (rmse, wrong)
        };
        let ((rmse, wrong), (rmse_xy, wrong_xy)) = (score(&errs), score(&errs_xy));
        eprintln!(
            "fit1 at 45 deg, 6.5 + 8.3 m/s: phi2 RMSE {rmse:.1} deg, {wrong:.3} off by > 20 deg; \
             without z {rmse_xy:.1} deg, {wrong_xy:.3}"
        );
        // Without z: before SPEED_LADDER RMSE 37 deg, 19 % off by > 20 deg;
        // with it 20 deg and 4 %. With z (measured): 18.6 deg and 3.1 %.
        assert!(wrong_xy < 0.1, "{wrong_xy}");
        assert!(rmse_xy < 28.0, "{rmse_xy}");
        assert!(rmse < 0.95 * rmse_xy && wrong <= wrong_xy, "{rmse} {wrong}");
    }

    /// One flow of 13-14 m/s, past the response's peak (11 m/s), where the
    /// in-plane reading of 14 m/s is that of a flow under half as fast: the
    /// z readings keep fit0 on the right branch.
    #[test]
    fn fit0_past_the_peak_with_z() {
        use crate::pipeline::{Frame, Front};
        use crate::sim::Flow;
        let (mut sim, cal, model) = simulated_2x2(29);
        let (mut with_z, mut xy) = with_and_without_z(FitKind::Zero, model);
        let mut frame = Frame::new(4);
        let mut errs: [Vec<(f64, f64)>; 2] = [vec![], vec![]];
        for (heading, speed) in [(180.0, 13.0), (180.0, 14.0), (30.0, 14.0)] {
            let flows = [Flow::deg(heading, speed)];
            for _ in 0..4 {
                sim.settle(&flows);
                let mut front = Front::new(cal.clone(), 5);
                for _ in 0..60 {
                    sim.step_into(&flows, &mut frame);
                    let Some(rs) = front.push(&frame) else { continue };
                    for (k, f) in [&mut with_z, &mut xy].into_iter().enumerate() {
                        let e = f.estimate(rs, None).unwrap();
                        errs[k].push((diff_deg(e.phi1_deg.unwrap(), heading), e.v1_mps.unwrap() - speed));
                    }
                }
            }
        }
        // Headings more than 90 deg off (the reading reversed, near the
        // response's zero at 14.6 m/s) counted apart.
        let score = |e: &[(f64, f64)]| {
            let ok: Vec<_> = e.iter().filter(|x| x.0.abs() <= 90.0).collect();
            let rms = |f: fn(&(f64, f64)) -> f64| {
                (ok.iter().map(|x| f(x).powi(2)).sum::<f64>() / ok.len() as f64).sqrt()
            };
            (rms(|x| x.0), rms(|x| x.1), 1.0 - ok.len() as f64 / e.len() as f64)
        };
        let [(hz, vz, fz), (hx, vx, fx)] = [0, 1].map(|k| score(&errs[k]));
        eprintln!(
            "fit0 at 13-14 m/s: heading RMSE {hz:.1} deg, speed {vz:.2} m/s, {fz:.3} reversed; \
             without z {hx:.1} deg, {vx:.2} m/s, {fx:.3} reversed"
        );
        assert!(vz < 2.0 && vz < 0.5 * vx, "{vz} {vx}");
        assert!(hz < 10.0 && hz < hx, "{hz} {hx}");
        assert!(fz < 0.15 && fz <= fx, "{fz} {fx}");
    }

    #[test]
    fn errors() {
        let am = default_model();
        let mut f1 = Fit::new(FitKind::One, am.clone());
        let rs: Vec<Reading> = (0..4)
            .map(|index| Reading::xy(index, Vector2::new(1.0, 0.0)))
            .collect();
        assert_eq!(f1.estimate(&rs, None), Err(EstimateError::NeedsPhi1));
        let mut f2 = Fit::new(FitKind::Two, am);
        assert_eq!(f2.estimate(&rs[..2], None), Err(EstimateError::TooFewWhiskers(2)));
        let zero: Vec<Reading> = rs
            .iter()
            .map(|r| Reading {
                b: Vector2::zeros(),
                ..*r
            })
            .collect();
        assert_eq!(f2.estimate(&zero, None), Err(EstimateError::NoSignal));
    }
    /// Noisy simulator cells through the calibrated pipeline: fit1 near the
    /// truth, and its 95 % interval covering it about 95 % of the time.
    #[test]
    fn noisy_simulator_cells_and_coverage() {
        let (mut n, mut hit, mut se) = (0usize, 0usize, 0.0);
        let mut fit1: Option<Fit> = None;
        let cells = [
            (0.0, 90.0, 5.2, 7.3),
            (15.0, -135.0, 6.5, 8.3),
            (0.0, 135.0, 5.2, 8.3),
        ];
        on_sim_cells(21, &cells, |model, (phi1, alpha, v1, _), rs| {
            let fit1 = fit1.get_or_insert_with(|| Fit::new(FitKind::One, model.clone()));
            let hint = Some(Flow1 {
                phi1_rad: f64::to_radians(phi1),
                v1_mps: Some(v1),
            });
            let e = fit1.estimate(rs, hint).unwrap();
            let err = diff_deg(e.phi2_deg.unwrap(), phi1 + alpha);
            n += 1;
            se += err * err;
            if err.abs() < 1.96 * e.uncertainty.unwrap().sigma_phi2_deg() {
                hit += 1;
            }
        });
        let rmse = (se / n as f64).sqrt();
        let cover = hit as f64 / n as f64;
        eprintln!("fit1 on noisy cells: phi2 RMSE {rmse:.2} deg, coverage {cover:.3} over {n}");
        assert!(rmse < 6.0, "{rmse}");
        assert!((0.88..=1.0).contains(&cover), "{cover}");
    }

    /// fit2's covariance spans what the readings cannot tell: two flows of
    /// nearly one speed may be either label, and its sigma says so; with
    /// the speeds well apart it does not.
    #[test]
    fn fit2_covariance_spans_the_labels_it_cannot_tell() {
        let am = default_model();
        let mut f2 = Fit::new(FitKind::Two, am);
        let fm = f2.forward().clone();
        let close = f2
            .estimate(&readings(&fm, &[(0.0, 6.5), (90.0, 6.55)]), None)
            .unwrap();
        let apart = f2
            .estimate(&readings(&fm, &[(0.0, 5.2), (90.0, 8.3)]), None)
            .unwrap();
        for e in [&close, &apart] {
            assert_eq!(e.uncertainty.unwrap().flows, 2, "{e:?}");
        }
        // The estimates themselves are exact, labels by speed.
        assert!(diff_deg(close.phi1_deg.unwrap(), 0.0).abs() < 1e-3, "{close:?}");
        assert!(diff_deg(apart.phi2_deg.unwrap(), 90.0).abs() < 1e-3, "{apart:?}");
        let (uc, ua) = (close.uncertainty.unwrap(), apart.uncertainty.unwrap());
        // Close: nearly even odds of either label, 90 deg apart.
        assert!(uc.sigma_phi1_deg() > 45.0 && uc.sigma_phi2_deg() > 45.0, "{uc:?}");
        assert!(uc.sigma_phi1_deg() < 90.0, "{uc:?}");
        // Apart: the Jacobian's sigma and the floor.
        assert!(ua.sigma_phi1_deg() < 6.0 && ua.sigma_phi2_deg() < 6.0, "{ua:?}");
        assert!(ua.sigma_phi1_deg() >= 3.0, "{ua:?}");
    }

    /// Noisy simulator cells: fit2's 95 % intervals, with the other minima
    /// and the labels in them, cover the truth about 95 % of the time
    /// (the Jacobian's alone covered 70-80 %: docs/science.md).
    #[test]
    fn fit2_coverage_on_noisy_cells() {
        let (mut n, mut hit, mut finite) = (0usize, [0usize; 2], 0usize);
        let mut fit2: Option<Fit> = None;
        let cells = [
            (0.0, 90.0, 5.2, 7.3),
            (15.0, -135.0, 6.5, 8.3),
            (15.0, 90.0, 5.2, 8.3),
            (0.0, 135.0, 6.5, 7.3),
        ];
        on_sim_cells(23, &cells, |model, (phi1, alpha, _, _), rs| {
            let fit2 = fit2.get_or_insert_with(|| Fit::new(FitKind::Two, model.clone()));
            let e = fit2.estimate(rs, None).unwrap();
            let u = e.uncertainty.unwrap();
            let Some(p2) = e.phi2_deg.filter(|_| u.flows == 2) else {
                return;
            };
            n += 1;
            let errs = [diff_deg(e.phi1_deg.unwrap(), phi1), diff_deg(p2, phi1 + alpha)];
            let sig = [u.sigma_phi1_deg(), u.sigma_phi2_deg()];
            finite += usize::from(sig.iter().all(|s| s.is_finite()));
            for k in 0..2 {
                hit[k] += usize::from(sig[k].is_finite() && errs[k].abs() < 1.96 * sig[k]);
            }
        });
        assert_eq!(finite, n, "every sigma finite");
        let cover = hit.map(|h| h as f64 / n as f64);
        eprintln!(
            "fit2 on noisy cells: coverage phi1 {:.3} phi2 {:.3} over {n}",
            cover[0], cover[1]
        );
        assert!(n > 400, "{n}");
        // About 95 %: neither the Jacobian's alone nor a covariance so wide
        // it says nothing.
        for c in cover {
            assert!((0.88..=0.98).contains(&c), "{cover:?}");
        }
    }

    /// Two flows about opposite each other can cancel: much faster flows,
    /// nearly opposite, add up to the same small local velocities. fit2
    /// keeps every flow of a two-flow fit within `max_flow_mps` (default:
    /// the response's zero speed, the array's range), so that family cannot
    /// run off; with the bound lifted (1000 m/s) it does, on the same
    /// frames. One-flow estimates are left out (unbounded by design).
    #[test]
    fn fit2_speeds_stay_within_the_arrays_range() {
        let cells = [(0.0, 135.0, 5.2, 7.3), (0.0, -135.0, 5.2, 8.3)];
        // (sum of squared errors, count, fastest) for each fit.
        let mut acc = [(0.0, 0usize, 0f64); 2];
        let mut fits: Option<[Fit; 2]> = None;
        on_sim_cells(31, &cells, |model, (_, _, v1, v2), rs| {
            let fits = fits.get_or_insert_with(|| {
                let mut lifted = model.clone();
                lifted.fit.max_flow_mps = 1000.0;
                [
                    Fit::new(FitKind::Two, model.clone()),
                    Fit::new(FitKind::Two, lifted),
                ]
            });
            for (fit, acc) in fits.iter_mut().zip(acc.iter_mut()) {
                let e = fit.estimate(rs, None).unwrap();
                let (Some(a), Some(b)) = (e.v1_mps, e.v2_mps) else {
                    continue;
                };
                if e.uncertainty.is_none_or(|u| u.flows != 2) {
                    continue;
                }
                acc.2 = acc.2.max(a).max(b);
                acc.0 += (a - v1).powi(2) + (b - v2).powi(2);
                acc.1 += 2;
            }
        });
        let zero = Fit::new(FitKind::Two, default_model()).forward().zero_speed();
        let rmse = acc.map(|(sq, n, _)| (sq / n as f64).sqrt());
        eprintln!(
            "fit2 at alpha +-135: speed RMSE {:.2} m/s over {}, fastest {:.2} (zero {zero:.2}); \
             bound lifted: {:.2} m/s over {}, fastest {:.2}",
            rmse[0], acc[0].1, acc[0].2, rmse[1], acc[1].1, acc[1].2
        );
        assert!(acc.iter().all(|a| a.1 > 300), "{acc:?}");
        assert!(acc[0].2 <= zero + 1e-9, "{} > {zero}", acc[0].2);
        assert!(rmse[0] < 2.5, "{rmse:?}");
        // The family is there on these frames: without the bound fit2
        // finds it.
        assert!(acc[1].2 > 2.0 * zero && rmse[1] > 2.0 * rmse[0], "{acc:?}");
    }

    /// `max_flow_mps` is checked, and a positive one is the bound.
    #[test]
    fn fit2_speed_bound_is_configurable() {
        let bad = FitOptions {
            max_flow_mps: -1.0,
            ..FitOptions::default()
        };
        assert!(bad.validate().unwrap_err().contains("max_flow_mps"));
        let mut am = default_model();
        am.fit.max_flow_mps = 6.0;
        let mut fit2 = Fit::new(FitKind::Two, am);
        let fm = fit2.forward().clone();
        // Flows of 5 and 8 m/s: the 8 cannot be fitted past 6.
        let rs = readings(&fm, &[(0.0, 5.0), (90.0, 8.0)]);
        let e = fit2.estimate(&rs, None).unwrap();
        assert_eq!(e.uncertainty.map(|u| u.flows), Some(2), "{e:?}");
        assert!(e.v1_mps.unwrap() <= 6.0 + 1e-9, "{e:?}");
        let v2 = e.v2_mps.unwrap();
        assert!(v2 > 5.9 && v2 <= 6.0 + 1e-9, "near the bound: {e:?}");
        assert_eq!(fit2.two_flow_bound(), 6.0);
        // Lifted, the same readings give their 8 m/s back.
        let mut open = default_model();
        open.fit.max_flow_mps = 1000.0;
        let e = Fit::new(FitKind::Two, open).estimate(&rs, None).unwrap();
        assert!((e.v2_mps.unwrap() - 8.0).abs() < 0.05, "{e:?}");
        let tiny = FitOptions {
            max_flow_mps: 0.5,
            ..FitOptions::default()
        };
        assert!(tiny.validate().is_err());
    }

    /// The model selection on noisy single flows: mostly one flow.
    #[test]
    fn selection_keeps_single_flows_whole() {
        use crate::pipeline::{Frame, Front};
        use crate::sim::Flow;
        let (mut sim, cal, model) = simulated_2x2(22);
        let mut fit2 = Fit::new(FitKind::Two, model);
        let (mut ones, mut twos) = ((0usize, 0usize), (0usize, 0usize));
        let mut frame = Frame::new(4);
        for k in 0..12 {
            let phi = 30.0 * k as f64;
            for flows in [
                vec![Flow::deg(phi, 6.0)],
                vec![Flow::deg(phi, 5.2), Flow::deg(phi + 100.0, 7.3)],
            ] {
                sim.settle(&flows);
                let mut front = Front::new(cal.clone(), 5);
                for step in 0..30 {
                    sim.step_into(&flows, &mut frame);
                    let Some(rs) = front.push(&frame) else { continue };
                    if step % 5 != 0 {
                        continue;
                    }
                    let two = fit2.estimate(rs, None).unwrap().uncertainty.unwrap().flows == 2;
                    let c = if flows.len() == 1 { &mut ones } else { &mut twos };
                    c.0 += two as usize;
                    c.1 += 1;
                }
            }
        }
        let (split, seen) = (ones.0 as f64 / ones.1 as f64, twos.0 as f64 / twos.1 as f64);
        eprintln!("one flow called two: {split:.2}; two flows called two: {seen:.2}");
        assert!(split < 0.3, "{split}");
        assert!(seen > 0.7, "{seen}");
    }

    /// Where fit2's error comes from on noisy two-flow frames at alpha >=
    /// 90 deg (window 5, the simulator through the calibrated pipeline):
    /// one flow selected; two flows near the truth under the stated labels
    /// (both headings within 20 deg); the same with the labels swapped; a
    /// wrong minimum the search should have beaten (its cost above that of
    /// LM started at the truth: a search failure); or a wrong minimum that
    /// fits the readings better than the truth's own basin (ambiguity: no
    /// search can fix it). The search must almost never fail.
    #[test]
    fn fit2_errors_are_ambiguity_not_search_failures() {
        use crate::pipeline::{Frame, Front};
        use crate::sim::Flow;
        let (mut sim, cal, model) = simulated_2x2(23);
        let mut fit2 = Fit::new(FitKind::Two, model);
        let mut frame = Frame::new(4);
        // one, right, swapped, search failure, ambiguity
        let mut count = [0usize; 5];
        for phi1 in [0.0, 15.0] {
            for alpha in [90.0, -90.0, 135.0, -135.0] {
                for (v1, v2) in [(5.2, 7.3), (5.2, 8.3), (6.5, 7.3), (6.5, 8.3)] {
                    let phi2: f64 = phi1 + alpha;
                    let flows = [Flow::deg(phi1, v1), Flow::deg(phi2, v2)];
                    let truth = Vector4::new(f64::to_radians(phi1), v1, phi2.to_radians(), v2);
                    for _ in 0..2 {
                        sim.settle(&flows);
                        let mut front = Front::new(cal.clone(), 5);
                        for step in 0..44 {
                            sim.step_into(&flows, &mut frame);
                            let Some(rs) = front.push(&frame) else { continue };
                            if step % 2 != 0 {
                                continue;
                            }
                            let rs = rs.to_vec();
                            let e = fit2.estimate(&rs, None).unwrap();
                            if e.uncertainty.unwrap().flows == 1 {
                                count[0] += 1;
                                continue;
                            }
                            let (e1, e2) = (e.phi1_deg.unwrap(), e.phi2_deg.unwrap());
                            let near = |a: f64, b: f64| diff_deg(a, b).abs() < 20.0;
                            if near(e1, phi1) && near(e2, phi2) {
                                count[1] += 1;
                                continue;
                            }
                            if near(e2, phi1) && near(e1, phi2) {
                                count[2] += 1;
                                continue;
                            }
                            // The blind search's two-flow solution against
                            // LM from the truth, at the same weights.
                            fit2.prepare(&rs);
                            let found = fit2.solve_two();
                            let from_truth = fit2.refine(truth, 2);
                            let failed = found.nll > from_truth.nll + 1e-6 * from_truth.nll.abs();
                            count[if failed { 3 } else { 4 }] += 1;
                        }
                    }
                }
            }
        }
        let n: usize = count.iter().sum();
        let share = count.map(|c| c as f64 / n as f64);
        eprintln!(
            "fit2 at alpha >= 90 over {n}: one flow {:.3}, right {:.3}, swapped {:.3}, search failure {:.3}, ambiguity {:.3}",
            share[0], share[1], share[2], share[3], share[4]
        );
        assert!(share[3] < 0.02, "search failures {}", share[3]);
        assert!(share[1] > 0.4, "right {}", share[1]);
    }

    /// `average`: fit2 fits the per-whisker mean of its last `average`
    /// inputs; the history restarts on `reset` and when the whiskers change.
    #[test]
    fn average_fits_the_mean_of_the_last_inputs() {
        let am = default_model();
        let mut opts = am.fit;
        opts.average = 3;
        assert!(opts.validate().is_ok());
        assert!(FitOptions { average: 0, ..opts }.validate().is_err());
        let fm = Fit::new(FitKind::Two, am.clone()).forward().clone();
        let mut avg = Fit::with_forward(FitKind::Two, fm.clone(), opts);
        let mut plain = Fit::with_forward(FitKind::Two, fm.clone(), am.fit);
        let sets: Vec<Vec<Reading>> = [(10.0, 110.0), (30.0, 150.0), (-20.0, 60.0), (40.0, 200.0)]
            .iter()
            .map(|&(p1, p2)| readings(&fm, &[(p1, 4.0), (p2, 6.0)]))
            .collect();
        let mean = |s: &[Vec<Reading>]| -> Vec<Reading> {
            (0..s[0].len())
                .map(|i| {
                    let b = s.iter().map(|r| r[i].b).sum::<Vector2<f64>>() / s.len() as f64;
                    Reading::xy(s[0][i].index, b)
                })
                .collect()
        };
        let close = |x: Option<f64>, y: Option<f64>| match (x, y) {
            (Some(x), Some(y)) => (x - y).abs() < 1e-9,
            (None, None) => true,
            _ => false,
        };
        let same = |a: &Estimate, b: &Estimate| {
            close(a.phi1_deg, b.phi1_deg)
                && close(a.phi2_deg, b.phi2_deg)
                && close(a.v1_mps, b.v1_mps)
                && close(a.v2_mps, b.v2_mps)
        };
        // The first input alone, then the mean of two, then of three, then
        // of the last three.
        for k in 0..4 {
            let e = avg.estimate(&sets[k], None).unwrap();
            let lo = k.saturating_sub(2);
            let want = plain.estimate(&mean(&sets[lo..=k]), None).unwrap();
            assert!(same(&e, &want), "{k}: {e:?} {want:?}");
        }
        // A reset forgets: the next estimate is its input's own.
        avg.reset();
        let e = avg.estimate(&sets[1], None).unwrap();
        assert!(same(&e, &plain.estimate(&sets[1], None).unwrap()));
        // A different set of whiskers restarts the history.
        let three: Vec<Reading> = sets[2][..3].to_vec();
        let e = avg.estimate(&three, None).unwrap();
        assert!(same(&e, &plain.estimate(&three, None).unwrap()));
        // fit0 and fit1 ignore it.
        let mut f0 = Fit::with_forward(FitKind::Zero, fm.clone(), opts);
        let mut p0 = Fit::with_forward(FitKind::Zero, fm, am.fit);
        for s in &sets {
            assert!(same(
                &f0.estimate(s, None).unwrap(),
                &p0.estimate(s, None).unwrap()
            ));
        }
    }
}
