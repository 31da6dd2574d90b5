//! The companion service (`flowshadow run`): tasks around the pure [`core`].
//!
//! - **link**: owns the MAVLink connection and reconnects with backoff; hands
//!   every valid frame, stamped with its arrival time, to the engine, and
//!   sends what the engine queues.
//! - **source**: produces array frames (sim, replay, hardware).
//! - **engine**: owns the [`core::Core`], feeds it frames and telemetry in
//!   arrival order, and schedules HEARTBEAT (1 Hz), WIND_COV (its rate, sent
//!   as soon as an estimate completes the period), NAMED_VALUE_FLOATs,
//!   SET_MESSAGE_INTERVAL requests (repeated until the stream arrives;
//!   [`requests`]),
//!   STATUSTEXT on state changes, and the opt-in
//!   MAV_CMD_EXTERNAL_WIND_ESTIMATE.
//!
//! Every task selects on one [`CancellationToken`]; `main` wires it to
//! SIGINT and SIGTERM. Time is the companion's monotonic clock in
//! microseconds from the service's start ([`Clock`]), `tokio::time` based so
//! tests can run paused.

pub mod core;
pub mod engine;
pub mod external;
pub mod hardware;
pub mod link_task;
pub mod monitor;
pub mod recorder;
pub mod refined;
pub mod requests;
pub mod source;
pub mod telemetry;
pub mod texts;
pub mod whiskers;

pub use tokio_util::sync::CancellationToken;

/// The service clock: microseconds since the service started.
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    start: tokio::time::Instant,
}

impl Clock {
    /// A clock starting now.
    pub fn start() -> Self {
        Self {
            start: tokio::time::Instant::now(),
        }
    }

    /// The start as a `std` instant (for the I2C thread's clock).
    pub fn origin(&self) -> std::time::Instant {
        self.start.into_std()
    }

    /// Microseconds since the start.
    pub fn now_us(&self) -> u64 {
        self.start.elapsed().as_micros() as u64
    }
}

impl Default for Clock {
    fn default() -> Self {
        Self::start()
    }
}

use crate::core::calibration::{Calibration, CalibrationError};
use crate::io::config::{Config, SourceKind};
use crate::link::{Link, LinkError, Raw, Transport};
use engine::{Engine, Snapshot};
use link_task::Tap;
use source::Source;
use std::future::Future;
use tokio::sync::{mpsc, watch};

/// Why the service could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The calibration.
    #[error("calibration: {0}")]
    Calibration(#[from] CalibrationError),
    /// A setting the service needs.
    #[error("{0}")]
    Config(String),
    /// A task of the running service ended or panicked before shutdown.
    #[error("{0}")]
    TaskEnded(String),
}

/// What the service records, both optional: `run --record-tlog` and
/// `--record-array`.
#[derive(Default)]
pub struct Recorders {
    /// Every MAVLink frame read and sent (the tlog recorder).
    pub tlog: Option<Tap>,
    /// Every array frame the engine takes in ([`recorder::ArrayRecorder`]).
    pub array: Option<Box<dyn recorder::FrameTap>>,
}

impl Recorders {
    /// Only the tlog's, if any.
    pub fn tlog(tap: Option<Tap>) -> Self {
        Self {
            tlog: tap,
            array: None,
        }
    }
}

