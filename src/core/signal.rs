//! The signal chain after calibration: the moving average, `theta_n`,
//! `||B_n||`, normalisation by the array maximum and the speed law.
//!
//! The paper averages the calibrated `B_x`, `B_y` of each whisker over a
//! window of 5 samples "to solve for the net vector rather than the magnitude
//! of oscillation", then takes `theta_n = atan2(B_y, B_x)` and
//! `||B_n|| = sqrt(B_x^2 + B_y^2)`. For its shadowing measurements and its two
//! methods it normalises magnitudes by `||B_max||`, the largest in the array.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// Per-whisker moving average over the last `window` valid samples.
///
/// A whisker is usable in a frame when it has a sample in that frame and its
/// window is full. A missing sample is left out of the window (it is not
/// counted as zero); the window then spans the last `window` valid samples.
#[derive(Debug, Clone)]
pub struct MovingAverage {
    window: usize,
    /// Ring buffers, `window` slots per whisker.
    slots: Vec<Vector2<f64>>,
    /// Per whisker: samples stored (saturates at `window`) and next slot.
    fill: Vec<(usize, usize)>,
}

impl MovingAverage {
    /// A filter for `whiskers` whiskers; `window` is at least 1.
    pub fn new(whiskers: usize, window: usize) -> Self {
        let window = window.max(1);
        Self {
            window,
            slots: vec![Vector2::zeros(); whiskers * window],
            fill: vec![(0, 0); whiskers],
        }
    }

    /// The window length.
    pub fn window(&self) -> usize {
        self.window
    }

    /// Add whisker `i`'s sample; returns its average once the window is full.
    pub fn push(&mut self, i: usize, b: Vector2<f64>) -> Option<Vector2<f64>> {
        let w = self.window;
        let (n, next) = &mut self.fill[i];
        self.slots[i * w + *next] = b;
        *next = (*next + 1) % w;
        *n = (*n + 1).min(w);
        if *n < w {
            return None;
        }
        let sum: Vector2<f64> = self.slots[i * w..(i + 1) * w].iter().sum();
        Some(sum / w as f64)
    }

    /// Forget everything.
    pub fn reset(&mut self) {
        self.fill.iter_mut().for_each(|f| *f = (0, 0));
    }
}

/// `theta_n` in radians: `atan2(B_y, B_x)`.
pub fn theta(b: &Vector2<f64>) -> f64 {
    b.y.atan2(b.x)
}

/// `||B_n||_2`.
pub fn magnitude(b: &Vector2<f64>) -> f64 {
    b.norm()
}

/// Divide every vector by the largest magnitude among them (the paper's
/// `||B_max||`). Returns that maximum; vectors are left as they are when it
/// is zero.
pub fn normalise_by_max(vs: &mut [Vector2<f64>]) -> f64 {
    let max = vs.iter().map(|v| v.norm()).fold(0.0, f64::max);
    if max > 0.0 {
        vs.iter_mut().for_each(|v| *v /= max);
    }
    max
}

/// Maps a calibrated magnitude to a flow speed: `|b| = (v / speed_mps)^exponent`.
///
/// The default exponent 2 is quadratic drag against a linear spring, so
/// `v = speed_mps * sqrt(|b|)`. `speed_mps` is the calibration speed, where
/// an unshadowed whisker reads 1.0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SpeedLaw {
    /// Exponent of the speed in the response (2 = quadratic drag).
    pub exponent: f64,
    /// Speed at which the response is 1.0, m/s; taken from the calibration
    /// file when a calibration is loaded.
    pub speed_mps: f64,
}

impl Default for SpeedLaw {
    fn default() -> Self {
        Self {
            exponent: 2.0,
            speed_mps: 5.5,
        }
    }
}

impl SpeedLaw {
    /// Flow speed (m/s) of a calibrated magnitude.
    pub fn speed(&self, magnitude: f64) -> f64 {
        self.speed_mps * magnitude.max(0.0).powf(1.0 / self.exponent)
    }

    /// Calibrated magnitude of a flow speed (m/s).
    pub fn magnitude(&self, speed_mps: f64) -> f64 {
        (speed_mps.max(0.0) / self.speed_mps).powf(self.exponent)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moving_average_waits_for_a_full_window() {
        let mut ma = MovingAverage::new(2, 5);
        for k in 0..4 {
            assert_eq!(ma.push(0, Vector2::new(k as f64, 0.0)), None);
        }
        let avg = ma.push(0, Vector2::new(4.0, 10.0)).unwrap();
        assert_eq!(avg, Vector2::new(2.0, 2.0));
        // Slides: (1+2+3+4+5)/5 = 3.
        let avg = ma.push(0, Vector2::new(5.0, 0.0)).unwrap();
        assert_eq!(avg, Vector2::new(3.0, 2.0));
        // The other whisker has its own window.
        assert_eq!(ma.push(1, Vector2::new(1.0, 1.0)), None);
    }

    #[test]
    fn theta_and_norm() {
        let b = Vector2::new(3.0, 4.0);
        assert_eq!(magnitude(&b), 5.0);
        assert!((theta(&b) - (4.0f64).atan2(3.0)).abs() < 1e-15);
        let mut vs = vec![Vector2::new(2.0, 0.0), Vector2::new(0.0, 1.0)];
        assert_eq!(normalise_by_max(&mut vs), 2.0);
        assert_eq!(vs[0], Vector2::new(1.0, 0.0));
        assert_eq!(vs[1], Vector2::new(0.0, 0.5));
    }

    #[test]
    fn quadratic_speed_law() {
        let law = SpeedLaw::default();
        assert!((law.speed(1.0) - 5.5).abs() < 1e-12);
        assert!((law.speed(4.0) - 11.0).abs() < 1e-12);
        assert!((law.magnitude(11.0) - 4.0).abs() < 1e-12);
        assert_eq!(law.speed(-1.0), 0.0);
    }
}
