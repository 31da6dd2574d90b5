//! Pure encoders of what we send, and a decoder of what we read.
//!
//! ## WIND_COV (#231), as we fill it
//! - `time_usec`: microseconds of the estimate on the companion's monotonic
//!   clock, counted from the service's start (our "time since boot").
//! - `wind_x`, `wind_y`: the wind velocity toward North and East, m/s.
//! - `wind_z`: NaN (not measured).
//! - `var_horiz`: the wind's variability as the spec has it: the RMS
//!   variation of the 1 Hz low-passed wind over the last 10 s, m/s; NaN
//!   until it spans 2 s.
//! - `horiz_accuracy`: 1-sigma accuracy of the wind sent, m/s.
//! - `var_vert`: NaN; `vert_accuracy`: 0.
//! - `wind_alt`: GLOBAL_POSITION_INT.alt / 1000 (m AMSL) when known, else NaN.
//!
//! ## MAV_CMD_EXTERNAL_WIND_ESTIMATE (43004)
//! In the `development` dialect only, so it is encoded here by hand as a
//! COMMAND_LONG: param1 speed (m/s), param2 its 1-sigma accuracy, param3 the
//! direction the wind comes **from** (deg, 0..360, true north), param4 its
//! 1-sigma accuracy (deg). COMMAND_ACKs are decoded from the raw payload, so
//! an ACK for a command our dialect does not know is still read.

use super::{dialect, Msg, Raw};
use crate::core::frames::Attitude;
use dialect::{MavAutopilot, MavCmd, MavModeFlag, MavSeverity, MavState, MavType};
use mavlink::{MavHeader, MessageData};
use nalgebra::Vector3;

/// Component id of ours by default (MAV_COMP_ID_ONBOARD_COMPUTER).
pub const DEFAULT_COMPONENT: u8 = 191;

/// MAV_CMD_EXTERNAL_WIND_ESTIMATE.
pub const CMD_EXTERNAL_WIND_ESTIMATE: u16 = 43004;
/// MAV_CMD_SET_MESSAGE_INTERVAL.
pub const CMD_SET_MESSAGE_INTERVAL: u16 = 511;

/// Message ids we request.
pub mod ids {
    /// ATTITUDE.
    pub const ATTITUDE: u32 = 30;
    /// LOCAL_POSITION_NED.
    pub const LOCAL_POSITION_NED: u32 = 32;
    /// GLOBAL_POSITION_INT.
    pub const GLOBAL_POSITION_INT: u32 = 33;
    /// COMMAND_ACK.
    pub const COMMAND_ACK: u32 = 77;
    /// COMMAND_LONG.
    pub const COMMAND_LONG: u32 = 76;
    /// COMMAND_INT.
    pub const COMMAND_INT: u32 = 75;
    /// GPS_RAW_INT.
    pub const GPS_RAW_INT: u32 = 24;
    /// EKF_STATUS_REPORT (ArduPilot).
    pub const EKF_STATUS_REPORT: u32 = 193;
    /// ESTIMATOR_STATUS (PX4).
    pub const ESTIMATOR_STATUS: u32 = 230;
    /// WIND_COV.
    pub const WIND_COV: u32 = 231;
    /// SIM_STATE: a simulator's truth (ArduPilot SITL).
    pub const SIM_STATE: u32 = 108;
    /// HIL_STATE_QUATERNION: a simulator's truth (PX4 SIH streams it when
    /// asked; it refuses SIM_STATE).
    pub const HIL_STATE_QUATERNION: u32 = 115;
}

mod aid;
pub use aid::{odometry_velocity, vision_speed_estimate, VelocityAid, AID_VERTICAL_VAR};

/// Serialise a message as a MAVLink 2 frame.
pub fn encode(header: MavHeader, msg: &Msg) -> Raw {
    let mut raw = mavlink::MAVLinkV2MessageRaw::new();
    raw.serialize_message(header, msg);
    Raw::V2(raw)
}

/// Our HEARTBEAT: an onboard controller, not an autopilot.
pub fn heartbeat() -> Msg {
    heartbeat_with(MavState::MAV_STATE_ACTIVE)
}

/// Our HEARTBEAT with a `system_status`: BOOT before the array's first
/// frame, CRITICAL while it sends none.
pub fn heartbeat_with(system_status: MavState) -> Msg {
    Msg::HEARTBEAT(dialect::HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status,
        mavlink_version: 3,
    })
}

