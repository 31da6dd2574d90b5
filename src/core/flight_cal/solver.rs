//! The solve's Levenberg-Marquardt and its normal equations, with every
//! stretch's gust solved and eliminated.
//!
//! ## Gusts
//! The air a stretch felt is not quite the mean airflow the triangle
//! gives: a gust, the free stream's slow unsteadiness, adds an airflow
//! `d_t` of its own, and so do the telemetry's velocity and attitude
//! errors. A gust is metres across and the array centimetres, so every
//! whisker of the stretch feels the same `d_t`. The forward model is not
//! linear in the airflow (the wakes, the sensor's compression), so fitting
//! the readings as if `d_t` were each whisker's own noise biases the
//! answer, the speed scale most: on simulated arrays in 5 % gusts it came
//! out up to 10 % too large, against 3.9 % with the gusts solved (`cargo
//! test --release --test flight_calibration across_array_seeds --
//! --ignored --nocapture`, its "gusts as noise" and "gusts solved" lines).
//!
//! So each stretch carries its own `d_t` (array frame, 2 values) with a
//! prior `N(0, s_t^2 I)`, `s_t = share |r_t|`, at least
//! [`GUST_FLOOR_MPS`]; the share starts at the options' `gust_fraction`
//! and is then the one the solved gusts show (`prior_share`). The array
//! measures `d_t` (two readings per whisker, two unknowns), and the
//! calibration is pinned by the telemetry's mean
//! airflow through the prior: a calibration that is off needs gusts that
//! follow the airflow, which the prior charges for, while the true one
//! needs only the gusts that were there. The `d_t` are solved per stretch
//! for the calibration at hand and eliminated (variable projection): the
//! calibration's normal equations are the Schur complement, and so is the
//! covariance the answer reports.

use super::{heading_basis, reading, weight, Options, Params, Used, CAL_PARAMS, HEADING_TERMS, PER_WHISKER};
use crate::core::estimator::forward::ForwardModel;
use nalgebra::{DMatrix, DVector, Matrix2, RowVector2, Vector2};

/// The smallest gust prior, m/s: about a GNSS velocity's noise.
pub const GUST_FLOOR_MPS: f64 = 0.1;

/// The gust prior's share of the airflow (1 sigma per axis): the smallest
/// and the largest (15 % per axis is strong turbulence; the cap on a
/// stretch's gust, half its airflow, is then 3.3 sigma).
pub const GUST_SHARE_RANGE: (f64, f64) = (0.01, 0.15);

/// The most a stretch's gust may be, as a share of its airflow.
const MAX_GUST_SHARE: f64 = 0.5;

/// Step of the finite differences in the airflow, m/s.
const DR: f64 = 1e-3;

/// The gust prior's 1-sigma per axis at airflow `r`, m/s.
fn gust_sigma(r: &Vector2<f64>, share: f64) -> f64 {
    (share * r.norm()).max(GUST_FLOOR_MPS)
}

/// Whisker `j`'s residual (raw minus prediction), its weight and the
/// prediction's derivative in the airflow, at airflow `r`.
fn local(fm: &ForwardModel, p: &Params, j: usize, raw: &[f64; 3], r: &Vector2<f64>, sigma: f64) -> Local {
    let k = p.scale(j);
    let a = p.response(j);
    let hd = p.heading(j);
    let b = reading(fm, j, r, k, &hd);
    let e = Vector2::new(raw[0], raw[1]) - p.offset(j) - a * b;
    let wt = weight(fm, j, r, &(a * b), sigma);
    let bx = reading(fm, j, &(r + Vector2::new(DR, 0.0)), k, &hd);
    let bxm = reading(fm, j, &(r - Vector2::new(DR, 0.0)), k, &hd);
    let by = reading(fm, j, &(r + Vector2::new(0.0, DR)), k, &hd);
    let bym = reading(fm, j, &(r - Vector2::new(0.0, DR)), k, &hd);
    let db_dr = Matrix2::from_columns(&[(bx - bxm) / (2.0 * DR), (by - bym) / (2.0 * DR)]);
    Local {
        b,
        e,
        wt,
        dp_dr: a * db_dr,
    }
}

/// One whisker's linearisation in one stretch.
struct Local {
    /// The calibrated reading predicted.
    b: Vector2<f64>,
    /// Raw minus predicted, mT.
    e: Vector2<f64>,
    /// Its weight, 1 / mT^2.
    wt: f64,
    /// The raw prediction's derivative in the airflow, mT per m/s.
    dp_dr: Matrix2<f64>,
}

