//! Where the solve starts: a grid of winds, at each the whiskers' offsets
//! and responses fitted in closed form (or a start calibration taken as
//! it is), the wind with the least residual kept.

use super::{model_reading, reading, Options, Sample, Start, WhiskerFit};
use crate::core::angle::unit;
use crate::core::estimator::forward::ForwardModel;
use nalgebra::{Matrix2, Vector2, Vector3};

/// The grid of starting winds and the whiskers to start from.
pub(super) fn start_point(
    fm: &ForwardModel,
    samples: &[Sample],
    start: &Start,
    opts: &Options,
) -> (Vector2<f64>, Vec<WhiskerFit>) {
    let n = fm.geometry().len();
    // Every 4th sample is plenty for a start.
    let sub: Vec<&Sample> = samples.iter().step_by(4).collect();
    // What a sample out of the grid costs does not hang on the wind.
    let means: Vec<(usize, Vector2<f64>)> = (0..n).map(|j| unexplained(&sub, j)).collect();
    let mut best = (f64::INFINITY, Vector2::zeros(), vec![WhiskerFit::nominal(); n]);
    let mut winds = vec![Vector2::zeros()];
    for speed in 1..=20 {
        for h in 0..24 {
            winds.push(unit((h as f64 * 15.0).to_radians()) * speed as f64);
        }
    }
    for w in winds {
        let (cost, fits) = match start {
            Start::Calibration(c) => (cost_with(fm, &sub, &means, &w, c, opts), c.clone()),
            _ => linear_fits(fm, &sub, &means, &w, start, opts),
        };
        if cost < best.0 {
            best = (cost, w, fits);
        }
    }
    let mut fits = best.2;
    for (j, f) in fits.iter_mut().enumerate() {
        if let Start::Offsets(o) = start {
            f.bz0 = o[j][2];
        }
    }
    (best.1, fits)
}

/// Whether a sample counts in the starting grid: every airflow up to
/// the range's top, slow ones too (leaving them out would favour a wind
/// that leaves out the samples it fits badly).
fn in_grid(r: &Vector2<f64>, opts: &Options) -> bool {
    r.norm() <= opts.max_airflow
}

/// Whisker `j`'s readings in `sub`: how many, and their mean (mT). A
/// sample a wind leaves out of the grid costs its squared distance from
/// the mean: it is explained by nothing. Otherwise a wind that pushes the
/// flight's hard samples past the range would look best (a 15 m/s wind
/// was taken for a 5 m/s one on a 199 s flight, and the solve then
/// refused it).
fn unexplained(sub: &[&Sample], j: usize) -> (usize, Vector2<f64>) {
    let raws: Vec<Vector2<f64>> = sub
        .iter()
        .filter_map(|s| s.raw[j].map(|r| Vector2::new(r[0], r[1])))
        .collect();
    let n = raws.len().max(1) as f64;
    (raws.len(), raws.iter().sum::<Vector2<f64>>() / n)
}

/// Mean squared residual of fixed whiskers in wind `w`, over every reading
/// in `sub`: one out of the grid counts as [`unexplained`] (`means`: each
/// whisker's).
fn cost_with(
    fm: &ForwardModel,
    sub: &[&Sample],
    means: &[(usize, Vector2<f64>)],
    w: &Vector2<f64>,
    fits: &[WhiskerFit],
    opts: &Options,
) -> f64 {
    let (mut c, mut k) = (0.0, 0usize);
    let all: usize = means.iter().map(|s| s.0).sum();
    for s in sub {
        let r = s.airflow(w);
        let inside = in_grid(&r, opts);
        for (j, f) in fits.iter().enumerate() {
            if let Some(raw) = s.raw[j] {
                if !inside {
                    c += (Vector2::new(raw[0], raw[1]) - means[j].1).norm_squared();
                    continue;
                }
                let pred = f.offset + f.response * reading(fm, j, &r, f.speed_scale, &f.heading);
                c += (Vector2::new(raw[0], raw[1]) - pred).norm_squared();
                k += 1;
            }
        }
    }
    // A wind that leaves most of the flight out of range is no answer.
    if k < sub.len() * fits.len() / 4 || all == 0 {
        return f64::INFINITY;
    }
    c / all as f64
}

/// Per whisker, `raw = o + A b` fitted linearly at wind `w` (with a start's
/// offsets held when given); the cost: each whisker's mean squared
/// residual, mT^2, summed, a sample out of the grid counted as
/// [`unexplained`] (`means`).
fn linear_fits(
    fm: &ForwardModel,
    sub: &[&Sample],
    means: &[(usize, Vector2<f64>)],
    w: &Vector2<f64>,
    start: &Start,
    opts: &Options,
) -> (f64, Vec<WhiskerFit>) {
    let n = fm.geometry().len();
    let mut fits = vec![WhiskerFit::nominal(); n];
    let mut total = 0.0;
    for (j, fit) in fits.iter_mut().enumerate() {
        let held = match start {
            Start::Offsets(o) => Some(Vector2::new(o[j][0], o[j][1])),
            _ => None,
        };
        // Normal equations of [bx by 1] -> raw (each raw axis alike).
        let mut m = nalgebra::Matrix3::<f64>::zeros();
        let mut rhs = nalgebra::Matrix3x2::<f64>::zeros();
        let mut k = 0usize;
        for s in sub {
            let Some(raw) = s.raw[j] else { continue };
            let r = s.airflow(w);
            if !in_grid(&r, opts) {
                continue;
            }
            let b = model_reading(fm, j, &r, 1.0);
            let mut y = Vector2::new(raw[0], raw[1]);
            if let Some(o) = held {
                y -= o;
            }
            let x = Vector3::new(b.x, b.y, 1.0);
            m += x * x.transpose();
            rhs += x * y.transpose();
            k += 1;
        }
        if k < 20 {
            return (f64::INFINITY, fits);
        }
        if held.is_some() {
            m[(2, 2)] += 1e12; // hold the constant at zero
        }
        let Some(inv) = m.try_inverse() else {
            return (f64::INFINITY, fits);
        };
        let coef = inv * rhs; // rows: bx, by, 1; columns: raw x, raw y
        let response = Matrix2::new(coef[(0, 0)], coef[(1, 0)], coef[(0, 1)], coef[(1, 1)]);
        let offset = held.unwrap_or(Vector2::new(coef[(2, 0)], coef[(2, 1)]));
        *fit = WhiskerFit {
            offset,
            response,
            ..WhiskerFit::nominal()
        };
        // Residual, a sample out of the grid counted as unexplained.
        let (all, mean) = means[j];
        let mut c = 0.0;
        for s in sub {
            let Some(raw) = s.raw[j] else { continue };
            let r = s.airflow(w);
            if !in_grid(&r, opts) {
                c += (Vector2::new(raw[0], raw[1]) - mean).norm_squared();
                continue;
            }
            let pred = offset + response * model_reading(fm, j, &r, 1.0);
            c += (Vector2::new(raw[0], raw[1]) - pred).norm_squared();
        }
        total += c / all as f64;
        if k < sub.len() / 4 {
            return (f64::INFINITY, fits);
        }
    }
    (total, fits)
}
