//! The array reader: every whisker's TLE493D behind the TCA9548A, read in a
//! fixed cycle by one owner of the bus.
//!
//! - [`ArrayReader::cycle`] selects each whisker's mux channel (the
//!   geometry's [`WhiskerPos::channel`]) in geometry order, reads its sensor
//!   and returns one [`Frame`]: raw mT per whisker, `None` for a whisker
//!   that failed or is dead, stamped with the injected [`Clock`] at the
//!   start of the cycle. (In master-controlled mode each sensor's data were
//!   converted right after the previous cycle's read: up to one period
//!   older than the stamp.)
//! - Failures are counted per whisker. A whisker that fails
//!   [`ReaderConfig::dead_after`] times in a row is dead: it is skipped,
//!   and tried again (configured from scratch) every
//!   [`ReaderConfig::retry_dead_us`]. State changes come out as
//!   [`ArrayEvent`]s; the frame still carries the other whiskers.
//! - [`spawn_i2c_thread`] runs the cycle at [`ReaderConfig::rate_hz`] on a
//!   dedicated OS thread and hands frames to tokio with
//!   [`mpsc::Sender::blocking_send`]; it never runs on, or blocks, the
//!   runtime.
//! - [`super::probe`] scans the mux channels and says what it found.

use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use embedded_hal::i2c::I2c;
use tokio::sync::mpsc;

use super::mux::{MuxError, Tca9548a, CHANNELS};
use super::tle493d::{Sample, Tle493d, Tle493dConfig, Tle493dError};
use super::Clock;
use crate::core::geometry::{Geometry, WhiskerPos};
use crate::core::pipeline::Frame;

/// Reader settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReaderConfig {
    /// Sensor driver settings (shared by every whisker).
    pub sensor: Tle493dConfig,
    /// TCA9548A address.
    pub mux_address: u8,
    /// Cycles per second (for [`spawn_i2c_thread`]).
    pub rate_hz: f64,
    /// Consecutive failures after which a whisker is dead.
    pub dead_after: u32,
    /// Microseconds between attempts to revive a dead whisker.
    pub retry_dead_us: u64,
    /// Disconnect every mux channel after each cycle.
    pub deselect_after_cycle: bool,
}

impl Default for ReaderConfig {
    fn default() -> Self {
        Self {
            sensor: Tle493dConfig::default(),
            mux_address: super::mux::ADDRESS,
            rate_hz: 200.0,
            dead_after: 10,
            retry_dead_us: 5_000_000,
            deselect_after_cycle: true,
        }
    }
}

/// A whisker and its mux channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WhiskerChannel {
    /// Whisker id.
    pub id: u32,
    /// Mux channel, 0..=7.
    pub channel: u8,
}

/// Why a reader cannot be built.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ArrayError {
    /// A whisker has no `channel` in the config.
    #[error("whisker {0} has no mux channel in the config (channel = 0..7)")]
    NoChannel(u32),
    /// A channel beyond the mux's eight.
    #[error("whisker {id}: mux channel {channel} does not exist (0..7)")]
    ChannelRange {
        /// Whisker id.
        id: u32,
        /// The channel.
        channel: u8,
    },
    /// Two whiskers on one channel.
    #[error("whiskers {first} and {second} are both on mux channel {channel}")]
    DuplicateChannel {
        /// The channel.
        channel: u8,
        /// One whisker.
        first: u32,
        /// The other.
        second: u32,
    },
    /// No whiskers.
    #[error("the array has no whiskers")]
    Empty,
    /// The rate is not a positive number.
    #[error("the read rate must be positive and finite, got {0} Hz")]
    Rate(f64),
    /// The I2C device could not be opened.
    #[error("{path}: {message}")]
    Open {
        /// The device.
        path: String,
        /// Why.
        message: String,
    },
}

/// The whiskers and channels of a geometry, in geometry order.
pub fn whisker_channels(geometry: &Geometry) -> Result<Vec<WhiskerChannel>, ArrayError> {
    channels_of(geometry.whiskers())
}

fn channels_of(whiskers: &[WhiskerPos]) -> Result<Vec<WhiskerChannel>, ArrayError> {
    whiskers
        .iter()
        .map(|w| {
            w.channel
                .map(|channel| WhiskerChannel { id: w.id, channel })
                .ok_or(ArrayError::NoChannel(w.id))
        })
        .collect()
}

