//! Closed-loop tests against real autopilots in SITL: ArduCopter, ArduPlane
//! and PX4 (SIH). `flowshadow run` (the real binary, a config from
//! `config/`) attaches to the autopilot's companion port, its simulated
//! array told the SITL's wind; a ground-station client flies the vehicle and
//! scores the WIND_COV it receives.
//!
//! The binaries come from `FLOWSHADOW_SITL_DIR` (CI: `../shared/sitl`), or
//! `ARDUPILOT_DIR` / `PX4_DIR` (a user's own build). Without them each test
//! says how to point it at a build and passes as skipped, unless
//! `FLOWSHADOW_SITL_REQUIRED=1` (CI). Run alone with
//! `cargo test --release --test sitl -- --nocapture`.

mod common;
mod sitl_support;

use sitl_support::ardupilot::{self, Leg};
use sitl_support::gcs::Gcs;
use sitl_support::px4;
use sitl_support::score::{self, Score};
use sitl_support::{flowshadow, have, repo, scratch, Proc};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The scratch folder, kept (and named) when the test panics.
struct Scratch(Option<tempfile::TempDir>);

impl Scratch {
    fn new(name: &str) -> Scratch {
        Scratch(Some(scratch(name)))
    }
    fn path(&self) -> &Path {
        self.0.as_ref().unwrap().path()
    }
    fn join(&self, f: &str) -> PathBuf {
        self.path().join(f)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        // Kept when the test fails, or always with FLOWSHADOW_SITL_KEEP=1
        // (the sitl/ walkthroughs).
        let keep = std::env::var("FLOWSHADOW_SITL_KEEP").as_deref() == Ok("1");
        if std::thread::panicking() || keep {
            if let Some(d) = self.0.take() {
                eprintln!("sitl: logs kept in {}", d.keep().display());
            }
        }
    }
}

/// `flowshadow run` on `connect`, its array told `wind` (toward N, E).
fn start_flowshadow(dir: &Scratch, config: &str, connect: &str, wind: [f64; 2], extra: &[&str]) -> Proc {
    let mut cmd = flowshadow();
    cmd.arg("run")
        .arg("--config")
        .arg(repo(config))
        .args(["--connect", connect])
        .arg(format!("--sim-wind-ned={},{}", wind[0], wind[1]))
        .arg("--record-tlog")
        .arg(dir.join("flowshadow.tlog"))
        .args(extra)
        .env("RUST_LOG", "info");
    Proc::spawn(cmd, &dir.join("flowshadow.log")).expect("start flowshadow")
}

/// From our own tlog (everything the service received and sent, on one
/// clock): seconds from the first ATTITUDE it received to the first WIND_COV
/// it sent that claims a wind.
fn first_valid_in_tlog(dir: &Scratch) -> f64 {
    use mavlink::dialects::ardupilotmega::MavMessage as M;
    let mut r = flowshadow::io::tlog::TlogReader::open(&dir.join("flowshadow.tlog")).expect("our tlog");
    let (mut tel, mut valid) = (None, None);
    while let Ok(Some(rec)) = r.next_record() {
        match &rec.message {
            Some(M::ATTITUDE(_)) if tel.is_none() && rec.header.component_id != 191 => {
                tel = Some(rec.time_us)
            }
            Some(M::WIND_COV(w)) if rec.header.component_id == 191 && w.wind_x.is_finite() => {
                valid = Some(rec.time_us);
                break;
            }
            _ => {}
        }
    }
    match (tel, valid) {
        (Some(a), Some(b)) => (b as f64 - a as f64) / 1e6,
        _ => f64::NAN,
    }
}

/// `config` with `external_wind = true`, in the scratch folder.
fn with_external_wind(dir: &Scratch, config: &str) -> String {
    let text = std::fs::read_to_string(repo(config)).unwrap();
    assert!(
        text.contains("external_wind = false"),
        "{config} changed: update this test"
    );
    let out = dir.join("external-wind.toml");
    std::fs::write(
        &out,
        text.replace("external_wind = false", "external_wind = true"),
    )
    .unwrap();
    out.to_str().unwrap().to_string()
}

