//! Frames and the wind triangle (see `../shared/design.md`).
//!
//! - **World**: NED. **Body**: FRD. **Attitude** from ATTITUDE (roll, pitch,
//!   yaw, rad), aerospace ZYX: `R_nb = Rz(yaw) * Ry(pitch) * Rx(roll)` maps
//!   body vectors to NED.
//! - **Array frame**: the body frame turned by the mounting yaw `mu`:
//!   `R_ba = Rz(mu)`, so `v_a = Rz(mu)^T v_b`; `R = R_nb * R_ba` maps array
//!   vectors to NED.
//! - **Flow 1** (air past the array from the drone's motion):
//!   `f1_a = -R^T v_ned`; `phi1 = atan2(f1_a.y, f1_a.x)`, `v1 = |f1_a.xy|`.
//! - **Wind triangle** (wind horizontal): the array measures the in-plane
//!   relative airflow `(r_a.x, r_a.y)`; choose `r_a.z = c` so that the down
//!   component of `R r_a + v_ned` is zero, refusing more than 60 deg of tilt,
//!   then `w_ned = R r_a + v_ned`.

use nalgebra::{Matrix3, Vector2, Vector3};

/// Roll, pitch, yaw in radians (aerospace ZYX).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Attitude {
    /// Roll, rad.
    pub roll: f64,
    /// Pitch, rad.
    pub pitch: f64,
    /// Yaw, rad (0 = nose north, pi/2 = nose east).
    pub yaw: f64,
}

fn rx(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}

