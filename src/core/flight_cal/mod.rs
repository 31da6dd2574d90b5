//! In-flight calibration: the wind and every whisker's calibration solved
//! together from a flight's telemetry, no wind tunnel.
//!
//! ## The problem
//! In one air mass the array feels the relative airflow `r_a = R^T (w - v)`
//! in its plane ([`crate::core::frames::relative_array`]): the autopilot
//! gives `R` (attitude) and `v` (velocity); the wind `w` is unknown. A
//! whisker `j` reads, in raw mT,
//!
//! `raw_j = o_j + A_j b_j(r_a; k_j)`
//!
//! with `b_j` the forward model's calibrated reading
//! ([`crate::core::estimator::forward`]: the shadowing wake factor `F_j`,
//! the speed law and the sensor's compression) for a whisker whose speed
//! law is scaled by `k_j` ([`crate::core::calibration::WhiskerCal::speed_scale`]),
//! normalised to 1.0 at the calibration speed. `o_j` is the offset and
//! `A_j` the raw response per calibrated unit (the bench matrix is
//! `A_j^-1`). Shadowed whiskers are fitted through the shadowing model, not
//! discarded.
//!
//! ## The solve
//! 1. **A wind to start from**: a grid of winds (0..20 m/s, 24 headings);
//!    at each, `(o_j, A_j)` are linear and fitted in closed form (or, with
//!    a start calibration, taken from it); the wind with the least residual
//!    wins.
//! 2. **Levenberg-Marquardt** on every parameter together: per whisker
//!    `o` (2), `A` (4) and `k` (1); per wind window `w` (2). The residuals
//!    are raw (bx, by) per whisker per sample, weighted by each whisker's
//!    own residual spread (re-estimated between rounds); samples beyond 4
//!    sigma (a bump) are dropped between rounds. A start calibration's
//!    offsets enter as a weak prior (`offset_prior_mt`).
//! 3. **Gusts, common to the array**: then each stretch's own airflow
//!    error (a gust, the telemetry's error) is solved beside it, with a
//!    prior starting at `gust_fraction` of the airflow and then as wide as
//!    the solved gusts show, and eliminated ([`solver`]); the rounds are
//!    run again with it.
//! 4. **Only well-posed stretches**: samples whose relative airflow (at the
//!    current wind) lies in `min_airflow..max_airflow`, unsaturated; the
//!    set is re-selected every round.
//! 5. **The answer's quality**: the covariance `(J^T W J)^-1` (the gusts
//!    eliminated), its
//!    condition number after scaling to unit diagonal, and each
//!    parameter's 1-sigma; [`coverage`] says what the flight did and did
//!    not show, and what to fly when it cannot determine the calibration.
//! 6. **Bz**: after the in-plane solve, each whisker's `bz = bz0 + gz z`
//!    is a linear fit on the model's z ([`ForwardModel::z_of`]).

pub mod coverage;
pub mod solver;
mod start;
pub mod stretch;
#[cfg(test)]
pub(crate) mod tests;

use crate::core::angle::unit;
use crate::core::calibration::{WhiskerCal, WhiskerReadings};
use crate::core::estimator::forward::ForwardModel;
use nalgebra::{DMatrix, DVector, Matrix2, Matrix3, Vector2, Vector3};

/// Calibration parameters per whisker: offset (2), response matrix (4),
/// speed scale.
pub const CAL_PARAMS: usize = 7;
/// Parameters per whisker in the solve: [`CAL_PARAMS`] and the heading
/// harmonics (4).
const PER_WHISKER: usize = CAL_PARAMS + HEADING_TERMS;
/// The heading harmonics fitted: the 3rd and 4th (cos, sin), the ones a
/// 2x2 matrix cannot hold (it holds a constant turn and the 2nd).
pub const HEADING_TERMS: usize = 4;
/// The largest amplitude of each heading harmonic, rad (4 deg): with both
/// at it the correction's slope, 3 + 4 times it, stays under the 0.5 rad
/// per rad a calibration file accepts.
pub const MAX_HEADING_RAD: f64 = 0.07;

/// One stretch of flight (about 0.1 s): the mean raw reading of every
/// whisker and the vehicle's state at its middle.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Middle of the stretch, us (any clock, one for the whole flight).
    pub time_us: u64,
    /// Mean raw (bx, by, bz) per whisker, mT; `None` when the whisker
    /// missed a frame or sat at full scale in the stretch.
    pub raw: Vec<Option<[f64; 3]>>,
    /// NED to array: `R^T`.
    pub r_an: Matrix3<f64>,
    /// The vehicle's NED velocity, m/s.
    pub v_ned: Vector3<f64>,
}

