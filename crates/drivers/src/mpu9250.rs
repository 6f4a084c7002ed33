//! InvenSense MPU-9250 (and MPU-9255) accelerometer and gyroscope over I²C.
//!
//! Thesis 3.5.1 uses the MPU9250's gyroscope and accelerometer (the magnetometer was dropped for
//! the IMU filter, 3.5.2); `enableMPU9250()` of 3.7.2 enables the board "including hardware sensor
//! calibration". This driver does the same in three steps:
//!
//! 1. [`Mpu9250::init`]: probe `WHO_AM_I` (0x71 MPU-9250, 0x73 MPU-9255), reset, wake with the
//!    PLL clock, and configure the DLPF, sample-rate divider and full-scale ranges.
//! 2. [`Mpu9250::calibrate`]: the start-up calibration of 3.5.2 ("data is collected during
//!    initialization of the filter such that the present bias can be removed during run time"):
//!    the gyro bias is the mean of N samples at rest; a variance above a threshold (the vehicle
//!    moved) or an accelerometer magnitude far from g refuses with a typed error.
//! 3. [`Mpu9250::read`]: one 14-byte burst `ACCEL_XOUT_H..GYRO_ZOUT_L`, converted to m/s², rad/s
//!    and °C, mapped to the body frame, the bias removed, saturated axes flagged.
//!
//! The accelerometer reports the specific force: at rest and level it reads `(0, 0, +g)` with z
//! up, as `sim`'s IMU model does.

use embedded_hal::delay::DelayNs;
use embedded_hal::i2c::I2c;

/// I²C address with the AD0 pin low (the usual breakout default).
pub const ADDRESS_AD0_LOW: u8 = 0x68;
/// I²C address with the AD0 pin high.
pub const ADDRESS_AD0_HIGH: u8 = 0x69;

/// Register addresses (Register Map rev. 1.6, section 3).
pub mod reg {
    /// Sample-rate divider (25): `rate = internal / (1 + SMPLRT_DIV)`.
    pub const SMPLRT_DIV: u8 = 0x19;
    /// Configuration (26): FIFO mode, external sync, gyro/temperature `DLPF_CFG` in bits 2:0.
    pub const CONFIG: u8 = 0x1A;
    /// Gyroscope configuration (27): self test, `GYRO_FS_SEL` in bits 4:3, `FCHOICE_B` in 1:0.
    pub const GYRO_CONFIG: u8 = 0x1B;
    /// Accelerometer configuration (28): self test, `ACCEL_FS_SEL` in bits 4:3.
    pub const ACCEL_CONFIG: u8 = 0x1C;
    /// Accelerometer configuration 2 (29): `ACCEL_FCHOICE_B` bit 3, `A_DLPF_CFG` bits 2:0.
    pub const ACCEL_CONFIG_2: u8 = 0x1D;
    /// INT pin / bypass enable configuration (55): `BYPASS_EN` in bit 1 (see
    /// [`INT_PIN_CFG_BYPASS_EN`](super::INT_PIN_CFG_BYPASS_EN)).
    pub const INT_PIN_CFG: u8 = 0x37;
    /// First of the 14 data registers (59): accel X/Y/Z, temperature, gyro X/Y/Z, each high byte
    /// first.
    pub const ACCEL_XOUT_H: u8 = 0x3B;
    /// Power management 1 (107): `H_RESET` bit 7, `SLEEP` bit 6, `CLKSEL` bits 2:0.
    pub const PWR_MGMT_1: u8 = 0x6B;
    /// Power management 2 (108): per-axis standby bits; 0 enables all six axes.
    pub const PWR_MGMT_2: u8 = 0x6C;
    /// Device identity (117).
    pub const WHO_AM_I: u8 = 0x75;
}

