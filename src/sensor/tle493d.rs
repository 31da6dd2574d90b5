//! Driver for the Infineon TLE493D-W2B6 A0 3D Hall sensor (I2C address 0x35).
//!
//! Generic over [`embedded_hal::i2c::I2c`] (1.0). A [`Tle493d`] holds the
//! sensor's configuration and state only; the bus is passed to each call, so
//! one owner of the bus can drive several sensors behind a mux.
//!
//! Sources: *TLE493D-W2B6 User Manual* (register map and I2C interface) and
//! the data sheet; the section names below are the manual's. Where a fact was
//! cross-checked only against Infineon's public driver sources and not the
//! manual itself, it says so. Every address and bit position lives in
//! [`reg`] and [`bits`], nowhere else.
//!
//! ## Register map ("Register map")
//! | addr | name   | bits 7..0                                              | access |
//! |------|--------|--------------------------------------------------------|--------|
//! | 0x00 | Bx     | Bx\[11:4\]                                             | r      |
//! | 0x01 | By     | By\[11:4\]                                             | r      |
//! | 0x02 | Bz     | Bz\[11:4\]                                             | r      |
//! | 0x03 | Temp   | T\[11:4\]                                              | r      |
//! | 0x04 | Bx2    | Bx\[3:0\] (7:4), By\[3:0\] (3:0)                       | r      |
//! | 0x05 | Temp2  | T\[3:2\] (7:6), ID (5:4), Bz\[3:0\] (3:0)              | r      |
//! | 0x06 | Diag   | P (7), FF (6), CF (5), T (4), PD3 (3), PD0 (2), FRM (1:0) | r   |
//! | 0x07 | XL     | wake-up threshold X low, MSBs                          | rw     |
//! | 0x08 | XH     | wake-up threshold X high, MSBs                         | rw     |
//! | 0x09 | YL     | wake-up threshold Y low, MSBs                          | rw     |
//! | 0x0A | YH     | wake-up threshold Y high, MSBs                         | rw     |
//! | 0x0B | ZL     | wake-up threshold Z low, MSBs                          | rw     |
//! | 0x0C | ZH     | wake-up threshold Z high, MSBs                         | rw     |
//! | 0x0D | WU     | WA (7, r), WU (6), XH\[2:0\] (5:3), XL\[2:0\] (2:0)     | rw     |
//! | 0x0E | TMode  | TST (7:6), YH\[2:0\] (5:3), YL\[2:0\] (2:0)             | rw     |
//! | 0x0F | TPhase | PH (7:6), ZH\[2:0\] (5:3), ZL\[2:0\] (2:0)              | rw     |
//! | 0x10 | Config | DT (7), AM (6), TRIG (5:4), X2 (3), TL_mag (2:1), CP (0) | rw   |
//! | 0x11 | MOD1   | FP (7), IICadr (6:5), PR (4), CA (3), INT (2), MODE (1:0) | rw  |
//! | 0x12 | (reserved) | factory setting: write back exactly what was read  | rw     |
//! | 0x13 | MOD2   | PRD (7:5), reserved (4:0)                              | rw     |
//! | 0x14 | (reserved) |                                                    | r      |
//! | 0x15 | (reserved) |                                                    | r      |
//! | 0x16 | Ver    | reserved (7:6), TYPE (5:4), HWV (3:0)                  | r      |
//!
//! Reset values (W2B6 A0): 0x07..0x0C = 80 7F 80 7F 80 7F, 0x0D..0x0F = 38,
//! Config = 0x01, MOD1 = 0x80, MOD2 = 0x00 (cross-checked against Infineon's
//! driver; not read from a part here).
//!
//! ## What this driver writes
//! - **MOD1** = FP | IICadr (from the address: 0x35 gives 00) | PR = 1
//!   (1-byte read protocol) | CA = 1 (collision avoidance off) | INT = 1
//!   (interrupt off) | MODE. With [`Mode::MasterControlled`] (default) MODE =
//!   01, giving `0x9D`; with [`Mode::LowPower`] MODE = 00, giving `0x1C`.
//! - **Config** = DT = 0 (temperature on) | AM = 0 (Bz on) | TRIG | X2 (short
//!   range) | TL_mag = 00 | CP. TRIG = 10 ("ADC trigger on read after register
//!   05h") in master-controlled mode, 00 in low-power mode.
//! - **MOD2**: PRD = 000 (770 Hz, only used in low-power mode), its reserved
//!   bits 4:0 as read back.
//! - **0x12** (reserved) exactly as read back: it holds a factory setting, and
//!   it lies between MOD1 and MOD2, which are written in one burst.
//!
//! ## Pitfalls
//! - **"Fuse parity"** (FP, MOD1 bit 7): odd parity over MOD1 (all bits
//!   including FP) and the PRD bits of MOD2. A wrong FP shows as FF = 0 in
//!   Diag. Example: MOD1 without FP = 0x1D = 0b0001_1101 (4 ones), PRD = 000
//!   (0 ones): 4 is even, so FP = 1 and MOD1 = 0x9D.
//! - **Configuration parity** (CP, Config bit 0): odd parity over registers
//!   0x07..=0x10, leaving out WA (0x0D bit 7), TST (0x0E bits 7:6) and PH
//!   (0x0F bits 7:6). A wrong CP shows as CF = 0. The reset value of Config
//!   (0x01) has a *wrong* CP: CF is 0 until Config is written. The coverage
//!   (which registers, which bits left out) was cross-checked against
//!   Infineon's driver sources; treat it as the least certain fact here.
//! - **"Bus parity"** (P, Diag bit 7): odd parity over the data bytes
//!   0x00..=0x05 together with P itself. It protects the read, not the
//!   sensor: a mismatch means the bytes were corrupted on the bus.
//! - **T** (Diag bit 4) must be 0: 1 means test mode. **PD0 / PD3** (Diag bits
//!   2, 3) are 1 when the conversion of Bx (PD0) and of Bz/temperature (PD3)
//!   completed; 0 means the data are not a finished conversion. **FF / CF**
//!   (bits 6, 5) are 1 when the fuse / configuration parity is right.
//! - **"Frame counter"** (FRM, Diag bits 1:0) counts conversions modulo 4. In
//!   master-controlled mode every read triggers exactly one conversion, so
//!   FRM must change from read to read; a counter that stops means the ADC
//!   hung (reported for this sensor family), and configuring the sensor
//!   again cures it ([`Tle493d::read`] does it after
//!   [`Tle493dConfig::stuck_limit`] unchanged reads). In
//!   low-power mode the ADC runs at about 770 Hz on its own oscillator, and
//!   a reader at a rate near 770/4k Hz sees the counter alias, so the limit
//!   is higher there ([`Tle493dConfig::low_power`]).
//! - **Unconverted values**: a result register that never saw a conversion
//!   reads raw -2048 on every axis (-266 mT at 0.13 mT/LSB).
//! - **All 0xFF**: nothing drove SDA (a missing or wedged sensor behind an
//!   ACKing mux, or a stuck bus).
//! - **"1-byte read protocol"** (PR = 1): a read is the address byte alone and
//!   the sensor answers from register 0x00 on, as many bytes as the master
//!   clocks. Writes are always address, register address, data (the pointer
//!   auto-increments). After reset PR = 0 (the 2-byte protocol, where a read
//!   needs the register address first), so the first thing written is MOD1.
//! - **"Collision avoidance"** and interrupts: the W2B6 has no /INT pin; its
//!   interrupt pulses SCL, which disturbs the bus. With INT = 1 (off) and CA
//!   = 0 the sensor instead *stretches the clock* during conversions, which
//!   many Linux I2C masters (e.g. the Raspberry Pi's) handle badly. So this
//!   driver sets INT = 1 and CA = 1: no pulses, no stretching. In
//!   master-controlled mode with TRIG = 10 the conversion starts only after
//!   register 0x05 has been read, so the data bytes of a read are never
//!   overwritten while they are shifted out. In low-power mode they can be
//!   (a torn read); the bus parity does not catch that.
//! - **"Power-down mode / Low-power mode / Master-controlled mode"**: after
//!   reset the sensor is in low-power mode at 770 Hz with interrupts on. In
//!   master-controlled mode it converts only when triggered, so the data of
//!   a read are those converted right after the previous read (one cycle
//!   old); a sensor not read for a long time returns an old conversion first.
//! - **The first configuration after power-up is sometimes ignored** (its
//!   interrupt pulses on SCL can collide with the write). [`Tle493d::init`]
//!   writes MOD1 twice, reads the whole map back, then writes Config, MOD1,
//!   0x12 and MOD2 in one burst and verifies them by reading back, retrying
//!   up to [`Tle493dConfig::init_attempts`] times. It never writes 0x12
//!   before a read-back has proven that the map it read is real.
//!
//! ## Reading
//! A sample is a 7-byte read (0x00..=0x06). Bx, By, Bz are 12-bit two's
//! complement: `B = (MSB as i8) << 4 | nibble`, times 0.13 mT/LSB (full
//! range, X2 = 0) or 0.065 mT/LSB (short range, X2 = 1); the data sheet's
//! sensitivity is 7.7 LSB/mT typical for full range. The temperature is
//! delivered as 10 bits, T\[11:2\] (0x03 and 0x05 bits 7:6); read as a 12-bit
//! value whose two low bits are 0, `raw12 = T[11:2] * 4`, it converts as
//! `(raw12 - 1180) * 0.24 + 25` deg C.

