//! The hardware task of `onboard run`: on the vehicle it stands exactly where the
//! simulator stands in `flight sil`, between the sensor task and the chips of thesis Table 3.13.
//!
//! * **IMU** (thesis 3.5.1): every 10 ms it reads the MPU9250's 14-byte data burst
//!   ([`drivers::mpu9250`]: SI units, body frame through the configured axis map, saturated axes
//!   flagged) and publishes it on `hw/imu`, where the sensor task takes it exactly as it takes the
//!   simulator's samples. The samples are published as read, gyro bias included: the start-up
//!   calibration of 3.5.2 is the observer's, in the sensor task, as in SIL, so the bridge does not
//!   run [`drivers::mpu9250::Mpu9250::calibrate`] as well.
//! * **Magnetometer** (not in the thesis; docs/deviations.md F12): with `[hardware]
//!   magnetometer = true` (the default) the MPU's I²C bypass is opened and the AK8963 inside
//!   ([`drivers::ak8963`], on its own handle of the bus) is read with each IMU sample; its field
//!   goes with the sample (`mag`, `mag_fresh`) for the observer's heading loop. A magnetometer
//!   that keeps failing is dropped (counted), not the task.
//! * **ESCs** (`setPWM()` of 3.7.2): every [`PwmCommand`] the sensor task writes on `hw/motors`
//!   goes to the four ESCs through the PCA9685 ([`drivers::pca9685`]) the moment it arrives, as the
//!   event-driven `threadPWMControl()` of Table 3.14 does; the task runs at that thread's priority
//!   ([`crate::rt::priority::PWM`]).
//! * **Last line of defence**: while the motors run, a gap of `command_timeout_s` without a
//!   command (the sensor task died or hangs) stops them (minimum pulse); every way out of the
//!   task — the end of the flight, SIGINT/SIGTERM ([`Plan::finished`]), an error, and the
//!   [`Bridge`]'s drop — stops them too.
//!
//! The loop is aligned to the flight epoch [`LEAD_NS`] (2 ms) ahead of the sensor task's 10 ms
//! grid, so each tick's sample is on `hw/imu` before the sensor's tick takes it. Between ticks
//! it serves `hw/motors` ([`TopicSubscriber::serve_until`]).
//!
//! [`Bridge`] is the I/O without IPC, generic over [`embedded_hal::i2c::I2c`], so it is tested
//! here against a register-file model of both chips; [`run`] puts it on Linux's `/dev/i2c-N`
//! (`linux-embedded-hal`), opened twice (one handle per chip) as the two chips share the bus
//! (crates/drivers/README.md has the wiring).

use std::path::{Path, PathBuf};

use drivers::ak8963::{self, Ak8963};
use drivers::mpu9250::{self, AxisMap, Mpu9250, SignedAxis};
use drivers::pca9685::{self, Esc, EscCommand, EscConfig, Pca9685};
use embedded_hal::delay::DelayNs;
use embedded_hal::i2c::{ErrorKind, I2c};
use serde::{Deserialize, Serialize};

use super::{Plan, TaskError, TaskReport};
use crate::ipc::{IpcError, TaskNode, TopicPublisher, TopicSubscriber};
use crate::rt::{PeriodicLoop, now_ns, period, priority};
use crate::topics::{ImuSample, PwmCommand, Stamp, TopicError, imu_saturation, service};

/// The task's name in node names and reports.
pub const TASK_NAME: &str = "hardware";
/// The loop's period: the IMU period of the sensor-fusion loop (Table 3.14, 100 Hz).
pub const PERIOD: core::time::Duration = period::SENSOR_FUSION;
/// How far the loop's grid runs ahead of the sensor task's \[ns\]: an IMU read takes about
/// 0.5 ms at 400 kHz, so the sample is on `hw/imu` well before the sensor's tick.
pub const LEAD_NS: u64 = 2_000_000;
/// Consecutive failed IMU reads (or ESC writes) after which the task stops the motors and ends
/// with an error; single failures are counted and survived.
pub const MAX_CONSECUTIVE_FAILURES: u32 = 10;

/// Names of the counters of the task's [`TaskReport`].
pub mod counter {
    /// IMU samples read and published on `hw/imu`.
    pub const IMU_SAMPLES: &str = "imu_samples";
    /// IMU reads that failed (the sample is lost: its sequence number is skipped on `hw/imu`).
    pub const IMU_READ_ERRORS: &str = "imu_read_errors";
    /// `hw/motors` commands written to the ESCs.
    pub const ESC_WRITES: &str = "esc_writes";
    /// ESC writes (commands or motors off) that failed on the bus.
    pub const ESC_WRITE_ERRORS: &str = "esc_write_errors";
    /// Times the motors were stopped because no command came for `command_timeout_s`.
    pub const COMMAND_TIMEOUTS: &str = "command_timeouts";
    /// `hw/motors` commands refused before the bus (not finite or outside [0, 100] %).
    pub const COMMANDS_REFUSED: &str = "commands_refused";
    /// Magnetometer (AK8963) samples sent with an IMU sample.
    pub const MAG_SAMPLES: &str = "mag_samples";
    /// Magnetometer reads that failed on the bus or overflowed (that IMU sample goes without).
    pub const MAG_READ_ERRORS: &str = "mag_read_errors";
    /// 1 when the magnetometer failed [`super::MAX_CONSECUTIVE_FAILURES`] times in a row and was
    /// dropped: the flight goes on with the heading on the gyro alone.
    pub const MAG_DROPPED: &str = "mag_dropped";
}

/// The iceoryx2 node name of the hardware task of `vehicle` (as the other tasks':
/// `v{vehicle}/hardware`).
pub fn node_name(vehicle: usize) -> String {
    format!("v{vehicle}/{TASK_NAME}")
}

// ---------------------------------------------------------------------------------------------
// Settings
// ---------------------------------------------------------------------------------------------

/// The vehicle's hardware: the `[hardware]` table of its config (every key optional, the
/// default is the thesis' vehicle of Table 3.13: the MPU9250 at 0x68 and the Adafruit PWM hat at
/// 0x40 on the Raspberry Pi's `/dev/i2c-1`, four ESCs on channels 0–3 at 400 Hz, 1000–2000 µs).
///
/// ```toml
/// [hardware]
/// i2c_bus = "/dev/i2c-1"
/// imu_address = 0x68
/// pwm_address = 0x40
/// imu_axes = ["+x", "+y", "+z"]
/// command_timeout_s = 0.1
/// magnetometer = true
/// mag_hard_iron = [0.0, 0.0, 0.0]
/// mag_soft_iron = [1.0, 1.0, 1.0]
/// accel_range_g = 8.0
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HardwareSettings {
    /// The I²C bus both chips are on (crates/drivers/README.md: I²C1 on header pins 3 and 5).
    pub i2c_bus: PathBuf,
    /// The MPU9250's 7-bit address: 0x68 (AD0 low) or 0x69 (AD0 high).
    pub imu_address: u8,
    /// The PCA9685's 7-bit address, 0x40–0x77 except 0x70 (the All Call address the driver
    /// enables); 0x40 with the hat's jumpers open.
    pub pwm_address: u8,
    /// The PCA9685's oscillator \[Hz\]: nominally 25 MHz; set the measured value (within ±10 %)
    /// when the ESCs' end points must be exact (crates/drivers/README.md).
    pub pwm_oscillator_hz: u32,
    /// ESC signal frequency \[Hz\] (400 for multirotor ESCs, 50 for servo-type inputs).
    pub esc_frequency_hz: u32,
    /// Pulse at 0 % (motor stopped, the ESCs arm on it) \[µs\].
    pub esc_min_pulse_us: f64,
    /// Pulse at 100 % \[µs\].
    pub esc_max_pulse_us: f64,
    /// Hat channel of motor M1; M2–M4 follow (0–12).
    pub esc_first_channel: u8,
    /// What each body axis (x forward, y left, z up) reads of the sensor: `"+x"`, `"-y"`, …
    /// (a rotation: each sensor axis once, determinant +1). Identity by default.
    pub imu_axes: [String; 3],
    /// While the motors run, stop them when no `hw/motors` command came for this long \[s\]
    /// (the sensor task writes one every 10 ms); 0.02–1.
    pub command_timeout_s: f64,
    /// Read the MPU9250's AK8963 magnetometer (through the MPU's I²C bypass, at 0x0C) with
    /// every IMU sample: the observer's heading loop (docs/deviations.md F12). `false` for an
    /// MPU-6500 sold as an MPU9250 (no AK8963 inside) or a vehicle whose field is too disturbed.
    pub magnetometer: bool,
    /// Hard-iron offset of the field in the body frame \[µT\], subtracted (from a calibration
    /// turning the vehicle through every heading: the centre of the measured sphere).
    pub mag_hard_iron: [f64; 3],
    /// Soft-iron scale per body axis, applied after the offset (the sphere's radius over each
    /// axis's half range); ones by default.
    pub mag_soft_iron: [f64; 3],
    /// The accelerometer's full scale ±g: 2, 4, 8 or 16 (`ACCEL_FS_SEL`). Default 8: a vehicle
    /// carrying its share of the thesis plate reads 1.8 g at hover (docs/deviations.md T3); a
    /// mission with a payload is refused below 8.
    pub accel_range_g: f64,
}

impl Default for HardwareSettings {
    fn default() -> Self {
        let esc = EscConfig::default();
        Self {
            i2c_bus: PathBuf::from("/dev/i2c-1"),
            imu_address: mpu9250::ADDRESS_AD0_LOW,
            pwm_address: pca9685::DEFAULT_ADDRESS,
            pwm_oscillator_hz: pca9685::INTERNAL_OSCILLATOR_HZ,
            esc_frequency_hz: esc.frequency_hz,
            esc_min_pulse_us: esc.min_pulse_us,
            esc_max_pulse_us: esc.max_pulse_us,
            esc_first_channel: esc.first_channel,
            imu_axes: ["+x".to_owned(), "+y".to_owned(), "+z".to_owned()],
            command_timeout_s: 0.1,
            magnetometer: true,
            mag_hard_iron: [0.0; 3],
            mag_soft_iron: [1.0; 3],
            accel_range_g: 8.0,
        }
    }
}

