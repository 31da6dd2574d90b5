//! The hardware array sources under supervision: the serial bridge and the
//! I2C reader thread, each reopened with backoff when it dies, with a
//! STATUSTEXT. While no frames come, the engine's HEARTBEAT says
//! MAV_STATE_CRITICAL ([`super::engine::ARRAY_SILENT_US`]).

use super::{CancellationToken, Clock, ServiceError};
use crate::core::pipeline::Frame;
use crate::io::config::Config;
use crate::sensor::array::{spawn_i2c_thread, ArrayError, ArrayEvent, ArrayReader};
use embedded_hal::i2c::I2c;
use std::time::Duration;
use tokio::sync::mpsc;

/// The first wait before a reopen; it doubles to [`BACKOFF_MAX`], and
/// starts again once a reopened source has given frames.
pub const BACKOFF_MIN: Duration = Duration::from_millis(250);
/// The longest wait between reopens.
pub const BACKOFF_MAX: Duration = Duration::from_secs(5);
/// Every whisker dead for this long: the bus itself is taken for gone (an
/// adapter unplugged and enumerated again) and reopened.
pub const ALL_DEAD_REOPEN: Duration = Duration::from_secs(5);

/// One hardware source's outages: the reopen backoff and the STATUSTEXT
/// said once per outage, shared by the serial bridge and the I2C reader.
struct Outage {
    backoff: Duration,
    said: bool,
}

impl Outage {
    fn new() -> Self {
        Self {
            backoff: BACKOFF_MIN,
            said: false,
        }
    }

    /// The source is gone. One that gave frames since it was opened ends
    /// the outage before: the backoff starts over and `text` is said again.
    async fn lost(&mut self, gave_frames: bool, text: String, events: &mpsc::Sender<String>) {
        if gave_frames {
            self.backoff = BACKOFF_MIN;
            self.said = false;
        }
        if !self.said {
            self.said = true;
            let _ = events.send(text).await;
        }
    }

    /// Wait before the next open, doubling the wait; `false` on shutdown.
    async fn wait(&mut self, shutdown: &CancellationToken) -> bool {
        tokio::select! {
            _ = shutdown.cancelled() => return false,
            _ = tokio::time::sleep(self.backoff) => {}
        }
        self.backoff = (self.backoff * 2).min(BACKOFF_MAX);
        true
    }
}

pub(super) fn spawn_serial(
    config: &Config,
    clock: Clock,
    frames: mpsc::Sender<crate::core::pipeline::Frame>,
    events: mpsc::Sender<String>,
    shutdown: &CancellationToken,
    tasks: &mut Vec<tokio::task::JoinHandle<()>>,
) -> Result<(), ServiceError> {
    let s = config.file.sensor.serial.clone();
    // The first open must work: a wrong path is a config error at start-up.
    let first = crate::sensor::serial::open(&s.port, s.baud)
        .map_err(|e| ServiceError::Config(format!("[sensor.serial] {}: {e}", s.port)))?;
    let (tx, mut rx) = mpsc::channel(64);
    let geometry = config.geometry.clone();
    let sd = shutdown.clone();
    let said = events.clone();
    tasks.push(tokio::spawn(async move {
        // Unplugged, reset or re-enumerated: reopened with backoff (0.25 s
        // doubling to 5 s) for as long as the service runs. The engine's
        // HEARTBEAT says MAV_STATE_CRITICAL while no frames come.
        let mut port = Some(first);
        let mut outage = Outage::new();
        loop {
            if let Some(p) = port.take() {
                let clk = crate::sensor::MonotonicClock::new(clock.origin());
                let reader =
                    crate::sensor::serial::SerialReader::new(geometry.clone(), clk).with_events(tx.clone());
                let counters = reader.counters();
                let end = tokio::select! {
                    _ = sd.cancelled() => return,
                    end = reader.run(p, frames.clone()) => end,
                };
                if matches!(end, crate::sensor::serial::SerialEnd::FramesClosed) {
                    return;
                }
                tracing::warn!("serial source {}: {end:?}; reopening", s.port);
                let text = format!("flowshadow: array serial lost, reopening {}", s.port);
                outage.lost(counters.snapshot().frames > 0, text, &said).await;
            }
            if !outage.wait(&sd).await {
                return;
            }
            match crate::sensor::serial::open(&s.port, s.baud) {
                Ok(p) => {
                    tracing::info!("serial source {}: reopened", s.port);
                    port = Some(p);
                }
                Err(e) => tracing::debug!("serial source {}: {e}", s.port),
            }
        }
    }));
    tasks.push(tokio::spawn(async move {
        while let Some(e) = rx.recv().await {
            match e.status_text() {
                Some(text) => {
                    let _ = events.send(text).await;
                }
                None => tracing::debug!("serial: {e:?}"),
            }
        }
    }));
    Ok(())
}

