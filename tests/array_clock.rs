//! Issue 19, item 1: one clock for the array and the telemetry.
//! `run --record-array` stamps the raw frames in UNIX us, as the tlog;
//! `replay --tlog --array` plays them by those stamps.

use flowshadow::core::pipeline::Frame;
use flowshadow::io::config::Config;
use flowshadow::io::recording::{ArrayReader, ArrayWriter, StampClock};
use flowshadow::link::{LinkError, MemTransport};
use flowshadow::replay::{self, ReplayError, ReplayOptions};
use flowshadow::service::{self, recorder, CancellationToken, Clock, Recorders};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ardupilot-copter-wind5-from270.tlog")
}

/// Every frame of the recording at `path`, and its stated clock.
fn read_recording(path: &Path, config: &Config) -> (Vec<Frame>, StampClock) {
    let f = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let mut r = ArrayReader::new(f, &path.display().to_string(), &config.geometry, false).unwrap();
    let mut out = vec![];
    let mut frame = Frame::new(config.geometry.len());
    while r.next_frame(&mut frame).unwrap() {
        out.push(frame.clone());
    }
    (out, r.clock())
}

#[test]
fn the_service_records_every_frame_in_unix_time() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec.csv");
    let config = Config::default_config();
    let produced: Arc<Mutex<Vec<Frame>>> = Arc::default();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let before = service::link_task::unix_us();
    let snapshot = rt.block_on(async {
        let shutdown = CancellationToken::new();
        let clock = Clock::start();
        let tap =
            recorder::ArrayRecorder::create(&rec, &config.geometry, recorder::unix_offset_us(&clock), "test")
                .unwrap();
        let record = Recorders {
            tlog: None,
            array: Some(Box::new(tap)),
        };
        // No autopilot: the link is an in-memory pair nobody plays into.
        let (svc, _peer) = MemTransport::pair(64);
        let mut once = Some(svc);
        let connect = move || {
            let t = once.take();
            async move { t.ok_or(LinkError::Closed) }
        };
        let (cfg, seen) = (config.clone(), produced.clone());
        let running =
            service::spawn_with_source(&config, clock, shutdown.clone(), record, connect, move |s| {
                // The sim source, through a tap of ours that keeps each frame
                // the engine's channel accepted.
                let (src, cal) = service::source::SimSource::new(&cfg, clock, s.vehicle).unwrap();
                let (tx, mut rx) = tokio::sync::mpsc::channel::<Frame>(16);
                s.tasks.push(tokio::spawn(service::source::Source::run(
                    src,
                    tx,
                    s.events,
                    s.shutdown.clone(),
                )));
                let to_engine = s.frames;
                s.tasks.push(tokio::spawn(async move {
                    while let Some(f) = rx.recv().await {
                        if to_engine.send(f.clone()).await.is_err() {
                            return;
                        }
                        seen.lock().unwrap().push(f);
                    }
                }));
                Ok(Some(cal))
            })
            .unwrap();
        tokio::time::sleep(std::time::Duration::from_millis(1300)).await;
        let snapshot = running.snapshot.clone();
        shutdown.cancel();
        running.join().await;
        let n = snapshot.borrow().array_frames;
        n
    });
    let after = service::link_task::unix_us();
    let text = std::fs::read_to_string(&rec).unwrap();
    let lines: Vec<&str> = text.lines().take(2).collect();
    assert!(lines[0].starts_with("time_us,b1x,b1y,b1z,"), "{}", lines[0]);
    assert_eq!(lines[1], "# clock: unix_us");
    let (rows, clock) = read_recording(&rec, &config);
    assert_eq!(clock, StampClock::Unix);
    let produced = produced.lock().unwrap();
    // 1.3 s at 100 Hz, every one of them written, in order, as made.
    assert!(produced.len() >= 100, "{} frames", produced.len());
    assert!(snapshot >= 100 && snapshot <= produced.len() as u64, "{snapshot}");
    assert_eq!(rows.len(), produced.len(), "rows written vs frames produced");
    let offset = rows[0].time_us - produced[0].time_us;
    for (r, p) in rows.iter().zip(produced.iter()) {
        assert_eq!(r.time_us - p.time_us, offset, "one offset for every frame");
        assert!(
            r.time_us >= before && r.time_us <= after,
            "{} not in {before}..{after}",
            r.time_us
        );
        for (a, b) in r.samples.iter().zip(&p.samples) {
            let (a, b) = (a.unwrap(), b.unwrap());
            for k in 0..2 {
                assert!((a[k] - b[k]).abs() <= 5e-5, "{a:?} vs {b:?}");
            }
        }
    }
}

