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
//! - Both only while ATTITUDE still comes (the velocity lost, the
//!   attitude fresh: a GNSS outage, a link with attitude only). With the
//!   attitude gone too (the link or the autopilot gone), nothing is
//!   carried on from telemetry that old.
//! - Never served, nothing to seed from, the attitude gone, or past the
//!   hold: the blind methods of one window, as before (`fit2`, Method 2).

use super::*;
use crate::core::estimator::Track2;

/// The least 1-sigma a velocity aid claims, m/s.
pub const AID_FLOOR_MPS: f64 = 0.3;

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

/// A velocity aid older than this is not sent, us.
const AID_FRESH_US: u64 = 200_000;

/// The velocity aid's settings (`[output] velocity_aid*`).
#[derive(Debug, Clone, Copy)]
pub(super) struct AidLimits {
    pub(super) on: bool,
    pub(super) max_sigma_mps: f64,
    pub(super) max_s: f64,
}

/// The fallback's state.
pub(super) struct Blind {
    track: Track2,
    lost: Option<Lost>,
    /// Telemetry served since the start (a loss is one only after that).
    served: bool,
    /// The last yaw the tracker was turned to, rad.
    yaw: Option<f64>,
    limits: AidLimits,
    /// This frame's velocity aid, until its estimate is accepted.
    pending: Option<VelocityAid>,
    /// The last accepted one.
    aid: Option<VelocityAid>,
}

impl Blind {
    pub(super) fn new(track: Track2, limits: AidLimits) -> Self {
        Self {
            track,
            lost: None,
            served: false,
            yaw: None,
            limits,
            pending: None,
            aid: None,
        }
    }
}

impl Blind {
    /// The autopilot rebooted: what was known of its flight is forgotten
    /// (the wait for it is not a loss).
    pub(super) fn reset(&mut self) {
        self.lost = None;
        self.served = false;
        self.pending = None;
        self.aid = None;
        self.track.reset();
    }
}

/// What one air-data velocity is.
pub use crate::link::codec::VelocityAid;