use embedded_hal::i2c::{ErrorKind, I2c, NoAcknowledgeSource};
use serde::{Deserialize, Serialize};

/// The A0 variant's 7-bit I2C address.
pub const ADDRESS: u8 = 0x35;

/// Register addresses and lengths.
pub mod reg {
    /// Bx\[11:4\].
    pub const BX: u8 = 0x00;
    /// By\[11:4\].
    pub const BY: u8 = 0x01;
    /// Bz\[11:4\].
    pub const BZ: u8 = 0x02;
    /// T\[11:4\].
    pub const TEMP: u8 = 0x03;
    /// Bx\[3:0\], By\[3:0\].
    pub const BX2: u8 = 0x04;
    /// T\[3:2\], ID, Bz\[3:0\].
    pub const TEMP2: u8 = 0x05;
    /// P, FF, CF, T, PD3, PD0, FRM.
    pub const DIAG: u8 = 0x06;
    /// First wake-up threshold register (XL).
    pub const XL: u8 = 0x07;
    /// Last threshold MSB register (ZH).
    pub const ZH: u8 = 0x0C;
    /// WA, WU, XH\[2:0\], XL\[2:0\].
    pub const WU: u8 = 0x0D;
    /// TST, YH\[2:0\], YL\[2:0\].
    pub const TMODE: u8 = 0x0E;
    /// PH, ZH\[2:0\], ZL\[2:0\].
    pub const TPHASE: u8 = 0x0F;
    /// DT, AM, TRIG, X2, TL_mag, CP.
    pub const CONFIG: u8 = 0x10;
    /// FP, IICadr, PR, CA, INT, MODE.
    pub const MOD1: u8 = 0x11;
    /// Reserved; holds a factory setting.
    pub const RESERVED: u8 = 0x12;
    /// PRD, reserved bits.
    pub const MOD2: u8 = 0x13;
    /// TYPE, HWV.
    pub const VER: u8 = 0x16;
    /// Bytes in the whole map (0x00..=0x16).
    pub const MAP_LEN: usize = 23;
    /// Bytes of one sample read (0x00..=0x06).
    pub const SAMPLE_LEN: usize = 7;
}

