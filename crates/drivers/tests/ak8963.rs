//! AK8963 driver against recorded I²C transactions. Register addresses and values are written out
//! from the AK8963 data sheet and the MPU-9250 Register Map rev. 1.6, and the expected µT are
//! worked out by hand from the data sheet's sensitivity (0.15 µT/LSB at 16 bit, 0.6 at 14 bit) and
//! adjustment formula, not taken from the driver's constants.

use drivers::ak8963::{Adjustment, Ak8963, Config, ConfigError, Error, Rate, RawSample, Sample};
use drivers::mpu9250::{self, AxisMap, Mpu9250, SignedAxis, Variant};
use embedded_hal::i2c::{ErrorKind, NoAcknowledgeSource};
use embedded_hal_mock::eh1::delay::{CheckedDelay, NoopDelay, Transaction as D};
use embedded_hal_mock::eh1::i2c::{Mock, Transaction as T};

const MAG: u8 = 0x0C;
const IMU: u8 = 0x68;

fn close3(a: [f64; 3], b: [f64; 3]) -> bool {
    a.iter().zip(&b).all(|(x, y)| (x - y).abs() <= 1e-9)
}

/// The init sequence with `asa` in the fuse ROM and `cntl1` as the final mode.
fn init_tx(asa: [u8; 3], cntl1: u8) -> Vec<T> {
    vec![
        T::write_read(MAG, vec![0x00], vec![0x48]), // WIA: AKM device id
        T::write(MAG, vec![0x0B, 0x01]),            // CNTL2: SRST
        T::write(MAG, vec![0x0A, 0x00]),            // CNTL1: power-down
        T::write(MAG, vec![0x0A, 0x0F]),            // CNTL1: fuse-ROM access
        T::write_read(MAG, vec![0x10], asa.to_vec()), // ASAX, ASAY, ASAZ
        T::write(MAG, vec![0x0A, 0x00]),            // CNTL1: power-down
        T::write(MAG, vec![0x0A, cntl1]),           // CNTL1: BIT = 1 (16 bit) | continuous mode
    ]
}

/// One burst read ST1 (0x02) … ST2 (0x09), little-endian data words.
fn burst(st1: u8, field: [i16; 3], st2: u8) -> T {
    let mut b = vec![st1];
    for w in field {
        b.extend_from_slice(&w.to_le_bytes());
    }
    b.push(st2);
    T::write_read(MAG, vec![0x02], b)
}

/// ASAX = 176 → (176 − 128)·0.5/128 + 1 = 1.1875; ASAY = 128 → 1; ASAZ = 64 → 0.75.
const ASA: [u8; 3] = [176, 128, 64];

fn ready(config: Config, extra: Vec<T>) -> (Ak8963<Mock>, Mock) {
    let mut tx = init_tx(ASA, 0x16);
    tx.extend(extra);
    let mock = Mock::new(&tx);
    let mut mag = Ak8963::new(mock.clone(), config);
    assert_eq!(mag.init(&mut NoopDelay::new()), Ok(Adjustment::new(ASA)));
    (mag, mock)
}

#[test]
fn init_writes_the_registers_in_order_with_the_waits_and_reads_the_fuse_rom() {
    let mut mock = Mock::new(&init_tx(ASA, 0x16)); // 0x16: BIT = 1, MODE = 0110 (100 Hz)
    let mut delay = CheckedDelay::new(&[
        D::delay_us(1000), // after SRST
        D::delay_us(100),  // after power-down: ≥ 100 µs before the next mode
        D::delay_us(100),  // after fuse-ROM access
        D::delay_us(100),  // after power-down
    ]);
    let mut mag = Ak8963::new(mock.clone(), Config::default());
    assert_eq!(mag.adjustment(), None);
    let adj = mag.init(&mut delay).unwrap();
    assert_eq!(adj.asa(), ASA);
    assert_eq!(mag.adjustment(), Some(adj));
    assert!(close3(adj.factors(), [1.1875, 1.0, 0.75]));
    delay.done();
    mock.done();
}

#[test]
fn eight_hz_is_continuous_mode_1() {
    let mut mock = Mock::new(&init_tx([128; 3], 0x12)); // BIT = 1, MODE = 0010 (8 Hz)
    let config = Config {
        rate: Rate::Hz8,
        ..Config::default()
    };
    let mut mag = Ak8963::new(mock.clone(), config);
    assert_eq!(mag.init(&mut NoopDelay::new()), Ok(Adjustment::UNITY));
    mock.done();
}

#[test]
fn adjustment_spans_half_to_one_and_a_half() {
    assert!(close3(
        Adjustment::new([0, 128, 255]).factors(),
        [0.5, 1.0, 1.49609375]
    ));
    assert_eq!(Adjustment::default(), Adjustment::UNITY);
}

