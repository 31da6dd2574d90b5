//! Hardware sources of [`Frame`](crate::core::pipeline::Frame)s: the whisker
//! array's Hall sensors, read directly over I2C or through a microcontroller
//! that streams readings over a serial line.
//!
//! ## Layout
//! - [`tle493d`]: driver for the Infineon TLE493D-W2B6 A0 3D Hall sensor
//!   (I2C address 0x35), generic over [`embedded_hal::i2c::I2c`] 1.0. It holds
//!   only the sensor's state; the bus is passed to every call, so one owner
//!   can drive several sensors behind a mux.
//! - [`mux`]: a minimal driver of the TCA9548A 1-to-8 I2C mux (0x70).
//! - [`array`](mod@array): the blocking array reader (mux channel per whisker, a fixed
//!   cycle, dead-whisker handling, events), the thread that runs it and hands
//!   frames to tokio, and the `probe` diagnostics.
//! - [`serial`]: the line protocol of the microcontroller bridge, its pure
//!   parser and the async reader task.
//! - [`fake`]: a simulated bus (TLE493D-W2B6 sensors behind a TCA9548A) for
//!   tests and dry runs.
//!
//! ## Time
//! Every source stamps frames with a [`Clock`] it is given, so tests are
//! deterministic. In the service it is a [`MonotonicClock`] sharing one
//! origin (`Instant`) with the rest of the program: microseconds on the
//! companion's monotonic clock.
//!
//! ## Config
//! [`SensorConfig`] is the `[sensor]` table of the config
//! ([`ConfigFile::sensor`](crate::io::config::ConfigFile)); which source runs is
//! `[source] kind`. docs/hardware.md lists the keys.

pub mod array;
pub mod calibrate;
pub mod fake;
pub mod mux;
pub mod probe;
pub mod serial;
pub mod stuck;
pub mod tle493d;
pub mod zero;

use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Whether a raw 12-bit TLE493D value sits at its ADC's full scale (2047
/// or -2048 LSB): the field there may be stronger than it reads.
pub fn at_full_scale(raw: i16) -> bool {
    raw >= 2047 || raw <= -2048
}

pub use crate::core::pipeline::unsaturated;

/// How long a whisker must read within range, microseconds, before a
/// saturation episode ends ([`Saturation`]): 10 s.
pub const IN_RANGE_AFTER_US: u64 = 10_000_000;

/// What a sample changed in a whisker's saturation episode.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SaturationChange {
    /// An episode started, or an axis joined it: the axes at full scale in
    /// the episode so far (`"Bx, Bz"`).
    Saturated(String),
    /// The whisker read within range for [`IN_RANGE_AFTER_US`]: the
    /// episode is over.
    InRange,
}

impl SaturationChange {
    /// The log / STATUSTEXT text for whisker `id`.
    pub fn text(&self, id: u32) -> String {
        match self {
            SaturationChange::Saturated(axes) => format!("whisker {id}: {axes} at full scale"),
            SaturationChange::InRange => format!("whisker {id}: back in range"),
        }
    }
}

/// One whisker's saturation episodes, for reporting without a flood: an
/// episode starts at a sample with an axis at full scale, is reported
/// again only when another axis joins it (so a Bz-only episode that turns
/// into one where the whisker sits out every frame is said), and ends
/// after [`IN_RANGE_AFTER_US`] of samples all within range, however often
/// it flickers in between (time without samples counts: the wait is from
/// the first sample in range to the latest).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Saturation {
    /// Samples with an axis at full scale, all episodes.
    pub count: u64,
    /// The axes at full scale in the current episode (none: no episode).
    axes: [bool; 3],
    /// Since when the samples of the episode have been within range.
    in_range_since_us: Option<u64>,
}

impl Saturation {
    /// Note one good sample (`saturated` per axis) at `t_us`.
    pub fn observe(&mut self, saturated: [bool; 3], t_us: u64) -> Option<SaturationChange> {
        if saturated.contains(&true) {
            self.count += 1;
            self.in_range_since_us = None;
            let axes = [0, 1, 2].map(|a| self.axes[a] || saturated[a]);
            if axes != self.axes {
                self.axes = axes;
                return Some(SaturationChange::Saturated(axes_text(axes)));
            }
            return None;
        }
        if !self.axes.contains(&true) {
            return None;
        }
        // A clock that went back restarts the wait.
        let since = match self.in_range_since_us {
            Some(s) if s <= t_us => s,
            _ => *self.in_range_since_us.insert(t_us),
        };
        if t_us - since >= IN_RANGE_AFTER_US {
            self.axes = [false; 3];
            self.in_range_since_us = None;
            return Some(SaturationChange::InRange);
        }
        None
    }
}