impl Core {
    /// Note whether the telemetry serves this frame; at the frame it stops,
    /// seed the fallback from what was known.
    pub(super) fn note_loss(&mut self, t: u64, state: Option<&VehicleState>) {
        self.blind.pending = None;
        if state.is_some() {
            self.blind.served = true;
            self.blind.lost = None;
            self.blind.aid = None;
            return;
        }
        if !self.blind.served || self.blind.lost.is_some() {
            return;
        }
        // The accuracy the output had: the floors of the window's estimates.
        let n = self.recent.len().max(1) as f64;
        let floor = (self.recent.iter().map(|e| e.floor_mps.powi(2)).sum::<f64>() / n).sqrt();
        let sigma = if floor.is_finite() && floor > 0.0 {
            floor
        } else {
            0.5
        };
        let wind = self.last_wind;
        let mut seeded = false;
        // Seeded only with an attitude still fresh at the loss: one that
        // stopped before would turn the wind wrong.
        if let (Some(w), Some(att)) = (wind, self.telemetry.attitude_within(t, self.stale_us)) {
            let r = att.r_na(self.mount_yaw);
            let w_a =
                crate::core::frames::relative_array(&r, &Vector3::new(w.x, w.y, 0.0), &Vector3::zeros());
            let flow1 = self
                .telemetry
                .last_velocity()
                .map(|v| Self::hint(&att, &v, self.mount_yaw))
                .map(|h| (h.phi1_rad, h.v1_mps.unwrap_or(0.0)));
            self.blind.track.seed(t, w_a, sigma, flow1);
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
        self.blind.lost.map(|l| t.saturating_sub(l.at_us) as f64 / 1e6)
    }

    /// Two sources, the ground velocity lost: the tracked flows. `None`
    /// when the tracker was not seeded or gives nothing.
    pub(super) fn track2(&mut self, t: u64, rs: &[Reading]) -> Option<WindEstimate> {
        if !self.blind.lost?.seeded {
            return None;
        }
        // The attitude lost too (the link, or the autopilot, gone): nothing
        // carried on from telemetry that old.
        let a = self.telemetry.attitude_within(t, self.stale_us)?;
        let att = Some(a);
        if let Some(y0) = self.blind.yaw {
            self.blind.track.turn(crate::core::angle::wrap_rad(a.yaw - y0));
        }
        self.blind.yaw = Some(a.yaw);
        let e = self.blind.track.step(t, rs, None).ok()?;
        // Lost (its wind no longer explains the readings): the tracker's
        // answer is fit2's, labels and all; the service's fit2, which
        // labels by continuity with the last motion, does better with it.
        if !self.blind.track.carried() {
            return None;
        }
        self.set_in_use(InUse::Track2, "velocity lost, two sources: tracked");
        // Flow 1 is the motion: the ground velocity is `-R f1` (level
        // flight, as the triangle assumes).
        if let (true, Some(att), Some(phi1), Some(v1), Some(_)) =
            (self.blind.limits.on, att, e.phi1_deg, e.v1_mps, e.phi2_deg)
        {
            let f1 = crate::core::angle::unit(phi1.to_radians()) * v1;
            if let Ok(m) = wind_ned(&att.r_na(self.mount_yaw), &f1, &Vector3::zeros()) {
                let (s_phi, s_v) = e.uncertainty.map_or((f64::INFINITY, f64::INFINITY), |u| {
                    (u.sigma_phi1_deg().to_radians(), u.sigma_v1_mps())
                });
                // Flow 1's own uncertainty, and the held wind's (per axis)
                // it was fitted beside, which grows while nothing measures
                // it.
                let s_wind = Self::fit_sigma(&e) / std::f64::consts::SQRT_2;
                self.blind.pending = Some(VelocityAid {
                    time_usec: t,
                    north: -m.x,
                    east: -m.y,
                    sigma_mps: ((v1 * s_phi).powi(2) + s_v.powi(2) + s_wind.powi(2))
                        .sqrt()
                        .max(AID_FLOOR_MPS),
                });
            }
        }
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

    /// One air mass, the ground velocity lost: the last wind, held. With
    /// the velocity aid on, the relative airflow too (the one-flow fit):
    /// the ground velocity is the wind less it.
    pub(super) fn held(&mut self, t: u64, rs: &[Reading]) -> Option<WindEstimate> {
        let lost = self.blind.lost?;
        let w = lost.wind_ne?;
        let age = t.saturating_sub(lost.at_us) as f64 / 1e6;
        // Held while ATTITUDE still comes (a GNSS outage), not when the
        // link or the autopilot is gone.
        let att = self.telemetry.attitude_within(t, self.stale_us)?;
        if age > HOLD_MAX_S {
            return None;
        }
        self.set_in_use(InUse::Held, "velocity lost, one air mass: wind held");
        let floor = (lost.sigma_mps.powi(2) + HELD_WALK.powi(2) * age).sqrt();
        let mut airflow = None;
        if self.blind.limits.on {
            if let Some(e) = self.one_flow(t, rs, false) {
                airflow = self.airflow(&e);
                if let (Some(phi), Some(speed)) = (e.phi1_deg, e.v1_mps) {
                    let r_a = crate::core::angle::unit(phi.to_radians()) * speed;
                    if let Ok(r) = wind_ned(&att.r_na(self.mount_yaw), &r_a, &Vector3::zeros()) {
                        // The triangle's floor for the airflow, beside the
                        // held wind's.
                        let s_r = 0.3 + 0.1 * speed;
                        self.blind.pending = Some(VelocityAid {
                            time_usec: t,
                            north: w.x - r.x,
                            east: w.y - r.y,
                            sigma_mps: floor.hypot(s_r),
                        });
                    }
                }
            }
        }
        Some(WindEstimate {
            time_us: t,
            method: InUse::Held,
            wind_ne: Some(w),
            phi1_deg: None,
            phi2_deg: None,
            floor_mps: floor,
            airflow_mps: airflow,
        })
    }

    /// This frame's estimate was accepted: its velocity aid with it.
    pub(super) fn accept_aid(&mut self) {
        if let Some(a) = self.blind.pending.take() {
            self.blind.aid = Some(a);
        }
    }

    /// The velocity aid to send at `now_us` (`[output] velocity_aid`):
    /// the newest accepted, if no older than 0.2 s, within
    /// `velocity_aid_max_s` of the loss, its sigma within
    /// `velocity_aid_max_sigma_mps`, and the airflow in range. `None`
    /// otherwise: the autopilot then has no external velocity, rather than
    /// a wrong one.
    pub fn velocity_aid(&self, now_us: u64) -> Option<VelocityAid> {
        let l = self.blind.limits;
        let lost = self.blind.lost?;
        let a = self.blind.aid?;
        let fresh = now_us.saturating_sub(a.time_usec) <= AID_FRESH_US;
        let young = (now_us.saturating_sub(lost.at_us) as f64 / 1e6) <= l.max_s;
        let sure = a.sigma_mps.is_finite() && a.sigma_mps <= l.max_sigma_mps;
        let finite = a.north.is_finite() && a.east.is_finite();
        (l.on && fresh && young && sure && finite && !self.past_range).then_some(a)
    }
}
