//! The turntable calibration: a per-whisker heading correction.
//!
//! A real whisker does not point exactly along its local flow: a cylinder
//! that is not quite round, a spring stiffer one way than the other, a
//! magnet set at a slight angle all turn the reading by an amount that
//! depends on the flow's heading. The paper's calibration (an offset and a
//! 2x2 matrix per whisker) removes what is linear in the deflection; what
//! is left is a periodic function of the heading, the same in every flow.
//!
//! **The bench step.** The assembled array turns on a turntable in one
//! steady flow (any speed the sensor reads well; the calibration speed
//! will do), through a full circle in equal steps. At each step the mean
//! calibrated vector of every whisker is recorded with the true heading.
//! For one flow the local flow at every whisker points along the flow
//! (a wake slows it, it does not turn it), so the error of whisker `i` is
//! `e_i(h) = psi - h`, `psi` the angle it read at heading `h`. It is fitted
//! per whisker by least squares as a Fourier series in `h` (`HARMONICS`
//! harmonics and a constant), weighted by the reading's magnitude so that
//! deeply shadowed, noisy steps count less.
//!
//! **Use.** [`Turntable::apply`] finds the local flow angle `h` with
//! `h + e_i(h) = psi` (a few fixed-point steps, `h <- psi - e_i(h)`, which
//! contract while the error changes by less than a radian per radian) and
//! turns the reading to it; its magnitude is left alone. The model fits use it (their
//! forward model assumes readings along the local flow); the paper's
//! methods are left as the paper has them.
//!
//! It works on a whisker's index and vector alone, not on the estimators'
//! `Reading`, so that it depends on nothing in the crate but
//! [`crate::core::angle`]: the calibration (which holds a [`Turntable`]) and the
//! fit estimators (which apply one) both sit above it, and it imports
//! neither.

use crate::core::angle::unit;
use nalgebra::{DMatrix, DVector, Vector2};
use serde::{Deserialize, Serialize};

/// Harmonics of the correction.
pub const HARMONICS: usize = 4;

/// Coefficients per whisker: `[c0, a1, b1, ..., aK, bK]`, the error
/// `e(h) = c0 + sum_k a_k cos(k h) + b_k sin(k h)` of the angle read at
/// local flow angle `h`, radians.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Turntable {
    /// Per whisker (geometry order); `None`: no correction for it.
    pub whiskers: Vec<Option<Vec<f64>>>,
}

/// One turntable step of one whisker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// Whisker index (geometry order).
    pub index: usize,
    /// True flow heading in the array frame, radians.
    pub heading_rad: f64,
    /// Mean calibrated vector at that step.
    pub mean: Vector2<f64>,
}

fn basis(psi: f64) -> [f64; 2 * HARMONICS + 1] {
    let mut b = [0.0; 2 * HARMONICS + 1];
    b[0] = 1.0;
    for k in 1..=HARMONICS {
        let (s, c) = (k as f64 * psi).sin_cos();
        b[2 * k - 1] = c;
        b[2 * k] = s;
    }
    b
}

fn wrap_rad(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let mut x = a.rem_euclid(t);
    if x > std::f64::consts::PI {
        x -= t;
    }
    x
}

impl Turntable {
    /// No correction for `n` whiskers.
    pub fn identity(n: usize) -> Self {
        Self {
            whiskers: vec![None; n],
        }
    }

    /// Fit from turntable steps. A whisker with fewer than
    /// `4 * HARMONICS` usable steps (a reading of magnitude > 0.05) gets
    /// no correction.
    pub fn fit(steps: &[Step], n: usize) -> Self {
        let p = 2 * HARMONICS + 1;
        let mut whiskers = vec![None; n];
        for (i, w) in whiskers.iter_mut().enumerate() {
            let rows: Vec<&Step> = steps
                .iter()
                .filter(|s| s.index == i && s.mean.norm() > 0.05 && s.heading_rad.is_finite())
                .collect();
            if rows.len() < 4 * HARMONICS {
                continue;
            }
            let mut a = DMatrix::zeros(rows.len(), p);
            let mut y = DVector::zeros(rows.len());
            for (r, s) in rows.iter().enumerate() {
                let psi = s.mean.y.atan2(s.mean.x);
                let wt = s.mean.norm().sqrt();
                for (c, b) in basis(s.heading_rad).iter().enumerate() {
                    a[(r, c)] = wt * b;
                }
                y[r] = wt * wrap_rad(psi - s.heading_rad);
            }
            let ata = a.transpose() * &a;
            let aty = a.transpose() * y;
            if let Some(ch) = ata.cholesky() {
                let x = ch.solve(&aty);
                if x.iter().all(|v| v.is_finite()) {
                    *w = Some(x.iter().copied().collect());
                }
            }
        }
        Self { whiskers }
    }

