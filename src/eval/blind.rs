//! `flowshadow blind`: the estimators when flow 1 is not known (issue 20).
//!
//! Two cases, on the simulated 2x2 (its own whiskers, calibrated as the
//! paper does, the fits with the bench's turntable correction):
//! 1. **The seeded flight.** One steady wind, fixed in the array frame
//!    (the vehicle holds its yaw), drawn per flight: 5-8 m/s, any heading.
//!    Flow 1 (the motion) changes every 4 s: 3-8 m/s, 60-180 deg from the
//!    wind either side. Flow 1 is known for the first 5 s, then lost; the
//!    flight goes on 75 s. Scored after the loss: `fit1` told flow 1 all
//!    along (the ceiling), `fit2` window by window, `track2` (told for
//!    the first 5 s, then on its own).
//! 2. **Table I, cold.** The paper's set points (|alpha| >= 90, and 45
//!    apart), each held 1 s, one after the other, nothing known, nothing
//!    reset between them: Method 2, `fit2`, `track2`. The first
//!    `window - 1` frames of each set point (the moving average still
//!    holding the one before) are not scored.
//!
//! Per estimator: the share of estimates with both headings within 10 deg
//! of the truth (a one-flow answer has not), the median and RMSE of phi2's
//! error (two-flow answers), the share that chose two flows (the truth has
//! two, always), and the median error of flow 2's speed. The flight case
//! also gives the accuracy against the time since the loss and the time
//! `track2` takes to find flow 1 again after each change.
//!
//! `--physics` runs the same on a variant of the simulator the estimators
//! were not made on: `wide` wakes (width x1.6, deficit 0.8) or `gusty`
//! air (gusts 15 %, heading wobble 8 deg, jitter x2).

use super::turntable::turntable_sweep;
use super::{calibrated, median};
use crate::core::angle::{diff_deg, wrap_deg};
use crate::core::calibration::Calibration;
use crate::core::estimator::{Estimate, Estimator, Fit, FitKind, Flow1, Method2, Track2};
use crate::core::pipeline::{Frame, Front};
use crate::io::config::Config;
use crate::sim::rng::Rng;
use crate::sim::scenario::table1_cells;
use crate::sim::{ArraySim, Flow, SimParams};
use serde::Serialize;

/// A variant of the simulator's physics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Physics {
    /// The simulator as the estimators were made on.
    Default,
    /// Wider, shallower wakes.
    Wide,
    /// Stronger gusts and wobble.
    Gusty,
}

impl Physics {
    /// Parse `default`, `wide` or `gusty`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "default" => Some(Physics::Default),
            "wide" => Some(Physics::Wide),
            "gusty" => Some(Physics::Gusty),
            _ => None,
        }
    }

    /// The name.
    pub fn name(&self) -> &'static str {
        match self {
            Physics::Default => "default",
            Physics::Wide => "wide",
            Physics::Gusty => "gusty",
        }
    }

    /// The simulator's parameters under this variant.
    pub fn params(&self, base: SimParams) -> SimParams {
        match self {
            Physics::Default => base,
            Physics::Wide => SimParams {
                wake_width: base.wake_width * 1.6,
                wake_deficit: 0.8,
                ..base
            },
            Physics::Gusty => SimParams {
                gust_intensity: 0.15,
                heading_wobble_deg: 8.0,
                jitter: base.jitter * 2.0,
                ..base
            },
        }
    }
}

/// One estimator's score. An estimate that failed counts in `n` as a
/// miss; one flow chosen counts as a miss of `both_within_10`, and is left
/// out of the heading and speed figures.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Score {
    /// Estimates scored.
    pub n: usize,
    /// Share with both headings within 10 deg.
    pub both_within_10: f64,
    /// Median |phi2 error|, deg (two-flow answers).
    pub median_phi2_deg: f64,
    /// RMSE of phi2, deg (two-flow answers).
    pub rmse_phi2_deg: f64,
    /// RMSE of phi1, deg (two-flow answers).
    pub rmse_phi1_deg: f64,
    /// Share that chose two flows.
    pub two_flows: f64,
    /// Median |v2 error|, m/s (two-flow answers).
    pub median_v2_mps: f64,
}

/// Scores one estimator, estimate by estimate, into a [`Score`].
#[derive(Debug, Default, Clone)]
pub(crate) struct Acc {
    n: usize,
    both: usize,
    two: usize,
    phi1: Vec<f64>,
    phi2: Vec<f64>,
    v2: Vec<f64>,
}

