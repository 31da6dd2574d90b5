//! The fault watch's settings, `[sensor.fault]` ([`super`] says what each
//! does in the test).

use serde::{Deserialize, Serialize};

/// Settings of the fault watch (`[sensor.fault]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultOptions {
    /// How often the whiskers are judged, Hz.
    pub rate_hz: f64,
    /// The sliding window of residuals, s.
    pub window_s: f64,
    /// Fewest samples in a whisker's window for a verdict.
    pub min_samples: usize,
    /// Fewest whiskers reading for a judgement (4: on the 2x2 the watch
    /// names one whisker at most; with three, each leave-one-out fit rests
    /// on two whiskers, too few to judge a third by).
    pub min_whiskers: usize,
    /// The samples must span at least this, s.
    pub min_span_s: f64,
    /// Slowest free-stream airflow judged, m/s (slower, the readings are
    /// mostly noise).
    pub min_airflow_mps: f64,
    /// Fastest local airflow at any whisker judged, m/s (faster, the
    /// response is compressed and near its peak).
    pub max_airflow_mps: f64,
    /// Noise floor of a residual, calibrated units per axis (1 sigma).
    pub noise: f64,
    /// Model error proportional to the reading (calibration, the
    /// cylinders' angular drag bias), fraction of `|b|` (1 sigma).
    pub rel_error: f64,
    /// Model error in a wake, per unit of velocity deficit, fraction of
    /// `|b|` (1 sigma).
    pub wake_error: f64,
    /// Least `dchi2` for a verdict, in units of the healthy null (what a
    /// healthy whisker's window explains, learned in flight): the
    /// chi-square with two degrees of freedom that leaves a false verdict
    /// to chance `exp(-chi2 / 2)` per independent window.
    pub chi2: f64,
    /// Least `dchi2` by which one explanation must beat the other (both
    /// together against the other alone, in the same units) to tell the
    /// kind: the flow must have turned or changed speed enough in the
    /// window.
    pub kind_chi2: f64,
    /// What the noise settings' word on the healthy null (1) is worth,
    /// in seconds of judgements (at `rate_hz`) learned in flight.
    pub null_s: f64,
    /// Least turn for *heading turned*, deg.
    pub min_turn_deg: f64,
    /// Least gain error for *gain dropped/rose*, fraction.
    pub min_gain: f64,
    /// Least offset for *offset drifted*, calibrated units (fraction of the
    /// full response).
    pub min_offset: f64,
    /// A verdict must hold this long before the whisker is named, s.
    pub hold_s: f64,
    /// Time constant of each whisker's learned healthy residual, per
    /// heading bin, once the bin is judged, s of samples in the bin.
    pub baseline_s: f64,
    /// Samples a heading bin must have learned (their mean) before its
    /// residuals are judged.
    pub baseline_samples: u32,
}

impl Default for FaultOptions {
    fn default() -> Self {
        Self {
            rate_hz: 10.0,
            window_s: 8.0,
            min_samples: 25,
            min_whiskers: 4,
            min_span_s: 3.0,
            min_airflow_mps: 2.0,
            max_airflow_mps: 12.0,
            noise: 0.03,
            rel_error: 0.05,
            wake_error: 0.5,
            chi2: 25.0,
            kind_chi2: 9.0,
            null_s: 10.0,
            min_turn_deg: 8.0,
            min_gain: 0.2,
            min_offset: 0.03,
            hold_s: 1.0,
            baseline_s: 120.0,
            baseline_samples: 20,
        }
    }
}

impl FaultOptions {
    /// Check ranges (for configs); the message names the key.
    pub fn validate(&self) -> Result<(), String> {
        let ok = |v: f64, lo: f64, hi: f64| v.is_finite() && (lo..=hi).contains(&v);
        for (name, v, lo, hi) in [
            ("rate_hz", self.rate_hz, 0.1, 1000.0),
            ("window_s", self.window_s, 0.5, 600.0),
            ("min_span_s", self.min_span_s, 0.0, 600.0),
            ("min_airflow_mps", self.min_airflow_mps, 0.0, 100.0),
            ("max_airflow_mps", self.max_airflow_mps, 0.1, 100.0),
            ("noise", self.noise, 1e-6, 10.0),
            ("rel_error", self.rel_error, 0.0, 10.0),
            ("wake_error", self.wake_error, 0.0, 10.0),
            ("chi2", self.chi2, 0.0, 1e9),
            ("kind_chi2", self.kind_chi2, 0.0, 1e9),
            ("null_s", self.null_s, 0.0, 1e6),
            ("min_turn_deg", self.min_turn_deg, 0.0, 180.0),
            ("min_gain", self.min_gain, 0.0, 10.0),
            ("min_offset", self.min_offset, 0.0, 10.0),
            ("hold_s", self.hold_s, 0.0, 600.0),
            ("baseline_s", self.baseline_s, 1.0, 1e6),
        ] {
            if !ok(v, lo, hi) {
                return Err(format!("[sensor.fault] {name} must be in {lo}..={hi}, got {v}"));
            }
        }
        if self.min_airflow_mps >= self.max_airflow_mps {
            return Err("[sensor.fault] min_airflow_mps must be below max_airflow_mps".into());
        }
        if self.min_span_s > self.window_s {
            return Err("[sensor.fault] min_span_s must not exceed window_s".into());
        }
        if !(3..=64).contains(&self.min_whiskers) {
            return Err(format!(
                "[sensor.fault] min_whiskers must be in 3..=64, got {}",
                self.min_whiskers
            ));
        }
        if !(2..=100_000).contains(&self.min_samples) {
            return Err(format!(
                "[sensor.fault] min_samples must be in 2..=100000, got {}",
                self.min_samples
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_are_checked() {
        assert!(FaultOptions::default().validate().is_ok());
        let bad = FaultOptions {
            min_airflow_mps: 13.0,
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().contains("min_airflow_mps"));
        let bad = FaultOptions {
            noise: 0.0,
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().contains("noise"));
    }
}
