//! Per-whisker calibration: raw Hall readings (mT) to calibrated whisker units.
//!
//! ## File format (TOML)
//! ```toml
//! speed_mps = 5.5            # flow speed of the directional readings
//! [[whisker]]
//! id = 1
//! zero    = [bx, by, bz]     # mean raw reading (mT) with no flow
//! plus_x  = [bx, by, bz]     # flow moving toward +x at speed_mps
//! minus_x = [bx, by, bz]
//! plus_y  = [bx, by, bz]
//! minus_y = [bx, by, bz]
//! ```
//! Comment lines (`# ...`) are allowed. A **zero-only** whisker (`id` and
//! `zero` alone, written by `flowshadow calibrate --zero`,
//! `src/sensor/zero.rs`) parses but does not derive ([`CalibrationError::ZeroOnly`]).
//!
//! ## What is derived
//! The offset is the `zero` reading's (bx, by). With `r_d = reading_d - zero`,
//! the raw response to a unit flow along +x is taken as `c_x = (r_px - r_mx)/2`
//! and along +y as `c_y = (r_py - r_my)/2` (the least-squares fit of a linear
//! map to the four directional points). The 2x2 matrix is `M = [c_x c_y]^-1`,
//! so a calibrated reading is `b = M (raw_xy - offset)`: 1.0 along the flow
//! for an unshadowed whisker at `speed_mps`. `M` absorbs axis misalignment,
//! gain and cross-talk between the Hall axes.
//!
//! ## Bz: the tilt's size
//! As the magnet tilts, the field's z part changes by about the square of
//! the tilt, whichever way it tilts. With `dz_d = bz_d - bz_zero` for the
//! four directions, the z gain is their mean, and a calibrated z reading is
//! `z = (bz - bz_zero) / gain`: 1.0 at the calibration speed, growing as
//! the deflection squared. It is kept only when the four agree (each of
//! the same sign, within a factor 2 of their mean) and the mean moved by at
//! least [`MIN_Z_MT`]; otherwise the whisker has no z reading and the fits
//! use (bx, by) alone. No error: a magnet set far off the die's axis may
//! barely move Bz.
//!
//! ## Checks (each error names the whisker)
//! - every bx and by finite (a z that is not, from a Bz at full scale
//!   during a step, leaves the whisker (bx, by) only), `speed_mps` positive;
//! - each direction moved the reading by more than [`MIN_RESPONSE_MT`];
//! - opposite directions oppose: `|r_p + r_m| <= 0.5 * (|r_p| + |r_m|)`;
//! - the x and y responses are not near-parallel: `|sin(angle)| >= 0.2`;
//! - the responses and the matrix are finite (readings near `f64::MAX`
//!   overflow).

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use crate::core::geometry::Geometry;
use crate::core::turntable::{Turntable, HARMONICS};

/// Smallest raw response (mT) a directional reading must show: about 4 LSB
/// of the TLE493D's full range.
pub const MIN_RESPONSE_MT: f64 = 0.5;

/// Smallest mean Bz change (mT) at the calibration speed for a whisker's z
/// reading to be used: 5 times the TLE493D's noise of about 0.1 mT.
pub const MIN_Z_MT: f64 = 0.5;

/// The range of a whisker's `speed_scale` the file accepts: a spring or
/// a drag a third softer or stiffer is a broken whisker, not a calibration.
pub const MIN_SPEED_SCALE: f64 = 0.5;
/// See [`MIN_SPEED_SCALE`].
pub const MAX_SPEED_SCALE: f64 = 2.0;

/// The nominal response `g(d) = d (1 - c d^2) / (1 - c)` in the deflection
/// `d = (s / s0)^e` (the forward model's, without the speed).
fn shape(d: f64, c: f64) -> f64 {
    d * (1.0 - c * d * d) / (1.0 - c)
}

