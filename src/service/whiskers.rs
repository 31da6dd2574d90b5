//! How many whiskers the estimate stands on, said when it changes.
//!
//! With a whisker or two out (dead, stuck, at the rail) the estimators go
//! on with the others, and their accuracy says how much was lost
//! (docs/reliability.md, "Whiskers out"): with three the wind is nearly as
//! good as with four; with two, fit1 and the triangle still hold (two
//! whiskers give four readings for flow 2's two unknowns) but fit2 refuses,
//! so no blind two-flow wind is made; with fewer than two there is no
//! wind. The ground station is told when the array drops to two, or below,
//! and when it is back, once a count has held for [`SETTLE_US`] (a whisker
//! at the rail for a frame or two is not news).

/// How long a new count must hold before it is said, us.
pub const SETTLE_US: u64 = 500_000;

/// The array's state by its whiskers in use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    /// Three or more (or all there are, with fewer configured).
    Enough,
    /// Two: winds with the triangle and fit1, no blind two-flow wind.
    Two,
    /// One or none: no wind.
    TooFew,
}

/// Watches the count of whiskers in each frame.
#[derive(Debug, Clone)]
pub struct LiveWatch {
    enough: usize,
    said: Level,
    pending: Option<(Level, u64)>,
}

impl LiveWatch {
    /// A watch over an array of `configured` whiskers.
    pub fn new(configured: usize) -> Self {
        Self {
            enough: configured.clamp(1, 3),
            said: Level::Enough,
            pending: None,
        }
    }

    /// The level last said.
    pub fn level(&self) -> Level {
        self.said
    }

    /// A frame with `live` whiskers at `t_us`: the new level and the
    /// count, when a change has held for [`SETTLE_US`].
    pub fn observe(&mut self, live: usize, t_us: u64) -> Option<(Level, usize)> {
        let level = match live {
            n if n >= self.enough => Level::Enough,
            2 => Level::Two,
            _ => Level::TooFew,
        };
        if level == self.said {
            self.pending = None;
            return None;
        }
        match self.pending {
            Some((l, since)) if l == level => {
                if t_us.saturating_sub(since) >= SETTLE_US {
                    self.said = level;
                    self.pending = None;
                    return Some((level, live));
                }
            }
            _ => self.pending = Some((level, t_us)),
        }
        None
    }

    /// The STATUSTEXT for a change to `level` with `live` whiskers.
    pub fn text(level: Level, live: usize) -> String {
        match level {
            Level::Enough => format!("flowshadow: {live} whiskers in use again"),
            Level::Two => "flowshadow: 2 whiskers left, no blind 2-flow wind".into(),
            Level::TooFew => format!("flowshadow: {live} whisker(s) left, no wind"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_change_is_said_once_it_holds_and_a_flicker_is_not() {
        let mut w = LiveWatch::new(4);
        let mut said = vec![];
        let mut feed = |w: &mut LiveWatch, live: usize, from_ms: u64, to_ms: u64| {
            for t in (from_ms..to_ms).step_by(10) {
                if let Some(c) = w.observe(live, t * 1000) {
                    said.push((t, c));
                }
            }
        };
        feed(&mut w, 4, 0, 1000);
        // A whisker out for 0.3 s: nothing.
        feed(&mut w, 3, 1000, 1300);
        feed(&mut w, 2, 1300, 1600);
        feed(&mut w, 4, 1600, 2000);
        // Two out for good: said after 0.5 s; then one; then all back.
        feed(&mut w, 2, 2000, 3000);
        feed(&mut w, 1, 3000, 4000);
        feed(&mut w, 4, 4000, 5000);
        assert_eq!(
            said,
            vec![
                (2500, (Level::Two, 2)),
                (3500, (Level::TooFew, 1)),
                (4500, (Level::Enough, 4))
            ]
        );
        assert!(LiveWatch::text(Level::Two, 2).len() <= 50);
        // An array of two is enough with its two.
        let mut two = LiveWatch::new(2);
        assert_eq!(two.observe(2, 0), None);
        assert_eq!(two.observe(2, 1_000_000), None);
        assert_eq!(two.level(), Level::Enough);
    }
}
