//! The pure core: calibration, then the moving average, then the estimator.
//!
//! A [`Pipeline`] does no I/O and reads no clock. It is fed [`Frame`]s (and,
//! per frame, what is known of flow 1) and returns what each frame gave.
//! Every driver (`estimate` now; the service and replays later) runs this
//! one implementation.

use crate::core::calibration::{remap_magnitude, Calibration};
use crate::core::estimator::{
    self, ArrayModel, Estimate, EstimateError, Estimator, Flow1, Method, MethodOptions, Reading,
};
use crate::core::signal::MovingAverage;

/// What a reading (mT) with axes at full scale (`saturated`, per axis)
/// still gives: `None` when Bx or By is (the in-plane reading, and with
/// it the whisker's heading and speed, is unknown: the whisker sits out
/// the frame, as if it gave no sample); Bz NaN when only Bz is (the fits
/// and the range guard then do without this whisker's z); else the
/// reading as it was.
pub fn unsaturated(b_mt: [f64; 3], saturated: [bool; 3]) -> Option<[f64; 3]> {
    match saturated {
        [false, false, false] => Some(b_mt),
        [false, false, true] => Some([b_mt[0], b_mt[1], f64::NAN]),
        _ => None,
    }
}

/// One reading of every whisker.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Acquisition time, microseconds (monotonic clock of the source).
    pub time_us: u64,
    /// Raw (bx, by, bz) in mT per whisker, in geometry order; `None` when the
    /// whisker gave no sample.
    pub samples: Vec<Option<[f64; 3]>>,
    /// Per whisker, the sample as read when an axis of it was at the
    /// sensor's full scale (`samples` then holds what is left of it:
    /// [`unsaturated`]). `None`, or a whisker past the end
    /// (an empty vector: the source does not know), when none was. The
    /// service's range guard reads it; recordings do not keep it.
    pub full_scale: Vec<Option<FullScale>>,
}

/// A sample with axes at the sensor's full scale, as read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FullScale {
    /// Raw (bx, by, bz), mT, the axes at full scale on their rail.
    pub raw_mt: [f64; 3],
    /// Which axes (x, y, z) were at full scale.
    pub axes: [bool; 3],
}

impl Frame {
    /// An empty frame for `n` whiskers.
    pub fn new(n: usize) -> Self {
        Self {
            time_us: 0,
            samples: vec![None; n],
            full_scale: vec![None; n],
        }
    }

    /// Set whisker `i`'s sample from a raw reading `raw_mt` with `axes` at
    /// full scale, as the I2C and serial readers and the simulator do
    /// (recordings and `synth` set `samples` alone): what is usable of it
    /// ([`unsaturated`]) in `samples`, and the reading as
    /// read in `full_scale` when an axis was at full scale.
    pub fn set_sample(&mut self, i: usize, raw_mt: [f64; 3], axes: [bool; 3]) {
        self.samples[i] = unsaturated(raw_mt, axes);
        if self.full_scale.len() < self.samples.len() {
            self.full_scale.resize(self.samples.len(), None);
        }
        self.full_scale[i] = axes.contains(&true).then_some(FullScale { raw_mt, axes });
    }
}

/// Equal times and samples, and the same samples at full scale (a whisker
/// past the end of `full_scale` is as one without).
impl PartialEq for Frame {
    fn eq(&self, other: &Self) -> bool {
        let n = self.full_scale.len().max(other.full_scale.len());
        self.time_us == other.time_us
            && self.samples == other.samples
            && (0..n).all(|i| {
                self.full_scale.get(i).copied().flatten() == other.full_scale.get(i).copied().flatten()
            })
    }
}

/// What one frame gave.
// An estimate with its covariance is a few hundred bytes, returned by value
// once a frame: boxing it would cost an allocation per frame for nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// The filter window is not full yet.
    Warming,
    /// An estimate.
    Estimate(Estimate),
    /// The window is full but no estimate could be made.
    NoEstimate(EstimateError),
}

/// Calibration, then the moving average: frames in, usable readings out.
pub struct Front {
    calibration: Calibration,
    filter: MovingAverage,
    z_filter: MovingAverage,
    readings: Vec<Reading>,
    frames: u64,
    /// The nominal law (exponent, compression) a whisker's `speed_scale`
    /// is mapped onto.
    law: (f64, f64),
}

impl Front {
    /// A front for `whiskers` whiskers, mapping a whisker's speed scale
    /// onto the default law (quadratic, the default model's compression):
    /// [`Front::with_law`] sets the model's.
    pub fn new(calibration: Calibration, window: usize) -> Self {
        let n = calibration.whiskers.len();
        Self {
            law: (
                2.0,
                crate::core::estimator::forward::ModelParams::default().compression,
            ),
            filter: MovingAverage::new(n, window),
            z_filter: MovingAverage::new(n, window),
            calibration,
            readings: Vec::with_capacity(n),
            frames: 0,
        }
    }

    /// The nominal speed law's exponent and the sensor's compression that
    /// whiskers with a `speed_scale` other than 1 are mapped onto.
    pub fn with_law(mut self, exponent: f64, compression: f64) -> Self {
        self.law = (exponent, compression);
        self
    }

