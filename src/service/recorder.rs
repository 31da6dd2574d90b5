//! The array recorder (`flowshadow run --record-array`): every raw frame
//! the engine takes in, whatever the source (sim, I2C, serial, replay),
//! written to an array recording CSV stamped on the tlog's clock.
//!
//! Frames carry the service [`Clock`] (us since the start); the recording
//! is stamped in UNIX microseconds, as the tlog recorder stamps
//! ([`super::link_task::unix_us`]): a frame's time plus one offset, taken
//! once at the start, so the stamps stay as steady as the frames' clock
//! even if the system clock is stepped later. The file says so with the
//! comment `# clock: unix_us` after its header. It is flushed and synced
//! every [`FLUSH_EVERY`] and at shutdown, when the frames still queued
//! for the engine are written too.

use super::Clock;
use crate::core::geometry::Geometry;
use crate::core::pipeline::Frame;
use crate::io::recording::{ArrayWriter, UNIX_CLOCK_COMMENT};
use std::io::BufWriter;
use std::path::Path;

/// How often the recording is flushed and synced at most.
pub const FLUSH_EVERY: std::time::Duration = std::time::Duration::from_millis(500);

/// Receives every frame the engine takes in.
pub trait FrameTap: Send {
    /// One frame, as the source made it.
    fn frame(&mut self, frame: &Frame);
    /// Flush what was written (every [`FLUSH_EVERY`], and at shutdown).
    fn flush(&mut self);
}

/// The offset from the service clock to UNIX microseconds, now.
pub fn unix_offset_us(clock: &Clock) -> u64 {
    super::link_task::unix_us().saturating_sub(clock.now_us())
}

/// Writes frames to an array recording, stamped `time_us + offset`.
pub struct ArrayRecorder {
    out: ArrayWriter<BufWriter<std::fs::File>>,
    offset_us: u64,
    path: String,
    failed: bool,
    written: u64,
    sync: bool,
}

impl ArrayRecorder {
    /// Create the recording at `path` for `geometry`: frame times plus
    /// `offset_us` are UNIX microseconds (see [`unix_offset_us`]). `note`
    /// is written as a comment after the clock's.
    pub fn create(path: &Path, geometry: &Geometry, offset_us: u64, note: &str) -> std::io::Result<Self> {
        let file = std::fs::File::create(path)?;
        let mut out = ArrayWriter::new(BufWriter::new(file), geometry)?;
        out.comment(UNIX_CLOCK_COMMENT)?;
        if !note.is_empty() {
            out.comment(note)?;
        }
        out.flush()?;
        Ok(Self {
            out,
            offset_us,
            path: path.display().to_string(),
            failed: false,
            written: 0,
            sync: true,
        })
    }

    /// Flush without syncing to disk (an offline replay's, on a virtual
    /// clock).
    pub fn without_sync(mut self) -> Self {
        self.sync = false;
        self
    }

    /// Frames written.
    pub fn written(&self) -> u64 {
        self.written
    }

    fn failed(&mut self, e: std::io::Error) {
        if !self.failed {
            tracing::error!("recording the array to {}: {e}", self.path);
            self.failed = true;
        }
    }
}

impl FrameTap for ArrayRecorder {
    fn frame(&mut self, frame: &Frame) {
        match self
            .out
            .write_at(frame, frame.time_us.saturating_add(self.offset_us))
        {
            Ok(()) => self.written += 1,
            Err(e) => self.failed(e),
        }
    }

    fn flush(&mut self) {
        // Flushed and synced: on disk, not only in the page cache.
        let sync = self.sync;
        let r = self.out.flush().and_then(|_| {
            if sync {
                self.out.inner_mut().get_ref().sync_data()
            } else {
                Ok(())
            }
        });
        if let Err(e) = r {
            self.failed(e);
        }
    }
}

impl Drop for ArrayRecorder {
    fn drop(&mut self) {
        self.flush();
        if !self.failed {
            tracing::info!("recorded {} array frames to {}", self.written, self.path);
        }
    }
}
