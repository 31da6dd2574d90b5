//! Live refinement of the calibration in flight (`[calibration]
//! refine_in_flight`): an extended Kalman filter over every whisker's
//! calibration and the wind, fed one 0.1 s stretch of the array at a time
//! ([`crate::core::flight_cal::stretch`]) with the autopilot's attitude and
//! velocity. Its model is `calibrate --from-flight`'s
//! ([`crate::core::flight_cal`]): whisker `j` reads
//! `raw_j = o_j + A_j b_j(r_a; k_j)` in the relative airflow
//! `r_a = R^T (w - v)`.
//!
//! - **State**: per whisker the offset (2), the raw response `A` (4) and
//!   the speed scale `k`; then the wind toward (north, east).
//! - **Process noise**: the wind walks ([`RefineOptions::wind_walk_mps`]
//!   per square root of a second); a calibration barely does
//!   ([`RefineOptions::drift_per_sqrt_s`], relative to the response).
//! - **Measurement**: each whisker's raw (bx, by). Its noise is the
//!   whisker's own spread, learnt from the innovations of its unshadowed
//!   stretches, plus the wake model's doubt about a shadowed prediction
//!   ([`crate::core::flight_cal::wake_doubt`]). A whisker whose innovation
//!   is past [`GUST_NIS`] (a gust, a bump) is left out of that update.
//! - **Pauses**: no update while a whisker is out or at full scale, the
//!   telemetry is stale, the wind has no seed yet, the airflow (at the
//!   filter's wind) is outside `min_airflow..max_airflow`, or the array
//!   is tilted past 60 deg.
//! - **What is applied**: the calibration in use follows the filter's
//!   estimate once the filter has determined it (every whisker's response
//!   to [`RefineOptions::apply_sigma`] and the wind to
//!   [`APPLY_WIND_SIGMA`]; the speed scales, when refined, to
//!   [`APPLY_SCALE_SIGMA`]), every whisker together, along the straight
//!   line to the estimate, by at most
//!   [`RefineOptions::max_change_per_min`] of the response per minute in
//!   any one element (a speed scale: that share of itself).

use crate::core::calibration::{Calibration, CalibrationFile, MAX_SPEED_SCALE, MIN_SPEED_SCALE};
use crate::core::estimator::forward::ForwardModel;
use crate::core::flight_cal::{model_reading, pack, unpack, wake_doubt, WhiskerFit, CAL_PARAMS as PER};
use crate::core::turntable::Turntable;
use nalgebra::{DMatrix, DVector, Matrix2, Matrix3, Vector2, Vector3};

/// A whisker's innovation this far out (normalised, 2 degrees of
/// freedom: 1e-6 for Gaussian noise) is a gust or a bump, not a reading
/// to learn from.
pub const GUST_NIS: f64 = 28.0;
/// The wind's 1-sigma (m/s, the larger axis) below which the filter's
/// calibration is applied.
pub const APPLY_WIND_SIGMA: f64 = 0.5;
/// A speed scale's 1-sigma below which it is applied.
pub const APPLY_SCALE_SIGMA: f64 = 0.05;
/// The longest time step the filter takes at once, s (a longer pause
/// is that long for the process noise).
const MAX_STEP_S: f64 = 1.0;

/// A whisker's two rows of the measurement Jacobian.
type Jacobian = nalgebra::OMatrix<f64, nalgebra::U2, nalgebra::Dyn>;

/// One whisker's part of an update.
struct Row {
    nu: Vector2<f64>,
    h: Jacobian,
    var: f64,
}

