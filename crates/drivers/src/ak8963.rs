//! AKM AK8963 3-axis magnetometer inside the InvenSense MPU-9250 (and MPU-9255), over I²C.
//!
//! The AK8963 sits on the MPU's auxiliary I²C bus. With
//! [`Mpu9250::enable_bypass`](crate::mpu9250::Mpu9250::enable_bypass) (`INT_PIN_CFG.BYPASS_EN`)
//! that bus is connected to the host bus and the AK8963 answers at [`ADDRESS`] (0x0C), next to
//! the MPU at 0x68/0x69. The thesis does not use the magnetometer (3.5.2); this driver makes it
//! available for heading, in the same shape as [`mpu9250`](crate::mpu9250):
//!
//! 1. [`Ak8963::init`]: probe `WIA` (0x48), soft reset, read the factory sensitivity adjustment
//!    (`ASAX..ASAZ`) in fuse-ROM access mode, then start continuous measurement at 16 bit.
//! 2. [`Ak8963::read`]: one 8-byte burst `ST1..ST2` (reading `ST2` releases the chip's data
//!    protection), converted to µT with the sensitivity adjustment, rotated from the AK8963's axes
//!    to the MPU's accelerometer/gyro axes and through the same [`AxisMap`] to the body frame,
//!    then corrected for hard and soft iron. No new data is `Ok(None)`; a magnetic overflow is
//!    [`Error::MagneticOverflow`], never a value.
//!
//! Register addresses and bit values: AK8963 data sheet (register map and register
//! descriptions) and the MPU-9250 Register Map rev. 1.6 ("Register Map for Magnetometer"); the
//! axis orientation: the MPU-9250 Product Specification rev. 1.1 (orientation of axes of
//! sensitivity).

use embedded_hal::delay::DelayNs;
use embedded_hal::i2c::I2c;

use crate::mpu9250::AxisMap;

/// I²C address of the AK8963 inside the MPU-9250 (its `CAD1`/`CAD0` pins are tied low), reachable
/// from the host once the MPU's bypass is enabled.
pub const ADDRESS: u8 = 0x0C;
/// `WIA`: the AKM device id.
pub const DEVICE_ID: u8 = 0x48;

/// Register addresses (AK8963 data sheet, register map).
pub mod reg {
    /// Device ID (`WIA`), read only: 0x48.
    pub const WIA: u8 = 0x00;
    /// Status 1 (`ST1`): `DRDY` bit 0, `DOR` bit 1.
    pub const ST1: u8 = 0x02;
    /// First of the six measurement data registers `HXL, HXH, HYL, HYH, HZL, HZH`: x, y, z as
    /// little-endian two's-complement words.
    pub const HXL: u8 = 0x03;
    /// Status 2 (`ST2`): `HOFL` bit 3, `BITM` bit 4. Reading it ends a data read.
    pub const ST2: u8 = 0x09;
    /// Control 1 (`CNTL1`): `MODE` bits 3:0, `BIT` (output bit setting) bit 4.
    pub const CNTL1: u8 = 0x0A;
    /// Control 2 (`CNTL2`): `SRST` bit 0.
    pub const CNTL2: u8 = 0x0B;
    /// X-axis sensitivity adjustment value (`ASAX`, fuse ROM); `ASAY` and `ASAZ` follow.
    pub const ASAX: u8 = 0x10;
    /// Y-axis sensitivity adjustment value (`ASAY`, fuse ROM).
    pub const ASAY: u8 = 0x11;
    /// Z-axis sensitivity adjustment value (`ASAZ`, fuse ROM).
    pub const ASAZ: u8 = 0x12;
}

/// `ST1.DRDY`: a new sample is ready (cleared when `ST2` is read).
pub const ST1_DRDY: u8 = 0x01;
/// `ST1.DOR`: data overrun, a sample was skipped since the last read.
pub const ST1_DOR: u8 = 0x02;
/// `ST2.HOFL`: magnetic sensor overflow (|X| + |Y| + |Z| above 4912 µT); the data is invalid.
pub const ST2_HOFL: u8 = 0x08;
/// `ST2.BITM`: mirror of `CNTL1.BIT`, 1 = 16-bit output, 0 = 14-bit.
pub const ST2_BITM: u8 = 0x10;
/// `CNTL1.MODE = 0000`: power-down.
pub const CNTL1_POWER_DOWN: u8 = 0x00;
/// `CNTL1.MODE = 1111`: fuse-ROM access (the `ASA` registers become readable).
pub const CNTL1_FUSE_ROM: u8 = 0x0F;
/// `CNTL1.BIT = 1`: 16-bit output.
pub const CNTL1_BIT_16: u8 = 0x10;
/// `CNTL2.SRST = 1`: soft reset, every register back to its default (power-down mode).
pub const CNTL2_SRST: u8 = 0x01;
/// Sensitivity with 16-bit output \[µT/LSB\].
pub const SENSITIVITY_16BIT_UT: f64 = 0.15;
/// Sensitivity with 14-bit output \[µT/LSB\].
pub const SENSITIVITY_14BIT_UT: f64 = 0.6;
/// Wait after every mode write at start-up \[µs\]: the data sheet requires at least 100 µs after
/// power-down before the next mode is set; the driver waits after the fuse-ROM mode too.
pub const MODE_DELAY_US: u32 = 100;
/// Wait after `CNTL2.SRST` \[µs\]: a conservative 1 ms (ten times the mode wait); the data sheet
/// gives the reset's effect (all registers to default, power-down), not a time this driver relies on.
pub const RESET_DELAY_US: u32 = 1000;

