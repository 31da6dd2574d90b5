//! The MAVLink link on a serial port (issue 17): `[link] connect =
//! "serial:PATH:BAUD"` to a pseudo-terminal whose master the test drives as
//! an ArduPilot autopilot (HEARTBEAT at 1 Hz; ATTITUDE, LOCAL_POSITION_NED
//! and GLOBAL_POSITION_INT at 20 Hz, written with the mavlink crate's
//! encoder), unplugged for 3 s and plugged back: a new terminal at the same
//! path, as a USB-serial adapter comes back at its `/dev/serial/by-id` link.
//! The sim array source, real time.

mod fault_support;

use fault_support::{arducopter_heartbeat, median_error, telemetry, terminal, unplug, WIND};
use flowshadow::io::config::Config;
use flowshadow::link::codec::AutopilotKind;
use flowshadow::link::dialect::MavMessage as Msg;
use flowshadow::service::core::InUse;
use flowshadow::service::{self, CancellationToken, Clock};
use mavlink::MavHeader;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::mpsc;
use tokio::time::Instant;

const BAUD: u32 = 115_200;

/// A message the autopilot read from us.
struct Got {
    at: Instant,
    from: (u8, u8),
    msg: Msg,
}

/// An autopilot on a pseudo-terminal.
struct Autopilot {
    stop: CancellationToken,
    task: tokio::task::JoinHandle<()>,
    got: mpsc::UnboundedReceiver<Got>,
    /// When its reads last failed before it first wrote: about when the
    /// service opened the terminal.
    opened: Arc<Mutex<Option<Instant>>>,
}

impl Autopilot {
    /// Unplug it: everything it read, in order.
    async fn unplug(mut self) -> Vec<Got> {
        self.stop.cancel();
        (&mut self.task).await.unwrap();
        self.take()
    }

    /// What it read since the last call.
    fn take(&mut self) -> Vec<Got> {
        let mut v = vec![];
        while let Ok(g) = self.got.try_recv() {
            v.push(g);
        }
        v
    }
}

/// An ArduCopter (system 1, component 1) on a new pseudo-terminal at
/// `link`, booted at `boot`: it keeps its clock over unplugs.
fn autopilot(link: &Path, boot: Instant) -> Autopilot {
    let master = terminal(link);
    let link = link.to_path_buf();
    let stop = CancellationToken::new();
    let (tx, got) = mpsc::unbounded_channel();
    let opened = Arc::new(Mutex::new(None));
    let (sd, first_write) = (stop.clone(), opened.clone());
    let task = tokio::spawn(async move {
        let (r, mut w) = tokio::io::split(master);
        let mut reader = mavlink::AsyncMavlinkReader::new(r);
        let mut tick = tokio::time::interval(Duration::from_millis(50));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        // A UART's bytes are lost while no one listens; a pseudo-terminal
        // would keep them for whoever opens it next. So nothing is written
        // while the slave is closed, which the master's reads say (EIO).
        let mut closed_at = Some(Instant::now());
        let (mut seq, mut k) = (0u8, 0u64);
        loop {
            tokio::select! {
                _ = sd.cancelled() => break,
                _ = tick.tick() => {
                    if closed_at.is_some_and(|t| t.elapsed() < Duration::from_millis(100)) {
                        continue;
                    }
                    if k == 0 {
                        *first_write.lock().unwrap() = closed_at;
                    }
                    let mut out = vec![];
                    if k % 20 == 0 {
                        out.push(arducopter_heartbeat());
                    }
                    k += 1;
                    let t = boot.elapsed();
                    out.extend(telemetry(t.as_millis() as u32, t.as_secs_f32()));
                    for m in &out {
                        seq = seq.wrapping_add(1);
                        let h = MavHeader { system_id: 1, component_id: 1, sequence: seq };
                        let sent = tokio::time::timeout(
                            Duration::from_millis(100),
                            mavlink::write_v2_msg_async(&mut w, h, m),
                        )
                        .await;
                        if !matches!(sent, Ok(Ok(_))) {
                            break;
                        }
                    }
                }
                r = reader.read_any_raw_message::<Msg>() => match r {
                    Ok(raw) => {
                        let parsed = <Msg as mavlink::Message>::parse(raw.version(), raw.message_id(), raw.payload());
                        if let Ok(msg) = parsed {
                            let from = (raw.system_id() as u8, raw.component_id());
                            let _ = tx.send(Got { at: Instant::now(), from, msg });
                        }
                    }
                    Err(_) => {
                        closed_at = Some(Instant::now());
                        tokio::time::sleep(Duration::from_millis(20)).await;
                    }
                },
            }
        }
        unplug(&link, reader.into_inner().unsplit(w));
    });
    Autopilot {
        stop,
        task,
        got,
        opened,
    }
}

fn is_heartbeat(g: &Got) -> bool {
    matches!(g.msg, Msg::HEARTBEAT(_))
}