/// A stretch's weighted cost at gust `d`, the prior's part included.
#[allow(clippy::needless_range_loop)] // j indexes the sample's readings, its flags and sigma alike
fn stretch_cost(
    fm: &ForwardModel,
    p: &Params,
    u: &Used,
    r0: &Vector2<f64>,
    d: &Vector2<f64>,
    s: f64,
    sigma: &[f64],
) -> f64 {
    let r = r0 + d;
    let mut c = d.norm_squared() / (s * s);
    for j in 0..p.whiskers {
        if !u.active[j] {
            continue;
        }
        let raw = u.sample.raw[j].expect("active has a reading");
        let pred = p.offset(j) + p.response(j) * reading(fm, j, &r, p.scale(j), &p.heading(j));
        let e = Vector2::new(raw[0], raw[1]) - pred;
        c += weight(fm, j, &r, &(pred - p.offset(j)), sigma[j]) * e.norm_squared();
    }
    c
}

/// Every stretch's gust for calibration `p`, from `gusts` (warm start),
/// by Gauss-Newton per stretch. Left at zero when gusts are not solved.
#[allow(clippy::needless_range_loop)] // j indexes the sample's readings, its flags and sigma alike
pub(super) fn solve_gusts(pb: &Problem, p: &Params, gusts: &mut [Vector2<f64>]) {
    let Problem { fm, used, sigma, .. } = *pb;
    for (t, (u, d)) in used.iter().zip(gusts.iter_mut()).enumerate() {
        let r0 = u.sample.airflow(&p.wind(u.window));
        let Some(s) = pb.gust_sigma(t) else {
            *d = Vector2::zeros();
            continue;
        };
        if !u.active.iter().any(|&a| a) {
            *d = Vector2::zeros();
            continue;
        }
        let cap = MAX_GUST_SHARE * r0.norm();
        if d.norm() > cap {
            *d = Vector2::zeros();
        }
        let mut c = stretch_cost(fm, p, u, &r0, d, s, sigma);
        for _ in 0..6 {
            let r = r0 + *d;
            let mut h = Matrix2::identity() / (s * s);
            let mut g = -*d / (s * s);
            for j in 0..p.whiskers {
                if !u.active[j] {
                    continue;
                }
                let raw = u.sample.raw[j].expect("active has a reading");
                let l = local(fm, p, j, &raw, &r, sigma[j]);
                h += l.dp_dr.transpose() * l.dp_dr * l.wt;
                g += l.dp_dr.transpose() * l.e * l.wt;
            }
            let Some(inv) = h.try_inverse() else { break };
            let mut step = inv * g;
            let mut better = false;
            for _ in 0..4 {
                let mut trial = *d + step;
                if trial.norm() > cap {
                    trial *= cap / trial.norm();
                }
                let ct = stretch_cost(fm, p, u, &r0, &trial, s, sigma);
                if ct < c {
                    better = (c - ct) > 1e-12 * c.max(1e-12);
                    *d = trial;
                    c = ct;
                    break;
                }
                step *= 0.5;
            }
            if !better {
                break;
            }
        }
    }
}

/// What a round solves: the model, the round's stretches, the whiskers'
/// noise, the prior on a start's offsets, the options, and each stretch's
/// gust prior (none when gusts are not solved).
pub(super) struct Problem<'a> {
    pub fm: &'a ForwardModel,
    pub used: &'a [Used<'a>],
    pub sigma: &'a [f64],
    pub prior: Option<&'a [Vector2<f64>]>,
    pub opts: &'a Options,
    /// Per stretch, the gust prior's 1-sigma per axis, m/s: set once per
    /// round at the round's wind, so that the solve's steps and its cost
    /// are of one function.
    gust_sigma: Option<Vec<f64>>,
}

impl<'a> Problem<'a> {
    /// A round's problem, its gust priors at `p`'s winds with the
    /// options' `gust_fraction` as the share (none when 0).
    pub fn new(
        fm: &'a ForwardModel,
        used: &'a [Used<'a>],
        sigma: &'a [f64],
        prior: Option<&'a [Vector2<f64>]>,
        opts: &'a Options,
        p: &Params,
    ) -> Self {
        let gust_sigma = (opts.gust_fraction > 0.0).then(|| {
            used.iter()
                .map(|u| gust_sigma(&u.sample.airflow(&p.wind(u.window)), opts.gust_fraction))
                .collect()
        });
        Self {
            fm,
            used,
            sigma,
            prior,
            opts,
            gust_sigma,
        }
    }

    /// Stretch `t`'s gust prior, 1-sigma per axis (`None`: not solved).
    fn gust_sigma(&self, t: usize) -> Option<f64> {
        self.gust_sigma.as_ref().map(|g| g[t])
    }
}