/// Map a calibrated magnitude `m` of a whisker whose speed law is scaled by
/// `k` onto the nominal law of exponent `e` and compression `c`: the
/// magnitude the nominal whisker would read at the same speed. The scaled
/// whisker reads `m = G(k^e d) / G(k^e)` at deflection `d`, a nominal one
/// `G(d)`, with `G(d) = d (1 - c d^2)`; so `m` is inverted for `d` (Newton,
/// below the compression's peak) and mapped forward. `k = 1` or `c = 0`
/// is the identity; a magnitude beyond the scaled whisker's peak maps to
/// the nominal law's value at that peak's deflection.
pub fn remap_magnitude(m: f64, k: f64, e: f64, c: f64) -> f64 {
    if k == 1.0 || c == 0.0 || !(m > 0.0) || !m.is_finite() {
        return m;
    }
    // The scaled whisker's own compression, in d: c_k = c k^(2e).
    let ck = c * k.powf(2.0 * e);
    if !(ck < 1.0 / 3.0) {
        return m;
    }
    let peak_d = (1.0 / (3.0 * ck)).sqrt();
    let target = m * (1.0 - ck);
    let mut d = target;
    for _ in 0..30 {
        let f = d * (1.0 - ck * d * d) - target;
        let df = 1.0 - 3.0 * ck * d * d;
        if df <= 1e-9 {
            d = peak_d;
            break;
        }
        let step = f / df;
        d = (d - step).clamp(0.0, peak_d);
        if step.abs() < 1e-13 * d.max(1e-9) {
            break;
        }
    }
    if !(d.is_finite()) || d > peak_d {
        d = peak_d;
    }
    shape(d, c)
}

/// One whisker's readings, as stored in the calibration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WhiskerReadings {
    /// Whisker id.
    pub id: u32,
    /// Mean raw reading with no flow, mT.
    pub zero: [f64; 3],
    /// Flow toward +x at `speed_mps` (absent in a zero-only file, made by
    /// `flowshadow calibrate --zero`: the ground start of `calibrate
    /// --from-flight`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plus_x: Option<[f64; 3]>,
    /// Flow toward -x.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub minus_x: Option<[f64; 3]>,
    /// Flow toward +y.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plus_y: Option<[f64; 3]>,
    /// Flow toward -y.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub minus_y: Option<[f64; 3]>,
    /// The speed law's scale (optional, default 1; `calibrate
    /// --from-flight` fits it): the whisker responds to a speed `s` as the
    /// nominal whisker does to `speed_scale * s`, normalised to 1.0 at
    /// `speed_mps` by the readings above. See [`WhiskerCal::speed_scale`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_scale: Option<f64>,
    /// The turntable heading correction (optional, `flowshadow calibrate
    /// --turntable N`): Fourier coefficients `[c0, a1, b1, ..., a4, b4]`,
    /// radians; see [`crate::core::turntable`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub turntable: Option<Vec<f64>>,
}

/// The calibration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    /// Flow speed of the directional readings, m/s.
    pub speed_mps: f64,
    /// One entry per whisker.
    pub whisker: Vec<WhiskerReadings>,
}

/// One whisker's derived calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WhiskerCal {
    /// Whisker id.
    pub id: u32,
    /// Raw (bx, by) offset, mT.
    pub offset: Vector2<f64>,
    /// Maps `raw_xy - offset` to calibrated units.
    pub matrix: Matrix2<f64>,
    /// The z reading's calibration, when Bz responds (see the module docs).
    pub z: Option<ZCal>,
    /// The speed law's scale `k` (1 for a bench calibration): calibrated
    /// magnitudes follow `G_k(s) = g(k s) / g(k s0)` instead of the nominal
    /// `g(s)` (see [`crate::core::estimator::forward`]). For quadratic drag
    /// `k` is indistinguishable from a gain at small deflections, which the
    /// matrix already holds; it shows in the sensor's compression at high
    /// speed. [`Front`](crate::core::pipeline::Front) maps each magnitude
    /// back onto the nominal law ([`remap_magnitude`]), so the estimators
    /// see one law for every whisker.
    pub speed_scale: f64,
}

/// A whisker's Bz calibration: `z = (bz - offset_mt) / gain_mt`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ZCal {
    /// Bz with no flow, mT.
    pub offset_mt: f64,
    /// Mean Bz change at the calibration speed, mT (either sign).
    pub gain_mt: f64,
}

impl WhiskerCal {
    /// Calibrated in-plane reading from a raw (bx, by, bz) in mT.
    pub fn apply(&self, raw: &[f64; 3]) -> Vector2<f64> {
        self.matrix * (Vector2::new(raw[0], raw[1]) - self.offset)
    }

    /// Calibrated z reading (1.0 at the calibration speed, about the
    /// deflection squared) from a raw reading, when Bz was calibrated.
    pub fn apply_z(&self, raw: &[f64; 3]) -> Option<f64> {
        self.z.map(|z| (raw[2] - z.offset_mt) / z.gain_mt)
    }
}

