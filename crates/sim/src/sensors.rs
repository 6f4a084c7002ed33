//! Sensor models: the MPU9250-like IMU of thesis 3.5 (Tables 3.7/3.8) and UWB ranging to fixed
//! anchors (4.2.1, Table 4.3), deterministic for a given seed.
//!
//! * IMU at `imu.rate_hz` (default 100 Hz, the thesis' sensor task): body rates plus bias and
//!   white noise; the accelerometer measures the specific force in the body frame,
//!   `f_b = Rᵀ (v̇ + g e₃)`, plus bias and noise, saturated at ±`accel_range_g`·g per axis
//!   (flagged).
//! * Magnetometer (the MPU9250's AK8963, optional `[sensors.imu.magnetometer]`): with every IMU
//!   sample, the Earth field `m_b = Rᵀ m_w` plus hard-iron bias and white noise, from a random
//!   stream of its own (so adding it leaves the gyro, accelerometer and UWB noise unchanged).
//! * UWB at `uwb.rate_hz` (default 10 Hz): the distances to every anchor plus white noise, a
//!   whole fix dropped with `dropout_probability`, one range corrupted by `outlier_magnitude`
//!   with `outlier_probability`.
//!
//! Gaussian samples come from a seeded `SmallRng` by the Box–Muller transform, one generator per
//! vehicle (seed = scenario seed, vehicle index), so runs repeat exactly.

use nalgebra::Vector3;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

pub use mission::sensors::*;

/// The sensors of one vehicle with their random generator.
#[derive(Clone, Debug)]
pub struct Sensors {
    config: SensorConfig,
    rng: SmallRng,
    /// The magnetometer's own stream: adding a magnetometer leaves the other noise unchanged.
    mag_rng: SmallRng,
    /// IMU samples produced.
    pub imu_samples: usize,
    /// UWB fixes produced (dropped ones not counted).
    pub range_fixes: usize,
    /// UWB fixes dropped.
    pub dropped_fixes: usize,
}

