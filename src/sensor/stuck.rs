//! A whisker stuck at one reading.
//!
//! A Hall sensor read at 12 bits is never quiet: its noise (about 0.1 mT,
//! near one LSB of the TLE493D's full range) moves at least one axis by an
//! LSB within a few samples. A reading that stays exactly the same on all
//! three axes is one that is not being made any more: a sensor whose result
//! registers stopped updating while its frame counter runs, a bridge that
//! repeats its last sample, a bus that returns a cached value, or an axis
//! pinned at a rail. Such a whisker would feed the estimate a flow that
//! never changes, so it sits out (its samples are left out of the frame)
//! from the moment it is found until its reading changes again.
//!
//! [`StuckWatch`] applies to the frames of every source, after acquisition
//! and before the estimator. A reading is stuck when it has been the same
//! for [`StuckWatch::after_us`] (2 s by default, `[sensor] stuck_after_s`)
//! and at least [`MIN_SAMPLES`] samples, so a slow array does not call a
//! coincidence a fault.

use crate::core::pipeline::Frame;

/// Samples a reading must repeat before it can be stuck, however long they
/// took: at 12 bits and 0.1 mT of noise, ten identical three-axis readings
/// of a working sensor are far less likely than one in a million.
pub const MIN_SAMPLES: u32 = 10;

/// The default time a reading must stay the same to be stuck, us.
pub const DEFAULT_AFTER_US: u64 = 2_000_000;

/// A change of one whisker's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StuckChange {
    /// Whisker `index` (in frame order) has read the same for the whole
    /// window: it sits out from now.
    Stuck(usize),
    /// Its reading changed: it is back.
    Back(usize),
}

#[derive(Debug, Clone, Default)]
struct Whisker {
    /// The reading being watched and since when (us), and how many samples
    /// have repeated it.
    last: Option<([f64; 3], u64, u32)>,
    stuck: bool,
}

/// Watches every whisker of a frame for a reading that does not change.
#[derive(Debug, Clone)]
pub struct StuckWatch {
    /// How long a reading must stay the same, us (0: never stuck).
    pub after_us: u64,
    whiskers: Vec<Whisker>,
}

impl StuckWatch {
    /// A watch with this window, us (0 turns it off).
    pub fn new(after_us: u64) -> Self {
        Self {
            after_us,
            whiskers: vec![],
        }
    }

    /// Whether whisker `i` sits out now.
    pub fn is_stuck(&self, i: usize) -> bool {
        self.whiskers.get(i).is_some_and(|w| w.stuck)
    }

