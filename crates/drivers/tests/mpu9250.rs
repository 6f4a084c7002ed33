//! MPU-9250 driver against recorded I²C transactions. Register addresses and values are written
//! out from the MPU-9250 Register Map rev. 1.6 (register number in decimal in the comments) and
//! the Product Specification rev. 1.1 (sensitivities), not taken from the driver's constants.

use drivers::mpu9250::{
    AccelRange, AxisMap, CalibrationError, CalibrationSettings, Config, ConfigError, Dlpf, Error,
    GyroRange, Mpu9250, RawSample, RestCalibrator, Sample, SignedAxis, Variant,
};
use embedded_hal::i2c::{ErrorKind, NoAcknowledgeSource};
use embedded_hal_mock::eh1::delay::{CheckedDelay, NoopDelay, Transaction as D};
use embedded_hal_mock::eh1::i2c::{Mock, Transaction as T};

const ADDR: u8 = 0x68;
const G: f64 = 9.81;
const DEG: f64 = core::f64::consts::PI / 180.0;

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

/// The default configuration's init sequence (±500 °/s, ±2 g, DLPF 41 Hz, 100 Hz).
fn init_default(addr: u8, who_am_i: u8) -> Vec<T> {
    vec![
        T::write_read(addr, vec![0x75], vec![who_am_i]), // WHO_AM_I (117)
        T::write(addr, vec![0x6B, 0x80]),                // PWR_MGMT_1 (107): H_RESET
        T::write(addr, vec![0x6B, 0x01]), // PWR_MGMT_1: SLEEP = 0, CLKSEL = 1 (auto/PLL)
        T::write(addr, vec![0x6C, 0x00]), // PWR_MGMT_2 (108): all accel/gyro axes enabled
        T::write(addr, vec![0x1A, 0x03]), // CONFIG (26): DLPF_CFG = 3 (gyro 41 Hz)
        T::write(addr, vec![0x19, 0x09]), // SMPLRT_DIV (25): 1 kHz / (1 + 9) = 100 Hz
        T::write(addr, vec![0x1B, 0x08]), // GYRO_CONFIG (27): GYRO_FS_SEL = 01 (±500), FCHOICE_B = 00
        T::write(addr, vec![0x1C, 0x00]), // ACCEL_CONFIG (28): ACCEL_FS_SEL = 00 (±2 g)
        T::write(addr, vec![0x1D, 0x03]), // ACCEL_CONFIG 2 (29): A_DLPF_CFG = 3 (44.8 Hz)
    ]
}

/// One burst read of ACCEL_XOUT_H (59) … GYRO_ZOUT_L (72), big-endian words.
fn burst(accel: [i16; 3], temp: i16, gyro: [i16; 3]) -> T {
    let mut b = Vec::with_capacity(14);
    for w in accel.iter().chain([temp].iter()).chain(gyro.iter()) {
        b.extend_from_slice(&w.to_be_bytes());
    }
    T::write_read(ADDR, vec![0x3B], b)
}

fn ready(config: Config, extra: Vec<T>) -> (Mpu9250<Mock>, Mock) {
    let mut tx = init_default(ADDR, 0x71);
    tx.extend(extra);
    let mock = Mock::new(&tx);
    let mut imu = Mpu9250::new(mock.clone(), ADDR, config);
    assert_eq!(imu.init(&mut NoopDelay::new()), Ok(Variant::Mpu9250));
    (imu, mock)
}

#[test]
fn init_follows_the_register_map_with_the_datasheet_waits() {
    let mut mock = Mock::new(&init_default(ADDR, 0x71));
    let mut delay = CheckedDelay::new(&[
        D::delay_ms(100), // after H_RESET: start-up time for register read/write, 100 ms max
        D::delay_ms(50),  // after wake: gyro start-up 35 ms typical
    ]);
    let mut imu = Mpu9250::new(mock.clone(), ADDR, Config::default());
    assert_eq!(imu.variant(), None);
    assert_eq!(imu.init(&mut delay), Ok(Variant::Mpu9250));
    assert_eq!(imu.variant(), Some(Variant::Mpu9250));
    delay.done();
    mock.done();
}