/// What goes into one WIND_COV.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindOut {
    /// Estimate time, us on the companion clock.
    pub time_usec: u64,
    /// Wind toward north, m/s.
    pub north: f64,
    /// Wind toward east, m/s.
    pub east: f64,
    /// 1-sigma variability over the output window, m/s.
    pub var_horiz: f64,
    /// 1-sigma accuracy, m/s.
    pub horiz_accuracy: f64,
    /// m AMSL, when known.
    pub alt_amsl_m: Option<f64>,
}

/// WIND_COV from an estimate.
pub fn wind_cov(w: &WindOut) -> Msg {
    Msg::WIND_COV(dialect::WIND_COV_DATA {
        time_usec: w.time_usec,
        wind_x: w.north as f32,
        wind_y: w.east as f32,
        wind_z: f32::NAN,
        var_horiz: w.var_horiz as f32,
        var_vert: f32::NAN,
        wind_alt: w.alt_amsl_m.map(|a| a as f32).unwrap_or(f32::NAN),
        horiz_accuracy: w.horiz_accuracy as f32,
        vert_accuracy: 0.0,
    })
}

/// ArduPilot's WIND from an estimate: `direction` where the wind comes
/// FROM (deg, 0-360), `speed` m/s, `speed_z` NaN (not measured).
pub fn ardupilot_wind(w: &WindOut) -> Msg {
    let ne = nalgebra::Vector2::new(w.north, w.east);
    Msg::WIND(dialect::WIND_DATA {
        direction: crate::core::frames::from_deg(&ne) as f32,
        speed: ne.norm() as f32,
        speed_z: f32::NAN,
    })
}

fn chars<const N: usize>(s: &str) -> mavlink::types::CharArray<N> {
    let mut b = [0u8; N];
    for (d, c) in b.iter_mut().zip(s.bytes()) {
        *d = c;
    }
    mavlink::types::CharArray::new(b)
}

/// NAMED_VALUE_FLOAT (name up to 10 characters).
pub fn named_value(name: &str, value: f32, time_boot_ms: u32) -> Msg {
    Msg::NAMED_VALUE_FLOAT(dialect::NAMED_VALUE_FLOAT_DATA {
        time_boot_ms,
        value,
        name: chars(name),
    })
}

/// STATUSTEXT (text up to 50 bytes; longer is cut at a character boundary).
pub fn statustext(severity: MavSeverity, text: &str) -> Msg {
    let mut cut = text.len().min(50);
    while !text.is_char_boundary(cut) {
        cut -= 1;
    }
    let t = &text[..cut];
    Msg::STATUSTEXT(dialect::STATUSTEXT_DATA {
        severity,
        text: chars(t),
    })
}

/// MAV_CMD_SET_MESSAGE_INTERVAL for `msg_id` every `interval_us`.
pub fn set_message_interval(target_system: u8, target_component: u8, msg_id: u32, interval_us: f32) -> Msg {
    Msg::COMMAND_LONG(dialect::COMMAND_LONG_DATA {
        param1: msg_id as f32,
        param2: interval_us,
        command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        target_system,
        target_component,
        ..Default::default()
    })
}

/// The length MAVLink 2 sends of a `len`-byte payload: trailing zero bytes
/// are cut (one byte at least stays).
fn trimmed(payload: &[u8], len: usize) -> usize {
    let mut n = len;
    while n > 1 && payload[n - 1] == 0 {
        n -= 1;
    }
    n
}

/// A COMMAND_LONG whose command our dialect does not know.
struct RawCommandLong {
    params: [f32; 7],
    command: u16,
    target_system: u8,
    target_component: u8,
}

impl MessageData for RawCommandLong {
    type Message = Msg;
    const ID: u32 = 76;
    const NAME: &'static str = "COMMAND_LONG";
    const EXTRA_CRC: u8 = 152;
    const ENCODED_LEN: usize = 33;

    fn ser(&self, _version: mavlink::MavlinkVersion, payload: &mut [u8]) -> usize {
        for (i, p) in self.params.iter().enumerate() {
            payload[4 * i..4 * i + 4].copy_from_slice(&p.to_le_bytes());
        }
        payload[28..30].copy_from_slice(&self.command.to_le_bytes());
        payload[30] = self.target_system;
        payload[31] = self.target_component;
        payload[32] = 0;
        trimmed(payload, Self::ENCODED_LEN)
    }

