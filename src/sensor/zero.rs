//! `flowshadow calibrate --zero`: the ground start.
//!
//! With no airflow (motors off, the array covered) each whisker's raw
//! reading is its offset. [`measure`] averages `--seconds` of frames from
//! any [`StepSource`] (the hardware, or the simulated array with no flow)
//! and refuses readings that are not still; [`zero_only`] makes a new
//! calibration file of them (each whisker only `id` and `zero`: the start
//! of `calibrate --from-flight`), and [`rezero`] moves an existing file's
//! offsets, each whisker's directional readings moved along by the same
//! delta, so its matrix and z gain stay as they were (re-zeroing after a
//! temperature change).
//!
//! ## Still enough
//! The TLE493D's noise is about [`HALL_NOISE_MT`] per axis. Per whisker and
//! per axis (bx, by) the readings are refused when
//! - their standard deviation exceeds [`MAX_STD_MT`] (3 times the noise:
//!   airflow, vibration or a loose magnet), or
//! - the mean of the second half of the samples differs from the first
//!   half's by more than [`DRIFT_SE`] standard errors of that difference
//!   plus [`DRIFT_FLOOR_MT`] (a draught rising or falling, motors spinning
//!   up, a temperature drift during the average), or
//! - the whisker gave no sample in over 5 % of the frames
//!   ([`losses`](super::calibrate::losses), as the bench steps).
//!
//! Bz is averaged over its finite samples (none: `nan`, as a Bz at full
//! scale in a bench step) but not checked: the offsets the estimators use
//! are (bx, by).

use super::calibrate::{losses, Step, StepSource};
use crate::core::calibration::{CalibrationFile, WhiskerReadings};
use crate::core::geometry::Geometry;
use crate::core::pipeline::Frame;

/// The TLE493D's noise per axis, mT (1 sigma; the simulator's default
/// `noise_mt`).
pub const HALL_NOISE_MT: f64 = 0.1;

/// Largest standard deviation of a whisker's bx or by with no flow, mT:
/// 3 times [`HALL_NOISE_MT`].
pub const MAX_STD_MT: f64 = 0.3;

/// Standard errors the two halves' means may differ by.
pub const DRIFT_SE: f64 = 4.0;

/// What the two halves' means may differ by on top of [`DRIFT_SE`]
/// standard errors, mT: half the noise, for a long average's tiny
/// standard error.
pub const DRIFT_FLOOR_MT: f64 = 0.05;

/// Fewest frames an average may have (enough for two halves to compare).
pub const MIN_FRAMES: usize = 20;

/// What to do when the readings are refused.
const AGAIN: &str = "cover the array, motors off, and run again";

/// One whisker's readings with no flow.
#[derive(Debug, Clone, PartialEq)]
pub struct WhiskerZero {
    /// Whisker id.
    pub id: u32,
    /// Mean raw reading (bx, by, bz), mT; bz `nan` when it had no finite
    /// sample.
    pub mean: [f64; 3],
    /// Standard deviation of bx and by, mT.
    pub std_mt: [f64; 2],
    /// Second half's mean minus the first's, bx and by, mT.
    pub drift_mt: [f64; 2],
    /// What the drift may be, bx and by, mT.
    pub drift_limit_mt: [f64; 2],
    /// Samples averaged.
    pub samples: usize,
}

/// Mean and standard deviation of a series.
fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
    (m, var.sqrt())
}

impl WhiskerZero {
    /// Statistics of a whisker's samples, in time order (none without
    /// samples).
    pub fn of(id: u32, samples: &[[f64; 3]]) -> Option<Self> {
        if samples.is_empty() {
            return None;
        }
        let mut w = Self {
            id,
            mean: [0.0; 3],
            std_mt: [0.0; 2],
            drift_mt: [0.0; 2],
            drift_limit_mt: [DRIFT_FLOOR_MT; 2],
            samples: samples.len(),
        };
        let half = samples.len() / 2;
        for a in 0..2 {
            let v: Vec<f64> = samples.iter().map(|s| s[a]).collect();
            (w.mean[a], w.std_mt[a]) = mean_std(&v);
            if half > 0 {
                let ((m1, s1), (m2, s2)) = (mean_std(&v[..half]), mean_std(&v[half..]));
                let se = (s1 * s1 / half as f64 + s2 * s2 / (v.len() - half) as f64).sqrt();
                w.drift_mt[a] = m2 - m1;
                w.drift_limit_mt[a] = DRIFT_SE * se + DRIFT_FLOOR_MT;
            }
        }
        let z: Vec<f64> = samples.iter().map(|s| s[2]).filter(|z| z.is_finite()).collect();
        w.mean[2] = if z.is_empty() { f64::NAN } else { mean_std(&z).0 };
        Some(w)
    }

