//! Linear Kalman filter (2.6)–(2.7), generic over the state dimension `N` and the measurement
//! dimension `M`, with the missing-measurement rule (2.10), a Joseph-form covariance update and a
//! χ² innovation gate; plus the constant-velocity and constant-acceleration models used on the
//! UWB position fixes (section 4.2.1).
//!
//! ```text
//! x⁻ = A x,  P⁻ = A P Aᵀ + Q                                   (2.6)
//! v = y − H x⁻,  S = H P⁻ Hᵀ + R,  K = P⁻ Hᵀ S⁻¹                (2.7)
//! x⁺ = x⁻ + K v,  P⁺ = (I − K H) P⁻ (I − K H)ᵀ + K R Kᵀ        (Joseph form of (2.7))
//! v = 0 when no measurement arrived                            (2.10)
//! ```
//!
//! The Joseph form replaces the thesis' `P⁻ − K S Kᵀ`: the two are equal for the optimal gain, but
//! the Joseph form stays symmetric positive semi-definite under rounding. `P` is symmetrised after
//! every update.

use nalgebra::{SMatrix, SVector, Vector3};

/// Why an update was refused. The filter state is unchanged.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum KfError {
    /// The innovation covariance `S` is not positive definite (bad `R` or `P`).
    #[error("innovation covariance is not positive definite")]
    NotPositiveDefinite,
    /// The update produced a non-finite state or covariance.
    #[error("non-finite result")]
    NonFinite,
}

/// What [`Kf::update`] did with a measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum UpdateOutcome {
    /// Measurement fused; the normalised innovation squared `vᵀ S⁻¹ v` is given.
    Accepted {
        /// Normalised innovation squared.
        nis: f64,
    },
    /// No measurement: prediction only (2.10).
    Missing,
    /// Rejected by the χ² gate (counted in [`KfStats::gated`]).
    Gated {
        /// Normalised innovation squared that exceeded the gate.
        nis: f64,
    },
    /// Measurement contained NaN or infinity (counted in [`KfStats::non_finite`]).
    NonFinite,
}

/// Counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct KfStats {
    /// Measurements fused.
    pub accepted: u32,
    /// Steps without a measurement (2.10).
    pub missing: u32,
    /// Measurements rejected by the χ² gate.
    pub gated: u32,
    /// Non-finite measurements rejected.
    pub non_finite: u32,
}

/// Linear Kalman filter with `N` states and `M` measurements.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Kf<const N: usize, const M: usize> {
    /// State estimate.
    pub x: SVector<f64, N>,
    /// State covariance (symmetric positive definite).
    pub p: SMatrix<f64, N, N>,
    /// Motion model `A` (2.6).
    pub a: SMatrix<f64, N, N>,
    /// Process-noise covariance `Q`.
    pub q: SMatrix<f64, N, N>,
    /// Measurement model `H`.
    pub h: SMatrix<f64, M, N>,
    /// Measurement-noise covariance `R`.
    pub r: SMatrix<f64, M, M>,
    /// χ² gate on `vᵀ S⁻¹ v`; `None` accepts every finite measurement.
    pub gate: Option<f64>,
    /// Counters.
    pub stats: KfStats,
}

impl<const N: usize, const M: usize> Kf<N, M> {
    /// Prediction (2.6).
    pub fn predict(&mut self) {
        let x = self.a * self.x;
        let p = self.a * self.p * self.a.transpose() + self.q;
        if x.iter().all(|v| v.is_finite()) && p.iter().all(|v| v.is_finite()) {
            self.x = x;
            self.p = symmetrise(&p);
        }
    }

