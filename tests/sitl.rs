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

/// A GNSS-loss flight flown twice at once, without the aid and with it.
fn without_and_with_the_aid<T: Send>(
    names: [&str; 2],
    fly: impl Fn(&str, bool) -> Option<T> + Sync,
) -> Option<(T, T)> {
    let (plain, aided) = std::thread::scope(|s| {
        let plain = s.spawn(|| fly(names[0], false));
        let aided = s.spawn(|| fly(names[1], true));
        (plain.join().unwrap(), aided.join().unwrap())
    });
    plain.zip(aided)
}

/// "GNSS fix lost" said, 0.5-5 s after the loss: when.
fn lost_said_in_time(name: &str, lost: Option<f64>) -> f64 {
    let lost = lost.unwrap_or_else(|| panic!("{name}: no \"GNSS fix lost\" from flowshadow"));
    assert!(
        (0.5..=5.0).contains(&lost),
        "{name}: GNSS fix lost said {lost:.1} s after the loss"
    );
    lost
}

#[path = "sitl/ardupilot_gnss.rs"]
mod ardupilot_gnss;
#[path = "sitl/px4_gnss.rs"]
mod px4_gnss;
use ardupilot_gnss::{gnss_loss_flight, GNSS_OFF_S};

/// PX4 SIH through a GNSS loss, twice side by side: without the aid
/// PX4's failsafe takes over (it lands) and EKF2's velocity runs off; with
/// it (and EKF2 told to fuse external vision velocity) the aid goes out as
/// ODOMETRY through the outage, close to the true velocity, EKF2's
/// velocity stays with the truth and PX4 flies on. The position drifts
/// are printed: with the aid, the held wind's error times the time.
/// `FLOWSHADOW_SITL_DIR=../shared/sitl cargo test --release --test sitl px4_gnss -- --nocapture`
#[test]
fn px4_gnss_loss_with_and_without_the_velocity_aid() {
    use px4_gnss::PX4_GNSS_OFF_S as OFF;
    let Some((m, a)) = without_and_with_the_aid(["px4-gnss", "px4-gnss-aid"], px4_gnss::px4_gnss_loss_flight)
    else {
        return;
    };
    for (name, m) in [("without the aid", &m), ("with it", &a)] {
        lost_said_in_time(name, m.lost_said);
    }
    eprintln!(
        "px4 gnss: {OFF} s after the loss, EKF2's position error {:.1} m without the aid, {:.1} m with it; \
         its velocity error up to {:.1} and {:.1} m/s; PX4's failsafe: {} and {}",
        m.drift_m[1], a.drift_m[1], m.ekf_v_err_max, a.ekf_v_err_max, m.failsafe, a.failsafe
    );
    assert_eq!(m.aids, 0, "an aid with the aid off");
    assert!(
        m.failsafe,
        "without the aid PX4 had no failsafe: the loss did not bite"
    );
    // At the ground station: PX4 forwards the companion's ODOMETRY.
    assert!(a.aids as f64 >= 3.0 * OFF, "{} aids in {OFF} s", a.aids);
    assert!(
        a.aid_err_median <= 1.5,
        "aid error median {:.2} m/s",
        a.aid_err_median
    );
    assert!(!a.failsafe, "with the aid PX4 still went to its failsafe");
    assert!(
        a.ekf_v_err_max <= 2.5 && a.ekf_v_err_max < m.ekf_v_err_max,
        "EKF2's velocity error up to {:.1} m/s with the aid, {:.1} without",
        a.ekf_v_err_max,
        m.ekf_v_err_max
    );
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
    let Some((m, a)) = without_and_with_the_aid(["arducopter-gnss", "arducopter-gnss-aid"], gnss_loss_flight)
    else {
        return;
    };
    for (name, m) in [("without the aid", &m), ("with it", &a)] {
        let lost = lost_said_in_time(name, m.lost_said);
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