/// Settings of the refinement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineOptions {
    /// Smallest relative airflow learnt from, m/s.
    pub min_airflow: f64,
    /// Largest relative airflow learnt from, m/s.
    pub max_airflow: f64,
    /// The most the calibration in use moves per minute: a share of the
    /// whisker's response at the calibration speed for the offset and the
    /// matrix (each element), of the speed scale itself for the scale.
    pub max_change_per_min: f64,
    /// The wind's random walk, m/s per square root of a second.
    pub wind_walk_mps: f64,
    /// The calibration's random walk, a share of the response per square
    /// root of a second.
    pub drift_per_sqrt_s: f64,
    /// A whisker's response is applied once its relative 1-sigma
    /// (Frobenius) is below this.
    pub apply_sigma: f64,
    /// Refine the speed scales too (they show only in the sensor's
    /// compression at speed: off by default, `calibrate --from-flight`
    /// fits them from a flight made for it).
    pub speed_scale: bool,
    /// How many stretches a reading's error stays correlated over (gusts
    /// last seconds; stretches are 0.1 s): each stretch counts as this
    /// share of an independent one (its noise variance times this).
    pub correlated_stretches: f64,
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self {
            min_airflow: 2.0,
            max_airflow: 12.0,
            max_change_per_min: 0.25,
            wind_walk_mps: 0.05,
            drift_per_sqrt_s: 2e-4,
            apply_sigma: 0.05,
            speed_scale: false,
            correlated_stretches: 10.0,
        }
    }
}

/// Why a stretch taught the filter nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pause {
    /// A whisker out or at full scale in the stretch.
    WhiskerOut,
    /// No fresh telemetry.
    Stale,
    /// No wind to start from yet.
    NoWind,
    /// The airflow outside the range learnt from.
    OutOfRange,
    /// The array tilted past 60 deg.
    Tilt,
    /// Every whisker's reading past its noise (a gust, a bump, or the
    /// filter's wind left behind by a change of the wind: after
    /// [`LOCKED_OUT`] such stretches in a row the wind starts again from
    /// the service's).
    Gust,
}

/// Stretches in a row with every whisker gated before the filter's wind
/// starts again from the service's (1 s).
pub const LOCKED_OUT: u32 = 10;

/// The refinement's counts.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RefineStats {
    /// Stretches learnt from.
    pub updates: u64,
    /// Stretches paused, by [`Pause`] in declaration order.
    pub paused: [u64; 6],
    /// Whisker readings left out as gusts.
    pub gusts: u64,
    /// Times the calibration in use moved.
    pub applied: u64,
}

/// One whisker's state in the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WhiskerState {
    /// The filter's estimate.
    pub fit: WhiskerFit,
    /// Relative 1-sigma of the response (Frobenius).
    pub response_sigma_rel: f64,
    /// 1-sigma of the speed scale.
    pub speed_scale_sigma: f64,
    /// The measurement noise learnt, mT per axis.
    pub noise_mt: f64,
}

/// The live refinement.
#[derive(Debug, Clone)]
pub struct Refiner {
    fm: ForwardModel,
    opts: RefineOptions,
    x: DVector<f64>,
    p: DMatrix<f64>,
    /// Each whisker's response at the calibration speed at the start, mT
    /// (the scale of the relative limits).
    size: Vec<f64>,
    noise: Vec<f64>,
    applied: Vec<WhiskerFit>,
    /// The service's newest wind: the filter's is seeded once it is
    /// known, and restarts from it after [`LOCKED_OUT`].
    hint: Option<Vector2<f64>>,
    /// Stretches in a row with every whisker gated.
    gated_in_a_row: u32,
    /// The loaded calibration's heading correction: the filter predicts
    /// readings as the whiskers give them, before it.
    turntable: Option<Turntable>,
    last_us: Option<u64>,
    last_applied_us: Option<u64>,
    changed: bool,
    stats: RefineStats,
}

/// A whisker's response at the calibration speed, mT: the matrix's RMS
/// column length.
fn response_size(a: &Matrix2<f64>) -> f64 {
    a.norm() / std::f64::consts::SQRT_2
}