/// A `[hardware]` value refused, with the key it came from.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("[hardware] {field}: {reason}")]
pub struct SettingsError {
    /// The key of [`HardwareSettings`].
    pub field: &'static str,
    /// Why.
    pub reason: String,
}

fn refuse(field: &'static str, reason: impl Into<String>) -> SettingsError {
    SettingsError {
        field,
        reason: reason.into(),
    }
}

/// [`HardwareSettings`] checked and converted to the drivers' types.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HardwareConfig {
    /// The MPU9250's address.
    pub imu_address: u8,
    /// The PCA9685's address.
    pub pwm_address: u8,
    /// The PCA9685's oscillator \[Hz\].
    pub pwm_oscillator_hz: u32,
    /// The ESC map, validated for that oscillator.
    pub esc: Esc,
    /// Sensor → body axes.
    pub imu_axes: AxisMap,
    /// [`HardwareSettings::command_timeout_s`] \[ns\].
    pub command_timeout_ns: u64,
    /// The AK8963's configuration (the IMU's axis map, the iron calibration), when it is read.
    pub magnetometer: Option<ak8963::Config>,
    /// The accelerometer's full scale.
    pub accel_range: mpu9250::AccelRange,
}

impl HardwareConfig {
    /// The MPU9250 driver's configuration: its defaults (±500 °/s, 41 Hz DLPF, 100 Hz) with
    /// this accelerometer range, axis map and the vehicle's g.
    pub fn imu_config(&self, gravity: f64) -> mpu9250::Config {
        mpu9250::Config {
            gravity,
            axes: self.imu_axes,
            accel_range: self.accel_range,
            ..mpu9250::Config::default()
        }
    }
}

/// One signed axis of [`HardwareSettings::imu_axes`]: `"+x"`, `"-x"`, `"x"` (= `"+x"`), … for
/// x, y, z; `None` for anything else.
pub fn parse_axis(text: &str) -> Option<SignedAxis> {
    let t = text.trim();
    let (negative, axis) = match t.as_bytes() {
        [b'+', a] => (false, *a),
        [b'-', a] => (true, *a),
        [a] => (false, *a),
        _ => return None,
    };
    Some(match (axis.to_ascii_lowercase(), negative) {
        (b'x', false) => SignedAxis::PosX,
        (b'x', true) => SignedAxis::NegX,
        (b'y', false) => SignedAxis::PosY,
        (b'y', true) => SignedAxis::NegY,
        (b'z', false) => SignedAxis::PosZ,
        (b'z', true) => SignedAxis::NegZ,
        _ => return None,
    })
}

impl HardwareSettings {
    /// Checks every value; the error names the key.
    pub fn validate(&self) -> Result<(), SettingsError> {
        self.resolve().map(|_| ())
    }

    /// Checks every value and converts them to the drivers' types.
    pub fn resolve(&self) -> Result<HardwareConfig, SettingsError> {
        if self.i2c_bus.as_os_str().is_empty() {
            return Err(refuse("i2c_bus", "empty path (the Pi's bus is /dev/i2c-1)"));
        }
        if ![mpu9250::ADDRESS_AD0_LOW, mpu9250::ADDRESS_AD0_HIGH].contains(&self.imu_address) {
            return Err(refuse(
                "imu_address",
                format!(
                    "{:#04x}: the MPU9250 answers only at 0x68 (AD0 low) or 0x69 (AD0 high)",
                    self.imu_address
                ),
            ));
        }
        if !(0x40..=0x77).contains(&self.pwm_address) || self.pwm_address == 0x70 {
            return Err(refuse(
                "pwm_address",
                format!(
                    "{:#04x}: a PCA9685 is at 0x40-0x77 (7-bit), not 0x70 (its All Call address)",
                    self.pwm_address
                ),
            ));
        }
        let nominal = f64::from(pca9685::INTERNAL_OSCILLATOR_HZ);
        let osc = f64::from(self.pwm_oscillator_hz);
        if !(0.9 * nominal..=1.1 * nominal).contains(&osc) {
            return Err(refuse(
                "pwm_oscillator_hz",
                format!(
                    "{} Hz is not within 10 % of the internal 25 MHz oscillator",
                    self.pwm_oscillator_hz
                ),
            ));
        }
        let (lo, hi) = (self.esc_min_pulse_us, self.esc_max_pulse_us);
        if !(lo.is_finite() && lo > 0.0) {
            return Err(refuse(
                "esc_min_pulse_us",
                format!("{lo} µs: must be finite and positive"),
            ));
        }
        if !hi.is_finite() {
            return Err(refuse("esc_max_pulse_us", format!("{hi} µs: not finite")));
        }
        if lo >= hi {
            return Err(refuse(
                "esc_min_pulse_us",
                format!("{lo} µs must be below esc_max_pulse_us ({hi} µs)"),
            ));
        }
        let esc_config = EscConfig {
            frequency_hz: self.esc_frequency_hz,
            min_pulse_us: lo,
            max_pulse_us: hi,
            first_channel: self.esc_first_channel,
        };
        let esc = Esc::new(esc_config, self.pwm_oscillator_hz).map_err(|e| {
            let field = match e {
                pca9685::EscConfigError::Frequency => "esc_frequency_hz",
                pca9685::EscConfigError::Pulses => "esc_min_pulse_us",
                pca9685::EscConfigError::PulseLongerThanPeriod => "esc_max_pulse_us",
                pca9685::EscConfigError::Channels => "esc_first_channel",
            };
            refuse(field, e.to_string())
        })?;
        let mut axes = [SignedAxis::PosX; 3];
        for (i, (a, text)) in axes.iter_mut().zip(&self.imu_axes).enumerate() {
            *a = parse_axis(text).ok_or_else(|| {
                refuse(
                    "imu_axes",
                    format!(
                        "entry {i} (body {}) is `{text}`: expected +x, -x, +y, -y, +z or -z",
                        ["x", "y", "z"][i]
                    ),
                )
            })?;
        }
        let imu_axes = AxisMap::new(axes).map_err(|e| {
            refuse(
                "imu_axes",
                format!("{:?}: {e}", self.imu_axes.each_ref().map(String::as_str)),
            )
        })?;
        let t = self.command_timeout_s;
        if !(0.02..=1.0).contains(&t) {
            return Err(refuse(
                "command_timeout_s",
                format!("{t} s: must lie within 0.02 s (two sensor periods) and 1 s"),
            ));
        }
        let magnetometer = if self.magnetometer {
            let config = ak8963::Config {
                axes: imu_axes,
                hard_iron: self.mag_hard_iron,
                soft_iron: self.mag_soft_iron,
                ..ak8963::Config::default()
            };
            config.validate().map_err(|e| match e {
                ak8963::ConfigError::HardIron => refuse(
                    "mag_hard_iron",
                    format!("{:?}: must be finite", self.mag_hard_iron),
                ),
                ak8963::ConfigError::SoftIron => refuse(
                    "mag_soft_iron",
                    format!("{:?}: must be finite and > 0", self.mag_soft_iron),
                ),
            })?;
            Some(config)
        } else {
            None
        };
        let accel_range = mpu9250::AccelRange::from_g(self.accel_range_g).ok_or_else(|| {
            refuse(
                "accel_range_g",
                format!(
                    "{}: the MPU9250 sets ±2, ±4, ±8 or ±16 g (ACCEL_FS_SEL)",
                    self.accel_range_g
                ),
            )
        })?;
        Ok(HardwareConfig {
            accel_range,
            imu_address: self.imu_address,
            pwm_address: self.pwm_address,
            pwm_oscillator_hz: self.pwm_oscillator_hz,
            esc,
            imu_axes,
            command_timeout_ns: (t * 1e9).round() as u64,
            magnetometer,
        })
    }
}

// ---------------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------------

/// The chip an error is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Device {
    /// The MPU9250 IMU.
    Imu,
    /// The PCA9685 PWM hat driving the ESCs.
    Pwm,
    /// The AK8963 magnetometer inside the MPU9250.
    Magnetometer,
}

impl core::fmt::Display for Device {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Device::Imu => "MPU9250 IMU",
            Device::Pwm => "PCA9685 PWM hat",
            Device::Magnetometer => "AK8963 magnetometer",
        })
    }
}

/// What was being done when an error occurred.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Operation {
    /// Bringing the chip up (PCA9685: prescale and the arming pulse; MPU9250: `WHO_AM_I`,
    /// reset, ranges).
    Init,
    /// The MPU9250's data burst.
    Read,
    /// A command to the ESCs.
    WriteEsc,
    /// The minimum pulse on the four motors.
    MotorsOff,
    /// Every PCA9685 output held low (`ALL_LED_OFF`).
    OutputsOff,
}

impl core::fmt::Display for Operation {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Operation::Init => "init",
            Operation::Read => "read",
            Operation::WriteEsc => "ESC write",
            Operation::MotorsOff => "motors off",
            Operation::OutputsOff => "all outputs off",
        })
    }
}

/// A driver's error with the bus error reduced to its [`ErrorKind`] (so the error is `Copy`
/// and the same for every HAL).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum DriverError {
    /// From [`drivers::mpu9250`].
    #[error("{0}")]
    Mpu9250(mpu9250::Error<ErrorKind>),
    /// From [`drivers::pca9685`].
    #[error("{0}")]
    Pca9685(pca9685::Error<ErrorKind>),
    /// From [`drivers::ak8963`].
    #[error("{0}")]
    Ak8963(ak8963::Error<ErrorKind>),
}

impl DriverError {
    /// The bus error's kind, if it was the bus.
    pub fn bus_kind(&self) -> Option<ErrorKind> {
        match self {
            DriverError::Mpu9250(mpu9250::Error::I2c(k))
            | DriverError::Pca9685(pca9685::Error::I2c(k))
            | DriverError::Ak8963(ak8963::Error::I2c(k)) => Some(*k),
            _ => None,
        }
    }