#[test]
fn mpu9255_is_accepted_and_reported_with_other_ranges() {
    let a = 0x69; // AD0 high
    let tx = [
        T::write_read(a, vec![0x75], vec![0x73]), // WHO_AM_I = 0x73: MPU-9255
        T::write(a, vec![0x6B, 0x80]),            // PWR_MGMT_1: H_RESET
        T::write(a, vec![0x6B, 0x01]),            // PWR_MGMT_1: CLKSEL = 1
        T::write(a, vec![0x6C, 0x00]),            // PWR_MGMT_2
        T::write(a, vec![0x1A, 0x01]),            // CONFIG: DLPF_CFG = 1 (184 Hz)
        T::write(a, vec![0x19, 0x04]),            // SMPLRT_DIV = 4: 200 Hz
        T::write(a, vec![0x1B, 0x18]),            // GYRO_CONFIG: GYRO_FS_SEL = 11 (±2000)
        T::write(a, vec![0x1C, 0x08]),            // ACCEL_CONFIG: ACCEL_FS_SEL = 01 (±4 g)
        T::write(a, vec![0x1D, 0x01]),            // ACCEL_CONFIG 2: A_DLPF_CFG = 1
    ];
    let mut mock = Mock::new(&tx);
    let config = Config {
        gyro_range: GyroRange::Dps2000,
        accel_range: AccelRange::G4,
        dlpf: Dlpf::Hz184,
        sample_rate_divider: 4,
        ..Config::default()
    };
    assert_eq!(config.sample_rate_hz(), 200.0);
    assert_eq!(config.sample_period_us(), 5000);
    let mut imu = Mpu9250::new(mock.clone(), a, config);
    assert_eq!(imu.init(&mut NoopDelay::new()), Ok(Variant::Mpu9255));
    mock.done();
}

#[test]
fn wrong_who_am_i_is_refused_and_nothing_else_is_written() {
    // 0x70 is the MPU-6500 (no magnetometer): not this part.
    let mut mock = Mock::new(&[T::write_read(ADDR, vec![0x75], vec![0x70])]);
    let mut imu = Mpu9250::new(mock.clone(), ADDR, Config::default());
    assert_eq!(
        imu.init(&mut NoopDelay::new()),
        Err(Error::UnknownDevice { who_am_i: 0x70 })
    );
    assert_eq!(imu.variant(), None);
    // Not initialised: no read goes to the bus.
    assert_eq!(imu.read(), Err(Error::NotInitialised));
    mock.done();
}

#[test]
fn address_nack_is_a_typed_bus_error() {
    let nack = ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address);
    let mut mock = Mock::new(&[T::write_read(ADDR, vec![0x75], vec![0x00]).with_error(nack)]);
    let mut imu = Mpu9250::new(mock.clone(), ADDR, Config::default());
    let e = imu.init(&mut NoopDelay::new()).unwrap_err();
    assert_eq!(e, Error::I2c(nack));
    assert!(e.is_nack());
    assert!(!Error::<ErrorKind>::NotInitialised.is_nack());
    mock.done();
}

#[test]
fn nack_during_configuration_stops_init_and_leaves_it_uninitialised() {
    let nack = ErrorKind::NoAcknowledge(NoAcknowledgeSource::Data);
    let mut mock = Mock::new(&[
        T::write_read(ADDR, vec![0x75], vec![0x71]),
        T::write(ADDR, vec![0x6B, 0x80]).with_error(nack), // PWR_MGMT_1 H_RESET not acknowledged
    ]);
    let mut imu = Mpu9250::new(mock.clone(), ADDR, Config::default());
    assert_eq!(imu.init(&mut NoopDelay::new()), Err(Error::I2c(nack)));
    assert_eq!(imu.variant(), None);
    mock.done();
}

