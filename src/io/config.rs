//! The TOML config.
//!
//! ```toml
//! [array]
//! diameter_mm = 15.0
//! # either an explicit list of whiskers, or a layout:
//! #   layout = { kind = "grid", rows = 3, cols = 3, spacing_mm = 35.0 }
//! #   layout = { kind = "hex", spacing_mm = 35.0 }       (7 whiskers)
//! whiskers = [
//!   { id = 1, x_mm = -17.5, y_mm = 17.5 },
//!   { id = 2, x_mm = 17.5, y_mm = 17.5 },
//!   { id = 3, x_mm = -17.5, y_mm = -17.5 },
//!   { id = 4, x_mm = 17.5, y_mm = -17.5 },
//! ]
//!
//! [shadow]
//! k = 0.8                    # response ratio slope, 1 - k*occ
//!
//! [signal]
//! window = 5                 # moving-average window, samples
//! speed_exponent = 2.0       # |b| = (v / speed_mps)^exponent
//!
//! [estimator]
//! method = "auto"            # auto | single | method1 | method2 | fit0 | fit1 | fit2
//! step3 = "drop_unshadowed"  # method1 step 3: drop_unshadowed | keep_all
//! amplitude = "auto"         # auto | unit | speed | matched
//! labels = "outlier"         # method2: outlier | weaker
//! refine = 1                 # method2 refinement passes
//!
//! [model]                    # the fit methods' wake model (see estimator::forward)
//! deficit = ...              # fitted from the occlusion and spacing runs
//!
//! [fit]                      # the fit methods (see estimator::fit)
//! grid_deg = 5.0
//! ```
//! Every table and key is optional; the defaults are the values above.
//! Unknown keys are errors.

pub mod calibration;
use crate::core::calibration::Calibration;
use crate::core::estimator::{ArrayModel, Method, MethodOptions};
use crate::core::geometry::{Geometry, GeometryError, WhiskerPos};
use crate::core::pipeline::Pipeline;
use crate::core::shadow::ShadowModel;
use crate::core::signal::SpeedLaw;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// `[array]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArrayConfig {
    /// Cylinder diameter, mm.
    #[serde(default = "default_diameter")]
    pub diameter_mm: f64,
    /// Whisker ids and positions (ignored when `layout` is given, which
    /// must then be the only one of the two).
    #[serde(default = "default_whiskers")]
    pub whiskers: Vec<WhiskerPos>,
    /// A generated layout instead of the list.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub layout: Option<Layout>,
}

/// A generated array layout (`[array] layout = { kind = ... }`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum Layout {
    /// `rows` x `cols` at `spacing_mm` (see [`Geometry::grid`]).
    Grid {
        /// Rows (across, along y).
        rows: usize,
        /// Columns (along x).
        cols: usize,
        /// Spacing, mm.
        spacing_mm: f64,
    },
    /// Seven whiskers: one at the centre, six around (see [`Geometry::hex7`]).
    Hex {
        /// Neighbour spacing, mm.
        spacing_mm: f64,
    },
}

impl ArrayConfig {
    /// The geometry this table describes.
    pub fn geometry(&self) -> Result<Geometry, GeometryError> {
        match self.layout {
            None => Geometry::new(self.diameter_mm, self.whiskers.clone()),
            Some(Layout::Grid {
                rows,
                cols,
                spacing_mm,
            }) => Geometry::grid(rows, cols, spacing_mm, self.diameter_mm),
            Some(Layout::Hex { spacing_mm }) => Geometry::hex7(spacing_mm, self.diameter_mm),
        }
    }

    /// The table of an explicit geometry.
    pub fn from_geometry(g: &Geometry) -> Self {
        Self {
            diameter_mm: g.diameter_mm(),
            whiskers: g.whiskers().to_vec(),
            layout: None,
        }
    }
}

fn default_diameter() -> f64 {
    15.0
}

fn default_whiskers() -> Vec<WhiskerPos> {
    Geometry::default_2x2().whiskers().to_vec()
}

impl Default for ArrayConfig {
    fn default() -> Self {
        Self {
            diameter_mm: default_diameter(),
            whiskers: default_whiskers(),
            layout: None,
        }
    }
}

/// `[signal]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SignalConfig {
    /// Moving-average window, samples.
    pub window: usize,
    /// Exponent of the speed law.
    pub speed_exponent: f64,
}

impl Default for SignalConfig {
    fn default() -> Self {
        Self {
            window: 5,
            speed_exponent: 2.0,
        }
    }
}

