//! The sensors a scenario flies with (`[sensors]`: the MPU9250-like IMU of thesis 3.5, Tables
//! 3.7/3.8, an optional magnetometer, UWB ranging to fixed anchors of 4.2.1, Table 4.3) and the
//! samples they deliver to a vehicle ([`ImuSample`], [`RangeSample`], [`Measurement`]): the same
//! types from the simulated sensors (`sim::sensors`) and from the drivers on board.

use nalgebra::Vector3;
use serde::Deserialize;

/// Largest number of UWB anchors.
pub const MAX_ANCHORS: usize = 8;

/// Table 3.7: gyroscope noise standard deviations √var \[rad/s\].
pub const GYRO_NOISE_STD: [f64; 3] = [1.929268e-3, 2.903465e-3, 2.883161e-3];
/// Table 3.7: gyroscope means at rest (its bias) \[rad/s\].
pub const GYRO_BIAS: [f64; 3] = [-0.000851, 0.000795, 0.000706];
/// Table 3.7: accelerometer noise standard deviations √var, converted from g to m/s².
pub const ACCEL_NOISE_STD: [f64; 3] = [1.6918e-3 * 9.81, 1.7116e-3 * 9.81, 1.9966e-3 * 9.81];

/// The accelerometer ranges the MPU9250 can be set to (`ACCEL_CONFIG.ACCEL_FS_SEL`) \[g\].
pub const ACCEL_RANGES_G: [f64; 4] = [2.0, 4.0, 8.0, 16.0];

/// IMU model settings (`[sensors.imu]`).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImuConfig {
    /// Sample rate \[Hz\]; the plant rate must be an integer multiple.
    pub rate_hz: f64,
    /// Gyro white-noise standard deviation per axis \[rad/s\].
    pub gyro_noise_std: [f64; 3],
    /// Gyro bias per axis \[rad/s\].
    pub gyro_bias: [f64; 3],
    /// Accelerometer white-noise standard deviation per axis \[m/s²\].
    pub accel_noise_std: [f64; 3],
    /// Accelerometer bias per axis \[m/s²\].
    pub accel_bias: [f64; 3],
    /// Accelerometer range ±g·this per axis: one of [`ACCEL_RANGES_G`] (default 2, the
    /// thesis'; a vehicle carrying a payload reads 1.8 g at hover and needs 8).
    pub accel_range_g: f64,
    /// The magnetometer; absent: not simulated (the thesis flew without one, 3.5.2).
    pub magnetometer: Option<MagnetometerConfig>,
}

/// Magnetometer model settings (`[sensors.imu.magnetometer]`), in µT.
///
/// The thesis gives no magnetometer figures (it dropped the AK8963, 3.5.2); the defaults are a
/// mid-European field and the AK8963's datasheet resolution (docs/deviations.md F12).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MagnetometerConfig {
    /// The Earth field in the world frame (x, y horizontal, z up) \[µT\]. The default points its
    /// horizontal part along world x: the arena's x axis is magnetic north, which is what the
    /// observer assumes unless told the field's heading
    /// (`flight::ObserverSettings::field_heading`).
    pub field: [f64; 3],
    /// White-noise standard deviation per axis \[µT\].
    pub noise_std: [f64; 3],
    /// Hard-iron bias per axis that calibration left \[µT\].
    pub bias: [f64; 3],
}

impl Default for MagnetometerConfig {
    fn default() -> Self {
        Self {
            // About 20 µT north and 44 µT down (inclination 65°, central Europe).
            field: [20.0, 0.0, -44.0],
            // The AK8963's 16-bit resolution is 0.15 µT/LSB; its noise a few LSB.
            noise_std: [0.6; 3],
            bias: [0.0; 3],
        }
    }
}

impl Default for ImuConfig {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            gyro_noise_std: GYRO_NOISE_STD,
            gyro_bias: GYRO_BIAS,
            accel_noise_std: ACCEL_NOISE_STD,
            // Table 3.7's accelerometer means are the board's tilt on the table, not a bias.
            accel_bias: [0.0; 3],
            accel_range_g: 2.0,
            magnetometer: None,
        }
    }
}

/// UWB ranging settings (`[sensors.uwb]`).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct UwbConfig {
    /// Fix rate \[Hz\]; the plant rate must be an integer multiple.
    pub rate_hz: f64,
    /// Anchor positions \[m\], 3 to 8.
    pub anchors: Vec<[f64; 3]>,
    /// Range white-noise standard deviation \[m\].
    pub range_noise_std: f64,
    /// Probability that a whole fix is lost.
    pub dropout_probability: f64,
    /// Probability that one range of a fix is an outlier.
    pub outlier_probability: f64,
    /// Error added to an outlier range \[m\].
    pub outlier_magnitude: f64,
}

impl Default for UwbConfig {
    fn default() -> Self {
        Self {
            rate_hz: 10.0,
            // Four anchors around a 13 m × 11 m flight area, at two heights so z is observable.
            anchors: vec![
                [-5.0, -5.0, 0.5],
                [8.0, -5.0, 2.5],
                [8.0, 6.0, 0.5],
                [-5.0, 6.0, 2.5],
            ],
            // With this geometry the fixes scatter by about the raw variances of Table 4.3.
            range_noise_std: 0.1,
            dropout_probability: 0.0,
            outlier_probability: 0.0,
            outlier_magnitude: 2.0,
        }
    }
}

