//! `flowshadow calibrate --from-flight`: the array's calibration and the
//! wind solved together from a flight's telemetry.

use super::{load_config, CalibrateArgs, CliError};
use crate::calibrate_flight::{self, FlightCalOptions};

/// `flowshadow calibrate --from-flight`.
pub fn calibrate_from_flight(a: CalibrateArgs) -> Result<(), CliError> {
    let config = load_config(a.config.as_deref())?;
    let (Some(tlog), Some(array)) = (a.tlog.clone(), a.array.clone()) else {
        return Err(CliError::Usage("--from-flight needs --tlog and --array".into()));
    };
    if !(a.wind_window.is_finite() && a.wind_window >= 0.0) {
        return Err(CliError::Usage(
            "--wind-window must be 0 or a positive number of seconds".into(),
        ));
    }
    let (lo, hi) = crate::core::flight_cal::solver::GUST_SHARE_RANGE;
    if !(a.gust_share == 0.0 || (a.gust_share.is_finite() && (lo..=hi).contains(&a.gust_share))) {
        return Err(CliError::Usage(format!(
            "--gust-share must be 0 (gusts left to the whiskers' noise) or a share of the airflow in {lo}..{hi}"
        )));
    }
    let opts = FlightCalOptions {
        tlog,
        array,
        start: a.start.clone(),
        config,
        solve: crate::core::flight_cal::Options {
            wind_window_us: (a.wind_window * 1e6).round() as u64,
            gust_fraction: a.gust_share,
            ..Default::default()
        },
    };
    let started = std::time::Instant::now();
    let report =
        calibrate_flight::run(&opts).map_err(|e| CliError::Usage(format!("calibrate --from-flight: {e}")))?;
    let s = &report.solution;
    println!(
        "flowshadow calibrate --from-flight: {} samples of 0.1 s (the array from {:.1} s into the log), solved in {:.1} s",
        report.samples,
        report.start_s,
        started.elapsed().as_secs_f64()
    );
    println!("coverage: {}", s.coverage.summary());
    println!(
        "conditioning: condition number {:.3e} (normal matrix scaled to unit diagonal)",
        s.condition
    );
    for l in calibrate_flight::wind_lines(s) {
        println!("{l}");
    }
    for l in calibrate_flight::whisker_lines(s) {
        println!("{l}");
    }
    crate::io::calibration_file::write_atomic(&a.out, &report.text).map_err(|source| CliError::Io {
        path: a.out.display().to_string(),
        source,
    })?;
    println!("wrote {}", a.out.display());
    Ok(())
}
