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
//!   [`crate::core::frames::wind_ned`]). No estimate while telemetry is stale.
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

use crate::core::calibration::Calibration;
use crate::core::estimator::{
    Estimate, Estimator, Fit, FitKind, Flow1, ForwardModel, Method1, Method2, Reading,
};
use crate::core::fault::{FaultWatch, Flows};
use crate::core::frames::{flow1_array, wind_ned, Attitude};
use crate::core::pipeline::{Frame, Front};
use crate::io::config::{Config, ServiceMethod};
use crate::link::codec::{Incoming, WindOut};
use crate::service::telemetry::{Telemetry, VehicleState, VelocitySource};
use nalgebra::{Vector2, Vector3};
use std::collections::VecDeque;

pub mod blind;
mod kinds;
mod methods;
mod range;
pub mod refining;

pub use kinds::{CoreEvent, CoreStats, InUse, TelemetryState, WindEstimate};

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
    /// The telemetry's state, and whether it has been fresh since the
    /// start (or the last reset): its changes are said only then.
    tel_state: TelemetryState,
    tel_was_fresh: bool,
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
    /// The fault watch (`[sensor] fault_watch`), and the flows of this
    /// frame's estimate for it (the triangle's or fit1's).
    fault: Option<FaultWatch>,
    fault_flows: Option<Flows>,
    /// Whiskers found faulty, out for the rest of the run.
    faulty: Vec<bool>,
    /// The live refinement (`[calibration] refine_in_flight`).
    refining: Option<refining::Refining>,
    /// The blind fallback after a loss of the ground velocity
    /// ([`blind`]).
    blind: blind::Blind,
}

impl Core {
    /// A core for this config and calibration.
    pub fn new(config: &Config, calibration: Calibration) -> Self {
        let model = config.model(&calibration);
        let forward = ForwardModel::new(model.geometry.clone(), model.wake, model.speed_law);
        let opts = config.file.estimator.options();
        let s = &config.file.service;
        let turntable = model.turntable.clone();
        let big_reading = match forward.peak_speed() {
            p if p.is_finite() => 2.0 * forward.curve(p).0,
            _ => f64::INFINITY,
        };
        let refining = config.file.calibration.refine_in_flight.then(|| {
            let opts = crate::core::refine::RefineOptions {
                max_change_per_min: config.file.calibration.max_change_per_min,
                ..Default::default()
            };
            let r = refining::Refining::new(
                forward.clone(),
                &calibration,
                opts,
                s.mount_yaw_deg.to_radians(),
                (s.stale_s * 1e6) as u64,
            );
            if r.is_none() {
                tracing::warn!(
                    "[calibration] refine_in_flight: a whisker's matrix is singular; no refinement"
                );
            }
            r
        });
        let mut core = Self {
            refining: refining.flatten(),
            blind: blind::Blind::new(
                crate::core::estimator::Track2::new(model.clone()),
                blind::AidLimits {
                    on: config.file.output.velocity_aid,
                    max_sigma_mps: config.file.output.velocity_aid_max_sigma_mps,
                    max_s: config.file.output.velocity_aid_max_s,
                },
            ),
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
            fault: config
                .file
                .sensor
                .fault_watch
                .then(|| FaultWatch::new(config.file.sensor.fault)),
            fault_flows: None,
            faulty: vec![false; config.geometry.len()],
            rule_stat: 0.0,
            track0: None,
            last_full0: None,
            rule_two: false,
            last_t: None,
            rule_us: (1e6 / s.rule_hz) as u64,
            front: Front::new(calibration, config.file.signal.window)
                .with_law(model.speed_law.exponent, model.wake.compression),
            telemetry: Telemetry::new().velocity_needs_gnss(s.velocity_needs_gnss),
            method: s.method,
            stale_us: (s.stale_s * 1e6) as u64,
            mount_yaw: s.mount_yaw_deg.to_radians(),
            window_us: (s.output_window_s * 1e6) as u64,
            recent: VecDeque::new(),
            in_use: None,
            tel_ok: false,
            tel_state: TelemetryState::Lost,
            tel_was_fresh: false,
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

    /// The telemetry's state as of the last frame the estimators saw (one
    /// with a full filter window and two whiskers or more): frames that
    /// give no readings leave it as it was. [`TelemetryState::Lost`]
    /// before any.
    pub fn telemetry_state(&self) -> TelemetryState {
        self.tel_state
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
                source,
                velocity_valid,
            } => {
                let was = self.telemetry.gnss_lost();
                self.telemetry.push_nav_status(t_us, *source, *velocity_valid);
                if self.telemetry.gnss_lost() != was {
                    self.events.push(CoreEvent::Gnss { lost: !was });
                }
            }
            _ => {}
        }
    }