impl Sample {
    /// The in-plane relative airflow in a wind toward (north, east).
    pub fn airflow(&self, w_ne: &Vector2<f64>) -> Vector2<f64> {
        let r = self.r_an * (Vector3::new(w_ne.x, w_ne.y, 0.0) - self.v_ned);
        Vector2::new(r.x, r.y)
    }
}

/// One whisker's calibration in the solver's terms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WhiskerFit {
    /// Offset (bx, by), mT.
    pub offset: Vector2<f64>,
    /// Raw response (mT) per calibrated unit: the bench matrix's inverse.
    pub response: Matrix2<f64>,
    /// The speed law's scale.
    pub speed_scale: f64,
    /// Bz with no airflow, mT (NaN when unknown).
    pub bz0: f64,
    /// Bz change at the calibration speed, mT (None: not fitted or too
    /// small to use).
    pub z_gain: Option<f64>,
    /// The reading's heading error, rad, in the local flow's heading `h`:
    /// `a3 cos 3h + b3 sin 3h + a4 cos 4h + b4 sin 4h`, as `[a3, b3, a4,
    /// b4]` (the turntable correction's terms,
    /// [`crate::core::turntable`]).
    pub heading: [f64; HEADING_TERMS],
}

impl WhiskerFit {
    /// A derived calibration in the solver's terms (`None` when its matrix
    /// is singular).
    pub fn of_cal(w: &WhiskerCal) -> Option<Self> {
        Some(Self {
            offset: w.offset,
            response: w.matrix.try_inverse()?,
            speed_scale: w.speed_scale,
            bz0: w.z.map_or(f64::NAN, |z| z.offset_mt),
            z_gain: w.z.map(|z| z.gain_mt),
            heading: [0.0; HEADING_TERMS],
        })
    }

    /// The file's readings of whisker `id` with this calibration, as a
    /// bench at the calibration speed would have taken them (`zero`,
    /// `plus_x`, ...), and its `speed_scale`.
    pub fn readings(&self, id: u32) -> WhiskerReadings {
        let bz0 = if self.bz0.is_finite() { self.bz0 } else { 0.0 };
        let bz = bz0 + self.z_gain.unwrap_or(0.0);
        let at = |b: Vector2<f64>| {
            let r = self.offset + self.response * b;
            Some([r.x, r.y, bz])
        };
        WhiskerReadings {
            id,
            zero: [self.offset.x, self.offset.y, bz0],
            plus_x: at(Vector2::new(1.0, 0.0)),
            minus_x: at(Vector2::new(-1.0, 0.0)),
            plus_y: at(Vector2::new(0.0, 1.0)),
            minus_y: at(Vector2::new(0.0, -1.0)),
            turntable: self.heading.iter().any(|&h| h != 0.0).then(|| {
                let [a3, b3, a4, b4] = self.heading;
                vec![0.0, 0.0, 0.0, 0.0, 0.0, a3, b3, a4, b4]
            }),
            speed_scale: Some(self.speed_scale),
        }
    }

    /// Nominal: zero offset, unit axes, nominal law.
    pub fn nominal() -> Self {
        Self {
            offset: Vector2::zeros(),
            response: Matrix2::identity(),
            speed_scale: 1.0,
            bz0: f64::NAN,
            z_gain: None,
            heading: [0.0; HEADING_TERMS],
        }
    }
}

/// Turns of (gusts, noise) before the solve with gusts.
const GUST_NOISE_TURNS: usize = 4;

/// What the solve starts from, per whisker.
#[derive(Debug, Clone, PartialEq)]
pub enum Start {
    /// Nothing: offsets and responses from the linear fit at the grid wind.
    Nothing,
    /// Ground offsets only (`calibrate --zero`): (bx, by, bz) per whisker,
    /// also a weak prior.
    Offsets(Vec<[f64; 3]>),
    /// A whole calibration (a bench one) to refine.
    Calibration(Vec<WhiskerFit>),
}

