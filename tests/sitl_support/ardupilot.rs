//! ArduPilot SITL (ArduCopter, ArduPlane): start on a free instance, fly
//! from the ground-station port (SERIAL0).

use super::gcs::{Gcs, Step, StepFailed};
use super::{instance_seed, script, tcp_free, Proc};
use mavlink::dialects::ardupilotmega::{self as d, MavCmd, MavMessage as Msg};
use std::path::Path;
use std::time::Duration;

/// A running ArduPilot SITL and its ground-station client.
pub struct ArduSitl {
    /// The instance (`-I N`).
    pub instance: u16,
    /// The SITL process, held: dropping it stops the SITL.
    pub _proc: Proc,
    /// The ground-station client on SERIAL0.
    pub gcs: Gcs,
}

impl ArduSitl {
    /// SERIAL1's TCP port, where the companion attaches.
    pub fn serial1(&self) -> u16 {
        5762 + 10 * self.instance
    }
}

/// The ports instance `n` takes (SITL keeps the instance in 8 bits: N < 256).
fn ports(n: u16) -> [u16; 3] {
    [5760 + 10 * n, 5762 + 10 * n, 5763 + 10 * n]
}

/// Start ArduCopter or ArduPlane (`variant` copter | plane, by
/// `sitl/ardupilot.sh start`) in `dir` on a free instance, connect the
/// ground station; the start is retried once.
pub fn start(variant: &str, dir: &Path) -> Result<ArduSitl, StepFailed> {
    let mut last = String::new();
    for attempt in 0..2 {
        let seed = instance_seed();
        let Some(n) = (0..230u32)
            .map(|k| (20 + (seed.wrapping_add(k * 37)) % 230) as u16)
            .find(|n| tcp_free(&ports(*n)))
        else {
            return Err(StepFailed("no free ArduPilot SITL instance (5760+10N)".into()));
        };
        let mut cmd = script("ardupilot.sh", &["start", variant, &n.to_string()]);
        cmd.arg(dir);
        let log = dir.join(format!("{variant}-{attempt}.log"));
        let mut proc = Proc::spawn(cmd, &log).map_err(|e| StepFailed(format!("start {variant}: {e}")))?;
        let address = format!("tcpout:127.0.0.1:{}", ports(n)[0]);
        match Gcs::connect(&address, Duration::from_secs(15), &dir.join("gcs.tlog")) {
            Ok(mut gcs) if proc.running() => {
                gcs.start_heartbeat();
                match gcs.wait_autopilot(Duration::from_secs(30)) {
                    Ok(_) => {
                        return Ok(ArduSitl {
                            instance: n,
                            _proc: proc,
                            gcs,
                        })
                    }
                    Err(e) => last = format!("{e}\n{}", proc.tail(15)),
                }
            }
            Ok(_) => last = format!("SITL exited at start:\n{}", proc.tail(15)),
            Err(e) => last = format!("{e}\n{}", proc.tail(15)),
        }
        eprintln!(
            "sitl: start on instance {n} failed (attempt {}), retrying:\n{last}",
            attempt + 1
        );
        proc.stop(Duration::from_secs(2));
    }
    Err(StepFailed(format!("step 'SITL boot' failed twice:\n{last}")))
}

/// Ask for the streams a ground station shows: attitude, position and
/// velocity, ArduPilot's WIND, the landed state (SET_MESSAGE_INTERVAL).
pub fn request_streams(g: &Gcs) {
    for (id, hz) in [
        (30, 10.0),
        (32, 10.0),
        (33, 10.0),
        (168, 5.0),
        (245, 2.0),
        (74, 5.0),
        (193, 2.0),
    ] {
        g.request_interval(id, hz);
    }
}

