//! A short, time-indexed history of the autopilot's telemetry, interpolated
//! to each array sample's time.
//!
//! Every sample is stamped with its **arrival time** on the companion's
//! monotonic clock (microseconds); the autopilot's `time_boot_ms` is not
//! used, so its unknown offset and its resets (a rebooted autopilot) do not
//! matter. Attitude is interpolated angle by angle with wrapped differences;
//! velocity linearly. Past the newest sample the newest is held. The
//! velocity comes from LOCAL_POSITION_NED, or from GLOBAL_POSITION_INT when
//! no LOCAL_POSITION_NED arrived in the last second.
//!
//! A GNSS outage does not stop the velocity: ArduPilot's EKF goes on
//! sending LOCAL_POSITION_NED, dead-reckoned, with its velocity flag set
//! (measured in SITL; docs/blind.md). So, by default, a velocity is taken
//! only while the GPS receivers do not say the fix is lost
//! ([`Gnss`]): after a receiver that had a 3D fix reports less for a
//! second, velocities are dropped until one reports a 3D fix again for a
//! second. A vehicle with another velocity source (optical flow, visual
//! odometry) turns this off (`[service] velocity_needs_gnss = false`).

use crate::core::frames::Attitude;
pub use crate::link::codec::NavSource;
use nalgebra::Vector3;
use std::collections::VecDeque;

/// Samples kept per stream (a few seconds at 50-100 Hz).
const KEEP: usize = 512;

/// Where a velocity came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VelocitySource {
    /// LOCAL_POSITION_NED (m/s).
    Local,
    /// GLOBAL_POSITION_INT (cm/s).
    Global,
}

/// The vehicle state at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleState {
    /// Attitude.
    pub attitude: Attitude,
    /// NED velocity, m/s.
    pub v_ned: Vector3<f64>,
    /// Altitude AMSL, m, when known.
    pub alt_amsl_m: Option<f64>,
    /// Arrival time of the older of the newest attitude and velocity, us.
    pub newest_us: u64,
}

/// The history.
#[derive(Debug, Clone, Default)]
pub struct Telemetry {
    att: VecDeque<(u64, Attitude)>,
    vel: VecDeque<(u64, Vector3<f64>)>,
    last_local_us: Option<u64>,
    alt: Option<(u64, f64)>,
    /// The estimator's newest word on the velocity: (arrival, valid).
    estimator_ok: Option<(u64, bool)>,
    /// Measured rates, (arrival, value): horizontal acceleration (m/s^2)
    /// and yaw rate (rad/s), each between samples at least
    /// [`RATE_SPAN_US`] apart (a burst's samples arrive too close together
    /// to time).
    accel: VecDeque<(u64, f64)>,
    yaw_rate: VecDeque<(u64, f64)>,
    /// The GNSS receivers' fix, and whether velocities need it.
    gnss: Gnss,
    velocity_needs_gnss: bool,
    /// A finite velocity has arrived (taken or dropped) since the start or
    /// the last reboot.
    velocity_arrived: bool,
}

/// GPS_RAW_INT and GPS2_RAW: receivers kept apart by index.
const RECEIVERS: usize = 2;
/// A receiver's word older than this says nothing, us.
const GNSS_WORD_US: u64 = 3_000_000;
/// A fix lost (or back) counts once it has held this long, us.
const GNSS_HOLD_US: u64 = 1_000_000;

/// Whether the vehicle's GNSS has a fix, from its receivers' words.
///
/// Only receivers that have had a 3D fix count. The fix is *lost* once,
/// for [`GNSS_HOLD_US`], every such receiver heard within [`GNSS_WORD_US`]
/// says less; it is back once one says a 3D fix for as long. Silence
/// leaves the verdict as it was: a link that stops carrying GPS_RAW_INT
/// does not make a dead-reckoned velocity good, nor a receiver that never
/// had a fix (a spare, a bad antenna) make a loss.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Gnss {
    /// Per receiver: (newest word's arrival, 3D fix or better, a 3D fix
    /// ever reported).
    words: [Option<(u64, bool, bool)>; RECEIVERS],
    /// Since when the receivers have said the other way from `lost`.
    turning_since: Option<u64>,
    lost: bool,
}

