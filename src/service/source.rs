//! Array sources for the service, all behind [`Source`].
//!
//! - [`SimSource`]: the simulated array, driven live by the telemetry: the
//!   configured NED wind is rotated into the array frame with the live
//!   attitude. `flight` (default): one relative airflow
//!   `R^T (w - v_ground)`; `two_sources`: flow 1 `-R^T v_ground` and flow 2
//!   `R^T w`, crossing as two separate flows.
//! - [`ReplaySource`]: a recording CSV at its recorded pace.
//! - The hardware sources (I2C, serial) live in `crate::sensor`.
//!
//! Frames are stamped with the service clock when they are acquired.

use super::{CancellationToken, Clock};
use crate::core::calibration::Calibration;
use crate::core::frames::relative_array;
use crate::core::pipeline::Frame;
use crate::io::config::{Config, SimMode};
use crate::io::recording::ArrayReader;
use crate::service::telemetry::VehicleState;
use crate::sim::{ArraySim, Flow};
use nalgebra::{Vector2, Vector3};
use std::future::Future;
use tokio::sync::{mpsc, watch};

/// A source of array frames.
pub trait Source: Send {
    /// Produce frames until shutdown or the end of the data.
    fn run(
        self,
        frames: mpsc::Sender<Frame>,
        events: mpsc::Sender<String>,
        shutdown: CancellationToken,
    ) -> impl Future<Output = ()> + Send;
}

/// The flows the simulated array feels, for a vehicle state and a wind.
pub fn sim_flows(
    mode: SimMode,
    state: Option<&VehicleState>,
    wind_ned: &Vector3<f64>,
    mount_yaw: f64,
) -> Vec<Flow> {
    let (r, v) = match state {
        Some(s) => (s.attitude.r_na(mount_yaw), s.v_ned),
        // No telemetry yet: level, nose north, at rest.
        None => (
            crate::core::frames::Attitude::default().r_na(mount_yaw),
            Vector3::zeros(),
        ),
    };
    let flow = |xy: Vector2<f64>| Flow {
        heading_rad: xy.y.atan2(xy.x),
        speed_mps: xy.norm(),
    };
    match mode {
        SimMode::Flight => vec![flow(relative_array(&r, wind_ned, &v))],
        SimMode::TwoSources => vec![
            flow(crate::core::frames::flow1_array(&r, &v)),
            flow(relative_array(&r, wind_ned, &Vector3::zeros())),
        ],
    }
}

/// The simulated array.
pub struct SimSource {
    sim: ArraySim,
    mode: SimMode,
    wind: Vector3<f64>,
    mount_yaw: f64,
    period: std::time::Duration,
    clock: Clock,
    state: watch::Receiver<Option<VehicleState>>,
}

impl SimSource {
    /// A simulated array per the config, and the calibration of its
    /// whiskers (measured the paper's way, as `simulate` does).
    pub fn new(
        config: &Config,
        clock: Clock,
        state: watch::Receiver<Option<VehicleState>>,
    ) -> Result<(Self, Calibration), crate::core::calibration::CalibrationError> {
        let s = &config.file.sim;
        // The simulator steps at the source's rate.
        let params = crate::sim::SimParams {
            rate_hz: config.file.source.rate_hz,
            ..s.params
        };
        let mut sim = ArraySim::new(config.geometry.clone(), params, s.seed);
        let cal = Calibration::from_file(
            &sim.calibrate(crate::sim::scenario::CALIBRATION_SAMPLES),
            &config.geometry,
        )?;
        tracing::info!(
            "sim source: seed {}, wind toward N {} E {} m/s, {:?} mode",
            s.seed,
            s.wind_ned[0],
            s.wind_ned[1],
            s.mode
        );
        let src = Self {
            sim,
            mode: s.mode,
            wind: Vector3::new(s.wind_ned[0], s.wind_ned[1], 0.0),
            mount_yaw: config.file.service.mount_yaw_deg.to_radians(),
            period: std::time::Duration::from_secs_f64(1.0 / config.file.source.rate_hz),
            clock,
            state,
        };
        Ok((src, cal))
    }
}

