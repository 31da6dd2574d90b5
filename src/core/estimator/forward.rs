//! The physical forward model behind the `fit` estimators.
//!
//! The paper's `1 - k*occ` law adds *responses*. Air does not: where two
//! flows cross, their *velocities* add, and the whisker's drag is quadratic
//! in the local velocity. The forward model says what a calibrated, averaged
//! array reads for a set of flows `(heading, speed)`:
//!
//! 1. **Wakes, per flow.** Each flow is followed through the array upstream
//!    first. Behind a cylinder, at distance `a` along the flow and lateral
//!    offset `y`, the velocity deficit is a Gaussian,
//!    `D(a) * exp(-y^2 / (2 w(a)^2))` with `D(a) = deficit * (a / ref)^-decay`
//!    and `w(a) = width * d * (a / ref)^growth`, scaled by the upstream
//!    cylinder's own incident velocity (a shadowed cylinder casts a weaker
//!    wake). Deficits of several upstream cylinders add in quadrature and
//!    are capped at `max_deficit`. The drag on a cylinder integrates
//!    `velocity^2` over its frontal width (midpoint rule, [`STRIPS`] strips),
//!    so each whisker gets a velocity factor `F_n(phi)`, a function of the
//!    flow's heading and the geometry only.
//! 2. **Velocities add.** The local velocity at whisker n is
//!    `V_n = sum_f F_n(phi_f) v_f u(phi_f)`.
//! 3. **Drag against a spring**, through the calibration's speed law, and a
//!    Hall sensor that compresses at large deflections: with
//!    `d = (|V_n| / speed_mps)^e` (`e = 2`: quadratic drag), the calibrated
//!    reading is `b_n = g(|V_n|) V_n / |V_n|`, `g = d (1 - c d^2) / (1 - c)`
//!    (`c = compression`; the `1 - c` keeps the calibration speed at 1). The
//!    cubic term is the usual first-order model of a magnetic sensor's
//!    compression; `g` peaks at `d = 1/sqrt(3c)`, above which a reading no
//!    longer says the speed on its own.
//!
//! Below that peak the response is invertible, so readings map to
//! **velocity space**, `w_n = g^-1(|b_n|) b_n / |b_n|`, where the model is
//! linear in the speeds at fixed headings: `w_n = sum_f v_f F_n(phi_f)
//! u(phi_f)`. The estimators' coarse search works there; their final fit
//! is in reading space, where the compression is modelled exactly.
//!
//! ## Parameters
//! The model knows nothing of the simulator. `deficit`, `width`, `decay`
//! and `max_deficit` describe one cylinder's wake, whatever the array, and
//! are fitted ([`ModelParams::calibrate_from`]) to the bench measurements a
//! user makes anyway: the paper's occlusion runs (a pair rotated over
//! -30..30 deg) and spacing runs (a fully occluded pair at 30..50 mm), each
//! point a ratio `|B_down| / |B_up|` of mean calibrated magnitudes.
//! `compression` is fitted ([`ModelParams::calibrate_compression`]) to a
//! speed sweep: one whisker alone in the wind tunnel at 2..14 m/s, its mean
//! calibrated magnitude against the anemometer's speed. `growth`
//! (0.5, a wake spreading as `sqrt(a)`) and `ref_mm` (the paper's 35 mm) are
//! assumptions, not fitted: the bench runs hold too little to fix them.
//!
//! ## Tables
//! `F_n(phi)` is tabulated over the circle at [`TABLE_STEPS`] headings and
//! read back by cubic Hermite interpolation with central-difference slopes
//! (Catmull-Rom): C1-smooth, as Gauss-Newton needs, and a few flops per
//! look-up. The fits use the interpolant and its exact derivative, so a
//! response made by this model is recovered exactly.

use crate::core::angle::unit;
use crate::core::geometry::Geometry;
use crate::core::signal::SpeedLaw;
use nalgebra::{DMatrix, DVector, Vector2};
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// Strips across a cylinder's frontal width.
pub const STRIPS: usize = 8;
/// Headings in the wake-factor tables (0.5 deg apart).
pub const TABLE_STEPS: usize = 720;