    /// Feed a frame; the calibrated, averaged readings of the usable
    /// whiskers once the filter window is full.
    pub fn push(&mut self, frame: &Frame) -> Option<&[Reading]> {
        self.frames += 1;
        self.readings.clear();
        for (i, s) in frame
            .samples
            .iter()
            .enumerate()
            .take(self.calibration.whiskers.len())
        {
            let Some(raw) = s else { continue };
            let cal = &self.calibration.whiskers[i];
            let mut b = cal.apply(raw);
            if cal.speed_scale != 1.0 {
                let m = b.norm();
                if m > 0.0 {
                    b *= remap_magnitude(m, cal.speed_scale, self.law.0, self.law.1) / m;
                }
            }
            // z rides in its own filter, pushed exactly when b is, so the
            // two windows hold the same frames: `(z, 1)`, or `(0, 0)` for
            // a z that is missing or not finite; the average is a z only
            // when every frame of the window had one.
            let z = cal.apply_z(raw).filter(|z| z.is_finite());
            let zs = nalgebra::Vector2::new(z.unwrap_or(0.0), if z.is_some() { 1.0 } else { 0.0 });
            let z = self.z_filter.push(i, zs);
            if let Some(avg) = self.filter.push(i, b) {
                self.readings.push(Reading {
                    index: i,
                    b: avg,
                    z: z.filter(|v| v.y > 1.0 - 1e-9).map(|v| v.x),
                });
            }
        }
        (self.frames >= self.filter.window() as u64).then_some(&self.readings[..])
    }

    /// The calibration.
    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    /// Use another calibration of the same whiskers from the next frame
    /// on (the live refinement's); the filter window keeps the readings
    /// it holds.
    pub fn set_calibration(&mut self, calibration: Calibration) {
        if calibration.whiskers.len() == self.calibration.whiskers.len() {
            self.calibration = calibration;
        }
    }
}

/// Calibration, filter and estimator.
pub struct Pipeline {
    front: Front,
    estimator: Box<dyn Estimator>,
}

impl Pipeline {
    /// Build from the array model, the estimators' options, a calibration,
    /// the moving-average window and the method to run (`config` builds
    /// these from the TOML: [`crate::io::config::Config::pipeline`]).
    pub fn new(
        model: ArrayModel,
        options: MethodOptions,
        calibration: Calibration,
        window: usize,
        method: Method,
    ) -> Self {
        let front =
            Front::new(calibration, window).with_law(model.speed_law.exponent, model.wake.compression);
        Self {
            estimator: estimator::build(method, model, options),
            front,
        }
    }

    /// The method this pipeline runs.
    pub fn method(&self) -> Method {
        self.estimator.method()
    }

    /// Feed one frame.
    pub fn push(&mut self, frame: &Frame, flow1: Option<Flow1>) -> Step {
        match self.front.push(frame) {
            None => Step::Warming,
            Some(readings) => match self.estimator.estimate_at(frame.time_us, readings, flow1) {
                Ok(e) => Step::Estimate(e),
                Err(e) => Step::NoEstimate(e),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::calibration::ZCal;
    use crate::core::geometry::Geometry;

    /// `set_sample` keeps what is usable and marks the rest; a frame that
    /// does not know of full scale equals one without any.
    #[test]
    fn full_scale_samples_are_marked() {
        let mut f = Frame::new(2);
        f.set_sample(0, [1.0, 2.0, 3.0], [false; 3]);
        f.set_sample(1, [266.1, 2.0, 3.0], [true, false, false]);
        assert_eq!(f.samples, vec![Some([1.0, 2.0, 3.0]), None]);
        assert_eq!(f.full_scale[0], None);
        assert_eq!(
            f.full_scale[1].map(|s| (s.raw_mt[0], s.axes)),
            Some((266.1, [true, false, false]))
        );
        let mut g = f.clone();
        g.full_scale.clear();
        assert_ne!(f, g);
        f.set_sample(1, [1.0, 2.0, 266.1], [false, false, true]);
        assert!(f.samples[1].is_some_and(|s| s[2].is_nan()));
        f.set_sample(1, [1.0, 2.0, 3.0], [false; 3]);
        g.samples = f.samples.clone();
        assert_eq!(f, g);
    }

    /// A z that is not finite leaves the z out of every window that holds
    /// its frame, and (bx, by) go on: the two filters stay in step.
    #[test]
    fn z_is_averaged_in_step_with_b() {
        let g = Geometry::default_2x2();
        let mut cal = Calibration::identity(&g, 5.5);
        for w in cal.whiskers.iter_mut() {
            w.z = Some(ZCal {
                offset_mt: 30.0,
                gain_mt: -1.5,
            });
        }
        let mut front = Front::new(cal, 3);
        let mut zs = vec![];
        for k in 0..8 {
            // z = 2 (Bz 27 mT), but frame 3's Bz of whisker 0 is NaN.
            let mut samples = vec![Some([1.0, 0.0, 27.0]); 4];
            if k == 3 {
                samples[0] = Some([1.0, 0.0, f64::NAN]);
            }
            let frame = Frame {
                time_us: k * 10_000,
                samples,
                full_scale: vec![],
            };
            if let Some(rs) = front.push(&frame) {
                assert_eq!(rs.len(), 4);
                assert!(rs.iter().all(|r| (r.b.x - 1.0).abs() < 1e-12));
                assert!(rs[1..]
                    .iter()
                    .all(|r| r.z.is_some_and(|z| (z - 2.0).abs() < 1e-12)));
                zs.push(rs[0].z);
            }
        }
        // Windows of frames 0-2 .. 5-7: those holding frame 3 have no z.
        assert_eq!(zs.len(), 6);
        assert!(zs[0].is_some() && zs[4].is_some() && zs[5].is_some(), "{zs:?}");
        assert!(zs[1..4].iter().all(|z| z.is_none()), "{zs:?}");
    }
}