impl Gnss {
    /// Receiver `index`'s word at `t_us`: whether it has a 3D fix. An
    /// index past those known is ignored.
    pub fn push(&mut self, t_us: u64, index: u8, fix: bool) {
        let Some(w) = self.words.get_mut(index as usize) else {
            return;
        };
        let had = w.is_some_and(|w| w.2) || fix;
        *w = Some((t_us, fix, had));
        let mut heard = self
            .words
            .iter()
            .flatten()
            .filter(|(t, _, had)| *had && t_us.saturating_sub(*t) <= GNSS_WORD_US)
            .map(|w| w.1)
            .peekable();
        // The way the words point: lost (none with a fix) or not; none
        // heard says nothing.
        let says_lost = match heard.peek() {
            None => self.lost,
            Some(_) => !heard.any(|f| f),
        };
        if says_lost == self.lost {
            self.turning_since = None;
            return;
        }
        let since = *self.turning_since.get_or_insert(t_us);
        if t_us.saturating_sub(since) >= GNSS_HOLD_US {
            self.lost = says_lost;
            self.turning_since = None;
        }
    }

    /// Whether the fix is lost (see [`Gnss`]).
    pub fn lost(&self) -> bool {
        self.lost
    }

    /// Receiver `index`'s newest word: (arrival, 3D fix or better).
    pub fn word(&self, index: usize) -> Option<(u64, bool)> {
        self.words.get(index).copied().flatten().map(|w| (w.0, w.1))
    }

    /// Whether any receiver's word has come since the start or the last
    /// reboot.
    pub fn heard(&self) -> bool {
        self.words.iter().any(Option::is_some)
    }

    /// The autopilot rebooted: a loss stands (a reboot brings no fix
    /// back: only a 3D fix said for [`GNSS_HOLD_US`] ends it), but the
    /// receivers start over as at start-up. A receiver powered from the
    /// autopilot restarts with it and says no fix while it reacquires:
    /// that is no loss, as it is none at start-up. Whether the link
    /// carries their words is to be seen again.
    pub fn rebooted(&mut self) {
        *self = Self {
            lost: self.lost,
            ..Self::default()
        };
    }
}

/// Samples this far apart (arrival) give a rate.
const RATE_SPAN_US: u64 = 200_000;
/// Rates are remembered this long: the bound is the largest of them.
const RATE_KEEP_US: u64 = 3_000_000;
/// The bounds never go below these: the vehicle may start a manoeuvre
/// in the gap (m/s^2, rad/s).
pub const ACCEL_FLOOR: f64 = 0.3;
/// See [`ACCEL_FLOOR`]: 2 deg/s.
pub const YAW_RATE_FLOOR: f64 = 0.034_906_585_039_886_59;

/// The rate between the newest sample and the newest one at least
/// [`RATE_SPAN_US`] before it, pushed into `rates`.
fn note_rate<T>(q: &VecDeque<(u64, T)>, rates: &mut VecDeque<(u64, f64)>, diff: impl Fn(&T, &T) -> f64) {
    let Some((tn, vn)) = q.back() else { return };
    let Some((t0, v0)) = q
        .iter()
        .rev()
        .find(|(t, _)| tn.saturating_sub(*t) >= RATE_SPAN_US)
    else {
        return;
    };
    let dt = (tn - t0) as f64 / 1e6;
    let r = diff(vn, v0) / dt;
    if r.is_finite() {
        rates.push_back((*tn, r));
    }
    while rates
        .front()
        .is_some_and(|(t, _)| tn.saturating_sub(*t) > RATE_KEEP_US)
    {
        rates.pop_front();
    }
}

