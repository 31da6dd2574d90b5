//! Clock steps in the sources of time (issue 17). Everything the service
//! stamps is stamped on arrival, on its own monotonic clock: the array
//! bridge's device time and frame counter, and the autopilot's
//! `time_boot_ms`, are data, not time. These tests step them:
//! - the serial array bridge's `<t_us>` wrapping to 0, jumping forward by
//!   hours, its frame counter restarting and wrapping;
//! - the autopilot's ATTITUDE `time_boot_ms` stepping forward by an hour,
//!   back by 0.8 s, back by 2.5 s (only that last one is a reboot);
//! - a tlog whose arrival stamps (the system clock, its only use) step
//!   back by 2 minutes or forward by 10, read and replayed.
//!
//! Real time, loopback UDP on port 0; the replay on its virtual clock.

mod fault_support;

use fault_support::{arducopter_heartbeat, bridge_config, median_error, plug, telemetry, Heard, WIND};
use flowshadow::io::config::Config;
use flowshadow::link::codec;
use flowshadow::link::dialect;
use flowshadow::link::{parse_frames, raw_bytes};
use flowshadow::service::core::InUse;
use flowshadow::service::engine::Snapshot;
use flowshadow::service::{self, CancellationToken, Clock};
use flowshadow::sim::vehicle::{self, VehicleConfig};
use mavlink::MavHeader;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio::time::Instant;

/// Frames in each phase of the bridge's clock (3 s at 100 Hz).
const PHASE: u32 = 300;
/// Five hours, us.
const HOURS_5_US: u64 = 5 * 3_600_000_000;

