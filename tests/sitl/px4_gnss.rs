//! PX4 SIH through a GNSS loss, with and without the velocity aid (issue
//! 20, item 5, for PX4: ODOMETRY velocity into EKF2's external vision).

use super::sitl_support::ardupilot::{offset_m, position};
use super::sitl_support::gcs::Gcs;
use super::sitl_support::{have, px4, repo, score};
use super::{start_flowshadow, Scratch};
use mavlink::dialects::ardupilotmega::MavMessage as Msg;
use std::time::Duration;

/// The GNSS stays away this long, s.
pub const PX4_GNSS_OFF_S: f64 = 40.0;

/// What a PX4 GNSS-loss flight measured (times: s since the loss).
pub struct Px4GnssLoss {
    /// "GNSS fix lost" from us, s after the loss.
    pub lost_said: Option<f64>,
    /// ODOMETRY from us over the outage.
    pub aids: usize,
    /// Their median error against SIH's true velocity, m/s.
    pub aid_err_median: f64,
    /// EKF2's horizontal position error (GLOBAL_POSITION_INT against
    /// HIL_STATE_QUATERNION) at the loss and PX4_GNSS_OFF_S after, m.
    pub drift_m: [f64; 2],
    /// EKF2's largest horizontal velocity error over the outage, m/s.
    pub ekf_v_err_max: f64,
    /// PX4 said "Failsafe activated" in the outage.
    pub failsafe: bool,
}

/// PX4 SIH takes off to 15 m and flies one leg of 300 m at 5 m/s toward
/// 45 deg; 10 s into it the GNSS goes (`SIM_GPS_USED = 3`: fix type 0)
/// for PX4_GNSS_OFF_S. SIH has no wind: the simulated array alone is told
/// one (5 m/s from 250 deg), and follows SIH's true motion
/// (HIL_STATE_QUATERNION), so it feels the airflow `w - v` of our physics.
/// With `aid`: `[output] velocity_aid = true` and `EKF2_EV_CTRL = 4`
/// (external vision velocity).
pub fn px4_gnss_loss_flight(name: &str, aid: bool) -> Option<Px4GnssLoss> {
    if !have("PX4", "px4.sh", &[]) {
        return None;
    }
    let dir = Scratch::new(name);
    let truth = score::toward_ned(250.0, 5.0);
    let sitl = px4::start(dir.path()).unwrap_or_else(|e| panic!("{e}"));
    let g = &sitl.gcs;
    super::ardupilot::request_streams(g);
    g.request_interval(24, 2.0); // GPS_RAW_INT
    g.request_interval(115, 10.0); // HIL_STATE_QUATERNION: the truth
    if aid {
        g.set_param_int("EKF2_EV_CTRL", 4)
            .unwrap_or_else(|e| panic!("{e}"));
    }
    let config = "config/px4-sitl.toml";
    let text = std::fs::read_to_string(repo(config)).unwrap();
    assert!(
        text.contains("[sim]\n") && !text.contains("[output]"),
        "{config} changed: update this test"
    );
    let mut text = text.replace("[sim]\n", "[sim]\nfollow_sim_state = true\n");
    if aid {
        text.push_str("\n[output]\nvelocity_aid = true\n");
    }
    let cfg = dir.join("gnss.toml");
    std::fs::write(&cfg, text).unwrap();
    let connect = format!("udpin:127.0.0.1:{}", sitl.onboard());
    let fs = start_flowshadow(&dir, cfg.to_str().unwrap(), &connect, truth, &[]);
    std::thread::sleep(Duration::from_secs(4));
    let drift = |g: &Gcs| {
        let ekf = position(g)?;
        let sim = g.latest(|m| match m {
            Msg::HIL_STATE_QUATERNION(s) => Some((s.lat, s.lon)),
            _ => None,
        })?;
        let (n, e) = offset_m(sim, ekf);
        Some(n.hypot(e))
    };
    let (t_off, drift_m) = std::thread::scope(|s| {
        let flying = s.spawn(|| px4::fly(g, 15.0, 45.0, 300.0, 5.0));
        super::ardupilot::until(g, "take-off", Duration::from_secs(120), |g| {
            super::ardupilot::height(g).is_some_and(|h| h > 14.0)
        })
        .unwrap_or_else(|e| panic!("{e}"));
        std::thread::sleep(Duration::from_secs(10));
        let d0 = drift(g).unwrap_or(f64::NAN);
        g.set_param_int("SIM_GPS_USED", 3)
            .unwrap_or_else(|e| panic!("{e}"));
        let t_off = g.now();
        std::thread::sleep(Duration::from_secs_f64(PX4_GNSS_OFF_S));
        let d1 = drift(g).unwrap_or(f64::NAN);
        g.set_param_int("SIM_GPS_USED", 10)
            .unwrap_or_else(|e| panic!("{e}"));
        std::thread::sleep(Duration::from_secs(5));
        let _ = flying.join();
        (t_off, [d0, d1])
    });
    let log = g.messages();
    let sys = g.target.0;
    let outage = |t: f64| t >= t_off && t <= t_off + PX4_GNSS_OFF_S;
    let (mut truth_v, mut errs, mut ekf_v_err_max, mut theirs) = (None, vec![], 0.0f64, vec![]);
    let (mut lost_said, mut failsafe) = (None, false);
    for r in &log {
        match &r.msg {
            Msg::HIL_STATE_QUATERNION(s) if r.sys == sys => {
                truth_v = Some((s.vx as f64 / 100.0, s.vy as f64 / 100.0));
            }
            Msg::LOCAL_POSITION_NED(p) if r.sys == sys && r.comp != 191 && outage(r.t) => {
                if let Some((n, e)) = truth_v {
                    ekf_v_err_max = ekf_v_err_max.max((p.vx as f64 - n).hypot(p.vy as f64 - e));
                }
            }
            Msg::ODOMETRY(o) if r.comp == 191 && outage(r.t) => {
                if let Some((n, e)) = truth_v {
                    errs.push((o.vx as f64 - n).hypot(o.vy as f64 - e));
                }
            }
            Msg::STATUSTEXT(x) if outage(r.t) => {
                let t = super::sitl_support::gcs::text(&x.text);
                if r.comp == 191 && lost_said.is_none() && t.contains("GNSS fix lost") {
                    lost_said = Some(r.t - t_off);
                }
                failsafe |= r.comp != 191 && t.contains("Failsafe activated");
                theirs.push(format!("{:.0} s {}: {t}", r.t - t_off, r.comp));
            }
            _ => {}
        }
    }
    let m = Px4GnssLoss {
        lost_said,
        aids: errs.len(),
        aid_err_median: score::quantile(&mut errs, 0.5),
        drift_m,
        ekf_v_err_max,
        failsafe,
    };
    eprintln!("{name}: said over the outage: {theirs:?}");
    eprintln!(
        "{name}: GNSS fix lost said {:?} s after; {} aids seen at the ground station (error median {:.2} m/s); \
         EKF2's position error {:.1} m at the loss, {:.1} m after {PX4_GNSS_OFF_S} s; its velocity error up to {:.1} m/s",
        m.lost_said, m.aids, m.aid_err_median, m.drift_m[0], m.drift_m[1], m.ekf_v_err_max
    );
    if m.lost_said.is_none() {
        eprintln!("{name}: flowshadow:\n{}", fs.tail(30));
    }
    Some(m)
}
