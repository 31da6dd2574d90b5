//! Array geometry: whisker ids and positions in the array frame.
//!
//! Positions are in millimetres in the array frame (x forward, y right). The
//! default is the paper's 2x2 at 35 mm spacing with 15 mm cylinders:
//! whisker 1 (-17.5, +17.5), 2 (+17.5, +17.5), 3 (-17.5, -17.5),
//! 4 (+17.5, -17.5).

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// Most whiskers an array may have (estimates carry their used set as a
/// 64-bit mask).
pub const MAX_WHISKERS: usize = 64;

/// One whisker's place in the array.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WhiskerPos {
    /// Whisker id, as used in recordings (`b<id>x`) and calibration files.
    pub id: u32,
    /// Forward position, mm.
    pub x_mm: f64,
    /// Rightward position, mm.
    pub y_mm: f64,
    /// Mux channel of the whisker's Hall sensor (hardware sources only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub channel: Option<u8>,
}

/// A validated array geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct Geometry {
    diameter_mm: f64,
    whiskers: Vec<WhiskerPos>,
    positions: Vec<Vector2<f64>>,
}

/// Why a geometry is refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GeometryError {
    /// Fewer than two whiskers, or more than [`MAX_WHISKERS`].
    #[error("the array needs 2 to {MAX_WHISKERS} whiskers, got {0}")]
    Count(usize),
    /// The diameter is not a positive finite number.
    #[error("diameter_mm must be positive and finite, got {0}")]
    Diameter(f64),
    /// Two whiskers share an id.
    #[error("whisker id {0} appears twice")]
    DuplicateId(u32),
    /// A position is not finite.
    #[error("whisker {0}: position is not finite")]
    NonFinite(u32),
    /// Two cylinders would overlap.
    #[error("whiskers {0} and {1} are {2:.1} mm apart, closer than the {3} mm diameter")]
    Overlap(u32, u32, f64, f64),
}

impl Geometry {
    /// Build and validate a geometry.
    pub fn new(diameter_mm: f64, whiskers: Vec<WhiskerPos>) -> Result<Self, GeometryError> {
        if whiskers.len() < 2 || whiskers.len() > MAX_WHISKERS {
            return Err(GeometryError::Count(whiskers.len()));
        }
        if !(diameter_mm.is_finite() && diameter_mm > 0.0) {
            return Err(GeometryError::Diameter(diameter_mm));
        }
        for (i, w) in whiskers.iter().enumerate() {
            if !(w.x_mm.is_finite() && w.y_mm.is_finite()) {
                return Err(GeometryError::NonFinite(w.id));
            }
            for v in &whiskers[..i] {
                if v.id == w.id {
                    return Err(GeometryError::DuplicateId(w.id));
                }
                let dist = (w.x_mm - v.x_mm).hypot(w.y_mm - v.y_mm);
                if dist < diameter_mm {
                    return Err(GeometryError::Overlap(v.id, w.id, dist, diameter_mm));
                }
            }
        }
        let positions = whiskers.iter().map(|w| Vector2::new(w.x_mm, w.y_mm)).collect();
        Ok(Self {
            diameter_mm,
            whiskers,
            positions,
        })
    }

    /// The paper's 2x2 array: 35 mm spacing, 15 mm cylinders.
    pub fn default_2x2() -> Self {
        Self::square_2x2(35.0, 15.0)
    }

    /// A 2x2 array with the given spacing, numbered as the paper does.
    pub fn square_2x2(spacing_mm: f64, diameter_mm: f64) -> Self {
        let h = spacing_mm / 2.0;
        let w = |id, x_mm, y_mm| WhiskerPos {
            id,
            x_mm,
            y_mm,
            channel: Some((id - 1) as u8),
        };
        Self::new(
            diameter_mm,
            vec![w(1, -h, h), w(2, h, h), w(3, -h, -h), w(4, h, -h)],
        )
        .expect("the default geometry is valid")
    }

    /// A `rows` x `cols` grid at `spacing_mm`, centred on the origin,
    /// numbered as the paper numbers its 2x2: row by row from +y (right) to
    /// -y, each row from -x (aft) to +x. `grid(2, 2, 35.0, 15.0)` is the
    /// paper's array. The first eight whiskers get mux channels 0..7.
    pub fn grid(rows: usize, cols: usize, spacing_mm: f64, diameter_mm: f64) -> Result<Self, GeometryError> {
        let mut w = Vec::with_capacity(rows * cols);
        let (y0, x0) = (
            (rows as f64 - 1.0) / 2.0 * spacing_mm,
            -(cols as f64 - 1.0) / 2.0 * spacing_mm,
        );
        for r in 0..rows {
            for c in 0..cols {
                let k = w.len();
                w.push(WhiskerPos {
                    id: k as u32 + 1,
                    x_mm: x0 + c as f64 * spacing_mm,
                    y_mm: y0 - r as f64 * spacing_mm,
                    channel: (k < 8).then_some(k as u8),
                });
            }
        }
        Self::new(diameter_mm, w)
    }

    /// A 7-whisker hexagon: whisker 1 at the origin, 2..7 on a ring of
    /// radius `spacing_mm` at 0, 60, ..., 300 deg (heading convention: from
    /// +x toward +y), so every neighbour pair is `spacing_mm` apart.
    pub fn hex7(spacing_mm: f64, diameter_mm: f64) -> Result<Self, GeometryError> {
        let mut w = vec![WhiskerPos {
            id: 1,
            x_mm: 0.0,
            y_mm: 0.0,
            channel: Some(0),
        }];
        for k in 0..6 {
            let a = (60.0 * k as f64).to_radians();
            w.push(WhiskerPos {
                id: k + 2,
                x_mm: spacing_mm * a.cos(),
                y_mm: spacing_mm * a.sin(),
                channel: Some(k as u8 + 1),
            });
        }
        Self::new(diameter_mm, w)
    }

