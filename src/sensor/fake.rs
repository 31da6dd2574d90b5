//! A simulated I2C bus: TLE493D-W2B6 sensors behind a TCA9548A, with faults
//! to inject. For tests and dry runs of the array reader and the probe.
//!
//! The model follows the register map in [`tle493d`](super::tle493d) but
//! computes its parity flags with its own code (bit by bit), so a test
//! against it is not the driver checking itself:
//! - the mux's control register selects channels; a sensor answers only
//!   when its channel alone is connected (two connected sensors: a bus
//!   error, as address clashes would be);
//! - writes set the register pointer and auto-increment; only 0x07..=0x13
//!   are writable (WA is read-only);
//! - reads start at 0x00 when MOD1.PR = 1, else at the register pointer
//!   (a guess at the 2-byte protocol that is enough for tests);
//! - master-controlled mode with TRIG = 1x converts after a read that
//!   passed register 0x05; low-power and fast mode convert before every
//!   read (as if free-running fast); each conversion advances FRM;
//! - after power-up the data registers hold the -2048 pattern, PD = 0, and
//!   Config has the wrong CP (CF = 0), as the real part does.

use embedded_hal::i2c::{ErrorKind, ErrorType, I2c, NoAcknowledgeSource, Operation};

use super::tle493d::reg;

/// A fault a simulated sensor shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Fault {
    /// None.
    #[default]
    None,
    /// Does not acknowledge its address (unplugged).
    Nack,
    /// Answers with 0xFF only.
    AllOnes,
    /// The P bit is flipped on every read.
    BusParity,
    /// T = 1.
    TestMode,
    /// PD0 = PD3 = 0.
    NotConverted,
    /// The data registers show the -2048 pattern.
    Unconverted,
    /// The ADC hangs (FRM stops) until the sensor is configured again.
    Hang,
    /// The ADC hangs, and configuring does not help.
    HangForever,
}

/// One simulated TLE493D-W2B6.
#[derive(Debug, Clone)]
pub struct FakeSensor {
    regs: [u8; reg::MAP_LEN],
    pointer: u8,
    pd: bool,
    frame: u8,
    /// Raw Bx, By, Bz of the next conversion.
    pub field_raw: [i16; 3],
    /// Added to `field_raw` after each conversion.
    pub field_step: [i16; 3],
    /// Raw temperature (12 bits, the two low bits dropped).
    pub raw_temp: i16,
    /// The fault it shows.
    pub fault: Fault,
    /// The next this many writes are acknowledged but not taken.
    pub ignore_writes: u32,
    /// Conversions done.
    pub conversions: u64,
    /// Reads served.
    pub reads: u64,
}

/// The reserved byte 0x12 of a simulated part.
pub const FAKE_RESERVED: u8 = 0x5A;
/// The version register of a simulated part (a made-up value).
pub const FAKE_VERSION: u8 = 0x09;

impl Default for FakeSensor {
    fn default() -> Self {
        Self::new()
    }
}

impl FakeSensor {
    /// A sensor just after power-up.
    pub fn new() -> Self {
        let mut s = Self {
            regs: [0; reg::MAP_LEN],
            pointer: 0,
            pd: false,
            frame: 0,
            field_raw: [100, -50, 1000],
            field_step: [0, 0, 0],
            raw_temp: 1180,
            fault: Fault::None,
            ignore_writes: 0,
            conversions: 0,
            reads: 0,
        };
        s.power_cycle();
        s
    }

    /// Back to the power-up state (the field and fault settings stay).
    pub fn power_cycle(&mut self) {
        let mut r = [0u8; reg::MAP_LEN];
        r[..6].copy_from_slice(&[0x80, 0x80, 0x80, 0x80, 0x00, 0x00]);
        r[0x07..=0x0C].copy_from_slice(&[0x80, 0x7F, 0x80, 0x7F, 0x80, 0x7F]);
        r[0x0D..=0x0F].copy_from_slice(&[0x38, 0x38, 0x38]);
        r[0x10] = 0x01;
        r[0x11] = 0x80;
        r[0x12] = FAKE_RESERVED;
        r[0x13] = 0x00;
        r[0x16] = FAKE_VERSION;
        self.regs = r;
        self.pointer = 0;
        self.pd = false;
        self.frame = 0;
    }