fn check_channels(whiskers: &[WhiskerChannel]) -> Result<(), ArrayError> {
    if whiskers.is_empty() {
        return Err(ArrayError::Empty);
    }
    for (i, w) in whiskers.iter().enumerate() {
        if w.channel >= CHANNELS {
            return Err(ArrayError::ChannelRange {
                id: w.id,
                channel: w.channel,
            });
        }
        if let Some(v) = whiskers[..i].iter().find(|v| v.channel == w.channel) {
            return Err(ArrayError::DuplicateChannel {
                channel: w.channel,
                first: v.id,
                second: w.id,
            });
        }
    }
    Ok(())
}

/// Why one whisker gave no sample.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum WhiskerError<E> {
    /// Its mux channel could not be selected.
    #[error(transparent)]
    Mux(MuxError<E>),
    /// Its sensor failed.
    #[error(transparent)]
    Sensor(Tle493dError<E>),
}

/// A change of a whisker's state, for the log and STATUSTEXT.
#[derive(Debug, Clone, PartialEq)]
pub enum ArrayEvent {
    /// The whisker failed `dead_after` times in a row and is now skipped.
    WhiskerDead {
        /// Whisker id.
        id: u32,
        /// The last error.
        error: String,
    },
    /// A dead whisker gave a good sample again.
    WhiskerBack {
        /// Whisker id.
        id: u32,
    },
    /// The sensor's ADC hung (frame counter stuck) and it was configured
    /// again.
    WhiskerReinitialised {
        /// Whisker id.
        id: u32,
        /// What was seen.
        reason: String,
    },
    /// An axis of the whisker's sensor reads at the ADC's full scale: a
    /// saturation episode started, or another axis joined it (see
    /// [`Saturation`](super::Saturation)). With Bx or By there, the
    /// whisker sits out every such frame; with Bz alone, its z is left out.
    WhiskerSaturated {
        /// Whisker id.
        id: u32,
        /// The axes at full scale in the episode so far (`"Bx, Bz"`).
        axes: String,
    },
    /// A saturated whisker has read within range for
    /// [`IN_RANGE_AFTER_US`](super::IN_RANGE_AFTER_US).
    WhiskerInRange {
        /// Whisker id.
        id: u32,
    },
}

impl ArrayEvent {
    /// The event as a MAVLink STATUSTEXT text: at most 50 bytes.
    pub fn status_text(&self) -> String {
        let mut t = self.to_string();
        if t.len() > 50 {
            let mut end = 50;
            while !t.is_char_boundary(end) {
                end -= 1;
            }
            t.truncate(end);
        }
        t
    }
}

impl fmt::Display for ArrayEvent {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ArrayEvent::WhiskerDead { id, error } => write!(f, "whisker {id} dead: {error}"),
            ArrayEvent::WhiskerBack { id } => write!(f, "whisker {id} back"),
            ArrayEvent::WhiskerReinitialised { id, .. } => {
                write!(f, "whisker {id}: ADC hang-up, sensor reset")
            }
            ArrayEvent::WhiskerSaturated { id, axes } => {
                f.write_str(&super::SaturationChange::Saturated(axes.clone()).text(*id))
            }
            ArrayEvent::WhiskerInRange { id } => f.write_str(&super::SaturationChange::InRange.text(*id)),
        }
    }
}

/// One whisker's counters.
#[derive(Debug, Clone, PartialEq)]
pub struct WhiskerStatus {
    /// Whisker id.
    pub id: u32,
    /// Mux channel.
    pub channel: u8,
    /// Whether it is dead now.
    pub dead: bool,
    /// Good samples.
    pub samples: u64,
    /// Failed reads (every attempt, including revivals).
    pub errors: u64,
    /// Failures since the last good sample.
    pub consecutive_errors: u32,
    /// ADC hang-ups cured by configuring again.
    pub hangups: u64,
    /// Good samples with an axis at the ADC's full scale (counted in
    /// `samples` too; see [`ArrayEvent::WhiskerSaturated`]).
    pub saturated: u64,
    /// The last error.
    pub last_error: Option<String>,
}

