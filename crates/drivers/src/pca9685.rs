//! NXP PCA9685 16-channel, 12-bit PWM controller over I²C (the Adafruit 16-channel PWM hat of
//! the thesis' Table 3.13), driving the four ESCs (`setPWM()` of 3.7.2).
//!
//! Each channel `n` has four registers from `LED0_ON_L + 4 n`: `ON_L, ON_H, OFF_L, OFF_H`; the
//! output goes high at count `ON` and low at count `OFF` of a 4096-count period (bit 4 of `ON_H` /
//! `OFF_H` is full on / full off). The period comes from the prescaler,
//! `f = osc / (4096 (PRE_SCALE + 1))` (data sheet 7.3.5), so `PRE_SCALE = round(osc / (4096 f)) − 1`:
//! 121 for 50 Hz and 14 for 400 Hz with the internal 25 MHz oscillator.
//!
//! [`Esc`] maps the mixer's PWM in percent (0–100, `model::mixer`) to a pulse width
//! (1000–2000 µs by default) and [`Pca9685::write_esc`] sends the four motors in one
//! auto-increment burst. Non-finite throttle goes to the minimum pulse (motor off).

use embedded_hal::delay::DelayNs;
use embedded_hal::i2c::I2c;

/// Address with A5…A0 all low (the Adafruit hat as shipped).
pub const DEFAULT_ADDRESS: u8 = 0x40;
/// The I²C general-call address, to which `SWRST` is sent.
pub const GENERAL_CALL_ADDRESS: u8 = 0x00;
/// The `SWRST` data byte (data sheet 7.6).
pub const SWRST: u8 = 0x06;
/// Nominal internal oscillator \[Hz\]. Real chips deviate by a few percent: measure and set
/// [`Pca9685::with_oscillator_hz`] for exact pulse widths.
pub const INTERNAL_OSCILLATOR_HZ: u32 = 25_000_000;
/// Counts in one PWM period.
pub const COUNTS: u32 = 4096;
/// Smallest `PRE_SCALE` the chip accepts (data sheet 7.3.5): 1526 Hz at 25 MHz.
pub const PRESCALE_MIN: u8 = 0x03;
/// Largest `PRE_SCALE`: 24 Hz at 25 MHz.
pub const PRESCALE_MAX: u8 = 0xFF;
/// Oscillator start-up after clearing `SLEEP` \[µs\] (data sheet 7.3.1, "maximum 500 µs").
pub const OSCILLATOR_STARTUP_US: u32 = 500;

/// Register addresses (data sheet table 4).
pub mod reg {
    /// Mode register 1.
    pub const MODE1: u8 = 0x00;
    /// Mode register 2.
    pub const MODE2: u8 = 0x01;
    /// `LED0_ON_L`; channel `n` starts at `LED0_ON_L + 4 n`.
    pub const LED0_ON_L: u8 = 0x06;
    /// `ALL_LED_ON_L`: writing `ALL_LED_*` loads every channel.
    pub const ALL_LED_ON_L: u8 = 0xFA;
    /// `ALL_LED_OFF_H`.
    pub const ALL_LED_OFF_H: u8 = 0xFD;
    /// `PRE_SCALE`, writable only while `MODE1.SLEEP` is set.
    pub const PRE_SCALE: u8 = 0xFE;
}

/// `MODE1` bits (data sheet table 5).
pub mod mode1 {
    /// Restart: reads 1 when PWM was running at sleep; writing 1 restarts and clears it.
    pub const RESTART: u8 = 0x80;
    /// External clock (sticky until reset).
    pub const EXTCLK: u8 = 0x40;
    /// Register auto-increment.
    pub const AI: u8 = 0x20;
    /// Low-power mode, oscillator off.
    pub const SLEEP: u8 = 0x10;
    /// Respond to the LED All Call address (power-up default).
    pub const ALLCALL: u8 = 0x01;
}

/// `MODE2.OUTDRV`: totem-pole outputs (the power-up default, what the hat's drive needs).
pub const MODE2_OUTDRV: u8 = 0x04;
/// Bit 4 of `LEDn_ON_H` (full on) and of `LEDn_OFF_H` (full off, which wins).
pub const FULL_BIT: u8 = 0x10;

