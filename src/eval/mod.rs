//! `flowshadow eval`: the paper's experiments, reproduced on the simulator.
//!
//! 1. **Sensor characterisation**: two whiskers far apart (each alone), one
//!    flow at 6.5 m/s through 0-350 deg in 10 deg steps, two trials of 50
//!    samples per heading. The RMSE is over every filtered sample's `theta`
//!    (paper: 5.22 deg); the RMSE of the trial means is printed too.
//! 2. **Occlusion**: a pair at 35 mm (the paper's wind tunnel) and 30 mm (its
//!    fan), flow at 6.5 m/s over -30..30 deg in 5 deg steps, repeated with the
//!    roles of the whiskers swapped; `|B_down| / |B_up|` (means over the
//!    trial) against the paper's `%occ`, with a least-squares line
//!    (paper: slope 0.8).
//! 3. **Spacing**: pairs at 30..50 mm, fully occluded, 6.5 m/s.
//! 4. **Table I**: the 2x2 under all combinations of phi1 in {0, 15},
//!    alpha in {+-45, +-90, +-135}, v1 in {5.2, 6.5}, v2 in {7.3, 8.3};
//!    N trials of 50 samples each; Method 1 (phi1 and v1 known) and Method 2
//!    (blind, its labels as they come). RMSE per |alpha| and v1/v2, grouped
//!    to the paper's ratios 0.6, 0.7, 0.9 by nearest (6.5/8.3 = 0.78 falls in
//!    0.7).
//!
//! Every trial starts settled and fills the moving-average window (4
//! frames) before its 50 scored samples. Each experiment has its own
//! simulated array (its own whiskers), calibrated as the paper does.

use crate::angle::{diff_deg, heading_deg};
use crate::calibration::Calibration;
use crate::config::Config;
use crate::estimator::fit::fisher;
use crate::estimator::{
    Estimate, Estimator, Fit, FitKind, Flow1, ForwardModel, Method1, Method2, ModelParams, Reading,
    SpeedPoint, WakePoint,
};
use crate::geometry::Geometry;
use crate::pipeline::{Frame, Front, Pipeline};
use crate::rng::Rng;
use crate::scenario::{
    pair_geometry, sensor_geometry, spacing_geometry, table1_cells, CALIBRATION_SAMPLES, SPACINGS,
};
use crate::shadow::pair_occlusion;
use crate::signal::MovingAverage;
use crate::sim::{ArraySim, Flow, SimParams};
use nalgebra::Vector2;
use serde::Serialize;

/// A plotted Table I estimate: (series, truth, estimate), deg.
pub type PlotPoint = (&'static str, f64, f64);

/// A whisker's position (mm) and mean calibrated vector.
pub type WhiskerVector = ((f64, f64), (f64, f64));

/// Samples scored per trial (the paper's 50).
pub const SAMPLES: usize = 50;

/// The paper's single-sensor heading RMSE, deg.
pub const PAPER_SENSOR_RMSE: f64 = 5.22;
/// The paper's occlusion slope.
pub const PAPER_SLOPE: f64 = 0.8;

/// Options.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalOptions {
    /// Trials per cell.
    pub trials: usize,
    /// Seed.
    pub seed: u64,
    /// Simulator parameters.
    pub sim: SimParams,
    /// Estimator settings (its geometry must be the 2x2).
    pub config: Config,
    /// Fit the forward model's wake to this run's occlusion and spacing
    /// runs (else use the config's `[model]`).
    pub calibrate_wake: bool,
    /// Run the geometry comparison (`--geometry`) with this many trials
    /// per cell.
    pub geometry_trials: Option<usize>,
    /// Run the fits (sections 5-8); `--paper-only` turns them off, leaving
    /// the paper's experiments and methods (sections 1-4), unchanged.
    pub fits: bool,
    /// Opt-in, temporal (`--fit2-average N`): also run fit2 with `[fit]
    /// average = N`, reported apart from Table I.
    pub fit2_average: Option<usize>,
    /// Print Table I cell by cell too (`--per-cell`).
    pub per_cell: bool,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            trials: 20,
            seed: 1,
            sim: SimParams::default(),
            config: Config::default_config(),
            calibrate_wake: true,
            geometry_trials: None,
            fits: true,
            fit2_average: None,
            per_cell: false,
        }
    }
}

/// Sensor characterisation.
#[derive(Debug, Clone, Serialize)]
pub struct SensorResult {
    /// RMSE over filtered samples, deg.
    pub rmse_deg: f64,
    /// RMSE of the trial means, deg.
    pub trial_mean_rmse_deg: f64,
    /// The paper's figure.
    pub paper_deg: f64,
    /// (true, estimated) per trial mean, whisker 1, for plots.
    #[serde(skip)]
    pub points: Vec<(f64, f64)>,
}

/// One occlusion experiment.
#[derive(Debug, Clone, Serialize)]
pub struct OcclusionResult {
    /// Pair spacing, mm.
    pub spacing_mm: f64,
    /// (%occ as a fraction, response ratio), one per heading and role.
    pub points: Vec<(f64, f64)>,
    /// Fitted slope, as in `1 - slope*occ`.
    pub slope: f64,
    /// Fitted intercept.
    pub intercept: f64,
    /// The same points as bench measurements for the wake fit.
    pub wake_points: Vec<WakePoint>,
}

/// Spacing point.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct SpacingPoint {
    /// Spacing, mm.
    pub spacing_mm: f64,
    /// Response ratio at full occlusion.
    pub ratio: f64,
}

/// One row of Table I.
#[derive(Debug, Clone, Serialize)]
pub struct Table1Row {
    /// |alpha|, deg.
    pub alpha_deg: f64,
    /// The paper's v1/v2 group.
    pub ratio: f64,
    /// Samples scored.
    pub samples: usize,
    /// Method 1 phi2 RMSE, deg.
    pub m1_phi2: f64,
    /// Method 2 phi1 RMSE, deg.
    pub m2_phi1: f64,
    /// Method 2 phi2 RMSE, deg.
    pub m2_phi2: f64,
    /// The paper's figures for the same columns (none at alpha = 45).
    pub paper: Option<[f64; 3]>,
    /// The same trials scored against the flows as they blew (see
    /// [`AsBlown`]).
    pub as_blown: AsBlown,
    /// The same trials with Method 1 and fit1 told flow 1 as it blew,
    /// scored against the set point (see [`Told`]).
    pub told: Told,
    /// The fits, same trials.
    pub fit: FitRow,
}

/// One cell of Table I before grouping (`--per-cell`): one flow 1 heading,
/// signed alpha and pair of speeds, 1/48 of the table. RMSE, deg and m/s.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct CellRow {
    /// Flow 1 heading, deg.
    pub phi1_deg: f64,
    /// Signed alpha = phi2 - phi1, deg.
    pub alpha_deg: f64,
    /// Flow 1 speed, m/s.
    pub v1_mps: f64,
    /// Flow 2 speed, m/s.
    pub v2_mps: f64,
    /// Method 1 phi2.
    pub m1_phi2: f64,
    /// Method 2 phi1 and phi2.
    pub m2: [f64; 2],
    /// fit1 phi2 and v2 (NaN without the fits).
    pub fit1: [f64; 2],
    /// fit2 phi1, phi2 and v2 (NaN without the fits).
    pub fit2: [f64; 3],
    /// Cramer-Rao bounds (1 sigma) of fit1 phi2 and of fit2 phi1, phi2.
    pub crb: [f64; 3],
    /// Estimates scored: Method 1, Method 2, fit1, fit2.
    pub n: [usize; 4],
}

/// RMSE against the flows as they actually blew over each estimate's
/// averaging window (the simulator's gusted speeds and wobbled headings,
/// window means; `ArraySim::actual_flows`), beside the set-point scoring:
/// the gusts (5 % of the speed, tau 0.5 s) and heading wobble (3 deg, tau
/// 0.3 s) are nearly constant over a 0.5 s trial, so against the set point
/// every estimate carries them. fit1 and Method 1 are still given flow 1's
/// set point. Deg and m/s.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct AsBlown {
    /// Method 1 phi2.
    pub m1_phi2: f64,
    /// Method 2 phi1.
    pub m2_phi1: f64,
    /// Method 2 phi2.
    pub m2_phi2: f64,
    /// fit1 phi2.
    pub fit1_phi2: f64,
    /// fit1 v2.
    pub fit1_v2: f64,
}

