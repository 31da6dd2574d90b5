//! Command-line interface: argument types and the commands behind them.
//!
//! `main.rs` parses [`Cli`] and calls [`run`]; every command reports errors
//! as a [`CliError`] naming the file and what is wrong. Here: the clap
//! definitions, the dispatch and what the commands share; the commands are
//! in `estimate.rs`, `eval.rs` (`simulate`, `eval`), `service.rs` (`run`,
//! `monitor`, `demo`), `bench.rs`, `hardware.rs` (`probe`, `record`,
//! `calibrate`) and `replay.rs`.

use crate::core::calibration::CalibrationError;
use crate::core::estimator::Method;
use crate::io::config::{Config, ConfigError};
use crate::io::offline::OfflineError;
use crate::io::recording::RecordingError;
use clap::{Args, Parser, Subcommand};
use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::{Path, PathBuf};

mod bench;
mod estimate;
mod eval;
mod flight_cal;
mod hardware;
mod replay;
mod service;

pub use bench::bench;
pub use estimate::estimate;
pub use eval::{eval, simulate};
pub use hardware::{calibrate, probe, record};
pub use replay::replay;
pub use service::{demo, monitor, run_service};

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
    /// The estimators when flow 1 is not known: a seeded flight and Table
    /// I cold, on the simulator or a variant of its physics.
    Blind(BlindArgs),
    /// The companion service: MAVLink to the autopilot, WIND_COV out.
    Run(RunArgs),
    /// A simulated vehicle, the service and a monitor, in one process.
    Demo(DemoArgs),
    /// Print WIND_COV and NAMED_VALUE_FLOAT from any sender.
    Monitor(MonitorArgs),
    /// Measure the service: latency, CPU, peak memory.
    Bench(BenchArgs),
    /// Scan the mux channels and report each Hall sensor.
    Probe(ProbeArgs),
    /// Write raw frames from the configured source to a recording CSV.
    Record(RecordArgs),
    /// The paper's calibration, step by step, into a calibration file.
    Calibrate(CalibrateArgs),
    /// The service against a recorded flight (.tlog), offline or served live.
    Replay(ReplayArgs),
}

/// `flowshadow replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The recorded MAVLink stream.
    #[arg(long, value_name = "FILE")]
    pub tlog: PathBuf,
    /// Drive the simulated array from the logged attitude and velocity (the default).
    #[arg(long, conflicts_with = "array")]
    pub sim: bool,
    /// A recording of the array instead of the simulated one, played by
    /// its stamps on the log's clock (`run --record-array`).
    #[arg(long, value_name = "rec.csv")]
    pub array: Option<PathBuf>,
    /// With --array: play the recording's first frame this many seconds
    /// after the log's first record instead of by its stamps (0: the first
    /// frames together, for recordings not on the log's clock).
    #[arg(long, value_name = "SECONDS", requires = "array", allow_hyphen_values = true)]
    pub array_offset: Option<f64>,
    /// Record the array frames the replay plays (simulated, or from
    /// --array) to this recording CSV, stamped on the log's clock.
    #[arg(long, value_name = "rec.csv")]
    pub record_array: Option<PathBuf>,
    /// The wind toward (north, east), m/s (default: the truth in the log).
    #[arg(long, value_name = "N,E", value_parser = parse_pair, allow_hyphen_values = true)]
    pub wind_ned: Option<[f64; 2]>,
    /// The config (estimator, service settings).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// A copy of the log with our WIND_COV frames inserted.
    #[arg(long, value_name = "out.tlog")]
    pub out: Option<PathBuf>,
    /// Our estimates as CSV.
    #[arg(long, value_name = "est.csv")]
    pub estimates: Option<PathBuf>,
    /// SVG plots of wind direction and speed over time.
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
    /// Play the recorded vehicle live on this connection instead (a stand-in autopilot).
    #[arg(long, value_name = "CONNECT")]
    pub serve: Option<String>,
    /// With --serve: pace relative to the recording.
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
}

