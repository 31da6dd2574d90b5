//! The service's pure core: frames and telemetry in, wind estimates out.
//!
//! No I/O, no clock: every input carries its own time (microseconds on the
//! companion's monotonic clock), so `run` drives it live and `replay` drives
//! it from a log, as fast as the machine allows, through the same code.
//!
//! ## Which method, when
//! - **`auto`, the rule** (the default; `fit` is the same): the service
//!   tells one air mass from two distinct sources. With fresh telemetry
//!   there are two hypotheses with two free parameters each: one flow of
//!   any heading and speed (`fit0`), and the drone's own motion, known,
//!   plus one free flow (`fit1`). At `[service] rule_hz` (10 Hz) both are
//!   fitted to the same readings and `d = ln(RSS0 / RSS1)` (each frame's
//!   clamped to +-[`RULE_CLAMP`]) is smoothed (an exponential average,
//!   time constant [`RULE_TAU_S`]); above [`RULE_ON`] the core treats the
//!   air as two sources, below [`RULE_OFF`] as one air mass (hysteresis, so
//!   it does not flicker). It starts at one air mass. Hovering, the two
//!   hypotheses coincide and so do their winds.
//!   - one air mass, telemetry fresh: the **triangle**;
//!   - two sources, telemetry fresh: **fit1**, flow 1 from telemetry;
//!   - telemetry stale: the rule cannot ask without the ground velocity
//!     and holds its verdict: **fit2** for two sources; **Method 2** for
//!     one air mass, where one relative airflow says nothing about the
//!     wind and Method 2's accuracy floor (the wind speed itself) says so.
//! - **Triangle** (`triangle`): in one air mass the array feels a single
//!   relative airflow `r = w - v_ground`, estimated by the one-flow model
//!   fit (`fit0`: heading and speed, the wakes and the sensor's compression
//!   modelled); the wind is `w = R r + v_ground` (see
//!   [`crate::frames::wind_ned`]). No estimate while telemetry is stale.
//! - **Method 1** (`method1`, fresh telemetry): the paper's Method 1 for two
//!   distinct sources, phi1 and v1 from `-R^T v_ground`; the wind is flow 2.
//! - **Method 2** (stale telemetry under `method1`, or always under
//!   `method2`): blind; flow 2 rotated to NED with the newest attitude
//!   known. Its accuracy says how little that is worth.
//! - **fit1** (`fit1`, fresh telemetry): the model fit with flow 1 from
//!   `-R^T v_ground` (phi1 and v1); the wind is flow 2.
//! - **fit2** (stale telemetry under `fit1`, or always under `fit2`): the
//!   blind model fit; the wind is flow 2, the stronger flow, rotated to NED
//!   with the newest attitude known.
//!
//! ## Accuracy (`horiz_accuracy`)
//! The 1-sigma variability over the output window, combined in quadrature
//! with a per-method floor, each measured on the simulator by `eval` or the
//! service tests: triangle `0.3 m/s + 10 %` of the relative airspeed (set
//! for the `single` estimator, whose heading RMSE is 5 deg; kept for
//! `fit0`, whose triangle errors the rule's test measures at 0.01-0.91 m/s);
//! Method 1 `30 %` of the wind speed (its phi2 RMSE of 10-17 deg);
//! Method 2 the wind speed itself, at least 1 m/s (its headings are off by
//! 40-90 deg RMS). For `fit1` and `fit2` the per-estimate 1-sigma comes from
//! the fit's covariance instead: `sigma = sqrt(trace(J C J^T))` of the wind
//! vector `v2 u(phi2)` (C the covariance of phi2 and v2); `var_horiz` is the
//! RMS of it over the window, and `horiz_accuracy` combines it with the
//! spread in quadrature.

use crate::calibration::Calibration;
use crate::config::{Config, ServiceMethod};
use crate::estimator::{Estimate, Estimator, Fit, FitKind, Flow1, ForwardModel, Method1, Method2, Reading};
use crate::frames::{flow1_array, wind_ned, Attitude};
use crate::link::codec::{Incoming, WindOut};
use crate::pipeline::{Frame, Front, Pipeline};
use crate::telemetry::{Telemetry, VehicleState, VelocitySource};
use nalgebra::{Vector2, Vector3};
use std::collections::VecDeque;

/// The method behind one estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InUse {
    /// The wind triangle.
    Triangle,
    /// The paper's Method 1.
    Method1,
    /// The paper's Method 2 (blind).
    Method2,
    /// The model fit, flow 1 from telemetry.
    Fit1,
    /// The model fit, blind.
    Fit2,
}

/// The fewest estimates with a wind in the output window for a wind to go
/// out.
pub const MIN_OUTPUT_ESTIMATES: usize = 3;

/// Telemetry older than `[service] stale_s` still serves (bridged) while
/// what the vehicle's measured motion could have changed in the gap stays
/// within this, m/s ([`Core::usable_telemetry`]).
pub const BRIDGE_MPS: f64 = 1.5;
/// And never longer than this, s.
pub const BRIDGE_MAX_S: f64 = 2.0;
/// `var_horiz` is the RMS variation of the 1 Hz low-passed wind over this
/// span, s (the spec's "variability of wind in XY, RMS of a 1 Hz lowpassed
/// wind estimate").
pub const VARIABILITY_S: f64 = 10.0;
/// Before the low-passed wind spans this, s, `var_horiz` is NaN (unknown).
pub const VARIABILITY_MIN_S: f64 = 2.0;

/// Time constant of the rule's smoothing, s.
pub const RULE_TAU_S: f64 = 0.5;
/// The rule switches to two sources when its smoothed statistic
/// `ln(RSS one flow / RSS two sources)` rises above this.
pub const RULE_ON: f64 = 0.5;
/// The rule switches back to one air mass below this.
pub const RULE_OFF: f64 = -0.5;
/// One frame's statistic is clamped to +-this before smoothing, so no
/// single bad frame decides.
pub const RULE_CLAMP: f64 = 3.0;

impl InUse {
    /// Name for logs and CSV.
    pub fn name(&self) -> &'static str {
        match self {
            InUse::Triangle => "triangle",
            InUse::Method1 => "method1",
            InUse::Method2 => "method2",
            InUse::Fit1 => "fit1",
            InUse::Fit2 => "fit2",
        }
    }

    /// The method of an FS_METHOD code.
    pub fn from_code(code: f32) -> Option<InUse> {
        [
            InUse::Triangle,
            InUse::Method1,
            InUse::Method2,
            InUse::Fit1,
            InUse::Fit2,
        ]
        .into_iter()
        .find(|m| m.code() == code)
    }

    /// Code sent as NAMED_VALUE_FLOAT FS_METHOD.
    pub fn code(&self) -> f32 {
        match self {
            InUse::Triangle => 1.0,
            InUse::Method1 => 2.0,
            InUse::Method2 => 3.0,
            InUse::Fit1 => 4.0,
            InUse::Fit2 => 5.0,
        }
    }
}

/// One wind estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindEstimate {
    /// Time of the frame it came from, us.
    pub time_us: u64,
    /// Method.
    pub method: InUse,
    /// Wind toward (north, east), m/s; `None` without any attitude to
    /// rotate a blind estimate with.
    pub wind_ne: Option<Vector2<f64>>,
    /// Flow 1 heading in the array frame, deg (the relative airflow for
    /// the triangle).
    pub phi1_deg: Option<f64>,
    /// Flow 2 heading in the array frame, deg.
    pub phi2_deg: Option<f64>,
    /// The accuracy floor of the method for this estimate, m/s (for the
    /// fits: the 1-sigma from the covariance).
    pub floor_mps: f64,
    /// The fastest local flow the estimate's flows put at any whisker
    /// through the forward model, m/s (`None` without speeds).
    pub airflow_mps: Option<f64>,
}

/// Something worth saying once (log and STATUSTEXT).
#[derive(Debug, Clone, PartialEq)]
pub enum CoreEvent {
    /// The method in use changed.
    Method {
        /// Now.
        to: InUse,
        /// Why.
        reason: &'static str,
    },
    /// The array tilt is too steep for the triangle.
    Tilt,
    /// The airflow went past what the array can measure (`[service]
    /// max_airflow_mps`): no wind until it is back.
    PastRange {
        /// The airflow or ground speed that was too fast, m/s.
        speed_mps: f64,
        /// The limit, m/s.
        limit_mps: f64,
    },
    /// The airflow is back in range.
    InRange,
}

/// What the core has counted.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CoreStats {
    /// Frames fed.
    pub frames: u64,
    /// Estimates made.
    pub estimates: u64,
    /// Frames with fewer than two usable whiskers.
    pub too_few_whiskers: u64,
    /// Frames without an estimate for another reason.
    pub no_estimate: u64,
    /// Steps of the rule (`auto`): one-flow and two-source fits compared.
    pub rule_fits: u64,
    /// Estimates refused: past `max_airflow_mps`, or since, until back in
    /// range for an output window.
    pub past_range: u64,
}

/// The core.
pub struct Core {
    front: Front,
    m1: Method1,
    m2: Method2,
    fit1: Fit,
    fit2: Fit,
    /// The one-flow fit, for the rule and the triangle.
    fit0: Fit,
    /// The last one-flow estimate (heading rad, speed) and when the full
    /// search last ran, for tracking between full searches.
    track0: Option<(f64, f64)>,
    last_full0: Option<u64>,
    /// The rule's smoothed statistic, and its state.
    rule_stat: f64,
    rule_two: bool,
    last_t: Option<u64>,
    rule_us: u64,
    telemetry: Telemetry,
    method: ServiceMethod,
    stale_us: u64,
    mount_yaw: f64,
    window_us: u64,
    recent: VecDeque<WindEstimate>,
    in_use: Option<InUse>,
    /// Whether telemetry serves the estimates (hysteresis: see
    /// [`Core::usable_telemetry`]).
    tel_ok: bool,
    /// The airflow of the last estimate that had one, m/s (the yaw part of
    /// the bridging bound).
    last_airflow: Option<f64>,
    /// The 1 Hz low-passed wind (time, north-east) and its recent history,
    /// for `var_horiz`.
    lowpass: Option<(u64, Vector2<f64>)>,
    lowpassed: VecDeque<(u64, Vector2<f64>)>,
    events: Vec<CoreEvent>,
    tilted: bool,
    stats: CoreStats,
    /// The forward model (the estimates' local speeds).
    forward: ForwardModel,
    /// `[service] max_airflow_mps`, resolved, m/s.
    max_airflow: f64,
    /// Whether the airflow is past the range: since the last refusal, until
    /// estimates have been in range for an output window (`back_since`).
    past_range: bool,
    back_since: Option<u64>,
    /// The wind of the last estimate accepted (north, east), m/s.
    last_wind: Option<Vector2<f64>>,
    /// Over the last output window: when, and whether past the range.
    range_seen: VecDeque<(u64, bool)>,
    /// The z readings' airflow of every frame of the output window.
    bz_seen: VecDeque<(u64, f64)>,
    /// Over the output window: when a whisker (its index) read what no
    /// airflow in range gives, and the airflow that says at least, m/s
    /// ([`Core::rail_airflow`]).
    rail_seen: VecDeque<(u64, usize, f64)>,
    /// Twice the in-plane response's peak, calibrated units: a larger
    /// reading comes only from past the response's zero (infinite without
    /// compression).
    big_reading: f64,
}

