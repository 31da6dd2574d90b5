//! `flowshadow calibrate`: the paper's calibration as a guided sequence.
//!
//! Zero flow, then the calibration speed (5.5 m/s) toward +x, -x, +y and -y,
//! each whisker alone as the paper does it. Each step is the mean of N
//! seconds of raw readings; a **stability check** repeats a step (up to 3
//! times) whose per-whisker spread, the RMS distance of the (bx, by)
//! readings from their mean, is too large: over 0.5 mT with no flow, or over
//! 35 % of the deflection from zero with flow. The result is written in the
//! calibration format (`src/calibration.rs`) and checked by deriving it.
//!
//! Any source works through [`StepSource`]: the hardware (the user sets the
//! fan and presses Enter) or the simulated array, whose flows are set for
//! each step, so `calibrate` is tested against the simulator's own
//! calibration.

use crate::core::calibration::{Calibration, CalibrationError, CalibrationFile, WhiskerReadings};
use crate::core::geometry::Geometry;
use crate::core::pipeline::Frame;
use crate::sim::{ArraySim, Flow};

/// A calibration step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// No flow.
    Zero,
    /// Flow toward +x.
    PlusX,
    /// Flow toward -x.
    MinusX,
    /// Flow toward +y.
    PlusY,
    /// Flow toward -y.
    MinusY,
    /// Turntable step (`--turntable N`): the assembled array in one flow
    /// moving toward this heading, tenths of a degree.
    Turntable(i32),
}

/// The steps in order.
pub const STEPS: [Step; 5] = [Step::Zero, Step::PlusX, Step::MinusX, Step::PlusY, Step::MinusY];

impl Step {
    /// What the user is asked to do.
    pub fn instruction(&self, speed: f64) -> String {
        match self {
            Step::Zero => "no flow: shield the array from any draught".into(),
            Step::PlusX => format!("{speed} m/s flow moving toward +x (forward), each whisker alone"),
            Step::MinusX => format!("{speed} m/s flow moving toward -x (aft), each whisker alone"),
            Step::PlusY => format!("{speed} m/s flow moving toward +y (right), each whisker alone"),
            Step::MinusY => format!("{speed} m/s flow moving toward -y (left), each whisker alone"),
            Step::Turntable(t) => format!(
                "turntable: all whiskers in place, turn the array so that the {speed} m/s flow moves toward {:.1} deg (0 forward, 90 right)",
                *t as f64 / 10.0
            ),
        }
    }

    /// Flow heading, deg (none for zero).
    pub fn heading_deg(&self) -> Option<f64> {
        match self {
            Step::Zero => None,
            Step::PlusX => Some(0.0),
            Step::MinusX => Some(180.0),
            Step::PlusY => Some(90.0),
            Step::MinusY => Some(-90.0),
            Step::Turntable(t) => Some(crate::core::angle::wrap_deg(*t as f64 / 10.0)),
        }
    }
}

/// Where the readings of a step come from.
pub trait StepSource {
    /// Get ready for a step (prompt the user, or set the simulated flow).
    fn prepare(&mut self, step: Step, speed: f64) -> Result<(), String>;
    /// Collect `n` frames, calling `progress(done)` as they come.
    fn collect(&mut self, n: usize, progress: &mut dyn FnMut(usize)) -> Result<Vec<Frame>, String>;
}

/// The simulated array as a calibration source: each whisker alone (no
/// wakes), the step's flow set directly.
pub struct SimSteps {
    sim: ArraySim,
    flows: Vec<Flow>,
}

impl SimSteps {
    /// Over a simulated array.
    pub fn new(mut sim: ArraySim) -> Self {
        sim.set_wakes(false);
        Self { sim, flows: vec![] }
    }
}

