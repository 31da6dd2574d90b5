//! `flowshadow calibrate --from-flight`: the array's calibration and the
//! wind solved together from a flight's telemetry.

use super::{CalibrateArgs, CliError};

/// `flowshadow calibrate --from-flight`.
pub fn calibrate_from_flight(_a: CalibrateArgs) -> Result<(), CliError> {
    Err(CliError::Usage("calibrate --from-flight: not built yet".into()))
}