/// Bit masks, per register.
pub mod bits {
    /// Diag: bus parity bit P.
    pub const DIAG_P: u8 = 0x80;
    /// Diag: fuse parity flag FF (1 = right).
    pub const DIAG_FF: u8 = 0x40;
    /// Diag: configuration parity flag CF (1 = right).
    pub const DIAG_CF: u8 = 0x20;
    /// Diag: test mode flag T (must be 0).
    pub const DIAG_T: u8 = 0x10;
    /// Diag: PD3, Bz/temperature conversion complete.
    pub const DIAG_PD3: u8 = 0x08;
    /// Diag: PD0, Bx conversion complete.
    pub const DIAG_PD0: u8 = 0x04;
    /// Diag: frame counter FRM.
    pub const DIAG_FRM: u8 = 0x03;
    /// Bx2: Bx\[3:0\].
    pub const BX2_BX: u8 = 0xF0;
    /// Bx2: By\[3:0\].
    pub const BX2_BY: u8 = 0x0F;
    /// Temp2: T\[3:2\].
    pub const TEMP2_T: u8 = 0xC0;
    /// Temp2: ID (mirrors IICadr).
    pub const TEMP2_ID: u8 = 0x30;
    /// Temp2: Bz\[3:0\].
    pub const TEMP2_BZ: u8 = 0x0F;
    /// WU: WA (read-only; left out of CP).
    pub const WU_WA: u8 = 0x80;
    /// TMode: TST (left out of CP; 00 = normal operation).
    pub const TMODE_TST: u8 = 0xC0;
    /// TPhase: PH (left out of CP).
    pub const TPHASE_PH: u8 = 0xC0;
    /// Config: DT, 1 disables the temperature measurement.
    pub const CONFIG_DT: u8 = 0x80;
    /// Config: AM, 1 disables Bz (angle measurement).
    pub const CONFIG_AM: u8 = 0x40;
    /// Config: TRIG field.
    pub const CONFIG_TRIG: u8 = 0x30;
    /// Config: TRIG = 10, ADC trigger on read after register 05h.
    pub const CONFIG_TRIG_AFTER_05: u8 = 0x20;
    /// Config: X2, short range (double sensitivity).
    pub const CONFIG_X2: u8 = 0x08;
    /// Config: TL_mag, magnet temperature coefficient (00 used).
    pub const CONFIG_TL_MAG: u8 = 0x06;
    /// Config: configuration parity bit CP.
    pub const CONFIG_CP: u8 = 0x01;
    /// MOD1: fuse parity bit FP.
    pub const MOD1_FP: u8 = 0x80;
    /// MOD1: IICadr field (bits 6:5).
    pub const MOD1_IICADR: u8 = 0x60;
    /// MOD1: PR, 1 = 1-byte read protocol.
    pub const MOD1_PR: u8 = 0x10;
    /// MOD1: CA, 1 = collision avoidance disabled.
    pub const MOD1_CA: u8 = 0x08;
    /// MOD1: INT, 1 = interrupt disabled.
    pub const MOD1_INT: u8 = 0x04;
    /// MOD1: MODE field.
    pub const MOD1_MODE: u8 = 0x03;
    /// MOD1: MODE = 00, low-power mode.
    pub const MODE_LOW_POWER: u8 = 0x00;
    /// MOD1: MODE = 01, master-controlled mode.
    pub const MODE_MASTER_CONTROLLED: u8 = 0x01;
    /// MOD1: MODE = 11, fast mode (not used).
    pub const MODE_FAST: u8 = 0x03;
    /// MOD2: PRD field, low-power update rate (000 = 770 Hz).
    pub const MOD2_PRD: u8 = 0xE0;
    /// Ver: TYPE.
    pub const VER_TYPE: u8 = 0x30;
    /// Ver: HWV (hardware version).
    pub const VER_HWV: u8 = 0x0F;
}

/// mT per LSB, full range.
pub const LSB_FULL_MT: f64 = 0.13;
/// mT per LSB, short range.
pub const LSB_SHORT_MT: f64 = 0.065;
/// The raw value every axis shows before a conversion.
pub const UNCONVERTED_RAW: i16 = -2048;
/// Temperature: raw12 at 25 deg C.
pub const TEMP_OFFSET_LSB: f64 = 1180.0;
/// Temperature: deg C per raw12 LSB.
pub const TEMP_K_PER_LSB: f64 = 0.24;
/// Temperature: the reference temperature, deg C.
pub const TEMP_REF_C: f64 = 25.0;

/// Magnetic range.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Range {
    /// X2 = 0: 0.13 mT/LSB, about +-160 mT linear.
    #[default]
    Full,
    /// X2 = 1: 0.065 mT/LSB, for weak magnets.
    Short,
}

impl Range {
    /// mT per LSB.
    pub fn lsb_mt(self) -> f64 {
        match self {
            Range::Full => LSB_FULL_MT,
            Range::Short => LSB_SHORT_MT,
        }
    }
}

/// Power mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// One conversion per read, triggered after register 0x05 is read.
    #[default]
    MasterControlled,
    /// Free-running conversions at about 770 Hz.
    LowPower,
}

/// Driver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tle493dConfig {
    /// 7-bit address: 0x35 (A0), 0x22 (A1), 0x78 (A2) or 0x44 (A3).
    pub address: u8,
    /// Magnetic range.
    pub range: Range,
    /// Power mode.
    pub mode: Mode,
    /// Configuration rounds before [`Tle493d::init`] gives up.
    pub init_attempts: u32,
    /// Consecutive reads with an unchanged frame counter that count as an
    /// ADC hang-up (and make the driver configure the sensor again).
    pub stuck_limit: u32,
}

impl Default for Tle493dConfig {
    fn default() -> Self {
        Self {
            address: ADDRESS,
            range: Range::Full,
            mode: Mode::MasterControlled,
            init_attempts: 3,
            stuck_limit: 2,
        }
    }
}

impl Tle493dConfig {
    /// Low-power mode at 770 Hz, with a stuck limit that tolerates the frame
    /// counter aliasing at reader rates near 770/4 Hz.
    pub fn low_power() -> Self {
        Self {
            mode: Mode::LowPower,
            stuck_limit: 8,
            ..Self::default()
        }
    }

    /// IICadr bits for the address, or `None` for an unknown address.
    pub fn iicadr_bits(&self) -> Option<u8> {
        let v = match self.address {
            0x35 => 0b00,
            0x22 => 0b01,
            0x78 => 0b10,
            0x44 => 0b11,
            _ => return None,
        };
        Some(v << 5)
    }

    /// MOD1 without FP.
    fn mod1_bits(&self, iicadr: u8) -> u8 {
        let mode = match self.mode {
            Mode::MasterControlled => bits::MODE_MASTER_CONTROLLED,
            Mode::LowPower => bits::MODE_LOW_POWER,
        };
        iicadr | bits::MOD1_PR | bits::MOD1_CA | bits::MOD1_INT | mode
    }

    /// Config without CP.
    fn config_bits(&self) -> u8 {
        let trig = match self.mode {
            Mode::MasterControlled => bits::CONFIG_TRIG_AFTER_05,
            Mode::LowPower => 0,
        };
        let x2 = match self.range {
            Range::Full => 0,
            Range::Short => bits::CONFIG_X2,
        };
        trig | x2
    }
}

/// The bit that makes a count of ones odd.
fn odd_parity_bit(ones: u32) -> u8 {
    u8::from(ones % 2 == 0)
}

/// FP for these MOD1 and MOD2 values (MOD1's own FP bit ignored).
pub fn fuse_parity_bit(mod1: u8, mod2: u8) -> u8 {
    odd_parity_bit((mod1 & !bits::MOD1_FP).count_ones() + (mod2 & bits::MOD2_PRD).count_ones())
}

/// MOD1 with its FP bit set right for `mod2`.
pub fn with_fuse_parity(mod1: u8, mod2: u8) -> u8 {
    let fp = if fuse_parity_bit(mod1, mod2) == 1 {
        bits::MOD1_FP
    } else {
        0
    };
    (mod1 & !bits::MOD1_FP) | fp
}