struct Slot {
    id: u32,
    channel: u8,
    sensor: Tle493d,
    dead: bool,
    next_retry_us: u64,
    samples: u64,
    errors: u64,
    consecutive: u32,
    saturation: super::Saturation,
    last_error: Option<String>,
}

/// Reads the array; owns the bus.
pub struct ArrayReader<I, C> {
    i2c: I,
    mux: Tca9548a,
    slots: Vec<Slot>,
    config: ReaderConfig,
    clock: C,
    cycles: u64,
    mux_errors: u64,
    events_dropped: u64,
}

impl<I: I2c, C: Clock> ArrayReader<I, C> {
    /// A reader of these whiskers (frame order = this order).
    pub fn new(
        i2c: I,
        whiskers: &[WhiskerChannel],
        config: ReaderConfig,
        clock: C,
    ) -> Result<Self, ArrayError> {
        check_channels(whiskers)?;
        if !(config.rate_hz.is_finite() && config.rate_hz > 0.0) {
            return Err(ArrayError::Rate(config.rate_hz));
        }
        let slots = whiskers
            .iter()
            .map(|w| Slot {
                id: w.id,
                channel: w.channel,
                sensor: Tle493d::new(config.sensor),
                dead: false,
                next_retry_us: 0,
                samples: 0,
                errors: 0,
                consecutive: 0,
                saturation: super::Saturation::default(),
                last_error: None,
            })
            .collect();
        Ok(Self {
            i2c,
            mux: Tca9548a::new(config.mux_address),
            slots,
            config,
            clock,
            cycles: 0,
            mux_errors: 0,
            events_dropped: 0,
        })
    }

    /// A reader of a geometry's whiskers, on their configured channels.
    pub fn from_geometry(
        i2c: I,
        geometry: &Geometry,
        config: ReaderConfig,
        clock: C,
    ) -> Result<Self, ArrayError> {
        Self::new(i2c, &whisker_channels(geometry)?, config, clock)
    }

    /// The settings.
    pub fn config(&self) -> &ReaderConfig {
        &self.config
    }

    /// Cycles run.
    pub fn cycles(&self) -> u64 {
        self.cycles
    }

    /// Failed mux deselects after a cycle.
    pub fn mux_errors(&self) -> u64 {
        self.mux_errors
    }

    /// Events [`spawn_i2c_thread`] dropped because their channel was full.
    pub fn events_dropped(&self) -> u64 {
        self.events_dropped
    }

    /// The bus.
    pub fn bus(&self) -> &I {
        &self.i2c
    }

    /// The bus, to change (e.g. to inject faults into a fake).
    pub fn bus_mut(&mut self) -> &mut I {
        &mut self.i2c
    }

    /// Give the bus back.
    pub fn into_bus(self) -> I {
        self.i2c
    }

    /// Every whisker's counters, in frame order.
    pub fn status(&self) -> Vec<WhiskerStatus> {
        self.slots
            .iter()
            .map(|s| WhiskerStatus {
                id: s.id,
                channel: s.channel,
                dead: s.dead,
                samples: s.samples,
                errors: s.errors,
                consecutive_errors: s.consecutive,
                hangups: s.sensor.hangups(),
                saturated: s.saturation.count,
                last_error: s.last_error.clone(),
            })
            .collect()
    }

    fn read_slot(&mut self, i: usize) -> Result<Sample, WhiskerError<I::Error>> {
        let slot = &mut self.slots[i];
        self.mux
            .select(&mut self.i2c, slot.channel)
            .map_err(WhiskerError::Mux)?;
        if !slot.sensor.is_initialised() {
            slot.sensor.init(&mut self.i2c).map_err(WhiskerError::Sensor)?;
        }
        slot.sensor.read(&mut self.i2c).map_err(|e| {
            if e.needs_reinit() {
                slot.sensor.invalidate();
            }
            WhiskerError::Sensor(e)
        })
    }

