//! The probe: scan the mux channels and say what answers, with a reading,
//! the read rate and a diagnosis of each failure (`flowshadow probe`).

use std::collections::BTreeMap;
use std::fmt;

use embedded_hal::i2c::I2c;

#[cfg(target_os = "linux")]
use super::array::{open_linux_bus, ArrayError};
use super::mux::{Tca9548a, CHANNELS};
use super::tle493d::{Sample, SensorInfo, Tle493d, Tle493dConfig, Tle493dError};
use super::Clock;
use crate::core::geometry::{Geometry, WhiskerPos};

/// [`probe`] over `/dev/i2c-N`, timed by the monotonic clock.
#[cfg(target_os = "linux")]
pub fn probe_linux(
    path: &str,
    geometry: Option<&Geometry>,
    config: &ProbeConfig,
) -> Result<ProbeReport, ArrayError> {
    let mut bus = open_linux_bus(path)?;
    Ok(probe(
        &mut bus,
        &mut super::MonotonicClock::starting_now(),
        geometry,
        config,
    ))
}

/// Probe settings.
#[derive(Debug, Clone, PartialEq)]
pub struct ProbeConfig {
    /// TCA9548A address.
    pub mux_address: u8,
    /// Sensor driver settings.
    pub sensor: Tle493dConfig,
    /// Channels to scan.
    pub channels: Vec<u8>,
    /// How long to read each found sensor back to back, microseconds.
    pub rate_duration_us: u64,
    /// At most this many reads per sensor for the rate.
    pub max_reads: u64,
    /// A sensor reading slower than this gets a diagnostic, Hz.
    pub min_rate_hz: f64,
}

impl Default for ProbeConfig {
    fn default() -> Self {
        Self {
            mux_address: super::mux::ADDRESS,
            sensor: Tle493dConfig::default(),
            channels: (0..CHANNELS).collect(),
            rate_duration_us: 2_000_000,
            max_reads: 100_000,
            min_rate_hz: 200.0,
        }
    }
}

/// What the probe found on one channel.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorProbe {
    /// Mux channel.
    pub channel: u8,
    /// The whisker the config puts here.
    pub whisker: Option<u32>,
    /// A sensor answered.
    pub found: bool,
    /// Its configuration, when it took.
    pub info: Option<SensorInfo>,
    /// One decoded reading.
    pub reading: Option<Sample>,
    /// Good reads during the rate measurement.
    pub reads_ok: u64,
    /// Failed reads during the rate measurement.
    pub reads_failed: u64,
    /// Good reads per second, back to back.
    pub rate_hz: Option<f64>,
    /// What looks wrong.
    pub diagnostics: Vec<String>,
}

/// What the probe found.
#[derive(Debug, Clone, PartialEq)]
pub struct ProbeReport {
    /// The mux address.
    pub mux_address: u8,
    /// The mux acknowledged.
    pub mux_found: bool,
    /// Per scanned channel.
    pub sensors: Vec<SensorProbe>,
    /// Array-wide findings (the mux, whiskers of the config not found, ...).
    pub diagnostics: Vec<String>,
}

impl ProbeReport {
    /// Whether nothing looks wrong.
    pub fn ok(&self) -> bool {
        self.mux_found && self.diagnostics.is_empty() && self.sensors.iter().all(|s| s.diagnostics.is_empty())
    }
}

impl fmt::Display for ProbeReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "mux TCA9548A at {:#04x}: {}",
            self.mux_address,
            if self.mux_found { "found" } else { "NOT FOUND" }
        )?;
        for s in &self.sensors {
            let who = s.whisker.map(|id| format!(" (whisker {id})")).unwrap_or_default();
            if !s.found {
                writeln!(f, "channel {}{who}: no sensor", s.channel)?;
            } else {
                write!(f, "channel {}{who}: TLE493D", s.channel)?;
                if let Some(i) = &s.info {
                    write!(
                        f,
                        ", version {:#04x} (type {}, HWV {})",
                        i.version,
                        i.type_bits(),
                        i.hardware_version()
                    )?;
                }
                if let Some(r) = &s.reading {
                    write!(
                        f,
                        ", B = ({:.2}, {:.2}, {:.2}) mT, {:.1} C",
                        r.b_mt[0], r.b_mt[1], r.b_mt[2], r.temp_c
                    )?;
                }
                if let Some(rate) = s.rate_hz {
                    write!(f, ", {rate:.0} reads/s ({} failed)", s.reads_failed)?;
                }
                writeln!(f)?;
            }
            for d in &s.diagnostics {
                writeln!(f, "  ! {d}")?;
            }
        }
        for d in &self.diagnostics {
            writeln!(f, "! {d}")?;
        }
        write!(
            f,
            "{}",
            if self.ok() {
                "probe: OK"
            } else {
                "probe: PROBLEMS FOUND"
            }
        )
    }
}

