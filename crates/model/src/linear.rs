//! Decoupled linear models of the three controllers, (3.39)–(3.48) and (3.63), and their
//! forward-Euler discretisation `x_{k+1} = (I + Δt A) x_k + Δt B u_k`, (3.50)–(3.52), (3.64).
//!
//! Linearised about hover with the small-angle approximation (3.39):
//! * altitude `[z, v_z]`, input `G = T/m + d̃_z` (3.42);
//! * position `[x, v_x, y, v_y]`, inputs `[θ, φ]` (3.45);
//! * attitude `[φ, ω_φ, θ, ω_θ, ψ, ω_ψ]`, inputs `[τ_φ, τ_θ, τ_ψ]` (3.48);
//! * formation-augmented position `[x, v_x, y, v_y, x_f, y_f]`, inputs `[θ, φ]` (3.63), where
//!   `x_f, y_f` integrate the same velocities as `x, y` and are weighted against the formation
//!   reference instead of the target.

use crate::params::Params;
use nalgebra::SMatrix;

/// A linear time-invariant model `ẋ = A x + B u` (continuous) or `x⁺ = A x + B u` (discrete).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinearModel<const N: usize, const M: usize> {
    /// State matrix.
    pub a: SMatrix<f64, N, N>,
    /// Input matrix.
    pub b: SMatrix<f64, N, M>,
}

impl<const N: usize, const M: usize> LinearModel<N, M> {
    /// Forward-Euler discretisation with step `dt` (3.50)–(3.52): `(I + Δt A, Δt B)`.
    pub fn discretize_euler(&self, dt: f64) -> Self {
        Self {
            a: SMatrix::identity() + self.a * dt,
            b: self.b * dt,
        }
    }
}

/// Altitude model (3.42): state `[z, v_z]`, input `G`.
pub fn altitude(params: &Params) -> LinearModel<2, 1> {
    let drag = params.air_friction / params.mass;
    LinearModel {
        a: SMatrix::<f64, 2, 2>::new(0.0, 1.0, 0.0, -drag),
        b: SMatrix::<f64, 2, 1>::new(0.0, 1.0),
    }
}

/// Position model (3.45): state `[x, v_x, y, v_y]`, inputs `[θ, φ]`.
pub fn position(params: &Params) -> LinearModel<4, 2> {
    let drag = params.air_friction / params.mass;
    let g = params.gravity;
    let mut a = SMatrix::<f64, 4, 4>::zeros();
    a[(0, 1)] = 1.0;
    a[(1, 1)] = -drag;
    a[(2, 3)] = 1.0;
    a[(3, 3)] = -drag;
    let mut b = SMatrix::<f64, 4, 2>::zeros();
    b[(1, 0)] = g;
    b[(3, 1)] = -g;
    LinearModel { a, b }
}

/// Formation-augmented position model (3.63): state `[x, v_x, y, v_y, x_f, y_f]`, inputs `[θ, φ]`.
///
/// `x − x_f` and `y − y_f` are constant under any input: the pair has two uncontrollable modes at
/// eigenvalue 0 (1 after discretisation), so no stabilising DARE solution exists for it.
pub fn formation_position(params: &Params) -> LinearModel<6, 2> {
    let base = position(params);
    let mut a = SMatrix::<f64, 6, 6>::zeros();
    a.fixed_view_mut::<4, 4>(0, 0).copy_from(&base.a);
    a[(4, 1)] = 1.0;
    a[(5, 3)] = 1.0;
    let mut b = SMatrix::<f64, 6, 2>::zeros();
    b.fixed_view_mut::<4, 2>(0, 0).copy_from(&base.b);
    LinearModel { a, b }
}

/// Attitude model (3.48): state `[φ, ω_φ, θ, ω_θ, ψ, ω_ψ]`, inputs `[τ_φ, τ_θ, τ_ψ]`.
pub fn attitude(params: &Params) -> LinearModel<6, 3> {
    let mut a = SMatrix::<f64, 6, 6>::zeros();
    let mut b = SMatrix::<f64, 6, 3>::zeros();
    let inertia = [params.inertia_xx, params.inertia_yy, params.inertia_zz];
    for axis in 0..3 {
        a[(2 * axis, 2 * axis + 1)] = 1.0;
        b[(2 * axis + 1, axis)] = 1.0 / inertia[axis];
    }
    LinearModel { a, b }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics;
    use approx::assert_relative_eq;
    use nalgebra::Vector3;

    #[test]
    fn discrete_models_match_the_printed_matrices() {
        let p = Params::default();
        let dt = 0.025;
        let drag = 1.0 - dt * p.air_friction / p.mass;
        let alt = altitude(&p).discretize_euler(dt);
        assert_relative_eq!(alt.a, SMatrix::<f64, 2, 2>::new(1.0, dt, 0.0, drag));
        assert_relative_eq!(alt.b, SMatrix::<f64, 2, 1>::new(0.0, dt));
        let pos = formation_position(&p).discretize_euler(dt);
        // (3.64): the formation states integrate the velocities.
        assert_eq!(pos.a[(4, 1)], dt);
        assert_eq!(pos.a[(5, 3)], dt);
        assert_eq!(pos.a[(1, 1)], drag);
        assert_relative_eq!(pos.b[(1, 0)], p.gravity * dt);
        assert_relative_eq!(pos.b[(3, 1)], -p.gravity * dt);
        let att = attitude(&p).discretize_euler(dt);
        assert_relative_eq!(att.b[(1, 0)], dt / p.inertia_xx);
        assert_relative_eq!(att.b[(5, 2)], dt / p.inertia_zz);
    }

    #[test]
    fn linear_models_are_the_jacobians_of_the_nonlinear_model_at_hover() {
        let p = Params::default();
        let (x0, u0) = dynamics::hover(&p, Vector3::zeros(), 0.0);
        let (a, b) = dynamics::jacobians(&p, &x0, &u0);
        // Position: rows v_x, v_y, columns θ (7), φ (6).
        let pos = position(&p);
        assert_relative_eq!(a[(3, 7)], pos.b[(1, 0)], epsilon = 1e-12);
        assert_relative_eq!(a[(4, 6)], pos.b[(3, 1)], epsilon = 1e-12);
        assert_relative_eq!(a[(3, 3)], pos.a[(1, 1)], epsilon = 1e-12);
        // Attitude: torque inputs on the body rates.
        let att = attitude(&p);
        for axis in 0..3 {
            assert_relative_eq!(
                b[(9 + axis, 1 + axis)],
                att.b[(2 * axis + 1, axis)],
                epsilon = 1e-9
            );
        }
        // Altitude: thrust enters v_z as T/m, i.e. G.
        assert_relative_eq!(b[(5, 0)] * p.mass, altitude(&p).b[(1, 0)], epsilon = 1e-12);
    }

    #[test]
    fn formation_model_has_uncontrollable_modes() {
        // rank [B, AB, …, A⁵B] < 6 for (3.64).
        let p = Params::default();
        let m = formation_position(&p).discretize_euler(0.025);
        let mut ctrb = SMatrix::<f64, 6, 12>::zeros();
        let mut ak = SMatrix::<f64, 6, 6>::identity();
        for k in 0..6 {
            ctrb.fixed_view_mut::<6, 2>(0, 2 * k).copy_from(&(ak * m.b));
            ak *= m.a;
        }
        assert_eq!(ctrb.rank(1e-9), 4);
    }
}