/// The Bz calibration of one whisker's readings, when the four directions
/// agree (see the module docs).
fn derive_z(r: &WhiskerReadings) -> Option<ZCal> {
    let dirs = [r.plus_x?, r.minus_x?, r.plus_y?, r.minus_y?];
    let d = dirs.map(|v| v[2] - r.zero[2]);
    let mean = d.iter().sum::<f64>() / 4.0;
    let agree = d.iter().all(|x| x / mean >= 0.5 && x / mean <= 2.0);
    (mean.abs() >= MIN_Z_MT && agree).then_some(ZCal {
        offset_mt: r.zero[2],
        gain_mt: mean,
    })
}

/// A calibration for a whole array, in the geometry's whisker order.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// Calibration flow speed, m/s.
    pub speed_mps: f64,
    /// Per whisker, in geometry order.
    pub whiskers: Vec<WhiskerCal>,
    /// The turntable heading correction, when the file has one.
    pub turntable: Option<Turntable>,
}

/// Why a calibration is refused.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// The file could not be read.
    #[error("{path}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not valid calibration TOML.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// What the parser said.
        message: String,
    },
    /// `speed_mps` is not positive and finite.
    #[error("speed_mps must be positive and finite, got {0}")]
    Speed(f64),
    /// A value is NaN or infinite.
    #[error("whisker {0}: a reading is not finite")]
    NonFinite(u32),
    /// The turntable correction is malformed.
    #[error("whisker {id}: turntable: {message}")]
    Turntable {
        /// Whisker id.
        id: u32,
        /// What is wrong.
        message: String,
    },
    /// A direction did not move the reading.
    #[error("whisker {id}: the {direction} reading differs from zero by only {moved_mt:.3} mT (need {MIN_RESPONSE_MT} mT): no response")]
    NoResponse {
        /// Whisker id.
        id: u32,
        /// `plus_x`, ...
        direction: &'static str,
        /// How far it moved.
        moved_mt: f64,
    },
    /// Opposite directions do not oppose.
    #[error("whisker {id}: the plus_{axis} and minus_{axis} readings do not point opposite ways: inconsistent calibration")]
    Inconsistent {
        /// Whisker id.
        id: u32,
        /// `x` or `y`.
        axis: char,
    },
    /// The x and y responses are (nearly) parallel.
    #[error("whisker {id}: the x and y responses are {angle_deg:.1} deg apart: singular calibration")]
    Singular {
        /// Whisker id.
        id: u32,
        /// Angle between them.
        angle_deg: f64,
    },
    /// The readings are finite but so large that the derived response or
    /// matrix is not (e.g. `plus_x - minus_x` overflows).
    #[error("whisker {0}: the readings are too large to calibrate (the derived response is not finite)")]
    TooLarge(u32),
    /// A whisker with only its zero reading.
    #[error("whisker {0} has only a zero reading (a `calibrate --zero` file): calibrate it in flight (`calibrate --from-flight --start` this file) or on the bench (`calibrate`)")]
    ZeroOnly(u32),
    /// A whisker's speed scale out of range.
    #[error("whisker {0}: speed_scale {1} is outside {MIN_SPEED_SCALE}..{MAX_SPEED_SCALE}")]
    SpeedScale(u32, f64),
    /// Two entries for one whisker.
    #[error("whisker {0} is calibrated twice")]
    Duplicate(u32),
    /// A whisker of the geometry has no entry.
    #[error("whisker {0} of the array has no calibration")]
    Missing(u32),
    /// An entry for a whisker the geometry does not have.
    #[error("whisker {0} is calibrated but not in the array config")]
    Unknown(u32),
}

fn xy(v: &[f64; 3]) -> Vector2<f64> {
    Vector2::new(v[0], v[1])
}