/// `PRE_SCALE = round(osc / (4096 f)) − 1` (data sheet equation 1), `None` when `f` is 0 or the
/// result is outside [`PRESCALE_MIN`]…[`PRESCALE_MAX`]. Integer arithmetic, halves round up.
pub fn prescale_for(oscillator_hz: u32, frequency_hz: u32) -> Option<u8> {
    if frequency_hz == 0 {
        return None;
    }
    let den = u64::from(COUNTS) * u64::from(frequency_hz);
    let rounded = (u64::from(oscillator_hz) + den / 2) / den;
    let prescale = rounded.checked_sub(1)?;
    let p = u8::try_from(prescale).ok()?;
    (p >= PRESCALE_MIN).then_some(p)
}

/// The PWM frequency a prescale gives \[Hz\].
pub fn frequency_for(oscillator_hz: u32, prescale: u8) -> f64 {
    f64::from(oscillator_hz) / (f64::from(COUNTS) * (f64::from(prescale) + 1.0))
}

/// Driver error.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum Error<E> {
    /// The bus failed (NACK, arbitration loss, …); the HAL's own error.
    #[error("I²C error: {0:?}")]
    I2c(E),
    /// The frequency needs a prescale outside 3…255.
    #[error("PWM frequency {frequency_hz} Hz is out of the prescaler's range")]
    FrequencyOutOfRange {
        /// The refused frequency \[Hz\].
        frequency_hz: u32,
    },
    /// Channel above 15.
    #[error("channel {0} does not exist (0-15)")]
    InvalidChannel(u8),
    /// A count above 4095.
    #[error("count {0} is above 4095")]
    InvalidCount(u16),
    /// [`Pca9685::init`] has not succeeded yet (the prescale is unknown).
    #[error("the PCA9685 is not initialised")]
    NotInitialised,
    /// The chip runs at another prescale than the [`Esc`] was built for.
    #[error("chip prescale {chip} differs from the ESC map's {esc}")]
    PrescaleMismatch {
        /// The chip's prescale.
        chip: u8,
        /// The ESC map's prescale.
        esc: u8,
    },
    /// The ESC map was refused.
    #[error("invalid ESC configuration: {0}")]
    Esc(#[from] EscConfigError),
}

impl<E: embedded_hal::i2c::Error> Error<E> {
    /// Whether this is the device (or a byte) not being acknowledged: nothing at the address.
    pub fn is_nack(&self) -> bool {
        matches!(self, Self::I2c(e)
            if matches!(e.kind(), embedded_hal::i2c::ErrorKind::NoAcknowledge(_)))
    }
}

/// The PCA9685 on an I²C bus.
#[derive(Debug)]
pub struct Pca9685<I2C> {
    i2c: I2C,
    address: u8,
    oscillator_hz: u32,
    prescale: Option<u8>,
}

impl<I2C: I2c> Pca9685<I2C> {
    /// A driver for the chip at `address` ([`DEFAULT_ADDRESS`] on the hat) with the nominal
    /// 25 MHz oscillator; no bus traffic until [`init`](Self::init).
    pub fn new(i2c: I2C, address: u8) -> Self {
        Self {
            i2c,
            address,
            oscillator_hz: INTERNAL_OSCILLATOR_HZ,
            prescale: None,
        }
    }

    /// The same with a measured oscillator frequency \[Hz\].
    pub fn with_oscillator_hz(mut self, oscillator_hz: u32) -> Self {
        self.oscillator_hz = oscillator_hz;
        self
    }

    /// The oscillator frequency used for the prescale and pulse widths \[Hz\].
    pub fn oscillator_hz(&self) -> u32 {
        self.oscillator_hz
    }

    /// The prescale written by [`init`](Self::init) / [`set_frequency`](Self::set_frequency).
    pub fn prescale(&self) -> Option<u8> {
        self.prescale
    }

    /// The PWM frequency actually produced \[Hz\], `None` before [`init`](Self::init).
    pub fn frequency_hz(&self) -> Option<f64> {
        self.prescale.map(|p| frequency_for(self.oscillator_hz, p))
    }

