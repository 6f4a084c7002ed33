//! Parameter identification, thesis section 3.6: the motor constant from hover (3.82) and the
//! roll and pitch inertias by linear least squares (3.85)–(3.90).

/// Why an identification was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum IdentificationError {
    /// An input is NaN, infinite, or a physical constant is not positive.
    #[error("non-finite or non-positive input")]
    BadInput,
    /// Too few samples, or slices of different lengths.
    #[error("not enough samples")]
    NotEnoughSamples,
    /// The regressor carries no excitation (`XᵀX = 0`) or the estimate is not positive.
    #[error("regressor not excited or estimate not positive")]
    NotIdentifiable,
}

/// Motor constant from the hover PWM of the four motors (3.82):
/// `c_m = m g / (k (u₁² + u₂² + u₃² + u₄²))`.
pub fn motor_constant_from_hover(
    mass: f64,
    gravity: f64,
    lift_constant: f64,
    pwm: &[f64; 4],
) -> Result<f64, IdentificationError> {
    let positive_finite = |v: f64| v > 0.0 && v.is_finite();
    if !(positive_finite(mass) && positive_finite(gravity) && positive_finite(lift_constant)) {
        return Err(IdentificationError::BadInput);
    }
    if !pwm.iter().all(|u| u.is_finite()) {
        return Err(IdentificationError::BadInput);
    }
    let s: f64 = pwm.iter().map(|u| u * u).sum();
    if !(s > 0.0) {
        return Err(IdentificationError::NotIdentifiable);
    }
    Ok(mass * gravity / (lift_constant * s))
}

/// (3.82) over many hover samples: the mean of `Σᵢ uᵢ²` replaces the single sample.
pub fn motor_constant_from_hover_samples(
    mass: f64,
    gravity: f64,
    lift_constant: f64,
    samples: &[[f64; 4]],
) -> Result<f64, IdentificationError> {
    if samples.is_empty() {
        return Err(IdentificationError::NotEnoughSamples);
    }
    let mut sum = 0.0;
    for s in samples {
        if !s.iter().all(|u| u.is_finite()) {
            return Err(IdentificationError::BadInput);
        }
        sum += s.iter().map(|u| u * u).sum::<f64>();
    }
    let mean = sum / samples.len() as f64;
    let rms = libm::sqrt(mean / 4.0);
    motor_constant_from_hover(mass, gravity, lift_constant, &[rms; 4])
}

/// Streaming least squares for one axis of (3.87)/(3.88): `y_k = ω_{k+1} − ω_k`,
/// `X_k = Δt τ_k`, `β̂ = (XᵀX)⁻¹ Xᵀ y` (3.89)/(3.90), inertia `1/β̂`. No storage of the samples.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct InertiaLls {
    xx: f64,
    xy: f64,
    n: u32,
}

impl InertiaLls {
    /// Empty accumulator.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds the pair `(ω_k, ω_{k+1})` with torque `τ_k` held over `dt`. Non-finite samples are
    /// refused and not counted.
    pub fn push(
        &mut self,
        omega_k: f64,
        omega_next: f64,
        torque_k: f64,
        dt: f64,
    ) -> Result<(), IdentificationError> {
        if !(omega_k.is_finite()
            && omega_next.is_finite()
            && torque_k.is_finite()
            && dt.is_finite()
            && dt > 0.0)
        {
            return Err(IdentificationError::BadInput);
        }
        let x = dt * torque_k;
        self.xx += x * x;
        self.xy += x * (omega_next - omega_k);
        self.n = self.n.saturating_add(1);
        Ok(())
    }

    /// Samples used.
    pub fn count(&self) -> u32 {
        self.n
    }

    /// `β̂ = 1/I` (3.89)/(3.90).
    pub fn beta(&self) -> Result<f64, IdentificationError> {
        if self.n < 2 {
            return Err(IdentificationError::NotEnoughSamples);
        }
        if !(self.xx > 0.0) {
            return Err(IdentificationError::NotIdentifiable);
        }
        Ok(self.xy / self.xx)
    }

    /// Inertia `1/β̂` \[kg m²\].
    pub fn inertia(&self) -> Result<f64, IdentificationError> {
        let b = self.beta()?;
        if !(b > 0.0) || !b.is_finite() {
            return Err(IdentificationError::NotIdentifiable);
        }
        Ok(1.0 / b)
    }
}

