//! `flowshadow estimate` as a user runs it: the shipped sample, and bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_flowshadow"))
}

fn sample(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("samples/paper-model")
        .join(name)
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn wrap(a: f64) -> f64 {
    let r = a.rem_euclid(360.0);
    if r > 180.0 {
        r - 360.0
    } else {
        r
    }
}

struct Truth {
    t0: u64,
    t1: u64,
    phi2: Option<f64>,
}

fn truth() -> Vec<Truth> {
    std::fs::read_to_string(sample("truth.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Truth {
                t0: f[1].parse().unwrap(),
                t1: f[2].parse().unwrap(),
                phi2: f[4].parse().ok(),
            }
        })
        .collect()
}

#[test]
fn sample_recording_gives_the_known_headings() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("est.csv");
    let o = run(&[
        "estimate",
        "--array",
        sample("array.csv").to_str().unwrap(),
        "--calibration",
        sample("calibration.toml").to_str().unwrap(),
        "--phi1",
        sample("phi1.csv").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("1200 frames, 1196 estimates (auto), 4 while the filter window filled"),
        "{}",
        stderr(&o)
    );
    let text = std::fs::read_to_string(&out).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("time_us,method,phi1_deg,phi2_deg,v1_mps,v2_mps")
    );
    let truth = truth();
    let (mut n, mut sq) = (0, 0.0);
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        assert_eq!(f.len(), 6);
        assert_eq!(f[1], "method1");
        let t: u64 = f[0].parse().unwrap();
        // Score after the filter window has settled into each segment.
        let Some(seg) = truth.iter().find(|s| t >= s.t0 + 100_000 && t < s.t1) else {
            continue;
        };
        let Some(phi2) = seg.phi2 else { continue };
        let err = wrap(f[3].parse::<f64>().unwrap() - phi2);
        sq += err * err;
        n += 1;
    }
    let rmse = (sq / n as f64).sqrt();
    assert!(n > 800, "{n}");
    // Method 1 with v1 on the paper's model, 0.05 mT noise.
    assert!(rmse < 3.0, "phi2 rmse {rmse}");
}