/// What the set-point scoring leaves to the estimators. `floor_*`: the
/// flows as they blew (window means, as in [`AsBlown`]) scored against the
/// set point, RMSE: an estimate of the flow at that moment carries this
/// error as well as its own, so one whose own error is independent of the
/// flow's deviation scores no better on average.
/// `m1_phi2`, `fit1_*`: Method 1 and fit1 given flow 1 as it blew instead of
/// its set point (as a flying drone's telemetry gives its own motion as it
/// moved), scored against the set point like Table I. NaN where not run.
/// Deg and m/s.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Told {
    /// phi2 as it blew against its set point.
    pub floor_phi2: f64,
    /// v2 as it blew against its set point.
    pub floor_v2: f64,
    /// Method 1 phi2, told flow 1 as it blew.
    pub m1_phi2: f64,
    /// fit1 phi2, told flow 1 as it blew.
    pub fit1_phi2: f64,
    /// fit1 v2, told flow 1 as it blew.
    pub fit1_v2: f64,
}

/// The fit columns of a Table I row (RMSE in deg and m/s).
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct FitRow {
    /// fit1 phi2 RMSE.
    pub fit1_phi2: f64,
    /// fit1 v2 RMSE.
    pub fit1_v2: f64,
    /// fit2 phi1 RMSE (labels: flow 1 the weaker).
    pub fit2_phi1: f64,
    /// fit2 phi2 RMSE.
    pub fit2_phi2: f64,
    /// fit2 v1 RMSE.
    pub fit2_v1: f64,
    /// fit2 v2 RMSE.
    pub fit2_v2: f64,
    /// Share of fit2 estimates that selected two flows.
    pub fit2_two: f64,
    /// Opt-in, temporal (`--fit2-average N`): fit2 with `[fit] average =
    /// N`, phi1 RMSE (NaN when not run).
    pub fit2a_phi1: f64,
    /// The same, phi2 RMSE.
    pub fit2a_phi2: f64,
    /// The same, v2 RMSE.
    pub fit2a_v2: f64,
    /// The same, share of two-flow estimates.
    pub fit2a_two: f64,
    /// Cramer-Rao bound of phi2 with phi1, v1 known (fit1's setting), deg.
    pub crb1_phi2: f64,
    /// Cramer-Rao bound of v2 in fit1's setting, m/s.
    pub crb1_v2: f64,
    /// Cramer-Rao bound of phi1, blind (fit2's setting), deg.
    pub crb2_phi1: f64,
    /// Cramer-Rao bound of phi2, blind, deg.
    pub crb2_phi2: f64,
}

/// Coverage of the fits' 95 % intervals (|error| < 1.96 sigma) over Table I.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Coverage {
    /// fit1 phi2.
    pub fit1_phi2: f64,
    /// fit1 v2.
    pub fit1_v2: f64,
    /// fit2 phi1.
    pub fit2_phi1: f64,
    /// fit2 phi2.
    pub fit2_phi2: f64,
    /// fit2 v1.
    pub fit2_v1: f64,
    /// fit2 v2.
    pub fit2_v2: f64,
    /// Estimates counted.
    pub samples: usize,
}

/// The forward model's calibration from this run's bench data.
#[derive(Debug, Clone, Serialize)]
pub struct WakeFit {
    /// The fitted wake.
    pub fitted: ModelParams,
    /// RMS residual of the fit (ratio units).
    pub rms: f64,
    /// Points used.
    pub points: usize,
    /// The wake the fits ran with.
    pub used: ModelParams,
    /// The speed sweep the compression was fitted to.
    pub sweep: Vec<SpeedPoint>,
}

/// Mean cost of one estimate, microseconds (wall clock inside `eval`).
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Cost {
    /// Method 1.
    pub method1_us: f64,
    /// Method 2.
    pub method2_us: f64,
    /// fit1.
    pub fit1_us: f64,
    /// fit2 (both models and the selection).
    pub fit2_us: f64,
}

/// One geometry at one |alpha| in the comparison.
#[derive(Debug, Clone, Serialize)]
pub struct GeometryCell {
    /// |alpha|, deg.
    pub alpha_deg: f64,
    /// Method 1 phi2 RMSE.
    pub m1_phi2: f64,
    /// Method 2 phi1, phi2 RMSE.
    pub m2: (f64, f64),
    /// fit1 phi2 RMSE.
    pub fit1_phi2: f64,
    /// fit2 phi1, phi2 RMSE.
    pub fit2: (f64, f64),
    /// Share of fit2 estimates with two flows.
    pub fit2_two: f64,
    /// fit2 v2 RMSE.
    pub fit2_v2: f64,
}

/// One geometry in the comparison.
#[derive(Debug, Clone, Serialize)]
pub struct GeometryResult {
    /// Name.
    pub name: String,
    /// Whiskers.
    pub whiskers: usize,
    /// Per |alpha|.
    pub cells: Vec<GeometryCell>,
    /// Smallest |alpha| from which on fit2 resolves every larger one.
    pub smallest_alpha_deg: Option<f64>,
}

/// Everything `eval` measured.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// Whether the fits ran.
    pub fits: bool,
    /// `--fit2-average N`: the opt-in temporal fit2 ran with this N.
    pub fit2_average: Option<usize>,
    /// Seed.
    pub seed: u64,
    /// Trials per cell.
    pub trials: usize,
    /// Sensor characterisation.
    pub sensor: SensorResult,
    /// Occlusion at 35 mm (wind tunnel) and 30 mm (fan).
    pub occlusion: Vec<OcclusionResult>,
    /// Spacing.
    pub spacing: Vec<SpacingPoint>,
    /// Table I.
    pub table1: Vec<Table1Row>,
    /// Table I cell by cell, before grouping (printed with `--per-cell`).
    pub cells: Vec<CellRow>,
    /// Print `cells` in the text report.
    #[serde(skip)]
    pub per_cell: bool,
    /// The simulator parameters that differ from `SimParams::default()`
    /// (`[sim.params]` of `--config`): (name, value).
    pub sim_changed: Vec<(String, f64)>,
    /// The forward model's wake calibration.
    pub wake: WakeFit,
    /// Coverage of the fits' intervals, every Table I cell.
    pub coverage: Coverage,
    /// Cost per estimate.
    pub cost: Cost,
    /// The fits' turntable correction (the bench's turntable step on the
    /// Table I array): RMS over the circle per whisker, deg.
    pub turntable_rms_deg: Vec<f64>,
    /// The geometry comparison (`--geometry`).
    pub geometry: Vec<GeometryResult>,
    /// (true, estimated) headings of Table I, for plots: (method, truth, est).
    #[serde(skip)]
    pub table1_points: Vec<(&'static str, f64, f64)>,
    /// Mean calibrated vector of each 2x2 whisker, (position mm, vector),
    /// under one flow (0 deg, 6.5 m/s) and two (adds 90 deg, 8.3 m/s).
    #[serde(skip)]
    pub vectors: [Vec<WhiskerVector>; 2],
    /// Wall time, s.
    pub wall_s: f64,
}

/// The paper's Table I: (alpha, v1/v2) -> [M1 phi2, M2 phi1, M2 phi2].
pub fn paper_table1(alpha: f64, ratio: f64) -> Option<[f64; 3]> {
    let rows = [
        (90.0, 0.9, [30.5, 9.9, 22.9]),
        (90.0, 0.7, [16.0, 13.2, 23.7]),
        (90.0, 0.6, [15.4, 7.8, 7.3]),
        (135.0, 0.9, [8.9, 43.2, 26.1]),
        (135.0, 0.7, [22.1, 36.3, 24.9]),
        (135.0, 0.6, [20.2, 45.0, 16.8]),
    ];
    rows.iter().find(|r| r.0 == alpha && r.1 == ratio).map(|r| r.2)
}

/// The paper's v1/v2 group nearest to a ratio.
pub fn ratio_group(v1: f64, v2: f64) -> f64 {
    let r = v1 / v2;
    [0.6, 0.7, 0.9]
        .into_iter()
        .min_by(|a, b| (a - r).abs().total_cmp(&(b - r).abs()))
        .unwrap()
}

fn rms(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt()
}

/// A calibrated simulated array for an experiment.
fn calibrated(geometry: Geometry, params: SimParams, rng: &mut Rng) -> (ArraySim, Calibration) {
    let mut sim = ArraySim::new(geometry.clone(), params, rng.next_u64());
    let file = sim.calibrate(CALIBRATION_SAMPLES);
    let cal = Calibration::from_file(&file, &geometry).expect("simulated calibration is valid");
    (sim, cal)
}