/// pymavlink reads the ground-station link's tlog: our WIND says FROM
/// `from_deg` (median within 5 deg) and agrees with our WIND_COV.
fn pymavlink_checks_wind(dir: &Scratch, g: &Gcs, from: f64, to: f64, from_deg: f64) {
    let o = std::process::Command::new(common::python())
        .arg(repo("tests/python/check_sitl_wind.py"))
        .arg(dir.join("gcs.tlog"))
        .arg(g.target.0.to_string())
        .arg(from_deg.to_string())
        .arg((g.t0_unix + from).to_string())
        .arg((g.t0_unix + to).to_string())
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    eprintln!("pymavlink on the ground-station link: {}", out.trim());
    assert!(
        o.status.success() && out.starts_with("OK"),
        "{out}{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// `flowshadow replay` of our own recording of the flight: its estimates
/// over the same span, scored the same way.
fn replay_own_tlog(dir: &Scratch, g: &Gcs, config: &str, from: f64, to: f64, truth: [f64; 2]) -> Score {
    let est = dir.join("replay-estimates.csv");
    let o = flowshadow()
        .args(["replay", "--tlog"])
        .arg(dir.join("flowshadow.tlog"))
        .arg(format!("--wind-ned={},{}", truth[0], truth[1]))
        .arg("--config")
        .arg(repo(config))
        .arg("--estimates")
        .arg(&est)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "replay failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let text = std::fs::read_to_string(&est).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| {
        head.iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("no {name} in {head:?}"))
    };
    let (ct, cn, ce) = (col("time_us"), col("wind_n_mps"), col("wind_e_mps"));
    let (a, b) = ((g.t0_unix + from) * 1e6, (g.t0_unix + to) * 1e6);
    let winds: Vec<score::Wind> = lines
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let t: f64 = f[ct].parse().ok()?;
            let (n, e): (f64, f64) = (f[cn].parse().ok()?, f[ce].parse().ok()?);
            (t >= a && t <= b && n.is_finite() && e.is_finite()).then_some(score::Wind { t: t / 1e6, n, e })
        })
        .collect();
    score::score(&winds, truth)
}

fn wind_cov_hz(config: &str) -> f64 {
    flowshadow::io::config::Config::load(&repo(config))
        .unwrap()
        .file
        .service
        .wind_cov_hz
}

/// What a closed-loop flight measured.
struct Measured {
    ours: Score,
    theirs: Score,
    rate_hz: f64,
    first_valid_after_telemetry: f64,
    first_valid_in_tlog: f64,
    non_finite: Vec<String>,
    /// The autopilot's own WIND_COV (PX4's EKF2).
    ekf2: Vec<score::Wind>,
}

/// Score our WIND_COV (sys, 191) and ArduPilot's WIND over `[from, to]`;
/// every claimed wind goes to `winds.csv` in `dir` with the attitude then.
fn measure(dir: &Scratch, g: &Gcs, from: f64, to: f64, truth: [f64; 2]) -> Measured {
    let log = g.messages();
    let sys = g.target.0;
    let covs = score::wind_covs(&log, sys, 191);
    score::write_csv(&dir.join("winds.csv"), &log, sys, truth);
    let in_window = covs.iter().filter(|(t, _)| *t >= from && *t <= to).count();
    let ours = score::claimed(&covs, from, to);
    // At the ground station: from our first message there (the service is
    // on the link, the autopilot's telemetry flowing to it).
    let first_tel = log
        .iter()
        .find(|r| r.sys == sys && r.comp == 191)
        .map(|r| r.t)
        .unwrap_or(f64::NAN);
    let first_valid = score::claimed(&covs, 0.0, f64::INFINITY)
        .first()
        .map(|w| w.t)
        .unwrap_or(f64::NAN);
    Measured {
        ours: score::score(&ours, truth),
        theirs: score::score(&score::ardupilot_winds(&log, sys, g.target.1, from, to), truth),
        ekf2: score::claimed(&score::wind_covs(&log, sys, g.target.1), from, to),
        rate_hz: in_window as f64 / (to - from),
        first_valid_after_telemetry: first_valid - first_tel,
        first_valid_in_tlog: first_valid_in_tlog(dir),
        non_finite: score::non_finite_claims(&covs),
    }
}