    /// Whether nothing acknowledged (no chip at the address, or a loose wire).
    pub fn is_nack(&self) -> bool {
        matches!(self.bus_kind(), Some(ErrorKind::NoAcknowledge(_)))
    }

    fn hint(&self) -> &'static str {
        if self.is_nack() {
            " (nothing acknowledged: check the wiring and the address with `i2cdetect -y 1`)"
        } else {
            ""
        }
    }
}

fn mpu_error<E: embedded_hal::i2c::Error>(e: mpu9250::Error<E>) -> DriverError {
    use mpu9250::Error as M;
    DriverError::Mpu9250(match e {
        M::I2c(b) => M::I2c(b.kind()),
        M::UnknownDevice { who_am_i } => M::UnknownDevice { who_am_i },
        M::Config(c) => M::Config(c),
        M::Calibration(c) => M::Calibration(c),
        M::NotInitialised => M::NotInitialised,
    })
}

fn mag_error<E: embedded_hal::i2c::Error>(e: ak8963::Error<E>) -> DriverError {
    use ak8963::Error as A;
    DriverError::Ak8963(match e {
        A::I2c(b) => A::I2c(b.kind()),
        A::UnknownDevice { wia } => A::UnknownDevice { wia },
        A::Config(c) => A::Config(c),
        A::NotInitialised => A::NotInitialised,
        A::MagneticOverflow => A::MagneticOverflow,
    })
}

fn pca_error<E: embedded_hal::i2c::Error>(e: pca9685::Error<E>) -> DriverError {
    use pca9685::Error as P;
    DriverError::Pca9685(match e {
        P::I2c(b) => P::I2c(b.kind()),
        P::FrequencyOutOfRange { frequency_hz } => P::FrequencyOutOfRange { frequency_hz },
        P::InvalidChannel(c) => P::InvalidChannel(c),
        P::InvalidCount(c) => P::InvalidCount(c),
        P::NotInitialised => P::NotInitialised,
        P::PrescaleMismatch { chip, esc } => P::PrescaleMismatch { chip, esc },
        P::Esc(c) => P::Esc(c),
    })
}

/// Why the hardware could not be used; every variant names the chip and what was being done.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HardwareError {
    /// A `[hardware]` value.
    #[error(transparent)]
    Settings(#[from] SettingsError),
    /// The bus device did not open.
    #[error("cannot open the I²C bus {} for the {device}: {detail} (is I²C enabled: `raspi-config nonint do_i2c 0`; may this user open it?)", path.display())]
    OpenBus {
        /// The chip the handle was for.
        device: Device,
        /// The bus device.
        path: PathBuf,
        /// The system's error.
        detail: String,
    },
    /// A driver call failed.
    #[error("{device} at {address:#04x}: {operation} failed: {source}{}", source.hint())]
    Device {
        /// The chip.
        device: Device,
        /// Its address.
        address: u8,
        /// What was being done.
        operation: Operation,
        /// The driver's error.
        source: DriverError,
    },
    /// [`MAX_CONSECUTIVE_FAILURES`] failures in a row: the chip is gone.
    #[error("{device} at {address:#04x}: {count} consecutive {operation} failures, the last: {last}{}", last.hint())]
    Repeated {
        /// The chip.
        device: Device,
        /// Its address.
        address: u8,
        /// What kept failing.
        operation: Operation,
        /// How many in a row.
        count: u32,
        /// The last failure.
        last: DriverError,
    },
    /// A PWM command refused before the bus (not finite or outside [0, 100] %): nothing was
    /// written.
    #[error("PWM command refused, the ESCs not written: {0}")]
    Command(TopicError),
    /// A sample the topic refuses (cannot happen with the driver's finite conversion).
    #[error("IMU sample refused: {0}")]
    Sample(TopicError),
}

impl From<HardwareError> for TaskError {
    fn from(e: HardwareError) -> Self {
        TaskError::Invalid(e.to_string())
    }
}

// ---------------------------------------------------------------------------------------------
// The bridge: the two chips, no IPC
// ---------------------------------------------------------------------------------------------

/// The MPU9250 and the PCA9685 with the four ESCs, each on its own handle of the bus (on the Pi
/// both are `/dev/i2c-1`): the hardware side of `hw/imu` and `hw/motors`.
///
/// Dropping a bridge whose motors may run stops them (minimum pulse; all outputs low if that
/// fails), so no way out of the task leaves them spinning.
#[derive(Debug)]
pub struct Bridge<I: I2c, P: I2c> {
    imu: Mpu9250<I>,
    /// The AK8963 on its own handle of the IMU's bus; `None` without one, or once dropped.
    mag: Option<Ak8963<I>>,
    mag_failures: u32,
    mag_samples: u64,
    mag_read_errors: u64,
    mag_dropped: bool,
    pwm: Pca9685<P>,
    esc: Esc,
    imu_address: u8,
    pwm_address: u8,
    variant: mpu9250::Variant,
    last: EscCommand,
    running: bool,
}

impl<I: I2c, P: I2c> Bridge<I, P> {
    /// Brings the hardware up, in this order:
    ///
    /// 1. the PCA9685 ([`Pca9685::init_esc`]): prescale for the ESC frequency, then the minimum
    ///    pulse on the four motors — motors stopped, and the ESCs arm on it (they need it for a
    ///    moment, about 1–2 s for SimonK, before they take throttle);
    /// 2. the MPU9250 ([`Mpu9250::init`]): `WHO_AM_I` checked (0x71 / 0x73), reset, the
    ///    driver's default ranges, DLPF and 100 Hz, the settings' axis map and `gravity`
    ///    \[m/s²\] (the vehicle's `params.gravity`);
    /// 3. with `mag_bus` and `[hardware] magnetometer` (the default): the MPU's I²C bypass
    ///    ([`Mpu9250::enable_bypass`]), then the AK8963 ([`Ak8963::init`]: `WIA`, reset, the
    ///    factory sensitivity adjustment, 16 bit at 100 Hz) with the IMU's axis map and the
    ///    settings' iron calibration. A magnetometer that does not answer is an error naming
    ///    it (set `magnetometer = false` to fly without one).
    ///
    /// The motors come first so that they are held stopped whatever the IMU does. On an error
    /// nothing runs: a failed PCA9685 start leaves every output low (best effort), a failed
    /// MPU9250 start the motors at the minimum pulse.
    pub fn start<D: DelayNs>(
        imu_bus: I,
        mag_bus: Option<I>,
        pwm_bus: P,
        settings: &HardwareSettings,
        gravity: f64,
        delay: &mut D,
    ) -> Result<Self, HardwareError> {
        let c = settings.resolve()?;
        let mut pwm = Pca9685::new(pwm_bus, c.pwm_address).with_oscillator_hz(c.pwm_oscillator_hz);
        let last = match pwm.init_esc(delay, &c.esc) {
            Ok(cmd) => cmd,
            Err(e) => {
                let _ = pwm.all_off();
                return Err(HardwareError::Device {
                    device: Device::Pwm,
                    address: c.pwm_address,
                    operation: Operation::Init,
                    source: pca_error(e),
                });
            }
        };
        let mut imu = Mpu9250::new(imu_bus, c.imu_address, c.imu_config(gravity));
        let variant = imu.init(delay).map_err(|e| HardwareError::Device {
            device: Device::Imu,
            address: c.imu_address,
            operation: Operation::Init,
            source: mpu_error(e),
        })?;
        let mag = match (mag_bus, c.magnetometer) {
            (Some(bus), Some(config)) => {
                imu.enable_bypass().map_err(|e| HardwareError::Device {
                    device: Device::Imu,
                    address: c.imu_address,
                    operation: Operation::Init,
                    source: mpu_error(e),
                })?;
                let mut mag = Ak8963::new(bus, config);
                mag.init(delay).map_err(|e| HardwareError::Device {
                    device: Device::Magnetometer,
                    address: ak8963::ADDRESS,
                    operation: Operation::Init,
                    source: mag_error(e),
                })?;
                Some(mag)
            }
            _ => None,
        };
        Ok(Self {
            imu,
            mag,
            mag_failures: 0,
            mag_samples: 0,
            mag_read_errors: 0,
            mag_dropped: false,
            pwm,
            esc: c.esc,
            imu_address: c.imu_address,
            pwm_address: c.pwm_address,
            variant,
            last,
            running: false,
        })
    }

    /// Which chip answered `WHO_AM_I`.
    pub fn variant(&self) -> mpu9250::Variant {
        self.variant
    }

    /// The ESC map in use.
    pub fn esc(&self) -> &Esc {
        &self.esc
    }

    /// The last command written to the ESCs (pulses, counts).
    pub fn last_command(&self) -> &EscCommand {
        &self.last
    }

    /// Whether the motors may be running: the last write asked for throttle on some motor, or
    /// a write failed since the last successful motors off (the outputs are then unknown).
    pub fn motors_running(&self) -> bool {
        self.running
    }

    /// Reads one sample ([`Mpu9250::read`]: SI units, body frame, saturation flagged) stamped
    /// with `stamp` (take it just before the call: the time of the data), with the
    /// magnetometer's newest field when it has one ([`Bridge::read_mag`]).
    pub fn sample(&mut self, stamp: Stamp) -> Result<ImuSample, HardwareError> {
        let s = self.imu.read().map_err(|e| HardwareError::Device {
            device: Device::Imu,
            address: self.imu_address,
            operation: Operation::Read,
            source: mpu_error(e),
        })?;
        let mag = self.read_mag();
        imu_sample(stamp, &s, mag).map_err(HardwareError::Sample)
    }

    /// The magnetometer's new field \[µT, body frame\], or `None`: no magnetometer, no new data
    /// (`ST1.DRDY` clear), or a failed or overflowed read (counted). A magnetometer failing
    /// [`MAX_CONSECUTIVE_FAILURES`] times in a row is dropped: the IMU goes on without it (the
    /// heading then rests on the gyro), where a failing MPU9250 ends the task.
    pub fn read_mag(&mut self) -> Option<[f64; 3]> {
        let mag = self.mag.as_mut()?;
        match mag.read() {
            Ok(sample) => {
                self.mag_failures = 0;
                let field = sample.map(|s| s.field);
                self.mag_samples += u64::from(field.is_some());
                field
            }
            Err(_) => {
                self.mag_read_errors += 1;
                self.mag_failures += 1;
                if self.mag_failures >= MAX_CONSECUTIVE_FAILURES {
                    self.mag = None;
                    self.mag_dropped = true;
                }
                None
            }
        }
    }

