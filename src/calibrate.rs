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

use crate::calibration::{Calibration, CalibrationError, CalibrationFile, WhiskerReadings};
use crate::geometry::Geometry;
use crate::pipeline::Frame;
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
                return Err(format!("whisker {} gave no sample in this step", geometry.id(i)));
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
        let mut tries = 0;
        loop {
            tries += 1;
            source.prepare(step, speed).map_err(CalibrateError::Source)?;
            let frames = source
                .collect(n, &mut |k| progress(step, k, n))
                .map_err(CalibrateError::Source)?;
            let stats = step_stats(&frames, geometry).map_err(CalibrateError::Source)?;
            match unstable(step, &stats, results.first().map(|v| &v[..]), geometry) {
                None => {
                    report(&format!("{step:?}: done ({n} samples)"));
                    results.push(stats);
                    break;
                }
                Some(why) if tries < 3 => report(&format!("{step:?}: unstable ({why}); repeating")),
                Some(why) => return Err(CalibrateError::Unstable { step, why }),
            }
        }
    }
    let whisker = (0..geometry.len())
        .map(|i| WhiskerReadings {
            id: geometry.id(i),
            zero: results[0][i].0,
            plus_x: results[1][i].0,
            minus_x: results[2][i].0,
            plus_y: results[3][i].0,
            minus_y: results[4][i].0,
        })
        .collect();
    let file = CalibrationFile {
        speed_mps: speed,
        whisker,
    };
    Calibration::from_file(&file, geometry)?;
    Ok(file)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::SimParams;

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
