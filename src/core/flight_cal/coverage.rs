//! What a flight shows of the array's calibration: the relative airflow's
//! headings (array frame) and speeds, and when that is too little, what to
//! fly.
//!
//! The calibration is over-determined only when the relative airflow
//! turns through the circle (so every whisker's axes and its shadows are
//! seen from every side) and spans the speeds (so the speed law's scale
//! shows in the sensor's compression, at 7 m/s and more). The rules:
//! - at least [`MIN_SAMPLES`] usable samples (airflow in range, the
//!   whiskers unsaturated);
//! - at least [`MIN_BINS`] of the 12 heading sectors of 30 deg, each with
//!   at least [`MIN_BIN_SHARE`] of the usable samples;
//! - at least [`MIN_FAST_SHARE`] of them at [`FAST_MPS`] or more, and
//!   speeds spanning [`MIN_SPEED_SPAN`].
//!
//! After the solve ([`check_solution`]) the answer must be determined: each
//! whisker's response matrix to [`MAX_RESPONSE_SIGMA`] (relative), its
//! speed scale to [`MAX_SCALE_SIGMA`], every wind to [`MAX_WIND_SIGMA`].

use super::{Options, Sample, Solution, SolveError};
use nalgebra::Vector2;

/// Fewest usable samples (about 0.1 s each: a minute of flight).
pub const MIN_SAMPLES: usize = 600;
/// Heading sectors of 30 deg.
pub const BINS: usize = 12;
/// Fewest sectors seen.
pub const MIN_BINS: usize = 10;
/// Share of the usable samples that makes a sector seen.
pub const MIN_BIN_SHARE: f64 = 0.01;
/// A fast sample, m/s.
pub const FAST_MPS: f64 = 7.0;
/// A slow sample, m/s.
pub const SLOW_MPS: f64 = 5.0;
/// The smallest span of airflow speeds, m/s.
pub const MIN_SPEED_SPAN: f64 = 3.0;
/// Share of the samples that must be fast.
pub const MIN_FAST_SHARE: f64 = 0.1;
/// Largest 1-sigma of a response matrix, relative.
pub const MAX_RESPONSE_SIGMA: f64 = 0.02;
/// Largest 1-sigma of a speed scale.
pub const MAX_SCALE_SIGMA: f64 = 0.03;
/// Largest 1-sigma of a wind component, m/s.
pub const MAX_WIND_SIGMA: f64 = 0.3;

/// What to fly, said whenever the flight falls short.
pub const ADVICE: &str = "in a steady wind of 3 m/s or more: yaw a full turn slowly (20 s or more) in hover, \
then, holding the nose in one direction, fly legs at 7-9 m/s in four directions at right angles, 10 s or more each";

/// The headings and speeds a flight showed.
#[derive(Debug, Clone, PartialEq)]
pub struct Coverage {
    /// Samples in all.
    pub samples: usize,
    /// Samples in range (airflow within the options', every whisker
    /// unsaturated in at least one).
    pub usable: usize,
    /// Usable samples per 30 deg sector of the relative airflow's heading
    /// (toward, array frame), sector `i` from `-180 + 30 i` deg.
    pub bins: [usize; BINS],
    /// Usable samples at [`FAST_MPS`] or more.
    pub fast: usize,
    /// Usable samples under [`SLOW_MPS`].
    pub slow: usize,
    /// Smallest and largest airflow of the usable samples, m/s.
    pub speed_range: (f64, f64),
    /// Samples below the options' smallest airflow, and above the largest.
    pub out_of_range: (usize, usize),
    /// The smallest and largest airflow allowed.
    pub allowed: (f64, f64),
}

impl Coverage {
    /// The coverage at the given winds (`windows[i]` is sample `i`'s).
    pub fn of(samples: &[Sample], winds: &[Vector2<f64>], windows: &[usize], opts: &Options) -> Self {
        let mut c = Coverage {
            samples: samples.len(),
            usable: 0,
            bins: [0; BINS],
            fast: 0,
            slow: 0,
            speed_range: (f64::INFINITY, 0.0),
            out_of_range: (0, 0),
            allowed: (opts.min_airflow, opts.max_airflow),
        };
        for (s, &w) in samples.iter().zip(windows) {
            if s.raw.iter().all(|r| r.is_none()) {
                continue;
            }
            let r = s.airflow(&winds[w.min(winds.len() - 1)]);
            let v = r.norm();
            if v < opts.min_airflow {
                c.out_of_range.0 += 1;
                continue;
            }
            if v > opts.max_airflow {
                c.out_of_range.1 += 1;
                continue;
            }
            c.usable += 1;
            let h = r.y.atan2(r.x).to_degrees();
            let b = (((h + 180.0) / 30.0).floor() as usize).min(BINS - 1);
            c.bins[b] += 1;
            c.fast += usize::from(v >= FAST_MPS);
            c.slow += usize::from(v < SLOW_MPS);
            c.speed_range = (c.speed_range.0.min(v), c.speed_range.1.max(v));
        }
        c
    }