    /// A register's value.
    pub fn register(&self, addr: u8) -> u8 {
        self.regs[addr as usize]
    }

    fn ones(bytes: &[u8]) -> u32 {
        let mut n = 0;
        for b in bytes {
            for i in 0..8 {
                n += u32::from((b >> i) & 1);
            }
        }
        n
    }

    fn fuse_ok(&self) -> bool {
        let mod1 = self.regs[0x11];
        let prd = self.regs[0x13] >> 5;
        Self::ones(&[mod1, prd]) % 2 == 1
    }

    fn config_ok(&self) -> bool {
        let mut b = self.regs[0x07..=0x10].to_vec();
        b[0x0D - 0x07] &= 0x7F; // WA
        b[0x0E - 0x07] &= 0x3F; // TST
        b[0x0F - 0x07] &= 0x3F; // PH
        Self::ones(&b) % 2 == 1
    }

    fn mode(&self) -> u8 {
        self.regs[0x11] & 0x03
    }

    fn trig(&self) -> u8 {
        (self.regs[0x10] >> 4) & 0x03
    }

    fn one_byte_reads(&self) -> bool {
        self.regs[0x11] & 0x10 != 0
    }

    fn convert(&mut self) {
        if matches!(self.fault, Fault::Hang | Fault::HangForever) {
            return;
        }
        let to12 = |v: i16| (v as u16) & 0x0FFF;
        let [x, y, z] = self.field_raw.map(to12);
        let t = to12(self.raw_temp);
        self.regs[0] = (x >> 4) as u8;
        self.regs[1] = (y >> 4) as u8;
        self.regs[2] = (z >> 4) as u8;
        self.regs[3] = (t >> 4) as u8;
        self.regs[4] = (((x & 0x0F) << 4) | (y & 0x0F)) as u8;
        self.regs[5] = ((t & 0x0C) << 4) as u8 | (z & 0x0F) as u8;
        self.pd = true;
        self.frame = (self.frame + 1) & 0x03;
        self.conversions += 1;
        for (f, s) in self.field_raw.iter_mut().zip(self.field_step) {
            *f = (*f + s).clamp(-2048, 2047);
        }
    }

    /// The byte at `addr` as the bus sees it (Diag assembled on the fly).
    fn out(&self, addr: usize, data: &[u8; 6]) -> u8 {
        if addr < 6 {
            return data[addr];
        }
        if addr != reg::DIAG as usize {
            return self.regs[addr];
        }
        let mut d = self.frame;
        if self.pd && self.fault != Fault::NotConverted {
            d |= 0x0C;
        }
        if self.fault == Fault::TestMode {
            d |= 0x10;
        }
        if self.config_ok() {
            d |= 0x20;
        }
        if self.fuse_ok() {
            d |= 0x40;
        }
        let mut p = u8::from(Self::ones(data) % 2 == 0);
        if self.fault == Fault::BusParity {
            p ^= 1;
        }
        d | (p << 7)
    }

    fn read(&mut self, buf: &mut [u8]) {
        self.reads += 1;
        if self.fault == Fault::AllOnes {
            buf.fill(0xFF);
            return;
        }
        let mode = self.mode();
        if mode == 0b00 || mode == 0b11 || (mode == 0b01 && self.trig() == 0b01) {
            self.convert();
        }
        let start = if self.one_byte_reads() {
            0
        } else {
            self.pointer as usize
        };
        let mut data = [0u8; 6];
        data.copy_from_slice(&self.regs[..6]);
        if self.fault == Fault::Unconverted {
            data = [0x80, 0x80, 0x80, data[3], 0x00, data[5] & 0xF0];
        }
        let mut passed_05 = false;
        for (i, b) in buf.iter_mut().enumerate() {
            let addr = (start + i) % reg::MAP_LEN;
            *b = self.out(addr, &data);
            passed_05 |= addr == reg::TEMP2 as usize;
        }
        if mode == 0b01 && self.trig() >= 0b10 && passed_05 {
            self.convert();
        }
    }