impl Refiner {
    /// A refinement starting from `start` (per whisker, geometry order).
    pub fn new(fm: ForwardModel, start: &[WhiskerFit], opts: RefineOptions) -> Self {
        let w = start.len();
        let n = w * PER + 2;
        let mut x = DVector::zeros(n);
        let mut p = DMatrix::zeros(n, n);
        let size: Vec<f64> = start
            .iter()
            .map(|f| response_size(&f.response).max(1e-6))
            .collect();
        for (j, f) in start.iter().enumerate() {
            let b = j * PER;
            x.rows_mut(b, PER).copy_from_slice(&pack(f));
            let s = size[j];
            for i in 0..2 {
                p[(b + i, b + i)] = (0.3 * s).powi(2);
            }
            for i in 2..6 {
                p[(b + i, b + i)] = (0.25 * s).powi(2);
            }
            if opts.speed_scale {
                p[(b + 6, b + 6)] = 0.15f64.powi(2);
            }
        }
        for i in 0..2 {
            p[(w * PER + i, w * PER + i)] = 4.0;
        }
        Self {
            noise: size.iter().map(|s| 0.05 * s).collect(),
            size,
            fm,
            opts,
            x,
            p,
            applied: start.to_vec(),
            hint: None,
            gated_in_a_row: 0,
            turntable: None,
            last_us: None,
            last_applied_us: None,
            changed: false,
            stats: RefineStats::default(),
        }
    }

    /// The loaded calibration's heading correction, which the fits apply
    /// after the matrix: the filter's prediction turns by it too.
    pub fn with_turntable(mut self, turntable: Option<Turntable>) -> Self {
        self.turntable = turntable;
        self
    }

    /// The forward model's reading of whisker `j`, turned by the loaded
    /// heading correction.
    fn read(&self, j: usize, r: &Vector2<f64>, k: f64) -> Vector2<f64> {
        let m = model_reading(&self.fm, j, r, k);
        match &self.turntable {
            Some(t) if r.norm() > 1e-9 => nalgebra::Rotation2::new(t.error(j, r.y.atan2(r.x))) * m,
            _ => m,
        }
    }

    fn whiskers(&self) -> usize {
        self.applied.len()
    }

    fn wind_at(&self) -> usize {
        self.whiskers() * PER
    }

    /// The filter's wind toward (north, east) and its 1-sigma (the larger
    /// axis), once seeded.
    pub fn wind(&self) -> Option<(Vector2<f64>, f64)> {
        let i = self.wind_at();
        self.hint.is_some().then(|| {
            (
                Vector2::new(self.x[i], self.x[i + 1]),
                self.p[(i, i)].max(self.p[(i + 1, i + 1)]).sqrt(),
            )
        })
    }

    /// The service's wind estimate: the filter's wind starts from the
    /// first, and again from the newest after [`LOCKED_OUT`].
    pub fn seed_wind(&mut self, w_ne: Vector2<f64>) {
        if !w_ne.iter().all(|v| v.is_finite()) {
            return;
        }
        if self.hint.replace(w_ne).is_none() {
            let i = self.wind_at();
            self.x[i] = w_ne.x;
            self.x[i + 1] = w_ne.y;
        }
    }

    fn fit(&self, j: usize) -> WhiskerFit {
        let (offset, response, speed_scale) = unpack(&self.x.as_slice()[j * PER..(j + 1) * PER]);
        WhiskerFit {
            offset,
            response,
            speed_scale,
            ..self.applied[j]
        }
    }

    /// The filter's state of every whisker.
    pub fn state(&self) -> Vec<WhiskerState> {
        (0..self.whiskers())
            .map(|j| {
                let b = j * PER;
                let fit = self.fit(j);
                let var: f64 = (2..6).map(|i| self.p[(b + i, b + i)]).sum();
                WhiskerState {
                    fit,
                    response_sigma_rel: var.sqrt() / fit.response.norm().max(1e-9),
                    speed_scale_sigma: self.p[(b + 6, b + 6)].sqrt(),
                    noise_mt: self.noise[j],
                }
            })
            .collect()
    }