/// The weighted cost, `J^T W J` and `J^T W e` (e = residual) at `p`, each
/// stretch's gust `gusts` eliminated (its Schur complement).
#[allow(clippy::needless_range_loop)] // j indexes the sample's readings, its flags and sigma alike
pub(super) fn normal_equations(
    pb: &Problem,
    p: &Params,
    gusts: &[Vector2<f64>],
) -> ((f64, DVector<f64>), DMatrix<f64>) {
    let Problem {
        fm,
        used,
        sigma,
        prior,
        opts,
        ..
    } = *pb;
    let np = p.theta.len();
    let mut h = DMatrix::<f64>::zeros(np, np);
    let mut g = DVector::<f64>::zeros(np);
    let mut cost = 0.0;
    // Per stretch: the calibration's columns against the gust's.
    let mut cross: Vec<(usize, RowVector2<f64>)> = Vec::with_capacity(4 * 13);
    for (t, (u, d)) in used.iter().zip(gusts).enumerate() {
        let w = p.wind(u.window);
        let r0 = u.sample.airflow(&w);
        let s = pb.gust_sigma(t);
        let r = if s.is_some() { r0 + d } else { r0 };
        // dr/dw: the NED->array rotation's (x, y) rows, (N, E) columns.
        let rt = &u.sample.r_an;
        let dr_dw = Matrix2::new(rt[(0, 0)], rt[(0, 1)], rt[(1, 0)], rt[(1, 1)]);
        let wi = p.wind_index(u.window);
        let mut h_dd = Matrix2::<f64>::zeros();
        let mut g_d = Vector2::<f64>::zeros();
        cross.clear();
        for j in 0..p.whiskers {
            if !u.active[j] {
                continue;
            }
            let raw = u.sample.raw[j].expect("active has a reading");
            let l = local(fm, p, j, &raw, &r, sigma[j]);
            let (b, e, wt) = (l.b, l.e, l.wt);
            cost += wt * e.norm_squared();
            let a = p.response(j);
            let k = p.scale(j);
            let hd = p.heading(j);
            let kh = 1e-4;
            let db_dk = (reading(fm, j, &r, k + kh, &hd) - reading(fm, j, &r, k - kh, &hd)) / (2.0 * kh);
            let dw = l.dp_dr * dr_dw;
            let dk = a * db_dk;
            // Turning b by de: d(A b) = A (J b) de, J the quarter turn.
            let turned = a * Vector2::new(-b.y, b.x);
            let basis = if r.norm() > 1e-9 {
                heading_basis(r.y.atan2(r.x))
            } else {
                [0.0; HEADING_TERMS]
            };
            let base = j * PER_WHISKER;
            let mut cols: [(usize, Vector2<f64>); 13] = [(0, Vector2::zeros()); 13];
            cols[0] = (base, Vector2::new(1.0, 0.0));
            cols[1] = (base + 1, Vector2::new(0.0, 1.0));
            cols[2] = (base + 2, Vector2::new(b.x, 0.0));
            cols[3] = (base + 3, Vector2::new(0.0, b.x));
            cols[4] = (base + 4, Vector2::new(b.y, 0.0));
            cols[5] = (base + 5, Vector2::new(0.0, b.y));
            cols[6] = (base + 6, dk);
            for (m, f) in basis.iter().enumerate() {
                cols[7 + m] = (base + CAL_PARAMS + m, turned * *f);
            }
            cols[11] = (wi, dw.column(0).into());
            cols[12] = (wi + 1, dw.column(1).into());
            for &(ia, ja) in &cols {
                g[ia] += wt * ja.dot(&e);
                for &(ib, jb) in &cols {
                    h[(ia, ib)] += wt * ja.dot(&jb);
                }
            }
            if s.is_some() {
                h_dd += l.dp_dr.transpose() * l.dp_dr * wt;
                g_d += l.dp_dr.transpose() * e * wt;
                for &(ia, ja) in &cols {
                    let row = ja.transpose() * l.dp_dr * wt;
                    match cross.iter_mut().find(|(i, _)| *i == ia) {
                        Some((_, acc)) => *acc += row,
                        None => cross.push((ia, row)),
                    }
                }
            }
        }
        let Some(s) = s else { continue };
        if cross.is_empty() {
            continue;
        }
        let prior_wt = 1.0 / (s * s);
        cost += prior_wt * d.norm_squared();
        h_dd += Matrix2::identity() * prior_wt;
        g_d -= d * prior_wt;
        let Some(inv) = h_dd.try_inverse() else { continue };
        let reduced_g = inv * g_d;
        for &(ia, ra) in &cross {
            g[ia] -= (ra * reduced_g)[0];
            let ra_inv = ra * inv;
            for &(ib, rb) in &cross {
                h[(ia, ib)] -= ra_inv.dot(&rb);
            }
        }
    }
    if let Some(prior) = prior {
        let wt = 1.0 / (opts.offset_prior_mt * opts.offset_prior_mt);
        for (j, o) in prior.iter().enumerate() {
            let e = o - p.offset(j);
            cost += wt * e.norm_squared();
            for a in 0..2 {
                let i = j * PER_WHISKER + a;
                h[(i, i)] += wt;
                g[i] += wt * e[a];
            }
        }
    }
    ((cost, g), h)
}

