//! Madgwick's orientation filter, thesis section 3.5.2, (3.76)–(3.81), after the x-io reference
//! implementation (`MadgwickAHRSupdateIMU` / `MadgwickAHRSupdate`) and Madgwick's report.
//!
//! ```text
//! q̇_ω = ½ q ⊗ [0, ω − b_g]                                     (3.76)
//! ∇f  = Jᵀ(q) f(q, â)            (gradient of the gravity error)
//! q_t = q_{t−1} + (q̇_ω − β ∇f/‖∇f‖) Δt,  then normalised       (3.77)–(3.80)
//! ```
//!
//! `q = [q0 q1 q2 q3]` (scalar first) rotates body vectors into the world frame (z up), so the
//! Z-Y-X Euler angles of [`Quaternion::to_euler_zyx`] reproduce [`model::rotation::zyx`]. The
//! thesis' (3.81) conjugate is that same rotation read in the other direction; no conjugation is
//! needed here. The accelerometer reads specific force (+g up at rest) in any unit, the
//! magnetometer in any unit: both are normalised.
//!
//! Guards: a zero (or non-finite-norm) accelerometer vector or a zero gradient skips the correction
//! and integrates the gyro only; non-finite inputs or a bad `dt` are refused with a typed error and
//! leave the state unchanged.

use nalgebra::Vector3;

/// Unit quaternion `[w, x, y, z]`, body → world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quaternion {
    /// Scalar part q0.
    pub w: f64,
    /// q1.
    pub x: f64,
    /// q2.
    pub y: f64,
    /// q3.
    pub z: f64,
}

impl Quaternion {
    /// The identity (level, heading 0).
    pub const IDENTITY: Self = Self {
        w: 1.0,
        x: 0.0,
        y: 0.0,
        z: 0.0,
    };

    /// From Z-Y-X Euler angles (roll φ, pitch θ, yaw ψ): `q = q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ)`.
    pub fn from_euler_zyx(roll: f64, pitch: f64, yaw: f64) -> Self {
        let (sr, cr) = (libm::sin(0.5 * roll), libm::cos(0.5 * roll));
        let (sp, cp) = (libm::sin(0.5 * pitch), libm::cos(0.5 * pitch));
        let (sy, cy) = (libm::sin(0.5 * yaw), libm::cos(0.5 * yaw));
        Self {
            w: cr * cp * cy + sr * sp * sy,
            x: sr * cp * cy - cr * sp * sy,
            y: cr * sp * cy + sr * cp * sy,
            z: cr * cp * sy - sr * sp * cy,
        }
    }

    /// Z-Y-X Euler angles `(roll, pitch, yaw)`: roll and yaw in (−π, π] from `atan2`, pitch in
    /// [−π/2, π/2] from an `asin` whose argument is clamped to [−1, 1], so gimbal lock and
    /// rounding never give NaN.
    pub fn to_euler_zyx(&self) -> (f64, f64, f64) {
        let Self { w, x, y, z } = *self;
        let roll = libm::atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y));
        let sin_pitch = (2.0 * (w * y - x * z)).clamp(-1.0, 1.0);
        let pitch = libm::asin(sin_pitch);
        let yaw = libm::atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z));
        (roll, pitch, yaw)
    }

    /// Euclidean norm.
    pub fn norm(&self) -> f64 {
        libm::sqrt(self.w * self.w + self.x * self.x + self.y * self.y + self.z * self.z)
    }

    /// Body → world rotation `R(q)`, equal to `zyx(roll, pitch, yaw)` of [`Self::to_euler_zyx`].
    pub fn rotation(&self) -> nalgebra::Matrix3<f64> {
        let Self { w, x, y, z } = *self;
        nalgebra::Matrix3::new(
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        )
    }

    fn is_finite(&self) -> bool {
        self.w.is_finite() && self.x.is_finite() && self.y.is_finite() && self.z.is_finite()
    }
}