/// `PWR_MGMT_1.H_RESET`: reset the internal registers to their defaults.
pub const PWR_MGMT_1_H_RESET: u8 = 0x80;
/// `PWR_MGMT_1.CLKSEL = 1` with `SLEEP = 0`: awake, best available clock (the gyro PLL when
/// ready, else the internal 20 MHz oscillator).
pub const PWR_MGMT_1_CLKSEL_AUTO: u8 = 0x01;
/// `INT_PIN_CFG.BYPASS_EN`: with the I²C master off (`USER_CTRL.I2C_MST_EN = 0`, its reset
/// value), the auxiliary bus is connected to the host bus and the AK8963 magnetometer answers
/// there at [`crate::ak8963::ADDRESS`].
pub const INT_PIN_CFG_BYPASS_EN: u8 = 0x02;
/// Wait after `H_RESET` \[ms\]: the Product Specification's maximum start-up time for register
/// read/write (100 ms).
pub const RESET_DELAY_MS: u32 = 100;
/// Wait after waking before configuring \[ms\]: above the gyro start-up time from sleep (35 ms
/// typical in the Product Specification).
pub const WAKE_DELAY_MS: u32 = 50;
/// Internal sample rate with the DLPF enabled (`FCHOICE_B = 0`, `DLPF_CFG` 1…6) \[Hz\].
pub const INTERNAL_RATE_HZ: u32 = 1000;
/// Largest sample-rate divider accepted: 1000 / (1 + 9) = 100 Hz, the thesis' sensor rate.
pub const MAX_SAMPLE_RATE_DIVIDER: u8 = 9;
/// Temperature sensitivity \[LSB/°C\] (Product Specification, table 3.4.2).
pub const TEMP_SENSITIVITY: f64 = 333.87;
/// Temperature at a raw reading of 0 \[°C\] (`TEMP_degC = TEMP_OUT / 333.87 + 21`).
pub const TEMP_OFFSET_C: f64 = 21.0;

/// Which chip answered `WHO_AM_I`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variant {
    /// MPU-9250, `WHO_AM_I = 0x71`.
    Mpu9250,
    /// MPU-9255, `WHO_AM_I = 0x73` (same accelerometer/gyro register map).
    Mpu9255,
}

impl Variant {
    /// The chip for a `WHO_AM_I` value, `None` for any other device.
    pub fn from_who_am_i(id: u8) -> Option<Self> {
        match id {
            0x71 => Some(Self::Mpu9250),
            0x73 => Some(Self::Mpu9255),
            _ => None,
        }
    }

    /// The `WHO_AM_I` value of this chip.
    pub fn who_am_i(self) -> u8 {
        match self {
            Self::Mpu9250 => 0x71,
            Self::Mpu9255 => 0x73,
        }
    }
}

/// Gyroscope full-scale range (`GYRO_CONFIG.GYRO_FS_SEL`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GyroRange {
    /// ±250 °/s, 131 LSB/(°/s).
    Dps250,
    /// ±500 °/s, 65.5 LSB/(°/s).
    Dps500,
    /// ±1000 °/s, 32.8 LSB/(°/s).
    Dps1000,
    /// ±2000 °/s, 16.4 LSB/(°/s).
    Dps2000,
}

impl GyroRange {
    /// `GYRO_FS_SEL` (bits 4:3 of `GYRO_CONFIG`).
    pub fn fs_sel(self) -> u8 {
        match self {
            Self::Dps250 => 0,
            Self::Dps500 => 1,
            Self::Dps1000 => 2,
            Self::Dps2000 => 3,
        }
    }

    /// Sensitivity \[LSB/(°/s)\] (Product Specification, table 3.1).
    pub fn lsb_per_dps(self) -> f64 {
        match self {
            Self::Dps250 => 131.0,
            Self::Dps500 => 65.5,
            Self::Dps1000 => 32.8,
            Self::Dps2000 => 16.4,
        }
    }
}

/// Accelerometer full-scale range (`ACCEL_CONFIG.ACCEL_FS_SEL`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AccelRange {
    /// ±2 g, 16384 LSB/g (the thesis' and `sim`'s setting).
    G2,
    /// ±4 g, 8192 LSB/g.
    G4,
    /// ±8 g, 4096 LSB/g.
    G8,
    /// ±16 g, 2048 LSB/g.
    G16,
}

impl AccelRange {
    /// The range of ±`g` g, if the chip can be set to it (2, 4, 8 or 16).
    pub fn from_g(g: f64) -> Option<Self> {
        [Self::G2, Self::G4, Self::G8, Self::G16]
            .into_iter()
            .find(|range| range.g() == g)
    }

    /// The full scale \[g\].
    pub fn g(self) -> f64 {
        match self {
            Self::G2 => 2.0,
            Self::G4 => 4.0,
            Self::G8 => 8.0,
            Self::G16 => 16.0,
        }
    }

