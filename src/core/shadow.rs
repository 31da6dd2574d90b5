//! Flow shadowing: the paper's occlusion equation and its response model.
//!
//! ## Occlusion of a pair
//! The paper's Eqn. (occlusion) for a downstream whisker behind one upstream
//! whisker at spacing `s`, cylinder diameter `d`, flow at angle `phi` to the
//! line joining them:
//!
//! `occ = (d - min(s*|sin(phi)|, d)) / d`
//!
//! `s*|sin(phi)|` is the lateral offset of the downstream cylinder from the
//! upstream one's axis along the flow, so occlusion is the fraction of the
//! downstream cylinder's frontal width hidden behind the upstream one. It
//! applies only when the whisker is downstream: the component of the
//! upstream-to-downstream vector along the flow is strictly positive.
//!
//! ## Several upstream neighbours
//! Rule used here: a whisker's occlusion is the **largest** pair occlusion
//! over every upstream whisker in the array, axis and diagonal neighbours
//! alike, at any distance. Wakes do not stack: a cylinder fully hidden behind
//! its nearest upstream neighbour is not hidden "more" by a second one behind
//! that. The paper's model carries no distance term, so neither does this
//! one (the physical simulator does).
//!
//! ## Response model
//! The paper's Eqn. (expected response): `|B_down| / |B_up| = 1 - k*occ`,
//! `k = 0.8` by default. The expected response of whisker n to one flow of
//! heading `phi` and amplitude `a` is `a * (1 - k*occ_n(phi)) * (cos phi, sin phi)`.
//! For several flows the paper's model adds responses.

use crate::core::angle::unit;
use crate::core::geometry::Geometry;
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// Occlusion of a pair from the paper's Eqn.: `(d - min(s*|sin(angle)|, d)) / d`,
/// with `angle` between the flow and the line joining the whiskers. The caller
/// decides whether the whisker is downstream at all.
pub fn pair_occlusion(s_mm: f64, angle_rad: f64, d_mm: f64) -> f64 {
    let lateral = s_mm * angle_rad.sin().abs();
    (d_mm - lateral.min(d_mm)) / d_mm
}

/// Occlusion of the whisker at `down` by the one at `up`, for a flow moving
/// along the unit vector `dir`; 0 unless `down` is downstream of `up`.
pub fn occlusion_by(up: &Vector2<f64>, down: &Vector2<f64>, dir: &Vector2<f64>, d_mm: f64) -> f64 {
    let rel = down - up;
    let along = rel.dot(dir);
    if along <= 0.0 {
        return 0.0;
    }
    let lateral = (rel.x * dir.y - rel.y * dir.x).abs();
    (d_mm - lateral.min(d_mm)) / d_mm
}

/// The paper's linear shadowing model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShadowModel {
    /// Slope of the response ratio against occlusion (paper: 0.8).
    pub k: f64,
}

impl Default for ShadowModel {
    fn default() -> Self {
        Self { k: 0.8 }
    }
}

impl ShadowModel {
    /// Occlusion of whisker `index` for a flow toward `phi_rad`: the largest
    /// pair occlusion over all upstream whiskers (see the module docs).
    pub fn occlusion(&self, geometry: &Geometry, index: usize, phi_rad: f64) -> f64 {
        occlusion_at(geometry, index, &unit(phi_rad))
    }

    /// Occlusion of every whisker for a flow toward `phi_rad`, into `out`.
    pub fn occlusions(&self, geometry: &Geometry, phi_rad: f64, out: &mut [f64]) {
        let dir = unit(phi_rad);
        for (i, o) in out.iter_mut().enumerate().take(geometry.len()) {
            *o = occlusion_at(geometry, i, &dir);
        }
    }

    /// Response ratio `1 - k*occ`, never below zero.
    pub fn ratio(&self, occ: f64) -> f64 {
        (1.0 - self.k * occ).max(0.0)
    }

    /// Expected response of whisker `index` to one flow: amplitude times the
    /// response ratio along the flow's heading.
    pub fn response(&self, geometry: &Geometry, index: usize, phi_rad: f64, amplitude: f64) -> Vector2<f64> {
        let dir = unit(phi_rad);
        dir * (amplitude * self.ratio(occlusion_at(geometry, index, &dir)))
    }

    /// The paper's model of the whole array under several flows
    /// (`(heading_rad, amplitude)` each): responses add.
    pub fn array_response(&self, geometry: &Geometry, flows: &[(f64, f64)]) -> Vec<Vector2<f64>> {
        (0..geometry.len())
            .map(|i| {
                flows
                    .iter()
                    .map(|&(phi, a)| self.response(geometry, i, phi, a))
                    .sum()
            })
            .collect()
    }
}

