//! Scenarios for the simulated array, and `flowshadow simulate`.
//!
//! A scenario is a geometry, `[sim]` parameters and a list of segments, each
//! holding its flows constant:
//!
//! ```toml
//! [array]                 # optional: the geometry (default: the paper's 2x2)
//! diameter_mm = 15.0
//! whiskers = [ { id = 1, x_mm = 0.0, y_mm = 0.0 }, { id = 2, x_mm = 35.0, y_mm = 0.0 } ]
//!
//! [sim]                   # optional: simulator parameters (see `sim::SimParams`)
//! noise_mt = 0.1
//!
//! [[segment]]
//! phi1_deg = 0.0          # flow 1 heading (toward), array frame
//! v1_mps = 6.5
//! phi2_deg = 90.0         # optional: a second flow
//! v2_mps = 8.3
//! seconds = 2.0
//! settle_s = 0.5          # optional (default 0.5): not scored
//! ```
//!
//! Named scenarios: `table1` (the paper's matrix), `sensor` (a single
//! whisker through 0-350 deg), `occlusion` (a pair at 35 mm rotated over
//! -30..30 deg), `spacing` (pairs at 30-50 mm, fully occluded).

use crate::core::geometry::{Geometry, WhiskerPos};
use crate::io::config::{ArrayConfig, Config, ConfigFile};
use crate::io::recording::ArrayWriter;
use crate::sim::{ArraySim, Flow, SimParams};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;

/// One segment of constant flows.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Segment {
    /// Flow 1 heading, deg.
    pub phi1_deg: f64,
    /// Flow 1 speed, m/s.
    pub v1_mps: f64,
    /// Flow 2 heading, deg.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phi2_deg: Option<f64>,
    /// Flow 2 speed, m/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub v2_mps: Option<f64>,
    /// Duration, s.
    pub seconds: f64,
    /// Settling time at the start, s (not scored).
    #[serde(default = "default_settle")]
    pub settle_s: f64,
}

fn default_settle() -> f64 {
    0.5
}

impl Segment {
    /// One flow.
    pub fn one(phi1_deg: f64, v1_mps: f64, seconds: f64, settle_s: f64) -> Self {
        Self {
            phi1_deg,
            v1_mps,
            phi2_deg: None,
            v2_mps: None,
            seconds,
            settle_s,
        }
    }

    /// Two flows.
    pub fn two(phi1_deg: f64, v1_mps: f64, phi2_deg: f64, v2_mps: f64, seconds: f64, settle_s: f64) -> Self {
        Self {
            phi1_deg,
            v1_mps,
            phi2_deg: Some(phi2_deg),
            v2_mps: Some(v2_mps),
            seconds,
            settle_s,
        }
    }

    /// The flows.
    pub fn flows(&self) -> Vec<Flow> {
        let mut f = vec![Flow::deg(self.phi1_deg, self.v1_mps)];
        if let (Some(p), Some(v)) = (self.phi2_deg, self.v2_mps) {
            f.push(Flow::deg(p, v));
        }
        f
    }

    /// `phi2 - phi1`, wrapped, when there is a flow 2.
    pub fn alpha_deg(&self) -> Option<f64> {
        self.phi2_deg
            .map(|p| crate::core::angle::wrap_deg(p - self.phi1_deg))
    }
}

/// A scenario file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    /// Geometry.
    #[serde(default)]
    pub array: ArrayConfig,
    /// Simulator parameters.
    #[serde(default)]
    pub sim: SimParams,
    /// Segments, in order.
    pub segment: Vec<Segment>,
}

/// A validated scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// Name (file name or the named scenario).
    pub name: String,
    /// Geometry.
    pub geometry: Geometry,
    /// Simulator parameters.
    pub sim: SimParams,
    /// Segments.
    pub segments: Vec<Segment>,
}

/// Why a scenario is refused.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// Could not read it.
    #[error("{path}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// Invalid.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// Neither a file nor a named scenario.
    #[error(
        "no scenario file {0:?}, and no named scenario of that name (table1, sensor, occlusion, spacing)"
    )]
    Unknown(String),
}