    /// Whether a magnetometer is read (started, and not dropped after failing).
    pub fn has_magnetometer(&self) -> bool {
        self.mag.is_some()
    }

    /// Writes a `hw/motors` command to the four ESCs in one burst: validated first
    /// ([`PwmCommand::to_pwm`]: finite, each in [0, 100] %), and a refused command
    /// ([`HardwareError::Command`]) touches no register; each motor is then clamped to
    /// [0, 100] % once more before the driver maps it to its pulse.
    pub fn write(&mut self, command: &PwmCommand) -> Result<EscCommand, HardwareError> {
        let pwm = command.to_pwm().map_err(HardwareError::Command)?;
        let throttle = [pwm[0], pwm[1], pwm[2], pwm[3]].map(|v| {
            if v.is_finite() {
                v.clamp(0.0, 100.0)
            } else {
                0.0
            }
        });
        match self.pwm.write_esc(&self.esc, &throttle) {
            Ok(cmd) => {
                self.last = cmd;
                self.running = throttle.iter().any(|&t| t > 0.0);
                Ok(cmd)
            }
            Err(e) => {
                // The burst may have been cut short: assume the worst.
                self.running = self.running || throttle.iter().any(|&t| t > 0.0);
                Err(self.pwm_error(Operation::WriteEsc, pca_error(e)))
            }
        }
    }

    /// Stops the four motors: the minimum pulse ([`Pca9685::esc_motors_off`]), the ESCs stay
    /// armed. Should that write fail, every output is held low instead
    /// ([`Pca9685::all_off`], one short write to other registers: the ESCs see the signal
    /// vanish and stop), and the first failure is returned.
    pub fn motors_off(&mut self) -> Result<EscCommand, HardwareError> {
        match self.pwm.esc_motors_off(&self.esc) {
            Ok(cmd) => {
                self.last = cmd;
                self.running = false;
                Ok(cmd)
            }
            Err(e) => {
                if self.pwm.all_off().is_ok() {
                    self.running = false;
                }
                Err(self.pwm_error(Operation::MotorsOff, pca_error(e)))
            }
        }
    }

    /// Holds every PCA9685 output low ([`Pca9685::all_off`]): no pulses, the ESCs disarm. A
    /// later [`write`](Self::write) or [`motors_off`](Self::motors_off) gives the pulses back.
    pub fn outputs_off(&mut self) -> Result<(), HardwareError> {
        self.pwm
            .all_off()
            .map_err(|e| self.pwm_error(Operation::OutputsOff, pca_error(e)))?;
        self.running = false;
        Ok(())
    }

    fn pwm_error(&self, operation: Operation, source: DriverError) -> HardwareError {
        HardwareError::Device {
            device: Device::Pwm,
            address: self.pwm_address,
            operation,
            source,
        }
    }
}

impl<I: I2c, P: I2c> Drop for Bridge<I, P> {
    fn drop(&mut self) {
        if self.running {
            let _ = self.motors_off();
        }
    }
}

/// The driver's sample as the `hw/imu` message: gyro \[rad/s\] and specific force \[m/s²\] in
/// the body frame, each saturated axis as its [`imu_saturation`] bit, the magnetometer's field
/// \[µT\] when there is one (`mag_fresh` 1); validated.
pub fn imu_sample(
    stamp: Stamp,
    s: &mpu9250::Sample,
    mag: Option<[f64; 3]>,
) -> Result<ImuSample, TopicError> {
    use imu_saturation::{ACCEL_X, ACCEL_Y, ACCEL_Z, GYRO_X, GYRO_Y, GYRO_Z};
    let mut saturation = 0;
    for (flag, bit) in s
        .accel_saturated
        .iter()
        .chain(&s.gyro_saturated)
        .zip([ACCEL_X, ACCEL_Y, ACCEL_Z, GYRO_X, GYRO_Y, GYRO_Z])
    {
        if *flag {
            saturation |= bit;
        }
    }
    let m = ImuSample {
        stamp,
        gyro: s.gyro,
        accel: s.accel,
        mag: mag.unwrap_or([0.0; 3]),
        saturation,
        mag_fresh: u8::from(mag.is_some()),
        reserved: [0; 6],
    };
    crate::topics::Topic::validate(&m)?;
    Ok(m)
}

// ---------------------------------------------------------------------------------------------
// The loop
// ---------------------------------------------------------------------------------------------

/// The task's two topics: `hw/imu` out, `hw/motors` in (the simulator's in SIL).
#[derive(Debug)]
pub struct Ports {
    /// `hw/imu`: the samples, to the sensor task.
    pub imu: TopicPublisher<ImuSample>,
    /// `hw/motors`: the sensor task's commands.
    pub motors: TopicSubscriber<PwmCommand>,
}

impl Ports {
    /// Opens both on `node`.
    pub fn open(node: &TaskNode) -> Result<Self, IpcError> {
        Ok(Self {
            imu: node.publisher_on::<ImuSample>(service::HW_IMU)?,
            motors: node.subscriber_on::<PwmCommand>(service::HW_MOTORS)?,
        })
    }
}

/// The motors' watchdog: expired when the newest command is older than the timeout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Watchdog {
    timeout_ns: u64,
    last_ns: u64,
}

impl Watchdog {
    fn new(timeout_ns: u64, now_ns: u64) -> Self {
        Self {
            timeout_ns,
            last_ns: now_ns,
        }
    }

    fn command(&mut self, at_ns: u64) {
        self.last_ns = self.last_ns.max(at_ns);
    }

    fn expired(&self, now_ns: u64) -> bool {
        now_ns.saturating_sub(self.last_ns) > self.timeout_ns
    }
}

/// Consecutive failures of one operation.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Streak {
    count: u32,
    last: Option<DriverError>,
}

impl Streak {
    fn ok(&mut self) {
        self.count = 0;
    }

    /// Counts a failure; the [`HardwareError::Repeated`] once the limit is reached.
    fn fail(
        &mut self,
        e: &HardwareError,
        device: Device,
        address: u8,
        operation: Operation,
    ) -> Option<HardwareError> {
        self.count = self.count.saturating_add(1);
        if let HardwareError::Device { source, .. } = e {
            self.last = Some(*source);
        }
        match self.last {
            Some(last) if self.count >= MAX_CONSECUTIVE_FAILURES => Some(HardwareError::Repeated {
                device,
                address,
                operation,
                count: self.count,
                last,
            }),
            _ => None,
        }
    }
}

/// The report's counters while the loop runs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Counters {
    imu_samples: u64,
    imu_read_errors: u64,
    esc_writes: u64,
    esc_write_errors: u64,
    command_timeouts: u64,
    commands_refused: u64,
}

impl Counters {
    fn add_to(&self, report: &mut TaskReport) {
        report.count(counter::IMU_SAMPLES, self.imu_samples);
        report.count(counter::IMU_READ_ERRORS, self.imu_read_errors);
        report.count(counter::ESC_WRITES, self.esc_writes);
        report.count(counter::ESC_WRITE_ERRORS, self.esc_write_errors);
        report.count(counter::COMMAND_TIMEOUTS, self.command_timeouts);
        report.count(counter::COMMANDS_REFUSED, self.commands_refused);
    }
}

/// The hardware loop on `bridge` and `ports` until `finished()`: a [`PeriodicLoop`] of
/// [`PERIOD`] whose deadlines are `start_ns + k·T` (give it the sensor grid minus [`LEAD_NS`]).
///
/// * Each tick reads one sample and publishes it on `hw/imu`; a failed read is counted
///   ([`counter::IMU_READ_ERRORS`]) and its sequence number skipped, and
///   [`MAX_CONSECUTIVE_FAILURES`] in a row end the loop with [`HardwareError::Repeated`].
/// * Between ticks every `hw/motors` command is written to the ESCs as it arrives; failed
///   writes are counted and [`MAX_CONSECUTIVE_FAILURES`] in a row end the loop.
/// * While the motors run, no command for `command_timeout_ns` stops them
///   ([`counter::COMMAND_TIMEOUTS`]); the next command drives them again.
///
/// Returns with the motors stopped ([`Bridge::motors_off`]) on every path; the counters and the
/// loop's timing go into `report` on every path too. A failed final motors off is the error
/// when the loop itself ended well.
pub fn serve<I: I2c, P: I2c>(
    bridge: &mut Bridge<I, P>,
    ports: &mut Ports,
    start_ns: u64,
    command_timeout_ns: u64,
    mut finished: impl FnMut() -> bool,
    report: &mut TaskReport,
) -> Result<(), TaskError> {
    let mut lp = PeriodicLoop::starting_at(PERIOD, start_ns)
        .map_err(|e| TaskError::Invalid(e.to_string()))?;
    let mut counters = Counters::default();
    let result = serve_loop(
        bridge,
        ports,
        &mut lp,
        command_timeout_ns,
        &mut finished,
        &mut counters,
    );
    let off = bridge.motors_off();
    if off.is_err() {
        counters.esc_write_errors += 1;
    }
    counters.add_to(report);
    report.count(counter::MAG_SAMPLES, bridge.mag_samples);
    report.count(counter::MAG_READ_ERRORS, bridge.mag_read_errors);
    report.count(counter::MAG_DROPPED, u64::from(bridge.mag_dropped));
    report.main_loop = lp.stats().into();
    result?;
    off?;
    Ok(())
}

