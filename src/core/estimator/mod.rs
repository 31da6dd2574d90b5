//! Flow-heading estimators, one file per method, behind [`Estimator`].
//!
//! Every estimator is fed the calibrated, averaged vector of each usable
//! whisker (a [`Reading`]) and, when known, flow 1's heading and speed
//! ([`Flow1`]), and returns an [`Estimate`] naming the whiskers it used.
//! Headings follow [`crate::core::angle`]: array frame, toward, degrees in
//! (-180, 180].
//!
//! - [`single`]: one flow; heading and speed from the least-shadowed whiskers.
//! - [`method1`]: the paper's Method 1, phi1 known (and v1 when known).
//! - [`method2`]: the paper's Method 2, blind, with its refinement step.
//! - [`fit`]: beyond the paper, `fit0` / `fit1` / `fit2`: nonlinear least
//!   squares on the physical [`forward`] model, with a covariance.
//! - [`track2`]: the two flows tracked over time: with flow 1 known it
//!   holds the wind; when flow 1 goes away it carries on from it.
//!
//! `auto` is method1 when flow 1 is known for the sample, else method2.

pub mod fit;
pub mod forward;
pub mod method1;
pub mod method2;
pub mod single;
pub mod track2;

use crate::core::geometry::{Geometry, WhiskerSet};
use crate::core::shadow::ShadowModel;
use crate::core::signal::SpeedLaw;
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

pub use fit::{Fit, FitKind, FitOptions, Uncertainty};
pub use forward::{ForwardModel, ModelParams, SpeedPoint, WakePoint};
pub use method1::Method1;
pub use method2::Method2;
pub use single::Single;
pub use track2::{Track2, TrackOptions};

/// One whisker's calibrated, averaged in-plane vector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// Index of the whisker in the geometry (config order).
    pub index: usize,
    /// Calibrated vector (1.0 = unshadowed at the calibration speed).
    pub b: Vector2<f64>,
    /// Calibrated z reading (1.0 at the calibration speed, about the
    /// deflection squared: see [`crate::core::calibration`]), when the whisker's
    /// Bz was calibrated.
    pub z: Option<f64>,
}

impl Reading {
    /// An in-plane reading without z.
    pub fn xy(index: usize, b: Vector2<f64>) -> Self {
        Self { index, b, z: None }
    }
}

/// What is known of flow 1 (the drone's own motion).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Flow1 {
    /// Heading in the array frame, radians.
    pub phi1_rad: f64,
    /// Speed, m/s, when known.
    pub v1_mps: Option<f64>,
}

/// Selectable methods.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// One flow, net heading.
    Single,
    /// The paper's Method 1.
    Method1,
    /// The paper's Method 2.
    Method2,
    /// Method 1 when flow 1 is known, else Method 2.
    #[default]
    Auto,
    /// Model fit, one flow.
    Fit0,
    /// Model fit, flow 1 known (phi1, and v1 when known).
    Fit1,
    /// Model fit, blind: one or two flows, flow 1 the weaker.
    Fit2,
    /// The two flows tracked over time: fit1 while flow 1 is known, then
    /// the wind held and flow 1 tracked ([`track2`]).
    Track2,
}

impl Method {
    /// The name used in configs and CSV output.
    pub fn name(&self) -> &'static str {
        match self {
            Method::Single => "single",
            Method::Method1 => "method1",
            Method::Method2 => "method2",
            Method::Auto => "auto",
            Method::Fit0 => "fit0",
            Method::Fit1 => "fit1",
            Method::Fit2 => "fit2",
            Method::Track2 => "track2",
        }
    }

    /// Every method, in the order the docs list them.
    pub const ALL: [Method; 8] = [
        Method::Auto,
        Method::Single,
        Method::Method1,
        Method::Method2,
        Method::Fit0,
        Method::Fit1,
        Method::Fit2,
        Method::Track2,
    ];

    /// Whether the method needs flow 1's heading.
    pub fn needs_phi1(&self) -> bool {
        matches!(self, Method::Method1 | Method::Fit1)
    }

    /// Parse a name as written in configs and on the command line.
    pub fn parse(s: &str) -> Option<Self> {
        Method::ALL.into_iter().find(|m| m.name() == s)
    }
}

/// The output of one estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// The method that produced it (never `Auto`).
    pub method: Method,
    /// Flow 1 heading, degrees (for `single`: the one flow).
    pub phi1_deg: Option<f64>,
    /// Flow 2 heading, degrees.
    pub phi2_deg: Option<f64>,
    /// Flow 1 speed, m/s.
    pub v1_mps: Option<f64>,
    /// Flow 2 speed, m/s.
    pub v2_mps: Option<f64>,
    /// The whiskers whose data went into the estimate.
    pub used: WhiskerSet,
    /// Covariance of the outputs (the `fit` methods; `None` for the others).
    pub uncertainty: Option<Uncertainty>,
}

