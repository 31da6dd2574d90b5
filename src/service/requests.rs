//! What the service asks the autopilot to stream (SET_MESSAGE_INTERVAL),
//! and when: the engine sends what [`Requests::due`] returns once a second.
//!
//! - **The telemetry** (ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT)
//!   at `[link] stream_hz`: asked once, and again while one has not come
//!   for a second, at most every 2 s.
//! - **The velocity's validity**, once per boot at 2 Hz: GPS_RAW_INT, and on
//!   ArduPilot EKF_STATUS_REPORT (and SIM_STATE when the simulated array
//!   follows SITL's truth).
//! - **No GPS word:** while velocities come, the fix is needed and no
//!   GPS_RAW_INT (or GPS2_RAW) ever has, GPS_RAW_INT is asked for again
//!   every [`GNSS_ASK_AGAIN_US`], and [`GNSS_UNSEEN_AFTER_US`] after the
//!   first ask the engine is told, once per boot, to say that a GNSS loss
//!   would go unseen.
//! - After the autopilot refuses SET_MESSAGE_INTERVAL nothing more is
//!   asked (the silence is still counted and said).

use crate::link::codec::{ids, AutopilotKind};

/// GPS_RAW_INT not come: asked for again this often, us.
pub const GNSS_ASK_AGAIN_US: u64 = 5_000_000;
/// GPS_RAW_INT not come this long after it was first asked for, with
/// velocities arriving: the engine says so, us.
pub const GNSS_UNSEEN_AFTER_US: u64 = 10_000_000;
/// The interval asked for the validity messages, us (2 Hz).
const STATUS_INTERVAL_US: f32 = 500_000.0;
/// A telemetry stream not seen this long is asked for again, us.
const MISSING_US: u64 = 1_000_000;
/// A stream is asked for at most this often, us.
const ASK_EVERY_US: u64 = 2_000_000;

#[derive(Debug, Clone, Copy)]
struct Stream {
    id: u32,
    last_seen_us: Option<u64>,
    last_request_us: Option<u64>,
}

/// What is due now.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Due {
    /// (message id, interval in us) to ask for.
    pub asks: Vec<(u32, f32)>,
    /// Say that a GNSS loss would go unseen (no GPS word).
    pub gnss_unseen: bool,
}

/// The request schedule of one autopilot.
#[derive(Debug, Clone)]
pub struct Requests {
    streams: [Stream; 3],
    stream_interval_us: f32,
    follow_sim_state: bool,
    refused: bool,
    status_asked: bool,
    /// GPS_RAW_INT first and last asked for in this boot.
    gnss_asked: Option<(u64, u64)>,
    gnss_unseen_said: bool,
}

impl Requests {
    /// Telemetry streams at `stream_interval_us`; SIM_STATE asked for too
    /// when `follow_sim_state`.
    pub fn new(stream_interval_us: f32, follow_sim_state: bool) -> Self {
        let stream = |id| Stream {
            id,
            last_seen_us: None,
            last_request_us: None,
        };
        Self {
            streams: [
                stream(ids::ATTITUDE),
                stream(ids::LOCAL_POSITION_NED),
                stream(ids::GLOBAL_POSITION_INT),
            ],
            stream_interval_us,
            follow_sim_state,
            refused: false,
            status_asked: false,
            gnss_asked: None,
            gnss_unseen_said: false,
        }
    }

    /// A message `id` from the autopilot arrived at `t_us`.
    pub fn seen(&mut self, id: u32, t_us: u64) {
        for s in self.streams.iter_mut().filter(|s| s.id == id) {
            s.last_seen_us = Some(t_us);
        }
    }

    /// The autopilot refused SET_MESSAGE_INTERVAL: asking again would only
    /// repeat the refusal.
    pub fn refused(&mut self) {
        self.refused = true;
    }

    /// The autopilot rebooted: it forgot the intervals asked.
    pub fn rebooted(&mut self) {
        self.status_asked = false;
        self.gnss_asked = None;
        self.gnss_unseen_said = false;
    }