    fn deser(
        _version: mavlink::MavlinkVersion,
        _payload: &[u8],
    ) -> Result<Self, mavlink::error::ParserError> {
        Err(mavlink::error::ParserError::UnknownMessage { id: Self::ID })
    }
}

/// COMMAND_ACK for any command number (the dialect's enum knows only some).
struct RawCommandAck {
    command: u16,
    result: u8,
    target_system: u8,
    target_component: u8,
}

impl MessageData for RawCommandAck {
    type Message = Msg;
    const ID: u32 = 77;
    const NAME: &'static str = "COMMAND_ACK";
    const EXTRA_CRC: u8 = 143;
    const ENCODED_LEN: usize = 10;

    fn ser(&self, _version: mavlink::MavlinkVersion, payload: &mut [u8]) -> usize {
        payload[..10].fill(0);
        payload[0..2].copy_from_slice(&self.command.to_le_bytes());
        payload[2] = self.result;
        // progress (3) and result_param2 (4..8) stay 0.
        payload[8] = self.target_system;
        payload[9] = self.target_component;
        trimmed(payload, Self::ENCODED_LEN)
    }

    fn deser(
        _version: mavlink::MavlinkVersion,
        _payload: &[u8],
    ) -> Result<Self, mavlink::error::ParserError> {
        Err(mavlink::error::ParserError::UnknownMessage { id: Self::ID })
    }
}

/// MAV_RESULT_UNSUPPORTED.
pub const RESULT_UNSUPPORTED: u8 = 3;

/// A COMMAND_ACK of `command` with `result`, to the sender of the command.
pub fn command_ack(
    header: MavHeader,
    command: u16,
    result: u8,
    target_system: u8,
    target_component: u8,
) -> Raw {
    let data = RawCommandAck {
        command,
        result,
        target_system,
        target_component,
    };
    let mut raw = mavlink::MAVLinkV2MessageRaw::new();
    raw.serialize_message_data(header, &data);
    Raw::V2(raw)
}

/// A MAV_RESULT's name (its number when unknown).
pub fn result_name(result: u8) -> String {
    match result {
        0 => "ACCEPTED".into(),
        1 => "TEMPORARILY_REJECTED".into(),
        2 => "DENIED".into(),
        3 => "UNSUPPORTED".into(),
        4 => "FAILED".into(),
        5 => "IN_PROGRESS".into(),
        6 => "CANCELLED".into(),
        7 => "COMMAND_LONG_ONLY".into(),
        8 => "COMMAND_INT_ONLY".into(),
        9 => "COMMAND_UNSUPPORTED_MAV_FRAME".into(),
        n => format!("MAV_RESULT {n}"),
    }
}

/// MAV_CMD_EXTERNAL_WIND_ESTIMATE as a MAVLink 2 COMMAND_LONG frame.
pub fn external_wind_estimate(
    header: MavHeader,
    target_system: u8,
    target_component: u8,
    speed: f32,
    speed_accuracy: f32,
    from_deg: f32,
    direction_accuracy_deg: f32,
) -> Raw {
    let data = RawCommandLong {
        params: [
            speed,
            speed_accuracy,
            from_deg,
            direction_accuracy_deg,
            0.0,
            0.0,
            0.0,
        ],
        command: CMD_EXTERNAL_WIND_ESTIMATE,
        target_system,
        target_component,
    };
    let mut raw = mavlink::MAVLinkV2MessageRaw::new();
    raw.serialize_message_data(header, &data);
    Raw::V2(raw)
}

/// What the autopilot is, from its HEARTBEAT.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AutopilotKind {
    /// PX4.
    Px4,
    /// ArduPilot.
    ArduPilot,
    /// Another autopilot.
    Other,
}

impl AutopilotKind {
    /// A name for logs.
    pub fn name(&self) -> &'static str {
        match self {
            AutopilotKind::Px4 => "PX4",
            AutopilotKind::ArduPilot => "ArduPilot",
            AutopilotKind::Other => "autopilot",
        }
    }
}