/// Continuous measurement rate (`CNTL1.MODE`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rate {
    /// Continuous measurement mode 1, 8 Hz (`MODE = 0010`).
    Hz8,
    /// Continuous measurement mode 2, 100 Hz (`MODE = 0110`), the IMU's rate.
    Hz100,
}

impl Rate {
    /// The 4-bit `CNTL1.MODE` code.
    pub fn mode(self) -> u8 {
        match self {
            Self::Hz8 => 0x02,
            Self::Hz100 => 0x06,
        }
    }

    /// Output data rate \[Hz\].
    pub fn hz(self) -> f64 {
        match self {
            Self::Hz8 => 8.0,
            Self::Hz100 => 100.0,
        }
    }
}

/// The AK8963's raw axes in the MPU-9250's accelerometer/gyro sensor frame: the magnetometer's x
/// is the MPU's y, its y the MPU's x and its z the MPU's −z (Product Specification, orientation of
/// axes), i.e. the MPU frame reads `(m_y, m_x, −m_z)`.
pub fn to_mpu_frame(m: [f64; 3]) -> [f64; 3] {
    [m[1], m[0], -m[2]]
}

/// Driver configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Config {
    /// Continuous measurement rate. Default 100 Hz.
    pub rate: Rate,
    /// MPU sensor frame → body frame: the **same** map as the MPU-9250's
    /// [`Config::axes`](crate::mpu9250::Config::axes), so that the field, the specific force and
    /// the angular rate agree in the body frame. Default identity.
    pub axes: AxisMap,
    /// Hard-iron offset, body frame \[µT\], subtracted from the adjusted field. Default zero.
    pub hard_iron: [f64; 3],
    /// Soft-iron correction as a diagonal, body frame (dimensionless), multiplied after the
    /// hard-iron offset is subtracted: `field = soft_iron ⊙ (m − hard_iron)`. Default ones.
    pub soft_iron: [f64; 3],
}

impl Default for Config {
    fn default() -> Self {
        Self {
            rate: Rate::Hz100,
            axes: AxisMap::IDENTITY,
            hard_iron: [0.0; 3],
            soft_iron: [1.0; 3],
        }
    }
}

impl Config {
    /// Checks the values a type cannot: a finite hard-iron offset and a finite, positive
    /// soft-iron diagonal (a sign flip would be a reflection, a zero would erase an axis).
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.hard_iron.iter().any(|x| !x.is_finite()) {
            return Err(ConfigError::HardIron);
        }
        if self.soft_iron.iter().any(|&x| !(x > 0.0) || !x.is_finite()) {
            return Err(ConfigError::SoftIron);
        }
        Ok(())
    }
}

/// A configuration value the driver refuses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    /// A hard-iron offset is not finite.
    #[error("hard-iron offset must be finite")]
    HardIron,
    /// A soft-iron scale is not finite and positive.
    #[error("soft-iron scales must be finite and positive")]
    SoftIron,
}

/// The factory sensitivity adjustment values `ASAX, ASAY, ASAZ` (fuse ROM).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Adjustment {
    asa: [u8; 3],
}

impl Adjustment {
    /// No adjustment (`ASA = 128` on every axis, factor 1).
    pub const UNITY: Self = Self { asa: [128; 3] };

    /// The adjustment for the values read from `ASAX, ASAY, ASAZ` (every byte is valid: the
    /// factors span 0.5…1.496).
    pub fn new(asa: [u8; 3]) -> Self {
        Self { asa }
    }

    /// The raw `ASA` bytes.
    pub fn asa(&self) -> [u8; 3] {
        self.asa
    }

    /// Per-axis factors, AK8963 axes: `H_adj = H · ((ASA − 128) · 0.5 / 128 + 1)` (data sheet,
    /// sensitivity adjustment).
    pub fn factors(&self) -> [f64; 3] {
        self.asa.map(|a| (f64::from(a) - 128.0) * 0.5 / 128.0 + 1.0)
    }
}

