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
        Self::from_file(&CalibrationFile::parse(text, path)?, geometry)
    }
}

impl CalibrationFile {
    /// Parse calibration TOML without deriving it (a zero-only file
    /// parses); `path` names it in errors.
    pub fn parse(text: &str, path: &str) -> Result<Self, CalibrationError> {
        toml::from_str(text).map_err(|e| CalibrationError::Parse {
            path: path.to_string(),
            message: e.to_string(),
        })
    }

    /// Serialise to the TOML format above.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("calibration serialises")
    }
}

/// Write `text` to `path` atomically: into a temporary file beside it,
/// synced, then renamed over it, so a reader (or a power cut) sees the old
/// file or the new one, never half of one.
pub fn write_atomic(path: &Path, text: &str) -> std::io::Result<()> {
    use std::io::Write;
    let name = path
        .file_name()
        .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a file name"))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".tmp{}", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(text.as_bytes())?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        // The rename itself survives a power cut once the directory is
        // synced (where the platform lets a directory be opened).
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_atomic_write_replaces_the_file_and_leaves_nothing_beside_it() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cal.toml");
        std::fs::write(&p, "old").unwrap();
        write_atomic(&p, "new").unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "new");
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["cal.toml"]);
        // Into a folder that does not exist: an error, nothing written.
        assert!(write_atomic(&dir.path().join("no/cal.toml"), "x").is_err());
    }
}