    /// Update (2.7) with the missing-measurement rule (2.10): `None` leaves the prediction.
    pub fn update(&mut self, y: Option<&SVector<f64, M>>) -> Result<UpdateOutcome, KfError> {
        let Some(y) = y else {
            self.stats.missing = self.stats.missing.saturating_add(1);
            return Ok(UpdateOutcome::Missing);
        };
        if !y.iter().all(|v| v.is_finite()) {
            self.stats.non_finite = self.stats.non_finite.saturating_add(1);
            return Ok(UpdateOutcome::NonFinite);
        }
        let v = y - self.h * self.x;
        match joseph_update(&mut self.x, &mut self.p, &self.h, &self.r, &v, self.gate)? {
            Some(nis) => {
                self.stats.accepted = self.stats.accepted.saturating_add(1);
                Ok(UpdateOutcome::Accepted { nis })
            }
            None => {
                self.stats.gated = self.stats.gated.saturating_add(1);
                let nis = nis(&self.h, &self.p, &self.r, &v).unwrap_or(f64::INFINITY);
                Ok(UpdateOutcome::Gated { nis })
            }
        }
    }

    /// [`Self::predict`] then [`Self::update`].
    pub fn step(&mut self, y: Option<&SVector<f64, M>>) -> Result<UpdateOutcome, KfError> {
        self.predict();
        self.update(y)
    }
}

fn nis<const N: usize, const M: usize>(
    h: &SMatrix<f64, M, N>,
    p: &SMatrix<f64, N, N>,
    r: &SMatrix<f64, M, M>,
    v: &SVector<f64, M>,
) -> Option<f64> {
    let s = h * p * h.transpose() + r;
    let chol = s.cholesky()?;
    Some(v.dot(&chol.solve(v)))
}

/// Joseph-form update with a generic linear `H`, shared by the KF and the EKFs. Returns the NIS
/// if accepted, `None` if gated. On error `x` and `p` are unchanged.
pub(crate) fn joseph_update<const N: usize, const M: usize>(
    x: &mut SVector<f64, N>,
    p: &mut SMatrix<f64, N, N>,
    h: &SMatrix<f64, M, N>,
    r: &SMatrix<f64, M, M>,
    v: &SVector<f64, M>,
    gate: Option<f64>,
) -> Result<Option<f64>, KfError> {
    let hp = h * *p; // M×N
    let s = hp * h.transpose() + r;
    let chol = s.cholesky().ok_or(KfError::NotPositiveDefinite)?;
    let s_inv_v = chol.solve(v);
    let nis = v.dot(&s_inv_v);
    if !nis.is_finite() {
        return Err(KfError::NonFinite);
    }
    if gate.is_some_and(|g| nis > g) {
        return Ok(None);
    }
    // K = P Hᵀ S⁻¹ = (S⁻¹ H P)ᵀ.
    let k: SMatrix<f64, N, M> = chol.solve(&hp).transpose();
    let xn = *x + k * v;
    let ikh = SMatrix::<f64, N, N>::identity() - k * h;
    let pn = ikh * *p * ikh.transpose() + k * r * k.transpose();
    if !xn.iter().all(|e| e.is_finite()) || !pn.iter().all(|e| e.is_finite()) {
        return Err(KfError::NonFinite);
    }
    *x = xn;
    *p = symmetrise(&pn);
    Ok(Some(nis))
}

/// `(P + Pᵀ)/2`.
pub(crate) fn symmetrise<const N: usize>(p: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
    (p + p.transpose()) * 0.5
}

/// Constant-velocity filter on 3-D position fixes: state `[p, v]`.
pub type CvKf = Kf<6, 3>;
/// Constant-acceleration filter on 3-D position fixes: state `[p, v, a]`.
pub type CaKf = Kf<9, 3>;

