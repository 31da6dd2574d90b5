//! Pure encoders of what we send, and a decoder of what we read.
//!
//! ## WIND_COV (#231), as we fill it
//! - `time_usec`: microseconds of the estimate on the companion's monotonic
//!   clock, counted from the service's start (our "time since boot").
//! - `wind_x`, `wind_y`: the wind velocity toward North and East, m/s.
//! - `wind_z`: NaN (not measured).
//! - `var_horiz`: 1-sigma variability of the horizontal wind over the output
//!   window (about the last second), m/s.
//! - `horiz_accuracy`: 1-sigma accuracy of the estimate, m/s.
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
use crate::frames::Attitude;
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
    /// WIND_COV.
    pub const WIND_COV: u32 = 231;
}

/// Serialise a message as a MAVLink 2 frame.
pub fn encode(header: MavHeader, msg: &Msg) -> Raw {
    let mut raw = mavlink::MAVLinkV2MessageRaw::new();
    raw.serialize_message(header, msg);
    Raw::V2(raw)
}

/// Our HEARTBEAT: an onboard controller, not an autopilot.
pub fn heartbeat() -> Msg {
    Msg::HEARTBEAT(dialect::HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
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
        direction: crate::frames::from_deg(&ne) as f32,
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

/// STATUSTEXT (text up to 50 characters; longer is cut).
pub fn statustext(severity: MavSeverity, text: &str) -> Msg {
    let mut t = text.to_string();
    t.truncate(50);
    Msg::STATUSTEXT(dialect::STATUSTEXT_DATA {
        severity,
        text: chars(&t),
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
        // MAVLink 2 truncates trailing zero bytes of the payload.
        let mut n = Self::ENCODED_LEN;
        while n > 1 && payload[n - 1] == 0 {
            n -= 1;
        }
        n
    }

    fn deser(
        _version: mavlink::MavlinkVersion,
        _payload: &[u8],
    ) -> Result<Self, mavlink::error::ParserError> {
        Err(mavlink::error::ParserError::UnknownMessage { id: Self::ID })
    }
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
    /// Anything else (its message id).
    Other(u32),
}

fn text<const N: usize>(c: &mavlink::types::CharArray<N>) -> String {
    c.to_str().unwrap_or("").trim_end_matches('\0').to_string()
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
            if matches!(
                h.mavtype,
                MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER
            ) {
                return Incoming::OtherHeartbeat;
            }
            Incoming::Autopilot {
                system,
                component,
                kind,
            }
        }
        Msg::ATTITUDE(a) => Incoming::Attitude(Attitude {
            roll: a.roll as f64,
            pitch: a.pitch as f64,
            yaw: a.yaw as f64,
        }),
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
        let raw = encode(hdr(), msg);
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
                kind: AutopilotKind::Px4
            }
        );
    }
}