    /// Cylinder diameter, mm.
    pub fn diameter_mm(&self) -> f64 {
        self.diameter_mm
    }

    /// Number of whiskers.
    pub fn len(&self) -> usize {
        self.whiskers.len()
    }

    /// Never true: a geometry has at least two whiskers.
    pub fn is_empty(&self) -> bool {
        self.whiskers.is_empty()
    }

    /// The whiskers, in config order (the order of every per-whisker slice).
    pub fn whiskers(&self) -> &[WhiskerPos] {
        &self.whiskers
    }

    /// Position of whisker `index` (config order), mm.
    pub fn position(&self, index: usize) -> Vector2<f64> {
        self.positions[index]
    }

    /// All positions, mm, in config order.
    pub fn positions(&self) -> &[Vector2<f64>] {
        &self.positions
    }

    /// Config-order index of a whisker id.
    pub fn index_of(&self, id: u32) -> Option<usize> {
        self.whiskers.iter().position(|w| w.id == id)
    }

    /// Id of the whisker at `index`.
    pub fn id(&self, index: usize) -> u32 {
        self.whiskers[index].id
    }
}

/// A set of whiskers, by config-order index.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WhiskerSet(pub u64);

impl WhiskerSet {
    /// Add whisker `index`.
    pub fn insert(&mut self, index: usize) {
        self.0 |= 1u64 << index;
    }
    /// Whether whisker `index` is in the set.
    pub fn contains(&self, index: usize) -> bool {
        self.0 & (1u64 << index) != 0
    }
    /// How many whiskers.
    pub fn count(&self) -> u32 {
        self.0.count_ones()
    }
    /// The indices, ascending.
    pub fn indices(&self) -> impl Iterator<Item = usize> + '_ {
        (0..MAX_WHISKERS).filter(|&i| self.contains(i))
    }
    /// The whisker ids, as a space-separated list.
    pub fn ids(&self, geometry: &Geometry) -> String {
        let ids: Vec<String> = self
            .indices()
            .filter(|&i| i < geometry.len())
            .map(|i| geometry.id(i).to_string())
            .collect();
        ids.join(" ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn w(id: u32, x: f64, y: f64) -> WhiskerPos {
        WhiskerPos {
            id,
            x_mm: x,
            y_mm: y,
            channel: None,
        }
    }

    #[test]
    fn default_matches_the_guide() {
        let g = Geometry::default_2x2();
        assert_eq!(g.len(), 4);
        assert_eq!(g.diameter_mm(), 15.0);
        assert_eq!(g.position(0), Vector2::new(-17.5, 17.5));
        assert_eq!(g.position(1), Vector2::new(17.5, 17.5));
        assert_eq!(g.position(2), Vector2::new(-17.5, -17.5));
        assert_eq!(g.position(3), Vector2::new(17.5, -17.5));
        assert_eq!(g.index_of(3), Some(2));
    }

    #[test]
    fn refuses_bad_geometries() {
        assert_eq!(
            Geometry::new(15.0, vec![w(1, 0.0, 0.0)]),
            Err(GeometryError::Count(1))
        );
        assert_eq!(
            Geometry::new(0.0, vec![w(1, 0.0, 0.0), w(2, 30.0, 0.0)]),
            Err(GeometryError::Diameter(0.0))
        );
        assert_eq!(
            Geometry::new(15.0, vec![w(1, 0.0, 0.0), w(1, 30.0, 0.0)]),
            Err(GeometryError::DuplicateId(1))
        );
        assert!(matches!(
            Geometry::new(15.0, vec![w(1, 0.0, 0.0), w(2, 10.0, 0.0)]),
            Err(GeometryError::Overlap(1, 2, _, _))
        ));
        assert_eq!(
            Geometry::new(15.0, vec![w(1, f64::NAN, 0.0), w(2, 30.0, 0.0)]),
            Err(GeometryError::NonFinite(1))
        );
    }

    #[test]
    fn grid_and_hex_layouts() {
        assert_eq!(Geometry::grid(2, 2, 35.0, 15.0).unwrap(), Geometry::default_2x2());
        let g = Geometry::grid(3, 3, 35.0, 15.0).unwrap();
        assert_eq!(g.len(), 9);
        assert_eq!(g.position(4), Vector2::new(0.0, 0.0));
        assert_eq!(g.position(0), Vector2::new(-35.0, 35.0));
        assert_eq!(g.whiskers()[8].channel, None);
        let h = Geometry::hex7(35.0, 15.0).unwrap();
        assert_eq!(h.len(), 7);
        for i in 1..7 {
            assert!((h.position(i).norm() - 35.0).abs() < 1e-9);
            let next = if i == 6 { 1 } else { i + 1 };
            assert!(((h.position(i) - h.position(next)).norm() - 35.0).abs() < 1e-9);
        }
        assert!(matches!(
            Geometry::grid(2, 2, 10.0, 15.0),
            Err(GeometryError::Overlap(..))
        ));
    }

    #[test]
    fn whisker_set_lists_ids() {
        let g = Geometry::default_2x2();
        let mut s = WhiskerSet::default();
        s.insert(0);
        s.insert(3);
        assert_eq!(s.count(), 2);
        assert_eq!(s.ids(&g), "1 4");
    }
}
