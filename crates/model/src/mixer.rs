//! Thrust and torques ↔ motor PWM, (3.8)–(3.10) and (3.57).
//!
//! Motors M1…M4 (Table 3.1): the pair M1/M3 sets roll, M2/M4 sets pitch, and the two pairs spin
//! in opposite directions for yaw. Each gives thrust `f_i = k c_m u_i²` with `u_i` in percent.
//! The map (3.9) from squared PWM to `[T, τ_φ, τ_θ, τ_ψ]` is
//!
//! ```text
//! ⎡T  ⎤   ⎡ kc_m    kc_m    kc_m   kc_m ⎤ ⎡u₁²⎤
//! ⎢τ_φ⎥ = ⎢−Lkc_m   0       Lkc_m  0    ⎥ ⎢u₂²⎥
//! ⎢τ_θ⎥   ⎢ 0      −Lkc_m   0      Lkc_m⎥ ⎢u₃²⎥
//! ⎣τ_ψ⎦   ⎣ bc_m   −bc_m    bc_m  −bc_m ⎦ ⎣u₄²⎦
//! ```
//!
//! and its inverse (3.10) gives `u_i² = (T L b ∓ 2 b τ ± L k τ_ψ) / (4 L b c_m k)`.

use crate::dynamics::Input;
use crate::params::Params;
use nalgebra::{Matrix4, Vector4};

/// PWM of the four motors \[%\].
pub type Pwm = Vector4<f64>;

/// Result of mixing: the PWM sent to the motors and which of them were saturated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MixerOutput {
    /// PWM per motor, always within `[pwm_min, pwm_max]`.
    pub pwm: Pwm,
    /// `true` for a motor whose requested PWM was outside the range (or not finite) and clipped.
    pub clipped: [bool; 4],
}

impl MixerOutput {
    /// Whether any motor was clipped.
    pub fn saturated(&self) -> bool {
        self.clipped.iter().any(|&c| c)
    }
}

/// The allocation matrix of (3.9), mapping squared PWM to `[T, τ_φ, τ_θ, τ_ψ]`.
pub fn allocation_matrix(params: &Params) -> Matrix4<f64> {
    let kc = params.thrust_per_pwm_squared();
    let lkc = params.arm_length * kc;
    let bc = params.drag_constant * params.motor_constant;
    Matrix4::new(
        kc, kc, kc, kc, -lkc, 0.0, lkc, 0.0, 0.0, -lkc, 0.0, lkc, bc, -bc, bc, -bc,
    )
}

/// Squared PWM per motor that realises `u = [T, τ_φ, τ_θ, τ_ψ]` exactly, (3.10). Entries may be
/// negative when `u` is not realisable.
pub fn pwm_squared(params: &Params, u: &Input) -> Vector4<f64> {
    let (k, cm, l, b) = (
        params.lift_constant,
        params.motor_constant,
        params.arm_length,
        params.drag_constant,
    );
    let (t, tf, tt, tp) = (u[0], u[1], u[2], u[3]);
    let den = 4.0 * l * b * cm * k;
    Vector4::new(
        (t * l * b - 2.0 * b * tf + l * k * tp) / den,
        (t * l * b - 2.0 * b * tt - l * k * tp) / den,
        (t * l * b + 2.0 * b * tf + l * k * tp) / den,
        (t * l * b + 2.0 * b * tt - l * k * tp) / den,
    )
}

/// Mixer (3.10)/(3.57): the PWM per motor for `u = [T, τ_φ, τ_θ, τ_ψ]`, each clipped to
/// `[pwm_min, pwm_max]`, with the clipped motors reported. A non-finite request sends that
/// motor to `pwm_min` and reports it clipped, so the output is always a valid command.
pub fn mix(params: &Params, u: &Input) -> MixerOutput {
    let squared = pwm_squared(params, u);
    let (lo, hi) = (params.pwm_min, params.pwm_max);
    let mut pwm = Pwm::zeros();
    let mut clipped = [false; 4];
    for i in 0..4 {
        let s = squared[i];
        let requested = if s.is_finite() {
            libm::sqrt(s.max(0.0))
        } else {
            f64::NAN
        };
        pwm[i] = if requested.is_finite() {
            requested.clamp(lo, hi)
        } else {
            lo
        };
        // A negative square cannot be realised even when pwm_min is 0.
        clipped[i] = !requested.is_finite() || s < lo * lo || requested > hi || s < 0.0;
    }
    MixerOutput { pwm, clipped }
}

/// Thrust and torques `[T, τ_φ, τ_θ, τ_ψ]` produced by the given PWM, (3.9).
pub fn thrust_torque(params: &Params, pwm: &Pwm) -> Input {
    allocation_matrix(params) * pwm.component_mul(pwm)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn hover_thrust_gives_56_7_percent_on_every_motor() {
        let p = Params::default();
        let out = mix(&p, &Input::new(p.mass * p.gravity, 0.0, 0.0, 0.0));
        for i in 0..4 {
            assert!(
                (out.pwm[i] - 56.7).abs() < 0.05,
                "motor {i}: {}",
                out.pwm[i]
            );
        }
        assert!(!out.saturated());
    }

    #[test]
    fn mixing_inverts_the_allocation() {
        let p = Params::default();
        let u = Input::new(4.5, 0.02, -0.03, 0.004);
        let out = mix(&p, &u);
        assert!(!out.saturated());
        assert_relative_eq!(thrust_torque(&p, &out.pwm), u, epsilon = 1e-9);
        // The closed form (3.10) is the inverse of the matrix (3.9).
        let inv = allocation_matrix(&p).try_inverse().unwrap();
        assert_relative_eq!(inv * u, pwm_squared(&p, &u), max_relative = 1e-9);
    }

    #[test]
    fn torque_signs_follow_table_3_1() {
        let p = Params::default();
        let hover = p.mass * p.gravity;
        let roll = mix(&p, &Input::new(hover, 0.05, 0.0, 0.0)).pwm;
        assert!(roll[2] > roll[0] && (roll[1] - roll[3]).abs() < 1e-9); // M3 up, M1 down
        let pitch = mix(&p, &Input::new(hover, 0.0, 0.05, 0.0)).pwm;
        assert!(pitch[3] > pitch[1] && (pitch[0] - pitch[2]).abs() < 1e-9); // M4 up, M2 down
        let yaw = mix(&p, &Input::new(hover, 0.0, 0.0, 0.01)).pwm;
        assert!(yaw[0] > yaw[1] && yaw[2] > yaw[3]); // M1, M3 up
    }

    #[test]
    fn saturation_is_reported_per_motor() {
        let p = Params::default();
        let out = mix(&p, &Input::new(p.mass * p.gravity, 0.6, 0.0, 0.0));
        assert_eq!(out.clipped, [true, false, true, false]);
        assert_eq!(out.pwm[0], 0.0);
        assert_eq!(out.pwm[2], 100.0);
        let out = mix(&p, &Input::new(f64::NAN, 0.0, 0.0, 0.0));
        assert_eq!(out.clipped, [true; 4]);
        assert!(
            out.pwm
                .iter()
                .all(|v| v.is_finite() && (0.0..=100.0).contains(v))
        );
    }
}