/// The default config with the calibration of the sim source's whiskers
/// in a file (a recording replays through `[service] calibration`).
fn config_with_sim_calibration(dir: &Path) -> Config {
    let mut config = Config::default_config();
    let params = flowshadow::sim::SimParams {
        rate_hz: config.file.source.rate_hz,
        ..config.file.sim.params
    };
    let mut sim = flowshadow::sim::ArraySim::new(config.geometry.clone(), params, config.file.sim.seed);
    let cal = sim.calibrate(flowshadow::sim::scenario::CALIBRATION_SAMPLES);
    let p = dir.join("calibration.toml");
    std::fs::write(&p, cal.to_toml()).unwrap();
    config.file.service.calibration = Some(p.display().to_string());
    config
}

fn replay_with(
    config: &Config,
    array: Option<&Path>,
    offset_s: Option<f64>,
    record: Option<&Path>,
) -> replay::Report {
    replay::run(ReplayOptions {
        tlog: fixture(),
        array: array.map(Path::to_path_buf),
        array_offset_s: offset_s,
        record_array: record.map(Path::to_path_buf),
        wind_ned: None,
        config: config.clone(),
    })
    .unwrap()
}

#[test]
fn a_recording_that_starts_late_plays_by_its_stamps() {
    let dir = tempfile::tempdir().unwrap();
    let config = config_with_sim_calibration(dir.path());
    // The array simulated over the flight, recorded on the log's clock.
    let full = dir.path().join("full.csv");
    let sim = replay_with(&config, None, None, Some(&full));
    let t0 = sim.flight.span().unwrap().0;
    // Its recorder started 2.2 s after the log's first record.
    let late = dir.path().join("late.csv");
    let text = std::fs::read_to_string(&full).unwrap();
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| match l.split(',').next().unwrap().parse::<u64>() {
            Ok(t) => t >= t0 + 2_200_000,
            Err(_) => true,
        })
        .collect();
    assert!(kept[1].starts_with("# clock: unix_us"), "{}", kept[1]);
    std::fs::write(&late, kept.join("\n") + "\n").unwrap();

    let aligned = replay_with(&config, Some(&late), None, None);
    let forced = replay_with(&config, Some(&late), Some(0.0), None);
    let a = aligned.alignment.unwrap();
    assert!(a.by_stamps);
    assert!(
        (a.start_s - 2.2).abs() < 0.011,
        "starts {} s into the log",
        a.start_s
    );
    assert_eq!(forced.alignment.unwrap().start_s, 0.0);
    let (s, _) = sim.scores.unwrap();
    let (al, _) = aligned.scores.unwrap();
    let (fo, _) = forced.scores.unwrap();
    eprintln!("direction error, deg (median, p90); speed error m/s (median, p90):");
    for (name, x) in [
        ("simulated live", &s),
        ("recording by stamps", &al),
        ("recording at --array-offset 0", &fo),
    ] {
        eprintln!(
            "  {name:<30} n {:4}  dir {:6.2} {:6.2}  speed {:5.2} {:5.2}",
            x.n, x.dir_median, x.dir_p90, x.speed_median, x.speed_p90
        );
    }
    // By its stamps, the recording gives what the live array gave.
    assert!((al.dir_median - s.dir_median).abs() < 1.0, "{al:?} vs {s:?}");
    assert!((al.dir_p90 - s.dir_p90).abs() < 2.0, "{al:?} vs {s:?}");
    // Played 2.2 s early, the array and the telemetry disagree.
    assert!(fo.dir_p90 > al.dir_p90 + 10.0, "{fo:?} vs {al:?}");
}

/// A recording of a few still frames at `stamps`, with `comment`.
fn small_recording(path: &Path, config: &Config, comment: Option<&str>, stamps: &[u64]) {
    let mut w = ArrayWriter::new(std::fs::File::create(path).unwrap(), &config.geometry).unwrap();
    if let Some(c) = comment {
        w.comment(c).unwrap();
    }
    let mut f = Frame::new(config.geometry.len());
    for &t in stamps {
        f.time_us = t;
        for s in f.samples.iter_mut() {
            *s = Some([0.1, 0.2, 10.0]);
        }
        w.write(&f).unwrap();
    }
    w.flush().unwrap();
}

