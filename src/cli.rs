//! Command-line interface: argument types and the commands behind them.
//!
//! `main.rs` parses [`Cli`] and calls [`run`]; every command reports errors
//! as a [`CliError`] naming the file and what is wrong.

use crate::calibration::{Calibration, CalibrationError};
use crate::config::{Config, ConfigError};
use crate::estimator::Method;
use crate::offline::{self, OfflineError};
use crate::pipeline::Pipeline;
use crate::recording::{ArrayReader, EstimateWriter, Phi1Track, RecordingError, Skipped};
use clap::{Args, Parser, Subcommand};
use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

/// flowshadow: wind and motion airflow from a flow-shadowing whisker array.
#[derive(Debug, Parser)]
#[command(name = "flowshadow", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Turn a recording of the array into flow-heading estimates.
    Estimate(EstimateArgs),
    /// Write a simulated recording (array, calibration, config, phi1, truth).
    Simulate(SimulateArgs),
    /// Reproduce the paper's experiments on the simulator.
    Eval(EvalArgs),
}

/// `flowshadow simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// A scenario TOML file, or a named scenario: table1, sensor, occlusion, spacing.
    #[arg(long, value_name = "FILE|NAME")]
    pub scenario: String,
    /// Output directory.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Seed (printed; same seed, same bytes).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// `flowshadow eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Trials per Table I cell (and per occlusion/spacing point).
    #[arg(long, default_value_t = 20)]
    pub trials: usize,
    /// Seed (printed).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print the figures as JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Write SVG figures into this directory.
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
    /// Estimator settings (`[estimator]`, `[shadow]`, `[signal]`) for the
    /// methods; the array is the paper's 2x2 whatever the file says.
    #[arg(long, value_name = "cfg.toml")]
    pub config: Option<PathBuf>,
}

/// `flowshadow estimate`.
#[derive(Debug, Args)]
pub struct EstimateArgs {
    /// The recording: time_us,b1x,b1y,b1z,... (raw mT).
    #[arg(long, value_name = "rec.csv")]
    pub array: PathBuf,
    /// The calibration TOML.
    #[arg(long, value_name = "cal.toml")]
    pub calibration: PathBuf,
    /// The config TOML (geometry, filter, method); default: the paper's 2x2.
    #[arg(long, value_name = "cfg.toml")]
    pub config: Option<PathBuf>,
    /// Flow 1 headings: time_us,phi1_deg[,v1_mps].
    #[arg(long, value_name = "phi1.csv")]
    pub phi1: Option<PathBuf>,
    /// auto | single | method1 | method2 (default: the config's, else auto).
    #[arg(long, value_parser = parse_method)]
    pub method: Option<Method>,
    /// Where to write the estimates (default: standard output).
    #[arg(long, value_name = "est.csv")]
    pub out: Option<PathBuf>,
    /// Skip malformed rows (counted on stderr) instead of stopping.
    #[arg(long)]
    pub skip_bad: bool,
    /// Add a `whiskers` column listing the ids each estimate used.
    #[arg(long)]
    pub with_whiskers: bool,
}

fn parse_method(s: &str) -> Result<Method, String> {
    Method::parse(s).ok_or_else(|| format!("unknown method {s:?}: expected auto, single, method1 or method2"))
}