/// Settings of the solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Smallest relative airflow used, m/s.
    pub min_airflow: f64,
    /// Largest relative airflow used, m/s.
    pub max_airflow: f64,
    /// Microseconds of flight per wind value (0: one wind).
    pub wind_window_us: u64,
    /// 1-sigma of the prior on a start's offsets, mT.
    pub offset_prior_mt: f64,
    /// Levenberg-Marquardt iterations per round.
    pub iterations: usize,
    /// Rounds (re-weighting, outliers, re-selection).
    pub rounds: usize,
    /// The gusts' prior to start from, as a share of the airflow (1
    /// sigma): each stretch's own airflow error is solved with it, then
    /// with the share the solved gusts show ([`solver`]); 0 leaves gusts
    /// to the whiskers' noise.
    pub gust_fraction: f64,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            min_airflow: 2.0,
            max_airflow: 12.0,
            wind_window_us: 0,
            offset_prior_mt: 0.5,
            iterations: 40,
            rounds: 4,
            gust_fraction: 0.1,
        }
    }
}

/// One wind window's answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindFit {
    /// First sample time of the window, us.
    pub from_us: u64,
    /// Wind toward (north, east), m/s.
    pub wind_ne: Vector2<f64>,
    /// 1-sigma of (north, east), m/s.
    pub sigma_ne: Vector2<f64>,
    /// Samples used.
    pub samples: usize,
}

/// One whisker's answer and its quality.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WhiskerReport {
    /// Whisker id.
    pub id: u32,
    /// The fit.
    pub fit: WhiskerFit,
    /// RMS residual of (bx, by), mT.
    pub rms_mt: f64,
    /// RMS residual relative to the response at the calibration speed.
    pub rms_rel: f64,
    /// 1-sigma of the response matrix, relative (Frobenius).
    pub response_sigma_rel: f64,
    /// 1-sigma of the speed scale.
    pub speed_scale_sigma: f64,
    /// 1-sigma of the offset, mT (the larger axis).
    pub offset_sigma_mt: f64,
    /// Samples used.
    pub samples: usize,
}

/// The solve's answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// Per whisker, in geometry order.
    pub whiskers: Vec<WhiskerReport>,
    /// Per wind window.
    pub winds: Vec<WindFit>,
    /// Condition number of the normal matrix scaled to unit diagonal.
    pub condition: f64,
    /// Samples used in the last round (any whisker).
    pub samples_used: usize,
    /// What the flight covered, at the fitted wind.
    pub coverage: coverage::Coverage,
    /// The stretches' gusts, RMS, as a share of their airflow (0 when
    /// gusts were not solved).
    pub gust_share: f64,
}

/// Why the flight cannot determine the calibration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolveError {
    /// Too little or too narrow a flight: what is missing and what to fly.
    #[error("{0}")]
    Coverage(String),
    /// The solve ran but the answer is not determined.
    #[error("the flight does not determine the calibration: {0}")]
    Undetermined(String),
}

/// The forward model's reading of whisker `j` in relative airflow `r`,
/// with speed scale `k`: `curve(k F v) / curve(k s0)` along `r`.
pub fn model_reading(fm: &ForwardModel, j: usize, r: &Vector2<f64>, k: f64) -> Vector2<f64> {
    let v = r.norm();
    if v < 1e-9 {
        return Vector2::zeros();
    }
    let phi = r.y.atan2(r.x);
    let s = fm.factor(j, phi).0 * v;
    let s0 = fm.speed_law().speed_mps;
    let norm = fm.curve(k * s0).0;
    if !(norm > 0.0) {
        return Vector2::zeros();
    }
    unit(phi) * (fm.curve(k * s).0 / norm)
}

/// The heading terms' basis at heading `phi`: cos 3, sin 3, cos 4, sin 4.
fn heading_basis(phi: f64) -> [f64; HEADING_TERMS] {
    let (s3, c3) = (3.0 * phi).sin_cos();
    let (s4, c4) = (4.0 * phi).sin_cos();
    [c3, s3, c4, s4]
}

/// [`model_reading`] turned by the whisker's heading error `heading`.
pub fn reading(
    fm: &ForwardModel,
    j: usize,
    r: &Vector2<f64>,
    k: f64,
    heading: &[f64; HEADING_TERMS],
) -> Vector2<f64> {
    let b = model_reading(fm, j, r, k);
    if heading.iter().all(|&h| h == 0.0) || r.norm() < 1e-9 {
        return b;
    }
    let basis = heading_basis(r.y.atan2(r.x));
    let e: f64 = heading.iter().zip(&basis).map(|(c, f)| c * f).sum();
    nalgebra::Rotation2::new(e) * b
}

