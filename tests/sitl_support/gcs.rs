//! A ground-station client on the autopilot's GCS port: a reader thread that
//! keeps every message with its arrival time, and the few commands a flight
//! needs. Every wait has a time-out and names its step when it fails, with
//! the autopilot's last STATUSTEXTs.

use mavlink::dialects::ardupilotmega::{self as d, MavMessage as Msg};
use mavlink::{MavConnection, MavHeader};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// One received message.
#[derive(Clone, Debug)]
pub struct Rx {
    /// Arrival, seconds since the client connected.
    pub t: f64,
    /// Sender's system id.
    pub sys: u8,
    /// Sender's component id.
    pub comp: u8,
    /// The message.
    pub msg: Msg,
}

type Conn = Box<dyn MavConnection<Msg> + Send + Sync>;

/// The client.
pub struct Gcs {
    conn: Arc<Conn>,
    log: Arc<(Mutex<Vec<Rx>>, Condvar)>,
    stop: Arc<AtomicBool>,
    /// The reader thread: it ends when the peer goes away or on `stop`.
    _reader: std::thread::JoinHandle<()>,
    /// When the client connected.
    pub t0: Instant,
    /// The same, UNIX seconds (the tlog's clock).
    pub t0_unix: f64,
    /// The autopilot's system and component, once heard.
    pub target: (u8, u8),
    seq: std::sync::atomic::AtomicU8,
}

/// A step that did not complete: which, and what the autopilot said last.
#[derive(Debug)]
pub struct StepFailed(pub String);

impl std::fmt::Display for StepFailed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// The result of a flight step.
pub type Step<T> = Result<T, StepFailed>;

