//! The two-flow trials that Table I and the geometry comparison share:
//! every estimator (Methods 1 and 2, fit1, fit2, and in Table I track2) on
//! the same settled trials of one cell, errors against the set point and
//! against the flows as they blew, coverage, cost and the Cramer-Rao
//! bounds.

use super::blind;
use super::SAMPLES;
use crate::core::angle::{diff_deg, heading_deg};
use crate::core::calibration::Calibration;
use crate::core::estimator::fit::fisher;
use crate::core::estimator::{
    ArrayModel, Estimate, Estimator, Fit, FitKind, Flow1, ForwardModel, Method1, Method2, ModelParams,
    Reading, Track2,
};
use crate::core::pipeline::{Frame, Front};
use crate::io::config::Config;
use crate::sim::{ArraySim, Flow};

/// The estimators every two-flow experiment runs, side by side.
pub(super) struct Engines {
    pub(super) m1: Method1,
    pub(super) m2: Method2,
    pub(super) fit1: Fit,
    pub(super) fit2: Fit,
    /// Opt-in temporal fit2 (`[fit] average`), Table I only.
    pub(super) fit2_avg: Option<Fit>,
    /// The tracker, Table I only: reset at the start of every trial, so
    /// each trial starts cold as the others do.
    pub(super) track2: Option<Track2>,
    /// The model the estimators share; its turntable correction, once
    /// set, is the one the fits' readings get.
    pub(super) model: ArrayModel,
    pub(super) forward: ForwardModel,
    pub(super) fits: bool,
}

impl Engines {
    pub(super) fn new(config: &Config, cal: &Calibration, wake: ModelParams) -> Self {
        let mut model = config.model(cal);
        model.wake = wake;
        let forward = ForwardModel::new(model.geometry.clone(), wake, model.speed_law);
        let opts = config.file.estimator.options();
        Self {
            m1: Method1::new(model.clone(), opts),
            m2: Method2::new(model.clone(), opts),
            fit1: Fit::with_forward(FitKind::One, forward.clone(), model.fit),
            fit2: Fit::with_forward(FitKind::Two, forward.clone(), model.fit),
            fit2_avg: None,
            track2: None,
            model,
            forward,
            fits: true,
        }
    }

    /// The fits correct their readings by `t`.
    pub(super) fn set_turntable(&mut self, t: crate::core::turntable::Turntable) {
        self.fit1.set_turntable(Some(t.clone()));
        self.fit2.set_turntable(Some(t.clone()));
        if let Some(f) = self.fit2_avg.as_mut() {
            f.set_turntable(Some(t.clone()));
        }
        self.model.turntable = Some(t);
    }

    /// A tracker on the same model as the fits (their forward model and
    /// turntable correction).
    pub(super) fn tracker(&self) -> Track2 {
        Track2::new(self.model.clone())
    }
}

/// Errors collected over one group of cells.
#[derive(Debug, Default, Clone)]
pub(super) struct Acc {
    pub(super) m1_phi2: Vec<f64>,
    pub(super) m2_phi1: Vec<f64>,
    pub(super) m2_phi2: Vec<f64>,
    pub(super) f1_phi2: Vec<f64>,
    pub(super) f1_v2: Vec<f64>,
    pub(super) f2_phi1: Vec<f64>,
    pub(super) f2_phi2: Vec<f64>,
    pub(super) f2_v1: Vec<f64>,
    pub(super) f2_v2: Vec<f64>,
    pub(super) f2_two: usize,
    /// Opt-in fit2 with `[fit] average`: phi1, phi2, v2 errors, two-flow count.
    pub(super) f2a: [Vec<f64>; 3],
    pub(super) f2a_two: usize,
    /// Errors against the flows as they blew: M1 phi2, M2 phi1, M2 phi2,
    /// fit1 phi2, fit1 v2.
    pub(super) blown: [Vec<f64>; 5],
    /// [`super::Told`]'s errors: phi2 and v2 as they blew, Method 1 phi2, fit1
    /// phi2 and v2 told flow 1 as it blew (all against the set point).
    pub(super) told: [Vec<f64>; 5],
    /// Per cell: CRB variances of fit1 phi2 (deg^2), fit1 v2, fit2 phi1, fit2 phi2.
    pub(super) crb: Vec<[f64; 4]>,
    /// Scored as `flowshadow blind` scores: Method 2, fit2, track2.
    pub(super) blind: [blind::Acc; 3],
    /// Coverage hits and counts: fit1 phi2, v2, fit2 phi1, phi2, v1, v2.
    pub(super) hits: [usize; 6],
    pub(super) counted: [usize; 6],
}