/// Run a settled trial: fill the window, then call `score` on 50 averaged
/// calibrated vectors per whisker (geometry order).
fn trial(
    sim: &mut ArraySim,
    cal: &Calibration,
    flows: &[Flow],
    window: usize,
    mut score: impl FnMut(&[nalgebra::Vector2<f64>]),
) {
    sim.settle(flows);
    let n = sim.geometry().len();
    let mut ma = MovingAverage::new(n, window);
    let mut frame = Frame::new(n);
    let mut avg = vec![nalgebra::Vector2::zeros(); n];
    for k in 0..(window - 1 + SAMPLES) {
        sim.step_into(flows, &mut frame);
        let mut full = true;
        for (i, s) in frame.samples.iter().enumerate() {
            // A sample left out (an axis at full scale) is a gap.
            let Some(s) = s else {
                full = false;
                continue;
            };
            match ma.push(i, cal.whiskers[i].apply(s)) {
                Some(a) => avg[i] = a,
                None => full = false,
            }
        }
        if k + 1 >= window && full {
            score(&avg);
        }
    }
}

fn sensor(opts: &EvalOptions, rng: &mut Rng) -> SensorResult {
    let (mut sim, cal) = calibrated(sensor_geometry(), opts.sim, rng);
    let (mut errs, mut mean_errs, mut points) = (vec![], vec![], vec![]);
    for k in 0..36 {
        let truth = crate::angle::wrap_deg(10.0 * k as f64);
        for _ in 0..2 {
            let mut sums = [nalgebra::Vector2::zeros(); 2];
            trial(&mut sim, &cal, &[Flow::deg(truth, 6.5)], 5, |avg| {
                for (i, a) in avg.iter().enumerate() {
                    errs.push(diff_deg(heading_deg(a), truth));
                    sums[i] += a / a.norm();
                }
            });
            for (i, s) in sums.iter().enumerate() {
                let m = heading_deg(s);
                mean_errs.push(diff_deg(m, truth));
                if i == 0 {
                    points.push((truth, m));
                }
            }
        }
    }
    SensorResult {
        rmse_deg: rms(&errs),
        trial_mean_rmse_deg: rms(&mean_errs),
        paper_deg: PAPER_SENSOR_RMSE,
        points,
    }
}

/// Least-squares line `y = a + b x`; returns (a, b).
fn fit_line(points: &[(f64, f64)]) -> (f64, f64) {
    let n = points.len() as f64;
    let (sx, sy) = points.iter().fold((0.0, 0.0), |(a, b), p| (a + p.0, b + p.1));
    let (mx, my) = (sx / n, sy / n);
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let b = sxy / sxx;
    (my - b * mx, b)
}

fn occlusion(opts: &EvalOptions, rng: &mut Rng, spacing_mm: f64) -> OcclusionResult {
    let (mut sim, cal) = calibrated(pair_geometry(spacing_mm), opts.sim, rng);
    let d = sim.geometry().diameter_mm();
    let mut points = vec![];
    let mut wake_points = vec![];
    for k in -6..=6 {
        let phi = 5.0 * k as f64;
        let occ = pair_occlusion(spacing_mm, phi.to_radians(), d);
        // Whisker 1 upstream (flow toward phi), then 2 upstream (toward phi + 180).
        for (heading, up, down) in [(phi, 0, 1), (phi + 180.0, 1, 0)] {
            let (mut su, mut sd) = (0.0, 0.0);
            for _ in 0..opts.trials.max(1) {
                trial(&mut sim, &cal, &[Flow::deg(heading, 6.5)], 5, |avg| {
                    su += avg[up].norm();
                    sd += avg[down].norm();
                });
            }
            points.push((occ, sd / su));
            wake_points.push(WakePoint {
                spacing_mm,
                angle_deg: phi,
                ratio: sd / su,
            });
        }
    }
    let (a, b) = fit_line(&points);
    OcclusionResult {
        spacing_mm,
        points,
        slope: -b,
        intercept: a,
        wake_points,
    }
}

fn spacing(opts: &EvalOptions, rng: &mut Rng) -> Vec<SpacingPoint> {
    let (mut sim, cal) = calibrated(spacing_geometry(), opts.sim, rng);
    let mut sums = vec![(0.0, 0.0); SPACINGS.len()];
    for _ in 0..opts.trials.max(1) {
        trial(&mut sim, &cal, &[Flow::deg(0.0, 6.5)], 5, |avg| {
            for (k, s) in sums.iter_mut().enumerate() {
                s.0 += avg[2 * k].norm();
                s.1 += avg[2 * k + 1].norm();
            }
        });
    }
    SPACINGS
        .iter()
        .zip(sums)
        .map(|(&spacing_mm, (up, down))| SpacingPoint {
            spacing_mm,
            ratio: down / up,
        })
        .collect()
}

fn vectors(opts: &EvalOptions, rng: &mut Rng) -> [Vec<WhiskerVector>; 2] {
    let g = Geometry::default_2x2();
    let (mut sim, cal) = calibrated(g.clone(), opts.sim, rng);
    let cases = [
        vec![Flow::deg(0.0, 6.5)],
        vec![Flow::deg(0.0, 6.5), Flow::deg(90.0, 8.3)],
    ];
    cases.map(|flows| {
        let mut sums = vec![nalgebra::Vector2::zeros(); g.len()];
        trial(&mut sim, &cal, &flows, 5, |avg| {
            for (s, a) in sums.iter_mut().zip(avg) {
                *s += a / SAMPLES as f64;
            }
        });
        g.positions()
            .iter()
            .zip(sums)
            .map(|(p, v)| ((p.x, p.y), (v.x, v.y)))
            .collect()
    })
}

/// The estimators every two-flow experiment runs, side by side.
struct Engines {
    m1: Method1,
    m2: Method2,
    fit1: Fit,
    fit2: Fit,
    /// Opt-in temporal fit2 (`[fit] average`), Table I only.
    fit2_avg: Option<Fit>,
    forward: ForwardModel,
    fits: bool,
    /// The turntable correction the fits' readings get, for the report.
    turntable: Option<crate::turntable::Turntable>,
}

impl Engines {
    fn new(config: &Config, cal: &Calibration, wake: ModelParams) -> Self {
        let mut model = Pipeline::model(config, cal);
        model.wake = wake;
        let forward = ForwardModel::new(model.geometry.clone(), wake, model.speed_law);
        let opts = config.file.estimator.options();
        Self {
            m1: Method1::new(model.clone(), opts),
            m2: Method2::new(model.clone(), opts),
            fit1: Fit::with_forward(FitKind::One, forward.clone(), model.fit),
            fit2: Fit::with_forward(FitKind::Two, forward.clone(), model.fit),
            fit2_avg: None,
            forward,
            fits: true,
            turntable: None,
        }
    }

    /// The fits correct their readings by `t`.
    fn set_turntable(&mut self, t: crate::turntable::Turntable) {
        self.fit1.set_turntable(Some(t.clone()));
        self.fit2.set_turntable(Some(t.clone()));
        if let Some(f) = self.fit2_avg.as_mut() {
            f.set_turntable(Some(t.clone()));
        }
        self.turntable = Some(t);
    }
}

/// Errors collected over one group of cells.
#[derive(Debug, Default, Clone)]
struct Acc {
    m1_phi2: Vec<f64>,
    m2_phi1: Vec<f64>,
    m2_phi2: Vec<f64>,
    f1_phi2: Vec<f64>,
    f1_v2: Vec<f64>,
    f2_phi1: Vec<f64>,
    f2_phi2: Vec<f64>,
    f2_v1: Vec<f64>,
    f2_v2: Vec<f64>,
    f2_two: usize,
    /// Opt-in fit2 with `[fit] average`: phi1, phi2, v2 errors, two-flow count.
    f2a: [Vec<f64>; 3],
    f2a_two: usize,
    /// Errors against the flows as they blew: M1 phi2, M2 phi1, M2 phi2,
    /// fit1 phi2, fit1 v2.
    blown: [Vec<f64>; 5],
    /// [`Told`]'s errors: phi2 and v2 as they blew, Method 1 phi2, fit1
    /// phi2 and v2 told flow 1 as it blew (all against the set point).
    told: [Vec<f64>; 5],
    /// Per cell: CRB variances of fit1 phi2 (deg^2), fit1 v2, fit2 phi1, fit2 phi2.
    crb: Vec<[f64; 4]>,
    /// Coverage hits and counts: fit1 phi2, v2, fit2 phi1, phi2, v1, v2.
    hits: [usize; 6],
    counted: [usize; 6],
}

/// Time spent per estimator, ns, and calls.
#[derive(Debug, Default, Clone, Copy)]
struct CostAcc {
    ns: [u128; 4],
    calls: [u64; 4],
}