/// The local speed whisker `j` sees in relative airflow `r` (for Bz).
fn local_speed(fm: &ForwardModel, j: usize, r: &Vector2<f64>) -> f64 {
    let v = r.norm();
    if v < 1e-9 {
        return 0.0;
    }
    fm.factor(j, r.y.atan2(r.x)).0 * v
}

/// A whisker's parameters in the solvers' order: the offset (x, y), the
/// response column by column, the speed scale.
pub fn pack(f: &WhiskerFit) -> [f64; CAL_PARAMS] {
    let a = &f.response;
    [
        f.offset.x,
        f.offset.y,
        a[(0, 0)],
        a[(1, 0)],
        a[(0, 1)],
        a[(1, 1)],
        f.speed_scale,
    ]
}

/// The inverse of [`pack`]: offset, response and speed scale of `x`'s
/// first seven values.
pub fn unpack(x: &[f64]) -> (Vector2<f64>, Matrix2<f64>, f64) {
    (
        Vector2::new(x[0], x[1]),
        Matrix2::new(x[2], x[4], x[3], x[5]),
        x[6],
    )
}

/// The parameter vector and its layout.
#[derive(Debug, Clone)]
struct Params {
    theta: DVector<f64>,
    whiskers: usize,
}

impl Params {
    fn new(fits: &[WhiskerFit], winds: &[Vector2<f64>]) -> Self {
        let n = fits.len();
        let mut theta = DVector::zeros(n * PER_WHISKER + 2 * winds.len());
        for (j, f) in fits.iter().enumerate() {
            let b = j * PER_WHISKER;
            theta.rows_mut(b, CAL_PARAMS).copy_from_slice(&pack(f));
            theta
                .rows_mut(b + CAL_PARAMS, HEADING_TERMS)
                .copy_from_slice(&f.heading);
        }
        for (i, w) in winds.iter().enumerate() {
            theta[n * PER_WHISKER + 2 * i] = w.x;
            theta[n * PER_WHISKER + 2 * i + 1] = w.y;
        }
        Self { theta, whiskers: n }
    }

    fn offset(&self, j: usize) -> Vector2<f64> {
        let b = j * PER_WHISKER;
        Vector2::new(self.theta[b], self.theta[b + 1])
    }

    fn response(&self, j: usize) -> Matrix2<f64> {
        let b = j * PER_WHISKER;
        Matrix2::new(
            self.theta[b + 2],
            self.theta[b + 4],
            self.theta[b + 3],
            self.theta[b + 5],
        )
    }

    fn scale(&self, j: usize) -> f64 {
        self.theta[j * PER_WHISKER + 6]
    }

    fn heading(&self, j: usize) -> [f64; HEADING_TERMS] {
        let b = j * PER_WHISKER + CAL_PARAMS;
        [
            self.theta[b],
            self.theta[b + 1],
            self.theta[b + 2],
            self.theta[b + 3],
        ]
    }

    fn wind_index(&self, w: usize) -> usize {
        self.whiskers * PER_WHISKER + 2 * w
    }

    fn wind(&self, w: usize) -> Vector2<f64> {
        let i = self.wind_index(w);
        Vector2::new(self.theta[i], self.theta[i + 1])
    }
}

/// A sample in the solve: which wind window it belongs to.
struct Used<'a> {
    sample: &'a Sample,
    window: usize,
    /// Per whisker: in this round's set.
    active: Vec<bool>,
}