/// CP for `config` over the thresholds in `map` (0x07..=0x0F used).
pub fn config_parity_bit(map: &[u8; reg::MAP_LEN], config: u8) -> u8 {
    let thresholds: u32 = map[reg::XL as usize..=reg::ZH as usize]
        .iter()
        .map(|b| b.count_ones())
        .sum();
    let ones = thresholds
        + (map[reg::WU as usize] & !bits::WU_WA).count_ones()
        + (map[reg::TMODE as usize] & !bits::TMODE_TST).count_ones()
        + (map[reg::TPHASE as usize] & !bits::TPHASE_PH).count_ones()
        + (config & !bits::CONFIG_CP).count_ones();
    odd_parity_bit(ones)
}

/// Config with its CP bit set right for the thresholds in `map`.
pub fn with_config_parity(map: &[u8; reg::MAP_LEN], config: u8) -> u8 {
    (config & !bits::CONFIG_CP) | config_parity_bit(map, config)
}

/// Whether a sample's bus parity holds: bytes 0x00..=0x05 plus P have an odd
/// number of ones.
pub fn bus_parity_ok(sample: &[u8; reg::SAMPLE_LEN]) -> bool {
    let data: u32 = sample[..6].iter().map(|b| b.count_ones()).sum();
    let p = u32::from(sample[reg::DIAG as usize] & bits::DIAG_P != 0);
    (data + p) % 2 == 1
}

/// One decoded reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Raw Bx, By, Bz, LSB (12-bit two's complement).
    pub raw: [i16; 3],
    /// Raw temperature as 12 bits with the two low bits 0.
    pub raw_temp: i16,
    /// Bx, By, Bz in mT.
    pub b_mt: [f64; 3],
    /// Temperature, deg C.
    pub temp_c: f64,
    /// Frame counter of this reading.
    pub frame: u8,
}

impl Sample {
    /// Which of Bx, By, Bz sit at the ADC's full scale (raw 2047 or
    /// -2048): a magnet too close, or a whisker bent far past its range.
    pub fn saturated(&self) -> [bool; 3] {
        self.raw.map(super::at_full_scale)
    }
}

/// What [`Tle493d::init`] found and wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SensorInfo {
    /// The version register (0x16).
    pub version: u8,
    /// Config as written.
    pub config: u8,
    /// MOD1 as written.
    pub mod1: u8,
    /// Reserved 0x12 as read (and written back).
    pub reserved: u8,
    /// MOD2 as written.
    pub mod2: u8,
    /// Configuration rounds it took.
    pub attempts: u32,
}

impl SensorInfo {
    /// TYPE bits of the version register.
    pub fn type_bits(&self) -> u8 {
        (self.version & bits::VER_TYPE) >> 4
    }

    /// Hardware version (HWV) of the version register.
    pub fn hardware_version(&self) -> u8 {
        self.version & bits::VER_HWV
    }
}

/// Why a sensor operation failed; every failure signature is its own variant.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum Tle493dError<E> {
    /// The bus transfer failed (a NACK, arbitration loss, ...).
    #[error("I2C error at {address:#04x}: {error:?}")]
    Bus {
        /// The device address.
        address: u8,
        /// The bus error.
        error: E,
    },
    /// The address is not one of the four W2B6 variants.
    #[error("address {0:#04x} is not a TLE493D-W2B6 address (0x35, 0x22, 0x78, 0x44)")]
    UnsupportedAddress(u8),
    /// `read` before a successful `init`.
    #[error("the sensor is not configured")]
    NotInitialised,
    /// Every byte read was 0xFF.
    #[error("read all 0xFF: nothing drives SDA (sensor missing, unpowered or wedged)")]
    AllOnes,
    /// The bus parity bit P does not match the data.
    #[error("bus parity error (P bit): the read was corrupted on the bus")]
    BusParity,
    /// The T bit is set.
    #[error("test mode flag T is set: the sensor is not in normal operation")]
    TestMode,
    /// FF = 0.
    #[error("fuse parity flag FF is 0: MOD1/MOD2 hold a wrong FP bit")]
    FuseParityFlag,
    /// CF = 0.
    #[error("configuration parity flag CF is 0: the configuration write was not taken")]
    ConfigParityFlag,
    /// PD0 or PD3 is 0.
    #[error("conversion not complete (PD0 = {pd0}, PD3 = {pd3})")]
    NotConverted {
        /// Bx conversion complete.
        pd0: bool,
        /// Bz/temperature conversion complete.
        pd3: bool,
    },
    /// Raw -2048 on all three axes (-266 mT).
    #[error("unconverted values: raw -2048 (-266 mT) on every axis")]
    Unconverted,
    /// The frame counter did not change.
    #[error("frame counter stuck at {frame} for {repeats} read(s){}", stuck_suffix(*.reinitialised))]
    FrameStuck {
        /// The counter value.
        frame: u8,
        /// Consecutive reads it has not changed.
        repeats: u32,
        /// The driver configured the sensor again (hang-up cured).
        reinitialised: bool,
    },
    /// A register read back differs from what was written.
    #[error("the configuration write was not taken: register {register:#04x} wrote {wrote:#04x}, read back {read:#04x}")]
    ConfigNotTaken {
        /// The register.
        register: u8,
        /// What was written.
        wrote: u8,
        /// What was read back.
        read: u8,
    },
}

impl<E> Tle493dError<E> {
    /// Whether the sensor should be configured again before the next read.
    pub fn needs_reinit(&self) -> bool {
        !matches!(
            self,
            Tle493dError::BusParity | Tle493dError::NotConverted { .. } | Tle493dError::FrameStuck { .. }
        )
    }
}

impl<E: embedded_hal::i2c::Error> Tle493dError<E> {
    /// Whether this is the device not acknowledging its address.
    pub fn is_address_nack(&self) -> bool {
        matches!(self, Tle493dError::Bus { error, .. }
            if matches!(error.kind(), ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address | NoAcknowledgeSource::Unknown)))
    }
}

fn stuck_suffix(reinitialised: bool) -> &'static str {
    if reinitialised {
        ": ADC hang-up, sensor configured again"
    } else {
        ""
    }
}

fn b12(msb: u8, nibble: u8) -> i16 {
    (i16::from(msb as i8) << 4) | i16::from(nibble & 0x0F)
}