fn diagnose<E: embedded_hal::i2c::Error>(ch: u8, address: u8, e: &Tle493dError<E>) -> String {
    match e {
        e if e.is_address_nack() => format!("channel {ch}: no ACK at {address:#04x}"),
        Tle493dError::ConfigParityFlag => {
            format!("channel {ch}: parity error: the configuration write was not taken (CF = 0)")
        }
        Tle493dError::FuseParityFlag => {
            format!("channel {ch}: fuse parity error: the MOD1/MOD2 write was not taken (FF = 0)")
        }
        Tle493dError::ConfigNotTaken { .. } => format!("channel {ch}: {e}"),
        Tle493dError::AllOnes => format!(
            "channel {ch}: reads only 0xFF at {address:#04x}: the sensor does not drive SDA (power? wiring?)"
        ),
        e => format!("channel {ch}: {e}"),
    }
}

/// Scan the mux channels: for each, whether a sensor answers, its version,
/// one reading, its back-to-back read rate over `rate_duration_us` of
/// `clock`, and diagnostics. `geometry` (optional) names the whisker each
/// channel should hold.
pub fn probe<I: I2c, C: Clock>(
    i2c: &mut I,
    clock: &mut C,
    geometry: Option<&Geometry>,
    config: &ProbeConfig,
) -> ProbeReport {
    let mux = Tca9548a::new(config.mux_address);
    let address = config.sensor.address;
    let mut report = ProbeReport {
        mux_address: config.mux_address,
        mux_found: false,
        sensors: Vec::new(),
        diagnostics: Vec::new(),
    };
    let expected: Vec<WhiskerPos> = geometry.map(|g| g.whiskers().to_vec()).unwrap_or_default();
    for w in expected.iter().filter(|w| w.channel.is_none()) {
        report
            .diagnostics
            .push(format!("whisker {} has no mux channel in the config", w.id));
    }

    match mux.deselect(i2c) {
        Ok(()) => report.mux_found = true,
        Err(e) => {
            let why = if e.is_address_nack() {
                "no ACK".to_string()
            } else {
                e.to_string()
            };
            report.diagnostics.push(format!(
                "mux at {:#04x}: {why}: check its power, SDA/SCL, and A0..A2 (address = 0x70 + A2A1A0)",
                config.mux_address
            ));
            return report;
        }
    }
    match mux.control(i2c) {
        Ok(0) => {}
        Ok(v) => report.diagnostics.push(format!(
            "mux control register reads {v:#04x} after writing 0: is {:#04x} a TCA9548A?",
            config.mux_address
        )),
        Err(e) => report
            .diagnostics
            .push(format!("mux: reading the control register: {e}")),
    }
    if i2c.read(address, &mut [0u8]).is_ok() {
        report.diagnostics.push(format!(
            "a device answers at {address:#04x} with every mux channel off: a sensor is on the main bus, not behind the mux"
        ));
    }

    for &ch in &config.channels {
        let whisker = expected.iter().find(|w| w.channel == Some(ch)).map(|w| w.id);
        let mut p = SensorProbe {
            channel: ch,
            whisker,
            found: false,
            info: None,
            reading: None,
            reads_ok: 0,
            reads_failed: 0,
            rate_hz: None,
            diagnostics: Vec::new(),
        };
        if let Err(e) = mux.select_verified(i2c, ch) {
            p.diagnostics
                .push(format!("channel {ch}: selecting it failed: {e}"));
            report.sensors.push(p);
            continue;
        }
        let mut sensor = Tle493d::new(config.sensor);
        match sensor.init(i2c) {
            Ok(info) => {
                // More than one attempt is expected once after power-up (the
                // first write ignored): `info.attempts` says, no diagnostic.
                p.found = true;
                p.info = Some(info);
            }
            Err(e) => {
                p.found = !(e.is_address_nack() || matches!(e, Tle493dError::AllOnes));
                // An empty channel that no whisker uses is no problem.
                if p.found || whisker.is_some() {
                    p.diagnostics.push(diagnose(ch, address, &e));
                }
                report.sensors.push(p);
                continue;
            }
        }
        if whisker.is_none() && geometry.is_some() {
            p.diagnostics.push(format!(
                "channel {ch}: a sensor answers, but no whisker in the config uses this channel"
            ));
        }
        // One reading (the first after configuring may be stale or stuck).
        let mut first_err = None;
        for _ in 0..3 {
            match sensor.read(i2c) {
                Ok(s) => {
                    p.reading = Some(s);
                    break;
                }
                Err(e) => {
                    first_err.get_or_insert_with(|| diagnose(ch, address, &e));
                    if !sensor.is_initialised() && sensor.init(i2c).is_err() {
                        break;
                    }
                }
            }
        }
        if p.reading.is_none() {
            p.diagnostics
                .push(first_err.unwrap_or_else(|| format!("channel {ch}: no reading")));
        }
        if let Some(sat) = p.reading.map(|r| r.saturated()).filter(|s| s.contains(&true)) {
            p.diagnostics.push(format!(
                "channel {ch}: {} at the ADC's full scale: the magnet is too close to the sensor \
                 (or the whisker is held bent); in flight {}",
                super::axes_text(sat),
                if sat[0] || sat[1] {
                    "such samples are left out"
                } else {
                    "such samples' z is left out"
                }
            ));
        }
        // The rate, back to back.
        let mut kinds: BTreeMap<String, u64> = BTreeMap::new();
        let t0 = clock.now_us();
        let mut elapsed = 0;
        while elapsed < config.rate_duration_us && p.reads_ok + p.reads_failed < config.max_reads {
            match sensor.read(i2c) {
                Ok(_) => p.reads_ok += 1,
                Err(e) => {
                    p.reads_failed += 1;
                    *kinds.entry(e.to_string()).or_default() += 1;
                    if !sensor.is_initialised() && sensor.init(i2c).is_err() {
                        *kinds.entry("configuring again failed".into()).or_default() += 1;
                    }
                }
            }
            elapsed = clock.now_us().saturating_sub(t0);
        }
        if elapsed > 0 {
            let rate = p.reads_ok as f64 / (elapsed as f64 / 1e6);
            p.rate_hz = Some(rate);
            if rate < config.min_rate_hz {
                p.diagnostics.push(format!(
                    "channel {ch}: {rate:.0} good reads/s, below {:.0}/s",
                    config.min_rate_hz
                ));
            }
        }
        if p.reads_failed > 0 {
            let list: Vec<String> = kinds.iter().map(|(k, n)| format!("{k} (x{n})")).collect();
            p.diagnostics.push(format!(
                "channel {ch}: {} of {} reads failed: {}",
                p.reads_failed,
                p.reads_ok + p.reads_failed,
                list.join("; ")
            ));
        }
        report.sensors.push(p);
    }
    let _ = mux.deselect(i2c);

    if !config.channels.is_empty() && report.sensors.iter().all(|s| !s.found) {
        report.diagnostics.push(format!(
            "no sensor answers at {address:#04x} on any scanned channel"
        ));
    }
    for w in &expected {
        let Some(ch) = w.channel else { continue };
        match report.sensors.iter().find(|s| s.channel == ch) {
            Some(s) if s.found => {}
            Some(_) => report
                .diagnostics
                .push(format!("whisker {} (channel {ch}): no sensor found", w.id)),
            None => report
                .diagnostics
                .push(format!("whisker {} (channel {ch}): channel not scanned", w.id)),
        }
    }
    report
}