impl Acc {
    /// Count one estimate (`None`: it failed) against the truth: phi1,
    /// phi2 (deg), v1, v2 (m/s).
    pub(crate) fn add(&mut self, e: Option<&Estimate>, truth: [f64; 4]) {
        self.n += 1;
        let Some(e) = e else { return };
        let (Some(p1), Some(p2), Some(v2)) = (e.phi1_deg, e.phi2_deg, e.v2_mps) else {
            return;
        };
        self.two += 1;
        let (d1, d2) = (diff_deg(p1, truth[0]).abs(), diff_deg(p2, truth[1]).abs());
        if d1 <= 10.0 && d2 <= 10.0 {
            self.both += 1;
        }
        self.phi1.push(d1);
        self.phi2.push(d2);
        self.v2.push((v2 - truth[3]).abs());
    }

    /// The score so far.
    pub(crate) fn score(&self) -> Score {
        let n = self.n.max(1) as f64;
        let rmse = |v: &[f64]| (v.iter().map(|d| d * d).sum::<f64>() / v.len().max(1) as f64).sqrt();
        Score {
            n: self.n,
            both_within_10: self.both as f64 / n,
            median_phi2_deg: median(self.phi2.clone()),
            rmse_phi2_deg: rmse(&self.phi2),
            rmse_phi1_deg: rmse(&self.phi1),
            two_flows: self.two as f64 / n,
            median_v2_mps: median(self.v2.clone()),
        }
    }
}

/// One row of the accuracy against the time since the loss.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct SinceLoss {
    /// From, s after the loss.
    pub from_s: f64,
    /// To, s.
    pub to_s: f64,
    /// track2's RMSE of the wind's heading (phi2), deg.
    pub rmse_phi2_deg: f64,
    /// Its RMSE of the wind's speed, m/s.
    pub rmse_v2_mps: f64,
    /// Its share with flow 1 within 10 deg.
    pub phi1_within_10: f64,
    /// The wind's 1 sigma it reported (vector, RMS over the estimates that
    /// gave a wind), m/s.
    pub reported_sigma_mps: f64,
    /// The wind vector's RMS error, m/s.
    pub rms_wind_error_mps: f64,
}

/// What `flowshadow blind` measured.
#[derive(Debug, Clone, Serialize)]
pub struct BlindReport {
    /// The physics.
    pub physics: Physics,
    /// Seed.
    pub seed: u64,
    /// Flights of the seeded case.
    pub flights: usize,
    /// Seeded flight: fit1 told (ceiling), fit2, track2.
    pub flight: [Score; 3],
    /// The accuracy against the time since the loss (track2).
    pub since_loss: Vec<SinceLoss>,
    /// Re-acquisition after each change of flow 1 (track2), s: median and
    /// 90th percentile of the time to 5 estimates in a row with flow 1
    /// within 10 deg; and the share of changes found within 0.5 s.
    pub reacquire_s: [f64; 3],
    /// Table I cold, |alpha| >= 90: Method 2, fit2, track2.
    pub cold: [Score; 3],
    /// The same at |alpha| = 45.
    pub cold45: [Score; 3],
    /// track2's mean time per window in the seeded flights, us.
    pub track2_us: f64,
    /// Its 99th percentile, us.
    pub track2_p99_us: f64,
}

/// Seconds flow 1 is known at the start of a flight.
pub const TOLD_S: f64 = 5.0;
/// Seconds flown after the loss.
pub const AFTER_S: f64 = 75.0;
/// Seconds per flow 1.
pub const LEG_S: f64 = 4.0;
/// Seconds per row of the accuracy against the time since the loss.
pub const BIN_S: f64 = 5.0;

struct Rig {
    sim: ArraySim,
    cal: Calibration,
    window: usize,
    model: crate::core::estimator::ArrayModel,
    params: SimParams,
}

fn rig(config: &Config, params: SimParams, rng: &mut Rng) -> Rig {
    let (sim, cal) = calibrated(config.geometry.clone(), params, rng);
    let window = config.file.signal.window;
    let mut model = config.model(&cal);
    model.turntable = Some(turntable_sweep(&sim, rng.next_u64(), &cal, window));
    Rig {
        sim,
        cal,
        window,
        model,
        params,
    }
}