    /// Brings the chip to a known state at `frequency_hz`, every output off: `MODE1 = SLEEP | AI
    /// | ALLCALL` (oscillator off, so `PRE_SCALE` is writable); `MODE2 = OUTDRV`; `ALL_LED` full
    /// off; `PRE_SCALE`; `MODE1 = AI | ALLCALL` (wake); wait 500 µs; `MODE1 = RESTART | AI |
    /// ALLCALL` (clears a pending restart, data sheet 7.3.1.1).
    pub fn init<D: DelayNs>(
        &mut self,
        delay: &mut D,
        frequency_hz: u32,
    ) -> Result<(), Error<I2C::Error>> {
        let p = prescale_for(self.oscillator_hz, frequency_hz)
            .ok_or(Error::FrequencyOutOfRange { frequency_hz })?;
        self.prescale = None;
        let awake = mode1::AI | mode1::ALLCALL;
        self.write(&[reg::MODE1, awake | mode1::SLEEP])?;
        self.write(&[reg::MODE2, MODE2_OUTDRV])?;
        self.write(&[reg::ALL_LED_ON_L, 0x00, 0x00, 0x00, FULL_BIT])?;
        self.write(&[reg::PRE_SCALE, p])?;
        self.write(&[reg::MODE1, awake])?;
        delay.delay_us(OSCILLATOR_STARTUP_US);
        self.write(&[reg::MODE1, awake | mode1::RESTART])?;
        self.prescale = Some(p);
        Ok(())
    }

    /// Changes the frequency of a running chip, keeping the channels' counts: read `MODE1`;
    /// write it with `SLEEP` (and `RESTART` written 0, no effect); `PRE_SCALE`; `MODE1` without
    /// `SLEEP`; wait 500 µs; `MODE1` with `RESTART` to restart the channels (7.3.1.1). `AI` is
    /// kept set.
    pub fn set_frequency<D: DelayNs>(
        &mut self,
        delay: &mut D,
        frequency_hz: u32,
    ) -> Result<(), Error<I2C::Error>> {
        let p = prescale_for(self.oscillator_hz, frequency_hz)
            .ok_or(Error::FrequencyOutOfRange { frequency_hz })?;
        let mut old = [0u8; 1];
        self.i2c
            .write_read(self.address, &[reg::MODE1], &mut old)
            .map_err(Error::I2c)?;
        let awake = (old[0] & !(mode1::RESTART | mode1::SLEEP)) | mode1::AI;
        self.prescale = None;
        self.write(&[reg::MODE1, awake | mode1::SLEEP])?;
        self.write(&[reg::PRE_SCALE, p])?;
        self.write(&[reg::MODE1, awake])?;
        delay.delay_us(OSCILLATOR_STARTUP_US);
        self.write(&[reg::MODE1, awake | mode1::RESTART])?;
        self.prescale = Some(p);
        Ok(())
    }

    /// `SWRST` on the general-call address (data sheet 7.6): every PCA9685 on the bus returns to
    /// its power-up state (asleep, outputs off, `PRE_SCALE = 0x1E`). Call [`init`](Self::init)
    /// afterwards.
    pub fn software_reset(&mut self) -> Result<(), Error<I2C::Error>> {
        self.prescale = None;
        self.i2c
            .write(GENERAL_CALL_ADDRESS, &[SWRST])
            .map_err(Error::I2c)
    }

    /// Sets a channel's `ON` and `OFF` counts (0…4095) in one 5-byte auto-increment write.
    pub fn set_channel(&mut self, channel: u8, on: u16, off: u16) -> Result<(), Error<I2C::Error>> {
        if channel > 15 {
            return Err(Error::InvalidChannel(channel));
        }
        for c in [on, off] {
            if c > 4095 {
                return Err(Error::InvalidCount(c));
            }
        }
        let [on_l, on_h] = on.to_le_bytes();
        let [off_l, off_h] = off.to_le_bytes();
        self.write(&[reg::LED0_ON_L + 4 * channel, on_l, on_h, off_l, off_h])
    }

