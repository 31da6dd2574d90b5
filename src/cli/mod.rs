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
use crate::service::core::InUse;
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
    /// A recording of the array instead of the simulated one.
    #[arg(long, value_name = "rec.csv")]
    pub array: Option<PathBuf>,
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

/// `flowshadow calibrate`.
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    /// The config (`[source]`, `[sensor]`, `[array]`).
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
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
    #[arg(long, default_value_t = 3)]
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
    /// auto | single | method1 | method2 | fit0 | fit1 | fit2 (default: the
    /// config's, else auto). method1 and fit1 need --phi1.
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
        format!("unknown method {s:?}: expected auto, single, method1, method2, fit0, fit1 or fit2")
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
    Plot(#[from] crate::plot::PlotError),
    /// Scenario.
    #[error(transparent)]
    Scenario(#[from] crate::scenario::ScenarioError),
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

/// `flowshadow estimate`.
pub fn estimate(a: EstimateArgs) -> Result<(), CliError> {
    let config = load_config(a.config.as_deref())?;
    let calibration = Calibration::load(&a.calibration, &config.geometry)?;
    let method = a.method.unwrap_or(config.file.estimator.method);
    if method.name().starts_with("fit") {
        eprintln!("flowshadow estimate: {}", calibration.z_summary());
    }
    if method.needs_phi1() && a.phi1.is_none() {
        return Err(CliError::Usage(format!(
            "--method {} needs --phi1 phi1.csv",
            method.name()
        )));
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
        let files = crate::plot::eval_figures(&report, dir)?;
        for f in files {
            eprintln!("flowshadow: wrote {}", f.display());
        }
    }
    Ok(())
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

/// `flowshadow run`.
pub fn run_service(a: RunArgs) -> Result<(), CliError> {
    let mut config = load_config(Some(&a.config))?;
    if let Some(c) = a.connect {
        crate::config::check_connect(&c).map_err(|m| {
            CliError::Config(ConfigError::Value {
                path: "--connect".into(),
                message: m,
            })
        })?;
        config.file.link.connect = c;
    }
    if let Some(w) = a.sim_wind_ned {
        config.file.sim.wind_ned = w;
    }
    runtime()?.block_on(async {
        let shutdown = signals();
        let clock = crate::service::Clock::start();
        let tap = match &a.record_tlog {
            Some(p) => Some(tlog_tap(p)?),
            None => None,
        };
        let running = crate::service::spawn(&config, clock, shutdown.clone(), tap.clone())?;
        tracing::info!(
            "flowshadow run: link {}, method {}, source {:?}, wind at {} Hz ([output] wind_messages = {})",
            config.file.link.connect,
            config.file.service.method.name(),
            config.file.source.kind,
            config.file.service.wind_cov_hz,
            config.file.output.wind_messages.name()
        );
        let supervised = running.supervise(shutdown.clone()).await;
        if let Some(t) = tap {
            if let Ok(mut f) = t.lock() {
                // An empty frame is the recorder's cue to flush.
                f(0, &[]);
            }
        }
        supervised?;
        Ok(())
    })
}

/// A tap that writes every frame to a tlog, flushing at least every 0.5 s
/// (and on an empty frame).
fn tlog_tap(path: &Path) -> Result<crate::service::link_task::Tap, CliError> {
    let mut w = crate::tlog::TlogWriter::new(create(path)?);
    let mut last = std::time::Instant::now();
    let p = path.display().to_string();
    let mut failed = false;
    Ok(std::sync::Arc::new(std::sync::Mutex::new(
        move |t: u64, bytes: &[u8]| {
            let r = if bytes.is_empty() {
                w.flush()
            } else {
                w.write_frame(t, bytes).and_then(|_| {
                    if last.elapsed() >= std::time::Duration::from_millis(500) {
                        last = std::time::Instant::now();
                        w.flush()
                    } else {
                        Ok(())
                    }
                })
            };
            if let Err(e) = r {
                if !failed {
                    tracing::error!("recording {p}: {e}");
                    failed = true;
                }
            }
        },
    )))
}

/// `flowshadow monitor`.
pub fn monitor(a: MonitorArgs) -> Result<(), CliError> {
    runtime()?.block_on(async {
        let shutdown = signals();
        let link = crate::link::MavlinkTransport::connect(&a.connect).await?;
        eprintln!("flowshadow monitor: listening on {}", a.connect);
        crate::monitor::run(link, shutdown, |line| println!("{line}")).await?;
        Ok(())
    })
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// `flowshadow demo`.
pub fn demo(a: DemoArgs) -> Result<(), CliError> {
    use crate::link::codec::Incoming;
    runtime()?.block_on(async {
        let shutdown = signals();
        let vcfg = crate::vehicle::VehicleConfig {
            wind_ned: a.wind_ned,
            ..Default::default()
        };
        let io = |source| CliError::Io {
            path: "127.0.0.1:0".into(),
            source,
        };
        let mut vehicle = crate::vehicle::spawn("127.0.0.1:0", vcfg, shutdown.clone()).await.map_err(io)?;
        let mut config = Config::default_config();
        config.file.link.connect = format!("udpout:{}", vehicle.addr);
        config.file.sim.wind_ned = a.wind_ned;
        config.file.sim.seed = a.seed;
        let clock = crate::service::Clock::start();
        let running = crate::service::spawn(&config, clock, shutdown.clone(), None)?;
        let w = nalgebra::Vector2::new(a.wind_ned[0], a.wind_ned[1]);
        println!(
            "flowshadow demo: simulated vehicle on udp {}, wind {:.1} m/s from {:.0} deg, array seed {}, {} s",
            vehicle.addr,
            w.norm(),
            crate::frames::from_deg(&w),
            a.seed,
            a.seconds
        );
        println!("   t  vehicle            true wind          estimated (monitor)         method");
        let (mut dir_err, mut spd_err) = (vec![], vec![]);
        let (mut covs, mut method) = (0u64, f32::NAN);
        let mut latest: Option<nalgebra::Vector2<f64>> = None;
        let mut acc = f32::NAN;
        let mut tick = tokio::time::interval(std::time::Duration::from_secs(1));
        tick.tick().await;
        for s in 1..=a.seconds {
            tokio::select! {
                _ = shutdown.cancelled() => break,
                _ = tick.tick() => {}
            }
            while let Ok((_, raw)) = vehicle.received.try_recv() {
                match crate::link::codec::decode(&raw) {
                    Incoming::WindCov(c) => {
                        covs += 1;
                        let e = nalgebra::Vector2::new(c.wind_x as f64, c.wind_y as f64);
                        latest = Some(e);
                        acc = c.horiz_accuracy;
                        if s > 8 {
                            let d = crate::angle::diff_deg(crate::frames::from_deg(&e), crate::frames::from_deg(&w));
                            dir_err.push(d.abs());
                            spd_err.push((e.norm() - w.norm()).abs());
                        }
                    }
                    Incoming::NamedValue { name, value } if name == "FS_METHOD" => method = value,
                    _ => {}
                }
            }
            let t = *vehicle.truth.borrow();
            let course = t.v_ned.y.atan2(t.v_ned.x).to_degrees().rem_euclid(360.0);
            let est = match latest {
                Some(e) => format!("{:4.1} m/s from {:3.0} (+-{:.1})", e.norm(), crate::frames::from_deg(&e), acc),
                None => "      (none yet)       ".into(),
            };
            let m = InUse::from_code(method).map_or("-", |m| m.name());
            println!(
                "{s:4}  {:3.1} m/s to {:3.0}   {:4.1} m/s from {:3.0}   {est}   {m}",
                t.v_ned.norm(), course, w.norm(), crate::frames::from_deg(&w)
            );
        }
        shutdown.cancel();
        let _ = tokio::time::timeout(std::time::Duration::from_secs(1), running.join()).await;
        let n = dir_err.len();
        println!();
        println!(
            "summary: {covs} WIND_COV received ({:.1} Hz); after 8 s, {n} scored: direction error median {:.1} deg, p90 {:.1} deg; speed error median {:.2} m/s, p90 {:.2} m/s",
            covs as f64 / a.seconds.max(1) as f64,
            percentile(&mut dir_err.clone(), 0.5),
            percentile(&mut dir_err, 0.9),
            percentile(&mut spd_err.clone(), 0.5),
            percentile(&mut spd_err, 0.9)
        );
        Ok(())
    })
}

/// `flowshadow bench`.
pub fn bench(a: BenchArgs) -> Result<(), CliError> {
    if !(a.seconds.is_finite() && a.seconds >= 1.0) {
        return Err(CliError::Usage("--seconds must be at least 1".into()));
    }
    let exe = std::env::current_exe().ok();
    if let Some(secs) = a.soak {
        return soak(secs, a.every, a.json, exe);
    }
    let mode = match a.mode.as_str() {
        "two_sources" => crate::config::SimMode::TwoSources,
        _ => crate::config::SimMode::Flight,
    };
    let r = runtime()?
        .block_on(crate::bench::run(a.seconds, exe, mode))
        .map_err(|source| CliError::Io {
            path: "bench".into(),
            source,
        })?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r).expect("serialises"));
        return Ok(());
    }
    let opt = |v: Option<f64>, unit: &str| {
        v.map(|x| format!("{x:.2} {unit}"))
            .unwrap_or_else(|| "n/a".into())
    };
    println!(
        "flowshadow bench ({} s per part, sim mode {}, method in use {})",
        a.seconds,
        r.mode,
        r.method.unwrap_or("none")
    );
    println!(
        "  latency, array frame to WIND_COV: p50 {} us, p99 {} us over {} WIND_COVs (target < 1000 us)",
        r.latency_p50_us, r.latency_p99_us, r.samples
    );
    println!(
        "  `run` with the sim source at 100 Hz, telemetry at 50 Hz: CPU {} of one core (target < 2 %), peak RSS {} (target < 20 MB)",
        opt(r.cpu_percent, "%"),
        opt(r.peak_rss_mb, "MB")
    );
    Ok(())
}

fn soak(secs: f64, every: f64, json: bool, exe: Option<std::path::PathBuf>) -> Result<(), CliError> {
    if !(secs.is_finite() && secs >= 10.0) {
        return Err(CliError::Usage("--soak must be at least 10 seconds".into()));
    }
    if !(every.is_finite() && every >= 1.0) {
        return Err(CliError::Usage("--every must be at least 1 second".into()));
    }
    let exe = exe.ok_or_else(|| CliError::Usage("cannot find this executable to run as the child".into()))?;
    if !json {
        println!("flowshadow bench --soak {secs}: `run` with the sim source at 100 Hz, telemetry at 50 Hz, readings every {every} s");
        println!(
            "{:>8}  {:>9}  {:>6}  {:>9}  {:>11}",
            "t (s)", "RSS (kB)", "CPU %", "WIND_COVs", "max gap (s)"
        );
    }
    let r = runtime()?
        .block_on(crate::bench::soak(secs, every, exe, |s| {
            if !json {
                println!(
                    "{:>8.0}  {:>9}  {:>6.2}  {:>9}  {:>11.3}",
                    s.t_s, s.rss_kb, s.cpu_percent, s.wind_covs, s.max_gap_s
                );
            }
        }))
        .map_err(|source| CliError::Io {
            path: "bench --soak".into(),
            source,
        })?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r).expect("serialises"));
        return Ok(());
    }
    let verdict = |ok: bool| if ok { "ok" } else { "OVER TARGET" };
    let last = r.samples.last().map_or(0.0, |s| s.t_s);
    let growth = if last >= 3600.0 {
        let per_h = r.rss_growth_mb / (last / 3600.0);
        format!("{per_h:+.3} MB/h (target < 1: {})", verdict(per_h < 1.0))
    } else {
        "(run --soak 3600 to judge the 1 MB/h target)".to_string()
    };
    println!(
        "  RSS {:+.3} MB from the first reading to the last {growth}; over the second half {:+.3} MB/h",
        r.rss_growth_mb, r.rss_slope_mb_per_h
    );
    println!(
        "  largest WIND_COV gap {:.3} s (target <= 0.5: {}); WIND_COV {:.2} Hz",
        r.max_gap_s,
        verdict(r.max_gap_s <= 0.5),
        r.wind_cov_hz
    );
    Ok(())
}