impl Source for SimSource {
    async fn run(
        mut self,
        frames: mpsc::Sender<Frame>,
        _events: mpsc::Sender<String>,
        shutdown: CancellationToken,
    ) {
        let mut tick = tokio::time::interval(self.period);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut frame = Frame::new(self.sim.geometry().len());
        loop {
            tokio::select! {
                _ = shutdown.cancelled() => return,
                _ = tick.tick() => {}
            }
            let state = *self.state.borrow();
            let flows = sim_flows(self.mode, state.as_ref(), &self.wind, self.mount_yaw);
            self.sim.step_into(&flows, &mut frame);
            frame.time_us = self.clock.now_us();
            if frames.send(frame.clone()).await.is_err() {
                return;
            }
        }
    }
}

/// A recording, played at its recorded pace (times re-stamped on the
/// service clock): from the service's start (its first frame at once), or
/// aligned by its stamps ([`ReplaySource::aligned`]).
pub struct ReplaySource {
    path: String,
    config: Config,
    clock: Clock,
    shift_us: Option<i64>,
}

impl ReplaySource {
    /// A replay of the CSV at `path`, its first frame at once.
    pub fn new(path: &str, config: &Config, clock: Clock) -> Self {
        Self {
            path: path.to_string(),
            config: config.clone(),
            clock,
            shift_us: None,
        }
    }

    /// Instead, a frame stamped `s` plays at `s + shift_us` on the service
    /// clock; one due before the clock's start is dropped (`replay --tlog
    /// --array`, aligned to the log).
    pub fn aligned(mut self, shift_us: i64) -> Self {
        self.shift_us = Some(shift_us);
        self
    }
}

impl Source for ReplaySource {
    async fn run(
        self,
        frames: mpsc::Sender<Frame>,
        events: mpsc::Sender<String>,
        shutdown: CancellationToken,
    ) {
        let file = match std::fs::File::open(&self.path) {
            Ok(f) => std::io::BufReader::new(f),
            Err(e) => {
                tracing::error!("replay source: {}: {e}", self.path);
                let _ = events
                    .send(format!("flowshadow: cannot open {}", self.path))
                    .await;
                return;
            }
        };
        let mut reader = match ArrayReader::new(file, &self.path, &self.config.geometry, true) {
            Ok(r) => r,
            Err(e) => {
                tracing::error!("replay source: {e}");
                return;
            }
        };
        let mut frame = Frame::new(self.config.geometry.len());
        let mut first: Option<(u64, u64)> = None;
        loop {
            match reader.next_frame(&mut frame) {
                Ok(true) => {}
                Ok(false) => break,
                Err(e) => {
                    tracing::error!("replay source: {e}");
                    break;
                }
            }
            let due = match self.shift_us {
                Some(shift) => match u64::try_from(frame.time_us as i64 + shift) {
                    Ok(d) => d,
                    // Before the start (of the log).
                    Err(_) => continue,
                },
                None => {
                    let (rec0, clk0) = *first.get_or_insert((frame.time_us, self.clock.now_us()));
                    clk0 + (frame.time_us - rec0)
                }
            };
            let wait = due.saturating_sub(self.clock.now_us());
            tokio::select! {
                _ = shutdown.cancelled() => return,
                _ = tokio::time::sleep(std::time::Duration::from_micros(wait)) => {}
            }
            frame.time_us = self.clock.now_us();
            if frames.send(frame.clone()).await.is_err() {
                return;
            }
        }
        let s = reader.skipped();
        if s.count > 0 {
            tracing::warn!(
                "replay source: skipped {} bad rows (first: {:?})",
                s.count,
                s.first
            );
        }
        tracing::info!("replay source: end of {}", self.path);
    }
}