/// Check and decode a 7-byte sample (registers 0x00..=0x06). The checks, in
/// order: all 0xFF, bus parity, T, FF, CF, the -2048 pattern, PD0/PD3. The
/// frame counter is the driver's to check.
pub fn decode_sample<E>(s: &[u8; reg::SAMPLE_LEN], range: Range) -> Result<Sample, Tle493dError<E>> {
    if s.iter().all(|&b| b == 0xFF) {
        return Err(Tle493dError::AllOnes);
    }
    if !bus_parity_ok(s) {
        return Err(Tle493dError::BusParity);
    }
    let diag = s[reg::DIAG as usize];
    if diag & bits::DIAG_T != 0 {
        return Err(Tle493dError::TestMode);
    }
    if diag & bits::DIAG_FF == 0 {
        return Err(Tle493dError::FuseParityFlag);
    }
    if diag & bits::DIAG_CF == 0 {
        return Err(Tle493dError::ConfigParityFlag);
    }
    let bx2 = s[reg::BX2 as usize];
    let temp2 = s[reg::TEMP2 as usize];
    let raw = [
        b12(s[reg::BX as usize], (bx2 & bits::BX2_BX) >> 4),
        b12(s[reg::BY as usize], bx2 & bits::BX2_BY),
        b12(s[reg::BZ as usize], temp2 & bits::TEMP2_BZ),
    ];
    if raw.iter().all(|&r| r == UNCONVERTED_RAW) {
        return Err(Tle493dError::Unconverted);
    }
    let pd0 = diag & bits::DIAG_PD0 != 0;
    let pd3 = diag & bits::DIAG_PD3 != 0;
    if !(pd0 && pd3) {
        return Err(Tle493dError::NotConverted { pd0, pd3 });
    }
    // T[3:2] lands on bits 3:2 of the 12-bit value; bits 1:0 stay 0.
    let raw_temp = b12(s[reg::TEMP as usize], (temp2 & bits::TEMP2_T) >> 4);
    let lsb = range.lsb_mt();
    Ok(Sample {
        raw,
        raw_temp,
        b_mt: raw.map(|r| f64::from(r) * lsb),
        temp_c: (f64::from(raw_temp) - TEMP_OFFSET_LSB) * TEMP_K_PER_LSB + TEMP_REF_C,
        frame: diag & bits::DIAG_FRM,
    })
}

/// The driver: configuration and state of one sensor.
#[derive(Debug, Clone)]
pub struct Tle493d {
    config: Tle493dConfig,
    info: Option<SensorInfo>,
    last_frame: Option<u8>,
    last_raw: Option<[u8; reg::SAMPLE_LEN]>,
    same_frame: u32,
    reinits: u64,
}

impl Tle493d {
    /// A driver for a sensor not yet configured.
    pub fn new(config: Tle493dConfig) -> Self {
        Self {
            config,
            info: None,
            last_frame: None,
            last_raw: None,
            same_frame: 0,
            reinits: 0,
        }
    }

    /// The settings.
    pub fn config(&self) -> &Tle493dConfig {
        &self.config
    }

    /// What the last successful `init` found, if the sensor is configured.
    pub fn info(&self) -> Option<&SensorInfo> {
        self.info.as_ref()
    }

    /// Whether the sensor is configured.
    pub fn is_initialised(&self) -> bool {
        self.info.is_some()
    }

    /// Forget the configuration: the next user calls `init` first.
    pub fn invalidate(&mut self) {
        self.info = None;
    }

    /// How many times a hang-up made the driver configure the sensor again.
    pub fn hangups(&self) -> u64 {
        self.reinits
    }

    fn bus<E>(&self) -> impl Fn(E) -> Tle493dError<E> {
        let address = self.config.address;
        move |error| Tle493dError::Bus { address, error }
    }

    /// Read the whole register map (1-byte read protocol: from 0x00).
    pub fn read_map<I: I2c>(&self, i2c: &mut I) -> Result<[u8; reg::MAP_LEN], Tle493dError<I::Error>> {
        let mut map = [0u8; reg::MAP_LEN];
        i2c.read(self.config.address, &mut map).map_err(self.bus())?;
        if map.iter().all(|&b| b == 0xFF) {
            return Err(Tle493dError::AllOnes);
        }
        Ok(map)
    }

    /// Configure the sensor (see the module docs for the sequence) and check
    /// it by reading back.
    pub fn init<I: I2c>(&mut self, i2c: &mut I) -> Result<SensorInfo, Tle493dError<I::Error>> {
        self.info = None;
        self.last_frame = None;
        self.same_frame = 0;
        let iicadr = self
            .config
            .iicadr_bits()
            .ok_or(Tle493dError::UnsupportedAddress(self.config.address))?;
        let address = self.config.address;
        let wanted_mod1 = self.config.mod1_bits(iicadr);
        let mut last_err = None;
        for attempt in 1..=self.config.init_attempts.max(1) {
            // 1. MOD1 first: 1-byte reads, no interrupts, no clock stretching.
            //    PRD is assumed 000 (its reset value) until the map is read.
            //    Written twice: the first write after power-up may be ignored
            //    (its error, if any, too).
            let mod1 = with_fuse_parity(wanted_mod1, 0);
            let _ = i2c.write(address, &[reg::MOD1, mod1]);
            i2c.write(address, &[reg::MOD1, mod1]).map_err(self.bus())?;
            // 2. The whole map; it is real only if it shows our MOD1.
            let map = self.read_map(i2c)?;
            if map[reg::MOD1 as usize] != mod1 {
                last_err = Some(Tle493dError::ConfigNotTaken {
                    register: reg::MOD1,
                    wrote: mod1,
                    read: map[reg::MOD1 as usize],
                });
                continue;
            }
            // 3. Config, MOD1, reserved (as read) and MOD2 in one burst.
            let mod2 = map[reg::MOD2 as usize] & !bits::MOD2_PRD; // PRD = 000: 770 Hz
            let mod1 = with_fuse_parity(wanted_mod1, mod2);
            let config = with_config_parity(&map, self.config.config_bits());
            let reserved = map[reg::RESERVED as usize];
            i2c.write(address, &[reg::CONFIG, config, mod1, reserved, mod2])
                .map_err(self.bus())?;
            // 4. Verify.
            let back = self.read_map(i2c)?;
            let checks = [
                (reg::CONFIG, config),
                (reg::MOD1, mod1),
                (reg::RESERVED, reserved),
                (reg::MOD2, mod2),
            ];
            if let Some(&(register, wrote)) = checks.iter().find(|(r, v)| back[*r as usize] != *v) {
                last_err = Some(Tle493dError::ConfigNotTaken {
                    register,
                    wrote,
                    read: back[register as usize],
                });
                continue;
            }
            let diag = back[reg::DIAG as usize];
            if diag & bits::DIAG_FF == 0 {
                last_err = Some(Tle493dError::FuseParityFlag);
                continue;
            }
            if diag & bits::DIAG_CF == 0 {
                last_err = Some(Tle493dError::ConfigParityFlag);
                continue;
            }
            let info = SensorInfo {
                version: back[reg::VER as usize],
                config,
                mod1,
                reserved,
                mod2,
                attempts: attempt,
            };
            self.info = Some(info);
            self.last_frame = Some(diag & bits::DIAG_FRM);
            return Ok(info);
        }
        Err(last_err.expect("at least one attempt"))
    }