/// Why a Madgwick update or a calibration was refused. The filter state is unchanged.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum MadgwickError {
    /// A gyroscope, accelerometer or magnetometer component is NaN or infinite.
    #[error("non-finite sensor sample")]
    NonFiniteInput,
    /// `dt` is not finite and positive.
    #[error("sample period must be finite and positive")]
    BadSamplePeriod,
    /// The filter parameters are invalid (β negative or non-finite, thresholds not positive).
    #[error("invalid filter settings")]
    BadSettings,
    /// The vehicle moved during calibration: a variance exceeded its rest threshold.
    #[error(
        "not at rest: gyro variance {gyro_variance}, accel-norm variance {accel_norm_variance}"
    )]
    NotAtRest {
        /// Largest per-axis gyro variance \[(rad/s)²\].
        gyro_variance: f64,
        /// Variance of the accelerometer norm \[unit²\].
        accel_norm_variance: f64,
    },
    /// Fewer samples than the calibrator requires.
    #[error("calibration needs {needed} samples, has {have}")]
    NotEnoughSamples {
        /// Samples collected.
        have: u32,
        /// Samples required.
        needed: u32,
    },
}

/// Filter settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MadgwickSettings {
    /// Gradient-step gain β \[rad/s\] (3.80); thesis 0.05.
    pub beta: f64,
    /// Nominal sample period \[s\]; thesis 0.01 (100 Hz).
    pub dt: f64,
}

impl Default for MadgwickSettings {
    fn default() -> Self {
        Self {
            beta: 0.05,
            dt: 0.01,
        }
    }
}

/// What one update did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Correction {
    /// The gradient step was applied.
    Applied,
    /// Zero accelerometer vector or zero gradient: gyro integration only.
    Skipped,
}

/// Madgwick filter state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Madgwick {
    /// Settings.
    pub settings: MadgwickSettings,
    /// Orientation estimate, body → world.
    pub q: Quaternion,
    /// Gyroscope bias \[rad/s\] subtracted from every gyro sample.
    pub gyro_bias: Vector3<f64>,
    /// Updates whose correction was skipped (zero acceleration or zero gradient).
    pub skipped_corrections: u32,
}

impl Madgwick {
    /// A filter at the identity orientation with zero bias.
    pub fn new(settings: MadgwickSettings) -> Result<Self, MadgwickError> {
        if !(settings.beta >= 0.0) || !settings.beta.is_finite() {
            return Err(MadgwickError::BadSettings);
        }
        if !(settings.dt > 0.0) || !settings.dt.is_finite() {
            return Err(MadgwickError::BadSamplePeriod);
        }
        Ok(Self {
            settings,
            q: Quaternion::IDENTITY,
            gyro_bias: Vector3::zeros(),
            skipped_corrections: 0,
        })
    }

    /// Z-Y-X Euler angles of the estimate.
    pub fn euler_zyx(&self) -> (f64, f64, f64) {
        self.q.to_euler_zyx()
    }

    /// Sets the gyro bias from a finished calibration; refuses (bias unchanged) if the vehicle
    /// moved or too few samples were collected.
    pub fn calibrate(
        &mut self,
        calibrator: &GyroBiasCalibrator,
    ) -> Result<Vector3<f64>, MadgwickError> {
        let bias = calibrator.bias()?;
        self.gyro_bias = bias;
        Ok(bias)
    }

    /// IMU update (gyro \[rad/s\] + accelerometer) with the nominal `dt`.
    pub fn update_imu(
        &mut self,
        gyro: &Vector3<f64>,
        accel: &Vector3<f64>,
    ) -> Result<Correction, MadgwickError> {
        self.update_imu_dt(gyro, accel, self.settings.dt)
    }

