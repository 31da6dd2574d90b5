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
        flights: 0,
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
        flights: 0,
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
        // docs/evaluation.md's comparison is at 20 trials).
        assert!(f.crb1_phi2.is_finite() && f.crb1_phi2 > 0.5, "{row:?}");
        assert!(f.fit1_v2 < 0.9, "{row:?}");
    }
    // Section 7b: the set-point floor and the fits told flow 1 as it blew.
    // The floor is the flows' own wobble (3 deg, window means) and gusts;
    // an estimate of the flow at that moment cannot beat it by much, and
    // fit1 told flow 1 as it blew does better overall than told its set
    // point.
    let (mut told, mut set) = (0.0, 0.0);
    for row in &r.table1 {
        let t = &row.told;
        assert!((1.0..6.0).contains(&t.floor_phi2), "{row:?}");
        assert!((0.1..0.8).contains(&t.floor_v2), "{row:?}");
        assert!(t.m1_phi2.is_finite() && t.fit1_v2.is_finite(), "{row:?}");
        assert!(t.fit1_phi2 > 0.8 * t.floor_phi2, "{row:?}");
        if row.alpha_deg >= 90.0 {
            told += t.fit1_phi2.powi(2);
            set += row.fit.fit1_phi2.powi(2);
        }
    }
    assert!(told < set, "told {told} set point {set}");
    // fit1's 95 % interval covers the truth about 95 % of the time.
    let c = &r.coverage;
    assert!((0.88..=1.0).contains(&c.fit1_phi2), "{c:?}");
    assert!((0.85..=1.0).contains(&c.fit1_v2), "{c:?}");
    let text = eval::text(&r);
    for s in [
        "6. Table I, the fits",
        "fit/CRB",
        "7b. What the set point leaves",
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

#[test]
fn eval_per_cell_rows_add_up_to_table_one() {
    let r = eval::run(&EvalOptions {
        trials: 1,
        seed: 4,
        per_cell: true,
        flights: 0,
        ..Default::default()
    });
    assert_eq!(r.cells.len(), 48);
    // A group's mean square error is its cells', weighted by the
    // estimates each scored.
    for row in &r.table1 {
        let cells: Vec<_> = r
            .cells
            .iter()
            .filter(|c| {
                c.alpha_deg.abs() == row.alpha_deg && eval::ratio_group(c.v1_mps, c.v2_mps) == row.ratio
            })
            .collect();
        assert_eq!(cells.len(), if row.ratio == 0.7 { 8 } else { 4 }, "{row:?}");
        let pooled = |k: usize, f: &dyn Fn(&eval::CellRow) -> f64| {
            let n: usize = cells.iter().map(|c| c.n[k]).sum();
            (cells.iter().map(|c| c.n[k] as f64 * f(c).powi(2)).sum::<f64>() / n as f64).sqrt()
        };
        let f = &row.fit;
        for (a, b) in [
            (pooled(0, &|c| c.m1_phi2), row.m1_phi2),
            (pooled(1, &|c| c.m2[0]), row.m2_phi1),
            (pooled(1, &|c| c.m2[1]), row.m2_phi2),
            (pooled(2, &|c| c.fit1[0]), f.fit1_phi2),
            (pooled(2, &|c| c.fit1[1]), f.fit1_v2),
            (pooled(3, &|c| c.fit2[0]), f.fit2_phi1),
            (pooled(3, &|c| c.fit2[1]), f.fit2_phi2),
            (pooled(3, &|c| c.fit2[2]), f.fit2_v2),
        ] {
            assert!((a - b).abs() < 1e-9 * b.max(1.0), "{a} vs {b} in {row:?}");
        }
        assert_eq!(cells.iter().map(|c| c.n[0]).sum::<usize>(), row.samples);
        assert!(cells
            .iter()
            .all(|c| c.crb.iter().all(|v| v.is_finite() && *v > 0.0)));
    }
    let text = eval::text(&r);
    assert!(text.contains("4a. Table I cell by cell"), "{text}");
    assert!(text.contains("simulator: the default physics"), "{text}");
    assert!(r.sim_changed.is_empty());
}

#[test]
fn eval_runs_the_physics_of_the_config() {
    let d = tempfile::tempdir().unwrap();
    let cfg = d.path().join("quiet.toml");
    std::fs::write(&cfg, "[sim.params]\njitter = 0.0\nwake_shedding = 0.0\n").unwrap();
    let o = bin()
        .args(["eval", "--trials", "1", "--paper-only", "--per-cell", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8(o.stdout).unwrap();
    assert!(
        out.contains("simulator: [sim.params] of the config, changed: jitter = 0, wake_shedding = 0"),
        "{out}"
    );
    // 48 cell rows; without the fits their columns are dashes.
    let rows: Vec<&str> = out
        .lines()
        .skip_while(|l| !l.starts_with("4a."))
        .skip(2)
        .take_while(|l| !l.trim().is_empty())
        .collect();
    assert_eq!(rows.len(), 48, "{out}");
    assert!(rows.iter().all(|l| l.trim_end().ends_with('-')), "{out}");
    // A bad value is refused before anything runs.
    std::fs::write(&cfg, "[sim.params]\njitter = -1.0\n").unwrap();
    let o = bin().args(["eval", "--config"]).arg(&cfg).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("jitter"), "{err}");
}

/// The diagnosis in docs/science.md ("Where fit2's error comes from"): on the
/// 2x2 the blind fit's large errors come from the wakes' turbulence (jitter
/// and vortex shedding, aliased by the 100 Hz sampling). The same trials
/// with it switched off put fit2 under 10 deg at alpha = 90 where the
/// speeds differ (v1/v2 0.7 and 0.6); with it, it is far off.
#[test]
fn fit2_is_limited_by_the_wake_turbulence() {
    let run = |quiet: bool| {
        let mut o = EvalOptions {
            trials: 3,
            seed: 2,
            flights: 0,
            ..Default::default()
        };
        if quiet {
            o.sim.jitter = 0.0;
            o.sim.wake_jitter = 0.0;
            o.sim.shedding = 0.0;
            o.sim.wake_shedding = 0.0;
        }
        eval::run(&o)
    };
    let (noisy, quiet) = (run(false), run(true));
    for ratio in [0.7, 0.6] {
        let row = |r: &eval::EvalReport| {
            r.table1
                .iter()
                .find(|row| row.alpha_deg == 90.0 && row.ratio == ratio)
                .expect("row")
                .fit
        };
        let (q, n) = (row(&quiet), row(&noisy));
        assert!(q.fit2_phi1 < 10.0 && q.fit2_phi2 < 10.0, "quiet {q:?}");
        assert!(n.fit2_phi1 > 2.0 * q.fit2_phi1, "noisy {n:?} quiet {q:?}");
    }
}

/// docs/science.md's "Which disturbance, and where": in a cell where fit2 is
/// lost (phi1 15, alpha 90, 5.2 / 7.3 m/s), the wakes' turbulence is noise,
/// not bias. On the mean of many frames fit2 finds the truth; frame by
/// frame it does so in about half the frames with the turbulence, in
/// nearly all without. The drag harmonics are off in both worlds (their
/// correction, the turntable, is not the point here). Prints its figures
/// (`cargo test --test sim_eval fit2_turbulence -- --nocapture`).
#[test]
fn fit2_turbulence_is_noise_not_bias() {
    use flowshadow::core::calibration::Calibration;
    use flowshadow::core::estimator::fit::{Fit, FitKind, FitOptions};
    use flowshadow::core::estimator::forward::{ForwardModel, ModelParams};
    use flowshadow::core::estimator::{Estimator, Reading};
    use flowshadow::core::geometry::Geometry;
    use flowshadow::core::pipeline::{Frame, Front};
    use flowshadow::core::signal::SpeedLaw;
    use flowshadow::sim::{ArraySim, Flow, SimParams};
    use nalgebra::Vector2;

    let (phi1, phi2, v1, v2) = (15.0, 105.0, 5.2, 7.3);
    let world = |turbulence: bool| {
        let mut p = SimParams {
            drag_harmonic_deg: 0.0,
            ..SimParams::default()
        };
        if !turbulence {
            (p.jitter, p.wake_jitter, p.shedding, p.wake_shedding) = (0.0, 0.0, 0.0, 0.0);
        }
        let g = Geometry::default_2x2();
        let mut sim = ArraySim::new(g.clone(), p, 11);
        let cal = Calibration::from_file(&sim.calibrate(2000), &g).unwrap();
        let model = ForwardModel::new(g, ModelParams::default(), SpeedLaw::default());
        let mut fit = Fit::with_forward(FitKind::Two, model, FitOptions::default());
        let flows = [Flow::deg(phi1, v1), Flow::deg(phi2, v2)];
        let (mut sum, mut n, mut right, mut tried) = ([Vector2::zeros(); 4], 0usize, 0usize, 0usize);
        for _ in 0..60 {
            sim.settle(&flows);
            let mut front = Front::new(cal.clone(), 5);
            let mut frame = Frame::new(4);
            for _ in 0..54 {
                sim.step_into(&flows, &mut frame);
                let Some(rs) = front.push(&frame) else { continue };
                if rs.len() < 4 {
                    continue;
                }
                let rs = rs.to_vec();
                for r in &rs {
                    sum[r.index] += r.b;
                }
                n += 1;
                if n % 7 == 0 {
                    let e = fit.estimate(&rs, None).unwrap();
                    let near = |a: Option<f64>, b: f64| a.is_some_and(|a| (a - b).abs() < 20.0);
                    tried += 1;
                    right += usize::from(near(e.phi1_deg, phi1) && near(e.phi2_deg, phi2));
                }
            }
        }
        let mean: Vec<Reading> = (0..4).map(|i| Reading::xy(i, sum[i] / n as f64)).collect();
        let e = fit.estimate(&mean, None).unwrap();
        (
            e.phi1_deg.unwrap(),
            e.phi2_deg.unwrap(),
            right as f64 / tried as f64,
            n,
        )
    };
    let (a1, a2, share, n) = world(true);
    let (_, _, quiet_share, _) = world(false);
    println!(
        "with turbulence: fit2 on the mean of {n} frames {a1:.1} / {a2:.1} deg (truth {phi1} / {phi2}); \
         frames right {:.0} %; without: {:.0} %",
        100.0 * share,
        100.0 * quiet_share
    );
    assert!((a1 - phi1).abs() < 3.0 && (a2 - phi2).abs() < 3.0, "{a1} {a2}");
    assert!(share < 0.8, "{share}");
    assert!(quiet_share > 0.95, "{quiet_share}");
}

/// `estimate --method track2` with a phi1.csv whose empty `phi1_deg`
/// says flow 1 is unknown from there: told for the first 2 s, then the
/// wind is held and flow 1 found after each change, on a simulated
/// recording (one steady wind, flow 1 new every 3 s).
#[test]
fn track2_carries_on_where_phi1_csv_goes_blank() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("flight.toml");
    std::fs::write(
        &scenario,
        "[[segment]]\nphi1_deg = 0\nv1_mps = 5\nphi2_deg = 100\nv2_mps = 7\nseconds = 3\nsettle_s = 0\n\
         [[segment]]\nphi1_deg = -150\nv1_mps = 4\nphi2_deg = 100\nv2_mps = 7\nseconds = 3\nsettle_s = 0\n\
         [[segment]]\nphi1_deg = -40\nv1_mps = 6.5\nphi2_deg = 100\nv2_mps = 7\nseconds = 3\nsettle_s = 0\n",
    )
    .unwrap();
    simulate(scenario.to_str().unwrap(), 4, dir.path());
    let p = |f: &str| dir.path().join(f).to_str().unwrap().to_string();
    // Flow 1 as simulated until 2 s, then unknown.
    let phi1 = std::fs::read_to_string(p("phi1.csv")).unwrap();
    let mut rows: Vec<&str> = phi1.lines().take(2).collect();
    rows.push("2000000,,");
    std::fs::write(p("phi1-lost.csv"), rows.join("\n") + "\n").unwrap();
    let o = bin()
        .args([
            "estimate",
            "--method",
            "track2",
            "--array",
            &p("array.csv"),
            "--calibration",
            &p("calibration.toml"),
            "--config",
            &p("config.toml"),
            "--phi1",
            &p("phi1-lost.csv"),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let text = String::from_utf8(o.stdout).unwrap();
    let wrap = |a: f64| (a + 180.0).rem_euclid(360.0) - 180.0;
    let (mut n, mut both, mut phi2) = (0usize, 0usize, vec![]);
    for l in text.lines().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        assert_eq!(f[1], "track2", "{l}");
        let t: u64 = f[0].parse().unwrap();
        // After the loss; scored from 0.5 s into each segment.
        if t < 2_000_000 || (t % 3_000_000) < 500_000 {
            continue;
        }
        let truth1 = [0.0, -150.0, -40.0][(t / 3_000_000) as usize];
        n += 1;
        let (p1, p2) = (f[2].parse::<f64>(), f[3].parse::<f64>());
        if let (Ok(p1), Ok(p2)) = (p1, p2) {
            phi2.push(wrap(p2 - 100.0).abs());
            if wrap(p1 - truth1).abs() <= 10.0 && wrap(p2 - 100.0).abs() <= 10.0 {
                both += 1;
            }
        }
    }
    phi2.sort_by(f64::total_cmp);
    let share = both as f64 / n as f64;
    eprintln!(
        "track2 after the loss: both within 10 deg {share:.3}, phi2 median error {:.2} deg",
        phi2[phi2.len() / 2]
    );
    assert!(n > 400, "{n}");
    assert!(share > 0.8, "{share}");
    assert!(phi2[phi2.len() / 2] < 5.0);
}