impl Core {
    /// A core for this config and calibration.
    pub fn new(config: &Config, calibration: Calibration) -> Self {
        let model = Pipeline::model(config, &calibration);
        let forward = ForwardModel::new(model.geometry.clone(), model.wake, model.speed_law);
        let opts = config.file.estimator.options();
        let s = &config.file.service;
        let turntable = model.turntable.clone();
        let big_reading = match forward.peak_speed() {
            p if p.is_finite() => 2.0 * forward.curve(p).0,
            _ => f64::INFINITY,
        };
        let mut core = Self {
            m1: Method1::new(model.clone(), opts),
            m2: Method2::new(model.clone(), opts),
            fit1: Fit::with_forward(FitKind::One, forward.clone(), model.fit),
            fit2: Fit::with_forward(FitKind::Two, forward.clone(), model.fit),
            fit0: Fit::with_forward(FitKind::Zero, forward.clone(), model.fit),
            max_airflow: if s.max_airflow_mps > 0.0 {
                s.max_airflow_mps
            } else {
                forward.zero_speed()
            },
            forward,
            past_range: false,
            back_since: None,
            last_wind: None,
            range_seen: VecDeque::new(),
            bz_seen: VecDeque::new(),
            rail_seen: VecDeque::new(),
            big_reading,
            rule_stat: 0.0,
            track0: None,
            last_full0: None,
            rule_two: false,
            last_t: None,
            rule_us: (1e6 / s.rule_hz) as u64,
            front: Front::new(calibration, config.file.signal.window),
            telemetry: Telemetry::new(),
            method: s.method,
            stale_us: (s.stale_s * 1e6) as u64,
            mount_yaw: s.mount_yaw_deg.to_radians(),
            window_us: (s.output_window_s * 1e6) as u64,
            recent: VecDeque::new(),
            in_use: None,
            tel_ok: false,
            last_airflow: None,
            lowpass: None,
            lowpassed: VecDeque::new(),
            events: vec![],
            tilted: false,
            stats: CoreStats::default(),
        };
        // The fits see readings along the local flow (the paper's methods
        // are left as the paper has them).
        for f in [&mut core.fit0, &mut core.fit1, &mut core.fit2] {
            f.set_turntable(turntable.clone());
        }
        core
    }

    /// The telemetry history.
    pub fn telemetry(&self) -> &Telemetry {
        &self.telemetry
    }

    /// Counters.
    pub fn stats(&self) -> &CoreStats {
        &self.stats
    }

    /// The method in use now, once there has been an estimate.
    pub fn in_use(&self) -> Option<InUse> {
        self.in_use
    }

    /// The rule's state (`auto`): whether it holds the air to be two
    /// sources, and its smoothed statistic `ln(RSS0 / RSS1)`.
    pub fn rule(&self) -> (bool, f64) {
        (self.rule_two, self.rule_stat)
    }

    /// Feed a decoded message that arrived at `t_us`.
    pub fn on_incoming(&mut self, t_us: u64, msg: &Incoming) {
        match msg {
            Incoming::Attitude(a) => self.telemetry.push_attitude(t_us, *a),
            Incoming::LocalVelocity(v) => self.telemetry.push_velocity(t_us, *v, VelocitySource::Local),
            Incoming::GlobalPosition { v_ned, alt_m } => {
                self.telemetry.push_velocity(t_us, *v_ned, VelocitySource::Global);
                self.telemetry.push_altitude(t_us, *alt_m);
            }
            Incoming::NavStatus {
                estimator,
                velocity_valid,
            } => self.telemetry.push_nav_status(t_us, *estimator, *velocity_valid),
            _ => {}
        }
    }

    /// Forget the telemetry (the autopilot rebooted): estimates wait for it
    /// to be fresh again.
    pub fn reset_telemetry(&mut self) {
        self.telemetry.clear();
        self.tel_ok = false;
    }

    /// Events since the last call.
    pub fn take_events(&mut self) -> Vec<CoreEvent> {
        std::mem::take(&mut self.events)
    }

    fn set_in_use(&mut self, m: InUse, reason: &'static str) {
        if self.in_use != Some(m) {
            // The output window and the variability hold one method's
            // estimates: a triangle's and a blind method's are not averaged.
            self.recent.clear();
            self.lowpass = None;
            self.lowpassed.clear();
            self.in_use = Some(m);
            self.events.push(CoreEvent::Method { to: m, reason });
        }
    }

    /// The telemetry at `t` if it may serve, with how far it may be off
    /// (m/s of wind).
    ///
    /// Fresh telemetry (both streams within `stale_s`) serves. Once serving,
    /// it goes on serving through a gap (telemetry in bursts, as over a
    /// radio link) while the newest sample, held, cannot be off by more
    /// than [`BRIDGE_MPS`]: the ground velocity by the largest acceleration
    /// measured over the last 3 s times the gap, the airflow's rotation by
    /// the largest yaw rate times the gap (each with a floor,
    /// [`crate::telemetry::ACCEL_FLOOR`]), and never past [`BRIDGE_MAX_S`].
    /// After that it serves again once fresh: stale comes later than
    /// `stale_s`, fresh at `stale_s` (the band between is the hysteresis).
    fn usable_telemetry(&mut self, t: u64) -> Option<(VehicleState, f64)> {
        let fresh = self.telemetry.is_fresh(t, self.stale_us);
        let age_us = self.telemetry.newest_us().map(|n| t.saturating_sub(n));
        let state = self.telemetry.at(t);
        let age_s = age_us.map_or(f64::INFINITY, |a| a as f64 / 1e6);
        let (dv, dyaw) = self.telemetry.drift_bound(age_s);
        let airflow = self.last_airflow.unwrap_or_else(|| {
            // Unknown yet: the ground speed and a fresh breeze.
            state.map_or(0.0, |s| s.v_ned.xy().norm()) + 5.0
        });
        let drift = dv + airflow * dyaw;
        self.tel_ok = fresh || (self.tel_ok && age_s <= BRIDGE_MAX_S && drift <= BRIDGE_MPS);
        if !self.tel_ok {
            return None;
        }
        state.map(|s| (s, drift))
    }

    /// Feed an accepted estimate's wind to the 1 Hz low-pass behind
    /// `var_horiz`.
    fn note_lowpass(&mut self, t: u64, w: Vector2<f64>) {
        // First order, corner 1 Hz: tau = 1 / (2 pi) s.
        let tau = 1.0 / (2.0 * std::f64::consts::PI);
        let lp = match self.lowpass {
            Some((t0, y)) if t > t0 => {
                let a = 1.0 - (-((t - t0) as f64 / 1e6) / tau).exp();
                y + (w - y) * a
            }
            Some((_, y)) => y,
            None => w,
        };
        self.lowpass = Some((t, lp));
        self.lowpassed.push_back((t, lp));
        let from = t.saturating_sub((VARIABILITY_S * 1e6) as u64);
        while self.lowpassed.front().is_some_and(|e| e.0 < from) {
            self.lowpassed.pop_front();
        }
    }

    /// `var_horiz`: the RMS variation of the low-passed wind about its
    /// mean over the last [`VARIABILITY_S`]; NaN before it spans
    /// [`VARIABILITY_MIN_S`].
    fn variability(&self) -> f64 {
        let (Some(a), Some(b)) = (self.lowpassed.front(), self.lowpassed.back()) else {
            return f64::NAN;
        };
        if ((b.0 - a.0) as f64 / 1e6) < VARIABILITY_MIN_S {
            return f64::NAN;
        }
        let n = self.lowpassed.len() as f64;
        let mean = self.lowpassed.iter().map(|e| e.1).sum::<Vector2<f64>>() / n;
        (self
            .lowpassed
            .iter()
            .map(|e| (e.1 - mean).norm_squared())
            .sum::<f64>()
            / n)
            .sqrt()
    }

    /// Feed a frame; the estimate it gave, if any.
    pub fn on_frame(&mut self, frame: &Frame) -> Option<WindEstimate> {
        self.stats.frames += 1;
        let t = frame.time_us;
        // Before the filter: a sample left out for full scale never
        // reaches the readings.
        self.note_full_scale(t, frame);
        let readings: Vec<Reading> = self.front.push(frame)?.to_vec();
        if readings.len() < 2 {
            self.stats.too_few_whiskers += 1;
            return None;
        }
        let usable = self.usable_telemetry(t);
        let state = usable.map(|u| u.0);
        let est = match (self.method, state) {
            (ServiceMethod::Triangle, Some(s)) => {
                self.set_in_use(InUse::Triangle, "telemetry fresh");
                self.triangle(t, &readings, &s.attitude, &s.v_ned)
            }
            (ServiceMethod::Method1, Some(s)) => {
                self.set_in_use(InUse::Method1, "telemetry fresh");
                self.method1(t, &readings, &s.attitude, &s.v_ned)
            }
            (ServiceMethod::Triangle, None) => None,
            (ServiceMethod::Method2, _) => {
                self.set_in_use(InUse::Method2, "configured");
                self.method2(t, &readings)
            }
            (ServiceMethod::Fit1, Some(s)) => {
                self.set_in_use(InUse::Fit1, "telemetry fresh");
                self.fit1(t, &readings, &s.attitude, &s.v_ned)
            }
            (ServiceMethod::Fit2, _) => {
                self.set_in_use(InUse::Fit2, "configured");
                self.fit2(t, &readings).map(|(w, _)| w)
            }
            (ServiceMethod::Auto | ServiceMethod::Fit, Some(s)) => {
                let hint = Self::hint(&s.attitude, &s.v_ned, self.mount_yaw);
                let due = self.rule_due(t);
                let one = if due || !self.rule_two {
                    self.one_flow(t, &readings, due)
                } else {
                    None
                };
                let two = if due || self.rule_two {
                    self.fit1.estimate(&readings, Some(hint)).ok()
                } else {
                    None
                };
                if due {
                    self.rule_step(t, one.as_ref(), two.as_ref());
                }
                if self.rule_two {
                    self.set_in_use(InUse::Fit1, "telemetry fresh, two sources");
                    two.and_then(|e| self.fit1_wind(t, &e, &s.attitude))
                } else {
                    self.set_in_use(InUse::Triangle, "telemetry fresh");
                    one.and_then(|e| self.triangle_of(t, &e, &s.attitude, &s.v_ned))
                }
            }
            (ServiceMethod::Auto | ServiceMethod::Fit, None) => {
                // Without the ground velocity the rule cannot ask; it holds
                // its last verdict.
                if self.rule_two {
                    self.set_in_use(InUse::Fit2, "telemetry stale, two sources");
                    self.fit2(t, &readings).map(|(w, _)| w)
                } else {
                    self.set_in_use(InUse::Method2, "telemetry stale");
                    self.method2(t, &readings)
                }
            }
            (ServiceMethod::Fit1, None) => {
                self.set_in_use(InUse::Fit2, "telemetry stale");
                self.fit2(t, &readings).map(|(w, _)| w)
            }
            (_, None) => {
                self.set_in_use(InUse::Method2, "telemetry stale");
                self.method2(t, &readings)
            }
        };
        // Telemetry held through a gap: what it may be off by adds to the
        // estimate's accuracy (the blind methods use none).
        let est = est.map(|mut e| {
            if let (Some((_, drift)), InUse::Triangle | InUse::Method1 | InUse::Fit1) = (usable, e.method) {
                e.floor_mps = e.floor_mps.hypot(drift);
            }
            e
        });
        // What the whiskers say of the airflow whatever the estimate.
        let sensed = faster(self.bz_airflow(t, &readings), self.rail_past());
        if let Some(e) = est {
            if self.refuse_past_range(t, &e, state.as_ref().map(|s| &s.v_ned), sensed) {
                self.stats.past_range += 1;
                return None;
            }
        }
        match est {
            Some(e) => {
                self.stats.estimates += 1;
                if let Some(a) = e.airflow_mps {
                    self.last_airflow = Some(a);
                }
                if let Some(w) = e.wind_ne {
                    self.last_wind = Some(w);
                    self.recent.push_back(e);
                    self.note_lowpass(t, w);
                }
                Some(e)
            }
            None => {
                self.stats.no_estimate += 1;
                None
            }
        }
    }

    /// Whether the rule is due at `t` (at `[service] rule_hz`).
    fn rule_due(&self, t: u64) -> bool {
        self.interval_passed(self.last_t, t)
    }

    /// Whether a rule interval (less 0.5 ms of frame jitter) has passed
    /// since `last` (or nothing has happened yet).
    fn interval_passed(&self, last: Option<u64>, t: u64) -> bool {
        last.is_none_or(|p| t.saturating_sub(p) + 500 >= self.rule_us)
    }

    /// One step of the rule: the one-flow fit's full search (`one`) against
    /// fit1 with flow 1 the drone's motion from telemetry (`two`) on the
    /// same readings. Both have two free parameters and (at the default
    /// equal weights, `[fit] speed_error = 0`, which the config requires
    /// for `auto`) the same weights, so their residuals compare directly.
    /// A step without both fits only keeps the clock.
    fn rule_step(&mut self, t: u64, one: Option<&Estimate>, two: Option<&Estimate>) {
        let rss = |e: Option<&Estimate>| e.and_then(|e| e.uncertainty).map(|u| u.rss);
        let d = match (rss(one), rss(two)) {
            (Some(r0), Some(r1)) => ((r0 + 1e-12) / (r1 + 1e-12)).ln(),
            _ => f64::NAN,
        };
        if !d.is_finite() {
            self.last_t = Some(t);
            return;
        }
        self.stats.rule_fits += 1;
        self.update_rule(t, d.clamp(-RULE_CLAMP, RULE_CLAMP));
    }

