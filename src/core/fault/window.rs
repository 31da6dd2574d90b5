//! One whisker's window of residuals, and the explanations fitted to it
//! by weighted least squares ([`super`]'s step 3).
//!
//! With `b` the predicted reading, `Rb` it turned by 90 deg and `o` an
//! offset, the residual `e = b_meas - b_pred` is explained as
//! - *conformal*: `e = a b + c Rb` (`b_meas = z b_pred`, `z = 1 + a + i c`:
//!   a gain `|z|` and a turn `arg z`);
//! - *offset*: `e = o`;
//! - *both*: `e = a b + c Rb + o`, to tell the two apart: while the
//!   flow's heading and speed hold still, `b` is the same in every sample
//!   and the two explain the same; only the flow's changes in the window
//!   separate them.
//!
//! Each sample is weighted by the inverse of its residual's covariance
//! (the whisker's own noise and what the other whiskers' fit leaves
//! uncertain in its prediction).

use nalgebra::{Matrix2, Matrix2x4, Matrix4, Vector2, Vector4};
use std::collections::VecDeque;

/// One judged residual.
#[derive(Debug, Clone, Copy)]
pub(super) struct Sample {
    pub t_us: u64,
    pub b_pred: Vector2<f64>,
    /// The residual, its learned healthy part taken off.
    pub e: Vector2<f64>,
    /// The inverse of the residual's covariance.
    pub w: Matrix2<f64>,
}

/// What each explanation explains of a window: the chi-square it takes
/// off (`dchi2`), and its parameters.
#[derive(Debug, Clone, Copy)]
pub(super) struct Explained {
    /// Samples and their span, us.
    pub n: usize,
    pub span_us: u64,
    /// `z` as (re, im), and its `dchi2`.
    pub conformal: (Vector2<f64>, f64),
    /// `o`, and its `dchi2`.
    pub offset: (Vector2<f64>, f64),
    /// The `dchi2` of both together.
    pub both: f64,
}

/// `r^T N^-1 r` and `N^-1 r` (none when `N` is singular).
fn solve2(n: Matrix2<f64>, r: Vector2<f64>) -> Option<(Vector2<f64>, f64)> {
    let x = n.cholesky()?.solve(&r);
    Some((x, r.dot(&x)))
}

impl Explained {
    /// Fit the three explanations to `samples`.
    pub fn of(samples: &VecDeque<Sample>) -> Self {
        let mut n4 = Matrix4::zeros();
        let mut r4 = Vector4::zeros();
        for q in samples {
            let b = q.b_pred;
            let a = Matrix2x4::new(b.x, -b.y, 1.0, 0.0, b.y, b.x, 0.0, 1.0);
            let aw = a.transpose() * q.w;
            n4 += aw * a;
            r4 += aw * q.e;
        }
        let span_us = match (samples.front(), samples.back()) {
            (Some(a), Some(b)) => b.t_us.saturating_sub(a.t_us),
            _ => 0,
        };
        let nc: Matrix2<f64> = n4.fixed_view::<2, 2>(0, 0).into_owned();
        let no: Matrix2<f64> = n4.fixed_view::<2, 2>(2, 2).into_owned();
        let (zc, dz) = solve2(nc, r4.fixed_rows::<2>(0).into_owned()).unwrap_or_default();
        let (o, dc) = solve2(no, r4.fixed_rows::<2>(2).into_owned()).unwrap_or_default();
        // Both: nearly singular when the flow held still; a ridge far below
        // any sample's weight keeps the solve sane, and then both explain
        // what the better one alone does.
        let ridge = 1e-9 * (0..4).map(|k| n4[(k, k)]).fold(0.0, f64::max);
        let both = (n4 + Matrix4::identity() * ridge)
            .cholesky()
            .map(|c| r4.dot(&c.solve(&r4)))
            .unwrap_or(0.0)
            .max(dz)
            .max(dc);
        Self {
            n: samples.len(),
            span_us,
            conformal: (Vector2::new(1.0 + zc.x, zc.y), dz),
            offset: (o, dc),
            both,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn window(f: impl Fn(Vector2<f64>) -> Vector2<f64>, turning: bool) -> Explained {
        let q: VecDeque<Sample> = (0..50)
            .map(|k| {
                let phi = if turning { k as f64 * 0.05 } else { 0.3 };
                let b = Vector2::new(phi.cos(), phi.sin());
                Sample {
                    t_us: k * 100_000,
                    b_pred: b,
                    e: f(b) - b,
                    w: Matrix2::identity() * 100.0,
                }
            })
            .collect();
        Explained::of(&q)
    }

    #[test]
    fn a_gain_and_an_offset_are_told_apart_only_when_the_flow_turns() {
        let gain = |b: Vector2<f64>| b * 0.8;
        let offset = |b: Vector2<f64>| b + Vector2::new(0.05, 0.0);
        let g = window(gain, true);
        assert!((g.conformal.0 - Vector2::new(0.8, 0.0)).norm() < 1e-9);
        assert!(g.both - g.conformal.1 < 1e-6 && g.both - g.offset.1 > 10.0);
        let o = window(offset, true);
        assert!((o.offset.0 - Vector2::new(0.05, 0.0)).norm() < 1e-9);
        assert!(o.both - o.offset.1 < 1e-6 && o.both - o.conformal.1 > 1.0);
        for still in [window(gain, false), window(offset, false)] {
            assert!((still.conformal.1 - still.offset.1).abs() < 1e-6);
            assert!(still.both - still.offset.1 < 1e-3, "{still:?}");
        }
    }
}