    /// `ACCEL_FS_SEL` (bits 4:3 of `ACCEL_CONFIG`).
    pub fn fs_sel(self) -> u8 {
        match self {
            Self::G2 => 0,
            Self::G4 => 1,
            Self::G8 => 2,
            Self::G16 => 3,
        }
    }

    /// Sensitivity \[LSB/g\] (Product Specification, table 3.2).
    pub fn lsb_per_g(self) -> f64 {
        match self {
            Self::G2 => 16384.0,
            Self::G4 => 8192.0,
            Self::G8 => 4096.0,
            Self::G16 => 2048.0,
        }
    }
}

/// Digital low-pass filter: the same code goes to `CONFIG.DLPF_CFG` (gyro and temperature) and
/// `ACCEL_CONFIG_2.A_DLPF_CFG` (accelerometer). Only the settings 1…6 are offered: they keep the
/// 1 kHz internal rate on which the sample-rate divider acts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dlpf {
    /// Gyro 184 Hz, accelerometer 218.1 Hz bandwidth.
    Hz184,
    /// Gyro 92 Hz, accelerometer 99 Hz.
    Hz92,
    /// Gyro 41 Hz, accelerometer 44.8 Hz.
    Hz41,
    /// Gyro 20 Hz, accelerometer 21.2 Hz.
    Hz20,
    /// Gyro 10 Hz, accelerometer 10.2 Hz.
    Hz10,
    /// Gyro 5 Hz, accelerometer 5.05 Hz.
    Hz5,
}

impl Dlpf {
    /// The 3-bit `DLPF_CFG` / `A_DLPF_CFG` code.
    pub fn code(self) -> u8 {
        match self {
            Self::Hz184 => 1,
            Self::Hz92 => 2,
            Self::Hz41 => 3,
            Self::Hz20 => 4,
            Self::Hz10 => 5,
            Self::Hz5 => 6,
        }
    }
}

/// One signed sensor axis: what a body axis reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SignedAxis {
    /// Sensor +x.
    PosX,
    /// Sensor −x.
    NegX,
    /// Sensor +y.
    PosY,
    /// Sensor −y.
    NegY,
    /// Sensor +z.
    PosZ,
    /// Sensor −z.
    NegZ,
}

impl SignedAxis {
    fn index(self) -> usize {
        match self {
            Self::PosX | Self::NegX => 0,
            Self::PosY | Self::NegY => 1,
            Self::PosZ | Self::NegZ => 2,
        }
    }

    fn negative(self) -> bool {
        matches!(self, Self::NegX | Self::NegY | Self::NegZ)
    }
}

/// Sensor frame → body frame as a signed permutation: body axis `i` reads `axes[i]` of the
/// sensor. The mounting on the frame decides it (crates/drivers/README.md). Only proper rotations
/// are accepted (each sensor axis once, determinant +1): the chip's accelerometer and gyro axes are
/// right-handed, and so is the body frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AxisMap {
    axes: [SignedAxis; 3],
}

impl AxisMap {
    /// The sensor mounted with its axes along the body's.
    pub const IDENTITY: Self = Self {
        axes: [SignedAxis::PosX, SignedAxis::PosY, SignedAxis::PosZ],
    };

    /// A map where body axis `i` (x, y, z) reads `axes[i]`; refused unless it is a rotation.
    pub fn new(axes: [SignedAxis; 3]) -> Result<Self, ConfigError> {
        let idx = [axes[0].index(), axes[1].index(), axes[2].index()];
        if idx[0] == idx[1] || idx[0] == idx[2] || idx[1] == idx[2] {
            return Err(ConfigError::AxisMapNotRotation);
        }
        let inversions = usize::from(idx[0] > idx[1])
            + usize::from(idx[0] > idx[2])
            + usize::from(idx[1] > idx[2]);
        let negatives = axes.iter().filter(|a| a.negative()).count();
        // det = sign(permutation) · Π signs; a reflection (det −1) is no mounting.
        if (inversions + negatives) % 2 != 0 {
            return Err(ConfigError::AxisMapNotRotation);
        }
        Ok(Self { axes })
    }

    /// The signed sensor axis of each body axis.
    pub fn axes(&self) -> [SignedAxis; 3] {
        self.axes
    }