    /// The calibration in use (per whisker, geometry order).
    pub fn applied(&self) -> &[WhiskerFit] {
        &self.applied
    }

    /// Whether the calibration in use moved since the last call.
    pub fn take_changed(&mut self) -> bool {
        std::mem::take(&mut self.changed)
    }

    /// The counts so far.
    pub fn stats(&self) -> RefineStats {
        self.stats
    }

    /// The process noise for `dt` s.
    fn predict(&mut self, t_us: u64) {
        let dt = match self.last_us {
            Some(l) if t_us > l => ((t_us - l) as f64 / 1e6).min(MAX_STEP_S),
            _ => 0.0,
        };
        // A step back (a recording's clock) starts the count again there.
        self.last_us = Some(t_us);
        if dt == 0.0 {
            return;
        }
        for (j, s) in self.size.iter().enumerate() {
            let q = (self.opts.drift_per_sqrt_s * s).powi(2) * dt;
            for i in 0..6 {
                self.p[(j * PER + i, j * PER + i)] += q;
            }
            if self.opts.speed_scale {
                self.p[(j * PER + 6, j * PER + 6)] += self.opts.drift_per_sqrt_s.powi(2) * dt;
            }
        }
        let i = self.wind_at();
        for k in 0..2 {
            self.p[(i + k, i + k)] += self.opts.wind_walk_mps.powi(2) * dt;
        }
    }

    fn pause(&mut self, why: Pause) -> Result<(), Pause> {
        self.stats.paused[why as usize] += 1;
        Err(why)
    }