    fn update_rule(&mut self, t: u64, d: f64) {
        // A gap (stale telemetry, failed fits) is not evidence: one step
        // weighs at most one rule interval.
        let step = self.rule_us as f64 * 1e-6;
        let dt = match self.last_t {
            Some(p) => (t.saturating_sub(p) as f64 * 1e-6).min(step),
            None => step,
        };
        self.last_t = Some(t);
        let a = 1.0 - (-dt / RULE_TAU_S).exp();
        self.rule_stat += a * (d - self.rule_stat);
        if self.rule_two && self.rule_stat < RULE_OFF {
            self.rule_two = false;
        } else if !self.rule_two && self.rule_stat > RULE_ON {
            self.rule_two = true;
        }
    }

    /// The fastest local flow an estimate's flows put at any whisker, m/s.
    fn airflow(&self, e: &Estimate) -> Option<f64> {
        let flows: Vec<(f64, f64)> = [(e.phi1_deg, e.v1_mps), (e.phi2_deg, e.v2_mps)]
            .into_iter()
            .filter_map(|(p, v)| Some((p?.to_radians(), v?)))
            .collect();
        (!flows.is_empty()).then(|| self.forward.max_local_speed(&flows))
    }

    /// The airflow the z readings say, whatever the estimate (Bz keeps
    /// growing with the tilt past the in-plane response's peak and zero):
    /// each frame the fastest whisker's [`ForwardModel::speed_of_z`] when
    /// the second fastest is within 10 % of it, else the second fastest's
    /// (so that one whisker's z axis reading high, a Bz on its rail or a
    /// magnet knocked loose, cannot decide alone; one reading low, with
    /// only two whiskers with z, leaves the guard to the other speeds),
    /// averaged over the output window, as one frame's scatters with the
    /// whisker's oscillation. `None` with fewer than two z
    /// readings, or with `[fit] z_sigma = 0` (z off).
    fn bz_airflow(&mut self, t: u64, readings: &[Reading]) -> Option<f64> {
        let from = t.saturating_sub(self.window_us);
        while self.bz_seen.front().is_some_and(|(at, _)| *at < from) {
            self.bz_seen.pop_front();
        }
        if self.fit0.options().z_sigma == 0.0 {
            return None;
        }
        let mut s: Vec<f64> = readings
            .iter()
            .filter_map(|r| r.z)
            .filter(|z| z.is_finite())
            .map(|z| self.forward.speed_of_z(z))
            .collect();
        if s.len() < 2 {
            return None;
        }
        s.sort_by(|a, b| b.total_cmp(a));
        // The fastest when the second agrees with it (within 10 %): one
        // whisker high alone is a fault, not the airflow.
        let now = if s[1] >= 0.9 * s[0] { s[0] } else { s[1] };
        self.bz_seen.push_back((t, now));
        Some(self.bz_seen.iter().map(|(_, s)| s).sum::<f64>() / self.bz_seen.len() as f64)
    }

    /// The airflow that samples no airflow in range gives say it is at
    /// least, m/s. Each such sample is evidence of a lower bound for its
    /// whisker ([`Core::note_full_scale`]). A whisker counts once it gave
    /// evidence in at least [`RAIL_FRAMES`] frames of the output window (one
    /// frame may be a glitch), its bound then the median of its frames'
    /// (the lower of the middle two; a single sample scatters with the
    /// whisker's oscillation); two whiskers must count (one alone may be a fault),
    /// and the second largest of their bounds is the airflow's. The range
    /// guard takes it only when past the limit ([`Core::rail_past`]).
    fn rail_airflow(&self) -> Option<f64> {
        if self.rail_seen.is_empty() {
            return None;
        }
        // Per whisker, each frame's largest bound (entries in time order).
        let mut per: Vec<Vec<(u64, f64)>> = vec![vec![]; self.front.calibration().whiskers.len()];
        for &(at, i, s) in &self.rail_seen {
            let Some(p) = per.get_mut(i) else { continue };
            match p.last_mut() {
                Some(last) if last.0 == at => last.1 = last.1.max(s),
                _ => p.push((at, s)),
            }
        }
        let mut b: Vec<f64> = per
            .iter_mut()
            .filter(|p| p.len() >= RAIL_FRAMES)
            .map(|p| {
                p.sort_by(|a, b| b.1.total_cmp(&a.1));
                p[p.len() / 2].1
            })
            .collect();
        if b.len() < 2 {
            return None;
        }
        b.sort_by(|a, b| b.total_cmp(a));
        // An infinite bound is past any limit; the guard reads finite speeds.
        Some(b[1].min(f64::MAX))
    }

    /// [`Core::rail_airflow`] when it is past the limit: a lower bound
    /// under it says nothing of whether the airflow is in range.
    fn rail_past(&self) -> Option<f64> {
        self.rail_airflow().filter(|s| *s >= self.max_airflow)
    }

    /// Note the samples of `frame` that no airflow in range gives, for
    /// [`Core::rail_airflow`], and forget what has left the output window
    /// (every frame, so that frames which give no readings cannot grow
    /// it). The evidence, each a lower bound of the whisker's airflow:
    /// - a calibrated in-plane sample over twice the response's peak
    ///   ([`Core::big_reading`]): below the response's zero no speed gives
    ///   more than the peak, and past it the reading is reversed and grows
    ///   again, so the airflow is at least [`ForwardModel::reversed_speed`]
    ///   of it. Off without compression, where the response has no peak;
    /// - a sample with Bx or By at the sensor's full scale
    ///   ([`Frame::full_scale`]; the readers leave it out): the same, from
    ///   the sample as read (the field is at least that), when that is
    ///   over twice the peak (a magnet close enough to reach full scale in
    ///   range says nothing);
    /// - Bz at full scale, on a whisker whose Bz is calibrated and with z
    ///   on: z is at least the rail's, so the airflow at least
    ///   [`ForwardModel::speed_of_z`] of it (on the rail z moves away from,
    ///   z < 0, nothing).
    ///
    /// Single samples, not the moving average, so that one odd sample is
    /// one frame of evidence.
    fn note_full_scale(&mut self, t: u64, frame: &Frame) {
        let from = t.saturating_sub(self.window_us);
        self.rail_seen.retain(|(at, _, _)| *at >= from && *at <= t);
        let z_on = self.fit0.options().z_sigma != 0.0;
        let cal = self.front.calibration();
        let plane = |raw: &[f64; 3], w: &crate::calibration::WhiskerCal| {
            Some(w.apply(raw).norm())
                .filter(|m| *m > self.big_reading)
                .map(|m| self.forward.reversed_speed(m))
        };
        for (i, w) in cal.whiskers.iter().enumerate() {
            let fs = frame.full_scale.get(i).copied().flatten();
            let sample = frame.samples.get(i).copied().flatten();
            // In plane: the sample as read when Bx or By was at full scale,
            // else the sample (with Bz alone at full scale, too).
            let p = match fs {
                Some(fs) if fs.axes[0] || fs.axes[1] => plane(&fs.raw_mt, w),
                _ => sample.and_then(|raw| plane(&raw, w)),
            };
            let z = fs
                .filter(|fs| fs.axes[2] && z_on)
                .and_then(|fs| w.apply_z(&fs.raw_mt))
                .filter(|z| *z > 0.0)
                .map(|z| self.forward.speed_of_z(z));
            if let Some(b) = faster(p, z).filter(|b| !b.is_nan()) {
                self.rail_seen.push_back((t, i, b));
            }
        }
    }

    /// Whether to refuse the estimate `e` at `t` for the range. An estimate
    /// past it is refused on its own; once most of an output window's
    /// estimates are past it, the airflow is: the window is emptied, said
    /// once, and every estimate refused until a whole output window has been
    /// in range, so an airflow at the limit neither floods the link nor
    /// sends the estimates that fold back onto slower flows.
    fn refuse_past_range(
        &mut self,
        t: u64,
        e: &WindEstimate,
        v: Option<&Vector3<f64>>,
        sensed: Option<f64>,
    ) -> bool {
        let verdict = self.range(t, e, v, sensed);
        let from = t.saturating_sub(self.window_us);
        while self.range_seen.front().is_some_and(|(at, _)| *at < from) {
            self.range_seen.pop_front();
        }
        let past = match verdict {
            Range::Past(_) => true,
            Range::In => false,
            // Nothing to tell by: as before.
            Range::Unknown => return self.past_range,
        };
        self.range_seen.push_back((t, past));
        if past {
            self.back_since = None;
        }
        let n = self.range_seen.len();
        let n_past = self.range_seen.iter().filter(|(_, p)| *p).count();
        if !self.past_range {
            if let (Range::Past(speed), true) = (verdict, n_past >= MIN_PAST && 2 * n_past > n) {
                self.past_range = true;
                // The wind known from before: the window's mean, not its
                // last estimate, which may already fold back.
                if let Some(w) = self.window_wind(t) {
                    self.last_wind = Some(w);
                }
                self.recent.clear();
                self.events.push(CoreEvent::PastRange {
                    speed_mps: speed,
                    limit_mps: self.max_airflow,
                });
            }
            return past;
        }
        if past {
            return true;
        }
        // Back once a whole output window has been in range, with at least
        // MIN_PAST estimates in it and none past.
        let since = *self.back_since.get_or_insert(t);
        if t.saturating_sub(since) >= self.window_us && n >= MIN_PAST && n_past == 0 {
            self.past_range = false;
            self.back_since = None;
            self.events.push(CoreEvent::InRange);
            return false;
        }
        true
    }

    /// The mean wind of the accepted estimates of the output window ending
    /// at `t`, if any.
    fn window_wind(&self, t: u64) -> Option<Vector2<f64>> {
        let from = t.saturating_sub(self.window_us);
        let winds: Vec<Vector2<f64>> = self
            .recent
            .iter()
            .filter(|e| e.time_us >= from)
            .filter_map(|e| e.wind_ne)
            .filter(|w| w.iter().all(|c| c.is_finite()))
            .collect();
        (!winds.is_empty()).then(|| winds.iter().sum::<Vector2<f64>>() / winds.len() as f64)
    }

    /// Whether the estimate `e` at `t`, at ground velocity `v` (if fresh),
    /// is past `max_airflow`. With fresh telemetry and a wind known (the
    /// output window's mean, else the last wind accepted), the airflow is
    /// the ground velocity less that wind: the estimate's own speed is
    /// noisy near the response's zero. While past the range, or without a
    /// wind known, the faster of the estimate's own airflow and the ground
    /// speed (a wind known from before says nothing of the wind now);
    /// without telemetry, the estimate's own. In every case also `sensed`:
    /// the faster of the airflow the whiskers' z readings say
    /// ([`Core::bz_airflow`]), when calibrated, and the airflow that
    /// samples no airflow in range gives say it is at least, when past the
    /// limit ([`Core::rail_past`]); neither needs an estimate nor folds
    /// back.
    /// Speeds that are not finite say nothing.
    fn range(&self, t: u64, e: &WindEstimate, v: Option<&Vector3<f64>>, sensed: Option<f64>) -> Range {
        let known = if self.past_range {
            None
        } else {
            self.window_wind(t)
                .or(self.last_wind)
                .filter(|w| w.iter().all(|c| c.is_finite()))
        };
        let speeds: Vec<f64> = match (v, known) {
            (Some(v), Some(w)) => [Some((Vector2::new(v.x, v.y) - w).norm()), None],
            (Some(v), None) => [e.airflow_mps, Some(v.x.hypot(v.y))],
            (None, _) => [e.airflow_mps, None],
        }
        .into_iter()
        .chain([sensed])
        .flatten()
        .filter(|s| s.is_finite())
        .collect();
        match speeds
            .iter()
            .copied()
            // At the limit counts as past it: a fit2 flow held at its
            // bound (by default the response's zero speed, also the
            // default limit) reads as that speed ([`held_airflow`]).
            .filter(|s| *s >= self.max_airflow)
            .reduce(f64::max)
        {
            Some(s) => Range::Past(s),
            None if speeds.is_empty() => Range::Unknown,
            None => Range::In,
        }
    }

