//! The 12-state nonlinear quadcopter model, (3.1)–(3.23), and its analytic Jacobians.
//!
//! State `x = [x y z v_x v_y v_z φ θ ψ ω_φ ω_θ ω_ψ]ᵀ` (3.23): world position and velocity, Z-Y-X
//! Euler angles (roll φ, pitch θ, yaw ψ) and body angular rates. Input `u = [T τ_φ τ_θ τ_ψ]ᵀ`:
//! total thrust and body torques, the physical inputs; [`crate::mixer`] maps them to PWM.
//!
//! ```text
//! ṗ = v                                                       (3.11)–(3.13)
//! v̇ = −(k_d/m) v + (T/m) R(φ,θ,ψ) e₃ − g e₃ + D/m             (3.14)–(3.16)
//! [φ̇ θ̇ ψ̇]ᵀ = W(φ,θ) ω                                        (3.6), (3.17)–(3.19)
//! I ω̇ = τ − ω × (I ω)                                          (3.4), (3.20)–(3.22)
//! ```
//!
//! The gyroscopic terms follow Euler's equation (3.4); the expansion (3.5)/(3.20)–(3.22) in the
//! thesis carries the opposite sign (`docs/deviations.md`). The model is singular at θ = ±90°.

use crate::params::Params;
use crate::rotation::zyx_thrust_axis;
use nalgebra::{SMatrix, SVector, Vector3};

/// The 12-element state vector (3.23).
pub type State = SVector<f64, 12>;
/// The physical input `[T, τ_φ, τ_θ, τ_ψ]` (3.23).
pub type Input = SVector<f64, 4>;
/// Jacobian of the state derivative with respect to the state.
pub type StateJacobian = SMatrix<f64, 12, 12>;
/// Jacobian of the state derivative with respect to the input.
pub type InputJacobian = SMatrix<f64, 12, 4>;

/// Index of each state in [`State`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(usize)]
pub enum StateIndex {
    /// World x \[m\].
    X = 0,
    /// World y \[m\].
    Y,
    /// World z \[m\] (up).
    Z,
    /// World velocity along x \[m/s\].
    Vx,
    /// World velocity along y \[m/s\].
    Vy,
    /// World velocity along z \[m/s\].
    Vz,
    /// Roll φ \[rad\].
    Roll,
    /// Pitch θ \[rad\].
    Pitch,
    /// Yaw ψ \[rad\].
    Yaw,
    /// Body roll rate ω_φ \[rad/s\].
    RollRate,
    /// Body pitch rate ω_θ \[rad/s\].
    PitchRate,
    /// Body yaw rate ω_ψ \[rad/s\].
    YawRate,
}

/// Time derivative of the state, (3.11)–(3.22), under input `u` and external force `d` \[N\]
/// in the world frame (the disturbance D of (3.1), e.g. tether tensions (3.36)).
pub fn derivative(params: &Params, x: &State, u: &Input, d: &Vector3<f64>) -> State {
    let m = params.mass;
    let (roll, pitch, yaw) = (x[6], x[7], x[8]);
    let (p, q, r) = (x[9], x[10], x[11]);
    let (sf, cf) = (libm::sin(roll), libm::cos(roll));
    let (st, ct) = (libm::sin(pitch), libm::cos(pitch));
    let tt = st / ct;
    let thrust_axis = zyx_thrust_axis(roll, pitch, yaw);
    let drag = params.air_friction / m;
    let (ixx, iyy, izz) = (params.inertia_xx, params.inertia_yy, params.inertia_zz);

    let mut dx = State::zeros();
    dx[0] = x[3];
    dx[1] = x[4];
    dx[2] = x[5];
    for i in 0..3 {
        dx[3 + i] = -drag * x[3 + i] + u[0] / m * thrust_axis[i] + d[i] / m;
    }
    dx[5] -= params.gravity;
    dx[6] = p + q * sf * tt + r * cf * tt;
    dx[7] = q * cf - r * sf;
    dx[8] = (q * sf + r * cf) / ct;
    dx[9] = (u[1] + (iyy - izz) * q * r) / ixx;
    dx[10] = (u[2] + (izz - ixx) * p * r) / iyy;
    dx[11] = (u[3] + (ixx - iyy) * p * q) / izz;
    dx
}