    /// Holds a channel low (full-off bit).
    pub fn set_channel_off(&mut self, channel: u8) -> Result<(), Error<I2C::Error>> {
        if channel > 15 {
            return Err(Error::InvalidChannel(channel));
        }
        self.write(&[reg::LED0_ON_L + 4 * channel, 0x00, 0x00, 0x00, FULL_BIT])
    }

    /// Failsafe: every output held low through the `ALL_LED` registers in one write, no pulses
    /// at all. The ESCs see the signal vanish (SimonK / BLHeli stop the motor); a later channel
    /// write clears the full-off bit of that channel again.
    pub fn all_off(&mut self) -> Result<(), Error<I2C::Error>> {
        self.write(&[reg::ALL_LED_ON_L, 0x00, 0x00, 0x00, FULL_BIT])
    }

    /// An [`Esc`] map for this chip's oscillator.
    pub fn esc(&self, config: EscConfig) -> Result<Esc, EscConfigError> {
        Esc::new(config, self.oscillator_hz)
    }

    /// [`init`](Self::init) at the ESC frequency, then the minimum pulse on the four motors (the
    /// ESCs arm on it).
    pub fn init_esc<D: DelayNs>(
        &mut self,
        delay: &mut D,
        esc: &Esc,
    ) -> Result<EscCommand, Error<I2C::Error>> {
        self.init(delay, esc.config.frequency_hz)?;
        self.write_esc(esc, &[0.0; 4])
    }

    /// The four motors' throttles \[%\] as pulses in one 17-byte auto-increment burst from
    /// `LEDn_ON_L` of the first channel: `ON = 0`, `OFF = counts` per motor. Returns what was
    /// written.
    pub fn write_esc(
        &mut self,
        esc: &Esc,
        throttle: &[f64; 4],
    ) -> Result<EscCommand, Error<I2C::Error>> {
        match self.prescale {
            None => return Err(Error::NotInitialised),
            Some(chip) if chip != esc.prescale => {
                return Err(Error::PrescaleMismatch {
                    chip,
                    esc: esc.prescale,
                });
            }
            Some(_) => {}
        }
        let cmd = esc.command(throttle);
        self.write(&esc.burst(&cmd.counts))?;
        Ok(cmd)
    }

    /// The minimum pulse on the four motors: motors stopped, ESCs still armed.
    pub fn esc_motors_off(&mut self, esc: &Esc) -> Result<EscCommand, Error<I2C::Error>> {
        self.write_esc(esc, &[0.0; 4])
    }

    /// Gives the bus back.
    pub fn release(self) -> I2C {
        self.i2c
    }

    fn write(&mut self, bytes: &[u8]) -> Result<(), Error<I2C::Error>> {
        self.i2c.write(self.address, bytes).map_err(Error::I2c)
    }
}

/// ESC signal settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EscConfig {
    /// PWM frequency \[Hz\]. Default 400 (multirotor ESCs; 50 for servo-type inputs).
    pub frequency_hz: u32,
    /// Pulse at 0 % (motor off) \[µs\]. Default 1000.
    pub min_pulse_us: f64,
    /// Pulse at 100 % \[µs\]. Default 2000.
    pub max_pulse_us: f64,
    /// Channel of motor M1; M2…M4 follow on the next three channels. Default 0.
    pub first_channel: u8,
}

impl Default for EscConfig {
    fn default() -> Self {
        Self {
            frequency_hz: 400,
            min_pulse_us: 1000.0,
            max_pulse_us: 2000.0,
            first_channel: 0,
        }
    }
}

/// An ESC configuration the driver refuses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum EscConfigError {
    /// The frequency needs a prescale outside 3…255.
    #[error("ESC frequency out of the prescaler's range")]
    Frequency,
    /// Pulses not finite, or not `0 < min < max`.
    #[error("ESC pulses must satisfy 0 < min < max")]
    Pulses,
    /// The maximum pulse does not fit in one PWM period.
    #[error("the maximum pulse is longer than the PWM period")]
    PulseLongerThanPeriod,
    /// The four motor channels do not fit in 0…15.
    #[error("the four ESC channels must lie within 0-15")]
    Channels,
}

