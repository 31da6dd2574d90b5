//! Shared by the fault tests (`faults`, `serial_link`, `clock_steps`):
//! pseudo-terminals, a terminal whose slave is reached through a symlink, as
//! a USB-serial adapter is through `/dev/serial/by-id/...`, re-pointed to
//! each new terminal; unplugging removes the link, then closes the terminal;
//! the serial array bridge fed from the simulated array; what the simulated
//! vehicle heard from us; and an autopilot's messages, for the tests that
//! play the autopilot themselves.

#![allow(dead_code)]

use flowshadow::io::config::{Config, SourceKind};
use flowshadow::link::dialect::{self, MavMessage as Msg};
use flowshadow::service::CancellationToken;
use flowshadow::sim::vehicle::VehicleHandle;
use flowshadow::sim::{ArraySim, Flow, SimParams};
use std::path::{Path, PathBuf};
use std::time::Duration;
use tokio::io::AsyncWriteExt;
use tokio_serial::SerialStream;

/// A new pseudo-terminal whose slave `link` points at (the slave is closed
/// here, for the service to open by the link); its master.
pub fn terminal(link: &Path) -> SerialStream {
    use tokio_serial::SerialPort;
    let (master, slave) = SerialStream::pair().expect("a pty pair");
    let name = slave.name().expect("the slave's path");
    let _ = std::fs::remove_file(link);
    std::os::unix::fs::symlink(&name, link).unwrap();
    drop(slave);
    master
}

/// Unplug the terminal whose master this is: the link goes first, as udev
/// removes a device's links, then the terminal closes (the service reads
/// the end of input, its writes fail). A link left dangling could lead to
/// the next pseudo-terminal anyone on the machine makes: the kernel gives
/// the freed number out again.
pub fn unplug(link: &Path, master: SerialStream) {
    let _ = std::fs::remove_file(link);
    drop(master);
}

/// One frame as the bridge sends it: counter `seq`, device time `t_us`,
/// then each whisker `ids[i]` with its sample in integer microtesla.
pub fn frame_line(seq: u32, t_us: u64, f: &flowshadow::core::pipeline::Frame, ids: &[u32]) -> String {
    use flowshadow::sensor::serial::{format_frame, DeviceFrame};
    let df = DeviceFrame {
        seq,
        device_time_us: t_us,
        whiskers: ids.iter().copied().zip(f.samples.iter().copied()).collect(),
    };
    format!("{}\r\n", format_frame(&df))
}

/// The service's config for the serial array source at `port`; the
/// simulated array (seeded) that the bridge reads, its calibration written
/// in `dir`; the whisker ids, in the geometry's order.
pub fn bridge_config(dir: &Path, port: &Path, seed: u64) -> (Config, ArraySim, Vec<u32>) {
    let mut config = Config::default_config();
    let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), seed);
    let cal = dir.join("cal.toml");
    std::fs::write(&cal, toml::to_string(&sim.calibrate(300)).unwrap()).unwrap();
    let ids: Vec<u32> = (0..config.geometry.len())
        .map(|i| config.geometry.id(i))
        .collect();
    config.file.source.kind = SourceKind::Serial;
    config.file.sensor.serial.port = port.display().to_string();
    config.file.service.calibration = Some(cal.display().to_string());
    (config, sim, ids)
}

