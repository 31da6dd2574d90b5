//! ArduCopter SITL through a GNSS loss, with and without the velocity aid
//! (issue 20, item 5, for ArduPilot: VISION_SPEED_ESTIMATE into EKF3's
//! ExternalNav velocity).

use super::sitl_support::ardupilot::{self, Leg};
use super::sitl_support::gcs::Gcs;
use super::sitl_support::score::{self, Score};
use super::sitl_support::{have, repo};
use super::{start_flowshadow, Scratch};
use std::time::Duration;

/// The legs of the GNSS-loss flights: the loss 8 s into the first.
const GNSS_LEGS: [Leg; 3] = [
    Leg {
        track_deg: 0.0,
        speed: 5.0,
        yaw_off_deg: 0.0,
        seconds: 18.0,
    },
    Leg {
        track_deg: 90.0,
        speed: 5.0,
        yaw_off_deg: 0.0,
        seconds: 25.0,
    },
    Leg {
        track_deg: 200.0,
        speed: 5.0,
        yaw_off_deg: 0.0,
        seconds: 25.0,
    },
];
/// The GNSS stays off this long, s.
pub const GNSS_OFF_S: f64 = 60.0;

/// What a GNSS-loss flight measured (times: s since the loss).
pub struct GnssLoss {
    /// "GNSS fix lost", "velocity lost, ...", "GNSS fix back" from us.
    pub lost_said: Option<f64>,
    pub fallback_said: Option<(f64, String)>,
    pub back_said: Option<f64>,
    /// Our claimed winds from the fallback's start to the GNSS's return.
    pub held: Score,
    /// VISION_SPEED_ESTIMATEs from us at the ground station, and their
    /// median error against SIM_STATE's velocity, m/s.
    pub aids: usize,
    pub aid_err_median: f64,
    /// The longest gap between two aids in the first 45 s of the outage,
    /// s (`velocity_aid_max_s` ends it at 60).
    pub aid_gap_s: f64,
    /// The EKF's horizontal position error (GLOBAL_POSITION_INT against
    /// SIMSTATE) at the loss and GNSS_OFF_S after, m.
    pub drift_m: [f64; 2],
    /// ArduCopter's modes over the outage.
    pub modes: Vec<u32>,
}