    fn write(&mut self, bytes: &[u8]) {
        let Some((&first, data)) = bytes.split_first() else {
            return;
        };
        if self.ignore_writes > 0 {
            self.ignore_writes -= 1;
            return;
        }
        let mut p = first as usize;
        let mut configured = false;
        for &b in data {
            if (0x07..=0x13).contains(&p) {
                self.regs[p] = if p == 0x0D {
                    (self.regs[p] & 0x80) | (b & 0x7F)
                } else {
                    b
                };
                configured |= p == 0x10 || p == 0x11;
            }
            p = (p + 1) % reg::MAP_LEN;
        }
        self.pointer = p as u8;
        if configured && self.fault == Fault::Hang {
            self.fault = Fault::None;
        }
    }
}

/// The simulated bus: a TCA9548A and up to eight sensors.
#[derive(Debug, Clone)]
pub struct FakeBus {
    mux_address: u8,
    sensor_address: u8,
    control: u8,
    sensors: Vec<Option<FakeSensor>>,
    /// The mux does not acknowledge (unplugged).
    pub mux_nack: bool,
    /// Transactions served (any address).
    pub transactions: u64,
}

impl Default for FakeBus {
    fn default() -> Self {
        Self::new()
    }
}

impl FakeBus {
    /// A mux at 0x70 with no sensors; sensors answer at 0x35.
    pub fn new() -> Self {
        Self {
            mux_address: super::mux::ADDRESS,
            sensor_address: super::tle493d::ADDRESS,
            control: 0,
            sensors: vec![None; super::mux::CHANNELS as usize],
            mux_nack: false,
            transactions: 0,
        }
    }

    /// A sensor just after power-up on each of these channels.
    pub fn with_sensors(channels: &[u8]) -> Self {
        let mut b = Self::new();
        for &ch in channels {
            b.sensors[ch as usize] = Some(FakeSensor::new());
        }
        b
    }

    /// The sensor on channel `ch`.
    pub fn sensor(&self, ch: u8) -> Option<&FakeSensor> {
        self.sensors.get(ch as usize)?.as_ref()
    }

    /// The sensor on channel `ch`, to change.
    pub fn sensor_mut(&mut self, ch: u8) -> Option<&mut FakeSensor> {
        self.sensors.get_mut(ch as usize)?.as_mut()
    }

    /// The mux's control register.
    pub fn control(&self) -> u8 {
        self.control
    }
}

const NACK: ErrorKind = ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address);

impl ErrorType for FakeBus {
    type Error = ErrorKind;
}

