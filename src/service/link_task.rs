//! The link task: connect, read and write concurrently, reconnect with
//! backoff (0.25 s doubling to `[link] reconnect_max_s`, starting over only
//! once a connection has carried something). What the engine queued while
//! the link was down is dropped at the reconnection, not sent late.

use super::{CancellationToken, Clock};
use crate::link::{LinkError, Raw, Transport};
use std::future::Future;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::mpsc;

/// Receives every frame read and sent: (Unix time us, bytes). The tlog
/// recorder is one.
pub type Tap = Arc<Mutex<dyn FnMut(u64, &[u8]) + Send>>;

/// Unix time now, us (tlog timestamps).
pub fn unix_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

fn tap(t: &Option<Tap>, raw: &Raw) {
    if let Some(t) = t {
        if let Ok(mut f) = t.lock() {
            f(unix_us(), crate::link::raw_bytes(raw));
        }
    }
}

/// How the link runs.
pub struct LinkOptions {
    /// Sees every frame read and sent (the tlog recorder).
    pub recorder: Option<Tap>,
    /// Longest wait between reconnection attempts.
    pub backoff_max: Duration,
    /// MAVLink 2 signing: what we send is signed, what we read checked.
    pub signing: Option<Arc<crate::link::signing::Signing>>,
}

/// Run the link until shutdown (or until the engine's channels close).
pub async fn run<T, F, Fut>(
    mut connect: F,
    clock: Clock,
    to_engine: mpsc::Sender<(u64, Raw)>,
    mut outgoing: mpsc::Receiver<Raw>,
    opts: LinkOptions,
    shutdown: CancellationToken,
) where
    T: Transport,
    F: FnMut() -> Fut,
    Fut: Future<Output = Result<T, LinkError>>,
{
    let LinkOptions {
        recorder,
        backoff_max,
        signing,
    } = opts;
    let first = Duration::from_millis(250);
    let mut backoff = first;
    loop {
        let conn = tokio::select! {
            _ = shutdown.cancelled() => return,
            c = connect() => c,
        };
        match conn {
            Err(e) => tracing::warn!("link: {e}; retrying in {:.2} s", backoff.as_secs_f64()),
            Ok(t) => {
                tracing::info!("link: connected");
                // What queued while the link was down is stale: old
                // WIND_COVs, heartbeats and requests must not burst out.
                let mut stale = 0usize;
                while outgoing.try_recv().is_ok() {
                    stale += 1;
                }
                if stale > 0 {
                    tracing::info!("link: dropped {stale} messages queued while it was down");
                }
                let carried = std::sync::atomic::AtomicBool::new(false);
                let reader = async {
                    loop {
                        let raw = t.recv().await?;
                        // Stamped on arrival, before the recorder's write
                        // (a tlog flush may block for a moment).
                        let arrived = clock.now_us();
                        tap(&recorder, &raw);
                        carried.store(true, std::sync::atomic::Ordering::Relaxed);
                        if let Some(s) = &signing {
                            if !s.accept(&raw) {
                                if s.rejected() == 1 {
                                    tracing::warn!("link: dropping frames that are unsigned or badly signed ([link] signing_key_file, require_signed)");
                                }
                                continue;
                            }
                        }
                        if to_engine.send((arrived, raw)).await.is_err() {
                            return Ok::<bool, LinkError>(true);
                        }
                    }
                };
                let writer = async {
                    while let Some(raw) = outgoing.recv().await {
                        let raw = match &signing {
                            Some(s) => s.sign(&raw),
                            None => raw,
                        };
                        t.send(&raw).await?;
                        tap(&recorder, &raw);
                    }
                    Ok::<bool, LinkError>(true)
                };
                let done = tokio::select! {
                    _ = shutdown.cancelled() => return,
                    r = reader => r,
                    r = writer => r,
                };
                // The backoff starts over only after the link carried
                // something: a peer that accepts and closes at once is
                // retried ever more slowly, not 40 times in 10 s.
                if carried.load(std::sync::atomic::Ordering::Relaxed) {
                    backoff = first;
                }
                match done {
                    Ok(_) => return,
                    Err(e) => tracing::warn!("link: {e}; reconnecting in {:.2} s", backoff.as_secs_f64()),
                }
            }
        }
        tokio::select! {
            _ = shutdown.cancelled() => return,
            _ = tokio::time::sleep(backoff) => {}
        }
        backoff = (backoff * 2).min(backoff_max);
    }
}
