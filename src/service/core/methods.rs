//! The methods behind the wind: the triangle, fit1 and fit2, Method 1 and
//! Method 2, each from one frame's readings and the vehicle's state.

use super::*;

impl Core {
    /// 1-sigma of the wind vector `v u(phi)` from a fit's covariance of
    /// flow 2 (phi2 in deg, v2).
    pub(super) fn fit_sigma(e: &Estimate) -> f64 {
        let (Some(u), Some(v)) = (e.uncertainty, e.v2_mps) else {
            return f64::INFINITY;
        };
        let s_phi = u.sigma_phi2_deg().to_radians();
        (v * v * s_phi * s_phi + u.cov[(3, 3)].max(0.0)).sqrt()
    }

    /// Flow 1 from telemetry, for fit1 and Method 1.
    pub(super) fn hint(att: &Attitude, v: &Vector3<f64>, mount_yaw: f64) -> Flow1 {
        let f1 = flow1_array(&att.r_na(mount_yaw), v);
        Flow1 {
            phi1_rad: f1.y.atan2(f1.x),
            v1_mps: Some(f1.norm()),
        }
    }

    pub(super) fn fit1(
        &mut self,
        t: u64,
        rs: &[Reading],
        att: &Attitude,
        v: &Vector3<f64>,
    ) -> Option<WindEstimate> {
        let hint = Self::hint(att, v, self.mount_yaw);
        let e = self.fit1.estimate(rs, Some(hint)).ok()?;
        self.fit1_wind(t, &e, att)
    }

    /// The wind of a fit1 estimate: flow 2, rotated to NED.
    pub(super) fn fit1_wind(&mut self, t: u64, e: &Estimate, att: &Attitude) -> Option<WindEstimate> {
        let (phi2, v2) = (e.phi2_deg?, e.v2_mps?);
        self.fault_flows = Some(crate::core::fault::Flows {
            fixed: e.phi1_deg.zip(e.v1_mps).map(|(p, v)| (p.to_radians(), v)),
            free: (phi2.to_radians(), v2),
        });
        let w_a = crate::core::angle::unit(phi2.to_radians()) * v2;
        let w = self.rotate(att, &w_a, &Vector3::zeros())?;
        Some(WindEstimate {
            time_us: t,
            method: InUse::Fit1,
            wind_ne: Some(w),
            phi1_deg: e.phi1_deg,
            phi2_deg: Some(phi2),
            floor_mps: Self::fit_sigma(e),
            airflow_mps: self.airflow(e),
        })
    }

    /// The blind fit. Which of its two flows is the wind: with a ground
    /// velocity ever received, by continuity, the flow farther from the
    /// drone's last known motion (`-R^T v`, as velocity vectors); else
    /// fit2's own label, flow 2 = the stronger. With one flow selected there
    /// is no second source: no wind, but the estimate (for the rule) is
    /// returned.
    pub(super) fn fit2(&mut self, t: u64, rs: &[Reading]) -> Option<(WindEstimate, Estimate)> {
        let mut e = self.fit2.estimate(rs, None).ok()?;
        if let (Some(att), Some(v)) = (self.telemetry.last_attitude(), self.telemetry.last_velocity()) {
            let motion = Self::hint(&att, &v, self.mount_yaw);
            motion_first(&mut e, &motion);
        }
        let wind_ne = match (
            e.phi2_deg,
            e.v2_mps,
            self.telemetry.attitude_within(t, self.stale_us),
        ) {
            (Some(phi2), Some(v2), Some(att)) => {
                let w_a = crate::core::angle::unit(phi2.to_radians()) * v2;
                self.rotate(&att, &w_a, &Vector3::zeros())
            }
            _ => None,
        };
        Some((
            WindEstimate {
                time_us: t,
                method: InUse::Fit2,
                wind_ne,
                phi1_deg: e.phi1_deg,
                phi2_deg: e.phi2_deg,
                floor_mps: Self::fit_sigma(&e),
                airflow_mps: self
                    .airflow(&e)
                    .map(|a| held_airflow(&e, self.fit2.two_flow_bound(), a)),
            },
            e,
        ))
    }

    pub(super) fn rotate(
        &mut self,
        att: &Attitude,
        r_a: &Vector2<f64>,
        v: &Vector3<f64>,
    ) -> Option<Vector2<f64>> {
        match wind_ned(&att.r_na(self.mount_yaw), r_a, v) {
            Ok(w) => {
                self.tilted = false;
                Some(w)
            }
            Err(crate::core::frames::TriangleError::Tilt) => {
                if !self.tilted {
                    self.events.push(CoreEvent::Tilt);
                }
                self.tilted = true;
                None
            }
            // A number that is not one (an estimate's NaN): no wind, and no
            // word of a tilt that is not there (it once said "tilt over 60
            // deg").
            Err(_) => None,
        }
    }

    pub(super) fn triangle(
        &mut self,
        t: u64,
        rs: &[Reading],
        att: &Attitude,
        v: &Vector3<f64>,
    ) -> Option<WindEstimate> {
        let e = self.one_flow(t, rs, false)?;
        self.triangle_of(t, &e, att, v)
    }

