//! The range guard: whether the airflow is past what the array can tell,
//! from the estimates, the z readings and samples at full scale.

use super::*;

impl Core {
    /// The fastest local flow an estimate's flows put at any whisker, m/s.
    pub(super) fn airflow(&self, e: &Estimate) -> Option<f64> {
        let flows: Vec<(f64, f64)> = [(e.phi1_deg, e.v1_mps), (e.phi2_deg, e.v2_mps)]
            .into_iter()
            .filter_map(|(p, v)| Some((p?.to_radians(), v?)))
            .collect();
        (!flows.is_empty()).then(|| self.forward.max_local_speed(&flows))
    }

    /// The airflow the z readings say, whatever the estimate (Bz keeps
    /// growing with the tilt past the in-plane response's peak and zero):
    /// each frame the fastest whisker's [`ForwardModel::speed_of_z`] when
    /// the second fastest is within 10 % of it, else the second fastest's
    /// (so that one whisker's z axis reading high, a Bz on its rail or a
    /// magnet knocked loose, cannot decide alone; one reading low, with
    /// only two whiskers with z, leaves the guard to the other speeds),
    /// averaged over the output window, as one frame's scatters with the
    /// whisker's oscillation. `None` with fewer than two z
    /// readings, or with `[fit] z_sigma = 0` (z off).
    pub(super) fn bz_airflow(&mut self, t: u64, readings: &[Reading]) -> Option<f64> {
        let from = t.saturating_sub(self.window_us);
        while self.bz_seen.front().is_some_and(|(at, _)| *at < from) {
            self.bz_seen.pop_front();
        }
        if self.fit0.options().z_sigma == 0.0 {
            return None;
        }
        let mut s: Vec<f64> = readings
            .iter()
            .filter_map(|r| r.z)
            .filter(|z| z.is_finite())
            .map(|z| self.forward.speed_of_z(z))
            .collect();
        if s.len() < 2 {
            return None;
        }
        s.sort_by(|a, b| b.total_cmp(a));
        // The fastest when the second agrees with it (within 10 %): one
        // whisker high alone is a fault, not the airflow.
        let now = if s[1] >= 0.9 * s[0] { s[0] } else { s[1] };
        self.bz_seen.push_back((t, now));
        Some(self.bz_seen.iter().map(|(_, s)| s).sum::<f64>() / self.bz_seen.len() as f64)
    }

    /// The airflow that samples no airflow in range gives say it is at
    /// least, m/s. Each such sample is evidence of a lower bound for its
    /// whisker ([`Core::note_full_scale`]). A whisker counts once it gave
    /// evidence in at least [`RAIL_FRAMES`] frames of the output window (one
    /// frame may be a glitch), its bound then the median of its frames'
    /// (the lower of the middle two; a single sample scatters with the
    /// whisker's oscillation); two whiskers must count (one alone may be a fault),
    /// and the second largest of their bounds is the airflow's. The range
    /// guard takes it only when past the limit ([`Core::rail_past`]).
    pub(super) fn rail_airflow(&self) -> Option<f64> {
        if self.rail_seen.is_empty() {
            return None;
        }
        // Per whisker, each frame's largest bound (entries in time order).
        let mut per: Vec<Vec<(u64, f64)>> = vec![vec![]; self.front.calibration().whiskers.len()];
        for &(at, i, s) in &self.rail_seen {
            let Some(p) = per.get_mut(i) else { continue };
            match p.last_mut() {
                Some(last) if last.0 == at => last.1 = last.1.max(s),
                _ => p.push((at, s)),
            }
        }
        let mut b: Vec<f64> = per
            .iter_mut()
            .filter(|p| p.len() >= RAIL_FRAMES)
            .map(|p| {
                p.sort_by(|a, b| b.1.total_cmp(&a.1));
                p[p.len() / 2].1
            })
            .collect();
        if b.len() < 2 {
            return None;
        }
        b.sort_by(|a, b| b.total_cmp(a));
        // An infinite bound is past any limit; the guard reads finite speeds.
        Some(b[1].min(f64::MAX))
    }