impl CostAcc {
    fn time<T>(&mut self, k: usize, f: impl FnOnce() -> T) -> T {
        let t = std::time::Instant::now();
        let out = f();
        self.ns[k] += t.elapsed().as_nanos();
        self.calls[k] += 1;
        out
    }
    fn us(&self, k: usize) -> f64 {
        if self.calls[k] == 0 {
            return f64::NAN;
        }
        self.ns[k] as f64 / self.calls[k] as f64 / 1000.0
    }
}

/// The truth of one two-flow cell: degrees and m/s.
#[derive(Debug, Clone, Copy)]
struct Cell {
    phi1: f64,
    phi2: f64,
    v1: f64,
    v2: f64,
}

/// Count one estimate toward coverage: a hit when the error is inside
/// the 95 % interval. A sigma that is not finite says nothing and is not a
/// hit.
fn cover(acc: &mut Acc, k: usize, err: f64, sigma: f64) {
    acc.counted[k] += 1;
    if sigma.is_finite() && err.abs() < 1.96 * sigma {
        acc.hits[k] += 1;
    }
}

/// Samples per turntable step (5 s at 100 Hz).
const TURNTABLE_SAMPLES: usize = 500;

/// The bench's turntable step on this very array, as `flowshadow calibrate
/// --turntable` does it: a copy of `array` with its own noise (`seed`) in
/// one 6.5 m/s flow turned through 360 deg in 5 deg steps.
fn turntable_sweep(
    array: &ArraySim,
    seed: u64,
    cal: &Calibration,
    window: usize,
) -> crate::turntable::Turntable {
    let mut sim = array.clone();
    sim.reseed(seed);
    let n = sim.geometry().len();
    let mut steps = vec![];
    let mut frame = Frame::new(n);
    for k in 0..72 {
        let h = crate::angle::wrap_deg(5.0 * k as f64);
        let flows = [Flow::deg(h, 6.5)];
        sim.settle(&flows);
        let mut front = Front::new(cal.clone(), window);
        let mut sum = vec![Vector2::zeros(); n];
        for _ in 0..TURNTABLE_SAMPLES {
            sim.step_into(&flows, &mut frame);
            if let Some(rs) = front.push(&frame) {
                for r in rs {
                    sum[r.index] += r.b;
                }
            }
        }
        for (i, s) in sum.iter().enumerate() {
            steps.push(crate::turntable::Step {
                index: i,
                heading_rad: h.to_radians(),
                mean: *s / TURNTABLE_SAMPLES as f64,
            });
        }
    }
    crate::turntable::Turntable::fit(&steps, n)
}

/// Run `trials` settled trials of one cell, scoring every `stride`-th
/// sample with every estimator; `crb` also measures the readings' noise
/// covariance and the Cramer-Rao bounds.
#[allow(clippy::too_many_arguments)]
fn run_cell(
    sim: &mut ArraySim,
    cal: &Calibration,
    window: usize,
    eng: &mut Engines,
    cell: Cell,
    trials: usize,
    stride: usize,
    crb: bool,
    acc: &mut Acc,
    cost: &mut CostAcc,
    mut points: Option<&mut Vec<(&'static str, f64, f64)>>,
) {
    let flows = [Flow::deg(cell.phi1, cell.v1), Flow::deg(cell.phi2, cell.v2)];
    let hint = Some(Flow1 {
        phi1_rad: cell.phi1.to_radians(),
        v1_mps: Some(cell.v1),
    });
    let n = sim.geometry().len();
    let mut frame = Frame::new(n);
    let mut obs: Vec<Vec<f64>> = vec![];
    let mut blew: Vec<Vec<Flow>> = Vec::with_capacity(window - 1 + SAMPLES);
    for _ in 0..trials.max(1) {
        sim.settle(&flows);
        if let Some(f) = eng.fit2_avg.as_mut() {
            f.reset();
        }
        let mut front = Front::new(cal.clone(), window);
        blew.clear();
        for k in 0..(window - 1 + SAMPLES) {
            sim.step_into(&flows, &mut frame);
            blew.push(sim.actual_flows(&flows));
            let Some(rs) = front.push(&frame) else { continue };
            if k + 1 < window || (k + 1 - window) % stride != 0 || rs.len() < n {
                continue;
            }
            let rs: Vec<Reading> = rs.to_vec();
            let was = window_flows(&blew[blew.len().saturating_sub(window)..]);
            if crb {
                obs.push(rs.iter().flat_map(|r| [r.b.x, r.b.y]).collect());
            }
            if let Ok(e) = cost.time(0, || eng.m1.estimate(&rs, hint)) {
                let p2 = e.phi2_deg.expect("method1 gives phi2");
                acc.m1_phi2.push(diff_deg(p2, cell.phi2));
                acc.blown[0].push(diff_deg(p2, was.phi2));
                if let Some(p) = points.as_deref_mut() {
                    p.push(("method1 phi2", cell.phi2, p2));
                }
            }
            if let Ok(e) = cost.time(1, || eng.m2.estimate(&rs, None)) {
                let (p1, p2) = (e.phi1_deg.expect("phi1"), e.phi2_deg.expect("phi2"));
                acc.m2_phi1.push(diff_deg(p1, cell.phi1));
                acc.m2_phi2.push(diff_deg(p2, cell.phi2));
                acc.blown[1].push(diff_deg(p1, was.phi1));
                acc.blown[2].push(diff_deg(p2, was.phi2));
                if let Some(p) = points.as_deref_mut() {
                    p.push(("method2 phi1", cell.phi1, p1));
                    p.push(("method2 phi2", cell.phi2, p2));
                }
            }
            let told = Some(Flow1 {
                phi1_rad: was.phi1.to_radians(),
                v1_mps: Some(was.v1),
            });
            if crb {
                acc.told[0].push(diff_deg(was.phi2, cell.phi2));
                acc.told[1].push(was.v2 - cell.v2);
                if let Some(p2) = eng.m1.estimate(&rs, told).ok().and_then(|e| e.phi2_deg) {
                    acc.told[2].push(diff_deg(p2, cell.phi2));
                }
            }
            if !eng.fits {
                continue;
            }
            if crb {
                if let Ok(e) = eng.fit1.estimate(&rs, told) {
                    if let (Some(p2), Some(v2)) = (e.phi2_deg, e.v2_mps) {
                        acc.told[3].push(diff_deg(p2, cell.phi2));
                        acc.told[4].push(v2 - cell.v2);
                    }
                }
            }
            if let Ok(e) = cost.time(2, || eng.fit1.estimate(&rs, hint)) {
                score_fit1(acc, &e, cell);
                if let (Some(p2), Some(v2)) = (e.phi2_deg, e.v2_mps) {
                    acc.blown[3].push(diff_deg(p2, was.phi2));
                    acc.blown[4].push(v2 - was.v2);
                }
                if let Some(p) = points.as_deref_mut() {
                    p.push(("fit1 phi2", cell.phi2, e.phi2_deg.unwrap_or(f64::NAN)));
                }
            }
            if let Ok(e) = cost.time(3, || eng.fit2.estimate(&rs, None)) {
                let (p1, p2) = score_fit2(acc, &e, cell);
                if let Some(p) = points.as_deref_mut() {
                    p.push(("fit2 phi1", cell.phi1, p1));
                    p.push(("fit2 phi2", cell.phi2, p2));
                }
            }
            if let Some(Ok(e)) = eng.fit2_avg.as_mut().map(|f| f.estimate(&rs, None)) {
                let mut a = Acc::default();
                score_fit2(&mut a, &e, cell);
                acc.f2a[0].extend(a.f2_phi1);
                acc.f2a[1].extend(a.f2_phi2);
                acc.f2a[2].extend(a.f2_v2);
                acc.f2a_two += a.f2_two;
            }
        }
    }
    if crb && eng.fits {
        acc.crb.push(cramer_rao(&eng.forward, cell, &obs));
    }
}

/// The flows as they blew over an averaging window (one entry per frame of
/// the window, flow 1 then flow 2): circular mean heading (deg) and mean
/// speed of each.
fn window_flows(frames: &[Vec<Flow>]) -> Cell {
    let mean = |f: usize| {
        let (mut u, mut v) = (nalgebra::Vector2::zeros(), 0.0);
        for fl in frames {
            u += crate::angle::unit(fl[f].heading_rad);
            v += fl[f].speed_mps;
        }
        (heading_deg(&u), v / frames.len().max(1) as f64)
    };
    let ((phi1, v1), (phi2, v2)) = (mean(0), mean(1));
    Cell { phi1, phi2, v1, v2 }
}

fn score_fit1(acc: &mut Acc, e: &Estimate, cell: Cell) {
    let (Some(p2), Some(v2), Some(u)) = (e.phi2_deg, e.v2_mps, e.uncertainty) else {
        return;
    };
    let (ep, ev) = (diff_deg(p2, cell.phi2), v2 - cell.v2);
    acc.f1_phi2.push(ep);
    acc.f1_v2.push(ev);
    cover(acc, 0, ep, u.sigma_phi2_deg());
    cover(acc, 1, ev, u.sigma_v2_mps());
}

/// Score fit2 with its own labels (flow 1 the weaker). One flow selected:
/// both headings are that flow's, v2 its speed and v1 zero.
fn score_fit2(acc: &mut Acc, e: &Estimate, cell: Cell) -> (f64, f64) {
    let (Some(p1), Some(v1), Some(u)) = (e.phi1_deg, e.v1_mps, e.uncertainty) else {
        return (f64::NAN, f64::NAN);
    };
    let (p2, v2, v1) = match (e.phi2_deg, e.v2_mps) {
        (Some(p2), Some(v2)) => (p2, v2, v1),
        _ => (p1, v1, 0.0),
    };
    let errs = [
        diff_deg(p1, cell.phi1),
        diff_deg(p2, cell.phi2),
        v1 - cell.v1,
        v2 - cell.v2,
    ];
    acc.f2_phi1.push(errs[0]);
    acc.f2_phi2.push(errs[1]);
    acc.f2_v1.push(errs[2]);
    acc.f2_v2.push(errs[3]);
    if u.flows == 2 {
        acc.f2_two += 1;
        let sig = [
            u.sigma_phi1_deg(),
            u.sigma_phi2_deg(),
            u.sigma_v1_mps(),
            u.sigma_v2_mps(),
        ];
        for k in 0..4 {
            cover(acc, 2 + k, errs[k], sig[k]);
        }
    }
    (p1, p2)
}

/// Cramer-Rao bounds at a cell: the Fisher information of the forward model
/// at the true flows under the noise covariance measured from the
/// readings (calibrated units, every sample of every trial about their
/// mean: it holds the Hall noise, the turbulence, and the gusts and heading
/// wobble of each flow as they move the whole array).
/// Returns variances: fit1's phi2 (deg^2) and v2, fit2's phi1 and phi2.
fn cramer_rao(model: &ForwardModel, cell: Cell, obs: &[Vec<f64>]) -> [f64; 4] {
    let nan = [f64::NAN; 4];
    let m = match obs.first() {
        Some(o) => o.len(),
        None => return nan,
    };
    if obs.len() <= m {
        return nan;
    }
    let mut mean = nalgebra::DVector::zeros(m);
    for o in obs {
        mean += nalgebra::DVector::from_column_slice(o);
    }
    mean /= obs.len() as f64;
    let mut cov = nalgebra::DMatrix::zeros(m, m);
    for o in obs {
        let d = nalgebra::DVector::from_column_slice(o) - &mean;
        cov += &d * d.transpose();
    }
    cov /= (obs.len() - 1) as f64;
    let flows = [
        (cell.phi1.to_radians(), cell.v1),
        (cell.phi2.to_radians(), cell.v2),
    ];
    let d2 = (180.0 / std::f64::consts::PI).powi(2);
    let mut out = nan;
    if let Some(inv) = fisher(model, &flows, &[false, true], &cov).and_then(|i| i.try_inverse()) {
        out[0] = inv[(0, 0)] * d2;
        out[1] = inv[(1, 1)];
    }
    if let Some(inv) = fisher(model, &flows, &[true, true], &cov).and_then(|i| i.try_inverse()) {
        out[2] = inv[(0, 0)] * d2;
        out[3] = inv[(2, 2)] * d2;
    }
    out
}

fn root_mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    (v.iter().sum::<f64>() / v.len() as f64).sqrt()
}

