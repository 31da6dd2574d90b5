//! The blind fallback: what the service does when the ground velocity
//! goes away (a GNSS outage, or a link that carries attitude only) after
//! it once served.
//!
//! - **Two sources** (the rule's verdict, or `fit1` configured): the
//!   tracker ([`crate::core::estimator::track2`]) carries on from the last
//!   state: seeded at the loss with the last wind (turned into the array
//!   frame by the last attitude) and flow 1, its wind's heading in the
//!   array frame then follows the yaw while ATTITUDE keeps coming. The wind
//!   is flow 2, rotated to NED with an attitude younger than `stale_s`;
//!   its accuracy is the tracker's covariance, which grows by the wind's
//!   random walk in every window that brings no evidence.
//! - **One air mass** (the triangle): the array feels one relative
//!   airflow, the wind less the motion, and cannot tell the two apart
//!   without the ground velocity. The last wind is held, in NED, for at
//!   most [`HOLD_MAX_S`], its 1-sigma growing as `sqrt(s0^2 + q^2 t)`
//!   (`s0` the accuracy at the loss, `q` = [`HELD_WALK`], `t` the time
//!   since the loss).
//! - Never served, nothing to seed from, or past the hold: the blind
//!   methods of one window, as before (`fit2`, Method 2).

use super::*;
use crate::core::estimator::Track2;

/// The longest a held wind (one air mass) is sent after the loss, s.
pub const HOLD_MAX_S: f64 = 120.0;
/// How fast a held wind may have moved on, m/s per square-root second
/// (1 sigma): 1.2 m/s after a minute.
pub const HELD_WALK: f64 = 0.15;

/// What was known when the ground velocity went away.
#[derive(Debug, Clone, Copy)]
struct Lost {
    at_us: u64,
    wind_ne: Option<Vector2<f64>>,
    sigma_mps: f64,
    /// The tracker was seeded at the loss.
    seeded: bool,
}

/// The fallback's state.
pub(super) struct Blind {
    track: Track2,
    lost: Option<Lost>,
    /// Telemetry served since the start (a loss is one only after that).
    served: bool,
    /// The last yaw the tracker was turned to, rad.
    yaw: Option<f64>,
}

impl Blind {
    pub(super) fn new(track: Track2) -> Self {
        Self {
            track,
            lost: None,
            served: false,
            yaw: None,
        }
    }
}

impl Core {
    /// Note whether the telemetry serves this frame; at the frame it stops,
    /// seed the fallback from what was known.
    pub(super) fn note_loss(&mut self, t: u64, state: Option<&VehicleState>) {
        if state.is_some() {
            self.blind.served = true;
            self.blind.lost = None;
            return;
        }
        if !self.blind.served || self.blind.lost.is_some() {
            return;
        }
        // The accuracy the output had: the floors of the window's estimates.
        let n = self.recent.len().max(1) as f64;
        let floor = (self.recent.iter().map(|e| e.floor_mps.powi(2)).sum::<f64>() / n).sqrt();
        let sigma = if floor.is_finite() && floor > 0.0 { floor } else { 0.5 };
        let wind = self.last_wind;
        let mut seeded = false;
        if let (Some(w), Some(att)) = (wind, self.telemetry.last_attitude()) {
            let r = att.r_na(self.mount_yaw);
            let w_a = -flow1_array(&r, &Vector3::new(w.x, w.y, 0.0));
            let flow1 = self
                .telemetry
                .last_velocity()
                .map(|v| Self::hint(&att, &v, self.mount_yaw))
                .map(|h| (h.phi1_rad, h.v1_mps.unwrap_or(0.0)));
            self.blind.track.seed(w_a, sigma, flow1);
            self.blind.yaw = Some(att.yaw);
            seeded = true;
        } else {
            self.blind.track.reset();
        }
        self.blind.lost = Some(Lost {
            at_us: t,
            wind_ne: wind,
            sigma_mps: sigma,
            seeded,
        });
    }

    /// Seconds since the ground velocity was lost, if it is.
    pub fn blind_since_s(&self, t: u64) -> Option<f64> {
        self.blind
            .lost
            .map(|l| t.saturating_sub(l.at_us) as f64 / 1e6)
    }

    /// Two sources, the ground velocity lost: the tracked flows. `None`
    /// when the tracker was not seeded or gives nothing.
    pub(super) fn track2(&mut self, t: u64, rs: &[Reading]) -> Option<WindEstimate> {
        if !self.blind.lost?.seeded {
            return None;
        }
        let att = self.telemetry.attitude_within(t, self.stale_us);
        if let Some(a) = att {
            if let Some(y0) = self.blind.yaw {
                self.blind.track.turn(crate::core::angle::wrap_rad(a.yaw - y0));
            }
            self.blind.yaw = Some(a.yaw);
        }
        let e = self.blind.track.step(t, rs, None).ok()?;
        self.set_in_use(InUse::Track2, "velocity lost, two sources: tracked");
        // Without a fresh attitude the array frame's wind has no place in
        // NED: no wind (the estimate still counts).
        let wind_ne = match (e.phi2_deg, e.v2_mps, att) {
            (Some(phi2), Some(v2), Some(att)) => {
                let w_a = crate::core::angle::unit(phi2.to_radians()) * v2;
                self.rotate(&att, &w_a, &Vector3::zeros())
            }
            _ => None,
        };
        Some(WindEstimate {
            time_us: t,
            method: InUse::Track2,
            wind_ne,
            phi1_deg: e.phi1_deg,
            phi2_deg: e.phi2_deg,
            floor_mps: Self::fit_sigma(&e),
            airflow_mps: self.airflow(&e),
        })
    }

    /// One air mass, the ground velocity lost: the last wind, held.
    pub(super) fn held(&mut self, t: u64) -> Option<WindEstimate> {
        let lost = self.blind.lost?;
        let w = lost.wind_ne?;
        let age = t.saturating_sub(lost.at_us) as f64 / 1e6;
        if age > HOLD_MAX_S {
            return None;
        }
        self.set_in_use(InUse::Held, "velocity lost, one air mass: wind held");
        Some(WindEstimate {
            time_us: t,
            method: InUse::Held,
            wind_ne: Some(w),
            phi1_deg: None,
            phi2_deg: None,
            floor_mps: (lost.sigma_mps.powi(2) + HELD_WALK.powi(2) * age).sqrt(),
            airflow_mps: None,
        })
    }
}