/// The SITL wind (FROM `from_deg`, `speed` m/s, turbulence `turb`) and
/// ArduPilot's own wind estimator on (copter: EKF3 drag fusion, with the
/// SITL frame's true coefficients).
pub fn set_wind(g: &Gcs, from_deg: f32, speed: f32, turb: f32, copter: bool) -> Step<()> {
    // The same wind at every height (the default falls off near the ground).
    g.set_param("SIM_WIND_T", 1.0)?;
    g.set_param("SIM_WIND_DIR", from_deg)?;
    g.set_param("SIM_WIND_SPD", speed)?;
    g.set_param("SIM_WIND_TURB", turb)?;
    if copter {
        g.set_param("EK3_DRAG_BCOEF_X", 17.209)?;
        g.set_param("EK3_DRAG_BCOEF_Y", 17.209)?;
        g.set_param("EK3_DRAG_MCOEF", 0.209)?;
    }
    Ok(())
}

/// Armed, from the autopilot's heartbeat?
pub fn armed(g: &Gcs) -> bool {
    g.latest(|m| match m {
        Msg::HEARTBEAT(h) if h.mavtype != d::MavType::MAV_TYPE_GCS => {
            Some(h.base_mode.contains(d::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED))
        }
        _ => None,
    })
    .unwrap_or(false)
}

/// The custom mode of the newest heartbeat.
pub fn mode(g: &Gcs) -> Option<u32> {
    g.latest(|m| match m {
        Msg::HEARTBEAT(h) if h.mavtype != d::MavType::MAV_TYPE_GCS => Some(h.custom_mode),
        _ => None,
    })
}