    /// Learn from one stretch at `t_us`: the mean raw reading of every
    /// whisker (`None`: out or at full scale), and, when telemetry is
    /// fresh, NED-to-array `r_an` and the NED velocity.
    pub fn observe(
        &mut self,
        t_us: u64,
        raw: &[Option<[f64; 3]>],
        vehicle: Option<(&Matrix3<f64>, &Vector3<f64>)>,
    ) -> Result<(), Pause> {
        self.predict(t_us);
        let Some((r_an, v_ned)) = vehicle else {
            return self.pause(Pause::Stale);
        };
        if self.hint.is_none() {
            return self.pause(Pause::NoWind);
        }
        let n = self.whiskers();
        if raw.len() < n || raw.iter().take(n).any(Option::is_none) {
            return self.pause(Pause::WhiskerOut);
        }
        // |R[2][2]| of the array-to-NED rotation: the array's tilt.
        if r_an[(2, 2)].abs() < 0.5 {
            return self.pause(Pause::Tilt);
        }
        let wi = self.wind_at();
        let airflow = |w: &Vector2<f64>| {
            let r = r_an * (Vector3::new(w.x, w.y, 0.0) - v_ned);
            Vector2::new(r.x, r.y)
        };
        let w = Vector2::new(self.x[wi], self.x[wi + 1]);
        let r = airflow(&w);
        let speed = r.norm();
        if !(speed >= self.opts.min_airflow && speed <= self.opts.max_airflow) {
            return self.pause(Pause::OutOfRange);
        }
        // Rows of every whisker: innovation, Jacobian, noise.
        let dim = self.x.len();
        let mut rows: Vec<Row> = Vec::with_capacity(n);
        let dw = 1e-3;
        let (rn, re) = (
            airflow(&(w + Vector2::new(dw, 0.0))),
            airflow(&(w + Vector2::new(0.0, dw))),
        );
        let (rn2, re2) = (
            airflow(&(w - Vector2::new(dw, 0.0))),
            airflow(&(w - Vector2::new(0.0, dw))),
        );
        for (j, z) in raw.iter().enumerate().take(n) {
            let Some(z) = z else { continue };
            let f = self.fit(j);
            let k = f.speed_scale;
            let m = self.read(j, &r, k);
            let pred = f.offset + f.response * m;
            let nu = Vector2::new(z[0], z[1]) - pred;
            let mut h = Jacobian::zeros(dim);
            let b = j * PER;
            h[(0, b)] = 1.0;
            h[(1, b + 1)] = 1.0;
            h[(0, b + 2)] = m.x;
            h[(1, b + 3)] = m.x;
            h[(0, b + 4)] = m.y;
            h[(1, b + 5)] = m.y;
            if self.opts.speed_scale {
                let dk = 1e-4;
                let dm_dk = (self.read(j, &r, k + dk) - self.read(j, &r, k - dk)) / (2.0 * dk);
                let col = f.response * dm_dk;
                h[(0, b + 6)] = col.x;
                h[(1, b + 6)] = col.y;
            }
            let dn = f.response * (self.read(j, &rn, k) - self.read(j, &rn2, k)) / (2.0 * dw);
            let de = f.response * (self.read(j, &re, k) - self.read(j, &re2, k)) / (2.0 * dw);
            h[(0, wi)] = dn.x;
            h[(1, wi)] = dn.y;
            h[(0, wi + 1)] = de.x;
            h[(1, wi + 1)] = de.y;
            let doubt = wake_doubt(&self.fm, j, &r, &(f.response * m));
            let var = self.noise[j].powi(2) + doubt * doubt;
            // The gust gate on this whisker alone.
            let s = &h * &self.p * h.transpose() + Matrix2::identity() * var;
            let nis = s
                .try_inverse()
                .map_or(f64::INFINITY, |si| (nu.transpose() * si * nu)[(0, 0)]);
            if !(nis <= GUST_NIS) {
                self.stats.gusts += 1;
                continue;
            }
            // The noise learnt from unshadowed readings: what the
            // innovation holds beyond the filter's own doubt.
            if doubt <= 0.05 * self.noise[j] {
                let hph = (s.trace() - 2.0 * var) / 2.0;
                let e = (nu.norm_squared() / 2.0 - hph)
                    .clamp((0.005 * self.size[j]).powi(2), (0.5 * self.size[j]).powi(2));
                let v = self.noise[j].powi(2);
                self.noise[j] = (v + 0.01 * (e - v)).sqrt();
            }
            let var = var * self.opts.correlated_stretches.max(1.0);
            rows.push(Row { nu, h, var });
        }
        if rows.is_empty() {
            self.gated_in_a_row += 1;
            if self.gated_in_a_row >= LOCKED_OUT {
                // The wind moved on: start it again from the service's.
                self.gated_in_a_row = 0;
                if let Some(h) = self.hint {
                    self.x[wi] = h.x;
                    self.x[wi + 1] = h.y;
                }
                for k in 0..2 {
                    self.p[(wi + k, wi + k)] += 1.0;
                }
            }
            return self.pause(Pause::Gust);
        }
        self.gated_in_a_row = 0;
        let m = 2 * rows.len();
        let mut hm = DMatrix::zeros(m, dim);
        let mut nu = DVector::zeros(m);
        let mut rdiag = DVector::zeros(m);
        for (i, r) in rows.iter().enumerate() {
            hm.rows_mut(2 * i, 2).copy_from(&r.h);
            nu[2 * i] = r.nu.x;
            nu[2 * i + 1] = r.nu.y;
            rdiag[2 * i] = r.var;
            rdiag[2 * i + 1] = r.var;
        }
        let rm = DMatrix::from_diagonal(&rdiag);
        let ph = &self.p * hm.transpose();
        let s = &hm * &ph + &rm;
        let Some(si) = s.try_inverse() else {
            return Ok(());
        };
        let k = &ph * si;
        let dx = &k * nu;
        if !dx.iter().all(|v| v.is_finite()) {
            return Ok(());
        }
        self.x += dx;
        let ikh = DMatrix::identity(dim, dim) - &k * &hm;
        self.p = &ikh * &self.p * ikh.transpose() + &k * rm * k.transpose();
        // Symmetric, as rounding leaves it not quite.
        self.p = (&self.p + self.p.transpose()) * 0.5;
        for j in 0..n {
            let i = j * PER + 6;
            self.x[i] = self.x[i].clamp(MIN_SPEED_SCALE, MAX_SPEED_SCALE);
        }
        self.stats.updates += 1;
        self.apply(t_us);
        Ok(())
    }