/// Analytic Jacobians `(∂f/∂x, ∂f/∂u)` of [`derivative`] (independent of `d`).
pub fn jacobians(params: &Params, x: &State, u: &Input) -> (StateJacobian, InputJacobian) {
    let m = params.mass;
    let (roll, pitch, yaw) = (x[6], x[7], x[8]);
    let (p, q, r) = (x[9], x[10], x[11]);
    let (sf, cf) = (libm::sin(roll), libm::cos(roll));
    let (st, ct) = (libm::sin(pitch), libm::cos(pitch));
    let (sp, cp) = (libm::sin(yaw), libm::cos(yaw));
    let tt = st / ct;
    let sec2 = 1.0 / (ct * ct);
    let drag = params.air_friction / m;
    let (ixx, iyy, izz) = (params.inertia_xx, params.inertia_yy, params.inertia_zz);
    let thrust = u[0] / m;

    let mut a = StateJacobian::zeros();
    let mut b = InputJacobian::zeros();
    for i in 0..3 {
        a[(i, 3 + i)] = 1.0;
        a[(3 + i, 3 + i)] = -drag;
    }
    // ∂(R e₃)/∂φ, ∂θ, ∂ψ, columns of the thrust-axis derivative.
    let d_roll = Vector3::new(sp * cf - cp * sf * st, -sf * sp * st - cp * cf, -ct * sf);
    let d_pitch = Vector3::new(cp * cf * ct, cf * sp * ct, -st * cf);
    let d_yaw = Vector3::new(cp * sf - sp * cf * st, cf * cp * st + sp * sf, 0.0);
    let axis = zyx_thrust_axis(roll, pitch, yaw);
    for i in 0..3 {
        a[(3 + i, 6)] = thrust * d_roll[i];
        a[(3 + i, 7)] = thrust * d_pitch[i];
        a[(3 + i, 8)] = thrust * d_yaw[i];
        b[(3 + i, 0)] = axis[i] / m;
    }
    // Euler-angle kinematics (3.17)–(3.19).
    a[(6, 6)] = q * cf * tt - r * sf * tt;
    a[(6, 7)] = (q * sf + r * cf) * sec2;
    a[(6, 9)] = 1.0;
    a[(6, 10)] = sf * tt;
    a[(6, 11)] = cf * tt;
    a[(7, 6)] = -q * sf - r * cf;
    a[(7, 10)] = cf;
    a[(7, 11)] = -sf;
    a[(8, 6)] = (q * cf - r * sf) / ct;
    a[(8, 7)] = (q * sf + r * cf) * st * sec2;
    a[(8, 10)] = sf / ct;
    a[(8, 11)] = cf / ct;
    // Euler's equation (3.4).
    a[(9, 10)] = (iyy - izz) * r / ixx;
    a[(9, 11)] = (iyy - izz) * q / ixx;
    a[(10, 9)] = (izz - ixx) * r / iyy;
    a[(10, 11)] = (izz - ixx) * p / iyy;
    a[(11, 9)] = (ixx - iyy) * q / izz;
    a[(11, 10)] = (ixx - iyy) * p / izz;
    b[(9, 1)] = 1.0 / ixx;
    b[(10, 2)] = 1.0 / iyy;
    b[(11, 3)] = 1.0 / izz;
    (a, b)
}