    /// One cycle over every whisker; state changes are appended to `events`.
    pub fn cycle(&mut self, events: &mut Vec<ArrayEvent>) -> Frame {
        let t = self.clock.now_us();
        let mut frame = Frame::new(self.slots.len());
        frame.time_us = t;
        for i in 0..self.slots.len() {
            if self.slots[i].dead && t < self.slots[i].next_retry_us {
                continue;
            }
            let result = self.read_slot(i);
            let (dead_after, retry) = (self.config.dead_after.max(1), self.config.retry_dead_us);
            let slot = &mut self.slots[i];
            match result {
                Ok(sample) => {
                    slot.samples += 1;
                    slot.consecutive = 0;
                    if slot.dead {
                        slot.dead = false;
                        events.push(ArrayEvent::WhiskerBack { id: slot.id });
                    }
                    let sat = sample.saturated();
                    match slot.saturation.observe(sat, t) {
                        Some(super::SaturationChange::Saturated(axes)) => {
                            events.push(ArrayEvent::WhiskerSaturated { id: slot.id, axes });
                        }
                        Some(super::SaturationChange::InRange) => {
                            events.push(ArrayEvent::WhiskerInRange { id: slot.id });
                        }
                        None => {}
                    }
                    frame.set_sample(i, sample.b_mt, sat);
                }
                Err(e) => {
                    let text = e.to_string();
                    slot.errors += 1;
                    slot.consecutive = slot.consecutive.saturating_add(1);
                    slot.last_error = Some(text.clone());
                    if matches!(
                        e,
                        WhiskerError::Sensor(Tle493dError::FrameStuck {
                            reinitialised: true,
                            ..
                        })
                    ) {
                        events.push(ArrayEvent::WhiskerReinitialised {
                            id: slot.id,
                            reason: text.clone(),
                        });
                    }
                    if slot.dead {
                        slot.next_retry_us = t.saturating_add(retry);
                    } else if slot.consecutive >= dead_after {
                        slot.dead = true;
                        slot.next_retry_us = t.saturating_add(retry);
                        slot.sensor.invalidate();
                        events.push(ArrayEvent::WhiskerDead {
                            id: slot.id,
                            error: text,
                        });
                    }
                }
            }
        }
        if self.config.deselect_after_cycle && self.mux.deselect(&mut self.i2c).is_err() {
            self.mux_errors += 1;
        }
        self.cycles += 1;
        frame
    }
}

/// The I2C thread: stop it with [`I2cThread::stop`] (or drop the frame
/// receiver, which ends it too).
pub struct I2cThread<I, C> {
    stop: Arc<AtomicBool>,
    handle: JoinHandle<ArrayReader<I, C>>,
}

impl<I, C> I2cThread<I, C> {
    /// The stop flag: set it (from anywhere, async code included) and the
    /// thread ends after its current cycle.
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        self.stop.clone()
    }

    /// Whether the thread has ended.
    pub fn is_finished(&self) -> bool {
        self.handle.is_finished()
    }

    /// Set the stop flag and wait for the thread; returns the reader (and
    /// so its counters and the bus). This blocks: from async code, call it
    /// in `spawn_blocking`. The frame receiver must be drained or dropped,
    /// or the thread may sit in `blocking_send`.
    pub fn stop(self) -> std::thread::Result<ArrayReader<I, C>> {
        self.stop.store(true, Ordering::Relaxed);
        self.handle.join()
    }
}

fn sleep_until(deadline: Instant, stop: &AtomicBool) {
    loop {
        let now = Instant::now();
        if now >= deadline || stop.load(Ordering::Relaxed) {
            return;
        }
        std::thread::sleep((deadline - now).min(Duration::from_millis(20)));
    }
}