    /// [`Core::rail_airflow`] when it is past the limit: a lower bound
    /// under it says nothing of whether the airflow is in range.
    pub(super) fn rail_past(&self) -> Option<f64> {
        self.rail_airflow().filter(|s| *s >= self.max_airflow)
    }

    /// Note the samples of `frame` that no airflow in range gives, for
    /// [`Core::rail_airflow`], and forget what has left the output window
    /// (every frame, so that frames which give no readings cannot grow
    /// it). The evidence, each a lower bound of the whisker's airflow:
    /// - a calibrated in-plane sample over twice the response's peak
    ///   ([`Core::big_reading`]): below the response's zero no speed gives
    ///   more than the peak, and past it the reading is reversed and grows
    ///   again, so the airflow is at least [`ForwardModel::reversed_speed`]
    ///   of it. Off without compression, where the response has no peak;
    /// - a sample with Bx or By at the sensor's full scale
    ///   ([`Frame::full_scale`]; the readers leave it out): the same, from
    ///   the sample as read (the field is at least that), when that is
    ///   over twice the peak (a magnet close enough to reach full scale in
    ///   range says nothing);
    /// - Bz at full scale, on a whisker whose Bz is calibrated and with z
    ///   on: z is at least the rail's, so the airflow at least
    ///   [`ForwardModel::speed_of_z`] of it (on the rail z moves away from,
    ///   z < 0, nothing).
    ///
    /// Single samples, not the moving average, so that one odd sample is
    /// one frame of evidence.
    pub(super) fn note_full_scale(&mut self, t: u64, frame: &Frame) {
        let from = t.saturating_sub(self.window_us);
        self.rail_seen.retain(|(at, _, _)| *at >= from && *at <= t);
        let z_on = self.fit0.options().z_sigma != 0.0;
        let cal = self.front.calibration();
        let plane = |raw: &[f64; 3], w: &crate::core::calibration::WhiskerCal| {
            Some(w.apply(raw).norm())
                .filter(|m| *m > self.big_reading)
                .map(|m| self.forward.reversed_speed(m))
        };
        for (i, w) in cal.whiskers.iter().enumerate() {
            let fs = frame.full_scale.get(i).copied().flatten();
            let sample = frame.samples.get(i).copied().flatten();
            // In plane: the sample as read when Bx or By was at full scale,
            // else the sample (with Bz alone at full scale, too).
            let p = match fs {
                Some(fs) if fs.axes[0] || fs.axes[1] => plane(&fs.raw_mt, w),
                _ => sample.and_then(|raw| plane(&raw, w)),
            };
            let z = fs
                .filter(|fs| fs.axes[2] && z_on)
                .and_then(|fs| w.apply_z(&fs.raw_mt))
                .filter(|z| *z > 0.0)
                .map(|z| self.forward.speed_of_z(z));
            if let Some(b) = faster(p, z).filter(|b| !b.is_nan()) {
                self.rail_seen.push_back((t, i, b));
            }
        }
    }

