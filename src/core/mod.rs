//! The pure core: from calibrated readings to flow estimates, and the frame
//! math that turns them into a wind. It reads no files, no clock, no
//! sensor and no link, and knows nothing of the config file, MAVLink or
//! tokio: every option is one of its own small structs
//! ([`crate::io::config`] builds them).
//!
//! In data-path order:
//! - [`angle`]: heading conventions (array frame = FRD body frame; a
//!   heading is the direction the air moves toward, clockwise from +x, in
//!   degrees in (-180, 180]).
//! - [`geometry`]: the whiskers' positions and diameter.
//! - [`calibration`]: raw Hall readings (mT) to whisker units (1.0 = an
//!   unshadowed whisker at 5.5 m/s); [`turntable`]: its per-whisker
//!   harmonic correction of the response against heading.
//! - [`signal`]: the moving average, theta, magnitude and the speed law.
//! - [`shadow`]: the paper's occlusion and `1 - k*occ` response model.
//! - [`estimator`]: every method behind one trait: `single`, the paper's
//!   Method 1 and Method 2, the forward model and the model fits (fit0,
//!   fit1, fit2).
//! - [`pipeline`]: one [`pipeline::Frame`] in (raw readings of every
//!   whisker), calibration, filter and estimator, an estimate out.
//! - [`flight_cal`]: the calibration and the wind solved together from a
//!   flight's telemetry (`calibrate --from-flight`).
//! - [`refine`]: the same model refined live in flight, a Kalman filter
//!   (`[calibration] refine_in_flight`).
//! - [`fault`]: a whisker that reads what the others do not explain
//!   (turned, its gain or offset changed), from the fit's residuals
//!   (opt-in: `[sensor] fault_watch`).
//! - [`frames`]: rotations between array, body and NED, the wind triangle
//!   and the WIND_COV fields.

pub mod angle;
pub mod calibration;
pub mod estimator;
pub mod fault;
pub mod flight_cal;
pub mod frames;
pub mod geometry;
pub mod pipeline;
pub mod refine;
pub mod shadow;
pub mod signal;
pub mod turntable;