/// `flowshadow probe`.
#[derive(Debug, Args)]
pub struct ProbeArgs {
    /// The config (`[sensor.i2c]`, `[array]` channels); default: /dev/i2c-1.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

/// `flowshadow record`.
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// The config (`[source]`, `[sensor]`, `[array]`).
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// The recording to write.
    #[arg(long, value_name = "rec.csv")]
    pub out: PathBuf,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    pub seconds: Option<f64>,
}

/// `flowshadow calibrate`: on the bench (the default: a wind tunnel, four
/// directions), the ground zero (`--zero`), or in flight (`--from-flight`).
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    /// The config (`[source]`, `[sensor]`, `[array]`); needed on the bench
    /// and with --zero, optional with --from-flight (its `[array]`,
    /// `[model]` and `[signal]`).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// The ground start: average the readings with no airflow (motors off,
    /// array covered) into the offsets of `--out` (kept, with its other
    /// readings moved along, when it exists; else a zero-only file).
    #[arg(long, conflicts_with = "from_flight")]
    pub zero: bool,
    /// In flight, no wind tunnel: solve the wind and every whisker's
    /// offset, matrix and speed scale from --tlog and --array.
    #[arg(long, requires_all = ["tlog", "array"])]
    pub from_flight: bool,
    /// With --from-flight: the flight's MAVLink log.
    #[arg(long, value_name = "flight.tlog")]
    pub tlog: Option<PathBuf>,
    /// With --from-flight: the array recording on the log's clock (`run
    /// --record-array`).
    #[arg(long, value_name = "rec.csv")]
    pub array: Option<PathBuf>,
    /// With --from-flight: a calibration to refine (a bench one, or a
    /// `--zero` file for the offsets); default: zero offsets, nominal axes.
    #[arg(long, value_name = "cal.toml")]
    pub start: Option<PathBuf>,
    /// With --from-flight: seconds of flight per wind value (0: one wind
    /// for the whole flight).
    #[arg(long, default_value_t = 0.0)]
    pub wind_window: f64,
    /// With --from-flight: the gusts' prior to start from, a share of the
    /// airflow (1 sigma per axis, 0.01..0.15). Each 0.1 s stretch's own
    /// airflow error, common to the whole array, is solved with it, then
    /// with the share the solved gusts show; 0 leaves the gusts to the
    /// whiskers' noise.
    #[arg(long, default_value_t = 0.1)]
    pub gust_share: f64,
    /// The calibration file to write.
    #[arg(long, value_name = "cal.toml")]
    pub out: PathBuf,
    /// Seconds averaged per step.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Flow speed of the directional steps, m/s (the paper's 5.5).
    #[arg(long, default_value_t = 5.5)]
    pub speed: f64,
    /// Then N turntable steps (the assembled array turned through 360 deg
    /// in one flow) for the fits' heading correction; 0: none.
    #[arg(long, default_value_t = 0)]
    pub turntable: usize,
}

/// `flowshadow bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Seconds per measurement.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// The simulated air: `flight` (one air mass) or `two_sources` (the
    /// drone's motion and a crossing wind, fit1 every frame).
    #[arg(long, default_value = "flight", value_parser = ["flight", "two_sources"])]
    pub mode: String,
    /// The vehicle stops sending its velocity (a GNSS outage) this many
    /// seconds into each part, which then measures `--seconds` after it:
    /// the blind fallback's cost (`--mode two_sources`: track2).
    #[arg(long, value_name = "SECONDS")]
    pub blind_after: Option<f64>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Soak instead: `run` as a child for SECONDS, printing its RSS, CPU
    /// and the largest WIND_COV gap at the start, every `--every` seconds
    /// and at the end (targets: RSS growth < 1 MB/h, no gap over 0.5 s).
    #[arg(long, value_name = "SECONDS")]
    pub soak: Option<f64>,
    /// Seconds between soak readings.
    #[arg(long, default_value_t = 60.0)]
    pub every: f64,
}