#[test]
fn a_divider_below_100_hz_is_refused_before_any_bus_traffic() {
    let mut mock = Mock::new(&[]);
    let config = Config {
        sample_rate_divider: 10, // 1000 / 11 = 90.9 Hz
        ..Config::default()
    };
    let mut imu = Mpu9250::new(mock.clone(), ADDR, config);
    assert_eq!(
        imu.init(&mut NoopDelay::new()),
        Err(Error::Config(ConfigError::SampleRateTooLow { divider: 10 }))
    );
    let bad_g = Config {
        gravity: f64::NAN,
        ..Config::default()
    };
    assert_eq!(bad_g.validate(), Err(ConfigError::Gravity));
    mock.done();
}

#[test]
fn burst_read_converts_to_si_units() {
    #[rustfmt::skip]
    let bytes = vec![
        0x40, 0x00, // ACCEL_XOUT = 16384 = +1 g at ±2 g (16384 LSB/g)
        0xE0, 0x00, // ACCEL_YOUT = -8192 = -0.5 g
        0x00, 0x00, // ACCEL_ZOUT = 0
        0x0D, 0x0B, // TEMP_OUT = 3339: 3339 / 333.87 + 21 = 31.0009 °C
        0x02, 0x8F, // GYRO_XOUT = 655 = 10 °/s at ±500 °/s (65.5 LSB/(°/s))
        0xF3, 0x35, // GYRO_YOUT = -3275 = -50 °/s
        0x00, 0x00, // GYRO_ZOUT = 0
    ];
    let (mut imu, mut mock) = ready(
        Config::default(),
        vec![T::write_read(ADDR, vec![0x3B], bytes)],
    );
    let s = imu.read().unwrap();
    assert!(close(s.accel[0], G, 1e-12), "{:?}", s.accel);
    assert!(close(s.accel[1], -0.5 * G, 1e-12));
    assert_eq!(s.accel[2], 0.0);
    assert!(close(s.temperature_c, 31.0009, 1e-4), "{}", s.temperature_c);
    assert!(close(s.gyro[0], 10.0 * DEG, 1e-12), "{:?}", s.gyro);
    assert!(close(s.gyro[1], -50.0 * DEG, 1e-12));
    assert_eq!(s.gyro[2], 0.0);
    assert!(!s.saturated());
    mock.done();
}

#[test]
fn two_thousand_dps_uses_16_4_lsb_per_dps() {
    let config = Config {
        gyro_range: GyroRange::Dps2000,
        ..Config::default()
    };
    let raw = RawSample {
        accel: [0, 0, 16384],
        temperature: 0,
        gyro: [164, -1640, 0],
    };
    let s = Sample::from_raw(&raw, &config, &[0.0; 3]);
    assert!(close(s.gyro[0], 10.0 * DEG, 1e-12));
    assert!(close(s.gyro[1], -100.0 * DEG, 1e-12));
    assert_eq!(s.temperature_c, 21.0); // TEMP_OUT = 0 ↔ 21 °C
    assert!(close(s.accel[2], G, 1e-12));
}

#[test]
fn full_scale_readings_are_flagged_as_saturated() {
    #[rustfmt::skip]
    let bytes = vec![
        0x7F, 0xFF, // ACCEL_XOUT = +32767: at +2 g full scale
        0x00, 0x10, // ACCEL_YOUT = 16
        0x80, 0x01, // ACCEL_ZOUT = -32767: one LSB inside the range, not flagged
        0x00, 0x00, // TEMP_OUT
        0x00, 0x00, // GYRO_XOUT
        0x12, 0x34, // GYRO_YOUT
        0x80, 0x00, // GYRO_ZOUT = -32768: at -500 °/s full scale
    ];
    let (mut imu, mut mock) = ready(
        Config::default(),
        vec![T::write_read(ADDR, vec![0x3B], bytes)],
    );
    let s = imu.read().unwrap();
    assert_eq!(s.accel_saturated, [true, false, false]);
    assert_eq!(s.gyro_saturated, [false, false, true]);
    assert!(s.saturated());
    assert!(close(s.accel[0], 32767.0 / 16384.0 * G, 1e-12));
    mock.done();
}