/// Run `reader` at its configured rate on a new OS thread, sending every
/// frame with `blocking_send` (so a full frame channel holds the cycle back)
/// and every event with `try_send` (an event that finds the channel full is
/// dropped and counted in [`ArrayReader::events_dropped`]; give the channel
/// room, e.g. 64). The thread ends when the stop flag is set or the frame
/// receiver is dropped; it never touches the tokio runtime.
pub fn spawn_i2c_thread<I, C>(
    mut reader: ArrayReader<I, C>,
    frames: mpsc::Sender<Frame>,
    events: mpsc::Sender<ArrayEvent>,
) -> std::io::Result<I2cThread<I, C>>
where
    I: I2c + Send + 'static,
    C: Clock + Send + 'static,
{
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let period = Duration::from_secs_f64(1.0 / reader.config.rate_hz);
    let handle = std::thread::Builder::new()
        .name("flowshadow-i2c".into())
        .spawn(move || {
            let mut pending = Vec::new();
            let mut next = Instant::now();
            while !flag.load(Ordering::Relaxed) {
                let frame = reader.cycle(&mut pending);
                for e in pending.drain(..) {
                    // Never stall the cycle for a slow event consumer.
                    if let Err(mpsc::error::TrySendError::Full(_)) = events.try_send(e) {
                        reader.events_dropped += 1;
                    }
                }
                if frames.blocking_send(frame).is_err() {
                    break;
                }
                next += period;
                let now = Instant::now();
                if next > now {
                    sleep_until(next, &flag);
                } else if now - next > period {
                    // Fell behind by more than a cycle: do not burst to catch up.
                    next = now;
                }
            }
            reader
        })?;
    Ok(I2cThread { stop, handle })
}

/// Open `/dev/i2c-N`.
#[cfg(target_os = "linux")]
pub fn open_linux_bus(path: &str) -> Result<linux_embedded_hal::I2cdev, ArrayError> {
    linux_embedded_hal::I2cdev::new(path).map_err(|e| ArrayError::Open {
        path: path.to_string(),
        message: e.to_string(),
    })
}

/// A reader of `geometry` over `/dev/i2c-N`.
#[cfg(target_os = "linux")]
pub fn open_linux<C: Clock>(
    path: &str,
    geometry: &Geometry,
    config: ReaderConfig,
    clock: C,
) -> Result<ArrayReader<linux_embedded_hal::I2cdev, C>, ArrayError> {
    ArrayReader::from_geometry(open_linux_bus(path)?, geometry, config, clock)
}

#[cfg(test)]
mod tests {
    use super::super::fake::{FakeBus, Fault};
    use super::super::probe::{probe, ProbeConfig};
    use super::super::SteppingClock;
    use super::*;

    fn reader(bus: FakeBus, config: ReaderConfig) -> ArrayReader<FakeBus, SteppingClock> {
        ArrayReader::from_geometry(
            bus,
            &Geometry::default_2x2(),
            config,
            SteppingClock::new(0, 5_000),
        )
        .unwrap()
    }

    #[test]
    fn reads_every_whisker_in_geometry_order() {
        let mut bus = FakeBus::with_sensors(&[0, 1, 2, 3]);
        for ch in 0..4 {
            bus.sensor_mut(ch).unwrap().field_raw = [10 * (ch as i16 + 1), 0, 0];
        }
        let mut r = reader(bus, ReaderConfig::default());
        let mut ev = Vec::new();
        let f = r.cycle(&mut ev);
        assert_eq!(f.time_us, 0);
        let f = r.cycle(&mut ev);
        assert_eq!(f.time_us, 5_000);
        for (i, s) in f.samples.iter().enumerate() {
            let b = s.expect("every whisker read");
            assert!((b[0] - 1.3 * (i as f64 + 1.0)).abs() < 1e-9, "{i}: {b:?}");
        }
        assert!(ev.is_empty());
        assert_eq!(r.bus().control(), 0, "deselected after the cycle");
        assert!(r.status().iter().all(|s| s.samples == 2 && s.errors == 0));
    }