fn serve_loop<I: I2c, P: I2c>(
    bridge: &mut Bridge<I, P>,
    ports: &mut Ports,
    lp: &mut PeriodicLoop,
    command_timeout_ns: u64,
    finished: &mut impl FnMut() -> bool,
    c: &mut Counters,
) -> Result<(), TaskError> {
    let mut watchdog = Watchdog::new(command_timeout_ns, now_ns());
    let mut reads = Streak::default();
    let mut writes = Streak::default();
    let (imu_address, pwm_address) = (bridge.imu_address, bridge.pwm_address);
    let mut seq = 0u64;
    while !finished() {
        // `threadPWMControl()` (Table 3.14): each command goes to the ESCs the moment it
        // arrives, not at the next tick.
        let mut failure: Option<TaskError> = None;
        lp.wait_using(|deadline| {
            let served = ports.motors.serve_until(deadline, |command, received_ns| {
                watchdog.command(received_ns);
                match bridge.write(&command) {
                    Ok(_) => {
                        c.esc_writes += 1;
                        writes.ok();
                    }
                    Err(HardwareError::Command(_)) => c.commands_refused += 1,
                    Err(e) => {
                        c.esc_write_errors += 1;
                        if let Some(e) =
                            writes.fail(&e, Device::Pwm, pwm_address, Operation::WriteEsc)
                        {
                            failure.get_or_insert(e.into());
                        }
                    }
                }
            });
            if let Err(e) = served {
                failure.get_or_insert(e.into());
            }
        });
        if let Some(e) = failure {
            return Err(e);
        }

        // 1. The IMU first: the sensor's tick comes LEAD_NS after this one.
        let stamp = Stamp::new(now_ns(), seq);
        seq += 1;
        match bridge.sample(stamp) {
            Ok(m) => {
                ports.imu.send(&m)?;
                c.imu_samples += 1;
                reads.ok();
            }
            Err(e) => {
                c.imu_read_errors += 1;
                if let Some(e) = reads.fail(&e, Device::Imu, imu_address, Operation::Read) {
                    return Err(e.into());
                }
            }
        }

        // 2. The last line of defence: the sensor task has gone quiet with the motors running.
        if bridge.motors_running() && watchdog.expired(now_ns()) {
            c.command_timeouts += 1;
            match bridge.motors_off() {
                Ok(_) => writes.ok(),
                Err(e) => {
                    c.esc_write_errors += 1;
                    if let Some(e) = writes.fail(&e, Device::Pwm, pwm_address, Operation::MotorsOff)
                    {
                        return Err(e.into());
                    }
                }
            }
        }
    }
    Ok(())
}

/// Opens `path` (e.g. `/dev/i2c-1`) for `device`'s handle.
pub fn open_bus(path: &Path, device: Device) -> Result<linux_embedded_hal::I2cdev, HardwareError> {
    linux_embedded_hal::I2cdev::new(path).map_err(|e| HardwareError::OpenBus {
        device,
        path: path.to_path_buf(),
        detail: e.to_string(),
    })
}