impl Default for Adjustment {
    fn default() -> Self {
        Self::UNITY
    }
}

/// The burst `ST1, HXL..HZH, ST2` as read, in the AK8963's axes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RawSample {
    /// `ST1`.
    pub st1: u8,
    /// `HX, HY, HZ` \[LSB\], AK8963 axes.
    pub field: [i16; 3],
    /// `ST2`.
    pub st2: u8,
}

impl RawSample {
    /// Decodes the 8 bytes from `ST1` (0x02) to `ST2` (0x09): the data words are little-endian.
    pub fn from_bytes(b: &[u8; 8]) -> Self {
        let w = |i: usize| i16::from_le_bytes([b[1 + 2 * i], b[2 + 2 * i]]);
        Self {
            st1: b[0],
            field: [w(0), w(1), w(2)],
            st2: b[7],
        }
    }

    /// `ST1.DRDY`: the data registers hold a sample not read before.
    pub fn data_ready(&self) -> bool {
        self.st1 & ST1_DRDY != 0
    }

    /// `ST1.DOR`: at least one sample was skipped before this one.
    pub fn overrun(&self) -> bool {
        self.st1 & ST1_DOR != 0
    }

    /// `ST2.HOFL`: the measurement overflowed; the data words are not a field.
    pub fn overflow(&self) -> bool {
        self.st2 & ST2_HOFL != 0
    }

    /// `ST2.BITM`: the data words are 16-bit (0.15 µT/LSB) rather than 14-bit (0.6 µT/LSB).
    pub fn sixteen_bit(&self) -> bool {
        self.st2 & ST2_BITM != 0
    }

    /// Sensitivity of this sample's words from `ST2.BITM` \[µT/LSB\].
    pub fn sensitivity_ut(&self) -> f64 {
        if self.sixteen_bit() {
            SENSITIVITY_16BIT_UT
        } else {
            SENSITIVITY_14BIT_UT
        }
    }
}

/// One converted sample in the body frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Sample {
    /// Magnetic field, body frame, sensitivity-adjusted, hard-iron offset removed and soft-iron
    /// scaled \[µT\].
    pub field: [f64; 3],
    /// `ST1.DOR`: samples were skipped since the previous read (read faster than the rate).
    pub overrun: bool,
}

impl Sample {
    /// Converts a raw sample: words × sensitivity (from `ST2.BITM`) × `adjustment`, AK8963 axes →
    /// MPU axes ([`to_mpu_frame`]) → body ([`Config::axes`]), then
    /// `soft_iron ⊙ (m − hard_iron)`. Looks at no other status bit: [`Ak8963::read`] refuses
    /// samples that are not ready or overflowed before converting.
    pub fn from_raw(raw: &RawSample, adjustment: &Adjustment, config: &Config) -> Self {
        let lsb = raw.sensitivity_ut();
        let k = adjustment.factors();
        let mut ak = [0.0; 3];
        for i in 0..3 {
            ak[i] = f64::from(raw.field[i]) * lsb * k[i];
        }
        let mut field = config.axes.apply(to_mpu_frame(ak));
        for i in 0..3 {
            field[i] = (field[i] - config.hard_iron[i]) * config.soft_iron[i];
        }
        Self {
            field,
            overrun: raw.overrun(),
        }
    }
}

/// Driver error.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum Error<E> {
    /// The bus failed (NACK, arbitration loss, …); the HAL's own error. A NACK at 0x0C usually
    /// means the MPU's bypass is not enabled.
    #[error("I²C error: {0:?}")]
    I2c(E),
    /// `WIA` answered something other than 0x48.
    #[error("WIA is {wia:#04x}, not an AK8963 (0x48)")]
    UnknownDevice {
        /// The value read.
        wia: u8,
    },
    /// A configuration value was refused.
    #[error("invalid configuration: {0}")]
    Config(#[from] ConfigError),
    /// [`Ak8963::init`] has not succeeded yet.
    #[error("the AK8963 is not initialised")]
    NotInitialised,
    /// `ST2.HOFL`: the sample overflowed (a magnet or motor current near the sensor) and was
    /// discarded. Transient: the chip keeps measuring and the next sample may be valid.
    #[error("magnetic sensor overflow (ST2.HOFL): sample discarded")]
    MagneticOverflow,
}

impl<E: embedded_hal::i2c::Error> Error<E> {
    /// Whether this is the device (or a byte) not being acknowledged: nothing at the address.
    pub fn is_nack(&self) -> bool {
        matches!(self, Self::I2c(e)
            if matches!(e.kind(), embedded_hal::i2c::ErrorKind::NoAcknowledge(_)))
    }
}

/// The AK8963 on an I²C bus (the host bus, through the MPU-9250's bypass).
#[derive(Debug)]
pub struct Ak8963<I2C> {
    i2c: I2C,
    config: Config,
    adjustment: Option<Adjustment>,
}

