//! The simulated array on the simulated vehicle, frame by frame, for the
//! flights of [`super::fault`] and [`super::refine`].

use crate::core::pipeline::Frame;
use crate::io::config::SimMode;
use crate::service::source::sim_flows;
use crate::service::telemetry::VehicleState;
use crate::sim::vehicle::Truth;
use crate::sim::ArraySim;
use nalgebra::Vector3;

/// The array's frame at `t_us` on the vehicle in `truth`'s state, in a
/// wind `wind` (NED, m/s): the relative airflow of `[sim] mode = "flight"`.
pub fn array_frame(
    sim: &mut ArraySim,
    truth: &Truth,
    wind: &Vector3<f64>,
    mount_yaw: f64,
    t_us: u64,
    frame: &mut Frame,
) {
    let state = VehicleState {
        attitude: truth.attitude,
        v_ned: truth.v_ned,
        alt_amsl_m: None,
        newest_us: t_us,
    };
    let flows = sim_flows(SimMode::Flight, Some(&state), wind, mount_yaw);
    sim.step_into(&flows, frame);
    frame.time_us = t_us;
}