fn occlusion_at(geometry: &Geometry, index: usize, dir: &Vector2<f64>) -> f64 {
    let d = geometry.diameter_mm();
    let down = geometry.position(index);
    geometry
        .positions()
        .iter()
        .enumerate()
        .filter(|&(j, _)| j != index)
        .map(|(_, up)| occlusion_by(up, &down, dir, d))
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::geometry::WhiskerPos;
    use proptest::prelude::*;

    const D: f64 = 15.0;

    #[test]
    fn pair_hand_values() {
        assert!((pair_occlusion(35.0, 0.0, D) - 1.0).abs() < 1e-12);
        // 35*sin(10 deg) = 6.078 mm; (15 - 6.078)/15 = 0.5948.
        let o = pair_occlusion(35.0, 10f64.to_radians(), D);
        assert!((o - 0.5948).abs() < 5e-4, "{o}");
        // s*sin(phi) >= d gives 0: 35*sin(25.4 deg) = 15.01 mm.
        assert_eq!(pair_occlusion(35.0, 25.4f64.to_radians(), D), 0.0);
        assert_eq!(pair_occlusion(35.0, 90f64.to_radians(), D), 0.0);
    }

    #[test]
    fn only_downstream_is_shadowed() {
        let up = Vector2::new(0.0, 0.0);
        let down = Vector2::new(35.0, 0.0);
        let toward_x = unit(0.0);
        assert_eq!(occlusion_by(&up, &down, &toward_x, D), 1.0);
        // Flow the other way: `down` is now upstream.
        assert_eq!(occlusion_by(&up, &down, &unit(std::f64::consts::PI), D), 0.0);
        // Agrees with the pair equation at 10 deg.
        let o = occlusion_by(&up, &down, &unit(10f64.to_radians()), D);
        assert!((o - pair_occlusion(35.0, 10f64.to_radians(), D)).abs() < 1e-12);
    }

    #[test]
    fn paper_results_example() {
        // phi1 = 0, phi2 = 90: whisker 2 shadowed from both, 1 from flow 2
        // only, 3 and 4 unshadowed from flow 2.
        let g = Geometry::default_2x2();
        let m = ShadowModel::default();
        let occ = |id: u32, phi_deg: f64| m.occlusion(&g, g.index_of(id).unwrap(), phi_deg.to_radians());
        let near = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(near(occ(2, 0.0), 1.0));
        assert!(near(occ(2, 90.0), 1.0));
        assert_eq!(occ(1, 0.0), 0.0);
        assert!(near(occ(1, 90.0), 1.0));
        assert_eq!(occ(3, 90.0), 0.0);
        assert_eq!(occ(4, 90.0), 0.0);
        // Flow 1 at 0 deg also shadows 4 behind 3.
        assert!(near(occ(4, 0.0), 1.0));
        assert_eq!(occ(3, 0.0), 0.0);
    }

    #[test]
    fn diagonal_neighbours_shadow() {
        let g = Geometry::default_2x2();
        let m = ShadowModel::default();
        // Toward 45 deg (forward-right): 2 sits right behind 3 on the diagonal.
        assert!((m.occlusion(&g, 1, 45f64.to_radians()) - 1.0).abs() < 1e-12);
        // Whiskers 1 and 4 are 24.7 mm off that diagonal: unshadowed.
        assert_eq!(m.occlusion(&g, 0, 45f64.to_radians()), 0.0);
        assert_eq!(m.occlusion(&g, 3, 45f64.to_radians()), 0.0);
        // At 40 deg the diagonal offset is 49.5*sin(5 deg) = 4.31 mm.
        let o = m.occlusion(&g, 1, 40f64.to_radians());
        assert!((o - (15.0 - 49.497 * 5f64.to_radians().sin()) / 15.0).abs() < 1e-3);
    }

    #[test]
    fn several_upstream_takes_the_largest() {
        // A line of three: the last is behind both; a wider offset neighbour
        // does not add to a full shadow.
        let w = |id, x| WhiskerPos {
            id,
            x_mm: x,
            y_mm: 0.0,
            channel: None,
        };
        let g = Geometry::new(D, vec![w(1, 0.0), w(2, 35.0), w(3, 70.0)]).unwrap();
        let m = ShadowModel::default();
        assert_eq!(m.occlusion(&g, 2, 0.0), 1.0);
        // At 10 deg: behind 2 at 35 mm (0.595) and behind 1 at 70 mm (0.189).
        let o = m.occlusion(&g, 2, 10f64.to_radians());
        assert!((o - pair_occlusion(35.0, 10f64.to_radians(), D)).abs() < 1e-12);
        assert_eq!(m.occlusion(&g, 0, 10f64.to_radians()), 0.0);
    }

    #[test]
    fn response_ratio_model() {
        let m = ShadowModel::default();
        assert!((m.ratio(1.0) - 0.2).abs() < 1e-12);
        assert_eq!(m.ratio(0.0), 1.0);
        let g = Geometry::default_2x2();
        let r = m.array_response(&g, &[(0.0, 1.0)]);
        assert!((r[0] - Vector2::new(1.0, 0.0)).norm() < 1e-12);
        assert!((r[1] - Vector2::new(0.2, 0.0)).norm() < 1e-12);
    }

    proptest! {
        #[test]
        fn occlusion_in_unit_interval(phi in -10.0f64..10.0, x in -60.0f64..60.0, y in -60.0f64..60.0) {
            let up = Vector2::new(0.0, 0.0);
            let down = Vector2::new(x, y);
            let o = occlusion_by(&up, &down, &unit(phi), D);
            prop_assert!((0.0..=1.0).contains(&o));
            let g = Geometry::default_2x2();
            let m = ShadowModel::default();
            for i in 0..4 {
                let o = m.occlusion(&g, i, phi);
                prop_assert!((0.0..=1.0).contains(&o));
            }
        }
    }
}
