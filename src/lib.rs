//! # flowshadow
//!
//! Airflow estimation from a densely packed array of whisker-inspired flow
//! sensors, after Kent & Bergbreiter, *Flow Shadowing* (see
//! `../shared/paper/`). Upstream whiskers shadow downstream ones; the
//! asymmetry tells apart two flows from different headings, e.g. the drone's
//! own motion (flow 1) and the wind (flow 2).
//!
//! ## Layout
//! - [`angle`]: heading conventions (array frame = FRD body frame; headings
//!   toward, clockwise from +x, degrees in (-180, 180]).
//! - [`geometry`]: whisker positions; [`shadow`]: occlusion and the
//!   `1 - k*occ` response model.
//! - [`calibration`]: raw Hall readings to whisker units.
//! - [`signal`]: moving average, theta, magnitude, speed law.
//! - [`estimator`]: `single`, `method1`, `method2` behind one trait.
//! - [`pipeline`]: the pure core (calibration, filter, estimator), fed frames.
//! - [`offline`]: file-driven runs of the pipeline.
//! - [`recording`]: the CSV formats (array recordings, phi1, estimates).
//! - [`config`]: the TOML config.
//! - [`synth`]: recordings generated from the paper's own model.
//! - [`sensor`]: the hardware sources: TLE493D driver, TCA9548A mux, the
//!   I2C array reader thread and probe, the serial bridge.
//! - [`tlog`]: MAVLink telemetry logs (`.tlog`): a streaming reader that
//!   skips and counts what it cannot check, a writer, and a merge.
//! - [`cli`]: the command line (the binary is a thin wrapper).
//! - [`rng`]: the seeded generator every simulation uses.

#![deny(missing_docs)]
// `!(x > 0.0)` is used on purpose: it is also true for NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod angle;
pub mod bench;
pub mod calibrate;
pub mod calibration;
pub mod cli;
pub mod config;
pub mod estimator;
pub mod eval;
pub mod frames;
pub mod geometry;
pub mod link;
pub mod monitor;
pub mod offline;
pub mod pipeline;
pub mod plot;
pub mod recording;
pub mod replay;
pub mod rng;
pub mod scenario;
pub mod sensor;
pub mod service;
pub mod shadow;
pub mod signal;
pub mod sim;
pub mod synth;
pub mod telemetry;
pub mod tlog;
pub mod turntable;
pub mod vehicle;
