//! A simulated vehicle that speaks MAVLink over UDP like an autopilot: for
//! `demo` and the service tests.
//!
//! It binds a UDP socket (port 0 in tests), answers whoever sent to it last
//! (as an autopilot's companion link does), and flies legs at 3-8 m/s in
//! several directions in a configured wind. It sends HEARTBEAT (1 Hz),
//! ATTITUDE, LOCAL_POSITION_NED and GLOBAL_POSITION_INT (4 Hz until asked
//! otherwise), and answers MAV_CMD_SET_MESSAGE_INTERVAL with COMMAND_ACK.
//! The nose follows the course; the tilt is what it takes to accelerate and
//! to hold against the air's drag, `k * (v - w) |v - w|`.

use crate::core::frames::Attitude;
use crate::link::codec::{self, AutopilotKind};
use crate::link::{dialect, parse_frames, raw_bytes, Msg, Raw};
use crate::service::CancellationToken;
use mavlink::MavHeader;
use nalgebra::{Vector2, Vector3};
use std::net::SocketAddr;
use tokio::net::UdpSocket;
use tokio::sync::{mpsc, watch};

pub use super::flight::Leg;

/// The default flight: a hover, then legs N, E, SW, W, SE at 3-8 m/s, with
/// hovers between (repeated as long as the run lasts).
pub fn default_legs() -> Vec<Leg> {
    let l = |course_deg, speed_mps, seconds| Leg {
        course_deg,
        speed_mps,
        seconds,
    };
    vec![
        l(0.0, 0.0, 6.0),
        l(0.0, 5.0, 12.0),
        l(0.0, 0.0, 4.0),
        l(90.0, 8.0, 10.0),
        l(0.0, 0.0, 4.0),
        l(225.0, 3.0, 12.0),
        l(0.0, 0.0, 4.0),
        l(270.0, 6.0, 10.0),
        l(0.0, 0.0, 4.0),
        l(135.0, 4.0, 12.0),
    ]
}

/// Settings.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleConfig {
    /// Wind toward (north, east), m/s.
    pub wind_ned: [f64; 2],
    /// The flight.
    pub legs: Vec<Leg>,
    /// System id.
    pub system_id: u8,
    /// PX4 or ArduPilot (in the HEARTBEAT).
    pub autopilot: AutopilotKind,
    /// Answer SET_MESSAGE_INTERVAL (a real autopilot does; some links don't).
    pub answer_commands: bool,
    /// Stream rate before anyone asks, Hz.
    pub default_rate_hz: f64,
    /// Drag coefficient of the airframe, 1/m.
    pub drag: f64,
    /// Also send SIM_STATE, the true attitude and velocity, as ArduPilot
    /// SITL does (with the attitude's stream).
    pub sim_state: bool,
    /// Send GPS_RAW_INT (2 Hz); off: a stream not set up or filtered.
    pub gps_word: bool,
}

impl Default for VehicleConfig {
    fn default() -> Self {
        Self {
            wind_ned: [0.0, 5.0],
            legs: default_legs(),
            system_id: 1,
            autopilot: AutopilotKind::Px4,
            answer_commands: true,
            default_rate_hz: 4.0,
            drag: 0.03,
            sim_state: false,
            gps_word: true,
        }
    }
}

/// The vehicle's true state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Truth {
    /// Seconds since start.
    pub t_s: f64,
    /// NED velocity.
    pub v_ned: Vector3<f64>,
    /// Attitude.
    pub attitude: Attitude,
    /// Wind toward (north, east).
    pub wind_ne: Vector2<f64>,
}

/// Knobs for tests.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Control {
    /// Send nothing at all (a link loss).
    pub silent: bool,
    /// Say disarmed in the HEARTBEAT (it flies on: the flight is a
    /// script), as after landing.
    pub disarmed: bool,
    /// Send no velocity (LOCAL_POSITION_NED, GLOBAL_POSITION_INT), the
    /// attitude going on: a GNSS outage.
    pub no_velocity: bool,
    /// The GNSS fix lost as ArduPilot shows it: GPS_RAW_INT says no fix,
    /// and the velocity goes on, dead-reckoned (here: held at its value
    /// at the loss).
    pub gnss_lost: bool,
}

/// A running vehicle.
pub struct VehicleHandle {
    /// Where it listens.
    pub addr: SocketAddr,
    /// Its true state.
    pub truth: watch::Receiver<Truth>,
    /// Every valid frame it received, and from where.
    pub received: mpsc::Receiver<(SocketAddr, Raw)>,
    /// Test knobs.
    pub control: watch::Sender<Control>,
    /// Its task.
    pub task: tokio::task::JoinHandle<()>,
}