/// Time spent per estimator (Method 1, Method 2, fit1, fit2, track2), ns,
/// and calls.
#[derive(Debug, Default, Clone, Copy)]
pub(super) struct CostAcc {
    ns: [u128; 5],
    calls: [u64; 5],
}

impl CostAcc {
    fn time<T>(&mut self, k: usize, f: impl FnOnce() -> T) -> T {
        let t = std::time::Instant::now();
        let out = f();
        self.ns[k] += t.elapsed().as_nanos();
        self.calls[k] += 1;
        out
    }
    pub(super) fn us(&self, k: usize) -> f64 {
        if self.calls[k] == 0 {
            return f64::NAN;
        }
        self.ns[k] as f64 / self.calls[k] as f64 / 1000.0
    }
}

/// The truth of one two-flow cell: degrees and m/s.
#[derive(Debug, Clone, Copy)]
pub(super) struct Cell {
    pub(super) phi1: f64,
    pub(super) phi2: f64,
    pub(super) v1: f64,
    pub(super) v2: f64,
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

/// Run `trials` settled trials of one cell, scoring every `stride`-th
/// sample with every estimator; `crb` also measures the readings' noise
/// covariance and the Cramer-Rao bounds.
#[allow(clippy::too_many_arguments)]
pub(super) fn run_cell(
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
    let truth = [cell.phi1, cell.phi2, cell.v1, cell.v2];
    let frame_us = (1e6 / sim.params().rate_hz) as u64;
    for _ in 0..trials.max(1) {
        sim.settle(&flows);
        if let Some(f) = eng.fit2_avg.as_mut() {
            f.reset();
        }
        if let Some(t) = eng.track2.as_mut() {
            t.reset();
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
            let e2 = cost.time(1, || eng.m2.estimate(&rs, None));
            acc.blind[0].add(e2.as_ref().ok(), truth);
            if let Ok(e) = e2 {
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
            let e2 = cost.time(3, || eng.fit2.estimate(&rs, None));
            acc.blind[1].add(e2.as_ref().ok(), truth);
            if let Ok(e) = e2 {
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
            if let Some(t) = eng.track2.as_mut() {
                let t_us = (k as u64 + 1) * frame_us;
                let e = cost.time(4, || t.estimate_at(t_us, &rs, None));
                acc.blind[2].add(e.as_ref().ok(), truth);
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
            u += crate::core::angle::unit(fl[f].heading_rad);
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
pub(super) fn cramer_rao(model: &ForwardModel, cell: Cell, obs: &[Vec<f64>]) -> [f64; 4] {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_flows_average_headings_on_the_circle() {
        let f = |a: f64, b: f64, v: f64| vec![Flow::deg(a, v), Flow::deg(b, 2.0 * v)];
        let c = window_flows(&[f(179.0, 10.0, 6.0), f(-179.0, 20.0, 8.0)]);
        assert!(diff_deg(c.phi1, 180.0).abs() < 1e-9, "{c:?}");
        assert!((c.phi2 - 15.0).abs() < 1e-9 && (c.v1 - 7.0).abs() < 1e-12 && (c.v2 - 14.0).abs() < 1e-12);
    }
}
