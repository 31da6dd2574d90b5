//! `flowshadow estimate`: a recording of the array to flow-heading estimates.

use super::{create, load_config, open, CliError, EstimateArgs};
use crate::core::calibration::Calibration;
use crate::io::offline::{self, OfflineError};
use crate::io::recording::{ArrayReader, EstimateWriter, Phi1Track, Skipped};
use std::io::{BufWriter, Write};
use std::path::Path;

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
    let mut pipeline = config.pipeline(calibration, method);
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