/// ArduCopter flies GNSS_LEGS in a 5 m/s wind from 250 deg, GNSS off 8 s
/// into the first leg for GNSS_OFF_S (`SIM_GPS1_ENABLE`), flowshadow on
/// SERIAL1 (its simulated array following SIM_STATE). With `aid`, our
/// velocity aid on and ArduPilot told to fuse it (docs/blind.md: VISO_TYPE
/// 1, EK3_SRC2_VELXY 6, EK3_SRC_OPTIONS 1).
pub fn gnss_loss_flight(name: &str, aid: bool) -> Option<GnssLoss> {
    use mavlink::dialects::ardupilotmega::MavMessage as Msg;
    if !have("ArduCopter", "ardupilot.sh", &["copter"]) {
        return None;
    }
    let dir = Scratch::new(name);
    let config = "config/ardupilot-sitl.toml";
    let (from_deg, speed) = (250.0, 5.0);
    let truth = score::toward_ned(from_deg, speed);
    if aid {
        std::fs::write(
            dir.join("extra.parm"),
            // ARMING_CHECK: all but VisualOdometry (bit 18), which
            // refuses to arm while no aid flows (none does beside a GNSS).
            "VISO_TYPE 1\nEK3_SRC2_VELXY 6\nEK3_SRC_OPTIONS 1\nVISO_VEL_M_NSE 1.0\nARMING_CHECK 1835006\n",
        )
        .unwrap();
    }
    let sitl = ardupilot::start("copter", dir.path()).unwrap_or_else(|e| panic!("{e}"));
    let g = &sitl.gcs;
    ardupilot::request_streams(g);
    g.request_interval(24, 2.0); // GPS_RAW_INT
    g.request_interval(108, 10.0); // SIM_STATE: the true velocity
    g.request_interval(164, 10.0); // SIMSTATE: the true position
    ardupilot::set_wind(g, from_deg as f32, speed as f32, 0.0, true).unwrap_or_else(|e| panic!("{e}"));
    let text = std::fs::read_to_string(repo(config)).unwrap();
    let cfg = dir.join("gnss.toml");
    let text = if aid {
        assert!(
            !text.contains("velocity_aid"),
            "{config} changed: update this test"
        );
        text.replace("[output]\n", "[output]\nvelocity_aid = true\n")
    } else {
        text
    };
    // The simulated array follows SIM_STATE: after the loss the
    // autopilot's velocity is dead-reckoned, the whiskers feel the truth.
    assert!(text.contains("[sim]\n"), "{config} changed: update this test");
    let text = text.replace("[sim]\n", "[sim]\nfollow_sim_state = true\n");
    std::fs::write(&cfg, text).unwrap();
    let connect = format!("tcpout:127.0.0.1:{}", sitl.serial1());
    let fs = start_flowshadow(&dir, cfg.to_str().unwrap(), &connect, truth, &[]);
    // The EKF's position error now, m.
    let drift = |g: &Gcs| {
        let ekf = ardupilot::position(g)?;
        let sim = g.latest(|m| match m {
            Msg::SIMSTATE(s) => Some((s.lat, s.lng)),
            _ => None,
        })?;
        let (n, e) = ardupilot::offset_m(sim, ekf);
        Some(n.hypot(e))
    };
    let mut modes = vec![];
    let (t_off, drift_m) = std::thread::scope(|s| {
        let flying = s.spawn(|| ardupilot::fly_copter(g, 20.0, &GNSS_LEGS));
        ardupilot::until(g, "take-off", Duration::from_secs(150), |g| {
            ardupilot::height(g).is_some_and(|h| h > 18.5)
        })
        .unwrap_or_else(|e| panic!("{e}"));
        std::thread::sleep(Duration::from_secs(8));
        let d0 = drift(g).unwrap_or(f64::NAN);
        g.set_param("SIM_GPS1_ENABLE", 0.0)
            .unwrap_or_else(|e| panic!("{e}"));
        let t_off = g.now();
        while g.now() < t_off + GNSS_OFF_S {
            if let Some(m) = ardupilot::mode(g) {
                if modes.last() != Some(&m) {
                    modes.push(m);
                }
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        let d1 = drift(g).unwrap_or(f64::NAN);
        g.set_param("SIM_GPS1_ENABLE", 1.0)
            .unwrap_or_else(|e| panic!("{e}"));
        std::thread::sleep(Duration::from_secs(8));
        // The flight itself may not finish: without GNSS ArduCopter lands.
        let _ = flying.join();
        (t_off, [d0, d1])
    });
    let log = g.messages();
    let sys = g.target.0;
    let ours: Vec<_> = log.iter().filter(|r| r.sys == sys && r.comp == 191).collect();
    let said = |want: &str| {
        ours.iter().find_map(|r| match &r.msg {
            Msg::STATUSTEXT(t) if super::sitl_support::gcs::text(&t.text).contains(want) && r.t >= t_off => {
                Some((r.t - t_off, super::sitl_support::gcs::text(&t.text)))
            }
            _ => None,
        })
    };
    let lost_said = said("GNSS fix lost").map(|s| s.0);
    let fallback_said = said("velocity lost,");
    let back_said = said("GNSS fix back").map(|s| s.0);
    let from = t_off + fallback_said.as_ref().map_or(5.0, |f| f.0);
    let held = score::score(
        &score::claimed(&score::wind_covs(&log, sys, 191), from, t_off + GNSS_OFF_S),
        truth,
    );
    // Each aid against the newest SIM_STATE velocity before it.
    let mut sim_v = None;
    let mut errs = vec![];
    let mut span: Option<(f64, f64)> = None;
    let mut theirs = vec![];
    // The autopilot's side of the outage, to tell its trouble from ours:
    // its EKF's velocity error against SIM_STATE (LOCAL_POSITION_NED), and
    // its velocity innovations' test ratio (EKF_STATUS_REPORT), at their
    // largest (value, s since the loss).
    let outage = |t: f64| t >= t_off && t <= t_off + GNSS_OFF_S;
    let mut ekf_v_err: Option<(f64, f64)> = None;
    // Every 5 s of the outage: the EKF's largest velocity error, the aids.
    let mut per5 = vec![(0.0f64, 0usize); (GNSS_OFF_S / 5.0) as usize + 1];
    let mut gap: Option<(f64, f64)> = None;
    let mut last_aid: Option<f64> = None;
    let mut vel_ratio: Option<(f64, f64)> = None;
    let larger = |m: &mut Option<(f64, f64)>, v: f64, t: f64| {
        if m.is_none_or(|(x, _)| v > x) {
            *m = Some((v, t));
        }
    };
    for r in &log {
        match &r.msg {
            Msg::SIM_STATE(s) if r.sys == sys => sim_v = Some((s.vn as f64, s.ve as f64)),
            Msg::LOCAL_POSITION_NED(p) if r.sys == sys && r.comp != 191 && outage(r.t) => {
                if let Some((n, e)) = sim_v {
                    let err = (p.vx as f64 - n).hypot(p.vy as f64 - e);
                    larger(&mut ekf_v_err, err, r.t - t_off);
                    let k = ((r.t - t_off) / 5.0) as usize;
                    per5[k].0 = per5[k].0.max(err);
                }
            }
            Msg::EKF_STATUS_REPORT(x) if r.sys == sys && outage(r.t) => {
                larger(&mut vel_ratio, x.velocity_variance as f64, r.t - t_off);
            }
            Msg::VISION_SPEED_ESTIMATE(v) if r.comp == 191 => {
                let t = r.t - t_off;
                span = Some(span.map_or((t, t), |(a, _)| (a, t)));
                if outage(r.t) {
                    per5[(t / 5.0) as usize].1 += 1;
                    if let Some(l) = last_aid.filter(|_| t <= 45.0) {
                        larger(&mut gap, t - l, l);
                    }
                    last_aid = Some(t);
                }
                if let Some((n, e)) = sim_v {
                    errs.push((v.x as f64 - n).hypot(v.y as f64 - e));
                }
            }
            Msg::STATUSTEXT(x) if r.comp != 191 && r.t >= t_off && r.t <= t_off + GNSS_OFF_S => {
                theirs.push(format!(
                    "{:.0} s {}",
                    r.t - t_off,
                    super::sitl_support::gcs::text(&x.text)
                ));
            }
            _ => {}
        }
    }
    eprintln!("{name}: aids from {span:?} s after the loss; the autopilot said: {theirs:?}");
    let aid_err_median = score::quantile(&mut errs, 0.5);
    eprintln!(
        "{name}: aid error p90 {:.2} m/s, largest {:.2} m/s; the EKF's velocity error at its largest {ekf_v_err:?} (m/s, s), its velocity test ratio at its largest {vel_ratio:?}; the longest gap between aids {gap:?} (s, from s); per 5 s, the EKF's largest velocity error and the aids: {}",
        score::quantile(&mut errs, 0.9),
        score::quantile(&mut errs, 1.0),
        per5.iter()
            .map(|(e, n)| format!("{e:.1}/{n}"))
            .collect::<Vec<_>>()
            .join(" "),
    );
    let aids = errs.len();
    let m = GnssLoss {
        lost_said,
        fallback_said,
        back_said,
        held,
        aids,
        aid_err_median,
        aid_gap_s: gap.map_or(f64::NAN, |g| g.0),
        drift_m,
        modes,
    };
    eprintln!(
        "{name}: GNSS fix lost said {:?} s after SIM_GPS1_ENABLE = 0, fallback {:?}, back {:?} s; held winds: {}",
        m.lost_said, m.fallback_said, m.back_said, m.held
    );
    eprintln!(
        "{name}: aids {} (error median {:.2} m/s); EKF position error {:.1} m at the loss, {:.1} m after {GNSS_OFF_S} s; modes {:?}",
        m.aids, m.aid_err_median, m.drift_m[0], m.drift_m[1], m.modes
    );
    if m.lost_said.is_none() {
        eprintln!("{name}: flowshadow:\n{}", fs.tail(30));
    }
    Some(m)
}
