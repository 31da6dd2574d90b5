//! Faults survived in flight (issue 17): the serial array bridge unplugged
//! and plugged back (a pseudo-terminal closed and re-created at the same
//! path), and an estimator that cannot keep up with the frames. Real time,
//! loopback UDP on port 0, the simulated vehicle.

use flowshadow::io::config::{Config, SourceKind};
use flowshadow::link::dialect::{self, MavMessage as Msg};
use flowshadow::service::{self, CancellationToken, Clock};
use flowshadow::sim::vehicle::{self, VehicleConfig, VehicleHandle};
use flowshadow::sim::{ArraySim, Flow, SimParams};
use std::time::Duration;
use tokio::io::AsyncWriteExt;

/// Everything the vehicle received so far: (HEARTBEAT statuses, STATUSTEXTs).
fn drain(v: &mut VehicleHandle, statuses: &mut Vec<dialect::MavState>, texts: &mut Vec<String>) {
    while let Ok((_, raw)) = v.received.try_recv() {
        if raw.component_id() != 191 {
            continue;
        }
        match <Msg as mavlink::Message>::parse(raw.version(), raw.message_id(), raw.payload()) {
            Ok(Msg::HEARTBEAT(h)) => statuses.push(h.system_status),
            Ok(Msg::STATUSTEXT(s)) => {
                let end = s.text.iter().position(|&b| b == 0).unwrap_or(s.text.len());
                texts.push(String::from_utf8_lossy(&s.text[..end]).into_owned());
            }
            _ => {}
        }
    }
}

/// One frame as the bridge sends it (integer microtesla, NMEA checksum).
fn line(seq: u32, f: &flowshadow::core::pipeline::Frame, ids: &[u32]) -> String {
    let mut body = format!("FSF,{seq},{}", seq * 10_000);
    for (id, s) in ids.iter().zip(&f.samples) {
        match s {
            Some(b) => body.push_str(&format!(
                ",{id}:{}:{}:{}",
                (b[0] * 1000.0).round() as i64,
                (b[1] * 1000.0).round() as i64,
                (b[2] * 1000.0).round() as i64
            )),
            None => body.push_str(&format!(",{id}:-")),
        }
    }
    let x = body.bytes().fold(0u8, |a, b| a ^ b);
    format!("${body}*{x:02X}\r\n")
}

/// A pseudo-terminal whose slave is reachable at `link` (re-pointed each
/// time), fed with the simulated array's frames at 100 Hz until `stop`.
fn plug(
    link: &std::path::Path,
    sim: ArraySim,
    ids: Vec<u32>,
    stop: CancellationToken,
) -> tokio::task::JoinHandle<ArraySim> {
    use tokio_serial::SerialPort;
    let (mut master, slave) = tokio_serial::SerialStream::pair().expect("a pty pair");
    let name = slave.name().expect("the slave's path");
    let _ = std::fs::remove_file(link);
    std::os::unix::fs::symlink(&name, link).unwrap();
    drop(slave);
    tokio::spawn(async move {
        let mut sim = sim;
        let flows = [Flow {
            heading_rad: 0.0,
            speed_mps: 5.0,
        }];
        let mut seq = 0u32;
        while !stop.is_cancelled() {
            seq += 1;
            let f = sim.step(&flows);
            if master.write_all(line(seq, &f, &ids).as_bytes()).await.is_err() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        // Dropping the master closes the terminal: the service reads EIO.
        drop(master);
        sim
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_serial_bridge_unplugged_and_back() {
    // The serial reader once ended on EOF with a log line only: never
    // reopened, no STATUSTEXT, and the HEARTBEAT stayed MAV_STATE_ACTIVE.
    let dir = tempfile::tempdir().unwrap();
    let mut config = Config::default_config();
    let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 3);
    let cal = dir.path().join("cal.toml");
    std::fs::write(&cal, toml::to_string(&sim.calibrate(300)).unwrap()).unwrap();
    let ids: Vec<u32> = (0..config.geometry.len())
        .map(|i| config.geometry.id(i))
        .collect();
    let port = dir.path().join("array");
    let stop = CancellationToken::new();
    let feeder = plug(&port, sim, ids.clone(), stop.clone());

    let sd = CancellationToken::new();
    let mut v = vehicle::spawn("127.0.0.1:0", VehicleConfig::default(), sd.clone())
        .await
        .unwrap();
    config.file.link.connect = format!("udpout:{}", v.addr);
    config.file.source.kind = SourceKind::Serial;
    config.file.sensor.serial.port = port.display().to_string();
    config.file.service.calibration = Some(cal.display().to_string());
    let running = service::spawn(&config, Clock::start(), sd.clone(), None).unwrap();
    let snap = running.snapshot.clone();
    let (mut statuses, mut texts) = (vec![], vec![]);

    tokio::time::sleep(Duration::from_secs(3)).await;
    let before = snap.borrow().array_frames;
    assert!(before > 150, "{before} frames in 3 s");
    assert!(!snap.borrow().array_down);
    drain(&mut v, &mut statuses, &mut texts);
    assert_eq!(
        statuses.last(),
        Some(&dialect::MavState::MAV_STATE_ACTIVE),
        "{statuses:?}"
    );

    // Unplugged for 3 s.
    stop.cancel();
    let sim = feeder.await.unwrap();
    tokio::time::sleep(Duration::from_secs(3)).await;
    drain(&mut v, &mut statuses, &mut texts);
    assert!(snap.borrow().array_down, "not down: {texts:?}");
    assert_eq!(
        statuses.last(),
        Some(&dialect::MavState::MAV_STATE_CRITICAL),
        "{statuses:?}"
    );
    assert!(texts.iter().any(|t| t.contains("lost, reopening")), "{texts:?}");
    assert!(texts.iter().any(|t| t.contains("no array frames")), "{texts:?}");

    // Plugged back (a new terminal at the same path): reopened, frames
    // again, the heartbeat ACTIVE again, said once.
    let stop2 = CancellationToken::new();
    let feeder2 = plug(&port, sim, ids, stop2.clone());
    let t0 = tokio::time::Instant::now();
    while snap.borrow().array_down && t0.elapsed() < Duration::from_secs(10) {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let back_after = t0.elapsed().as_secs_f64();
    assert!(!snap.borrow().array_down, "not back within 10 s");
    tokio::time::sleep(Duration::from_secs(2)).await;
    let after = snap.borrow().array_frames;
    drain(&mut v, &mut statuses, &mut texts);
    eprintln!("serial bridge: back {back_after:.2} s after it was plugged in; {before} frames before, {after} in all; {texts:?}");
    assert!(after > before + 150, "{after} frames after, {before} before");
    assert_eq!(
        statuses.last(),
        Some(&dialect::MavState::MAV_STATE_ACTIVE),
        "{statuses:?}"
    );
    assert_eq!(
        texts.iter().filter(|t| t.contains("array frames back")).count(),
        1,
        "{texts:?}"
    );
    assert_eq!(
        texts.iter().filter(|t| t.contains("lost, reopening")).count(),
        1,
        "{texts:?}"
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