#[cfg(test)]
mod tests {
    use super::super::fake::{FakeBus, Fault};
    use super::super::SteppingClock;
    use super::*;
    use embedded_hal::i2c::{ErrorKind, NoAcknowledgeSource};
    use embedded_hal_mock::eh1::i2c::{Mock, Transaction as T};

    #[test]
    fn probe_reports_what_it_finds() {
        let mut bus = FakeBus::with_sensors(&[0, 1, 3]);
        bus.sensor_mut(3).unwrap().fault = Fault::BusParity;
        let mut clock = SteppingClock::new(0, 1_000); // one read per ms
        let config = ProbeConfig {
            channels: vec![0, 1, 2, 3],
            rate_duration_us: 100_000,
            min_rate_hz: 500.0,
            ..Default::default()
        };
        let rep = probe(&mut bus, &mut clock, Some(&Geometry::default_2x2()), &config);
        assert!(rep.mux_found);
        assert_eq!(rep.sensors.len(), 4);
        let s0 = &rep.sensors[0];
        assert!(s0.found && s0.diagnostics.is_empty(), "{:?}", s0.diagnostics);
        assert_eq!(s0.whisker, Some(1));
        assert_eq!(s0.info.unwrap().version, super::super::fake::FAKE_VERSION);
        assert!((s0.reading.unwrap().b_mt[2] - 130.0).abs() < 1e-9);
        assert_eq!(s0.reads_ok, 100);
        assert!((s0.rate_hz.unwrap() - 1000.0).abs() < 1e-6);
        let s2 = &rep.sensors[2];
        assert!(!s2.found);
        assert_eq!(s2.diagnostics, vec!["channel 2: no ACK at 0x35".to_string()]);
        let s3 = &rep.sensors[3];
        assert!(s3.found && s3.reading.is_none());
        assert_eq!(s3.reads_ok, 0);
        assert!(
            s3.diagnostics.iter().any(|d| d.contains("bus parity")),
            "{:?}",
            s3.diagnostics
        );
        assert!(s3.diagnostics.iter().any(|d| d.contains("below 500/s")));
        assert_eq!(
            rep.diagnostics,
            vec!["whisker 3 (channel 2): no sensor found".to_string()]
        );
        assert!(!rep.ok());
        let text = rep.to_string();
        assert!(
            text.contains("channel 0 (whisker 1): TLE493D, version 0x09"),
            "{text}"
        );
        assert!(text.contains("channel 2 (whisker 3): no sensor"), "{text}");
        assert!(text.ends_with("probe: PROBLEMS FOUND"));
        assert_eq!(bus.control(), 0);
    }