    /// IMU update with an explicit sample period: x-io `MadgwickAHRSupdateIMU`, in f64 and with
    /// an exact square root.
    pub fn update_imu_dt(
        &mut self,
        gyro: &Vector3<f64>,
        accel: &Vector3<f64>,
        dt: f64,
    ) -> Result<Correction, MadgwickError> {
        if !(dt > 0.0) || !dt.is_finite() {
            return Err(MadgwickError::BadSamplePeriod);
        }
        if !finite3(gyro) || !finite3(accel) {
            return Err(MadgwickError::NonFiniteInput);
        }
        let g = gyro - self.gyro_bias;
        let (gx, gy, gz) = (g.x, g.y, g.z);
        let Quaternion {
            w: q0,
            x: q1,
            y: q2,
            z: q3,
        } = self.q;
        // Rate of change of quaternion from gyroscope (3.76).
        let mut qd0 = 0.5 * (-q1 * gx - q2 * gy - q3 * gz);
        let mut qd1 = 0.5 * (q0 * gx + q2 * gz - q3 * gy);
        let mut qd2 = 0.5 * (q0 * gy - q1 * gz + q3 * gx);
        let mut qd3 = 0.5 * (q0 * gz + q1 * gy - q2 * gx);

        let mut correction = Correction::Skipped;
        let an = libm::sqrt(accel.x * accel.x + accel.y * accel.y + accel.z * accel.z);
        if an > 0.0 && an.is_finite() {
            let (ax, ay, az) = (accel.x / an, accel.y / an, accel.z / an);
            let (_2q0, _2q1, _2q2, _2q3) = (2.0 * q0, 2.0 * q1, 2.0 * q2, 2.0 * q3);
            let (_4q0, _4q1, _4q2) = (4.0 * q0, 4.0 * q1, 4.0 * q2);
            let (_8q1, _8q2) = (8.0 * q1, 8.0 * q2);
            let (q0q0, q1q1, q2q2, q3q3) = (q0 * q0, q1 * q1, q2 * q2, q3 * q3);
            // Gradient-descent corrective step (3.78).
            let s0 = _4q0 * q2q2 + _2q2 * ax + _4q0 * q1q1 - _2q1 * ay;
            let s1 = _4q1 * q3q3 - _2q3 * ax + 4.0 * q0q0 * q1 - _2q0 * ay - _4q1
                + _8q1 * q1q1
                + _8q1 * q2q2
                + _4q1 * az;
            let s2 = 4.0 * q0q0 * q2 + _2q0 * ax + _4q2 * q3q3 - _2q3 * ay - _4q2
                + _8q2 * q1q1
                + _8q2 * q2q2
                + _4q2 * az;
            let s3 = 4.0 * q1q1 * q3 - _2q1 * ax + 4.0 * q2q2 * q3 - _2q2 * ay;
            if self.apply_step(
                &mut [&mut qd0, &mut qd1, &mut qd2, &mut qd3],
                [s0, s1, s2, s3],
            ) {
                correction = Correction::Applied;
            }
        }
        self.integrate([qd0, qd1, qd2, qd3], dt, correction)
    }

