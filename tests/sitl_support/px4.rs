//! PX4 SITL (the SIH quadcopter, PX4's own physics): start on a free
//! instance, fly from its ground-station link.
//!
//! Instance `i` (0-9) binds udp 18570+i (ground station), 14580+i (onboard,
//! sending to 14540+i, where the companion listens), 14280+i, 13030+i and
//! 19450+i, and takes `px4-sock-i` / `px4_lock-i` in the temp folder. The
//! ground-station client sends first from an ephemeral port, and PX4 answers
//! there instead of 14550, so no fixed port is shared between test runs.

use super::ardupilot::{armed, height, offset_m, position, reposition, until, Flight};
use super::gcs::{Gcs, Step, StepFailed};
use super::{instance_seed, script, udp_free, Proc};
use mavlink::dialects::ardupilotmega::{self as d, MavCmd};
use std::path::Path;
use std::time::Duration;

/// A running PX4 SITL and its ground-station client.
pub struct Px4Sitl {
    /// The instance (`-i N`).
    pub instance: u16,
    /// The PX4 process, held: dropping it stops PX4.
    pub _proc: Proc,
    /// The ground-station client.
    pub gcs: Gcs,
}

impl Px4Sitl {
    /// The companion's port on the onboard link (PX4 sends there).
    pub fn onboard(&self) -> u16 {
        14540 + self.instance
    }
}

fn ports(i: u16) -> [u16; 6] {
    [18570 + i, 14580 + i, 14540 + i, 14280 + i, 13030 + i, 19450 + i]
}

/// Start the SIH quadcopter on a free instance and connect the ground
/// station; the start is retried once.
pub fn start(dir: &Path) -> Result<Px4Sitl, StepFailed> {
    let mut last = String::new();
    for attempt in 0..2 {
        let seed = instance_seed();
        let Some(i) = (0..10u32)
            .map(|k| ((seed.wrapping_add(k * 3)) % 10) as u16)
            .find(|i| udp_free(&ports(*i)))
        else {
            return Err(StepFailed("no free PX4 SITL instance (0-9)".into()));
        };
        let work = dir.join(format!("px4-{attempt}"));
        std::fs::create_dir_all(&work).unwrap();
        let mut cmd = script("px4.sh", &["start", &i.to_string()]);
        cmd.arg(&work);
        let log = dir.join(format!("px4-{attempt}.log"));
        let mut proc = Proc::spawn(cmd, &log).map_err(|e| StepFailed(format!("start PX4: {e}")))?;
        std::thread::sleep(Duration::from_secs(2));
        if proc.running() {
            match Gcs::connect(
                &format!("udpout:127.0.0.1:{}", 18570 + i),
                Duration::from_secs(5),
                &dir.join("gcs.tlog"),
            ) {
                Ok(mut gcs) => {
                    gcs.start_heartbeat();
                    match gcs.wait_autopilot(Duration::from_secs(30)) {
                        Ok(_) => {
                            return Ok(Px4Sitl {
                                instance: i,
                                _proc: proc,
                                gcs,
                            })
                        }
                        Err(e) => last = format!("{e}\n{}", proc.tail(15)),
                    }
                }
                Err(e) => last = format!("{e}\n{}", proc.tail(15)),
            }
        } else {
            last = format!("PX4 exited at start:\n{}", proc.tail(15));
        }
        eprintln!(
            "sitl: PX4 start on instance {i} failed (attempt {}), retrying:\n{last}",
            attempt + 1
        );
        proc.stop(Duration::from_secs(3));
    }
    Err(StepFailed(format!("step 'PX4 boot' failed twice:\n{last}")))
}

/// Take off to `alt` m, fly one leg of `leg_m` metres toward `track_deg` at
/// `speed` m/s, land.
pub fn fly(g: &Gcs, alt: f64, track_deg: f64, leg_m: f64, speed: f32) -> Step<Flight> {
    let mut f = Flight::default();
    g.set_param("MIS_TAKEOFF_ALT", alt as f32)?;
    let end = g.now() + 60.0;
    loop {
        let r = g.command(
            "arm",
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        if matches!(r, Ok(d::MavResult::MAV_RESULT_ACCEPTED)) {
            break;
        }
        if g.now() > end {
            return g.fail("arm", &format!("not armed within 60 s: {r:?}"));
        }
        std::thread::sleep(Duration::from_secs(2));
    }
    f.armed = g.now();
    let nan = f32::NAN;
    let r = g.command(
        "take-off",
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        [nan, 0.0, 0.0, nan, nan, nan, nan],
    )?;
    if r != d::MavResult::MAV_RESULT_ACCEPTED {
        return g.fail("take-off", &format!("refused: {r:?}"));
    }
    f.airborne = until(g, "take-off", Duration::from_secs(40), |g| {
        height(g).is_some_and(|h| h > alt - 1.0)
    })?;
    let home = position(g).ok_or_else(|| StepFailed("no GLOBAL_POSITION_INT".into()))?;
    let here = offset_m(home, home);
    let c = track_deg.to_radians();
    let target = (here.0 + leg_m * c.cos(), here.1 + leg_m * c.sin());
    reposition(g, home, target.0, target.1, f64::NAN, speed)?;
    until(g, "leg", Duration::from_secs(60), |g| {
        position(g).is_some_and(|p| {
            let (n, e) = offset_m(home, p);
            (n - target.0).hypot(e - target.1) < 5.0
        })
    })?;
    f.legs_done = g.now();
    g.command(
        "land",
        MavCmd::MAV_CMD_NAV_LAND,
        [0.0, 0.0, 0.0, nan, nan, nan, nan],
    )?;
    f.landed = until(g, "landing", Duration::from_secs(60), |g| !armed(g))?;
    Ok(f)
}
