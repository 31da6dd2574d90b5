//! Faults survived in flight (issue 17): the serial array bridge unplugged
//! and plugged back (a pseudo-terminal closed and re-created at the same
//! path), and an estimator that cannot keep up with the frames. Real time,
//! loopback UDP on port 0, the simulated vehicle.

use fault_support::{bridge_config, plug, Heard};
use flowshadow::io::config::Config;
use flowshadow::link::dialect;
use flowshadow::service::{self, CancellationToken, Clock};
use flowshadow::sim::vehicle::{self, VehicleConfig};
use flowshadow::sim::{ArraySim, Flow, SimParams};
use std::time::Duration;

mod fault_support;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_serial_bridge_unplugged_and_back() {
    // The serial reader once ended on EOF with a log line only: never
    // reopened, no STATUSTEXT, and the HEARTBEAT stayed MAV_STATE_ACTIVE.
    let dir = tempfile::tempdir().unwrap();
    let port = dir.path().join("array");
    let (mut config, sim, ids) = bridge_config(dir.path(), &port, 3);
    let stop = CancellationToken::new();
    let feeder = plug(&port, sim, ids.clone(), stop.clone(), |n| (n, n as u64 * 10_000));

    let sd = CancellationToken::new();
    let mut v = vehicle::spawn("127.0.0.1:0", VehicleConfig::default(), sd.clone())
        .await
        .unwrap();
    config.file.link.connect = format!("udpout:{}", v.addr);
    let running = service::spawn(&config, Clock::start(), sd.clone(), Default::default()).unwrap();
    let snap = running.snapshot.clone();
    let mut heard = Heard::default();

    tokio::time::sleep(Duration::from_secs(3)).await;
    let before = snap.borrow().array_frames;
    assert!(before > 150, "{before} frames in 3 s");
    assert!(!snap.borrow().array_down);
    heard.drain(&mut v);
    assert_eq!(
        heard.statuses.last(),
        Some(&dialect::MavState::MAV_STATE_ACTIVE),
        "{:?}",
        heard.statuses
    );

    // Unplugged for 3 s.
    stop.cancel();
    let sim = feeder.await.unwrap();
    tokio::time::sleep(Duration::from_secs(3)).await;
    heard.drain(&mut v);
    assert!(snap.borrow().array_down, "not down: {:?}", heard.texts);
    assert_eq!(
        heard.statuses.last(),
        Some(&dialect::MavState::MAV_STATE_CRITICAL),
        "{:?}",
        heard.statuses
    );
    assert!(
        heard.texts.iter().any(|t| t.contains("lost, reopening")),
        "{:?}",
        heard.texts
    );
    assert!(
        heard.texts.iter().any(|t| t.contains("no array frames")),
        "{:?}",
        heard.texts
    );

    // Plugged back (a new terminal at the same path): reopened, frames
    // again, the heartbeat ACTIVE again, said once.
    let stop2 = CancellationToken::new();
    let feeder2 = plug(&port, sim, ids, stop2.clone(), |n| (n, n as u64 * 10_000));
    let t0 = tokio::time::Instant::now();
    while snap.borrow().array_down && t0.elapsed() < Duration::from_secs(10) {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let back_after = t0.elapsed().as_secs_f64();
    assert!(!snap.borrow().array_down, "not back within 10 s");
    tokio::time::sleep(Duration::from_secs(2)).await;
    let after = snap.borrow().array_frames;
    heard.drain(&mut v);
    eprintln!("serial bridge: back {back_after:.2} s after it was plugged in; {before} frames before, {after} in all; {:?}", heard.texts);
    assert!(after > before + 150, "{after} frames after, {before} before");
    assert_eq!(
        heard.statuses.last(),
        Some(&dialect::MavState::MAV_STATE_ACTIVE),
        "{:?}",
        heard.statuses
    );
    assert_eq!(
        heard
            .texts
            .iter()
            .filter(|t| t.contains("array frames back"))
            .count(),
        1,
        "{:?}",
        heard.texts
    );
    assert_eq!(
        heard
            .texts
            .iter()
            .filter(|t| t.contains("lost, reopening"))
            .count(),
        1,
        "{:?}",
        heard.texts
    );
    stop2.cancel();
    feeder2.await.unwrap();
    sd.cancel();
    running.join().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn heartbeats_go_on_when_frames_come_faster_than_the_estimator() {
    // Frames queued faster than the engine can estimate (a flood, always
    // ready): its select once polled frames before its timers, so the
    // heartbeat and the housekeeping never ran.
    use flowshadow::core::calibration::Calibration;
    use flowshadow::service::core::Core;
    use flowshadow::service::engine::Engine;
    let mut config = Config::default_config();
    config.file.link.system_id = 1;
    let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 4);
    let cal = Calibration::from_file(&sim.calibrate(300), &config.geometry).unwrap();
    let flows = [Flow {
        heading_rad: 0.5,
        speed_mps: 6.0,
    }];
    let frames: Vec<_> = (0..500).map(|_| sim.step(&flows)).collect();
    let clock = Clock::start();
    let (out_tx, mut out) = tokio::sync::mpsc::channel(100_000);
    let (engine, snap, _) = Engine::new(&config, Core::new(&config, cal), clock, out_tx);
    let (ftx, frx) = tokio::sync::mpsc::channel(256);
    let (_itx, irx) = tokio::sync::mpsc::channel(16);
    let (_etx, erx) = tokio::sync::mpsc::channel(16);
    let sd = CancellationToken::new();
    let run = tokio::spawn(engine.run(frx, irx, erx, sd.clone()));
    let flood = {
        let sd = sd.clone();
        tokio::spawn(async move {
            let mut k = 0usize;
            while !sd.is_cancelled() {
                let mut f = frames[k % frames.len()].clone();
                f.time_us = clock.now_us();
                k += 1;
                if ftx.send(f).await.is_err() {
                    break;
                }
            }
        })
    };
    tokio::time::sleep(Duration::from_secs(4)).await;
    sd.cancel();
    run.await.unwrap();
    flood.await.unwrap();
    let mut heartbeats = 0;
    while let Ok(raw) = out.try_recv() {
        heartbeats += (raw.message_id() == 0) as u32;
    }
    let handled = snap.borrow().array_frames;
    eprintln!("flooded for 4 s: {handled} frames handled, {heartbeats} heartbeats");
    assert!(heartbeats >= 3, "{heartbeats} heartbeats in 4 s");
}
