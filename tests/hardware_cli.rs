//! `record`, `calibrate` and `probe` as a user runs them, without hardware.

use std::path::Path;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_flowshadow"))
}

fn sim_config() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sim.toml")
}

/// `flowshadow CMD --config config/sim.toml --out OUT --seconds S EXTRA...`.
fn on_sim(cmd: &str, out: &Path, seconds: &str, extra: &[&str]) -> std::process::Output {
    bin()
        .args([
            cmd,
            "--config",
            sim_config().to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--seconds",
            seconds,
        ])
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn record_writes_a_recording_estimate_reads() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rec.csv");
    let o = on_sim("record", &out, "1.5", &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let text = std::fs::read_to_string(&out).unwrap();
    let rows = text.lines().filter(|l| !l.starts_with('#')).count() - 1;
    assert!((120..=160).contains(&rows), "{rows} frames in 1.5 s at 100 Hz");
    assert!(err.contains(&format!("recorded {rows} frames")), "{err}");
    // The simulated array's calibration, from `calibrate`, reads it back.
    let cal = dir.path().join("cal.toml");
    let o = on_sim("calibrate", &cal, "3", &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = bin()
        .args([
            "estimate",
            "--array",
            out.to_str().unwrap(),
            "--calibration",
            cal.to_str().unwrap(),
            "--method",
            "single",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // At rest, level, nose north, in a wind toward the east at 5 m/s: the
    // array feels the air toward its right, +90 deg, at about 5 m/s.
    let est = String::from_utf8(o.stdout).unwrap();
    let mut hs = vec![];
    let mut vs = vec![];
    for l in est.lines().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        hs.push(f[2].parse::<f64>().unwrap());
        vs.push(f[4].parse::<f64>().unwrap());
    }
    hs.sort_by(f64::total_cmp);
    vs.sort_by(f64::total_cmp);
    let (h, v) = (hs[hs.len() / 2], vs[vs.len() / 2]);
    assert!((h - 90.0).abs() < 10.0, "heading {h}");
    assert!((v - 5.0).abs() < 1.0, "speed {v}");
}

#[test]
fn calibrate_against_the_sim_source_reproduces_its_calibration() {
    use flowshadow::core::calibration::Calibration;
    let dir = tempfile::tempdir().unwrap();
    let cal = dir.path().join("cal.toml");
    let o = on_sim("calibrate", &cal, "10", &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("Zero: done") && err.contains("MinusY: done"),
        "{err}"
    );
    let config = flowshadow::io::config::Config::load(&sim_config()).unwrap();
    let g = &config.geometry;
    let got = Calibration::load(&cal, g).unwrap();
    // The simulator's own calibration of the same whiskers (same seed).
    let s = &config.file.sim;
    let own = flowshadow::sim::ArraySim::new(g.clone(), s.params, s.seed).calibrate(1000);
    let own = Calibration::from_file(&own, g).unwrap();
    for (x, y) in own.whiskers.iter().zip(&got.whiskers) {
        assert!((x.offset - y.offset).norm() < 0.05, "{x:?} {y:?}");
        assert!(
            (x.matrix - y.matrix).norm() / x.matrix.norm() < 0.1,
            "{x:?} {y:?}"
        );
    }
}

#[test]
fn calibrate_with_the_turntable_writes_the_heading_correction() {
    use flowshadow::core::calibration::Calibration;
    let dir = tempfile::tempdir().unwrap();
    let cal = dir.path().join("cal.toml");
    let run = |n: &str| on_sim("calibrate", &cal, "2", &["--turntable", n]);
    // Too few steps: refused before any step is asked for.
    let o = run("8");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("--turntable needs at least 16 steps"), "{err}");
    assert!(!err.contains("Zero: done"), "{err}");
    let o = run("16");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("turntable -22.5 deg: done"), "{err}");
    assert!(err.contains("heading correction RMS"), "{err}");
    let text = std::fs::read_to_string(&cal).unwrap();
    assert_eq!(text.matches("turntable = [").count(), 4, "{text}");
    let config = flowshadow::io::config::Config::load(&sim_config()).unwrap();
    let got = Calibration::load(&cal, &config.geometry).unwrap();
    let t = got.turntable.expect("a turntable correction");
    assert!(
        t.rms_deg().iter().all(|d| *d > 0.3 && *d < 10.0),
        "{:?}",
        t.rms_deg()
    );
}

/// `calibrate --zero` on the simulated array (no airflow): a new,
/// zero-only file of the simulator's true offsets; then over a bench
/// calibration whose readings have all drifted (as with a temperature
/// change), the offsets back at the truth and every directional reading
/// moved along with its zero.
#[test]
fn calibrate_zero_writes_the_offsets_new_or_over_a_calibration() {
    use flowshadow::core::calibration::{Calibration, CalibrationFile};
    let dir = tempfile::tempdir().unwrap();
    let config = flowshadow::io::config::Config::load(&sim_config()).unwrap();
    let g = &config.geometry;
    let s = &config.file.sim;
    let truth: Vec<[f64; 3]> = flowshadow::sim::ArraySim::new(g.clone(), s.params, s.seed)
        .builds()
        .iter()
        .map(|b| b.offset)
        .collect();
    // 500 frames of 0.1 mT noise (0.107 with the LSB): a mean within
    // 0.005 mT; 0.03 is 6 of those.
    let near_truth = |f: &CalibrationFile| {
        for (w, t) in f.whisker.iter().zip(&truth) {
            for a in 0..3 {
                assert!(
                    (w.zero[a] - t[a]).abs() < 0.03,
                    "whisker {}: {:?} vs {t:?}",
                    w.id,
                    w.zero
                );
            }
        }
    };
    let read = |p: &Path| {
        let text = std::fs::read_to_string(p).unwrap();
        (CalibrationFile::parse(&text, "cal").unwrap(), text)
    };

    // A new file: zero-only.
    let zero_only = dir.path().join("zero.toml");
    let o = on_sim("calibrate", &zero_only, "5", &["--zero"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("writing a zero-only file"), "{err}");
    let (f, text) = read(&zero_only);
    assert!(
        text.starts_with("# zero: flowshadow calibrate --zero, 500 frames over 5 s"),
        "{text}"
    );
    assert_eq!(f.speed_mps, 5.5);
    assert_eq!(f.whisker.iter().map(|w| w.id).collect::<Vec<_>>(), [1, 2, 3, 4]);
    assert!(
        f.whisker
            .iter()
            .all(|w| w.plus_x.is_none() && w.minus_y.is_none()),
        "{text}"
    );
    near_truth(&f);
    let e = Calibration::load(&zero_only, g).unwrap_err().to_string();
    assert!(e.contains("has only a zero reading"), "{e}");

    // An existing bench calibration, every reading of whisker i drifted
    // by shift(i).
    let cal = dir.path().join("cal.toml");
    let o = on_sim("calibrate", &cal, "3", &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (mut bench, _) = read(&cal);
    let shift = |i: usize| [0.4 + 0.2 * i as f64, -0.3 * i as f64, 0.5];
    for (i, w) in bench.whisker.iter_mut().enumerate() {
        for v in [
            Some(&mut w.zero),
            w.plus_x.as_mut(),
            w.minus_x.as_mut(),
            w.plus_y.as_mut(),
            w.minus_y.as_mut(),
        ]
        .into_iter()
        .flatten()
        {
            for (x, d) in v.iter_mut().zip(shift(i)) {
                *x += d;
            }
        }
    }
    std::fs::write(&cal, format!("# bench\n{}", bench.to_toml())).unwrap();
    let before = Calibration::load(&cal, g).unwrap();
    let o = on_sim("calibrate", &cal, "5", &["--zero"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let (after, text) = read(&cal);
    assert!(
        text.starts_with("# zero: ") && text.contains("\n# bench\n"),
        "{text}"
    );
    near_truth(&after);
    for (i, (a, b)) in after.whisker.iter().zip(&bench.whisker).enumerate() {
        // Each reading moved by the zero's delta: the differences from the
        // zero are as they were.
        let d: Vec<f64> = (0..3).map(|k| a.zero[k] - b.zero[k]).collect();
        for (x, y) in [
            (a.plus_x, b.plus_x),
            (a.minus_x, b.minus_x),
            (a.plus_y, b.plus_y),
            (a.minus_y, b.minus_y),
        ] {
            let (x, y) = (x.unwrap(), y.unwrap());
            for k in 0..3 {
                assert!(
                    (x[k] - y[k] - d[k]).abs() < 1e-9,
                    "whisker {}: {x:?} {y:?} {d:?}",
                    a.id
                );
            }
        }
        // And the move printed.
        let moved = shift(i)[0].hypot(shift(i)[1]);
        let line = err
            .lines()
            .find(|l| l.contains(&format!("whisker {}: offset moved", a.id)))
            .unwrap_or_else(|| panic!("{err}"));
        let said: f64 = line
            .split("moved ")
            .nth(1)
            .unwrap()
            .split(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!((said - moved).abs() < 0.05, "{line}: {moved}");
    }
    let got = Calibration::load(&cal, g).unwrap();
    for (x, y) in got.whiskers.iter().zip(&before.whiskers) {
        assert!(
            (x.matrix - y.matrix).norm() < 1e-9 * y.matrix.norm(),
            "{x:?} {y:?}"
        );
        match (x.z, y.z) {
            (Some(a), Some(b)) => assert!((a.gain_mt - b.gain_mt).abs() < 1e-9, "{a:?} {b:?}"),
            (a, b) => assert_eq!(a.is_some(), b.is_some()),
        }
    }
    assert!(got.whiskers.iter().any(|w| w.z.is_some()), "{got:?}");
}

#[test]
fn probe_without_a_bus_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("c.toml");
    std::fs::write(&cfg, "[sensor.i2c]\nbus = \"/dev/i2c-does-not-exist\"\n").unwrap();
    let o = bin()
        .args(["probe", "--config", cfg.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("/dev/i2c-does-not-exist"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}