    /// Look at one frame: a stuck whisker's sample is taken out of it, and
    /// every change of state is appended to `changes`. A whisker with no
    /// sample in the frame keeps its state.
    pub fn observe(&mut self, frame: &mut Frame, changes: &mut Vec<StuckChange>) {
        if self.after_us == 0 {
            return;
        }
        let n = frame.samples.len();
        if self.whiskers.len() < n {
            self.whiskers.resize(n, Whisker::default());
        }
        for i in 0..n {
            // The reading as read: at a rail, the raw value the frame kept.
            let raw = match frame.full_scale.get(i).copied().flatten() {
                Some(f) => Some(f.raw_mt),
                None => frame.samples[i],
            };
            let Some(raw) = raw else { continue };
            let t = frame.time_us;
            let w = &mut self.whiskers[i];
            match &mut w.last {
                // A clock that went back starts the wait again.
                Some((r, since, count)) if *r == raw && *since <= t => {
                    *count = count.saturating_add(1);
                    if !w.stuck && *count >= MIN_SAMPLES && t - *since >= self.after_us {
                        w.stuck = true;
                        changes.push(StuckChange::Stuck(i));
                    }
                }
                _ => {
                    w.last = Some((raw, t, 1));
                    if w.stuck {
                        w.stuck = false;
                        changes.push(StuckChange::Back(i));
                    }
                }
            }
            if w.stuck {
                frame.samples[i] = None;
                if let Some(f) = frame.full_scale.get_mut(i) {
                    *f = None;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(t_us: u64, samples: &[Option<[f64; 3]>]) -> Frame {
        let mut f = Frame::new(samples.len());
        f.time_us = t_us;
        f.samples = samples.to_vec();
        f
    }

    #[test]
    fn a_constant_reading_sits_out_after_the_window_and_returns_when_it_moves() {
        let mut w = StuckWatch::new(DEFAULT_AFTER_US);
        let mut ch = vec![];
        let still = Some([1.0, 2.0, 3.0]);
        // 50 Hz: whisker 0 frozen, whisker 1 noisy.
        let mut found_at = None;
        for k in 0..200u64 {
            let t = k * 20_000;
            let noisy = Some([0.13 * (k % 3) as f64, 0.0, 0.0]);
            let mut f = frame(t, &[still, noisy]);
            w.observe(&mut f, &mut ch);
            if found_at.is_none() && !ch.is_empty() {
                found_at = Some(t);
            }
            if w.is_stuck(0) {
                assert_eq!(f.samples[0], None);
            } else {
                assert_eq!(f.samples[0], still);
            }
            assert_eq!(f.samples[1], noisy);
        }
        // Stuck at 2 s after the first sample, not before, and said once.
        assert_eq!(found_at, Some(2_000_000));
        assert_eq!(ch, vec![StuckChange::Stuck(0)]);
        // Moves: back at once, with its sample.
        let mut f = frame(4_000_000, &[Some([1.0, 2.13, 3.0]), None]);
        w.observe(&mut f, &mut ch);
        assert_eq!(ch, vec![StuckChange::Stuck(0), StuckChange::Back(0)]);
        assert_eq!(f.samples[0], Some([1.0, 2.13, 3.0]));
    }

    #[test]
    fn a_slow_array_needs_ten_samples_and_a_working_sensor_is_never_stuck() {
        // 1 Hz: 2 s pass after 3 samples, but ten are needed.
        let mut w = StuckWatch::new(DEFAULT_AFTER_US);
        let mut ch = vec![];
        for k in 0..10u64 {
            w.observe(&mut frame(k * 1_000_000, &[Some([0.5; 3])]), &mut ch);
            assert_eq!(ch.is_empty(), k < 9, "at sample {k}");
        }
        // The simulator's noise and quantisation: never stuck in 60 s.
        let mut sim = crate::sim::ArraySim::new(
            crate::core::geometry::Geometry::default_2x2(),
            crate::sim::SimParams::default(),
            7,
        );
        let mut w = StuckWatch::new(DEFAULT_AFTER_US);
        ch.clear();
        let flows = [crate::sim::Flow {
            heading_rad: 0.3,
            speed_mps: 0.0,
        }];
        let mut f = Frame::new(4);
        for k in 0..3000u64 {
            sim.step_into(&flows, &mut f);
            f.time_us = k * 20_000;
            w.observe(&mut f, &mut ch);
        }
        assert!(ch.is_empty(), "{ch:?}");
    }

    #[test]
    fn off_gaps_and_clock_steps() {
        let mut w = StuckWatch::new(0);
        let mut ch = vec![];
        for k in 0..500u64 {
            w.observe(&mut frame(k * 20_000, &[Some([1.0; 3])]), &mut ch);
        }
        assert!(ch.is_empty());
        // Missing samples keep the state; a clock that goes back restarts
        // the wait.
        let mut w = StuckWatch::new(DEFAULT_AFTER_US);
        for k in 0..60u64 {
            w.observe(&mut frame(k * 20_000, &[Some([1.0; 3])]), &mut ch);
            w.observe(&mut frame(k * 20_000 + 10_000, &[None]), &mut ch);
        }
        w.observe(&mut frame(5_000, &[Some([1.0; 3])]), &mut ch);
        for k in 1..99u64 {
            w.observe(&mut frame(5_000 + k * 20_000, &[Some([1.0; 3])]), &mut ch);
        }
        assert!(ch.is_empty(), "{ch:?}");
        w.observe(&mut frame(5_000 + 100 * 20_000, &[Some([1.0; 3])]), &mut ch);
        assert_eq!(ch, vec![StuckChange::Stuck(0)]);
    }
}
