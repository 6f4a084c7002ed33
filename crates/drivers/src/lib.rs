//! Drivers for the vehicle's hardware behind the `embedded-hal` 1 traits, so the same code runs
//! on the Raspberry Pi (through `linux-embedded-hal`) and on a microcontroller HAL:
//!
//! * [`mpu9250`]: the InvenSense MPU-9250 / MPU-9255 IMU over I²C (thesis 3.5.1): probe, reset,
//!   full-scale ranges, digital low-pass filter and sample rate, the 14-byte burst read converted
//!   to SI units in the body frame with saturation flags, and the start-up gyro-bias calibration
//!   of section 3.5.2 that refuses when the vehicle is not at rest.
//! * [`ak8963`]: the AKM AK8963 magnetometer inside the MPU-9250, reached through the MPU's I²C
//!   bypass: probe, soft reset, factory sensitivity adjustment, continuous 16-bit measurement,
//!   the `ST1..ST2` burst converted to µT in the same body frame as the IMU, hard/soft-iron
//!   correction, overflowed samples refused.
//! * [`pca9685`]: the NXP PCA9685 16-channel PWM controller (the Adafruit PWM hat of Table 3.13)
//!   driving the four ESCs: reset, prescaler, channel counts, throttle in percent → pulse width,
//!   the four motors in one auto-increment burst, and an all-off for the failsafe.
//!
//! No heap, no panics on the I/O path: every bus error and every refused input is a typed error.
//! Register addresses and bit values come from the MPU-9250 Register Map and Descriptions (RM-MPU-9250A-00
//! rev. 1.6), the MPU-9250 Product Specification (PS-MPU-9250A-01 rev. 1.1), the AKM AK8963 data
//! sheet and the PCA9685 product data sheet (rev. 4).
#![no_std]

pub mod ak8963;
pub mod mpu9250;
pub mod pca9685;
