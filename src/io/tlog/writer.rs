//! The tlog writer.

use super::{check_frame, encode_v2, TlogError, TlogRecord};
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::MavHeader;
use std::io::Write;

/// Writes tlog records.
pub struct TlogWriter<W: Write> {
    out: W,
    records: u64,
}

impl<W: Write> TlogWriter<W> {
    /// A writer to `out` (a tlog has no header).
    pub fn new(out: W) -> Self {
        Self { out, records: 0 }
    }

    /// Write one record: the timestamp, then `frame` (one whole MAVLink
    /// frame, see [`check_frame`]).
    pub fn write_frame(&mut self, time_us: u64, frame: &[u8]) -> Result<(), TlogError> {
        check_frame(frame)?;
        self.out.write_all(&time_us.to_be_bytes())?;
        self.out.write_all(frame)?;
        self.records += 1;
        Ok(())
    }

    /// Write a record read from a tlog, unchanged.
    pub fn write_record(&mut self, record: &TlogRecord) -> Result<(), TlogError> {
        self.write_frame(record.time_us, &record.raw)
    }

    /// Serialise `message` from `header` as MAVLink 2 and write it.
    pub fn write_message(
        &mut self,
        time_us: u64,
        header: MavHeader,
        message: &MavMessage,
    ) -> Result<(), TlogError> {
        let frame = encode_v2(header, message)?;
        self.write_frame(time_us, &frame)
    }

    /// Records written.
    pub fn records(&self) -> u64 {
        self.records
    }

    /// Flush.
    pub fn flush(&mut self) -> Result<(), TlogError> {
        Ok(self.out.flush()?)
    }

    /// The inner writer.
    pub fn into_inner(self) -> W {
        self.out
    }
}
