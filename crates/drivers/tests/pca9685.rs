//! PCA9685 driver against recorded I²C transactions. Register addresses and bits are written out
//! from the PCA9685 product data sheet rev. 4 (table 4 register map, table 5 MODE1, table 6
//! MODE2, 7.3.5 prescaler), not taken from the driver's constants.

use drivers::pca9685::{
    Error, Esc, EscConfig, EscConfigError, INTERNAL_OSCILLATOR_HZ, Pca9685, frequency_for,
    prescale_for,
};
use embedded_hal::i2c::{ErrorKind, NoAcknowledgeSource};
use embedded_hal_mock::eh1::delay::{CheckedDelay, NoopDelay, Transaction as D};
use embedded_hal_mock::eh1::i2c::{Mock, Transaction as T};

const ADDR: u8 = 0x40;
const OSC: u32 = 25_000_000;

/// `init` at a prescale: the sequence of the data sheet's 7.3.1 / 7.3.5.
fn init_tx(prescale: u8) -> Vec<T> {
    vec![
        T::write(ADDR, vec![0x00, 0x31]), // MODE1: AI | SLEEP | ALLCALL (oscillator off)
        T::write(ADDR, vec![0x01, 0x04]), // MODE2: OUTDRV (totem pole)
        T::write(ADDR, vec![0xFA, 0x00, 0x00, 0x00, 0x10]), // ALL_LED_ON_L..ALL_LED_OFF_H: full off
        T::write(ADDR, vec![0xFE, prescale]), // PRE_SCALE (writable while SLEEP = 1)
        T::write(ADDR, vec![0x00, 0x21]), // MODE1: AI | ALLCALL (wake)
        T::write(ADDR, vec![0x00, 0xA1]), // MODE1: RESTART | AI | ALLCALL after 500 µs
    ]
}

fn ready(frequency_hz: u32, extra: Vec<T>) -> (Pca9685<Mock>, Mock) {
    let p = prescale_for(OSC, frequency_hz).unwrap();
    let mut tx = init_tx(p);
    tx.extend(extra);
    let mock = Mock::new(&tx);
    let mut pca = Pca9685::new(mock.clone(), ADDR);
    pca.init(&mut NoopDelay::new(), frequency_hz).unwrap();
    (pca, mock)
}

#[test]
fn prescale_follows_the_datasheet_formula() {
    assert_eq!(INTERNAL_OSCILLATOR_HZ, OSC);
    // round(25 MHz / (4096 · 50)) − 1 = round(122.07) − 1 = 121
    assert_eq!(prescale_for(OSC, 50), Some(121));
    // round(25 MHz / (4096 · 400)) − 1 = round(15.26) − 1 = 14
    assert_eq!(prescale_for(OSC, 400), Some(14));
    // The data sheet's example: 200 Hz → 30 (0x1E, the power-up default).
    assert_eq!(prescale_for(OSC, 200), Some(0x1E));
    // Limits: 3 (≈ 1526 Hz) … 255 (≈ 24 Hz).
    assert_eq!(prescale_for(OSC, 1526), Some(3));
    assert_eq!(prescale_for(OSC, 2000), None);
    assert_eq!(prescale_for(OSC, 24), Some(253));
    assert_eq!(prescale_for(OSC, 23), None);
    assert_eq!(prescale_for(OSC, 0), None);
    // The frequencies actually produced.
    assert!((frequency_for(OSC, 14) - 406.901).abs() < 1e-3);
    assert!((frequency_for(OSC, 121) - 50.029).abs() < 1e-3);
}

#[test]
fn init_at_400_hz_writes_the_datasheet_sequence() {
    let mut mock = Mock::new(&init_tx(14)); // PRE_SCALE 14 = 0x0E
    let mut delay = CheckedDelay::new(&[D::delay_us(500)]); // oscillator start-up, 7.3.1
    let mut pca = Pca9685::new(mock.clone(), ADDR);
    assert_eq!(pca.prescale(), None);
    pca.init(&mut delay, 400).unwrap();
    assert_eq!(pca.prescale(), Some(14));
    assert!((pca.frequency_hz().unwrap() - 406.9).abs() < 0.1);
    delay.done();
    mock.done();
}

#[test]
fn changing_the_frequency_sleeps_writes_prescale_and_restarts() {
    let (mut pca, mut mock) = ready(
        400,
        vec![
            T::write_read(ADDR, vec![0x00], vec![0x21]), // read MODE1: AI | ALLCALL, running
            T::write(ADDR, vec![0x00, 0x31]),            // MODE1 | SLEEP
            T::write(ADDR, vec![0xFE, 121]),             // PRE_SCALE for 50 Hz
            T::write(ADDR, vec![0x00, 0x21]),            // MODE1 without SLEEP
            T::write(ADDR, vec![0x00, 0xA1]),            // RESTART after 500 µs
        ],
    );
    let mut delay = CheckedDelay::new(&[D::delay_us(500)]);
    pca.set_frequency(&mut delay, 50).unwrap();
    assert_eq!(pca.prescale(), Some(121));
    delay.done();
    mock.done();
}