/// Derive one whisker's calibration from its readings.
pub fn derive(r: &WhiskerReadings) -> Result<WhiskerCal, CalibrationError> {
    let (Some(plus_x), Some(minus_x), Some(plus_y), Some(minus_y)) =
        (r.plus_x, r.minus_x, r.plus_y, r.minus_y)
    else {
        return Err(CalibrationError::ZeroOnly(r.id));
    };
    let speed_scale = r.speed_scale.unwrap_or(1.0);
    if !(speed_scale.is_finite() && (MIN_SPEED_SCALE..=MAX_SPEED_SCALE).contains(&speed_scale)) {
        return Err(CalibrationError::SpeedScale(r.id, speed_scale));
    }
    let all = [r.zero, plus_x, minus_x, plus_y, minus_y];
    // A z that is not finite (none, or at full scale in a step) leaves
    // the whisker (bx, by) only: `derive_z` refuses it.
    if all.iter().any(|v| !(v[0].is_finite() && v[1].is_finite())) {
        return Err(CalibrationError::NonFinite(r.id));
    }
    let zero = xy(&r.zero);
    let d = |v: &[f64; 3]| xy(v) - zero;
    let (px, mx, py, my) = (d(&plus_x), d(&minus_x), d(&plus_y), d(&minus_y));
    for (name, v) in [("plus_x", px), ("minus_x", mx), ("plus_y", py), ("minus_y", my)] {
        if v.norm() < MIN_RESPONSE_MT {
            return Err(CalibrationError::NoResponse {
                id: r.id,
                direction: name,
                moved_mt: v.norm(),
            });
        }
    }
    for (axis, p, m) in [('x', px, mx), ('y', py, my)] {
        if (p + m).norm() > 0.5 * (p.norm() + m.norm()) {
            return Err(CalibrationError::Inconsistent { id: r.id, axis });
        }
    }
    let cx = (px - mx) / 2.0;
    let cy = (py - my) / 2.0;
    // Finite readings near f64::MAX overflow here: refused, not a NaN matrix.
    if !(cx.iter().chain(cy.iter()).all(|v| v.is_finite()) && cx.norm().is_finite() && cy.norm().is_finite())
    {
        return Err(CalibrationError::TooLarge(r.id));
    }
    // Of the unit vectors, so that huge (finite) responses do not overflow.
    let (ux, uy) = (cx / cx.norm(), cy / cy.norm());
    let sin = ux.x * uy.y - ux.y * uy.x;
    if sin.abs() < 0.2 {
        let angle_deg = sin.asin().to_degrees().abs();
        return Err(CalibrationError::Singular { id: r.id, angle_deg });
    }
    let a = Matrix2::from_columns(&[cx, cy]);
    let matrix = a.try_inverse().ok_or(CalibrationError::Singular {
        id: r.id,
        angle_deg: 0.0,
    })?;
    if !matrix.iter().all(|v| v.is_finite()) {
        return Err(CalibrationError::TooLarge(r.id));
    }
    Ok(WhiskerCal {
        id: r.id,
        offset: zero,
        matrix,
        z: derive_z(r),
        speed_scale,
    })
}

impl Calibration {
    /// Derive the calibration of every whisker of `geometry`.
    pub fn from_file(file: &CalibrationFile, geometry: &Geometry) -> Result<Self, CalibrationError> {
        if !(file.speed_mps.is_finite() && file.speed_mps > 0.0) {
            return Err(CalibrationError::Speed(file.speed_mps));
        }
        let mut slots: Vec<Option<WhiskerCal>> = vec![None; geometry.len()];
        let mut turntable = Turntable::identity(geometry.len());
        for r in &file.whisker {
            let i = geometry.index_of(r.id).ok_or(CalibrationError::Unknown(r.id))?;
            if slots[i].is_some() {
                return Err(CalibrationError::Duplicate(r.id));
            }
            slots[i] = Some(derive(r)?);
            if let Some(c) = &r.turntable {
                if c.len() != 2 * HARMONICS + 1 {
                    return Err(CalibrationError::Turntable {
                        id: r.id,
                        message: format!("{} coefficients, need {}", c.len(), 2 * HARMONICS + 1),
                    });
                }
                if c.iter().any(|x| !x.is_finite() || x.abs() > 1.0) {
                    return Err(CalibrationError::Turntable {
                        id: r.id,
                        message: "a coefficient is not finite or over 1 rad".into(),
                    });
                }
                turntable.whiskers[i] = Some(c.clone());
                let slope = turntable.max_slope(i);
                if slope > 0.5 {
                    return Err(CalibrationError::Turntable {
                        id: r.id,
                        message: format!(
                            "the heading error changes by up to {slope:.2} rad per rad (at most 0.5): not a whisker's bias"
                        ),
                    });
                }
            }
        }
        let turntable = turntable
            .whiskers
            .iter()
            .any(|w| w.is_some())
            .then_some(turntable);
        let whiskers = slots
            .into_iter()
            .enumerate()
            .map(|(i, s)| s.ok_or(CalibrationError::Missing(geometry.id(i))))
            .collect::<Result<_, _>>()?;
        Ok(Self {
            speed_mps: file.speed_mps,
            whiskers,
            turntable,
        })
    }

