//! Offline drivers of the [`Pipeline`]: a recording in, estimates out, as
//! fast as the machine allows.

use crate::core::geometry::Geometry;
use crate::core::pipeline::{Frame, Pipeline, Step};
use crate::io::recording::{ArrayReader, EstimateWriter, Phi1Track, RecordingError};
use std::collections::BTreeMap;
use std::io::{BufRead, Write};

/// What a run of `estimate` did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Summary {
    /// Frames read.
    pub frames: u64,
    /// Estimates written.
    pub estimates: u64,
    /// Frames before the filter window was full.
    pub warming: u64,
    /// Frames with a full window but no estimate, by reason.
    pub no_estimate: BTreeMap<String, u64>,
}

/// Why a run stopped.
#[derive(Debug, thiserror::Error)]
pub enum OfflineError {
    /// Reading the recording failed.
    #[error(transparent)]
    Recording(#[from] RecordingError),
    /// Writing the estimates failed.
    #[error("writing the estimates: {0}")]
    Write(#[from] std::io::Error),
}

/// Run a recording through the pipeline and write every estimate.
pub fn estimate<R: BufRead, W: Write>(
    reader: &mut ArrayReader<R>,
    pipeline: &mut Pipeline,
    mut phi1: Option<&mut Phi1Track>,
    out: &mut EstimateWriter<W>,
    geometry: &Geometry,
) -> Result<Summary, OfflineError> {
    let mut frame = Frame::new(geometry.len());
    let mut s = Summary::default();
    while reader.next_frame(&mut frame)? {
        s.frames += 1;
        let flow1 = phi1.as_mut().and_then(|t| t.at(frame.time_us));
        match pipeline.push(&frame, flow1) {
            Step::Warming => s.warming += 1,
            Step::Estimate(e) => {
                s.estimates += 1;
                out.write(frame.time_us, &e, geometry)?;
            }
            Step::NoEstimate(e) => *s.no_estimate.entry(e.to_string()).or_default() += 1,
        }
    }
    out.flush()?;
    Ok(s)
}