/// What [`table1`] measured.
struct Table1Out {
    rows: Vec<Table1Row>,
    points: Vec<PlotPoint>,
    cells: Vec<CellRow>,
    coverage: Coverage,
    cost: Cost,
    turntable_rms_deg: Vec<f64>,
}

/// Table I with every method, grouped and cell by cell.
fn table1(opts: &EvalOptions, rng: &mut Rng, wake: ModelParams) -> Table1Out {
    let config = &opts.config;
    let (mut sim, cal) = calibrated(config.geometry.clone(), opts.sim, rng);
    let window = config.file.signal.window;
    let mut eng = Engines::new(config, &cal, wake);
    eng.fits = opts.fits;
    if opts.fits {
        eng.set_turntable(turntable_sweep(&sim, rng.next_u64(), &cal, window));
    }
    if let Some(n) = opts.fit2_average.filter(|_| opts.fits) {
        let mut avg = eng.fit2.options().to_owned();
        avg.average = n;
        let mut f = Fit::with_forward(FitKind::Two, eng.forward.clone(), avg);
        f.set_turntable(eng.turntable.clone());
        eng.fit2_avg = Some(f);
    }
    let mut groups: Vec<((f64, f64), Acc)> = vec![];
    let mut points = vec![];
    let mut cells = vec![];
    let mut cost = CostAcc::default();
    for (phi1, alpha, v1, v2) in table1_cells() {
        let phi2 = crate::angle::wrap_deg(phi1 + alpha);
        let key = (alpha.abs(), ratio_group(v1, v2));
        let idx = match groups.iter().position(|g| g.0 == key) {
            Some(i) => i,
            None => {
                groups.push((key, Acc::default()));
                groups.len() - 1
            }
        };
        let cell = Cell { phi1, phi2, v1, v2 };
        let a = &groups[idx].1;
        let n0 = [
            a.m1_phi2.len(),
            a.m2_phi1.len(),
            a.f1_phi2.len(),
            a.f2_phi1.len(),
            a.crb.len(),
        ];
        run_cell(
            &mut sim,
            &cal,
            window,
            &mut eng,
            cell,
            opts.trials,
            1,
            true,
            &mut groups[idx].1,
            &mut cost,
            Some(&mut points),
        );
        let a = &groups[idx].1;
        let c = a.crb.get(n0[4]).copied().unwrap_or([f64::NAN; 4]);
        cells.push(CellRow {
            phi1_deg: phi1,
            alpha_deg: alpha,
            v1_mps: v1,
            v2_mps: v2,
            m1_phi2: rms(&a.m1_phi2[n0[0]..]),
            m2: [rms(&a.m2_phi1[n0[1]..]), rms(&a.m2_phi2[n0[1]..])],
            fit1: [rms(&a.f1_phi2[n0[2]..]), rms(&a.f1_v2[n0[2]..])],
            fit2: [
                rms(&a.f2_phi1[n0[3]..]),
                rms(&a.f2_phi2[n0[3]..]),
                rms(&a.f2_v2[n0[3]..]),
            ],
            crb: [c[0].sqrt(), c[2].sqrt(), c[3].sqrt()],
            n: [
                a.m1_phi2.len() - n0[0],
                a.m2_phi1.len() - n0[1],
                a.f1_phi2.len() - n0[2],
                a.f2_phi1.len() - n0[3],
            ],
        });
    }
    groups.sort_by(|a, b| a.0 .0.total_cmp(&b.0 .0).then(b.0 .1.total_cmp(&a.0 .1)));
    let mut all = Acc::default();
    for (_, a) in &groups {
        for k in 0..6 {
            all.hits[k] += a.hits[k];
            all.counted[k] += a.counted[k];
        }
    }
    let frac = |k: usize| all.hits[k] as f64 / all.counted[k].max(1) as f64;
    let coverage = Coverage {
        fit1_phi2: frac(0),
        fit1_v2: frac(1),
        fit2_phi1: frac(2),
        fit2_phi2: frac(3),
        fit2_v1: frac(4),
        fit2_v2: frac(5),
        samples: all.counted[0],
    };
    let rows = groups
        .into_iter()
        .map(|((alpha, ratio), e)| {
            let crb = |k: usize| root_mean(&e.crb.iter().map(|c| c[k]).collect::<Vec<_>>());
            Table1Row {
                alpha_deg: alpha,
                ratio,
                samples: e.m1_phi2.len(),
                m1_phi2: rms(&e.m1_phi2),
                m2_phi1: rms(&e.m2_phi1),
                m2_phi2: rms(&e.m2_phi2),
                paper: paper_table1(alpha, ratio),
                as_blown: AsBlown {
                    m1_phi2: rms(&e.blown[0]),
                    m2_phi1: rms(&e.blown[1]),
                    m2_phi2: rms(&e.blown[2]),
                    fit1_phi2: rms(&e.blown[3]),
                    fit1_v2: rms(&e.blown[4]),
                },
                told: Told {
                    floor_phi2: rms(&e.told[0]),
                    floor_v2: rms(&e.told[1]),
                    m1_phi2: rms(&e.told[2]),
                    fit1_phi2: rms(&e.told[3]),
                    fit1_v2: rms(&e.told[4]),
                },
                fit: FitRow {
                    fit1_phi2: rms(&e.f1_phi2),
                    fit1_v2: rms(&e.f1_v2),
                    fit2_phi1: rms(&e.f2_phi1),
                    fit2_phi2: rms(&e.f2_phi2),
                    fit2_v1: rms(&e.f2_v1),
                    fit2_v2: rms(&e.f2_v2),
                    fit2_two: e.f2_two as f64 / e.f2_phi1.len().max(1) as f64,
                    fit2a_phi1: rms(&e.f2a[0]),
                    fit2a_phi2: rms(&e.f2a[1]),
                    fit2a_v2: rms(&e.f2a[2]),
                    fit2a_two: e.f2a_two as f64 / e.f2a[0].len().max(1) as f64,
                    crb1_phi2: crb(0),
                    crb1_v2: crb(1),
                    crb2_phi1: crb(2),
                    crb2_phi2: crb(3),
                },
            }
        })
        .collect();
    let c = Cost {
        method1_us: cost.us(0),
        method2_us: cost.us(1),
        fit1_us: cost.us(2),
        fit2_us: cost.us(3),
    };
    let tt = eng.turntable.as_ref().map(|t| t.rms_deg()).unwrap_or_default();
    Table1Out {
        rows,
        points,
        cells,
        coverage,
        cost: c,
        turntable_rms_deg: tt,
    }
}