/// What a received frame means to us.
#[derive(Debug, Clone, PartialEq)]
pub enum Incoming {
    /// An autopilot's HEARTBEAT.
    Autopilot {
        /// System id.
        system: u8,
        /// Component id.
        component: u8,
        /// Its kind.
        kind: AutopilotKind,
        /// MAV_MODE_FLAG_SAFETY_ARMED of its base mode.
        armed: bool,
    },
    /// Any other HEARTBEAT (a ground station, a camera, ourselves).
    OtherHeartbeat,
    /// ATTITUDE.
    Attitude(Attitude),
    /// LOCAL_POSITION_NED velocity, m/s.
    LocalVelocity(Vector3<f64>),
    /// GLOBAL_POSITION_INT velocity (m/s) and altitude (m AMSL).
    GlobalPosition {
        /// NED velocity, m/s.
        v_ned: Vector3<f64>,
        /// Altitude AMSL, m.
        alt_m: f64,
    },
    /// COMMAND_ACK, decoded from the raw payload.
    CommandAck {
        /// The command.
        command: u16,
        /// MAV_RESULT.
        result: u8,
        /// Who acked.
        system: u8,
        /// Who acked.
        component: u8,
    },
    /// PARAM_VALUE.
    Param {
        /// Name.
        name: String,
        /// Value.
        value: f32,
    },
    /// ArduPilot's WIND: direction the wind comes from (deg), speed.
    ArduWind {
        /// From, deg.
        from_deg: f64,
        /// Speed, m/s.
        speed: f64,
    },
    /// WIND_COV from someone.
    WindCov(dialect::WIND_COV_DATA),
    /// NAMED_VALUE_FLOAT.
    NamedValue {
        /// Name.
        name: String,
        /// Value.
        value: f32,
    },
    /// STATUSTEXT.
    StatusText(String),
    /// A COMMAND_LONG or COMMAND_INT (any command number).
    Command {
        /// MAV_CMD.
        command: u16,
        /// Whom it is for.
        target_system: u8,
        /// Whom it is for.
        target_component: u8,
    },
    /// SIM_STATE (ArduPilot SITL) or HIL_STATE_QUATERNION (PX4 SIH): the
    /// simulated vehicle's true attitude and NED velocity, which a
    /// simulated array follows.
    SimState {
        /// True attitude.
        attitude: Attitude,
        /// True NED velocity, m/s.
        v_ned: Vector3<f64>,
    },
    /// Whether the autopilot's horizontal velocity is valid: from
    /// EKF_STATUS_REPORT (ArduPilot) and ESTIMATOR_STATUS (PX4), its
    /// estimator's word, or GPS_RAW_INT (a 3D fix or better).
    NavStatus {
        /// Whose word it is.
        source: NavSource,
        /// Horizontal velocity valid (a receiver: a 3D fix or better).
        velocity_valid: bool,
    },
    /// Anything else (its message id).
    Other(u32),
}

/// Who speaks in an [`Incoming::NavStatus`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NavSource {
    /// The autopilot's estimator (EKF_STATUS_REPORT, ESTIMATOR_STATUS).
    Estimator,
    /// A GPS receiver: 0 for GPS_RAW_INT, 1 for GPS2_RAW.
    Gnss(u8),
}

fn text<const N: usize>(c: &mavlink::types::CharArray<N>) -> String {
    c.to_str().unwrap_or("").trim_end_matches('\0').to_string()
}

/// A MAV_TYPE that flies, drives or floats: what an autopilot reports.
pub fn is_vehicle(t: MavType) -> bool {
    use MavType::*;
    matches!(
        t,
        MAV_TYPE_FIXED_WING
            | MAV_TYPE_QUADROTOR
            | MAV_TYPE_COAXIAL
            | MAV_TYPE_HELICOPTER
            | MAV_TYPE_AIRSHIP
            | MAV_TYPE_FREE_BALLOON
            | MAV_TYPE_ROCKET
            | MAV_TYPE_GROUND_ROVER
            | MAV_TYPE_SURFACE_BOAT
            | MAV_TYPE_SUBMARINE
            | MAV_TYPE_HEXAROTOR
            | MAV_TYPE_OCTOROTOR
            | MAV_TYPE_TRICOPTER
            | MAV_TYPE_FLAPPING_WING
            | MAV_TYPE_KITE
            | MAV_TYPE_VTOL_TAILSITTER_DUOROTOR
            | MAV_TYPE_VTOL_TAILSITTER_QUADROTOR
            | MAV_TYPE_VTOL_TILTROTOR
            | MAV_TYPE_VTOL_FIXEDROTOR
            | MAV_TYPE_VTOL_TAILSITTER
            | MAV_TYPE_VTOL_TILTWING
            | MAV_TYPE_VTOL_RESERVED5
            | MAV_TYPE_DODECAROTOR
            | MAV_TYPE_DECAROTOR
            | MAV_TYPE_PARAFOIL
            | MAV_TYPE_GENERIC_MULTIROTOR
    )
}

