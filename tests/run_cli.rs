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
        .args(["run", "--config", cfg_ok.to_str().unwrap(), "--connect", "bogus:xx"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && t.elapsed() < Duration::from_secs(2), "{err}");
    assert!(err.contains("udpin:HOST:PORT") && err.contains("serial:PATH:BAUD"), "{err}");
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