    /// The sectors seen.
    pub fn seen(&self) -> usize {
        self.bins.iter().filter(|&&n| self.is_seen(n)).count()
    }

    fn is_seen(&self, n: usize) -> bool {
        n > 0 && n as f64 >= MIN_BIN_SHARE * self.usable as f64
    }

    /// The missing sectors, as "-180..-150, 30..60" (deg, toward, array frame).
    pub fn missing(&self) -> String {
        let mut out = vec![];
        let mut i = 0;
        while i < BINS {
            if self.is_seen(self.bins[i]) {
                i += 1;
                continue;
            }
            let from = i;
            while i < BINS && !self.is_seen(self.bins[i]) {
                i += 1;
            }
            out.push(format!("{}..{}", -180 + 30 * from as i32, -180 + 30 * i as i32));
        }
        out.join(", ")
    }

    /// One line: what was seen.
    pub fn summary(&self) -> String {
        let (lo, hi) = if self.usable > 0 {
            self.speed_range
        } else {
            (0.0, 0.0)
        };
        format!(
            "{} of {} samples usable (airflow {:.0}-{:.0} m/s; {} below, {} above); relative airflow headings: {} of {BINS} sectors of 30 deg{}; speeds {lo:.1}-{hi:.1} m/s, {} at {FAST_MPS} m/s or more, {} under {SLOW_MPS} m/s",
            self.usable,
            self.samples,
            self.allowed.0,
            self.allowed.1,
            self.out_of_range.0,
            self.out_of_range.1,
            self.seen(),
            if self.seen() < BINS { format!(" (missing {})", self.missing()) } else { String::new() },
            self.fast,
            self.slow
        )
    }

    /// Refuse a flight that cannot determine the calibration, saying what
    /// is missing and what to fly.
    pub fn check(&self) -> Result<(), SolveError> {
        let mut why = vec![];
        if self.usable < MIN_SAMPLES {
            why.push(format!(
                "only {} samples with the relative airflow in {:.0}-{:.0} m/s (need {MIN_SAMPLES}, about a minute); {} were slower, {} faster",
                self.usable, self.allowed.0, self.allowed.1, self.out_of_range.0, self.out_of_range.1
            ));
        }
        if self.seen() < MIN_BINS {
            why.push(format!(
                "the relative airflow came from {} of {BINS} sectors of 30 deg (need {MIN_BINS}); missing headings (toward, array frame, deg): {}",
                self.seen(),
                self.missing()
            ));
        }
        let need = (MIN_FAST_SHARE * self.usable as f64).ceil() as usize;
        if self.fast < need.max(1) {
            why.push(format!(
                "only {} samples at {FAST_MPS} m/s of airflow or more (need {}): the speed scale shows only at speed",
                self.fast,
                need.max(1)
            ));
        }
        let span = if self.usable > 0 {
            self.speed_range.1 - self.speed_range.0
        } else {
            0.0
        };
        if span < MIN_SPEED_SPAN {
            why.push(format!(
                "the airflow spanned {span:.1} m/s of speed only (need {MIN_SPEED_SPAN} m/s): hover and fly fast"
            ));
        }
        if why.is_empty() {
            Ok(())
        } else {
            Err(SolveError::Coverage(format!(
                "the flight cannot determine the calibration: {}. Fly: {ADVICE}",
                why.join("; ")
            )))
        }
    }
}

/// The message for a flight with too few samples at all.
pub fn too_short(n: usize) -> String {
    format!(
        "the flight cannot determine the calibration: {n} samples of array and telemetry together (need {MIN_SAMPLES}, about a minute). Fly: {ADVICE}"
    )
}

/// Refuse an answer that the flight does not determine.
pub fn check_solution(sol: &Solution) -> Result<(), SolveError> {
    let mut why = vec![];
    if !sol.condition.is_finite() {
        why.push("the normal matrix is singular".to_string());
    }
    for w in &sol.whiskers {
        if !(w.response_sigma_rel <= MAX_RESPONSE_SIGMA) {
            why.push(format!(
                "whisker {} response known to {:.1} % only (need {:.1} %)",
                w.id,
                100.0 * w.response_sigma_rel,
                100.0 * MAX_RESPONSE_SIGMA
            ));
        }
        if !(w.speed_scale_sigma <= MAX_SCALE_SIGMA) {
            why.push(format!(
                "whisker {} speed scale known to {:.3} only (need {MAX_SCALE_SIGMA}): fly faster",
                w.id, w.speed_scale_sigma
            ));
        }
    }
    for w in &sol.winds {
        if !(w.sigma_ne.max() <= MAX_WIND_SIGMA) {
            why.push(format!(
                "a wind known to {:.2} m/s only (need {MAX_WIND_SIGMA}): a longer --wind-window",
                w.sigma_ne.max()
            ));
        }
    }
    if why.is_empty() {
        Ok(())
    } else {
        Err(SolveError::Undetermined(format!(
            "{}; coverage: {}. Fly: {ADVICE}",
            why.join("; "),
            sol.coverage.summary()
        )))
    }
}