    #[test]
    fn a_failing_whisker_dies_and_comes_back() {
        let bus = FakeBus::with_sensors(&[0, 1, 2, 3]);
        let config = ReaderConfig {
            dead_after: 3,
            retry_dead_us: 20_000,
            ..Default::default()
        };
        let mut r = reader(bus, config);
        let mut ev = Vec::new();
        r.cycle(&mut ev); // t = 0
        r.bus_mut().sensor_mut(2).unwrap().fault = Fault::Nack; // whisker 3 unplugged
        let mut frames = Vec::new();
        for _ in 0..3 {
            frames.push(r.cycle(&mut ev)); // t = 5, 10, 15 ms
        }
        for f in &frames {
            assert!(f.samples[2].is_none());
            assert!(f.samples[0].is_some() && f.samples[1].is_some() && f.samples[3].is_some());
        }
        assert_eq!(ev.len(), 1);
        match &ev[0] {
            ArrayEvent::WhiskerDead { id, error } => {
                assert_eq!(*id, 3);
                assert!(error.contains("NoAcknowledge"), "{error}");
            }
            e => panic!("{e:?}"),
        }
        assert_eq!(ev[0].to_string().split(':').next(), Some("whisker 3 dead"));
        assert_eq!(
            ev[0].status_text(),
            "whisker 3 dead: I2C error at 0x35: NoAcknowledge(A"
        );
        let st = &r.status()[2];
        assert!(st.dead);
        assert_eq!((st.errors, st.consecutive_errors), (3, 3));
        // Dead: skipped until t >= 15 + 20 = 35 ms (reads at 20, 25, 30 skip it).
        let reads_before = r.bus().sensor(2).unwrap().reads;
        ev.clear();
        for _ in 0..3 {
            r.cycle(&mut ev);
        }
        assert_eq!(r.status()[2].errors, 3, "not tried while dead");
        // t = 35: tried (and fails: errors 4), next try at 55.
        r.cycle(&mut ev);
        assert_eq!(r.status()[2].errors, 4);
        assert!(ev.is_empty());
        // Plugged back (a fresh power-up): at t = 55 it is configured and read.
        let s = r.bus_mut().sensor_mut(2).unwrap();
        s.fault = Fault::None;
        s.power_cycle();
        for _ in 0..3 {
            let f = r.cycle(&mut ev); // 40, 45, 50
            assert!(f.samples[2].is_none());
        }
        let f = r.cycle(&mut ev); // 55
        assert!(f.samples[2].is_some());
        assert_eq!(ev, vec![ArrayEvent::WhiskerBack { id: 3 }]);
        assert!(r.bus().sensor(2).unwrap().reads > reads_before);
        let st = &r.status()[2];
        assert!(!st.dead && st.consecutive_errors == 0);
    }

    /// An axis at the ADC's full scale: Bx or By and the whisker sits out
    /// the frame, Bz alone and its z is NaN; counted; one event when an
    /// episode starts, one when an axis joins it, and one when it has read
    /// in range for `IN_RANGE_AFTER_US`, however often it flickers in
    /// between.
    #[test]
    fn full_scale_axes_are_left_out_and_reported_once() {
        use super::super::IN_RANGE_AFTER_US;
        let bus = FakeBus::with_sensors(&[0, 1, 2, 3]);
        let mut r = reader(bus, ReaderConfig::default()); // 5 ms a cycle
        let mut ev = Vec::new();
        r.cycle(&mut ev);
        r.bus_mut().sensor_mut(1).unwrap().field_raw = [2047, 10, 100]; // whisker 2
        r.bus_mut().sensor_mut(2).unwrap().field_raw = [10, 20, -2048]; // whisker 3
                                                                        // The sensor converts on a read: the new field shows from the next.
        r.cycle(&mut ev);
        ev.clear();
        let f = r.cycle(&mut ev);
        assert_eq!(f.samples[1], None);
        let b = f.samples[2].expect("in plane in range");
        assert!((b[0] - 1.3).abs() < 1e-9 && (b[1] - 2.6).abs() < 1e-9 && b[2].is_nan());
        assert!(f.samples[0].is_some_and(|b| b[2].is_finite()) && f.samples[3].is_some());
        assert_eq!(
            ev,
            vec![
                ArrayEvent::WhiskerSaturated {
                    id: 2,
                    axes: "Bx".into()
                },
                ArrayEvent::WhiskerSaturated {
                    id: 3,
                    axes: "Bz".into()
                },
            ]
        );
        assert_eq!(ev[1].status_text(), "whisker 3: Bz at full scale");
        // Flickering: in range, then at full scale again, no new event.
        ev.clear();
        r.bus_mut().sensor_mut(1).unwrap().field_raw = [2046, 10, 100];
        r.cycle(&mut ev);
        let f = r.cycle(&mut ev);
        assert!(f.samples[1].is_some());
        r.bus_mut().sensor_mut(1).unwrap().field_raw = [-2048, 10, 100];
        r.cycle(&mut ev);
        let f = r.cycle(&mut ev);
        assert_eq!(f.samples[1], None);
        assert!(ev.is_empty(), "{ev:?}");
        // By joins whisker 3's Bz episode: said, now it sits out.
        r.bus_mut().sensor_mut(2).unwrap().field_raw = [10, 2047, -2048];
        r.cycle(&mut ev);
        let f = r.cycle(&mut ev);
        assert_eq!(f.samples[2], None);
        assert_eq!(
            ev,
            vec![ArrayEvent::WhiskerSaturated {
                id: 3,
                axes: "By, Bz".into()
            }]
        );
        // In range for good: one event each, IN_RANGE_AFTER_US after the
        // first sample in range.
        ev.clear();
        r.bus_mut().sensor_mut(1).unwrap().field_raw = [100, 10, 100];
        r.bus_mut().sensor_mut(2).unwrap().field_raw = [10, 20, 100];
        r.cycle(&mut ev); // still shows the last conversion
        let cycles = IN_RANGE_AFTER_US / 5_000;
        for _ in 0..cycles {
            r.cycle(&mut ev);
        }
        assert!(ev.is_empty(), "{ev:?}");
        r.cycle(&mut ev);
        assert_eq!(
            ev,
            vec![
                ArrayEvent::WhiskerInRange { id: 2 },
                ArrayEvent::WhiskerInRange { id: 3 },
            ]
        );
        // Whisker 2 at full scale in 6 samples (2, the flicker, then 4
        // until its field changed), whisker 3 in all 8.
        let st = r.status();
        assert_eq!((st[0].saturated, st[1].saturated, st[2].saturated), (0, 6, 8));
        assert!(st.iter().all(|s| s.errors == 0 && !s.dead));
        // The probe says so too.
        let mut bus = FakeBus::with_sensors(&[0]);
        bus.sensor_mut(0).unwrap().field_raw = [10, 10, 2047];
        let config = ProbeConfig {
            channels: vec![0],
            rate_duration_us: 10_000,
            ..Default::default()
        };
        let rep = probe(&mut bus, &mut SteppingClock::new(0, 1_000), None, &config);
        let d = &rep.sensors[0].diagnostics;
        assert!(
            d.iter()
                .any(|d| d.starts_with("channel 0: Bz at the ADC's full scale")
                    && d.ends_with("such samples' z is left out")),
            "{d:?}"
        );
    }