/// Names of the built-in scenarios.
pub const NAMED: [&str; 4] = ["table1", "sensor", "occlusion", "spacing"];

/// The paper's Table I matrix: phi1 in {0, 15}, alpha in {+-45, +-90,
/// +-135}, v1 in {5.2, 6.5}, v2 in {7.3, 8.3}.
pub fn table1_cells() -> Vec<(f64, f64, f64, f64)> {
    let mut v = vec![];
    for phi1 in [0.0, 15.0] {
        for alpha in [45.0, -45.0, 90.0, -90.0, 135.0, -135.0] {
            for v1 in [5.2, 6.5] {
                for v2 in [7.3, 8.3] {
                    v.push((phi1, alpha, v1, v2));
                }
            }
        }
    }
    v
}

fn pos(id: u32, x_mm: f64, y_mm: f64) -> WhiskerPos {
    WhiskerPos {
        id,
        x_mm,
        y_mm,
        channel: None,
    }
}

/// Two whiskers far enough apart (300 mm) never to shadow each other:
/// each is "a single whisker".
pub fn sensor_geometry() -> Geometry {
    Geometry::new(15.0, vec![pos(1, 0.0, -150.0), pos(2, 0.0, 150.0)]).expect("valid")
}

/// A pair along x at spacing `s_mm`: whisker 1 upstream of 2 for flow toward 0 deg.
pub fn pair_geometry(s_mm: f64) -> Geometry {
    Geometry::new(15.0, vec![pos(1, 0.0, 0.0), pos(2, s_mm, 0.0)]).expect("valid")
}

/// Spacings of the paper's spacing experiment, mm.
pub const SPACINGS: [f64; 5] = [30.0, 35.0, 40.0, 45.0, 50.0];

/// Pairs at each of [`SPACINGS`], 300 mm apart across the flow:
/// whiskers `2k+1` (upstream) and `2k+2`.
pub fn spacing_geometry() -> Geometry {
    let mut w = vec![];
    for (k, s) in SPACINGS.iter().enumerate() {
        let y = 300.0 * k as f64;
        w.push(pos(2 * k as u32 + 1, 0.0, y));
        w.push(pos(2 * k as u32 + 2, *s, y));
    }
    Geometry::new(15.0, w).expect("valid")
}

impl Scenario {
    /// A built-in scenario.
    pub fn named(name: &str) -> Option<Self> {
        let (geometry, segments) = match name {
            "table1" => (
                Geometry::default_2x2(),
                table1_cells()
                    .into_iter()
                    .map(|(p1, a, v1, v2)| {
                        Segment::two(p1, v1, crate::core::angle::wrap_deg(p1 + a), v2, 1.0, 0.5)
                    })
                    .collect(),
            ),
            "sensor" => (
                sensor_geometry(),
                (0..36)
                    .map(|k| Segment::one(crate::core::angle::wrap_deg(10.0 * k as f64), 6.5, 1.0, 0.5))
                    .collect(),
            ),
            "occlusion" => (
                pair_geometry(35.0),
                (-6..=6)
                    .map(|k| Segment::one(5.0 * k as f64, 6.5, 1.0, 0.5))
                    .collect(),
            ),
            "spacing" => (spacing_geometry(), vec![Segment::one(0.0, 6.5, 5.0, 0.5)]),
            _ => return None,
        };
        Some(Self {
            name: name.to_string(),
            geometry,
            sim: SimParams::default(),
            segments,
        })
    }

