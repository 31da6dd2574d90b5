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
use crate::estimator::{Flow1, Method};
use crate::geometry::Geometry;
use crate::pipeline::{Frame, Pipeline, Step};
use crate::rng::Rng;
use crate::scenario::{
    pair_geometry, sensor_geometry, spacing_geometry, table1_cells, CALIBRATION_SAMPLES, SPACINGS,
};
use crate::shadow::pair_occlusion;
use crate::signal::MovingAverage;
use crate::sim::{ArraySim, Flow, SimParams};
use serde::Serialize;

/// A whisker's position (mm) and mean calibrated vector.
pub type WhiskerVector = ((f64, f64), (f64, f64));

/// Errors of one Table I group: M1 phi2, M2 phi1, M2 phi2.
type GroupErrors = ((f64, f64), [Vec<f64>; 3]);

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
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            trials: 20,
            seed: 1,
            sim: SimParams::default(),
            config: Config::default_config(),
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
}

/// Everything `eval` measured.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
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
            match ma.push(i, cal.whiskers[i].apply(&s.expect("sim samples every whisker"))) {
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
        }
    }
    let (a, b) = fit_line(&points);
    OcclusionResult {
        spacing_mm,
        points,
        slope: -b,
        intercept: a,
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

fn table1(opts: &EvalOptions, rng: &mut Rng) -> (Vec<Table1Row>, Vec<(&'static str, f64, f64)>) {
    let config = &opts.config;
    let (mut sim, cal) = calibrated(config.geometry.clone(), opts.sim, rng);
    let window = config.file.signal.window;
    // (|alpha|, group) -> errors
    let mut groups: Vec<GroupErrors> = vec![];
    let mut points = vec![];
    let n = config.geometry.len();
    let mut frame = Frame::new(n);
    for (phi1, alpha, v1, v2) in table1_cells() {
        let phi2 = crate::angle::wrap_deg(phi1 + alpha);
        let flows = [Flow::deg(phi1, v1), Flow::deg(phi2, v2)];
        let key = (alpha.abs(), ratio_group(v1, v2));
        let idx = match groups.iter().position(|g| g.0 == key) {
            Some(i) => i,
            None => {
                groups.push((key, [vec![], vec![], vec![]]));
                groups.len() - 1
            }
        };
        let hint = Some(Flow1 {
            phi1_rad: phi1.to_radians(),
            v1_mps: Some(v1),
        });
        for _ in 0..opts.trials.max(1) {
            sim.settle(&flows);
            let mut m1 = Pipeline::new(config, cal.clone(), Method::Method1);
            let mut m2 = Pipeline::new(config, cal.clone(), Method::Method2);
            for k in 0..(window - 1 + SAMPLES) {
                sim.step_into(&flows, &mut frame);
                let a = m1.push(&frame, hint);
                let b = m2.push(&frame, None);
                if k + 1 < window {
                    continue;
                }
                let errs = &mut groups[idx].1;
                if let Step::Estimate(e) = a {
                    let est = e.phi2_deg.expect("method1 gives phi2");
                    errs[0].push(diff_deg(est, phi2));
                    points.push(("method1 phi2", phi2, est));
                }
                if let Step::Estimate(e) = b {
                    let (p1, p2) = (e.phi1_deg.expect("phi1"), e.phi2_deg.expect("phi2"));
                    errs[1].push(diff_deg(p1, phi1));
                    errs[2].push(diff_deg(p2, phi2));
                    points.push(("method2 phi1", phi1, p1));
                    points.push(("method2 phi2", phi2, p2));
                }
            }
        }
    }
    groups.sort_by(|a, b| a.0 .0.total_cmp(&b.0 .0).then(b.0 .1.total_cmp(&a.0 .1)));
    let rows = groups
        .into_iter()
        .map(|((alpha, ratio), e)| Table1Row {
            alpha_deg: alpha,
            ratio,
            samples: e[0].len(),
            m1_phi2: rms(&e[0]),
            m2_phi1: rms(&e[1]),
            m2_phi2: rms(&e[2]),
            paper: paper_table1(alpha, ratio),
        })
        .collect();
    (rows, points)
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
    let (table1, table1_points) = table1(opts, &mut r4);
    let vectors = vectors(opts, &mut rng.fork(5));
    EvalReport {
        seed: opts.seed,
        trials: opts.trials,
        sensor,
        occlusion,
        spacing,
        table1,
        table1_points,
        vectors,
        wall_s: start.elapsed().as_secs_f64(),
    }
}

fn paper_cell(p: Option<[f64; 3]>, k: usize) -> String {
    p.map(|v| format!("{:5.1}", v[k]))
        .unwrap_or_else(|| "    -".into())
}

/// The report as text, each figure beside the paper's.
pub fn text(r: &EvalReport) -> String {
    let mut s = String::new();
    s += &format!(
        "flowshadow eval: seed {}, {} trials per cell, {} samples per trial\n\n",
        r.seed, r.trials, SAMPLES
    );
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

    #[test]
    fn line_fit() {
        let (a, b) = fit_line(&[(0.0, 1.0), (1.0, 0.2), (0.5, 0.6)]);
        assert!((a - 1.0).abs() < 1e-12 && (b + 0.8).abs() < 1e-12);
    }
}