    /// Refused when noisy or drifting (see the module docs).
    pub fn check(&self) -> Result<(), ZeroError> {
        for (a, axis) in ["bx", "by"].into_iter().enumerate() {
            if !(self.std_mt[a] <= MAX_STD_MT) {
                return Err(ZeroError::Noisy {
                    id: self.id,
                    axis,
                    std_mt: self.std_mt[a],
                });
            }
            if !(self.drift_mt[a].abs() <= self.drift_limit_mt[a]) {
                return Err(ZeroError::Drift {
                    id: self.id,
                    axis,
                    drift_mt: self.drift_mt[a],
                    limit_mt: self.drift_limit_mt[a],
                });
            }
        }
        Ok(())
    }
}

/// The array's readings with no flow.
#[derive(Debug, Clone, PartialEq)]
pub struct Zero {
    /// Per whisker, in geometry order.
    pub whiskers: Vec<WhiskerZero>,
    /// Frames collected.
    pub frames: usize,
    /// Over how long, s.
    pub seconds: f64,
}

/// Why the zero was refused.
#[derive(Debug, thiserror::Error)]
pub enum ZeroError {
    /// The source failed, or too few frames were asked for.
    #[error("{0}")]
    Source(String),
    /// A whisker gave too few samples.
    #[error("{0}: {AGAIN}")]
    Lost(String),
    /// A whisker's readings spread too much.
    #[error(
        "whisker {id}: {axis} varies by {std_mt:.3} mT (standard deviation), over the {MAX_STD_MT} mT \
         the sensor's noise allows: airflow or vibration; {AGAIN}"
    )]
    Noisy {
        /// Whisker id.
        id: u32,
        /// `bx` or `by`.
        axis: &'static str,
        /// Its standard deviation, mT.
        std_mt: f64,
    },
    /// A whisker's mean moved during the average.
    #[error(
        "whisker {id}: the mean {axis} moved by {drift_mt:+.3} mT between the first and second half, over \
         the {limit_mt:.3} mT the noise allows: airflow, motors spinning or a temperature drift; {AGAIN}"
    )]
    Drift {
        /// Whisker id.
        id: u32,
        /// `bx` or `by`.
        axis: &'static str,
        /// Second half's mean minus the first's, mT.
        drift_mt: f64,
        /// What it may be, mT.
        limit_mt: f64,
    },
    /// The existing calibration file does not fit the array.
    #[error("{0}")]
    File(String),
}

/// The zero of frames already collected (pure): each whisker's statistics,
/// checked.
pub fn of_frames(frames: &[Frame], geometry: &Geometry, seconds: f64) -> Result<Zero, ZeroError> {
    let whiskers = (0..geometry.len())
        .map(|i| -> Result<WhiskerZero, ZeroError> {
            let v: Vec<[f64; 3]> = frames
                .iter()
                .filter_map(|f| f.samples.get(i).copied().flatten())
                .collect();
            let w = WhiskerZero::of(geometry.id(i), &v)
                .ok_or_else(|| ZeroError::Lost(format!("whisker {} gave no sample", geometry.id(i))))?;
            w.check()?;
            Ok(w)
        })
        .collect::<Result<_, _>>()?;
    Ok(Zero {
        whiskers,
        frames: frames.len(),
        seconds,
    })
}