/// `flowshadow probe`.
pub fn probe(a: ProbeArgs) -> Result<(), CliError> {
    let config = load_config(a.config.as_deref())?;
    let i2c = &config.file.sensor.i2c;
    #[cfg(target_os = "linux")]
    {
        let pc = crate::sensor::array::ProbeConfig {
            mux_address: i2c.mux_address,
            sensor: i2c.reader_config().sensor,
            ..Default::default()
        };
        let report = crate::sensor::array::probe_linux(&i2c.bus, Some(&config.geometry), &pc)
            .map_err(|e| CliError::Usage(format!("{}: {e}", i2c.bus)))?;
        print!("{report}");
        if !report.ok() {
            return Err(CliError::Usage("probe found problems (see above)".into()));
        }
        Ok(())
    }
    #[cfg(not(target_os = "linux"))]
    Err(CliError::Usage(format!("probe needs Linux I2C ({})", i2c.bus)))
}

/// `flowshadow record`.
pub fn record(a: RecordArgs) -> Result<(), CliError> {
    let config = load_config(Some(&a.config))?;
    if let Some(s) = a.seconds {
        if !(s.is_finite() && s > 0.0) {
            return Err(CliError::Usage("--seconds must be positive".into()));
        }
    }
    let mut w =
        crate::recording::ArrayWriter::new(create(&a.out)?, &config.geometry).map_err(OfflineError::Write)?;
    w.comment(&format!(
        "flowshadow record, source {:?}",
        config.file.source.kind
    ))
    .map_err(OfflineError::Write)?;
    runtime()?.block_on(async {
        let shutdown = signals();
        let clock = crate::service::Clock::start();
        let (tx, mut rx) = tokio::sync::mpsc::channel(1024);
        let (ev_tx, mut ev_rx) = tokio::sync::mpsc::channel::<String>(64);
        let (_state_tx, state_rx) = tokio::sync::watch::channel(None);
        let mut tasks = vec![];
        crate::service::spawn_source(&config, clock, tx, ev_tx, state_rx, &shutdown, &mut tasks)?;
        let deadline = a
            .seconds
            .map(|s| tokio::time::Instant::now() + std::time::Duration::from_secs_f64(s));
        let sleep = async {
            match deadline {
                Some(d) => tokio::time::sleep_until(d).await,
                None => std::future::pending().await,
            }
        };
        tokio::pin!(sleep);
        // Flushed and synced every 0.5 s: a crash or power cut loses less than 1 s.
        let mut flush = tokio::time::interval(std::time::Duration::from_millis(500));
        let mut n = 0u64;
        loop {
            tokio::select! {
                _ = shutdown.cancelled() => break,
                _ = &mut sleep => break,
                _ = flush.tick() => {
                    // Flushed and synced: on disk, not only in the page cache.
                    w.flush().map_err(OfflineError::Write)?;
                    w.inner_mut().get_ref().sync_data().map_err(OfflineError::Write)?;
                }
                Some(e) = ev_rx.recv() => eprintln!("flowshadow: {e}"),
                f = rx.recv() => match f {
                    Some(f) => { w.write(&f).map_err(OfflineError::Write)?; n += 1; }
                    None => break,
                },
            }
        }
        shutdown.cancel();
        w.flush().map_err(OfflineError::Write)?;
        eprintln!("flowshadow: recorded {n} frames to {}", a.out.display());
        Ok(())
    })
}