fn assert_closed_loop(name: &str, m: &Measured, rate: f64, fs: &Proc) {
    eprintln!("{name}: ours (WIND_COV, comp 191): {}", m.ours);
    if m.theirs.n > 0 {
        eprintln!("{name}: the autopilot's own WIND:    {}", m.theirs);
    }
    eprintln!(
        "{name}: WIND_COV rate {:.2} Hz (configured {rate}); first valid WIND_COV {:.2} s after our first \
         message at the ground station, {:.2} s after the first ATTITUDE in our own tlog",
        m.rate_hz, m.first_valid_after_telemetry, m.first_valid_in_tlog
    );
    let ctx = || format!("flowshadow's last lines:\n{}", fs.tail(25));
    assert!(
        m.non_finite.is_empty(),
        "non-finite claims: {:?}\n{}",
        m.non_finite,
        ctx()
    );
    assert!(
        (m.rate_hz - rate).abs() <= 0.2 * rate,
        "WIND_COV at {:.2} Hz, configured {rate}\n{}",
        m.rate_hz,
        ctx()
    );
    assert!(m.ours.n > 0, "no wind claimed\n{}", ctx());
    assert!(
        m.ours.dir_median <= 5.0,
        "heading median {:.1} deg\n{}",
        m.ours.dir_median,
        ctx()
    );
    assert!(
        m.ours.dir_p90 <= 10.0,
        "heading p90 {:.1} deg\n{}",
        m.ours.dir_p90,
        ctx()
    );
    assert!(
        m.ours.speed_median <= 0.5,
        "speed median {:.2} m/s\n{}",
        m.ours.speed_median,
        ctx()
    );
    for (what, t) in [
        (
            "at the ground station (after our first message)",
            m.first_valid_after_telemetry,
        ),
        ("in our tlog (after the first ATTITUDE)", m.first_valid_in_tlog),
    ] {
        assert!(
            t <= 2.0,
            "first valid WIND_COV {t:.2} s after the first telemetry {what}\n{}",
            ctx()
        );
    }
}

/// Four legs at different tracks and speeds (3-10 m/s), one with the nose
/// 90 deg off the track.
const COPTER_LEGS: [Leg; 4] = [
    Leg {
        track_deg: 0.0,
        speed: 8.0,
        yaw_off_deg: 0.0,
        seconds: 12.0,
    },
    Leg {
        track_deg: 90.0,
        speed: 10.0,
        yaw_off_deg: 0.0,
        seconds: 11.0,
    },
    Leg {
        track_deg: 225.0,
        speed: 3.0,
        yaw_off_deg: 90.0,
        seconds: 11.0,
    },
    Leg {
        track_deg: 300.0,
        speed: 5.0,
        yaw_off_deg: 0.0,
        seconds: 11.0,
    },
];