    /// A file path, or else a named scenario.
    pub fn load(spec: &str) -> Result<Self, ScenarioError> {
        let path = Path::new(spec);
        if !path.exists() {
            return Self::named(spec).ok_or_else(|| ScenarioError::Unknown(spec.to_string()));
        }
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            path: spec.to_string(),
            source,
        })?;
        Self::parse(&text, spec)
    }

    /// Parse scenario TOML.
    pub fn parse(text: &str, name: &str) -> Result<Self, ScenarioError> {
        let invalid = |message: String| ScenarioError::Invalid {
            path: name.to_string(),
            message,
        };
        let file: ScenarioFile = toml::from_str(text).map_err(|e| invalid(e.to_string()))?;
        let geometry = file
            .array
            .geometry()
            .map_err(|e| invalid(format!("[array]: {e}")))?;
        file.sim.validate().map_err(|e| invalid(e.to_string()))?;
        if file.segment.is_empty() {
            return Err(invalid("no [[segment]]".into()));
        }
        for (i, s) in file.segment.iter().enumerate() {
            let bad = |m: &str| invalid(format!("segment {}: {m}", i + 1));
            let finite = [s.phi1_deg, s.v1_mps, s.seconds, s.settle_s]
                .iter()
                .all(|v| v.is_finite());
            if !finite {
                return Err(bad("values must be finite"));
            }
            if s.v1_mps < 0.0 || s.v2_mps.is_some_and(|v| !(v.is_finite() && v >= 0.0)) {
                return Err(bad("speeds must be >= 0"));
            }
            if s.phi2_deg.is_some() != s.v2_mps.is_some() {
                return Err(bad("phi2_deg and v2_mps go together"));
            }
            if s.phi2_deg.is_some_and(|p| !p.is_finite()) {
                return Err(bad("phi2_deg must be finite"));
            }
            if !(s.seconds > 0.0 && s.settle_s >= 0.0 && s.settle_s < s.seconds) {
                return Err(bad("need seconds > 0 and 0 <= settle_s < seconds"));
            }
        }
        Ok(Self {
            name: name.to_string(),
            geometry,
            sim: file.sim,
            segments: file.segment,
        })
    }

    /// The config that goes with the scenario's recording.
    pub fn config(&self) -> Config {
        let file = ConfigFile {
            array: ArrayConfig::from_geometry(&self.geometry),
            ..Default::default()
        };
        Config::from_file(file, &self.name).expect("a scenario's geometry is a valid config")
    }
}

/// A segment's place in time, as written to `truth.csv`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimedSegment {
    /// Index.
    pub index: usize,
    /// Start, us.
    pub t0_us: u64,
    /// End (exclusive), us.
    pub t1_us: u64,
    /// Scored from, us.
    pub score_from_us: u64,
    /// The segment.
    pub segment: Segment,
}

/// Run segments through the simulator back to back, calling `frame` for
/// every sample with the segment it belongs to. The first segment starts
/// settled; later ones switch abruptly (their `settle_s` covers it).
pub fn run_segments(
    sim: &mut ArraySim,
    segments: &[Segment],
    mut frame: impl FnMut(&crate::core::pipeline::Frame, &TimedSegment),
) -> Vec<TimedSegment> {
    let period = sim.params().period_us();
    let mut out = Vec::with_capacity(segments.len());
    let mut f = crate::core::pipeline::Frame::new(sim.geometry().len());
    let mut t0 = sim.time_us() as f64;
    for (index, s) in segments.iter().enumerate() {
        let flows = s.flows();
        if index == 0 {
            sim.settle(&flows);
        }
        let t1 = t0 + s.seconds * 1e6;
        let ts = TimedSegment {
            index,
            t0_us: t0.round() as u64,
            t1_us: t1.round() as u64,
            score_from_us: (t0 + s.settle_s * 1e6).round() as u64,
            segment: *s,
        };
        while (sim.time_us() as f64) < t1 - period * 1e-3 {
            sim.step_into(&flows, &mut f);
            frame(&f, &ts);
        }
        out.push(ts);
        t0 = t1;
    }
    out
}

/// What `simulate` wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulateSummary {
    /// Frames in `array.csv`.
    pub frames: u64,
    /// Segments.
    pub segments: usize,
}

/// Calibration averaging per direction, samples (10 s at 100 Hz).
pub const CALIBRATION_SAMPLES: usize = 1000;