    /// MARG update (gyro + accelerometer + magnetometer), the x-io `MadgwickAHRSupdate` gradient
    /// written as `Jᵀ f` with the Earth field reference `b = [0, b_x, 0, b_z]` from
    /// `h = q ⊗ m ⊗ q*` (Madgwick's report, eqs. (45)–(46)). A zero magnetometer vector falls back
    /// to [`Self::update_imu_dt`]; a zero accelerometer vector skips the correction.
    pub fn update_marg_dt(
        &mut self,
        gyro: &Vector3<f64>,
        accel: &Vector3<f64>,
        mag: &Vector3<f64>,
        dt: f64,
    ) -> Result<Correction, MadgwickError> {
        if !(dt > 0.0) || !dt.is_finite() {
            return Err(MadgwickError::BadSamplePeriod);
        }
        if !finite3(gyro) || !finite3(accel) || !finite3(mag) {
            return Err(MadgwickError::NonFiniteInput);
        }
        let mn = mag.norm();
        if !(mn > 0.0) || !mn.is_finite() {
            return self.update_imu_dt(gyro, accel, dt);
        }
        let g = gyro - self.gyro_bias;
        let Quaternion {
            w: q0,
            x: q1,
            y: q2,
            z: q3,
        } = self.q;
        let mut qd0 = 0.5 * (-q1 * g.x - q2 * g.y - q3 * g.z);
        let mut qd1 = 0.5 * (q0 * g.x + q2 * g.z - q3 * g.y);
        let mut qd2 = 0.5 * (q0 * g.y - q1 * g.z + q3 * g.x);
        let mut qd3 = 0.5 * (q0 * g.z + q1 * g.y - q2 * g.x);
        let mut correction = Correction::Skipped;
        let an = accel.norm();
        if an > 0.0 && an.is_finite() {
            let a = accel / an;
            let m = mag / mn;
            // Earth-frame field h = R(q) m, reference b = [√(h_x² + h_y²), 0, h_z].
            let h = self.q.rotation() * m;
            let bx = libm::sqrt(h.x * h.x + h.y * h.y);
            let bz = h.z;
            // Objective f (gravity rows, then field rows) and its Jacobian J.
            let f = [
                2.0 * (q1 * q3 - q0 * q2) - a.x,
                2.0 * (q0 * q1 + q2 * q3) - a.y,
                2.0 * (0.5 - q1 * q1 - q2 * q2) - a.z,
                2.0 * bx * (0.5 - q2 * q2 - q3 * q3) + 2.0 * bz * (q1 * q3 - q0 * q2) - m.x,
                2.0 * bx * (q1 * q2 - q0 * q3) + 2.0 * bz * (q0 * q1 + q2 * q3) - m.y,
                2.0 * bx * (q0 * q2 + q1 * q3) + 2.0 * bz * (0.5 - q1 * q1 - q2 * q2) - m.z,
            ];
            let j: [[f64; 4]; 6] = [
                [-2.0 * q2, 2.0 * q3, -2.0 * q0, 2.0 * q1],
                [2.0 * q1, 2.0 * q0, 2.0 * q3, 2.0 * q2],
                [0.0, -4.0 * q1, -4.0 * q2, 0.0],
                [
                    -2.0 * bz * q2,
                    2.0 * bz * q3,
                    -4.0 * bx * q2 - 2.0 * bz * q0,
                    -4.0 * bx * q3 + 2.0 * bz * q1,
                ],
                [
                    -2.0 * bx * q3 + 2.0 * bz * q1,
                    2.0 * bx * q2 + 2.0 * bz * q0,
                    2.0 * bx * q1 + 2.0 * bz * q3,
                    -2.0 * bx * q0 + 2.0 * bz * q2,
                ],
                [
                    2.0 * bx * q2,
                    2.0 * bx * q3 - 4.0 * bz * q1,
                    2.0 * bx * q0 - 4.0 * bz * q2,
                    2.0 * bx * q1,
                ],
            ];
            let mut s = [0.0; 4];
            for (row, fi) in j.iter().zip(f.iter()) {
                for c in 0..4 {
                    s[c] += row[c] * fi;
                }
            }
            if self.apply_step(&mut [&mut qd0, &mut qd1, &mut qd2, &mut qd3], s) {
                correction = Correction::Applied;
            }
        }
        self.integrate([qd0, qd1, qd2, qd3], dt, correction)
    }

    /// `q̇ −= β s/‖s‖` unless the gradient is zero or non-finite.
    fn apply_step(&self, qd: &mut [&mut f64; 4], s: [f64; 4]) -> bool {
        let sn = libm::sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2] + s[3] * s[3]);
        if !(sn > 0.0) || !sn.is_finite() {
            return false;
        }
        let k = self.settings.beta / sn;
        for i in 0..4 {
            *qd[i] -= k * s[i];
        }
        true
    }

    /// Integrates (3.77)/(3.80) and normalises; leaves the state unchanged if the result is not a
    /// finite non-zero quaternion (cannot happen with finite inputs and a unit `q`).
    fn integrate(
        &mut self,
        qd: [f64; 4],
        dt: f64,
        correction: Correction,
    ) -> Result<Correction, MadgwickError> {
        let q = Quaternion {
            w: self.q.w + qd[0] * dt,
            x: self.q.x + qd[1] * dt,
            y: self.q.y + qd[2] * dt,
            z: self.q.z + qd[3] * dt,
        };
        let n = q.norm();
        if !(n > 0.0) || !q.is_finite() || !n.is_finite() {
            return Err(MadgwickError::NonFiniteInput);
        }
        self.q = Quaternion {
            w: q.w / n,
            x: q.x / n,
            y: q.y / n,
            z: q.z / n,
        };
        if correction == Correction::Skipped {
            self.skipped_corrections = self.skipped_corrections.saturating_add(1);
        }
        Ok(correction)
    }
}

