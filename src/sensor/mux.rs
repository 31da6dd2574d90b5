//! A minimal driver of the TI TCA9548A 1-to-8 I2C mux.
//!
//! The mux has one register, written and read without a register address:
//! bit `n` set connects downstream channel `n` to the upstream bus. Writing
//! `1 << ch` selects channel `ch` alone; writing 0 disconnects every
//! channel. The 7-bit address is 0x70 + A2..A0.
//!
//! Like [`tle493d`](super::tle493d), the driver does not own the bus: one
//! thread owns it and switches channels between sensor reads.

use embedded_hal::i2c::I2c;

/// The address with A0..A2 low.
pub const ADDRESS: u8 = 0x70;
/// Downstream channels.
pub const CHANNELS: u8 = 8;

/// Why a mux operation failed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MuxError<E> {
    /// The bus transfer failed (e.g. no ACK at the mux address).
    #[error("mux at {address:#04x}: I2C error: {error:?}")]
    Bus {
        /// The mux address.
        address: u8,
        /// The bus error.
        error: E,
    },
    /// There is no such channel.
    #[error("mux channel {0} does not exist (0..=7)")]
    Channel(u8),
    /// The control register reads back something else than was written.
    #[error("mux control register wrote {wrote:#04x}, read back {read:#04x}")]
    Verify {
        /// Written.
        wrote: u8,
        /// Read back.
        read: u8,
    },
}

impl<E: embedded_hal::i2c::Error> MuxError<E> {
    /// Whether this is the mux not acknowledging its address.
    pub fn is_address_nack(&self) -> bool {
        use embedded_hal::i2c::{ErrorKind, NoAcknowledgeSource};
        matches!(self, MuxError::Bus { error, .. }
            if matches!(error.kind(), ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address | NoAcknowledgeSource::Unknown)))
    }
}

/// The mux at one address.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tca9548a {
    address: u8,
}

impl Default for Tca9548a {
    fn default() -> Self {
        Self::new(ADDRESS)
    }
}

impl Tca9548a {
    /// The mux at `address`.
    pub fn new(address: u8) -> Self {
        Self { address }
    }

    /// Its address.
    pub fn address(&self) -> u8 {
        self.address
    }

    fn write<I: I2c>(&self, i2c: &mut I, value: u8) -> Result<(), MuxError<I::Error>> {
        i2c.write(self.address, &[value]).map_err(|error| MuxError::Bus {
            address: self.address,
            error,
        })
    }

    /// Connect channel `ch` alone.
    pub fn select<I: I2c>(&self, i2c: &mut I, ch: u8) -> Result<(), MuxError<I::Error>> {
        if ch >= CHANNELS {
            return Err(MuxError::Channel(ch));
        }
        self.write(i2c, 1 << ch)
    }

    /// Disconnect every channel.
    pub fn deselect<I: I2c>(&self, i2c: &mut I) -> Result<(), MuxError<I::Error>> {
        self.write(i2c, 0)
    }

    /// The control register (which channels are connected).
    pub fn control<I: I2c>(&self, i2c: &mut I) -> Result<u8, MuxError<I::Error>> {
        let mut b = [0u8];
        i2c.read(self.address, &mut b).map_err(|error| MuxError::Bus {
            address: self.address,
            error,
        })?;
        Ok(b[0])
    }

    /// Connect channel `ch` alone and check by reading the register back.
    pub fn select_verified<I: I2c>(&self, i2c: &mut I, ch: u8) -> Result<(), MuxError<I::Error>> {
        self.select(i2c, ch)?;
        let read = self.control(i2c)?;
        let wrote = 1 << ch;
        if read != wrote {
            return Err(MuxError::Verify { wrote, read });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_hal::i2c::{ErrorKind, NoAcknowledgeSource};
    use embedded_hal_mock::eh1::i2c::{Mock, Transaction as T};

    #[test]
    fn selects_and_deselects() {
        let script = [
            T::write(0x70, vec![0x01]),
            T::write(0x70, vec![0x04]),
            T::write(0x70, vec![0x80]),
            T::write(0x70, vec![0x00]),
        ];
        let mut i2c = Mock::new(&script);
        let m = Tca9548a::default();
        m.select(&mut i2c, 0).unwrap();
        m.select(&mut i2c, 2).unwrap();
        m.select(&mut i2c, 7).unwrap();
        m.deselect(&mut i2c).unwrap();
        assert_eq!(m.select(&mut i2c, 8), Err(MuxError::Channel(8)));
        i2c.done();
    }

    #[test]
    fn verifies_and_reports_errors() {
        let nack = ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address);
        let script = [
            T::write(0x71, vec![0x08]),
            T::read(0x71, vec![0x08]),
            T::write(0x71, vec![0x02]),
            T::read(0x71, vec![0x03]),
            T::write(0x71, vec![0x01]).with_error(nack),
        ];
        let mut i2c = Mock::new(&script);
        let m = Tca9548a::new(0x71);
        m.select_verified(&mut i2c, 3).unwrap();
        assert_eq!(
            m.select_verified(&mut i2c, 1),
            Err(MuxError::Verify { wrote: 2, read: 3 })
        );
        let e = m.select(&mut i2c, 0).unwrap_err();
        assert!(e.is_address_nack());
        assert_eq!(e.to_string(), "mux at 0x71: I2C error: NoAcknowledge(Address)");
        i2c.done();
    }
}