/// The state and input of hover at position `(x, y, z)` and heading `yaw`: the thrust equals
/// the weight and all else is zero.
pub fn hover(params: &Params, position: Vector3<f64>, yaw: f64) -> (State, Input) {
    let mut x = State::zeros();
    x.fixed_rows_mut::<3>(0).copy_from(&position);
    x[8] = yaw;
    let u = Input::new(params.mass * params.gravity, 0.0, 0.0, 0.0);
    (x, u)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng, rngs::SmallRng};

    fn random_state(rng: &mut SmallRng) -> (State, Input) {
        let mut x = State::zeros();
        for i in 0..6 {
            x[i] = rng.random_range(-5.0..5.0);
        }
        for i in 6..9 {
            x[i] = rng.random_range(-1.2..1.2);
        }
        for i in 9..12 {
            x[i] = rng.random_range(-4.0..4.0);
        }
        let u = Input::new(
            rng.random_range(0.0..12.0),
            rng.random_range(-0.3..0.3),
            rng.random_range(-0.3..0.3),
            rng.random_range(-0.05..0.05),
        );
        (x, u)
    }

    /// Relative difference, scaled by the larger of the two magnitudes and 1.
    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / a.abs().max(b.abs()).max(1.0)
    }

    #[test]
    fn jacobians_match_central_differences_at_100_random_states() {
        let params = Params::default();
        let mut rng = SmallRng::seed_from_u64(7);
        let d = Vector3::new(0.1, -0.2, 0.3);
        let h = 1e-6;
        for _ in 0..100 {
            let (x, u) = random_state(&mut rng);
            let (a, b) = jacobians(&params, &x, &u);
            for j in 0..12 {
                let mut xp = x;
                let mut xm = x;
                xp[j] += h;
                xm[j] -= h;
                let col = (derivative(&params, &xp, &u, &d) - derivative(&params, &xm, &u, &d))
                    / (2.0 * h);
                for i in 0..12 {
                    assert!(
                        rel(a[(i, j)], col[i]) < 1e-6,
                        "A[{i},{j}] = {} vs {}",
                        a[(i, j)],
                        col[i]
                    );
                }
            }
            for j in 0..4 {
                let mut up = u;
                let mut um = u;
                up[j] += h;
                um[j] -= h;
                let col = (derivative(&params, &x, &up, &d) - derivative(&params, &x, &um, &d))
                    / (2.0 * h);
                for i in 0..12 {
                    assert!(
                        rel(b[(i, j)], col[i]) < 1e-6,
                        "B[{i},{j}] = {} vs {}",
                        b[(i, j)],
                        col[i]
                    );
                }
            }
        }
    }

    #[test]
    fn hover_is_an_equilibrium() {
        let params = Params::default();
        let (x, u) = hover(&params, Vector3::new(1.0, 2.0, 3.0), 0.7);
        let dx = derivative(&params, &x, &u, &Vector3::zeros());
        assert!(dx.norm() < 1e-12, "{dx}");
    }

    #[test]
    fn positive_pitch_accelerates_along_x_and_negative_roll_along_y() {
        // Table 3.2: +θ → +x, −φ → +y (at ψ = 0).
        let params = Params::default();
        let (mut x, u) = hover(&params, Vector3::zeros(), 0.0);
        x[7] = 0.1;
        assert!(derivative(&params, &x, &u, &Vector3::zeros())[3] > 0.0);
        x[7] = 0.0;
        x[6] = -0.1;
        assert!(derivative(&params, &x, &u, &Vector3::zeros())[4] > 0.0);
    }

    #[test]
    fn gyroscopic_coupling_follows_eulers_equation() {
        // I ω̇ = −ω × Iω with τ = 0: kinetic energy ½ωᵀIω is conserved.
        let params = Params::default();
        let mut x = State::zeros();
        x[9] = 1.0;
        x[10] = 2.0;
        x[11] = -3.0;
        let dx = derivative(&params, &x, &Input::zeros(), &Vector3::zeros());
        let i = Vector3::new(params.inertia_xx, params.inertia_yy, params.inertia_zz);
        let w = Vector3::new(x[9], x[10], x[11]);
        let wdot = Vector3::new(dx[9], dx[10], dx[11]);
        let energy_rate = w.component_mul(&i).dot(&wdot);
        assert!(energy_rate.abs() < 1e-12, "energy rate {energy_rate}");
        let expected = -w.cross(&w.component_mul(&i)).component_div(&i);
        assert!((wdot - expected).norm() < 1e-9);
    }
}