    #[test]
    fn probe_all_good_and_no_mux() {
        let mut bus = FakeBus::with_sensors(&[0, 1, 2, 3]);
        let mut clock = SteppingClock::new(0, 100);
        let config = ProbeConfig {
            rate_duration_us: 10_000,
            ..Default::default()
        };
        let rep = probe(&mut bus, &mut clock, Some(&Geometry::default_2x2()), &config);
        assert!(rep.ok(), "{rep}");
        assert_eq!(rep.sensors.iter().filter(|s| s.found).count(), 4);

        bus.mux_nack = true;
        let rep = probe(&mut bus, &mut clock, None, &config);
        assert!(!rep.mux_found && rep.sensors.is_empty());
        assert!(
            rep.diagnostics[0].starts_with("mux at 0x70: no ACK"),
            "{:?}",
            rep.diagnostics
        );
    }

    #[test]
    fn probe_explains_a_configuration_that_is_not_taken() {
        // Scripted: the sensor ACKs but never takes MOD1.
        let nack = ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address);
        let mut reset = vec![0u8; 23];
        reset[0x11] = 0x80;
        let mut script = vec![
            T::write(0x70, vec![0x00]),
            T::read(0x70, vec![0x00]),
            T::read(0x35, vec![0x00]).with_error(nack),
            T::write(0x70, vec![0x01]),
            T::read(0x70, vec![0x01]),
        ];
        for _ in 0..3 {
            script.extend([
                T::write(0x35, vec![0x11, 0x9D]),
                T::write(0x35, vec![0x11, 0x9D]),
                T::read(0x35, reset.clone()),
            ]);
        }
        script.push(T::write(0x70, vec![0x00]));
        let mut i2c = Mock::new(&script);
        let config = ProbeConfig {
            channels: vec![0],
            ..Default::default()
        };
        let rep = probe(&mut i2c, &mut SteppingClock::new(0, 1), None, &config);
        assert_eq!(
            rep.sensors[0].diagnostics,
            vec![
                "channel 0: the configuration write was not taken: register 0x11 wrote 0x9d, read back 0x80"
                    .to_string()
            ]
        );
        assert!(rep.sensors[0].found);
        i2c.done();
    }
}