#[test]
fn sample_converts_to_microtesla_in_the_mpu_frame_with_the_identity_map() {
    // AK8963 raw (x, y, z) = (1000, −2000, 400) LSB at 16 bit (ST2.BITM = 1):
    // x: 1000·0.15·1.1875 = 178.125 µT, y: −2000·0.15·1 = −300 µT, z: 400·0.15·0.75 = 45 µT.
    // MPU accel/gyro frame = (m_y, m_x, −m_z) = (−300, 178.125, −45); identity: body = MPU.
    let (mut mag, mut mock) = ready(
        Config::default(),
        vec![burst(0x01, [1000, -2000, 400], 0x10)],
    );
    let s = mag.read().unwrap().unwrap();
    assert!(close3(s.field, [-300.0, 178.125, -45.0]), "{:?}", s.field);
    assert!(!s.overrun);
    mock.done();
}

#[test]
fn sample_follows_a_rotated_axis_map_then_hard_and_soft_iron() {
    // Body x = MPU −y, body y = MPU +x, body z = MPU +z (90° about z).
    let axes = AxisMap::new([SignedAxis::NegY, SignedAxis::PosX, SignedAxis::PosZ]).unwrap();
    // MPU frame (−300, 178.125, −45) → body (−178.125, −300, −45).
    let (mut mag, mut mock) = ready(
        Config {
            axes,
            ..Config::default()
        },
        vec![
            burst(0x01, [1000, -2000, 400], 0x10),
            burst(0x03, [1000, -2000, 400], 0x10), // DRDY and DOR
        ],
    );
    let s = mag.read().unwrap().unwrap();
    assert!(close3(s.field, [-178.125, -300.0, -45.0]), "{:?}", s.field);
    // Hard iron (10, −20, 5) µT, soft iron (1, 2, 0.5):
    // ((−178.125 − 10)·1, (−300 + 20)·2, (−45 − 5)·0.5) = (−188.125, −560, −25).
    mag.set_iron_calibration([10.0, -20.0, 5.0], [1.0, 2.0, 0.5])
        .unwrap();
    let s = mag.read().unwrap().unwrap();
    assert!(close3(s.field, [-188.125, -560.0, -25.0]), "{:?}", s.field);
    assert!(s.overrun);
    mock.done();
}

#[test]
fn magnetometer_and_accelerometer_agree_in_the_body_frame() {
    // A vector along the MPU's +x axis reads +y on the AK8963 (and MPU +z is AK8963 −z).
    let axes = AxisMap::new([SignedAxis::PosZ, SignedAxis::NegY, SignedAxis::PosX]).unwrap();
    let imu_config = mpu9250::Config {
        axes,
        ..mpu9250::Config::default()
    };
    let mag_config = Config {
        axes,
        ..Config::default()
    };
    for (accel_raw, mag_raw) in [
        ([16384, 0, 0], [0, 1000, 0]),  // along MPU +x
        ([0, 16384, 0], [1000, 0, 0]),  // along MPU +y
        ([0, 0, 16384], [0, 0, -1000]), // along MPU +z
    ] {
        let a = mpu9250::Sample::from_raw(
            &mpu9250::RawSample {
                accel: accel_raw,
                ..Default::default()
            },
            &imu_config,
            &[0.0; 3],
        );
        let m = Sample::from_raw(
            &RawSample {
                st1: 0x01,
                field: mag_raw,
                st2: 0x10,
            },
            &Adjustment::UNITY,
            &mag_config,
        );
        let a_unit = a.accel.map(|x| x / 9.81);
        let m_unit = m.field.map(|x| x / 150.0);
        assert!(close3(a_unit, m_unit), "{a_unit:?} vs {m_unit:?}");
    }
}

#[test]
fn fourteen_bit_output_uses_0_6_microtesla_per_lsb() {
    // ST2.BITM = 0: 14-bit words. AK (100, 0, 0), ASAX = 176: 100·0.6·1.1875 = 71.25 µT → MPU y.
    let (mut mag, mut mock) = ready(Config::default(), vec![burst(0x01, [100, 0, 0], 0x00)]);
    let s = mag.read().unwrap().unwrap();
    assert!(close3(s.field, [0.0, 71.25, 0.0]), "{:?}", s.field);
    mock.done();
}

#[test]
fn no_data_ready_is_none() {
    let (mut mag, mut mock) = ready(
        Config::default(),
        vec![burst(0x00, [1000, 1000, 1000], 0x10)],
    );
    assert_eq!(mag.read(), Ok(None));
    mock.done();
}

#[test]
fn magnetic_overflow_is_a_typed_error_not_a_value() {
    let (mut mag, mut mock) = ready(
        Config::default(),
        vec![
            burst(0x01, [32000, 32000, 32000], 0x18), // HOFL | BITM
            burst(0x01, [0, 0, 0], 0x10),             // the next sample is fine again
        ],
    );
    assert_eq!(mag.read(), Err(Error::MagneticOverflow));
    assert_eq!(mag.read().unwrap().unwrap().field, [0.0; 3]);
    mock.done();
}

#[test]
fn wrong_wia_is_refused_and_nothing_else_is_written() {
    // 0x71 is the MPU-9250's WHO_AM_I: the wrong chip answering.
    let mut mock = Mock::new(&[T::write_read(MAG, vec![0x00], vec![0x71])]);
    let mut mag = Ak8963::new(mock.clone(), Config::default());
    assert_eq!(
        mag.init(&mut NoopDelay::new()),
        Err(Error::UnknownDevice { wia: 0x71 })
    );
    assert_eq!(mag.adjustment(), None);
    // Not initialised: no read goes to the bus.
    assert_eq!(mag.read(), Err(Error::NotInitialised));
    mock.done();
}

