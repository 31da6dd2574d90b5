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
//! Where the calibration has them ([`crate::core::calibration`]), each reading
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
//!
//! ## Where each part is
//! - this file: the public types ([`FitOptions`], [`Uncertainty`],
//!   [`FitKind`], [`Fit`]) and the [`Estimator`] impl;
//! - `residuals`: the observations of a call, their weights, the z terms,
//!   and the model's weighted residuals and Jacobian in reading space;
//! - `coarse`: the coarse global search (1.) and its starts;
//! - `lm`: Levenberg-Marquardt (2.);
//! - `variants`: `fit0`, `fit1`, `fit2` from readings to an [`Estimate`],
//!   and fit2's choice between one flow and two;
//! - `covariance`: the uncertainty, fit2's mixture over what the readings
//!   cannot tell apart, and the Fisher information ([`fisher`]).

mod coarse;
mod covariance;
mod lm;
mod residuals;
mod variants;

pub use covariance::{fisher, swap_flows};

use super::forward::ForwardModel;
use super::{check, ArrayModel, Estimate, EstimateError, Estimator, Flow1, Method, Reading};
use crate::core::turntable::Turntable;
use nalgebra::{Matrix4, Vector2, Vector4};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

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
    /// [`crate::core::turntable`]): the forward model expects readings along the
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

#[cfg(test)]
mod tests;