    /// 1-sigma of the wind vector `v u(phi)` from a fit's covariance of
    /// flow 2 (phi2 in deg, v2).
    fn fit_sigma(e: &Estimate) -> f64 {
        let (Some(u), Some(v)) = (e.uncertainty, e.v2_mps) else {
            return f64::INFINITY;
        };
        let s_phi = u.sigma_phi2_deg().to_radians();
        (v * v * s_phi * s_phi + u.cov[(3, 3)].max(0.0)).sqrt()
    }

    /// Flow 1 from telemetry, for fit1 and Method 1.
    fn hint(att: &Attitude, v: &Vector3<f64>, mount_yaw: f64) -> Flow1 {
        let f1 = flow1_array(&att.r_na(mount_yaw), v);
        Flow1 {
            phi1_rad: f1.y.atan2(f1.x),
            v1_mps: Some(f1.norm()),
        }
    }

    fn fit1(&mut self, t: u64, rs: &[Reading], att: &Attitude, v: &Vector3<f64>) -> Option<WindEstimate> {
        let hint = Self::hint(att, v, self.mount_yaw);
        let e = self.fit1.estimate(rs, Some(hint)).ok()?;
        self.fit1_wind(t, &e, att)
    }

    /// The wind of a fit1 estimate: flow 2, rotated to NED.
    fn fit1_wind(&mut self, t: u64, e: &Estimate, att: &Attitude) -> Option<WindEstimate> {
        let (phi2, v2) = (e.phi2_deg?, e.v2_mps?);
        let w_a = crate::angle::unit(phi2.to_radians()) * v2;
        let w = self.rotate(att, &w_a, &Vector3::zeros())?;
        Some(WindEstimate {
            time_us: t,
            method: InUse::Fit1,
            wind_ne: Some(w),
            phi1_deg: e.phi1_deg,
            phi2_deg: Some(phi2),
            floor_mps: Self::fit_sigma(e),
            airflow_mps: self.airflow(e),
        })
    }

    /// The blind fit. Which of its two flows is the wind: with a ground
    /// velocity ever received, by continuity, the flow farther from the
    /// drone's last known motion (`-R^T v`, as velocity vectors); else
    /// fit2's own label, flow 2 = the stronger. With one flow selected there
    /// is no second source: no wind, but the estimate (for the rule) is
    /// returned.
    fn fit2(&mut self, t: u64, rs: &[Reading]) -> Option<(WindEstimate, Estimate)> {
        let mut e = self.fit2.estimate(rs, None).ok()?;
        if let (Some(att), Some(v)) = (self.telemetry.last_attitude(), self.telemetry.last_velocity()) {
            let motion = Self::hint(&att, &v, self.mount_yaw);
            motion_first(&mut e, &motion);
        }
        let wind_ne = match (
            e.phi2_deg,
            e.v2_mps,
            self.telemetry.attitude_within(t, self.stale_us),
        ) {
            (Some(phi2), Some(v2), Some(att)) => {
                let w_a = crate::angle::unit(phi2.to_radians()) * v2;
                self.rotate(&att, &w_a, &Vector3::zeros())
            }
            _ => None,
        };
        Some((
            WindEstimate {
                time_us: t,
                method: InUse::Fit2,
                wind_ne,
                phi1_deg: e.phi1_deg,
                phi2_deg: e.phi2_deg,
                floor_mps: Self::fit_sigma(&e),
                airflow_mps: self
                    .airflow(&e)
                    .map(|a| held_airflow(&e, self.fit2.two_flow_bound(), a)),
            },
            e,
        ))
    }

    fn rotate(&mut self, att: &Attitude, r_a: &Vector2<f64>, v: &Vector3<f64>) -> Option<Vector2<f64>> {
        match wind_ned(&att.r_na(self.mount_yaw), r_a, v) {
            Ok(w) => {
                self.tilted = false;
                Some(w)
            }
            Err(crate::frames::TriangleError::Tilt) => {
                if !self.tilted {
                    self.events.push(CoreEvent::Tilt);
                }
                self.tilted = true;
                None
            }
            // A number that is not one (an estimate's NaN): no wind, and no
            // word of a tilt that is not there (it once said "tilt over 60
            // deg").
            Err(_) => None,
        }
    }

    fn triangle(&mut self, t: u64, rs: &[Reading], att: &Attitude, v: &Vector3<f64>) -> Option<WindEstimate> {
        let e = self.one_flow(t, rs, false)?;
        self.triangle_of(t, &e, att, v)
    }

    /// The one-flow fit, tracked: the full search at `[service] rule_hz`
    /// (or when nothing is tracked), in between Levenberg-Marquardt from
    /// the last estimate.
    fn one_flow(&mut self, t: u64, rs: &[Reading], full: bool) -> Option<Estimate> {
        let full_due = full || self.interval_passed(self.last_full0, t);
        let e = match self.track0 {
            Some((phi, v)) if !full_due => self.fit0.fit0_near(rs, phi, v),
            track => {
                // The full search, and the tracked solution beside it: the
                // better of the two (the grid can miss a basin the track
                // is in).
                self.last_full0 = Some(t);
                let full = self.fit0.estimate(rs, None);
                let near = track.map(|(phi, v)| self.fit0.fit0_near(rs, phi, v));
                // On two branches of the response (the fastest local flow
                // of one past the response's peak, of the other not, and
                // more than 15 % apart: closer than that z cannot tell):
                // ranked as the fit ranks its own minima, the (bx, by)
                // residual over the scale both share plus the z terms.
                // Otherwise by the (bx, by) residual alone: z, biased high
                // by the whiskers' oscillation, tells a branch from
                // another, and would pull two fast neighbours toward the
                // faster. (Not under speed weights, where the fit ranks by
                // its likelihood at unit scale.)
                let peak = self.forward.peak_speed();
                let weighted = self.fit0.options().speed_error > 0.0;
                let apart = |a: &Estimate, b: &Estimate| match (self.airflow(a), self.airflow(b)) {
                    (Some(sa), Some(sb)) => {
                        !weighted && (sa > peak) != (sb > peak) && sa.max(sb) > 1.15 * sa.min(sb)
                    }
                    _ => false,
                };
                // A residual that is not a number loses.
                let num = |x: f64| if x.is_nan() { f64::INFINITY } else { x };
                let keep_near = match (&near, &full) {
                    (Some(Ok(n)), Ok(f)) => match (n.uncertainty, f.uncertainty) {
                        (Some(nu), Some(fu)) if apart(n, f) => {
                            let s2 = crate::estimator::fit::shared_scale(&[&nu, &fu]);
                            num(nu.rank(s2)) < num(fu.rank(s2))
                        }
                        (Some(nu), Some(fu)) => num(nu.rss) < num(fu.rss),
                        (None, Some(_)) => false,
                        (_, None) => true,
                    },
                    (Some(Ok(_)), Err(_)) => true,
                    _ => false,
                };
                match near {
                    Some(Ok(n)) if keep_near => Ok(n),
                    _ => full,
                }
            }
        };
        match e {
            Ok(e) => {
                self.track0 = e.phi1_deg.zip(e.v1_mps).map(|(p, v)| (p.to_radians(), v));
                Some(e)
            }
            Err(_) => {
                self.track0 = None;
                None
            }
        }
    }

    /// The triangle from a one-flow estimate of the relative airflow.
    fn triangle_of(
        &mut self,
        t: u64,
        e: &Estimate,
        att: &Attitude,
        v: &Vector3<f64>,
    ) -> Option<WindEstimate> {
        let (phi, speed) = (e.phi1_deg?, e.v1_mps?);
        let r_a = crate::angle::unit(phi.to_radians()) * speed;
        let w = self.rotate(att, &r_a, v)?;
        Some(WindEstimate {
            time_us: t,
            method: InUse::Triangle,
            wind_ne: Some(w),
            phi1_deg: Some(phi),
            phi2_deg: None,
            floor_mps: 0.3 + 0.1 * speed,
            airflow_mps: self.airflow(e),
        })
    }

    fn method1(&mut self, t: u64, rs: &[Reading], att: &Attitude, v: &Vector3<f64>) -> Option<WindEstimate> {
        let hint = Self::hint(att, v, self.mount_yaw);
        let e = self.m1.estimate(rs, Some(hint)).ok()?;
        let (phi2, v2) = (e.phi2_deg?, e.v2_mps?);
        let w_a = crate::angle::unit(phi2.to_radians()) * v2;
        let w = self.rotate(att, &w_a, &Vector3::zeros())?;
        Some(WindEstimate {
            time_us: t,
            method: InUse::Method1,
            wind_ne: Some(w),
            phi1_deg: e.phi1_deg,
            phi2_deg: Some(phi2),
            floor_mps: 0.3 * v2,
            airflow_mps: self.airflow(&e),
        })
    }

    fn method2(&mut self, t: u64, rs: &[Reading]) -> Option<WindEstimate> {
        let e = self.m2.estimate(rs, None).ok()?;
        let phi2 = e.phi2_deg?;
        // No speed (the literal `unit` amplitude gives none): no wind to send.
        let v2 = e.v2_mps?;
        // Rotated to NED only with an attitude younger than `stale_s`: an
        // old yaw would turn the wind and nothing would say so.
        let wind_ne = match self.telemetry.attitude_within(t, self.stale_us) {
            Some(att) => {
                let w_a = crate::angle::unit(phi2.to_radians()) * v2;
                self.rotate(&att, &w_a, &Vector3::zeros())
            }
            None => None,
        };
        Some(WindEstimate {
            time_us: t,
            method: InUse::Method2,
            wind_ne,
            phi1_deg: e.phi1_deg,
            phi2_deg: Some(phi2),
            floor_mps: v2.max(1.0),
            airflow_mps: self.airflow(&e),
        })
    }

    /// The smoothed output at `now_us`: the mean over the output window of
    /// the estimates that have a wind; the accuracy (their spread and the
    /// methods' floors in quadrature); the wind's variability
    /// ([`Core::variability`]). `None` when the window holds fewer than
    /// [`MIN_OUTPUT_ESTIMATES`].
    pub fn wind_out(&mut self, now_us: u64) -> Option<WindOut> {
        let from = now_us.saturating_sub(self.window_us);
        while self.recent.front().is_some_and(|e| e.time_us < from) {
            self.recent.pop_front();
        }
        let n = self.recent.len();
        // One or two estimates say nothing of the wind's variability: a
        // window of one would claim var_horiz = 0.
        if n < MIN_OUTPUT_ESTIMATES {
            return None;
        }
        let mean: Vector2<f64> =
            self.recent.iter().filter_map(|e| e.wind_ne).sum::<Vector2<f64>>() / n as f64;
        let var = self
            .recent
            .iter()
            .filter_map(|e| e.wind_ne)
            .map(|w| (w - mean).norm_squared())
            .sum::<f64>()
            / n as f64;
        let floor2 = self.recent.iter().map(|e| e.floor_mps * e.floor_mps).sum::<f64>() / n as f64;
        Some(WindOut {
            time_usec: self.recent.back().map(|e| e.time_us).unwrap_or(now_us),
            north: mean.x,
            east: mean.y,
            var_horiz: self.variability(),
            horiz_accuracy: (var + floor2).sqrt(),
            alt_amsl_m: self.telemetry.altitude_within(now_us, self.stale_us),
        })
    }
}

/// Estimates past the range an output window must hold (and more than
/// half of it) before the airflow is taken as past it; and the estimates an
/// output window must hold, none past, to be back.
const MIN_PAST: usize = 3;

/// Frames of the output window in which a whisker must have read what no
/// airflow in range gives before it counts ([`Core::rail_airflow`]): a
/// single frame may be a glitch.
const RAIL_FRAMES: usize = 2;

/// The faster of two speeds, either of which may be unknown.
fn faster(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    match (a, b) {
        (Some(a), Some(b)) => Some(a.max(b)),
        (a, b) => a.or(b),
    }
}

/// An estimate against `[service] max_airflow_mps`.
#[derive(Clone, Copy, Debug)]
enum Range {
    /// Past it, by this speed (m/s).
    Past(f64),
    /// Within it.
    In,
    /// Nothing to tell by: no speed in the estimate, no fresh telemetry.
    Unknown,
}

