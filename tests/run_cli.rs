//! `flowshadow run` as a process: it starts, and stops cleanly within 1 s of
//! SIGINT or SIGTERM.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn stop_within_a_second(signal: &str) {
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sim.toml");
    // Nobody listens there: the service runs all the same (sending into the void).
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = sock.local_addr().unwrap().port();
    let mut child = Command::new(env!("CARGO_BIN_EXE_flowshadow"))
        .args([
            "run",
            "--config",
            cfg.to_str().unwrap(),
            "--connect",
            &format!("udpout:127.0.0.1:{port}"),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(2));
    assert!(child.try_wait().unwrap().is_none(), "run exited early");
    Command::new("kill")
        .args([signal, &child.id().to_string()])
        .status()
        .unwrap();
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t.elapsed() < Duration::from_secs(3),
            "still running 3 s after {signal}"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    let took = t.elapsed();
    assert!(status.success(), "{status:?}");
    assert!(took < Duration::from_secs(1), "{signal}: stopped after {took:?}");
}

#[test]
fn stops_on_sigint_within_one_second() {
    stop_within_a_second("-INT");
}

#[test]
fn stops_on_sigterm_within_one_second() {
    stop_within_a_second("-TERM");
}

#[test]
fn bad_configs_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "[service]\nwind_cov_hz = 0\n").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_flowshadow"))
        .args(["run", "--config", cfg.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("[service] wind_cov_hz must be in 0.1..=50"), "{err}");
    std::fs::write(&cfg, "[source]\nkind = \"replay\"\n").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_flowshadow"))
        .args(["run", "--config", cfg.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("[source] path (the recording) is needed"), "{err}");
    // A missing file: the OS error said once.
    let o = Command::new(env!("CARGO_BIN_EXE_flowshadow"))
        .args(["run", "--config", "/nonexistent.toml"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert_eq!(err.matches("No such file").count(), 1, "{err}");
    // A malformed connection string: at once, with the accepted forms
    // (it once retried for ever, "Protocol unsupported").
    let cfg_ok = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sim.toml");
    let t = Instant::now();
    let o = Command::new(env!("CARGO_BIN_EXE_flowshadow"))
        .args([
            "run",
            "--config",
            cfg_ok.to_str().unwrap(),
            "--connect",
            "bogus:xx",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && t.elapsed() < Duration::from_secs(2),
        "{err}"
    );
    assert!(
        err.contains("udpin:HOST:PORT") && err.contains("serial:PATH:BAUD"),
        "{err}"
    );
    assert!(!err.contains("backtrace"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn a_task_that_ends_stops_the_service_with_an_error() {
    // The array source is a recording of 0.5 s: when it ends the service
    // must not stay up sending nothing; it exits non-zero, naming the
    // task, so systemd (Restart=on-failure) restarts it.
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let sample = std::fs::read_to_string(root.join("samples/paper-model/array.csv")).unwrap();
    let short: Vec<&str> = sample.lines().take(52).collect();
    let rec = dir.path().join("short.csv");
    std::fs::write(&rec, short.join("\n") + "\n").unwrap();
    let cfg = dir.path().join("replay.toml");
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    std::fs::write(
        &cfg,
        format!(
            "[link]\nconnect = \"udpout:127.0.0.1:{}\"\n[source]\nkind = \"replay\"\npath = {:?}\n[service]\ncalibration = {:?}\n",
            sock.local_addr().unwrap().port(),
            rec.to_str().unwrap(),
            root.join("samples/paper-model/calibration.toml").to_str().unwrap()
        ),
    )
    .unwrap();
    let t = Instant::now();
    let o = Command::new(env!("CARGO_BIN_EXE_flowshadow"))
        .args(["run", "--config", cfg.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "exited 0 after its source ended: {err}");
    assert!(err.contains("ended before shutdown"), "{err}");
    assert!(t.elapsed() < Duration::from_secs(10), "{:?}", t.elapsed());
    assert!(!err.contains("panicked"), "{err}");
}

/// kill -9 loses less than a second, and what is left parses: `record`
/// syncs every 0.5 s, `run --record-tlog` flushes every 0.5 s.
#[test]
fn kill_9_loses_under_a_second_and_the_rest_parses() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let cfg = root.join("config/sim.toml");
    let dir = tempfile::tempdir().unwrap();
    let kill9 = |child: &mut std::process::Child| {
        Command::new("kill")
            .args(["-KILL", &child.id().to_string()])
            .status()
            .unwrap();
        let _ = child.wait();
    };
    // record: the simulated array at 100 Hz.
    let rec = dir.path().join("rec.csv");
    let t0 = Instant::now();
    let mut child = Command::new(env!("CARGO_BIN_EXE_flowshadow"))
        .args([
            "record",
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            rec.to_str().unwrap(),
        ])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(2600));
    let killed_at = t0.elapsed().as_secs_f64();
    kill9(&mut child);
    let config = flowshadow::io::config::Config::load(&cfg).unwrap();
    let file = std::io::BufReader::new(std::fs::File::open(&rec).unwrap());
    let mut r =
        flowshadow::io::recording::ArrayReader::new(file, "rec.csv", &config.geometry, false).unwrap();
    let mut f = flowshadow::core::pipeline::Frame::new(config.geometry.len());
    let mut last_us = 0;
    let mut n = 0;
    while r.next_frame(&mut f).unwrap() {
        last_us = f.time_us;
        n += 1;
    }
    let lost = killed_at - last_us as f64 / 1e6;
    eprintln!("record: {n} frames kept, {lost:.2} s lost to kill -9");
    assert!(n > 100 && lost < 1.0, "{n} frames, {lost:.2} s lost");

    // run --record-tlog, sending into a UDP socket that answers nothing.
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let tlog = dir.path().join("run.tlog");
    let mut child = Command::new(env!("CARGO_BIN_EXE_flowshadow"))
        .args([
            "run",
            "--config",
            cfg.to_str().unwrap(),
            "--connect",
            &format!("udpout:{}", sock.local_addr().unwrap()),
            "--record-tlog",
            tlog.to_str().unwrap(),
        ])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Our heartbeats arrive at 1 Hz; kill just before the fourth is due,
    // 0.3 s after the third was recorded... and sent.
    sock.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let mut buf = [0u8; 512];
    for _ in 0..3 {
        sock.recv(&mut buf).unwrap();
    }
    let sent_at = std::time::SystemTime::now();
    std::thread::sleep(Duration::from_millis(700));
    kill9(&mut child);
    let mut r = flowshadow::io::tlog::TlogReader::open(&tlog).unwrap();
    let mut last = 0u64;
    let mut n = 0;
    while let Some(rec) = r.next_record().unwrap() {
        last = rec.time_us;
        n += 1;
    }
    let sent_us = sent_at.duration_since(std::time::UNIX_EPOCH).unwrap().as_micros() as u64;
    let lost = sent_us.saturating_sub(last) as f64 / 1e6;
    eprintln!(
        "run --record-tlog: {n} records kept; the last heartbeat sent before kill -9 is in it: {}",
        lost < 0.1
    );
    assert!(n >= 3, "{n} records");
    assert!(
        lost < 0.1,
        "the third heartbeat, sent {lost:.2} s before the last record kept, is missing"
    );
    assert!(
        r.stats().is_clean() || r.stats().problems().iter().all(|p| p.contains("trailing")),
        "{:?}",
        r.stats().problems()
    );
}
