//! The TOML config.
//!
//! ```toml
//! [array]
//! diameter_mm = 15.0
//! whiskers = [
//!   { id = 1, x_mm = -17.5, y_mm = 17.5 },
//!   { id = 2, x_mm = 17.5, y_mm = 17.5 },
//!   { id = 3, x_mm = -17.5, y_mm = -17.5 },
//!   { id = 4, x_mm = 17.5, y_mm = -17.5 },
//! ]
//!
//! [shadow]
//! k = 0.8                    # response ratio slope, 1 - k*occ
//!
//! [signal]
//! window = 5                 # moving-average window, samples
//! speed_exponent = 2.0       # |b| = (v / speed_mps)^exponent
//!
//! [estimator]
//! method = "auto"            # auto | single | method1 | method2
//! step3 = "drop_unshadowed"  # method1 step 3: drop_unshadowed | keep_all
//! amplitude = "auto"         # auto | unit | speed | matched
//! labels = "outlier"         # method2: outlier | weaker
//! refine = 1                 # method2 refinement passes
//! ```
//! Every table and key is optional; the defaults are the values above.
//! Unknown keys are errors.

use crate::estimator::{Method, MethodOptions};
use crate::geometry::{Geometry, GeometryError, WhiskerPos};
use crate::shadow::ShadowModel;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// `[array]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArrayConfig {
    /// Cylinder diameter, mm.
    #[serde(default = "default_diameter")]
    pub diameter_mm: f64,
    /// Whisker ids and positions.
    #[serde(default = "default_whiskers")]
    pub whiskers: Vec<WhiskerPos>,
}

fn default_diameter() -> f64 {
    15.0
}

fn default_whiskers() -> Vec<WhiskerPos> {
    Geometry::default_2x2().whiskers().to_vec()
}

impl Default for ArrayConfig {
    fn default() -> Self {
        Self {
            diameter_mm: default_diameter(),
            whiskers: default_whiskers(),
        }
    }
}

/// `[signal]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SignalConfig {
    /// Moving-average window, samples.
    pub window: usize,
    /// Exponent of the speed law.
    pub speed_exponent: f64,
}

impl Default for SignalConfig {
    fn default() -> Self {
        Self {
            window: 5,
            speed_exponent: 2.0,
        }
    }
}

/// `[estimator]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorConfig {
    /// The method.
    #[serde(default)]
    pub method: Method,
    /// Method 1 step 3.
    #[serde(default)]
    pub step3: crate::estimator::Step3,
    /// Amplitude of the predicted responses.
    #[serde(default)]
    pub amplitude: crate::estimator::Amplitude,
    /// Method 2 labels.
    #[serde(default)]
    pub labels: crate::estimator::Labels,
    /// Method 2 refinement passes.
    #[serde(default = "default_refine")]
    pub refine: u32,
}

fn default_refine() -> u32 {
    1
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        let o = MethodOptions::default();
        Self {
            method: Method::Auto,
            step3: o.step3,
            amplitude: o.amplitude,
            labels: o.labels,
            refine: o.refine,
        }
    }
}

impl EstimatorConfig {
    /// The method options.
    pub fn options(&self) -> MethodOptions {
        MethodOptions {
            step3: self.step3,
            amplitude: self.amplitude,
            labels: self.labels,
            refine: self.refine,
        }
    }
}

/// The whole config file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigFile {
    /// `[array]`.
    #[serde(default)]
    pub array: ArrayConfig,
    /// `[shadow]`.
    #[serde(default)]
    pub shadow: ShadowModel,
    /// `[signal]`.
    #[serde(default)]
    pub signal: SignalConfig,
    /// `[estimator]`.
    #[serde(default)]
    pub estimator: EstimatorConfig,
}

/// A validated config.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// The raw file contents (for writing back).
    pub file: ConfigFile,
    /// The validated geometry.
    pub geometry: Geometry,
}

/// Why a config is refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Could not read the file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// Not valid config TOML.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// What the parser said.
        message: String,
    },
    /// The `[array]` table is not a valid geometry.
    #[error("{path}: [array]: {source}")]
    Geometry {
        /// The file.
        path: String,
        /// The cause.
        source: GeometryError,
    },
    /// A value out of range.
    #[error("{path}: {message}")]
    Value {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
}