fn finite3(v: &Vector3<f64>) -> bool {
    v.x.is_finite() && v.y.is_finite() && v.z.is_finite()
}

/// Rest-detector thresholds for gyro-bias calibration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RestDetectorSettings {
    /// Largest per-axis gyro variance accepted as rest \[(rad/s)²\]. Default 1e-4, about 12 times
    /// the largest variance of Table 3.7 (8.4e-6).
    pub gyro_variance_max: f64,
    /// Largest variance of the accelerometer norm accepted as rest \[accelerometer unit²\].
    /// Default 2e-3 (m/s²)², about 5 times Table 3.7 (4e-6 G² ≈ 3.8e-4 (m/s²)²).
    pub accel_norm_variance_max: f64,
    /// Samples required before a bias is produced. Default 200 (2 s at 100 Hz).
    pub samples: u32,
}

impl Default for RestDetectorSettings {
    fn default() -> Self {
        Self {
            gyro_variance_max: 1e-4,
            accel_norm_variance_max: 2e-3,
            samples: 200,
        }
    }
}

/// Gyro-bias calibration at start-up (section 3.5.2: "data is collected during initialization
/// … such that the present bias can be removed"): running means and variances (Welford) of the
/// gyro axes and of the accelerometer norm; the bias is the gyro mean, given only if the
/// variances show the vehicle was at rest.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GyroBiasCalibrator {
    /// Thresholds.
    pub settings: RestDetectorSettings,
    n: u32,
    gyro_mean: Vector3<f64>,
    gyro_m2: Vector3<f64>,
    accel_mean: f64,
    accel_m2: f64,
}

impl GyroBiasCalibrator {
    /// An empty calibrator.
    pub fn new(settings: RestDetectorSettings) -> Result<Self, MadgwickError> {
        if !(settings.gyro_variance_max > 0.0)
            || !(settings.accel_norm_variance_max > 0.0)
            || settings.samples < 2
        {
            return Err(MadgwickError::BadSettings);
        }
        Ok(Self {
            settings,
            n: 0,
            gyro_mean: Vector3::zeros(),
            gyro_m2: Vector3::zeros(),
            accel_mean: 0.0,
            accel_m2: 0.0,
        })
    }

    /// Adds one sample; non-finite samples are refused and not counted.
    pub fn push(&mut self, gyro: &Vector3<f64>, accel: &Vector3<f64>) -> Result<(), MadgwickError> {
        if !finite3(gyro) || !finite3(accel) {
            return Err(MadgwickError::NonFiniteInput);
        }
        self.n = self.n.saturating_add(1);
        let n = f64::from(self.n);
        let dg = gyro - self.gyro_mean;
        self.gyro_mean += dg / n;
        self.gyro_m2 += dg.component_mul(&(gyro - self.gyro_mean));
        let a = accel.norm();
        let da = a - self.accel_mean;
        self.accel_mean += da / n;
        self.accel_m2 += da * (a - self.accel_mean);
        Ok(())
    }

    /// Samples collected.
    pub fn count(&self) -> u32 {
        self.n
    }

    /// Whether enough samples were collected.
    pub fn is_complete(&self) -> bool {
        self.n >= self.settings.samples
    }

    /// Largest per-axis gyro variance and the accelerometer-norm variance (sample variances).
    pub fn variances(&self) -> (f64, f64) {
        if self.n < 2 {
            return (0.0, 0.0);
        }
        let d = f64::from(self.n - 1);
        (self.gyro_m2.max() / d, self.accel_m2 / d)
    }

    /// Mean accelerometer vector norm (≈ g at rest).
    pub fn mean_accel_norm(&self) -> f64 {
        self.accel_mean
    }

    /// The bias (gyro mean) if enough samples were taken at rest; otherwise a typed error.
    pub fn bias(&self) -> Result<Vector3<f64>, MadgwickError> {
        if !self.is_complete() {
            return Err(MadgwickError::NotEnoughSamples {
                have: self.n,
                needed: self.settings.samples,
            });
        }
        let (gv, av) = self.variances();
        if gv > self.settings.gyro_variance_max || av > self.settings.accel_norm_variance_max {
            return Err(MadgwickError::NotAtRest {
                gyro_variance: gv,
                accel_norm_variance: av,
            });
        }
        Ok(self.gyro_mean)
    }