/// Collect `seconds` of frames at `rate_hz` with no flow and average them.
/// `report` gets the notes on lost samples.
pub fn measure(
    source: &mut dyn StepSource,
    geometry: &Geometry,
    seconds: f64,
    rate_hz: f64,
    mut report: impl FnMut(&str),
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Zero, ZeroError> {
    let n = (seconds * rate_hz).round();
    if !(n >= MIN_FRAMES as f64) {
        return Err(ZeroError::Source(format!(
            "the zero needs at least {MIN_FRAMES} frames: {seconds} s at {rate_hz} Hz is {n}"
        )));
    }
    let n = n as usize;
    source.prepare(Step::Zero, 0.0).map_err(ZeroError::Source)?;
    let frames = source
        .collect(n, &mut |k| progress(k, n))
        .map_err(ZeroError::Source)?;
    let (lost, notes) = losses(&frames, geometry, true);
    for note in notes {
        report(&note);
    }
    if let Some(why) = lost {
        return Err(ZeroError::Lost(why));
    }
    of_frames(&frames, geometry, seconds)
}

/// A new, zero-only calibration file: each whisker only its `id` and `zero`.
pub fn zero_only(zero: &Zero, speed_mps: f64) -> CalibrationFile {
    CalibrationFile {
        speed_mps,
        whisker: zero
            .whiskers
            .iter()
            .map(|w| WhiskerReadings {
                id: w.id,
                zero: w.mean,
                plus_x: None,
                minus_x: None,
                plus_y: None,
                minus_y: None,
                speed_scale: None,
                turntable: None,
            })
            .collect(),
    }
}

/// How far a whisker's offset moved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Moved {
    /// Whisker id.
    pub id: u32,
    /// New zero minus old, (bx, by, bz), mT; bz 0 when it was kept.
    pub delta_mt: [f64; 3],
    /// Bz was kept as it was: the new or the old zero's bz is not finite.
    pub z_kept: bool,
}

impl Moved {
    /// How far (bx, by) moved, mT.
    pub fn xy_mt(&self) -> f64 {
        self.delta_mt[0].hypot(self.delta_mt[1])
    }
}

/// Move an existing file's offsets to `zero`: every reading of a whisker
/// (its zero and its directional readings) by the same delta, the rest
/// (speed, speed scales, turntable) kept. The file must hold each whisker
/// of the array once, and no other.
pub fn rezero(file: &mut CalibrationFile, zero: &Zero) -> Result<Vec<Moved>, ZeroError> {
    for r in &file.whisker {
        let n = file.whisker.iter().filter(|o| o.id == r.id).count();
        if n > 1 {
            return Err(ZeroError::File(format!(
                "whisker {} is calibrated {n} times",
                r.id
            )));
        }
        if !zero.whiskers.iter().any(|w| w.id == r.id) {
            return Err(ZeroError::File(format!(
                "whisker {} is calibrated but not in the array config",
                r.id
            )));
        }
    }
    zero.whiskers
        .iter()
        .map(|w| {
            let r = file.whisker.iter_mut().find(|r| r.id == w.id).ok_or_else(|| {
                ZeroError::File(format!(
                    "whisker {} of the array has no calibration (write a new file with another --out)",
                    w.id
                ))
            })?;
            let z_kept = !(w.mean[2].is_finite() && r.zero[2].is_finite());
            let delta_mt = [
                w.mean[0] - r.zero[0],
                w.mean[1] - r.zero[1],
                if z_kept { 0.0 } else { w.mean[2] - r.zero[2] },
            ];
            for v in [
                Some(&mut r.zero),
                r.plus_x.as_mut(),
                r.minus_x.as_mut(),
                r.plus_y.as_mut(),
                r.minus_y.as_mut(),
            ]
            .into_iter()
            .flatten()
            {
                for (x, d) in v.iter_mut().zip(delta_mt) {
                    *x += d;
                }
            }
            // The zero's (bx, by) exactly as measured, not old + (new - old).
            r.zero[0] = w.mean[0];
            r.zero[1] = w.mean[1];
            Ok(Moved {
                id: w.id,
                delta_mt,
                z_kept,
            })
        })
        .collect()
}

