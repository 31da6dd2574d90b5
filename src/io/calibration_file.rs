//! The calibration file (TOML): read, parse and write. The core's
//! [`Calibration`] is derived from a [`CalibrationFile`] and knows nothing
//! of files; the format is documented in [`crate::core::calibration`].

use crate::core::calibration::{Calibration, CalibrationError, CalibrationFile};
use crate::core::geometry::Geometry;
use std::path::Path;

impl Calibration {
    /// Read, parse and derive a calibration file.
    pub fn load(path: &Path, geometry: &Geometry) -> Result<Self, CalibrationError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| CalibrationError::Io {
            path: p.clone(),
            source,
        })?;
        Self::parse(&text, &p, geometry)
    }

    /// Parse and derive calibration TOML; `path` names it in errors.
    pub fn parse(text: &str, path: &str, geometry: &Geometry) -> Result<Self, CalibrationError> {
        let file: CalibrationFile = toml::from_str(text).map_err(|e| CalibrationError::Parse {
            path: path.to_string(),
            message: e.to_string(),
        })?;
        Self::from_file(&file, geometry)
    }
}

impl CalibrationFile {
    /// Serialise to the TOML format above.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("calibration serialises")
    }
}
