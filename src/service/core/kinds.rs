//! What the core tells: the method behind an estimate, the estimate, the
//! telemetry's state, the events for the link and its counts.

use crate::core::fault::Fault;
use nalgebra::Vector2;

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
    /// The two flows tracked from the last known state (two sources,
    /// the ground velocity lost): [`crate::core::estimator::track2`].
    Track2,
    /// The last wind held (one air mass, the ground velocity lost: the
    /// array's one relative airflow cannot tell the wind from the
    /// motion), its accuracy growing with the time since the loss.
    Held,
}

impl InUse {
    /// Name for logs and CSV.
    pub fn name(&self) -> &'static str {
        match self {
            InUse::Triangle => "triangle",
            InUse::Method1 => "method1",
            InUse::Method2 => "method2",
            InUse::Fit1 => "fit1",
            InUse::Fit2 => "fit2",
            InUse::Track2 => "track2",
            InUse::Held => "held",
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
            InUse::Track2,
            InUse::Held,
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
            InUse::Track2 => 6.0,
            InUse::Held => 7.0,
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

/// What the telemetry allows, judged on each frame the estimators see
/// ([`super::Core::telemetry_state`]).
///
/// It says what arrives; it does not choose the method (the methods follow
/// `Core::usable_telemetry`'s verdict, the same one as [`Fresh`]).
///
/// [`Fresh`]: TelemetryState::Fresh
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TelemetryState {
    /// The telemetry serves the estimates: attitude and ground velocity
    /// within `[service] stale_s`, or held through a short gap (bridged).
    Fresh,
    /// It does not serve, but an ATTITUDE arrived within `stale_s`: the
    /// ground velocity went stale (a GNSS outage, the autopilot saying its
    /// velocity is invalid, or a link that carries attitude only). Flow 1,
    /// the drone's own motion, is unknown.
    VelocityLost,
    /// It does not serve and no ATTITUDE arrived within `stale_s`
    /// (whatever the velocity: without an attitude it serves nothing), or
    /// none ever did.
    Lost,
}

impl TelemetryState {
    /// Name for logs.
    pub fn name(&self) -> &'static str {
        match self {
            TelemetryState::Fresh => "fresh",
            TelemetryState::VelocityLost => "velocity lost",
            TelemetryState::Lost => "lost",
        }
    }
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
    /// A whisker reads what the others do not explain
    /// ([`crate::core::fault`]): to be left out.
    Faulty(Fault),
    /// The telemetry's state changed to this ([`super::Core::telemetry_state`]).
    /// Said on every change, but only once the telemetry has been fresh
    /// (since the start, or since [`super::Core::reset_telemetry`]): the waits
    /// for it at start-up are not losses.
    Telemetry(TelemetryState),
    /// The GNSS receivers' fix was lost (`lost`) or is back
    /// ([`crate::service::telemetry::Gnss`]): while it is lost the
    /// autopilot's velocity, dead-reckoned, is not used (unless `[service]
    /// velocity_needs_gnss = false`).
    Gnss {
        /// Lost, or back.
        lost: bool,
    },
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