#[test]
fn an_unreachable_frequency_is_refused_without_bus_traffic() {
    let mut mock = Mock::new(&[]);
    let mut pca = Pca9685::new(mock.clone(), ADDR);
    assert_eq!(
        pca.init(&mut NoopDelay::new(), 5000),
        Err(Error::FrequencyOutOfRange { frequency_hz: 5000 })
    );
    mock.done();
}

#[test]
fn nack_is_a_typed_bus_error() {
    let nack = ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address);
    let mut mock = Mock::new(&[T::write(ADDR, vec![0x00, 0x31]).with_error(nack)]);
    let mut pca = Pca9685::new(mock.clone(), ADDR);
    let e = pca.init(&mut NoopDelay::new(), 400).unwrap_err();
    assert_eq!(e, Error::I2c(nack));
    assert!(e.is_nack());
    assert_eq!(pca.prescale(), None);
    mock.done();
}

#[test]
fn channel_counts_go_to_ledn_registers_little_endian() {
    let (mut pca, mut mock) = ready(
        50,
        vec![
            // LED3_ON_L = 0x06 + 4·3 = 0x12: ON = 0x0000, OFF = 0x0123
            T::write(ADDR, vec![0x12, 0x00, 0x00, 0x23, 0x01]),
            // LED15_ON_L = 0x42: ON = 0x0FFF, OFF = 0x0800
            T::write(ADDR, vec![0x42, 0xFF, 0x0F, 0x00, 0x08]),
            // LED0 full off: bit 4 of LED0_OFF_H
            T::write(ADDR, vec![0x06, 0x00, 0x00, 0x00, 0x10]),
        ],
    );
    pca.set_channel(3, 0, 0x123).unwrap();
    pca.set_channel(15, 4095, 2048).unwrap();
    pca.set_channel_off(0).unwrap();
    assert_eq!(pca.set_channel(16, 0, 0), Err(Error::InvalidChannel(16)));
    assert_eq!(pca.set_channel(0, 0, 4096), Err(Error::InvalidCount(4096)));
    assert_eq!(pca.set_channel_off(200), Err(Error::InvalidChannel(200)));
    mock.done();
}

#[test]
fn all_off_and_software_reset() {
    let (mut pca, mut mock) = ready(
        400,
        vec![
            T::write(ADDR, vec![0xFA, 0x00, 0x00, 0x00, 0x10]), // ALL_LED_OFF_H full-off bit
            T::write(0x00, vec![0x06]),                         // general call, SWRST
        ],
    );
    pca.all_off().unwrap();
    pca.software_reset().unwrap();
    assert_eq!(pca.prescale(), None); // the chip is back at PRE_SCALE 0x1E, asleep
    mock.done();
}

#[test]
fn esc_pulse_mapping_and_counts_at_400_and_50_hz() {
    let esc = Esc::new(EscConfig::default(), OSC).unwrap();
    assert_eq!(esc.prescale(), 14);
    assert!((esc.count_us() - 0.6).abs() < 1e-12); // 15 / 25 MHz
    assert_eq!(esc.pulse_us(0.0), (1000.0, false));
    assert_eq!(esc.pulse_us(50.0), (1500.0, false));
    assert_eq!(esc.pulse_us(100.0), (2000.0, false));
    let (hover, clamped) = esc.pulse_us(56.7); // hover PWM of the mixer
    assert!((hover - 1567.0).abs() < 1e-9 && !clamped);
    assert_eq!(esc.counts(1000.0), 1667); // 1000 / 0.6 = 1666.7
    assert_eq!(esc.counts(1500.0), 2500);
    assert_eq!(esc.counts(2000.0), 3333);

    let servo = Esc::new(
        EscConfig {
            frequency_hz: 50,
            ..EscConfig::default()
        },
        OSC,
    )
    .unwrap();
    assert_eq!(servo.prescale(), 121);
    assert_eq!(servo.counts(1000.0), 205); // 1000 µs / 4.88 µs = 204.9
    assert_eq!(servo.counts(2000.0), 410);
}

#[test]
fn non_finite_and_out_of_range_throttle_is_clamped() {
    let esc = Esc::new(EscConfig::default(), OSC).unwrap();
    assert_eq!(esc.pulse_us(f64::NAN), (1000.0, true));
    assert_eq!(esc.pulse_us(f64::INFINITY), (1000.0, true));
    assert_eq!(esc.pulse_us(f64::NEG_INFINITY), (1000.0, true));
    assert_eq!(esc.pulse_us(-5.0), (1000.0, true));
    // Above 100 % saturates at full throttle, as the mixer clips (a motor switched off by a
    // rounding overshoot would flip the vehicle).
    assert_eq!(esc.pulse_us(100.5), (2000.0, true));
    let cmd = esc.command(&[f64::NAN, -1.0, 150.0, 25.0]);
    assert_eq!(cmd.clamped, [true, true, true, false]);
    assert_eq!(cmd.pulse_us, [1000.0, 1000.0, 2000.0, 1250.0]);
    assert_eq!(cmd.counts, [1667, 1667, 3333, 2083]); // 1250 / 0.6 = 2083.3
}