/// `[estimator]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorConfig {
    /// The method.
    #[serde(default)]
    pub method: Method,
    /// Method 1 step 3.
    #[serde(default)]
    pub step3: crate::core::estimator::Step3,
    /// Amplitude of the predicted responses.
    #[serde(default)]
    pub amplitude: crate::core::estimator::Amplitude,
    /// Method 2 labels.
    #[serde(default)]
    pub labels: crate::core::estimator::Labels,
    /// Method 2 refinement passes.
    #[serde(default = "default_refine")]
    pub refine: u32,
}

fn default_refine() -> u32 {
    1
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        let o = MethodOptions::default();
        Self {
            method: Method::Auto,
            step3: o.step3,
            amplitude: o.amplitude,
            labels: o.labels,
            refine: o.refine,
        }
    }
}

impl EstimatorConfig {
    /// The method options.
    pub fn options(&self) -> MethodOptions {
        MethodOptions {
            step3: self.step3,
            amplitude: self.amplitude,
            labels: self.labels,
            refine: self.refine,
        }
    }
}

/// How the service estimates the wind (`[service] method`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ServiceMethod {
    /// The rule: while the blind fit finds one flow, one air mass and the
    /// wind triangle; while it finds two, two sources and `fit1`. With the
    /// velocity lost after it served and ATTITUDE still fresh: `track2`
    /// for two sources, the last wind held for one air mass; otherwise
    /// with stale telemetry `fit2` for two sources, Method 2 for one air
    /// mass. See [`crate::service::core`] and its `blind`.
    #[default]
    Auto,
    /// The wind triangle only (no estimate while telemetry is stale).
    Triangle,
    /// The paper's Method 1 (two distinct sources), Method 2 while stale.
    Method1,
    /// The paper's Method 2, always.
    Method2,
    /// The model fit, flow 1 (phi1, v1) from telemetry; `track2` after a
    /// loss of the velocity with ATTITUDE fresh, else `fit2` while stale.
    Fit1,
    /// The model fit, blind, always.
    Fit2,
    /// The same as `auto` (the name it had before `auto` took the rule).
    Fit,
}

impl ServiceMethod {
    /// The config name.
    pub fn name(&self) -> &'static str {
        match self {
            ServiceMethod::Auto => "auto",
            ServiceMethod::Triangle => "triangle",
            ServiceMethod::Method1 => "method1",
            ServiceMethod::Method2 => "method2",
            ServiceMethod::Fit1 => "fit1",
            ServiceMethod::Fit2 => "fit2",
            ServiceMethod::Fit => "fit",
        }
    }
}

/// `[link]`: the MAVLink connection and our identity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkConfig {
    /// Connection string: `udpin:`, `udpout:`, `tcpin:`, `tcpout:`, `serial:PORT:BAUD`.
    pub connect: String,
    /// Our system id; 0 = the autopilot's, learned from its HEARTBEAT.
    pub system_id: u8,
    /// Our component id (191, MAV_COMP_ID_ONBOARD_COMPUTER).
    pub component_id: u8,
    /// The autopilot's system id; 0 = that of the first HEARTBEAT of a real
    /// autopilot (a vehicle MAV_TYPE, MAV_AUTOPILOT neither INVALID nor
    /// GENERIC). Held for the run: telemetry, ACKs and heartbeats from any
    /// other system or component are ignored and counted.
    pub target_system: u8,
    /// The autopilot's component id; 0 = any (the first one heard).
    pub target_component: u8,
    /// Allow system id (and component id) 255, a ground station's.
    pub allow_gcs_system_id: bool,
    /// Rate asked for ATTITUDE and LOCAL_POSITION_NED (and
    /// GLOBAL_POSITION_INT), Hz.
    pub stream_hz: f64,
    /// Longest wait between reconnection attempts, s.
    pub reconnect_max_s: f64,
    /// MAVLink 2 signing: a file holding the 32-byte secret as 64 hex
    /// digits. Everything we send is signed; a signed frame that does not
    /// verify is dropped.
    pub signing_key_file: Option<String>,
    /// With a key: drop unsigned frames (and MAVLink 1) too.
    pub require_signed: bool,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            connect: "udpin:127.0.0.1:14540".into(),
            system_id: 0,
            component_id: 191,
            target_system: 0,
            target_component: 0,
            allow_gcs_system_id: false,
            stream_hz: 25.0,
            reconnect_max_s: 5.0,
            signing_key_file: None,
            require_signed: false,
        }
    }
}