/// Run both cases: `flights` seeded flights, `repeats` passes over the
/// cold set points.
pub fn run(config: &Config, physics: Physics, seed: u64, flights: usize, repeats: usize) -> BlindReport {
    let mut rng = Rng::new(seed);
    let mut r = rig(config, physics.params(config.file.sim.params), &mut rng);
    let s = seeded(&mut r, &mut rng, flights);
    let (cold, cold45) = cold(&mut r, &mut rng, repeats);
    BlindReport {
        physics,
        seed,
        flights,
        flight: s.flight,
        since_loss: s.since_loss,
        reacquire_s: s.reacquire_s,
        cold,
        cold45,
        track2_us: s.track2_us,
        track2_p99_us: s.track2_p99_us,
    }
}

/// What the seeded flights measured (see [`BlindReport`]'s fields of the
/// same names).
#[derive(Debug, Clone, Serialize)]
pub struct Seeded {
    /// Flights flown.
    pub flights: usize,
    /// fit1 told (ceiling), fit2, track2, after the loss.
    pub flight: [Score; 3],
    /// track2 against the time since the loss.
    pub since_loss: Vec<SinceLoss>,
    /// Re-acquisition after each change of flow 1: median and p90, s, and
    /// the share found within 0.5 s.
    pub reacquire_s: [f64; 3],
    /// track2's mean time per window, us.
    pub track2_us: f64,
    /// Its 99th percentile, us.
    pub track2_p99_us: f64,
}

/// The seeded flights alone, as [`run`] flies them with the same `seed`
/// (the same array and flights: `run`'s `flight` with as many flights),
/// on the simulator's `params`.
pub(crate) fn seeded_flights(config: &Config, params: SimParams, seed: u64, flights: usize) -> Seeded {
    let mut rng = Rng::new(seed);
    let mut r = rig(config, params, &mut rng);
    seeded(&mut r, &mut rng, flights)
}