impl StepSource for SimSteps {
    fn prepare(&mut self, step: Step, speed: f64) -> Result<(), String> {
        // The paper's steps: each whisker alone; the turntable: the array.
        self.sim.set_wakes(matches!(step, Step::Turntable(_)));
        self.flows = step
            .heading_deg()
            .map(|h| vec![Flow::deg(h, speed)])
            .unwrap_or_default();
        self.sim.settle(&self.flows);
        Ok(())
    }

    fn collect(&mut self, n: usize, progress: &mut dyn FnMut(usize)) -> Result<Vec<Frame>, String> {
        Ok((0..n)
            .map(|k| {
                progress(k + 1);
                self.sim.step(&self.flows)
            })
            .collect())
    }
}

/// Mean raw reading and (bx, by) spread of each whisker over frames.
pub fn step_stats(frames: &[Frame], geometry: &Geometry) -> Result<Vec<([f64; 3], f64)>, String> {
    (0..geometry.len())
        .map(|i| {
            let v: Vec<[f64; 3]> = frames
                .iter()
                .filter_map(|f| f.samples.get(i).copied().flatten())
                .collect();
            if v.is_empty() {
                return Err(format!(
                    "whisker {} gave no sample in this step (read failures, or Bx/By at the ADC's full scale: \
                     `flowshadow probe` tells)",
                    geometry.id(i)
                ));
            }
            let n = v.len() as f64;
            let mut m = [0.0; 3];
            for s in &v {
                for a in 0..3 {
                    m[a] += s[a] / n;
                }
            }
            let spread = (v
                .iter()
                .map(|s| (s[0] - m[0]).powi(2) + (s[1] - m[1]).powi(2))
                .sum::<f64>()
                / n)
                .sqrt();
            Ok((m, spread))
        })
        .collect()
}

/// Why a step is unstable, if it is: a spread over 0.5 mT, or with flow over
/// 35 % of the deflection from the zero step when that is larger.
pub fn unstable(
    step: Step,
    stats: &[([f64; 3], f64)],
    zero: Option<&[([f64; 3], f64)]>,
    geometry: &Geometry,
) -> Option<String> {
    for (i, (m, spread)) in stats.iter().enumerate() {
        let deflection = match (step, zero) {
            (Step::Zero, _) | (_, None) => 0.0,
            (_, Some(z)) => (m[0] - z[i].0[0]).hypot(m[1] - z[i].0[1]),
        };
        let limit = (0.35 * deflection).max(0.5);
        if *spread > limit {
            return Some(format!(
                "whisker {}: spread {spread:.2} mT over the {limit:.2} mT allowed",
                geometry.id(i)
            ));
        }
    }
    None
}

/// Why a turntable step is unsteady, if it is. In the assembled array the
/// shadowed whiskers sit in turbulent wakes and their readings spread by
/// nature; what matters is their mean, so the check is on its standard
/// error: over 0.1 mT, or over 5 % of the deflection from zero when that is
/// larger.
pub fn unsteady_mean(
    stats: &[([f64; 3], f64)],
    zero: &[([f64; 3], f64)],
    n: usize,
    geometry: &Geometry,
) -> Option<String> {
    for (i, (m, spread)) in stats.iter().enumerate() {
        let deflection = (m[0] - zero[i].0[0]).hypot(m[1] - zero[i].0[1]);
        let se = spread / (n.max(1) as f64).sqrt();
        let limit = (0.05 * deflection).max(0.1);
        if se > limit {
            return Some(format!(
                "whisker {}: the mean wanders by {se:.3} mT, over the {limit:.3} mT allowed",
                geometry.id(i)
            ));
        }
    }
    None
}

/// Why calibrating failed.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// The source failed.
    #[error("{0}")]
    Source(String),
    /// A step stayed unstable.
    #[error("step {step:?} stayed unstable after 3 tries: {why}")]
    Unstable {
        /// The step.
        step: Step,
        /// Why.
        why: String,
    },
    /// The readings do not make a valid calibration.
    #[error(transparent)]
    Invalid(#[from] CalibrationError),
}