fn ry(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// Rotation about z (down) by `a`.
pub fn rz(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

impl Attitude {
    /// From degrees.
    pub fn deg(roll: f64, pitch: f64, yaw: f64) -> Self {
        Self {
            roll: roll.to_radians(),
            pitch: pitch.to_radians(),
            yaw: yaw.to_radians(),
        }
    }

    /// `R_nb`: body to NED.
    pub fn r_nb(&self) -> Matrix3<f64> {
        rz(self.yaw) * ry(self.pitch) * rx(self.roll)
    }

    /// `R = R_nb * Rz(mount_yaw)`: array to NED.
    pub fn r_na(&self, mount_yaw_rad: f64) -> Matrix3<f64> {
        self.r_nb() * rz(mount_yaw_rad)
    }

    /// Whether every angle is finite.
    pub fn is_finite(&self) -> bool {
        self.roll.is_finite() && self.pitch.is_finite() && self.yaw.is_finite()
    }
}

/// Flow 1 in the array plane, from the drone's NED velocity: `-R^T v_ned`.
pub fn flow1_array(r_na: &Matrix3<f64>, v_ned: &Vector3<f64>) -> Vector2<f64> {
    let f = -(r_na.transpose() * v_ned);
    Vector2::new(f.x, f.y)
}

/// The in-plane relative airflow the array feels in a wind `w_ned`:
/// `R^T (w_ned - v_ned)`.
pub fn relative_array(r_na: &Matrix3<f64>, w_ned: &Vector3<f64>, v_ned: &Vector3<f64>) -> Vector2<f64> {
    let r = r_na.transpose() * (w_ned - v_ned);
    Vector2::new(r.x, r.y)
}

/// Why the triangle was refused.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum TriangleError {
    /// The array plane is tilted more than 60 deg from level.
    #[error("the array is tilted more than 60 deg: no wind estimate")]
    Tilt,
    /// A non-finite input.
    #[error("non-finite attitude or velocity")]
    NonFinite,
}

/// The wind triangle: the horizontal wind (N, E) from the measured in-plane
/// relative airflow `r_a` (m/s, array frame), the array-to-NED rotation and
/// the drone's NED velocity.
pub fn wind_ned(
    r_na: &Matrix3<f64>,
    r_a: &Vector2<f64>,
    v_ned: &Vector3<f64>,
) -> Result<Vector2<f64>, TriangleError> {
    if !(r_na.iter().all(|x| x.is_finite())
        && v_ned.iter().all(|x| x.is_finite())
        && r_a.iter().all(|x| x.is_finite()))
    {
        return Err(TriangleError::NonFinite);
    }
    let r22 = r_na[(2, 2)];
    if r22.abs() < 0.5 {
        return Err(TriangleError::Tilt);
    }
    let c = (-v_ned.z - r_na[(2, 0)] * r_a.x - r_na[(2, 1)] * r_a.y) / r22;
    let w = r_na * Vector3::new(r_a.x, r_a.y, c) + v_ned;
    Ok(Vector2::new(w.x, w.y))
}

/// Heading (deg, clockwise from north) the wind blows **toward**.
pub fn toward_deg(w_ne: &Vector2<f64>) -> f64 {
    crate::core::angle::wrap_deg(w_ne.y.atan2(w_ne.x).to_degrees())
}

/// Direction (deg, 0..360, clockwise from north) the wind comes **from**,
/// as ArduPilot's WIND and MAV_CMD_EXTERNAL_WIND_ESTIMATE give it.
pub fn from_deg(w_ne: &Vector2<f64>) -> f64 {
    (w_ne.y.atan2(w_ne.x).to_degrees() + 180.0).rem_euclid(360.0)
}

/// The NED wind of a speed and a "from" direction (deg).
pub fn wind_from(speed: f64, from_deg: f64) -> Vector2<f64> {
    let t = (from_deg + 180.0).to_radians();
    Vector2::new(speed * t.cos(), speed * t.sin())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn sanity_case_from_the_design() {
        // Hovering, nose east, wind toward north: the array feels the air
        // moving toward its left (-y): phi = -90 deg.
        let att = Attitude::deg(0.0, 0.0, 90.0);
        let r = att.r_na(0.0);
        let rel = relative_array(&r, &Vector3::new(5.0, 0.0, 0.0), &Vector3::zeros());
        assert!(
            (crate::core::angle::heading_deg(&rel) + 90.0).abs() < 1e-9,
            "{rel}"
        );
        assert!((rel.norm() - 5.0).abs() < 1e-9);
        // And the triangle gives the wind back.
        let w = wind_ned(&r, &rel, &Vector3::zeros()).unwrap();
        assert!((w - Vector2::new(5.0, 0.0)).norm() < 1e-9);
    }

    #[test]
    fn flow1_is_minus_velocity_in_the_array_frame() {
        // Flying north with the nose north: air toward -x (aft), 180 deg.
        let r = Attitude::default().r_na(0.0);
        let f = flow1_array(&r, &Vector3::new(6.0, 0.0, 0.0));
        assert!((f - Vector2::new(-6.0, 0.0)).norm() < 1e-12);
        // Flying east with the nose north: air toward the left, -90 deg.
        let f = flow1_array(&r, &Vector3::new(0.0, 6.0, 0.0));
        assert!((crate::core::angle::heading_deg(&f) + 90.0).abs() < 1e-9);
        // Array mounted turned 90 deg right: its +x is the body's right.
        let r = Attitude::default().r_na(90f64.to_radians());
        let f = flow1_array(&r, &Vector3::new(0.0, 6.0, 0.0));
        assert!((crate::core::angle::heading_deg(&f) - 180.0).abs() < 1e-9, "{f}");
    }

    #[test]
    fn from_and_toward() {
        // ArduPilot fixture: wind from 270 = toward the east.
        let w = wind_from(5.0, 270.0);
        assert!((w - Vector2::new(0.0, 5.0)).norm() < 1e-12);
        assert!((toward_deg(&w) - 90.0).abs() < 1e-9);
        assert!((from_deg(&w) - 270.0).abs() < 1e-9);
    }

    #[test]
    fn refuses_steep_tilt() {
        let r = Attitude::deg(70.0, 0.0, 0.0).r_na(0.0);
        assert_eq!(
            wind_ned(&r, &Vector2::new(1.0, 0.0), &Vector3::zeros()),
            Err(TriangleError::Tilt)
        );
    }

    proptest! {
        #[test]
        fn rotation_then_transpose_is_identity(r in -1.0f64..1.0, p in -1.0f64..1.0, y in -4.0f64..4.0, mu in -4.0f64..4.0) {
            let m = Attitude { roll: r, pitch: p, yaw: y }.r_na(mu);
            let i = m * m.transpose();
            prop_assert!((i - Matrix3::identity()).norm() < 1e-12);
            prop_assert!((m.determinant() - 1.0).abs() < 1e-12);
        }

        #[test]
        fn triangle_inverts_the_flight_mode_exactly(
            r in -0.6f64..0.6, p in -0.6f64..0.6, y in -3.2f64..3.2, mu in -3.2f64..3.2,
            wn in -12.0f64..12.0, we in -12.0f64..12.0,
            vn in -10.0f64..10.0, ve in -10.0f64..10.0, vd in -3.0f64..3.0,
        ) {
            let rot = Attitude { roll: r, pitch: p, yaw: y }.r_na(mu);
            let w = Vector3::new(wn, we, 0.0);
            let v = Vector3::new(vn, ve, vd);
            let rel = relative_array(&rot, &w, &v);
            let back = wind_ned(&rot, &rel, &v).unwrap();
            prop_assert!((back - Vector2::new(wn, we)).norm() < 1e-9, "{back} vs {wn},{we}");
        }
    }
}