#[test]
fn arducopter_closed_loop() {
    if !have("ArduCopter", "ardupilot.sh", &["copter"]) {
        return;
    }
    let t_start = Instant::now();
    let dir = Scratch::new("arducopter");
    let config = "config/ardupilot-sitl.toml";
    let (from_deg, speed) = (250.0, 5.0);
    let truth = score::toward_ned(from_deg, speed);
    let sitl = ardupilot::start("copter", dir.path()).unwrap_or_else(|e| panic!("{e}"));
    let g = &sitl.gcs;
    ardupilot::request_streams(g);
    // FLOWSHADOW_SITL_TURB=N: SITL's turbulence (SIM_WIND_TURB, m/s); the
    // simulated array is still told the mean wind only.
    let turb: f32 = std::env::var("FLOWSHADOW_SITL_TURB")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0);
    if turb > 0.0 {
        eprintln!("arducopter: SIM_WIND_TURB = {turb} m/s; the simulated array is told the mean wind only");
    }
    ardupilot::set_wind(g, from_deg as f32, speed as f32, turb, true).unwrap_or_else(|e| panic!("{e}"));
    g.set_param("LAND_SPEED", 150.0).unwrap_or_else(|e| panic!("{e}"));
    let connect = format!("tcpout:127.0.0.1:{}", sitl.serial1());
    // config/ardupilot-sitl.toml, with MAV_CMD_EXTERNAL_WIND_ESTIMATE on.
    let fs = start_flowshadow(&dir, &with_external_wind(&dir, config), &connect, truth, &[]);
    let flight = ardupilot::fly_copter(g, 20.0, &COPTER_LEGS)
        .unwrap_or_else(|e| panic!("{e}\nflowshadow:\n{}", fs.tail(20)));
    let m = measure(&dir, g, flight.airborne, flight.legs_done, truth);
    eprintln!(
        "arducopter: armed {:.0} s, airborne {:.0} s, legs done {:.0} s, landed {:.0} s; wall {:.0} s",
        flight.armed,
        flight.airborne,
        flight.legs_done,
        flight.landed,
        t_start.elapsed().as_secs_f64()
    );
    assert_closed_loop("arducopter", &m, wind_cov_hz(config), &fs);
    let wall = t_start.elapsed();
    // ArduPilot's answer to the external wind estimate.
    let log = std::fs::read_to_string(&fs.log).unwrap();
    let acks: Vec<&str> = log.lines().filter(|l| l.contains("COMMAND_ACK")).collect();
    eprintln!("arducopter: MAV_CMD_EXTERNAL_WIND_ESTIMATE answered: {acks:?}");
    assert!(
        !acks.is_empty(),
        "no COMMAND_ACK for MAV_CMD_EXTERNAL_WIND_ESTIMATE\n{}",
        fs.tail(25)
    );
    // WIND (FROM) as a ground station decodes it, with pymavlink.
    pymavlink_checks_wind(&dir, g, flight.airborne, flight.legs_done, from_deg);
    // The same flight offline from our own recording.
    let off = replay_own_tlog(&dir, g, config, flight.airborne, flight.legs_done, truth);
    eprintln!("arducopter: replayed from our tlog:   {off}");
    assert!(
        (off.dir_median - m.ours.dir_median).abs() <= 1.0,
        "replay median {:.1} deg, live {:.1} deg",
        off.dir_median,
        m.ours.dir_median
    );
    assert!(wall < Duration::from_secs(180), "took {wall:?}");
}

#[test]
fn arduplane_closed_loop() {
    if !have("ArduPlane", "ardupilot.sh", &["plane"]) {
        return;
    }
    let t_start = Instant::now();
    let dir = Scratch::new("arduplane");
    let config = "config/ardupilot-sitl.toml";
    // The plane's airflow is its airspeed, 10 m/s: near the array's response
    // peak (11.1 m/s), where its speed is least observable (about 0.5 m/s
    // error), so the wind's heading error goes as 0.5 m/s over the wind.
    let (from_deg, speed) = (200.0, 6.0);
    let truth = score::toward_ned(from_deg, speed);
    let sitl = ardupilot::start("plane", dir.path()).unwrap_or_else(|e| panic!("{e}"));
    let g = &sitl.gcs;
    ardupilot::request_streams(g);
    ardupilot::set_wind(g, from_deg as f32, speed as f32, 0.0, false).unwrap_or_else(|e| panic!("{e}"));
    // Slow enough for the array's range (airflow < 14.6 m/s).
    for (name, v) in [
        ("AIRSPEED_CRUISE", 10.0),
        ("AIRSPEED_MIN", 8.0),
        ("ROLL_LIMIT_DEG", 30.0),
    ] {
        g.set_param(name, v).unwrap_or_else(|e| panic!("{e}"));
    }
    let connect = format!("tcpout:127.0.0.1:{}", sitl.serial1());
    let fs = start_flowshadow(&dir, config, &connect, truth, &[]);
    let waypoints = [(250.0, 0.0), (250.0, 250.0), (0.0, 250.0), (0.0, 0.0)];
    let flight = ardupilot::fly_plane(g, 40.0, &waypoints, 25.0)
        .unwrap_or_else(|e| panic!("{e}\nflowshadow:\n{}", fs.tail(20)));
    let m = measure(&dir, g, flight.airborne, flight.legs_done, truth);
    eprintln!(
        "arduplane: armed {:.0} s, airborne {:.0} s, waypoints done {:.0} s; wall {:.0} s",
        flight.armed,
        flight.airborne,
        flight.legs_done,
        t_start.elapsed().as_secs_f64()
    );
    assert_closed_loop("arduplane", &m, wind_cov_hz(config), &fs);
    assert!(
        t_start.elapsed() < Duration::from_secs(180),
        "took {:?}",
        t_start.elapsed()
    );
}