    #[test]
    fn a_hang_up_is_cured_and_reported() {
        let bus = FakeBus::with_sensors(&[0, 1, 2, 3]);
        let mut r = reader(bus, ReaderConfig::default());
        let mut ev = Vec::new();
        r.cycle(&mut ev);
        r.bus_mut().sensor_mut(1).unwrap().fault = Fault::Hang;
        // The conversion triggered by the last read still comes out; then
        // the counter is stuck once, twice (configured again), and cured.
        let f: Vec<Frame> = (0..4).map(|_| r.cycle(&mut ev)).collect();
        let got: Vec<bool> = f.iter().map(|f| f.samples[1].is_some()).collect();
        assert_eq!(got, [true, false, false, true]);
        assert!(f.iter().all(|f| f.samples[0].is_some()));
        assert_eq!(ev.len(), 1);
        assert!(
            matches!(&ev[0], ArrayEvent::WhiskerReinitialised { id: 2, reason } if reason.contains("hang-up"))
        );
        assert_eq!(r.status()[1].hangups, 1);
        // A hang that configuring cannot cure kills the whisker.
        r.bus_mut().sensor_mut(1).unwrap().fault = Fault::HangForever;
        ev.clear();
        for _ in 0..30 {
            r.cycle(&mut ev);
        }
        assert!(ev
            .iter()
            .any(|e| matches!(e, ArrayEvent::WhiskerDead { id: 2, .. })));
        assert!(r.status()[1].dead);
        assert!(!r.status()[0].dead);
    }

    #[test]
    fn a_sensor_reset_is_noticed_and_reconfigured() {
        let bus = FakeBus::with_sensors(&[0, 1, 2, 3]);
        let mut r = reader(bus, ReaderConfig::default());
        let mut ev = Vec::new();
        r.cycle(&mut ev);
        // A brown-out: the sensor is back in its power-up state (CF = 0).
        r.bus_mut().sensor_mut(3).unwrap().power_cycle();
        let f = r.cycle(&mut ev);
        assert!(f.samples[3].is_none());
        assert!(
            r.status()[3].last_error.as_deref().unwrap().contains("CF"),
            "{:?}",
            r.status()[3]
        );
        let f = r.cycle(&mut ev);
        assert!(f.samples[3].is_some());
        assert!(ev.is_empty());
    }