/// Why no estimate could be made.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum EstimateError {
    /// Fewer than two usable whiskers.
    #[error("only {0} usable whisker(s): at least 2 are needed")]
    TooFewWhiskers(usize),
    /// The method needs phi1 and none is known.
    #[error("this method needs phi1 (flow 1's heading)")]
    NeedsPhi1,
    /// The method was configured to need v1 and none is known.
    #[error("amplitude = \"speed\" needs v1 (flow 1's speed)")]
    NeedsV1,
    /// The readings carry no usable signal (all zero, or nothing left after
    /// subtracting flow 1).
    #[error("no signal left to estimate a heading from")]
    NoSignal,
    /// A reading was not finite.
    #[error("a whisker reading is not finite")]
    NonFinite,
}

/// The array model every estimator reasons with.
#[derive(Debug, Clone, PartialEq)]
pub struct ArrayModel {
    /// Whisker positions.
    pub geometry: Geometry,
    /// The response model.
    pub shadow: ShadowModel,
    /// Calibrated magnitude to speed.
    pub speed_law: SpeedLaw,
    /// The physical wake model of the `fit` methods.
    pub wake: ModelParams,
    /// Settings of the `fit` methods.
    pub fit: FitOptions,
    /// The calibration's turntable heading correction (the `fit` methods
    /// apply it; the paper's methods do not).
    pub turntable: Option<crate::core::turntable::Turntable>,
}

/// Method 1, step 3: "remove whisker data where %occ = 0".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Step3 {
    /// Literal: drop whiskers that flow 1 leaves unshadowed; when that
    /// drops every whisker, keep them all.
    #[default]
    DropUnshadowed,
    /// Keep every whisker.
    KeepAll,
}

/// Amplitude of the predicted flow responses in Methods 1 and 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Amplitude {
    /// Method 1: `speed` when v1 is known, else `matched`. Method 2: `matched`.
    #[default]
    Auto,
    /// Literal: the paper's normalised units; readings divided by the array
    /// maximum and an unshadowed whisker expected to read 1.
    Unit,
    /// Calibrated units; flow 1's amplitude from v1 through the speed law
    /// (Method 1 only; Method 2, blind, treats it as `matched`).
    Speed,
    /// Amplitudes fitted to the data by least squares at the current
    /// headings (see [`ls_amplitudes`]).
    Matched,
}

/// How Method 2 decides which of its two flows is flow 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Labels {
    /// Literal: flow 1 is the flow seeded by the outlier whisker.
    #[default]
    Outlier,
    /// Flow 1 is the weaker flow (least-squares amplitudes of the two).
    Weaker,
}

/// Options of the paper's methods, where the paper is ambiguous.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MethodOptions {
    /// Method 1 step 3.
    pub step3: Step3,
    /// Amplitude of the predicted responses.
    pub amplitude: Amplitude,
    /// Method 2's labelling.
    pub labels: Labels,
    /// Method 2 refinement passes (the paper: 1).
    pub refine: u32,
}

impl Default for MethodOptions {
    fn default() -> Self {
        Self {
            step3: Step3::default(),
            amplitude: Amplitude::default(),
            labels: Labels::default(),
            refine: 1,
        }
    }
}

/// A flow-heading estimator.
pub trait Estimator: Send {
    /// The configured method (`Auto` for the dispatcher).
    fn method(&self) -> Method;
    /// Estimate from the usable whiskers' readings.
    fn estimate(&mut self, readings: &[Reading], flow1: Option<Flow1>) -> Result<Estimate, EstimateError>;
    /// The same, for readings whose window ends at `t_us` (microseconds):
    /// estimators with a memory over time ([`Track2`]) use it; the others
    /// ignore it.
    fn estimate_at(
        &mut self,
        t_us: u64,
        readings: &[Reading],
        flow1: Option<Flow1>,
    ) -> Result<Estimate, EstimateError> {
        let _ = t_us;
        self.estimate(readings, flow1)
    }
}

/// Method 1 when flow 1 is known, else Method 2.
#[derive(Debug, Clone)]
pub struct Auto {
    m1: Method1,
    m2: Method2,
}

impl Estimator for Auto {
    fn method(&self) -> Method {
        Method::Auto
    }
    fn estimate(&mut self, readings: &[Reading], flow1: Option<Flow1>) -> Result<Estimate, EstimateError> {
        match flow1 {
            Some(_) => self.m1.estimate(readings, flow1),
            None => self.m2.estimate(readings, None),
        }
    }
}