    /// The one-flow fit, tracked: the full search at `[service] rule_hz`
    /// (or when nothing is tracked), in between Levenberg-Marquardt from
    /// the last estimate.
    pub(super) fn one_flow(&mut self, t: u64, rs: &[Reading], full: bool) -> Option<Estimate> {
        let full_due = full || self.interval_passed(self.last_full0, t);
        let e = match self.track0 {
            Some((phi, v)) if !full_due => self.fit0.fit0_near(rs, phi, v),
            track => {
                // The full search, and the tracked solution beside it: the
                // better of the two (the grid can miss a basin the track
                // is in).
                self.last_full0 = Some(t);
                let full = self.fit0.estimate(rs, None);
                let near = track.map(|(phi, v)| self.fit0.fit0_near(rs, phi, v));
                // On two branches of the response (the fastest local flow
                // of one past the response's peak, of the other not, and
                // more than 15 % apart: closer than that z cannot tell):
                // ranked as the fit ranks its own minima, the (bx, by)
                // residual over the scale both share plus the z terms.
                // Otherwise by the (bx, by) residual alone: z, biased high
                // by the whiskers' oscillation, tells a branch from
                // another, and would pull two fast neighbours toward the
                // faster. (Not under speed weights, where the fit ranks by
                // its likelihood at unit scale.)
                let peak = self.forward.peak_speed();
                let weighted = self.fit0.options().speed_error > 0.0;
                let apart = |a: &Estimate, b: &Estimate| match (self.airflow(a), self.airflow(b)) {
                    (Some(sa), Some(sb)) => {
                        !weighted && (sa > peak) != (sb > peak) && sa.max(sb) > 1.15 * sa.min(sb)
                    }
                    _ => false,
                };
                // A residual that is not a number loses.
                let num = |x: f64| if x.is_nan() { f64::INFINITY } else { x };
                let keep_near = match (&near, &full) {
                    (Some(Ok(n)), Ok(f)) => match (n.uncertainty, f.uncertainty) {
                        (Some(nu), Some(fu)) if apart(n, f) => {
                            let s2 = crate::core::estimator::fit::shared_scale(&[&nu, &fu]);
                            num(nu.rank(s2)) < num(fu.rank(s2))
                        }
                        (Some(nu), Some(fu)) => num(nu.rss) < num(fu.rss),
                        (None, Some(_)) => false,
                        (_, None) => true,
                    },
                    (Some(Ok(_)), Err(_)) => true,
                    _ => false,
                };
                match near {
                    Some(Ok(n)) if keep_near => Ok(n),
                    _ => full,
                }
            }
        };
        match e {
            Ok(e) => {
                self.track0 = e.phi1_deg.zip(e.v1_mps).map(|(p, v)| (p.to_radians(), v));
                Some(e)
            }
            Err(_) => {
                self.track0 = None;
                None
            }
        }
    }

    /// The triangle from a one-flow estimate of the relative airflow.
    pub(super) fn triangle_of(
        &mut self,
        t: u64,
        e: &Estimate,
        att: &Attitude,
        v: &Vector3<f64>,
    ) -> Option<WindEstimate> {
        let (phi, speed) = (e.phi1_deg?, e.v1_mps?);
        self.fault_flows = Some(crate::core::fault::Flows {
            fixed: None,
            free: (phi.to_radians(), speed),
        });
        let r_a = crate::core::angle::unit(phi.to_radians()) * speed;
        let w = self.rotate(att, &r_a, v)?;
        Some(WindEstimate {
            time_us: t,
            method: InUse::Triangle,
            wind_ne: Some(w),
            phi1_deg: Some(phi),
            phi2_deg: None,
            floor_mps: 0.3 + 0.1 * speed,
            airflow_mps: self.airflow(e),
        })
    }

    pub(super) fn method1(
        &mut self,
        t: u64,
        rs: &[Reading],
        att: &Attitude,
        v: &Vector3<f64>,
    ) -> Option<WindEstimate> {
        let hint = Self::hint(att, v, self.mount_yaw);
        let e = self.m1.estimate(rs, Some(hint)).ok()?;
        let (phi2, v2) = (e.phi2_deg?, e.v2_mps?);
        let w_a = crate::core::angle::unit(phi2.to_radians()) * v2;
        let w = self.rotate(att, &w_a, &Vector3::zeros())?;
        Some(WindEstimate {
            time_us: t,
            method: InUse::Method1,
            wind_ne: Some(w),
            phi1_deg: e.phi1_deg,
            phi2_deg: Some(phi2),
            floor_mps: 0.3 * v2,
            airflow_mps: self.airflow(&e),
        })
    }

    pub(super) fn method2(&mut self, t: u64, rs: &[Reading]) -> Option<WindEstimate> {
        let e = self.m2.estimate(rs, None).ok()?;
        let phi2 = e.phi2_deg?;
        // No speed (the literal `unit` amplitude gives none): no wind to send.
        let v2 = e.v2_mps?;
        // Rotated to NED only with an attitude younger than `stale_s`: an
        // old yaw would turn the wind and nothing would say so.
        let wind_ne = match self.telemetry.attitude_within(t, self.stale_us) {
            Some(att) => {
                let w_a = crate::core::angle::unit(phi2.to_radians()) * v2;
                self.rotate(&att, &w_a, &Vector3::zeros())
            }
            None => None,
        };
        Some(WindEstimate {
            time_us: t,
            method: InUse::Method2,
            wind_ne,
            phi1_deg: e.phi1_deg,
            phi2_deg: Some(phi2),
            floor_mps: v2.max(1.0),
            airflow_mps: self.airflow(&e),
        })
    }
}