/// Which sensors a scenario simulates (`[sensors]`); absent tables mean "not simulated".
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    /// The IMU.
    pub imu: Option<ImuConfig>,
    /// UWB ranging.
    pub uwb: Option<UwbConfig>,
}

impl SensorConfig {
    /// Checks every value; errors name the field path.
    pub fn check(&self, plant_rate_hz: f64) -> Result<(), (String, String)> {
        let rate = |rate: f64, field: &str| -> Result<(), (String, String)> {
            let ratio = plant_rate_hz / rate;
            if !(rate.is_finite()
                && rate > 0.0
                && ratio >= 1.0
                && (ratio - ratio.round()).abs() < 1e-9 * ratio)
            {
                return Err((
                    field.to_string(),
                    format!("{rate} Hz must divide plant.rate_hz = {plant_rate_hz} Hz"),
                ));
            }
            Ok(())
        };
        let non_negative = |values: &[f64], field: &str| -> Result<(), (String, String)> {
            match values.iter().find(|v| !(v.is_finite() && **v >= 0.0)) {
                Some(v) => Err((
                    field.to_string(),
                    format!("must be finite and ≥ 0 (is {v})"),
                )),
                None => Ok(()),
            }
        };
        let finite = |values: &[f64], field: &str| -> Result<(), (String, String)> {
            match values.iter().find(|v| !v.is_finite()) {
                Some(v) => Err((field.to_string(), format!("must be finite (is {v})"))),
                None => Ok(()),
            }
        };
        if let Some(imu) = &self.imu {
            rate(imu.rate_hz, "sensors.imu.rate_hz")?;
            non_negative(&imu.gyro_noise_std, "sensors.imu.gyro_noise_std")?;
            non_negative(&imu.accel_noise_std, "sensors.imu.accel_noise_std")?;
            finite(&imu.gyro_bias, "sensors.imu.gyro_bias")?;
            finite(&imu.accel_bias, "sensors.imu.accel_bias")?;
            if !ACCEL_RANGES_G.contains(&imu.accel_range_g) {
                return Err((
                    "sensors.imu.accel_range_g".into(),
                    format!(
                        "the MPU9250 sets ±2, ±4, ±8 or ±16 g (ACCEL_FS_SEL), not {}",
                        imu.accel_range_g
                    ),
                ));
            }
            if let Some(mag) = &imu.magnetometer {
                finite(&mag.field, "sensors.imu.magnetometer.field")?;
                non_negative(&mag.noise_std, "sensors.imu.magnetometer.noise_std")?;
                finite(&mag.bias, "sensors.imu.magnetometer.bias")?;
                let horizontal = mag.field[0].hypot(mag.field[1]);
                if !(horizontal > 0.0) {
                    return Err((
                        "sensors.imu.magnetometer.field".into(),
                        "needs a horizontal component (a vertical field gives no heading)".into(),
                    ));
                }
            }
        }
        if let Some(uwb) = &self.uwb {
            rate(uwb.rate_hz, "sensors.uwb.rate_hz")?;
            if !(3..=MAX_ANCHORS).contains(&uwb.anchors.len()) {
                return Err((
                    "sensors.uwb.anchors".into(),
                    format!("3 to {MAX_ANCHORS} anchors, got {}", uwb.anchors.len()),
                ));
            }
            for (i, a) in uwb.anchors.iter().enumerate() {
                finite(a, &format!("sensors.uwb.anchors[{i}]"))?;
            }
            non_negative(&[uwb.range_noise_std, uwb.outlier_magnitude], "sensors.uwb")?;
            for (p, field) in [
                (uwb.dropout_probability, "dropout_probability"),
                (uwb.outlier_probability, "outlier_probability"),
            ] {
                if !(0.0..=1.0).contains(&p) {
                    return Err((
                        format!("sensors.uwb.{field}"),
                        format!("must be in [0, 1] (is {p})"),
                    ));
                }
            }
        }
        Ok(())
    }
}

/// One IMU sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuSample {
    /// Time \[s\].
    pub t: f64,
    /// Body angular rates \[rad/s\].
    pub gyro: Vector3<f64>,
    /// Specific force in the body frame \[m/s²\] (≈ (0, 0, g) at hover).
    pub accel: Vector3<f64>,
    /// Accelerometer axes at their range limit.
    pub accel_saturated: [bool; 3],
    /// Magnetic field in the body frame \[µT\], when the IMU has a magnetometer.
    pub mag: Option<Vector3<f64>>,
}

/// One UWB fix: ranges to the anchors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RangeSample {
    /// Time \[s\].
    pub t: f64,
    /// Number of anchors used.
    pub count: usize,
    /// Anchor positions \[m\] (first `count`).
    pub anchors: [Vector3<f64>; MAX_ANCHORS],
    /// Measured ranges \[m\] (first `count`).
    pub ranges: [f64; MAX_ANCHORS],
}

/// A measurement delivered to [`crate::Autopilot::sense`].
// Passed by reference and never stored in bulk: boxing the fix would only add an allocation.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Measurement {
    /// An IMU sample.
    Imu(ImuSample),
    /// A UWB fix.
    Ranges(RangeSample),
}