#[test]
fn address_nack_is_a_typed_bus_error() {
    // Nothing at 0x0C: the MPU's bypass is off.
    let nack = ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address);
    let mut mock = Mock::new(&[T::write_read(MAG, vec![0x00], vec![0x00]).with_error(nack)]);
    let mut mag = Ak8963::new(mock.clone(), Config::default());
    let e = mag.init(&mut NoopDelay::new()).unwrap_err();
    assert_eq!(e, Error::I2c(nack));
    assert!(e.is_nack());
    assert!(!Error::<ErrorKind>::MagneticOverflow.is_nack());
    mock.done();
}

#[test]
fn bus_error_during_init_leaves_it_uninitialised_and_during_read_is_propagated() {
    let nack = ErrorKind::NoAcknowledge(NoAcknowledgeSource::Data);
    let mut tx = init_tx(ASA, 0x16);
    tx[4] = T::write_read(MAG, vec![0x10], vec![0; 3]).with_error(nack); // ASA read fails
    let mut mock = Mock::new(&tx[..5]);
    let mut mag = Ak8963::new(mock.clone(), Config::default());
    assert_eq!(mag.init(&mut NoopDelay::new()), Err(Error::I2c(nack)));
    assert_eq!(mag.adjustment(), None);
    mock.done();

    let arb = ErrorKind::ArbitrationLoss;
    let (mut mag, mut mock) = ready(
        Config::default(),
        vec![burst(0x01, [0, 0, 0], 0x10).with_error(arb)],
    );
    assert_eq!(mag.read(), Err(Error::I2c(arb)));
    mock.done();
}

#[test]
fn invalid_iron_calibration_is_refused_before_any_bus_traffic() {
    let mut mock = Mock::new(&[]);
    for (config, e) in [
        (
            Config {
                hard_iron: [0.0, f64::NAN, 0.0],
                ..Config::default()
            },
            ConfigError::HardIron,
        ),
        (
            Config {
                soft_iron: [1.0, 1.0, 0.0],
                ..Config::default()
            },
            ConfigError::SoftIron,
        ),
        (
            Config {
                soft_iron: [-1.0, 1.0, 1.0],
                ..Config::default()
            },
            ConfigError::SoftIron,
        ),
    ] {
        let mut mag = Ak8963::new(mock.clone(), config);
        assert_eq!(mag.init(&mut NoopDelay::new()), Err(Error::Config(e)));
    }
    assert_eq!(Config::default().validate(), Ok(()));
    let mut mag = Ak8963::new(mock.clone(), Config::default());
    assert_eq!(
        mag.set_iron_calibration([0.0; 3], [1.0, f64::INFINITY, 1.0]),
        Err(ConfigError::SoftIron)
    );
    assert_eq!(mag.config().soft_iron, [1.0; 3]);
    mock.done();
}

#[test]
fn mpu_bypass_then_magnetometer_on_one_bus() {
    // MPU-9250 init (default config), INT_PIN_CFG (55) = BYPASS_EN, then the AK8963 at 0x0C.
    let mut tx = vec![
        T::write_read(IMU, vec![0x75], vec![0x71]), // WHO_AM_I
        T::write(IMU, vec![0x6B, 0x80]),            // PWR_MGMT_1: H_RESET
        T::write(IMU, vec![0x6B, 0x01]),            // PWR_MGMT_1: CLKSEL = 1
        T::write(IMU, vec![0x6C, 0x00]),            // PWR_MGMT_2
        T::write(IMU, vec![0x1A, 0x03]),            // CONFIG
        T::write(IMU, vec![0x19, 0x09]),            // SMPLRT_DIV
        T::write(IMU, vec![0x1B, 0x08]),            // GYRO_CONFIG
        T::write(IMU, vec![0x1C, 0x00]),            // ACCEL_CONFIG
        T::write(IMU, vec![0x1D, 0x03]),            // ACCEL_CONFIG 2
        T::write(IMU, vec![0x37, 0x02]),            // INT_PIN_CFG: BYPASS_EN (bit 1)
    ];
    tx.extend(init_tx(ASA, 0x16));
    let mut mock = Mock::new(&tx);
    let mut imu = Mpu9250::new(mock.clone(), IMU, mpu9250::Config::default());
    // Before init, H_RESET would clear the bit anyway: refused without bus traffic.
    assert_eq!(imu.enable_bypass(), Err(mpu9250::Error::NotInitialised));
    assert_eq!(imu.init(&mut NoopDelay::new()), Ok(Variant::Mpu9250));
    imu.enable_bypass().unwrap();
    let mut mag = Ak8963::new(mock.clone(), Config::default());
    assert_eq!(mag.init(&mut NoopDelay::new()), Ok(Adjustment::new(ASA)));
    mock.done();
}
