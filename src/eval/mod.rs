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
//! 5. On: the fits, the blind estimators on Table I's trials (track2 cold
//!    at each trial), and the seeded flight of `flowshadow blind`
//!    ([`FLIGHTS`] flights).
//!
//! Every trial starts settled and fills the moving-average window (4
//! frames) before its 50 scored samples. Each experiment has its own
//! simulated array (its own whiskers), calibrated as the paper does.

pub mod blind;
mod cells;
pub mod fault;
mod flying;
mod geometry;
pub mod markdown;
mod occlusion;
pub mod refine;
mod sensor;
mod spacing;
mod table1;
mod text;
mod turntable;
mod vectors;
mod wake;

pub use geometry::{compared_geometries, GeometryCell, GeometryResult, GEOMETRY_ALPHAS, RESOLVED_DEG};
pub use occlusion::{OcclusionResult, PAPER_SLOPE};
pub use sensor::{SensorResult, PAPER_SENSOR_RMSE};
pub use spacing::SpacingPoint;
pub use table1::{
    paper_table1, ratio_group, AsBlown, BlindRow, CellRow, Cost, Coverage, FitRow, Table1Row, Told,
};
pub use text::text;
pub use wake::{wake_points, WakeFit, BENCH_SPEED, SWEEP_SPEEDS};

use crate::core::calibration::Calibration;
use crate::core::geometry::Geometry;
use crate::core::pipeline::Frame;
use crate::core::signal::MovingAverage;
use crate::io::config::Config;
use crate::sim::rng::Rng;
use crate::sim::scenario::CALIBRATION_SAMPLES;
use crate::sim::{ArraySim, Flow, SimParams};
use serde::Serialize;

/// A plotted Table I estimate: (series, truth, estimate), deg.
pub type PlotPoint = (&'static str, f64, f64);

/// A whisker's position (mm) and mean calibrated vector.
pub type WhiskerVector = ((f64, f64), (f64, f64));

/// Samples scored per trial (the paper's 50).
pub const SAMPLES: usize = 50;

/// Seeded flights of `flowshadow blind` that `eval` flies (section 10):
/// one, 80 s (`flowshadow blind --flights 1 --repeats 0`, which flies it
/// with its rig, takes 5.0 s as a release build here).
pub const FLIGHTS: usize = 1;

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
    /// Seeded flights of `flowshadow blind`'s flight case (section 10,
    /// with the fits); 0 leaves it out.
    pub flights: usize,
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
            flights: FLIGHTS,
        }
    }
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
    /// `flowshadow blind`'s seeded flights, as `blind --seed SEED
    /// --flights N` flies them (section 10; with the fits and
    /// [`EvalOptions::flights`] > 0).
    pub flight: Option<blind::Seeded>,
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

/// The median of the finite values (the upper one of an even count); NaN
/// with none.
pub(super) fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub(super) fn rms(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt()
}

/// A calibrated simulated array for an experiment.
pub(super) fn calibrated(geometry: Geometry, params: SimParams, rng: &mut Rng) -> (ArraySim, Calibration) {
    let mut sim = ArraySim::new(geometry.clone(), params, rng.next_u64());
    let file = sim.calibrate(CALIBRATION_SAMPLES);
    let cal = Calibration::from_file(&file, &geometry).expect("simulated calibration is valid");
    (sim, cal)
}

/// Run a settled trial: fill the window, then call `score` on 50 averaged
/// calibrated vectors per whisker (geometry order).
pub(super) fn trial(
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

/// Run every experiment.
pub fn run(opts: &EvalOptions) -> EvalReport {
    let start = std::time::Instant::now();
    let mut rng = Rng::new(opts.seed);
    let mut r1 = rng.fork(1);
    let mut r2 = rng.fork(2);
    let mut r3 = rng.fork(3);
    let mut r4 = rng.fork(4);
    let sensor = sensor::run(opts, &mut r1);
    let occlusion = vec![
        occlusion::run(opts, &mut r2, 35.0),
        occlusion::run(opts, &mut r2, 30.0),
    ];
    let spacing = spacing::run(opts, &mut r3);
    let sweep = wake::sweep(opts, &mut rng.fork(7));
    let wake = wake::calibrate(opts, &occlusion, &spacing, &sweep);
    let t1 = table1::run(opts, &mut r4, wake.used);
    let vectors = vectors::run(opts, &mut rng.fork(5));
    let geometry = match opts.geometry_trials {
        Some(t) => geometry::run(opts, &mut rng.fork(6), wake.used, t),
        None => vec![],
    };
    let flight = (opts.fits && opts.flights > 0)
        .then(|| blind::seeded_flights(&opts.config, opts.sim, opts.seed, opts.flights));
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
        flight,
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

#[cfg(test)]
mod tests {
    use super::*;

    /// `--fit2-average`: its own labelled block, only when asked, and the
    /// Table I columns the same either way.
    #[test]
    fn fit2_average_is_reported_apart() {
        let base = EvalOptions {
            trials: 1,
            seed: 3,
            flights: 0,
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

    /// track2 is scored on Table I's own trials: in every row the three
    /// blind scores count as many estimates as fit2's columns (its cells'
    /// counts), fit2 chose two flows as often in both, and the columns are
    /// printed and in the JSON.
    #[test]
    fn track2_is_scored_on_the_same_trials() {
        let r = run(&EvalOptions {
            trials: 1,
            seed: 3,
            flights: 0,
            ..Default::default()
        });
        assert_eq!(r.table1.len(), 9);
        for row in &r.table1 {
            let fit2_n: usize = r
                .cells
                .iter()
                .filter(|c| {
                    c.alpha_deg.abs() == row.alpha_deg && ratio_group(c.v1_mps, c.v2_mps) == row.ratio
                })
                .map(|c| c.n[3])
                .sum();
            let b = &row.blind;
            assert!(fit2_n > 0, "{row:?}");
            for s in b.scores() {
                assert_eq!(s.n, fit2_n, "{row:?}");
            }
            assert_eq!(b.n(), fit2_n.to_string());
            assert!((b.fit2.two_flows - row.fit.fit2_two).abs() < 1e-12, "{row:?}");
            let t = &b.track2;
            assert!(t.two_flows > 0.0 && t.rmse_phi1_deg.is_finite() && t.rmse_phi2_deg.is_finite());
            assert!((0.0..=1.0).contains(&t.both_within_10), "{row:?}");
        }
        let t = text(&r);
        assert!(
            t.contains("6b. Table I, the blind estimators on the same trials"),
            "{t}"
        );
        assert!(
            t.contains("Method 2 / fit2 / track2. track2 restarted at every trial"),
            "{t}"
        );
        assert!(!t.contains("10. The seeded flight"), "{t}");
        let v = serde_json::to_value(&r).unwrap();
        let tr = &v["table1"][0]["blind"]["track2"];
        for k in [
            "n",
            "both_within_10",
            "median_phi2_deg",
            "rmse_phi1_deg",
            "rmse_phi2_deg",
            "two_flows",
        ] {
            assert!(tr[k].is_number(), "{k}: {tr}");
        }
        assert!(v["cost"]["track2_us"].is_number());
        assert!(v["flight"].is_null());
    }
}
