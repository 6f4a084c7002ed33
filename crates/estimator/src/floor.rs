//! The horizontal position error that no estimator can beat with a given IMU and position fixes:
//! a yardstick for the filters of this crate and for the bounds a test may ask of a vehicle
//! flown on estimates.
//!
//! One horizontal axis, linearised about hover, sampled at the IMU period `Δt`:
//!
//! ```text
//! x⁺ = x + Δt v + ½ g Δt² θ          v⁺ = v + g Δt θ + Δt w_a          θ⁺ = θ + Δt w_g
//! z  = x + n  every 1/f_fix s,        n ~ N(0, σ_fix²)
//! ```
//!
//! `w_a` is the accelerometer's white noise and `w_g` the gyroscope's (per-sample standard
//! deviations σ_a, σ_g at the IMU rate, as Table 3.7 gives them). A multirotor's accelerometer
//! reads its thrust axis, not gravity, whenever it accelerates, so nothing but the fixes tells
//! the tilt θ: the gyro's angle random walk becomes a random walk of the acceleration `g θ`, and
//! the position is the end of a triple integrator observed through noisy fixes. The Kalman
//! filter of this linear model is the optimal estimator; its steady-state covariance (the
//! discrete Riccati recursion (2.6)–(2.7) iterated to its periodic fixed point) is a lower bound
//! on what a filter of the thesis' design (attitude from the gyro, Madgwick 3.5; position from
//! the fixes and the accelerometer, 3.4) can reach — biases, disturbances and the vehicle's own
//! motion only add to it. A filter that knew the torques exactly could do better; a real vehicle
//! does not know them (docs/deviations.md O10).

use nalgebra::{Matrix3, RowVector3, Vector3};

/// The sensors of [`horizontal_position_floor`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FloorSensors {
    /// Accelerometer white noise per sample \[m/s²\] (Table 3.7: ≈ 0.0168).
    pub accel_noise_std: f64,
    /// Gyroscope white noise per sample \[rad/s\] (Table 3.7: ≈ 0.0029 about the pitch axis).
    pub gyro_noise_std: f64,
    /// IMU sample rate \[Hz\] (thesis: 100).
    pub imu_rate_hz: f64,
    /// Position-fix noise along the axis \[m\].
    pub fix_noise_std: f64,
    /// Fix rate \[Hz\]; at most the IMU rate (a fix arrives every `round(imu / fix)` samples).
    pub fix_rate_hz: f64,
    /// Gravity \[m/s²\].
    pub gravity: f64,
}

/// The steady state of the optimal filter: the standard deviation of its position error,
/// which saw-tooths between fixes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PositionFloor {
    /// RMS over one fix period \[m\].
    pub sigma: f64,
    /// Just after a fix \[m\].
    pub sigma_after_fix: f64,
    /// Just before the next \[m\].
    pub sigma_before_fix: f64,
}

/// Why no floor was computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FloorError {
    /// A field of [`FloorSensors`] is negative, zero where it must not be, or not finite.
    #[error("floor: `{0}` must be finite and positive (noise: non-negative)")]
    Invalid(&'static str),
    /// The anchors do not fix a position (fewer than three, or all on one line or plane
    /// through the position).
    #[error("floor: the anchors do not fix a position")]
    DegenerateGeometry,
    /// More than 10⁴ IMU samples between two fixes (the recursion would not settle in a
    /// bounded time).
    #[error("floor: fix rate below 1/10000 of the IMU rate")]
    FixTooRare,
    /// The fixes come faster than the IMU samples.
    #[error("floor: fix rate above the IMU rate")]
    FixFasterThanImu,
    /// The Riccati recursion did not settle (it always does for valid input; kept for safety).
    #[error("floor: the covariance did not converge")]
    NotConverged,
}

/// The standard deviation per axis of a least-squares fix at `position` from ranges to
/// `anchors` with white noise `range_noise_std` \[m\]: `σ_r √diag((UᵀU)⁻¹)`, `U` the unit
/// vectors from the anchors to the position (the fix's covariance to first order, its
/// geometric dilution of precision; what [`crate::multilaterate`]'s fixes scatter by).
pub fn fix_noise_std(
    anchors: &[Vector3<f64>],
    position: &Vector3<f64>,
    range_noise_std: f64,
) -> Result<Vector3<f64>, FloorError> {
    if !(range_noise_std.is_finite() && range_noise_std > 0.0) {
        return Err(FloorError::Invalid("range_noise_std"));
    }
    if !position.iter().all(|v| v.is_finite()) {
        return Err(FloorError::Invalid("position"));
    }
    let mut information = Matrix3::zeros();
    for anchor in anchors {
        let d = position - anchor;
        let norm = d.norm();
        if !(norm.is_finite() && norm > 0.0) {
            return Err(FloorError::Invalid("anchors"));
        }
        let u = d / norm;
        information += u * u.transpose();
    }
    // (an unobserved direction shows as an eigenvalue at roundoff level, not an exact zero)
    let eigenvalues = information.symmetric_eigenvalues();
    if !(eigenvalues.min() > 1e-9 * eigenvalues.max()) {
        return Err(FloorError::DegenerateGeometry);
    }
    let covariance = information
        .try_inverse()
        .ok_or(FloorError::DegenerateGeometry)?;
    Ok(covariance.diagonal().map(libm::sqrt) * range_noise_std)
}