impl Kf<6, 3> {
    /// Constant-velocity model (4.2.1) with period `dt`, white-acceleration spectral density
    /// `q_accel` \[m²/s³\] (discrete `Q` per axis `q [[dt³/3, dt²/2], [dt²/2, dt]]`), and fix
    /// variances `r` \[m²\] per axis (Table 4.3: 0.0105, 0.0066 raw in x, y). Starts at `p0` with
    /// position variance `r` and velocity variance 1 m²/s².
    pub fn constant_velocity(dt: f64, q_accel: f64, r: Vector3<f64>, p0: Vector3<f64>) -> Self {
        let mut a = SMatrix::<f64, 6, 6>::identity();
        let mut q = SMatrix::<f64, 6, 6>::zeros();
        let mut h = SMatrix::<f64, 3, 6>::zeros();
        let mut p = SMatrix::<f64, 6, 6>::zeros();
        let mut x = SVector::<f64, 6>::zeros();
        for i in 0..3 {
            a[(i, 3 + i)] = dt;
            q[(i, i)] = q_accel * dt * dt * dt / 3.0;
            q[(i, 3 + i)] = q_accel * dt * dt / 2.0;
            q[(3 + i, i)] = q[(i, 3 + i)];
            q[(3 + i, 3 + i)] = q_accel * dt;
            h[(i, i)] = 1.0;
            p[(i, i)] = r[i];
            p[(3 + i, 3 + i)] = 1.0;
            x[i] = p0[i];
        }
        Self {
            x,
            p,
            a,
            q,
            h,
            r: SMatrix::from_diagonal(&r),
            gate: None,
            stats: KfStats::default(),
        }
    }
}

impl Kf<9, 3> {
    /// Constant-acceleration model (4.2.1) with period `dt`, white-jerk spectral density `q_jerk`
    /// \[m²/s⁵\] (discrete `Q` per axis from the integrated white jerk), and fix variances `r`.
    /// Starts at `p0` with position variance `r`, velocity variance 1, acceleration variance 1.
    pub fn constant_acceleration(dt: f64, q_jerk: f64, r: Vector3<f64>, p0: Vector3<f64>) -> Self {
        let mut a = SMatrix::<f64, 9, 9>::identity();
        let mut q = SMatrix::<f64, 9, 9>::zeros();
        let mut h = SMatrix::<f64, 3, 9>::zeros();
        let mut p = SMatrix::<f64, 9, 9>::zeros();
        let mut x = SVector::<f64, 9>::zeros();
        let (t2, t3, t4, t5) = (
            dt * dt,
            dt * dt * dt,
            dt * dt * dt * dt,
            dt * dt * dt * dt * dt,
        );
        let qb = [
            [t5 / 20.0, t4 / 8.0, t3 / 6.0],
            [t4 / 8.0, t3 / 3.0, t2 / 2.0],
            [t3 / 6.0, t2 / 2.0, dt],
        ];
        for i in 0..3 {
            a[(i, 3 + i)] = dt;
            a[(i, 6 + i)] = 0.5 * t2;
            a[(3 + i, 6 + i)] = dt;
            for r_ in 0..3 {
                for c in 0..3 {
                    q[(3 * r_ + i, 3 * c + i)] = q_jerk * qb[r_][c];
                }
            }
            h[(i, i)] = 1.0;
            p[(i, i)] = r[i];
            p[(3 + i, 3 + i)] = 1.0;
            p[(6 + i, 6 + i)] = 1.0;
            x[i] = p0[i];
        }
        Self {
            x,
            p,
            a,
            q,
            h,
            r: SMatrix::from_diagonal(&r),
            gate: None,
            stats: KfStats::default(),
        }
    }
}