    /// A sensor-frame vector in the body frame.
    pub fn apply(&self, v: [f64; 3]) -> [f64; 3] {
        let mut out = [0.0; 3];
        for (o, a) in out.iter_mut().zip(self.axes) {
            let x = v[a.index()];
            *o = if a.negative() { -x } else { x };
        }
        out
    }

    /// Per-axis flags moved with their axes (signs do not matter).
    pub fn apply_flags(&self, f: [bool; 3]) -> [bool; 3] {
        [
            f[self.axes[0].index()],
            f[self.axes[1].index()],
            f[self.axes[2].index()],
        ]
    }
}

impl Default for AxisMap {
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// Driver configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Config {
    /// Gyro full scale. Default ±500 °/s.
    pub gyro_range: GyroRange,
    /// Accelerometer full scale. Default ±2 g (as the thesis' simulation saturates).
    pub accel_range: AccelRange,
    /// Low-pass filter for both sensors. Default 41 Hz (below the 50 Hz Nyquist limit of 100 Hz).
    pub dlpf: Dlpf,
    /// `SMPLRT_DIV`: output rate `1000 / (1 + divider)` Hz, at most 9 (100 Hz). Default 9.
    pub sample_rate_divider: u8,
    /// Sensor → body axes. Default identity.
    pub axes: AxisMap,
    /// g used to convert g to m/s² \[m/s²\]. Default 9.81 (`config/params.toml`).
    pub gravity: f64,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            gyro_range: GyroRange::Dps500,
            accel_range: AccelRange::G2,
            dlpf: Dlpf::Hz41,
            sample_rate_divider: MAX_SAMPLE_RATE_DIVIDER,
            axes: AxisMap::IDENTITY,
            gravity: 9.81,
        }
    }
}

impl Config {
    /// Checks the values a type cannot: the divider and g.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.sample_rate_divider > MAX_SAMPLE_RATE_DIVIDER {
            return Err(ConfigError::SampleRateTooLow {
                divider: self.sample_rate_divider,
            });
        }
        if !(self.gravity > 0.0) || !self.gravity.is_finite() {
            return Err(ConfigError::Gravity);
        }
        Ok(())
    }

    /// Output data rate \[Hz\].
    pub fn sample_rate_hz(&self) -> f64 {
        f64::from(INTERNAL_RATE_HZ) / (1.0 + f64::from(self.sample_rate_divider))
    }

    /// Time between two output samples \[µs\].
    pub fn sample_period_us(&self) -> u32 {
        (1 + u32::from(self.sample_rate_divider)) * (1_000_000 / INTERNAL_RATE_HZ)
    }
}

/// A configuration value the driver refuses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    /// The divider gives less than 100 Hz.
    #[error("sample-rate divider {divider} gives less than 100 Hz (at most 9)")]
    SampleRateTooLow {
        /// The refused divider.
        divider: u8,
    },
    /// The axis map is not a signed permutation with determinant +1.
    #[error("axis map is not a rotation (each sensor axis once, determinant +1)")]
    AxisMapNotRotation,
    /// g is not finite and positive.
    #[error("gravity must be finite and positive")]
    Gravity,
    /// Calibration settings out of range (fewer than 2 samples, thresholds not positive).
    #[error("calibration settings out of range")]
    CalibrationSettings,
}

/// The 14 data registers as read, in the sensor frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RawSample {
    /// `ACCEL_[XYZ]OUT` \[LSB\].
    pub accel: [i16; 3],
    /// `TEMP_OUT` \[LSB\].
    pub temperature: i16,
    /// `GYRO_[XYZ]OUT` \[LSB\].
    pub gyro: [i16; 3],
}

impl RawSample {
    /// Decodes the burst `ACCEL_XOUT_H..GYRO_ZOUT_L`: seven big-endian two's-complement words.
    pub fn from_bytes(b: &[u8; 14]) -> Self {
        let w = |i: usize| i16::from_be_bytes([b[2 * i], b[2 * i + 1]]);
        Self {
            accel: [w(0), w(1), w(2)],
            temperature: w(3),
            gyro: [w(4), w(5), w(6)],
        }
    }
}

/// Whether a raw reading sits at the end of the 16-bit range (the sensor saturated).
pub fn is_saturated(raw: i16) -> bool {
    raw == i16::MAX || raw == i16::MIN
}