/// `flowshadow run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// The config TOML (see config/).
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Override `[link] connect`.
    #[arg(long, value_name = "STR")]
    pub connect: Option<String>,
    /// Override `[sim] wind_ned` (toward north, east, m/s).
    #[arg(long, value_name = "N,E", value_parser = parse_pair, allow_hyphen_values = true)]
    pub sim_wind_ned: Option<[f64; 2]>,
    /// Record everything received and sent to this tlog (flushed every 0.5 s).
    #[arg(long, value_name = "FILE")]
    pub record_tlog: Option<PathBuf>,
    /// Record the raw array frames (any source) to this recording CSV,
    /// stamped in UNIX us like the tlog (flushed every 0.5 s), for
    /// `replay --tlog --array`.
    #[arg(long, value_name = "rec.csv")]
    pub record_array: Option<PathBuf>,
}

/// `flowshadow demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// How long to fly, s.
    #[arg(long, default_value_t = 60)]
    pub seconds: u64,
    /// The wind toward (north, east), m/s.
    #[arg(long, value_name = "N,E", value_parser = parse_pair, default_value = "0,5", allow_hyphen_values = true)]
    pub wind_ned: [f64; 2],
    /// Seed of the simulated array.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Refining the calibration in flight, shown: the same flight flown
    /// as fast as the machine goes with the array's bench calibration,
    /// with a nominal one refined in flight (`[calibration]
    /// refine_in_flight`), and with the nominal one as it is; the wind
    /// error of each over time (use `--seconds 150` for the whole curve).
    #[arg(long)]
    pub refine: bool,
}

/// `flowshadow monitor`.
#[derive(Debug, Args)]
pub struct MonitorArgs {
    /// Connection string, e.g. udpin:0.0.0.0:14550.
    #[arg(long, value_name = "STR")]
    pub connect: String,
}

fn parse_pair(s: &str) -> Result<[f64; 2], String> {
    let v: Vec<&str> = s.split(',').collect();
    let bad = || format!("expected N,E in m/s (e.g. 0,5), got {s:?}");
    if v.len() != 2 {
        return Err(bad());
    }
    let a: f64 = v[0].trim().parse().map_err(|_| bad())?;
    let b: f64 = v[1].trim().parse().map_err(|_| bad())?;
    if !(a.is_finite() && b.is_finite()) {
        return Err(bad());
    }
    Ok([a, b])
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
    #[arg(long, default_value_t = EVAL_TRIALS)]
    pub trials: usize,
    /// Seed (printed).
    #[arg(long, default_value_t = EVAL_SEED)]
    pub seed: u64,
    /// Print the figures as JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Write SVG figures into this directory.
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
    /// Estimator settings (`[estimator]`, `[shadow]`, `[signal]`, `[fit]`)
    /// for the methods, and the simulator's physics (`[sim.params]`, all
    /// defaults if absent); the array is the paper's 2x2 whatever the file
    /// says.
    #[arg(long, value_name = "cfg.toml")]
    pub config: Option<PathBuf>,
    /// Only the paper's experiments and methods (sections 1-4): no fits.
    #[arg(long)]
    pub paper_only: bool,
    /// Also compare the 2x2, a 3x3 and a 7-whisker hexagon on the same flows.
    #[arg(long)]
    pub geometry: bool,
    /// Trials per cell of the geometry comparison.
    #[arg(long, default_value_t = EVAL_GEOMETRY_TRIALS)]
    pub geometry_trials: usize,
    /// Run the fits with the config's `[model]` instead of the wake fitted
    /// to this run's occlusion and spacing runs.
    #[arg(long)]
    pub config_model: bool,
    /// Opt-in, temporal: also run fit2 fitting the mean of its last N
    /// window-5 inputs (`[fit] average = N`), reported in its own block.
    #[arg(long, value_name = "N")]
    pub fit2_average: Option<usize>,
    /// Also print Table I cell by cell (each flow 1 heading, signed alpha
    /// and pair of speeds).
    #[arg(long)]
    pub per_cell: bool,
    /// Write the figures into this Markdown file's generated sections (the
    /// lines between `<!-- eval:begin NAME -->` and `<!-- eval:end -->`),
    /// keeping the rest: docs/evaluation.md is written with `eval
    /// --geometry --fit2-average 25 --markdown docs/evaluation.md`.
    #[arg(long, value_name = "FILE.md")]
    pub markdown: Option<PathBuf>,
}