/// Batch form of [`InertiaLls`]: `rates[k]` are the gyro samples of one axis, `torques[k]` the
/// torque applied from sample `k` to `k + 1` (same length; the last torque is unused).
pub fn inertia_from_rates(
    rates: &[f64],
    torques: &[f64],
    dt: f64,
) -> Result<f64, IdentificationError> {
    if rates.len() != torques.len() || rates.len() < 3 {
        return Err(IdentificationError::NotEnoughSamples);
    }
    let mut lls = InertiaLls::new();
    for k in 0..rates.len() - 1 {
        lls.push(rates[k], rates[k + 1], torques[k], dt)?;
    }
    lls.inertia()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{normal, rk4};
    use model::{Input, Params, State};
    use nalgebra::Vector3;
    use rand::{SeedableRng, rngs::SmallRng};
    use std::vec::Vec;

    #[test]
    fn thesis_hover_pwm_gives_the_thesis_motor_constant() {
        // 3.6.2: u = 56.7062 % at m = 0.4234 kg, k = 1.0107e-5 → c_m = 31.9513.
        let cm = motor_constant_from_hover(0.4234, 9.81, 1.0107e-5, &[56.7062; 4]).unwrap();
        assert!((cm - 31.9513).abs() < 1e-3, "{cm}");
        assert!(motor_constant_from_hover(0.4234, 9.81, 1.0107e-5, &[f64::NAN; 4]).is_err());
        assert!(motor_constant_from_hover(0.4234, 9.81, 1.0107e-5, &[0.0; 4]).is_err());
    }

    #[test]
    fn recovers_motor_constant_and_inertias_within_2_percent_from_simulated_data() {
        let params = Params::default();
        let mut rng = SmallRng::seed_from_u64(41);
        // Hover PWM with 1 % noise per motor.
        let u0 = params.hover_pwm();
        let samples: Vec<[f64; 4]> = (0..500)
            .map(|_| core::array::from_fn(|_| u0 * (1.0 + 0.01 * normal(&mut rng))))
            .collect();
        let cm = motor_constant_from_hover_samples(
            params.mass,
            params.gravity,
            params.lift_constant,
            &samples,
        )
        .unwrap();
        let e_cm = (cm - params.motor_constant).abs() / params.motor_constant;

        // Fig. 3.32-like experiment: sine torques (A = 0.004 N m, white noise with 3σ = A/3) on
        // roll and pitch in open loop at hover thrust, gyro at 100 Hz with Table 3.7 noise.
        let dt = 0.01;
        let a = 0.004;
        let mut x = State::zeros();
        x[2] = 1.0;
        let (mut lx, mut ly) = (InertiaLls::new(), InertiaLls::new());
        let sg = [3.722076e-06f64.sqrt(), 8.430107e-06f64.sqrt()];
        let mut meas = [
            x[9] + sg[0] * normal(&mut rng),
            x[10] + sg[1] * normal(&mut rng),
        ];
        for k in 0..2000 {
            let t = k as f64 * dt;
            let tau_x =
                a * libm::sin(2.0 * core::f64::consts::PI * 0.5 * t) + a / 9.0 * normal(&mut rng);
            let tau_y = a * libm::sin(2.0 * core::f64::consts::PI * 0.7 * t + 1.0)
                + a / 9.0 * normal(&mut rng);
            let u = Input::new(params.mass * params.gravity, tau_x, tau_y, 0.0);
            x = rk4(&params, &x, &u, &Vector3::zeros(), dt);
            let next = [
                x[9] + sg[0] * normal(&mut rng),
                x[10] + sg[1] * normal(&mut rng),
            ];
            lx.push(meas[0], next[0], tau_x, dt).unwrap();
            ly.push(meas[1], next[1], tau_y, dt).unwrap();
            meas = next;
        }
        let ixx = lx.inertia().unwrap();
        let iyy = ly.inertia().unwrap();
        let e_xx = (ixx - params.inertia_xx).abs() / params.inertia_xx;
        let e_yy = (iyy - params.inertia_yy).abs() / params.inertia_yy;
        std::println!(
            "c_m error {:.3} %, I_xx {ixx:.6e} ({:.3} %), I_yy {iyy:.6e} ({:.3} %)",
            e_cm * 100.0,
            e_xx * 100.0,
            e_yy * 100.0
        );
        assert!(e_cm < 0.02 && e_xx < 0.02 && e_yy < 0.02);
    }

    #[test]
    fn unexcited_or_bad_data_is_refused() {
        assert_eq!(
            inertia_from_rates(&[0.0; 10], &[0.0; 10], 0.01),
            Err(IdentificationError::NotIdentifiable)
        );
        assert_eq!(
            inertia_from_rates(&[0.0; 2], &[0.0; 2], 0.01),
            Err(IdentificationError::NotEnoughSamples)
        );
        let mut l = InertiaLls::new();
        assert!(l.push(f64::NAN, 0.0, 1.0, 0.01).is_err());
        assert_eq!(l.count(), 0);
        // Exact data: ω_{k+1} − ω_k = Δt τ / I.
        let i = 0.0017;
        let tau = [0.001, -0.002, 0.003, 0.0005];
        let mut w = [0.0; 4];
        for k in 0..3 {
            w[k + 1] = w[k] + 0.01 * tau[k] / i;
        }
        assert!((inertia_from_rates(&w, &tau, 0.01).unwrap() - i).abs() < 1e-15);
    }
}