/// One cylinder's wake: the calibratable parameters of the forward model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelParams {
    /// Centreline velocity deficit at `ref_mm` behind a cylinder (fitted).
    pub deficit: f64,
    /// Gaussian width of the wake at `ref_mm`, in diameters (fitted).
    pub width: f64,
    /// Decay exponent of the deficit with distance (fitted).
    pub decay: f64,
    /// Largest total deficit any strip sees (fitted).
    pub max_deficit: f64,
    /// Growth exponent of the wake width with distance (assumed: 0.5).
    pub growth: f64,
    /// Reference distance of the wake law, mm (assumed: the paper's 35 mm).
    pub ref_mm: f64,
    /// Compression of the sensor's response (fitted to a speed sweep).
    pub compression: f64,
}

/// One point of a speed sweep: a whisker alone at `speed_mps`, its mean
/// calibrated magnitude.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SpeedPoint {
    /// Flow speed (the anemometer's), m/s.
    pub speed_mps: f64,
    /// Mean calibrated magnitude.
    pub magnitude: f64,
}

/// The response curve `g(s)` and its derivative: see the module docs.
pub fn response_curve(law: &SpeedLaw, compression: f64, s: f64) -> (f64, f64) {
    if !(s > 0.0) {
        return (0.0, 0.0);
    }
    let e = law.exponent;
    let d = if e == 2.0 {
        let r = s / law.speed_mps;
        r * r
    } else {
        (s / law.speed_mps).powf(e)
    };
    let k = 1.0 / (1.0 - compression);
    let g = d * (1.0 - compression * d * d) * k;
    let dg = e * d / s * (1.0 - 3.0 * compression * d * d) * k;
    (g, dg)
}

impl Default for ModelParams {
    /// Fitted by `cargo run --release -- eval` (seed 1, 20 trials, its
    /// section 5): the speed sweep, then the occlusion runs at 35 and 30 mm
    /// and the spacing runs at 30..50 mm, all through the calibrated
    /// pipeline as a bench user would measure them.
    fn default() -> Self {
        Self {
            deficit: 0.742,
            width: 0.310,
            decay: 0.835,
            max_deficit: 0.950,
            growth: 0.5,
            ref_mm: 35.0,
            compression: 0.0201,
        }
    }
}

/// One bench measurement of shadowing: a pair at `spacing_mm`, the flow at
/// `angle_deg` to the line from the upstream to the downstream whisker, and
/// the measured ratio `|B_down| / |B_up|` of mean calibrated magnitudes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct WakePoint {
    /// Pair spacing, mm.
    pub spacing_mm: f64,
    /// Flow angle to the pair axis, deg (0 = fully behind).
    pub angle_deg: f64,
    /// Measured magnitude ratio.
    pub ratio: f64,
}

/// Why a wake fit failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WakeFitError {
    /// Fewer points than parameters, or points not finite.
    #[error("need at least 4 finite shadowing points, got {0}")]
    TooFewPoints(usize),
    /// The fit did not converge to finite values.
    #[error("the wake fit did not converge")]
    NoConvergence,
}

impl ModelParams {
    /// Check ranges (for configs).
    pub fn validate(&self) -> Result<(), String> {
        let ok = |v: f64, lo: f64, hi: f64| v.is_finite() && (lo..=hi).contains(&v);
        for (name, v, lo, hi) in [
            ("deficit", self.deficit, 0.0, 3.0),
            ("width", self.width, 0.01, 5.0),
            ("decay", self.decay, 0.0, 5.0),
            ("max_deficit", self.max_deficit, 0.0, 1.0),
            ("growth", self.growth, 0.0, 2.0),
            ("ref_mm", self.ref_mm, 1.0, 1000.0),
            ("compression", self.compression, 0.0, 0.3),
        ] {
            if !ok(v, lo, hi) {
                return Err(format!("[model] {name} must be in {lo}..={hi}, got {v}"));
            }
        }
        Ok(())
    }

    /// The model's ratio `|B_down| / |B_up|` for a pair at `speed_mps`.
    pub fn pair_ratio(
        &self,
        spacing_mm: f64,
        angle_deg: f64,
        diameter_mm: f64,
        law: &SpeedLaw,
        speed_mps: f64,
    ) -> f64 {
        let pos = [Vector2::zeros(), Vector2::new(spacing_mm, 0.0)];
        let mut f = [1.0; 2];
        wake_factors(&pos, diameter_mm, self, angle_deg.to_radians(), &mut f);
        let g = |s: f64| response_curve(law, self.compression, s).0;
        g(f[1] * speed_mps) / g(speed_mps)
    }

