//! The fault watch in simulated flight ([`crate::core::fault`]): the
//! service's core fed by the simulated array on a flying vehicle, without
//! a clock (as fast as the machine goes), a whisker's build changed
//! mid-flight or not.
//!
//! The vehicle flies [`crate::sim::vehicle::Flight`]'s legs; the array
//! feels one relative airflow (`[sim] mode = "flight"`); the core gets
//! ATTITUDE and LOCAL_POSITION_NED at 25 Hz and the frames at 100 Hz, and
//! whiskers found faulty are left out of the frames as the engine leaves
//! them out. The wind is the core's output ([`Core::wind_out`]) at 5 Hz,
//! scored against the vehicle's wind.

use crate::core::calibration::Calibration;
use crate::core::fault::Fault;
use crate::core::pipeline::Frame;
use crate::io::config::Config;
use crate::link::codec::Incoming;
use crate::service::core::{Core, CoreEvent};
use crate::sim::vehicle::{Flight, VehicleConfig};
use crate::sim::{ArraySim, SimParams, WhiskerBuild};
use nalgebra::{Rotation2, Vector2, Vector3};

/// A fault to put into one whisker's build.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Injection {
    /// The Hall gain matrix turned by this, deg (a magnet turned on its
    /// post: the field the sensor sees turns).
    Turn(f64),
    /// The gain times this.
    Gain(f64),
    /// The (bx, by) offset moved along x by this fraction of the gain
    /// column's length (the raw response at the calibration speed): 0.05
    /// is 5 % of the full response.
    Offset(f64),
}

impl Injection {
    /// The build with this fault.
    pub fn apply(&self, b: &WhiskerBuild) -> WhiskerBuild {
        let mut out = *b;
        match *self {
            Injection::Turn(deg) => {
                out.gain = Rotation2::new(deg.to_radians()).into_inner() * b.gain;
            }
            Injection::Gain(k) => out.gain = b.gain * k,
            Injection::Offset(f) => {
                let col: Vector2<f64> = b.gain.column(0).into_owned();
                out.offset[0] += f * col.norm();
            }
        }
        out
    }
}

/// One simulated flight.
#[derive(Debug, Clone)]
pub struct FlightSpec {
    /// The seed of the array (its whiskers and all noise).
    pub seed: u64,
    /// The simulator's physics.
    pub params: SimParams,
    /// The vehicle: wind and legs.
    pub vehicle: VehicleConfig,
    /// Length, s.
    pub seconds: f64,
    /// A fault: when (s), which whisker (geometry order), what.
    pub fault: Option<(f64, usize, Injection)>,
}

/// What a flight gave.
#[derive(Debug, Clone, Default)]
pub struct FlightOutcome {
    /// Each whisker found faulty: when (s) and the verdict.
    pub found: Vec<(f64, Fault)>,
    /// The wind out's error against the truth, (time s, m/s), at 5 Hz.
    pub errors: Vec<(f64, f64)>,
    /// Frames fed.
    pub frames: u64,
    /// The fault watch's judgements.
    pub steps: u64,
}

impl FlightOutcome {
    /// The mean wind error over `from..to` s (NaN without any).
    pub fn mean_error(&self, from: f64, to: f64) -> f64 {
        let e: Vec<f64> = self
            .errors
            .iter()
            .filter(|(t, _)| (from..to).contains(t))
            .map(|e| e.1)
            .collect();
        e.iter().sum::<f64>() / e.len() as f64
    }
}

/// Fly `spec` with `config` (its `[sensor]` fault settings, its method).
pub fn fly(config: &Config, spec: &FlightSpec) -> FlightOutcome {
    let mut sim = ArraySim::new(config.geometry.clone(), spec.params, spec.seed);
    let cal = Calibration::from_file(
        &sim.calibrate(crate::sim::scenario::CALIBRATION_SAMPLES),
        &config.geometry,
    )
    .expect("the simulated array calibrates");
    let mut core = Core::new(config, cal);
    let mut flight = Flight::new(&spec.vehicle);
    let wind = Vector3::new(spec.vehicle.wind_ned[0], spec.vehicle.wind_ned[1], 0.0);
    let mount_yaw = config.file.service.mount_yaw_deg.to_radians();
    let mut out = FlightOutcome::default();
    let mut frame = Frame::new(config.geometry.len());
    let mut injected = false;
    let frames = (spec.seconds * 100.0).round() as u64;
    for k in 0..frames {
        let t_us = k * 10_000;
        let t_s = k as f64 / 100.0;
        let truth = flight.step(t_s, 0.01);
        if k % 4 == 0 {
            core.on_incoming(t_us, &Incoming::Attitude(truth.attitude));
            core.on_incoming(t_us, &Incoming::LocalVelocity(truth.v_ned));
        }
        if let Some((at, i, inj)) = spec.fault {
            if !injected && t_s >= at {
                injected = true;
                let b = inj.apply(&sim.builds()[i]);
                sim.set_build(i, b);
            }
        }
        super::flying::array_frame(&mut sim, &truth, &wind, mount_yaw, t_us, &mut frame);
        core.leave_out_faulty(&mut frame);
        core.on_frame(&frame);
        for ev in core.take_events() {
            if let CoreEvent::Faulty(f) = ev {
                out.found.push((t_s, f));
            }
        }
        if k % 20 == 19 {
            if let Some(w) = core.wind_out(t_us) {
                let e = (Vector2::new(w.north, w.east) - truth.wind_ne).norm();
                out.errors.push((t_s, e));
            }
        }
        out.frames += 1;
    }
    out.steps = core.fault_steps();
    out
}

/// A varied flight: legs at 2-9 m/s in eight
/// directions with hovers between, the wind's direction and speed (2-7
/// m/s) drawn from `seed`.
pub fn varied_vehicle(seed: u64) -> VehicleConfig {
    let mut rng = crate::sim::rng::Rng::new(seed);
    let dir = rng.range(0.0, std::f64::consts::TAU);
    let speed = rng.range(2.0, 7.0);
    let mut legs = vec![];
    for _ in 0..8 {
        legs.push(crate::sim::vehicle::Leg {
            course_deg: 0.0,
            speed_mps: 0.0,
            seconds: rng.range(3.0, 8.0),
        });
        legs.push(crate::sim::vehicle::Leg {
            course_deg: rng.range(0.0, 360.0),
            speed_mps: rng.range(2.0, 9.0),
            seconds: rng.range(6.0, 15.0),
        });
    }
    VehicleConfig {
        wind_ned: [speed * dir.cos(), speed * dir.sin()],
        legs,
        ..VehicleConfig::default()
    }
}