#[test]
fn axis_map_moves_values_signs_and_saturation_flags() {
    // Sensor turned +90° about z on the frame: body x = sensor y, body y = −sensor x.
    let axes = AxisMap::new([SignedAxis::PosY, SignedAxis::NegX, SignedAxis::PosZ]).unwrap();
    let config = Config {
        axes,
        ..Config::default()
    };
    let raw = RawSample {
        accel: [16384, i16::MAX, -16384],
        temperature: 0,
        gyro: [655, 0, -655],
    };
    let s = Sample::from_raw(&raw, &config, &[0.0; 3]);
    assert!(close(s.accel[0], 32767.0 / 16384.0 * G, 1e-12));
    assert!(close(s.accel[1], -G, 1e-12));
    assert!(close(s.accel[2], -G, 1e-12));
    assert_eq!(s.accel_saturated, [true, false, false]);
    assert!(close(s.gyro[0], 0.0, 1e-12));
    assert!(close(s.gyro[1], -10.0 * DEG, 1e-12));
    assert!(close(s.gyro[2], -10.0 * DEG, 1e-12));
    assert_eq!(AxisMap::default(), AxisMap::IDENTITY);
}

#[test]
fn axis_map_refuses_reflections_and_repeated_axes() {
    use SignedAxis::*;
    // Upside down (180° about x) is a rotation.
    assert!(AxisMap::new([PosX, NegY, NegZ]).is_ok());
    assert!(AxisMap::new([PosZ, PosX, PosY]).is_ok()); // cyclic
    // A single sign flip or a swap is a reflection.
    assert_eq!(
        AxisMap::new([NegX, PosY, PosZ]),
        Err(ConfigError::AxisMapNotRotation)
    );
    assert_eq!(
        AxisMap::new([PosY, PosX, PosZ]),
        Err(ConfigError::AxisMapNotRotation)
    );
    assert_eq!(
        AxisMap::new([PosX, NegX, PosZ]),
        Err(ConfigError::AxisMapNotRotation)
    );
}

/// Rest data: ±1 LSB jitter on every axis around a gyro bias of (20, −10, 5) LSB and a level
/// accelerometer at 1 g.
fn rest_samples(n: usize) -> Vec<T> {
    (0..n)
        .map(|i| {
            let j = if i % 2 == 0 { 1 } else { -1 };
            burst([j, -j, 16384 + j], 100, [20 + j, -10 - j, 5])
        })
        .collect()
}

#[test]
fn calibration_at_rest_stores_the_mean_gyro_as_bias() {
    let n = 20;
    let (mut imu, mut mock) = ready(Config::default(), rest_samples(n));
    // One sample period (100 Hz → 10 ms) between consecutive reads.
    let waits: Vec<D> = (1..n).map(|_| D::delay_us(10_000)).collect();
    let mut delay = CheckedDelay::new(&waits);
    let settings = CalibrationSettings {
        samples: n as u16,
        ..CalibrationSettings::default()
    };
    let cal = imu.calibrate(&mut delay, &settings).unwrap();
    let lsb = DEG / 65.5;
    assert!(close(cal.gyro_bias[0], 20.0 * lsb, 1e-12), "{:?}", cal);
    assert!(close(cal.gyro_bias[1], -10.0 * lsb, 1e-12));
    assert!(close(cal.gyro_bias[2], 5.0 * lsb, 1e-12));
    assert!(close(cal.accel_mean[2], G, 1e-12));
    assert_eq!(cal.samples, 20);
    assert!(cal.gyro_variance[2] == 0.0 && cal.gyro_variance[0] > 0.0);
    assert_eq!(imu.gyro_bias(), cal.gyro_bias);
    delay.done();
    mock.done();

    // Subsequent reads have the bias removed.
    mock.update_expectations(&[burst([0, 0, 16384], 0, [20, -10, 5 + 655])]);
    let s = imu.read().unwrap();
    assert!(close(s.gyro[0], 0.0, 1e-12) && close(s.gyro[1], 0.0, 1e-12));
    assert!(close(s.gyro[2], 10.0 * DEG, 1e-12));
    mock.done();
}