/// One converted sample in the body frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Sample {
    /// Specific force \[m/s²\] (≈ (0, 0, g) at rest, level, z up).
    pub accel: [f64; 3],
    /// Angular rate, bias removed after [`Mpu9250::calibrate`] \[rad/s\].
    pub gyro: [f64; 3],
    /// Die temperature \[°C\].
    pub temperature_c: f64,
    /// Accelerometer body axes whose raw reading was at ±full scale: reject them.
    pub accel_saturated: [bool; 3],
    /// Gyro body axes whose raw reading was at ±full scale: reject them.
    pub gyro_saturated: [bool; 3],
}

impl Sample {
    /// Whether any axis saturated.
    pub fn saturated(&self) -> bool {
        self.accel_saturated
            .iter()
            .chain(&self.gyro_saturated)
            .any(|&s| s)
    }

    /// Converts a raw sample with the ranges, g and axis map of `config` and subtracts
    /// `gyro_bias` (body frame, rad/s).
    pub fn from_raw(raw: &RawSample, config: &Config, gyro_bias: &[f64; 3]) -> Self {
        let a_scale = config.gravity / config.accel_range.lsb_per_g();
        let g_scale = core::f64::consts::PI / 180.0 / config.gyro_range.lsb_per_dps();
        let accel = raw.accel.map(|r| f64::from(r) * a_scale);
        let gyro = raw.gyro.map(|r| f64::from(r) * g_scale);
        let mut gyro = config.axes.apply(gyro);
        for (g, b) in gyro.iter_mut().zip(gyro_bias) {
            *g -= b;
        }
        Self {
            accel: config.axes.apply(accel),
            gyro,
            temperature_c: f64::from(raw.temperature) / TEMP_SENSITIVITY + TEMP_OFFSET_C,
            accel_saturated: config.axes.apply_flags(raw.accel.map(is_saturated)),
            gyro_saturated: config.axes.apply_flags(raw.gyro.map(is_saturated)),
        }
    }
}

/// Thresholds of the start-up calibration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CalibrationSettings {
    /// Samples averaged. Default 200 (2 s at 100 Hz).
    pub samples: u16,
    /// Largest per-axis gyro sample variance accepted as rest \[(rad/s)²\]. Default 1e-4, about 12
    /// times the largest variance of the thesis' Table 3.7 (8.4e-6).
    pub gyro_variance_max: f64,
    /// Largest per-axis accelerometer sample variance accepted as rest \[(m/s²)²\]. Default 2e-3,
    /// about 5 times Table 3.7 (4e-6 g² ≈ 3.8e-4 (m/s²)²).
    pub accel_variance_max: f64,
    /// Largest |‖mean accel‖ − g| accepted \[m/s²\]. Default 1.0 (≈ 0.1 g): the thesis' own board
    /// read 0.92 g at rest (Table 3.7), an uncalibrated scale the check must let through.
    pub gravity_tolerance: f64,
}

impl Default for CalibrationSettings {
    fn default() -> Self {
        Self {
            samples: 200,
            gyro_variance_max: 1e-4,
            accel_variance_max: 2e-3,
            gravity_tolerance: 1.0,
        }
    }
}

impl CalibrationSettings {
    /// Checks that there are at least 2 samples and positive, finite thresholds.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let positive = |x: f64| x > 0.0 && x.is_finite();
        if self.samples < 2
            || !positive(self.gyro_variance_max)
            || !positive(self.accel_variance_max)
            || !positive(self.gravity_tolerance)
        {
            return Err(ConfigError::CalibrationSettings);
        }
        Ok(())
    }
}

/// Why the calibration was refused; the previous bias is kept cleared.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// The vehicle moved: a variance exceeded its rest threshold.
    #[error(
        "not at rest: gyro variance {gyro_variance:e} (rad/s)², accel variance {accel_variance:e} (m/s²)²"
    )]
    NotAtRest {
        /// Largest per-axis gyro variance \[(rad/s)²\].
        gyro_variance: f64,
        /// Largest per-axis accelerometer variance \[(m/s²)²\].
        accel_variance: f64,
    },
    /// The mean accelerometer magnitude is too far from g (wrong range, broken sensor, or the
    /// vehicle accelerating).
    #[error("accelerometer magnitude {measured} m/s² is not g = {expected} m/s²")]
    GravityMismatch {
        /// ‖mean accel‖ \[m/s²\].
        measured: f64,
        /// The configured g \[m/s²\].
        expected: f64,
    },
    /// A sample saturated during calibration.
    #[error("a sample saturated during calibration")]
    Saturated,
    /// Fewer samples than required were pushed.
    #[error("calibration needs {needed} samples, has {have}")]
    TooFewSamples {
        /// Required.
        needed: u16,
        /// Pushed.
        have: u16,
    },
}

