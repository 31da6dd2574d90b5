//! `flowshadow replay` on the recorded SITL flights, the stand-in autopilot,
//! `run --record-tlog`, and the `sitl/` scripts without a SITL.

mod common;

use flowshadow::io::tlog::TlogReader;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_flowshadow"))
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

const ARDU: &str = "ardupilot-copter-wind5-from270.tlog";
const PX4: &str = "px4-sih-quadx-onboard.tlog";

/// Run replay; its stdout and our score row: (n, dir median, dir p90, speed median, speed p90).
fn replay(args: &[&str]) -> (String, [f64; 5]) {
    let o = bin().arg("replay").args(args).output().unwrap();
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{out}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let row = out
        .lines()
        .find(|l| l.starts_with("  flowshadow "))
        .unwrap_or_else(|| panic!("{out}"));
    let v: Vec<f64> = row
        .split_whitespace()
        .skip(1)
        .take(5)
        .map(|x| x.parse().unwrap())
        .collect();
    (out, [v[0], v[1], v[2], v[3], v[4]])
}

#[test]
fn ardupilot_fixture_within_10_deg_and_1_mps_of_sim_wind() {
    let dir = tempfile::tempdir().unwrap();
    let est = dir.path().join("est.csv");
    let out = dir.path().join("out.tlog");
    let (text, s) = replay(&[
        "--tlog",
        fixture(ARDU).to_str().unwrap(),
        "--sim",
        "--estimates",
        est.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--plot",
        dir.path().to_str().unwrap(),
    ]);
    assert!(
        text.contains("truth: 5.00 m/s from 270.0 deg (SIM_WIND_SPD/DIR in the log)"),
        "{text}"
    );
    assert!(s[0] > 700.0, "{text}");
    assert!(s[1] < 10.0 && s[3] < 1.0, "{text}");
    // ArduPilot's own estimate is scored beside ours, against the same truth
    // read from the log: its WIND ("from") and SIM_WIND_DIR ("from") agree.
    let ardu = text
        .lines()
        .find(|l| l.starts_with("  ArduPilot WIND"))
        .unwrap_or_else(|| panic!("{text}"));
    let v: Vec<f64> = ardu
        .split_whitespace()
        .skip(2)
        .take(5)
        .map(|x| x.parse().unwrap())
        .collect();
    assert!(v[1] < 10.0 && v[3] < 1.0, "{ardu}");
    assert!(text.contains("x real time"), "{text}");
    // The estimates CSV.
    let csv = std::fs::read_to_string(&est).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some("time_us,method,wind_n_mps,wind_e_mps,speed_mps,from_deg,accuracy_mps")
    );
    let rows: Vec<&str> = lines.collect();
    assert!(rows.len() > 900, "{}", rows.len());
    // Blind (Method 2) until the EKF says its velocity is valid (EKF3 is
    // using GPS 40 s after boot; before, ArduPilot's GLOBAL_POSITION_INT
    // carries a zero-filled velocity), the triangle from then on.
    let method = |r: &&str| r.split(',').nth(1).map(str::to_string);
    let first = rows
        .iter()
        .position(|r| method(r).as_deref() == Some("triangle"))
        .unwrap();
    assert!(
        rows[20..first]
            .iter()
            .all(|r| method(r).as_deref() == Some("method2")),
        "{first}"
    );
    assert!(first < 250, "{first}");
    assert!(rows[first..]
        .iter()
        .all(|r| method(r).as_deref() == Some("triangle")));
    // The copy of the log holds every record plus ours, in time order.
    let mut r = TlogReader::open(&out).unwrap();
    let (mut ours, mut last) = (0u64, 0u64);
    while let Some(rec) = r.next_record().unwrap() {
        assert!(rec.time_us >= last);
        last = rec.time_us;
        if rec.header.component_id == 191 && rec.name == Some("WIND_COV") {
            ours += 1;
        }
    }
    assert_eq!(ours as usize, rows.len());
    assert_eq!(r.stats().records, 32762 + ours);
    for f in ["wind_direction.svg", "wind_speed.svg"] {
        assert!(std::fs::read_to_string(dir.path().join(f))
            .unwrap()
            .contains("</svg>"));
    }
    // pymavlink reads the copy back.
    let py = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/read_tlog.py");
    let o = Command::new(common::python())
        .arg(py)
        .arg(&out)
        .arg(ours.to_string())
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn px4_fixture_with_a_given_wind() {
    let (text, s) = replay(&[
        "--tlog",
        fixture(PX4).to_str().unwrap(),
        "--sim",
        "--wind-ned",
        "3,-4",
    ]);
    assert!(text.contains("(--wind-ned)"), "{text}");
    assert!(s[1] < 10.0 && s[3] < 1.0, "{text}");
    // PX4's own WIND_COV is there, and not scored against a wind it never had.
    assert!(text.contains("PX4 WIND_COV (320 messages) not scored"), "{text}");
}