/// The vehicle's flight, stepped by the caller: the legs of a
/// [`VehicleConfig`] (repeated), a first-order approach to each leg's
/// velocity (time constant 1.5 s), the nose turning toward the course at
/// up to 1.5 rad/s, and the tilt that the acceleration and the airframe's
/// drag ask for. The UDP vehicle runs it on the wall clock; tests that
/// need no link step it themselves, as fast as they like.
#[derive(Debug, Clone)]
pub struct Flight {
    legs: Vec<Leg>,
    total_s: f64,
    wind: Vector3<f64>,
    drag: f64,
    kin: super::flight::Kinematics,
}

impl Flight {
    /// At rest at the origin, nose north.
    pub fn new(cfg: &VehicleConfig) -> Self {
        Self {
            legs: cfg.legs.clone(),
            total_s: cfg.legs.iter().map(|l| l.seconds).sum::<f64>().max(1e-3),
            wind: Vector3::new(cfg.wind_ned[0], cfg.wind_ned[1], 0.0),
            drag: cfg.drag,
            kin: Default::default(),
        }
    }

    /// The position, NED from the start, m.
    pub fn position(&self) -> Vector3<f64> {
        self.kin.pos
    }

    /// Advance by `h` seconds to `t_s` seconds into the flight (the legs
    /// repeat).
    pub fn step(&mut self, t_s: f64, h: f64) -> Truth {
        let mut tt = t_s.max(0.0) % self.total_s;
        let leg = self
            .legs
            .iter()
            .find(|l| {
                if tt < l.seconds {
                    true
                } else {
                    tt -= l.seconds;
                    false
                }
            })
            .copied()
            .unwrap_or(self.legs[0]);
        let attitude = self.kin.step(&leg, None, h, &self.wind, self.drag);
        Truth {
            t_s,
            v_ned: self.kin.v,
            attitude,
            wind_ne: Vector2::new(self.wind.x, self.wind.y),
        }
    }
}

struct Streams {
    interval_s: [f64; 3],
    next_s: [f64; 3],
}

/// Start a vehicle on `bind` (e.g. `127.0.0.1:0`).
pub async fn spawn(
    bind: &str,
    cfg: VehicleConfig,
    shutdown: CancellationToken,
) -> std::io::Result<VehicleHandle> {
    let socket = UdpSocket::bind(bind).await?;
    let addr = socket.local_addr()?;
    let (truth_tx, truth) = watch::channel(Truth::default());
    let (rx_tx, received) = mpsc::channel(4096);
    let (control, control_rx) = watch::channel(Control::default());
    let task = tokio::spawn(run(socket, cfg, truth_tx, rx_tx, control_rx, shutdown));
    Ok(VehicleHandle {
        addr,
        truth,
        received,
        control,
        task,
    })
}