/// `flowshadow blind`.
#[derive(Debug, Args)]
pub struct BlindArgs {
    /// Seed of the simulation (printed with the results).
    #[arg(long, default_value_t = EVAL_SEED)]
    pub seed: u64,
    /// Seeded flights (80 s each).
    #[arg(long, default_value_t = 4)]
    pub flights: usize,
    /// Passes over Table I's 48 set points, 1 s each.
    #[arg(long, default_value_t = 2)]
    pub repeats: usize,
    /// The simulator's physics: default, wide (wider, shallower wakes) or
    /// gusty (gusts 15 %, wobble 8 deg, jitter x2).
    #[arg(long, default_value = "default")]
    pub physics: String,
    /// Estimator settings and the simulator's base physics, as for `eval`.
    #[arg(long, value_name = "cfg.toml")]
    pub config: Option<PathBuf>,
    /// Print the report as JSON instead of tables.
    #[arg(long)]
    pub json: bool,
    /// Write the figure of the accuracy against the time since the loss
    /// (blind_since_loss.svg) into this directory.
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
}

/// `eval --trials`'s default.
const EVAL_TRIALS: usize = 20;
/// `eval --seed`'s default.
const EVAL_SEED: u64 = 1;
/// `eval --geometry-trials`'s default.
const EVAL_GEOMETRY_TRIALS: usize = 3;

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
    /// auto | single | method1 | method2 | fit0 | fit1 | fit2 | track2
    /// (default: the config's, else auto). method1 and fit1 need --phi1;
    /// track2 takes it while a row gives flow 1 and tracks on without.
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
    Method::parse(s).ok_or_else(|| {
        format!("unknown method {s:?}: expected auto, single, method1, method2, fit0, fit1, fit2 or track2")
    })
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
    #[error("{path}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A figure.
    #[error(transparent)]
    Plot(#[from] crate::io::plot::PlotError),
    /// Scenario.
    #[error(transparent)]
    Scenario(#[from] crate::sim::scenario::ScenarioError),
    /// The service.
    #[error(transparent)]
    Service(#[from] crate::service::ServiceError),
    /// The link.
    #[error(transparent)]
    Link(#[from] crate::link::LinkError),
    /// A replay.
    #[error(transparent)]
    Replay(#[from] crate::replay::ReplayError),
    /// Arguments that do not go together.
    #[error("{0}")]
    Usage(String),
    /// A Markdown file's generated sections (`eval --markdown`).
    #[error("{path}")]
    Markdown {
        /// The file.
        path: String,
        /// What is wrong with its sections.
        source: crate::eval::markdown::MarkdownError,
    },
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

/// Run a parsed command line.
pub fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command {
        Command::Estimate(a) => estimate(a),
        Command::Simulate(a) => simulate(a),
        Command::Eval(a) => eval(a),
        Command::Blind(a) => eval::blind(a),
        Command::Run(a) => run_service(a),
        Command::Demo(a) => demo(a),
        Command::Monitor(a) => monitor(a),
        Command::Bench(a) => bench(a),
        Command::Probe(a) => probe(a),
        Command::Record(a) => record(a),
        Command::Calibrate(a) => calibrate(a),
        Command::Replay(a) => replay(a),
    }
}

fn runtime() -> Result<tokio::runtime::Runtime, CliError> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|source| CliError::Io {
            path: "tokio runtime".into(),
            source,
        })
}

/// A token cancelled on SIGINT or SIGTERM.
fn signals() -> crate::service::CancellationToken {
    let token = crate::service::CancellationToken::new();
    let t = token.clone();
    tokio::spawn(async move {
        #[cfg(unix)]
        {
            let mut term = match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(s) => s,
                Err(_) => {
                    let _ = tokio::signal::ctrl_c().await;
                    t.cancel();
                    return;
                }
            };
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
        }
        #[cfg(not(unix))]
        let _ = tokio::signal::ctrl_c().await;
        tracing::info!("shutting down");
        t.cancel();
    });
    token
}
