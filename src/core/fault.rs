//! A whisker that goes wrong in flight, caught from the one-flow fit's
//! residuals (issue 19, item 5).
//!
//! A whisker bent, or its magnet turned on its post, reads its flow turned;
//! a magnet that slipped away from its sensor, or a cracked spring, reads
//! it weaker (or stronger); a sensor whose offset drifted reads a constant
//! added to it. Each still reads, and changes with the flow, so the stuck
//! watch ([`crate::sensor`]'s) cannot tell; but each reads what the others
//! do not explain.
//!
//! ## The test
//! At [`FaultOptions::rate_hz`] (10 Hz), while the array's airflow is in a
//! sane range (the free stream at least `min_airflow_mps`, no whisker's
//! local flow past `max_airflow_mps`) and at least `min_whiskers` (4) whiskers read:
//! 1. **Leave one out.** For each whisker `n`, the free flow of the
//!    estimate (the triangle's relative airflow, or fit1's flow 2 beside
//!    flow 1 from telemetry) is fitted again to the *other* whiskers alone
//!    (Gauss-Newton on the [forward model](crate::core::estimator::forward)
//!    from the estimate, a few steps), and `n`'s calibrated reading is
//!    predicted from it, `b_pred`. A fault of `n` does not pull the fit
//!    that judges it. The residual is `e = b_meas - b_pred`.
//! 2. **The healthy residual.** What the model's mismatch leaves at a
//!    heading is learned per whisker as the flight goes, per heading bin
//!    (10 deg of the free flow's heading, three speed classes), relative
//!    to the reading, over `baseline_s` of samples (paused while the
//!    whisker shows evidence of a fault), and taken off; a bin is judged
//!    once it holds `baseline_samples`. A whisker faulty from the start is
//!    not found. The baselines start again when the whiskers reading
//!    change.
//!
//!    **Its noise.** Each sample's variance per axis is
//!    `noise^2 + (rel_error |b_pred|)^2 + (wake_error d |b_pred|)^2`, `d`
//!    the whisker's velocity deficit in the model's wakes (where the model
//!    is least sure); the others' fits are weighted the same way.
//! 3. **Over a sliding window** (`window_s`, 5 s), two explanations of the
//!    residuals, each with two parameters, by weighted least squares:
//!    - *conformal*: `b_meas = z b_pred` with `z = g e^(i beta)` (complex
//!      numbers for 2-vectors): a gain `g` and a turn `beta`;
//!    - *offset*: `b_meas = b_pred + c`.
//!
//!    Each explains `dchi2 = chi2(no fault) - chi2(its fit)`, scaled by
//!    what the other whiskers leave unexplained (their mean `chi2` per
//!    sample, the median of them, at least 1): gusts and turbulence that
//!    the noise settings do not hold raise every whisker's residuals alike.
//! 4. **The verdict.** The better explanation, if its scaled `dchi2` is at
//!    least `chi2` and its effect at least its minimum: a turn of
//!    `min_turn_deg` (then *heading turned*, whatever the gain), else a gain
//!    off by `min_gain` (0.2: *gain dropped*, *gain rose*); an offset of
//!    `min_offset` calibrated units (1.0 = the full response, an unshadowed
//!    whisker at the calibration speed: *offset drifted*). The window must
//!    hold `min_samples` samples over at least `min_span_s`.
//! 5. **One at a time.** Of the whiskers with a verdict, the one that
//!    explains most; it is named once the same verdict has held for
//!    `hold_s`. Then every window starts again (the others' held samples
//!    were judged with the faulty whisker in their fits).
//!
//! A whisker named stays out until the service restarts: a whisker that
//! bent or drifted in flight needs a new calibration, and one that reads
//! right again for a while may not stay so. The caller leaves it out (the
//! service takes its samples out of the frames, as for a stuck whisker).