/// A successful calibration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Calibration {
    /// Gyro bias (mean at rest), body frame \[rad/s\].
    pub gyro_bias: [f64; 3],
    /// Per-axis gyro sample variance \[(rad/s)²\].
    pub gyro_variance: [f64; 3],
    /// Mean specific force, body frame \[m/s²\] (the direction of "up" at start).
    pub accel_mean: [f64; 3],
    /// Per-axis accelerometer sample variance \[(m/s²)²\].
    pub accel_variance: [f64; 3],
    /// Samples used.
    pub samples: u16,
}

/// The rest detector and averager behind [`Mpu9250::calibrate`], usable on its own: running means
/// and variances (Welford) of the gyro and accelerometer axes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RestCalibrator {
    settings: CalibrationSettings,
    gravity: f64,
    n: u16,
    saturated: bool,
    gyro_mean: [f64; 3],
    gyro_m2: [f64; 3],
    accel_mean: [f64; 3],
    accel_m2: [f64; 3],
}

impl RestCalibrator {
    /// An empty calibrator checking the accelerometer magnitude against `gravity`.
    pub fn new(settings: CalibrationSettings, gravity: f64) -> Result<Self, ConfigError> {
        settings.validate()?;
        if !(gravity > 0.0) || !gravity.is_finite() {
            return Err(ConfigError::Gravity);
        }
        Ok(Self {
            settings,
            gravity,
            n: 0,
            saturated: false,
            gyro_mean: [0.0; 3],
            gyro_m2: [0.0; 3],
            accel_mean: [0.0; 3],
            accel_m2: [0.0; 3],
        })
    }

    /// Adds one body-frame sample (its gyro taken as is: push samples read without a bias).
    pub fn push(&mut self, s: &Sample) {
        if s.saturated() {
            self.saturated = true;
        }
        self.n = self.n.saturating_add(1);
        let n = f64::from(self.n);
        welford(&mut self.gyro_mean, &mut self.gyro_m2, &s.gyro, n);
        welford(&mut self.accel_mean, &mut self.accel_m2, &s.accel, n);
    }

    /// Samples pushed.
    pub fn count(&self) -> u16 {
        self.n
    }

    /// The calibration if enough samples were pushed, none saturated, the variances show rest
    /// and the mean accelerometer magnitude is g within the tolerance.
    pub fn finish(&self) -> Result<Calibration, CalibrationError> {
        if self.n < self.settings.samples {
            return Err(CalibrationError::TooFewSamples {
                needed: self.settings.samples,
                have: self.n,
            });
        }
        if self.saturated {
            return Err(CalibrationError::Saturated);
        }
        // n ≥ samples ≥ 2 (validated), so n − 1 ≥ 1.
        let d = f64::from(self.n - 1);
        let gyro_variance = self.gyro_m2.map(|m| m / d);
        let accel_variance = self.accel_m2.map(|m| m / d);
        let g_max = max3(&gyro_variance);
        let a_max = max3(&accel_variance);
        // `!(x <= max)` also refuses NaN.
        if !(g_max <= self.settings.gyro_variance_max)
            || !(a_max <= self.settings.accel_variance_max)
        {
            return Err(CalibrationError::NotAtRest {
                gyro_variance: g_max,
                accel_variance: a_max,
            });
        }
        let a = self.accel_mean;
        let measured = libm::sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
        if !(libm::fabs(measured - self.gravity) <= self.settings.gravity_tolerance) {
            return Err(CalibrationError::GravityMismatch {
                measured,
                expected: self.gravity,
            });
        }
        Ok(Calibration {
            gyro_bias: self.gyro_mean,
            gyro_variance,
            accel_mean: self.accel_mean,
            accel_variance,
            samples: self.n,
        })
    }
}