/// The |alpha| values of the geometry comparison, deg.
pub const GEOMETRY_ALPHAS: [f64; 8] = [10.0, 15.0, 20.0, 30.0, 45.0, 60.0, 90.0, 135.0];

/// "Resolvable": fit2's RMSE of both headings under this, deg.
pub const RESOLVED_DEG: f64 = 10.0;

/// The arrays compared by `--geometry`.
pub fn compared_geometries() -> Vec<(String, Geometry)> {
    vec![
        ("2x2".into(), Geometry::default_2x2()),
        ("3x3".into(), Geometry::grid(3, 3, 35.0, 15.0).expect("valid")),
        ("hex7".into(), Geometry::hex7(35.0, 15.0).expect("valid")),
    ]
}

/// Compare arrays on the same flows: phi1 in {0, 15}, +-alpha for every
/// [`GEOMETRY_ALPHAS`], (v1, v2) in {(5.2, 8.3), (6.5, 7.3)}; every 5th
/// sample scored (non-overlapping filter windows).
fn geometry(opts: &EvalOptions, rng: &mut Rng, wake: ModelParams, trials: usize) -> Vec<GeometryResult> {
    let mut out = vec![];
    for (name, g) in compared_geometries() {
        let mut config = opts.config.clone();
        config.geometry = g.clone();
        let (mut sim, cal) = calibrated(g.clone(), opts.sim, rng);
        let window = config.file.signal.window;
        let mut eng = Engines::new(&config, &cal, wake);
        eng.set_turntable(turntable_sweep(&sim, rng.next_u64(), &cal, window));
        let mut cost = CostAcc::default();
        let mut cells = vec![];
        for alpha in GEOMETRY_ALPHAS {
            let mut acc = Acc::default();
            for phi1 in [0.0, 15.0] {
                for sign in [1.0, -1.0] {
                    for (v1, v2) in [(5.2, 8.3), (6.5, 7.3)] {
                        let phi2 = crate::angle::wrap_deg(phi1 + sign * alpha);
                        let cell = Cell { phi1, phi2, v1, v2 };
                        run_cell(
                            &mut sim, &cal, window, &mut eng, cell, trials, 5, false, &mut acc, &mut cost,
                            None,
                        );
                    }
                }
            }
            cells.push(GeometryCell {
                alpha_deg: alpha,
                m1_phi2: rms(&acc.m1_phi2),
                m2: (rms(&acc.m2_phi1), rms(&acc.m2_phi2)),
                fit1_phi2: rms(&acc.f1_phi2),
                fit2: (rms(&acc.f2_phi1), rms(&acc.f2_phi2)),
                fit2_two: acc.f2_two as f64 / acc.f2_phi1.len().max(1) as f64,
                fit2_v2: rms(&acc.f2_v2),
            });
        }
        let ok = |c: &GeometryCell| c.fit2.0 < RESOLVED_DEG && c.fit2.1 < RESOLVED_DEG;
        let mut smallest = None;
        for c in cells.iter().rev() {
            if ok(c) {
                smallest = Some(c.alpha_deg);
            } else {
                break;
            }
        }
        out.push(GeometryResult {
            name,
            whiskers: g.len(),
            cells,
            smallest_alpha_deg: smallest,
        });
    }
    out
}

/// Run every experiment.
pub fn run(opts: &EvalOptions) -> EvalReport {
    let start = std::time::Instant::now();
    let mut rng = Rng::new(opts.seed);
    let mut r1 = rng.fork(1);
    let mut r2 = rng.fork(2);
    let mut r3 = rng.fork(3);
    let mut r4 = rng.fork(4);
    let sensor = sensor(opts, &mut r1);
    let occlusion = vec![occlusion(opts, &mut r2, 35.0), occlusion(opts, &mut r2, 30.0)];
    let spacing = spacing(opts, &mut r3);
    let sweep = sweep(opts, &mut rng.fork(7));
    let wake = calibrate_wake(opts, &occlusion, &spacing, &sweep);
    let t1 = table1(opts, &mut r4, wake.used);
    let vectors = vectors(opts, &mut rng.fork(5));
    let geometry = match opts.geometry_trials {
        Some(t) => geometry(opts, &mut rng.fork(6), wake.used, t),
        None => vec![],
    };
    EvalReport {
        fits: opts.fits,
        fit2_average: opts.fit2_average.filter(|_| opts.fits),
        seed: opts.seed,
        trials: opts.trials,
        sensor,
        occlusion,
        spacing,
        table1: t1.rows,
        cells: t1.cells,
        per_cell: opts.per_cell,
        sim_changed: sim_changed(&opts.sim),
        wake,
        coverage: t1.coverage,
        cost: t1.cost,
        turntable_rms_deg: t1.turntable_rms_deg,
        geometry,
        table1_points: t1.points,
        vectors,
        wall_s: start.elapsed().as_secs_f64(),
    }
}

/// The simulator parameters of `p` that differ from the defaults, by name.
pub fn sim_changed(p: &SimParams) -> Vec<(String, f64)> {
    let (Ok(serde_json::Value::Object(a)), Ok(serde_json::Value::Object(b))) = (
        serde_json::to_value(p),
        serde_json::to_value(SimParams::default()),
    ) else {
        return vec![];
    };
    a.iter()
        .filter(|(k, v)| b.get(*k) != Some(*v))
        .filter_map(|(k, v)| Some((k.clone(), v.as_f64()?)))
        .collect()
}

/// The bench points of the occlusion and spacing runs.
pub fn wake_points(occlusion: &[OcclusionResult], spacing: &[SpacingPoint]) -> Vec<WakePoint> {
    let mut pts: Vec<WakePoint> = occlusion.iter().flat_map(|o| o.wake_points.clone()).collect();
    pts.extend(spacing.iter().map(|p| WakePoint {
        spacing_mm: p.spacing_mm,
        angle_deg: 0.0,
        ratio: p.ratio,
    }));
    pts
}

/// Speed of the occlusion and spacing runs, m/s (the paper's 6.5).
pub const BENCH_SPEED: f64 = 6.5;

/// Speeds of the speed sweep, m/s.
pub const SWEEP_SPEEDS: [f64; 7] = [2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0];

/// The speed sweep: one whisker alone (the sensor geometry), flow toward
/// 0 deg at each of [`SWEEP_SPEEDS`], mean calibrated magnitude, as a wind
/// tunnel with an anemometer measures it.
fn sweep(opts: &EvalOptions, rng: &mut Rng) -> Vec<SpeedPoint> {
    let (mut sim, cal) = calibrated(sensor_geometry(), opts.sim, rng);
    SWEEP_SPEEDS
        .iter()
        .map(|&v| {
            let (mut sum, mut n) = (0.0, 0.0);
            for _ in 0..opts.trials.max(1) {
                trial(&mut sim, &cal, &[Flow::deg(0.0, v)], 5, |avg| {
                    sum += avg[0].norm() + avg[1].norm();
                    n += 2.0;
                });
            }
            SpeedPoint {
                speed_mps: v,
                magnitude: sum / n,
            }
        })
        .collect()
}