/// A running service.
pub struct Running {
    /// What the engine shows.
    pub snapshot: watch::Receiver<Snapshot>,
    /// The engine's view of the vehicle (the held autopilot's telemetry,
    /// interpolated), as the sim source follows it.
    pub vehicle: watch::Receiver<Option<crate::service::telemetry::VehicleState>>,
    /// MAVLink 2 signing, when a key is configured (its count of frames
    /// dropped).
    pub signing: Option<std::sync::Arc<crate::link::signing::Signing>>,
    /// The tasks.
    pub tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Running {
    /// Wait for every task to end (after shutdown).
    pub async fn join(self) {
        for t in self.tasks {
            let _ = t.await;
        }
    }

    /// Run until `shutdown`, or until a task ends or panics first: then
    /// shut the rest down and say which, so `run` exits non-zero and
    /// systemd (`Restart=on-failure`) restarts the service instead of
    /// leaving a process that sends nothing.
    pub async fn supervise(self, shutdown: CancellationToken) -> Result<(), ServiceError> {
        let (tx, mut rx) = mpsc::channel::<String>(self.tasks.len().max(1));
        let mut waiting = vec![];
        for (i, t) in self.tasks.into_iter().enumerate() {
            let tx = tx.clone();
            waiting.push(tokio::spawn(async move {
                let why = match t.await {
                    Ok(()) => format!("task {i} ended"),
                    Err(e) if e.is_panic() => format!("task {i} panicked"),
                    Err(_) => format!("task {i} was cancelled"),
                };
                let _ = tx.send(why).await;
            }));
        }
        drop(tx);
        let failed = tokio::select! {
            biased;
            _ = shutdown.cancelled() => None,
            why = rx.recv() => why,
        };
        // A task that ended because shutdown began is no failure.
        let failed = failed.filter(|_| !shutdown.is_cancelled());
        if failed.is_some() {
            shutdown.cancel();
        }
        // Every task gets 1 s to stop.
        let _ = tokio::time::timeout(std::time::Duration::from_secs(1), async {
            for w in waiting {
                let _ = w.await;
            }
        })
        .await;
        match failed {
            None => Ok(()),
            Some(why) => Err(ServiceError::TaskEnded(format!(
                "{why} before shutdown: stopping so a supervisor can restart the service"
            ))),
        }
    }
}

/// Start the service on the configured connection.
pub fn spawn(
    config: &Config,
    clock: Clock,
    shutdown: CancellationToken,
    record: Recorders,
) -> Result<Running, ServiceError> {
    let address = config.file.link.connect.clone();
    let target = (config.file.link.target_system, config.file.link.target_component);
    spawn_with(config, clock, shutdown, record, move || {
        let a = address.clone();
        async move { Link::open(&a, target).await }
    })
}

/// Start the service on any transport (tests, replays).
pub fn spawn_with<T, F, Fut>(
    config: &Config,
    clock: Clock,
    shutdown: CancellationToken,
    record: Recorders,
    connect: F,
) -> Result<Running, ServiceError>
where
    T: Transport + 'static,
    F: FnMut() -> Fut + Send + 'static,
    Fut: Future<Output = Result<T, LinkError>> + Send + 'static,
{
    let cfg = config.clone();
    spawn_with_source(config, clock, shutdown, record, connect, move |s| {
        spawn_source(&cfg, clock, s.frames, s.events, s.vehicle, s.shutdown, s.tasks)
    })
}

/// What a source is started with ([`spawn_with_source`]).
pub struct SourceStart<'a> {
    /// Where its frames go.
    pub frames: mpsc::Sender<crate::core::pipeline::Frame>,
    /// Its messages, each sent as a STATUSTEXT.
    pub events: mpsc::Sender<String>,
    /// The engine's view of the vehicle (the sim source follows it).
    pub vehicle: watch::Receiver<Option<crate::service::telemetry::VehicleState>>,
    /// The service's shutdown.
    pub shutdown: &'a CancellationToken,
    /// Where its tasks go, to be supervised.
    pub tasks: &'a mut Vec<tokio::task::JoinHandle<()>>,
}