#[test]
fn calibration_refuses_a_moving_vehicle_and_keeps_no_bias() {
    let n = 20;
    // Gyro z swinging ±3000 LSB (±0.8 rad/s): variance ≈ 0.64 (rad/s)² ≫ 1e-4.
    let moving: Vec<T> = (0..n)
        .map(|i| {
            let z = if i % 2 == 0 { 3000 } else { -3000 };
            burst([0, 0, 16384], 0, [20, 0, z])
        })
        .collect();
    let (mut imu, mut mock) = ready(Config::default(), moving);
    imu.set_gyro_bias([0.1, 0.1, 0.1]);
    let settings = CalibrationSettings {
        samples: n as u16,
        ..CalibrationSettings::default()
    };
    match imu.calibrate(&mut NoopDelay::new(), &settings) {
        Err(Error::Calibration(CalibrationError::NotAtRest {
            gyro_variance,
            accel_variance,
        })) => {
            assert!(gyro_variance > 0.5, "{gyro_variance}");
            assert_eq!(accel_variance, 0.0);
        }
        other => panic!("expected NotAtRest, got {other:?}"),
    }
    assert_eq!(imu.gyro_bias(), [0.0; 3]);
    mock.done();
}

#[test]
fn calibration_refuses_an_accelerometer_magnitude_far_from_g() {
    let n = 10;
    // 8192 LSB at ±2 g = 0.5 g: wrong range or a broken sensor.
    let tx: Vec<T> = (0..n).map(|_| burst([0, 0, 8192], 0, [0, 0, 0])).collect();
    let (mut imu, mut mock) = ready(Config::default(), tx);
    let settings = CalibrationSettings {
        samples: n as u16,
        ..CalibrationSettings::default()
    };
    assert_eq!(
        imu.calibrate(&mut NoopDelay::new(), &settings),
        Err(Error::Calibration(CalibrationError::GravityMismatch {
            measured: 0.5 * G,
            expected: G,
        }))
    );
    mock.done();
}

#[test]
fn calibration_refuses_saturated_samples() {
    let mut tx = rest_samples(4);
    tx.push(burst([0, 0, 16384], 0, [i16::MAX, 0, 0])); // GYRO_XOUT at full scale
    let (mut imu, mut mock) = ready(Config::default(), tx);
    let settings = CalibrationSettings {
        samples: 5,
        ..CalibrationSettings::default()
    };
    assert_eq!(
        imu.calibrate(&mut NoopDelay::new(), &settings),
        Err(Error::Calibration(CalibrationError::Saturated))
    );
    mock.done();
}

#[test]
fn rest_calibrator_checks_settings_and_sample_count() {
    let few = CalibrationSettings {
        samples: 1,
        ..CalibrationSettings::default()
    };
    assert_eq!(
        RestCalibrator::new(few, G),
        Err(ConfigError::CalibrationSettings)
    );
    let nan = CalibrationSettings {
        gyro_variance_max: f64::NAN,
        ..CalibrationSettings::default()
    };
    assert_eq!(nan.validate(), Err(ConfigError::CalibrationSettings));
    let mut cal = RestCalibrator::new(CalibrationSettings::default(), G).unwrap();
    let at_rest = Sample {
        accel: [0.0, 0.0, G],
        ..Sample::default()
    };
    cal.push(&at_rest);
    assert_eq!(
        cal.finish(),
        Err(CalibrationError::TooFewSamples {
            needed: 200,
            have: 1
        })
    );
    for _ in 1..200 {
        cal.push(&at_rest);
    }
    assert_eq!(cal.count(), 200);
    assert_eq!(cal.finish().unwrap().gyro_bias, [0.0; 3]);
    // A NaN sample poisons the variance and is refused, never accepted.
    cal.push(&Sample {
        gyro: [f64::NAN, 0.0, 0.0],
        ..at_rest
    });
    assert!(matches!(
        cal.finish(),
        Err(CalibrationError::NotAtRest { .. })
    ));
}

#[test]
fn calibrate_before_init_touches_no_bus() {
    let mut mock = Mock::new(&[]);
    let mut imu = Mpu9250::new(mock.clone(), ADDR, Config::default());
    assert_eq!(
        imu.calibrate(&mut NoopDelay::new(), &CalibrationSettings::default()),
        Err(Error::NotInitialised)
    );
    let _bus: Mock = imu.release();
    mock.done();
}