/// The bridge's frame counter and device time (us) at its `n`-th frame
/// (from 1), by phase: its `micros()` 3 s from the 32-bit wrap; wrapped to
/// 0 with the counter restarted (a reset without a hello); 5 h on (a
/// clock set from GPS); the counter wrapping at `u32::MAX`.
fn device_clock(n: u32) -> (u32, u64) {
    let (phase, i) = ((n - 1) / PHASE, (n - 1) % PHASE);
    let dt = u64::from(i) * 10_000;
    match phase {
        0 => (n, u64::from(u32::MAX) - 3_000_000 + dt),
        1 => (i + 1, dt),
        2 => (PHASE + i + 1, HOURS_5_US + dt),
        _ => (
            (u32::MAX - PHASE / 2).wrapping_add(n - 3 * PHASE),
            HOURS_5_US + 3_000_000 + dt,
        ),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_bridge_clock_and_counter_step_and_frames_go_on() {
    let dir = tempfile::tempdir().unwrap();
    let port = dir.path().join("array");
    let (mut config, sim, ids) = bridge_config(dir.path(), &port, 5);
    // The frames sent, and when (service clock, us) each step was sent.
    let sent = Arc::new(AtomicU32::new(0));
    let steps: Arc<[AtomicU64; 3]> = Arc::default();
    let clock = Clock::start();
    let stop = CancellationToken::new();
    let (counter, stepped) = (sent.clone(), steps.clone());
    let feeder = plug(&port, sim, ids, stop.clone(), move |n| {
        counter.store(n, Ordering::Relaxed);
        if n > PHASE && (n - 1) % PHASE == 0 {
            if let Some(s) = stepped.get(((n - 1) / PHASE - 1) as usize) {
                s.store(clock.now_us(), Ordering::Relaxed);
            }
        }
        device_clock(n)
    });
    let sd = CancellationToken::new();
    let mut v = vehicle::spawn("127.0.0.1:0", VehicleConfig::default(), sd.clone())
        .await
        .unwrap();
    config.file.link.connect = format!("udpout:{}", v.addr);
    let running = service::spawn(&config, clock, sd.clone(), Default::default()).unwrap();
    let snap = running.snapshot.clone();
    let mut heard = Heard::default();
    // Per phase: array frames the engine took, WIND_COVs the vehicle got.
    let mut frames = [0u64; 4];
    let mut winds = [0usize; 4];
    let mut down = false;
    let (mut last_frames, mut last_winds) = (0, 0);
    while sent.load(Ordering::Relaxed) < 4 * PHASE {
        tokio::time::sleep(Duration::from_millis(50)).await;
        heard.drain(&mut v);
        let s = snap.borrow().clone();
        down |= s.array_down;
        let phase = ((sent.load(Ordering::Relaxed).max(1) - 1) / PHASE).min(3) as usize;
        frames[phase] += s.array_frames - last_frames;
        winds[phase] += heard.winds.len() - last_winds;
        (last_frames, last_winds) = (s.array_frames, heard.winds.len());
    }
    let alive = running.tasks.iter().all(|t| !t.is_finished());
    stop.cancel();
    feeder.await.unwrap();
    // The largest gap between WIND_COVs (by when the service made them)
    // within 1 s of each step, and anywhere once they flow.
    let gap_near = |at: Option<u64>| {
        heard
            .winds
            .windows(2)
            .filter(|w| at.is_none_or(|s| w[1].0 + 1_000_000 >= s && w[0].0 <= s + 1_000_000))
            .map(|w| w[1].0.saturating_sub(w[0].0) as f64 / 1e6)
            .fold(0.0, f64::max)
    };
    let at_steps: Vec<f64> = steps
        .iter()
        .map(|s| gap_near(Some(s.load(Ordering::Relaxed))))
        .collect();
    let gap = gap_near(None);
    eprintln!(
        "bridge clock steps: frames per phase {frames:?}, WIND_COVs {winds:?}; largest gap \
         between WIND_COVs within 1 s of each step {at_steps:.2?} s, anywhere {gap:.2} s; {:?}",
        heard.texts
    );
    sd.cancel();
    running.join().await;
    assert!(alive, "a task ended");
    assert!(!down, "the array was taken for down: {:?}", heard.texts);
    assert!(
        !heard.texts.iter().any(|t| t.contains("no array frames")),
        "{:?}",
        heard.texts
    );
    let active = dialect::MavState::MAV_STATE_ACTIVE;
    let first = heard.statuses.iter().position(|s| *s == active).unwrap_or(0);
    assert!(
        heard.statuses[first..].iter().all(|s| *s == active),
        "{:?}",
        heard.statuses
    );
    for (p, (f, w)) in frames.iter().zip(winds).enumerate() {
        assert!(*f >= 200, "phase {p}: {f} frames of {PHASE}");
        // The first phase includes the start (the triangle needs telemetry).
        assert!(w >= 5, "phase {p}: {w} WIND_COVs");
    }
    assert!(
        heard.winds.iter().all(|w| w.1.iter().all(|x| x.is_finite())),
        "a wind not finite"
    );
    for (i, g) in at_steps.iter().enumerate() {
        assert!(*g < 1.0, "step {}: {g:.2} s without a WIND_COV", i + 1);
    }
}

/// The autopilot's ATTITUDE `time_boot_ms`, `t` s into the run: booted
/// 10 min before; an hour on from 4 s (a clock set from GPS); 0.8 s back
/// from 7 s (a time sync's correction); 2.5 s back from 10 s (more than
/// the reboot's 1 s even if our messages before it were held up by 1.4 s).
fn boot_ms(t: f64) -> u32 {
    let mut ms = 600_000 + (t * 1000.0) as i64;
    if t >= 4.0 {
        ms += 3_600_000;
    }
    if t >= 7.0 {
        ms -= 800;
    }
    if t >= 10.0 {
        ms -= 2500;
    }
    ms as u32
}

/// The phases of [`boot_ms`]: (start, end) s.
const STEPS: [(f64, f64); 4] = [(0.0, 4.0), (4.0, 7.0), (7.0, 10.0), (10.0, 13.0)];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_autopilot_clock_steps_forward_and_back() {
    // We are the autopilot, over UDP: the service's `udpout` heartbeats
    // (as system 1 until it hears us) tell us where it is.
    let socket = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let mut config = Config::default_config();
    config.file.link.connect = format!("udpout:{}", socket.local_addr().unwrap());
    config.file.sim.wind_ned = WIND;
    let sd = CancellationToken::new();
    let running = service::spawn(&config, Clock::start(), sd.clone(), Default::default()).unwrap();
    let snap = running.snapshot.clone();
    let start = Instant::now();
    let mut tick = tokio::time::interval(Duration::from_millis(50));
    let mut buf = vec![0u8; 65_536];
    let (mut peer, mut seq, mut k) = (None, 0u8, 0u64);
    // WIND_COVs: (s into the run when it came, s on the service clock when
    // it was made, toward N/E); the snapshot at each phase's end.
    let mut winds: Vec<(f64, f64, [f64; 2])> = vec![];
    let mut at_end: Vec<Snapshot> = vec![];
    while at_end.len() < STEPS.len() {
        tokio::select! {
            _ = tick.tick() => {
                let t = start.elapsed().as_secs_f64();
                if t >= STEPS[at_end.len()].1 {
                    at_end.push(snap.borrow().clone());
                }
                let Some(to) = peer else { continue };
                let mut out = vec![];
                if k % 20 == 0 {
                    out.push(arducopter_heartbeat());
                }
                k += 1;
                out.extend(telemetry(boot_ms(t), t as f32));
                for m in &out {
                    seq = seq.wrapping_add(1);
                    let h = MavHeader { system_id: 1, component_id: 1, sequence: seq };
                    socket.send_to(raw_bytes(&codec::encode(h, m)), to).await.unwrap();
                }
            }
            r = socket.recv_from(&mut buf) => {
                let (n, from) = r.unwrap();
                peer = Some(from);
                for raw in parse_frames(&buf[..n]).0 {
                    if let codec::Incoming::WindCov(w) = codec::decode(&raw) {
                        if w.wind_x.is_finite() {
                            let made = w.time_usec as f64 / 1e6;
                            winds.push((start.elapsed().as_secs_f64(), made, [w.wind_x as f64, w.wind_y as f64]));
                        }
                    }
                }
            }
        }
    }
    let alive = running.tasks.iter().all(|t| !t.is_finished());
    sd.cancel();
    running.join().await;
    // Per phase: WIND_COVs, the median error, the largest gap between
    // WIND_COVs (as made) from 0.5 s before the phase began (across the
    // step).
    let phase = |(a, b): (f64, f64)| -> Vec<(f64, f64, [f64; 2])> {
        winds.iter().copied().filter(|w| w.0 >= a && w.0 < b).collect()
    };
    let gap = |(a, b): (f64, f64)| {
        let w = phase((a - 0.5, b));
        w.windows(2).map(|p| p[1].1 - p[0].1).fold(0.0, f64::max)
    };
    let rows: Vec<(usize, f64, f64, u64)> = STEPS
        .iter()
        .zip(&at_end)
        .map(|(&p, s)| {
            let w = phase(p);
            (
                w.len(),
                median_error(w.iter().map(|w| w.2)),
                gap(p),
                s.autopilot_reboots,
            )
        })
        .collect();
    eprintln!(
        "autopilot clock steps (+1 h at 4 s, -0.8 s at 7 s, -2.5 s at 10 s): per phase \
         (WIND_COVs, median wind error m/s, largest gap s, reboots) {rows:.2?}; {:?}",
        at_end.last().map(|s| &s.statustexts)
    );
    assert!(alive, "a task ended");
    let reboots: Vec<u64> = rows.iter().map(|r| r.3).collect();
    assert_eq!(reboots, [0, 0, 0, 1], "reboots seen by each phase's end");
    for (i, (s, r)) in at_end.iter().zip(&rows).enumerate() {
        assert_eq!(s.in_use, Some(InUse::Triangle), "phase {i}: {:?}", s.statustexts);
        assert!(r.0 >= 8, "phase {i}: {} WIND_COVs", r.0);
        assert!(r.1 < 1.0, "phase {i}: median wind error {:.2} m/s", r.1);
    }
    // The forward step and the small one back: the telemetry stays
    // fresh, the wind does not stop; after the reboot it goes on from the
    // new telemetry.
    for (i, r) in rows.iter().enumerate().skip(1) {
        assert!(r.2 < 1.0, "phase {i}: {:.2} s without a WIND_COV", r.2);
    }
    // Once the triangle is in use, it is not left before the reboot.
    let said = &at_end[2].statustexts;
    let first = said.iter().position(|t| t.contains("wind by triangle"));
    assert!(first.is_some(), "{said:?}");
    assert_eq!(
        said.len(),
        first.unwrap_or(0) + 1,
        "said after the triangle: {said:?}"
    );
}

/// What `flowshadow replay --tlog` says of `log`: its span, our
/// WIND_COVs, the part scored, our score row, the time it took (it must
/// exit 0).
fn replay(log: &std::path::Path) -> String {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_flowshadow"))
        .args(["replay", "--tlog", log.to_str().unwrap()])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{out}\n{err}");
    assert!(!err.contains("panicked"), "{err}");
    let said: Vec<&str> = out
        .lines()
        .filter(|l| {
            l.contains(" s of log,")
                || l.contains("WIND_COV from flowshadow")
                || l.starts_with("scored over")
                || l.starts_with("  flowshadow ")
                || l.starts_with("replayed ")
        })
        .map(|l| l.rsplit_once(".tlog: ").map_or(l, |x| x.1))
        .collect();
    assert_eq!(said.len(), 5, "{out}");
    said.join(" | ")
}

#[test]
fn a_tlog_whose_stamps_step_is_read_and_replayed() {
    // The recorder's system clock stepped 100 s into the recorded
    // ArduCopter flight: back by 2 min (past the reader's 60 s window),
    // or forward by 10 min; the arrival stamps after it moved as much.
    use flowshadow::io::tlog::{TlogReader, TlogWriter};
    let fixture = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/ardupilot-copter-wind5-from270.tlog");
    let dir = tempfile::tempdir().unwrap();
    let as_recorded = replay(&fixture);
    let winds = |row: &str| -> u64 {
        let at = row.find(" WIND_COV from flowshadow").expect("the WIND_COV count");
        row[..at]
            .rsplit(|c: char| !c.is_ascii_digit())
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    let recorded_winds = winds(&as_recorded);
    let mut rows = vec![format!("as recorded: {as_recorded}")];
    for (name, step_s, jumps) in [("back", -120i64, 1u64), ("forward", 600, 0)] {
        let stepped = dir.path().join(format!("{name}.tlog"));
        let mut r = TlogReader::open(&fixture).unwrap();
        let mut w = TlogWriter::new(std::fs::File::create(&stepped).unwrap());
        let (mut t0, mut n) = (None, 0u64);
        while let Some(mut rec) = r.next_record().unwrap() {
            let start = *t0.get_or_insert(rec.time_us);
            if rec.time_us >= start + 100_000_000 {
                rec.time_us = rec.time_us.saturating_add_signed(step_s * 1_000_000);
            }
            w.write_record(&rec).unwrap();
            n += 1;
        }
        w.flush().unwrap();
        drop(w);
        let recorded = r.into_stats();
        let mut back = TlogReader::open(&stepped).unwrap();
        let mut m = 0u64;
        while back.next_record().unwrap().is_some() {
            m += 1;
        }
        let stats = back.into_stats();
        // Every record read back, nothing skipped; a step back past the
        // window counted.
        assert_eq!(m, n, "{name}: records read back");
        assert_eq!(stats.records, recorded.records, "{name}");
        assert_eq!(stats.problems(), recorded.problems(), "{name}");
        assert_eq!(stats.time_jumps, recorded.time_jumps + jumps, "{name}: {stats}");
        let row = replay(&stepped);
        // Replayed as the flight it was: every WIND_COV (a step back once
        // played the rest of the log at once: 492 of 1027).
        let w = winds(&row);
        assert!(
            w + 10 >= recorded_winds,
            "{name}: {w} WIND_COVs, {recorded_winds} as recorded: {row}"
        );
        rows.push(format!("{step_s:+} s at 100 s: {row}"));
    }
    eprintln!("replay, the recorder's clock stepped:\n{}", rows.join("\n"));
}
