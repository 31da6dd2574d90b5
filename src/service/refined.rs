//! Writing the calibration refined in flight (`[calibration]
//! refine_in_flight`): beside the configured file, never over it
//! ([`crate::io::config::calibration::CalibrationConfig::refined_path`]),
//! atomically (a temporary file, then a rename), on disarm, every
//! `save_every_min` while armed, and at shutdown; only once the
//! calibration in use has moved. Each write replaces the last refined
//! file: a run refines what it loaded, so load the refined file to build
//! on it.

use super::core::refining::Refining;
use crate::io::config::Config;
use std::path::PathBuf;

/// The STATUSTEXT of a save (within 50 characters).
pub const SAVED_TEXT: &str = "flowshadow: refined calibration saved";
/// The STATUSTEXT of a failed save.
pub const NOT_SAVED_TEXT: &str = "flowshadow: refined calibration NOT saved";

/// When and where the refined calibration is written.
#[derive(Debug, Clone)]
pub struct RefinedSaver {
    path: PathBuf,
    original: Option<String>,
    every_us: u64,
    armed: Option<bool>,
    /// The last save, or when the vehicle armed.
    since_us: Option<u64>,
    /// The refinement's `applied` count at the last save.
    saved_at: u64,
    saves: u64,
}

impl RefinedSaver {
    /// The saver for `config`, when refinement is on and has a file to go
    /// to (`None` otherwise: the reason is logged).
    pub fn new(config: &Config) -> Option<Self> {
        let c = &config.file.calibration;
        if !c.refine_in_flight {
            return None;
        }
        let original = config.file.service.calibration.clone();
        let Some(path) = c.refined_path(original.as_deref()) else {
            tracing::warn!(
                "[calibration] refine_in_flight: the calibration is refined but not saved (no [service] calibration file to save beside: set [calibration] refined_file)"
            );
            return None;
        };
        tracing::info!(
            "[calibration] refine_in_flight: the refined calibration goes to {} (on disarm{}, and at shutdown); {} stays as it is",
            path.display(),
            if c.save_every_min > 0.0 {
                format!(", every {} min while armed", c.save_every_min)
            } else {
                String::new()
            },
            original.as_deref().unwrap_or("the sim's own calibration")
        );
        Some(Self {
            path,
            original,
            every_us: (c.save_every_min * 60e6) as u64,
            armed: None,
            since_us: None,
            saved_at: 0,
            saves: 0,
        })
    }

    /// The file written.
    pub fn path(&self) -> &std::path::Path {
        &self.path
    }

    /// Saves so far.
    pub fn saves(&self) -> u64 {
        self.saves
    }

    /// The autopilot's HEARTBEAT: why to save now (a disarm), if so.
    pub fn on_heartbeat(&mut self, armed: bool, now_us: u64) -> Option<&'static str> {
        let was = self.armed.replace(armed);
        match (was, armed) {
            (Some(true), false) => Some("disarmed"),
            (Some(false) | None, true) => {
                self.since_us = Some(now_us);
                None
            }
            _ => None,
        }
    }

    /// Once a second: why to save now (the period while armed), if so.
    pub fn due(&self, now_us: u64) -> Option<&'static str> {
        let periodic = self.every_us > 0
            && self.armed == Some(true)
            && self
                .since_us
                .is_some_and(|s| now_us.saturating_sub(s) >= self.every_us);
        periodic.then_some("periodic")
    }

    /// Write the calibration in use, when it moved since the last save:
    /// `Ok(false)` when there was nothing new to write.
    /// `faulty`: the whiskers found faulty in flight (said in the file:
    /// their values are from before the verdict).
    pub fn save(
        &mut self,
        refining: &Refining,
        why: &str,
        now_us: u64,
        faulty: &[u32],
    ) -> std::io::Result<bool> {
        self.since_us = Some(now_us);
        let stats = refining.stats();
        if stats.applied == self.saved_at {
            return Ok(false);
        }
        let (whiskers, wind) = refining.state();
        let file = refining.file();
        let mut text = String::new();
        text.push_str("# flowshadow run, [calibration] refine_in_flight: the calibration in use,\n");
        text.push_str(&format!(
            "# refined in flight from {} ({why}); load it with [service] calibration\n",
            self.original.as_deref().unwrap_or("the sim's own calibration")
        ));
        text.push_str(&format!(
            "# {} stretches of 0.1 s learnt from, {} paused, {} gusts left out; moved {} times\n",
            stats.updates,
            stats.paused.iter().sum::<u64>(),
            stats.gusts,
            stats.applied
        ));
        if let Some((w, s)) = wind {
            text.push_str(&format!(
                "# the filter's wind: {:.2} m/s from {:.0} deg (+-{s:.2} m/s)\n",
                w.norm(),
                crate::core::frames::from_deg(&w)
            ));
        }
        if !faulty.is_empty() {
            text.push_str(&format!(
                "# whiskers found faulty in this flight: {faulty:?}; their values are from before, and need a new calibration\n"
            ));
        }
        for (w, r) in whiskers.iter().zip(&file.whisker) {
            text.push_str(&format!(
                "# whisker {}: response +-{:.1} % (1 sigma), noise {:.2} mT\n",
                r.id,
                100.0 * w.response_sigma_rel,
                w.noise_mt
            ));
        }
        text.push_str(&file.to_toml());
        crate::io::calibration_file::write_atomic(&self.path, &text)?;
        self.saved_at = stats.applied;
        self.saves += 1;
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn it_saves_on_disarm_and_every_period_while_armed() {
        let mut c = Config::default_config();
        c.file.calibration.refine_in_flight = true;
        assert!(RefinedSaver::new(&c).is_none(), "no file to save beside");
        c.file.service.calibration = Some("/tmp/cal.toml".into());
        c.file.calibration.save_every_min = 1.0;
        let mut s = RefinedSaver::new(&c).unwrap();
        assert_eq!(s.path(), std::path::Path::new("/tmp/cal.refined.toml"));
        assert_eq!(s.on_heartbeat(false, 0), None);
        assert_eq!(s.due(100_000_000), None, "not armed");
        assert_eq!(s.on_heartbeat(true, 1_000_000), None);
        assert_eq!(s.due(30_000_000), None);
        assert_eq!(s.due(61_000_000), Some("periodic"));
        assert_eq!(s.on_heartbeat(true, 62_000_000), None);
        assert_eq!(s.on_heartbeat(false, 63_000_000), Some("disarmed"));
        assert_eq!(s.on_heartbeat(false, 64_000_000), None);
        assert_eq!(s.due(200_000_000), None);
    }
}