impl Gcs {
    /// Connect (retrying while the port is not up yet, up to `within`);
    /// everything received is also written to `tlog` (UNIX-time stamps).
    pub fn connect(address: &str, within: Duration, tlog: &std::path::Path) -> Step<Gcs> {
        let start = Instant::now();
        let conn = loop {
            match mavlink::connect::<Msg>(address) {
                Ok(c) => break c,
                Err(_) if start.elapsed() < within => std::thread::sleep(Duration::from_millis(200)),
                Err(e) => return Err(StepFailed(format!("connect to {address}: {e}"))),
            }
        };
        let mut file = std::io::BufWriter::new(
            std::fs::File::create(tlog).map_err(|e| StepFailed(format!("{}: {e}", tlog.display())))?,
        );
        let conn: Arc<Conn> = Arc::new(Box::new(conn));
        let log: Arc<(Mutex<Vec<Rx>>, Condvar)> = Arc::default();
        let stop = Arc::new(AtomicBool::new(false));
        let t0 = Instant::now();
        let reader = {
            let (conn, log, stop) = (conn.clone(), log.clone(), stop.clone());
            std::thread::spawn(move || {
                use std::io::Write as _;
                while !stop.load(Ordering::Relaxed) {
                    match conn.recv_raw() {
                        Ok(raw) => {
                            let unix_us = std::time::SystemTime::now()
                                .duration_since(std::time::UNIX_EPOCH)
                                .map(|d| d.as_micros() as u64)
                                .unwrap_or(0);
                            let bytes = match &raw {
                                mavlink::MAVLinkMessageRaw::V1(m) => m.raw_bytes(),
                                mavlink::MAVLinkMessageRaw::V2(m) => m.raw_bytes(),
                            };
                            let _ = file.write_all(&unix_us.to_be_bytes());
                            let _ = file.write_all(bytes);
                            let _ = file.flush();
                            let Ok(msg) = <Msg as mavlink::Message>::parse(
                                raw.version(),
                                raw.message_id(),
                                raw.payload(),
                            ) else {
                                continue;
                            };
                            let rx = Rx {
                                t: t0.elapsed().as_secs_f64(),
                                sys: raw.system_id() as u8,
                                comp: raw.component_id(),
                                msg,
                            };
                            let (l, cv) = &*log;
                            l.lock().unwrap().push(rx);
                            cv.notify_all();
                        }
                        Err(mavlink::error::MessageReadError::Io(e))
                            if e.kind() == std::io::ErrorKind::UnexpectedEof =>
                        {
                            return;
                        }
                        Err(mavlink::error::MessageReadError::Io(e))
                            if matches!(
                                e.kind(),
                                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                            ) => {}
                        Err(mavlink::error::MessageReadError::Io(_)) => {
                            std::thread::sleep(Duration::from_millis(20));
                        }
                        Err(_) => {} // a frame that does not parse: skip it
                    }
                }
            })
        };
        Ok(Gcs {
            conn,
            log,
            stop,
            _reader: reader,
            t0,
            t0_unix: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs_f64())
                .unwrap_or(0.0)
                - t0.elapsed().as_secs_f64(),
            target: (0, 0),
            seq: Default::default(),
        })
    }

    /// Send our heartbeat at 1 Hz until the client is dropped.
    pub fn start_heartbeat(&self) {
        let (conn, stop) = (self.conn.clone(), self.stop.clone());
        std::thread::spawn(move || {
            let mut seq = 0u8;
            while !stop.load(Ordering::Relaxed) {
                let header = MavHeader {
                    system_id: 255,
                    component_id: 190,
                    sequence: seq,
                };
                seq = seq.wrapping_add(1);
                let _ = conn.send(&header, &gcs_heartbeat());
                std::thread::sleep(Duration::from_secs(1));
            }
        });
    }

    /// Seconds since connect.
    pub fn now(&self) -> f64 {
        self.t0.elapsed().as_secs_f64()
    }

    /// A copy of everything received so far.
    pub fn messages(&self) -> Vec<Rx> {
        self.log.0.lock().unwrap().clone()
    }

    /// The autopilot's last STATUSTEXTs, for a failure message.
    pub fn last_statustexts(&self, n: usize) -> String {
        let l = self.log.0.lock().unwrap();
        let texts: Vec<String> = l
            .iter()
            .filter(|r| r.sys == self.target.0 && r.comp == self.target.1)
            .filter_map(|r| match &r.msg {
                Msg::STATUSTEXT(s) => Some(format!("  {:6.1} s  {}", r.t, text(&s.text))),
                _ => None,
            })
            .collect();
        texts[texts.len().saturating_sub(n)..].join("\n")
    }

    /// Fail `step`, with the autopilot's last words.
    pub fn fail<T>(&self, step: &str, why: &str) -> Step<T> {
        Err(StepFailed(format!(
            "step '{step}' failed at {:.1} s: {why}\nlast STATUSTEXTs from the autopilot:\n{}",
            self.now(),
            self.last_statustexts(12)
        )))
    }

    /// Wait for the first message received at or after `since` for which `f`
    /// gives `Some`.
    pub fn wait<T>(
        &self,
        step: &str,
        since: f64,
        timeout: Duration,
        mut f: impl FnMut(&Rx) -> Option<T>,
    ) -> Step<T> {
        let deadline = Instant::now() + timeout;
        let (l, cv) = &*self.log;
        let mut seen = 0;
        let mut g = l.lock().unwrap();
        loop {
            for r in &g[seen..] {
                if r.t >= since {
                    if let Some(v) = f(r) {
                        return Ok(v);
                    }
                }
            }
            seen = g.len();
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                drop(g);
                return self.fail(step, &format!("nothing after {} s", timeout.as_secs()));
            }
            g = cv
                .wait_timeout(g, left.min(Duration::from_millis(200)))
                .unwrap()
                .0;
        }
    }

    /// Send from the ground station's ids (255, 190).
    pub fn send(&self, msg: &Msg) {
        let header = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: self.seq.fetch_add(1, Ordering::Relaxed),
        };
        let _ = self.conn.send(&header, msg);
    }

    /// Wait for the autopilot's heartbeat; keep its ids.
    pub fn wait_autopilot(&mut self, timeout: Duration) -> Step<d::HEARTBEAT_DATA> {
        let (sys, comp, hb) = self.wait("autopilot heartbeat", 0.0, timeout, |r| match &r.msg {
            Msg::HEARTBEAT(h)
                if h.autopilot != d::MavAutopilot::MAV_AUTOPILOT_INVALID
                    && h.mavtype != d::MavType::MAV_TYPE_GCS
                    && h.mavtype != d::MavType::MAV_TYPE_ONBOARD_CONTROLLER =>
            {
                Some((r.sys, r.comp, h.clone()))
            }
            _ => None,
        })?;
        self.target = (sys, comp);
        Ok(hb)
    }

    /// SET_MESSAGE_INTERVAL for one message.
    pub fn request_interval(&self, msg_id: u32, hz: f32) {
        self.command_nowait(
            d::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [msg_id as f32, 1e6 / hz, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
    }

    /// A COMMAND_LONG, not waiting for its ACK.
    pub fn command_nowait(&self, command: d::MavCmd, p: [f32; 7]) {
        self.send(&Msg::COMMAND_LONG(d::COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: self.target.0,
            target_component: self.target.1,
            confirmation: 0,
        }));
    }

    /// A COMMAND_LONG and its ACK's result (resent up to three times).
    pub fn command(&self, step: &str, command: d::MavCmd, p: [f32; 7]) -> Step<d::MavResult> {
        for _ in 0..3 {
            let since = self.now();
            self.command_nowait(command, p);
            let r = self.wait(step, since, Duration::from_secs(2), |r| match &r.msg {
                Msg::COMMAND_ACK(a) if a.command == command && r.sys == self.target.0 => Some(a.result),
                _ => None,
            });
            if let Ok(res) = r {
                return Ok(res);
            }
        }
        self.fail(step, "no COMMAND_ACK")
    }

    /// PARAM_SET, waiting for the PARAM_VALUE that echoes it.
    pub fn set_param(&self, name: &str, value: f32) -> Step<()> {
        self.set_param_as(
            name,
            value,
            d::MavParamType::MAV_PARAM_TYPE_REAL32,
            |v| (v - value).abs() <= 1e-3 * value.abs().max(1.0),
            |v| v.to_string(),
        )
    }

    /// Set an integer parameter as PX4 takes it: INT32, its bits in the
    /// float field (MAVLink's byte-wise encoding).
    pub fn set_param_int(&self, name: &str, value: i32) -> Step<()> {
        let bits = f32::from_bits(value as u32);
        self.set_param_as(
            name,
            bits,
            d::MavParamType::MAV_PARAM_TYPE_INT32,
            |v| v.to_bits() == bits.to_bits(),
            |v| (v.to_bits() as i32).to_string(),
        )
    }

    /// PARAM_SET of `param_value` as `param_type`, up to three times,
    /// until a PARAM_VALUE of `name` echoes it (`kept` says whether it
    /// holds what was set; `show` writes a value as the type reads).
    fn set_param_as(
        &self,
        name: &str,
        param_value: f32,
        param_type: d::MavParamType,
        kept: impl Fn(f32) -> bool,
        show: impl Fn(f32) -> String,
    ) -> Step<()> {
        let step = format!("set {name} = {}", show(param_value));
        for _ in 0..3 {
            let since = self.now();
            self.send(&Msg::PARAM_SET(d::PARAM_SET_DATA {
                param_value,
                target_system: self.target.0,
                target_component: self.target.1,
                param_id: chars(name),
                param_type,
            }));
            let got = self.wait(&step, since, Duration::from_secs(2), |r| match &r.msg {
                Msg::PARAM_VALUE(p) if text(&p.param_id) == name => Some(p.param_value),
                _ => None,
            });
            if let Ok(v) = got {
                if kept(v) {
                    return Ok(());
                }
                return self.fail(&step, &format!("the autopilot kept {}", show(v)));
            }
        }
        self.fail(&step, "no PARAM_VALUE: the autopilot may not have this parameter")
    }

    /// The newest message of a kind from the autopilot, if any.
    pub fn latest<T>(&self, f: impl Fn(&Msg) -> Option<T>) -> Option<T> {
        let l = self.log.0.lock().unwrap();
        l.iter()
            .rev()
            .filter(|r| r.sys == self.target.0 && r.comp == self.target.1)
            .find_map(|r| f(&r.msg))
    }
}

impl Drop for Gcs {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// A ground station's HEARTBEAT.
pub fn gcs_heartbeat() -> Msg {
    Msg::HEARTBEAT(d::HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: d::MavType::MAV_TYPE_GCS,
        autopilot: d::MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: d::MavModeFlag::empty(),
        system_status: d::MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// A MAVLink char array from a string.
pub fn chars<const N: usize>(s: &str) -> mavlink::types::CharArray<N> {
    let mut b = [0u8; N];
    for (d, c) in b.iter_mut().zip(s.bytes()) {
        *d = c;
    }
    mavlink::types::CharArray::new(b)
}

/// A MAVLink char array as text.
pub fn text<const N: usize>(c: &mavlink::types::CharArray<N>) -> String {
    c.to_str().unwrap_or("").trim_end_matches('\0').to_string()
}