/// The serial array bridge on a new pseudo-terminal at `link`: the
/// simulated array's frames at 100 Hz until `stop`, the `n`-th of this
/// terminal (from 1) sent with the frame counter and device time (us) that
/// `device(n)` gives. Unplugged at the end; the simulator handed back.
pub fn plug(
    link: &Path,
    sim: ArraySim,
    ids: Vec<u32>,
    stop: CancellationToken,
    mut device: impl FnMut(u32) -> (u32, u64) + Send + 'static,
) -> tokio::task::JoinHandle<ArraySim> {
    let mut master = terminal(link);
    let link: PathBuf = link.to_path_buf();
    tokio::spawn(async move {
        let mut sim = sim;
        let flows = [Flow {
            heading_rad: 0.0,
            speed_mps: 5.0,
        }];
        let mut n = 0u32;
        while !stop.is_cancelled() {
            n += 1;
            let f = sim.step(&flows);
            let (seq, t_us) = device(n);
            if master
                .write_all(frame_line(seq, t_us, &f, &ids).as_bytes())
                .await
                .is_err()
            {
                break;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        unplug(&link, master);
        sim
    })
}

/// What the simulated vehicle heard from us (component 191).
#[derive(Debug, Default)]
pub struct Heard {
    /// Each HEARTBEAT's `system_status`.
    pub statuses: Vec<dialect::MavState>,
    /// Each STATUSTEXT.
    pub texts: Vec<String>,
    /// Each WIND_COV: its `time_usec` (the service clock's), and the wind
    /// toward (north, east).
    pub winds: Vec<(u64, [f32; 2])>,
}

impl Heard {
    /// Add what the vehicle received since the last call.
    pub fn drain(&mut self, v: &mut VehicleHandle) {
        while let Ok((_, raw)) = v.received.try_recv() {
            if raw.component_id() != 191 {
                continue;
            }
            match <Msg as mavlink::Message>::parse(raw.version(), raw.message_id(), raw.payload()) {
                Ok(Msg::HEARTBEAT(h)) => self.statuses.push(h.system_status),
                Ok(Msg::STATUSTEXT(s)) => {
                    let end = s.text.iter().position(|&b| b == 0).unwrap_or(s.text.len());
                    self.texts
                        .push(String::from_utf8_lossy(&s.text[..end]).into_owned());
                }
                Ok(Msg::WIND_COV(w)) => self.winds.push((w.time_usec, [w.wind_x, w.wind_y])),
                _ => {}
            }
        }
    }
}

/// The ground speed (m/s, north) of the vehicle in [`telemetry`].
pub const SPEED: f32 = 3.0;
/// The simulated array's wind for [`telemetry`]'s vehicle, toward (north,
/// east), m/s.
pub const WIND: [f64; 2] = [0.0, 5.0];

/// An ArduCopter's HEARTBEAT.
pub fn arducopter_heartbeat() -> Msg {
    Msg::HEARTBEAT(dialect::HEARTBEAT_DATA {
        mavtype: dialect::MavType::MAV_TYPE_QUADROTOR,
        autopilot: dialect::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        system_status: dialect::MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
        ..Default::default()
    })
}

/// The autopilot's telemetry, stamped `time_boot_ms` = `ms`, `t_s` seconds
/// into the flight: level, nose north, flying north at [`SPEED`] at 20 m.
pub fn telemetry(ms: u32, t_s: f32) -> [Msg; 3] {
    [
        Msg::ATTITUDE(dialect::ATTITUDE_DATA {
            time_boot_ms: ms,
            ..Default::default()
        }),
        Msg::LOCAL_POSITION_NED(dialect::LOCAL_POSITION_NED_DATA {
            time_boot_ms: ms,
            x: SPEED * t_s,
            z: -20.0,
            vx: SPEED,
            ..Default::default()
        }),
        Msg::GLOBAL_POSITION_INT(dialect::GLOBAL_POSITION_INT_DATA {
            time_boot_ms: ms,
            lat: 473_977_420 + (SPEED * t_s * 89.9) as i32,
            lon: 85_455_940,
            alt: 528_000,
            relative_alt: 20_000,
            vx: (SPEED * 100.0) as i16,
            ..Default::default()
        }),
    ]
}

/// The median distance of `winds` (toward north, east) from [`WIND`], m/s.
pub fn median_error(winds: impl Iterator<Item = [f64; 2]>) -> f64 {
    let mut e: Vec<f64> = winds.map(|x| (x[0] - WIND[0]).hypot(x[1] - WIND[1])).collect();
    e.sort_by(f64::total_cmp);
    e.get(e.len() / 2).copied().unwrap_or(f64::NAN)
}
