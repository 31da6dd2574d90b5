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

mod sitl_support;

use sitl_support::ardupilot::{self, Leg};
use sitl_support::gcs::Gcs;
use sitl_support::score::{self, Score};
use sitl_support::{flowshadow, repo, scratch, Proc, SitlDir};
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
        if std::thread::panicking() {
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
    Proc::spawn("flowshadow", cmd, &dir.join("flowshadow.log")).expect("start flowshadow")
}

fn wind_cov_hz(config: &str) -> f64 {
    flowshadow::config::Config::load(&repo(config))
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
    non_finite: Vec<String>,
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
    // The first telemetry our service could use: the autopilot's first
    // ATTITUDE after our first HEARTBEAT reached the ground station.
    let ours_up = log
        .iter()
        .find(|r| {
            r.sys == sys
                && r.comp == 191
                && matches!(r.msg, mavlink::dialects::ardupilotmega::MavMessage::HEARTBEAT(_))
        })
        .map(|r| r.t)
        .unwrap_or(f64::NAN);
    let first_tel = log
        .iter()
        .find(|r| {
            r.t >= ours_up
                && r.sys == sys
                && matches!(r.msg, mavlink::dialects::ardupilotmega::MavMessage::ATTITUDE(_))
        })
        .map(|r| r.t)
        .unwrap_or(f64::NAN);
    let first_valid = score::claimed(&covs, 0.0, f64::INFINITY)
        .first()
        .map(|w| w.t)
        .unwrap_or(f64::NAN);
    Measured {
        ours: score::score(&ours, truth),
        theirs: score::score(&score::ardupilot_winds(&log, sys, from, to), truth),
        rate_hz: in_window as f64 / (to - from),
        first_valid_after_telemetry: first_valid - first_tel,
        non_finite: score::non_finite_claims(&covs),
    }
}

fn assert_closed_loop(name: &str, m: &Measured, rate: f64, fs: &Proc) {
    eprintln!("{name}: ours (WIND_COV, comp 191): {}", m.ours);
    eprintln!("{name}: the autopilot's own WIND:    {}", m.theirs);
    eprintln!(
        "{name}: WIND_COV rate {:.2} Hz (configured {rate}); first valid {:.2} s after the first telemetry",
        m.rate_hz, m.first_valid_after_telemetry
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
    assert!(
        m.first_valid_after_telemetry <= 2.0,
        "first valid WIND_COV {:.2} s after the first telemetry\n{}",
        m.first_valid_after_telemetry,
        ctx()
    );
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
    let dirs = SitlDir::from_env();
    let Some(p) = dirs.need("ArduCopter", &[&dirs.arducopter, &dirs.copter_parm]) else {
        return;
    };
    let t_start = Instant::now();
    let dir = Scratch::new("arducopter");
    let config = "config/ardupilot-sitl.toml";
    let (from_deg, speed) = (250.0, 5.0);
    let truth = score::toward_ned(from_deg, speed);
    let sitl = ardupilot::start(&p[0], "+", &p[1], dir.path()).unwrap_or_else(|e| panic!("{e}"));
    let g = &sitl.gcs;
    ardupilot::request_streams(g);
    ardupilot::set_wind(g, from_deg as f32, speed as f32, 0.0, true).unwrap_or_else(|e| panic!("{e}"));
    g.set_param("LAND_SPEED", 150.0).unwrap_or_else(|e| panic!("{e}"));
    let connect = format!("tcpout:127.0.0.1:{}", sitl.serial1());
    let fs = start_flowshadow(&dir, config, &connect, truth, &[]);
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
    assert!(
        t_start.elapsed() < Duration::from_secs(180),
        "took {:?}",
        t_start.elapsed()
    );
}

#[test]
fn arduplane_closed_loop() {
    let dirs = SitlDir::from_env();
    let Some(p) = dirs.need("ArduPlane", &[&dirs.arduplane, &dirs.plane_parm]) else {
        return;
    };
    let t_start = Instant::now();
    let dir = Scratch::new("arduplane");
    let config = "config/ardupilot-sitl.toml";
    // The plane's airflow is its airspeed, 10 m/s: near the array's response
    // peak (11.1 m/s), where its speed is least observable (about 0.5 m/s
    // error), so the wind's heading error goes as 0.5 m/s over the wind.
    let (from_deg, speed) = (200.0, 6.0);
    let truth = score::toward_ned(from_deg, speed);
    let sitl = ardupilot::start(&p[0], "plane", &p[1], dir.path()).unwrap_or_else(|e| panic!("{e}"));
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