fn bound(rates: &VecDeque<(u64, f64)>, floor: f64) -> f64 {
    rates.iter().map(|r| r.1).fold(floor, f64::max)
}

/// How long a word on the velocity's validity holds, us.
const NAV_STATUS_US: u64 = 2_000_000;

fn lerp_angle(a: f64, b: f64, f: f64) -> f64 {
    crate::core::angle::wrap_rad(a + f * crate::core::angle::wrap_rad(b - a))
}

fn push<T>(q: &mut VecDeque<(u64, T)>, t: u64, v: T) {
    // Arrival times never go backwards; keep order if a caller's do.
    while q.back().is_some_and(|b| b.0 > t) {
        q.pop_back();
    }
    if q.len() == KEEP {
        q.pop_front();
    }
    q.push_back((t, v));
}

/// Bracketing samples and the fraction between them, or the newest.
fn bracket<T: Copy>(q: &VecDeque<(u64, T)>, t: u64) -> Option<(T, T, f64)> {
    let i = q.partition_point(|s| s.0 <= t);
    match i {
        0 => q.front().map(|s| (s.1, s.1, 0.0)),
        i if i == q.len() => q.back().map(|s| (s.1, s.1, 0.0)),
        i => {
            let (a, b) = (q[i - 1], q[i]);
            let f = (t - a.0) as f64 / (b.0 - a.0).max(1) as f64;
            Some((a.1, b.1, f))
        }
    }
}

impl Telemetry {
    /// An empty history; velocities need the GNSS fix
    /// ([`Telemetry::velocity_needs_gnss`]).
    pub fn new() -> Self {
        Self {
            velocity_needs_gnss: true,
            ..Self::default()
        }
    }

    /// Whether a velocity is dropped while the GNSS fix is lost ([`Gnss`]):
    /// true unless the vehicle has another velocity source.
    pub fn velocity_needs_gnss(mut self, needs: bool) -> Self {
        self.velocity_needs_gnss = needs;
        self
    }

    /// Whether the GNSS fix is lost, and velocities dropped for it.
    pub fn gnss_lost(&self) -> bool {
        self.velocity_needs_gnss && self.gnss.lost()
    }

    /// Whether a GNSS loss would go unseen: velocities need the fix, they
    /// arrive (taken or, in a loss, dropped), and no receiver's word
    /// (GPS_RAW_INT, GPS2_RAW) has since the start or the last reboot. A
    /// dead-reckoned velocity would then be taken as a measured one, or a
    /// loss kept through a reboot never end.
    pub fn gnss_unwatched(&self) -> bool {
        self.velocity_needs_gnss && !self.gnss.heard() && self.velocity_arrived
    }

    /// An ATTITUDE arrived at `t_us`.
    pub fn push_attitude(&mut self, t_us: u64, att: Attitude) {
        if att.is_finite() {
            push(&mut self.att, t_us, att);
            note_rate(&self.att, &mut self.yaw_rate, |a, b| {
                crate::core::angle::wrap_rad(a.yaw - b.yaw).abs()
            });
        }
    }

    /// A velocity arrived at `t_us`.
    pub fn push_velocity(&mut self, t_us: u64, v: Vector3<f64>, source: VelocitySource) {
        if !v.iter().all(|x| x.is_finite()) {
            return;
        }
        self.velocity_arrived = true;
        if self.gnss_lost() {
            return;
        }
        match source {
            VelocitySource::Local => self.last_local_us = Some(t_us),
            VelocitySource::Global => {
                if self
                    .last_local_us
                    .is_some_and(|l| t_us.saturating_sub(l) < 1_000_000)
                    || !self.global_velocity_valid(t_us)
                {
                    return;
                }
            }
        }
        push(&mut self.vel, t_us, v);
        note_rate(&self.vel, &mut self.accel, |a, b| (a - b).xy().norm());
    }