/// The connection strings the service accepts.
pub const CONNECT_FORMS: &str =
    "udpin:HOST:PORT, udpout:HOST:PORT, udpbcast:HOST:PORT, tcpin:HOST:PORT, tcpout:HOST:PORT or serial:PATH:BAUD";

/// Whether `s` is a connection string of a form the link accepts (checked
/// at start-up, so a typo is an error at once, not a retry for ever).
pub fn check_connect(s: &str) -> Result<(), String> {
    let bad = |why: &str| Err(format!("[link] connect = {s:?}: {why}; use {CONNECT_FORMS}"));
    let Some((kind, rest)) = s.split_once(':') else {
        return bad("no kind before ':'");
    };
    let Some((head, tail)) = rest.rsplit_once(':') else {
        return bad("no ':' before the port or baud rate");
    };
    if head.is_empty() {
        return bad("no host or path");
    }
    match kind {
        "udpin" | "udpout" | "udpbcast" | "tcpin" | "tcpout" => match tail.parse::<u16>() {
            Ok(_) => Ok(()),
            Err(_) => bad(&format!("{tail:?} is not a port (0-65535)")),
        },
        "serial" => match tail.parse::<u32>() {
            Ok(b) if b > 0 => Ok(()),
            _ => bad(&format!("{tail:?} is not a baud rate")),
        },
        _ => bad(&format!("unknown kind {kind:?}")),
    }
}

/// `[service]`: what the service estimates and sends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServiceConfig {
    /// auto | triangle | method1 | method2 | fit1 | fit2 | fit.
    pub method: ServiceMethod,
    /// WIND_COV rate, Hz.
    pub wind_cov_hz: f64,
    /// Also send NAMED_VALUE_FLOAT FS_PHI1, FS_PHI2, FS_METHOD, FS_WDIR, FS_WSPD.
    pub named_values: bool,
    /// Send MAV_CMD_EXTERNAL_WIND_ESTIMATE (opt-in).
    pub external_wind: bool,
    /// Its rate, Hz (at most 1).
    pub external_wind_hz: f64,
    /// Telemetry older than this is stale, s.
    pub stale_s: f64,
    /// Mounting yaw of the array in the body frame, deg.
    pub mount_yaw_deg: f64,
    /// Window of the output smoothing (the mean sent, and the spread in
    /// `horiz_accuracy`), s.
    pub output_window_s: f64,
    /// How often the rule (`auto`) runs the blind fit while telemetry is
    /// fresh, Hz (at most once a frame).
    pub rule_hz: f64,
    /// The fastest airflow the array is trusted to measure, m/s: an
    /// estimate whose model puts a faster flow at any whisker, or a ground
    /// speed above it, gives no wind. 0 = the calibrated response's zero
    /// (past which a whisker reads the flow reversed; 14.6 m/s with the
    /// default `[model]`).
    pub max_airflow_mps: f64,
    /// Calibration file (not needed with the sim source, which calibrates
    /// its own simulated whiskers; given with it, the simulated whiskers
    /// are read through this file instead).
    pub calibration: Option<String>,
    /// Use the autopilot's velocity only while its GPS receivers
    /// (GPS_RAW_INT, GPS2_RAW) do not say the fix is lost: after a GNSS
    /// loss ArduPilot goes on sending a dead-reckoned velocity. Set false
    /// for a vehicle with another velocity source (optical flow, visual
    /// odometry); not with `[output] velocity_aid`, whose velocity the
    /// autopilot would then hand back as its own.
    pub velocity_needs_gnss: bool,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        Self {
            method: ServiceMethod::Auto,
            wind_cov_hz: 5.0,
            named_values: true,
            external_wind: false,
            external_wind_hz: 1.0,
            stale_s: 0.5,
            mount_yaw_deg: 0.0,
            output_window_s: 1.0,
            rule_hz: 10.0,
            max_airflow_mps: 0.0,
            calibration: None,
            velocity_needs_gnss: true,
        }
    }
}

/// Which wind messages the service sends (`[output] wind_messages`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum WindMessages {
    /// By the autopilot's kind: `both` on ArduPilot (WIND_COV, the standard
    /// message, and WIND, the one Mission Planner, MAVProxy and most
    /// ArduPilot tools read), `wind_cov` on PX4 and others.
    #[default]
    Auto,
    /// WIND_COV (#231): the wind toward north and east.
    WindCov,
    /// ArduPilot's WIND (#168): `direction` the wind comes FROM, deg;
    /// `speed_z` NaN.
    Wind,
    /// Both, at the same rate.
    Both,
}