    /// Read and check one sample. A frame counter unchanged for
    /// `stuck_limit` reads makes the driver configure the sensor again; the
    /// error then says `reinitialised: true` (or is the configuration's
    /// error if that failed).
    pub fn read<I: I2c>(&mut self, i2c: &mut I) -> Result<Sample, Tle493dError<I::Error>> {
        if self.info.is_none() {
            return Err(Tle493dError::NotInitialised);
        }
        let mut s = [0u8; reg::SAMPLE_LEN];
        i2c.read(self.config.address, &mut s).map_err(self.bus())?;
        let sample = decode_sample(&s, self.config.range)?;
        // Free-running (low-power) conversions outpace the reads, so the
        // 2-bit counter can come round to the same value between two reads;
        // there only a repeat with identical data counts as a hang.
        let free_running = self.config.mode == Mode::LowPower;
        let identical = self.last_raw == Some(s);
        self.last_raw = Some(s);
        if self.last_frame == Some(sample.frame) && (!free_running || identical) {
            self.same_frame += 1;
            let repeats = self.same_frame;
            if repeats >= self.config.stuck_limit.max(1) {
                self.reinits += 1;
                self.init(i2c)?;
                return Err(Tle493dError::FrameStuck {
                    frame: sample.frame,
                    repeats,
                    reinitialised: true,
                });
            }
            return Err(Tle493dError::FrameStuck {
                frame: sample.frame,
                repeats,
                reinitialised: false,
            });
        }
        self.same_frame = 0;
        self.last_frame = Some(sample.frame);
        Ok(sample)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_hal_mock::eh1::i2c::{Mock, Transaction as T};

    const A: u8 = ADDRESS;

    /// The reset map of a W2B6 A0 (data registers: unconverted, Diag with
    /// CF = 0 because the reset CP is wrong), with a made-up reserved byte
    /// and version.
    fn reset_map() -> [u8; reg::MAP_LEN] {
        let mut m = [0u8; reg::MAP_LEN];
        m[..7].copy_from_slice(&[0x80, 0x80, 0x80, 0x49, 0x00, 0xC0, 0x40]);
        m[0x07..=0x0C].copy_from_slice(&[0x80, 0x7F, 0x80, 0x7F, 0x80, 0x7F]);
        m[0x0D..=0x0F].copy_from_slice(&[0x38, 0x38, 0x38]);
        m[0x10] = 0x01;
        m[0x11] = 0x80;
        m[0x12] = 0x5A;
        m[0x13] = 0x00;
        m[0x16] = 0x09;
        m
    }

    /// The map after MOD1 = 0x9D was taken.
    fn map_after_mod1() -> Vec<u8> {
        let mut m = reset_map();
        m[0x11] = 0x9D;
        m.to_vec()
    }

    /// The map after the full configuration: Config 0x21, FF = CF = 1, FRM 0.
    fn map_configured(frm: u8) -> Vec<u8> {
        let mut m = reset_map();
        m[0x06] = 0x60 | frm; // FF, CF; P not checked on map reads
        m[0x10] = 0x21;
        m[0x11] = 0x9D;
        m.to_vec()
    }

    fn init_script() -> Vec<T> {
        vec![
            T::write(A, vec![0x11, 0x9D]),
            T::write(A, vec![0x11, 0x9D]),
            T::read(A, map_after_mod1()),
            T::write(A, vec![0x10, 0x21, 0x9D, 0x5A, 0x00]),
            T::read(A, map_configured(0)),
        ]
    }

    /// Sample bytes: Bx = +100, By = -50, Bz = +1000 LSB, 25 deg C, FRM `frm`.
    ///
    /// Bx = 100 = 0x064 -> 0x00 = 0x06, nibble 0x4; By = -50 = 0xFCE -> 0x01 =
    /// 0xFC, nibble 0xE; Bz = 1000 = 0x3E8 -> 0x02 = 0x3E, nibble 0x8; raw12
    /// temperature 1180 = 0x49C -> 0x03 = 0x49, T[3:2] = 0b11. So 0x04 = 0x4E,
    /// 0x05 = 0b11_00_1000 = 0xC8.
    /// Ones: 0x06 -> 2, 0xFC -> 6, 0x3E -> 5, 0x49 -> 3, 0x4E -> 4, 0xC8 -> 3;
    /// 2+6+5+3+4+3 = 23, already odd, so P = 0.
    /// Diag = P 0 | FF 1 | CF 1 | T 0 | PD3 1 | PD0 1 | FRM = 0x6C | frm.
    fn sample(frm: u8) -> Vec<u8> {
        vec![0x06, 0xFC, 0x3E, 0x49, 0x4E, 0xC8, 0x6C | frm]
    }

    #[test]
    fn parity_against_hand_checked_bytes() {
        // FP: MOD1 0x1D = 0b0001_1101 has 4 ones, PRD 000 none: even -> FP = 1.
        assert_eq!(fuse_parity_bit(0x1D, 0x00), 1);
        assert_eq!(with_fuse_parity(0x1D, 0x00), 0x9D);
        // Low power: 0x1C = 0b0001_1100 has 3 ones: odd already -> FP = 0.
        assert_eq!(with_fuse_parity(0x1C, 0x00), 0x1C);
        // PRD counts: MOD2 0x20 (PRD 001) adds one -> 0x1D needs FP = 0.
        assert_eq!(with_fuse_parity(0x9D, 0x20), 0x1D);
        // Reserved MOD2 bits 4:0 do not count.
        assert_eq!(with_fuse_parity(0x1D, 0x1F), 0x9D);
        // The reset MOD1 0x80: 0 ones + FP = 1 -> odd: consistent.
        assert_eq!(with_fuse_parity(0x00, 0x00), 0x80);

        // CP over the reset thresholds: 80 7F 80 7F 80 7F -> 1+7+1+7+1+7 = 24;
        // 38 38 38 (WA/TST/PH bits 0) -> 3+3+3 = 9; total 33.
        let m = reset_map();
        // Config 0x20 (TRIG = 10) adds 1 -> 34, even -> CP = 1: 0x21.
        assert_eq!(with_config_parity(&m, 0x20), 0x21);
        // Config 0x28 (TRIG 10, X2) adds 2 -> 35, odd -> CP = 0.
        assert_eq!(with_config_parity(&m, 0x28), 0x28);
        // Config 0x00 -> 33, odd -> CP = 0; the reset value 0x01 is wrong.
        assert_eq!(with_config_parity(&m, 0x01), 0x00);
        // WA, TST and PH are left out.
        let mut m2 = m;
        m2[0x0D] |= 0x80;
        m2[0x0E] |= 0xC0;
        m2[0x0F] |= 0x40;
        assert_eq!(with_config_parity(&m2, 0x20), 0x21);
        // A threshold bit counts.
        m2[0x07] = 0x81;
        assert_eq!(with_config_parity(&m2, 0x20), 0x20);

        // Bus parity: see `sample` for the arithmetic (23 ones, P = 0).
        let s: [u8; 7] = sample(1).try_into().unwrap();
        assert!(bus_parity_ok(&s));
        let mut flipped = s;
        flipped[6] |= 0x80;
        assert!(!bus_parity_ok(&flipped));
        // Bx = 101: 0x04 = 0x5E (5 ones) -> 24, even -> P = 1.
        let s2 = [0x06, 0xFC, 0x3E, 0x49, 0x5E, 0xC8, 0xED];
        assert!(bus_parity_ok(&s2));
    }

    #[test]
    fn decodes_a_sample() {
        let s: [u8; 7] = sample(1).try_into().unwrap();
        let d = decode_sample::<()>(&s, Range::Full).unwrap();
        assert_eq!(d.raw, [100, -50, 1000]);
        assert_eq!(d.raw_temp, 1180);
        assert!((d.b_mt[0] - 13.0).abs() < 1e-9);
        assert!((d.b_mt[1] + 6.5).abs() < 1e-9);
        assert!((d.b_mt[2] - 130.0).abs() < 1e-9);
        assert!((d.temp_c - 25.0).abs() < 1e-9);
        assert_eq!(d.frame, 1);
        let d = decode_sample::<()>(&s, Range::Short).unwrap();
        assert!((d.b_mt[0] - 6.5).abs() < 1e-9);
        // Extremes: 0x7F/0xF = +2047, 0x80/0x0 = -2048; T[3:2] = 01 -> raw12 =
        // 0x49 * 16 + 4 = 1172: (1172 - 1180) * 0.24 + 25 = 23.08 deg C.
        let mut e = [0x7F, 0x80, 0x00, 0x49, 0xF0, 0x40, 0x6C];
        // ones: 7 + 1 + 0 + 3 + 4 + 1 = 16 -> even -> P = 1.
        e[6] |= 0x80;
        let d = decode_sample::<()>(&e, Range::Full).unwrap();
        assert_eq!(d.raw, [2047, -2048, 0]);
        assert_eq!(d.raw_temp, 1172);
        assert!((d.temp_c - 23.08).abs() < 1e-9);
    }

    #[test]
    fn each_failure_signature_is_detected() {
        let dec = |b: [u8; 7]| decode_sample::<()>(&b, Range::Full);
        let good: [u8; 7] = sample(1).try_into().unwrap();
        assert_eq!(dec([0xFF; 7]), Err(Tle493dError::AllOnes));
        let mut b = good;
        b[6] ^= 0x80;
        assert_eq!(dec(b), Err(Tle493dError::BusParity));
        // Each further case flips one Diag flag; P covers only 0x00..=0x05
        // (and itself), so the bus parity still holds.
        let with = |xor: u8| {
            let mut b = good;
            b[6] ^= xor;
            b
        };
        assert_eq!(dec(with(bits::DIAG_T)), Err(Tle493dError::TestMode));
        assert_eq!(dec(with(bits::DIAG_FF)), Err(Tle493dError::FuseParityFlag));
        assert_eq!(dec(with(bits::DIAG_CF)), Err(Tle493dError::ConfigParityFlag));
        assert_eq!(
            dec(with(bits::DIAG_PD0)),
            Err(Tle493dError::NotConverted {
                pd0: false,
                pd3: true
            })
        );
        assert_eq!(
            dec(with(bits::DIAG_PD3)),
            Err(Tle493dError::NotConverted {
                pd0: true,
                pd3: false
            })
        );
        // -2048 on all axes: 80 80 80 49 00 C0 -> 1+1+1+3+0+2 = 8, even -> P = 1.
        let u = [0x80, 0x80, 0x80, 0x49, 0x00, 0xC0, 0x80 | 0x6C];
        assert_eq!(dec(u), Err(Tle493dError::Unconverted));
        // Even with the PD flags down, the pattern is named as such.
        let u2 = [0x80, 0x80, 0x80, 0x49, 0x00, 0xC0, 0x80 | 0x60];
        assert_eq!(dec(u2), Err(Tle493dError::Unconverted));
    }

    #[test]
    fn init_writes_the_configuration_and_verifies_it() {
        let mut i2c = Mock::new(&init_script());
        let mut s = Tle493d::new(Tle493dConfig::default());
        let info = s.init(&mut i2c).unwrap();
        assert_eq!(info.config, 0x21);
        assert_eq!(info.mod1, 0x9D);
        assert_eq!(info.reserved, 0x5A);
        assert_eq!(info.version, 0x09);
        assert_eq!(info.hardware_version(), 9);
        assert_eq!(info.attempts, 1);
        assert!(s.is_initialised());
        i2c.done();
    }

    #[test]
    fn init_in_low_power_short_range() {
        let mut after = reset_map();
        after[0x11] = 0x1C;
        after[0x13] = 0x03; // reserved MOD2 bits are kept
        let mut done = after;
        done[0x06] = 0x60;
        done[0x10] = 0x09; // X2 -> 0x08 has 1 one: 33 + 1 = 34 even -> CP = 1
        let script = [
            T::write(A, vec![0x11, 0x1C]),
            T::write(A, vec![0x11, 0x1C]),
            T::read(A, after.to_vec()),
            T::write(A, vec![0x10, 0x09, 0x1C, 0x5A, 0x03]),
            T::read(A, done.to_vec()),
        ];
        let mut i2c = Mock::new(&script);
        let mut s = Tle493d::new(Tle493dConfig {
            range: Range::Short,
            ..Tle493dConfig::low_power()
        });
        let info = s.init(&mut i2c).unwrap();
        assert_eq!((info.config, info.mod1, info.mod2), (0x09, 0x1C, 0x03));
        i2c.done();
    }

    #[test]
    fn init_retries_when_the_first_configuration_is_ignored() {
        // Both MOD1 writes ignored (the map still shows 0x80): no burst write
        // of the reserved byte from an unproven map; the second round works.
        let mut script = vec![
            T::write(A, vec![0x11, 0x9D]),
            T::write(A, vec![0x11, 0x9D]),
            T::read(A, reset_map().to_vec()),
        ];
        script.extend(init_script());
        let mut i2c = Mock::new(&script);
        let mut s = Tle493d::new(Tle493dConfig::default());
        assert_eq!(s.init(&mut i2c).unwrap().attempts, 2);
        i2c.done();
    }

    #[test]
    fn init_tolerates_a_nack_on_the_first_write_only() {
        let mut script = init_script();
        script[0] = T::write(A, vec![0x11, 0x9D]).with_error(ErrorKind::Other);
        let mut i2c = Mock::new(&script);
        let mut s = Tle493d::new(Tle493dConfig::default());
        s.init(&mut i2c).unwrap();
        i2c.done();

        let nack = ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address);
        let script = [
            T::write(A, vec![0x11, 0x9D]).with_error(nack),
            T::write(A, vec![0x11, 0x9D]).with_error(nack),
        ];
        let mut i2c = Mock::new(&script);
        let e = s.init(&mut i2c).unwrap_err();
        assert!(e.is_address_nack(), "{e}");
        assert_eq!(e.to_string(), "I2C error at 0x35: NoAcknowledge(Address)");
        assert!(!s.is_initialised());
        i2c.done();
    }

