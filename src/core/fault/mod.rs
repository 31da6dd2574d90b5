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
//!    to the reading, and taken off; a bin is judged once it holds
//!    `baseline_samples` (its mean; then an average over `baseline_s` of
//!    samples in the bin). A sample is learned only once it has left the
//!    window with no evidence of a fault since it was taken (at least
//!    half the threshold), so a fault whose evidence grows is not learned
//!    as healthy. A whisker faulty from the start is not found. The
//!    baselines start again when the whiskers reading change.
//!
//!    **Its noise.** Each reading's variance per axis is
//!    `noise^2 + (rel_error |b_pred|)^2 + (wake_error d |b_pred|)^2`, `d`
//!    the whisker's velocity deficit in the model's wakes (where the model
//!    is least sure); the others' fits are weighted the same way. The
//!    residual's covariance adds what the others' fit leaves uncertain of
//!    the prediction (`J C J^T`, `C` the fit's covariance, `J` the
//!    prediction's Jacobian by the flow): with it, the leave-one-out
//!    statistic of whisker `n` is the likelihood ratio of "whisker `n` is
//!    off" against "none is", so of the whiskers the faulty one explains
//!    most, and a neighbour whose prediction rests on it explains less
//!    (its own prediction is uncertain along the directions it pollutes).
//! 3. **Over a sliding window** (`window_s`, 8 s), explanations of the
//!    residuals by weighted least squares ([`window`]): *conformal*,
//!    `b_meas = z b_pred` with `z = g e^(i beta)` (a gain `g` and a turn
//!    `beta`), *offset*, `b_meas = b_pred + c`, and both together. Each
//!    explains `dchi2 = chi2(no fault) - chi2(its fit)`.
//! 4. **The healthy null.** Readings averaged over frames, gusts that last
//!    longer than a sample, and the baselines' own error make a healthy
//!    window's `dchi2` larger than its two degrees of freedom say (by the
//!    samples a window holds over the independent ones); a pessimistic
//!    noise setting makes it smaller. So what a healthy window explains
//!    (`dchi2 / 2`, the null, 1 for independent samples and the noise
//!    settings right) is learned in flight from every whisker's window
//!    (without the largest, set right for it: [`trimmed_null`]) at steps
//!    where no whisker shows evidence; the noise settings' 1 counts as
//!    `null_s` of judgements. Each `dchi2` is judged in units of it,
//!    so the threshold is a chi-square with two degrees of freedom:
//!    `chi2` 25 leaves `exp(-12.5)`, 4e-6, to chance per independent
//!    window; an hour holds 450 windows of 8 s, for four whiskers and two
//!    explanations about 3,600, so about one false verdict in 70 hours.
//! 5. **The verdict.** The whisker whose evidence (the better
//!    explanation's `dchi2` over the null) is largest, at least `chi2`,
//!    and its window having grown this step. Its kind is told from the
//!    samples since the fault began (where the samples after it are
//!    explained best, on a half-second grid; the window before mixes the
//!    healthy reading in): one explanation must explain `kind_chi2` more
//!    than the other, which the samples do only when the flow turned or
//!    changed speed in them (with one flow, `b_pred` is the same in every
//!    sample and a gain reads as an offset); its effect at least its
//!    minimum: a turn of `min_turn_deg` (then *heading turned*, whatever
//!    the gain), else a gain off by `min_gain` (0.2: *gain dropped*, *gain
//!    rose*); an offset of `min_offset` calibrated units (1.0 = the full
//!    response: *offset drifted*). A change too recent to have
//!    `min_samples` over `min_span_s` after it waits. The window must hold
//!    `min_samples` samples over at least `min_span_s`.
//! 6. **One at a time.** The verdict is named once it has stood on
//!    `hold_s` of the whisker's new samples, and not while another
//!    whisker, unjudged at the step, showed more evidence within the
//!    window. Then every window starts again (the others' held samples
//!    were judged with the faulty whisker in their fits).
//!
//! A whisker named stays out until the service restarts: a whisker that
//! bent or drifted in flight needs a new calibration, and one that reads
//! right again for a while may not stay so. The caller leaves it out (the
//! service takes its samples out of the frames, as for a stuck whisker).