    /// Whether to refuse the estimate `e` at `t` for the range. An estimate
    /// past it is refused on its own; once most of an output window's
    /// estimates are past it, the airflow is: the window is emptied, said
    /// once, and every estimate refused until a whole output window has been
    /// in range, so an airflow at the limit neither floods the link nor
    /// sends the estimates that fold back onto slower flows.
    pub(super) fn refuse_past_range(
        &mut self,
        t: u64,
        e: &WindEstimate,
        v: Option<&Vector3<f64>>,
        sensed: Option<f64>,
    ) -> bool {
        let verdict = self.range(t, e, v, sensed);
        let from = t.saturating_sub(self.window_us);
        while self.range_seen.front().is_some_and(|(at, _)| *at < from) {
            self.range_seen.pop_front();
        }
        let past = match verdict {
            Range::Past(_) => true,
            Range::In => false,
            // Nothing to tell by: as before.
            Range::Unknown => return self.past_range,
        };
        self.range_seen.push_back((t, past));
        if past {
            self.back_since = None;
        }
        let n = self.range_seen.len();
        let n_past = self.range_seen.iter().filter(|(_, p)| *p).count();
        if !self.past_range {
            if let (Range::Past(speed), true) = (verdict, n_past >= MIN_PAST && 2 * n_past > n) {
                self.past_range = true;
                // The wind known from before: the window's mean, not its
                // last estimate, which may already fold back.
                if let Some(w) = self.window_wind(t) {
                    self.last_wind = Some(w);
                }
                self.recent.clear();
                self.events.push(CoreEvent::PastRange {
                    speed_mps: speed,
                    limit_mps: self.max_airflow,
                });
            }
            return past;
        }
        if past {
            return true;
        }
        // Back once a whole output window has been in range, with at least
        // MIN_PAST estimates in it and none past.
        let since = *self.back_since.get_or_insert(t);
        if t.saturating_sub(since) >= self.window_us && n >= MIN_PAST && n_past == 0 {
            self.past_range = false;
            self.back_since = None;
            self.events.push(CoreEvent::InRange);
            return false;
        }
        true
    }

    /// The mean wind of the accepted estimates of the output window ending
    /// at `t`, if any.
    pub(super) fn window_wind(&self, t: u64) -> Option<Vector2<f64>> {
        let from = t.saturating_sub(self.window_us);
        let winds: Vec<Vector2<f64>> = self
            .recent
            .iter()
            .filter(|e| e.time_us >= from)
            .filter_map(|e| e.wind_ne)
            .filter(|w| w.iter().all(|c| c.is_finite()))
            .collect();
        (!winds.is_empty()).then(|| winds.iter().sum::<Vector2<f64>>() / winds.len() as f64)
    }

    /// Whether the estimate `e` at `t`, at ground velocity `v` (if fresh),
    /// is past `max_airflow`. With fresh telemetry and a wind known (the
    /// output window's mean, else the last wind accepted), the airflow is
    /// the ground velocity less that wind: the estimate's own speed is
    /// noisy near the response's zero. While past the range, or without a
    /// wind known, the faster of the estimate's own airflow and the ground
    /// speed (a wind known from before says nothing of the wind now);
    /// without telemetry, the estimate's own. In every case also `sensed`:
    /// the faster of the airflow the whiskers' z readings say
    /// ([`Core::bz_airflow`]), when calibrated, and the airflow that
    /// samples no airflow in range gives say it is at least, when past the
    /// limit ([`Core::rail_past`]); neither needs an estimate nor folds
    /// back.
    /// Speeds that are not finite say nothing.
    pub(super) fn range(
        &self,
        t: u64,
        e: &WindEstimate,
        v: Option<&Vector3<f64>>,
        sensed: Option<f64>,
    ) -> Range {
        let known = if self.past_range {
            None
        } else {
            self.window_wind(t)
                .or(self.last_wind)
                .filter(|w| w.iter().all(|c| c.is_finite()))
        };
        let speeds: Vec<f64> = match (v, known) {
            (Some(v), Some(w)) => [Some((Vector2::new(v.x, v.y) - w).norm()), None],
            (Some(v), None) => [e.airflow_mps, Some(v.x.hypot(v.y))],
            (None, _) => [e.airflow_mps, None],
        }
        .into_iter()
        .chain([sensed])
        .flatten()
        .filter(|s| s.is_finite())
        .collect();
        match speeds
            .iter()
            .copied()
            // At the limit counts as past it: a fit2 flow held at its
            // bound (by default the response's zero speed, also the
            // default limit) reads as that speed ([`held_airflow`]).
            .filter(|s| *s >= self.max_airflow)
            .reduce(f64::max)
        {
            Some(s) => Range::Past(s),
            None if speeds.is_empty() => Range::Unknown,
            None => Range::In,
        }
    }
}