/// The WIND_COVs that claim a wind: (arrival, time_usec, wind toward N/E).
fn winds(got: &[Got]) -> Vec<(Instant, u64, [f64; 2])> {
    got.iter()
        .filter_map(|g| match &g.msg {
            Msg::WIND_COV(w) if w.wind_x.is_finite() => {
                Some((g.at, w.time_usec, [w.wind_x as f64, w.wind_y as f64]))
            }
            _ => None,
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_serial_link_unplugged_and_back() {
    let dir = tempfile::tempdir().unwrap();
    let port = dir.path().join("autopilot");
    let boot = Instant::now();
    let ap = autopilot(&port, boot);
    let mut config = Config::default_config();
    config.file.link.connect = format!("serial:{}:{BAUD}", port.display());
    config.file.sim.wind_ned = WIND;
    let clock = Clock::start();
    let sd = CancellationToken::new();
    let running = service::spawn(&config, clock, sd.clone(), Default::default()).unwrap();
    let snap = running.snapshot.clone();
    let alive = |r: &service::Running| r.tasks.iter().all(|t| !t.is_finished());

    // Plugged in for 5 s: our heartbeats and winds, as the autopilot's
    // system and our component, the wind from its telemetry.
    tokio::time::sleep(Duration::from_secs(5)).await;
    let before = ap.unplug().await;
    let unplugged = Instant::now();
    let w1 = winds(&before);
    let hb1 = before.iter().filter(|g| is_heartbeat(g)).count();
    assert!(before.iter().all(|g| g.from == (1, 191)));
    assert!(hb1 >= 3, "{hb1} heartbeats in 5 s");
    assert!(w1.len() >= 10, "{} winds in 5 s", w1.len());
    let err1 = median_error(w1.iter().map(|w| w.2));
    assert!(err1 < 1.0, "median wind error {err1:.2} m/s");
    let s = snap.borrow().clone();
    assert_eq!(s.autopilot, Some((1, 1, AutopilotKind::ArduPilot)));
    assert_eq!(s.in_use, Some(InUse::Triangle), "{:?}", s.statustexts);

    // Unplugged for 3 s: the service stays up.
    tokio::time::sleep(Duration::from_secs(3)).await;
    assert!(alive(&running), "a task ended while the link was unplugged");

    // Plugged back: a new terminal at the same path.
    let plugged = Instant::now();
    let plugged_us = clock.now_us();
    let mut ap = autopilot(&port, boot);
    let opened = ap.opened.clone();
    let mut after = vec![];
    while plugged.elapsed() < Duration::from_secs(15) {
        tokio::time::sleep(Duration::from_millis(100)).await;
        after.extend(ap.take());
        if winds(&after)
            .first()
            .is_some_and(|w| w.0.elapsed() > Duration::from_secs(3))
        {
            break;
        }
    }
    after.extend(ap.unplug().await);
    let since = |t: Instant| t.duration_since(plugged).as_secs_f64();
    let first = after
        .first()
        .map(|g| g.at)
        .expect("nothing on the new terminal in 15 s");
    let opened = opened.lock().unwrap().map(since);
    let hb = after.iter().find(|g| is_heartbeat(g)).map(|g| since(g.at));
    let w2 = winds(&after);
    let wind = w2.first().map(|w| since(w.0));
    let burst: Vec<&Got> = after
        .iter()
        .filter(|g| g.at.duration_since(first) < Duration::from_millis(200))
        .collect();
    let err2 = median_error(w2.iter().map(|w| w.2));
    eprintln!(
        "serial link: unplugged {:.2} s; plugged back, the terminal opened {opened:.2?} s \
         after, the first message {:.2} s, our HEARTBEAT {hb:.2?} s, WIND_COV {wind:.2?} s; \
         {} messages in the first 0.2 s \
         ({:?}); median wind error {err1:.2} m/s before, {err2:.2} m/s after",
        plugged.duration_since(unplugged).as_secs_f64(),
        since(first),
        burst.len(),
        burst
            .iter()
            .map(|g| mavlink::Message::message_name(&g.msg))
            .collect::<Vec<_>>()
    );
    let hb = hb.expect("no HEARTBEAT on the new terminal in 15 s");
    assert!(hb < 8.0, "our HEARTBEAT {hb:.2} s after the terminal came back");
    let wind = wind.expect("no WIND_COV on the new terminal in 15 s");
    assert!(wind < 9.0, "a WIND_COV {wind:.2} s after the terminal came back");
    assert!(after.iter().all(|g| g.from == (1, 191)));
    // Nothing stale: no estimate made while unplugged (WIND_COV's
    // time_usec, NAMED_VALUE_FLOAT's time_boot_ms: the service clock's), no
    // queue let out at once (one estimate's messages are 7, a HEARTBEAT 1;
    // without the drop at the reconnection, 84 came in the first 0.2 s,
    // 10 of them WIND_COVs made while unplugged).
    let stale: Vec<u64> = after
        .iter()
        .filter_map(|g| match &g.msg {
            Msg::WIND_COV(w) => Some(w.time_usec),
            Msg::NAMED_VALUE_FLOAT(n) => Some(u64::from(n.time_boot_ms) * 1000 + 999),
            _ => None,
        })
        .filter(|&t| t < plugged_us)
        .collect();
    assert!(stale.is_empty(), "made while unplugged: {stale:?} < {plugged_us}");
    assert!(burst.len() <= 20, "{} messages burst out", burst.len());
    assert!(w2.len() >= 10, "{} winds in 3 s", w2.len());
    assert!(err2 < 1.0, "median wind error {err2:.2} m/s after");
    assert!(alive(&running), "a task ended");
    let s = snap.borrow().clone();
    assert_eq!(s.autopilot, Some((1, 1, AutopilotKind::ArduPilot)));
    assert_eq!(s.autopilot_reboots, 0);
    sd.cancel();
    running.join().await;
}
