//! # flowshadow
//!
//! Airflow estimation from a densely packed array of whisker-inspired flow
//! sensors, after Kent & Bergbreiter, *Flow Shadowing* (docs/science.md
//! says how this code reads it). Upstream whiskers shadow downstream ones; the
//! asymmetry tells apart two flows from different headings, e.g. the drone's
//! own motion (flow 1) and the wind (flow 2).
//!
//! ## Layout, in data-path order
//! From the array to WIND_COV: a source ([`sensor`], [`sim`] or a
//! recording in [`io`]) makes [`core::pipeline::Frame`]s; the
//! [`service`]'s engine feeds them and the autopilot's telemetry to its
//! core ([`service::core`]), which runs the [`core`] estimators and the
//! wind triangle ([`core::frames`]); the wind goes out over [`link`].
//! Imports go only downward in this list, and no module imports a sibling
//! that imports it back.
//! - [`core`]: the pure core (geometry, calibration, signal chain,
//!   shadow/response, estimators, the pipeline and its `Frame`, the frame
//!   math); nothing of files, sensors, simulators, MAVLink or tokio.
//! - [`io`]: the TOML config (it builds the core's options), the CSV
//!   recordings, `.tlog` files, plots, file-driven runs of the core.
//! - [`sensor`]: the hardware: the TLE493D driver and TCA9548A mux over
//!   embedded-hal 1.0, the I2C reader thread and probe, the serial bridge,
//!   the stuck-reading watch, the bench calibration procedure.
//! - [`sim`]: the simulated array (seeded), its scenarios, synthetic
//!   recordings, the simulated vehicle, the seeded generator.
//! - [`link`]: MAVLink: the transport trait, UDP/TCP/serial, the pure
//!   codec, signing.
//! - [`service`]: `flowshadow run`: the link task, the array sources under
//!   supervision, the engine (HEARTBEAT, WIND_COV, STATUSTEXT), the
//!   service's core (method choice, range guard, wind out), telemetry.
//! - [`replay`]: recorded flights (`.tlog`) through the same service.
//! - [`calibrate_flight`]: a flight's log and array recording into the
//!   in-flight calibration (`calibrate --from-flight`).
//! - [`eval`]: the evaluation experiments on the simulated array.
//! - [`bench`](mod@bench): the `bench` subcommand's figures (latency, CPU, RSS, soak).
//! - [`cli`]: the command line (the binary is a thin wrapper).

#![deny(missing_docs)]
// `!(x > 0.0)` is used on purpose: it is also true for NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod bench;
pub mod calibrate_flight;
pub mod cli;
pub mod core;
pub mod eval;
pub mod io;
pub mod link;
pub mod replay;
pub mod sensor;
pub mod service;
pub mod sim;