fn calibrate_wake(
    opts: &EvalOptions,
    occlusion: &[OcclusionResult],
    spacing: &[SpacingPoint],
    sweep: &[SpeedPoint],
) -> WakeFit {
    let pts = wake_points(occlusion, spacing);
    let d = opts.config.geometry.diameter_mm();
    let law = crate::signal::SpeedLaw {
        exponent: opts.config.file.signal.speed_exponent,
        speed_mps: opts.sim.calibration_speed_mps,
    };
    let base = opts.config.file.model;
    let with_c = ModelParams {
        compression: base.calibrate_compression(sweep, &law),
        ..base
    };
    let fitted = with_c
        .calibrate_from(&pts, d, &law, BENCH_SPEED)
        .unwrap_or(with_c);
    let rms = (pts
        .iter()
        .map(|p| (fitted.pair_ratio(p.spacing_mm, p.angle_deg, d, &law, BENCH_SPEED) - p.ratio).powi(2))
        .sum::<f64>()
        / pts.len().max(1) as f64)
        .sqrt();
    WakeFit {
        fitted,
        rms,
        points: pts.len(),
        used: if opts.calibrate_wake { fitted } else { base },
        sweep: sweep.to_vec(),
    }
}

fn paper_cell(p: Option<[f64; 3]>, k: usize) -> String {
    p.map(|v| format!("{:5.1}", v[k]))
        .unwrap_or_else(|| "    -".into())
}

fn ratio(a: f64, b: f64) -> String {
    if b > 0.0 && a.is_finite() {
        format!("{:4.2}", a / b)
    } else {
        "   -".into()
    }
}

/// Table I cell by cell (`--per-cell`).
fn cells_text(r: &EvalReport) -> String {
    let mut s = String::from(
        "4a. Table I cell by cell (heading RMSE deg, v2 RMSE m/s; CRB 1 sigma; fit columns - with --paper-only)\n   \
         phi1  alpha   v1   v2 | M1 phi2 fit1 phi2  CRB fit1 v2 |  M2 phi1  M2 phi2 | fit2 phi1 fit2 phi2  CRB1  CRB2 fit2 v2\n",
    );
    let f = |v: f64, w: usize, p: usize| {
        if v.is_finite() {
            format!("{v:w$.p$}")
        } else {
            format!("{:>w$}", "-")
        }
    };
    for c in &r.cells {
        s += &format!(
            "   {:4.0} {:6.0} {:4.1} {:4.1} | {} {} {} {} | {} {} | {} {} {} {} {}\n",
            c.phi1_deg,
            c.alpha_deg,
            c.v1_mps,
            c.v2_mps,
            f(c.m1_phi2, 7, 1),
            f(c.fit1[0], 9, 1),
            f(c.crb[0], 4, 1),
            f(c.fit1[1], 7, 2),
            f(c.m2[0], 8, 1),
            f(c.m2[1], 8, 1),
            f(c.fit2[0], 9, 1),
            f(c.fit2[1], 9, 1),
            f(c.crb[1], 5, 1),
            f(c.crb[2], 5, 1),
            f(c.fit2[2], 7, 2),
        );
    }
    s + "\n"
}

/// Sections 5-8: the fits beside the paper's methods.
fn fit_text(r: &EvalReport) -> String {
    let mut s = String::new();
    let w = &r.wake;
    let p = &w.fitted;
    s += "5. Forward model, calibrated as a bench user would: compression from a speed sweep (one whisker\n   alone, 2-14 m/s), then the wake from the occlusion and spacing runs above\n   sweep (m/s: magnitude):";
    for q in &w.sweep {
        s += &format!(" {:.0}: {:.3}", q.speed_mps, q.magnitude);
    }
    s += &format!(
        "\n   compression {:.4}  deficit {:.3}  width {:.3} d  decay {:.3}  max_deficit {:.3}  (growth {:.2}, ref {:.0} mm assumed)\n   RMS residual of the ratios {:.4} over {} points\n",
        p.compression, p.deficit, p.width, p.decay, p.max_deficit, p.growth, p.ref_mm, w.rms, w.points
    );
    let u = &w.used;
    s += &format!(
        "   the fits below ran with: compression {:.4}  deficit {:.3}  width {:.3}  decay {:.3}  max_deficit {:.3}\n\n",
        u.compression, u.deficit, u.width, u.decay, u.max_deficit
    );
    if !r.turntable_rms_deg.is_empty() {
        s.truncate(s.len() - 1);
        s += "   turntable (the array in one 6.5 m/s flow, 72 headings, 5 s each; see src/turntable.rs):
   heading correction of each whisker, RMS over the circle (deg):";
        for d in &r.turntable_rms_deg {
            s += &format!(" {d:.2}");
        }
        s += "; the fits read through it

";
    }
    s += "6. Table I, the fits beside the paper's methods (same trials): heading RMSE deg, CRB = Cramer-Rao bound\n";
    s += "   fit1: phi1 and v1 known (as Method 1); fit2: blind (as Method 2), labels: flow 1 = the weaker flow\n";
    s += "   alpha  v1/v2 |   M1 phi2  fit1 phi2 ratio   CRB  fit/CRB |  M2 phi1  fit2 phi1 ratio   CRB  fit/CRB |  M2 phi2  fit2 phi2 ratio   CRB  fit/CRB | two-flow\n";
    for row in &r.table1 {
        let f = &row.fit;
        s += &format!(
            "   {:5.0}  {:5.1} | {:9.1} {:10.1} {} {:5.1}  {} | {:8.1} {:10.1} {} {:5.1}  {} | {:8.1} {:10.1} {} {:5.1}  {} | {:5.1} %\n",
            row.alpha_deg,
            row.ratio,
            row.m1_phi2,
            f.fit1_phi2,
            ratio(f.fit1_phi2, row.m1_phi2),
            f.crb1_phi2,
            ratio(f.fit1_phi2, f.crb1_phi2),
            row.m2_phi1,
            f.fit2_phi1,
            ratio(f.fit2_phi1, row.m2_phi1),
            f.crb2_phi1,
            ratio(f.fit2_phi1, f.crb2_phi1),
            row.m2_phi2,
            f.fit2_phi2,
            ratio(f.fit2_phi2, row.m2_phi2),
            f.crb2_phi2,
            ratio(f.fit2_phi2, f.crb2_phi2),
            100.0 * f.fit2_two,
        );
    }
    s += "   (ratio = fit / paper's method; fit/CRB = fit RMSE / CRB; two-flow = share of fit2 estimates that chose two flows)\n";
    if let Some(n) = r.fit2_average {
        s += &format!(
        "   opt-in, temporal, NOT comparable with the rows above: fit2 with [fit] average = {n} (the mean of its last {n}\n   window-5 inputs, the flows static within each trial, restarted at each trial)\n   alpha  v1/v2 | fit2avg phi1  fit2avg phi2  fit2avg v2 | two-flow\n"
    );
        for row in &r.table1 {
            let f = &row.fit;
            s += &format!(
                "   {:5.0}  {:5.1} | {:12.1} {:13.1} {:11.2} | {:5.1} %\n",
                row.alpha_deg,
                row.ratio,
                f.fit2a_phi1,
                f.fit2a_phi2,
                f.fit2a_v2,
                100.0 * f.fit2a_two
            );
        }
    }
    s += "\n";
    s += "7. Speeds, RMSE m/s (true v1 5.2 or 6.5, v2 7.3 or 8.3)\n";
    s += "   alpha  v1/v2 | fit1 v2   CRB | fit2 v1 fit2 v2\n";
    for row in &r.table1 {
        let f = &row.fit;
        s += &format!(
            "   {:5.0}  {:5.1} | {:7.2} {:5.2} | {:7.2} {:7.2}\n",
            row.alpha_deg, row.ratio, f.fit1_v2, f.crb1_v2, f.fit2_v1, f.fit2_v2
        );
    }
    s += "\n7a. The same trials scored against the flows as they blew: each estimate against the window mean of the\n    simulator's gusted speeds and wobbled headings (set-point scoring above; flow 1 is still given at its set point)\n";
    s += "   alpha  v1/v2 |  M1 phi2  fit1 phi2 ratio |  M2 phi1  M2 phi2 | fit1 v2\n";
    for row in &r.table1 {
        let b = &row.as_blown;
        s += &format!(
            "   {:5.0}  {:5.1} | {:8.1} {:10.1} {} | {:8.1} {:8.1} | {:7.2}\n",
            row.alpha_deg,
            row.ratio,
            b.m1_phi2,
            b.fit1_phi2,
            ratio(b.fit1_phi2, b.m1_phi2),
            b.m2_phi1,
            b.m2_phi2,
            b.fit1_v2
        );
    }
    s += "\n7b. What the set point leaves: the flows as they blew scored against the set point (the floor: an estimate of the flow\n    at that moment carries it as well as its own error), and Method 1 and fit1 told flow 1 as it blew instead of its set\n    point (as a flying drone's telemetry gives its own motion), scored against the set point like Table I\n";
    s += "   alpha  v1/v2 | floor phi2 floor v2 |  M1 phi2  fit1 phi2 ratio | fit1 v2\n";
    for row in &r.table1 {
        let t = &row.told;
        s += &format!(
            "   {:5.0}  {:5.1} | {:10.1} {:8.2} | {:8.1} {:10.1} {} | {:7.2}\n",
            row.alpha_deg,
            row.ratio,
            t.floor_phi2,
            t.floor_v2,
            t.m1_phi2,
            t.fit1_phi2,
            ratio(t.fit1_phi2, t.m1_phi2),
            t.fit1_v2
        );
    }
    let c = &r.coverage;
    s += &format!(
        "\n8. Coverage of the fits' 95 % intervals (|error| < 1.96 sigma), every Table I estimate ({} each)\n   fit1 phi2 {:.3}  v2 {:.3} | fit2 (two flows chosen) phi1 {:.3}  phi2 {:.3}  v1 {:.3}  v2 {:.3}\n\n",
        c.samples, c.fit1_phi2, c.fit1_v2, c.fit2_phi1, c.fit2_phi2, c.fit2_v1, c.fit2_v2
    );
    let k = &r.cost;
    s += &format!(
        "   cost per estimate inside eval: Method 1 {:.2} us, Method 2 {:.2} us, fit1 {:.1} us, fit2 {:.1} us\n\n",
        k.method1_us, k.method2_us, k.fit1_us, k.fit2_us
    );
    if !r.geometry.is_empty() {
        s += &format!(
            "9. Geometry: the same flows on each array (phi1 0 and 15, +-alpha, v1/v2 5.2/8.3 and 6.5/7.3); heading RMSE deg\n   resolvable: fit2 RMSE of both headings < {RESOLVED_DEG} deg\n"
        );
        s += "   array  n | alpha |  M1 phi2  fit1 phi2 |  M2 phi1  M2 phi2 | fit2 phi1 fit2 phi2 two-flow  fit2 v2\n";
        for g in &r.geometry {
            for c in &g.cells {
                s += &format!(
                    "   {:5} {:2} | {:5.0} | {:8.1} {:10.1} | {:8.1} {:8.1} | {:9.1} {:9.1} {:6.1} % {:7.2}\n",
                    g.name,
                    g.whiskers,
                    c.alpha_deg,
                    c.m1_phi2,
                    c.fit1_phi2,
                    c.m2.0,
                    c.m2.1,
                    c.fit2.0,
                    c.fit2.1,
                    100.0 * c.fit2_two,
                    c.fit2_v2
                );
            }
        }
        s += "   smallest alpha resolved (and every larger one):";
        for g in &r.geometry {
            s += &format!(
                "  {} {}",
                g.name,
                g.smallest_alpha_deg
                    .map(|a| format!("{a:.0} deg"))
                    .unwrap_or_else(|| "none".into())
            );
        }
        s += "\n\n";
    }
    s
}

