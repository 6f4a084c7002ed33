//! The three MPC problems of the thesis (altitude (3.50), attitude (3.52), position
//! (3.64)) with Table 4.1 weights, sample time 0.025 s and terminal costs from (3.60).

use nalgebra::{Const, SMatrix, SVector, U1, U2, U3, U6};

use crate::cascade::CascadeConfig;
use crate::dare::{dare, dare_discounted};
use crate::{Bounds, ConstHorizon, Error, Problem, Reduced, Settings, Split, StageBounds};
use model::Params;
use model::linear;

/// Sample time [s] (3.2.7).
pub const DT: f64 = 0.025;
/// Maximum total thrust [N] (4 motors at 100 %, default parameters).
pub const THRUST_MAX: f64 = 12.9;
/// Tilt limit of the position controller [rad] (10°).
pub const TILT_MAX: f64 = 0.174_532_925_199_432_95;
/// Roll/pitch torque limit [N m].
pub const TORQUE_RP_MAX: f64 = 0.2;
/// Yaw torque limit [N m].
pub const TORQUE_YAW_MAX: f64 = 0.02;
/// Discount used for the position terminal cost (see [`dare_discounted`]).
pub use crate::cascade::{FORMATION_DISCOUNT, position_axis_embedding};

const DARE_TOL: f64 = 1e-12;
const DARE_ITER: usize = 200;

/// `(A, B, Q, R)` of one model.
pub type Model<const N: usize, const M: usize> = (
    SMatrix<f64, N, N>,
    SMatrix<f64, N, M>,
    SMatrix<f64, N, N>,
    SMatrix<f64, M, M>,
);

fn diagonal<const N: usize>(values: [f64; N]) -> SMatrix<f64, N, N> {
    SMatrix::from_diagonal(&SVector::from(values))
}

/// Altitude model (3.50): `x = [z, v_z]`, input `G` (net vertical acceleration), default
/// parameters, Table 4.1 weights.
pub fn altitude_model() -> Model<2, 1> {
    let m = linear::altitude(&Params::default()).discretize_euler(DT);
    let w = CascadeConfig::thesis_simulation().altitude;
    (m.a, m.b, diagonal(w.q), diagonal(w.r))
}

/// Position model (3.64): `x = [x, v_x, y, v_y, x_f, y_f]`, inputs `[θ, φ]`.
pub fn position_model() -> Model<6, 2> {
    let m = linear::formation_position(&Params::default()).discretize_euler(DT);
    let w = CascadeConfig::thesis_simulation().position;
    (m.a, m.b, diagonal(w.q), diagonal(w.r))
}

/// Attitude model (3.52): `x = [φ, ω_φ, θ, ω_θ, ψ, ω_ψ]`, inputs `[τ_φ, τ_θ, τ_ψ]`.
pub fn attitude_model() -> Model<6, 3> {
    let m = linear::attitude(&Params::default()).discretize_euler(DT);
    let w = CascadeConfig::thesis_simulation().attitude;
    (m.a, m.b, diagonal(w.q), diagonal(w.r))
}

/// Altitude problem with `Q_f` from (3.60).
pub fn altitude_problem<const T: usize>() -> Result<Problem<U2, U1, ConstHorizon<T>>, Error> {
    let (a, b, q, r) = altitude_model();
    let qf = dare(&a, &b, &q, &r, DARE_TOL, DARE_ITER)?.x;
    Problem::new(a, b, q, r, qf, ConstHorizon)
}

/// Position problem; (3.60) has no stabilising solution (uncontrollable formation
/// mode), so `Q_f` is the discounted DARE solution with γ = [`FORMATION_DISCOUNT`].
pub fn position_problem<const T: usize>() -> Result<Problem<U6, U2, ConstHorizon<T>>, Error> {
    let (a, b, q, r) = position_model();
    let qf = dare_discounted(&a, &b, &q, &r, FORMATION_DISCOUNT, DARE_TOL, DARE_ITER)?.x;
    Problem::new(a, b, q, r, qf, ConstHorizon)
}