use crate::core::angle::unit;
use crate::core::estimator::{ForwardModel, Reading};
use nalgebra::{Matrix2, Vector2};
use std::collections::VecDeque;
use window::{Explained, Sample};

pub use options::FaultOptions;

mod options;
mod window;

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
    /// The verdict's `dchi2`, in units of the healthy null.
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
    /// Samples learned, up to `baseline_samples` (then an exponential
    /// average).
    count: u32,
}

#[derive(Debug, Clone)]
struct Whisker {
    samples: VecDeque<Sample>,
    baseline: [Bin; BASELINE_BINS],
    /// The last step's best `dchi2` over the healthy null.
    evidence: f64,
    /// The last judged window's evidence, and when.
    last: Option<(u64, f64)>,
    /// When the evidence was last above half the threshold.
    high_us: Option<u64>,
    /// Relative residuals waiting to be learned into their bins: time,
    /// bin.
    to_learn: VecDeque<(u64, usize, Vector2<f64>)>,
}

impl Default for Whisker {
    fn default() -> Self {
        Self {
            samples: VecDeque::new(),
            baseline: [Bin::default(); BASELINE_BINS],
            evidence: 0.0,
            last: None,
            high_us: None,
            to_learn: VecDeque::new(),
        }
    }
}

/// What a healthy whisker's window explains, on average: each
/// explanation's mean `dchi2` over two (its parameters), learned from
/// every whisker's windows while none shows evidence of a fault. With
/// independent samples and the noise settings right it is 1; readings
/// averaged over frames, gusts that last, and the baseline's own error
/// raise it (it is `N / N_eff`, the samples a window holds over the
/// independent ones), a pessimistic noise setting lowers it.
#[derive(Debug, Clone, Copy)]
struct Null {
    conformal: f64,
    offset: f64,
    /// Steps learned (capped: then an exponential average).
    count: u32,
}

impl Default for Null {
    fn default() -> Self {
        Self {
            conformal: 1.0,
            offset: 1.0,
            count: 0,
        }
    }
}

/// The null of one step from the whiskers' `dchi2`s: their mean over two
/// (`dchi2 / 2` of a healthy window is exponential, its mean the null)
/// without the largest (a faulty whisker's, before it is found, would
/// raise the null that judges it), set right for what dropping the
/// largest of `m` exponentials takes off (the expected `k`-th smallest of
/// `m` is the sum of `1 / (m - j)` for `j < k`).
fn trimmed_null(dchi2: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = dchi2.map(|d| d / 2.0).collect();
    v.sort_by(f64::total_cmp);
    let m = v.len();
    if m < 2 {
        return v.first().copied().unwrap_or(1.0);
    }
    let expected: f64 = (1..m)
        .map(|k| (0..k).map(|j| 1.0 / (m - j) as f64).sum::<f64>())
        .sum();
    v[..m - 1].iter().sum::<f64>() / expected
}

/// The least null: the noise settings may be this much pessimistic (in
/// variance), no more (a model-perfect array would otherwise name a
/// rounding error).
const NULL_FLOOR: f64 = 0.1;