/// Hardware (or replay) steps: the user sets the flow and presses Enter.
struct PromptSteps {
    rt: tokio::runtime::Runtime,
    rx: tokio::sync::mpsc::Receiver<crate::pipeline::Frame>,
    _shutdown: crate::service::CancellationToken,
}

impl crate::calibrate::StepSource for PromptSteps {
    fn prepare(&mut self, step: crate::calibrate::Step, speed: f64) -> Result<(), String> {
        eprintln!(
            "\nNext: {}. Press Enter when it is steady.",
            step.instruction(speed)
        );
        let mut line = String::new();
        match std::io::stdin().read_line(&mut line) {
            Ok(0) => Err("calibrate needs an interactive terminal (standard input closed)".into()),
            Ok(_) => {
                // Drop what came while waiting.
                while self.rx.try_recv().is_ok() {}
                Ok(())
            }
            Err(e) => Err(format!("reading standard input: {e}")),
        }
    }

    fn collect(
        &mut self,
        n: usize,
        progress: &mut dyn FnMut(usize),
    ) -> Result<Vec<crate::pipeline::Frame>, String> {
        let mut out = Vec::with_capacity(n);
        while out.len() < n {
            match self.rt.block_on(self.rx.recv()) {
                Some(f) => {
                    out.push(f);
                    progress(out.len());
                }
                None => return Err("the source stopped".into()),
            }
        }
        Ok(out)
    }
}

