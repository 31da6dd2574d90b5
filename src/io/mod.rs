//! Files in and out: the TOML config (which builds the core's options),
//! the CSV recordings, MAVLink telemetry logs, SVG plots, and file-driven
//! runs of the core.
//!
//! - [`config`]: the TOML config and its checks; [`calibration_file`]: the
//!   calibration TOML.
//! - [`recording`]: the CSV formats (array recordings, phi1, estimates).
//! - [`tlog`]: MAVLink telemetry logs (`.tlog`): a streaming reader that
//!   skips and counts what it cannot check, a writer, and a merge.
//! - [`offline`]: `estimate`, the core over recorded files.
//! - [`plot`]: the SVG plots of `replay` and `eval`.

pub mod calibration_file;
pub mod config;
pub mod offline;
pub mod plot;
pub mod recording;
pub mod tlog;