impl<I2C: I2c> Ak8963<I2C> {
    /// A driver for the chip at [`ADDRESS`]; no bus traffic until [`init`](Self::init). The bus
    /// is usually shared with the [`Mpu9250`](crate::mpu9250::Mpu9250) (an `embedded-hal-bus`
    /// device or a `&mut` borrow).
    pub fn new(i2c: I2C, config: Config) -> Self {
        Self {
            i2c,
            config,
            adjustment: None,
        }
    }

    /// Probes, resets and starts the chip; returns the factory sensitivity adjustment. Enable the
    /// MPU's bypass first. Sequence: read `WIA`; `CNTL2 = SRST`, wait 1 ms; `CNTL1 = power-down`,
    /// wait 100 µs; `CNTL1 = fuse-ROM access`, wait 100 µs; read `ASAX..ASAZ`; `CNTL1 =
    /// power-down`, wait 100 µs; `CNTL1 = BIT (16-bit) | continuous mode` ([`Config::rate`]).
    pub fn init<D: DelayNs>(&mut self, delay: &mut D) -> Result<Adjustment, Error<I2C::Error>> {
        self.config.validate()?;
        self.adjustment = None;
        let mut wia = [0u8; 1];
        self.read_registers(reg::WIA, &mut wia)?;
        if wia[0] != DEVICE_ID {
            return Err(Error::UnknownDevice { wia: wia[0] });
        }
        self.write_register(reg::CNTL2, CNTL2_SRST)?;
        delay.delay_us(RESET_DELAY_US);
        self.write_register(reg::CNTL1, CNTL1_POWER_DOWN)?;
        delay.delay_us(MODE_DELAY_US);
        self.write_register(reg::CNTL1, CNTL1_FUSE_ROM)?;
        delay.delay_us(MODE_DELAY_US);
        let mut asa = [0u8; 3];
        self.read_registers(reg::ASAX, &mut asa)?;
        self.write_register(reg::CNTL1, CNTL1_POWER_DOWN)?;
        delay.delay_us(MODE_DELAY_US);
        self.write_register(reg::CNTL1, CNTL1_BIT_16 | self.config.rate.mode())?;
        let adjustment = Adjustment::new(asa);
        self.adjustment = Some(adjustment);
        Ok(adjustment)
    }

    /// The sensitivity adjustment read by [`init`](Self::init), `None` before.
    pub fn adjustment(&self) -> Option<Adjustment> {
        self.adjustment
    }

    /// The configuration.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Sets the hard- and soft-iron correction (e.g. a stored calibration, body frame); refused
    /// as by [`Config::validate`], the previous values then kept.
    pub fn set_iron_calibration(
        &mut self,
        hard_iron: [f64; 3],
        soft_iron: [f64; 3],
    ) -> Result<(), ConfigError> {
        let c = Config {
            hard_iron,
            soft_iron,
            ..self.config
        };
        c.validate()?;
        self.config = c;
        Ok(())
    }

    /// Reads `ST1..ST2` in one burst, undecoded (AK8963 axes). The read of `ST2` at its end
    /// releases the chip's data protection, so the next sample can be latched.
    pub fn read_raw(&mut self) -> Result<RawSample, Error<I2C::Error>> {
        if self.adjustment.is_none() {
            return Err(Error::NotInitialised);
        }
        let mut buf = [0u8; 8];
        self.read_registers(reg::ST1, &mut buf)?;
        Ok(RawSample::from_bytes(&buf))
    }

    /// Reads one sample: `Ok(None)` when `ST1.DRDY = 0` (no sample since the last read),
    /// [`Error::MagneticOverflow`] when `ST2.HOFL = 1`, else the body-frame field in µT.
    pub fn read(&mut self) -> Result<Option<Sample>, Error<I2C::Error>> {
        let raw = self.read_raw()?;
        if !raw.data_ready() {
            return Ok(None);
        }
        if raw.overflow() {
            return Err(Error::MagneticOverflow);
        }
        let adjustment = self.adjustment.ok_or(Error::NotInitialised)?;
        Ok(Some(Sample::from_raw(&raw, &adjustment, &self.config)))
    }

    /// Gives the bus back.
    pub fn release(self) -> I2C {
        self.i2c
    }

    fn read_registers(&mut self, first: u8, buf: &mut [u8]) -> Result<(), Error<I2C::Error>> {
        self.i2c
            .write_read(ADDRESS, &[first], buf)
            .map_err(Error::I2c)
    }

    fn write_register(&mut self, register: u8, value: u8) -> Result<(), Error<I2C::Error>> {
        self.i2c
            .write(ADDRESS, &[register, value])
            .map_err(Error::I2c)
    }
}