/// The array on Linux I2C (`[sensor.i2c]`), reopened as
/// [`spawn_i2c_with`] says.
#[cfg(target_os = "linux")]
pub(super) fn spawn_i2c(
    config: &Config,
    clock: Clock,
    frames: mpsc::Sender<Frame>,
    events: mpsc::Sender<String>,
    shutdown: &CancellationToken,
    tasks: &mut Vec<tokio::task::JoinHandle<()>>,
) -> Result<(), ServiceError> {
    let i2c = config.file.sensor.i2c.clone();
    let geometry = config.geometry.clone();
    let bus = i2c.bus.clone();
    let open = move || {
        let clk = crate::sensor::MonotonicClock::new(clock.origin());
        crate::sensor::array::open_linux(&i2c.bus, &geometry, i2c.reader_config(), clk)
    };
    spawn_i2c_with(open, frames, events, shutdown, tasks)
        .map_err(|e| ServiceError::Config(format!("[sensor.i2c] {bus}: {e}")))
}

#[cfg(not(target_os = "linux"))]
pub(super) fn spawn_i2c(
    _config: &Config,
    _clock: Clock,
    _frames: mpsc::Sender<Frame>,
    _events: mpsc::Sender<String>,
    _shutdown: &CancellationToken,
    _tasks: &mut Vec<tokio::task::JoinHandle<()>>,
) -> Result<(), ServiceError> {
    Err(ServiceError::Config("[source] kind = \"i2c\" needs Linux".into()))
}

/// Run the array reader that `open` gives on its own thread, under
/// supervision. `open` is called once now (its error is the caller's, a
/// start-up error) and again, with backoff, whenever the reader is gone:
/// - its thread ended before shutdown (it panicked);
/// - every whisker has been dead for [`ALL_DEAD_REOPEN`] (the bus went
///   away: a re-enumerated adapter needs a new file handle).
///
/// Each loss is said once per outage (a STATUSTEXT naming the cause), and
/// the whisker events go out as STATUSTEXTs.
pub fn spawn_i2c_with<I, C, O>(
    mut open: O,
    frames: mpsc::Sender<Frame>,
    events: mpsc::Sender<String>,
    shutdown: &CancellationToken,
    tasks: &mut Vec<tokio::task::JoinHandle<()>>,
) -> Result<(), ArrayError>
where
    I: I2c + Send + 'static,
    C: crate::sensor::Clock + Send + 'static,
    O: FnMut() -> Result<ArrayReader<I, C>, ArrayError> + Send + 'static,
{
    let first = open()?;
    let sd = shutdown.clone();
    tasks.push(tokio::spawn(async move {
        let mut reader = Some(first);
        let mut outage = Outage::new();
        // Whiskers said dead and not yet back, across reopens: a reopened
        // reader's whiskers that die again are not said again.
        let mut said_dead = std::collections::HashSet::new();
        loop {
            if let Some(r) = reader.take() {
                let (why, gave_frames) = match supervise_i2c(r, &frames, &events, &mut said_dead, &sd).await {
                    Some(end) => end,
                    None => return,
                };
                tracing::warn!("I2C array: {why}; reopening");
                let text = format!("flowshadow: I2C {why}, reopening");
                outage.lost(gave_frames, text, &events).await;
            }
            if !outage.wait(&sd).await {
                return;
            }
            match open() {
                Ok(r) => {
                    tracing::info!("I2C array: reopened");
                    reader = Some(r);
                }
                Err(e) => tracing::debug!("I2C array: {e}"),
            }
        }
    }));
    Ok(())
}

