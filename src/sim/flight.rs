//! A simulated flight, offline: the vehicle's kinematics (shared with the
//! UDP [`vehicle`](super::vehicle)), and the telemetry and array frames of
//! a whole flight in one air mass, for in-flight calibration and its tests.
//!
//! The nose follows the course on a leg, or turns at a set rate in hover
//! (a yaw turn); the tilt is what it takes to accelerate and to hold
//! against the air's drag `k (v - w) |v - w|`.

use super::{ArraySim, Flow};
use crate::core::angle::wrap_rad;
use crate::core::frames::Attitude;
use crate::core::pipeline::Frame;
use nalgebra::Vector3;

const G: f64 = 9.81;

/// One leg of the flight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leg {
    /// Course, deg from north (ignored when the speed is 0).
    pub course_deg: f64,
    /// Ground speed, m/s.
    pub speed_mps: f64,
    /// Duration, s.
    pub seconds: f64,
}

/// The vehicle's motion: velocity, position and yaw.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Kinematics {
    /// NED velocity, m/s.
    pub v: Vector3<f64>,
    /// NED position, m.
    pub pos: Vector3<f64>,
    /// Yaw, rad.
    pub yaw: f64,
}

impl Kinematics {
    /// Advance by `h` s toward `leg`'s velocity (a 1.5 s time constant),
    /// the nose turning to the course at up to 1.5 rad/s, or at
    /// `yaw_rate` rad/s when given; the attitude that flies it in `wind`.
    pub fn step(
        &mut self,
        leg: &Leg,
        yaw_rate: Option<f64>,
        h: f64,
        wind: &Vector3<f64>,
        drag: f64,
    ) -> Attitude {
        let c = leg.course_deg.to_radians();
        let target = Vector3::new(c.cos(), c.sin(), 0.0) * leg.speed_mps;
        let dv = (target - self.v) * (h / 1.5).min(1.0);
        let acc = if h > 0.0 { dv / h } else { Vector3::zeros() };
        self.v += dv;
        self.pos += self.v * h;
        match yaw_rate {
            Some(r) => self.yaw = wrap_rad(self.yaw + r * h),
            None if leg.speed_mps > 0.0 => {
                let err = wrap_rad(c - self.yaw);
                self.yaw = wrap_rad(self.yaw + err.clamp(-h * 1.5, h * 1.5));
            }
            None => {}
        }
        let rel = self.v - wind;
        let f = acc + rel * (drag * rel.norm());
        let fwd = f.x * self.yaw.cos() + f.y * self.yaw.sin();
        let right = -f.x * self.yaw.sin() + f.y * self.yaw.cos();
        Attitude {
            roll: (right / G).atan(),
            pitch: -(fwd / G).atan(),
            yaw: self.yaw,
        }
    }
}

/// One part of a flight: a leg, optionally with the nose turning at a
/// rate (a yaw turn in hover: speed 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Maneuver {
    /// Course, speed and duration.
    pub leg: Leg,
    /// Yaw rate, deg/s (None: the nose follows the course).
    pub yaw_rate_dps: Option<f64>,
}

/// The vehicle at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// Seconds from the start.
    pub t_s: f64,
    /// NED velocity, m/s.
    pub v_ned: Vector3<f64>,
    /// Attitude.
    pub attitude: Attitude,
}

/// The calibration flight: a slow hover yaw turn, legs at 8 m/s in four
/// directions at right angles with the nose held (so the air comes from
/// every side at speed), a second turn, and two legs nose first.
pub fn calibration_flight() -> Vec<Maneuver> {
    let m = |course_deg, speed_mps, seconds, yaw_rate_dps| Maneuver {
        leg: Leg {
            course_deg,
            speed_mps,
            seconds,
        },
        yaw_rate_dps,
    };
    let held = Some(0.0);
    vec![
        m(0.0, 0.0, 4.0, None),
        m(0.0, 0.0, 24.0, Some(15.0)),
        m(0.0, 8.0, 12.0, held),
        m(0.0, 0.0, 3.0, held),
        m(90.0, 8.0, 12.0, held),
        m(0.0, 0.0, 3.0, held),
        m(180.0, 8.0, 12.0, held),
        m(0.0, 0.0, 3.0, held),
        m(270.0, 8.0, 12.0, held),
        m(0.0, 0.0, 24.0, Some(-15.0)),
        m(45.0, 6.0, 15.0, None),
        m(225.0, 6.0, 15.0, None),
    ]
}

/// The states of a flight at `rate_hz`, in a wind toward (north, east).
pub fn fly(plan: &[Maneuver], wind_ne: [f64; 2], drag: f64, rate_hz: f64) -> Vec<State> {
    let h = 1.0 / rate_hz;
    let wind = Vector3::new(wind_ne[0], wind_ne[1], 0.0);
    let mut k = Kinematics::default();
    let mut out = vec![];
    let mut t = 0.0;
    for m in plan {
        let steps = (m.leg.seconds * rate_hz).round() as usize;
        for _ in 0..steps {
            let attitude = k.step(&m.leg, m.yaw_rate_dps.map(f64::to_radians), h, &wind, drag);
            out.push(State {
                t_s: t,
                v_ned: k.v,
                attitude,
            });
            t += h;
        }
    }
    out
}

/// The simulated array's frames over `states` (one frame per state, at the
/// sim's rate), feeling the relative airflow `R^T (w - v)` in its plane
/// (the design's `flight` mode), stamped `t0_us + t`.
pub fn array_frames(
    sim: &mut ArraySim,
    states: &[State],
    wind_ne: [f64; 2],
    mount_yaw_rad: f64,
    t0_us: u64,
) -> Vec<Frame> {
    let wind = Vector3::new(wind_ne[0], wind_ne[1], 0.0);
    let mut frame = Frame::new(sim.geometry().len());
    states
        .iter()
        .map(|s| {
            let r = crate::core::frames::relative_array(&s.attitude.r_na(mount_yaw_rad), &wind, &s.v_ned);
            let flows = if r.norm() > 1e-9 {
                vec![Flow {
                    heading_rad: r.y.atan2(r.x),
                    speed_mps: r.norm(),
                }]
            } else {
                vec![]
            };
            sim.step_into(&flows, &mut frame);
            frame.time_us = t0_us + (s.t_s * 1e6).round() as u64;
            frame.clone()
        })
        .collect()
}