    #[test]
    fn config_errors() {
        let bus = FakeBus::new();
        let ch = |id, channel| WhiskerChannel { id, channel };
        let c = ReaderConfig::default();
        let clock = SteppingClock::new(0, 1);
        let e = ArrayReader::new(bus.clone(), &[ch(1, 0), ch(2, 0)], c, clock).err();
        assert_eq!(
            e,
            Some(ArrayError::DuplicateChannel {
                channel: 0,
                first: 1,
                second: 2
            })
        );
        let e = ArrayReader::new(bus.clone(), &[ch(1, 8)], c, clock).err();
        assert_eq!(e, Some(ArrayError::ChannelRange { id: 1, channel: 8 }));
        let e = ArrayReader::new(bus.clone(), &[], c, clock).err();
        assert_eq!(e, Some(ArrayError::Empty));
        let bad = ReaderConfig { rate_hz: 0.0, ..c };
        let e = ArrayReader::new(bus.clone(), &[ch(1, 0)], bad, clock).err();
        assert_eq!(e, Some(ArrayError::Rate(0.0)));
        let w = |id, channel| WhiskerPos {
            id,
            x_mm: id as f64 * 40.0,
            y_mm: 0.0,
            channel,
        };
        let g = Geometry::new(15.0, vec![w(1, Some(0)), w(2, None)]).unwrap();
        let e = ArrayReader::from_geometry(bus, &g, c, clock).err();
        assert_eq!(e, Some(ArrayError::NoChannel(2)));
    }

    #[test]
    fn the_thread_hands_frames_over_and_stops() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async {
            let bus = FakeBus::with_sensors(&[0, 1, 2, 3]);
            let config = ReaderConfig {
                rate_hz: 1000.0,
                dead_after: 2,
                ..Default::default()
            };
            let mut r = reader(bus, config);
            r.bus_mut().sensor_mut(0).unwrap().fault = Fault::Nack;
            let (ftx, mut frx) = mpsc::channel(16);
            let (etx, mut erx) = mpsc::channel(16);
            let thread = spawn_i2c_thread(r, ftx, etx).unwrap();
            let mut last = None;
            for _ in 0..20 {
                let f = tokio::time::timeout(Duration::from_secs(5), frx.recv())
                    .await
                    .expect("a frame in time")
                    .expect("the thread runs");
                assert!(f.samples[0].is_none());
                assert!(f.samples[1].is_some());
                if let Some(t) = last {
                    assert_eq!(f.time_us, t + 5_000, "stamped by the injected clock");
                }
                last = Some(f.time_us);
            }
            let e = erx.recv().await.unwrap();
            assert!(matches!(e, ArrayEvent::WhiskerDead { id: 1, .. }));
            let flag = thread.stop_flag();
            flag.store(true, Ordering::Relaxed);
            let r = tokio::task::spawn_blocking(move || {
                // Drain so that a full channel cannot hold the thread.
                while frx.try_recv().is_ok() {}
                thread.stop().expect("no panic")
            })
            .await
            .unwrap();
            assert!(r.cycles() >= 20);
            assert!(r.status()[0].dead);
        });
    }

    #[test]
    fn the_thread_ends_when_the_receiver_is_dropped() {
        let bus = FakeBus::with_sensors(&[0, 1, 2, 3]);
        let r = reader(
            bus,
            ReaderConfig {
                rate_hz: 2000.0,
                ..Default::default()
            },
        );
        let (ftx, frx) = mpsc::channel(1);
        let (etx, _erx) = mpsc::channel(1);
        let thread = spawn_i2c_thread(r, ftx, etx).unwrap();
        drop(frx);
        let t0 = Instant::now();
        while !thread.is_finished() {
            assert!(t0.elapsed() < Duration::from_secs(5));
            std::thread::sleep(Duration::from_millis(1));
        }
        thread.stop().unwrap();
    }
}
