//! Heading conventions shared by every module.
//!
//! The array frame is the body frame, FRD: x forward, y right. A heading is
//! measured from +x toward +y (clockwise seen from above, like yaw) and names
//! the direction the air moves **toward**. Headings in degrees are wrapped to
//! (-180, 180].

use nalgebra::Vector2;

/// Wrap an angle in degrees to (-180, 180]. NaN stays NaN.
pub fn wrap_deg(a: f64) -> f64 {
    let r = a.rem_euclid(360.0);
    // rem_euclid can round up to exactly 360.0 for tiny negative inputs.
    let r = if r >= 360.0 { 0.0 } else { r };
    if r > 180.0 {
        r - 360.0
    } else {
        r
    }
}

/// Wrap an angle in radians to (-pi, pi].
pub fn wrap_rad(a: f64) -> f64 {
    wrap_deg(a.to_degrees()).to_radians()
}

/// Signed smallest difference `a - b` in degrees, in (-180, 180].
pub fn diff_deg(a: f64, b: f64) -> f64 {
    wrap_deg(a - b)
}

/// Unit vector of a heading in radians (array frame: x forward, y right).
pub fn unit(phi_rad: f64) -> Vector2<f64> {
    Vector2::new(phi_rad.cos(), phi_rad.sin())
}

/// Heading of a vector in radians, `atan2(y, x)`.
pub fn heading_rad(v: &Vector2<f64>) -> f64 {
    v.y.atan2(v.x)
}

/// Heading of a vector in degrees, wrapped to (-180, 180].
pub fn heading_deg(v: &Vector2<f64>) -> f64 {
    wrap_deg(heading_rad(v).to_degrees())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn wrap_hand_values() {
        assert_eq!(wrap_deg(180.0), 180.0);
        assert_eq!(wrap_deg(-180.0), 180.0);
        assert_eq!(wrap_deg(540.0), 180.0);
        assert_eq!(wrap_deg(190.0), -170.0);
        assert_eq!(wrap_deg(-190.0), 170.0);
        assert_eq!(wrap_deg(0.0), 0.0);
        assert_eq!(wrap_deg(360.0), 0.0);
        assert!(wrap_deg(f64::NAN).is_nan());
    }

    #[test]
    fn heading_follows_frd() {
        // Air toward the right (+y) is +90 deg, toward the left is -90 deg.
        assert!((heading_deg(&Vector2::new(0.0, 1.0)) - 90.0).abs() < 1e-12);
        assert!((heading_deg(&Vector2::new(0.0, -1.0)) + 90.0).abs() < 1e-12);
        assert_eq!(heading_deg(&Vector2::new(-1.0, 0.0)), 180.0);
    }

    proptest! {
        #[test]
        fn wrap_lands_in_range(a in -1.0e6f64..1.0e6) {
            let w = wrap_deg(a);
            prop_assert!(w > -180.0 && w <= 180.0, "{a} -> {w}");
            // Same direction as the input.
            let d = (a - w).rem_euclid(360.0);
            prop_assert!(d < 1e-6 || (360.0 - d) < 1e-6);
        }

        #[test]
        fn diff_is_antisymmetric_mod_180(a in -720.0f64..720.0, b in -720.0f64..720.0) {
            let d = diff_deg(a, b);
            prop_assert!(d > -180.0 && d <= 180.0);
            let e = diff_deg(b, a);
            prop_assert!((d + e).abs() < 1e-9 || (d.abs() - 180.0).abs() < 1e-9);
        }
    }
}