async fn run(
    socket: UdpSocket,
    cfg: VehicleConfig,
    truth_tx: watch::Sender<Truth>,
    rx_tx: mpsc::Sender<(SocketAddr, Raw)>,
    control: watch::Receiver<Control>,
    shutdown: CancellationToken,
) {
    let dt = 0.01;
    let mut tick = tokio::time::interval(std::time::Duration::from_secs_f64(dt));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let start = tokio::time::Instant::now();
    let mut peer: Option<SocketAddr> = None;
    let mut buf = vec![0u8; 65_536];
    let mut seq = 0u8;
    let mut flight = Flight::new(&cfg);
    let mut last_t = 0.0;
    let mut next_hb = 0.0;
    let mut next_gps = 0.0;
    let mut next_sim = 0.0;
    let mut dead_reckoned: Option<Vector3<f64>> = None;
    let period = 1.0 / cfg.default_rate_hz;
    let mut streams = Streams {
        interval_s: [period; 3],
        next_s: [0.0; 3],
    };
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => return,
            r = socket.recv_from(&mut buf) => {
                let Ok((n, from)) = r else { continue };
                peer = Some(from);
                let (frames, _) = parse_frames(&buf[..n]);
                for raw in frames {
                    if let Ok(Msg::COMMAND_LONG(c)) = <Msg as mavlink::Message>::parse(raw.version(), raw.message_id(), raw.payload()) {
                        if c.command == dialect::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL && cfg.answer_commands {
                            let k = match c.param1 as u32 {
                                codec::ids::ATTITUDE => Some(0),
                                codec::ids::LOCAL_POSITION_NED => Some(1),
                                codec::ids::GLOBAL_POSITION_INT => Some(2),
                                _ => None,
                            };
                            if let Some(k) = k {
                                if c.param2 > 0.0 {
                                    streams.interval_s[k] = (c.param2 as f64 / 1e6).max(0.001);
                                }
                            }
                            let ack = Msg::COMMAND_ACK(dialect::COMMAND_ACK_DATA {
                                command: c.command,
                                result: dialect::MavResult::MAV_RESULT_ACCEPTED,
                            });
                            seq = seq.wrapping_add(1);
                            let raw = codec::encode(header(&cfg, seq), &ack);
                            let _ = socket.send_to(raw_bytes(&raw), from).await;
                        }
                    }
                    let _ = rx_tx.try_send((from, raw));
                }
            }
            _ = tick.tick() => {
                let t = start.elapsed().as_secs_f64();
                let h = (t - last_t).clamp(0.0, 0.1);
                last_t = t;
                let truth = flight.step(t, h);
                let (v, pos, att) = (truth.v_ned, flight.position(), truth.attitude);
                truth_tx.send_replace(truth);
                let (Some(to), false) = (peer, control.borrow().silent) else { continue };
                let mut out: Vec<Msg> = vec![];
                if t >= next_hb {
                    next_hb = t + 1.0;
                    out.push(Msg::HEARTBEAT(dialect::HEARTBEAT_DATA {
                        mavtype: dialect::MavType::MAV_TYPE_QUADROTOR,
                        autopilot: match cfg.autopilot {
                            AutopilotKind::ArduPilot => dialect::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                            _ => dialect::MavAutopilot::MAV_AUTOPILOT_PX4,
                        },
                        system_status: dialect::MavState::MAV_STATE_ACTIVE,
                        base_mode: if control.borrow().disarmed {
                            dialect::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                        } else {
                            dialect::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                                | dialect::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                        },
                        mavlink_version: 3,
                        ..Default::default()
                    }));
                }
                let ms = (t * 1000.0) as u32;
                let no_velocity = control.borrow().no_velocity;
                let gnss_lost = control.borrow().gnss_lost;
                let v = match (gnss_lost, dead_reckoned) {
                    (false, _) => {
                        dead_reckoned = None;
                        v
                    }
                    (true, Some(held)) => held,
                    (true, None) => *dead_reckoned.insert(v),
                };
                if cfg.gps_word && t >= next_gps {
                    next_gps = t + 0.5;
                    out.push(Msg::GPS_RAW_INT(dialect::GPS_RAW_INT_DATA {
                        fix_type: if gnss_lost {
                            dialect::GpsFixType::GPS_FIX_TYPE_NO_FIX
                        } else {
                            dialect::GpsFixType::GPS_FIX_TYPE_3D_FIX
                        },
                        satellites_visible: if gnss_lost { 0 } else { 12 },
                        ..Default::default()
                    }));
                }
                for k in 0..3 {
                    if t < streams.next_s[k] || (k > 0 && no_velocity) {
                        continue;
                    }
                    streams.next_s[k] = t + streams.interval_s[k];
                    out.push(match k {
                        0 => Msg::ATTITUDE(dialect::ATTITUDE_DATA { time_boot_ms: ms, roll: att.roll as f32, pitch: att.pitch as f32, yaw: att.yaw as f32, ..Default::default() }),
                        1 => Msg::LOCAL_POSITION_NED(dialect::LOCAL_POSITION_NED_DATA { time_boot_ms: ms, x: pos.x as f32, y: pos.y as f32, z: -20.0, vx: v.x as f32, vy: v.y as f32, vz: v.z as f32 }),
                        _ => Msg::GLOBAL_POSITION_INT(dialect::GLOBAL_POSITION_INT_DATA {
                            time_boot_ms: ms,
                            lat: 473_977_420 + (pos.x * 89.9) as i32,
                            lon: 85_455_940 + (pos.y * 132.0) as i32,
                            alt: 508_000 + 20_000,
                            relative_alt: 20_000,
                            vx: (v.x * 100.0) as i16,
                            vy: (v.y * 100.0) as i16,
                            vz: (v.z * 100.0) as i16,
                            hdg: (att.yaw.to_degrees().rem_euclid(360.0) * 100.0) as u16,
                        }),
                    });
                }
                if cfg.sim_state && t >= next_sim {
                    next_sim = t + streams.interval_s[0];
                    out.push(Msg::SIM_STATE(dialect::SIM_STATE_DATA {
                        roll: att.roll as f32,
                        pitch: att.pitch as f32,
                        yaw: att.yaw as f32,
                        vn: truth.v_ned.x as f32,
                        ve: truth.v_ned.y as f32,
                        vd: truth.v_ned.z as f32,
                        ..Default::default()
                    }));
                }
                for m in out {
                    seq = seq.wrapping_add(1);
                    let raw = codec::encode(header(&cfg, seq), &m);
                    let _ = socket.send_to(raw_bytes(&raw), to).await;
                }
            }
        }
    }
}

fn header(cfg: &VehicleConfig, seq: u8) -> MavHeader {
    MavHeader {
        system_id: cfg.system_id as u32,
        component_id: 1,
        sequence: seq,
    }
}