/// Watches every whisker's residuals for a fault.
#[derive(Debug, Clone)]
pub struct FaultWatch {
    options: FaultOptions,
    whiskers: Vec<Whisker>,
    null: Null,
    last_us: Option<u64>,
    /// The verdict being held: whisker, kind's name, the new samples it
    /// has stood on.
    pending: Option<(usize, &'static str, u32)>,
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

/// Whisker `i`'s predicted reading with the free flow at `(phi, v)`, its
/// Jacobian by `(phi, v)`, and its per-axis variance (`variance`).
struct Predicted {
    b: Vector2<f64>,
    jac: Matrix2<f64>,
    var: f64,
}

impl FaultWatch {
    /// A watch with these settings.
    pub fn new(options: FaultOptions) -> Self {
        Self {
            options,
            whiskers: vec![],
            null: Null::default(),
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

    /// Per-axis variance of a reading `b` at local velocity `vel`
    /// (`bare`: without wakes).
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

    /// Whisker `i`'s prediction at the free flow `(phi, v)`.
    fn predict(
        &self,
        model: &ForwardModel,
        i: usize,
        fixed: Option<(f64, f64)>,
        phi: f64,
        v: f64,
    ) -> Predicted {
        let (vel, dphi, dv, bare) = velocity(model, i, fixed, phi, v);
        let (b, jb) = reading(model, &vel);
        Predicted {
            b,
            jac: Matrix2::from_columns(&[jb * dphi, jb * dv]),
            var: self.variance(&b, &vel, &bare),
        }
    }

    /// Fit the free flow to `readings` without the one at `skip`, from
    /// `start`: Gauss-Newton, a few damped steps. The flow, and the
    /// covariance of its `(phi, v)` (the normal matrix's inverse).
    fn fit_without(
        &self,
        model: &ForwardModel,
        readings: &[Reading],
        skip: usize,
        fixed: Option<(f64, f64)>,
        start: (f64, f64),
    ) -> Option<((f64, f64), Matrix2<f64>)> {
        let (mut phi, mut v) = start;
        let mut cov = None;
        for _ in 0..6 {
            let mut h = Matrix2::zeros();
            let mut g = Vector2::zeros();
            for (k, r) in readings.iter().enumerate() {
                if k == skip {
                    continue;
                }
                let p = self.predict(model, r.index, fixed, phi, v);
                let w = 1.0 / p.var;
                h += p.jac.transpose() * p.jac * w;
                g += p.jac.transpose() * (r.b - p.b) * w;
            }
            cov = h.try_inverse();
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
        Some(((phi, v), cov?))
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
            self.null = Null::default();
            self.pending = None;
        }
        let heading = ((phi.rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU * HEADING_BINS as f64)
            as usize)
            .min(HEADING_BINS - 1);
        let speed = match stream {
            s if s < 5.0 => 0,
            s if s < 8.0 => 1,
            _ => 2,
        };
        let bin_k = speed * HEADING_BINS + heading;
        let cap = (o.baseline_s * o.rate_hz).max(1.0) as u32;
        for (k, r) in readings.iter().enumerate() {
            let Some(((p, s), cov)) = self.fit_without(model, readings, k, flows.fixed, flows.free) else {
                continue;
            };
            let pred = self.predict(model, r.index, flows.fixed, p, s);
            let e = r.b - pred.b;
            // The residual's covariance: the whisker's own, and what the
            // others' fit leaves uncertain of its prediction.
            let c = Matrix2::identity() * pred.var + pred.jac * cov * pred.jac.transpose();
            let (Some(w), true) = (c.try_inverse(), e.x.is_finite() && e.y.is_finite()) else {
                continue;
            };
            let scale = pred.b.norm().max(0.1);
            let wh = &mut self.whiskers[r.index];
            let bin = wh.baseline[bin_k];
            if bin.count >= o.baseline_samples {
                wh.samples.push_back(Sample {
                    t_us,
                    b_pred: pred.b,
                    e: e - bin.mean * scale,
                    w,
                });
            }
            // Learned once it has left the window with no evidence of a
            // fault since it was taken: a fault is not learned as healthy
            // while its evidence grows.
            wh.to_learn.push_back((t_us, bin_k, e / scale));
            while let Some(&(t, k, rel)) = wh.to_learn.front() {
                if t + window_us > t_us && t <= t_us {
                    break;
                }
                wh.to_learn.pop_front();
                if wh.high_us.is_some_and(|h| h >= t) || t > t_us {
                    continue;
                }
                let bin = &mut wh.baseline[k];
                bin.count = (bin.count + 1).min(cap);
                bin.mean += (rel - bin.mean) / bin.count as f64;
            }
        }
        self.judge(t_us, readings)
    }

    /// The verdicts of this step, and the one held long enough.
    fn judge(&mut self, t_us: u64, readings: &[Reading]) -> Option<Fault> {
        let o = self.options;
        let mut null = self.null;
        null.conformal = null.conformal.max(NULL_FLOOR);
        null.offset = null.offset.max(NULL_FLOOR);
        let windows: Vec<(usize, Explained)> = readings
            .iter()
            .map(|r| (r.index, Explained::of(&self.whiskers[r.index].samples)))
            .filter(|(_, x)| x.n >= o.min_samples && x.span_us as f64 >= o.min_span_s * 1e6)
            .collect();
        // The strongest evidence, and its verdict if the window tells the
        // kind.
        let mut best: Option<(f64, Option<Fault>)> = None;
        for w in &mut self.whiskers {
            w.evidence = 0.0;
        }
        for (i, x) in &windows {
            let evidence = (x.conformal.1 / null.conformal).max(x.offset.1 / null.offset);
            let wh = &mut self.whiskers[*i];
            wh.evidence = evidence;
            wh.last = Some((t_us, evidence));
            if evidence >= 0.5 * o.chi2 {
                wh.high_us = Some(t_us);
            }
            // A verdict stands on new samples only: one whose window has
            // not grown this step (its bins not learned, say) is not
            // judged again on what it held.
            let fresh = wh.samples.back().is_some_and(|q| q.t_us == t_us);
            if !fresh || evidence < o.chi2 || best.is_some_and(|b| b.0 >= evidence) {
                continue;
            }
            let fault = self.kind(*i, &null).map(|kind| Fault {
                index: *i,
                kind,
                chi2: evidence,
            });
            best = Some((evidence, fault));
        }
        self.learn_null(&windows);
        // Not while another whisker, unjudged this step (too few samples
        // in learned bins), showed more within the window: the fault may
        // be its, and this one's evidence its pollution.
        let window_us = (o.window_s * 1e6) as u64;
        if let Some((e, Some(f))) = best {
            let outdone =
                self.whiskers.iter().enumerate().any(|(j, w)| {
                    j != f.index && w.last.is_some_and(|(t, d)| t + window_us >= t_us && d > e)
                });
            if outdone {
                self.pending = None;
                return None;
            }
        }
        // The verdict held stands until the whisker's next new sample
        // says otherwise; it is named once it has stood on `hold_s` of
        // them.
        if let Some((i, _, _)) = self.pending {
            if self.whiskers[i].samples.back().is_none_or(|q| q.t_us != t_us) {
                return None;
            }
        }
        let Some(f) = best.and_then(|b| b.1) else {
            if best.is_none() {
                self.pending = None;
            }
            return None;
        };
        let key = (f.index, f.kind.name());
        match &mut self.pending {
            Some((i, k, held)) if (*i, *k) == key => {
                *held += 1;
                if *held as f64 >= o.hold_s * o.rate_hz {
                    self.reset();
                    return Some(f);
                }
            }
            _ => self.pending = Some((key.0, key.1, 1)),
        }
        None
    }

    /// The kind of whisker `i`'s fault, told from the samples since it
    /// began (the window before mixes the healthy reading in, which
    /// neither explanation fits), if they tell it: one explanation must
    /// beat the other by `kind_chi2`, and its effect reach its minimum.
    /// Where it began is where the samples from then on are explained
    /// best (the change point's likelihood ratio), on a grid of half a
    /// second.
    fn kind(&self, i: usize, null: &Null) -> Option<FaultKind> {
        let o = self.options;
        let samples = &self.whiskers[i].samples;
        let stride = ((0.5 * o.rate_hz).round() as usize).max(1);
        let mut x: Option<Explained> = None;
        let mut score = f64::NEG_INFINITY;
        for start in (0..samples.len().saturating_sub(stride)).step_by(stride) {
            let after: VecDeque<Sample> = samples.range(start..).copied().collect();
            let y = Explained::of(&after);
            let s = (y.conformal.1 / null.conformal).max(y.offset.1 / null.offset);
            if s > score {
                (x, score) = (Some(y), s);
            }
        }
        // A change too recent to have samples enough after it: not yet.
        let x = x.filter(|x| x.n >= o.min_samples && x.span_us as f64 >= o.min_span_s * 1e6)?;
        // What each explains beyond the other.
        let more_conformal = (x.both - x.offset.1) / null.conformal;
        let more_offset = (x.both - x.conformal.1) / null.offset;
        let (z, c) = (x.conformal.0, x.offset.0);
        let turn = z.y.atan2(z.x).to_degrees();
        if more_conformal >= o.kind_chi2 && more_conformal >= more_offset {
            if turn.abs() >= o.min_turn_deg {
                Some(FaultKind::Turned(turn))
            } else if (z.norm() - 1.0).abs() >= o.min_gain {
                Some(FaultKind::Gain(z.norm()))
            } else {
                None
            }
        } else if more_offset >= o.kind_chi2 && c.norm() >= o.min_offset {
            Some(FaultKind::Offset(c))
        } else {
            None
        }
    }

    /// Learn the healthy null from this step's windows, if no whisker
    /// shows evidence of a fault (judged against the null so far: at first
    /// the noise settings' 1).
    fn learn_null(&mut self, windows: &[(usize, Explained)]) {
        let o = self.options;
        let quiet = windows
            .iter()
            .all(|(i, _)| self.whiskers[*i].evidence < 0.5 * o.chi2);
        if windows.is_empty() || !quiet {
            return;
        }
        let dz = trimmed_null(windows.iter().map(|(_, x)| x.conformal.1));
        let dc = trimmed_null(windows.iter().map(|(_, x)| x.offset.1));
        let cap = (o.baseline_s * o.rate_hz).max(1.0) as u32;
        // The noise settings' 1 counts as `null_s` of judgements.
        let k = (self.null.count + 1).min(cap) as f64 + o.null_s * o.rate_hz;
        let n = &mut self.null;
        n.count = (n.count + 1).min(cap);
        n.conformal += (dz - n.conformal) / k;
        n.offset += (dc - n.offset) / k;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::estimator::ModelParams;
    use crate::core::geometry::Geometry;
    use crate::core::signal::SpeedLaw;

    /// Model readings of a flow swinging to and fro, one whisker altered by
    /// `alter` from 40 s (the null learned): the verdict and when (s after
    /// 40), over 60 s at 100 Hz.
    fn run(alter: impl Fn(Vector2<f64>) -> Vector2<f64>, whisker: usize) -> Option<(Fault, f64)> {
        let wake = ModelParams::default();
        let m = ForwardModel::new(Geometry::default_2x2(), wake, SpeedLaw::default());
        let mut w = FaultWatch::new(FaultOptions::default());
        for k in 0..6000u64 {
            let t = k as f64 / 100.0;
            let phi = 1.0 + 0.8 * (0.5 * t).sin();
            let v = 6.0 + (0.7 * t).sin();
            let rs: Vec<Reading> = m
                .response(&[(phi, v)])
                .into_iter()
                .enumerate()
                .map(|(i, b)| Reading::xy(i, if i == whisker && t >= 40.0 { alter(b) } else { b }))
                .collect();
            let flows = Flows {
                fixed: None,
                free: (phi, v),
            };
            if let Some(f) = w.observe(k * 10_000, &rs, &m, flows) {
                return Some((f, t - 40.0));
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
    fn the_null_leaves_out_the_largest_and_is_set_right_for_it() {
        // The expected order statistics of four exponentials of mean 1,
        // as `dchi2`: the null is 1, whatever the largest.
        let e = [0.25, 0.25 + 1.0 / 3.0, 0.25 + 1.0 / 3.0 + 0.5];
        for largest in [2.0 + 1.0 / 12.0, 100.0] {
            let d = e.into_iter().chain([largest]).map(|x| 2.0 * x);
            assert!((trimmed_null(d) - 1.0).abs() < 1e-12);
        }
    }
}
