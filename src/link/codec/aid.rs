//! The velocity aid's messages (`[output] velocity_aid`):
//! VISION_SPEED_ESTIMATE for ArduPilot, ODOMETRY for PX4, each with the
//! MAVLink 2 extensions the Rust dialect leaves out, laid out here.

use super::trimmed;
use crate::link::Msg;
use crate::link::Raw;
use mavlink::{MavHeader, MessageData};

/// The ground velocity the air data give while the autopilot's own is
/// lost (`[output] velocity_aid`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityAid {
    /// Microseconds, companion clock (as WIND_COV's `time_usec`).
    pub time_usec: u64,
    /// Velocity toward north and east, m/s.
    pub north: f64,
    /// East, m/s.
    pub east: f64,
    /// 1-sigma of each horizontal axis, m/s.
    pub sigma_mps: f64,
}

/// The variance given to the vertical velocity, which the array does not
/// measure, (m/s)^2: a source of vertical velocity it is not (docs/blind.md).
pub const AID_VERTICAL_VAR: f32 = 100.0;

/// VISION_SPEED_ESTIMATE (#103, ArduPilot's ExternalNav velocity): NED,
/// m/s; the vertical 0 with [`AID_VERTICAL_VAR`]; with its MAVLink 2
/// extensions, the covariance (row-major 3x3) and `reset_counter` 0. The
/// dialect's struct has no extensions, so the payload is laid out here.
pub fn vision_speed_estimate(header: MavHeader, a: &VelocityAid) -> Raw {
    let var = (a.sigma_mps * a.sigma_mps) as f32;
    let mut covariance = [0.0f32; 9];
    covariance[0] = var;
    covariance[4] = var;
    covariance[8] = AID_VERTICAL_VAR;
    let data = RawVisionSpeed {
        usec: a.time_usec,
        v: [a.north as f32, a.east as f32, 0.0],
        covariance,
    };
    let mut raw = mavlink::MAVLinkV2MessageRaw::new();
    raw.serialize_message_data(header, &data);
    Raw::V2(raw)
}

/// ODOMETRY (#331) with a velocity only (PX4's EKF2 external vision
/// velocity): frame and child frame local NED; position and orientation
/// unknown (NaN, the pose covariance's first element NaN); the vertical
/// velocity 0 with [`AID_VERTICAL_VAR`]; the velocity covariance the
/// upper-right triangle of the 6x6 (vx, vy, vz, then the rates, unknown:
/// NaN); the extensions `reset_counter` 0, `estimator_type` unknown (0),
/// `quality` unknown (0).
pub fn odometry_velocity(header: MavHeader, a: &VelocityAid) -> Raw {
    let var = (a.sigma_mps * a.sigma_mps) as f32;
    let mut velocity_covariance = [0.0f32; 21];
    // Row by row: (0,0) is 0, (1,1) 6, (2,2) 11, (3,3) 15, (4,4) 18, (5,5) 20.
    velocity_covariance[0] = var;
    velocity_covariance[6] = var;
    velocity_covariance[11] = AID_VERTICAL_VAR;
    for k in [15, 18, 20] {
        velocity_covariance[k] = f32::NAN;
    }
    let data = RawOdometry {
        time_usec: a.time_usec,
        v: [a.north as f32, a.east as f32, 0.0],
        velocity_covariance,
    };
    let mut raw = mavlink::MAVLinkV2MessageRaw::new();
    raw.serialize_message_data(header, &data);
    Raw::V2(raw)
}

/// VISION_SPEED_ESTIMATE with its extensions.
struct RawVisionSpeed {
    usec: u64,
    v: [f32; 3],
    covariance: [f32; 9],
}

impl MessageData for RawVisionSpeed {
    type Message = Msg;
    const ID: u32 = 103;
    const NAME: &'static str = "VISION_SPEED_ESTIMATE";
    const EXTRA_CRC: u8 = 208;
    const ENCODED_LEN: usize = 57;

    fn ser(&self, _version: mavlink::MavlinkVersion, payload: &mut [u8]) -> usize {
        payload[..Self::ENCODED_LEN].fill(0);
        payload[0..8].copy_from_slice(&self.usec.to_le_bytes());
        for (i, x) in self.v.iter().chain(&self.covariance).enumerate() {
            payload[8 + 4 * i..12 + 4 * i].copy_from_slice(&x.to_le_bytes());
        }
        // reset_counter (56) stays 0.
        trimmed(payload, Self::ENCODED_LEN)
    }

    fn deser(
        _version: mavlink::MavlinkVersion,
        _payload: &[u8],
    ) -> Result<Self, mavlink::error::ParserError> {
        Err(mavlink::error::ParserError::UnknownMessage { id: Self::ID })
    }
}

/// ODOMETRY, velocity only, with its extensions.
struct RawOdometry {
    time_usec: u64,
    v: [f32; 3],
    velocity_covariance: [f32; 21],
}

impl MessageData for RawOdometry {
    type Message = Msg;
    const ID: u32 = 331;
    const NAME: &'static str = "ODOMETRY";
    const EXTRA_CRC: u8 = 91;
    const ENCODED_LEN: usize = 233;

    fn ser(&self, _version: mavlink::MavlinkVersion, payload: &mut [u8]) -> usize {
        payload[..Self::ENCODED_LEN].fill(0);
        payload[0..8].copy_from_slice(&self.time_usec.to_le_bytes());
        let nan = f32::NAN;
        let mut pose_covariance = [0.0f32; 21];
        pose_covariance[0] = nan;
        // x, y, z, q[4], vx, vy, vz, the three rates, the two covariances.
        let floats = [nan, nan, nan, nan, 0.0, 0.0, 0.0]
            .into_iter()
            .chain(self.v)
            .chain([nan, nan, nan])
            .chain(pose_covariance)
            .chain(self.velocity_covariance);
        for (i, x) in floats.enumerate() {
            payload[8 + 4 * i..12 + 4 * i].copy_from_slice(&x.to_le_bytes());
        }
        // frame_id, child_frame_id: MAV_FRAME_LOCAL_NED (1).
        payload[228] = 1;
        payload[229] = 1;
        // reset_counter, estimator_type (unknown), quality (unknown): 0.
        trimmed(payload, Self::ENCODED_LEN)
    }

    fn deser(
        _version: mavlink::MavlinkVersion,
        _payload: &[u8],
    ) -> Result<Self, mavlink::error::ParserError> {
        Err(mavlink::error::ParserError::UnknownMessage { id: Self::ID })
    }
}
