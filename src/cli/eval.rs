//! The simulator's commands: `flowshadow simulate` (a simulated recording)
//! and `flowshadow eval` (the paper's experiments).

use super::{load_config, CliError, EvalArgs, SimulateArgs};

/// `flowshadow simulate`.
pub fn simulate(a: SimulateArgs) -> Result<(), CliError> {
    let scenario = crate::sim::scenario::Scenario::load(&a.scenario)?;
    let io = |source| CliError::Io {
        path: a.out.display().to_string(),
        source,
    };
    let s = crate::sim::scenario::simulate(&scenario, a.seed, &a.out).map_err(io)?;
    eprintln!(
        "flowshadow: simulated {} ({} segments, {} frames) with seed {} into {}",
        scenario.name,
        s.segments,
        s.frames,
        a.seed,
        a.out.display()
    );
    Ok(())
}

/// `flowshadow eval`.
pub fn eval(a: EvalArgs) -> Result<(), CliError> {
    if a.trials == 0 {
        return Err(CliError::Usage("--trials must be at least 1".into()));
    }
    let mut config = load_config(a.config.as_deref())?;
    config.geometry = crate::core::geometry::Geometry::default_2x2();
    let opts = crate::eval::EvalOptions {
        trials: a.trials,
        seed: a.seed,
        calibrate_wake: !a.config_model,
        geometry_trials: a.geometry.then_some(a.geometry_trials.max(1)),
        fits: !a.paper_only,
        fit2_average: a.fit2_average,
        per_cell: a.per_cell,
        sim: config.file.sim.params,
        config,
    };
    if a.fit2_average.is_some_and(|n| !(2..=10_000).contains(&n)) {
        return Err(CliError::Usage("--fit2-average must be in 2..=10000".into()));
    }
    if a.paper_only && a.fit2_average.is_some() {
        return Err(CliError::Usage(
            "--fit2-average runs a fit: not with --paper-only".into(),
        ));
    }
    if a.paper_only && a.geometry {
        return Err(CliError::Usage(
            "--geometry compares the fits: not with --paper-only".into(),
        ));
    }
    eprintln!("flowshadow eval: seed {}", a.seed);
    let report = crate::eval::run(&opts);
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&report).expect("report serialises")
        );
    } else {
        print!("{}", crate::eval::text(&report));
    }
    if let Some(dir) = &a.plot {
        let files = crate::io::plot::eval_figures(&report, dir)?;
        for f in files {
            eprintln!("flowshadow: wrote {}", f.display());
        }
    }
    Ok(())
}