    /// A line saying which whiskers have a z (Bz) reading, for logs.
    pub fn z_summary(&self) -> String {
        let (with, without): (Vec<&WhiskerCal>, Vec<&WhiskerCal>) =
            self.whiskers.iter().partition(|w| w.z.is_some());
        let ids = |ws: &[&WhiskerCal]| ws.iter().map(|w| w.id).collect::<Vec<u32>>();
        let (with, without) = (ids(&with), ids(&without));
        match (with.is_empty(), without.is_empty()) {
            (true, _) => "no whisker's Bz moved enough to calibrate: the fits use (bx, by) alone".into(),
            (false, true) => format!("Bz calibrated on every whisker {with:?}"),
            (false, false) => format!("Bz calibrated on whiskers {with:?}; {without:?} use (bx, by) alone"),
        }
    }

    /// The identity calibration: raw (bx, by) are already whisker units.
    pub fn identity(geometry: &Geometry, speed_mps: f64) -> Self {
        Self {
            speed_mps,
            whiskers: geometry
                .whiskers()
                .iter()
                .map(|w| WhiskerCal {
                    id: w.id,
                    offset: Vector2::zeros(),
                    matrix: Matrix2::identity(),
                    z: None,
                    speed_scale: 1.0,
                })
                .collect(),
            turntable: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Readings a sensor with raw = offset + A * b would give.
    fn readings(id: u32, offset: [f64; 3], a: Matrix2<f64>) -> WhiskerReadings {
        let at = |b: Vector2<f64>| {
            let r = a * b;
            [offset[0] + r.x, offset[1] + r.y, offset[2] + 0.1 * b.norm()]
        };
        WhiskerReadings {
            id,
            zero: offset,
            plus_x: Some(at(Vector2::new(1.0, 0.0))),
            minus_x: Some(at(Vector2::new(-1.0, 0.0))),
            plus_y: Some(at(Vector2::new(0.0, 1.0))),
            minus_y: Some(at(Vector2::new(0.0, -1.0))),
            turntable: None,
            speed_scale: None,
        }
    }

    fn dirs(r: &mut WhiskerReadings) -> [&mut [f64; 3]; 4] {
        [&mut r.plus_x, &mut r.minus_x, &mut r.plus_y, &mut r.minus_y].map(|v| v.as_mut().unwrap())
    }

    /// A zero-only whisker (the `calibrate --zero` file) is refused with
    /// what to do; a bad speed scale is refused.
    #[test]
    fn zero_only_and_bad_speed_scale_are_refused() {
        let mut r = readings(3, [1.0, 2.0, 3.0], Matrix2::identity() * 3.0);
        r.speed_scale = Some(0.87);
        assert_eq!(derive(&r).unwrap().speed_scale, 0.87);
        r.speed_scale = Some(0.2);
        assert!(matches!(derive(&r), Err(CalibrationError::SpeedScale(3, _))));
        r.speed_scale = None;
        assert_eq!(derive(&r).unwrap().speed_scale, 1.0);
        r.plus_x = None;
        let e = derive(&r).unwrap_err().to_string();
        assert!(
            e.contains("whisker 3 has only a zero reading") && e.contains("--from-flight"),
            "{e}"
        );
        let text = "speed_mps = 5.5\n[[whisker]]\nid = 3\nzero = [1.0, 2.0, 3.0]\n";
        let f: CalibrationFile = toml::from_str(text).unwrap();
        assert!(f.whisker[0].plus_x.is_none());
    }

    /// The remap inverts a scaled whisker's law onto the nominal one: a
    /// whisker of scale k at speed s reads what the nominal one reads at s.
    #[test]
    fn remap_puts_a_scaled_whisker_on_the_nominal_law() {
        let (e, c) = (2.0, 0.0201);
        let g = |d: f64, c: f64| d * (1.0 - c * d * d) / (1.0 - c);
        for k in [0.8, 0.87, 1.0, 1.1, 1.2] {
            let ck = c * f64::powf(k, 2.0 * e);
            for s in [1.0, 3.0, 5.5, 8.0, 12.0] {
                let d = (s / 5.5_f64).powi(2);
                if d > (1.0 / (3.0 * ck)).sqrt() {
                    continue;
                }
                let m = g(d, ck);
                let got = remap_magnitude(m, k, e, c);
                assert!((got - g(d, c)).abs() < 1e-9, "k {k} s {s}: {got} vs {}", g(d, c));
            }
        }
        assert_eq!(remap_magnitude(0.7, 1.0, e, c), 0.7);
        assert!(remap_magnitude(f64::NAN, 0.9, e, c).is_nan());
    }

    #[test]
    fn turntable_coefficients_are_checked() {
        let g = Geometry::default_2x2();
        let a = Matrix2::new(3.0, 0.1, -0.1, 3.0);
        let mut f = CalibrationFile {
            speed_mps: 5.5,
            whisker: (1..=4).map(|id| readings(id, [0.0; 3], a)).collect(),
        };
        assert!(Calibration::from_file(&f, &g).unwrap().turntable.is_none());
        f.whisker[1].turntable = Some(vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.07, 0.0, 0.0]);
        let c = Calibration::from_file(&f, &g).unwrap();
        let t = c.turntable.unwrap();
        assert!(t.whiskers[0].is_none() && t.whiskers[1].is_some());
        f.whisker[1].turntable = Some(vec![0.0; 5]);
        let e = Calibration::from_file(&f, &g).unwrap_err().to_string();
        assert!(e.contains("whisker 2: turntable: 5 coefficients, need 9"), "{e}");
        f.whisker[1].turntable = Some(vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.2]);
        let e = Calibration::from_file(&f, &g).unwrap_err().to_string();
        assert!(e.contains("rad per rad"), "{e}");
        f.whisker[1].turntable = Some(vec![f64::NAN; 9]);
        assert!(Calibration::from_file(&f, &g).is_err());
    }