    #[test]
    fn init_gives_up_when_the_burst_is_never_taken() {
        let mut script = Vec::new();
        for _ in 0..3 {
            script.extend([
                T::write(A, vec![0x11, 0x9D]),
                T::write(A, vec![0x11, 0x9D]),
                T::read(A, map_after_mod1()),
                T::write(A, vec![0x10, 0x21, 0x9D, 0x5A, 0x00]),
                // Config not taken: still the reset value.
                T::read(A, map_after_mod1()),
            ]);
        }
        let mut i2c = Mock::new(&script);
        let mut s = Tle493d::new(Tle493dConfig::default());
        assert_eq!(
            s.init(&mut i2c),
            Err(Tle493dError::ConfigNotTaken {
                register: 0x10,
                wrote: 0x21,
                read: 0x01
            })
        );
        i2c.done();

        // Registers right but CF = 0 in the read-back.
        let mut bad_cf = map_configured(0);
        bad_cf[6] = 0x40;
        let mut script = Vec::new();
        for _ in 0..3 {
            let mut round = init_script();
            round[4] = T::read(A, bad_cf.clone());
            script.extend(round);
        }
        let mut i2c = Mock::new(&script);
        assert_eq!(s.init(&mut i2c), Err(Tle493dError::ConfigParityFlag));
        i2c.done();
    }