    /// How far the held telemetry may be off `age_s` after its newest
    /// sample, by the largest rates measured over the last 3 s (floored
    /// at [`ACCEL_FLOOR`], [`YAW_RATE_FLOOR`]): (ground velocity, m/s; yaw,
    /// rad).
    pub fn drift_bound(&self, age_s: f64) -> (f64, f64) {
        let age = age_s.max(0.0);
        (
            bound(&self.accel, ACCEL_FLOOR) * age,
            bound(&self.yaw_rate, YAW_RATE_FLOOR) * age,
        )
    }

    /// The autopilot's word on its horizontal velocity: from its estimator
    /// or one of its GPS receivers.
    pub fn push_nav_status(&mut self, t_us: u64, source: NavSource, velocity_valid: bool) {
        match source {
            NavSource::Estimator => self.estimator_ok = Some((t_us, velocity_valid)),
            NavSource::Gnss(i) => self.gnss.push(t_us, i, velocity_valid),
        }
    }

    /// Whether GLOBAL_POSITION_INT's velocity may be used at `t_us`:
    /// ArduPilot fills it with zeros whenever its AHRS has no velocity, so
    /// it counts only while the estimator (EKF_STATUS_REPORT,
    /// ESTIMATOR_STATUS) says the velocity is valid, or, with no word from
    /// an estimator in the last 2 s, while the GPS has a 3D fix.
    pub fn global_velocity_valid(&self, t_us: u64) -> bool {
        let recent = |s: Option<(u64, bool)>| s.filter(|(t, _)| t_us.saturating_sub(*t) <= NAV_STATUS_US);
        // Without an estimator's word, the first receiver's (GPS_RAW_INT).
        match (recent(self.estimator_ok), recent(self.gnss.word(0))) {
            (Some((_, ok)), _) => ok,
            (None, Some((_, ok))) => ok,
            (None, None) => false,
        }
    }

    /// An altitude (m AMSL) arrived at `t_us`.
    pub fn push_altitude(&mut self, t_us: u64, alt_m: f64) {
        if alt_m.is_finite() {
            self.alt = Some((t_us, alt_m));
        }
    }

    /// Arrival time of the older of the newest attitude and velocity.
    pub fn newest_us(&self) -> Option<u64> {
        Some(self.att.back()?.0.min(self.vel.back()?.0))
    }

    /// Whether attitude and velocity both arrived within `limit_us` of `now_us`.
    pub fn is_fresh(&self, now_us: u64, limit_us: u64) -> bool {
        self.newest_us()
            .is_some_and(|n| now_us.saturating_sub(n) <= limit_us)
    }

    /// Whether an attitude was ever received.
    pub fn has_attitude(&self) -> bool {
        !self.att.is_empty()
    }

    /// The state interpolated to `t_us` (needs an attitude and a velocity).
    pub fn at(&self, t_us: u64) -> Option<VehicleState> {
        let (a, b, f) = bracket(&self.att, t_us)?;
        let attitude = Attitude {
            roll: lerp_angle(a.roll, b.roll, f),
            pitch: lerp_angle(a.pitch, b.pitch, f),
            yaw: lerp_angle(a.yaw, b.yaw, f),
        };
        let (u, v, g) = bracket(&self.vel, t_us)?;
        Some(VehicleState {
            attitude,
            v_ned: u + (v - u) * g,
            alt_amsl_m: self.alt.map(|a| a.1),
            newest_us: self.newest_us()?,
        })
    }

    /// The newest attitude, if any (for a blind estimate's rotation).
    pub fn last_attitude(&self) -> Option<Attitude> {
        self.att.back().map(|s| s.1)
    }

    /// The newest ground velocity (NED, m/s), if any.
    pub fn last_velocity(&self) -> Option<Vector3<f64>> {
        self.vel.back().map(|s| s.1)
    }

    /// The newest attitude, when it arrived at most `limit_us` before `now_us`.
    pub fn attitude_within(&self, now_us: u64, limit_us: u64) -> Option<Attitude> {
        self.att
            .back()
            .filter(|s| now_us.saturating_sub(s.0) <= limit_us)
            .map(|s| s.1)
    }