/// The axes at full scale, as text (`"Bx, Bz"`).
pub fn axes_text(saturated: [bool; 3]) -> String {
    ["Bx", "By", "Bz"]
        .iter()
        .zip(saturated)
        .filter(|(_, s)| *s)
        .map(|(n, _)| *n)
        .collect::<Vec<_>>()
        .join(", ")
}

/// A source of acquisition times, microseconds.
pub trait Clock {
    /// Now, in microseconds since the clock's origin. Never decreases.
    fn now_us(&mut self) -> u64;
}

impl<F: FnMut() -> u64> Clock for F {
    fn now_us(&mut self) -> u64 {
        self()
    }
}

/// The companion's monotonic clock: microseconds since `origin`.
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    origin: Instant,
}

impl MonotonicClock {
    /// Microseconds since `origin` (share it with the rest of the program).
    pub fn new(origin: Instant) -> Self {
        Self { origin }
    }

    /// Microseconds since now.
    pub fn starting_now() -> Self {
        Self::new(Instant::now())
    }
}

impl Clock for MonotonicClock {
    fn now_us(&mut self) -> u64 {
        self.origin.elapsed().as_micros() as u64
    }
}

/// A clock that advances by a fixed step on every reading: for tests and
/// simulations.
#[derive(Debug, Clone, Copy)]
pub struct SteppingClock {
    /// The next value returned.
    pub now_us: u64,
    /// Added after each reading.
    pub step_us: u64,
}

impl SteppingClock {
    /// Start at `start_us`, advance by `step_us` per reading.
    pub fn new(start_us: u64, step_us: u64) -> Self {
        Self {
            now_us: start_us,
            step_us,
        }
    }
}

impl Clock for SteppingClock {
    fn now_us(&mut self) -> u64 {
        let t = self.now_us;
        self.now_us += self.step_us;
        t
    }
}

/// `[sensor.i2c]`: the directly attached array.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct I2cSourceConfig {
    /// The Linux I2C device.
    pub bus: String,
    /// TCA9548A address (0x70 with A0..A2 low).
    pub mux_address: u8,
    /// TLE493D address (0x35 for the A0 variant).
    pub sensor_address: u8,
    /// Magnetic range.
    pub range: tle493d::Range,
    /// Sensor power mode.
    pub mode: tle493d::Mode,
    /// Array cycles per second (every whisker once per cycle).
    pub rate_hz: f64,
    /// Consecutive failed reads after which a whisker is marked dead.
    pub dead_after: u32,
    /// Seconds between attempts to bring a dead whisker back.
    pub retry_dead_s: f64,
}

impl Default for I2cSourceConfig {
    fn default() -> Self {
        let r = array::ReaderConfig::default();
        Self {
            bus: "/dev/i2c-1".into(),
            mux_address: r.mux_address,
            sensor_address: r.sensor.address,
            range: r.sensor.range,
            mode: r.sensor.mode,
            rate_hz: r.rate_hz,
            dead_after: r.dead_after,
            retry_dead_s: r.retry_dead_us as f64 / 1e6,
        }
    }
}

impl I2cSourceConfig {
    /// The reader settings these keys give.
    pub fn reader_config(&self) -> array::ReaderConfig {
        let sensor = match self.mode {
            tle493d::Mode::MasterControlled => tle493d::Tle493dConfig::default(),
            tle493d::Mode::LowPower => tle493d::Tle493dConfig::low_power(),
        };
        array::ReaderConfig {
            sensor: tle493d::Tle493dConfig {
                address: self.sensor_address,
                range: self.range,
                ..sensor
            },
            mux_address: self.mux_address,
            rate_hz: self.rate_hz,
            dead_after: self.dead_after,
            retry_dead_us: (self.retry_dead_s * 1e6).round() as u64,
            ..array::ReaderConfig::default()
        }
    }

    /// Check the values; the message names the key.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= 2000.0) {
            return Err(format!(
                "[sensor.i2c] rate_hz must be in (0, 2000], got {}",
                self.rate_hz
            ));
        }
        if self.dead_after == 0 {
            return Err("[sensor.i2c] dead_after must be at least 1".into());
        }
        if !(self.retry_dead_s.is_finite() && self.retry_dead_s >= 0.0) {
            return Err(format!(
                "[sensor.i2c] retry_dead_s must be a non-negative number, got {}",
                self.retry_dead_s
            ));
        }
        if self.mux_address > 0x7F || self.sensor_address > 0x7F {
            return Err("[sensor.i2c] addresses are 7-bit (0x00..=0x7F)".into());
        }
        Ok(())
    }
}

/// `[sensor.serial]`: the microcontroller bridge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SerialSourceConfig {
    /// The serial device.
    pub port: String,
    /// Baud rate (8N1, no flow control).
    pub baud: u32,
}

impl Default for SerialSourceConfig {
    fn default() -> Self {
        Self {
            port: "/dev/ttyACM0".into(),
            baud: serial::DEFAULT_BAUD,
        }
    }
}