impl WindMessages {
    /// The config name.
    pub fn name(&self) -> &'static str {
        match self {
            WindMessages::Auto => "auto",
            WindMessages::WindCov => "wind_cov",
            WindMessages::Wind => "wind",
            WindMessages::Both => "both",
        }
    }

    /// (WIND_COV, WIND) to send to an autopilot of `kind` (None: not heard yet).
    pub fn resolve(&self, kind: Option<crate::link::codec::AutopilotKind>) -> (bool, bool) {
        use crate::link::codec::AutopilotKind;
        match self {
            WindMessages::WindCov => (true, false),
            WindMessages::Wind => (false, true),
            WindMessages::Both => (true, true),
            WindMessages::Auto => (true, kind == Some(AutopilotKind::ArduPilot)),
        }
    }
}

/// `[output]`: what goes out to the autopilot and the ground station.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputConfig {
    /// auto | wind_cov | wind | both.
    pub wind_messages: WindMessages,
    /// Opt-in: with the ground velocity lost, send the velocity the air
    /// data give (the held wind plus the airflow) as an external velocity:
    /// VISION_SPEED_ESTIMATE to ArduPilot, ODOMETRY to PX4
    /// (docs/blind.md, "Velocity aid").
    pub velocity_aid: bool,
    /// Its rate, Hz.
    pub velocity_aid_hz: f64,
    /// It stops when its 1-sigma (horizontal, per axis) is larger, m/s.
    pub velocity_aid_max_sigma_mps: f64,
    /// It stops this long after the ground velocity was lost, s.
    pub velocity_aid_max_s: f64,
}

impl Default for OutputConfig {
    fn default() -> Self {
        Self {
            wind_messages: WindMessages::default(),
            velocity_aid: false,
            velocity_aid_hz: 10.0,
            velocity_aid_max_sigma_mps: 2.0,
            velocity_aid_max_s: 60.0,
        }
    }
}

/// Kinds of array source.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SourceKind {
    /// The simulated array, driven by the live telemetry.
    #[default]
    Sim,
    /// A recording CSV, played at its recorded pace.
    Replay,
    /// The array on Linux I2C.
    I2c,
    /// A microcontroller streaming over serial.
    Serial,
}

/// `[source]`: where array frames come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SourceConfig {
    /// sim | replay | i2c | serial.
    pub kind: SourceKind,
    /// The recording, for `replay` (the hardware is set in `[sensor]`).
    pub path: Option<String>,
    /// Sample rate of the sim, Hz (the I2C rate is `[sensor.i2c] rate_hz`).
    pub rate_hz: f64,
}

impl Default for SourceConfig {
    fn default() -> Self {
        Self {
            kind: SourceKind::Sim,
            path: None,
            rate_hz: 100.0,
        }
    }
}

/// How the simulated array feels the air.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SimMode {
    /// One air mass: a single relative airflow `w - v`.
    #[default]
    Flight,
    /// The paper's setting: flow 1 = `-v`, flow 2 = the wind, crossing.
    TwoSources,
}

/// `[sim]`: the simulated array source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimSourceConfig {
    /// The wind toward (north, east), m/s.
    pub wind_ned: [f64; 2],
    /// flight | two_sources.
    pub mode: SimMode,
    /// Seed (printed in the log).
    pub seed: u64,
    /// Simulator physics (see `sim::SimParams`).
    pub params: crate::sim::SimParams,
    /// Follow the autopilot simulator's truth (SIM_STATE from ArduPilot
    /// SITL, HIL_STATE_QUATERNION from PX4 SIH: asked for, and a real
    /// autopilot refuses it) instead of its telemetry, so that the
    /// simulated whiskers feel the true motion after a GNSS loss too. Off:
    /// the logged or live attitude and velocity.
    pub follow_sim_state: bool,
}

impl Default for SimSourceConfig {
    fn default() -> Self {
        Self {
            wind_ned: [0.0, 0.0],
            mode: SimMode::Flight,
            seed: 1,
            params: crate::sim::SimParams::default(),
            follow_sim_state: false,
        }
    }
}

