//! The live refinement in the service's core (`[calibration]
//! refine_in_flight`): the frames in 0.1 s stretches, each with the
//! telemetry at its middle, into the filter ([`crate::core::refine`]); the
//! calibration in use handed to the front once a second when it moved.

use crate::core::calibration::{Calibration, CalibrationFile};
use crate::core::estimator::forward::ForwardModel;
use crate::core::flight_cal::stretch::Stretches;
use crate::core::flight_cal::WhiskerFit;
use crate::core::pipeline::Frame;
use crate::core::refine::{RefineOptions, RefineStats, Refiner, WhiskerState};
use crate::service::telemetry::Telemetry;
use nalgebra::Vector2;

/// Stretch length, us (`calibrate --from-flight`'s too).
pub const STRETCH_US: u64 = 100_000;
/// The calibration in use goes to the front at most this often, us.
pub const HAND_OVER_US: u64 = 1_000_000;

/// The refinement's part of the core.
pub struct Refining {
    refiner: Refiner,
    stretches: Stretches,
    /// The calibration loaded at start (ids, Bz, turntable).
    template: Calibration,
    mount_yaw: f64,
    stale_us: u64,
    last_hand_over_us: Option<u64>,
    pending: bool,
}

impl Refining {
    /// Refine `calibration` (`None` when a whisker's matrix is singular).
    pub fn new(
        forward: ForwardModel,
        calibration: &Calibration,
        opts: RefineOptions,
        mount_yaw: f64,
        stale_us: u64,
    ) -> Option<Self> {
        let start: Option<Vec<WhiskerFit>> = calibration.whiskers.iter().map(WhiskerFit::of_cal).collect();
        Some(Self {
            refiner: Refiner::new(forward, &start?, opts).with_turntable(calibration.turntable.clone()),
            stretches: Stretches::new(calibration.whiskers.len(), STRETCH_US),
            template: calibration.clone(),
            mount_yaw,
            stale_us,
            last_hand_over_us: None,
            pending: false,
        })
    }

    /// Feed a frame (with the whiskers found faulty or stuck already left
    /// out); `wind` is the core's newest accepted wind (the filter's seed).
    /// A calibration for the front when it is due.
    pub fn on_frame(
        &mut self,
        frame: &Frame,
        telemetry: &Telemetry,
        wind: Option<Vector2<f64>>,
    ) -> Option<Calibration> {
        let t = frame.time_us;
        if let Some(w) = wind {
            self.refiner.seed_wind(w);
        }
        if let Some(s) = self.stretches.push(t as i64, frame) {
            let mid = s.middle_us(STRETCH_US).max(0) as u64;
            // Fresh telemetry only: nothing is learnt across a gap, nor
            // from a velocity dead-reckoned after a GNSS loss.
            let state = (telemetry.is_fresh(t, self.stale_us) && !telemetry.gnss_lost())
                .then(|| telemetry.at(mid))
                .flatten()
                .map(|v| (v.attitude.r_na(self.mount_yaw).transpose(), v.v_ned));
            let _ = self
                .refiner
                .observe(mid, &s.raw, state.as_ref().map(|(r, v)| (r, v)));
            self.pending |= self.refiner.take_changed();
        }
        let due = self
            .last_hand_over_us
            .is_none_or(|l| t.saturating_sub(l) >= HAND_OVER_US);
        if self.pending && due {
            self.pending = false;
            self.last_hand_over_us = Some(t);
            return Some(self.refiner.calibration(&self.template));
        }
        None
    }

    /// The calibration in use, as a file.
    pub fn file(&self) -> CalibrationFile {
        self.refiner.file(&self.template)
    }

    /// The counts so far.
    pub fn stats(&self) -> RefineStats {
        self.refiner.stats()
    }

    /// The filter's whiskers and wind (with its 1-sigma).
    pub fn state(&self) -> (Vec<WhiskerState>, Option<(Vector2<f64>, f64)>) {
        (self.refiner.state(), self.refiner.wind())
    }
}