/// Why a command failed.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// Config.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Calibration.
    #[error("calibration: {0}")]
    Calibration(#[from] CalibrationError),
    /// Recording.
    #[error(transparent)]
    Recording(#[from] RecordingError),
    /// Offline run.
    #[error(transparent)]
    Offline(#[from] OfflineError),
    /// A file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A figure.
    #[error(transparent)]
    Plot(#[from] crate::plot::PlotError),
    /// Scenario.
    #[error(transparent)]
    Scenario(#[from] crate::scenario::ScenarioError),
    /// Arguments that do not go together.
    #[error("{0}")]
    Usage(String),
}

fn open(path: &Path) -> Result<BufReader<File>, CliError> {
    File::open(path)
        .map(BufReader::new)
        .map_err(|source| CliError::Io {
            path: path.display().to_string(),
            source,
        })
}

fn create(path: &Path) -> Result<BufWriter<File>, CliError> {
    File::create(path)
        .map(BufWriter::new)
        .map_err(|source| CliError::Io {
            path: path.display().to_string(),
            source,
        })
}

/// Load `--config`, or the default config.
pub fn load_config(path: Option<&Path>) -> Result<Config, CliError> {
    Ok(match path {
        Some(p) => Config::load(p)?,
        None => Config::default_config(),
    })
}

fn report_skipped(what: &Path, s: &Skipped) {
    if s.count > 0 {
        eprintln!(
            "flowshadow: skipped {} bad row(s) of {} (first: {})",
            s.count,
            what.display(),
            s.first.as_deref().unwrap_or("?")
        );
    }
}

/// Run a parsed command line.
pub fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command {
        Command::Estimate(a) => estimate(a),
        Command::Simulate(a) => simulate(a),
        Command::Eval(a) => eval(a),
    }
}

/// `flowshadow estimate`.
pub fn estimate(a: EstimateArgs) -> Result<(), CliError> {
    let config = load_config(a.config.as_deref())?;
    let calibration = Calibration::load(&a.calibration, &config.geometry)?;
    let method = a.method.unwrap_or(config.file.estimator.method);
    if method == Method::Method1 && a.phi1.is_none() {
        return Err(CliError::Usage("--method method1 needs --phi1 phi1.csv".into()));
    }
    let mut phi1 = match &a.phi1 {
        Some(p) => {
            let (track, skipped) = Phi1Track::read(open(p)?, &p.display().to_string(), a.skip_bad)?;
            report_skipped(p, &skipped);
            if track.is_empty() {
                eprintln!("flowshadow: warning: {} has no rows", p.display());
            }
            Some(track)
        }
        None => None,
    };
    let mut reader = ArrayReader::new(
        open(&a.array)?,
        &a.array.display().to_string(),
        &config.geometry,
        a.skip_bad,
    )?;
    let absent = reader.absent_whiskers(&config.geometry);
    if !absent.is_empty() {
        eprintln!(
            "flowshadow: warning: {} has no columns for whisker(s) {:?}: they are left out of every estimate",
            a.array.display(),
            absent
        );
    }
    let out: Box<dyn Write> = match &a.out {
        Some(p) => Box::new(create(p)?),
        None => Box::new(BufWriter::new(std::io::stdout().lock())),
    };
    let mut writer = EstimateWriter::new(out, a.with_whiskers).map_err(OfflineError::Write)?;
    let mut pipeline = Pipeline::new(&config, calibration, method);
    let summary = offline::estimate(
        &mut reader,
        &mut pipeline,
        phi1.as_mut(),
        &mut writer,
        &config.geometry,
    )?;
    report_skipped(&a.array, reader.skipped());
    eprintln!(
        "flowshadow: {} frames, {} estimates ({}), {} while the filter window filled",
        summary.frames,
        summary.estimates,
        method.name(),
        summary.warming
    );
    for (reason, n) in &summary.no_estimate {
        eprintln!("flowshadow: {n} frame(s) gave no estimate: {reason}");
    }
    Ok(())
}

/// `flowshadow simulate`.
pub fn simulate(a: SimulateArgs) -> Result<(), CliError> {
    let scenario = crate::scenario::Scenario::load(&a.scenario)?;
    let io = |source| CliError::Io {
        path: a.out.display().to_string(),
        source,
    };
    let s = crate::scenario::simulate(&scenario, a.seed, &a.out).map_err(io)?;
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
    config.geometry = crate::geometry::Geometry::default_2x2();
    let opts = crate::eval::EvalOptions {
        trials: a.trials,
        seed: a.seed,
        config,
        ..Default::default()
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
        let files = crate::plot::eval_figures(&report, dir)?;
        for f in files {
            eprintln!("flowshadow: wrote {}", f.display());
        }
    }
    Ok(())
}