    #[test]
    fn recovers_a_known_offset_and_matrix() {
        // Gain 3.1/2.7 mT, axes 8 deg misaligned, 12 % cross-talk.
        let a = Matrix2::new(3.1, -0.45, 0.37, 2.7);
        let off = [1.25, -0.8, 12.0];
        let cal = derive(&readings(7, off, a)).unwrap();
        assert!((cal.offset - Vector2::new(1.25, -0.8)).norm() < 1e-12);
        let expect = a.try_inverse().unwrap();
        assert!((cal.matrix - expect).norm() < 1e-12);
        // A raw reading for calibrated (0.3, -0.6) comes back as it.
        let b = Vector2::new(0.3, -0.6);
        let r = a * b;
        let got = cal.apply(&[off[0] + r.x, off[1] + r.y, 0.0]);
        assert!((got - b).norm() < 1e-12);
    }

    #[test]
    fn bz_is_calibrated_when_the_four_directions_agree() {
        let a = Matrix2::identity() * 3.0;
        // The helper's Bz moves 0.1 mT: too little to use.
        let mut r = readings(5, [0.0, 0.0, 30.0], a);
        assert_eq!(derive(&r).unwrap().z, None);
        // A falling Bz, -1.4 to -1.6 mT at the calibration speed.
        for (v, dz) in dirs(&mut r).into_iter().zip([-1.4, -1.6, -1.5, -1.5]) {
            v[2] = 30.0 + dz;
        }
        let cal = derive(&r).unwrap();
        let z = cal.z.unwrap();
        assert!((z.offset_mt - 30.0).abs() < 1e-12 && (z.gain_mt + 1.5).abs() < 1e-12);
        assert!((cal.apply_z(&[0.0, 0.0, 30.0 - 6.0]).unwrap() - 4.0).abs() < 1e-12);
        // One direction moving the other way, or more than twice the mean,
        // or less than half of it: no z reading, and no error.
        for bad in [
            [-1.4, -1.6, 0.5, -1.5],
            [-0.6, -0.6, -0.6, -3.0],
            [-0.3, -1.7, -1.5, -1.5],
        ] {
            for (v, dz) in dirs(&mut r).into_iter().zip(bad) {
                v[2] = 30.0 + dz;
            }
            assert_eq!(derive(&r).unwrap().z, None, "{bad:?}");
        }
        // Agreeing but under MIN_Z_MT.
        for v in dirs(&mut r) {
            v[2] = 30.0 - 0.4;
        }
        assert_eq!(derive(&r).unwrap().z, None);
    }