/// `flowshadow calibrate`.
pub fn calibrate(a: CalibrateArgs) -> Result<(), CliError> {
    use crate::config::SourceKind;
    let config = load_config(Some(&a.config))?;
    if !(a.seconds.is_finite() && a.seconds > 0.0 && a.speed.is_finite() && a.speed > 0.0) {
        return Err(CliError::Usage("--seconds and --speed must be positive".into()));
    }
    let min_tt = 4 * crate::turntable::HARMONICS;
    if a.turntable != 0 && a.turntable < min_tt {
        return Err(CliError::Usage(format!(
            "--turntable needs at least {min_tt} steps (or 0 for none), got {}",
            a.turntable
        )));
    }
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg:>8} [{bar:40}] {pos}/{len}")
            .expect("template")
            .progress_chars("=> "),
    );
    let mut on_progress = |step: crate::calibrate::Step, k: usize, n: usize| {
        bar.set_length(n as u64);
        bar.set_message(format!("{step:?}"));
        bar.set_position(k as u64);
    };
    let report = |l: &str| eprintln!("flowshadow calibrate: {l}");
    let (mut source, rate): (Box<dyn crate::calibrate::StepSource>, f64) = match config.file.source.kind {
        SourceKind::Sim => {
            let s = &config.file.sim;
            eprintln!(
                "flowshadow calibrate: simulated array (seed {}): each step's flow is set automatically",
                s.seed
            );
            let sim = crate::sim::ArraySim::new(config.geometry.clone(), s.params, s.seed);
            (Box::new(crate::calibrate::SimSteps::new(sim)), s.params.rate_hz)
        }
        kind => {
            let rt = runtime()?;
            let shutdown = crate::service::CancellationToken::new();
            let (tx, rx) = tokio::sync::mpsc::channel(4096);
            let (ev_tx, _ev_rx) = tokio::sync::mpsc::channel::<String>(64);
            let (_state_tx, state_rx) = tokio::sync::watch::channel(None);
            let mut tasks = vec![];
            let _guard = rt.enter();
            crate::service::spawn_source(
                &config,
                crate::service::Clock::start(),
                tx,
                ev_tx,
                state_rx,
                &shutdown,
                &mut tasks,
            )?;
            let rate = match kind {
                SourceKind::I2c => config.file.sensor.i2c.rate_hz,
                _ => config.file.source.rate_hz,
            };
            drop(_guard);
            (
                Box::new(PromptSteps {
                    rt,
                    rx,
                    _shutdown: shutdown,
                }),
                rate,
            )
        }
    };
    let mut file = crate::calibrate::run(
        source.as_mut(),
        &config.geometry,
        a.speed,
        a.seconds,
        rate,
        report,
        &mut on_progress,
    )
    .map_err(|e| CliError::Usage(format!("calibrate: {e}")))?;
    if let Ok(c) = Calibration::from_file(&file, &config.geometry) {
        report(&c.z_summary());
    }
    let write = |file: &crate::calibration::CalibrationFile| {
        std::fs::write(&a.out, file.to_toml()).map_err(|source| CliError::Io {
            path: a.out.display().to_string(),
            source,
        })
    };
    if a.turntable > 0 {
        // The paper's calibration is kept whatever the turntable does.
        write(&file)?;
        eprintln!(
            "flowshadow calibrate: wrote the paper's calibration to {}; now the turntable",
            a.out.display()
        );
        crate::calibrate::run_turntable(
            source.as_mut(),
            &config.geometry,
            &mut file,
            a.turntable,
            a.seconds,
            rate,
            report,
            &mut on_progress,
        )
        .map_err(|e| {
            CliError::Usage(format!(
                "calibrate: turntable: {e} ({} keeps the paper's calibration)",
                a.out.display()
            ))
        })?;
    }
    bar.finish_and_clear();
    write(&file)?;
    eprintln!("flowshadow calibrate: wrote {}", a.out.display());
    Ok(())
}

