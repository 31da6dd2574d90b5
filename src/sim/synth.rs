//! Recordings generated from the paper's own response model.
//!
//! This is not the physical simulator: responses here are exactly the
//! paper's additive `1 - k*occ` model, so the estimators' golden tests, the
//! benchmarks and the shipped sample recording have a known answer. Each
//! whisker's Hall sensor gets its own offset, gain, axis misalignment and
//! cross-talk, a Bz that grows with the deflection, and Gaussian noise.

use crate::core::calibration::{CalibrationFile, WhiskerReadings};
use crate::core::geometry::Geometry;
use crate::core::pipeline::Frame;
use crate::core::shadow::ShadowModel;
use crate::core::signal::SpeedLaw;
use crate::io::recording::Phi1Row;
use crate::sim::rng::Rng;
use nalgebra::{Matrix2, Vector2};

/// A Hall sensor's raw response: `raw_xy = offset + a * b`, `bz = offset_z + bz_gain*|b|^2`
/// (the field's z part changes with the square of the magnet's tilt).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorModel {
    /// Raw reading with no flow, mT.
    pub offset: [f64; 3],
    /// Raw (bx, by) per calibrated unit, mT.
    pub a: Matrix2<f64>,
    /// Bz change at one calibrated unit of deflection, mT.
    pub bz_gain: f64,
}

impl SensorModel {
    /// Raw reading for a calibrated response `b`.
    pub fn raw(&self, b: &Vector2<f64>) -> [f64; 3] {
        let r = self.a * b;
        [
            self.offset[0] + r.x,
            self.offset[1] + r.y,
            self.offset[2] + self.bz_gain * b.norm_squared(),
        ]
    }

    /// A plausible sensor: offsets within 3 mT, gains 2.5-3.5 mT per unit,
    /// axes within 5 deg, cross-talk within 8 %.
    pub fn random(rng: &mut Rng) -> Self {
        let rot = rng.range(-5.0, 5.0).to_radians();
        let (s, c) = rot.sin_cos();
        let gx = rng.range(2.5, 3.5);
        let gy = rng.range(2.5, 3.5);
        let xt = rng.range(-0.08, 0.08);
        let a = Matrix2::new(c, -s, s, c) * Matrix2::new(gx, xt * gy, xt * gx, gy);
        Self {
            offset: [rng.range(-3.0, 3.0), rng.range(-3.0, 3.0), rng.range(20.0, 40.0)],
            a,
            bz_gain: rng.range(-0.6, -0.2),
        }
    }
}

/// The calibration the paper's procedure would measure on these sensors
/// (each whisker alone, so unshadowed: 1.0 along each axis).
pub fn calibration_file(geometry: &Geometry, sensors: &[SensorModel], speed_mps: f64) -> CalibrationFile {
    let whisker = geometry
        .whiskers()
        .iter()
        .zip(sensors)
        .map(|(w, s)| WhiskerReadings {
            id: w.id,
            zero: s.raw(&Vector2::zeros()),
            plus_x: Some(s.raw(&Vector2::new(1.0, 0.0))),
            minus_x: Some(s.raw(&Vector2::new(-1.0, 0.0))),
            plus_y: Some(s.raw(&Vector2::new(0.0, 1.0))),
            minus_y: Some(s.raw(&Vector2::new(0.0, -1.0))),
            turntable: None,
            speed_scale: None,
        })
        .collect();
    CalibrationFile { speed_mps, whisker }
}

/// Flows held constant for a while.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    /// Flow 1 heading, degrees.
    pub phi1_deg: f64,
    /// Flow 1 speed, m/s.
    pub v1_mps: f64,
    /// Flow 2 heading, degrees (`None`: one flow only).
    pub phi2_deg: Option<f64>,
    /// Flow 2 speed, m/s.
    pub v2_mps: f64,
    /// Duration, s.
    pub seconds: f64,
}

/// A generator of recordings from the paper's model.
#[derive(Debug, Clone)]
pub struct Synth {
    /// Array geometry.
    pub geometry: Geometry,
    /// Response model.
    pub shadow: ShadowModel,
    /// Speed law (speed to calibrated amplitude).
    pub speed_law: SpeedLaw,
    /// One per whisker.
    pub sensors: Vec<SensorModel>,
    /// Sample rate, Hz.
    pub rate_hz: f64,
    /// Per-axis Gaussian noise, mT.
    pub noise_mt: f64,
}

impl Synth {
    /// Random sensors for `geometry` from `seed`.
    pub fn new(geometry: Geometry, seed: u64, rate_hz: f64, noise_mt: f64) -> Self {
        let mut rng = Rng::new(seed);
        let sensors = (0..geometry.len())
            .map(|_| SensorModel::random(&mut rng))
            .collect();
        Self {
            geometry,
            shadow: ShadowModel::default(),
            speed_law: SpeedLaw::default(),
            sensors,
            rate_hz,
            noise_mt,
        }
    }