/// Switch to custom mode `m` and wait for the heartbeat to show it.
pub fn set_mode(g: &Gcs, name: &str, m: u32) -> Step<()> {
    let step = format!("mode {name}");
    let end = g.now() + 10.0;
    while g.now() < end {
        g.command_nowait(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, m as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        std::thread::sleep(Duration::from_millis(700));
        if mode(g) == Some(m) {
            return Ok(());
        }
    }
    g.fail(&step, &format!("the heartbeat's mode stayed {:?}", mode(g)))
}

/// Wait until the EKF has an absolute horizontal position (GPS in use, not
/// constant-position mode), from EKF_STATUS_REPORT.
pub fn wait_ekf_position(g: &Gcs, within: Duration) -> Step<f64> {
    until(g, "EKF position (GPS in use)", within, |g| {
        g.latest(|m| match m {
            Msg::EKF_STATUS_REPORT(e) => Some(e.flags.bits()),
            _ => None,
        })
        .is_some_and(|f| f & 16 != 0 && f & 128 == 0)
    })
}

/// Arm, retrying while the EKF aligns (up to `within`).
pub fn arm(g: &Gcs, within: Duration) -> Step<f64> {
    let end = g.now() + within.as_secs_f64();
    while g.now() < end {
        let r = g.command(
            "arm",
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        if matches!(r, Ok(d::MavResult::MAV_RESULT_ACCEPTED)) {
            std::thread::sleep(Duration::from_millis(300));
            return Ok(g.now());
        }
        std::thread::sleep(Duration::from_secs(2));
    }
    g.fail("arm", &format!("not armed within {} s", within.as_secs()))
}

/// Height above home (m), from GLOBAL_POSITION_INT.
pub fn height(g: &Gcs) -> Option<f64> {
    g.latest(|m| match m {
        Msg::GLOBAL_POSITION_INT(p) => Some(p.relative_alt as f64 / 1000.0),
        _ => None,
    })
}

/// Ground velocity (north, east), m/s, from LOCAL_POSITION_NED.
pub fn ground_velocity(g: &Gcs) -> Option<(f64, f64)> {
    g.latest(|m| match m {
        Msg::LOCAL_POSITION_NED(p) => Some((p.vx as f64, p.vy as f64)),
        _ => None,
    })
}

/// Wait until `f` holds, polling every 200 ms.
pub fn until(g: &Gcs, step: &str, within: Duration, mut f: impl FnMut(&Gcs) -> bool) -> Step<f64> {
    let end = g.now() + within.as_secs_f64();
    while g.now() < end {
        if f(g) {
            return Ok(g.now());
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    g.fail(step, &format!("not within {} s", within.as_secs()))
}

/// One leg of a copter flight.
#[derive(Clone, Copy, Debug)]
pub struct Leg {
    /// Track over ground, deg from north.
    pub track_deg: f64,
    /// Ground speed, m/s.
    pub speed: f64,
    /// The nose, relative to the track, deg (0: nose along the track).
    pub yaw_off_deg: f64,
    /// How long, s.
    pub seconds: f64,
}

/// Times of a flight, s since the ground station connected.
#[derive(Clone, Copy, Debug, Default)]
pub struct Flight {
    /// Armed.
    pub armed: f64,
    /// At the take-off height.
    pub airborne: f64,
    /// The last leg ended (landing begins).
    pub legs_done: f64,
    /// Landed and disarmed.
    pub landed: f64,
}

/// Velocity and yaw in GUIDED (SET_POSITION_TARGET_LOCAL_NED).
fn velocity_yaw(g: &Gcs, vn: f64, ve: f64, yaw_deg: f64) {
    // Ignore position (1|2|4), acceleration (64|128|256) and yaw rate (2048).
    let mask = 1 | 2 | 4 | 64 | 128 | 256 | 2048;
    g.send(&Msg::SET_POSITION_TARGET_LOCAL_NED(
        d::SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: 0,
            x: 0.0,
            y: 0.0,
            z: 0.0,
            vx: vn as f32,
            vy: ve as f32,
            vz: 0.0,
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw: yaw_deg.to_radians() as f32,
            yaw_rate: 0.0,
            type_mask: d::PositionTargetTypemask::from_bits_truncate(mask),
            target_system: g.target.0,
            target_component: g.target.1,
            coordinate_frame: d::MavFrame::MAV_FRAME_LOCAL_NED,
        },
    ));
}

/// ArduCopter: GUIDED, arm, take off to `alt` m, fly `legs`, land.
pub fn fly_copter(g: &Gcs, alt: f64, legs: &[Leg]) -> Step<Flight> {
    let mut f = Flight::default();
    // GUIDED entered before the EKF has a position refuses the take-off.
    wait_ekf_position(g, Duration::from_secs(90))?;
    set_mode(g, "GUIDED", 4)?;
    f.armed = arm(g, Duration::from_secs(60))?;
    // Just after arming ArduCopter may still refuse: try for a few seconds.
    let mut r = d::MavResult::MAV_RESULT_FAILED;
    for _ in 0..5 {
        std::thread::sleep(Duration::from_secs(1));
        r = g.command(
            "take-off",
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, alt as f32],
        )?;
        if r == d::MavResult::MAV_RESULT_ACCEPTED {
            break;
        }
    }
    if r != d::MavResult::MAV_RESULT_ACCEPTED {
        return g.fail("take-off", &format!("refused: {r:?}"));
    }
    f.airborne = until(g, "take-off", Duration::from_secs(45), |g| {
        height(g).is_some_and(|h| h > alt - 1.5)
    })?;
    for (k, leg) in legs.iter().enumerate() {
        let step = format!("leg {} ({:.0} deg at {:.0} m/s)", k + 1, leg.track_deg, leg.speed);
        let c = leg.track_deg.to_radians();
        let (vn, ve) = (leg.speed * c.cos(), leg.speed * c.sin());
        let end = g.now() + leg.seconds;
        let mut reached = false;
        while g.now() < end {
            velocity_yaw(g, vn, ve, leg.track_deg + leg.yaw_off_deg);
            std::thread::sleep(Duration::from_millis(100));
            if let Some((n, e)) = ground_velocity(g) {
                reached |= (n - vn).hypot(e - ve) < 0.25 * leg.speed.max(2.0);
            }
        }
        if !reached {
            return g.fail(
                &step,
                &format!(
                    "ground velocity {:?}, wanted ({vn:.1}, {ve:.1})",
                    ground_velocity(g)
                ),
            );
        }
    }
    f.legs_done = g.now();
    set_mode(g, "LAND", 9)?;
    f.landed = until(g, "landing", Duration::from_secs(60), |g| !armed(g))?;
    Ok(f)
}

/// A waypoint (MAV_CMD_DO_REPOSITION): `north_m`, `east_m` of `home`, at
/// `alt` m above home (ArduPilot) or NaN: the current altitude (PX4), at
/// `speed` m/s (-1: the autopilot's default).
pub fn reposition(g: &Gcs, home: (i32, i32), north_m: f64, east_m: f64, alt: f64, speed: f32) -> Step<()> {
    let lat = home.0 as f64 + north_m / 111_319.5 * 1e7;
    let lon = home.1 as f64 + east_m / (111_319.5 * (home.0 as f64 * 1e-7).to_radians().cos()) * 1e7;
    let frame = if alt.is_finite() {
        d::MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
    } else {
        d::MavFrame::MAV_FRAME_GLOBAL
    };
    for _ in 0..3 {
        let since = g.now();
        g.send(&Msg::COMMAND_INT(d::COMMAND_INT_DATA {
            param1: speed,
            param2: 1.0, // MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
            param3: 0.0,
            param4: f32::NAN,
            x: lat as i32,
            y: lon as i32,
            z: alt as f32,
            command: MavCmd::MAV_CMD_DO_REPOSITION,
            target_system: g.target.0,
            target_component: g.target.1,
            frame,
            current: 0,
            autocontinue: 0,
        }));
        let r = g.wait("waypoint", since, Duration::from_secs(2), |r| match &r.msg {
            Msg::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_DO_REPOSITION => Some(a.result),
            _ => None,
        });
        match r {
            Ok(d::MavResult::MAV_RESULT_ACCEPTED) => return Ok(()),
            Ok(other) => return g.fail("waypoint", &format!("refused: {other:?}")),
            Err(_) => {}
        }
    }
    g.fail("waypoint", "no COMMAND_ACK")
}

/// Metres north and east of `home` (lat, lon in 1e-7 deg).
pub fn offset_m(home: (i32, i32), p: (i32, i32)) -> (f64, f64) {
    let dn = (p.0 - home.0) as f64 / 1e7 * 111_319.5;
    let de = (p.1 - home.1) as f64 / 1e7 * 111_319.5 * (home.0 as f64 * 1e-7).to_radians().cos();
    (dn, de)
}

/// Home (lat, lon in 1e-7 deg) from GLOBAL_POSITION_INT.
pub fn position(g: &Gcs) -> Option<(i32, i32)> {
    g.latest(|m| match m {
        Msg::GLOBAL_POSITION_INT(p) => Some((p.lat, p.lon)),
        _ => None,
    })
}

/// ArduPlane: TAKEOFF mode to `alt`, then GUIDED to each waypoint (north,
/// east of home, m), each flown until within `radius` m or `per_wp` s,
/// then RTL. Returns the flight's times (`landed` = the RTL command).
pub fn fly_plane(g: &Gcs, alt: f64, waypoints: &[(f64, f64)], per_wp: f64) -> Step<Flight> {
    let mut f = Flight::default();
    // Before the EKF has a position, GLOBAL_POSITION_INT is zero-filled.
    wait_ekf_position(g, Duration::from_secs(90))?;
    std::thread::sleep(Duration::from_millis(500));
    let home = position(g).ok_or_else(|| StepFailed("no GLOBAL_POSITION_INT".into()))?;
    g.set_param("TKOFF_ALT", alt as f32)?;
    // A gentler climb keeps the airflow nearer the array's range.
    g.set_param("TKOFF_THR_MAX", 70.0)?;
    set_mode(g, "TAKEOFF", 13)?;
    f.armed = arm(g, Duration::from_secs(90))?;
    f.airborne = until(g, "take-off", Duration::from_secs(60), |g| {
        height(g).is_some_and(|h| h > alt - 5.0)
    })?;
    for (k, wp) in waypoints.iter().enumerate() {
        reposition(g, home, wp.0, wp.1, alt, -1.0)?;
        if k == 0 {
            // Cruise from here: the take-off climb is at full power.
            f.airborne = g.now() + 8.0;
        }
        let end = g.now() + per_wp;
        let mut close = false;
        while g.now() < end && !close {
            std::thread::sleep(Duration::from_millis(200));
            if let Some(p) = position(g) {
                let (dn, de) = offset_m(home, p);
                close = (dn - wp.0).hypot(de - wp.1) < 120.0;
            }
        }
    }
    f.legs_done = g.now();
    set_mode(g, "RTL", 11)?;
    f.landed = g.now();
    Ok(f)
}