/// Relabel a two-flow estimate so that flow 1 is the one nearer `motion`
/// (the drone's own, as velocity vectors) and flow 2 the other: the
/// headings, the speeds and the covariance's rows and columns swap.
fn motion_first(e: &mut Estimate, motion: &Flow1) {
    let (Some(p1), Some(p2), Some(v1), Some(v2)) = (e.phi1_deg, e.phi2_deg, e.v1_mps, e.v2_mps) else {
        return;
    };
    let m = crate::angle::unit(motion.phi1_rad) * motion.v1_mps.unwrap_or(0.0);
    let at = |p: f64, v: f64| (crate::angle::unit(p.to_radians()) * v - m).norm();
    if at(p2, v2) >= at(p1, v1) {
        return;
    }
    (e.phi1_deg, e.phi2_deg, e.v1_mps, e.v2_mps) = (Some(p2), Some(p1), Some(v2), Some(v1));
    if let Some(u) = e.uncertainty.as_mut() {
        u.cov = crate::estimator::fit::swap_flows(&u.cov);
    }
}

/// The airflow the range guard takes from a fit2 estimate whose local
/// airflow is `airflow`: a flow of its two-flow fit held at the fit's speed
/// bound `bound` wanted to be faster, which the array cannot tell from a
/// flow past its range (or from two nearly opposite flows that cancel,
/// which the bound is there to stop), so the guard sees at least the bound.
fn held_airflow(e: &Estimate, bound: f64, airflow: f64) -> f64 {
    let two = e.uncertainty.is_some_and(|u| u.flows == 2);
    let held = [e.v1_mps, e.v2_mps]
        .into_iter()
        .flatten()
        .any(|v| v >= bound * (1.0 - 1e-9));
    if two && held && bound.is_finite() {
        airflow.max(bound)
    } else {
        airflow
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::Single;
    use crate::sim::{ArraySim, Flow, SimParams};

    /// A fit2 flow held at its speed bound reads to the range guard as at
    /// least the bound; a free one, a one-flow estimate or no bound as the
    /// local airflow.
    #[test]
    fn a_fit2_flow_held_at_its_bound_reaches_the_guard() {
        let config = Config::default_config();
        let mut model = Pipeline::model(&config, &Calibration::identity(&config.geometry, 5.5));
        let fm = ForwardModel::new(model.geometry.clone(), model.wake, model.speed_law);
        let rs: Vec<Reading> = fm
            .response(&[(0.0, 5.0), (90f64.to_radians(), 8.0)])
            .into_iter()
            .enumerate()
            .map(|(i, b)| Reading::xy(i, b))
            .collect();
        model.fit.max_flow_mps = 6.0;
        let mut held = Fit::new(FitKind::Two, model.clone());
        let e = held.estimate(&rs, None).unwrap();
        assert_eq!(e.uncertainty.map(|u| u.flows), Some(2), "{e:?}");
        assert!(e.v2_mps.unwrap() > 5.9, "{e:?}");
        assert_eq!(held_airflow(&e, held.two_flow_bound(), 4.0), 6.0);
        assert_eq!(held_airflow(&e, f64::INFINITY, 4.0), 4.0);
        model.fit.max_flow_mps = 0.0;
        let mut free = Fit::new(FitKind::Two, model);
        let e = free.estimate(&rs, None).unwrap();
        assert_eq!(held_airflow(&e, free.two_flow_bound(), 4.0), 4.0, "{e:?}");
        let mut one = e;
        one.uncertainty = one
            .uncertainty
            .map(|u| crate::estimator::Uncertainty { flows: 1, ..u });
        one.v2_mps = Some(20.0);
        assert_eq!(held_airflow(&one, free.two_flow_bound(), 4.0), 4.0);
    }

    /// A core over a simulated array that flies in `wind` with `att`, `v`.
    fn run(
        method: ServiceMethod,
        att: Attitude,
        v: Vector3<f64>,
        wind: Vector3<f64>,
        telemetry: bool,
    ) -> Core {
        let mut config = Config::default_config();
        config.file.service.method = method;
        let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 4);
        let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
        let mut core = Core::new(&config, cal);
        let r = crate::frames::relative_array(&att.r_na(0.0), &wind, &v);
        let flows = [Flow {
            heading_rad: r.y.atan2(r.x),
            speed_mps: r.norm(),
        }];
        sim.settle(&flows);
        for k in 0..300u64 {
            let t = k * 10_000;
            if telemetry {
                core.on_incoming(t, &Incoming::Attitude(att));
                core.on_incoming(t, &Incoming::LocalVelocity(v));
            }
            let mut f = sim.step(&flows);
            f.time_us = t;
            core.on_frame(&f);
        }
        core
    }

    #[test]
    fn triangle_recovers_the_wind_in_flight() {
        // Nose east, flying north at 4 m/s in a wind toward the east at 5 m/s.
        let wind = Vector3::new(0.0, 5.0, 0.0);
        let mut core = run(
            ServiceMethod::Auto,
            Attitude::deg(0.0, -5.0, 90.0),
            Vector3::new(4.0, 0.0, 0.0),
            wind,
            true,
        );
        let w = core.wind_out(2_990_000).unwrap();
        assert_eq!(core.in_use(), Some(InUse::Triangle));
        let err = (Vector2::new(w.north, w.east) - Vector2::new(0.0, 5.0)).norm();
        assert!(err < 1.0, "{w:?}");
        assert!(w.horiz_accuracy >= w.var_horiz && w.horiz_accuracy > 0.0);
        let ev = core.take_events();
        assert_eq!(
            ev,
            vec![CoreEvent::Method {
                to: InUse::Triangle,
                reason: "telemetry fresh"
            }]
        );
    }

    #[test]
    fn stale_telemetry_falls_back_to_method2_without_inventing_a_frame() {
        let core = run(
            ServiceMethod::Auto,
            Attitude::default(),
            Vector3::zeros(),
            Vector3::new(5.0, 0.0, 0.0),
            false,
        );
        assert_eq!(core.in_use(), Some(InUse::Method2));
        // No attitude ever: no NED wind.
        let mut core = core;
        assert!(core.wind_out(2_990_000).is_none());
        assert!(core.stats().estimates > 250);
    }

    #[test]
    fn method1_in_velocity_units_reduces_to_the_triangle() {
        // One air mass, a moving vehicle: the array feels r = w - v. The
        // paper's Method 1 would subtract flow 1's expected *response* from
        // the readings; done in *velocity* units instead, it subtracts flow
        // 1's velocity, f1 = -R^T v, from the measured relative airflow:
        // w_a = r_a - f1. Rotated to NED that is the triangle, w = R r + v.
        let config = Config::default_config();
        let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 8);
        let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
        let model = Pipeline::model(&config, &cal);
        let att = Attitude::deg(0.0, 0.0, 30.0);
        let rot = att.r_na(0.0);
        let (wind, v) = (Vector3::new(-3.0, 4.0, 0.0), Vector3::new(3.0, 1.0, 0.0));
        let r = crate::frames::relative_array(&rot, &wind, &v);
        let flows = [Flow {
            heading_rad: r.y.atan2(r.x),
            speed_mps: r.norm(),
        }];
        sim.settle(&flows);
        let mut front = Front::new(cal, config.file.signal.window);
        let mut single = Single::new(model.clone());
        let mut m1 = Method1::new(model, config.file.estimator.options());
        let f1 = flow1_array(&rot, &v);
        let (mut n, mut tri_err, mut m1_err) = (0, 0.0, 0.0);
        for k in 0..300u64 {
            let mut f = sim.step(&flows);
            f.time_us = k * 10_000;
            let Some(rs) = front.push(&f).map(|r| r.to_vec()) else {
                continue;
            };
            let e = single.estimate(&rs, None).unwrap();
            let r_a = crate::angle::unit(e.phi1_deg.unwrap().to_radians()) * e.v1_mps.unwrap();
            // The triangle.
            let w_tri = wind_ned(&rot, &r_a, &v).unwrap();
            // Method 1 in velocity units.
            let w_a = r_a - f1;
            let w_m1 = rot * Vector3::new(w_a.x, w_a.y, 0.0);
            assert!(
                (w_tri - Vector2::new(w_m1.x, w_m1.y)).norm() < 1e-9,
                "{w_tri} vs {w_m1}"
            );
            tri_err += (w_tri - Vector2::new(wind.x, wind.y)).norm();
            // The paper's Method 1 in response units, on the same readings.
            let hint = Flow1 {
                phi1_rad: f1.y.atan2(f1.x),
                v1_mps: Some(f1.norm()),
            };
            let p = m1.estimate(&rs, Some(hint)).unwrap();
            let w2 = crate::angle::unit(p.phi2_deg.unwrap().to_radians()) * p.v2_mps.unwrap();
            let w2 = rot * Vector3::new(w2.x, w2.y, 0.0);
            m1_err += (Vector2::new(w2.x, w2.y) - Vector2::new(wind.x, wind.y)).norm();
            n += 1;
        }
        let (tri_err, m1_err) = (tri_err / n as f64, m1_err / n as f64);
        eprintln!(
            "uniform flow: triangle error {tri_err:.2} m/s, Method 1 in response units {m1_err:.2} m/s"
        );
        assert!(tri_err < 1.0, "{tri_err}");
        // Subtracting responses of one air mass as if two flows is wrong.
        assert!(m1_err > 2.0 * tri_err, "{m1_err} vs {tri_err}");
    }
    /// A core fed by the simulator under `flows` with fresh telemetry.
    fn run_flows(method: ServiceMethod, att: Attitude, v: Vector3<f64>, flows: &[Flow], seed: u64) -> Core {
        run_flows_for(method, att, v, flows, seed, 300, 300)
    }

    /// As [`run_flows`], `frames` frames at 100 Hz, telemetry for the
    /// first `telemetry` of them.
    fn run_flows_for(
        method: ServiceMethod,
        att: Attitude,
        v: Vector3<f64>,
        flows: &[Flow],
        seed: u64,
        frames: u64,
        telemetry: u64,
    ) -> Core {
        let mut config = Config::default_config();
        config.file.service.method = method;
        let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), seed);
        let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
        let mut core = Core::new(&config, cal);
        sim.settle(flows);
        for k in 0..frames {
            let t = k * 10_000;
            // The velocity stops after `telemetry` frames (GNSS lost); the
            // attitude goes on, as a blind wind's rotation needs.
            core.on_incoming(t, &Incoming::Attitude(att));
            if k < telemetry {
                core.on_incoming(t, &Incoming::LocalVelocity(v));
            }
            let mut f = sim.step(flows);
            f.time_us = t;
            core.on_frame(&f);
        }
        core
    }

    fn flow_of(r: Vector2<f64>) -> Flow {
        Flow {
            heading_rad: r.y.atan2(r.x),
            speed_mps: r.norm(),
        }
    }

    #[test]
    fn no_wind_from_a_window_of_one_estimate() {
        // A window of one estimate once went out claiming var_horiz = 0.
        let att = Attitude::deg(0.0, 0.0, 0.0);
        let flows = [flow_of(Vector2::new(0.0, 5.0))];
        for (frames, want) in [(5u64, 1usize), (6, 2), (7, 3)] {
            let mut core = run_flows_for(
                ServiceMethod::Triangle,
                att,
                Vector3::zeros(),
                &flows,
                3,
                frames,
                frames,
            );
            assert_eq!(core.stats.estimates as usize, want);
            let out = core.wind_out((frames - 1) * 10_000);
            assert_eq!(
                out.is_some(),
                want >= MIN_OUTPUT_ESTIMATES,
                "{want} estimates: {out:?}"
            );
        }
    }

    /// The wind's errors with whiskers out: (median heading error deg,
    /// median speed error m/s, median horiz_accuracy m/s, winds) over
    /// several airflow headings, the triangle flying at 5 m/s in a 4 m/s
    /// wind.
    fn with_whiskers_out(method: ServiceMethod, out: &[usize]) -> (f64, f64, f64, usize) {
        let mut config = Config::default_config();
        config.file.service.method = method;
        let (mut dh, mut ds, mut acc) = (vec![], vec![], vec![]);
        for (i, course) in [0.0f64, 50.0, 100.0, 150.0, 200.0, 250.0, 300.0]
            .iter()
            .enumerate()
        {
            let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 20 + i as u64);
            let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
            let mut core = Core::new(&config, cal);
            let att = Attitude::deg(0.0, 0.0, 0.0);
            let c = course.to_radians();
            let v = Vector3::new(5.0 * c.cos(), 5.0 * c.sin(), 0.0);
            let wind = Vector3::new(0.0, 4.0, 0.0);
            let r = crate::frames::relative_array(&att.r_na(0.0), &wind, &v);
            let flows = [flow_of(r.xy())];
            sim.settle(&flows);
            for k in 0..400u64 {
                let t = k * 10_000;
                core.on_incoming(t, &Incoming::Attitude(att));
                core.on_incoming(t, &Incoming::LocalVelocity(v));
                let mut f = sim.step(&flows);
                f.time_us = t;
                for &w in out {
                    f.samples[w] = None;
                }
                core.on_frame(&f);
                if k >= 200 && k % 20 == 0 {
                    if let Some(o) = core.wind_out(t) {
                        let e = Vector2::new(o.east, o.north);
                        let h = (e.x.atan2(e.y).to_degrees() - 90.0).abs();
                        dh.push(h.min(360.0 - h));
                        ds.push((e.norm() - 4.0).abs());
                        acc.push(o.horiz_accuracy);
                    }
                }
            }
        }
        let med = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
        };
        let n = dh.len();
        (med(dh), med(ds), med(acc), n)
    }

    #[test]
    fn a_nan_is_not_a_tilt() {
        let mut core = run(
            ServiceMethod::Triangle,
            Attitude::deg(0.0, 0.0, 0.0),
            Vector3::zeros(),
            Vector3::new(0.0, 5.0, 0.0),
            true,
        );
        core.take_events();
        let level = Attitude::deg(0.0, 0.0, 0.0);
        assert!(core
            .rotate(&level, &Vector2::new(f64::NAN, 1.0), &Vector3::zeros())
            .is_none());
        assert!(core.take_events().is_empty());
        assert!(core
            .rotate(
                &Attitude::deg(70.0, 0.0, 0.0),
                &Vector2::new(3.0, 1.0),
                &Vector3::zeros()
            )
            .is_none());
        assert_eq!(core.take_events(), vec![CoreEvent::Tilt]);
    }

    #[test]
    fn whiskers_out_three_and_two() {
        // `cargo test --release --lib whiskers_out -- --nocapture` prints
        // the figures of docs/reliability.md.
        let all = with_whiskers_out(ServiceMethod::Triangle, &[]);
        let three = with_whiskers_out(ServiceMethod::Triangle, &[3]);
        let two = with_whiskers_out(ServiceMethod::Triangle, &[2, 3]);
        for (name, r) in [
            ("4 whiskers", all),
            ("3 (whisker 4 out)", three),
            ("2 (3 and 4 out)", two),
        ] {
            eprintln!(
                "triangle, {name}: heading error median {:.1} deg, speed error median {:.2} m/s, horiz_accuracy median {:.2} m/s, {} winds",
                r.0, r.1, r.2, r.3
            );
        }
        for r in [all, three, two] {
            assert!(r.3 >= 60, "{r:?}");
            assert!(r.0 < 10.0 && r.1 < 1.0, "{r:?}");
            // The accuracy claimed covers the error.
            assert!(r.2 > r.1, "{r:?}");
        }
    }

    #[test]
    fn var_horiz_is_the_variability_of_the_low_passed_wind() {
        // The spec: "variability of wind in XY, RMS of a 1 Hz lowpassed
        // wind estimate". It once carried the spread of the output window
        // (or a fit's accuracy), and 0 for a window of one estimate.
        let mut config = Config::default_config();
        config.file.service.method = ServiceMethod::Triangle;
        let run = |gust: f64| {
            let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 5);
            let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
            let mut core = Core::new(&config, cal);
            let att = Attitude::deg(0.0, 0.0, 0.0);
            let wind_at =
                |t: f64| Vector2::new(0.0, 5.0 + gust * (2.0 * std::f64::consts::PI * 0.1 * t).sin());
            sim.settle(&[flow_of(wind_at(0.0))]);
            let mut seen = vec![];
            for k in 0..1200u64 {
                let t = k * 10_000;
                core.on_incoming(t, &Incoming::Attitude(att));
                core.on_incoming(t, &Incoming::LocalVelocity(Vector3::zeros()));
                let mut f = sim.step(&[flow_of(wind_at(t as f64 / 1e6))]);
                f.time_us = t;
                core.on_frame(&f);
                if let Some(w) = core.wind_out(t) {
                    seen.push((t as f64 / 1e6, w.var_horiz));
                }
            }
            seen
        };
        let steady = run(0.0);
        let early: Vec<_> = steady.iter().filter(|s| s.0 < 1.9).collect();
        assert!(
            !early.is_empty() && early.iter().all(|s| s.1.is_nan()),
            "{early:?}"
        );
        let last = steady.last().unwrap().1;
        assert!(last.is_finite() && last < 0.3, "steady wind: var_horiz {last}");
        // A wind swinging +-1.5 m/s at 0.1 Hz: RMS 1.06 m/s over a period.
        let gusty = run(1.5).last().unwrap().1;
        assert!((0.8..1.3).contains(&gusty), "gusty wind: var_horiz {gusty}");
    }

    #[test]
    fn fit_rule_tells_one_air_mass_from_two_sources() {
        // The simulator in the service's two modes (see service::source):
        // `flight`, one relative airflow w - v; `two_sources`, flow 1 = -v
        // and the wind crossing it. Nose north, flying at v; winds of 6 m/s
        // from four sides.
        let mut cases = vec![];
        for (k, speed) in [3.0, 5.5, 8.0].into_iter().enumerate() {
            for (j, toward) in [0.0f64, 90.0, 135.0, -100.0].into_iter().enumerate() {
                cases.push((speed, toward, (10 * k + j) as u64));
            }
        }
        let att = Attitude::deg(0.0, 0.0, 0.0);
        let r = att.r_na(0.0);
        let (mut one_ok, mut two_ok) = (0, 0);
        let (mut one_stat, mut two_stat) = (f64::NEG_INFINITY, f64::INFINITY);
        for &(speed, toward, seed) in &cases {
            let wind = Vector3::new(
                6.0 * toward.to_radians().cos(),
                6.0 * toward.to_radians().sin(),
                0.0,
            );
            let truth = Vector2::new(wind.x, wind.y);
            let v = Vector3::new(speed, 0.0, 0.0);
            let flight = [flow_of(crate::frames::relative_array(&r, &wind, &v))];
            let mut core = run_flows(ServiceMethod::Auto, att, v, &flight, seed);
            let (two, stat) = core.rule();
            one_stat = one_stat.max(stat);
            if !two && core.in_use() == Some(InUse::Triangle) {
                one_ok += 1;
                // One air mass: the triangle's wind.
                let w = core.wind_out(2_990_000).unwrap();
                eprintln!(
                    "  triangle error {:.2}",
                    (Vector2::new(w.north, w.east) - truth).norm()
                );
            }
            let sources = [
                flow_of(crate::frames::flow1_array(&r, &v)),
                flow_of(crate::frames::relative_array(&r, &wind, &Vector3::zeros())),
            ];
            let mut core = run_flows(ServiceMethod::Auto, att, v, &sources, seed);
            let (two, stat2) = core.rule();
            two_stat = two_stat.min(stat2);
            eprintln!("v {speed} wind toward {toward}: flight {stat:+.2}, two sources {stat2:+.2}");
            if two && core.in_use() == Some(InUse::Fit1) {
                two_ok += 1;
                // Two sources: flow 2 is the wind, and the accuracy comes from
                // the fit's covariance.
                let w = core.wind_out(2_990_000).unwrap();
                eprintln!(
                    "  fit1 error {:.2}",
                    (Vector2::new(w.north, w.east) - truth).norm()
                );
                assert!(w.var_horiz > 0.0 && w.var_horiz.is_finite() && w.horiz_accuracy >= w.var_horiz);
            }
        }
        eprintln!("statistic: flight at most {one_stat:+.2}, two sources at least {two_stat:+.2}");
        assert_eq!(one_ok, cases.len(), "one air mass taken for two sources");
        assert_eq!(two_ok, cases.len(), "two sources taken for one air mass");
    }

    /// Past the array's range (the calibrated response's zero, 14.6 m/s)
    /// the service gives no wind and says so once; back in range, wind
    /// again. Flying at 17 m/s the ground speed alone says so; hovering in
    /// 15-17 m/s of wind the z readings do (the estimate alone folds back),
    /// and this prints what it did.
    #[test]
    fn no_wind_past_the_arrays_range() {
        let config = Config::default_config();
        let att = Attitude::deg(0.0, 0.0, 0.0);
        let r = att.r_na(0.0);
        let leg = |v: Vector3<f64>, wind: Vector3<f64>| {
            (v, [flow_of(crate::frames::relative_array(&r, &wind, &v))])
        };
        let run = |legs: &[(Vector3<f64>, [Flow; 1])]| {
            let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 41);
            let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
            let mut core = Core::new(&config, cal);
            let mut outs = vec![];
            let mut t = 0;
            for (v, flows) in legs {
                sim.settle(flows);
                for _ in 0..300 {
                    core.on_incoming(t, &Incoming::Attitude(att));
                    core.on_incoming(t, &Incoming::LocalVelocity(*v));
                    let mut f = sim.step(flows);
                    f.time_us = t;
                    core.on_frame(&f);
                    t += 10_000;
                }
                outs.push((core.wind_out(t - 10_000), core.stats().past_range));
            }
            (core, outs)
        };
        assert!(
            (Core::new(&config, Calibration::identity(&config.geometry, 5.5)).max_airflow - 14.61).abs()
                < 0.01
        );
        // 8 m/s, then 17 m/s, then 8 m/s again, in calm air.
        let calm = Vector3::zeros();
        let legs = [
            leg(Vector3::new(8.0, 0.0, 0.0), calm),
            leg(Vector3::new(17.0, 0.0, 0.0), calm),
            leg(Vector3::new(8.0, 0.0, 0.0), calm),
        ];
        let (mut core, outs) = run(&legs);
        let ev = core.take_events();
        eprintln!(
            "8, 17, 8 m/s in calm air: refused after each leg {:?}; the last leg's wind {:?}",
            outs.iter().map(|o| o.1).collect::<Vec<_>>(),
            outs[2].0.map(|w| Vector2::new(w.north, w.east).norm())
        );
        assert!(outs[0].0.is_some() && outs[0].1 == 0, "{outs:?}");
        // The whole fast leg refused, its window empty; back in range, an
        // output window held before the wind goes out again (and before it,
        // the time the z readings' window mean takes to fall under the
        // limit, and the readings over twice the response's peak at 17 m/s
        // to leave the output window: at most another output window).
        assert!(outs[1].0.is_none(), "{outs:?}");
        assert!(outs[1].1 >= 290, "{outs:?}");
        assert!((110..=210).contains(&(outs[2].1 - outs[1].1)), "{outs:?}");
        let w = outs[2].0.expect("wind again");
        assert!(Vector2::new(w.north, w.east).norm() < 1.0, "{w:?}");
        let past: Vec<_> = ev
            .iter()
            .filter(|e| matches!(e, CoreEvent::PastRange { .. } | CoreEvent::InRange))
            .collect();
        assert_eq!(past.len(), 2, "{ev:?}");
        match past[0] {
            CoreEvent::PastRange { speed_mps, limit_mps } => {
                // 17 m/s less the last wind accepted, or the estimate's own.
                assert!(*speed_mps > 15.5 && *speed_mps < 18.0, "{speed_mps}");
                assert!((*limit_mps - 14.61).abs() < 0.01);
            }
            e => panic!("{e:?}"),
        }
        assert_eq!(past[1], &CoreEvent::InRange);
        // Flying at 16 m/s with a 5 m/s tailwind is 11 m/s of airflow: in
        // range once the wind is known (here from a slower leg before).
        let tail = Vector3::new(5.0, 0.0, 0.0);
        let (_, outs) = run(&[
            leg(Vector3::new(8.0, 0.0, 0.0), tail),
            leg(Vector3::new(16.0, 0.0, 0.0), tail),
        ]);
        let w = outs[1].0.expect("wind");
        eprintln!("16 m/s with a 5 m/s tailwind: refused {}; wind {w:?}", outs[1].1);
        assert_eq!(outs[1].1, 0, "{outs:?}");
        assert!(
            (Vector2::new(w.north, w.east) - Vector2::new(5.0, 0.0)).norm() < 1.5,
            "{w:?}"
        );
        // Hovering in 17 m/s of wind, then in 5: back in range once the
        // estimates are (a wind known from before does not hold it past).
        let (mut core, outs) = run(&[
            leg(Vector3::zeros(), Vector3::new(-17.0, 0.0, 0.0)),
            leg(Vector3::zeros(), Vector3::new(-5.0, 0.0, 0.0)),
        ]);
        let w = outs[1].0.expect("wind again");
        let err = (Vector2::new(w.north, w.east) - Vector2::new(-5.0, 0.0)).norm();
        eprintln!("hover in 17 m/s, then 5: wind again, {err:.2} m/s off");
        assert!(err < 1.5, "{w:?}");
        assert!(core.take_events().contains(&CoreEvent::InRange));
        // Hovering in wind: no ground speed to go by.
        for speed in [13.0, 15.0, 16.0, 17.0] {
            let (core, outs) = run(&[leg(Vector3::zeros(), Vector3::new(-speed, 0.0, 0.0))]);
            let refused = core.stats().past_range;
            let err = outs[0]
                .0
                .map(|w| (Vector2::new(w.north, w.east) - Vector2::new(-speed, 0.0)).norm());
            let said = core
                .events
                .iter()
                .filter(|e| matches!(e, CoreEvent::PastRange { .. }))
                .count();
            eprintln!("hover in {speed} m/s of wind: {refused} of 300 estimates refused ({said} warning); the output's error {err:?} m/s");
            assert!(said <= 1, "{said}");
            if speed == 13.0 {
                assert!(refused == 0 && err.is_some_and(|e| e < 1.5), "{refused} {err:?}");
            }
            // Past the response's zero, where the in-plane readings fold
            // back onto slower flows, the z readings still tell.
            if speed >= 15.0 {
                assert!(refused >= 200 && err.is_none() && said == 1, "{refused} {err:?}");
            }
            if speed == 17.0 {
                assert!(refused >= 270, "{refused}");
            }
        }
    }

    /// Far past the range the free whiskers' axes reach the sensor's full
    /// scale and the readers leave those samples out, while the shadowed
    /// whiskers read a slower flow: their z and the estimate alone can pass
    /// as in range. The full-scale samples and the readings no airflow in
    /// range gives keep every wind out ([`Core::rail_airflow`]). Hovering
    /// in 19-40 m/s of wind and flying at 25 m/s in calm air, two seeds
    /// each, 600 frames at 100 Hz: no wind at any frame. Before them,
    /// hovering in 23, 25 and 40 m/s sent winds 11-51 m/s off.
    #[test]
    fn no_wind_far_past_the_range() {
        let config = Config::default_config();
        let att = Attitude::deg(0.0, 0.0, 0.0);
        let r = att.r_na(0.0);
        for (v, w) in [(0.0, 19.0), (0.0, 23.0), (0.0, 25.0), (0.0, 40.0), (25.0, 0.0)] {
            for seed in [41u64, 42] {
                let vel = Vector3::new(v, 0.0, 0.0);
                let flows = [flow_of(crate::frames::relative_array(
                    &r,
                    &Vector3::new(-w, 0.0, 0.0),
                    &vel,
                ))];
                let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), seed);
                let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
                let mut core = Core::new(&config, cal);
                sim.settle(&flows);
                let (mut sent, mut left_out) = (0, 0);
                for k in 0..600u64 {
                    let t = k * 10_000;
                    core.on_incoming(t, &Incoming::Attitude(att));
                    core.on_incoming(t, &Incoming::LocalVelocity(vel));
                    let mut f = sim.step(&flows);
                    f.time_us = t;
                    left_out += f
                        .full_scale
                        .iter()
                        .flatten()
                        .filter(|s| s.axes[0] || s.axes[1])
                        .count();
                    core.on_frame(&f);
                    sent += usize::from(core.wind_out(t).is_some());
                }
                let said = core
                    .take_events()
                    .iter()
                    .filter(|e| matches!(e, CoreEvent::PastRange { .. }))
                    .count();
                eprintln!(
                    "v {v} m/s, wind {w} m/s, seed {seed}: {} refused, {left_out} samples left out (Bx or By at full scale), winds out {sent}",
                    core.stats().past_range
                );
                assert_eq!(sent, 0, "v {v} wind {w} seed {seed}");
                assert!(core.stats().past_range > 0, "v {v} wind {w} seed {seed}");
                assert_eq!(said, 1, "v {v} wind {w} seed {seed}");
                if w >= 23.0 {
                    assert!(left_out > 100, "{left_out}");
                }
            }
        }
    }

    /// What says the airflow is at least some speed whatever the estimate
    /// (the guard takes it past the limit): Bx or By at full scale when the
    /// sample as read is over twice the response's peak, Bz on the rail z
    /// grows toward, an in-plane sample over twice the peak; from two
    /// whiskers, each in two frames of the output window, never one alone
    /// nor one frame.
    #[test]
    fn full_scale_and_impossible_samples_bound_the_airflow() {
        let config = Config::default_config();
        let mut cal = Calibration::identity(&config.geometry, 5.5);
        for w in &mut cal.whiskers {
            // Bz falls with the tilt: z = (bz - 30) / -1.5.
            w.z = Some(crate::calibration::ZCal {
                offset_mt: 30.0,
                gain_mt: -1.5,
            });
        }
        let mut core = Core::new(&config, cal.clone());
        let limit = core.max_airflow;
        let fm = core.forward.clone();
        let frame = |t: u64, rails: &[(usize, [f64; 3], [bool; 3])]| {
            let mut f = Frame::new(4);
            f.time_us = t;
            for i in 0..4 {
                f.set_sample(i, [0.5, 0.0, 29.0], [false; 3]);
            }
            for &(i, raw, axes) in rails {
                f.set_sample(i, raw, axes);
            }
            f
        };
        let feed = |core: &mut Core, t: u64, rails: &[(usize, [f64; 3], [bool; 3])]| {
            core.note_full_scale(t, &frame(t, rails));
            core.rail_airflow()
        };
        let x = [true, false, false];
        let x_rail = [266.1, 0.0, 29.0];
        let s_rail = fm.reversed_speed(266.1);
        assert!(s_rail > limit, "{s_rail}");
        // One whisker with Bx at full scale, in two frames: a fault, not
        // the airflow.
        assert_eq!(feed(&mut core, 0, &[(1, x_rail, x)]), None);
        assert_eq!(feed(&mut core, 10_000, &[(1, x_rail, x)]), None);
        // A second one, in one frame: not yet; in two: the bound.
        assert_eq!(feed(&mut core, 20_000, &[(3, x_rail, x)]), None);
        let s = feed(&mut core, 30_000, &[(3, x_rail, x)]).unwrap();
        assert!((s - s_rail).abs() < 1e-9, "{s} {s_rail}");
        assert_eq!(core.rail_past(), Some(s));
        // Past the output window it is forgotten.
        assert_eq!(feed(&mut core, 2_000_000, &[]), None);
        // Bx at full scale with a sample under twice the peak (a magnet
        // close enough to reach full scale in range): nothing.
        let near = [4.0, 0.0, 29.0];
        for t in [3_000_000, 3_010_000] {
            assert_eq!(feed(&mut core, t, &[(0, near, x), (2, near, x)]), None);
        }
        // Bz on its lower rail, where z grows (z = 197): at least that
        // speed.
        let zb = [false, false, true];
        let z_low = [0.5, 0.0, -266.1];
        let s_low = fm.speed_of_z((-266.1 - 30.0) / -1.5);
        assert!(s_low > limit, "{s_low}");
        assert_eq!(
            feed(&mut core, 5_000_000, &[(0, z_low, zb), (2, z_low, zb)]),
            None
        );
        let s = feed(&mut core, 5_010_000, &[(0, z_low, zb), (2, z_low, zb)]).unwrap();
        assert!((s - s_low).abs() < 1e-9, "{s} {s_low}");
        // A bound is the median of its whisker's frames: one odd frame (Bx
        // at full scale, far faster) does not raise it.
        let s = feed(&mut core, 5_020_000, &[(0, x_rail, x), (2, z_low, zb)]).unwrap();
        assert!((s - s_low).abs() < 1e-9, "{s} {s_low}");
        // Bz on its upper rail, which z moves away from (z < 0): nothing.
        let z_high = [0.5, 0.0, 266.1];
        for t in [8_000_000, 8_010_000] {
            assert_eq!(feed(&mut core, t, &[(0, z_high, zb), (2, z_high, zb)]), None);
        }
        // A Bz rail reached in range (a gain of -30 mT: the rail is z =
        // 9.9) bounds the airflow under the limit: the guard takes nothing.
        let mut slow = cal.clone();
        for w in &mut slow.whiskers {
            w.z = Some(crate::calibration::ZCal {
                offset_mt: 30.0,
                gain_mt: -30.0,
            });
        }
        let mut c2 = Core::new(&config, slow);
        feed(&mut c2, 0, &[(0, z_low, zb), (2, z_low, zb)]);
        let s = feed(&mut c2, 10_000, &[(0, z_low, zb), (2, z_low, zb)]).unwrap();
        assert!(s < limit, "{s}");
        assert_eq!(c2.rail_past(), None);
        // With z off the Bz rail says nothing (Bx still does).
        let mut off = config.clone();
        off.file.fit.z_sigma = 0.0;
        let mut c3 = Core::new(&off, cal.clone());
        for t in [0, 10_000] {
            assert_eq!(feed(&mut c3, t, &[(0, z_low, zb), (2, z_low, zb)]), None);
        }
        let y = [false, true, false];
        let y_rail = [0.0, -266.1, 29.0];
        feed(&mut c3, 20_000, &[(0, x_rail, x), (2, y_rail, y)]);
        let s = feed(&mut c3, 30_000, &[(0, x_rail, x), (2, y_rail, y)]);
        assert!(s.is_some_and(|s| (s - s_rail).abs() < 1e-9), "{s:?}");
        // In-plane samples over twice the peak response, from two whiskers
        // in two frames, bound the airflow past the response's zero; with
        // the limit raised past that bound the guard takes nothing.
        let peak = fm.curve(fm.peak_speed()).0;
        let at = |k: f64| [k * peak, 0.0, 29.0];
        let none = [false; 3];
        let mut c4 = Core::new(&config, cal.clone());
        assert_eq!(feed(&mut c4, 0, &[(0, at(1.9), none), (1, at(1.9), none)]), None);
        assert_eq!(
            feed(&mut c4, 10_000, &[(0, at(1.9), none), (1, at(1.9), none)]),
            None
        );
        assert_eq!(feed(&mut c4, 20_000, &[(0, at(2.1), none)]), None);
        assert_eq!(
            feed(&mut c4, 30_000, &[(0, at(2.1), none), (1, at(2.1), none)]),
            None
        );
        let s = feed(&mut c4, 40_000, &[(0, at(2.1), none), (1, at(2.1), none)]).unwrap();
        let want = fm.reversed_speed(2.1 * peak);
        assert!((s - want).abs() < 1e-9 && s > limit, "{s} {want}");
        assert_eq!(c4.rail_past(), Some(s));
        let mut raised = config.clone();
        raised.file.service.max_airflow_mps = 30.0;
        let mut c5 = Core::new(&raised, cal);
        feed(&mut c5, 0, &[(0, at(2.1), none), (1, at(2.1), none)]);
        let s = feed(&mut c5, 10_000, &[(0, at(2.1), none), (1, at(2.1), none)]).unwrap();
        assert!((s - want).abs() < 1e-9, "{s}");
        assert_eq!(c5.rail_past(), None);
    }

    /// Single in-plane samples over twice the response's peak, the range
    /// guard's evidence, in the simulator: none at 11 m/s, rare at 13 m/s
    /// (within the range), the rule past it. One flow at five headings,
    /// 2,000 frames each, a count of whisker samples; prints the counts.
    #[test]
    fn samples_over_twice_the_peak_come_from_past_the_range() {
        let config = Config::default_config();
        let mut counts = vec![];
        for speed in [11.0, 13.0, 14.0, 16.0] {
            let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 7);
            let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
            let big = Core::new(&config, cal.clone()).big_reading;
            let (mut over, mut all) = (0usize, 0usize);
            for phi in [0.0, 30.0, 45.0, 90.0, 180.0] {
                let flows = [Flow::deg(phi, speed)];
                sim.settle(&flows);
                for _ in 0..2000 {
                    let f = sim.step(&flows);
                    for (w, raw) in cal.whiskers.iter().zip(&f.samples) {
                        if let Some(raw) = raw {
                            all += 1;
                            over += usize::from(w.apply(raw).norm() > big);
                        }
                    }
                }
            }
            eprintln!("{speed} m/s: {over} of {all} single samples over twice the peak ({big:.2})");
            counts.push(over as f64 / all as f64);
        }
        assert_eq!(counts[0], 0.0, "{counts:?}");
        assert!(counts[1] < 1e-3, "{counts:?}");
        assert!(counts[3] > 0.1, "{counts:?}");
    }

    /// Frames that give no readings (every whisker left out at full scale)
    /// still forget what has left the output window.
    #[test]
    fn full_scale_evidence_stays_within_the_output_window() {
        let config = Config::default_config();
        let mut core = Core::new(&config, Calibration::identity(&config.geometry, 5.5));
        for k in 0..1000u64 {
            let mut f = Frame::new(4);
            f.time_us = k * 10_000;
            for i in 0..4 {
                f.set_sample(i, [266.1, 0.0, 0.0], [true, false, false]);
            }
            assert_eq!(core.on_frame(&f), None);
        }
        // 1 s of output window at 100 Hz, 4 whiskers.
        assert!(
            (1..=4 * 101).contains(&core.rail_seen.len()),
            "{}",
            core.rail_seen.len()
        );
    }

    /// The z readings' airflow: the fastest whisker's when the second
    /// agrees, else the second's; none with fewer than two z readings or
    /// with z off; the output window's mean.
    #[test]
    fn bz_airflow_needs_two_whiskers_and_can_be_off() {
        let config = Config::default_config();
        let cal = Calibration::identity(&config.geometry, 5.5);
        let mut core = Core::new(&config, cal.clone());
        let fm = core.forward.clone();
        let at = |zs: &[Option<f64>]| -> Vec<Reading> {
            zs.iter()
                .enumerate()
                .map(|(i, &z)| Reading {
                    z,
                    ..Reading::xy(i, Vector2::new(1.0, 0.0))
                })
                .collect()
        };
        let (z15, z14, z13) = (fm.z_of(15.0), fm.z_of(14.0), fm.z_of(13.0));
        // Agreeing whiskers: the fastest.
        let s = core
            .bz_airflow(0, &at(&[Some(z15), Some(z14), Some(z13), None]))
            .unwrap();
        assert!((s - 15.0).abs() < 1e-9, "{s}");
        // One whisker's z on its rail: the second fastest (window mean of
        // the two frames: (15 + 13) / 2).
        let s = core
            .bz_airflow(10_000, &at(&[Some(fm.z_of(25.0)), Some(z13), Some(z13), None]))
            .unwrap();
        assert!((s - 14.0).abs() < 1e-9, "{s}");
        // One z reading, or none: nothing to say (and nothing added).
        assert_eq!(core.bz_airflow(20_000, &at(&[Some(z15), None, None, None])), None);
        assert_eq!(
            core.bz_airflow(30_000, &at(&[Some(f64::NAN), Some(z15), None, None])),
            None
        );
        // Past the output window, the old frames are gone.
        let s = core
            .bz_airflow(5_000_000, &at(&[Some(z13), Some(z13), None, None]))
            .unwrap();
        assert!((s - 13.0).abs() < 1e-9, "{s}");
        // z off.
        let mut off = config.clone();
        off.file.fit.z_sigma = 0.0;
        let mut core = Core::new(&off, cal);
        assert_eq!(core.bz_airflow(0, &at(&[Some(z15), Some(z15), None, None])), None);
    }

    #[test]
    fn the_triangle_past_the_response_peak() {
        // 10 m/s into a 3.5 m/s headwind: 13.5 m/s of relative airflow, past
        // the sensor's response peak (11 m/s); the one-flow fit's speed
        // ladder and the z readings keep it on the right branch. (At 14 m/s
        // the simulator's 5 % gusts carry the airflow itself past the range,
        // 14.6 m/s, for seconds at a time, and the z readings say so.)
        let att = Attitude::deg(0.0, 0.0, 0.0);
        let (v, wind) = (Vector3::new(10.0, 0.0, 0.0), Vector3::new(-3.5, 0.0, 0.0));
        let flight = [flow_of(crate::frames::relative_array(&att.r_na(0.0), &wind, &v))];
        let mut core = run_flows(ServiceMethod::Auto, att, v, &flight, 31);
        assert_eq!(core.in_use(), Some(InUse::Triangle), "{:?}", core.rule());
        let w = core.wind_out(2_990_000).unwrap();
        let err = (Vector2::new(w.north, w.east) - Vector2::new(-3.5, 0.0)).norm();
        eprintln!("13.5 m/s relative airflow: triangle error {err:.2} m/s");
        assert!(err < 1.5, "{w:?}");
        // At 14 m/s, printed only: how much the gusts put past the range.
        let wind = Vector3::new(-4.0, 0.0, 0.0);
        let flight = [flow_of(crate::frames::relative_array(&att.r_na(0.0), &wind, &v))];
        let mut core = run_flows(ServiceMethod::Auto, att, v, &flight, 31);
        let said = core
            .take_events()
            .iter()
            .filter(|e| matches!(e, CoreEvent::PastRange { .. }))
            .count();
        assert!(said <= 1, "{said}");
        let w = core.wind_out(2_990_000);
        eprintln!(
            "14 m/s relative airflow: {} of {} estimates refused past the range; at 3 s {}",
            core.stats().past_range,
            core.stats().past_range + core.stats().estimates,
            w.map_or("no wind".into(), |w| format!(
                "{:.2} m/s off",
                (Vector2::new(w.north, w.east) - Vector2::new(-4.0, 0.0)).norm()
            ))
        );
    }

    #[test]
    fn the_rule_runs_at_its_rate_and_fit_is_auto() {
        let att = Attitude::deg(0.0, 0.0, 0.0);
        let v = Vector3::new(5.0, 0.0, 0.0);
        let r = att.r_na(0.0);
        let flight = [flow_of(crate::frames::relative_array(
            &r,
            &Vector3::new(0.0, 6.0, 0.0),
            &v,
        ))];
        let auto = run_flows(ServiceMethod::Auto, att, v, &flight, 11);
        // 3 s of frames at 100 Hz, the rule at 10 Hz.
        let n = auto.stats().rule_fits;
        assert!((28..=32).contains(&n), "{n} rule steps in 3 s");
        assert_eq!(auto.stats().estimates, 296);
        let fit = run_flows(ServiceMethod::Fit, att, v, &flight, 11);
        assert_eq!(fit.rule(), auto.rule());
        assert_eq!(fit.stats(), auto.stats());
        // The method names round-trip through the config.
        for m in [ServiceMethod::Auto, ServiceMethod::Fit] {
            let c = Config::parse(&format!("[service]\nmethod = \"{}\"\n", m.name()), "t.toml").unwrap();
            assert_eq!(c.file.service.method, m);
        }
    }

    #[test]
    fn the_rule_without_telemetry() {
        let att = Attitude::deg(0.0, 0.0, 0.0);
        let v = Vector3::new(5.5, 0.0, 0.0);
        let wind = Vector3::new(0.0, 7.5, 0.0);
        let r = att.r_na(0.0);
        // Two sources, then the telemetry stops: the blind fit goes on, flow 2
        // is still the wind, rotated with the last attitude.
        let sources = [
            flow_of(crate::frames::flow1_array(&r, &v)),
            flow_of(crate::frames::relative_array(&r, &wind, &Vector3::zeros())),
        ];
        let mut core = run_flows_for(ServiceMethod::Auto, att, v, &sources, 12, 600, 300);
        let (two, share) = core.rule();
        assert!(two, "share {share}");
        assert_eq!(core.in_use(), Some(InUse::Fit2));
        let ev = core.take_events();
        assert!(
            ev.contains(&CoreEvent::Method {
                to: InUse::Fit2,
                reason: "telemetry stale, two sources"
            }),
            "{ev:?}"
        );
        let w = core.wind_out(5_990_000).unwrap();
        let err = (Vector2::new(w.north, w.east) - Vector2::new(0.0, 7.5)).norm();
        eprintln!("blind two sources: wind {w:?}, error {err:.2} m/s");
        assert!(err < 3.0, "{w:?}");
        // One air mass, then the telemetry stops: nothing tells the wind
        // from the relative airflow, Method 2 with its floor.
        let flight = [flow_of(crate::frames::relative_array(&r, &wind, &v))];
        let core = run_flows_for(ServiceMethod::Auto, att, v, &flight, 12, 600, 300);
        assert!(!core.rule().0);
        assert_eq!(core.in_use(), Some(InUse::Method2));
    }

    /// Blind, the wind is the flow farther from the drone's last known
    /// motion, not fit2's stronger flow: flying at 8 m/s across a 5 m/s
    /// wind, the stronger flow is the drone's own.
    #[test]
    fn blind_two_sources_keep_the_wind_by_continuity() {
        let att = Attitude::deg(0.0, 0.0, 0.0);
        let r = att.r_na(0.0);
        let (v, wind) = (Vector3::new(8.0, 0.0, 0.0), Vector3::new(0.0, 5.0, 0.0));
        let sources = [
            flow_of(crate::frames::flow1_array(&r, &v)),
            flow_of(crate::frames::relative_array(&r, &wind, &Vector3::zeros())),
        ];
        let mut core = run_flows_for(ServiceMethod::Auto, att, v, &sources, 13, 600, 300);
        assert!(core.rule().0, "{:?}", core.rule());
        assert_eq!(core.in_use(), Some(InUse::Fit2));
        let w = core.wind_out(5_990_000).unwrap();
        let err = (Vector2::new(w.north, w.east) - Vector2::new(0.0, 5.0)).norm();
        eprintln!("blind, flying faster than the wind: wind {w:?}, error {err:.2} m/s");
        // fit2 on the 2x2 is poor (docs/evaluation.md), and says so; but what it sends
        // is the wind, not the drone's own motion (-v, 8 m/s south), which
        // fit2's stronger flow would have made of it (10.4 m/s off).
        let from_motion = (Vector2::new(w.north, w.east) - Vector2::new(-8.0, 0.0)).norm();
        assert!(err < 4.0 && from_motion > 2.0 * err, "{w:?}");
        assert!(w.horiz_accuracy > err, "{w:?}");
        // The estimate's labels follow: flow 1 is the motion (toward the tail).
        let mut e = Estimate {
            method: crate::estimator::Method::Fit2,
            phi1_deg: Some(90.0),
            phi2_deg: Some(180.0),
            v1_mps: Some(5.0),
            v2_mps: Some(8.0),
            used: Default::default(),
            uncertainty: None,
        };
        motion_first(&mut e, &Core::hint(&att, &v, 0.0));
        assert_eq!(
            (e.phi1_deg, e.v1_mps, e.phi2_deg, e.v2_mps),
            (Some(180.0), Some(8.0), Some(90.0), Some(5.0))
        );
        motion_first(&mut e, &Core::hint(&att, &v, 0.0));
        assert_eq!(e.phi1_deg, Some(180.0));
    }

    #[test]
    fn fit2_is_blind_and_reports_its_covariance() {
        let att = Attitude::deg(0.0, 0.0, 0.0);
        let v = Vector3::new(6.0, 0.0, 0.0);
        let r = att.r_na(0.0);
        let sources = [
            flow_of(crate::frames::flow1_array(&r, &v)),
            flow_of(crate::frames::relative_array(
                &r,
                &Vector3::new(0.0, 8.0, 0.0),
                &Vector3::zeros(),
            )),
        ];
        let mut core = run_flows(ServiceMethod::Fit2, att, v, &sources, 5);
        assert_eq!(core.in_use(), Some(InUse::Fit2));
        let w = core.wind_out(2_990_000).unwrap();
        assert!(w.var_horiz.is_finite() && w.var_horiz > 0.0, "{w:?}");
    }
}
