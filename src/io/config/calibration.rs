//! `[calibration]`: refining the calibration in flight
//! ([`crate::core::refine`]).

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// `[calibration]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationConfig {
    /// Refine the calibration in flight from the wind triangle's
    /// redundancy (off by default).
    pub refine_in_flight: bool,
    /// Where the refined calibration is written (atomically: a temporary
    /// file, then a rename). Default: beside `[service] calibration`, its
    /// name with `.refined` before the extension. Never the same file.
    pub refined_file: Option<String>,
    /// Write it every this many minutes while armed, 1 or more (0: only
    /// on disarm and at shutdown).
    pub save_every_min: f64,
    /// The most the calibration in use moves per minute, as a share of a
    /// whisker's response at the calibration speed.
    pub max_change_per_min: f64,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        Self {
            refine_in_flight: false,
            refined_file: None,
            save_every_min: 5.0,
            max_change_per_min: 0.25,
        }
    }
}

/// The default refined file beside `original`: `cal.toml` ->
/// `cal.refined.toml`.
pub fn beside(original: &Path) -> PathBuf {
    let stem = original
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let name = match original.extension() {
        Some(e) => format!("{stem}.refined.{}", e.to_string_lossy()),
        None => format!("{stem}.refined"),
    };
    original.with_file_name(name)
}

/// The same file, as far as can be told before either exists.
fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    }
}

impl CalibrationConfig {
    /// Where the refined calibration goes, given `[service] calibration`
    /// (`None`: nowhere; the sim source's own calibration has no file).
    pub fn refined_path(&self, original: Option<&str>) -> Option<PathBuf> {
        match (&self.refined_file, original) {
            (Some(p), _) => Some(PathBuf::from(p)),
            (None, Some(o)) => Some(beside(Path::new(o))),
            (None, None) => None,
        }
    }

    /// Check the settings against `[service] calibration`.
    pub fn validate(&self, original: Option<&str>) -> Result<(), String> {
        let m = self.max_change_per_min;
        if !(m.is_finite() && m > 0.0 && m <= 1.0) {
            return Err(format!(
                "[calibration] max_change_per_min must be in (0, 1], got {m}"
            ));
        }
        let s = self.save_every_min;
        if !(s.is_finite() && (s == 0.0 || (1.0..=1440.0).contains(&s))) {
            return Err(format!(
                "[calibration] save_every_min must be 0 (on disarm and at shutdown only) or 1..=1440, got {s}"
            ));
        }
        if let (Some(r), Some(o)) = (self.refined_path(original), original) {
            if same_file(&r, Path::new(o)) {
                return Err(format!(
                    "[calibration] refined_file {} is [service] calibration itself: the refined calibration never overwrites the original",
                    r.display()
                ));
            }
        }
        if self.refined_file.as_deref() == Some("") {
            return Err("[calibration] refined_file is empty".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_refined_file_sits_beside_the_original_and_never_on_it() {
        assert_eq!(
            beside(Path::new("/etc/fs/cal.toml")),
            Path::new("/etc/fs/cal.refined.toml")
        );
        assert_eq!(beside(Path::new("cal")), Path::new("cal.refined"));
        let c = CalibrationConfig::default();
        assert_eq!(c.refined_path(None), None);
        assert!(c.validate(Some("a/cal.toml")).is_ok());
        let same = CalibrationConfig {
            refined_file: Some("a/cal.toml".into()),
            ..Default::default()
        };
        let e = same.validate(Some("a/cal.toml")).unwrap_err();
        assert!(e.contains("never overwrites"), "{e}");
        let fast = CalibrationConfig {
            max_change_per_min: 3.0,
            ..Default::default()
        };
        assert!(fast.validate(None).unwrap_err().contains("max_change_per_min"));
        let often = CalibrationConfig {
            save_every_min: 0.01,
            ..Default::default()
        };
        assert!(often.validate(None).unwrap_err().contains("save_every_min"));
    }
}