#[test]
fn method2_runs_blind_and_single_gives_one_flow() {
    let o = run(&[
        "estimate",
        "--array",
        sample("array.csv").to_str().unwrap(),
        "--calibration",
        sample("calibration.toml").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8(o.stdout).unwrap();
    let row = text.lines().nth(100).unwrap();
    assert!(row.contains(",method2,"), "{row}");
    let f: Vec<&str> = row.split(',').collect();
    // Blind: both headings, and speeds from the fitted amplitudes.
    assert!(f[2..6].iter().all(|x| !x.is_empty()), "{row}");
    // One flow at 0 deg, 6.5 m/s: the second flow's fitted speed is small.
    assert!((f[4].parse::<f64>().unwrap() - 6.5).abs() < 0.5, "{row}");

    let o = run(&[
        "estimate",
        "--method",
        "single",
        "--array",
        sample("array.csv").to_str().unwrap(),
        "--calibration",
        sample("calibration.toml").to_str().unwrap(),
        "--with-whiskers",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(text.starts_with("time_us,method,phi1_deg,phi2_deg,v1_mps,v2_mps,whiskers\n"));
    // Inside the single-flow segment (0-2 s): heading 0, speed 6.5.
    let row = text.lines().nth(100).unwrap();
    let f: Vec<&str> = row.split(',').collect();
    assert_eq!(f[1], "single");
    assert!(wrap(f[2].parse::<f64>().unwrap()).abs() < 3.0, "{row}");
    assert!((f[4].parse::<f64>().unwrap() - 6.5).abs() < 0.3, "{row}");
    assert_eq!(f[6], "1 3", "{row}");
}

const HEADER: &str = "time_us,b1x,b1y,b1z,b2x,b2y,b2z,b3x,b3y,b3z,b4x,b4y,b4z";

/// A small recording from the sample's own rows, with `edit` applied.
fn edited(dir: &Path, edit: impl Fn(&mut Vec<String>)) -> PathBuf {
    let text = std::fs::read_to_string(sample("array.csv")).unwrap();
    let mut lines: Vec<String> = text.lines().take(40).map(String::from).collect();
    edit(&mut lines);
    let p = dir.join("rec.csv");
    std::fs::write(&p, lines.join("\n") + "\n").unwrap();
    p
}

fn estimate_on(rec: &Path, extra: &[&str]) -> Output {
    let cal = sample("calibration.toml");
    let mut args = vec![
        "estimate",
        "--array",
        rec.to_str().unwrap(),
        "--calibration",
        cal.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    run(&args)
}

#[test]
fn malformed_rows_stop_with_file_and_line_or_are_skipped_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    // Line 10 of the file loses a column.
    let rec = edited(dir.path(), |l| {
        let cut = l[9].rfind(',').unwrap();
        l[9].truncate(cut);
    });
    let o = estimate_on(&rec, &[]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains(&format!("{}:10: 12 columns, the header has 13", rec.display())),
        "{e}"
    );

    let o = estimate_on(&rec, &["--skip-bad"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("skipped 1 bad row(s)"), "{e}");
    assert!(e.contains(":10: 12 columns"), "{e}");
    // 38 data rows, one skipped, 4 warming.
    assert!(e.contains("37 frames, 33 estimates"), "{e}");

    // Time going backwards, a non-number.
    let rec = edited(dir.path(), |l| {
        let (a, b) = (l[5].clone(), l[6].clone());
        l[5] = b;
        l[6] = a;
    });
    let e = stderr(&estimate_on(&rec, &[]));
    assert!(e.contains(":7: time goes backwards"), "{e}");
    let rec = edited(dir.path(), |l| l[8] = l[8].replacen(',', ",abc", 1));
    let e = stderr(&estimate_on(&rec, &[]));
    assert!(
        e.contains(":9: column 2: \"abc") && e.contains("is not a finite number"),
        "{e}"
    );
}

#[test]
fn unknown_columns_are_listed() {
    let dir = tempfile::tempdir().unwrap();
    let rec = edited(dir.path(), |l| l[0] = HEADER.replace("b4", "b7"));
    let o = estimate_on(&rec, &[]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("whisker columns not in the array config: b7x, b7y, b7z"),
        "{e}"
    );
}

#[test]
fn a_missing_whisker_is_left_out_and_estimates_go_on() {
    let dir = tempfile::tempdir().unwrap();
    // Whisker 4 gives no sample from line 20 on; whiskers 3 and 4 none from 30.
    let rec = edited(dir.path(), |l| {
        for (i, line) in l.iter_mut().enumerate().skip(19) {
            let mut f: Vec<String> = line.split(',').map(String::from).collect();
            let first = if i >= 29 { 7 } else { 10 };
            for x in f.iter_mut().skip(first) {
                x.clear();
            }
            *line = f.join(",");
        }
    });
    let o = estimate_on(&rec, &["--with-whiskers", "--method", "method2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8(o.stdout.clone()).unwrap();
    let rows: Vec<&str> = out.lines().skip(1).collect();
    assert!(rows.iter().any(|r| r.ends_with(",1 2 3")), "{out}");
    assert!(rows.iter().any(|r| r.ends_with(",1 2")), "{out}");
    assert!(!out.contains("NaN"), "{out}");
    let e = stderr(&o);
    // Rows 20-23 of whisker 3 and 4 dropping: none lacks 2 whiskers here.
    assert!(!e.contains("no estimate"), "{e}");

    // One whisker left: counted, never a NaN row.
    let rec = edited(dir.path(), |l| {
        for line in l.iter_mut().skip(20) {
            let mut f: Vec<String> = line.split(',').map(String::from).collect();
            for x in f.iter_mut().skip(4) {
                x.clear();
            }
            *line = f.join(",");
        }
    });
    let o = estimate_on(&rec, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("frame(s) gave no estimate: only 1 usable whisker(s): at least 2 are needed"),
        "{e}"
    );
}

#[test]
fn usage_and_file_errors_are_clear() {
    let o = run(&[
        "estimate",
        "--method",
        "method1",
        "--array",
        sample("array.csv").to_str().unwrap(),
        "--calibration",
        sample("calibration.toml").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("--method method1 needs --phi1"),
        "{}",
        stderr(&o)
    );

    let o = run(&[
        "estimate",
        "--array",
        "/nonexistent.csv",
        "--calibration",
        sample("calibration.toml").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("/nonexistent.csv: No such file"),
        "{}",
        stderr(&o)
    );

    let o = run(&[
        "estimate",
        "--method",
        "magic",
        "--array",
        "a",
        "--calibration",
        "b",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("unknown method \"magic\""), "{}", stderr(&o));

    let dir = tempfile::tempdir().unwrap();
    let cal = dir.path().join("cal.toml");
    let text = std::fs::read_to_string(sample("calibration.toml")).unwrap();
    std::fs::write(&cal, text.replacen("id = 3", "id = 9", 1)).unwrap();
    let o = run(&[
        "estimate",
        "--array",
        sample("array.csv").to_str().unwrap(),
        "--calibration",
        cal.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("whisker 9 is calibrated but not in the array config"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn shipped_sample_is_reproducible() {
    let dir = tempfile::tempdir().unwrap();
    flowshadow::sim::synth::write_sample(dir.path(), 1).unwrap();
    for f in ["array.csv", "calibration.toml", "phi1.csv", "truth.csv"] {
        let a = std::fs::read(dir.path().join(f)).unwrap();
        let b = std::fs::read(sample(f)).unwrap();
        assert!(
            a == b,
            "{f} differs from a fresh `cargo run --example make_sample` (seed 1)"
        );
    }
}
