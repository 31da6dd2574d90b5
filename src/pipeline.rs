//! The pure core: calibration, then the moving average, then the estimator.
//!
//! A [`Pipeline`] does no I/O and reads no clock. It is fed [`Frame`]s (and,
//! per frame, what is known of flow 1) and returns what each frame gave.
//! Every driver (`estimate` now; the service and replays later) runs this
//! one implementation.

use crate::calibration::Calibration;
use crate::config::Config;
use crate::estimator::{self, ArrayModel, Estimate, EstimateError, Estimator, Flow1, Method, Reading};
use crate::signal::{MovingAverage, SpeedLaw};

/// One reading of every whisker.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Acquisition time, microseconds (monotonic clock of the source).
    pub time_us: u64,
    /// Raw (bx, by, bz) in mT per whisker, in geometry order; `None` when the
    /// whisker gave no sample.
    pub samples: Vec<Option<[f64; 3]>>,
}

impl Frame {
    /// An empty frame for `n` whiskers.
    pub fn new(n: usize) -> Self {
        Self {
            time_us: 0,
            samples: vec![None; n],
        }
    }
}

/// What one frame gave.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// The filter window is not full yet.
    Warming,
    /// An estimate.
    Estimate(Estimate),
    /// The window is full but no estimate could be made.
    NoEstimate(EstimateError),
}

/// Calibration, filter and estimator.
pub struct Pipeline {
    calibration: Calibration,
    filter: MovingAverage,
    estimator: Box<dyn Estimator>,
    readings: Vec<Reading>,
    frames: u64,
}

impl Pipeline {
    /// Build from a config, a calibration and the method to run (which may
    /// differ from the config's, e.g. from the command line).
    pub fn new(config: &Config, calibration: Calibration, method: Method) -> Self {
        let model = Self::model(config, &calibration);
        let n = config.geometry.len();
        Self {
            filter: MovingAverage::new(n, config.file.signal.window),
            estimator: estimator::build(method, model, config.file.estimator.options()),
            calibration,
            readings: Vec::with_capacity(n),
            frames: 0,
        }
    }

    /// The array model the estimators use for this config and calibration.
    pub fn model(config: &Config, calibration: &Calibration) -> ArrayModel {
        ArrayModel {
            geometry: config.geometry.clone(),
            shadow: config.file.shadow,
            speed_law: SpeedLaw {
                exponent: config.file.signal.speed_exponent,
                speed_mps: calibration.speed_mps,
            },
        }
    }

    /// The method this pipeline runs.
    pub fn method(&self) -> Method {
        self.estimator.method()
    }

    /// Feed one frame.
    pub fn push(&mut self, frame: &Frame, flow1: Option<Flow1>) -> Step {
        self.frames += 1;
        self.readings.clear();
        for (i, s) in frame.samples.iter().enumerate() {
            let Some(raw) = s else { continue };
            let b = self.calibration.whiskers[i].apply(raw);
            if let Some(avg) = self.filter.push(i, b) {
                self.readings.push(Reading { index: i, b: avg });
            }
        }
        if self.frames < self.filter.window() as u64 {
            return Step::Warming;
        }
        match self.estimator.estimate(&self.readings, flow1) {
            Ok(e) => Step::Estimate(e),
            Err(e) => Step::NoEstimate(e),
        }
    }
}
