//! The simulator's commands: `flowshadow simulate` (a simulated recording)
//! and `flowshadow eval` (the paper's experiments).

use super::{
    load_config, BlindArgs, CliError, EvalArgs, SimulateArgs, EVAL_GEOMETRY_TRIALS, EVAL_SEED, EVAL_TRIALS,
};
use crate::eval::markdown::{self, Commands, Has};
use std::path::Path;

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
        flights: crate::eval::FLIGHTS,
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
    // The document's sections are checked before the run, not after it.
    let doc = match &a.markdown {
        Some(p) => {
            let doc = read(p)?;
            let has = Has {
                fits: !a.paper_only,
                fit2_average: a.fit2_average.is_some(),
                geometry: a.geometry,
            };
            markdown::check(&doc, has).map_err(|e| md_error(p, e))?;
            Some((p, doc))
        }
        None => None,
    };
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
    if let Some((p, doc)) = doc {
        let out = markdown::fill(&doc, &report, &commands(&a)).map_err(|e| md_error(p, e))?;
        std::fs::write(p, out).map_err(|source| CliError::Io {
            path: p.display().to_string(),
            source,
        })?;
        eprintln!("flowshadow: wrote {}", p.display());
    }
    Ok(())
}

fn read(p: &Path) -> Result<String, CliError> {
    std::fs::read_to_string(p).map_err(|source| CliError::Io {
        path: p.display().to_string(),
        source,
    })
}

fn md_error(p: &Path, source: markdown::MarkdownError) -> CliError {
    CliError::Markdown {
        path: p.display().to_string(),
        source,
    }
}

/// The commands that print what `eval` measured with these arguments, as
/// `--markdown` names them: the options the figures depend on, and those
/// that add sections.
fn commands(a: &EvalArgs) -> Commands {
    let mut eval = String::from("flowshadow eval");
    if a.trials != EVAL_TRIALS {
        eval += &format!(" --trials {}", a.trials);
    }
    if a.seed != EVAL_SEED {
        eval += &format!(" --seed {}", a.seed);
    }
    if let Some(c) = &a.config {
        eval += &format!(" --config {}", c.display());
    }
    if a.config_model {
        eval += " --config-model";
    }
    let mut geometry = String::from(" --geometry");
    if a.geometry_trials != EVAL_GEOMETRY_TRIALS {
        geometry += &format!(" --geometry-trials {}", a.geometry_trials);
    }
    let fit2_average = a
        .fit2_average
        .map(|n| format!(" --fit2-average {n}"))
        .unwrap_or_default();
    let mut run = eval.clone();
    if a.paper_only {
        run += " --paper-only";
    }
    if a.geometry {
        run += &geometry;
    }
    run += &fit2_average;
    Commands {
        geometry: eval.clone() + &geometry,
        fit2_average: eval.clone() + &fit2_average,
        run,
        eval,
    }
}

/// `flowshadow blind`.
pub fn blind(a: BlindArgs) -> Result<(), CliError> {
    let physics = crate::eval::blind::Physics::parse(&a.physics).ok_or_else(|| {
        CliError::Usage(format!(
            "unknown --physics {:?}: expected default, wide or gusty",
            a.physics
        ))
    })?;
    if a.flights == 0 {
        return Err(CliError::Usage("--flights must be at least 1".into()));
    }
    let mut config = load_config(a.config.as_deref())?;
    config.geometry = crate::core::geometry::Geometry::default_2x2();
    eprintln!(
        "flowshadow: blind, physics {}, seed {}, {} flights, {} passes over Table I",
        physics.name(),
        a.seed,
        a.flights,
        a.repeats
    );
    let r = crate::eval::blind::run(&config, physics, a.seed, a.flights, a.repeats);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
    } else {
        print!("{}", crate::eval::blind::text(&r));
    }
    if let Some(dir) = &a.plot {
        let p = crate::io::plot::blind_figure(&r, dir)?;
        eprintln!("flowshadow: wrote {}", p.display());
    }
    Ok(())
}
