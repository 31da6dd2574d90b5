//! Frames inserted into a copy of a tlog.

use super::{TlogError, TlogReader, TlogStats, TlogWriter};
use std::io::{Read, Write};

/// What [`insert_frames`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct MergeStats {
    /// Records copied from the log (unknown-id frames included).
    pub copied: u64,
    /// Frames inserted.
    pub inserted: u64,
    /// The log reader's statistics (what was dropped).
    pub log: TlogStats,
}

/// Copy the tlog `log` to `out`, inserting `frames` (`(time_us, frame)`, in
/// non-decreasing time order) at their timestamps: a merge of two
/// time-ordered streams, an inserted frame going after the log's records
/// of the same time.
///
/// Records with a good CRC and frames of unknown message ids are copied
/// byte for byte; bad-CRC frames, garbage and a truncated tail are dropped
/// (counted in [`MergeStats::log`]).
pub fn insert_frames<R, W, I>(log: R, frames: I, out: W) -> Result<MergeStats, TlogError>
where
    R: Read,
    W: Write,
    I: IntoIterator<Item = (u64, Vec<u8>)>,
{
    let mut reader = TlogReader::new(log).keep_unknown(true);
    let mut writer = TlogWriter::new(out);
    let mut frames = frames.into_iter().peekable();
    let mut last_insert: Option<u64> = None;
    let mut stats = MergeStats::default();
    let mut insert = |writer: &mut TlogWriter<W>, (t, frame): (u64, Vec<u8>)| -> Result<(), TlogError> {
        if let Some(last_us) = last_insert.filter(|&l| t < l) {
            return Err(TlogError::Unordered { time_us: t, last_us });
        }
        last_insert = Some(t);
        writer.write_frame(t, &frame)
    };
    while let Some(rec) = reader.next_record()? {
        while let Some(f) = frames.next_if(|f| f.0 < rec.time_us) {
            insert(&mut writer, f)?;
            stats.inserted += 1;
        }
        writer.write_record(&rec)?;
        stats.copied += 1;
    }
    for f in frames {
        insert(&mut writer, f)?;
        stats.inserted += 1;
    }
    writer.flush()?;
    stats.log = reader.into_stats();
    Ok(stats)
}
