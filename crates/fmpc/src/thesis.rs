//! The three MPC problems of the thesis (altitude (3.50), attitude (3.52), position
//! (3.64)) with Table 4.1 weights, sample time 0.025 s and terminal costs from (3.60).

use nalgebra::{Const, SMatrix, SVector, U1, U2, U3, U6};

use crate::dare::{dare, dare_discounted};
use crate::{Bounds, ConstHorizon, Error, Problem, Settings, Split, StageBounds};

/// Sample time [s].
pub const DT: f64 = 0.025;
/// Linear drag coefficient [kg/s].
pub const KD: f64 = 0.05;
/// Mass [kg].
pub const MASS: f64 = 0.4234;
/// Gravity [m/s²].
pub const G: f64 = 9.81;
/// Roll inertia [kg m²].
pub const IXX: f64 = 0.001692037;
/// Pitch inertia [kg m²].
pub const IYY: f64 = 0.001463176;
/// Yaw inertia [kg m²].
pub const IZZ: f64 = 0.0023;
/// Maximum total thrust [N].
pub const THRUST_MAX: f64 = 12.9;
/// Tilt limit of the position controller [rad] (10°).
pub const TILT_MAX: f64 = 0.174_532_925_199_432_95;
/// Roll/pitch torque limit [N m].
pub const TORQUE_RP_MAX: f64 = 0.2;
/// Yaw torque limit [N m].
pub const TORQUE_YAW_MAX: f64 = 0.02;
/// Discount used for the position terminal cost (see [`dare_discounted`]).
pub const FORMATION_DISCOUNT: f64 = 0.9999;

const DARE_TOL: f64 = 1e-12;
const DARE_ITER: usize = 200;

/// `(A, B, Q, R)` of one model.
pub type Model<const N: usize, const M: usize> = (
    SMatrix<f64, N, N>,
    SMatrix<f64, N, M>,
    SMatrix<f64, N, N>,
    SMatrix<f64, M, M>,
);

/// Altitude model (3.50): `x = [z, v_z]`, input `G` (net vertical acceleration).
pub fn altitude_model() -> Model<2, 1> {
    let a = SMatrix::<f64, 2, 2>::new(1.0, DT, 0.0, 1.0 - DT * KD / MASS);
    let b = SMatrix::<f64, 2, 1>::new(0.0, DT);
    let q = SMatrix::<f64, 2, 2>::from_diagonal(&SVector::from([1e5, 100.0]));
    let r = SMatrix::<f64, 1, 1>::new(0.1);
    (a, b, q, r)
}

/// Position model (3.64): `x = [x, v_x, y, v_y, x_f, y_f]`, inputs `[θ, φ]`.
pub fn position_model() -> Model<6, 2> {
    let c = 1.0 - DT * KD / MASS;
    #[rustfmt::skip]
    let a = SMatrix::<f64, 6, 6>::from_row_slice(&[
        1.0, DT, 0.0, 0.0, 0.0, 0.0,
        0.0, c, 0.0, 0.0, 0.0, 0.0,
        0.0, 0.0, 1.0, DT, 0.0, 0.0,
        0.0, 0.0, 0.0, c, 0.0, 0.0,
        0.0, DT, 0.0, 0.0, 1.0, 0.0,
        0.0, 0.0, 0.0, DT, 0.0, 1.0,
    ]);
    let mut b = SMatrix::<f64, 6, 2>::zeros();
    b[(1, 0)] = G * DT;
    b[(3, 1)] = -G * DT;
    let q = SMatrix::<f64, 6, 6>::from_diagonal(&SVector::from([1e4, 1.0, 1e4, 1.0, 1e4, 1e4]));
    let r = SMatrix::<f64, 2, 2>::from_diagonal(&SVector::from([100.0, 100.0]));
    (a, b, q, r)
}

/// Attitude model (3.52): `x = [φ, ω_φ, θ, ω_θ, ψ, ω_ψ]`, inputs `[τ_φ, τ_θ, τ_ψ]`.
pub fn attitude_model() -> Model<6, 3> {
    let mut a = SMatrix::<f64, 6, 6>::identity();
    let mut b = SMatrix::<f64, 6, 3>::zeros();
    for (k, inertia) in [IXX, IYY, IZZ].into_iter().enumerate() {
        a[(2 * k, 2 * k + 1)] = DT;
        b[(2 * k + 1, k)] = DT / inertia;
    }
    let q = SMatrix::<f64, 6, 6>::from_diagonal(&SVector::from([
        1000.0, 1.0, 1000.0, 1.0, 1000.0, 1.0,
    ]));
    let r = SMatrix::<f64, 3, 3>::from_diagonal(&SVector::from([1000.0, 1000.0, 1000.0]));
    (a, b, q, r)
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
    let lo = SVector::<f64, 1>::new(-G);
    let hi = SVector::<f64, 1>::new(THRUST_MAX / MASS - G);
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