/// Solve the flight. `samples` in time order; `start` per whisker in
/// geometry order (the forward model's).
pub fn solve(
    fm: &ForwardModel,
    samples: &[Sample],
    start: &Start,
    opts: &Options,
) -> Result<Solution, SolveError> {
    let n = fm.geometry().len();
    if samples.len() < coverage::MIN_SAMPLES {
        return Err(SolveError::Coverage(coverage::too_short(samples.len())));
    }
    let windows = assign_windows(samples, opts.wind_window_us);
    let n_windows = windows.iter().copied().max().unwrap_or(0) + 1;
    // 1. The starting wind, and the starting whiskers.
    let (w0, fits0) = start::start_point(fm, samples, start, opts);
    let mut p = Params::new(&fits0, &vec![w0; n_windows]);
    let prior: Option<Vec<Vector2<f64>>> = match start {
        Start::Nothing => None,
        Start::Offsets(o) => Some(o.iter().map(|v| Vector2::new(v[0], v[1])).collect()),
        Start::Calibration(c) => Some(c.iter().map(|f| f.offset).collect()),
    };
    let mut sigma = vec![1.0; n];
    let mut used: Vec<Used> = samples
        .iter()
        .zip(&windows)
        .map(|(s, &w)| Used {
            sample: s,
            window: w,
            active: vec![true; n],
        })
        .collect();
    let mut gusts = vec![Vector2::zeros(); used.len()];
    // First with the gusts left to the whiskers' noise: a start near the
    // answer, and the noise that includes them.
    let still = Options {
        gust_fraction: 0.0,
        ..*opts
    };
    for round in 0..opts.rounds {
        select(fm, &p, &mut used, &gusts, &sigma, &still, round > 0);
        let pb = solver::Problem::new(fm, &used, &sigma, prior.as_deref(), &still, &p);
        (p, gusts) = solver::levenberg_marquardt(&pb, &p, &gusts);
        sigma = spread(fm, &p, &used, &gusts, false);
    }
    // The gusts' prior: from the options, then the gusts' own size.
    let mut air = *opts;
    if opts.gust_fraction > 0.0 {
        // The whiskers' noise with the gusts taken out: solved at the
        // noise that had them in, the gusts explain more of the readings
        // and the noise shrinks; a few turns settle it.
        for _ in 0..GUST_NOISE_TURNS {
            let pb = solver::Problem::new(fm, &used, &sigma, prior.as_deref(), &air, &p);
            solver::solve_gusts(&pb, &p, &mut gusts);
            sigma = spread(fm, &p, &used, &gusts, true);
            air.gust_fraction = solver::prior_share(&p, &used, &gusts);
        }
        for round in 0..opts.rounds {
            if round > 0 {
                air.gust_fraction = solver::prior_share(&p, &used, &gusts);
            }
            select(fm, &p, &mut used, &gusts, &sigma, &air, true);
            let pb = solver::Problem::new(fm, &used, &sigma, prior.as_deref(), &air, &p);
            solver::solve_gusts(&pb, &p, &mut gusts);
            (p, gusts) = solver::levenberg_marquardt(&pb, &p, &gusts);
            sigma = spread(fm, &p, &used, &gusts, true);
        }
    }
    // The covariance on the final set (a non-finite one is refused), at
    // the last round's gust prior.
    select(fm, &p, &mut used, &gusts, &sigma, &air, true);
    let pb = solver::Problem::new(fm, &used, &sigma, prior.as_deref(), &air, &p);
    solver::solve_gusts(&pb, &p, &mut gusts);
    let (_, h) = solver::normal_equations(&pb, &p, &gusts);
    finish(fm, &p, &used, &gusts, &sigma, &h, samples, &air)
}

/// The wind window of every sample: consecutive spans of `window_us`
/// from the first sample, as many as the flight's length rounds to, the
/// last one taking the rest.
fn assign_windows(samples: &[Sample], window_us: u64) -> Vec<usize> {
    let t0 = samples.first().map(|s| s.time_us).unwrap_or(0);
    let t1 = samples.last().map(|s| s.time_us).unwrap_or(0);
    if window_us == 0 {
        return vec![0; samples.len()];
    }
    let count = (((t1 - t0) as f64 / window_us as f64).round() as usize).max(1);
    samples
        .iter()
        .map(|s| (((s.time_us - t0) / window_us) as usize).min(count - 1))
        .collect()
}

/// Whether a sample's airflow is in the solve's range.
fn in_range(r: &Vector2<f64>, opts: &Options) -> bool {
    let v = r.norm();
    v >= opts.min_airflow && v <= opts.max_airflow
}

/// This round's samples: in range at the current wind, not beyond 4 sigma
/// (after the first round).
#[allow(clippy::needless_range_loop)] // j indexes the sample's readings, its flags and sigma alike
fn select(
    fm: &ForwardModel,
    p: &Params,
    used: &mut [Used],
    gusts: &[Vector2<f64>],
    sigma: &[f64],
    opts: &Options,
    outliers: bool,
) {
    for (u, d) in used.iter_mut().zip(gusts) {
        let r = u.sample.airflow(&p.wind(u.window));
        let ok = in_range(&r, opts);
        for j in 0..p.whiskers {
            u.active[j] = ok
                && match u.sample.raw[j] {
                    None => false,
                    Some(raw) => {
                        !outliers || {
                            let e = residual(fm, p, j, &raw, &(r + d));
                            e.norm() <= 4.0 * sigma[j] * std::f64::consts::SQRT_2
                        }
                    }
                };
        }
    }
}