/// IMU periods iterated at most before giving up (≥ 200 fix periods at the slowest rate).
const MAX_SAMPLES: usize = 2_000_000;
/// IMU samples between two fixes at most (100 s at 100 Hz).
const MAX_SAMPLES_PER_FIX: usize = 10_000;

/// The steady-state position error of the optimal filter for `sensors` (module docs).
pub fn horizontal_position_floor(sensors: &FloorSensors) -> Result<PositionFloor, FloorError> {
    let FloorSensors {
        accel_noise_std,
        gyro_noise_std,
        imu_rate_hz,
        fix_noise_std,
        fix_rate_hz,
        gravity,
    } = *sensors;
    let non_negative = |v: f64, name| {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            Err(FloorError::Invalid(name))
        }
    };
    let positive = |v: f64, name| {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(FloorError::Invalid(name))
        }
    };
    non_negative(accel_noise_std, "accel_noise_std")?;
    non_negative(gyro_noise_std, "gyro_noise_std")?;
    positive(imu_rate_hz, "imu_rate_hz")?;
    positive(fix_noise_std, "fix_noise_std")?;
    positive(fix_rate_hz, "fix_rate_hz")?;
    positive(gravity, "gravity")?;
    if fix_rate_hz > imu_rate_hz * (1.0 + 1e-9) {
        return Err(FloorError::FixFasterThanImu);
    }
    let dt = 1.0 / imu_rate_hz;
    let samples_per_fix = libm::round(imu_rate_hz / fix_rate_hz).max(1.0);
    if samples_per_fix > MAX_SAMPLES_PER_FIX as f64 {
        return Err(FloorError::FixTooRare);
    }
    let every = samples_per_fix as usize;
    let g = gravity;
    let a = Matrix3::new(1.0, dt, 0.5 * g * dt * dt, 0.0, 1.0, g * dt, 0.0, 0.0, 1.0);
    // One sample's noise: the accelerometer's acts as an acceleration over Δt, the gyro's as a
    // rate over Δt (its effect on v and x through g θ within the sample included).
    let accel = Vector3::new(0.5 * dt * dt, dt, 0.0) * accel_noise_std;
    let gyro = Vector3::new(g * dt * dt * dt / 6.0, 0.5 * g * dt * dt, dt) * gyro_noise_std;
    let q = accel * accel.transpose() + gyro * gyro.transpose();
    let h = RowVector3::new(1.0, 0.0, 0.0);
    let r = fix_noise_std * fix_noise_std;
    // Start from a position and velocity known to metres and the tilt known (levelled at rest,
    // 3.5.2): with gyro noise the recursion forgets the start geometrically; without, the
    // tilt stays known and the model is the double integrator.
    let mut p = Matrix3::from_diagonal(&Vector3::new(10.0, 1.0, 0.0));
    let mut previous_after = f64::INFINITY;
    let mut k = 0;
    while k < MAX_SAMPLES {
        // One fix period: `every` predictions, then the fix (Joseph form, as `kf`).
        let (mut sum, mut before) = (0.0, 0.0);
        for _ in 0..every {
            p = a * p * a.transpose() + q;
            sum += p[(0, 0)];
            before = p[(0, 0)];
        }
        let s = (h * p * h.transpose())[0] + r;
        let gain = p * h.transpose() / s;
        let joseph = Matrix3::identity() - gain * h;
        p = joseph * p * joseph.transpose() + gain * gain.transpose() * r;
        p = (p + p.transpose()) * 0.5;
        k += every;
        let after = p[(0, 0)];
        if !after.is_finite() {
            return Err(FloorError::NotConverged);
        }
        if (after - previous_after).abs() <= 1e-10 * after {
            // the RMS over the period: the prediction samples, with the one after the fix
            // standing for the sample the fix replaced
            let mean = (sum - before + after) / every as f64;
            return Ok(PositionFloor {
                sigma: libm::sqrt(mean),
                sigma_after_fix: libm::sqrt(after),
                sigma_before_fix: libm::sqrt(before),
            });
        }
        previous_after = after;
    }
    Err(FloorError::NotConverged)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Table 3.7's pitch gyro and x accelerometer; fixes as x_step_sensors' (σ 0.077 m).
    fn thesis(fix_rate_hz: f64) -> FloorSensors {
        FloorSensors {
            accel_noise_std: 1.7116e-3 * 9.81,
            gyro_noise_std: 2.903465e-3,
            imu_rate_hz: 100.0,
            fix_noise_std: 0.077,
            fix_rate_hz,
            gravity: 9.81,
        }
    }

    #[test]
    fn without_the_gyro_it_is_the_double_integrators_closed_form() {
        // ẍ = w (PSD q_c = σ_a² Δt), y = x + n (PSD r_c = σ²/f): the continuous steady state is
        // P₁₁ = √2 q_c^¼ r_c^¾. At 100 Hz fixes and a 100 Hz IMU the discrete filter is within a
        // few per cent of it.
        let mut s = thesis(100.0);
        s.gyro_noise_std = 0.0;
        let floor = horizontal_position_floor(&s).unwrap();
        let q_c = s.accel_noise_std * s.accel_noise_std / s.imu_rate_hz;
        let r_c = s.fix_noise_std * s.fix_noise_std / s.fix_rate_hz;
        let closed = libm::sqrt(libm::sqrt(2.0) * libm::pow(q_c, 0.25) * libm::pow(r_c, 0.75));
        assert!(
            (floor.sigma / closed - 1.0).abs() < 0.05,
            "{floor:?} against {closed}"
        );
    }

    #[test]
    fn the_gyro_sets_the_floor_of_the_thesis_sensors() {
        // 10 Hz fixes: ≈ 0.024 m, against ≈ 0.015 m with a perfect gyro.
        let floor = horizontal_position_floor(&thesis(10.0)).unwrap();
        assert!((floor.sigma - 0.024).abs() < 0.001, "{floor:?}");
        assert!(floor.sigma_after_fix < floor.sigma && floor.sigma < floor.sigma_before_fix);
        let mut perfect_gyro = thesis(10.0);
        perfect_gyro.gyro_noise_std = 0.0;
        let without = horizontal_position_floor(&perfect_gyro).unwrap();
        assert!(without.sigma < 0.7 * floor.sigma, "{without:?}");
    }

    #[test]
    fn faster_or_better_fixes_lower_it() {
        let mut last = f64::INFINITY;
        for rate in [5.0, 10.0, 20.0, 50.0, 100.0] {
            let sigma = horizontal_position_floor(&thesis(rate)).unwrap().sigma;
            assert!(sigma < last, "{rate} Hz: {sigma}");
            last = sigma;
        }
        let mut better = thesis(10.0);
        better.fix_noise_std = 0.01;
        assert!(horizontal_position_floor(&better).unwrap().sigma < 0.01);
    }

    #[test]
    fn a_fix_scatters_by_the_geometry_of_its_anchors() {
        // x_step_sensors' room: σ_x ≈ 0.077 m from ranges of σ 0.1 m at the start point (the
        // scatter measured in O10); z is worse (the anchors span less height than width).
        let anchors = [
            Vector3::new(-3.0, -3.0, 0.2),
            Vector3::new(3.0, -3.0, 3.8),
            Vector3::new(3.0, 3.0, 0.2),
            Vector3::new(-3.0, 3.0, 3.8),
        ];
        let sigma = fix_noise_std(&anchors, &Vector3::new(0.0, 0.0, 2.0), 0.1).unwrap();
        assert!((sigma.x - 0.0768).abs() < 5e-4, "{sigma}");
        assert!((sigma.y - sigma.x).abs() < 1e-9, "{sigma}");
        assert!((sigma.z - 0.128).abs() < 1e-3, "{sigma}");
        // Anchors in one plane through the position leave its normal unobserved.
        let flat = anchors.map(|a| Vector3::new(a.x, a.y, 2.0));
        assert_eq!(
            fix_noise_std(&flat, &Vector3::new(0.0, 0.0, 2.0), 0.1),
            Err(FloorError::DegenerateGeometry)
        );
        for position in [Vector3::new(0.0, 0.0, 2.0), Vector3::new(1.0, 0.0, 2.0)] {
            assert_eq!(
                fix_noise_std(&anchors[..2], &position, 0.1),
                Err(FloorError::DegenerateGeometry)
            );
        }
    }

    #[test]
    fn bad_sensors_are_refused_by_name() {
        let mut s = thesis(10.0);
        s.fix_noise_std = 0.0;
        assert_eq!(
            horizontal_position_floor(&s),
            Err(FloorError::Invalid("fix_noise_std"))
        );
        let mut s = thesis(10.0);
        s.gyro_noise_std = f64::NAN;
        assert_eq!(
            horizontal_position_floor(&s),
            Err(FloorError::Invalid("gyro_noise_std"))
        );
        assert_eq!(
            horizontal_position_floor(&thesis(200.0)),
            Err(FloorError::FixFasterThanImu)
        );
        assert_eq!(
            horizontal_position_floor(&thesis(1e-300)),
            Err(FloorError::FixTooRare)
        );
    }
}
