//! Frames into the solver's stretches: per whisker the mean raw reading of
//! a stretch of frames (0.1 s by default) when every frame of it had a
//! usable one, unsaturated. `calibrate --from-flight` and the live
//! refinement ([`crate::core::refine`]) both sample the array this way.

use crate::core::pipeline::Frame;

/// Fewest frames a stretch needs.
pub const MIN_FRAMES: usize = 3;

/// A closed stretch: its index (time / length) and per whisker the mean raw
/// (bx, by, bz), mT, or `None` when a frame of it missed the whisker or
/// had it at full scale.
#[derive(Debug, Clone, PartialEq)]
pub struct Stretch {
    /// `time / length` of its frames.
    pub index: i64,
    /// Mean raw reading per whisker.
    pub raw: Vec<Option<[f64; 3]>>,
}

impl Stretch {
    /// The middle of the stretch, us, for stretches of `length_us`.
    pub fn middle_us(&self, length_us: u64) -> i64 {
        self.index * length_us as i64 + length_us as i64 / 2
    }
}

/// Sums frames into stretches of a fixed length.
#[derive(Debug, Clone)]
pub struct Stretches {
    length_us: u64,
    current: Option<i64>,
    count: usize,
    sum: Vec<[f64; 3]>,
    ok: Vec<bool>,
}

impl Stretches {
    /// For `n` whiskers, stretches of `length_us` (at least 1).
    pub fn new(n: usize, length_us: u64) -> Self {
        Self {
            length_us: length_us.max(1),
            current: None,
            count: 0,
            sum: vec![[0.0; 3]; n],
            ok: vec![true; n],
        }
    }

    /// The stretch length, us.
    pub fn length_us(&self) -> u64 {
        self.length_us
    }

    /// Add a frame at `t_us` (frames in time order); the stretch it closed,
    /// when it began a new one and the old one had [`MIN_FRAMES`].
    pub fn push(&mut self, t_us: i64, frame: &Frame) -> Option<Stretch> {
        let k = t_us.div_euclid(self.length_us as i64);
        let mut closed = None;
        if self.current != Some(k) {
            closed = self.close();
            self.current = Some(k);
        }
        self.count += 1;
        for (j, (sum, ok)) in self.sum.iter_mut().zip(self.ok.iter_mut()).enumerate() {
            let full = frame.full_scale.get(j).is_some_and(|f| f.is_some());
            match frame.samples.get(j).copied().flatten() {
                Some(s) if !full && s[0].is_finite() && s[1].is_finite() => {
                    for a in 0..3 {
                        sum[a] += s[a];
                    }
                }
                _ => *ok = false,
            }
        }
        closed
    }

    /// Close the stretch being summed (at the end of the frames).
    pub fn finish(&mut self) -> Option<Stretch> {
        let s = self.close();
        self.current = None;
        s
    }

    fn close(&mut self) -> Option<Stretch> {
        let index = self.current?;
        let count = self.count;
        let out = (count >= MIN_FRAMES).then(|| Stretch {
            index,
            raw: self
                .sum
                .iter()
                .zip(&self.ok)
                .map(|(s, &ok)| ok.then(|| s.map(|x| x / count as f64)))
                .collect(),
        });
        self.count = 0;
        self.sum.iter_mut().for_each(|s| *s = [0.0; 3]);
        self.ok.iter_mut().for_each(|o| *o = true);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(n: usize, v: Option<[f64; 3]>) -> Frame {
        let mut f = Frame::new(n);
        for s in f.samples.iter_mut() {
            *s = v;
        }
        f
    }

    #[test]
    fn stretches_average_and_drop_a_whisker_that_missed_a_frame() {
        let mut s = Stretches::new(2, 100_000);
        assert!(s.push(0, &frame(2, Some([1.0, 2.0, 3.0]))).is_none());
        assert!(s.push(10_000, &frame(2, Some([3.0, 4.0, 5.0]))).is_none());
        let mut f = frame(2, Some([5.0, 6.0, 7.0]));
        f.samples[1] = None;
        assert!(s.push(20_000, &f).is_none());
        let c = s.push(100_000, &frame(2, Some([0.0; 3]))).unwrap();
        assert_eq!(c.index, 0);
        assert_eq!(c.raw[0], Some([3.0, 4.0, 5.0]));
        assert_eq!(c.raw[1], None);
        assert_eq!(c.middle_us(100_000), 50_000);
        // One frame is too few.
        assert!(s.finish().is_none());
    }

    #[test]
    fn a_sample_at_full_scale_leaves_the_whisker_out_of_its_stretch() {
        let mut s = Stretches::new(1, 100_000);
        for t in 0..3 {
            let mut f = frame(1, Some([1.0, 1.0, 1.0]));
            if t == 1 {
                f.set_sample(0, [1.0, 1.0, 300.0], [false, false, true]);
            }
            s.push(t * 10_000, &f);
        }
        assert_eq!(s.finish().unwrap().raw[0], None);
    }
}