/// Roll, pitch and yaw (rad) of the body-to-NED rotation `q` = (w, x,
/// y, z), as MAVLink's quaternions are (either sign, normalised or not; a
/// zero one is level, nose north).
fn attitude_of_quaternion([w, x, y, z]: [f64; 4]) -> Attitude {
    let q = nalgebra::Quaternion::new(w, x, y, z);
    if q.norm() == 0.0 {
        return Attitude::default();
    }
    let (roll, pitch, yaw) = nalgebra::UnitQuaternion::from_quaternion(q).euler_angles();
    Attitude { roll, pitch, yaw }
}

/// Decode a frame.
pub fn decode(raw: &Raw) -> Incoming {
    let id = raw.message_id();
    let (system, component) = (raw.system_id() as u8, raw.component_id());
    if id == ids::COMMAND_ACK {
        // Raw: command u16, result u8 (MAVLink 2 may have cut trailing zeros).
        let p = raw.payload();
        let b = |i: usize| p.get(i).copied().unwrap_or(0);
        return Incoming::CommandAck {
            command: u16::from_le_bytes([b(0), b(1)]),
            result: b(2),
            system,
            component,
        };
    }
    if id == ids::COMMAND_LONG || id == ids::COMMAND_INT {
        // Raw, so that commands our dialect does not know still get an
        // answer: command u16 at 28, target system 30, component 31 (both
        // messages; MAVLink 2 may have cut trailing zeros).
        let p = raw.payload();
        let b = |i: usize| p.get(i).copied().unwrap_or(0);
        return Incoming::Command {
            command: u16::from_le_bytes([b(28), b(29)]),
            target_system: b(30),
            target_component: b(31),
        };
    }
    let Ok(msg) = <Msg as mavlink::Message>::parse(raw.version(), id, raw.payload()) else {
        return Incoming::Other(id);
    };
    match msg {
        Msg::HEARTBEAT(h) => {
            let kind = match h.autopilot {
                MavAutopilot::MAV_AUTOPILOT_INVALID => return Incoming::OtherHeartbeat,
                MavAutopilot::MAV_AUTOPILOT_PX4 => AutopilotKind::Px4,
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => AutopilotKind::ArduPilot,
                _ => AutopilotKind::Other,
            };
            // A camera, gimbal, GCS or companion is not an autopilot, nor
            // is a GENERIC one (cameras and gimbals often say GENERIC).
            if !is_vehicle(h.mavtype) || h.autopilot == MavAutopilot::MAV_AUTOPILOT_GENERIC {
                return Incoming::OtherHeartbeat;
            }
            Incoming::Autopilot {
                system,
                component,
                kind,
                armed: h
                    .base_mode
                    .contains(dialect::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            }
        }
        Msg::ATTITUDE(a) => Incoming::Attitude(Attitude {
            roll: a.roll as f64,
            pitch: a.pitch as f64,
            yaw: a.yaw as f64,
        }),
        Msg::SIM_STATE(m) => Incoming::SimState {
            attitude: Attitude {
                roll: m.roll as f64,
                pitch: m.pitch as f64,
                yaw: m.yaw as f64,
            },
            v_ned: Vector3::new(m.vn as f64, m.ve as f64, m.vd as f64),
        },
        Msg::HIL_STATE_QUATERNION(m) => Incoming::SimState {
            attitude: attitude_of_quaternion(m.attitude_quaternion.map(f64::from)),
            // cm/s.
            v_ned: Vector3::new(m.vx as f64, m.vy as f64, m.vz as f64) / 100.0,
        },
        Msg::LOCAL_POSITION_NED(l) => {
            Incoming::LocalVelocity(Vector3::new(l.vx as f64, l.vy as f64, l.vz as f64))
        }
        Msg::GLOBAL_POSITION_INT(g) => Incoming::GlobalPosition {
            v_ned: Vector3::new(g.vx as f64, g.vy as f64, g.vz as f64) / 100.0,
            alt_m: g.alt as f64 / 1000.0,
        },
        Msg::PARAM_VALUE(p) => Incoming::Param {
            name: text(&p.param_id),
            value: p.param_value,
        },
        Msg::WIND(w) => Incoming::ArduWind {
            from_deg: w.direction as f64,
            speed: w.speed as f64,
        },
        Msg::WIND_COV(w) => Incoming::WindCov(w),
        Msg::NAMED_VALUE_FLOAT(n) => Incoming::NamedValue {
            name: text(&n.name),
            value: n.value,
        },
        Msg::STATUSTEXT(s) => Incoming::StatusText(text(&s.text)),
        Msg::EKF_STATUS_REPORT(e) => Incoming::NavStatus {
            source: NavSource::Estimator,
            // EKF_VELOCITY_HORIZ, and not EKF_CONST_POS_MODE (which holds a
            // made-up position and zero velocity before GPS is in use).
            velocity_valid: e.flags.bits() & 2 != 0 && e.flags.bits() & 128 == 0,
        },
        Msg::ESTIMATOR_STATUS(e) => Incoming::NavStatus {
            source: NavSource::Estimator,
            velocity_valid: e.flags.bits() & 2 != 0, // ESTIMATOR_VELOCITY_HORIZ
        },
        Msg::GPS_RAW_INT(g) => Incoming::NavStatus {
            source: NavSource::Gnss(0),
            velocity_valid: g.fix_type as u8 >= 3, // GPS_FIX_TYPE_3D_FIX
        },
        Msg::GPS2_RAW(g) => Incoming::NavStatus {
            source: NavSource::Gnss(1),
            velocity_valid: g.fix_type as u8 >= 3,
        },
        _ => Incoming::Other(id),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hdr() -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 191,
            sequence: 7,
        }
    }

    fn roundtrip(msg: &Msg) -> Msg {
        roundtrip_raw(&encode(hdr(), msg))
    }

    fn roundtrip_raw(raw: &Raw) -> Msg {
        <Msg as mavlink::Message>::parse(raw.version(), raw.message_id(), raw.payload()).unwrap()
    }

    #[test]
    fn ardupilot_wind_says_where_the_wind_comes_from() {
        // Toward the east at 5 m/s comes from the west (270); toward the
        // south-west from the north-east (45).
        for ((n, e), from) in [((0.0, 5.0), 270.0), ((-3.0, -3.0), 45.0), ((4.0, 0.0), 180.0)] {
            let w = WindOut {
                time_usec: 1,
                north: n,
                east: e,
                var_horiz: 0.1,
                horiz_accuracy: 0.2,
                alt_amsl_m: Some(600.0),
            };
            let Msg::WIND(d) = roundtrip(&ardupilot_wind(&w)) else {
                panic!()
            };
            assert!((d.direction - from).abs() < 1e-3, "{n},{e}: {}", d.direction);
            assert!((d.speed as f64 - (n * n + e * e).sqrt()).abs() < 1e-5);
            assert!(d.speed_z.is_nan());
        }
    }

    #[test]
    fn statustext_cuts_at_a_character_boundary() {
        // A path of multi-byte characters past byte 50 once panicked here.
        let text = format!("cannot open /tmp/{}", "é".repeat(40));
        let Msg::STATUSTEXT(d) = roundtrip(&statustext(MavSeverity::MAV_SEVERITY_ERROR, &text)) else {
            panic!()
        };
        let got = d.text.to_str().unwrap().trim_end_matches('\0').to_string();
        assert!(got.len() <= 50 && text.starts_with(&got), "{got:?}");
        assert_eq!(got.len(), 49, "cut before the character that would cross byte 50");
    }

    #[test]
    fn commands_decode_raw_and_acks_encode_any_command() {
        // An unknown command number (our dialect's enum lacks 43004).
        let raw = external_wind_estimate(hdr(), 1, 191, 5.0, 0.5, 270.0, 10.0);
        assert_eq!(
            decode(&raw),
            Incoming::Command {
                command: 43004,
                target_system: 1,
                target_component: 191
            }
        );
        let ack = command_ack(hdr(), 43004, RESULT_UNSUPPORTED, 255, 190);
        match decode(&ack) {
            Incoming::CommandAck { command, result, .. } => assert_eq!((command, result), (43004, 3)),
            other => panic!("{other:?}"),
        }
        // The standard parser reads a known command's ACK; the target is in
        // the extension bytes.
        let raw = command_ack(hdr(), 511, 3, 255, 190);
        let Msg::COMMAND_ACK(a) = roundtrip_raw(&raw) else {
            panic!()
        };
        assert_eq!(a.command, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL);
        assert_eq!(&raw.payload()[8..10], &[255, 190]);
    }

    #[test]
    fn result_names() {
        assert_eq!(result_name(0), "ACCEPTED");
        assert_eq!(result_name(3), "UNSUPPORTED");
        assert_eq!(result_name(200), "MAV_RESULT 200");
    }

    #[test]
    fn wind_cov_fields() {
        let w = WindOut {
            time_usec: 123_456,
            north: 1.5,
            east: -2.25,
            var_horiz: 0.3,
            horiz_accuracy: 0.8,
            alt_amsl_m: None,
        };
        let Msg::WIND_COV(d) = roundtrip(&wind_cov(&w)) else {
            panic!()
        };
        assert_eq!(d.time_usec, 123_456);
        assert_eq!((d.wind_x, d.wind_y), (1.5, -2.25));
        assert!(d.wind_z.is_nan() && d.var_vert.is_nan() && d.wind_alt.is_nan());
        assert_eq!(d.vert_accuracy, 0.0);
        assert_eq!((d.var_horiz, d.horiz_accuracy), (0.3, 0.8));
    }

    #[test]
    fn heartbeat_and_names() {
        let raw = encode(hdr(), &heartbeat());
        assert_eq!(raw.component_id(), 191);
        assert_eq!(decode(&raw), Incoming::OtherHeartbeat);
        let raw = encode(hdr(), &named_value("FS_PHI2", 42.5, 9));
        assert_eq!(
            decode(&raw),
            Incoming::NamedValue {
                name: "FS_PHI2".into(),
                value: 42.5
            }
        );
        let long = "x".repeat(80);
        let raw = encode(hdr(), &statustext(MavSeverity::MAV_SEVERITY_INFO, &long));
        assert_eq!(decode(&raw), Incoming::StatusText("x".repeat(50)));
    }

    #[test]
    fn external_wind_command_is_a_valid_command_long() {
        let raw = external_wind_estimate(hdr(), 1, 1, 5.0, 0.5, 270.0, 10.0);
        assert_eq!(raw.message_id(), 76);
        let Raw::V2(v2) = &raw else { panic!() };
        assert!(v2.has_valid_crc::<Msg>());
        let p = raw.payload();
        assert_eq!(f32::from_le_bytes(p[8..12].try_into().unwrap()), 270.0);
        assert_eq!(u16::from_le_bytes([p[28], p[29]]), 43004);
        // Through a byte parser too.
        let (frames, skipped) = super::super::parse_frames(super::super::raw_bytes(&raw));
        assert_eq!((frames.len(), skipped), (1, 0));
    }

    #[test]
    fn decodes_acks_for_unknown_commands() {
        // A COMMAND_ACK for 43004, result UNSUPPORTED (3), as PX4's Commander sends.
        let ack = Msg::COMMAND_ACK(dialect::COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            result: dialect::MavResult::MAV_RESULT_UNSUPPORTED,
        });
        let mut raw = encode(hdr(), &ack);
        // Patch the command to 43004 and fix the CRC.
        if let Raw::V2(v2) = &mut raw {
            let mut bytes = v2.raw_bytes().to_vec();
            bytes[10..12].copy_from_slice(&43004u16.to_le_bytes());
            let n = bytes.len();
            let crc = mavlink::calculate_crc(&bytes[1..n - 2], 143);
            bytes[n - 2..].copy_from_slice(&crc.to_le_bytes());
            let (frames, _) = super::super::parse_frames(&bytes);
            raw = frames.into_iter().next().expect("valid frame");
        }
        assert_eq!(
            decode(&raw),
            Incoming::CommandAck {
                command: 43004,
                result: 3,
                system: 1,
                component: 191
            }
        );
    }

    #[test]
    fn decodes_telemetry() {
        let g = Msg::GLOBAL_POSITION_INT(dialect::GLOBAL_POSITION_INT_DATA {
            vx: 150,
            vy: -200,
            vz: 10,
            alt: 123_450,
            ..Default::default()
        });
        let Incoming::GlobalPosition { v_ned, alt_m } = decode(&encode(hdr(), &g)) else {
            panic!()
        };
        assert_eq!(v_ned, Vector3::new(1.5, -2.0, 0.1));
        assert!((alt_m - 123.45).abs() < 1e-9);
        let hb = Msg::HEARTBEAT(dialect::HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            ..Default::default()
        });
        let h = MavHeader {
            system_id: 3,
            component_id: 1,
            sequence: 0,
        };
        assert_eq!(
            decode(&encode(h, &hb)),
            Incoming::Autopilot {
                system: 3,
                component: 1,
                kind: AutopilotKind::Px4,
                // The crate's default base mode is MAV_MODE_FLAG_SAFETY_ARMED.
                armed: true
            }
        );
        let disarmed = Msg::HEARTBEAT(dialect::HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            ..Default::default()
        });
        assert!(matches!(
            decode(&encode(h, &disarmed)),
            Incoming::Autopilot { armed: false, .. }
        ));
    }

    #[test]
    fn decodes_the_simulators_truth() {
        let m = Msg::SIM_STATE(dialect::SIM_STATE_DATA {
            roll: 0.1,
            pitch: -0.2,
            yaw: 3.0,
            vn: 4.0,
            ve: -1.5,
            vd: 0.25,
            ..Default::default()
        });
        let Incoming::SimState { attitude, v_ned } = decode(&encode(hdr(), &m)) else {
            panic!()
        };
        assert_eq!(v_ned, Vector3::new(4.0, -1.5, 0.25));
        assert!((attitude.roll - 0.1).abs() < 1e-6 && (attitude.pitch + 0.2).abs() < 1e-6);
        assert!((attitude.yaw - 3.0).abs() < 1e-6);
    }

    /// PX4 SIH's truth: HIL_STATE_QUATERNION, its velocity in cm/s, its
    /// quaternion of either sign.
    #[test]
    fn decodes_px4_sihs_truth() {
        let want = Attitude {
            roll: 0.1,
            pitch: -0.2,
            yaw: 2.5,
        };
        // The quaternion of yaw, then pitch, then roll.
        let (r, p, y) = (want.roll / 2.0, want.pitch / 2.0, want.yaw / 2.0);
        let q = [
            r.cos() * p.cos() * y.cos() + r.sin() * p.sin() * y.sin(),
            r.sin() * p.cos() * y.cos() - r.cos() * p.sin() * y.sin(),
            r.cos() * p.sin() * y.cos() + r.sin() * p.cos() * y.sin(),
            r.cos() * p.cos() * y.sin() - r.sin() * p.sin() * y.cos(),
        ];
        for sign in [1.0, -1.0] {
            let m = Msg::HIL_STATE_QUATERNION(dialect::HIL_STATE_QUATERNION_DATA {
                attitude_quaternion: q.map(|c| (sign * c) as f32),
                vx: 400,
                vy: -150,
                vz: 25,
                ..Default::default()
            });
            let Incoming::SimState { attitude, v_ned } = decode(&encode(hdr(), &m)) else {
                panic!()
            };
            assert!((v_ned - Vector3::new(4.0, -1.5, 0.25)).norm() < 1e-9, "{v_ned}");
            let r_want = want.r_na(0.0);
            assert!((attitude.r_na(0.0) - r_want).norm() < 1e-5, "{attitude:?}");
            assert!((attitude.yaw - want.yaw).abs() < 1e-5, "{attitude:?}");
        }
    }

    #[test]
    fn decodes_both_gps_receivers_fix() {
        use dialect::GpsFixType as F;
        let one = |fix| {
            Msg::GPS_RAW_INT(dialect::GPS_RAW_INT_DATA {
                fix_type: fix,
                ..Default::default()
            })
        };
        let two = |fix| {
            Msg::GPS2_RAW(dialect::GPS2_RAW_DATA {
                fix_type: fix,
                ..Default::default()
            })
        };
        let nav = |source, velocity_valid| Incoming::NavStatus {
            source,
            velocity_valid,
        };
        assert_eq!(
            decode(&encode(hdr(), &one(F::GPS_FIX_TYPE_3D_FIX))),
            nav(NavSource::Gnss(0), true)
        );
        assert_eq!(
            decode(&encode(hdr(), &one(F::GPS_FIX_TYPE_2D_FIX))),
            nav(NavSource::Gnss(0), false)
        );
        assert_eq!(
            decode(&encode(hdr(), &two(F::GPS_FIX_TYPE_RTK_FIXED))),
            nav(NavSource::Gnss(1), true)
        );
        assert_eq!(
            decode(&encode(hdr(), &two(F::GPS_FIX_TYPE_NO_FIX))),
            nav(NavSource::Gnss(1), false)
        );
    }
}