#[test]
fn corrupted_copies_replay_without_a_panic_and_count_what_they_skip() {
    let bytes = std::fs::read(fixture(PX4)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut rng = flowshadow::sim::rng::Rng::new(3);
    let mut flipped = bytes.clone();
    for _ in 0..200 {
        let i = (rng.next_u64() as usize) % flipped.len();
        flipped[i] ^= 0xA5;
    }
    // Bit 24 of the timestamp of the 5th vehicle record: a record 16 s early.
    let mut early = bytes.clone();
    let mut r = TlogReader::new(&bytes[..]);
    let mut k = 0;
    while let Some(rec) = r.next_record().unwrap() {
        if rec.header.system_id == 1 {
            k += 1;
            if k == 5 {
                early[rec.offset as usize + 4] ^= 0x01;
                break;
            }
        }
    }
    let cases = [
        ("flipped.tlog", flipped),
        ("truncated.tlog", bytes[..bytes.len() - 1000].to_vec()),
        ("early.tlog", early),
    ];
    for (name, data) in cases {
        let p = dir.path().join(name);
        std::fs::write(&p, data).unwrap();
        let o = bin()
            .args(["replay", "--tlog", p.to_str().unwrap(), "--wind-ned", "0,5"])
            .output()
            .unwrap();
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success(),
            "{name}: {out}\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
        if name != "early.tlog" {
            assert!(out.contains("skipped:"), "{name}: {out}");
        }
        assert!(!String::from_utf8_lossy(&o.stderr).contains("panicked"));
    }
    // Not a tlog at all: a clear error, not a panic.
    let p = dir.path().join("junk.tlog");
    std::fs::write(&p, b"hello, this is not a tlog").unwrap();
    let o = bin()
        .args(["replay", "--tlog", p.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("no autopilot HEARTBEAT") && !err.contains("panicked"),
        "{err}"
    );
}

/// Median wind (N, E) of the WIND_COVs from component 191 in a tlog, after `skip_s`.
fn median_wind(path: &Path, skip_s: f64) -> (f64, f64, usize) {
    let mut r = TlogReader::open(path).unwrap();
    let (mut n, mut e) = (vec![], vec![]);
    let mut t0 = None;
    while let Some(rec) = r.next_record().unwrap() {
        if let Some(flowshadow::link::Msg::WIND_COV(w)) = &rec.message {
            let t = *t0.get_or_insert(rec.time_us);
            if rec.header.component_id == 191
                && (rec.time_us - t) as f64 / 1e6 >= skip_s
                && w.wind_x.is_finite()
            {
                n.push(w.wind_x as f64);
                e.push(w.wind_y as f64);
            }
        }
    }
    n.sort_by(f64::total_cmp);
    e.sort_by(f64::total_cmp);
    (n[n.len() / 2], e[e.len() / 2], n.len())
}

#[test]
fn served_live_into_run_matches_offline_replay() {
    let dir = tempfile::tempdir().unwrap();
    // Offline.
    let off = dir.path().join("offline.tlog");
    replay(&[
        "--tlog",
        fixture(PX4).to_str().unwrap(),
        "--wind-ned",
        "3,-4",
        "--out",
        off.to_str().unwrap(),
    ]);
    // Live: the stand-in autopilot at 4x the recorded pace, `run` against it.
    let mut serve = bin()
        .args([
            "replay",
            "--tlog",
            fixture(PX4).to_str().unwrap(),
            "--serve",
            "udpin:127.0.0.1:0",
            "--rate",
            "4",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(serve.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let port = line.trim().rsplit(':').next().unwrap().to_string();
    assert!(line.contains("on udp 127.0.0.1:"), "{line}");
    let rec = dir.path().join("live.tlog");
    let arr = dir.path().join("live.csv");
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sim.toml");
    let mut run = bin()
        .args([
            "run",
            "--config",
            cfg.to_str().unwrap(),
            "--connect",
            &format!("udpout:127.0.0.1:{port}"),
        ])
        .args(["--sim-wind-ned", "3,-4", "--record-tlog", rec.to_str().unwrap()])
        .args(["--record-array", arr.to_str().unwrap()])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while serve.try_wait().unwrap().is_none() && t0.elapsed() < Duration::from_secs(40) {
        std::thread::sleep(Duration::from_millis(200));
    }
    let _ = serve.kill();
    // SIGTERM: `run` flushes its recording and stops.
    unsafe_sigterm(run.id());
    let status = run.wait().unwrap();
    assert!(status.success(), "{status:?}");
    let a = median_wind(&off, 15.0);
    let b = median_wind(&rec, 15.0 / 4.0);
    assert!(b.2 > 30, "only {} WIND_COV recorded live", b.2);
    assert!((a.0 - b.0).hypot(a.1 - b.1) < 0.7, "offline {a:?} vs live {b:?}");
    assert!((a.0 - 3.0).hypot(a.1 + 4.0) < 1.0, "offline {a:?}");
    // `--record-array` beside it: the raw frames on the tlog's clock.
    let text = std::fs::read_to_string(&arr).unwrap();
    assert_eq!(text.lines().nth(1), Some("# clock: unix_us"), "{arr:?}");
    let stamps: Vec<u64> = text
        .lines()
        .filter_map(|l| l.split(',').next()?.parse().ok())
        .collect();
    let mut log = TlogReader::open(&rec).unwrap();
    let (mut first, mut last) = (u64::MAX, 0);
    while let Some(r) = log.next_record().unwrap() {
        (first, last) = (first.min(r.time_us), last.max(r.time_us));
    }
    assert!(stamps.len() > 500, "{} frames", stamps.len());
    let (s0, s1) = (stamps[0], stamps[stamps.len() - 1]);
    // On one clock: the array starts with the service, the tlog with its
    // first message in or out (our first HEARTBEAT: up to a second later,
    // more on a busy machine); another clock would be years off.
    assert!(
        s0 + 2_000_000 >= first && s0 < first + 2_000_000,
        "array from {s0}, tlog from {first}"
    );
    assert!(
        s1 <= last + 1_000_000 && s1 + 2_000_000 > last,
        "array to {s1}, tlog to {last}"
    );
}

fn unsafe_sigterm(pid: u32) {
    let _ = Command::new("kill").args(["-TERM", &pid.to_string()]).status();
}

#[test]
fn sitl_scripts_say_how_to_point_at_a_build() {
    // Without a SITL the scripts' `find` exits 3 and names the variables;
    // the SITL tests then pass as skipped (tests/sitl.rs).
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for (script, args) in [("ardupilot.sh", vec!["find", "copter"]), ("px4.sh", vec!["find"])] {
        let o = Command::new("bash")
            .arg(root.join("sitl").join(script))
            .args(&args)
            .env_remove("FLOWSHADOW_SITL_DIR")
            .env_remove("PX4_DIR")
            .env_remove("ARDUPILOT_DIR")
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(3), "{script}: {err}");
        assert!(err.contains("FLOWSHADOW_SITL_DIR"), "{script}: {err}");
        // A folder without the binaries is named.
        let o = Command::new("bash")
            .arg(root.join("sitl").join(script))
            .args(&args)
            .env("FLOWSHADOW_SITL_DIR", "/nonexistent-sitl")
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(3), "{script}: {err}");
        assert!(err.contains("missing /nonexistent-sitl/"), "{script}: {err}");
    }
}

/// The share of the estimates in an estimates CSV (after the first
/// triangle) that are blind, and how many there are in all.
fn blind_share(csv: &Path) -> (f64, usize) {
    let text = std::fs::read_to_string(csv).unwrap();
    let methods: Vec<String> = text
        .lines()
        .skip(1)
        .filter_map(|r| r.split(',').nth(1).map(str::to_string))
        .collect();
    let first = methods
        .iter()
        .position(|m| m == "triangle")
        .unwrap_or(methods.len());
    let after = &methods[first..];
    let blind = after.iter().filter(|m| m.as_str() != "triangle").count();
    (blind as f64 / after.len().max(1) as f64, methods.len())
}

#[test]
fn telemetry_in_bursts_is_bridged_in_replay() {
    // The recorded ArduCopter flight as a radio link delivers it: every
    // 2 s the link holds for 1.1 s, then delivers what it held in one
    // burst. Replayed, half the estimates once went blind (the telemetry
    // was stale in every gap) and the wind with them.
    let dir = tempfile::tempdir().unwrap();
    let bursty = dir.path().join("bursty.tlog");
    let mut r = TlogReader::open(&fixture(ARDU)).unwrap();
    let mut w = flowshadow::io::tlog::TlogWriter::new(std::fs::File::create(&bursty).unwrap());
    let (mut t0, mut held) = (None, 0u64);
    while let Some(mut rec) = r.next_record().unwrap() {
        let start = *t0.get_or_insert(rec.time_us);
        let t = rec.time_us - start;
        if t % 2_000_000 >= 900_000 {
            held += 1;
            rec.time_us = start + (t / 2_000_000 + 1) * 2_000_000 + held * 20;
        } else {
            held = 0;
        }
        w.write_record(&rec).unwrap();
    }
    w.flush().unwrap();
    drop(w);
    let run = |log: &Path, name: &str| {
        let est = dir.path().join(name);
        let (text, s) = replay(&[
            "--tlog",
            log.to_str().unwrap(),
            "--sim",
            "--estimates",
            est.to_str().unwrap(),
        ]);
        let (blind, n) = blind_share(&est);
        eprintln!(
            "{name}: {n} estimates, {:.0} % blind after the first triangle; {}",
            100.0 * blind,
            text.lines()
                .find(|l| l.starts_with("  flowshadow "))
                .unwrap_or("")
        );
        (s, blind)
    };
    let (steady, steady_blind) = run(&fixture(ARDU), "steady.csv");
    let (b, b_blind) = run(&bursty, "bursty.csv");
    assert!(steady_blind < 0.01, "{steady_blind}");
    assert!(b_blind < 0.15, "{:.0} % blind in bursts", 100.0 * b_blind);
    assert!(b[0] > 0.8 * steady[0], "{} WIND_COVs against {}", b[0], steady[0]);
    assert!(
        b[1] < steady[1] + 3.0 && b[2] < 10.0,
        "heading median {} p90 {} deg",
        b[1],
        b[2]
    );
    assert!(b[3] < 0.5, "speed median {} m/s", b[3]);
}