/// `[sensor]`: hardware details. Which source runs is `[source] kind`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Seconds a whisker's reading must stay exactly the same before it is
    /// taken for stuck and sits out ([`stuck`]); 0 turns the check off.
    pub stuck_after_s: f64,
    /// Watch each whisker's reading against what the others explain, and
    /// leave out one that turned, or whose gain or offset changed
    /// ([`crate::core::fault`]). Off by default: it does not false-alarm
    /// in a simulated hour of gusts, but a 5 % offset takes it about 16 s
    /// (docs/reliability.md).
    pub fault_watch: bool,
    /// `[sensor.fault]`: the fault watch's thresholds.
    pub fault: crate::core::fault::FaultOptions,
    /// `[sensor.i2c]`.
    pub i2c: I2cSourceConfig,
    /// `[sensor.serial]`.
    pub serial: SerialSourceConfig,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            stuck_after_s: stuck::DEFAULT_AFTER_US as f64 / 1e6,
            fault_watch: false,
            fault: Default::default(),
            i2c: I2cSourceConfig::default(),
            serial: SerialSourceConfig::default(),
        }
    }
}

impl SensorConfig {
    /// Check the values; the message names the key.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.stuck_after_s.is_finite() && (0.0..=60.0).contains(&self.stuck_after_s)) {
            return Err(format!(
                "[sensor] stuck_after_s must be in [0, 60] (0: off), got {}",
                self.stuck_after_s
            ));
        }
        self.fault.validate()?;
        self.i2c.validate()?;
        if self.serial.baud == 0 {
            return Err("[sensor.serial] baud must be positive".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saturation_episodes() {
        let mut s = Saturation::default();
        let (none, z, x) = ([false; 3], [false, false, true], [true, false, false]);
        assert_eq!(s.observe(none, 0), None);
        assert_eq!(s.observe(z, 10), Some(SaturationChange::Saturated("Bz".into())));
        assert_eq!(s.observe(z, 20), None);
        assert_eq!(s.observe(none, 30), None);
        assert_eq!(
            s.observe(x, 40),
            Some(SaturationChange::Saturated("Bx, Bz".into()))
        );
        // In range from 50: over at 50 + IN_RANGE_AFTER_US, not before.
        assert_eq!(s.observe(none, 50), None);
        assert_eq!(s.observe(none, 49 + IN_RANGE_AFTER_US), None);
        // The clock went back: the wait restarts from there.
        assert_eq!(s.observe(none, 45), None);
        assert_eq!(s.observe(none, 44 + IN_RANGE_AFTER_US), None);
        assert_eq!(
            s.observe(none, 45 + IN_RANGE_AFTER_US),
            Some(SaturationChange::InRange)
        );
        assert_eq!(s.observe(none, 50 + IN_RANGE_AFTER_US), None);
        // A new episode starts afresh.
        assert_eq!(
            s.observe(z, 60 + IN_RANGE_AFTER_US),
            Some(SaturationChange::Saturated("Bz".into()))
        );
        assert_eq!(s.count, 4);
    }

    #[test]
    fn sensor_config_parses_with_defaults() {
        let c: SensorConfig = toml::from_str("").unwrap();
        assert_eq!(c, SensorConfig::default());
        assert_eq!(c.i2c.mux_address, 0x70);
        assert_eq!(c.i2c.sensor_address, 0x35);
        c.validate().unwrap();
        let text = r#"
            [i2c]
            bus = "/dev/i2c-3"
            mux_address = 0x71
            range = "short"
            mode = "low_power"
            rate_hz = 250.0
            [serial]
            port = "/dev/ttyUSB0"
            baud = 115200
        "#;
        let c: SensorConfig = toml::from_str(text).unwrap();
        assert_eq!(c.i2c.mux_address, 0x71);
        assert_eq!(c.i2c.range, tle493d::Range::Short);
        let r = c.i2c.reader_config();
        assert_eq!(r.sensor.mode, tle493d::Mode::LowPower);
        assert_eq!(r.sensor.range, tle493d::Range::Short);
        assert_eq!(r.rate_hz, 250.0);
        assert_eq!(c.serial.baud, 115200);
        assert!(toml::from_str::<SensorConfig>("[i2c]\nrate = 1.0\n").is_err());
        let bad = SensorConfig {
            i2c: I2cSourceConfig {
                rate_hz: 0.0,
                ..Default::default()
            },
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().contains("rate_hz"));
    }

    #[test]
    fn clocks() {
        let mut c = SteppingClock::new(10, 5);
        assert_eq!((c.now_us(), c.now_us()), (10, 15));
        let mut t = 0;
        let mut f = move || {
            t += 1;
            t
        };
        assert_eq!(Clock::now_us(&mut f), 1);
        let mut m = MonotonicClock::starting_now();
        let a = m.now_us();
        assert!(m.now_us() >= a);
    }
}