    /// The newest altitude (m AMSL), when it arrived at most `limit_us`
    /// before `now_us`: `wind_alt` is NaN otherwise.
    pub fn altitude_within(&self, now_us: u64, limit_us: u64) -> Option<f64> {
        self.alt
            .filter(|a| now_us.saturating_sub(a.0) <= limit_us)
            .map(|a| a.1)
    }

    /// Forget everything (e.g. the vehicle rebooted), but the options and
    /// a GNSS loss ([`Gnss::rebooted`]): after a reboot in a GNSS outage
    /// the autopilot's dead-reckoned velocity stays unused until a
    /// receiver says a 3D fix again.
    pub fn clear(&mut self) {
        let mut gnss = self.gnss;
        gnss.rebooted();
        *self = Self::new().velocity_needs_gnss(self.velocity_needs_gnss);
        self.gnss = gnss;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn global_velocity_only_when_the_autopilot_says_it_is_valid() {
        // ArduPilot fills GLOBAL_POSITION_INT's velocity with zeros while its
        // AHRS has none: without a word that it is valid it is not used.
        let v = Vector3::new(5.0, 0.0, 0.0);
        let mut t = Telemetry::new();
        t.push_velocity(1_000, v, VelocitySource::Global);
        assert!(t.last_velocity().is_none(), "taken with no word on its validity");
        // The EKF says it is not valid, though the GPS has a fix.
        t.push_nav_status(1_000, NavSource::Gnss(0), true);
        t.push_nav_status(1_000, NavSource::Estimator, false);
        t.push_velocity(2_000, v, VelocitySource::Global);
        assert!(t.last_velocity().is_none(), "taken against the estimator's word");
        // The EKF says it is.
        t.push_nav_status(3_000, NavSource::Estimator, true);
        t.push_velocity(4_000, v, VelocitySource::Global);
        assert_eq!(t.last_velocity(), Some(v));
        // The estimator's word grows old (over 2 s): the GPS fix decides.
        t.push_nav_status(1_500_000, NavSource::Gnss(0), true);
        assert!(t.global_velocity_valid(2_004_000));
        let mut g = Telemetry::new();
        g.push_nav_status(0, NavSource::Gnss(0), true);
        assert!(g.global_velocity_valid(1_000_000) && !g.global_velocity_valid(3_000_000));
        // LOCAL_POSITION_NED needs no such word.
        g.push_velocity(5_000_000, v, VelocitySource::Local);
        assert_eq!(g.last_velocity(), Some(v));
    }

    /// GPS_RAW_INT at 5 Hz from `from_s` to `to_s` on receiver `rx`, with
    /// a LOCAL_POSITION_NED at each: the velocities taken, with their time.
    fn gps_phase(t: &mut Telemetry, (from_s, to_s): (f64, f64), rx: u8, fix: bool) -> Vec<u64> {
        let mut taken = vec![];
        let (a, b) = ((from_s * 5.0).round() as u64, (to_s * 5.0).round() as u64);
        for k in a..b {
            let at = k * 200_000;
            t.push_nav_status(at, NavSource::Gnss(rx), fix);
            let v = Vector3::new(k as f64, 0.0, 0.0);
            t.push_velocity(at, v, VelocitySource::Local);
            if t.last_velocity() == Some(v) {
                taken.push(at);
            }
        }
        taken
    }

    #[test]
    fn a_gnss_loss_drops_the_dead_reckoned_velocity() {
        let mut t = Telemetry::new();
        assert_eq!(gps_phase(&mut t, (0.0, 5.0), 0, true).len(), 25);
        // The fix goes: for a second the velocity is still taken (a
        // receiver's single bad word is no loss), then not.
        let taken = gps_phase(&mut t, (5.0, 10.0), 0, false);
        assert!(t.gnss_lost());
        assert_eq!(taken.first(), Some(&5_000_000));
        assert_eq!(taken.last(), Some(&5_800_000), "{taken:?}");
        // Silence keeps the verdict: velocities with no GPS word at all are
        // not taken either.
        t.push_velocity(20_000_000, Vector3::new(1.0, 2.0, 0.0), VelocitySource::Local);
        assert!(t.gnss_lost() && t.last_velocity() != Some(Vector3::new(1.0, 2.0, 0.0)));
        // An autopilot reboot clears the history, not the loss: its
        // receiver, no fix still, keeps the velocity unused.
        t.clear();
        assert!(t.gnss_lost());
        // Velocities dropped, no receiver heard since the reboot: unwatched
        // (GPS_RAW_INT is asked for again, and the loss would otherwise
        // never end unseen).
        t.push_velocity(20_100_000, Vector3::new(1.0, 2.0, 0.0), VelocitySource::Local);
        assert!(t.gnss_unwatched() && t.last_velocity().is_none());
        assert!(gps_phase(&mut t, (20.2, 21.0), 0, false).is_empty());
        assert!(!t.gnss_unwatched());
        // Back after a second of 3D fix.
        let taken = gps_phase(&mut t, (21.0, 25.0), 0, true);
        assert!(!t.gnss_lost());
        assert_eq!(taken.first(), Some(&22_000_000), "{taken:?}");
        assert_eq!(taken.len(), 15);
        // The option off: the velocity is always taken.
        let mut off = Telemetry::new().velocity_needs_gnss(false);
        gps_phase(&mut off, (0.0, 2.0), 0, true);
        assert_eq!(gps_phase(&mut off, (2.0, 6.0), 0, false).len(), 20);
        assert!(!off.gnss_lost());
        off.clear();
        assert_eq!(
            gps_phase(&mut off, (0.0, 2.0), 0, false).len(),
            10,
            "clear() keeps the option"
        );
    }

    /// A receiver that restarts with the autopilot says no fix while it
    /// reacquires: after a reboot with the fix held that is no loss, as it
    /// is none at start-up.
    #[test]
    fn a_reboot_with_the_fix_held_starts_over() {
        let mut t = Telemetry::new();
        gps_phase(&mut t, (0.0, 5.0), 0, true);
        t.clear();
        assert!(!t.gnss_lost());
        assert_eq!(gps_phase(&mut t, (5.0, 10.0), 0, false).len(), 25);
        assert!(!t.gnss_lost());
        // Once it has its fix again, its loss counts.
        gps_phase(&mut t, (10.0, 12.0), 0, true);
        gps_phase(&mut t, (12.0, 14.0), 0, false);
        assert!(t.gnss_lost());
    }

    #[test]
    fn velocities_with_no_gps_word_are_unwatched() {
        let mut t = Telemetry::new();
        assert!(!t.gnss_unwatched(), "no velocity yet");
        t.push_velocity(1_000, Vector3::new(1.0, 0.0, 0.0), VelocitySource::Local);
        assert!(t.gnss_unwatched());
        t.push_nav_status(2_000, NavSource::Gnss(1), true);
        assert!(!t.gnss_unwatched(), "the second receiver's word counts");
        let mut off = Telemetry::new().velocity_needs_gnss(false);
        off.push_velocity(1_000, Vector3::new(1.0, 0.0, 0.0), VelocitySource::Local);
        assert!(!off.gnss_unwatched(), "no fix needed: nothing to watch");
        t.clear();
        t.push_velocity(3_000, Vector3::new(1.0, 0.0, 0.0), VelocitySource::Local);
        assert!(
            t.gnss_unwatched(),
            "after a reboot the link's words are to be seen again"
        );
    }

    #[test]
    fn a_second_receiver_with_a_fix_keeps_the_velocity() {
        let mut g = Gnss::default();
        for k in 0..50u64 {
            let at = k * 200_000;
            g.push(at, 0, k < 10);
            g.push(at + 1, 1, true);
        }
        assert!(!g.lost(), "receiver 1 still has its fix");
        // Receiver 1 falls silent: after 3 s its word says nothing, and
        // receiver 0's (no fix) decides, a second later.
        let mut lost_at = None;
        for k in 50..100u64 {
            let at = k * 200_000;
            g.push(at, 0, false);
            if g.lost() && lost_at.is_none() {
                lost_at = Some(at);
            }
        }
        let quiet_from = 49 * 200_000 + 1;
        let lost_at = lost_at.expect("never lost");
        assert!(
            lost_at >= quiet_from + GNSS_WORD_US + GNSS_HOLD_US - 200_000
                && lost_at <= quiet_from + GNSS_WORD_US + GNSS_HOLD_US + 200_000,
            "{lost_at}"
        );
        // A vehicle whose receiver never had a fix (indoors, a bad
        // antenna) has not lost one.
        let mut never = Gnss::default();
        for k in 0..50u64 {
            never.push(k * 200_000, 0, false);
        }
        assert!(!never.lost());
        // A receiver index past those known is ignored, not a panic, and
        // says nothing: the next no-fix word is still no loss.
        never.push(10_000_000, 7, true);
        never.push(10_200_000, 0, false);
        never.push(11_400_000, 0, false);
        assert!(!never.lost());
        // A spare that never had a fix does not make a loss when the one
        // with the fix falls silent.
        let mut spare = Gnss::default();
        for k in 0..60u64 {
            let at = k * 200_000;
            if k < 10 {
                spare.push(at, 0, true);
            }
            spare.push(at + 1, 1, false);
        }
        assert!(!spare.lost());
    }

    #[test]
    fn interpolates_and_wraps_yaw() {
        let mut t = Telemetry::new();
        t.push_attitude(1000, Attitude::deg(0.0, 0.0, 170.0));
        t.push_attitude(2000, Attitude::deg(10.0, 0.0, -170.0));
        t.push_velocity(1000, Vector3::new(0.0, 0.0, 0.0), VelocitySource::Local);
        t.push_velocity(2000, Vector3::new(2.0, -4.0, 0.0), VelocitySource::Local);
        let s = t.at(1500).unwrap();
        assert!(
            (s.attitude.yaw.to_degrees() - 180.0).abs() < 1e-9,
            "{:?}",
            s.attitude
        );
        assert!((s.attitude.roll.to_degrees() - 5.0).abs() < 1e-9);
        assert!((s.v_ned - Vector3::new(1.0, -2.0, 0.0)).norm() < 1e-12);
        // Past the newest: held.
        assert_eq!(t.at(9000).unwrap().v_ned, Vector3::new(2.0, -4.0, 0.0));
        assert!(t.is_fresh(2400, 500_000));
        assert!(!t.is_fresh(600_000, 500_000));
    }

    #[test]
    fn local_velocity_wins_over_global() {
        let mut t = Telemetry::new();
        t.push_attitude(0, Attitude::default());
        t.push_velocity(0, Vector3::new(1.0, 0.0, 0.0), VelocitySource::Local);
        t.push_velocity(10, Vector3::new(9.0, 0.0, 0.0), VelocitySource::Global);
        assert_eq!(t.at(10).unwrap().v_ned.x, 1.0);
        // Without LOCAL_POSITION_NED for a second, GLOBAL_POSITION_INT counts
        // (while the autopilot says its velocity is valid).
        t.push_nav_status(1_900_000, NavSource::Estimator, true);
        t.push_velocity(2_000_000, Vector3::new(3.0, 0.0, 0.0), VelocitySource::Global);
        assert_eq!(t.at(2_000_000).unwrap().v_ned.x, 3.0);
    }

    #[test]
    fn needs_both_streams_and_rejects_nan() {
        let mut t = Telemetry::new();
        t.push_attitude(0, Attitude::default());
        assert!(t.at(0).is_none());
        assert!(!t.is_fresh(0, 1));
        t.push_velocity(0, Vector3::new(f64::NAN, 0.0, 0.0), VelocitySource::Local);
        assert!(t.at(0).is_none());
    }
}