    #[test]
    fn reads_samples_and_checks_the_frame_counter() {
        let mut script = init_script();
        script.extend([
            T::read(A, sample(1)),
            T::read(A, sample(2)),
            T::read(A, sample(3)),
            T::read(A, sample(0)),
            T::read(A, sample(1)),
        ]);
        let mut i2c = Mock::new(&script);
        let mut s = Tle493d::new(Tle493dConfig::default());
        assert_eq!(s.read(&mut i2c), Err(Tle493dError::NotInitialised));
        s.init(&mut i2c).unwrap();
        for frm in [1, 2, 3, 0, 1] {
            let d = s.read(&mut i2c).unwrap();
            assert_eq!(d.frame, frm);
            assert_eq!(d.raw, [100, -50, 1000]);
        }
        i2c.done();
    }

    #[test]
    fn a_stuck_frame_counter_reinitialises_the_sensor() {
        let mut script = init_script();
        script.extend([
            T::read(A, sample(1)),
            T::read(A, sample(1)),
            T::read(A, sample(1)),
        ]);
        // The hang-up: configured again (map read-back shows FRM 1).
        let mut again = init_script();
        again[4] = T::read(A, map_configured(1));
        script.extend(again);
        script.push(T::read(A, sample(2)));
        let mut i2c = Mock::new(&script);
        let mut s = Tle493d::new(Tle493dConfig::default());
        s.init(&mut i2c).unwrap();
        assert_eq!(s.read(&mut i2c).unwrap().frame, 1);
        assert_eq!(
            s.read(&mut i2c),
            Err(Tle493dError::FrameStuck {
                frame: 1,
                repeats: 1,
                reinitialised: false
            })
        );
        let e = s.read(&mut i2c).unwrap_err();
        assert_eq!(
            e,
            Tle493dError::FrameStuck {
                frame: 1,
                repeats: 2,
                reinitialised: true
            }
        );
        assert!(e.to_string().contains("ADC hang-up"), "{e}");
        assert_eq!(s.hangups(), 1);
        assert_eq!(s.read(&mut i2c).unwrap().frame, 2);
        i2c.done();
    }

    #[test]
    fn read_failures_leave_the_frame_state_alone() {
        let mut script = init_script();
        let mut corrupted = sample(1);
        corrupted[0] ^= 0x01; // P no longer matches
        script.extend([
            T::read(A, corrupted),
            T::read(A, vec![0xFF; 7]),
            T::read(A, sample(1)).with_error(ErrorKind::ArbitrationLoss),
            T::read(A, sample(1)),
        ]);
        let mut i2c = Mock::new(&script);
        let mut s = Tle493d::new(Tle493dConfig::default());
        s.init(&mut i2c).unwrap();
        assert_eq!(s.read(&mut i2c), Err(Tle493dError::BusParity));
        assert_eq!(s.read(&mut i2c), Err(Tle493dError::AllOnes));
        let e = s.read(&mut i2c).unwrap_err();
        assert!(matches!(
            e,
            Tle493dError::Bus {
                address: 0x35,
                error: ErrorKind::ArbitrationLoss
            }
        ));
        assert!(!e.is_address_nack());
        assert!(e.needs_reinit());
        assert!(!Tle493dError::<()>::BusParity.needs_reinit());
        assert_eq!(s.read(&mut i2c).unwrap().frame, 1);
        i2c.done();
    }

    #[test]
    fn unknown_addresses_are_refused() {
        let mut i2c = Mock::new(&[]);
        let mut s = Tle493d::new(Tle493dConfig {
            address: 0x36,
            ..Default::default()
        });
        assert_eq!(s.init(&mut i2c), Err(Tle493dError::UnsupportedAddress(0x36)));
        i2c.done();
        assert_eq!(
            Tle493dConfig {
                address: 0x22,
                ..Default::default()
            }
            .iicadr_bits(),
            Some(0x20)
        );
    }
}