    /// Fit `compression` to a speed sweep (a grid, then golden-section).
    pub fn calibrate_compression(&self, points: &[SpeedPoint], law: &SpeedLaw) -> f64 {
        let cost = |c: f64| -> f64 {
            points
                .iter()
                .filter(|p| p.magnitude.is_finite() && p.speed_mps > 0.0)
                .map(|p| (response_curve(law, c, p.speed_mps).0 - p.magnitude).powi(2))
                .sum()
        };
        let (mut lo, mut hi) = (0.0f64, 0.2f64);
        let mut best = (f64::INFINITY, 0.0);
        for k in 0..=200 {
            let c = 0.001 * k as f64;
            let v = cost(c);
            if v < best.0 {
                best = (v, c);
            }
        }
        lo = lo.max(best.1 - 0.001);
        hi = hi.min(best.1 + 0.001);
        for _ in 0..60 {
            let (a, b) = (lo + 0.382 * (hi - lo), lo + 0.618 * (hi - lo));
            if cost(a) < cost(b) {
                hi = b;
            } else {
                lo = a;
            }
        }
        0.5 * (lo + hi)
    }

    /// Fit `deficit`, `width`, `decay` and `max_deficit` to shadowing
    /// measurements by Levenberg-Marquardt from a coarse grid; `growth` and
    /// `ref_mm` are kept from `self`.
    /// The points are taken at `speed_mps` (the paper's 6.5 m/s); keep
    /// `compression` fitted first, as the ratios depend on it.
    pub fn calibrate_from(
        &self,
        points: &[WakePoint],
        diameter_mm: f64,
        law: &SpeedLaw,
        speed_mps: f64,
    ) -> Result<ModelParams, WakeFitError> {
        let pts: Vec<WakePoint> = points
            .iter()
            .copied()
            .filter(|p| p.ratio.is_finite() && p.spacing_mm.is_finite() && p.angle_deg.is_finite())
            .collect();
        if pts.len() < 4 {
            return Err(WakeFitError::TooFewPoints(pts.len()));
        }
        let with = |x: &[f64]| ModelParams {
            deficit: x[0],
            width: x[1],
            decay: x[2],
            max_deficit: x[3],
            ..*self
        };
        let resid = |x: &[f64]| -> DVector<f64> {
            let p = with(x);
            DVector::from_iterator(
                pts.len(),
                pts.iter()
                    .map(|q| p.pair_ratio(q.spacing_mm, q.angle_deg, diameter_mm, law, speed_mps) - q.ratio),
            )
        };
        let clamp = |x: &mut [f64]| {
            x[0] = x[0].clamp(0.05, 3.0);
            x[1] = x[1].clamp(0.05, 3.0);
            x[2] = x[2].clamp(0.0, 4.0);
            x[3] = x[3].clamp(0.3, 1.0);
        };
        // Coarse grid on deficit and width; decay 1, cap 0.95 to start.
        let mut best = (f64::INFINITY, vec![0.8, 0.3, 1.0, 0.95]);
        for i in 0..12 {
            for j in 0..12 {
                let x = vec![0.3 + 0.07 * i as f64, 0.12 + 0.05 * j as f64, 1.0, 0.95];
                let r = resid(&x).norm_squared();
                if r < best.0 {
                    best = (r, x);
                }
            }
        }
        let (mut rss, mut x) = best;
        let mut lambda = 1e-3;
        for _ in 0..200 {
            let r = resid(&x);
            let mut j = DMatrix::zeros(pts.len(), 4);
            for k in 0..4 {
                let h = 1e-6 * x[k].abs().max(1e-3);
                let mut xp = x.clone();
                xp[k] += h;
                let mut xm = x.clone();
                xm[k] -= h;
                let d = (resid(&xp) - resid(&xm)) / (2.0 * h);
                j.set_column(k, &d);
            }
            let jtj = j.transpose() * &j;
            let g = j.transpose() * &r;
            let mut improved = false;
            for _ in 0..20 {
                let mut a = jtj.clone();
                for k in 0..4 {
                    a[(k, k)] += lambda * jtj[(k, k)].max(1e-12);
                }
                let Some(step) = a.lu().solve(&(-&g)) else {
                    lambda *= 10.0;
                    continue;
                };
                let mut xn: Vec<f64> = x.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
                clamp(&mut xn);
                let rn = resid(&xn).norm_squared();
                if rn < rss {
                    let done = rss - rn < 1e-14 * rss.max(1e-300);
                    (x, rss) = (xn, rn);
                    lambda = (lambda * 0.3).max(1e-12);
                    improved = !done;
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        let out = with(&x);
        if x.iter().all(|v| v.is_finite()) && rss.is_finite() {
            Ok(out)
        } else {
            Err(WakeFitError::NoConvergence)
        }
    }
}

/// Velocity factor of every whisker at `pos` for one flow toward `phi_rad`
/// (1 = no wake), into `out`. Upstream first; see the module docs.
pub fn wake_factors(pos: &[Vector2<f64>], diameter_mm: f64, p: &ModelParams, phi_rad: f64, out: &mut [f64]) {
    let u = unit(phi_rad);
    let n = pos.len();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| pos[a].dot(&u).total_cmp(&pos[b].dot(&u)));
    out.iter_mut().take(n).for_each(|f| *f = 1.0);
    for (k, &i) in order.iter().enumerate() {
        let mut mean_sq = 0.0;
        for s in 0..STRIPS {
            let eta = ((s as f64 + 0.5) / STRIPS as f64 - 0.5) * diameter_mm;
            let mut d2 = 0.0;
            for &j in &order[..k] {
                let rel = pos[i] - pos[j];
                let a = rel.dot(&u);
                if a <= 1e-9 {
                    continue;
                }
                let y = rel.y * u.x - rel.x * u.y + eta;
                let ar = a / p.ref_mm;
                let dc = p.deficit * ar.powf(-p.decay);
                let w = p.width * diameter_mm * ar.powf(p.growth);
                let def = out[j] * dc * (-(y * y) / (2.0 * w * w)).exp();
                d2 += def * def;
            }
            let fac = 1.0 - d2.sqrt().min(p.max_deficit);
            mean_sq += fac * fac;
        }
        out[i] = (mean_sq / STRIPS as f64).sqrt();
    }
}

/// The forward model of one array: geometry, wake parameters, speed law,
/// and the tabulated wake factors.
#[derive(Debug, Clone, PartialEq)]
pub struct ForwardModel {
    geometry: Geometry,
    wake: ModelParams,
    speed_law: SpeedLaw,
    /// `(F, dF/dphi)` at heading step k for whisker i: `table[k * n + i]`.
    table: Vec<[f64; 2]>,
}

impl ForwardModel {
    /// Build the model (tabulates the wake factors: a few milliseconds).
    pub fn new(geometry: Geometry, wake: ModelParams, speed_law: SpeedLaw) -> Self {
        let n = geometry.len();
        let d = geometry.diameter_mm();
        let pos = geometry.positions().to_vec();
        let mut table = vec![[1.0, 0.0]; TABLE_STEPS * n];
        let mut f = vec![1.0; n];
        for k in 0..TABLE_STEPS {
            let phi = k as f64 * TAU / TABLE_STEPS as f64;
            wake_factors(&pos, d, &wake, phi, &mut f);
            for i in 0..n {
                table[k * n + i][0] = f[i];
            }
        }
        // Derivatives by central differences of the table (Catmull-Rom).
        let h = TAU / TABLE_STEPS as f64;
        for k in 0..TABLE_STEPS {
            let (kp, km) = ((k + 1) % TABLE_STEPS, (k + TABLE_STEPS - 1) % TABLE_STEPS);
            for i in 0..n {
                table[k * n + i][1] = (table[kp * n + i][0] - table[km * n + i][0]) / (2.0 * h);
            }
        }
        Self {
            geometry,
            wake,
            speed_law,
            table,
        }
    }

    /// The geometry.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// The wake parameters.
    pub fn wake(&self) -> &ModelParams {
        &self.wake
    }

    /// The speed law.
    pub fn speed_law(&self) -> &SpeedLaw {
        &self.speed_law
    }

    /// Velocity factor of whisker `i` for a flow toward `phi_rad`, and its
    /// derivative with respect to the heading (per radian).
    #[inline]
    pub fn factor(&self, i: usize, phi_rad: f64) -> (f64, f64) {
        let n = self.geometry.len();
        let h = TAU / TABLE_STEPS as f64;
        let t = phi_rad.rem_euclid(TAU) / h;
        let k = (t as usize).min(TABLE_STEPS - 1);
        let s = t - k as f64;
        let k1 = if k + 1 == TABLE_STEPS { 0 } else { k + 1 };
        let [p0, m0] = self.table[k * n + i];
        let [p1, m1] = self.table[k1 * n + i];
        let (m0, m1) = (m0 * h, m1 * h);
        let s2 = s * s;
        let s3 = s2 * s;
        let v = (2.0 * s3 - 3.0 * s2 + 1.0) * p0
            + (s3 - 2.0 * s2 + s) * m0
            + (-2.0 * s3 + 3.0 * s2) * p1
            + (s3 - s2) * m1;
        let dv = (6.0 * s2 - 6.0 * s) * p0
            + (3.0 * s2 - 4.0 * s + 1.0) * m0
            + (-6.0 * s2 + 6.0 * s) * p1
            + (3.0 * s2 - 2.0 * s) * m1;
        (v, dv / h)
    }

    /// Local mean velocity at every whisker (m/s) under `flows`
    /// (`(heading_rad, speed_mps)` each).
    pub fn velocities(&self, flows: &[(f64, f64)]) -> Vec<Vector2<f64>> {
        (0..self.geometry.len())
            .map(|i| {
                flows
                    .iter()
                    .map(|&(phi, v)| unit(phi) * (v * self.factor(i, phi).0))
                    .sum()
            })
            .collect()
    }

    /// The response curve `g(s)` and `g'(s)` at speed `s`.
    #[inline]
    pub fn curve(&self, s: f64) -> (f64, f64) {
        response_curve(&self.speed_law, self.wake.compression, s)
    }

    /// The expected calibrated z reading at local speed `s`: the
    /// deflection squared, `((s / v_cal)^e)^2` with the speed law's
    /// exponent `e` (Bz changes with the square of the magnet's tilt; the
    /// tilt follows the drag). 1.0 at the calibration speed, and, unlike
    /// the in-plane response, it keeps rising past the response's peak.
    #[inline]
    pub fn z_of(&self, s: f64) -> f64 {
        if !(s > 0.0) {
            return 0.0;
        }
        let r = s / self.speed_law.speed_mps;
        let e = self.speed_law.exponent;
        let d = if e == 2.0 { r * r } else { r.powf(e) };
        d * d
    }

    /// The local speed whose z reading is `z`: the inverse of
    /// [`z_of`](Self::z_of) (0 for `z <= 0`).
    pub fn speed_of_z(&self, z: f64) -> f64 {
        if !(z > 0.0) {
            return 0.0;
        }
        self.speed_law.speed_mps * z.powf(0.5 / self.speed_law.exponent)
    }

    /// The speed at which the response peaks (infinite without compression).
    pub fn peak_speed(&self) -> f64 {
        let c = self.wake.compression;
        if c <= 0.0 {
            return f64::INFINITY;
        }
        self.speed_law.speed_mps * (1.0 / (3.0 * c)).sqrt().powf(1.0 / self.speed_law.exponent)
    }

    /// The speed at which the response falls back to zero past its peak
    /// (infinite without compression): past it the sensor reads the flow
    /// reversed, the edge of what the array can measure.
    pub fn zero_speed(&self) -> f64 {
        let c = self.wake.compression;
        if c <= 0.0 {
            return f64::INFINITY;
        }
        self.speed_law.speed_mps * (1.0 / c.sqrt()).powf(1.0 / self.speed_law.exponent)
    }

    /// The speed past the response's zero at which the in-plane reading,
    /// reversed there, has magnitude `m` (calibrated units): the slowest
    /// airflow that reads `m` once `m` is over the response's peak. Infinite
    /// without compression; the zero speed for `m` not positive.
    pub fn reversed_speed(&self, m: f64) -> f64 {
        let zero = self.zero_speed();
        if !zero.is_finite() || !(m > 0.0) {
            return zero;
        }
        // |g| grows without bound past the zero: bracket, then bisect.
        let (mut lo, mut hi) = (zero, 2.0 * zero);
        for _ in 0..60 {
            if self.curve(hi).0.abs() >= m {
                break;
            }
            lo = hi;
            hi *= 2.0;
        }
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if self.curve(mid).0.abs() >= m {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        hi
    }

    /// The fastest local flow at any whisker under `flows` (`(heading_rad,
    /// speed_mps)` each), m/s.
    pub fn max_local_speed(&self, flows: &[(f64, f64)]) -> f64 {
        self.velocities(flows)
            .iter()
            .map(|v| v.norm())
            .fold(0.0, f64::max)
    }

    /// The calibrated reading of a whisker in local velocity `v` (m/s).
    pub fn reading_of(&self, v: &Vector2<f64>) -> Vector2<f64> {
        let s = v.norm();
        if s < 1e-12 {
            return Vector2::zeros();
        }
        v * (self.curve(s).0 / s)
    }

    /// The speed whose response is `m`, on the rising branch (capped at the
    /// peak).
    pub fn speed_of(&self, m: f64) -> f64 {
        if !(m > 0.0) {
            return 0.0;
        }
        let start = self.speed_law.speed(m);
        if self.wake.compression <= 0.0 {
            return start;
        }
        let peak = self.peak_speed();
        if m >= self.curve(peak).0 {
            return peak;
        }
        let mut s = start.min(peak);
        for _ in 0..30 {
            let (g, dg) = self.curve(s);
            if !(dg > 1e-12) {
                break;
            }
            let next = (s - (g - m) / dg).clamp(0.0, peak);
            if (next - s).abs() < 1e-12 {
                s = next;
                break;
            }
            s = next;
        }
        s
    }

    /// The velocity (m/s) a calibrated reading stands for: the inverse of
    /// [`reading_of`](Self::reading_of) on the rising branch.
    pub fn velocity_of(&self, b: &Vector2<f64>) -> Vector2<f64> {
        let m = b.norm();
        if m < 1e-15 {
            return Vector2::zeros();
        }
        b * (self.speed_of(m) / m)
    }

    /// Expected calibrated readings of every whisker under `flows`.
    pub fn response(&self, flows: &[(f64, f64)]) -> Vec<Vector2<f64>> {
        self.velocities(flows)
            .iter()
            .map(|v| self.reading_of(v))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> ForwardModel {
        ForwardModel::new(
            Geometry::default_2x2(),
            ModelParams::default(),
            SpeedLaw::default(),
        )
    }

    #[test]
    fn reversed_speed_inverts_the_response_past_its_zero() {
        let mut wake = ModelParams {
            compression: 0.0201,
            ..Default::default()
        };
        let m = ForwardModel::new(Geometry::default_2x2(), wake, SpeedLaw::default());
        for s in [15.0, 16.4, 20.0, 40.0] {
            let g = m.curve(s).0;
            assert!(g < 0.0, "{s} {g}");
            assert!((m.reversed_speed(-g) - s).abs() < 1e-6, "{s}");
        }
        let twice = 2.0 * m.curve(m.peak_speed()).0;
        let s = m.reversed_speed(twice);
        assert!(s > m.zero_speed() && (16.0..17.0).contains(&s), "{s}");
        assert_eq!(m.reversed_speed(0.0), m.zero_speed());
        wake.compression = 0.0;
        let none = ForwardModel::new(Geometry::default_2x2(), wake, SpeedLaw::default());
        assert!(none.reversed_speed(3.0).is_infinite());
    }

    #[test]
    fn interpolation_matches_the_exact_factors() {
        let m = model();
        let pos = m.geometry().positions().to_vec();
        let mut f = vec![0.0; 4];
        let mut worst: f64 = 0.0;
        for k in 0..997 {
            let phi = -3.2 + k as f64 * 0.0064;
            wake_factors(&pos, 15.0, m.wake(), phi, &mut f);
            for (i, fi) in f.iter().enumerate() {
                worst = worst.max((m.factor(i, phi).0 - fi).abs());
            }
        }
        assert!(worst < 2e-3, "{worst}");
        // The derivative agrees with a difference of the interpolant.
        for phi in [0.1, 0.3, -2.0] {
            let (a, b) = (m.factor(1, phi - 1e-6).0, m.factor(1, phi + 1e-6).0);
            assert!(((b - a) / 2e-6 - m.factor(1, phi).1).abs() < 1e-4);
        }
    }

    #[test]
    fn shadowing_and_speed_law() {
        let m = model();
        // Toward +x: 2 trails 1, 4 trails 3.
        assert!((m.factor(0, 0.0).0 - 1.0).abs() < 1e-12);
        assert!(m.factor(1, 0.0).0 < 0.6);
        // One unshadowed whisker at the calibration speed reads 1.
        let r = m.response(&[(std::f64::consts::PI, 5.5)]);
        assert!((r[1].norm() - 1.0).abs() < 1e-9, "{r:?}");
        let v = m.velocity_of(&r[1]);
        assert!((v - Vector2::new(-5.5, 0.0)).norm() < 1e-9);
        // Weaker shadowing with spacing.
        let p = ModelParams::default();
        let law = SpeedLaw::default();
        assert!(p.pair_ratio(30.0, 0.0, 15.0, &law, 6.5) < p.pair_ratio(50.0, 0.0, 15.0, &law, 6.5));
        assert!((p.pair_ratio(35.0, 40.0, 15.0, &law, 6.5) - 1.0).abs() < 1e-3);
        // Compression: the response peaks, and speed_of inverts below it.
        let c = ForwardModel::new(
            Geometry::default_2x2(),
            ModelParams {
                compression: 0.02,
                ..p
            },
            law,
        );
        assert!((c.curve(5.5).0 - 1.0).abs() < 1e-12);
        let peak = c.peak_speed();
        assert!(c.curve(peak * 1.1).0 < c.curve(peak).0 && c.curve(peak * 0.9).0 < c.curve(peak).0);
        let zero = c.zero_speed();
        assert!(zero > peak && c.curve(zero).0.abs() < 1e-9, "{zero}");
        assert!(c.curve(zero * 0.99).0 > 0.0 && c.curve(zero * 1.01).0 < 0.0);
        let flat = ModelParams {
            compression: 0.0,
            ..p
        };
        assert!(ForwardModel::new(Geometry::default_2x2(), flat, law)
            .zero_speed()
            .is_infinite());
        // The unshadowed whisker is the fastest.
        assert!((c.max_local_speed(&[(0.0, 9.0)]) - 9.0).abs() < 1e-9);
        for s in [1.0, 5.5, 9.0, 11.0] {
            assert!((c.speed_of(c.curve(s).0) - s).abs() < 1e-9, "{s}");
        }
        let sweep: Vec<SpeedPoint> = (2..14)
            .map(|s| SpeedPoint {
                speed_mps: s as f64,
                magnitude: response_curve(&law, 0.02, s as f64).0,
            })
            .collect();
        assert!((p.calibrate_compression(&sweep, &law) - 0.02).abs() < 1e-6);
    }

    #[test]
    fn calibration_recovers_known_parameters() {
        let truth = ModelParams {
            deficit: 0.7,
            width: 0.35,
            decay: 0.8,
            max_deficit: 0.9,
            ..Default::default()
        };
        let mut pts = vec![];
        for s in [30.0, 35.0] {
            for k in -6..=6 {
                let a = 5.0 * k as f64;
                pts.push(WakePoint {
                    spacing_mm: s,
                    angle_deg: a,
                    ratio: truth.pair_ratio(s, a, 15.0, &SpeedLaw::default(), 6.5),
                });
            }
        }
        for s in [40.0, 45.0, 50.0] {
            pts.push(WakePoint {
                spacing_mm: s,
                angle_deg: 0.0,
                ratio: truth.pair_ratio(s, 0.0, 15.0, &SpeedLaw::default(), 6.5),
            });
        }
        let law = SpeedLaw::default();
        let fit = ModelParams::default()
            .calibrate_from(&pts, 15.0, &law, 6.5)
            .unwrap();
        for (a, b) in [
            (fit.deficit, truth.deficit),
            (fit.width, truth.width),
            (fit.decay, truth.decay),
        ] {
            assert!((a - b).abs() < 1e-3, "{fit:?}");
        }
        assert!(ModelParams::default()
            .calibrate_from(&pts[..2], 15.0, &law, 6.5)
            .is_err());
    }
}