    /// Move the calibration in use toward the filter's, where determined,
    /// at most the rate limit.
    fn apply(&mut self, t_us: u64) {
        let dt = match self.last_applied_us {
            Some(l) if t_us > l => ((t_us - l) as f64 / 1e6).min(MAX_STEP_S),
            _ => 0.0,
        };
        self.last_applied_us = Some(t_us);
        if dt == 0.0 || self.wind().is_none_or(|w| w.1 > APPLY_WIND_SIGMA) {
            return;
        }
        let state = self.state();
        // Every whisker together or none: a calibration half refined reads
        // the whiskers against each other worse than the start did.
        // And only to a calibration the file would accept (axes apart, a
        // response of some size): the refined file must load next time.
        let determined = state.iter().all(|s| {
            s.response_sigma_rel <= self.opts.apply_sigma
                && s.fit.response.determinant().abs() > 1e-12
                && crate::core::calibration::derive(&s.fit.readings(0)).is_ok()
        });
        if !determined {
            return;
        }
        let scales = self.opts.speed_scale && state.iter().all(|s| s.speed_scale_sigma <= APPLY_SCALE_SIGMA);
        // One fraction of the way for every parameter, the largest that
        // keeps each within the limit.
        let rate = self.opts.max_change_per_min * dt / 60.0;
        let mut frac: f64 = 1.0;
        for (j, s) in state.iter().enumerate() {
            let a = &self.applied[j];
            let step = rate * self.size[j];
            let far = (s.fit.offset - a.offset)
                .iter()
                .chain((s.fit.response - a.response).iter())
                .fold(0.0f64, |m, d| m.max(d.abs()));
            if far > step {
                frac = frac.min(step / far);
            }
            if scales {
                let d = (s.fit.speed_scale - a.speed_scale).abs();
                if d > rate * a.speed_scale {
                    frac = frac.min(rate * a.speed_scale / d);
                }
            }
        }
        let mut moved = false;
        for (a, s) in self.applied.iter_mut().zip(&state) {
            let before = *a;
            a.offset += (s.fit.offset - a.offset) * frac;
            a.response += (s.fit.response - a.response) * frac;
            if scales {
                a.speed_scale += (s.fit.speed_scale - a.speed_scale) * frac;
            }
            moved |= before != *a;
        }
        if moved {
            self.changed = true;
            self.stats.applied += 1;
        }
    }

    /// The calibration in use as a [`Calibration`]: `template`'s (ids, Bz,
    /// turntable) with the refined offsets, matrices and speed scales.
    pub fn calibration(&self, template: &Calibration) -> Calibration {
        let mut out = template.clone();
        for (w, f) in out.whiskers.iter_mut().zip(&self.applied) {
            if let Some(m) = f.response.try_inverse() {
                w.offset = f.offset;
                w.matrix = m;
                w.speed_scale = f.speed_scale;
            }
        }
        out
    }

    /// The calibration in use as a calibration file (`template`'s Bz and
    /// turntable kept).
    pub fn file(&self, template: &Calibration) -> CalibrationFile {
        let cal = self.calibration(template);
        let whisker = cal
            .whiskers
            .iter()
            .enumerate()
            .map(|(i, w)| {
                let mut r = WhiskerFit::of_cal(w)
                    .unwrap_or_else(|| self.applied[i])
                    .readings(w.id);
                r.turntable = template
                    .turntable
                    .as_ref()
                    .and_then(|t| t.whiskers.get(i).cloned().flatten());
                r
            })
            .collect();
        CalibrationFile {
            speed_mps: template.speed_mps,
            whisker,
        }
    }
}

#[cfg(test)]
mod tests;