/// Run one reader until it is gone: why, and whether it gave a frame with
/// a live whisker. `None`: shutdown, or the engine is gone.
async fn supervise_i2c<I, C>(
    reader: ArrayReader<I, C>,
    frames: &mpsc::Sender<Frame>,
    events: &mpsc::Sender<String>,
    said_dead: &mut std::collections::HashSet<u32>,
    shutdown: &CancellationToken,
) -> Option<(&'static str, bool)>
where
    I: I2c + Send + 'static,
    C: crate::sensor::Clock + Send + 'static,
{
    let ids: Vec<u32> = reader.status().iter().map(|w| w.id).collect();
    let n = ids.len();
    let (ev_tx, mut ev_rx) = mpsc::channel(64);
    // Frames pass through here, to see whether any whisker is alive.
    let (f_tx, mut f_rx) = mpsc::channel::<Frame>(8);
    let thread = match spawn_i2c_thread(reader, f_tx, ev_tx) {
        Ok(t) => t,
        Err(e) => {
            tracing::error!("I2C array: cannot start its thread: {e}");
            return Some(("thread not started", false));
        }
    };
    let stop = thread.stop_flag();
    let mut dead = std::collections::HashSet::new();
    let mut all_dead_since: Option<tokio::time::Instant> = None;
    let mut gave_frames = false;
    let mut poll = tokio::time::interval(Duration::from_millis(250));
    let why = loop {
        tokio::select! {
            _ = shutdown.cancelled() => {
                stop.store(true, std::sync::atomic::Ordering::Relaxed);
                return None;
            }
            f = f_rx.recv() => match f {
                Some(f) => {
                    gave_frames |= f.samples.iter().any(Option::is_some);
                    for (id, s) in ids.iter().zip(&f.samples) {
                        if s.is_some() && said_dead.remove(id) {
                            let _ = events.send(format!("whisker {id} back")).await;
                        }
                    }
                    if frames.send(f).await.is_err() {
                        stop.store(true, std::sync::atomic::Ordering::Relaxed);
                        return None;
                    }
                }
                None => break "reader stopped",
            },
            Some(e) = ev_rx.recv() => {
                let say = match &e {
                    ArrayEvent::WhiskerDead { id, .. } => {
                        dead.insert(*id);
                        said_dead.insert(*id)
                    }
                    ArrayEvent::WhiskerBack { id } => {
                        dead.remove(id);
                        said_dead.remove(id)
                    }
                    _ => true,
                };
                if !say {
                    continue;
                }
                let text = e.status_text();
                tracing::warn!("{text}");
                if events.send(text).await.is_err() {
                    stop.store(true, std::sync::atomic::Ordering::Relaxed);
                    return None;
                }
            }
            _ = poll.tick() => {
                if dead.len() < n || n == 0 {
                    all_dead_since = None;
                } else if all_dead_since.get_or_insert_with(tokio::time::Instant::now).elapsed() >= ALL_DEAD_REOPEN {
                    break "bus dead";
                }
            }
        }
    };
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    // Drain so the thread is not held in a send, then join it.
    let joined = tokio::task::spawn_blocking(move || thread.stop());
    while f_rx.recv().await.is_some() {}
    let why = match joined.await {
        Ok(Err(_)) => "reader panicked",
        _ => why,
    };
    Some((why, gave_frames))
}