    /// The error of whisker `i` at local flow angle `h`, radians.
    pub fn error(&self, i: usize, h: f64) -> f64 {
        match self.whiskers.get(i).and_then(|c| c.as_ref()) {
            Some(c) => basis(h).iter().zip(c).map(|(b, x)| b * x).sum(),
            None => 0.0,
        }
    }

    /// The largest slope `|e_i'(h)|` of whisker `i`'s error over the circle
    /// (rad per rad); the inverse in [`Turntable::apply`] needs it well
    /// under 1.
    pub fn max_slope(&self, i: usize) -> f64 {
        let Some(c) = self.whiskers.get(i).and_then(|c| c.as_ref()) else {
            return 0.0;
        };
        (0..720)
            .map(|n| {
                let h = n as f64 * std::f64::consts::TAU / 720.0;
                (1..=HARMONICS)
                    .map(|k| {
                        let (s, co) = (k as f64 * h).sin_cos();
                        k as f64 * (-c[2 * k - 1] * s + c[2 * k] * co)
                    })
                    .sum::<f64>()
                    .abs()
            })
            .fold(0.0, f64::max)
    }

    /// The local flow angle of whisker `i` that reads `psi`, radians.
    pub fn true_angle(&self, i: usize, psi: f64) -> f64 {
        if self.whiskers.get(i).is_none_or(|c| c.is_none()) {
            return psi;
        }
        let mut h = psi;
        for _ in 0..6 {
            h = psi - self.error(i, h);
        }
        h
    }

    /// Whisker `i`'s calibrated vector `b` turned by its correction, its
    /// magnitude kept (a zero vector stays zero).
    pub fn apply(&self, i: usize, b: Vector2<f64>) -> Vector2<f64> {
        let m = b.norm();
        if m > 0.0 {
            let psi = b.y.atan2(b.x);
            unit(self.true_angle(i, psi)) * m
        } else {
            b
        }
    }

    /// RMS of the error over the circle, deg, per whisker.
    pub fn rms_deg(&self) -> Vec<f64> {
        (0..self.whiskers.len())
            .map(|i| {
                let n = 360;
                let s: f64 = (0..n)
                    .map(|k| self.error(i, k as f64 * std::f64::consts::TAU / n as f64).powi(2))
                    .sum();
                (s / n as f64).sqrt().to_degrees()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_known_periodic_bias_and_undoes_it() {
        // A whisker that reads 4 deg sin(3 psi) + 2 deg cos(4 psi + 1) off, and
        // one that is true.
        let bias = |h: f64| 4f64.to_radians() * (3.0 * h).sin() + 2f64.to_radians() * (4.0 * h + 1.0).cos();
        let mut steps = vec![];
        for k in 0..72 {
            let h = wrap_rad(k as f64 * 5f64.to_radians());
            steps.push(Step {
                index: 0,
                heading_rad: h,
                mean: unit(h + bias(h)) * 0.8,
            });
            steps.push(Step {
                index: 1,
                heading_rad: h,
                mean: unit(h) * 1.0,
            });
        }
        let t = Turntable::fit(&steps, 3);
        assert!(t.whiskers[2].is_none());
        let rms = t.rms_deg();
        assert!((rms[0] - 3.16).abs() < 0.3, "{rms:?}");
        assert!(rms[1] < 1e-6, "{rms:?}");
        for k in 0..50 {
            let h = -3.0 + 0.12 * k as f64;
            let b = t.apply(0, unit(h + bias(h)) * 0.7);
            let got = b.y.atan2(b.x);
            assert!(
                wrap_rad(got - h).abs().to_degrees() < 0.01,
                "{h}: {}",
                wrap_rad(got - h).to_degrees()
            );
            assert!((b.norm() - 0.7).abs() < 1e-12);
        }
    }
}
