//! Experiment 4, Table I: the 2x2 under all combinations of phi1 in
//! {0, 15}, alpha in {+-45, +-90, +-135}, v1 in {5.2, 6.5}, v2 in
//! {7.3, 8.3}; N trials of 50 samples each; Method 1 (phi1 and v1 known),
//! Method 2 (blind, its labels as they come), the fits and track2 (each
//! trial cold). RMSE per |alpha| and v1/v2, grouped to the paper's ratios
//! 0.6, 0.7, 0.9 by nearest (6.5/8.3 = 0.78 falls in 0.7), and cell by
//! cell.

use super::blind::Score;
use super::cells::{run_cell, Acc, Cell, CostAcc, Engines};
use super::turntable::turntable_sweep;
use super::{calibrated, rms, EvalOptions, PlotPoint};
use crate::core::estimator::{Fit, FitKind, ModelParams};
use crate::sim::rng::Rng;
use crate::sim::scenario::table1_cells;
use serde::Serialize;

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
    /// Method 2, fit2 and track2 scored as `flowshadow blind` scores
    /// them, same trials (see [`BlindRow`]).
    pub blind: BlindRow,
}

/// Method 2, fit2 and track2 on a Table I row's trials, scored as
/// `flowshadow blind` scores them ([`Score`]: both headings within 10 deg,
/// the heading figures over the two-flow answers, the one/two-flow
/// choice). track2 is a tracker: it carries its state from window to
/// window within a trial (50 windows, 0.5 s) and is reset at the start of
/// each, so every trial starts cold as Method 2's and fit2's do. With
/// `--paper-only` only Method 2 is scored (fit2's and track2's `n` 0).
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct BlindRow {
    /// Method 2.
    pub method2: Score,
    /// fit2.
    pub fit2: Score,
    /// track2, reset at each trial.
    pub track2: Score,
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

impl BlindRow {
    /// Method 2, fit2, track2, in that order.
    pub fn scores(&self) -> [Score; 3] {
        [self.method2, self.fit2, self.track2]
    }

    /// `get` of Method 2, fit2 and track2, each put by `fmt`, joined as
    /// `a / b / c`.
    pub fn joined(&self, get: fn(&Score) -> f64, fmt: impl Fn(f64) -> String) -> String {
        self.scores()
            .iter()
            .map(|x| fmt(get(x)))
            .collect::<Vec<_>>()
            .join(" / ")
    }

    /// The estimates each scored: one count when the three agree (the same
    /// trials), else all three.
    pub fn n(&self) -> String {
        let [a, b, c] = self.scores().map(|s| s.n);
        if a == b && b == c {
            a.to_string()
        } else {
            format!("{a} / {b} / {c}")
        }
    }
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
    /// track2 (one window, cold within a trial).
    pub track2_us: f64,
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

fn root_mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    (v.iter().sum::<f64>() / v.len() as f64).sqrt()
}

/// What [`run`] measured.
pub(super) struct Table1Out {
    pub(super) rows: Vec<Table1Row>,
    pub(super) points: Vec<PlotPoint>,
    pub(super) cells: Vec<CellRow>,
    pub(super) coverage: Coverage,
    pub(super) cost: Cost,
    pub(super) turntable_rms_deg: Vec<f64>,
}

/// Table I with every method, grouped and cell by cell.
pub(super) fn run(opts: &EvalOptions, rng: &mut Rng, wake: ModelParams) -> Table1Out {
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
        f.set_turntable(eng.model.turntable.clone());
        eng.fit2_avg = Some(f);
    }
    if opts.fits {
        eng.track2 = Some(eng.tracker());
    }
    let mut groups: Vec<((f64, f64), Acc)> = vec![];
    let mut points = vec![];
    let mut cells = vec![];
    let mut cost = CostAcc::default();
    for (phi1, alpha, v1, v2) in table1_cells() {
        let phi2 = crate::core::angle::wrap_deg(phi1 + alpha);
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
                blind: BlindRow {
                    method2: e.blind[0].score(),
                    fit2: e.blind[1].score(),
                    track2: e.blind[2].score(),
                },
            }
        })
        .collect();
    let c = Cost {
        method1_us: cost.us(0),
        method2_us: cost.us(1),
        fit1_us: cost.us(2),
        fit2_us: cost.us(3),
        track2_us: cost.us(4),
    };
    let tt = eng
        .model
        .turntable
        .as_ref()
        .map(|t| t.rms_deg())
        .unwrap_or_default();
    Table1Out {
        rows,
        points,
        cells,
        coverage,
        cost: c,
        turntable_rms_deg: tt,
    }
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
}