/// Start the service on any transport with any array source: `source`
/// starts it, and returns the calibration of its whiskers when it knows
/// it (the sim); `[service] calibration` is loaded otherwise, or when it
/// is given (with the sim too). Tests run
/// the I2C source over a mocked bus this way
/// ([`hardware::spawn_i2c_with`]).
pub fn spawn_with_source<T, F, Fut, S>(
    config: &Config,
    clock: Clock,
    shutdown: CancellationToken,
    record: Recorders,
    connect: F,
    source: S,
) -> Result<Running, ServiceError>
where
    T: Transport + 'static,
    F: FnMut() -> Fut + Send + 'static,
    Fut: Future<Output = Result<T, LinkError>> + Send + 'static,
    S: FnOnce(SourceStart<'_>) -> Result<Option<Calibration>, ServiceError>,
{
    let l = &config.file.link;
    let signing = match &l.signing_key_file {
        Some(path) => {
            let key = crate::link::signing::read_key(path)
                .map_err(|e| ServiceError::Config(format!("[link] signing_key_file: {e}")))?;
            tracing::info!(
                "link: MAVLink 2 signing on; {}",
                if l.require_signed {
                    "unsigned frames dropped"
                } else {
                    "unsigned frames accepted"
                }
            );
            Some(std::sync::Arc::new(crate::link::signing::Signing::new(
                key,
                0,
                l.require_signed,
            )))
        }
        None => None,
    };
    let (frames_tx, frames_rx) = mpsc::channel(256);
    let (in_tx, in_rx) = mpsc::channel::<(u64, Raw)>(1024);
    let (out_tx, out_rx) = mpsc::channel::<Raw>(256);
    let (ev_tx, ev_rx) = mpsc::channel::<String>(64);
    let (state_tx, state_rx) = watch::channel(None);
    let mut tasks = vec![];
    let started = source(SourceStart {
        frames: frames_tx,
        events: ev_tx,
        vehicle: state_rx,
        shutdown: &shutdown,
        tasks: &mut tasks,
    })?;
    let calibration = match (started, &config.file.service.calibration) {
        // The sim's own calibration, unless a file is given: a calibration
        // to try on the simulated array (a nominal one to refine).
        (Some(c), None) => c,
        (Some(_), Some(path)) => {
            tracing::info!("the sim source's whiskers read through [service] calibration {path}, not their own bench calibration");
            Calibration::load(std::path::Path::new(path), &config.geometry)?
        }
        (None, _) => {
            let path = config.file.service.calibration.as_ref().ok_or_else(|| {
                ServiceError::Config("[service] calibration is needed with a non-sim source".into())
            })?;
            Calibration::load(std::path::Path::new(path), &config.geometry)?
        }
    };
    tracing::info!("calibration: {}", calibration.z_summary());
    let core = core::Core::new(config, calibration);
    let (mut engine, snapshot, engine_state) = Engine::new(config, core, clock, out_tx);
    if let Some(tap) = record.array {
        engine.tap_frames(tap);
    }
    let vehicle = engine_state.clone();
    // The sim source follows the engine's view of the vehicle.
    tasks.push(tokio::spawn(forward_state(
        engine_state,
        state_tx,
        shutdown.clone(),
    )));
    let backoff = std::time::Duration::from_secs_f64(config.file.link.reconnect_max_s);
    tasks.push(tokio::spawn(link_task::run(
        connect,
        clock,
        in_tx,
        out_rx,
        link_task::LinkOptions {
            recorder: record.tlog,
            backoff_max: backoff,
            signing: signing.clone(),
        },
        shutdown.clone(),
    )));
    tasks.push(tokio::spawn(engine.run(frames_rx, in_rx, ev_rx, shutdown)));
    Ok(Running {
        snapshot,
        vehicle,
        signing,
        tasks,
    })
}

/// Start the configured array source. The sim source returns the
/// calibration of its simulated whiskers; the others `None`.
pub fn spawn_source(
    config: &Config,
    clock: Clock,
    frames_tx: mpsc::Sender<crate::core::pipeline::Frame>,
    ev_tx: mpsc::Sender<String>,
    state_rx: watch::Receiver<Option<crate::service::telemetry::VehicleState>>,
    shutdown: &CancellationToken,
    tasks: &mut Vec<tokio::task::JoinHandle<()>>,
) -> Result<Option<Calibration>, ServiceError> {
    match config.file.source.kind {
        SourceKind::Sim => {
            let (src, cal) = source::SimSource::new(config, clock, state_rx)?;
            tasks.push(tokio::spawn(src.run(frames_tx, ev_tx, shutdown.clone())));
            return Ok(Some(cal));
        }
        SourceKind::Replay => {
            let p = config.file.source.path.clone().ok_or_else(|| {
                ServiceError::Config("[source] path (the recording) is needed with kind = \"replay\"".into())
            })?;
            let src = source::ReplaySource::new(&p, config, clock);
            tasks.push(tokio::spawn(src.run(frames_tx, ev_tx, shutdown.clone())));
        }
        SourceKind::I2c => hardware::spawn_i2c(config, clock, frames_tx, ev_tx, shutdown, tasks)?,
        SourceKind::Serial => hardware::spawn_serial(config, clock, frames_tx, ev_tx, shutdown, tasks)?,
    }
    Ok(None)
}

async fn forward_state<T: Clone + Send + Sync + 'static>(
    mut from: watch::Receiver<T>,
    to: watch::Sender<T>,
    shutdown: CancellationToken,
) {
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => return,
            r = from.changed() => {
                if r.is_err() {
                    return;
                }
                let v = from.borrow_and_update().clone();
                to.send_replace(v);
            }
        }
    }
}