#[test]
fn px4_sih_closed_loop() {
    if !have("PX4", "px4.sh", &[]) {
        return;
    }
    let t_start = Instant::now();
    let dir = Scratch::new("px4");
    // SIH has no wind: the simulated array alone is told one.
    let (from_deg, speed) = (120.0, 5.0);
    let truth = score::toward_ned(from_deg, speed);
    let sitl = px4::start(dir.path()).unwrap_or_else(|e| panic!("{e}"));
    let g = &sitl.gcs;
    ardupilot::request_streams(g);
    // config/px4-sitl.toml, with EKF2's wind seeded from ours while landed.
    let config = "config/px4-sitl.toml";
    let connect = format!("udpin:127.0.0.1:{}", sitl.onboard());
    let fs = start_flowshadow(&dir, &with_external_wind(&dir, config), &connect, truth, &[]);
    // Landed, a few seconds for MAV_CMD_EXTERNAL_WIND_ESTIMATE and its ACKs.
    std::thread::sleep(Duration::from_secs(6));
    let flight =
        px4::fly(g, 15.0, 45.0, 120.0, 5.0).unwrap_or_else(|e| panic!("{e}\nflowshadow:\n{}", fs.tail(20)));
    let m = measure(&dir, g, flight.airborne, flight.legs_done, truth);
    let ekf2 = score::score(&m.ekf2, [0.0, 0.0]);
    eprintln!(
        "px4: armed {:.0} s, airborne {:.0} s, leg done {:.0} s, landed {:.0} s; wall {:.0} s; \
         EKF2's own WIND_COV (component {}) on the same link: {} winds, speed median {:.2} m/s \
         (SIH's own air is calm)",
        flight.armed,
        flight.airborne,
        flight.legs_done,
        flight.landed,
        t_start.elapsed().as_secs_f64(),
        g.target.1,
        ekf2.n,
        ekf2.speed_median
    );
    assert_closed_loop("px4", &m, wind_cov_hz(config), &fs);
    // Both answers to the external wind: EKF2's ACCEPTED, Commander's UNSUPPORTED.
    let log = std::fs::read_to_string(&fs.log).unwrap();
    for want in ["COMMAND_ACK ACCEPTED", "COMMAND_ACK UNSUPPORTED"] {
        assert!(
            log.contains(want),
            "no '{want}' for MAV_CMD_EXTERNAL_WIND_ESTIMATE\n{}",
            fs.tail(25)
        );
    }
    assert!(!log.contains("not accepted"), "{}", fs.tail(25));
    assert!(
        t_start.elapsed() < Duration::from_secs(180),
        "took {:?}",
        t_start.elapsed()
    );
}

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
const GNSS_OFF_S: f64 = 60.0;

/// What a GNSS-loss flight measured (times: s since the loss).
struct GnssLoss {
    /// "GNSS fix lost", "velocity lost, ...", "GNSS fix back" from us.
    lost_said: Option<f64>,
    fallback_said: Option<(f64, String)>,
    back_said: Option<f64>,
    /// Our claimed winds from the fallback's start to the GNSS's return.
    held: Score,
    /// VISION_SPEED_ESTIMATEs from us at the ground station, and their
    /// median error against SIM_STATE's velocity, m/s.
    aids: usize,
    aid_err_median: f64,
    /// The longest gap between two aids in the first 45 s of the outage,
    /// s (`velocity_aid_max_s` ends it at 60).
    aid_gap_s: f64,
    /// The EKF's horizontal position error (GLOBAL_POSITION_INT against
    /// SIMSTATE) at the loss and GNSS_OFF_S after, m.
    drift_m: [f64; 2],
    /// ArduCopter's modes over the outage.
    modes: Vec<u32>,
}