/// Run the sequence: `seconds` per step at `rate_hz`.
pub fn run(
    source: &mut dyn StepSource,
    geometry: &Geometry,
    speed: f64,
    seconds: f64,
    rate_hz: f64,
    mut report: impl FnMut(&str),
    mut progress: impl FnMut(Step, usize, usize),
) -> Result<CalibrationFile, CalibrateError> {
    let n = ((seconds * rate_hz).round() as usize).max(1);
    let mut results: Vec<Vec<([f64; 3], f64)>> = vec![];
    for step in STEPS {
        let zero = results.first().cloned();
        let (_, stats) = measure(
            source,
            step,
            speed,
            n,
            geometry,
            |stats| unstable(step, stats, zero.as_deref(), geometry),
            &mut report,
            &mut progress,
        )?;
        report(&format!("{step:?}: done ({n} samples)"));
        results.push(stats);
    }
    let whisker = (0..geometry.len())
        .map(|i| WhiskerReadings {
            id: geometry.id(i),
            zero: results[0][i].0,
            plus_x: Some(results[1][i].0),
            minus_x: Some(results[2][i].0),
            plus_y: Some(results[3][i].0),
            minus_y: Some(results[4][i].0),
            turntable: None,
            speed_scale: None,
        })
        .collect();
    let file = CalibrationFile {
        speed_mps: speed,
        whisker,
    };
    Calibration::from_file(&file, geometry)?;
    Ok(file)
}

/// Per whisker: mean raw reading and (bx, by) spread of a step.
pub type StepStats = Vec<([f64; 3], f64)>;

/// One step: prepare, collect `n` frames, and repeat (up to 3 tries) while
/// `check` finds the step unsteady. The frames and their statistics.
#[allow(clippy::too_many_arguments)]
fn measure(
    source: &mut dyn StepSource,
    step: Step,
    speed: f64,
    n: usize,
    geometry: &Geometry,
    check: impl Fn(&[([f64; 3], f64)]) -> Option<String>,
    report: &mut impl FnMut(&str),
    progress: &mut impl FnMut(Step, usize, usize),
) -> Result<(Vec<Frame>, StepStats), CalibrateError> {
    let mut tries = 0;
    loop {
        tries += 1;
        source.prepare(step, speed).map_err(CalibrateError::Source)?;
        let frames = source
            .collect(n, &mut |k| progress(step, k, n))
            .map_err(CalibrateError::Source)?;
        // Losses first: a whisker that gave no sample at all repeats the
        // step too.
        let (lost, notes) = losses(&frames, geometry, !matches!(step, Step::Turntable(_)));
        for note in notes {
            report(&format!("{step:?}: {note}"));
        }
        let why = match lost {
            Some(why) => why,
            None => {
                let stats = step_stats(&frames, geometry).map_err(CalibrateError::Source)?;
                match check(&stats) {
                    None => return Ok((frames, stats)),
                    Some(why) => why,
                }
            }
        };
        if tries >= 3 {
            return Err(CalibrateError::Unstable { step, why });
        }
        report(&format!("{step:?}: unstable ({why}); repeating"));
    }
}

/// What a step's frames lost, per whisker: a reason to repeat the step
/// when a whisker gave no sample in over 5 % of them (read failures, or
/// Bx or By at the ADC's full scale, whose samples the readers leave out:
/// the mean of the rest would be biased), and notes for the rest (fewer
/// samples lost; z missing or at full scale, which leaves the whisker's Bz
/// uncalibrated; noted only when `z_matters`: the turntable's steps do not
/// calibrate Bz).
pub fn losses(frames: &[Frame], geometry: &Geometry, z_matters: bool) -> (Option<String>, Vec<String>) {
    let (mut lost, mut notes) = (None, vec![]);
    let n = frames.len();
    for i in 0..geometry.len() {
        let got: Vec<[f64; 3]> = frames
            .iter()
            .filter_map(|f| f.samples.get(i).copied().flatten())
            .collect();
        let missing = n - got.len();
        let no_z = got.iter().filter(|s| !s[2].is_finite()).count();
        let id = geometry.id(i);
        if missing * 20 > n {
            lost.get_or_insert_with(|| {
                format!(
                    "whisker {id} gave no sample in {missing} of {n} frames (read failures, or Bx/By at \
                     the ADC's full scale: `flowshadow probe` tells)"
                )
            });
        } else if missing > 0 {
            notes.push(format!("whisker {id}: no sample in {missing} of {n} frames"));
        }
        if no_z > 0 && z_matters {
            notes.push(format!(
                "whisker {id}: Bz missing or at full scale in {no_z} of {} samples: its Bz is left uncalibrated",
                got.len()
            ));
        }
    }
    (lost, notes)
}