    #[test]
    fn singular_calibration_names_the_whisker() {
        // y responds along the same axis as x.
        let a = Matrix2::new(3.0, 2.9, 0.0, 0.1);
        let e = derive(&readings(3, [0.0; 3], a)).unwrap_err();
        assert!(matches!(e, CalibrationError::Singular { id: 3, .. }), "{e}");
        assert!(e.to_string().contains("whisker 3"), "{e}");
    }

    /// Found with the fuzz harness's check (fuzz/regressions/toml_inputs):
    /// finite readings whose differences overflow gave a NaN matrix.
    #[test]
    fn readings_too_large_to_calibrate_are_an_error() {
        let e = derive(&readings(2, [0.0; 3], Matrix2::identity() * 1.7e308)).unwrap_err();
        assert!(matches!(e, CalibrationError::TooLarge(2)), "{e}");
        // Large but workable responses still calibrate.
        let c = derive(&readings(2, [0.0; 3], Matrix2::identity() * 1e100)).unwrap();
        assert!(c.matrix.iter().all(|v| v.is_finite()), "{c:?}");
    }

    #[test]
    fn inconsistent_and_dead_axes_are_errors() {
        let mut r = readings(2, [0.0; 3], Matrix2::new(3.0, 0.0, 0.0, 3.0));
        r.minus_x = r.plus_x; // both "directions" push the same way
        let e = derive(&r).unwrap_err();
        assert!(
            matches!(e, CalibrationError::Inconsistent { id: 2, axis: 'x' }),
            "{e}"
        );

        let mut r = readings(4, [0.0; 3], Matrix2::new(3.0, 0.0, 0.0, 3.0));
        r.plus_y = Some(r.zero);
        let e = derive(&r).unwrap_err();
        assert!(e.to_string().starts_with("whisker 4: the plus_y reading"), "{e}");

        let mut r = readings(1, [0.0; 3], Matrix2::identity() * 3.0);
        r.zero[1] = f64::NAN;
        assert!(matches!(derive(&r), Err(CalibrationError::NonFinite(1))));
    }

    /// A Bz at full scale in a step (NaN from the readers) leaves the
    /// whisker (bx, by) only, and the file still round-trips and loads.
    #[test]
    fn a_saturated_bz_leaves_the_whisker_xy_only() {
        let a = Matrix2::identity() * 3.0;
        let mut r = readings(2, [0.0, 0.0, 30.0], a);
        for v in dirs(&mut r) {
            v[2] = 28.5;
        }
        assert!(derive(&r).unwrap().z.is_some());
        r.plus_y.as_mut().unwrap()[2] = f64::NAN;
        let cal = derive(&r).unwrap();
        assert_eq!(cal.z, None);
        assert!((cal.apply(&r.plus_x.unwrap()) - Vector2::new(1.0, 0.0)).norm() < 1e-12);
        let g = Geometry::default_2x2();
        let mut f = CalibrationFile {
            speed_mps: 5.5,
            whisker: [1, 3, 4].iter().map(|&id| readings(id, [0.0; 3], a)).collect(),
        };
        f.whisker.insert(1, r);
        let text = f.to_toml();
        let back: CalibrationFile = toml::from_str(&text).unwrap();
        assert!(back.whisker[1].plus_y.unwrap()[2].is_nan());
        let cal = Calibration::from_file(&back, &g).unwrap();
        assert_eq!(cal.whiskers[1].z, None);
    }

    #[test]
    fn file_must_cover_the_geometry() {
        let g = Geometry::default_2x2();
        let a = Matrix2::identity() * 3.0;
        let mut f = CalibrationFile {
            speed_mps: 5.5,
            whisker: (1..=3).map(|id| readings(id, [0.0; 3], a)).collect(),
        };
        assert!(matches!(
            Calibration::from_file(&f, &g),
            Err(CalibrationError::Missing(4))
        ));
        f.whisker.push(readings(9, [0.0; 3], a));
        assert!(matches!(
            Calibration::from_file(&f, &g),
            Err(CalibrationError::Unknown(9))
        ));
        f.whisker.pop();
        f.whisker.push(readings(4, [0.0; 3], a));
        let text = f.to_toml();
        let back: CalibrationFile = toml::from_str(&text).unwrap();
        assert_eq!(back, f);
        let cal = Calibration::from_file(&back, &g).unwrap();
        assert_eq!(cal.whiskers.len(), 4);
        f.speed_mps = -1.0;
        assert!(matches!(
            Calibration::from_file(&f, &g),
            Err(CalibrationError::Speed(_))
        ));
    }
}