/// Raw (bx, by) minus the prediction.
fn residual(fm: &ForwardModel, p: &Params, j: usize, raw: &[f64; 3], r: &Vector2<f64>) -> Vector2<f64> {
    Vector2::new(raw[0], raw[1]) - p.offset(j) - p.response(j) * reading(fm, j, r, p.scale(j), &p.heading(j))
}

/// How much less the wake model is trusted than the sensor: a shadowed
/// whisker's predicted reading is uncertain by this share of its deficit
/// `(1 - F)` times its size. The wake model is fitted on the bench to a
/// few per cent on average, but a downstream whisker's reading depends on
/// it wholly: without this its shadowed samples, the fast ones of every
/// leg flown nose first, would set the speed scale.
pub const WAKE_TRUST: f64 = 0.5;

/// The weight of a whisker's residual: its sensor-and-turbulence spread
/// `sigma` (mT) and the wake model's doubt about a shadowed prediction.
fn weight(fm: &ForwardModel, j: usize, r: &Vector2<f64>, pred: &Vector2<f64>, sigma: f64) -> f64 {
    let doubt = wake_doubt(fm, j, r, pred);
    1.0 / (sigma * sigma + doubt * doubt)
}

/// The wake model's doubt (1-sigma, mT) about whisker `j`'s predicted
/// reading `pred` (its raw response part, mT) in relative airflow `r`:
/// [`WAKE_TRUST`] times its deficit `(1 - F)` times its size.
pub fn wake_doubt(fm: &ForwardModel, j: usize, r: &Vector2<f64>, pred: &Vector2<f64>) -> f64 {
    let f = if r.norm() > 1e-9 {
        fm.factor(j, r.y.atan2(r.x)).0
    } else {
        1.0
    };
    WAKE_TRUST * (1.0 - f).max(0.0) * pred.norm()
}

/// Each whisker's RMS residual per axis, mT, over its active samples that
/// are (nearly) unshadowed: the sensor's and the air's own spread. With
/// the gusts `solved`, each stretch's two gust values took two of its
/// `m` readings' freedom: a reading counts `(m - 2) / m` of one.
fn spread(fm: &ForwardModel, p: &Params, used: &[Used], gusts: &[Vector2<f64>], solved: bool) -> Vec<f64> {
    (0..p.whiskers)
        .map(|j| {
            let (mut c, mut k) = (0.0, 0.0f64);
            for (u, d) in used.iter().zip(gusts) {
                if !u.active[j] {
                    continue;
                }
                let raw = u.sample.raw[j].expect("active has a reading");
                let r = u.sample.airflow(&p.wind(u.window)) + d;
                if r.norm() > 1e-9 && fm.factor(j, r.y.atan2(r.x)).0 < 0.95 {
                    continue;
                }
                let freedom = if solved {
                    let m = 2.0 * u.active.iter().filter(|&&a| a).count() as f64;
                    (m - 2.0) / m
                } else {
                    1.0
                };
                c += residual(fm, p, j, &raw, &r).norm_squared();
                k += 2.0 * freedom;
            }
            if k < 1.0 {
                1.0
            } else {
                (c / k).sqrt().max(1e-6)
            }
        })
        .collect()
}