impl Config {
    /// Validate a parsed file; `path` names it in errors.
    pub fn from_file(file: ConfigFile, path: &str) -> Result<Self, ConfigError> {
        let geometry =
            Geometry::new(file.array.diameter_mm, file.array.whiskers.clone()).map_err(|source| {
                ConfigError::Geometry {
                    path: path.to_string(),
                    source,
                }
            })?;
        let value = |message: String| ConfigError::Value {
            path: path.to_string(),
            message,
        };
        if !(1..=1000).contains(&file.signal.window) {
            return Err(value(format!(
                "[signal] window must be 1..=1000, got {}",
                file.signal.window
            )));
        }
        let e = file.signal.speed_exponent;
        if !(e.is_finite() && e > 0.0) {
            return Err(value(format!(
                "[signal] speed_exponent must be positive, got {e}"
            )));
        }
        let k = file.shadow.k;
        if !(k.is_finite() && (0.0..1.0).contains(&k)) {
            return Err(value(format!("[shadow] k must be in [0, 1), got {k}")));
        }
        if file.estimator.refine > 100 {
            return Err(value(format!(
                "[estimator] refine must be at most 100, got {}",
                file.estimator.refine
            )));
        }
        Ok(Self { file, geometry })
    }

    /// Parse config TOML text.
    pub fn parse(text: &str, path: &str) -> Result<Self, ConfigError> {
        let file: ConfigFile = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_string(),
            message: e.to_string(),
        })?;
        Self::from_file(file, path)
    }

    /// Read and validate a config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: p.clone(),
            source,
        })?;
        Self::parse(&text, &p)
    }

    /// The default config: the paper's 2x2 and the paper's constants.
    pub fn default_config() -> Self {
        Self::from_file(ConfigFile::default(), "<default>").expect("default config is valid")
    }

    /// Serialise back to TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(&self.file).expect("config serialises")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_is_the_default() {
        let c = Config::parse("", "x.toml").unwrap();
        assert_eq!(c.geometry, Geometry::default_2x2());
        assert_eq!(c.file.signal.window, 5);
        assert_eq!(c.file.shadow.k, 0.8);
        assert_eq!(c.file.estimator.method, Method::Auto);
    }

    #[test]
    fn round_trips_and_reads_custom_arrays() {
        let text = r#"
            [array]
            diameter_mm = 10.0
            whiskers = [ { id = 5, x_mm = 0.0, y_mm = 0.0 }, { id = 6, x_mm = 40.0, y_mm = 0.0 },
                         { id = 7, x_mm = 20.0, y_mm = 34.6 } ]
            [estimator]
            method = "method2"
            labels = "weaker"
        "#;
        let c = Config::parse(text, "x.toml").unwrap();
        assert_eq!(c.geometry.len(), 3);
        assert_eq!(c.file.estimator.method, Method::Method2);
        let back = Config::parse(&c.to_toml(), "y.toml").unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn shipped_default_toml_is_the_default() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/default.toml");
        let c = Config::load(&path).unwrap();
        assert_eq!(c, Config::default_config());
    }

    #[test]
    fn errors_are_clear() {
        let e = Config::parse("[signal]\nwindow = 0\n", "c.toml").unwrap_err();
        assert_eq!(e.to_string(), "c.toml: [signal] window must be 1..=1000, got 0");
        let e = Config::parse(
            "[array]\nwhiskers = [ { id = 1, x_mm = 0.0, y_mm = 0.0 } ]\n",
            "c.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("needs 2 to 64 whiskers"), "{e}");
        let e = Config::parse("[estimator]\nmethod = \"magic\"\n", "c.toml").unwrap_err();
        assert!(e.to_string().starts_with("c.toml:"), "{e}");
        let e = Config::parse("[shadoww]\nk = 0.5\n", "c.toml").unwrap_err();
        assert!(e.to_string().contains("shadoww"), "{e}");
    }
}