#[test]
fn four_motors_go_out_in_one_auto_increment_burst() {
    #[rustfmt::skip]
    let burst = vec![
        0x06,                   // LED0_ON_L, auto-increment through LED3_OFF_H (0x15)
        0x00, 0x00, 0x83, 0x06, // M1 on channel 0:   0 % → 1000 µs → OFF = 1667 = 0x0683
        0x00, 0x00, 0xC4, 0x09, // M2 on channel 1:  50 % → 1500 µs → OFF = 2500 = 0x09C4
        0x00, 0x00, 0x05, 0x0D, // M3 on channel 2: 100 % → 2000 µs → OFF = 3333 = 0x0D05
        0x00, 0x00, 0x83, 0x06, // M4 on channel 3: NaN → motor off, 1000 µs
    ];
    let (mut pca, mut mock) = ready(400, vec![T::write(ADDR, burst)]);
    let esc = pca.esc(EscConfig::default()).unwrap();
    let cmd = pca.write_esc(&esc, &[0.0, 50.0, 100.0, f64::NAN]).unwrap();
    assert_eq!(cmd.counts, [1667, 2500, 3333, 1667]);
    assert_eq!(cmd.clamped, [false, false, false, true]);
    mock.done();
}

#[test]
fn the_burst_starts_at_the_configured_first_channel() {
    let esc = Esc::new(
        EscConfig {
            first_channel: 4,
            ..EscConfig::default()
        },
        OSC,
    )
    .unwrap();
    let b = esc.burst(&[1, 2, 0x0FFF, 0x0800]);
    #[rustfmt::skip]
    assert_eq!(b, [
        0x16,                   // LED4_ON_L = 0x06 + 4·4
        0x00, 0x00, 0x01, 0x00,
        0x00, 0x00, 0x02, 0x00,
        0x00, 0x00, 0xFF, 0x0F,
        0x00, 0x00, 0x00, 0x08,
    ]);
}

#[test]
fn init_esc_arms_with_the_minimum_pulse() {
    #[rustfmt::skip]
    let off = vec![
        0x06,
        0x00, 0x00, 0xCD, 0x00, // 1000 µs at 50 Hz: 205 = 0x00CD counts
        0x00, 0x00, 0xCD, 0x00,
        0x00, 0x00, 0xCD, 0x00,
        0x00, 0x00, 0xCD, 0x00,
    ];
    let mut tx = init_tx(121);
    tx.push(T::write(ADDR, off.clone()));
    tx.push(T::write(ADDR, off)); // esc_motors_off
    let mut mock = Mock::new(&tx);
    let mut pca = Pca9685::new(mock.clone(), ADDR);
    let esc = pca
        .esc(EscConfig {
            frequency_hz: 50,
            ..EscConfig::default()
        })
        .unwrap();
    let cmd = pca.init_esc(&mut NoopDelay::new(), &esc).unwrap();
    assert_eq!(cmd.counts, [205; 4]);
    pca.esc_motors_off(&esc).unwrap();
    mock.done();
}

#[test]
fn esc_writes_need_the_matching_prescale() {
    let mut mock = Mock::new(&[]);
    let mut pca = Pca9685::new(mock.clone(), ADDR);
    let esc = pca.esc(EscConfig::default()).unwrap();
    assert_eq!(pca.write_esc(&esc, &[0.0; 4]), Err(Error::NotInitialised));
    mock.done();

    let (mut pca, mut mock) = ready(50, vec![]);
    assert_eq!(
        pca.write_esc(&esc, &[0.0; 4]),
        Err(Error::PrescaleMismatch { chip: 121, esc: 14 })
    );
    mock.done();
}

#[test]
fn esc_configurations_are_validated() {
    let base = EscConfig::default();
    let bad = |c: EscConfig| Esc::new(c, OSC).unwrap_err();
    assert_eq!(
        bad(EscConfig {
            min_pulse_us: 2000.0,
            ..base
        }),
        EscConfigError::Pulses
    );
    assert_eq!(
        bad(EscConfig {
            max_pulse_us: f64::NAN,
            ..base
        }),
        EscConfigError::Pulses
    );
    assert_eq!(
        bad(EscConfig {
            min_pulse_us: 0.0,
            ..base
        }),
        EscConfigError::Pulses
    );
    // 2500 µs does not fit in the 2457.6 µs period at prescale 14.
    assert_eq!(
        bad(EscConfig {
            max_pulse_us: 2500.0,
            ..base
        }),
        EscConfigError::PulseLongerThanPeriod
    );
    assert_eq!(
        bad(EscConfig {
            first_channel: 13,
            ..base
        }),
        EscConfigError::Channels
    );
    assert_eq!(
        bad(EscConfig {
            frequency_hz: 2000,
            ..base
        }),
        EscConfigError::Frequency
    );
    // A measured oscillator changes the counts, not the mapping in µs.
    let fast = Esc::new(base, 26_000_000).unwrap();
    assert_eq!(fast.prescale(), 15); // round(26 MHz / (4096 · 400)) − 1 = round(15.87) − 1
    assert_eq!(fast.counts(1000.0), 1625); // 1000 µs / (16 / 26 MHz)
}