/// Build the estimator for a method.
pub fn build(method: Method, model: ArrayModel, options: MethodOptions) -> Box<dyn Estimator> {
    match method {
        Method::Single => Box::new(Single::new(model)),
        Method::Method1 => Box::new(Method1::new(model, options)),
        Method::Method2 => Box::new(Method2::new(model, options)),
        Method::Auto => Box::new(Auto {
            m1: Method1::new(model.clone(), options),
            m2: Method2::new(model, options),
        }),
        Method::Fit0 => Box::new(Fit::new(FitKind::Zero, model)),
        Method::Fit1 => Box::new(Fit::new(FitKind::One, model)),
        Method::Fit2 => Box::new(Fit::new(FitKind::Two, model)),
        Method::Track2 => Box::new(Track2::new(model)),
    }
}

/// Common input checks: at least two whiskers, all finite.
pub(crate) fn check(readings: &[Reading]) -> Result<(), EstimateError> {
    if readings.len() < 2 {
        return Err(EstimateError::TooFewWhiskers(readings.len()));
    }
    if readings.iter().any(|r| !(r.b.x.is_finite() && r.b.y.is_finite())) {
        return Err(EstimateError::NonFinite);
    }
    Ok(())
}

/// Least-squares amplitudes `(a1, a2)` of two flows at fixed headings under
/// the paper's additive model: minimise `sum |s*b_n - a1 r1_n u1 - a2 r2_n u2|^2`
/// with `r_n = 1 - k*occ_n`. `None` when the two are not separable.
pub fn ls_amplitudes(
    model: &ArrayModel,
    readings: &[Reading],
    scale: f64,
    phi1_rad: f64,
    phi2_rad: f64,
) -> Option<(f64, f64)> {
    let (u1, u2) = (
        crate::core::angle::unit(phi1_rad),
        crate::core::angle::unit(phi2_rad),
    );
    let (mut g11, mut g12, mut g22, mut r1, mut r2) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for r in readings {
        let a = model
            .shadow
            .ratio(model.shadow.occlusion(&model.geometry, r.index, phi1_rad));
        let b = model
            .shadow
            .ratio(model.shadow.occlusion(&model.geometry, r.index, phi2_rad));
        let v = r.b * scale;
        g11 += a * a;
        g22 += b * b;
        g12 += a * b * u1.dot(&u2);
        r1 += a * v.dot(&u1);
        r2 += b * v.dot(&u2);
    }
    let det = g11 * g22 - g12 * g12;
    if !(det.abs() > 1e-9 * (g11 * g22).max(1e-300)) {
        return None;
    }
    Some(((g22 * r1 - g12 * r2) / det, (g11 * r2 - g12 * r1) / det))
}

/// Least-squares amplitude of one flow at a fixed heading.
pub fn ls_amplitude(model: &ArrayModel, readings: &[Reading], scale: f64, phi_rad: f64) -> f64 {
    let u = crate::core::angle::unit(phi_rad);
    let (mut g, mut r) = (0.0, 0.0);
    for rd in readings {
        let a = model
            .shadow
            .ratio(model.shadow.occlusion(&model.geometry, rd.index, phi_rad));
        g += a * a;
        r += a * (rd.b * scale).dot(&u);
    }
    if g > 0.0 {
        r / g
    } else {
        0.0
    }
}

/// Heading in degrees of a summed vector, or `NoSignal` when it is ~zero.
pub(crate) fn heading_of(sum: &Vector2<f64>, scale: f64) -> Result<f64, EstimateError> {
    if !(sum.norm() > 1e-9 * scale.max(1e-300)) {
        return Err(EstimateError::NoSignal);
    }
    Ok(crate::core::angle::heading_deg(sum))
}

#[cfg(test)]
pub(crate) mod testutil {
    use super::*;

    /// Noise-free readings of the paper's model for flows `(deg, amplitude)`.
    pub fn model_readings(model: &ArrayModel, flows: &[(f64, f64)]) -> Vec<Reading> {
        let f: Vec<(f64, f64)> = flows.iter().map(|&(d, a)| (d.to_radians(), a)).collect();
        model
            .shadow
            .array_response(&model.geometry, &f)
            .into_iter()
            .enumerate()
            .map(|(index, b)| Reading::xy(index, b))
            .collect()
    }

    pub fn default_model() -> ArrayModel {
        ArrayModel {
            geometry: Geometry::default_2x2(),
            shadow: ShadowModel::default(),
            speed_law: SpeedLaw::default(),
            wake: ModelParams::default(),
            fit: FitOptions::default(),
            turntable: None,
        }
    }
}