impl<const N: usize> Kf<N, 3> {
    /// Position estimate (the first three states).
    pub fn position(&self) -> Vector3<f64> {
        Vector3::new(self.x[0], self.x[1], self.x[2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chi2::{Confidence, quantile};
    use crate::testutil::normal;
    use rand::{SeedableRng, rngs::SmallRng};

    const R: [f64; 3] = [0.0105, 0.0066, 0.0105];

    #[test]
    fn constant_acceleration_lags_less_than_constant_velocity_on_a_ramp() {
        let dt = 0.1;
        let r = Vector3::from(R);
        let mut rng = SmallRng::seed_from_u64(11);
        let acc = Vector3::new(0.3, -0.2, 0.1);
        let mut cv = CvKf::constant_velocity(dt, 0.05, r, Vector3::zeros());
        let mut ca = CaKf::constant_acceleration(dt, 0.05, r, Vector3::zeros());
        let (mut lag_cv, mut lag_ca, mut n) = (0.0, 0.0, 0.0);
        for k in 1..=300 {
            let t = k as f64 * dt;
            let truth = acc * (0.5 * t * t);
            let y = truth
                + Vector3::new(
                    R[0].sqrt() * normal(&mut rng),
                    R[1].sqrt() * normal(&mut rng),
                    R[2].sqrt() * normal(&mut rng),
                );
            cv.step(Some(&y)).unwrap();
            ca.step(Some(&y)).unwrap();
            if k > 100 {
                // Lag: error along the direction of motion (mean over the last 20 s).
                let dir = acc.normalize();
                lag_cv += (truth - cv.position()).dot(&dir);
                lag_ca += (truth - ca.position()).dot(&dir);
                n += 1.0;
            }
        }
        let (lag_cv, lag_ca) = (lag_cv / n, lag_ca / n);
        std::println!("mean lag CV {lag_cv:.4} m, CA {lag_ca:.4} m");
        assert!(
            lag_cv > 0.0 && lag_ca.abs() < 0.5 * lag_cv,
            "CV {lag_cv}, CA {lag_ca}"
        );
        assert_eq!(cv.stats.accepted, 300);
    }

    #[test]
    fn missing_measurements_predict_only_and_covariance_grows() {
        let mut kf = CvKf::constant_velocity(0.1, 0.05, Vector3::from(R), Vector3::zeros());
        kf.x[3] = 1.0;
        for _ in 0..20 {
            kf.step(Some(&Vector3::new(kf.x[0] + 0.1, 0.0, 0.0)))
                .unwrap();
        }
        let p_before = kf.p[(0, 0)];
        let x_before = kf.x;
        assert_eq!(kf.step(None).unwrap(), UpdateOutcome::Missing);
        assert_eq!(kf.x, kf.a * x_before);
        assert!(kf.p[(0, 0)] > p_before);
        assert_eq!(kf.stats.missing, 1);
    }

    #[test]
    fn gate_rejects_and_counts_outliers_and_nan_is_rejected() {
        let mut kf = CvKf::constant_velocity(0.1, 0.05, Vector3::from(R), Vector3::zeros());
        kf.gate = Some(quantile(3, Confidence::P999));
        for _ in 0..20 {
            kf.step(Some(&Vector3::zeros())).unwrap();
        }
        let before = kf;
        kf.predict();
        let predicted = kf;
        let out = kf.update(Some(&Vector3::new(5.0, 0.0, 0.0))).unwrap();
        assert!(matches!(out, UpdateOutcome::Gated { nis } if nis > 16.266));
        assert_eq!(kf.x, predicted.x);
        assert_eq!(kf.stats.gated, 1);
        let out = kf.update(Some(&Vector3::new(f64::NAN, 0.0, 0.0))).unwrap();
        assert_eq!(out, UpdateOutcome::NonFinite);
        assert_eq!(kf.stats.non_finite, 1);
        assert_eq!(kf.x, predicted.x);
        assert_eq!(kf.p, predicted.p);
        let _ = before;
    }

    #[test]
    fn covariance_stays_symmetric_positive_definite() {
        let mut kf = CaKf::constant_acceleration(
            0.01,
            10.0,
            Vector3::new(1e-6, 1e-6, 1e-6),
            Vector3::zeros(),
        );
        for k in 0..5000 {
            kf.step(Some(&Vector3::new(k as f64 * 0.01, 0.0, 0.0)))
                .unwrap();
        }
        assert_eq!(kf.p, kf.p.transpose());
        assert!(kf.p.cholesky().is_some());
    }
}