/// Runs the hardware task of `vehicle` until the flight ends: asks for SCHED_FIFO at
/// [`priority::PWM`] (Table 3.14) when the plan says so, creates the node `v{vehicle}/hardware`
/// and its [`Ports`], opens `settings.i2c_bus` once per chip (the magnetometer's only with
/// `magnetometer = true`), starts the
/// [`Bridge`] (the ESCs arm while the task waits for the flight epoch), and runs [`serve`] on the
/// sensor task's grid minus [`LEAD_NS`]. g comes from the vehicle's parameters in the plan's
/// scenario. Returns with the motors stopped, whatever happened.
pub fn run(
    plan: &Plan,
    vehicle: usize,
    settings: &HardwareSettings,
) -> Result<TaskReport, TaskError> {
    let config = settings.resolve().map_err(HardwareError::from)?;
    let scenario = plan.scenario()?;
    let gravity = scenario
        .vehicles
        .get(vehicle)
        .ok_or_else(|| TaskError::Invalid(format!("no vehicle {vehicle} in the scenario")))?
        .params
        .gravity;
    let vehicle_id = u8::try_from(vehicle)
        .map_err(|_| TaskError::Invalid(format!("vehicle {vehicle}: at most 255 vehicles")))?;
    let (realtime, realtime_granted) = if plan.realtime {
        let r = crate::rt::try_realtime(priority::PWM);
        (r.to_string(), r.fully_granted())
    } else {
        ("not requested".to_owned(), false)
    };
    let node = TaskNode::new(&node_name(vehicle), &plan.namespace, vehicle_id)?;
    let mut ports = Ports::open(&node)?;
    let imu_bus = open_bus(&settings.i2c_bus, Device::Imu)?;
    let mag_bus = if settings.magnetometer {
        Some(open_bus(&settings.i2c_bus, Device::Magnetometer)?)
    } else {
        None
    };
    let pwm_bus = open_bus(&settings.i2c_bus, Device::Pwm)?;
    let mut bridge = Bridge::start(
        imu_bus,
        mag_bus,
        pwm_bus,
        settings,
        gravity,
        &mut linux_embedded_hal::Delay,
    )?;
    let mut report = TaskReport {
        task: TASK_NAME.to_owned(),
        vehicle,
        pid: std::process::id(),
        realtime,
        realtime_granted,
        ..TaskReport::default()
    };
    super::wait_for_epoch(plan);
    let period_ns = u64::try_from(PERIOD.as_nanos()).unwrap_or(10_000_000);
    let start = super::aligned_start(plan, period_ns).saturating_sub(LEAD_NS);
    serve(
        &mut bridge,
        &mut ports,
        start,
        config.command_timeout_ns,
        || plan.finished(),
        &mut report,
    )?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::RefCell;
    use std::collections::HashMap;
    use std::rc::Rc;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, mpsc};
    use std::time::Duration;

    use embedded_hal::i2c::{ErrorType, NoAcknowledgeSource, Operation as I2cOp};

    const IMU: u8 = 0x68;
    const PWM: u8 = 0x40;
    const MAG: u8 = ak8963::ADDRESS;

    /// Both chips as register files on one bus: a write's first byte sets the register
    /// pointer, further bytes are stored with auto-increment; reads continue from the pointer.
    #[derive(Debug, Default)]
    struct Chips {
        registers: HashMap<u8, [u8; 256]>,
        pointer: HashMap<u8, u8>,
        /// (address, operations) of every transaction, in order.
        log: Vec<u8>,
        /// Addresses that do not acknowledge.
        failing: Vec<u8>,
    }

    #[derive(Debug, Clone)]
    struct FakeBus(Rc<RefCell<Chips>>);

    impl FakeBus {
        /// The MPU9250 (WHO_AM_I 0x71) at 0x68 with its AK8963 at 0x0C (WIA 0x48, unit
        /// sensitivity adjustment, a 16-bit sample ready), and the PCA9685 at 0x40.
        fn new() -> Self {
            let mut chips = Chips::default();
            let mut mpu = [0u8; 256];
            mpu[usize::from(mpu9250::reg::WHO_AM_I)] = 0x71;
            chips.registers.insert(IMU, mpu);
            let mut ak = [0u8; 256];
            ak[usize::from(ak8963::reg::WIA)] = ak8963::DEVICE_ID;
            for r in [ak8963::reg::ASAX, ak8963::reg::ASAY, ak8963::reg::ASAZ] {
                ak[usize::from(r)] = 128;
            }
            ak[usize::from(ak8963::reg::ST1)] = ak8963::ST1_DRDY;
            ak[usize::from(ak8963::reg::ST2)] = ak8963::ST2_BITM;
            chips.registers.insert(MAG, ak);
            chips.registers.insert(PWM, [0u8; 256]);
            Self(Rc::new(RefCell::new(chips)))
        }

        /// The AK8963's raw field words (little endian, its own axes).
        fn set_mag(&self, raw: [i16; 3]) {
            for (i, v) in raw.iter().enumerate() {
                let [l, h] = v.to_le_bytes();
                let r = ak8963::reg::HXL + 2 * i as u8;
                self.set_register(MAG, r, l);
                self.set_register(MAG, r + 1, h);
            }
        }

        fn register(&self, address: u8, register: u8) -> u8 {
            self.0.borrow().registers[&address][usize::from(register)]
        }

        fn set_register(&self, address: u8, register: u8, value: u8) {
            if let Some(r) = self.0.borrow_mut().registers.get_mut(&address) {
                r[usize::from(register)] = value;
            }
        }

        /// A big-endian data word of the MPU9250 (`ACCEL_XOUT_H + 2 i`).
        fn set_word(&self, register: u8, value: i16) {
            let [h, l] = value.to_be_bytes();
            self.set_register(IMU, register, h);
            self.set_register(IMU, register + 1, l);
        }

        fn set_failing(&self, address: u8, failing: bool) {
            let mut c = self.0.borrow_mut();
            c.failing.retain(|&a| a != address);
            if failing {
                c.failing.push(address);
            }
        }

        fn transactions(&self) -> usize {
            self.0.borrow().log.len()
        }

        fn log(&self) -> Vec<u8> {
            self.0.borrow().log.clone()
        }

        /// The `OFF` count of PCA9685 channel `n`.
        fn off_count(&self, channel: u8) -> u16 {
            let base = pca9685::reg::LED0_ON_L + 4 * channel;
            u16::from_le_bytes([self.register(PWM, base + 2), self.register(PWM, base + 3)])
        }

        fn motor_counts(&self) -> [u16; 4] {
            [0, 1, 2, 3].map(|n| self.off_count(n))
        }
    }

    impl ErrorType for FakeBus {
        type Error = ErrorKind;
    }

    impl I2c for FakeBus {
        fn transaction(
            &mut self,
            address: u8,
            operations: &mut [I2cOp<'_>],
        ) -> Result<(), ErrorKind> {
            let mut c = self.0.borrow_mut();
            c.log.push(address);
            if c.failing.contains(&address) || !c.registers.contains_key(&address) {
                return Err(ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address));
            }
            let mut pointer = c.pointer.get(&address).copied().unwrap_or(0);
            let regs = c.registers.get_mut(&address).ok_or(ErrorKind::Other)?;
            for op in operations.iter_mut() {
                match op {
                    I2cOp::Write(bytes) => {
                        if let Some((first, rest)) = bytes.split_first() {
                            pointer = *first;
                            for b in rest {
                                regs[usize::from(pointer)] = *b;
                                pointer = pointer.wrapping_add(1);
                            }
                        }
                    }
                    I2cOp::Read(buf) => {
                        for b in buf.iter_mut() {
                            *b = regs[usize::from(pointer)];
                            pointer = pointer.wrapping_add(1);
                        }
                    }
                }
            }
            c.pointer.insert(address, pointer);
            Ok(())
        }
    }

    struct NoDelay;
    impl DelayNs for NoDelay {
        fn delay_ns(&mut self, _ns: u32) {}
    }

    /// The bridge started on `bus` for all three chips.
    fn start_on(
        bus: &FakeBus,
        settings: &HardwareSettings,
    ) -> Result<Bridge<FakeBus, FakeBus>, HardwareError> {
        Bridge::start(
            bus.clone(),
            Some(bus.clone()),
            bus.clone(),
            settings,
            9.81,
            &mut NoDelay,
        )
    }

    fn started(settings: &HardwareSettings) -> (FakeBus, Bridge<FakeBus, FakeBus>) {
        let bus = FakeBus::new();
        let bridge = start_on(&bus, settings).expect("bridge starts");
        (bus, bridge)
    }

    fn command(pwm: [f64; 4]) -> PwmCommand {
        PwmCommand {
            stamp: Stamp::new(1, 0),
            pwm,
            ..PwmCommand::default()
        }
    }

    fn settings_with(f: impl FnOnce(&mut HardwareSettings)) -> HardwareSettings {
        let mut s = HardwareSettings::default();
        f(&mut s);
        s
    }

    fn axes(a: [&str; 3]) -> [String; 3] {
        a.map(str::to_owned)
    }

    // --- settings -----------------------------------------------------------------------------

    #[test]
    fn defaults_are_the_thesis_hardware_and_validate() {
        let s = HardwareSettings::default();
        assert_eq!(s.i2c_bus, PathBuf::from("/dev/i2c-1"));
        assert_eq!((s.imu_address, s.pwm_address), (0x68, 0x40));
        assert_eq!(s.esc_frequency_hz, 400);
        assert_eq!((s.esc_min_pulse_us, s.esc_max_pulse_us), (1000.0, 2000.0));
        assert_eq!(s.esc_first_channel, 0);
        assert_eq!(s.imu_axes, axes(["+x", "+y", "+z"]));
        assert_eq!(s.command_timeout_s, 0.1);
        let c = s.resolve().expect("defaults validate");
        assert_eq!(c.imu_axes, AxisMap::IDENTITY);
        assert_eq!(c.esc.prescale(), 14);
        assert_eq!(c.command_timeout_ns, 100_000_000);
        assert!(s.validate().is_ok());
    }

    #[test]
    fn bad_values_are_refused_naming_the_field() {
        let field = |s: HardwareSettings| s.validate().expect_err("refused").field;
        for range in [3.0, 0.0, f64::NAN, 32.0] {
            assert_eq!(
                field(settings_with(|s| s.accel_range_g = range)),
                "accel_range_g",
                "±{range} g"
            );
        }
        assert_eq!(
            settings_with(|s| s.accel_range_g = 16.0)
                .resolve()
                .map(|c| c.imu_config(9.81).accel_range),
            Ok(mpu9250::AccelRange::G16)
        );
        assert_eq!(
            field(settings_with(|s| s.imu_axes = axes(["+x", "+w", "+z"]))),
            "imu_axes"
        );
        assert_eq!(
            field(settings_with(|s| s.imu_axes = axes(["+x", "+x", "+z"]))),
            "imu_axes",
            "a sensor axis twice"
        );
        assert_eq!(
            field(settings_with(|s| s.imu_axes = axes(["+x", "+y", "-z"]))),
            "imu_axes",
            "a reflection is no mounting"
        );
        assert_eq!(
            field(settings_with(|s| s.imu_address = 0x80)),
            "imu_address"
        );
        assert_eq!(
            field(settings_with(|s| s.imu_address = 0x40)),
            "imu_address"
        );
        assert_eq!(
            field(settings_with(|s| s.pwm_address = 0x80)),
            "pwm_address"
        );
        assert_eq!(
            field(settings_with(|s| s.pwm_address = 0x70)),
            "pwm_address"
        );
        assert_eq!(
            field(settings_with(|s| s.esc_min_pulse_us = 2000.0)),
            "esc_min_pulse_us",
            "min = max"
        );
        assert_eq!(
            field(settings_with(|s| s.esc_min_pulse_us = 2100.0)),
            "esc_min_pulse_us",
            "min > max"
        );
        assert_eq!(
            field(settings_with(|s| s.esc_max_pulse_us = f64::NAN)),
            "esc_max_pulse_us"
        );
        assert_eq!(
            field(settings_with(|s| s.esc_max_pulse_us = 2600.0)),
            "esc_max_pulse_us",
            "longer than the 2.46 ms period at 400 Hz"
        );
        assert_eq!(
            field(settings_with(|s| s.esc_frequency_hz = 5000)),
            "esc_frequency_hz"
        );
        assert_eq!(
            field(settings_with(|s| s.esc_first_channel = 13)),
            "esc_first_channel"
        );
        assert_eq!(
            field(settings_with(|s| s.pwm_oscillator_hz = 50_000_000)),
            "pwm_oscillator_hz"
        );
        assert_eq!(
            field(settings_with(|s| s.command_timeout_s = 0.0)),
            "command_timeout_s"
        );
        assert_eq!(
            field(settings_with(|s| s.command_timeout_s = f64::NAN)),
            "command_timeout_s"
        );
        assert_eq!(
            field(settings_with(|s| s.i2c_bus = PathBuf::new())),
            "i2c_bus"
        );
        let e = settings_with(|s| s.imu_axes = axes(["+x", "+w", "+z"]))
            .validate()
            .expect_err("refused");
        assert!(e.to_string().contains("[hardware] imu_axes"), "{e}");
        assert!(e.to_string().contains("`+w`"), "{e}");
    }

    #[test]
    fn axis_strings() {
        assert_eq!(parse_axis("+x"), Some(SignedAxis::PosX));
        assert_eq!(parse_axis("-y"), Some(SignedAxis::NegY));
        assert_eq!(parse_axis("z"), Some(SignedAxis::PosZ));
        assert_eq!(parse_axis(" -Z "), Some(SignedAxis::NegZ));
        for bad in ["", "+", "x+", "++x", "+xy", "w", "-"] {
            assert_eq!(parse_axis(bad), None, "`{bad}`");
        }
        let c = settings_with(|s| s.imu_axes = axes(["-y", "+x", "+z"]))
            .resolve()
            .expect("a 90° yaw mounting");
        assert_eq!(
            c.imu_axes.axes(),
            [SignedAxis::NegY, SignedAxis::PosX, SignedAxis::PosZ]
        );
    }

    #[test]
    fn hardware_table_from_toml() {
        #[derive(Deserialize)]
        struct VehicleConfig {
            hardware: Option<HardwareSettings>,
        }
        let text = "[hardware]\nimu_address = 0x69\nimu_axes = [\"-y\", \"+x\", \"+z\"]\n";
        let v: VehicleConfig = toml::from_str(text).expect("parses");
        let h = v.hardware.expect("table present");
        assert_eq!(h.imu_address, 0x69);
        assert_eq!(h.imu_axes, axes(["-y", "+x", "+z"]));
        assert_eq!(h.pwm_address, 0x40, "the rest defaults");
        assert!(h.validate().is_ok());
        let unknown = toml::from_str::<VehicleConfig>("[hardware]\nimu_adress = 0x69\n");
        assert!(unknown.is_err(), "unknown keys are refused");
        let none: VehicleConfig = toml::from_str("").expect("parses");
        assert!(none.hardware.is_none());
        // The plan carries it as JSON.
        let json = serde_json::to_string(&HardwareSettings::default()).expect("json");
        let back: HardwareSettings = serde_json::from_str(&json).expect("back");
        assert_eq!(back, HardwareSettings::default());
    }

    // --- the bridge ---------------------------------------------------------------------------

    #[test]
    fn start_arms_the_escs_first_then_probes_the_imu() {
        let (bus, bridge) = started(&HardwareSettings::default());
        assert_eq!(bridge.variant(), mpu9250::Variant::Mpu9250);
        assert_eq!(
            bus.register(PWM, pca9685::reg::PRE_SCALE),
            14,
            "400 Hz with the 25 MHz oscillator"
        );
        assert_eq!(pca9685::prescale_for(25_000_000, 400), Some(14));
        // 1000 µs at 0.6 µs per count.
        assert_eq!(bus.motor_counts(), [1667; 4]);
        assert_eq!(bridge.esc().counts(1000.0), 1667);
        assert!(!bridge.motors_running());
        // The PCA9685 is brought up before the MPU9250 is touched.
        let log = bus.log();
        let first_imu = log.iter().position(|&a| a == IMU).expect("IMU used");
        let last_pwm = log.iter().rposition(|&a| a == PWM).expect("PWM used");
        assert!(last_pwm < first_imu, "{log:?}");
        assert_eq!(
            bus.register(IMU, mpu9250::reg::PWR_MGMT_1),
            mpu9250::PWR_MGMT_1_CLKSEL_AUTO
        );
    }

    #[test]
    fn start_names_the_chip_that_fails() {
        let bus = FakeBus::new();
        bus.set_register(IMU, mpu9250::reg::WHO_AM_I, 0x12);
        let e = start_on(&bus, &HardwareSettings::default()).expect_err("not an MPU9250");
        assert!(
            matches!(
                e,
                HardwareError::Device {
                    device: Device::Imu,
                    address: IMU,
                    operation: Operation::Init,
                    source: DriverError::Mpu9250(mpu9250::Error::UnknownDevice { who_am_i: 0x12 }),
                }
            ),
            "{e:?}"
        );
        assert_eq!(bus.motor_counts(), [1667; 4], "motors held stopped");

        let bus = FakeBus::new();
        bus.set_failing(PWM, true);
        let e = start_on(&bus, &HardwareSettings::default()).expect_err("no hat");
        assert!(
            matches!(
                e,
                HardwareError::Device {
                    device: Device::Pwm,
                    operation: Operation::Init,
                    ..
                }
            ),
            "{e:?}"
        );
        let text = e.to_string();
        assert!(text.contains("PCA9685 PWM hat at 0x40"), "{text}");
        assert!(text.contains("i2cdetect"), "{text}");
        assert!(!bus.log().contains(&IMU), "the IMU is not touched");

        let e = Bridge::start(
            FakeBus::new(),
            None,
            FakeBus::new(),
            &settings_with(|s| s.pwm_address = 0x90),
            9.81,
            &mut NoDelay,
        )
        .expect_err("settings");
        assert!(matches!(
            e,
            HardwareError::Settings(SettingsError {
                field: "pwm_address",
                ..
            })
        ));
    }

    #[test]
    fn the_magnetometer_starts_through_the_bypass_and_comes_with_each_sample() {
        let (bus, mut bridge) = started(&HardwareSettings::default());
        assert!(bridge.has_magnetometer());
        assert_eq!(
            bus.register(IMU, mpu9250::reg::INT_PIN_CFG),
            mpu9250::INT_PIN_CFG_BYPASS_EN
        );
        assert_eq!(
            bus.register(MAG, ak8963::reg::CNTL1),
            ak8963::CNTL1_BIT_16 | ak8963::Rate::Hz100.mode()
        );
        // 0.15 µT/LSB; the AK8963's (x, y, z) is the MPU's (y, x, −z).
        bus.set_mag([1000, -2000, 400]);
        let m = bridge.sample(Stamp::new(5, 0)).unwrap();
        assert_eq!(m.mag_fresh, 1);
        for (got, want) in m.mag.iter().zip([-300.0, 150.0, -60.0]) {
            assert!((got - want).abs() < 1e-9, "{:?}", m.mag);
        }
        assert_eq!(m.to_sim().unwrap().mag.map(|v| v.x), Some(m.mag[0]));
        // No new data: the IMU sample goes without.
        bus.set_register(MAG, ak8963::reg::ST1, 0);
        assert_eq!(bridge.sample(Stamp::new(6, 1)).unwrap().mag_fresh, 0);
        // A magnetometer that stops answering is dropped after MAX_CONSECUTIVE_FAILURES; the IMU
        // samples go on.
        bus.set_register(MAG, ak8963::reg::ST1, ak8963::ST1_DRDY);
        bus.set_failing(MAG, true);
        for k in 0..MAX_CONSECUTIVE_FAILURES {
            assert!(bridge.has_magnetometer(), "after {k} failures");
            let m = bridge.sample(Stamp::new(7, u64::from(k))).unwrap();
            assert_eq!(m.mag_fresh, 0);
        }
        assert!(!bridge.has_magnetometer());
        assert_eq!(
            (
                bridge.mag_samples,
                bridge.mag_read_errors,
                bridge.mag_dropped
            ),
            (1, u64::from(MAX_CONSECUTIVE_FAILURES), true)
        );
        let before = bus.transactions();
        bridge.sample(Stamp::new(8, 0)).unwrap();
        assert!(
            !bus.log()[before..].contains(&MAG),
            "a dropped magnetometer is not read"
        );
    }

    #[test]
    fn without_the_magnetometer_nothing_talks_to_it_and_a_missing_one_is_named() {
        let (bus, mut bridge) = started(&settings_with(|s| s.magnetometer = false));
        assert!(!bridge.has_magnetometer());
        assert_eq!(bridge.sample(Stamp::new(5, 0)).unwrap().mag_fresh, 0);
        assert!(!bus.log().contains(&MAG));
        assert_eq!(bus.register(IMU, mpu9250::reg::INT_PIN_CFG), 0);

        // Asked for but absent (an MPU-6500 sold as an MPU9250): the error names it.
        let bus = FakeBus::new();
        bus.set_failing(MAG, true);
        let e = start_on(&bus, &HardwareSettings::default()).expect_err("no AK8963");
        assert!(
            matches!(
                e,
                HardwareError::Device {
                    device: Device::Magnetometer,
                    address: MAG,
                    operation: Operation::Init,
                    ..
                }
            ),
            "{e:?}"
        );
        assert!(e.to_string().contains("AK8963 magnetometer at 0x0c"), "{e}");
        assert_eq!(bus.motor_counts(), [1667; 4], "motors held stopped");

        let e = settings_with(|s| s.mag_soft_iron = [1.0, 0.0, 1.0])
            .validate()
            .unwrap_err();
        assert_eq!(e.field, "mag_soft_iron");
        let e = settings_with(|s| s.mag_hard_iron = [f64::NAN, 0.0, 0.0])
            .validate()
            .unwrap_err();
        assert_eq!(e.field, "mag_hard_iron");
        // Off, the iron values are not looked at.
        assert!(
            settings_with(|s| {
                s.magnetometer = false;
                s.mag_soft_iron = [0.0; 3];
            })
            .validate()
            .is_ok()
        );
    }

    /// +1 g on sensor z and +250 °/s on sensor x at the default ranges (±8 g: 4096 LSB/g;
    /// ±500 °/s: 65.5 LSB/(°/s)).
    fn level_rolling(bus: &FakeBus) {
        let a = mpu9250::reg::ACCEL_XOUT_H;
        bus.set_word(a, 0);
        bus.set_word(a + 2, 0);
        bus.set_word(a + 4, 4096);
        bus.set_word(a + 6, 0);
        bus.set_word(a + 8, (250.0_f64 * 65.5) as i16);
        bus.set_word(a + 10, 0);
        bus.set_word(a + 12, 0);
    }

    #[test]
    fn samples_come_in_si_units_in_the_body_frame() {
        let (bus, mut bridge) = started(&HardwareSettings::default());
        // The default range, ±8 g, is what the MPU9250 was set to.
        assert_eq!(
            HardwareSettings::default()
                .resolve()
                .map(|c| c.imu_config(9.81).accel_range),
            Ok(mpu9250::AccelRange::G8)
        );
        level_rolling(&bus);
        let m = bridge.sample(Stamp::new(42, 7)).expect("sample");
        assert_eq!(m.stamp, Stamp::new(42, 7));
        let rate = 250.0_f64.to_radians();
        assert!((rate - 4.363).abs() < 1e-3);
        for (got, want) in m.accel.iter().zip([0.0, 0.0, 9.81]) {
            assert!((got - want).abs() < 1e-9, "accel {:?}", m.accel);
        }
        for (got, want) in m.gyro.iter().zip([rate, 0.0, 0.0]) {
            assert!((got - want).abs() < 1e-9, "gyro {:?}", m.gyro);
        }
        assert_eq!(m.saturation, 0);

        // Mounted turned 90° about z: body x reads −sensor y, body y reads +sensor x.
        let (bus, mut bridge) = started(&settings_with(|s| s.imu_axes = axes(["-y", "+x", "+z"])));
        level_rolling(&bus);
        bus.set_word(mpu9250::reg::ACCEL_XOUT_H + 2, 2048); // +0.5 g on sensor y
        let m = bridge.sample(Stamp::new(1, 0)).expect("sample");
        for (got, want) in m.accel.iter().zip([-9.81 / 2.0, 0.0, 9.81]) {
            assert!((got - want).abs() < 1e-9, "accel {:?}", m.accel);
        }
        for (got, want) in m.gyro.iter().zip([0.0, rate, 0.0]) {
            assert!((got - want).abs() < 1e-9, "gyro {:?}", m.gyro);
        }
    }

    #[test]
    fn a_full_scale_register_sets_its_saturation_bit() {
        let (bus, mut bridge) = started(&HardwareSettings::default());
        level_rolling(&bus);
        bus.set_word(mpu9250::reg::ACCEL_XOUT_H + 4, i16::MAX);
        let m = bridge.sample(Stamp::new(1, 0)).expect("sample");
        assert_eq!(m.saturation, imu_saturation::ACCEL_Z);
        bus.set_word(mpu9250::reg::ACCEL_XOUT_H + 4, 4096);
        bus.set_word(mpu9250::reg::ACCEL_XOUT_H, i16::MIN);
        bus.set_word(mpu9250::reg::ACCEL_XOUT_H + 10, i16::MAX); // gyro y
        let m = bridge.sample(Stamp::new(2, 1)).expect("sample");
        assert_eq!(
            m.saturation,
            imu_saturation::ACCEL_X | imu_saturation::GYRO_Y
        );

        // The flags move with their axes.
        let (bus, mut bridge) = started(&settings_with(|s| s.imu_axes = axes(["-y", "+x", "+z"])));
        level_rolling(&bus);
        bus.set_word(mpu9250::reg::ACCEL_XOUT_H, i16::MAX); // sensor x = body y
        let m = bridge.sample(Stamp::new(1, 0)).expect("sample");
        assert_eq!(m.saturation, imu_saturation::ACCEL_Y);
    }

    #[test]
    fn a_failed_read_names_the_imu() {
        let (bus, mut bridge) = started(&HardwareSettings::default());
        bus.set_failing(IMU, true);
        let e = bridge.sample(Stamp::new(1, 0)).expect_err("no IMU");
        assert!(
            matches!(
                e,
                HardwareError::Device {
                    device: Device::Imu,
                    operation: Operation::Read,
                    ..
                }
            ),
            "{e:?}"
        );
        assert!(
            e.to_string()
                .starts_with("MPU9250 IMU at 0x68: read failed"),
            "{e}"
        );
    }

    #[test]
    fn commands_drive_the_escs_and_bad_ones_touch_nothing() {
        let (bus, mut bridge) = started(&HardwareSettings::default());
        let cmd = bridge.write(&command([50.0; 4])).expect("written");
        // 1500 µs / 0.6 µs.
        assert_eq!(bus.motor_counts(), [2500; 4]);
        assert_eq!(cmd.counts, [2500; 4]);
        assert_eq!(cmd.pulse_us, [1500.0; 4]);
        assert!(bridge.motors_running());
        bridge
            .write(&command([0.0, 25.0, 100.0, 75.0]))
            .expect("written");
        assert_eq!(bus.motor_counts(), [1667, 2083, 3333, 2917]);

        let before = bus.transactions();
        for bad in [
            [120.0, 50.0, 50.0, 50.0],
            [50.0, f64::NAN, 50.0, 50.0],
            [50.0, 50.0, -1.0, 50.0],
            [50.0, 50.0, 50.0, f64::INFINITY],
        ] {
            let e = bridge.write(&command(bad)).expect_err("refused");
            assert!(matches!(e, HardwareError::Command(_)), "{e:?}");
        }
        assert_eq!(
            bus.transactions(),
            before,
            "no bus traffic for a refused command"
        );
        assert_eq!(bus.motor_counts(), [1667, 2083, 3333, 2917], "unchanged");

        bridge.motors_off().expect("off");
        assert_eq!(bus.motor_counts(), [1667; 4], "every motor back at 1000 µs");
        assert!(!bridge.motors_running());
    }

    #[test]
    fn the_first_channel_moves_the_block_of_four() {
        let (bus, mut bridge) = started(&settings_with(|s| s.esc_first_channel = 4));
        bridge.write(&command([50.0; 4])).expect("written");
        assert_eq!([4, 5, 6, 7].map(|n| bus.off_count(n)), [2500; 4]);
        assert_eq!(bus.motor_counts(), [0; 4], "channels 0-3 untouched");
    }

    #[test]
    fn a_failed_motors_off_falls_back_to_all_outputs_low_and_drop_stops_the_motors() {
        let (bus, mut bridge) = started(&HardwareSettings::default());
        bridge.write(&command([60.0; 4])).expect("written");
        drop(bridge);
        assert_eq!(bus.motor_counts(), [1667; 4], "dropping stops the motors");

        let (bus, mut bridge) = started(&HardwareSettings::default());
        bridge.write(&command([60.0; 4])).expect("written");
        bus.set_failing(PWM, true);
        let e = bridge.write(&command([70.0; 4])).expect_err("bus gone");
        assert!(matches!(
            e,
            HardwareError::Device {
                device: Device::Pwm,
                operation: Operation::WriteEsc,
                ..
            }
        ));
        assert!(bridge.motors_running());
        let e = bridge.motors_off().expect_err("bus gone");
        assert!(matches!(
            e,
            HardwareError::Device {
                device: Device::Pwm,
                operation: Operation::MotorsOff,
                ..
            }
        ));
        assert!(bridge.motors_running(), "nothing could be written");
        bus.set_failing(PWM, false);
        bridge.outputs_off().expect("all off");
        assert_eq!(
            bus.register(PWM, pca9685::reg::ALL_LED_OFF_H),
            pca9685::FULL_BIT
        );
        assert!(!bridge.motors_running());
    }

    #[test]
    fn a_bus_that_does_not_open_is_named() {
        let path = Path::new("/nonexistent/i2c-9");
        let e = open_bus(path, Device::Pwm).err().expect("no such bus");
        assert!(
            matches!(
                e,
                HardwareError::OpenBus {
                    device: Device::Pwm,
                    ..
                }
            ),
            "{e:?}"
        );
        let text = e.to_string();
        assert!(
            text.starts_with("cannot open the I²C bus /nonexistent/i2c-9 for the PCA9685 PWM hat"),
            "{text}"
        );
    }

    #[test]
    fn watchdog_and_streak() {
        let mut w = Watchdog::new(100, 1_000);
        assert!(!w.expired(1_100));
        assert!(w.expired(1_101));
        w.command(1_050);
        assert!(!w.expired(1_150));
        w.command(900); // an older receipt never moves it back
        assert!(w.expired(1_151));

        let e = HardwareError::Device {
            device: Device::Imu,
            address: IMU,
            operation: Operation::Read,
            source: DriverError::Mpu9250(mpu9250::Error::I2c(ErrorKind::Bus)),
        };
        let mut s = Streak::default();
        for _ in 1..MAX_CONSECUTIVE_FAILURES {
            assert!(s.fail(&e, Device::Imu, IMU, Operation::Read).is_none());
        }
        s.ok();
        for _ in 1..MAX_CONSECUTIVE_FAILURES {
            assert!(s.fail(&e, Device::Imu, IMU, Operation::Read).is_none());
        }
        let r = s
            .fail(&e, Device::Imu, IMU, Operation::Read)
            .expect("tenth");
        assert!(
            matches!(r, HardwareError::Repeated { count: 10, .. }),
            "{r:?}"
        );
    }

    // --- the loop over iceoryx2 -------------------------------------------------------------

    fn namespace(test: &str) -> String {
        format!("quadswarm-test-{}-hardware-{test}", std::process::id())
    }

    /// The sensor task's side: a thread publishing `hw/motors` and reading `hw/imu`.
    fn sensor_side(
        ns: String,
        commands: usize,
        ready: mpsc::Sender<()>,
        done: Arc<AtomicBool>,
    ) -> std::thread::JoinHandle<Vec<ImuSample>> {
        std::thread::spawn(move || {
            let node = TaskNode::new("v0/sensor", &ns, 0).expect("node");
            let mut motors = node
                .publisher_on::<PwmCommand>(service::HW_MOTORS)
                .expect("publisher");
            let mut imu = node
                .subscriber_on::<ImuSample>(service::HW_IMU)
                .expect("subscriber");
            ready.send(()).ok();
            let mut samples = Vec::new();
            for i in 0..commands {
                let c = PwmCommand::from_pwm(
                    Stamp::now(i as u64),
                    &model::Pwm::new(50.0, 50.0, 50.0, 50.0),
                    [false; 4],
                )
                .expect("command");
                motors.send(&c).expect("send");
                std::thread::sleep(Duration::from_millis(10));
                imu.drain(|m| samples.push(m)).expect("drain");
            }
            while !done.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(5));
                imu.drain(|m| samples.push(m)).expect("drain");
            }
            samples
        })
    }

    /// Commands reach the ESCs, samples reach `hw/imu`, and when the commands stop the
    /// watchdog stops the motors; the loop ends with them stopped and counts it all.
    #[test]
    fn the_loop_serves_commands_publishes_samples_and_stops_silent_motors() {
        let ns = namespace("loop");
        let node = TaskNode::new(&node_name(0), &ns, 0).expect("node");
        let mut ports = Ports::open(&node).expect("ports");
        let (bus, mut bridge) = started(&HardwareSettings::default());
        level_rolling(&bus);

        let (ready_tx, ready_rx) = mpsc::channel();
        let done = Arc::new(AtomicBool::new(false));
        let sensor = sensor_side(ns.clone(), 20, ready_tx, Arc::clone(&done));
        ready_rx
            .recv_timeout(Duration::from_secs(10))
            .expect("sensor side ready");

        let start = now_ns();
        let end = start + 700_000_000;
        let mut report = TaskReport::default();
        let mut saw_running = false;
        let result = serve(
            &mut bridge,
            &mut ports,
            start,
            100_000_000,
            || {
                saw_running |= bus.motor_counts() == [2500; 4];
                now_ns() >= end
            },
            &mut report,
        );
        done.store(true, Ordering::Relaxed);
        let samples = sensor.join().expect("sensor side");
        result.expect("loop ends well");

        assert!(saw_running, "the 50 % commands reached the ESCs");
        assert_eq!(
            bus.motor_counts(),
            [1667; 4],
            "the loop ends with the motors stopped"
        );
        assert!(report.counter(counter::ESC_WRITES) >= 1, "{report:?}");
        assert!(report.counter(counter::COMMAND_TIMEOUTS) >= 1, "{report:?}");
        assert_eq!(report.counter(counter::IMU_READ_ERRORS), 0);
        assert_eq!(report.counter(counter::ESC_WRITE_ERRORS), 0);
        assert!(report.counter(counter::IMU_SAMPLES) >= 20, "{report:?}");
        // The fake AK8963 always has a sample ready: one with every IMU sample.
        assert_eq!(
            report.counter(counter::MAG_SAMPLES),
            report.counter(counter::IMU_SAMPLES)
        );
        assert_eq!(report.counter(counter::MAG_DROPPED), 0);
        assert!(report.main_loop.iterations >= 20);
        assert_eq!(report.main_loop.period_ns, 10_000_000);
        assert!(!samples.is_empty());
        for m in &samples {
            assert!((m.accel[2] - 9.81).abs() < 1e-9);
            assert!((m.gyro[0] - 250.0_f64.to_radians()).abs() < 1e-9);
        }
        assert!(samples.windows(2).all(|w| w[1].stamp.seq > w[0].stamp.seq));
    }

    /// An IMU that stops answering ends the loop after ten failed reads, motors stopped.
    #[test]
    fn ten_failed_reads_end_the_loop_with_the_motors_stopped() {
        let ns = namespace("imu-gone");
        let node = TaskNode::new(&node_name(1), &ns, 1).expect("node");
        let mut ports = Ports::open(&node).expect("ports");
        let (bus, mut bridge) = started(&HardwareSettings::default());
        bridge.write(&command([40.0; 4])).expect("running");
        bus.set_failing(IMU, true);
        let end = now_ns() + 5_000_000_000;
        let mut report = TaskReport::default();
        let e = serve(
            &mut bridge,
            &mut ports,
            now_ns(),
            1_000_000_000,
            || now_ns() >= end,
            &mut report,
        )
        .expect_err("the IMU is gone");
        let text = e.to_string();
        assert!(
            text.contains("MPU9250 IMU at 0x68: 10 consecutive read failures"),
            "{text}"
        );
        assert_eq!(report.counter(counter::IMU_READ_ERRORS), 10);
        assert_eq!(report.counter(counter::IMU_SAMPLES), 0);
        assert_eq!(report.counter(counter::COMMAND_TIMEOUTS), 0);
        assert_eq!(bus.motor_counts(), [1667; 4], "motors stopped");
        assert!(!bridge.motors_running());
    }
}