fn fmt_score(name: &str, s: &crate::replay::Score) -> String {
    let conv = s
        .converge_s
        .map(|c| format!("{c:.1} s"))
        .unwrap_or_else(|| "never".into());
    format!(
        "  {name:<18} {:>5}  {:>8.1} {:>6.1}   {:>8.2} {:>6.2}   {conv:>9}",
        s.n, s.dir_median, s.dir_p90, s.speed_median, s.speed_p90
    )
}

/// `flowshadow replay`.
pub fn replay(a: ReplayArgs) -> Result<(), CliError> {
    let config = load_config(a.config.as_deref())?;
    if let Some(connect) = &a.serve {
        if !(a.rate.is_finite() && a.rate > 0.0) {
            return Err(CliError::Usage("--rate must be positive".into()));
        }
        let flight = crate::replay::load(&a.tlog)?;
        return runtime()?.block_on(async {
            let shutdown = signals();
            let (log_s, n) = (
                flight
                    .span()
                    .map(|s| s.1.saturating_sub(s.0) as f64 / 1e6)
                    .unwrap_or(0.0),
                flight.records.len(),
            );
            let received = match connect.strip_prefix("udpin:") {
                Some(addr) => {
                    let t = crate::replay::UdpServe::bind(addr)
                        .await
                        .map_err(|source| CliError::Io {
                            path: addr.into(),
                            source,
                        })?;
                    let at = t.local_addr().map_err(|source| CliError::Io {
                        path: addr.into(),
                        source,
                    })?;
                    println!(
                        "serving {} ({n} records, {log_s:.1} s) on udp {at}",
                        a.tlog.display()
                    );
                    use std::io::Write as _;
                    let _ = std::io::stdout().flush();
                    crate::replay::serve(&t, &flight, a.rate, shutdown).await
                }
                None => {
                    let t = crate::link::MavlinkTransport::connect(connect).await?;
                    println!(
                        "serving {} ({n} records, {log_s:.1} s) on {connect}",
                        a.tlog.display()
                    );
                    crate::replay::serve(&t, &flight, a.rate, shutdown).await
                }
            };
            println!("served; received {received} frames");
            Ok(())
        });
    }
    let report = crate::replay::run(crate::replay::ReplayOptions {
        tlog: a.tlog.clone(),
        array: a.array.clone(),
        wind_ned: a.wind_ned,
        config,
    })?;
    let st = &report.flight.stats;
    println!(
        "flowshadow replay: {}: {:.1} s of log, {} records (vehicle system {})",
        a.tlog.display(),
        report.log_s,
        st.records,
        report.flight.system
    );
    for p in st.problems() {
        println!("  skipped: {p}");
    }
    match report.truth {
        Some((w, src)) => println!(
            "truth: {:.2} m/s from {:.1} deg ({src}); the array {}",
            w.norm(),
            crate::frames::from_deg(&w),
            if a.array.is_some() {
                "from the recording"
            } else {
                "simulated in that wind"
            }
        ),
        None => println!("truth: none in the log (give --wind-ned); the array simulated in calm air"),
    }
    println!("{} WIND_COV from flowshadow", report.ours.len());
    if let Some((ours, theirs)) = &report.scores {
        let window = report
            .flight
            .armed()
            .map(|(a, b)| format!("the armed part, {:.1} s", b.saturating_sub(a) as f64 / 1e6))
            .unwrap_or_else(|| "the whole log".into());
        println!("scored over {window}:");
        println!(
            "  {:<18} {:>5}  {:>8} {:>6}   {:>8} {:>6}   {:>9}",
            "", "n", "dir med", "p90", "spd med", "p90", "converged"
        );
        println!("{}", fmt_score("flowshadow", ours));
        match theirs {
            Some(t) => println!("{}", fmt_score(report.theirs.1, t)),
            None if !report.theirs.0.is_empty() => println!(
                "  {} ({} messages) not scored: the log holds no truth for the autopilot's own wind",
                report.theirs.1,
                report.theirs.0.len()
            ),
            None => {}
        }
        println!("  (direction error in deg, speed error in m/s; converged = 5 s rolling median errors within 10 deg and 1 m/s from then on)");
    }
    println!(
        "replayed {:.1} s of log in {:.2} s: {:.0}x real time",
        report.log_s,
        report.wall_s,
        report.log_s / report.wall_s.max(1e-9)
    );
    if let Some(p) = &a.estimates {
        let mut w = create(p)?;
        let io = |source| CliError::Io {
            path: p.display().to_string(),
            source,
        };
        writeln!(
            w,
            "time_us,method,wind_n_mps,wind_e_mps,speed_mps,from_deg,accuracy_mps"
        )
        .map_err(io)?;
        for e in &report.ours {
            let m = InUse::from_code(e.method).map_or("", |m| m.name());
            writeln!(
                w,
                "{},{m},{:.3},{:.3},{:.3},{:.1},{:.3}",
                e.time_us,
                e.wind_ne.x,
                e.wind_ne.y,
                e.wind_ne.norm(),
                crate::frames::from_deg(&e.wind_ne),
                e.accuracy
            )
            .map_err(io)?;
        }
        w.flush().map_err(io)?;
        println!("wrote {}", p.display());
    }
    if let Some(p) = &a.out {
        let log = open(&a.tlog)?;
        let frames = report.ours.iter().map(|e| (e.time_us, e.frame.clone()));
        let m =
            crate::tlog::insert_frames(log, frames, create(p)?).map_err(crate::replay::ReplayError::from)?;
        println!(
            "wrote {}: {} records copied, {} WIND_COV inserted",
            p.display(),
            m.copied,
            m.inserted
        );
    }
    if let Some(dir) = &a.plot {
        let t0 = report.flight.span().map(|s| s.0).unwrap_or(0);
        let rel = |t: u64| t.saturating_sub(t0) as f64 / 1e6;
        let ours: Vec<_> = report.ours.iter().map(|e| (rel(e.time_us), e.wind_ne)).collect();
        let theirs: Vec<_> = report.theirs.0.iter().map(|(t, w)| (rel(*t), *w)).collect();
        for f in crate::plot::replay_figures(dir, report.truth.map(|t| t.0), &ours, &theirs, report.theirs.1)?
        {
            println!("wrote {}", f.display());
        }
    }
    Ok(())
}