/// The comment line saying where a zero came from.
pub fn header(zero: &Zero) -> String {
    let spread = zero.whiskers.iter().map(|w| w.std_mt[0].max(w.std_mt[1]));
    let drift = zero
        .whiskers
        .iter()
        .map(|w| w.drift_mt[0].abs().max(w.drift_mt[1].abs()));
    format!(
        "# zero: flowshadow calibrate --zero, {} frames over {} s, spread (bx, by) up to {:.3} mT, \
         halves apart by up to {:.3} mT",
        zero.frames,
        zero.seconds,
        spread.fold(0.0, f64::max),
        drift.fold(0.0, f64::max),
    )
}

/// The file's text: `header`, then the comment lines that opened the old
/// text (but an older zero's), then the TOML.
pub fn render(file: &CalibrationFile, header: &str, old: Option<&str>) -> String {
    let mut out = format!("{header}\n");
    for l in old
        .unwrap_or("")
        .lines()
        .take_while(|l| l.trim_start().starts_with('#'))
        .filter(|l| !l.starts_with("# zero:"))
    {
        out.push_str(l);
        out.push('\n');
    }
    out.push_str(&file.to_toml());
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::calibration::{derive, Calibration};
    use crate::sim::rng::Rng;
    use crate::sim::{ArraySim, SimParams};

    /// Frames whose whisker `i` reads `base[i]` plus `noise` (1 sigma) plus
    /// `ramp(k)` on bx at frame `k`.
    fn frames(n: usize, noise: f64, ramp: impl Fn(usize, usize) -> f64) -> Vec<Frame> {
        let mut rng = Rng::new(7);
        (0..n)
            .map(|k| Frame {
                time_us: 10_000 * k as u64,
                samples: (0..4)
                    .map(|i| {
                        let b = [1.0 + i as f64, -2.0 * i as f64, 30.0];
                        Some([
                            b[0] + noise * rng.normal() + ramp(i, k),
                            b[1] + noise * rng.normal(),
                            b[2] + noise * rng.normal(),
                        ])
                    })
                    .collect(),
                full_scale: vec![],
            })
            .collect()
    }

    #[test]
    fn the_noise_is_the_simulators() {
        assert_eq!(HALL_NOISE_MT, SimParams::default().noise_mt);
    }

    #[test]
    fn still_readings_are_averaged() {
        let g = Geometry::default_2x2();
        let z = of_frames(&frames(500, 0.1, |_, _| 0.0), &g, 5.0).unwrap();
        assert_eq!(z.frames, 500);
        for (i, w) in z.whiskers.iter().enumerate() {
            assert_eq!(w.id, g.id(i));
            assert_eq!(w.samples, 500);
            let want = [1.0 + i as f64, -2.0 * i as f64, 30.0];
            // Within 4 standard errors (0.1 / sqrt(500) = 0.0045 mT).
            for (m, want) in w.mean.iter().zip(want) {
                assert!((m - want).abs() < 0.018, "{w:?}");
            }
            assert!(w.std_mt.iter().all(|s| (s - 0.1).abs() < 0.02), "{w:?}");
        }
        let h = header(&z);
        assert!(
            h.starts_with("# zero: flowshadow calibrate --zero, 500 frames over 5 s"),
            "{h}"
        );
    }

    #[test]
    fn a_drifting_whisker_is_refused() {
        let g = Geometry::default_2x2();
        // Whisker 3's bx rises by 0.3 mT over the average: its halves are
        // 0.15 mT apart, its spread (0.13 mT) within the limit but its
        // mean not (0.09 mT allowed).
        let f = frames(500, 0.1, |i, k| if i == 2 { 0.3 * k as f64 / 500.0 } else { 0.0 });
        let e = of_frames(&f, &g, 5.0).unwrap_err();
        assert!(
            matches!(
                e,
                ZeroError::Drift {
                    id: 3,
                    axis: "bx",
                    ..
                }
            ),
            "{e}"
        );
        let m = e.to_string();
        assert!(
            m.contains("whisker 3") && m.contains("cover the array, motors off, and run again"),
            "{m}"
        );
        // A tenth of that passes.
        let f = frames(
            500,
            0.1,
            |i, k| if i == 2 { 0.03 * k as f64 / 500.0 } else { 0.0 },
        );
        of_frames(&f, &g, 5.0).unwrap();
    }

    #[test]
    fn a_noisy_whisker_is_refused() {
        let g = Geometry::default_2x2();
        // Whisker 2 flutters by +-0.4 mT (a draught), no drift.
        let f = frames(500, 0.1, |i, k| {
            if i == 1 {
                if k % 2 == 0 {
                    0.4
                } else {
                    -0.4
                }
            } else {
                0.0
            }
        });
        let e = of_frames(&f, &g, 5.0).unwrap_err();
        assert!(
            matches!(
                e,
                ZeroError::Noisy {
                    id: 2,
                    axis: "bx",
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("over the 0.3 mT"), "{e}");
        // Noise over 3 times the sensor's, everywhere.
        assert!(matches!(
            of_frames(&frames(500, 0.35, |_, _| 0.0), &g, 5.0),
            Err(ZeroError::Noisy { id: 1, .. })
        ));
    }

    #[test]
    fn a_whisker_without_samples_is_refused() {
        let g = Geometry::default_2x2();
        let mut f = frames(100, 0.1, |_, _| 0.0);
        f.iter_mut().for_each(|f| f.samples[3] = None);
        let e = of_frames(&f, &g, 1.0).unwrap_err();
        assert!(e.to_string().starts_with("whisker 4 gave no sample"), "{e}");
        // Through `measure`, the loss rule of the bench steps.
        struct Given(Vec<Frame>);
        impl StepSource for Given {
            fn prepare(&mut self, step: Step, _: f64) -> Result<(), String> {
                assert_eq!(step, Step::Zero);
                Ok(())
            }
            fn collect(&mut self, n: usize, _: &mut dyn FnMut(usize)) -> Result<Vec<Frame>, String> {
                Ok(self.0[..n].to_vec())
            }
        }
        let e = measure(&mut Given(f), &g, 1.0, 100.0, |_| {}, &mut |_, _| {}).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("whisker 4 gave no sample in 100 of 100"),
            "{e}"
        );
        let e = measure(&mut Given(vec![]), &g, 0.1, 100.0, |_| {}, &mut |_, _| {}).unwrap_err();
        assert!(e.to_string().contains("at least 20 frames"), "{e}");
    }

    /// On the simulated array with no flow: the offsets of its builds.
    #[test]
    fn measures_the_simulators_offsets() {
        let g = Geometry::default_2x2();
        let sim = ArraySim::new(g.clone(), SimParams::default(), 5);
        let truth: Vec<[f64; 3]> = sim.builds().iter().map(|b| b.offset).collect();
        let mut src = super::super::calibrate::SimSteps::new(sim);
        let z = measure(&mut src, &g, 5.0, 100.0, |_| {}, &mut |_, _| {}).unwrap();
        for (w, t) in z.whiskers.iter().zip(&truth) {
            for a in 0..3 {
                // 0.107 mT (noise and LSB) / sqrt(500): 0.005 mT; 5 of them.
                assert!((w.mean[a] - t[a]).abs() < 0.025, "{w:?} {t:?}");
            }
        }
    }

    #[test]
    fn an_existing_file_keeps_its_matrix() {
        let g = Geometry::default_2x2();
        let mut sim = ArraySim::new(g.clone(), SimParams::default(), 11);
        let mut file = sim.calibrate(300);
        file.whisker[2].speed_scale = Some(0.9);
        let before = file.clone();
        let old = Calibration::from_file(&file, &g).unwrap();
        let mut z = of_frames(&frames(500, 0.1, |_, _| 0.0), &g, 5.0).unwrap();
        // Whisker 4's Bz at full scale throughout: its Bz is kept.
        z.whiskers[3].mean[2] = f64::NAN;
        let moved = rezero(&mut file, &z).unwrap();
        for (((m, r), b), w) in moved
            .iter()
            .zip(&file.whisker)
            .zip(&before.whisker)
            .zip(&z.whiskers)
        {
            assert_eq!(m.id, r.id);
            assert_eq!(m.z_kept, r.id == 4);
            assert_eq!([r.zero[0], r.zero[1]], [w.mean[0], w.mean[1]]);
            let d = [
                w.mean[0] - b.zero[0],
                w.mean[1] - b.zero[1],
                if m.z_kept { 0.0 } else { w.mean[2] - b.zero[2] },
            ];
            assert!((m.xy_mt() - d[0].hypot(d[1])).abs() < 1e-12);
            // Every reading moved by the same delta.
            for (new, old) in [
                (r.zero, b.zero),
                (r.plus_x.unwrap(), b.plus_x.unwrap()),
                (r.minus_x.unwrap(), b.minus_x.unwrap()),
                (r.plus_y.unwrap(), b.plus_y.unwrap()),
                (r.minus_y.unwrap(), b.minus_y.unwrap()),
            ] {
                for a in 0..3 {
                    assert!((new[a] - old[a] - d[a]).abs() < 1e-9, "{new:?} {old:?} {d:?}");
                }
            }
            assert_eq!((r.speed_scale, &r.turntable), (b.speed_scale, &b.turntable));
        }
        // The matrix and z gain kept, only the offset changed; and through
        // the written text.
        let text = render(
            &file,
            &header(&z),
            Some("# made on the bench\n# zero: an older one\nspeed_mps = 5.5\n"),
        );
        assert!(
            text.starts_with("# zero: flowshadow calibrate --zero, 500 frames"),
            "{text}"
        );
        assert!(
            text.contains("\n# made on the bench\n") && !text.contains("an older one"),
            "{text}"
        );
        let back: CalibrationFile = toml::from_str(&text).unwrap();
        assert_eq!(back, file);
        let new = Calibration::parse(&text, "cal.toml", &g).unwrap();
        for ((n, o), w) in new.whiskers.iter().zip(&old.whiskers).zip(&z.whiskers) {
            assert!(
                (n.matrix - o.matrix).norm() < 1e-9 * o.matrix.norm(),
                "{n:?} {o:?}"
            );
            assert_eq!(n.speed_scale, o.speed_scale);
            assert!((n.offset - nalgebra::Vector2::new(w.mean[0], w.mean[1])).norm() < 1e-12);
            match (n.z, o.z) {
                (Some(a), Some(b)) => {
                    assert!((a.gain_mt - b.gain_mt).abs() < 1e-9);
                    let want = if n.id == 4 { b.offset_mt } else { w.mean[2] };
                    assert!((a.offset_mt - want).abs() < 1e-9);
                }
                (a, b) => assert_eq!(a.is_some(), b.is_some()),
            }
        }
        assert_eq!(derive(&file.whisker[0]).unwrap().matrix, new.whiskers[0].matrix);
    }

    #[test]
    fn a_new_file_is_zero_only_and_an_unfitting_one_refused() {
        let g = Geometry::default_2x2();
        let z = of_frames(&frames(100, 0.1, |_, _| 0.0), &g, 1.0).unwrap();
        let file = zero_only(&z, 5.5);
        let text = render(&file, &header(&z), None);
        let back: CalibrationFile = toml::from_str(&text).unwrap();
        assert_eq!(back, file);
        assert!(!text.contains("plus_x"), "{text}");
        assert_eq!(
            back.whisker.iter().map(|w| w.id).collect::<Vec<_>>(),
            [1, 2, 3, 4]
        );
        let e = Calibration::parse(&text, "cal.toml", &g).unwrap_err();
        assert!(e.to_string().contains("has only a zero reading"), "{e}");
        // A zero-only file re-zeroed stays zero-only.
        let mut again = file.clone();
        rezero(&mut again, &z).unwrap();
        assert_eq!(again, file);
        let mut short = file.clone();
        short.whisker.pop();
        let e = rezero(&mut short, &z).unwrap_err().to_string();
        assert!(e.contains("whisker 4 of the array has no calibration"), "{e}");
        let mut extra = file.clone();
        extra.whisker[3].id = 9;
        let e = rezero(&mut extra, &z).unwrap_err().to_string();
        assert!(e.contains("whisker 9 is calibrated but not in the array"), "{e}");
        let mut twice = file;
        twice.whisker[3].id = 1;
        let e = rezero(&mut twice, &z).unwrap_err().to_string();
        assert!(e.contains("whisker 1 is calibrated 2 times"), "{e}");
    }
}