impl Sensors {
    /// Sensors of vehicle `vehicle` in a run seeded with `seed`.
    pub fn new(config: SensorConfig, seed: u64, vehicle: usize) -> Self {
        let stream = seed
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(vehicle as u64 + 1);
        Self {
            config,
            rng: SmallRng::seed_from_u64(stream),
            mag_rng: SmallRng::seed_from_u64(stream ^ 0x6D61_676E_6574_6F6D),
            imu_samples: 0,
            range_fixes: 0,
            dropped_fixes: 0,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &SensorConfig {
        &self.config
    }

    fn gaussian(&mut self) -> f64 {
        gaussian(&mut self.rng)
    }

    /// An IMU sample for a vehicle at `state` whose world acceleration is `acceleration`.
    pub fn imu(
        &mut self,
        t: f64,
        state: &model::State,
        acceleration: &Vector3<f64>,
        gravity: f64,
    ) -> Option<ImuSample> {
        let imu = self.config.imu.clone()?;
        let r = model::rotation::zyx(state[6], state[7], state[8]);
        let specific = r.transpose() * (acceleration + Vector3::new(0.0, 0.0, gravity));
        let limit = imu.accel_range_g * gravity;
        let mut gyro = Vector3::zeros();
        let mut accel = Vector3::zeros();
        let mut accel_saturated = [false; 3];
        for i in 0..3 {
            gyro[i] = state[9 + i] + imu.gyro_bias[i] + imu.gyro_noise_std[i] * self.gaussian();
            let a = specific[i] + imu.accel_bias[i] + imu.accel_noise_std[i] * self.gaussian();
            accel_saturated[i] = a.abs() >= limit;
            accel[i] = a.clamp(-limit, limit);
        }
        let mag = imu.magnetometer.as_ref().map(|m| {
            let body = r.transpose() * Vector3::from(m.field);
            Vector3::from_fn(|i, _| {
                body[i] + m.bias[i] + m.noise_std[i] * gaussian(&mut self.mag_rng)
            })
        });
        self.imu_samples += 1;
        Some(ImuSample {
            t,
            gyro,
            accel,
            accel_saturated,
            mag,
        })
    }

    /// A UWB fix for a vehicle at `position`, or `None` (no UWB, or the fix was dropped).
    pub fn ranges(&mut self, t: f64, position: &Vector3<f64>) -> Option<RangeSample> {
        let uwb = self.config.uwb.clone()?;
        if self.rng.random::<f64>() < uwb.dropout_probability {
            self.dropped_fixes += 1;
            return None;
        }
        let count = uwb.anchors.len().min(MAX_ANCHORS);
        let mut sample = RangeSample {
            t,
            count,
            anchors: [Vector3::zeros(); MAX_ANCHORS],
            ranges: [0.0; MAX_ANCHORS],
        };
        for i in 0..count {
            let anchor = Vector3::from(uwb.anchors[i]);
            sample.anchors[i] = anchor;
            sample.ranges[i] =
                ((position - anchor).norm() + uwb.range_noise_std * self.gaussian()).max(0.0);
        }
        if self.rng.random::<f64>() < uwb.outlier_probability {
            let which = self.rng.random_range(0..count);
            sample.ranges[which] += uwb.outlier_magnitude;
        }
        self.range_fixes += 1;
        Some(sample)
    }
}

/// A standard normal sample by the Box–Muller transform.
pub(crate) fn gaussian(rng: &mut SmallRng) -> f64 {
    // u1 in (0, 1] so the logarithm is finite.
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (2.0 * core::f64::consts::PI * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn std_of(samples: &[f64]) -> f64 {
        let mean = samples.iter().sum::<f64>() / samples.len() as f64;
        (samples.iter().map(|s| (s - mean) * (s - mean)).sum::<f64>() / (samples.len() - 1) as f64)
            .sqrt()
    }

    #[test]
    fn imu_at_hover_measures_gravity_with_table_3_7_noise_and_bias() {
        let mut sensors = Sensors::new(
            SensorConfig {
                imu: Some(ImuConfig::default()),
                uwb: None,
            },
            3,
            0,
        );
        let state = model::State::zeros();
        let samples: Vec<ImuSample> = (0..20_000)
            .map(|k| {
                sensors
                    .imu(k as f64 * 0.01, &state, &Vector3::zeros(), 9.81)
                    .unwrap()
            })
            .collect();
        for i in 0..3 {
            let gyro: Vec<f64> = samples.iter().map(|s| s.gyro[i]).collect();
            let accel: Vec<f64> = samples.iter().map(|s| s.accel[i]).collect();
            assert!(
                (std_of(&gyro) / GYRO_NOISE_STD[i] - 1.0).abs() < 0.03,
                "gyro {i}"
            );
            assert!(
                (std_of(&accel) / ACCEL_NOISE_STD[i] - 1.0).abs() < 0.03,
                "accel {i}"
            );
            let gyro_mean = gyro.iter().sum::<f64>() / gyro.len() as f64;
            assert!((gyro_mean - GYRO_BIAS[i]).abs() < 1e-4);
        }
        let az = samples.iter().map(|s| s.accel.z).sum::<f64>() / samples.len() as f64;
        assert!((az - 9.81).abs() < 1e-3);
    }

    #[test]
    fn magnetometer_reads_the_field_in_the_body_frame_without_changing_the_other_noise() {
        let imu = ImuConfig::default();
        let with_mag = ImuConfig {
            magnetometer: Some(MagnetometerConfig::default()),
            ..imu.clone()
        };
        let config = |imu: ImuConfig| SensorConfig {
            imu: Some(imu),
            uwb: None,
        };
        let (mut plain, mut marg) = (
            Sensors::new(config(imu), 4, 1),
            Sensors::new(config(with_mag), 4, 1),
        );
        // Heading 90°: the field's northern (world x) part shows on the body's −y axis.
        let mut state = model::State::zeros();
        state[8] = core::f64::consts::FRAC_PI_2;
        let mut mags = Vec::new();
        for k in 0..5000 {
            let t = k as f64 * 0.01;
            let a = plain.imu(t, &state, &Vector3::zeros(), 9.81).unwrap();
            let b = marg.imu(t, &state, &Vector3::zeros(), 9.81).unwrap();
            assert_eq!((a.gyro, a.accel, a.mag), (b.gyro, b.accel, None));
            mags.push(b.mag.unwrap());
        }
        let mean = mags.iter().sum::<Vector3<f64>>() / mags.len() as f64;
        assert!(
            (mean - Vector3::new(0.0, -20.0, -44.0)).norm() < 0.05,
            "{mean}"
        );
        let x: Vec<f64> = mags.iter().map(|m| m.x).collect();
        assert!((std_of(&x) / 0.6 - 1.0).abs() < 0.05);
    }

    #[test]
    fn a_vertical_magnetic_field_is_refused() {
        let config = SensorConfig {
            imu: Some(ImuConfig {
                magnetometer: Some(MagnetometerConfig {
                    field: [0.0, 0.0, -50.0],
                    ..MagnetometerConfig::default()
                }),
                ..ImuConfig::default()
            }),
            uwb: None,
        };
        let (field, _) = config.check(1000.0).unwrap_err();
        assert_eq!(field, "sensors.imu.magnetometer.field");
    }

    #[test]
    fn accelerometer_saturates_at_two_g() {
        let mut sensors = Sensors::new(
            SensorConfig {
                imu: Some(ImuConfig::default()),
                uwb: None,
            },
            0,
            0,
        );
        let s = sensors
            .imu(
                0.0,
                &model::State::zeros(),
                &Vector3::new(30.0, 0.0, 0.0),
                9.81,
            )
            .unwrap();
        assert!(s.accel_saturated[0] && !s.accel_saturated[2]);
        assert_eq!(s.accel.x, 2.0 * 9.81);
    }

    #[test]
    fn ranges_have_the_configured_noise_dropouts_and_outliers() {
        let config = UwbConfig {
            dropout_probability: 0.2,
            ..UwbConfig::default()
        };
        let mut sensors = Sensors::new(
            SensorConfig {
                imu: None,
                uwb: Some(config.clone()),
            },
            1,
            2,
        );
        let p = Vector3::new(1.0, 2.0, 1.5);
        let fixes: Vec<RangeSample> = (0..5000)
            .filter_map(|k| sensors.ranges(k as f64 * 0.1, &p))
            .collect();
        let dropped = sensors.dropped_fixes as f64 / 5000.0;
        assert!((dropped - 0.2).abs() < 0.02, "dropout rate {dropped}");
        let errors: Vec<f64> = fixes
            .iter()
            .map(|f| f.ranges[0] - (p - Vector3::from(config.anchors[0])).norm())
            .collect();
        assert!((std_of(&errors) / config.range_noise_std - 1.0).abs() < 0.05);
        let with_outliers = UwbConfig {
            outlier_probability: 1.0,
            range_noise_std: 0.0,
            ..UwbConfig::default()
        };
        let mut sensors = Sensors::new(
            SensorConfig {
                imu: None,
                uwb: Some(with_outliers),
            },
            1,
            0,
        );
        let fix = sensors.ranges(0.0, &p).unwrap();
        let shifted = (0..fix.count)
            .filter(|&i| (fix.ranges[i] - (p - fix.anchors[i]).norm()).abs() > 1.0)
            .count();
        assert_eq!(shifted, 1);
    }

    #[test]
    fn same_seed_same_samples_other_vehicle_other_samples() {
        let config = SensorConfig {
            imu: Some(ImuConfig::default()),
            uwb: Some(UwbConfig::default()),
        };
        let take = |vehicle| {
            let mut s = Sensors::new(config.clone(), 7, vehicle);
            (
                s.imu(0.0, &model::State::zeros(), &Vector3::zeros(), 9.81),
                s.ranges(0.0, &Vector3::zeros()),
            )
        };
        assert_eq!(take(0), take(0));
        assert_ne!(take(0), take(1));
    }

    #[test]
    fn bad_sensor_settings_name_the_field() {
        let config = SensorConfig {
            imu: Some(ImuConfig {
                rate_hz: 300.0,
                ..ImuConfig::default()
            }),
            uwb: None,
        };
        assert_eq!(config.check(400.0).unwrap_err().0, "sensors.imu.rate_hz");
        let config = SensorConfig {
            imu: None,
            uwb: Some(UwbConfig {
                anchors: vec![[0.0; 3]; 2],
                ..UwbConfig::default()
            }),
        };
        assert_eq!(config.check(400.0).unwrap_err().0, "sensors.uwb.anchors");
        let config = SensorConfig {
            imu: None,
            uwb: Some(UwbConfig {
                dropout_probability: 1.5,
                ..UwbConfig::default()
            }),
        };
        assert_eq!(
            config.check(400.0).unwrap_err().0,
            "sensors.uwb.dropout_probability"
        );
    }
}