/// The answer, its covariance and its Bz fits.
#[allow(clippy::needless_range_loop)] // j indexes the parameters and sigma alike
#[allow(clippy::too_many_arguments)] // the solve's whole state, once
fn finish(
    fm: &ForwardModel,
    p: &Params,
    used: &[Used],
    gusts: &[Vector2<f64>],
    sigma: &[f64],
    h: &DMatrix<f64>,
    samples: &[Sample],
    opts: &Options,
) -> Result<Solution, SolveError> {
    let np = h.nrows();
    let d: Vec<f64> = (0..np).map(|i| h[(i, i)].max(1e-300).sqrt()).collect();
    let scaled = DMatrix::from_fn(np, np, |i, k| h[(i, k)] / (d[i] * d[k]));
    let eig = scaled.clone().symmetric_eigen();
    let (lo, hi) = eig
        .eigenvalues
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    let condition = if lo > 0.0 { hi / lo } else { f64::INFINITY };
    let cov = scaled
        .cholesky()
        .map(|c| {
            let inv = c.inverse();
            DMatrix::from_fn(np, np, |i, k| inv[(i, k)] / (d[i] * d[k]))
        })
        .ok_or_else(|| SolveError::Undetermined("the normal matrix is singular".into()))?;
    let n = p.whiskers;
    let mut whiskers = vec![];
    for j in 0..n {
        let b = j * PER_WHISKER;
        let a = p.response(j);
        let size = a.norm();
        let var_a: f64 = (2..6).map(|i| cov[(b + i, b + i)]).sum();
        let samples_j = used.iter().filter(|u| u.active[j]).count();
        let (bz0, z_gain) = fit_bz(fm, p, used, gusts, j);
        whiskers.push(WhiskerReport {
            id: fm.geometry().id(j),
            fit: WhiskerFit {
                offset: p.offset(j),
                response: a,
                speed_scale: p.scale(j),
                bz0,
                z_gain,
                heading: p.heading(j),
            },
            rms_mt: sigma[j],
            rms_rel: sigma[j] / (size / std::f64::consts::SQRT_2).max(1e-12),
            response_sigma_rel: var_a.max(0.0).sqrt() / size.max(1e-12),
            speed_scale_sigma: cov[(b + 6, b + 6)].max(0.0).sqrt(),
            offset_sigma_mt: cov[(b, b)].max(cov[(b + 1, b + 1)]).max(0.0).sqrt(),
            samples: samples_j,
        });
    }
    let n_windows = (np - n * PER_WHISKER) / 2;
    let winds = (0..n_windows)
        .map(|w| {
            let i = p.wind_index(w);
            let members: Vec<&Used> = used.iter().filter(|u| u.window == w).collect();
            WindFit {
                from_us: members.first().map(|u| u.sample.time_us).unwrap_or(0),
                wind_ne: p.wind(w),
                sigma_ne: Vector2::new(cov[(i, i)].max(0.0).sqrt(), cov[(i + 1, i + 1)].max(0.0).sqrt()),
                samples: members.iter().filter(|u| u.active.iter().any(|&a| a)).count(),
            }
        })
        .collect::<Vec<_>>();
    let windows: Vec<usize> = used.iter().map(|u| u.window).collect();
    let wind_values: Vec<Vector2<f64>> = winds.iter().map(|w| w.wind_ne).collect();
    let coverage = coverage::Coverage::of(samples, &wind_values, &windows, opts);
    let sol = Solution {
        samples_used: used.iter().filter(|u| u.active.iter().any(|&a| a)).count(),
        whiskers,
        winds,
        condition,
        coverage,
        gust_share: solver::gust_share(p, used, gusts),
    };
    sol.coverage.check()?;
    coverage::check_solution(&sol)?;
    Ok(sol)
}

/// `bz = bz0 + gz * z_of(local speed)` by least squares over the active
/// samples with a finite Bz; `gz` kept when it moves Bz by at least
/// [`crate::core::calibration::MIN_Z_MT`] at the calibration speed.
fn fit_bz(
    fm: &ForwardModel,
    p: &Params,
    used: &[Used],
    gusts: &[Vector2<f64>],
    j: usize,
) -> (f64, Option<f64>) {
    let (mut sxx, mut sx, mut sy, mut sxy, mut k) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (u, d) in used.iter().zip(gusts) {
        if !u.active[j] {
            continue;
        }
        let raw = u.sample.raw[j].expect("active has a reading");
        if !raw[2].is_finite() {
            continue;
        }
        let r = u.sample.airflow(&p.wind(u.window)) + d;
        let z = fm.z_of(local_speed(fm, j, &r));
        sxx += z * z;
        sx += z;
        sy += raw[2];
        sxy += z * raw[2];
        k += 1.0;
    }
    if k < 20.0 {
        return (f64::NAN, None);
    }
    let det = k * sxx - sx * sx;
    if det.abs() < 1e-12 * k * k {
        return (sy / k, None);
    }
    let gz = (k * sxy - sx * sy) / det;
    let bz0 = (sy - gz * sx) / k;
    (
        bz0,
        (gz.abs() >= crate::core::calibration::MIN_Z_MT).then_some(gz),
    )
}