    /// Forgets all samples.
    pub fn reset(&mut self) {
        self.n = 0;
        self.gyro_mean = Vector3::zeros();
        self.gyro_m2 = Vector3::zeros();
        self.accel_mean = 0.0;
        self.accel_m2 = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::normal;
    use rand::{SeedableRng, rngs::SmallRng};

    /// Independent reference: Madgwick's report written in matrix form, ∇f = Jᵀ f with
    /// f = Rᵀ(q) e₃ − â, plain arrays, no shared code with the filter.
    fn reference_imu(q: [f64; 4], g: [f64; 3], a: [f64; 3], beta: f64, dt: f64) -> [f64; 4] {
        let [q0, q1, q2, q3] = q;
        // ½ q ⊗ [0, ω]
        let qd = [
            0.5 * (-q1 * g[0] - q2 * g[1] - q3 * g[2]),
            0.5 * (q0 * g[0] + q2 * g[2] - q3 * g[1]),
            0.5 * (q0 * g[1] - q1 * g[2] + q3 * g[0]),
            0.5 * (q0 * g[2] + q1 * g[1] - q2 * g[0]),
        ];
        let an = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
        let a = [a[0] / an, a[1] / an, a[2] / an];
        let f = [
            2.0 * (q1 * q3 - q0 * q2) - a[0],
            2.0 * (q0 * q1 + q2 * q3) - a[1],
            2.0 * (0.5 - q1 * q1 - q2 * q2) - a[2],
        ];
        let j = [
            [-2.0 * q2, 2.0 * q3, -2.0 * q0, 2.0 * q1],
            [2.0 * q1, 2.0 * q0, 2.0 * q3, 2.0 * q2],
            [0.0, -4.0 * q1, -4.0 * q2, 0.0],
        ];
        let mut s = [0.0; 4];
        for c in 0..4 {
            for r in 0..3 {
                s[c] += j[r][c] * f[r];
            }
        }
        let sn = (s.iter().map(|v| v * v).sum::<f64>()).sqrt();
        let mut out = [0.0; 4];
        for i in 0..4 {
            out[i] = q[i] + (qd[i] - beta * s[i] / sn) * dt;
        }
        let n = (out.iter().map(|v| v * v).sum::<f64>()).sqrt();
        out.map(|v| v / n)
    }

    #[test]
    fn known_answer_single_update_matches_reference_to_1e_12() {
        let q = Quaternion::from_euler_zyx(0.2, -0.15, 0.7);
        let n = q.norm();
        let q = Quaternion {
            w: q.w / n,
            x: q.x / n,
            y: q.y / n,
            z: q.z / n,
        };
        let cases = [
            ([0.1, -0.2, 0.3], [0.5, -0.3, 9.6], 0.05, 0.01),
            ([1.5, 0.7, -2.0], [-2.0, 1.0, 8.0], 0.1, 0.005),
            ([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 0.05, 0.01),
        ];
        for (g, a, beta, dt) in cases {
            let mut f = Madgwick::new(MadgwickSettings { beta, dt }).unwrap();
            f.q = q;
            f.update_imu(&Vector3::from(g), &Vector3::from(a)).unwrap();
            let r = reference_imu([q.w, q.x, q.y, q.z], g, a, beta, dt);
            for (got, want) in [f.q.w, f.q.x, f.q.y, f.q.z].iter().zip(r.iter()) {
                assert!((got - want).abs() < 1e-12, "{got} vs {want}");
            }
        }
        // Hand-computed: level, no rotation, accel (0, 0, 1): f = 0, ∇f = 0 → correction skipped,
        // q stays the identity.
        let mut f = Madgwick::new(MadgwickSettings::default()).unwrap();
        assert_eq!(
            f.update_imu(&Vector3::zeros(), &Vector3::z()).unwrap(),
            Correction::Skipped
        );
        assert_eq!(f.q, Quaternion::IDENTITY);
        // Hand-computed: level, pure roll rate 1 rad/s, dt 0.01, no accel: q = [1, 0.005, 0, 0]/‖·‖.
        f.update_imu(&Vector3::x(), &Vector3::zeros()).unwrap();
        let n = (1.0f64 + 0.005 * 0.005).sqrt();
        assert!((f.q.w - 1.0 / n).abs() < 1e-15 && (f.q.x - 0.005 / n).abs() < 1e-15);
    }

    #[test]
    fn euler_round_trip_and_rotation_matches_model_zyx() {
        for &(r, p, y) in &[(0.3, -0.7, 2.1), (-2.9, 1.2, -3.0), (0.0, 0.0, 3.1)] {
            let q = Quaternion::from_euler_zyx(r, p, y);
            let (r2, p2, y2) = q.to_euler_zyx();
            assert!((r - r2).abs() < 1e-12 && (p - p2).abs() < 1e-12 && (y - y2).abs() < 1e-12);
            let diff = q.rotation() - model::rotation::zyx(r, p, y);
            assert!(diff.abs().max() < 1e-12);
        }
        // Gimbal lock and a slightly non-unit quaternion: no NaN.
        let h = core::f64::consts::FRAC_1_SQRT_2 * (1.0 + 1e-9);
        let (r, p, y) = Quaternion {
            w: h,
            x: 0.0,
            y: h,
            z: 0.0,
        }
        .to_euler_zyx();
        assert!(r.is_finite() && y.is_finite());
        assert!((p - core::f64::consts::FRAC_PI_2).abs() < 1e-6);
        // Yaw wraps into (−π, π].
        let (_, _, y) = Quaternion::from_euler_zyx(0.0, 0.0, 3.5).to_euler_zyx();
        assert!((y - (3.5 - 2.0 * core::f64::consts::PI)).abs() < 1e-12);
    }

    #[test]
    fn converges_from_30_degree_tilt_within_5_s() {
        let mut rng = SmallRng::seed_from_u64(1);
        let mut f = Madgwick::new(MadgwickSettings::default()).unwrap();
        // True attitude: 30° roll; the filter starts level.
        let truth = Quaternion::from_euler_zyx(30f64.to_radians(), 0.0, 0.0);
        let g_body = truth.rotation().transpose() * Vector3::new(0.0, 0.0, 9.81);
        // Table 3.7 noise (accelerometer variances in G², gyro in (rad/s)²).
        let sa = [
            2.862287e-06f64.sqrt() * 9.81,
            2.929547e-06f64.sqrt() * 9.81,
            3.986317e-06f64.sqrt() * 9.81,
        ];
        let sg = [
            3.722076e-06f64.sqrt(),
            8.430107e-06f64.sqrt(),
            8.312619e-06f64.sqrt(),
        ];
        let mut err = 0.0;
        for _ in 0..500 {
            let a = g_body
                + Vector3::new(
                    sa[0] * normal(&mut rng),
                    sa[1] * normal(&mut rng),
                    sa[2] * normal(&mut rng),
                );
            let g = Vector3::new(
                sg[0] * normal(&mut rng),
                sg[1] * normal(&mut rng),
                sg[2] * normal(&mut rng),
            );
            f.update_imu(&g, &a).unwrap();
            let (r, p, _) = f.euler_zyx();
            err = libm::hypot(r - 30f64.to_radians(), p).to_degrees();
        }
        std::println!("tilt error after 5 s: {err:.3}°");
        assert!(err < 3.0, "tilt error after 5 s = {err}°");
    }

    #[test]
    fn zero_acceleration_integrates_gyro_only_and_nan_is_refused() {
        let mut f = Madgwick::new(MadgwickSettings::default()).unwrap();
        f.q = Quaternion::from_euler_zyx(0.1, 0.2, 0.3);
        let c = f
            .update_imu(&Vector3::new(0.1, 0.0, 0.0), &Vector3::zeros())
            .unwrap();
        assert_eq!(c, Correction::Skipped);
        assert!(f.q.is_finite());
        assert_eq!(f.skipped_corrections, 1);
        let before = f;
        assert_eq!(
            f.update_imu(&Vector3::new(f64::NAN, 0.0, 0.0), &Vector3::z()),
            Err(MadgwickError::NonFiniteInput)
        );
        assert_eq!(
            f.update_imu(&Vector3::zeros(), &Vector3::new(0.0, f64::INFINITY, 1.0)),
            Err(MadgwickError::NonFiniteInput)
        );
        assert_eq!(
            f.update_imu_dt(&Vector3::zeros(), &Vector3::z(), 0.0),
            Err(MadgwickError::BadSamplePeriod)
        );
        assert_eq!(f, before);
        // MARG with a zero magnetometer falls back to IMU; NaN magnetometer refused.
        assert!(
            f.update_marg_dt(&Vector3::zeros(), &Vector3::z(), &Vector3::zeros(), 0.01)
                .is_ok()
        );
        let before = f;
        assert!(
            f.update_marg_dt(
                &Vector3::zeros(),
                &Vector3::z(),
                &Vector3::new(f64::NAN, 0.0, 0.0),
                0.01
            )
            .is_err()
        );
        assert_eq!(f, before);
    }

    #[test]
    fn marg_converges_heading_to_the_magnetic_field() {
        let mut f = Madgwick::new(MadgwickSettings {
            beta: 0.5,
            dt: 0.01,
        })
        .unwrap();
        let truth = Quaternion::from_euler_zyx(0.1, -0.05, 1.0);
        let rt = truth.rotation().transpose();
        // Field pointing north (x) and down, as at mid latitudes.
        let a = rt * Vector3::new(0.0, 0.0, 9.81);
        let m = rt * Vector3::new(20.0, 0.0, -40.0);
        for _ in 0..1000 {
            f.update_marg_dt(&Vector3::zeros(), &a, &m, 0.01).unwrap();
        }
        let (r, p, y) = f.euler_zyx();
        assert!(
            (r - 0.1).abs() < 0.01 && (p + 0.05).abs() < 0.01 && (y - 1.0).abs() < 0.01,
            "{r} {p} {y}"
        );
    }

    #[test]
    fn gyro_bias_calibration_at_rest_and_refusal_while_moving() {
        let mut rng = SmallRng::seed_from_u64(3);
        let bias = Vector3::new(-0.000851, 0.000795, 0.000706); // Table 3.7 means
        let mut cal = GyroBiasCalibrator::new(RestDetectorSettings::default()).unwrap();
        let mut f = Madgwick::new(MadgwickSettings::default()).unwrap();
        assert!(matches!(
            f.calibrate(&cal),
            Err(MadgwickError::NotEnoughSamples { .. })
        ));
        for _ in 0..400 {
            let g =
                bias + Vector3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng)) * 0.0029;
            let a = Vector3::new(0.0, 0.0, 9.81)
                + Vector3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng)) * 0.02;
            cal.push(&g, &a).unwrap();
        }
        let b = f.calibrate(&cal).unwrap();
        assert!((b - bias).norm() < 5e-4, "{b:?}");
        assert_eq!(f.gyro_bias, b);
        // Moving: a 0.5 rad/s rocking motion.
        let mut cal = GyroBiasCalibrator::new(RestDetectorSettings::default()).unwrap();
        for k in 0..400 {
            let w = 0.5 * libm::sin(k as f64 * 0.05);
            cal.push(&Vector3::new(w, 0.0, 0.0), &Vector3::new(0.0, 0.0, 9.81))
                .unwrap();
        }
        let mut f2 = Madgwick::new(MadgwickSettings::default()).unwrap();
        assert!(matches!(
            f2.calibrate(&cal),
            Err(MadgwickError::NotAtRest { .. })
        ));
        assert_eq!(f2.gyro_bias, Vector3::zeros());
        // Shaken: the accelerometer norm varies.
        let mut cal = GyroBiasCalibrator::new(RestDetectorSettings::default()).unwrap();
        for k in 0..400 {
            cal.push(
                &Vector3::zeros(),
                &Vector3::new(0.0, 0.0, 9.81 + libm::sin(k as f64)),
            )
            .unwrap();
        }
        assert!(matches!(cal.bias(), Err(MadgwickError::NotAtRest { .. })));
        assert!(
            cal.push(&Vector3::new(f64::NAN, 0.0, 0.0), &Vector3::z())
                .is_err()
        );
        cal.reset();
        assert_eq!(cal.count(), 0);
    }
}