/// The whole config file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigFile {
    /// `[array]`.
    #[serde(default)]
    pub array: ArrayConfig,
    /// `[shadow]`.
    #[serde(default)]
    pub shadow: ShadowModel,
    /// `[signal]`.
    #[serde(default)]
    pub signal: SignalConfig,
    /// `[estimator]`.
    #[serde(default)]
    pub estimator: EstimatorConfig,
    /// `[model]`: the wake model of the fit methods.
    #[serde(default)]
    pub model: crate::core::estimator::ModelParams,
    /// `[fit]`: the fit methods.
    #[serde(default)]
    pub fit: crate::core::estimator::FitOptions,
    /// `[link]`.
    #[serde(default)]
    pub link: LinkConfig,
    /// `[service]`.
    #[serde(default)]
    pub service: ServiceConfig,
    /// `[output]`.
    #[serde(default)]
    pub output: OutputConfig,
    /// `[source]`.
    #[serde(default)]
    pub source: SourceConfig,
    /// `[sim]`.
    #[serde(default)]
    pub sim: SimSourceConfig,
    /// `[sensor]`: the hardware.
    #[serde(default)]
    pub sensor: crate::sensor::SensorConfig,
    /// `[calibration]`: refining it in flight.
    #[serde(default)]
    pub calibration: calibration::CalibrationConfig,
}

/// A validated config.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// The raw file contents (for writing back).
    pub file: ConfigFile,
    /// The validated geometry.
    pub geometry: Geometry,
}

/// Why a config is refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Could not read the file.
    #[error("{path}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// Not valid config TOML.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// What the parser said.
        message: String,
    },
    /// The `[array]` table is not a valid geometry.
    #[error("{path}: [array]: {source}")]
    Geometry {
        /// The file.
        path: String,
        /// The cause.
        source: GeometryError,
    },
    /// A value out of range.
    #[error("{path}: {message}")]
    Value {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
}