impl I2c for FakeBus {
    fn transaction(&mut self, address: u8, operations: &mut [Operation<'_>]) -> Result<(), ErrorKind> {
        self.transactions += 1;
        if address == self.mux_address {
            if self.mux_nack {
                return Err(NACK);
            }
            for op in operations {
                match op {
                    Operation::Write(w) => {
                        if let Some(&c) = w.last() {
                            self.control = c;
                        }
                    }
                    Operation::Read(r) => r.fill(self.control),
                }
            }
            return Ok(());
        }
        if address != self.sensor_address || self.mux_nack {
            return Err(NACK);
        }
        let control = self.control;
        let mut connected = self
            .sensors
            .iter_mut()
            .enumerate()
            .filter(|(ch, s)| control & (1 << ch) != 0 && s.as_ref().is_some_and(|s| s.fault != Fault::Nack))
            .filter_map(|(_, s)| s.as_mut());
        let Some(sensor) = connected.next() else {
            return Err(NACK);
        };
        if connected.next().is_some() {
            return Err(ErrorKind::Bus);
        }
        for op in operations {
            match op {
                Operation::Write(w) => sensor.write(w),
                Operation::Read(r) => sensor.read(r),
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::mux::Tca9548a;
    use super::super::tle493d::{Tle493d, Tle493dConfig, Tle493dError};
    use super::*;

    #[test]
    fn the_driver_configures_and_reads_a_simulated_sensor() {
        let mut bus = FakeBus::with_sensors(&[2]);
        bus.sensor_mut(2).unwrap().field_step = [1, 0, 0];
        let mux = Tca9548a::default();
        mux.select(&mut bus, 2).unwrap();
        let mut s = Tle493d::new(Tle493dConfig::default());
        let info = s.init(&mut bus).unwrap();
        assert_eq!(
            (info.config, info.mod1, info.reserved),
            (0x21, 0x9D, FAKE_RESERVED)
        );
        let a = s.read(&mut bus).unwrap();
        let b = s.read(&mut bus).unwrap();
        assert_eq!(a.raw, [100, -50, 1000]);
        assert_eq!(b.raw, [101, -50, 1000]);
        assert!((a.temp_c - 25.0).abs() < 1e-9);
        assert_eq!((b.frame + 4 - a.frame) % 4, 1);

        // Another channel: nothing there.
        mux.select(&mut bus, 3).unwrap();
        let e = s.read(&mut bus).unwrap_err();
        assert!(e.is_address_nack(), "{e}");
    }

    #[test]
    fn a_simulated_power_up_quirk_and_hang_up_are_handled() {
        let mut bus = FakeBus::with_sensors(&[0]);
        bus.sensor_mut(0).unwrap().ignore_writes = 2;
        Tca9548a::default().select(&mut bus, 0).unwrap();
        let mut s = Tle493d::new(Tle493dConfig::default());
        assert_eq!(s.init(&mut bus).unwrap().attempts, 2);
        s.read(&mut bus).unwrap();
        bus.sensor_mut(0).unwrap().fault = Fault::Hang;
        // The conversion the last read triggered still comes out.
        s.read(&mut bus).unwrap();
        assert!(matches!(
            s.read(&mut bus),
            Err(Tle493dError::FrameStuck {
                repeats: 1,
                reinitialised: false,
                ..
            })
        ));
        assert!(matches!(
            s.read(&mut bus),
            Err(Tle493dError::FrameStuck {
                repeats: 2,
                reinitialised: true,
                ..
            })
        ));
        s.read(&mut bus).unwrap();
        assert_eq!(bus.sensor(0).unwrap().fault, Fault::None);
    }

    #[test]
    fn low_power_mode_against_the_simulation() {
        let mut bus = FakeBus::with_sensors(&[4]);
        Tca9548a::default().select(&mut bus, 4).unwrap();
        let mut s = Tle493d::new(Tle493dConfig::low_power());
        let info = s.init(&mut bus).unwrap();
        assert_eq!((info.config, info.mod1, info.mod2), (0x00, 0x1C, 0x00));
        for _ in 0..5 {
            assert_eq!(s.read(&mut bus).unwrap().raw, [100, -50, 1000]);
        }
    }

    #[test]
    fn simulated_faults_give_their_errors() {
        let cases = [
            (Fault::AllOnes, Tle493dError::AllOnes),
            (Fault::BusParity, Tle493dError::BusParity),
            (Fault::TestMode, Tle493dError::TestMode),
            (
                Fault::NotConverted,
                Tle493dError::NotConverted {
                    pd0: false,
                    pd3: false,
                },
            ),
            (Fault::Unconverted, Tle493dError::Unconverted),
        ];
        for (fault, want) in cases {
            let mut bus = FakeBus::with_sensors(&[1]);
            Tca9548a::default().select(&mut bus, 1).unwrap();
            let mut s = Tle493d::new(Tle493dConfig::default());
            s.init(&mut bus).unwrap();
            bus.sensor_mut(1).unwrap().fault = fault;
            assert_eq!(s.read(&mut bus), Err(want), "{fault:?}");
        }
        // Two sensors connected at once clash.
        let mut bus = FakeBus::with_sensors(&[0, 1]);
        bus.write(0x70, &[0x03]).unwrap();
        assert_eq!(bus.read(0x35, &mut [0u8; 7]), Err(ErrorKind::Bus));
    }
}