    /// Forget the telemetry (the autopilot rebooted), but a GNSS loss
    /// ([`crate::service::telemetry::Gnss::rebooted`]): estimates wait for
    /// it to be fresh again.
    /// Its state starts over as at start-up: nothing is said of it until
    /// it is fresh again.
    pub fn reset_telemetry(&mut self) {
        self.telemetry.clear();
        self.tel_ok = false;
        self.blind.reset();
        self.tel_state = TelemetryState::Lost;
        self.tel_was_fresh = false;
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
    /// [`crate::service::telemetry::ACCEL_FLOOR`]), and never past [`BRIDGE_MAX_S`].
    /// After that it serves again once fresh: stale comes later than
    /// `stale_s`, fresh at `stale_s` (the band between is the hysteresis).
    /// Once the GNSS fix is lost ([`crate::service::telemetry::Gnss`]) it
    /// does not serve, bridged or not.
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
        // A GNSS loss (velocities dropped for it) is no gap to bridge: the
        // velocity is known bad from its verdict on.
        self.tel_ok = !self.telemetry.gnss_lost()
            && (fresh || (self.tel_ok && age_s <= BRIDGE_MAX_S && drift <= BRIDGE_MPS));
        if !self.tel_ok {
            return None;
        }
        state.map(|s| (s, drift))
    }

    /// The telemetry's state at `t`, given whether it serves
    /// ([`Core::usable_telemetry`]); an event when it changed, once the
    /// telemetry has been fresh.
    fn note_telemetry_state(&mut self, t: u64, serves: bool) {
        let now = if serves {
            TelemetryState::Fresh
        } else if self.telemetry.attitude_within(t, self.stale_us).is_some() {
            TelemetryState::VelocityLost
        } else {
            TelemetryState::Lost
        };
        if now != self.tel_state && self.tel_was_fresh {
            self.events.push(CoreEvent::Telemetry(now));
        }
        self.tel_state = now;
        self.tel_was_fresh |= now == TelemetryState::Fresh;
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
        if let Some(r) = self.refining.as_mut() {
            if let Some(c) = r.on_frame(frame, &self.telemetry, self.last_wind) {
                self.front.set_calibration(c);
            }
        }
        let readings: Vec<Reading> = self.front.push(frame)?.to_vec();
        if readings.len() < 2 {
            self.stats.too_few_whiskers += 1;
            return None;
        }
        let usable = self.usable_telemetry(t);
        self.note_telemetry_state(t, usable.is_some());
        let state = usable.map(|u| u.0);
        self.note_loss(t, state.as_ref());
        self.fault_flows = None;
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
                // its last verdict. Two sources: the flows tracked from the
                // last state; one air mass: the last wind held; with
                // neither, the blind methods of one window.
                if self.rule_two {
                    self.track2(t, &readings).or_else(|| {
                        self.set_in_use(InUse::Fit2, "telemetry stale, two sources");
                        self.fit2(t, &readings).map(|(w, _)| w)
                    })
                } else {
                    self.held(t, &readings).or_else(|| {
                        self.set_in_use(InUse::Method2, "telemetry stale");
                        self.method2(t, &readings)
                    })
                }
            }
            (ServiceMethod::Fit1, None) => self.track2(t, &readings).or_else(|| {
                self.set_in_use(InUse::Fit2, "telemetry stale");
                self.fit2(t, &readings).map(|(w, _)| w)
            }),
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
                self.watch_faults(t, &readings);
                self.accept_aid();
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

    /// The fault watch on this frame's readings and its estimate's flows.
    fn watch_faults(&mut self, t: u64, readings: &[Reading]) {
        let (Some(w), Some(flows)) = (self.fault.as_mut(), self.fault_flows) else {
            return;
        };
        if let Some(f) = w.observe(t, readings, &self.forward, flows) {
            if let Some(out) = self.faulty.get_mut(f.index) {
                *out = true;
            }
            self.events.push(CoreEvent::Faulty(f));
        }
    }

    /// The live refinement, when on.
    pub fn refining(&self) -> Option<&refining::Refining> {
        self.refining.as_ref()
    }

    /// The calibration the front applies now.
    pub fn calibration(&self) -> &Calibration {
        self.front.calibration()
    }

    /// Whether whisker `i` (geometry order) was found faulty.
    pub fn is_faulty(&self, i: usize) -> bool {
        self.faulty.get(i).copied().unwrap_or(false)
    }

    /// Take the samples of the whiskers found faulty out of a frame, before
    /// it is fed ([`Core::on_frame`]): they sit out as a whisker out does.
    pub fn leave_out_faulty(&self, frame: &mut Frame) {
        for (i, _) in self.faulty.iter().enumerate().filter(|(_, out)| **out) {
            if let Some(s) = frame.samples.get_mut(i) {
                *s = None;
            }
            if let Some(s) = frame.full_scale.get_mut(i) {
                *s = None;
            }
        }
    }

    /// The fault watch's judgements so far (0 when it is off).
    pub fn fault_steps(&self) -> u64 {
        self.fault.as_ref().map_or(0, |w| w.steps())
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
    let m = crate::core::angle::unit(motion.phi1_rad) * motion.v1_mps.unwrap_or(0.0);
    let at = |p: f64, v: f64| (crate::core::angle::unit(p.to_radians()) * v - m).norm();
    if at(p2, v2) >= at(p1, v1) {
        return;
    }
    (e.phi1_deg, e.phi2_deg, e.v1_mps, e.v2_mps) = (Some(p2), Some(p1), Some(v2), Some(v1));
    if let Some(u) = e.uncertainty.as_mut() {
        u.cov = crate::core::estimator::fit::swap_flows(&u.cov);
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
mod tests;