/// The report as text, each figure beside the paper's.
pub fn text(r: &EvalReport) -> String {
    let mut s = String::new();
    s += &format!(
        "flowshadow eval: seed {}, {} trials per cell, {} samples per trial\n\n",
        r.seed, r.trials, SAMPLES
    );
    if r.sim_changed.is_empty() {
        s += "simulator: the default physics (SimParams::default())\n\n";
    } else {
        let d: Vec<String> = r.sim_changed.iter().map(|(k, v)| format!("{k} = {v}")).collect();
        s += &format!(
            "simulator: [sim.params] of the config, changed: {}\n\n",
            d.join(", ")
        );
    }
    s += "1. Sensor characterisation (one whisker, 6.5 m/s, 0-350 deg by 10, 2 trials)\n";
    s += &format!(
        "   heading RMSE {:.2} deg (per filtered sample; trial means {:.2} deg)   paper {:.2} deg\n\n",
        r.sensor.rmse_deg, r.sensor.trial_mean_rmse_deg, r.sensor.paper_deg
    );
    s += "2. Occlusion (pair, 6.5 m/s, -30..30 deg by 5, both roles)\n";
    for o in &r.occlusion {
        s += &format!(
            "   s = {:.0} mm: ratio = {:.3} - {:.3} * occ   paper slope {:.1}\n",
            o.spacing_mm, o.intercept, o.slope, PAPER_SLOPE
        );
    }
    s += "\n3. Spacing (pair at 100 % occlusion, 6.5 m/s)\n   s (mm):  ";
    for p in &r.spacing {
        s += &format!("{:6.0}", p.spacing_mm);
    }
    s += "\n   ratio:   ";
    for p in &r.spacing {
        s += &format!("{:6.3}", p.ratio);
    }
    s += "\n   (paper: shadowing weakens as s grows; ratio rises)\n\n";
    s += "4. Table I: flow heading RMSE (deg), ours | paper\n";
    s += "   alpha  v1/v2 | M1 phi2       | M2 phi1       | M2 phi2       | samples\n";
    for row in &r.table1 {
        s += &format!(
            "   {:5.0}  {:5.1} | {:5.1} | {} | {:5.1} | {} | {:5.1} | {} | {}\n",
            row.alpha_deg,
            row.ratio,
            row.m1_phi2,
            paper_cell(row.paper, 0),
            row.m2_phi1,
            paper_cell(row.paper, 1),
            row.m2_phi2,
            paper_cell(row.paper, 2),
            row.samples
        );
    }
    s += "   (the paper left alpha = 45 out; v1/v2 grouped to its 0.6, 0.7, 0.9)\n\n";
    if r.per_cell {
        s += &cells_text(r);
    }
    if r.fits {
        s += &fit_text(r);
    } else {
        s += "(--paper-only: the fits, sections 5-8, were not run)\n\n";
    }
    s += &format!("wall time {:.2} s\n", r.wall_s);
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ratio_groups_and_paper_values() {
        assert_eq!(ratio_group(5.2, 8.3), 0.6);
        assert_eq!(ratio_group(5.2, 7.3), 0.7);
        assert_eq!(ratio_group(6.5, 8.3), 0.7);
        assert_eq!(ratio_group(6.5, 7.3), 0.9);
        assert_eq!(paper_table1(135.0, 0.6), Some([20.2, 45.0, 16.8]));
        assert_eq!(paper_table1(45.0, 0.6), None);
    }

    /// `--fit2-average`: its own labelled block, only when asked, and the
    /// Table I columns the same either way.
    #[test]
    fn fit2_average_is_reported_apart() {
        let base = EvalOptions {
            trials: 1,
            seed: 3,
            ..Default::default()
        };
        let plain = run(&base);
        let avg = run(&EvalOptions {
            fit2_average: Some(5),
            ..base.clone()
        });
        assert!(!text(&plain).contains("opt-in, temporal"));
        assert!(text(&avg)
            .contains("opt-in, temporal, NOT comparable with the rows above: fit2 with [fit] average = 5"));
        for (p, a) in plain.table1.iter().zip(&avg.table1) {
            assert!(p.fit.fit2a_phi1.is_nan() && a.fit.fit2a_phi1.is_finite());
            assert_eq!(p.fit.fit2_phi1, a.fit.fit2_phi1);
            assert_eq!(p.fit.fit2_phi2, a.fit.fit2_phi2);
            assert_eq!(p.m2_phi1, a.m2_phi1);
        }
    }

    #[test]
    fn window_flows_average_headings_on_the_circle() {
        let f = |a: f64, b: f64, v: f64| vec![Flow::deg(a, v), Flow::deg(b, 2.0 * v)];
        let c = window_flows(&[f(179.0, 10.0, 6.0), f(-179.0, 20.0, 8.0)]);
        assert!(diff_deg(c.phi1, 180.0).abs() < 1e-9, "{c:?}");
        assert!((c.phi2 - 15.0).abs() < 1e-9 && (c.v1 - 7.0).abs() < 1e-12 && (c.v2 - 14.0).abs() < 1e-12);
    }

    #[test]
    fn line_fit() {
        let (a, b) = fit_line(&[(0.0, 1.0), (1.0, 0.2), (0.5, 0.6)]);
        assert!((a - 1.0).abs() < 1e-12 && (b + 0.8).abs() < 1e-12);
    }
}