    /// Generate the segments: calls `frame` for each sample and returns the
    /// phi1 rows (one per segment, with v1).
    pub fn generate(&self, segments: &[Segment], seed: u64, mut frame: impl FnMut(&Frame)) -> Vec<Phi1Row> {
        let mut rng = Rng::new(seed);
        let period_us = 1e6 / self.rate_hz;
        let mut f = Frame::new(self.geometry.len());
        let mut k: u64 = 0;
        let mut t0: f64 = 0.0;
        let mut rows = Vec::new();
        for s in segments {
            rows.push(Phi1Row {
                time_us: (t0 * 1e6).round() as u64,
                phi1_deg: Some(s.phi1_deg),
                v1_mps: Some(s.v1_mps),
            });
            let mut flows = vec![(s.phi1_deg.to_radians(), self.speed_law.magnitude(s.v1_mps))];
            if let Some(p2) = s.phi2_deg {
                flows.push((p2.to_radians(), self.speed_law.magnitude(s.v2_mps)));
            }
            let resp = self.shadow.array_response(&self.geometry, &flows);
            let t1 = t0 + s.seconds;
            while (k as f64) * period_us < t1 * 1e6 - 1e-6 {
                f.time_us = ((k as f64) * period_us).round() as u64;
                for (i, slot) in f.samples.iter_mut().enumerate() {
                    let mut raw = self.sensors[i].raw(&resp[i]);
                    for v in raw.iter_mut() {
                        *v += self.noise_mt * rng.normal();
                    }
                    *slot = Some(raw);
                }
                frame(&f);
                k += 1;
            }
            t0 = t1;
        }
        rows
    }

    /// The calibration file for these sensors.
    pub fn calibration(&self) -> CalibrationFile {
        calibration_file(&self.geometry, &self.sensors, self.speed_law.speed_mps)
    }
}

/// The segments of the shipped sample: a single flow, then the paper's
/// crossing flows at phi1 = 0 and 15 deg, 2 s each.
pub fn sample_segments() -> Vec<Segment> {
    let seg = |phi1_deg, v1_mps, phi2_deg, v2_mps| Segment {
        phi1_deg,
        v1_mps,
        phi2_deg,
        v2_mps,
        seconds: 2.0,
    };
    vec![
        seg(0.0, 6.5, None, 0.0),
        seg(0.0, 6.5, Some(90.0), 8.3),
        seg(0.0, 6.5, Some(-90.0), 8.3),
        seg(0.0, 5.2, Some(135.0), 7.3),
        seg(15.0, 5.2, Some(105.0), 7.3),
        seg(15.0, 6.5, Some(150.0), 8.3),
    ]
}

/// Write the sample recording into `dir`: `array.csv`, `calibration.toml`,
/// `phi1.csv` and `truth.csv` (one row per segment). Same seed, same bytes.
pub fn write_sample(dir: &std::path::Path, seed: u64) -> std::io::Result<()> {
    use std::io::Write;
    std::fs::create_dir_all(dir)?;
    let segments = sample_segments();
    let synth = Synth::new(Geometry::default_2x2(), seed, 100.0, 0.05);
    let file = std::io::BufWriter::new(std::fs::File::create(dir.join("array.csv"))?);
    let mut w = crate::io::recording::ArrayWriter::new(file, &synth.geometry)?;
    w.comment(&format!(
        "flowshadow sample: the paper's response model, 100 Hz, 0.05 mT noise, seed {seed}"
    ))?;
    let mut err = None;
    let rows = synth.generate(&segments, seed, |f| {
        if let Err(e) = w.write(f) {
            err.get_or_insert(e);
        }
    });
    if let Some(e) = err {
        return Err(e);
    }
    w.flush()?;
    std::fs::write(dir.join("calibration.toml"), synth.calibration().to_toml())?;
    let mut p = std::io::BufWriter::new(std::fs::File::create(dir.join("phi1.csv"))?);
    writeln!(p, "time_us,phi1_deg,v1_mps")?;
    for r in rows {
        let phi1 = r.phi1_deg.map(|v| v.to_string()).unwrap_or_default();
        let v1 = r.v1_mps.map(|v| v.to_string()).unwrap_or_default();
        writeln!(p, "{},{phi1},{v1}", r.time_us)?;
    }
    p.flush()?;
    let mut t = std::io::BufWriter::new(std::fs::File::create(dir.join("truth.csv"))?);
    writeln!(t, "segment,t0_us,t1_us,phi1_deg,phi2_deg,v1_mps,v2_mps")?;
    let mut t0: f64 = 0.0;
    for (i, s) in segments.iter().enumerate() {
        let t1 = t0 + s.seconds;
        let phi2 = s.phi2_deg.map(|p| p.to_string()).unwrap_or_default();
        let v2 = if s.phi2_deg.is_some() {
            s.v2_mps.to_string()
        } else {
            String::new()
        };
        let (a, b) = ((t0 * 1e6).round() as u64, (t1 * 1e6).round() as u64);
        writeln!(t, "{i},{a},{b},{},{phi2},{},{v2}", s.phi1_deg, s.v1_mps)?;
        t0 = t1;
    }
    t.flush()
}