/// Attitude problem with `Q_f` from (3.60).
pub fn attitude_problem<const T: usize>() -> Result<Problem<U6, U3, ConstHorizon<T>>, Error> {
    let (a, b, q, r) = attitude_model();
    let qf = dare(&a, &b, &q, &r, DARE_TOL, DARE_ITER)?.x;
    Problem::new(a, b, q, r, qf, ConstHorizon)
}

/// Table 4.1 settings of the altitude MPC (κ = 0.001, K_max = 5).
pub fn altitude_settings() -> Settings {
    Settings::new(1e-3, 5)
}
/// Table 4.1 settings of the position MPC (κ = 0.1, K_max = 5).
pub fn position_settings() -> Settings {
    Settings::new(0.1, 5)
}
/// Table 4.1 settings of the attitude MPC (κ = 0.001, K_max = 5).
pub fn attitude_settings() -> Settings {
    Settings::new(1e-3, 5)
}

/// Altitude input box: thrust `0 … THRUST_MAX` expressed as net acceleration.
pub fn altitude_bounds<const T: usize>() -> Bounds<U2, U1, ConstHorizon<T>> {
    let p = Params::default();
    let lo = SVector::<f64, 1>::new(-p.gravity);
    let hi = SVector::<f64, 1>::new(THRUST_MAX / p.mass - p.gravity);
    Bounds::constant(ConstHorizon, StageBounds::inputs(lo, hi, Const::<2>))
}
/// Position input box `±10°`.
pub fn position_bounds<const T: usize>() -> Bounds<U6, U2, ConstHorizon<T>> {
    let hi = SVector::<f64, 2>::from_element(TILT_MAX);
    Bounds::constant(ConstHorizon, StageBounds::inputs(-hi, hi, Const::<6>))
}
/// Attitude torque box.
pub fn attitude_bounds<const T: usize>() -> Bounds<U6, U3, ConstHorizon<T>> {
    let hi = SVector::<f64, 3>::new(TORQUE_RP_MAX, TORQUE_RP_MAX, TORQUE_YAW_MAX);
    Bounds::constant(ConstHorizon, StageBounds::inputs(-hi, hi, Const::<6>))
}

/// State indices of the two position axes: `[x, v_x, x_f]`, `[y, v_y, y_f]`.
pub const POSITION_AXES: [[usize; 3]; 2] = [[0, 1, 4], [2, 3, 5]];
/// State indices of the three attitude axes.
pub const ATTITUDE_AXES: [[usize; 2]; 3] = [[0, 1], [2, 3], [4, 5]];

/// Position problem split into two exact 3-state/1-input axis problems.
pub fn position_split<const T: usize>() -> Result<Split<U6, U2, U3, U1, ConstHorizon<T>, 2>, Error>
{
    let p = position_problem::<T>()?;
    let s = POSITION_AXES;
    Split::new(
        &p,
        position_settings(),
        [&s[0], &s[1]],
        [&[0], &[1]],
        U3,
        U1,
    )
}

/// The two axes of [`position_split`], each solved on `[x, v_x]` with its formation state
/// eliminated ([`Reduced`], exact): the position MPC as the cascade flies it.
pub fn position_reduced<const T: usize>() -> Result<[Reduced<U3, U2, U1, ConstHorizon<T>>; 2], Error>
{
    let split = position_split::<T>()?;
    let [x, y] = &split.axes;
    Ok([
        Reduced::new(&x.problem, position_axis_embedding(), x.settings)?,
        Reduced::new(&y.problem, position_axis_embedding(), y.settings)?,
    ])
}

/// Attitude problem split into three exact 2-state/1-input axis problems.
pub fn attitude_split<const T: usize>() -> Result<Split<U6, U3, U2, U1, ConstHorizon<T>, 3>, Error>
{
    let p = attitude_problem::<T>()?;
    let s = ATTITUDE_AXES;
    Split::new(
        &p,
        attitude_settings(),
        [&s[0], &s[1], &s[2]],
        [&[0], &[1], &[2]],
        U2,
        U1,
    )
}