impl Config {
    /// Validate a parsed file; `path` names it in errors.
    pub fn from_file(file: ConfigFile, path: &str) -> Result<Self, ConfigError> {
        let value = |message: String| ConfigError::Value {
            path: path.to_string(),
            message,
        };
        if file.array.layout.is_some() && file.array.whiskers != default_whiskers() {
            return Err(value("[array]: give either whiskers or layout, not both".into()));
        }
        let geometry = file.array.geometry().map_err(|source| ConfigError::Geometry {
            path: path.to_string(),
            source,
        })?;
        file.model.validate().map_err(value)?;
        file.fit.validate().map_err(value)?;
        if !(1..=1000).contains(&file.signal.window) {
            return Err(value(format!(
                "[signal] window must be 1..=1000, got {}",
                file.signal.window
            )));
        }
        let e = file.signal.speed_exponent;
        if !(e.is_finite() && e > 0.0) {
            return Err(value(format!(
                "[signal] speed_exponent must be positive, got {e}"
            )));
        }
        let k = file.shadow.k;
        if !(k.is_finite() && (0.0..1.0).contains(&k)) {
            return Err(value(format!("[shadow] k must be in [0, 1), got {k}")));
        }
        let sv = &file.service;
        if matches!(sv.method, ServiceMethod::Auto | ServiceMethod::Fit) && file.fit.speed_error != 0.0 {
            return Err(value(format!(
                "[service] method = \"{}\" compares the residuals of two fits at equal weights: it needs [fit] speed_error = 0 (or another [service] method), got {}",
                sv.method.name(),
                file.fit.speed_error
            )));
        }
        for (name, v, lo, hi) in [
            ("[service] wind_cov_hz", sv.wind_cov_hz, 0.1, 50.0),
            ("[service] external_wind_hz", sv.external_wind_hz, 0.01, 1.0),
            ("[service] stale_s", sv.stale_s, 0.01, 60.0),
            ("[service] output_window_s", sv.output_window_s, 0.05, 60.0),
            ("[service] rule_hz", sv.rule_hz, 0.5, 2000.0),
            ("[service] max_airflow_mps", sv.max_airflow_mps, 0.0, 200.0),
            ("[service] mount_yaw_deg", sv.mount_yaw_deg, -360.0, 360.0),
            ("[link] stream_hz", file.link.stream_hz, 1.0, 200.0),
            ("[link] reconnect_max_s", file.link.reconnect_max_s, 0.1, 600.0),
            ("[source] rate_hz", file.source.rate_hz, 1.0, 2000.0),
            ("[output] velocity_aid_hz", file.output.velocity_aid_hz, 1.0, 50.0),
            (
                "[output] velocity_aid_max_sigma_mps",
                file.output.velocity_aid_max_sigma_mps,
                0.05,
                10.0,
            ),
            (
                "[output] velocity_aid_max_s",
                file.output.velocity_aid_max_s,
                1.0,
                600.0,
            ),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(value(format!("{name} must be in {lo}..={hi}, got {v}")));
            }
        }
        if file.sim.wind_ned.iter().any(|w| !w.is_finite()) {
            return Err(value("[sim] wind_ned must be finite".into()));
        }
        let l = &file.link;
        check_connect(&l.connect).map_err(value)?;
        // 255 is the ground station's id in ArduPilot's defaults (its
        // SYSID_MYGCS): our heartbeat would then feed the GCS-loss failsafe.
        if l.require_signed && l.signing_key_file.is_none() {
            return Err(value(
                "[link] require_signed = true needs signing_key_file (the 32-byte key as 64 hex digits)"
                    .into(),
            ));
        }
        if l.system_id == 255 && !l.allow_gcs_system_id {
            return Err(value(
                "[link] system_id = 255 is a ground station's id (ArduPilot's SYSID_MYGCS default): our heartbeat would keep its GCS failsafe from firing. Use 0 (the autopilot's id), or set allow_gcs_system_id = true".into(),
            ));
        }
        if l.component_id == 0 || (l.component_id == 255 && !l.allow_gcs_system_id) {
            return Err(value(format!(
                "[link] component_id must be 1..=254 (191 is MAV_COMP_ID_ONBOARD_COMPUTER), got {}",
                l.component_id
            )));
        }
        // Stale must mean something: at least two samples of each stream
        // within it, and no longer than 5 s of dead reckoning on old data.
        if sv.stale_s > 5.0 || sv.stale_s * l.stream_hz < 2.0 {
            return Err(value(format!(
                "[service] stale_s = {} with [link] stream_hz = {}: stale_s must be at most 5 s and hold at least two samples (stale_s * stream_hz >= 2)",
                sv.stale_s, l.stream_hz
            )));
        }
        if file.output.velocity_aid && !sv.velocity_needs_gnss {
            return Err(value(
                "[output] velocity_aid = true with [service] velocity_needs_gnss = false: once the autopilot fuses the aid, its velocity is ours, handed back; keep velocity_needs_gnss = true with the aid".into(),
            ));
        }
        file.sim.params.validate().map_err(|e| value(e.to_string()))?;
        file.sensor.validate().map_err(value)?;
        file.calibration
            .validate(file.service.calibration.as_deref())
            .map_err(value)?;
        if file.estimator.refine > 100 {
            return Err(value(format!(
                "[estimator] refine must be at most 100, got {}",
                file.estimator.refine
            )));
        }
        Ok(Self { file, geometry })
    }

    /// Parse config TOML text.
    pub fn parse(text: &str, path: &str) -> Result<Self, ConfigError> {
        let file: ConfigFile = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_string(),
            message: e.to_string(),
        })?;
        Self::from_file(file, path)
    }

    /// Read and validate a config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: p.clone(),
            source,
        })?;
        Self::parse(&text, &p)
    }

    /// The array model the estimators use for this config and calibration.
    pub fn model(&self, calibration: &Calibration) -> ArrayModel {
        ArrayModel {
            geometry: self.geometry.clone(),
            shadow: self.file.shadow,
            speed_law: SpeedLaw {
                exponent: self.file.signal.speed_exponent,
                speed_mps: calibration.speed_mps,
            },
            wake: self.file.model,
            fit: self.file.fit,
            turntable: calibration.turntable.clone(),
        }
    }

    /// The pure core's pipeline for this config, a calibration and the
    /// method to run (which may differ from the config's, e.g. from the
    /// command line).
    pub fn pipeline(&self, calibration: Calibration, method: Method) -> Pipeline {
        let model = self.model(&calibration);
        Pipeline::new(
            model,
            self.file.estimator.options(),
            calibration,
            self.file.signal.window,
            method,
        )
    }

    /// The default config: the paper's 2x2 and the paper's constants.
    pub fn default_config() -> Self {
        Self::from_file(ConfigFile::default(), "<default>").expect("default config is valid")
    }

    /// Serialise back to TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(&self.file).expect("config serialises")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn connection_strings_are_checked_at_once() {
        for ok in [
            "udpin:127.0.0.1:14540",
            "tcpout:127.0.0.1:5762",
            "serial:/dev/ttyAMA0:921600",
            "udpout:[::1]:14550",
        ] {
            assert!(check_connect(ok).is_ok(), "{ok}");
        }
        for bad in [
            "bogus:xx",
            "udpin:127.0.0.1",
            "tcpout:host:99999",
            "serial:/dev/ttyS0:fast",
            "udpin::14540",
            "14540",
        ] {
            let e = check_connect(bad).unwrap_err();
            assert!(e.contains("serial:PATH:BAUD") && e.contains(bad), "{bad}: {e}");
        }
    }

    #[test]
    fn unsafe_link_settings_are_refused() {
        let bad = |text: &str, want: &str| {
            let e = Config::parse(text, "x.toml").unwrap_err().to_string();
            assert!(e.contains(want), "{text}: {e}");
        };
        bad("[link]\nsystem_id = 255\n", "SYSID_MYGCS");
        bad("[link]\ncomponent_id = 0\n", "component_id must be 1..=254");
        bad(
            "[service]\nstale_s = 60\n[link]\nstream_hz = 1\n",
            "stale_s must be at most 5 s",
        );
        bad("[service]\nstale_s = 0.05\n", "stale_s * stream_hz >= 2");
        bad("[link]\nrequire_signed = true\n", "needs signing_key_file");
        bad(
            "[service]\nvelocity_needs_gnss = false\n[output]\nvelocity_aid = true\n",
            "keep velocity_needs_gnss = true with the aid",
        );
        let off = Config::parse("[service]\nvelocity_needs_gnss = false\n", "x.toml").unwrap();
        assert!(!off.file.service.velocity_needs_gnss);
        assert!(Config::default_config().file.service.velocity_needs_gnss);
        let ok = Config::parse("[link]\nsystem_id = 255\nallow_gcs_system_id = true\n", "x.toml");
        assert!(ok.is_ok(), "{ok:?}");
    }

    #[test]
    fn wind_messages_by_autopilot() {
        use crate::link::codec::AutopilotKind as K;
        let auto = WindMessages::Auto;
        assert_eq!(auto.resolve(Some(K::ArduPilot)), (true, true));
        assert_eq!(auto.resolve(Some(K::Px4)), (true, false));
        assert_eq!(auto.resolve(None), (true, false));
        assert_eq!(WindMessages::Wind.resolve(Some(K::Px4)), (false, true));
        assert_eq!(WindMessages::WindCov.resolve(Some(K::ArduPilot)), (true, false));
        let c = Config::parse("[output]\nwind_messages = \"both\"\n", "x.toml").unwrap();
        assert_eq!(c.file.output.wind_messages, WindMessages::Both);
        let e = Config::parse("[output]\nwind_messages = \"sometimes\"\n", "x.toml").unwrap_err();
        assert!(e.to_string().contains("wind_messages"), "{e}");
    }

    #[test]
    fn empty_file_is_the_default() {
        let c = Config::parse("", "x.toml").unwrap();
        assert_eq!(c.geometry, Geometry::default_2x2());
        assert_eq!(c.file.signal.window, 5);
        assert_eq!(c.file.shadow.k, 0.8);
        assert_eq!(c.file.estimator.method, Method::Auto);
    }

    #[test]
    fn round_trips_and_reads_custom_arrays() {
        let text = r#"
            [array]
            diameter_mm = 10.0
            whiskers = [ { id = 5, x_mm = 0.0, y_mm = 0.0 }, { id = 6, x_mm = 40.0, y_mm = 0.0 },
                         { id = 7, x_mm = 20.0, y_mm = 34.6 } ]
            [estimator]
            method = "method2"
            labels = "weaker"
        "#;
        let c = Config::parse(text, "x.toml").unwrap();
        assert_eq!(c.geometry.len(), 3);
        assert_eq!(c.file.estimator.method, Method::Method2);
        let back = Config::parse(&c.to_toml(), "y.toml").unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn layouts_make_grids_and_hexagons() {
        let c = Config::parse(
            "[array]\nlayout = { kind = \"grid\", rows = 3, cols = 3, spacing_mm = 35.0 }\n",
            "x.toml",
        )
        .unwrap();
        assert_eq!(c.geometry, Geometry::grid(3, 3, 35.0, 15.0).unwrap());
        let back = Config::parse(&c.to_toml(), "y.toml").unwrap();
        assert_eq!(back.geometry, c.geometry);
        let c = Config::parse(
            "[array]\nlayout = { kind = \"hex\", spacing_mm = 35.0 }\n",
            "x.toml",
        )
        .unwrap();
        assert_eq!(c.geometry.len(), 7);
        let e = Config::parse(
            "[array]\nlayout = { kind = \"hex\", spacing_mm = 35.0 }\nwhiskers = [ { id = 1, x_mm = 0.0, y_mm = 0.0 }, { id = 2, x_mm = 40.0, y_mm = 0.0 } ]\n",
            "x.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("not both"), "{e}");
        let e = Config::parse(
            "[array]\nlayout = { kind = \"grid\", rows = 1, cols = 1, spacing_mm = 35.0 }\n",
            "x.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("needs 2 to 64"), "{e}");
        let c = Config::parse(
            "[estimator]\nmethod = \"fit2\"\n[service]\nmethod = \"fit\"\n[fit]\ngrid_deg = 10.0\n",
            "x.toml",
        )
        .unwrap();
        assert_eq!(c.file.estimator.method, Method::Fit2);
        assert_eq!(c.file.service.method, ServiceMethod::Fit);
        assert_eq!(c.file.fit.grid_deg, 10.0);
    }

    #[test]
    fn shipped_default_toml_is_the_default() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/default.toml");
        let c = Config::load(&path).unwrap();
        assert_eq!(c, Config::default_config());
    }

    /// The README calls config/default.toml the reference: every key the
    /// defaults have is written out in it.
    #[test]
    fn shipped_default_toml_has_every_key() {
        fn keys(v: &toml::Value, at: &str, out: &mut Vec<String>) {
            if let toml::Value::Table(t) = v {
                for (k, v) in t {
                    let path = if at.is_empty() {
                        k.clone()
                    } else {
                        format!("{at}.{k}")
                    };
                    out.push(path.clone());
                    keys(v, &path, out);
                }
            }
        }
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/default.toml");
        let shipped: toml::Value = toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let defaults = toml::Value::try_from(&Config::default_config().file).unwrap();
        let (mut want, mut have) = (vec![], vec![]);
        keys(&defaults, "", &mut want);
        keys(&shipped, "", &mut have);
        let missing: Vec<&String> = want.iter().filter(|k| !have.contains(k)).collect();
        assert!(missing.is_empty(), "config/default.toml lacks {missing:?}");
    }

    #[test]
    fn shipped_service_configs_parse() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
        for f in [
            "sim.toml",
            "px4-sitl.toml",
            "ardupilot-sitl.toml",
            "serial-companion.toml",
        ] {
            let c = Config::load(&dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
            assert!(!c.file.link.connect.is_empty(), "{f}");
        }
        let c = Config::load(&dir.join("ardupilot-sitl.toml")).unwrap();
        assert_eq!(c.file.link.connect, "tcpout:127.0.0.1:5762");
        let c = Config::load(&dir.join("serial-companion.toml")).unwrap();
        assert_eq!(c.file.link.connect, "serial:/dev/ttyAMA0:921600");
        // The eval diagnostic: the default physics but the turbulence.
        let c = Config::load(&dir.join("eval-quiet-wakes.toml")).unwrap();
        let q = c.file.sim.params;
        assert_eq!(
            q,
            crate::sim::SimParams {
                jitter: 0.0,
                wake_jitter: 0.0,
                shedding: 0.0,
                wake_shedding: 0.0,
                ..Default::default()
            }
        );
    }

    #[test]
    fn errors_are_clear() {
        let e = Config::parse("[signal]\nwindow = 0\n", "c.toml").unwrap_err();
        assert_eq!(e.to_string(), "c.toml: [signal] window must be 1..=1000, got 0");
        let e = Config::parse(
            "[array]\nwhiskers = [ { id = 1, x_mm = 0.0, y_mm = 0.0 } ]\n",
            "c.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("needs 2 to 64 whiskers"), "{e}");
        let e = Config::parse("[estimator]\nmethod = \"magic\"\n", "c.toml").unwrap_err();
        assert!(e.to_string().starts_with("c.toml:"), "{e}");
        let e = Config::parse("[shadoww]\nk = 0.5\n", "c.toml").unwrap_err();
        assert!(e.to_string().contains("shadoww"), "{e}");
        // The rule compares equally weighted residuals.
        let e = Config::parse("[fit]\nspeed_error = 0.05\n", "c.toml").unwrap_err();
        assert!(e.to_string().contains("needs [fit] speed_error = 0"), "{e}");
        Config::parse(
            "[fit]\nspeed_error = 0.05\n[service]\nmethod = \"fit1\"\n",
            "c.toml",
        )
        .unwrap();
    }
}