/// Levenberg-Marquardt from `p` and its gusts: the new point and its
/// gusts.
pub(super) fn levenberg_marquardt(
    pb: &Problem,
    p: &Params,
    gusts: &[Vector2<f64>],
) -> (Params, Vec<Vector2<f64>>) {
    let mut p = p.clone();
    let mut gusts = gusts.to_vec();
    let ((mut cost, mut g), mut h) = normal_equations(pb, &p, &gusts);
    let mut lambda = 1e-3;
    for _ in 0..pb.opts.iterations {
        let mut a = h.clone();
        for i in 0..a.nrows() {
            a[(i, i)] += lambda * h[(i, i)].max(1e-9);
        }
        let Some(chol) = a.cholesky() else {
            lambda *= 10.0;
            continue;
        };
        let step = chol.solve(&g);
        let mut trial = p.clone();
        trial.theta += &step;
        for j in 0..trial.whiskers {
            let k = &mut trial.theta[j * PER_WHISKER + 6];
            *k = k.clamp(0.5, 2.0);
            // Each harmonic at most MAX_HEADING_RAD: the correction must
            // stay a whisker's bias (the turntable's slope limit).
            for h in 0..2 {
                let i = j * PER_WHISKER + CAL_PARAMS + 2 * h;
                let m = trial.theta[i].hypot(trial.theta[i + 1]);
                if m > super::MAX_HEADING_RAD {
                    trial.theta[i] *= super::MAX_HEADING_RAD / m;
                    trial.theta[i + 1] *= super::MAX_HEADING_RAD / m;
                }
            }
        }
        let mut trial_gusts = gusts.clone();
        solve_gusts(pb, &trial, &mut trial_gusts);
        let ((c, tg), th) = normal_equations(pb, &trial, &trial_gusts);
        if c.is_finite() && c < cost {
            let done = (cost - c) < 1e-9 * cost.max(1e-12);
            p = trial;
            gusts = trial_gusts;
            cost = c;
            g = tg;
            h = th;
            lambda = (lambda / 3.0).max(1e-9);
            if done {
                break;
            }
        } else {
            lambda *= 4.0;
            if lambda > 1e8 {
                break;
            }
        }
    }
    (p, gusts)
}

/// The gusts' size (2D), RMS, as a share of their stretches' airflow, over
/// the stretches with an active whisker (0 when gusts are not solved).
pub(super) fn gust_share(p: &Params, used: &[Used], gusts: &[Vector2<f64>]) -> f64 {
    let (mut c, mut k) = (0.0, 0usize);
    for (u, d) in used.iter().zip(gusts) {
        if !u.active.iter().any(|&a| a) {
            continue;
        }
        let v = u.sample.airflow(&p.wind(u.window)).norm();
        if v > 1e-9 {
            c += (d.norm() / v).powi(2);
            k += 1;
        }
    }
    if k == 0 {
        0.0
    } else {
        (c / k as f64).sqrt()
    }
}

/// The gusts' prior for the next round: the share per axis the solved
/// gusts show (their size's RMS over sqrt 2), within [`GUST_SHARE_RANGE`]
/// (the prior's width sets how firmly the telemetry's mean airflow pins
/// the calibration: as wide as the air's own gusts, no wider).
pub(super) fn prior_share(p: &Params, used: &[Used], gusts: &[Vector2<f64>]) -> f64 {
    let per_axis = gust_share(p, used, gusts) / std::f64::consts::SQRT_2;
    if per_axis.is_finite() {
        per_axis.clamp(GUST_SHARE_RANGE.0, GUST_SHARE_RANGE.1)
    } else {
        GUST_SHARE_RANGE.0
    }
}