use crate::core::angle::unit;
use crate::core::estimator::{ForwardModel, Reading};
use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Settings of the fault watch (`[sensor.fault]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultOptions {
    /// How often the whiskers are judged, Hz.
    pub rate_hz: f64,
    /// The sliding window of residuals, s.
    pub window_s: f64,
    /// Fewest samples in a whisker's window for a verdict.
    pub min_samples: usize,
    /// Fewest whiskers reading for a judgement (4: on the 2x2 the watch
    /// names one whisker at most; with three, each leave-one-out fit rests
    /// on two whiskers, too few to judge a third by).
    pub min_whiskers: usize,
    /// The samples must span at least this, s.
    pub min_span_s: f64,
    /// Slowest free-stream airflow judged, m/s (slower, the readings are
    /// mostly noise).
    pub min_airflow_mps: f64,
    /// Fastest local airflow at any whisker judged, m/s (faster, the
    /// response is compressed and near its peak).
    pub max_airflow_mps: f64,
    /// Noise floor of a residual, calibrated units per axis (1 sigma).
    pub noise: f64,
    /// Model error proportional to the reading (calibration, the
    /// cylinders' angular drag bias), fraction of `|b|` (1 sigma).
    pub rel_error: f64,
    /// Model error in a wake, per unit of velocity deficit, fraction of
    /// `|b|` (1 sigma).
    pub wake_error: f64,
    /// Least scaled `dchi2` for a verdict.
    pub chi2: f64,
    /// Least turn for *heading turned*, deg.
    pub min_turn_deg: f64,
    /// Least gain error for *gain dropped/rose*, fraction.
    pub min_gain: f64,
    /// Least offset for *offset drifted*, calibrated units (fraction of the
    /// full response).
    pub min_offset: f64,
    /// A verdict must hold this long before the whisker is named, s.
    pub hold_s: f64,
    /// Time constant of each whisker's learned healthy residual, per
    /// heading bin, s of samples in the bin.
    pub baseline_s: f64,
    /// Samples a heading bin must have learned before its residuals are
    /// judged.
    pub baseline_samples: u32,
}

impl Default for FaultOptions {
    fn default() -> Self {
        Self {
            rate_hz: 10.0,
            window_s: 5.0,
            min_samples: 25,
            min_whiskers: 4,
            min_span_s: 3.0,
            min_airflow_mps: 2.0,
            max_airflow_mps: 12.0,
            noise: 0.03,
            rel_error: 0.05,
            wake_error: 0.5,
            chi2: 15.0,
            min_turn_deg: 8.0,
            min_gain: 0.2,
            min_offset: 0.03,
            hold_s: 1.0,
            baseline_s: 120.0,
            baseline_samples: 20,
        }
    }
}

impl FaultOptions {
    /// Check ranges (for configs); the message names the key.
    pub fn validate(&self) -> Result<(), String> {
        let ok = |v: f64, lo: f64, hi: f64| v.is_finite() && (lo..=hi).contains(&v);
        for (name, v, lo, hi) in [
            ("rate_hz", self.rate_hz, 0.1, 1000.0),
            ("window_s", self.window_s, 0.5, 600.0),
            ("min_span_s", self.min_span_s, 0.0, 600.0),
            ("min_airflow_mps", self.min_airflow_mps, 0.0, 100.0),
            ("max_airflow_mps", self.max_airflow_mps, 0.1, 100.0),
            ("noise", self.noise, 1e-6, 10.0),
            ("rel_error", self.rel_error, 0.0, 10.0),
            ("wake_error", self.wake_error, 0.0, 10.0),
            ("chi2", self.chi2, 0.0, 1e9),
            ("min_turn_deg", self.min_turn_deg, 0.0, 180.0),
            ("min_gain", self.min_gain, 0.0, 10.0),
            ("min_offset", self.min_offset, 0.0, 10.0),
            ("hold_s", self.hold_s, 0.0, 600.0),
            ("baseline_s", self.baseline_s, 1.0, 1e6),
        ] {
            if !ok(v, lo, hi) {
                return Err(format!("[sensor.fault] {name} must be in {lo}..={hi}, got {v}"));
            }
        }
        if self.min_airflow_mps >= self.max_airflow_mps {
            return Err("[sensor.fault] min_airflow_mps must be below max_airflow_mps".into());
        }
        if self.min_span_s > self.window_s {
            return Err("[sensor.fault] min_span_s must not exceed window_s".into());
        }
        if !(3..=64).contains(&self.min_whiskers) {
            return Err(format!(
                "[sensor.fault] min_whiskers must be in 3..=64, got {}",
                self.min_whiskers
            ));
        }
        if !(2..=100_000).contains(&self.min_samples) {
            return Err(format!(
                "[sensor.fault] min_samples must be in 2..=100000, got {}",
                self.min_samples
            ));
        }
        Ok(())
    }
}

/// What went wrong with a whisker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultKind {
    /// It reads its flow turned (a bent whisker, a turned magnet), by this
    /// much, deg (counter-clockwise positive).
    Turned(f64),
    /// Its gain changed: it reads this times what it should.
    Gain(f64),
    /// Its offset drifted by this, calibrated units (fraction of the full
    /// response).
    Offset(Vector2<f64>),
}

impl FaultKind {
    /// A short name of the kind, for logs and tests.
    pub fn name(&self) -> &'static str {
        match self {
            FaultKind::Turned(_) => "heading turned",
            FaultKind::Gain(g) if *g < 1.0 => "gain dropped",
            FaultKind::Gain(_) => "gain rose",
            FaultKind::Offset(_) => "offset drifted",
        }
    }

    /// What it is and how large, in few words: `turned ~17 deg`,
    /// `gain -31 %`, `offset ~6 %` (of the full response).
    pub fn short(&self) -> String {
        match self {
            FaultKind::Turned(d) => format!("turned ~{:.0} deg", d.abs()),
            FaultKind::Gain(g) => format!("gain {:+.0} %", (g - 1.0) * 100.0),
            FaultKind::Offset(c) => format!("offset ~{:.0} %", c.norm() * 100.0),
        }
    }
}

/// A whisker found faulty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fault {
    /// The whisker, in geometry order.
    pub index: usize,
    /// What, and how large.
    pub kind: FaultKind,
    /// The scaled `dchi2` of the verdict.
    pub chi2: f64,
}

/// The flows of an estimate in the array frame, `(heading rad, speed
/// m/s)`: the one fitted (`free`) and, for fit1, flow 1 from telemetry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Flows {
    /// Known flow (fit1's flow 1), if any.
    pub fixed: Option<(f64, f64)>,
    /// The fitted flow.
    pub free: (f64, f64),
}

#[derive(Debug, Clone, Copy)]
struct Sample {
    t_us: u64,
    b_pred: Vector2<f64>,
    e: Vector2<f64>,
    /// 1 / sigma^2 per axis.
    w: f64,
}

/// Heading bins of the healthy residual's baseline (10 deg each)...
pub const HEADING_BINS: usize = 36;
/// ... times speed bins (below 5 m/s, 5-8, above 8: the wakes and the
/// response's compression change with the speed).
pub const SPEED_BINS: usize = 3;
/// Bins of the baseline.
pub const BASELINE_BINS: usize = HEADING_BINS * SPEED_BINS;

/// One bin of a whisker's healthy residual, relative to its reading.
#[derive(Debug, Clone, Copy, Default)]
struct Bin {
    /// Mean of `e / max(|b_pred|, 0.1)`.
    mean: Vector2<f64>,
    /// Samples learned (capped: then an exponential average).
    count: u32,
}

#[derive(Debug, Clone)]
struct Whisker {
    samples: VecDeque<Sample>,
    baseline: [Bin; BASELINE_BINS],
    /// The last step's best scaled `dchi2` (learning pauses above half
    /// the threshold).
    evidence: f64,
}

impl Default for Whisker {
    fn default() -> Self {
        Self {
            samples: VecDeque::new(),
            baseline: [Bin::default(); BASELINE_BINS],
            evidence: 0.0,
        }
    }
}

/// Sums of one whisker's window.
#[derive(Debug, Clone, Copy, Default)]
struct Sums {
    n: usize,
    /// `sum w`, `sum w |b|^2`, `sum w b.e`, `sum w b x e`, `sum w e`,
    /// `sum w |e|^2`.
    w: f64,
    bb: f64,
    be: f64,
    bxe: f64,
    e: Vector2<f64>,
    ee: f64,
    span_us: u64,
}

impl Sums {
    fn of(samples: &VecDeque<Sample>) -> Self {
        let mut s = Sums {
            n: samples.len(),
            ..Default::default()
        };
        for q in samples {
            s.w += q.w;
            s.bb += q.w * q.b_pred.norm_squared();
            s.be += q.w * q.b_pred.dot(&q.e);
            s.bxe += q.w * (q.b_pred.x * q.e.y - q.b_pred.y * q.e.x);
            s.e += q.e * q.w;
            s.ee += q.w * q.e.norm_squared();
        }
        if let (Some(a), Some(b)) = (samples.front(), samples.back()) {
            s.span_us = b.t_us.saturating_sub(a.t_us);
        }
        s
    }

    /// chi2 per sample of the residuals as they are.
    fn per_sample(&self) -> f64 {
        self.ee / self.n.max(1) as f64
    }

    /// The conformal explanation: `z` (as (re, im)) and its `dchi2`.
    fn conformal(&self) -> (Vector2<f64>, f64) {
        if !(self.bb > 0.0) {
            return (Vector2::new(1.0, 0.0), 0.0);
        }
        let z = Vector2::new(1.0 + self.be / self.bb, self.bxe / self.bb);
        (z, (self.be * self.be + self.bxe * self.bxe) / self.bb)
    }

    /// The offset explanation: `c` and its `dchi2`.
    fn offset(&self) -> (Vector2<f64>, f64) {
        if !(self.w > 0.0) {
            return (Vector2::zeros(), 0.0);
        }
        (self.e / self.w, self.e.norm_squared() / self.w)
    }
}

/// Watches every whisker's residuals for a fault.
#[derive(Debug, Clone)]
pub struct FaultWatch {
    options: FaultOptions,
    whiskers: Vec<Whisker>,
    last_us: Option<u64>,
    /// The verdict being held: whisker, kind's name, since when.
    pending: Option<(usize, &'static str, u64)>,
    /// Judgements made (10 Hz steps with the airflow in range).
    steps: u64,
    /// The whiskers of the last judgement: the leave-one-out fits, and
    /// with them the healthy residuals, change when they do.
    used: Vec<usize>,
}

/// The local velocity at whisker `i` under `flows` with the free flow at
/// `(phi, v)`, its derivatives by `phi` and `v`, and the velocity without
/// wakes.
fn velocity(
    model: &ForwardModel,
    i: usize,
    fixed: Option<(f64, f64)>,
    phi: f64,
    v: f64,
) -> (Vector2<f64>, Vector2<f64>, Vector2<f64>, Vector2<f64>) {
    let (mut vel, mut bare) = (Vector2::zeros(), Vector2::zeros());
    if let Some((p1, v1)) = fixed {
        let u1 = unit(p1) * v1;
        vel += u1 * model.factor(i, p1).0;
        bare += u1;
    }
    let (f, df) = model.factor(i, phi);
    let u = unit(phi);
    let up = Vector2::new(-u.y, u.x);
    vel += u * (f * v);
    bare += u * v;
    (vel, (u * df + up * f) * v, u * f, bare)
}

/// The calibrated reading at local velocity `vel`, and the Jacobian of the
/// reading by the velocity.
fn reading(model: &ForwardModel, vel: &Vector2<f64>) -> (Vector2<f64>, Matrix2<f64>) {
    let s = vel.norm();
    if s < 1e-9 {
        return (Vector2::zeros(), Matrix2::zeros());
    }
    let (g, dg) = model.curve(s);
    let h = vel / s;
    let jac = Matrix2::identity() * (g / s) + (h * h.transpose()) * (dg - g / s);
    (h * g, jac)
}

impl FaultWatch {
    /// A watch with these settings.
    pub fn new(options: FaultOptions) -> Self {
        Self {
            options,
            whiskers: vec![],
            last_us: None,
            pending: None,
            steps: 0,
            used: vec![],
        }
    }

    /// The settings.
    pub fn options(&self) -> &FaultOptions {
        &self.options
    }

    /// Judgements made so far (steps at `rate_hz` with the airflow in
    /// range and three whiskers or more).
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Forget every window (after a fault, or a gap).
    pub fn reset(&mut self) {
        for w in &mut self.whiskers {
            w.samples.clear();
        }
        self.pending = None;
    }

    /// Per-axis variance of whisker `i`'s reading `b` at local velocity
    /// `vel` (`bare`: without wakes).
    fn variance(&self, b: &Vector2<f64>, vel: &Vector2<f64>, bare: &Vector2<f64>) -> f64 {
        let o = &self.options;
        let m = b.norm();
        let deficit = if bare.norm() > 1e-9 {
            (1.0 - vel.norm() / bare.norm()).max(0.0)
        } else {
            0.0
        };
        o.noise * o.noise + (o.rel_error * m).powi(2) + (o.wake_error * deficit * m).powi(2)
    }

    /// Fit the free flow to `readings` without the one at `skip`, from
    /// `start`: Gauss-Newton, a few damped steps.
    fn fit_without(
        &self,
        model: &ForwardModel,
        readings: &[Reading],
        skip: usize,
        fixed: Option<(f64, f64)>,
        start: (f64, f64),
    ) -> (f64, f64) {
        let (mut phi, mut v) = start;
        for _ in 0..6 {
            let mut h = Matrix2::zeros();
            let mut g = Vector2::zeros();
            for (k, r) in readings.iter().enumerate() {
                if k == skip {
                    continue;
                }
                let (vel, dphi, dv, bare) = velocity(model, r.index, fixed, phi, v);
                let (b, jb) = reading(model, &vel);
                let w = 1.0 / self.variance(&b, &vel, &bare);
                let j = Matrix2::from_columns(&[jb * dphi, jb * dv]);
                let res = r.b - b;
                h += j.transpose() * j * w;
                g += j.transpose() * res * w;
            }
            h[(0, 0)] *= 1.0 + 1e-3;
            h[(1, 1)] *= 1.0 + 1e-3;
            let Some(step) = h.try_inverse().map(|hi| hi * g) else {
                break;
            };
            // Small steps only: the start is the estimate of all whiskers.
            phi += step.x.clamp(-0.3, 0.3);
            v = (v + step.y.clamp(-0.3 * v.max(1.0), 0.3 * v.max(1.0))).max(0.0);
            if step.x.abs() < 1e-5 && step.y.abs() < 1e-5 {
                break;
            }
        }
        (phi, v)
    }

    /// Look at one frame's readings and the flows of its estimate at `t_us`
    /// (every frame with an estimate; the watch keeps its own rate). The
    /// fault found, once its verdict has held for `hold_s`.
    pub fn observe(
        &mut self,
        t_us: u64,
        readings: &[Reading],
        model: &ForwardModel,
        flows: Flows,
    ) -> Option<Fault> {
        let o = self.options;
        let period = (1e6 / o.rate_hz) as u64;
        if self
            .last_us
            .is_some_and(|l| t_us.saturating_sub(l) + 500 < period && t_us >= l)
        {
            return None;
        }
        self.last_us = Some(t_us);
        let window_us = (o.window_s * 1e6) as u64;
        for w in &mut self.whiskers {
            while w
                .samples
                .front()
                .is_some_and(|q| q.t_us + window_us < t_us || q.t_us > t_us)
            {
                w.samples.pop_front();
            }
        }
        if readings.len() < o.min_whiskers.max(3) {
            return None;
        }
        // The airflow in range.
        let (phi, v) = flows.free;
        if !(phi.is_finite() && v.is_finite()) {
            return None;
        }
        let mut fastest: f64 = 0.0;
        let mut stream = 0.0;
        for r in readings {
            let (vel, _, _, bare) = velocity(model, r.index, flows.fixed, phi, v);
            fastest = fastest.max(vel.norm());
            stream = bare.norm();
        }
        if stream < o.min_airflow_mps || fastest > o.max_airflow_mps {
            return None;
        }
        self.steps += 1;
        let n = readings.iter().map(|r| r.index + 1).max().unwrap_or(0);
        if self.whiskers.len() < n {
            self.whiskers.resize(n, Whisker::default());
        }
        if !readings.iter().map(|r| r.index).eq(self.used.iter().copied()) {
            // Another set of whiskers: every baseline is learned again.
            self.used = readings.iter().map(|r| r.index).collect();
            for w in &mut self.whiskers {
                *w = Whisker::default();
            }
            self.pending = None;
        }
        for (k, r) in readings.iter().enumerate() {
            let (p, s) = self.fit_without(model, readings, k, flows.fixed, flows.free);
            let (vel, _, _, bare) = velocity(model, r.index, flows.fixed, p, s);
            let (b, _) = reading(model, &vel);
            let e = r.b - b;
            if !(e.x.is_finite() && e.y.is_finite()) {
                continue;
            }
            let w = 1.0 / self.variance(&b, &vel, &bare);
            let scale = b.norm().max(0.1);
            let heading = ((phi.rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU
                * HEADING_BINS as f64) as usize)
                .min(HEADING_BINS - 1);
            let speed = match stream {
                s if s < 5.0 => 0,
                s if s < 8.0 => 1,
                _ => 2,
            };
            let k = speed * HEADING_BINS + heading;
            let cap = (o.baseline_s * o.rate_hz).max(1.0) as u32;
            let wh = &mut self.whiskers[r.index];
            let bin = wh.baseline[k];
            if bin.count >= o.baseline_samples {
                wh.samples.push_back(Sample {
                    t_us,
                    b_pred: b,
                    e: e - bin.mean * scale,
                    w,
                });
            }
            if wh.evidence < 0.5 * o.chi2 {
                let bin = &mut wh.baseline[k];
                bin.count = (bin.count + 1).min(cap);
                bin.mean += (e / scale - bin.mean) / bin.count as f64;
            }
        }
        self.judge(t_us, readings)
    }

    /// The verdicts of this step, and the one held long enough.
    fn judge(&mut self, t_us: u64, readings: &[Reading]) -> Option<Fault> {
        let o = self.options;
        let sums: Vec<(usize, Sums)> = readings
            .iter()
            .map(|r| (r.index, Sums::of(&self.whiskers[r.index].samples)))
            .collect();
        let mut best: Option<Fault> = None;
        for (i, s) in &sums {
            self.whiskers[*i].evidence = 0.0;
            if s.n < o.min_samples || (s.span_us as f64) < o.min_span_s * 1e6 {
                continue;
            }
            // What the others leave unexplained.
            let mut others: Vec<f64> = sums
                .iter()
                .filter(|(j, q)| j != i && q.n > 0)
                .map(|(_, q)| q.per_sample())
                .collect();
            others.sort_by(f64::total_cmp);
            let scale = match others.len() {
                0 => 1.0,
                m if m % 2 == 1 => others[m / 2],
                m => 0.5 * (others[m / 2 - 1] + others[m / 2]),
            }
            .max(1.0);
            let (z, dz) = s.conformal();
            let (c, dc) = s.offset();
            self.whiskers[*i].evidence = dz.max(dc) / scale;
            let (kind, d) = if dz >= dc {
                let turn = z.y.atan2(z.x).to_degrees();
                let gain = z.norm();
                if turn.abs() >= o.min_turn_deg {
                    (FaultKind::Turned(turn), dz)
                } else if (gain - 1.0).abs() >= o.min_gain {
                    (FaultKind::Gain(gain), dz)
                } else {
                    continue;
                }
            } else if c.norm() >= o.min_offset {
                (FaultKind::Offset(c), dc)
            } else {
                continue;
            };
            let chi2 = d / scale;
            if chi2 < o.chi2 || best.is_some_and(|b| b.chi2 >= chi2) {
                continue;
            }
            best = Some(Fault {
                index: *i,
                kind,
                chi2,
            });
        }
        let Some(f) = best else {
            self.pending = None;
            return None;
        };
        let key = (f.index, f.kind.name());
        match self.pending {
            Some((i, k, since)) if (i, k) == key => {
                if t_us.saturating_sub(since) as f64 >= o.hold_s * 1e6 {
                    self.reset();
                    return Some(f);
                }
            }
            _ => self.pending = Some((key.0, key.1, t_us)),
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::estimator::ModelParams;
    use crate::core::geometry::Geometry;
    use crate::core::signal::SpeedLaw;

    /// Model readings of a flow swinging to and fro, one whisker altered by
    /// `alter` from 20 s: the verdict and when (s after 20), over 40 s at
    /// 100 Hz.
    fn run(alter: impl Fn(Vector2<f64>) -> Vector2<f64>, whisker: usize) -> Option<(Fault, f64)> {
        let wake = ModelParams::default();
        let m = ForwardModel::new(Geometry::default_2x2(), wake, SpeedLaw::default());
        let mut w = FaultWatch::new(FaultOptions::default());
        for k in 0..4000u64 {
            let t = k as f64 / 100.0;
            let phi = 1.0 + 0.8 * (0.5 * t).sin();
            let v = 6.0 + (0.7 * t).sin();
            let rs: Vec<Reading> = m
                .response(&[(phi, v)])
                .into_iter()
                .enumerate()
                .map(|(i, b)| Reading::xy(i, if i == whisker && t >= 20.0 { alter(b) } else { b }))
                .collect();
            let flows = Flows {
                fixed: None,
                free: (phi, v),
            };
            if let Some(f) = w.observe(k * 10_000, &rs, &m, flows) {
                return Some((f, t - 20.0));
            }
        }
        None
    }

    #[test]
    fn each_kind_is_named_and_a_whole_array_is_not() {
        assert_eq!(run(|b| b, 0), None);
        let rot = nalgebra::Rotation2::new(15f64.to_radians());
        let (f, t) = run(|b| rot * b, 2).unwrap();
        assert_eq!(f.index, 2);
        assert!(
            matches!(f.kind, FaultKind::Turned(d) if (8.0..16.0).contains(&d)),
            "{f:?}"
        );
        assert!((0.0..5.0).contains(&t), "{t}");
        let (f, _) = run(|b| b * 0.7, 1).unwrap();
        assert!(
            matches!(f.kind, FaultKind::Gain(g) if (0.65..0.85).contains(&g)),
            "{f:?}"
        );
        assert_eq!((f.index, f.kind.name()), (1, "gain dropped"));
        let (f, _) = run(|b| b + Vector2::new(0.04, -0.03), 3).unwrap();
        assert_eq!((f.index, f.kind.name()), (3, "offset drifted"));
        assert!(
            matches!(f.kind, FaultKind::Offset(c) if (0.03..0.055).contains(&c.norm())),
            "{f:?}"
        );
        assert_eq!(FaultKind::Gain(0.69).short(), "gain -31 %");
        assert_eq!(FaultKind::Turned(-16.6).short(), "turned ~17 deg");
    }

    #[test]
    fn options_are_checked() {
        assert!(FaultOptions::default().validate().is_ok());
        let bad = FaultOptions {
            min_airflow_mps: 13.0,
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().contains("min_airflow_mps"));
        let bad = FaultOptions {
            noise: 0.0,
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().contains("noise"));
    }
}