    /// What to ask for at `now` of an autopilot of `kind`;
    /// `gnss_unwatched`: velocities come with no GPS word
    /// ([`crate::service::telemetry::Telemetry::gnss_unwatched`]).
    pub fn due(&mut self, now: u64, kind: AutopilotKind, gnss_unwatched: bool) -> Due {
        let mut due = Due::default();
        if !self.refused {
            let interval = self.stream_interval_us;
            for s in self.streams.iter_mut() {
                let missing = s.last_seen_us.is_none_or(|t| now.saturating_sub(t) > MISSING_US);
                let may = s
                    .last_request_us
                    .is_none_or(|t| now.saturating_sub(t) >= ASK_EVERY_US);
                if (s.last_request_us.is_none() || missing) && may {
                    s.last_request_us = Some(now);
                    due.asks.push((s.id, interval));
                }
            }
        }
        // The GPS word's silence counts from the first call of the boot.
        let (first, last) = *self.gnss_asked.get_or_insert((now, now));
        if !self.status_asked && !self.refused {
            self.status_asked = true;
            due.asks.push((ids::GPS_RAW_INT, STATUS_INTERVAL_US));
            if kind == AutopilotKind::ArduPilot {
                due.asks.push((ids::EKF_STATUS_REPORT, STATUS_INTERVAL_US));
                if self.follow_sim_state {
                    due.asks.push((ids::SIM_STATE, self.stream_interval_us));
                }
            } else if kind == AutopilotKind::Px4 && self.follow_sim_state {
                due.asks
                    .push((ids::HIL_STATE_QUATERNION, self.stream_interval_us));
            }
        } else if gnss_unwatched && !self.refused && now.saturating_sub(last) >= GNSS_ASK_AGAIN_US {
            self.gnss_asked = Some((first, now));
            due.asks.push((ids::GPS_RAW_INT, STATUS_INTERVAL_US));
        }
        if gnss_unwatched && !self.gnss_unseen_said && now.saturating_sub(first) >= GNSS_UNSEEN_AFTER_US {
            self.gnss_unseen_said = true;
            due.gnss_unseen = true;
        }
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000;

    fn ids_of(d: &Due) -> Vec<u32> {
        d.asks.iter().map(|a| a.0).collect()
    }

    #[test]
    fn everything_once_then_only_what_stopped() {
        let mut r = Requests::new(20_000.0, true);
        let d = r.due(0, AutopilotKind::ArduPilot, false);
        assert_eq!(
            ids_of(&d),
            [
                ids::ATTITUDE,
                ids::LOCAL_POSITION_NED,
                ids::GLOBAL_POSITION_INT,
                ids::GPS_RAW_INT,
                ids::EKF_STATUS_REPORT,
                ids::SIM_STATE
            ]
        );
        assert_eq!(d.asks[0].1, 20_000.0);
        assert_eq!(d.asks[3].1, 500_000.0);
        // All three streams flowing: nothing more.
        for t in 1..=10 {
            for id in [ids::ATTITUDE, ids::LOCAL_POSITION_NED, ids::GLOBAL_POSITION_INT] {
                r.seen(id, t * S - S / 2);
            }
            assert_eq!(r.due(t * S, AutopilotKind::ArduPilot, false), Due::default());
        }
        // ATTITUDE last seen at 9.5 s: asked again once a second late, then
        // every 2 s.
        let asked: Vec<u64> = (11..=16)
            .filter(|&t| {
                for id in [ids::LOCAL_POSITION_NED, ids::GLOBAL_POSITION_INT] {
                    r.seen(id, t * S - S / 2);
                }
                ids_of(&r.due(t * S, AutopilotKind::ArduPilot, false)) == [ids::ATTITUDE]
            })
            .collect();
        assert_eq!(asked, [11, 13, 15]);
    }

    #[test]
    fn px4_gets_no_ardupilot_messages() {
        let mut r = Requests::new(20_000.0, true);
        let d = r.due(0, AutopilotKind::Px4, false);
        assert!(!ids_of(&d).contains(&ids::EKF_STATUS_REPORT));
        assert!(!ids_of(&d).contains(&ids::SIM_STATE));
        assert!(ids_of(&d).contains(&ids::GPS_RAW_INT));
        // Following the simulator's truth: PX4 SIH's, not ArduPilot's.
        assert!(ids_of(&d).contains(&ids::HIL_STATE_QUATERNION));
        let d = Requests::new(20_000.0, false).due(0, AutopilotKind::Px4, false);
        assert!(!ids_of(&d).contains(&ids::HIL_STATE_QUATERNION));
        let d = Requests::new(20_000.0, true).due(0, AutopilotKind::ArduPilot, false);
        assert!(!ids_of(&d).contains(&ids::HIL_STATE_QUATERNION));
    }

    #[test]
    fn no_gps_word_is_asked_again_and_said_once_per_boot() {
        let mut r = Requests::new(20_000.0, false);
        let mut gps = vec![];
        let mut said = vec![];
        for t in 0..=30 {
            let d = r.due(t * S, AutopilotKind::ArduPilot, true);
            if ids_of(&d).contains(&ids::GPS_RAW_INT) {
                gps.push(t);
            }
            if d.gnss_unseen {
                said.push(t);
            }
        }
        assert_eq!(gps, [0, 5, 10, 15, 20, 25, 30]);
        assert_eq!(said, [10]);
        // A reboot: asked and counted again.
        r.rebooted();
        let d = r.due(40 * S, AutopilotKind::ArduPilot, true);
        assert!(ids_of(&d).contains(&ids::GPS_RAW_INT) && !d.gnss_unseen);
        assert!(r.due(50 * S, AutopilotKind::ArduPilot, true).gnss_unseen);
        // The word came (no longer unwatched): nothing more.
        let mut r = Requests::new(20_000.0, false);
        r.due(0, AutopilotKind::ArduPilot, true);
        for t in 1..=30 {
            let d = r.due(t * S, AutopilotKind::ArduPilot, false);
            assert!(!ids_of(&d).contains(&ids::GPS_RAW_INT) && !d.gnss_unseen, "{t}");
        }
    }

    #[test]
    fn after_a_refusal_nothing_is_asked_but_the_silence_is_said() {
        let mut r = Requests::new(20_000.0, false);
        r.refused();
        let mut said = 0;
        for t in 0..=20 {
            let d = r.due(t * S, AutopilotKind::ArduPilot, true);
            assert!(d.asks.is_empty(), "{t}: {d:?}");
            said += usize::from(d.gnss_unseen);
        }
        assert_eq!(said, 1);
    }
}
