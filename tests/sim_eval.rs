//! The simulator, `flowshadow simulate` and `flowshadow eval` as a user runs them.

use flowshadow::eval::{self, EvalOptions};
use std::path::Path;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_flowshadow"))
}

fn simulate(scenario: &str, seed: u64, dir: &Path) -> String {
    let o = bin()
        .args([
            "simulate",
            "--scenario",
            scenario,
            "--out",
            dir.to_str().unwrap(),
            "--seed",
            &seed.to_string(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{err}");
    err
}

#[test]
fn same_seed_same_bytes() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let c = tempfile::tempdir().unwrap();
    let msg = simulate("occlusion", 7, a.path());
    assert!(msg.contains("with seed 7"), "{msg}");
    simulate("occlusion", 7, b.path());
    simulate("occlusion", 8, c.path());
    for f in [
        "array.csv",
        "calibration.toml",
        "config.toml",
        "phi1.csv",
        "truth.csv",
    ] {
        let x = std::fs::read(a.path().join(f)).unwrap();
        let y = std::fs::read(b.path().join(f)).unwrap();
        assert!(x == y, "{f} differs between two runs with seed 7");
    }
    assert_ne!(
        std::fs::read(a.path().join("array.csv")).unwrap(),
        std::fs::read(c.path().join("array.csv")).unwrap()
    );
}

#[test]
fn simulate_output_reads_back_through_estimate() {
    for scenario in ["table1", "sensor", "occlusion", "spacing"] {
        let dir = tempfile::tempdir().unwrap();
        simulate(scenario, 1, dir.path());
        let truth = std::fs::read_to_string(dir.path().join("truth.csv")).unwrap();
        assert!(truth
            .starts_with("segment,t0_us,t1_us,score_from_us,phi1_deg,phi2_deg,v1_mps,v2_mps,alpha_deg\n"));
        let p = |f: &str| dir.path().join(f).to_str().unwrap().to_string();
        let o = bin()
            .args([
                "estimate",
                "--array",
                &p("array.csv"),
                "--calibration",
                &p("calibration.toml"),
                "--config",
                &p("config.toml"),
                "--phi1",
                &p("phi1.csv"),
                "--out",
                &p("est.csv"),
            ])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{scenario}: {err}");
        assert!(!err.contains("no estimate"), "{scenario}: {err}");
        let frames = std::fs::read_to_string(dir.path().join("array.csv"))
            .unwrap()
            .lines()
            .filter(|l| !l.starts_with('#'))
            .count()
            - 1;
        let est = std::fs::read_to_string(dir.path().join("est.csv"))
            .unwrap()
            .lines()
            .count()
            - 1;
        assert_eq!(est, frames - 4, "{scenario}");
    }
}

#[test]
fn eval_reproduces_the_papers_bench_figures() {
    let r = eval::run(&EvalOptions {
        trials: 3,
        seed: 11,
        ..Default::default()
    });
    // Sensor characterisation: near the paper's 5.22 deg.
    assert!(
        (3.5..7.0).contains(&r.sensor.rmse_deg),
        "sensor RMSE {}",
        r.sensor.rmse_deg
    );
    // Occlusion slope at 35 mm near the paper's 0.8.
    let o = &r.occlusion[0];
    assert_eq!(o.spacing_mm, 35.0);
    assert!((0.65..0.95).contains(&o.slope), "slope {}", o.slope);
    assert!((o.intercept - 1.0).abs() < 0.1, "intercept {}", o.intercept);
    // Shadowing weakens with spacing: the full-occlusion ratio rises.
    for w in r.spacing.windows(2) {
        assert!(w[1].ratio > w[0].ratio, "{:?}", r.spacing);
    }
    // Table I: every |alpha| x ratio group present, alpha = 45 included.
    assert_eq!(r.table1.len(), 9);
    assert!(r
        .table1
        .iter()
        .all(|row| row.samples == 3 * 50 * if row.ratio == 0.7 { 8 } else { 4 }));
    assert!(r
        .table1
        .iter()
        .filter(|row| row.alpha_deg == 45.0)
        .all(|row| row.paper.is_none()));
}

#[test]
fn eval_command_prints_seed_time_and_json() {
    let o = bin()
        .args(["eval", "--trials", "1", "--seed", "5"])
        .output()
        .unwrap();
    assert!(o.status.success());
    let out = String::from_utf8(o.stdout).unwrap();
    assert!(out.contains("seed 5"), "{out}");
    assert!(out.contains("paper 5.22 deg"), "{out}");
    assert!(out.contains("wall time"), "{out}");
    let o = bin().args(["eval", "--trials", "1", "--json"]).output().unwrap();
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["seed"], 1);
    assert!(v["sensor"]["rmse_deg"].as_f64().unwrap() > 0.0);
    assert_eq!(v["table1"].as_array().unwrap().len(), 9);
    let dir = tempfile::tempdir().unwrap();
    let o = bin()
        .args(["eval", "--trials", "1", "--plot", dir.path().to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in [
        "headings.svg",
        "array_vectors.svg",
        "occlusion.svg",
        "spacing.svg",
    ] {
        let svg = std::fs::read_to_string(dir.path().join(f)).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("</svg>"), "{f}");
        assert!(svg.contains("<text"), "{f} has no labels");
    }
    let o = bin().args(["eval", "--trials", "0"]).output().unwrap();
    assert!(!o.status.success());
}

#[test]
fn eval_fits_beat_the_papers_methods_where_the_readme_says() {
    let r = eval::run(&EvalOptions {
        trials: 3,
        seed: 11,
        ..Default::default()
    });
    // The wake and the compression were fitted to this run's bench data.
    assert!((0.5..1.0).contains(&r.wake.fitted.deficit), "{:?}", r.wake);
    assert!((0.01..0.03).contains(&r.wake.fitted.compression), "{:?}", r.wake);
    for row in r.table1.iter().filter(|row| row.alpha_deg >= 90.0) {
        let f = &row.fit;
        // fit1 (phi1 and v1 known) against Method 1 on the same trials.
        assert!(f.fit1_phi2 < 0.45 * row.m1_phi2, "{row:?}");
        if row.alpha_deg == 90.0 {
            assert!(f.fit1_phi2 < row.m1_phi2 / 3.0, "{row:?}");
        }
        // The Cramer-Rao bound is computed (with 3 trials it is an
        // underestimate: the gusts and wobble are sampled 3 times per cell;
        // the README's comparison is at 20 trials).
        assert!(f.crb1_phi2.is_finite() && f.crb1_phi2 > 0.5, "{row:?}");
        assert!(f.fit1_v2 < 0.9, "{row:?}");
    }
    // fit1's 95 % interval covers the truth about 95 % of the time.
    let c = &r.coverage;
    assert!((0.88..=1.0).contains(&c.fit1_phi2), "{c:?}");
    assert!((0.85..=1.0).contains(&c.fit1_v2), "{c:?}");
    let text = eval::text(&r);
    for s in [
        "6. Table I, the fits",
        "fit/CRB",
        "8. Coverage",
        "cost per estimate",
    ] {
        assert!(text.contains(s), "{s}");
    }
}

#[test]
fn estimate_runs_the_fits_on_a_simulated_recording() {
    let d = tempfile::tempdir().unwrap();
    let scen = d.path().join("two.toml");
    std::fs::write(
        &scen,
        "[[segment]]\nphi1_deg = 0\nv1_mps = 5.2\nphi2_deg = 90\nv2_mps = 7.3\nseconds = 2\n",
    )
    .unwrap();
    simulate(scen.to_str().unwrap(), 3, d.path());
    let p = |f: &str| d.path().join(f).to_str().unwrap().to_string();
    let run = |method: &str, phi1: bool| {
        let mut c = bin();
        c.args([
            "estimate",
            "--array",
            &p("array.csv"),
            "--calibration",
            &p("calibration.toml"),
            "--config",
            &p("config.toml"),
            "--method",
            method,
        ]);
        if phi1 {
            c.args(["--phi1", &p("phi1.csv")]);
        }
        c.output().unwrap()
    };
    let o = run("fit1", false);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--method fit1 needs --phi1"));
    let o = run("fit1", true);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8(o.stdout).unwrap();
    let rows: Vec<Vec<String>> = out
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    assert!(rows.len() > 150);
    // After the settling time (0.5 s), phi2 within 10 deg of 90 for most rows.
    let late: Vec<f64> = rows[60..].iter().map(|r| r[3].parse::<f64>().unwrap()).collect();
    let good = late.iter().filter(|p| (**p - 90.0).abs() < 10.0).count();
    assert!(good * 10 >= late.len() * 8, "{good} of {}", late.len());
    assert!(rows.iter().all(|r| r[1] == "fit1"));
    for m in ["fit0", "fit2"] {
        let o = run(m, false);
        assert!(o.status.success(), "{m}: {}", String::from_utf8_lossy(&o.stderr));
    }
}