/// ArduCopter flies GNSS_LEGS in a 5 m/s wind from 250 deg, GNSS off 8 s
/// into the first leg for GNSS_OFF_S (`SIM_GPS1_ENABLE`), flowshadow on
/// SERIAL1 (its simulated array following SIM_STATE). With `aid`, our
/// velocity aid on and ArduPilot told to fuse it (docs/blind.md: VISO_TYPE
/// 1, EK3_SRC2_VELXY 6, EK3_SRC_OPTIONS 1).
fn gnss_loss_flight(name: &str, aid: bool) -> Option<GnssLoss> {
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
            Msg::STATUSTEXT(t) if sitl_support::gcs::text(&t.text).contains(want) && r.t >= t_off => {
                Some((r.t - t_off, sitl_support::gcs::text(&t.text)))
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
                    sitl_support::gcs::text(&x.text)
                ));
            }
            _ => {}
        }
    }
    eprintln!("{name}: aids from {span:?} s after the loss; the autopilot said: {theirs:?}");
    eprintln!(
        "{name}: aid error p90 {:.2} m/s, largest {:.2} m/s; the EKF's velocity error at its largest {ekf_v_err:?} (m/s, s), its velocity test ratio at its largest {vel_ratio:?}; the longest gap between aids {gap:?} (s, from s); per 5 s, the EKF's largest velocity error and the aids: {}",
        score::quantile(&mut errs.clone(), 0.9),
        errs.iter().copied().fold(f64::NAN, f64::max),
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
        aid_err_median: score::quantile(&mut errs, 0.5),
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

/// GNSS goes away in flight, twice side by side (two SITLs at once).
///
/// Without the aid: ArduCopter goes on sending a dead-reckoned velocity as
/// valid, and only GPS_RAW_INT says the fix is gone. We say so, stop using
/// that velocity, and hold the wind, which stays the wind.
///
/// With it (and ArduPilot told to fuse it): the aid goes out through the
/// outage, close to the true velocity, and the EKF's position drifts less
/// than without it. Both drifts are printed.
/// `FLOWSHADOW_SITL_DIR=../shared/sitl cargo test --release --test sitl gnss -- --nocapture`
#[test]
fn arducopter_gnss_loss_with_and_without_the_velocity_aid() {
    let (plain, aided) = std::thread::scope(|s| {
        let plain = s.spawn(|| gnss_loss_flight("arducopter-gnss", false));
        let aided = s.spawn(|| gnss_loss_flight("arducopter-gnss-aid", true));
        (plain.join().unwrap(), aided.join().unwrap())
    });
    let (Some(m), Some(a)) = (plain, aided) else {
        return;
    };
    for (name, m) in [("without the aid", &m), ("with it", &a)] {
        let lost = m
            .lost_said
            .unwrap_or_else(|| panic!("{name}: no \"GNSS fix lost\" from flowshadow"));
        assert!(
            (0.5..=5.0).contains(&lost),
            "{name}: GNSS fix lost said {lost:.1} s after the loss"
        );
        let (t, text) = m
            .fallback_said
            .clone()
            .unwrap_or_else(|| panic!("{name}: no \"velocity lost\" from flowshadow"));
        assert!(t >= lost && t <= lost + 1.0, "{name}: {text} at {t:.1} s");
        assert!(m.held.n >= 50, "{name}: {} winds held", m.held.n);
        assert!(
            m.held.dir_median <= 10.0 && m.held.speed_median <= 1.0,
            "{name}: held: {}",
            m.held
        );
        let back = m
            .back_said
            .unwrap_or_else(|| panic!("{name}: no \"GNSS fix back\" from flowshadow"));
        assert!(
            back > GNSS_OFF_S && back <= GNSS_OFF_S + 8.0,
            "{name}: back said at {back:.1} s"
        );
    }
    assert_eq!(m.aids, 0, "an aid with the aid off");
    assert!(
        a.aids as f64 >= 3.0 * GNSS_OFF_S,
        "{} aids in {GNSS_OFF_S} s",
        a.aids
    );
    // The aid goes on through the return home ArduCopter flies: at a 1.5
    // m/s cap on its sigma it went silent for 9 s at the RTL's airflow,
    // and the EKF's velocity ran 9 m/s off.
    assert!(
        a.aid_gap_s <= 2.0,
        "the aid stopped for {:.1} s in the first 45 s of the outage",
        a.aid_gap_s
    );
    assert!(
        a.aid_err_median <= 1.5,
        "aid error median {:.2} m/s",
        a.aid_err_median
    );
    eprintln!(
        "gnss: EKF position error {GNSS_OFF_S} s after the loss: {:.1} m without the aid, {:.1} m with it",
        m.drift_m[1], a.drift_m[1]
    );
    assert!(
        a.drift_m[1] < 0.5 * m.drift_m[1],
        "the aid did not halve the drift: {:.1} m with it, {:.1} m without",
        a.drift_m[1],
        m.drift_m[1]
    );
}