fn welford(mean: &mut [f64; 3], m2: &mut [f64; 3], x: &[f64; 3], n: f64) {
    for i in 0..3 {
        let d = x[i] - mean[i];
        mean[i] += d / n;
        m2[i] += d * (x[i] - mean[i]);
    }
}

fn max3(v: &[f64; 3]) -> f64 {
    // NaN propagates as NaN so that the caller's `!(x <= max)` refuses it.
    if v.iter().any(|x| x.is_nan()) {
        return f64::NAN;
    }
    v[0].max(v[1]).max(v[2])
}

/// Driver error.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum Error<E> {
    /// The bus failed (NACK, arbitration loss, …); the HAL's own error.
    #[error("I²C error: {0:?}")]
    I2c(E),
    /// `WHO_AM_I` answered something other than 0x71 / 0x73.
    #[error("WHO_AM_I is {who_am_i:#04x}, not an MPU-9250 (0x71) or MPU-9255 (0x73)")]
    UnknownDevice {
        /// The value read.
        who_am_i: u8,
    },
    /// A configuration value was refused.
    #[error("invalid configuration: {0}")]
    Config(#[from] ConfigError),
    /// The start-up calibration was refused.
    #[error("calibration refused: {0}")]
    Calibration(#[from] CalibrationError),
    /// [`Mpu9250::init`] has not succeeded yet.
    #[error("the MPU-9250 is not initialised")]
    NotInitialised,
}

impl<E: embedded_hal::i2c::Error> Error<E> {
    /// Whether this is the device (or a byte) not being acknowledged: nothing at the address.
    pub fn is_nack(&self) -> bool {
        matches!(self, Self::I2c(e)
            if matches!(e.kind(), embedded_hal::i2c::ErrorKind::NoAcknowledge(_)))
    }
}

/// The MPU-9250 on an I²C bus.
#[derive(Debug)]
pub struct Mpu9250<I2C> {
    i2c: I2C,
    address: u8,
    config: Config,
    variant: Option<Variant>,
    gyro_bias: [f64; 3],
}

impl<I2C: I2c> Mpu9250<I2C> {
    /// A driver for the chip at `address` ([`ADDRESS_AD0_LOW`] or [`ADDRESS_AD0_HIGH`]); no bus
    /// traffic until [`init`](Self::init).
    pub fn new(i2c: I2C, address: u8, config: Config) -> Self {
        Self {
            i2c,
            address,
            config,
            variant: None,
            gyro_bias: [0.0; 3],
        }
    }

    /// Probes, resets and configures the chip; returns which chip answered. Sequence (register
    /// map names): read `WHO_AM_I`; `PWR_MGMT_1 = H_RESET`, wait 100 ms; `PWR_MGMT_1 = CLKSEL 1`
    /// (awake, PLL), wait 50 ms; `PWR_MGMT_2 = 0` (all axes on); `CONFIG = DLPF_CFG`;
    /// `SMPLRT_DIV`; `GYRO_CONFIG = GYRO_FS_SEL << 3` (`FCHOICE_B = 0`, DLPF used);
    /// `ACCEL_CONFIG = ACCEL_FS_SEL << 3`; `ACCEL_CONFIG_2 = A_DLPF_CFG` (`ACCEL_FCHOICE_B = 0`).
    /// Clears a previous calibration.
    pub fn init<D: DelayNs>(&mut self, delay: &mut D) -> Result<Variant, Error<I2C::Error>> {
        self.config.validate()?;
        self.variant = None;
        self.gyro_bias = [0.0; 3];
        let who_am_i = self.read_register(reg::WHO_AM_I)?;
        let variant = Variant::from_who_am_i(who_am_i).ok_or(Error::UnknownDevice { who_am_i })?;
        self.write_register(reg::PWR_MGMT_1, PWR_MGMT_1_H_RESET)?;
        delay.delay_ms(RESET_DELAY_MS);
        self.write_register(reg::PWR_MGMT_1, PWR_MGMT_1_CLKSEL_AUTO)?;
        delay.delay_ms(WAKE_DELAY_MS);
        self.write_register(reg::PWR_MGMT_2, 0x00)?;
        let c = self.config;
        self.write_register(reg::CONFIG, c.dlpf.code())?;
        self.write_register(reg::SMPLRT_DIV, c.sample_rate_divider)?;
        self.write_register(reg::GYRO_CONFIG, c.gyro_range.fs_sel() << 3)?;
        self.write_register(reg::ACCEL_CONFIG, c.accel_range.fs_sel() << 3)?;
        self.write_register(reg::ACCEL_CONFIG_2, c.dlpf.code())?;
        self.variant = Some(variant);
        Ok(variant)
    }

    /// The chip found by [`init`](Self::init), `None` before.
    pub fn variant(&self) -> Option<Variant> {
        self.variant
    }

    /// The configuration.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The gyro bias subtracted by [`read`](Self::read) \[rad/s\], body frame.
    pub fn gyro_bias(&self) -> [f64; 3] {
        self.gyro_bias
    }

    /// Sets the gyro bias (e.g. a stored calibration); non-finite entries are taken as 0.
    pub fn set_gyro_bias(&mut self, bias: [f64; 3]) {
        self.gyro_bias = bias.map(|b| if b.is_finite() { b } else { 0.0 });
    }

    /// Reads the 14 data registers in one burst, undecoded (sensor frame).
    pub fn read_raw(&mut self) -> Result<RawSample, Error<I2C::Error>> {
        if self.variant.is_none() {
            return Err(Error::NotInitialised);
        }
        let mut buf = [0u8; 14];
        self.i2c
            .write_read(self.address, &[reg::ACCEL_XOUT_H], &mut buf)
            .map_err(Error::I2c)?;
        Ok(RawSample::from_bytes(&buf))
    }

    /// Reads one sample in SI units, body frame, gyro bias removed, saturation flagged.
    pub fn read(&mut self) -> Result<Sample, Error<I2C::Error>> {
        let raw = self.read_raw()?;
        Ok(Sample::from_raw(&raw, &self.config, &self.gyro_bias))
    }

    /// The start-up calibration (3.5.2): clears the bias, reads `settings.samples` samples one
    /// sample period apart, and on success stores the mean gyro as the bias. Refuses with
    /// [`CalibrationError`] when the vehicle moved, a sample saturated or the accelerometer
    /// magnitude is not g; the bias then stays zero.
    pub fn calibrate<D: DelayNs>(
        &mut self,
        delay: &mut D,
        settings: &CalibrationSettings,
    ) -> Result<Calibration, Error<I2C::Error>> {
        let mut cal = RestCalibrator::new(*settings, self.config.gravity)?;
        if self.variant.is_none() {
            return Err(Error::NotInitialised);
        }
        self.gyro_bias = [0.0; 3];
        let period = self.config.sample_period_us();
        for i in 0..settings.samples {
            if i > 0 {
                delay.delay_us(period);
            }
            let s = self.read()?;
            cal.push(&s);
        }
        let c = cal.finish()?;
        self.gyro_bias = c.gyro_bias;
        Ok(c)
    }

    /// Connects the auxiliary I²C bus to the host bus (`INT_PIN_CFG = BYPASS_EN`), so the AK8963
    /// inside the package answers at [`crate::ak8963::ADDRESS`] and [`crate::ak8963::Ak8963`]
    /// can talk to it directly. Call it after [`init`](Self::init): `H_RESET` clears the bit.
    /// `USER_CTRL.I2C_MST_EN` stays at its reset value 0, as bypass needs; the other
    /// `INT_PIN_CFG` bits (INT pin level, latch, clear) are written 0, their reset values.
    /// The bus itself stays with this driver: share it with an `embedded-hal-bus` device (or
    /// [`release`](Self::release) it) to hand it to the magnetometer as well.
    pub fn enable_bypass(&mut self) -> Result<(), Error<I2C::Error>> {
        if self.variant.is_none() {
            return Err(Error::NotInitialised);
        }
        self.write_register(reg::INT_PIN_CFG, INT_PIN_CFG_BYPASS_EN)
    }

    /// Gives the bus back.
    pub fn release(self) -> I2C {
        self.i2c
    }

    fn read_register(&mut self, register: u8) -> Result<u8, Error<I2C::Error>> {
        let mut buf = [0u8; 1];
        self.i2c
            .write_read(self.address, &[register], &mut buf)
            .map_err(Error::I2c)?;
        Ok(buf[0])
    }

    fn write_register(&mut self, register: u8, value: u8) -> Result<(), Error<I2C::Error>> {
        self.i2c
            .write(self.address, &[register, value])
            .map_err(Error::I2c)
    }
}