/// What [`Pca9685::write_esc`] sent.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EscCommand {
    /// Pulse width per motor \[µs\].
    pub pulse_us: [f64; 4],
    /// `OFF` count per motor (`ON` is 0).
    pub counts: [u16; 4],
    /// Motors whose throttle was not finite or outside 0…100 % and was replaced.
    pub clamped: [bool; 4],
}

/// Throttle \[%\] → pulse width → counts for the four ESCs, validated for one oscillator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Esc {
    config: EscConfig,
    prescale: u8,
    /// Length of one count \[µs\]: `(PRE_SCALE + 1) / osc`.
    count_us: f64,
}

impl Esc {
    /// Validates `config` for a chip clocked at `oscillator_hz`.
    pub fn new(config: EscConfig, oscillator_hz: u32) -> Result<Self, EscConfigError> {
        let prescale =
            prescale_for(oscillator_hz, config.frequency_hz).ok_or(EscConfigError::Frequency)?;
        let (lo, hi) = (config.min_pulse_us, config.max_pulse_us);
        if !(lo > 0.0) || !(hi > lo) || !hi.is_finite() {
            return Err(EscConfigError::Pulses);
        }
        let count_us = 1e6 * (f64::from(prescale) + 1.0) / f64::from(oscillator_hz);
        // The pulse must end inside the period: OFF ≤ 4095.
        if hi / count_us + 0.5 > 4095.0 {
            return Err(EscConfigError::PulseLongerThanPeriod);
        }
        if config.first_channel > 12 {
            return Err(EscConfigError::Channels);
        }
        Ok(Self {
            config,
            prescale,
            count_us,
        })
    }

    /// The settings.
    pub fn config(&self) -> &EscConfig {
        &self.config
    }

    /// The prescale the chip must run at.
    pub fn prescale(&self) -> u8 {
        self.prescale
    }

    /// Length of one count \[µs\].
    pub fn count_us(&self) -> f64 {
        self.count_us
    }

    /// Pulse width for a throttle \[%\] and whether the throttle was replaced: linear from
    /// `min_pulse_us` at 0 % to `max_pulse_us` at 100 %; NaN or ±∞ gives the minimum (motor off),
    /// a finite value below 0 the minimum, above 100 the maximum (as the mixer clips).
    pub fn pulse_us(&self, throttle: f64) -> (f64, bool) {
        let (lo, hi) = (self.config.min_pulse_us, self.config.max_pulse_us);
        if !throttle.is_finite() {
            return (lo, true);
        }
        let t = throttle.clamp(0.0, 100.0);
        (lo + (hi - lo) * t / 100.0, t != throttle)
    }

    /// `OFF` count for a pulse width, rounded to the nearest count and limited to 0…4095.
    pub fn counts(&self, pulse_us: f64) -> u16 {
        let c = libm::round(pulse_us / self.count_us);
        // `as` saturates and maps NaN to 0; the bound keeps it a 12-bit count.
        (c as u16).min(4095)
    }

    /// Pulses and counts for the four motors.
    pub fn command(&self, throttle: &[f64; 4]) -> EscCommand {
        let mut cmd = EscCommand::default();
        for i in 0..4 {
            let (p, c) = self.pulse_us(throttle[i]);
            cmd.pulse_us[i] = p;
            cmd.counts[i] = self.counts(p);
            cmd.clamped[i] = c;
        }
        cmd
    }

    /// The auto-increment burst: first channel's `LEDn_ON_L`, then `ON_L, ON_H, OFF_L, OFF_H`
    /// per motor.
    pub fn burst(&self, counts: &[u16; 4]) -> [u8; 17] {
        let mut b = [0u8; 17];
        b[0] = reg::LED0_ON_L + 4 * self.config.first_channel;
        for (i, c) in counts.iter().enumerate() {
            let [l, h] = (*c).min(4095).to_le_bytes();
            b[1 + 4 * i + 2] = l;
            b[1 + 4 * i + 3] = h;
        }
        b
    }
}