#[test]
fn recordings_off_the_log_clock_are_refused_saying_why() {
    let dir = tempfile::tempdir().unwrap();
    let config = Config::default_config();
    let flight = replay::load(&fixture()).unwrap();
    let (t0, t1) = flight.span().unwrap();
    let rec = dir.path().join("rec.csv");
    let g = &config.geometry;
    let secs = |t: u64| format!("{:.3} s", t as f64 / 1e6);

    // On the log's clock, but an hour after the flight.
    let late: Vec<u64> = (0..5).map(|i| t1 + 3_600_000_000 + i * 10_000).collect();
    small_recording(&rec, &config, Some("clock: unix_us"), &late);
    let e = replay::align_array(&flight, &rec, g, None).unwrap_err();
    assert!(matches!(e, ReplayError::ArrayOutside { .. }), "{e}");
    let m = e.to_string();
    for want in [
        secs(late[0]),
        secs(late[4]),
        secs(t0),
        secs(t1),
        "--record-array".into(),
    ] {
        assert!(m.contains(&want), "{want:?} not in: {m}");
    }
    // Stated by an offset: the same stamps, less an hour, are in the log.
    let stated = format!("clock_offset_us: {}", -3_600_000_000i64 - 10_000_000);
    small_recording(&rec, &config, Some(&stated), &late);
    let a = replay::align_array(&flight, &rec, g, None).unwrap();
    let want = (t1 - 10_000_000 - t0) as f64 / 1e6;
    assert!((a.start_s - want).abs() < 1e-6, "{} vs {want}", a.start_s);

    // An older version's recording: no clock stated, stamps from 0.
    let old: Vec<u64> = (0..5).map(|i| i * 10_000).collect();
    small_recording(&rec, &config, None, &old);
    let e = replay::align_array(&flight, &rec, g, None).unwrap_err();
    assert!(matches!(e, ReplayError::ArrayClock { .. }), "{e}");
    let m = e.to_string();
    for want in [
        "0.000 s to 0.040 s".to_string(),
        secs(t0),
        secs(t1),
        "--array-offset".into(),
        "--record-array".into(),
        "--record-tlog".into(),
    ] {
        assert!(m.contains(&want), "{want:?} not in: {m}");
    }
    // ... which --array-offset places.
    let a = replay::align_array(&flight, &rec, g, Some(0.0)).unwrap();
    assert_eq!((a.shift_us, a.start_s, a.by_stamps), (0, 0.0, false));
    let a = replay::align_array(&flight, &rec, g, Some(-0.02)).unwrap();
    assert_eq!(a.shift_us, -20_000);
    // An offset past the log's end: said as such, no advice to give one.
    let e = replay::align_array(&flight, &rec, g, Some(100_000.0)).unwrap_err();
    assert!(matches!(e, ReplayError::ArrayOutside { .. }), "{e}");
    let m = e.to_string();
    assert!(m.contains("--array-offset 100000 puts it there"), "{m}");
    assert!(!m.contains("SECONDS"), "{m}");
    // No clock stated, but stamps within the log's: taken as UNIX.
    let inside: Vec<u64> = (0..5).map(|i| t0 + 5_000_000 + i * 10_000).collect();
    small_recording(&rec, &config, None, &inside);
    let a = replay::align_array(&flight, &rec, g, None).unwrap();
    assert!((a.start_s - 5.0).abs() < 1e-9, "{}", a.start_s);

    // And so says the command line.
    small_recording(&rec, &config, None, &old);
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_flowshadow"))
        .args([
            "replay",
            "--tlog",
            fixture().to_str().unwrap(),
            "--array",
            rec.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("not on the log's clock") && err.contains("--array-offset"),
        "{err}"
    );
}

#[test]
fn a_recording_started_after_the_log_clock_stepped_back_moves_with_it() {
    // The recorder's clock stepped back 2 min, 100 s into the flight; the
    // log is replayed as continuous (shifted on by about 2 min from there).
    use flowshadow::io::tlog::{TlogReader, TlogWriter};
    let dir = tempfile::tempdir().unwrap();
    let stepped = dir.path().join("stepped.tlog");
    let mut r = TlogReader::open(&fixture()).unwrap();
    let mut w = TlogWriter::new(std::fs::File::create(&stepped).unwrap());
    let mut start = None;
    while let Some(mut rec) = r.next_record().unwrap() {
        let s = *start.get_or_insert(rec.time_us);
        if rec.time_us >= s + 100_000_000 {
            rec.time_us -= 120_000_000;
        }
        w.write_record(&rec).unwrap();
    }
    w.flush().unwrap();
    drop(w);
    let flight = replay::load(&stepped).unwrap();
    assert_eq!(flight.stretches.len(), 2, "{:?}", flight.stretches);
    let t0 = flight.span().unwrap().0;
    let config = Config::default_config();
    let rec = dir.path().join("rec.csv");
    let start_s = |from_raw: u64| {
        let stamps: Vec<u64> = (0..5).map(|i| from_raw + i * 10_000).collect();
        small_recording(&rec, &config, Some("clock: unix_us"), &stamps);
        replay::align_array(&flight, &rec, &config.geometry, None)
            .unwrap()
            .start_s
    };
    // Started before the step: as stamped.
    assert!((start_s(t0 + 5_000_000) - 5.0).abs() < 1e-9);
    // Started 10 s after the step (its stamps then 10 s before the log's
    // first): 110 s into the log, give or take the gap at the step.
    let after = start_s(t0 + 110_000_000 - 120_000_000);
    assert!((after - 110.0).abs() < 1.0, "{after}");
}