/// `flowshadow simulate`: write `array.csv`, `calibration.toml`,
/// `config.toml`, `phi1.csv` and `truth.csv` into `dir`.
pub fn simulate(scenario: &Scenario, seed: u64, dir: &Path) -> std::io::Result<SimulateSummary> {
    std::fs::create_dir_all(dir)?;
    let mut sim = ArraySim::new(scenario.geometry.clone(), scenario.sim, seed);
    let cal = sim.calibrate(CALIBRATION_SAMPLES);
    std::fs::write(dir.join("calibration.toml"), cal.to_toml())?;
    std::fs::write(
        dir.join("config.toml"),
        format!(
            "# flowshadow simulate --scenario {} --seed {seed}\n{}",
            scenario.name,
            scenario.config().to_toml()
        ),
    )?;
    // Same physical whiskers; the recording's clock starts at 0.
    sim.reset_clock();
    let file = std::io::BufWriter::new(std::fs::File::create(dir.join("array.csv"))?);
    let mut w = ArrayWriter::new(file, &scenario.geometry)?;
    w.comment(&format!(
        "flowshadow simulate --scenario {} --seed {seed}: raw Hall readings, mT",
        scenario.name
    ))?;
    let mut err = None;
    let mut frames = 0;
    let timed = run_segments(&mut sim, &scenario.segments, |f, _| {
        frames += 1;
        if let Err(e) = w.write(f) {
            err.get_or_insert(e);
        }
    });
    if let Some(e) = err {
        return Err(e);
    }
    w.flush()?;
    let mut p = std::io::BufWriter::new(std::fs::File::create(dir.join("phi1.csv"))?);
    writeln!(p, "time_us,phi1_deg,v1_mps")?;
    let mut t = std::io::BufWriter::new(std::fs::File::create(dir.join("truth.csv"))?);
    writeln!(
        t,
        "segment,t0_us,t1_us,score_from_us,phi1_deg,phi2_deg,v1_mps,v2_mps,alpha_deg"
    )?;
    let opt = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
    for ts in &timed {
        let s = &ts.segment;
        writeln!(p, "{},{},{}", ts.t0_us, s.phi1_deg, s.v1_mps)?;
        writeln!(
            t,
            "{},{},{},{},{},{},{},{},{}",
            ts.index,
            ts.t0_us,
            ts.t1_us,
            ts.score_from_us,
            s.phi1_deg,
            opt(s.phi2_deg),
            s.v1_mps,
            opt(s.v2_mps),
            opt(s.alpha_deg())
        )?;
    }
    p.flush()?;
    t.flush()?;
    Ok(SimulateSummary {
        frames,
        segments: timed.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn named_scenarios_exist() {
        for n in NAMED {
            let s = Scenario::named(n).unwrap();
            assert!(!s.segments.is_empty());
        }
        assert_eq!(Scenario::named("table1").unwrap().segments.len(), 48);
        assert!(Scenario::named("nope").is_none());
    }

    #[test]
    fn scenario_files_parse_and_refuse_nonsense() {
        let text = "[[segment]]\nphi1_deg = 10\nv1_mps = 5\nphi2_deg = 100\nv2_mps = 7\nseconds = 2\n";
        let s = Scenario::parse(text, "x.toml").unwrap();
        assert_eq!(s.segments[0].alpha_deg(), Some(90.0));
        assert_eq!(s.segments[0].settle_s, 0.5);
        let e = Scenario::parse(
            "[[segment]]\nphi1_deg = 10\nv1_mps = 5\nphi2_deg = 100\nseconds = 2\n",
            "x.toml",
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "x.toml: segment 1: phi2_deg and v2_mps go together"
        );
        let e =
            Scenario::parse("[[segment]]\nphi1_deg = 1\nv1_mps = -5\nseconds = 2\n", "x.toml").unwrap_err();
        assert!(e.to_string().contains("speeds must be >= 0"), "{e}");
        let e = Scenario::parse(
            "[sim]\nrate_hz = 0\n[[segment]]\nphi1_deg = 1\nv1_mps = 5\nseconds = 2\n",
            "x.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("rate_hz must be positive"), "{e}");
        assert!(matches!(
            Scenario::load("no-such-thing"),
            Err(ScenarioError::Unknown(_))
        ));
    }
}