/// The turntable steps (`--turntable N`, see [`crate::core::turntable`]) after
/// the paper's: `steps` headings evenly round the circle, `seconds` each;
/// the correction is fitted and written into `file`.
#[allow(clippy::too_many_arguments)]
pub fn run_turntable(
    source: &mut dyn StepSource,
    geometry: &Geometry,
    file: &mut CalibrationFile,
    steps: usize,
    seconds: f64,
    rate_hz: f64,
    mut report: impl FnMut(&str),
    mut progress: impl FnMut(Step, usize, usize),
) -> Result<crate::core::turntable::Turntable, CalibrateError> {
    let min = 4 * crate::core::turntable::HARMONICS;
    if steps < min {
        return Err(CalibrateError::Source(format!(
            "the turntable needs at least {min} steps, got {steps}"
        )));
    }
    let cal = Calibration::from_file(file, geometry)?;
    let n = ((seconds * rate_hz).round() as usize).max(1);
    let zero: Vec<([f64; 3], f64)> = (0..geometry.len())
        .map(|i| {
            (
                file.whisker
                    .iter()
                    .find(|w| w.id == geometry.id(i))
                    .map_or([0.0; 3], |w| w.zero),
                0.0,
            )
        })
        .collect();
    let mut points = vec![];
    for k in 0..steps {
        let step = Step::Turntable((3600.0 * k as f64 / steps as f64).round() as i32);
        let heading = step.heading_deg().expect("a turntable step has a heading");
        let (frames, _) = measure(
            source,
            step,
            file.speed_mps,
            n,
            geometry,
            |stats| unsteady_mean(stats, &zero, n, geometry),
            &mut report,
            &mut progress,
        )?;
        for (i, w) in cal.whiskers.iter().enumerate() {
            let v: Vec<_> = frames
                .iter()
                .filter_map(|f| f.samples.get(i).copied().flatten())
                .map(|raw| w.apply(&raw))
                .collect();
            if !v.is_empty() {
                points.push(crate::core::turntable::Step {
                    index: i,
                    heading_rad: heading.to_radians(),
                    mean: v.iter().sum::<nalgebra::Vector2<f64>>() / v.len() as f64,
                });
            }
        }
        report(&format!("turntable {heading:.1} deg: done ({n} samples)"));
    }
    let t = crate::core::turntable::Turntable::fit(&points, geometry.len());
    for (i, c) in t.whiskers.iter().enumerate() {
        if let Some(w) = file.whisker.iter_mut().find(|w| w.id == geometry.id(i)) {
            w.turntable = c.clone();
        }
    }
    let rms = t.rms_deg();
    for (i, d) in rms.iter().enumerate() {
        report(&format!(
            "whisker {}: heading correction RMS {d:.2} deg",
            geometry.id(i)
        ));
    }
    Calibration::from_file(file, geometry)?;
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::SimParams;

    /// A whisker missing from over 5 % of a step's frames makes it repeat;
    /// fewer, and a z missing (at full scale), are noted.
    #[test]
    fn lost_samples_repeat_a_step_or_are_noted() {
        let g = Geometry::default_2x2();
        let mut frames = vec![
            Frame {
                time_us: 0,
                samples: vec![Some([1.0, 2.0, 3.0]); 4],
                full_scale: vec![],
            };
            100
        ];
        assert_eq!(losses(&frames, &g, true), (None, vec![]));
        for f in &mut frames[..2] {
            f.samples[2] = None;
        }
        for f in &mut frames[10..13] {
            f.samples[3] = Some([1.0, 2.0, f64::NAN]);
        }
        let (lost, notes) = losses(&frames, &g, true);
        assert_eq!(lost, None);
        assert_eq!(
            notes,
            [
                "whisker 3: no sample in 2 of 100 frames",
                "whisker 4: Bz missing or at full scale in 3 of 100 samples: its Bz is left uncalibrated"
            ]
        );
        for f in &mut frames[50..56] {
            f.samples[1] = None;
        }
        assert_eq!(
            losses(&frames, &g, false).1,
            ["whisker 3: no sample in 2 of 100 frames"]
        );
        let (lost, _) = losses(&frames, &g, true);
        assert!(lost
            .unwrap()
            .starts_with("whisker 2 gave no sample in 6 of 100 frames"));
        // Every sample of a whisker lost: the error names both causes.
        for f in &mut frames {
            f.samples[0] = None;
        }
        let e = step_stats(&frames, &g).unwrap_err();
        assert!(
            e.contains("whisker 1 gave no sample") && e.contains("full scale"),
            "{e}"
        );
        // In a run: the step is repeated, and after 3 tries refused.
        struct Lossy {
            sim: SimSteps,
            lose_tries: usize,
            tries: usize,
        }
        impl StepSource for Lossy {
            fn prepare(&mut self, step: Step, speed: f64) -> Result<(), String> {
                self.sim.prepare(step, speed)
            }
            fn collect(&mut self, n: usize, progress: &mut dyn FnMut(usize)) -> Result<Vec<Frame>, String> {
                self.tries += 1;
                let mut f = self.sim.collect(n, progress)?;
                if self.tries <= self.lose_tries {
                    f.iter_mut().for_each(|f| f.samples[0] = None);
                }
                Ok(f)
            }
        }
        for (lose, ok) in [(2, true), (3, false)] {
            let mut src = Lossy {
                sim: SimSteps::new(ArraySim::new(g.clone(), SimParams::default(), 3)),
                lose_tries: lose,
                tries: 0,
            };
            let mut log = vec![];
            let got = run(
                &mut src,
                &g,
                5.5,
                0.2,
                100.0,
                |t| log.push(t.to_string()),
                |_, _, _| {},
            );
            assert_eq!(got.is_ok(), ok, "{log:?}");
            assert!(
                log[0].starts_with("Zero: unstable (whisker 1 gave no sample in 20 of 20"),
                "{log:?}"
            );
            if !ok {
                assert!(got
                    .unwrap_err()
                    .to_string()
                    .starts_with("step Zero stayed unstable after 3 tries"));
            }
        }
    }

    #[test]
    fn reproduces_the_simulators_own_calibration() {
        let g = Geometry::default_2x2();
        let own = ArraySim::new(g.clone(), SimParams::default(), 21).calibrate(1000);
        let mut src = SimSteps::new(ArraySim::new(g.clone(), SimParams::default(), 21));
        let mut log = vec![];
        let got = run(
            &mut src,
            &g,
            5.5,
            10.0,
            100.0,
            |l| log.push(l.to_string()),
            |_, _, _| {},
        )
        .unwrap();
        assert_eq!(log.len(), 5, "{log:?}");
        let a = Calibration::from_file(&own, &g).unwrap();
        let b = Calibration::from_file(&got, &g).unwrap();
        for (x, y) in a.whiskers.iter().zip(&b.whiskers) {
            assert!((x.offset - y.offset).norm() < 0.05, "{x:?} {y:?}");
            let rel = (x.matrix - y.matrix).norm() / x.matrix.norm();
            assert!(rel < 0.1, "matrix differs by {rel}");
        }
    }

    #[test]
    fn the_turntable_corrects_the_whiskers_headings() {
        let g = Geometry::default_2x2();
        let sim = ArraySim::new(g.clone(), SimParams::default(), 23);
        let mut probe = sim.clone();
        probe.reseed(99);
        let mut src = SimSteps::new(sim);
        let mut file = run(&mut src, &g, 5.5, 3.0, 100.0, |_| {}, |_, _, _| {}).unwrap();
        let mut log = vec![];
        let err = run_turntable(&mut src, &g, &mut file, 8, 1.0, 100.0, |_| {}, |_, _, _| {}).unwrap_err();
        assert!(err.to_string().contains("at least 16 steps"), "{err}");
        let t = run_turntable(
            &mut src,
            &g,
            &mut file,
            24,
            5.0,
            100.0,
            |l| log.push(l.to_string()),
            |_, _, _| {},
        )
        .unwrap();
        assert_eq!(log.len(), 24 + 4, "{log:?}");
        // Written into the file, and back through TOML.
        let back: CalibrationFile = toml::from_str(&file.to_toml()).unwrap();
        let cal = Calibration::from_file(&back, &g).unwrap();
        assert_eq!(cal.turntable.as_ref(), Some(&t));
        // On the assembled array at headings between the turntable's, the
        // corrected readings point closer to the flow.
        probe.set_wakes(true);
        let (mut raw_err, mut cor_err, mut n) = (0.0, 0.0, 0);
        for k in 0..36 {
            let h = crate::core::angle::wrap_deg(10.0 * k as f64 + 7.0);
            let flows = [Flow::deg(h, 6.5)];
            probe.settle(&flows);
            let mut sum = vec![nalgebra::Vector2::zeros(); g.len()];
            // 10 s a heading: the flow's own heading wobble averages out.
            for _ in 0..1000 {
                let f = probe.step(&flows);
                for (i, w) in cal.whiskers.iter().enumerate() {
                    sum[i] += w.apply(&f.samples[i].unwrap());
                }
            }
            for (i, b) in sum.iter().enumerate() {
                let b = *b / 1000.0;
                raw_err += crate::core::angle::diff_deg(crate::core::angle::heading_deg(&b), h).powi(2);
                let b = t.apply(i, b);
                cor_err += crate::core::angle::diff_deg(crate::core::angle::heading_deg(&b), h).powi(2);
                n += 1;
            }
        }
        let (raw, cor) = ((raw_err / n as f64).sqrt(), (cor_err / n as f64).sqrt());
        eprintln!("heading error of the mean readings: {raw:.2} deg raw, {cor:.2} deg corrected");
        assert!(cor < 0.5 * raw, "{raw} -> {cor}");
    }

    #[test]
    fn an_unsteady_step_is_repeated_then_refused() {
        struct Shaky(u32);
        impl StepSource for Shaky {
            fn prepare(&mut self, _: Step, _: f64) -> Result<(), String> {
                Ok(())
            }
            fn collect(&mut self, n: usize, _: &mut dyn FnMut(usize)) -> Result<Vec<Frame>, String> {
                self.0 += 1;
                Ok((0..n)
                    .map(|k| Frame {
                        time_us: k as u64,
                        samples: vec![Some([if k % 2 == 0 { 3.0 } else { -3.0 }, 0.0, 0.0]); 4],
                        full_scale: vec![],
                    })
                    .collect())
            }
        }
        let g = Geometry::default_2x2();
        let mut log = vec![];
        let e = run(
            &mut Shaky(0),
            &g,
            5.5,
            1.0,
            10.0,
            |l| log.push(l.to_string()),
            |_, _, _| {},
        )
        .unwrap_err();
        assert!(
            matches!(e, CalibrateError::Unstable { step: Step::Zero, .. }),
            "{e}"
        );
        assert_eq!(log.iter().filter(|l| l.contains("repeating")).count(), 2);
    }
}