/// `flights` seeded flights on the rig.
fn seeded(r: &mut Rig, rng: &mut Rng, flights: usize) -> Seeded {
    let params = r.params;
    let mut acc = [Acc::default(), Acc::default(), Acc::default()];
    let bins = (AFTER_S / BIN_S).ceil() as usize;
    // Per bin: phi2^2, v2^2, phi1 hits, n, sigma^2, |dw|^2, estimates
    // with a sigma.
    let mut since = vec![[0.0f64; 7]; bins];
    let mut reacq: Vec<f64> = vec![];
    let mut track_ns: Vec<u64> = vec![];
    let n = r.sim.geometry().len();
    let mut frame = Frame::new(n);
    for _ in 0..flights {
        let wind_phi = rng.range(-180.0, 180.0);
        let wind_v = rng.range(5.0, 8.0);
        let mut fit1 = Fit::new(FitKind::One, r.model.clone());
        let mut fit2 = Fit::new(FitKind::Two, r.model.clone());
        let mut track = Track2::new(r.model.clone());
        let mut front = Front::new(r.cal.clone(), r.window)
            .with_law(r.model.speed_law.exponent, r.model.wake.compression);
        let legs = ((TOLD_S + AFTER_S) / LEG_S).ceil() as usize;
        let per_leg = (LEG_S * params.rate_hz).round() as usize;
        let mut t_us = 0u64;
        for leg in 0..legs {
            let off = rng.range(60.0, 180.0) * if rng.uniform() < 0.5 { -1.0 } else { 1.0 };
            let (phi1, v1) = (wrap_deg(wind_phi + off), rng.range(3.0, 8.0));
            let flows = [Flow::deg(phi1, v1), Flow::deg(wind_phi, wind_v)];
            let truth = [phi1, wind_phi, v1, wind_v];
            let mut run: usize = 0;
            let mut found: Option<f64> = None;
            for k in 0..per_leg {
                r.sim.step_into(&flows, &mut frame);
                t_us += (1e6 / params.rate_hz) as u64;
                frame.time_us = t_us;
                let Some(rs) = front.push(&frame) else { continue };
                let rs = rs.to_vec();
                let t = t_us as f64 / 1e6;
                let told = Some(Flow1 {
                    phi1_rad: phi1.to_radians(),
                    v1_mps: Some(v1),
                });
                let e1 = fit1.estimate(&rs, told).ok();
                let e2 = fit2.estimate(&rs, None).ok();
                let clock = std::time::Instant::now();
                let et = track
                    .estimate_at(t_us, &rs, (t < TOLD_S).then_some(told).flatten())
                    .ok();
                track_ns.push(clock.elapsed().as_nanos() as u64);
                if t < TOLD_S {
                    continue;
                }
                acc[0].add(e1.as_ref(), truth);
                acc[1].add(e2.as_ref(), truth);
                acc[2].add(et.as_ref(), truth);
                let b = (((t - TOLD_S) / BIN_S) as usize).min(bins - 1);
                let s = &mut since[b];
                s[3] += 1.0;
                let near1 = et.and_then(|e| e.phi1_deg).is_some_and(|p| {
                    diff_deg(p, phi1).abs() <= 10.0 && et.is_some_and(|e| e.phi2_deg.is_some())
                });
                if near1 {
                    s[2] += 1.0;
                }
                // The wind as track2 gives it: none (no estimate, or one
                // flow named flow 1) counts as a miss, a heading error of
                // 180 deg and the whole wind.
                {
                    if let Some((p2, v2, e)) = et.and_then(|e| Some((e.phi2_deg?, e.v2_mps?, e))) {
                        s[0] += diff_deg(p2, wind_phi).powi(2);
                        s[1] += (v2 - wind_v).powi(2);
                        let w = crate::core::angle::unit(p2.to_radians()) * v2;
                        let wt = crate::core::angle::unit(wind_phi.to_radians()) * wind_v;
                        s[5] += (w - wt).norm_squared();
                        if let Some(u) = e.uncertainty {
                            let sp = u.sigma_phi2_deg().to_radians() * v2;
                            s[4] += sp * sp + u.cov[(3, 3)].max(0.0);
                            s[6] += 1.0;
                        }
                    } else {
                        s[0] += 180.0f64.powi(2);
                        s[1] += wind_v.powi(2);
                        s[5] += wind_v.powi(2);
                    }
                }
                // Re-acquisition after a change seen after the loss.
                if leg as f64 * LEG_S >= TOLD_S && found.is_none() {
                    run = if near1 { run + 1 } else { 0 };
                    if run >= 5 {
                        found = Some((k + 1 - 5) as f64 / params.rate_hz);
                    }
                }
            }
            if leg as f64 * LEG_S >= TOLD_S {
                reacq.push(found.unwrap_or(f64::INFINITY));
            }
        }
    }
    let since_loss = since
        .iter()
        .enumerate()
        .map(|(b, s)| {
            let n = s[3].max(1.0);
            SinceLoss {
                from_s: b as f64 * BIN_S,
                to_s: ((b + 1) as f64 * BIN_S).min(AFTER_S),
                rmse_phi2_deg: (s[0] / n).sqrt(),
                rmse_v2_mps: (s[1] / n).sqrt(),
                phi1_within_10: s[2] / n,
                reported_sigma_mps: (s[4] / s[6].max(1.0)).sqrt(),
                rms_wind_error_mps: (s[5] / n).sqrt(),
            }
        })
        .collect();
    reacq.sort_by(f64::total_cmp);
    let q = |p: f64| {
        reacq
            .get(((reacq.len().max(1) - 1) as f64 * p).round() as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    let within = reacq.iter().filter(|s| **s <= 0.5).count() as f64 / reacq.len().max(1) as f64;
    Seeded {
        flights,
        flight: [acc[0].score(), acc[1].score(), acc[2].score()],
        since_loss,
        reacquire_s: [q(0.5), q(0.9), within],
        track2_us: track_ns.iter().sum::<u64>() as f64 / track_ns.len().max(1) as f64 / 1000.0,
        track2_p99_us: {
            track_ns.sort_unstable();
            track_ns
                .get(((track_ns.len().max(1) - 1) as f64 * 0.99).round() as usize)
                .map_or(f64::NAN, |&n| n as f64 / 1000.0)
        },
    }
}

/// Table I's set points, 1 s each, one after the other.
fn cold(r: &mut Rig, rng: &mut Rng, repeats: usize) -> ([Score; 3], [Score; 3]) {
    let mut m2 = Method2::new(r.model.clone(), Default::default());
    let mut fit2 = Fit::new(FitKind::Two, r.model.clone());
    let mut track = Track2::new(r.model.clone());
    let mut front =
        Front::new(r.cal.clone(), r.window).with_law(r.model.speed_law.exponent, r.model.wake.compression);
    let mut acc = [Acc::default(), Acc::default(), Acc::default()];
    let mut acc45 = [Acc::default(), Acc::default(), Acc::default()];
    let rate = r.sim.params().rate_hz;
    let per = rate.round() as usize;
    let n = r.sim.geometry().len();
    let mut frame = Frame::new(n);
    let mut t_us = 0u64;
    let mut cells = vec![];
    for _ in 0..repeats.max(1) {
        cells.extend(table1_cells());
    }
    // A shuffled order: no set point follows its neighbour by design.
    for i in (1..cells.len()).rev() {
        let j = (rng.uniform() * (i + 1) as f64) as usize;
        cells.swap(i, j.min(i));
    }
    for (phi1, alpha, v1, v2) in cells {
        let phi2 = wrap_deg(phi1 + alpha);
        let flows = [Flow::deg(phi1, v1), Flow::deg(phi2, v2)];
        let truth = [phi1, phi2, v1, v2];
        r.sim.settle(&flows);
        let a = if alpha.abs() >= 90.0 { &mut acc } else { &mut acc45 };
        for k in 0..per {
            r.sim.step_into(&flows, &mut frame);
            t_us += (1e6 / rate) as u64;
            frame.time_us = t_us;
            let Some(rs) = front.push(&frame) else { continue };
            let rs = rs.to_vec();
            let e0 = m2.estimate(&rs, None).ok();
            let e1 = fit2.estimate(&rs, None).ok();
            let e2 = track.estimate_at(t_us, &rs, None).ok();
            if k + 1 < r.window {
                continue;
            }
            a[0].add(e0.as_ref(), truth);
            a[1].add(e1.as_ref(), truth);
            a[2].add(e2.as_ref(), truth);
        }
    }
    (
        [acc[0].score(), acc[1].score(), acc[2].score()],
        [acc45[0].score(), acc45[1].score(), acc45[2].score()],
    )
}

/// The names of the seeded flight's rows, as [`Seeded::flight`] holds them.
pub(crate) const FLIGHT_ROWS: [&str; 3] = ["fit1, told flow 1 (ceiling)", "fit2, window by window", "track2"];

/// A table of scores, one row per estimator: `names[i]`'s is `scores[i]`.
pub(crate) fn score_table(names: &[&str], scores: &[Score]) -> String {
    let mut s = String::from(
        "| estimator | both headings within 10 deg | median phi2 err, deg | RMSE phi2, deg | two flows chosen | median v2 err, m/s |\n|---|---|---|---|---|---|\n",
    );
    for (name, x) in names.iter().zip(scores) {
        s.push_str(&format!(
            "| {name} | {:.0} % | {:.1} | {:.1} | {:.0} % | {:.2} |\n",
            x.both_within_10 * 100.0,
            x.median_phi2_deg,
            x.rmse_phi2_deg,
            x.two_flows * 100.0,
            x.median_v2_mps
        ));
    }
    s
}

/// The re-acquisition line of the seeded flights.
pub(crate) fn reacquire_line(reacquire_s: &[f64; 3]) -> String {
    format!(
        "track2 finds flow 1 again after a change: median {:.2} s, p90 {:.2} s; within 0.5 s in {:.0} % of changes\n",
        reacquire_s[0],
        reacquire_s[1],
        reacquire_s[2] * 100.0
    )
}

/// The report as text tables.
pub fn text(r: &BlindReport) -> String {
    let mut s = String::new();
    s.push_str(&format!(
        "physics {}, seed {}; {} flights of {TOLD_S} s told + {AFTER_S} s blind, flow 1 new every {LEG_S} s\n\n",
        r.physics.name(),
        r.seed,
        r.flights
    ));
    s.push_str("Seeded flight, after the loss:\n\n");
    s.push_str(&score_table(&FLIGHT_ROWS, &r.flight));
    s.push('\n');
    s.push_str(&reacquire_line(&r.reacquire_s));
    s.push_str("\ntrack2 against the time since the loss:\n\n| since loss, s | RMSE phi2, deg | RMSE v2, m/s | wind vector RMS error, m/s | reported 1 sigma, m/s | flow 1 within 10 deg |\n|---|---|---|---|---|---|\n");
    for b in &r.since_loss {
        s.push_str(&format!(
            "| {:.0}-{:.0} | {:.1} | {:.2} | {:.2} | {:.2} | {:.0} % |\n",
            b.from_s,
            b.to_s,
            b.rmse_phi2_deg,
            b.rmse_v2_mps,
            b.rms_wind_error_mps,
            b.reported_sigma_mps,
            b.phi1_within_10 * 100.0
        ));
    }
    for (title, sc) in [
        (
            "Table I cold, |alpha| >= 90 (set points 1 s each, nothing known):",
            &r.cold,
        ),
        ("Table I cold, |alpha| = 45:", &r.cold45),
    ] {
        s.push_str(&format!("\n{title}\n\n"));
        s.push_str(&score_table(&["Method 2", "fit2", "track2"], sc));
    }
    s.push_str(&format!(
        "\ntrack2, seeded flights: {:.0} us per window on this machine (mean), p99 {:.0} us\n",
        r.track2_us, r.track2_p99_us
    ));
    s
}
