//! The state-and-disturbance observer of section 3.4: the 15-state EKF (3.69)–(3.71) and the
//! decoupled attitude (6) + position-and-disturbance (9) EKFs (3.72)–(3.75), with the EKF
//! equations (2.8)–(2.9) and the missing-measurement rule (2.10).
//!
//! State (3.70): `x̂ = [x y z v_x v_y v_z φ θ ψ ω_φ ω_θ ω_ψ d̃_x d̃_y d̃_z]ᵀ`, where `d̃` is the
//! external disturbance as an acceleration \[m/s²\] (a force `D` on the vehicle is `m d̃`),
//! modelled as a random walk. Discrete model, forward Euler with period `Δt`:
//!
//! ```text
//! p⁺ = p + Δt v
//! v⁺ = v + Δt (−(k_d/m) v + (T/m) R(φ,θ,ψ) e₃ − g e₃ + d̃)            (3.69), (3.74)
//! [φ θ ψ]⁺ = [φ θ ψ] + Δt W(φ,θ) ω                                    (3.69), (3.72)
//! ω⁺ = ω + Δt I⁻¹ (τ − ω × I ω)                                       (3.69), (3.72)
//! d̃⁺ = d̃
//! ```
//!
//! Two departures from the printed (3.69): gravity `−g` is included in `v̇_z` (the printed
//! equation has none, so `d̃_z` would have to absorb −9.81 m/s² at hover), and the gyroscopic
//! terms follow Euler's equation with the sign used by `model::dynamics` (see
//! `docs/deviations.md`). The measurement model (3.71) selects `[x y z φ θ ψ ω_φ ω_θ ω_ψ]`; it is
//! linear, and with the block-diagonal `R` used here the 9-row update is done as three exactly
//! equivalent sequential 3-row updates (position, attitude, rates), each with its own χ² gate
//! (3 degrees of freedom). A block that is absent follows (2.10): no innovation, prediction only.
//! Angle innovations and the estimated angles are wrapped to (−π, π].

use crate::kf::KfError;
use model::{Input, Params, State};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// 15-state vector (3.70).
pub type State15 = SVector<f64, 15>;
/// 15 × 15 matrix.
pub type Matrix15 = SMatrix<f64, 15, 15>;
/// Attitude-observer state `[φ θ ψ ω_φ ω_θ ω_ψ]` (3.73).
pub type StateAtt = SVector<f64, 6>;
/// Position-observer state `[x y z v_x v_y v_z d̃_x d̃_y d̃_z]` (3.75).
pub type StatePos = SVector<f64, 9>;

/// Why a step was refused. The observer state is unchanged.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum EkfError {
    /// The input (thrust, torques) contains NaN or infinity.
    #[error("non-finite input")]
    NonFiniteInput,
    /// Settings or initial state invalid (non-finite, negative variances, `dt ≤ 0`).
    #[error("invalid settings or initial state")]
    BadSettings,
    /// The covariance lost positive definiteness or the update produced non-finite values.
    #[error("filter failure: {0}")]
    Filter(#[from] KfError),
}

/// Observer settings. Noise values are variances; the defaults are for `dt = 0.01` s.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EkfSettings {
    /// Observer period \[s\]; thesis 0.01 (section 3.4.4).
    pub dt: f64,
    /// Diagonal of the per-step process-noise covariance `Q`, ordered as (3.70).
    pub process_noise: State15,
    /// Position-fix variances \[m²\]; default Table 4.3 raw (0.0105, 0.0066) and 0.0105 for z.
    pub r_position: Vector3<f64>,
    /// Attitude (Madgwick) variances \[rad²\]; default 3e-4 (σ ≈ 1°), a chosen value.
    pub r_attitude: Vector3<f64>,
    /// Gyro variances \[(rad/s)²\]; default Table 3.8 with damping (0.0042, 0.0016, 0.00033).
    pub r_rates: Vector3<f64>,
    /// χ² gate on each 3-row block's normalised innovation; default χ²₃(0.999) = 16.27.
    pub gate: Option<f64>,
    /// Diagonal of the initial covariance.
    pub initial_covariance: State15,
}

impl Default for EkfSettings {
    fn default() -> Self {
        let q = [
            1e-7, 1e-7, 1e-7, 1e-5, 1e-5, 1e-5, 1e-7, 1e-7, 1e-7, 4e-5, 4e-5, 4e-5, 1e-4, 1e-4,
            1e-4,
        ];
        let p0 = [
            0.0105, 0.0066, 0.0105, 0.01, 0.01, 0.01, 3e-4, 3e-4, 3e-4, 0.0042, 0.0016, 0.00033,
            1.0, 1.0, 1.0,
        ];
        Self {
            dt: 0.01,
            process_noise: State15::from(q),
            r_position: Vector3::new(0.0105, 0.0066, 0.0105),
            r_attitude: Vector3::new(3e-4, 3e-4, 3e-4),
            r_rates: Vector3::new(0.0042, 0.0016, 0.00033),
            gate: Some(crate::chi2::quantile(3, crate::chi2::Confidence::P999)),
            initial_covariance: State15::from(p0),
        }
    }
}

impl EkfSettings {
    fn validate(&self) -> Result<(), EkfError> {
        let nonneg = |v: &[f64]| v.iter().all(|e| e.is_finite() && *e >= 0.0);
        let pos = |v: &[f64]| v.iter().all(|e| e.is_finite() && *e > 0.0);
        let ok = self.dt.is_finite()
            && self.dt > 0.0
            && nonneg(self.process_noise.as_slice())
            && pos(self.r_position.as_slice())
            && pos(self.r_attitude.as_slice())
            && pos(self.r_rates.as_slice())
            && pos(self.initial_covariance.as_slice())
            && self.gate.is_none_or(|g| g > 0.0);
        if ok {
            Ok(())
        } else {
            Err(EkfError::BadSettings)
        }
    }
}

/// Measurements available at one step (3.71); `None` blocks follow (2.10).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Measurement {
    /// Position fix \[m\] (UWB, slower than the observer).
    pub position: Option<Vector3<f64>>,
    /// Attitude (roll, pitch, yaw) \[rad\], e.g. from [`crate::madgwick`].
    pub attitude: Option<Vector3<f64>>,
    /// Body angular rates \[rad/s\] from the gyro (bias removed).
    pub rates: Option<Vector3<f64>>,
}

/// Counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EkfStats {
    /// Steps completed.
    pub steps: u32,
    /// Position fixes fused.
    pub position_updates: u32,
    /// Steps without a position fix (prediction only for position, (2.10)).
    pub position_missing: u32,
    /// Attitude blocks fused.
    pub attitude_updates: u32,
    /// Rate blocks fused.
    pub rate_updates: u32,
    /// Blocks rejected by the χ² gate.
    pub gated: u32,
    /// Blocks rejected because they contained NaN or infinity.
    pub non_finite: u32,
    /// Disturbance measurements fused ([`DecoupledEkf::update_disturbance`],
    /// [`Ekf15::update_disturbance`]).
    pub disturbance_updates: u32,
}

/// Full-state feedback and disturbance estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EkfOutput {
    /// The 12 model states (3.23).
    pub state: State,
    /// Disturbance `d̃` as an acceleration \[m/s²\].
    pub disturbance: Vector3<f64>,
    /// Disturbance as a world-frame force `m d̃` \[N\] (the `d` of `model::dynamics::derivative`).
    pub disturbance_force: Vector3<f64>,
}

/// Wraps an angle to (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    use core::f64::consts::PI;
    if a > -PI && a <= PI {
        return a;
    }
    let w = a - 2.0 * PI * libm::floor((a + PI) / (2.0 * PI));
    if w <= -PI { w + 2.0 * PI } else { w }
}

/// The disturbance `d̃` that an accelerometer sample shows, for the model of (3.69)/(3.74): the
/// accelerometer measures the specific force `f_b = Rᵀ (v̇ + g e₃)` in the body frame, and with
/// `v̇ = (T/m) R e₃ − g e₃ − (k_d/m) v + d̃` that is `f_b = (T/m) e₃ + Rᵀ (d̃ − (k_d/m) v)`, so
///
/// ```text
/// d̃ = R(φ,θ,ψ) (f_b − (T/m) e₃) + (k_d/m) v
/// ```
///
/// `angles` = (φ, θ, ψ) and `velocity` are the estimates, `thrust` the thrust `T` acting at the
/// sample \[N\]. An attitude error enters only through the small vector `f_b − (T/m) e₃` (drag
/// and disturbance), so the result is insensitive to it — unlike the tilt read from the
/// accelerometer, which a thrusting vehicle does not show.
pub fn accelerometer_disturbance(
    p: &Params,
    angles: &Vector3<f64>,
    velocity: &Vector3<f64>,
    thrust: f64,
    accel: &Vector3<f64>,
) -> Vector3<f64> {
    let t = Trig::new(angles[0], angles[1], angles[2]);
    let (sf, cf, st, ct, sp, cp) = (t.sf, t.cf, t.st, t.ct, t.sp, t.cp);
    // R(φ,θ,ψ) = Rz(ψ) Ry(θ) Rx(φ), body → world.
    let r = Matrix3::new(
        cp * ct,
        cp * st * sf - sp * cf,
        cp * st * cf + sp * sf,
        sp * ct,
        sp * st * sf + cp * cf,
        sp * st * cf - cp * sf,
        -st,
        ct * sf,
        ct * cf,
    );
    let specific = accel - Vector3::new(0.0, 0.0, thrust / p.mass);
    r * specific + velocity * (p.air_friction / p.mass)
}

// ---- models -------------------------------------------------------------------------------

/// Sines and cosines of roll, pitch and yaw, computed once per step.
#[derive(Clone, Copy)]
struct Trig {
    sf: f64,
    cf: f64,
    st: f64,
    ct: f64,
    sp: f64,
    cp: f64,
}

impl Trig {
    fn new(roll: f64, pitch: f64, yaw: f64) -> Self {
        Self {
            sf: libm::sin(roll),
            cf: libm::cos(roll),
            st: libm::sin(pitch),
            ct: libm::cos(pitch),
            sp: libm::sin(yaw),
            cp: libm::cos(yaw),
        }
    }

    /// `R(φ,θ,ψ) e₃`, as `model::rotation::zyx_thrust_axis`.
    fn thrust_axis(&self) -> Vector3<f64> {
        let Self {
            sf,
            cf,
            st,
            ct,
            sp,
            cp,
        } = *self;
        Vector3::new(sp * sf + cp * cf * st, cf * sp * st - cp * sf, ct * cf)
    }
}

/// Continuous attitude dynamics `[W(φ,θ) ω, I⁻¹(τ − ω × Iω)]` of (3.72).
fn att_rate(p: &Params, x: &StateAtt, tau: &Vector3<f64>) -> StateAtt {
    att_rate_t(p, &Trig::new(x[0], x[1], 0.0), x, tau)
}

/// [`att_rate`] with the angles' sines and cosines given.
fn att_rate_t(p: &Params, t: &Trig, x: &StateAtt, tau: &Vector3<f64>) -> StateAtt {
    let (sf, cf, st, ct) = (t.sf, t.cf, t.st, t.ct);
    let tt = st / ct;
    let (wp, wq, wr) = (x[3], x[4], x[5]);
    let (ixx, iyy, izz) = (p.inertia_xx, p.inertia_yy, p.inertia_zz);
    StateAtt::new(
        wp + wq * sf * tt + wr * cf * tt,
        wq * cf - wr * sf,
        (wq * sf + wr * cf) / ct,
        (tau[0] + (iyy - izz) * wq * wr) / ixx,
        (tau[1] + (izz - ixx) * wp * wr) / iyy,
        (tau[2] + (ixx - iyy) * wp * wq) / izz,
    )
}

/// Jacobian of [`att_rate`] with respect to the attitude state.
fn att_rate_jacobian(p: &Params, x: &StateAtt) -> SMatrix<f64, 6, 6> {
    att_rate_jacobian_t(p, &Trig::new(x[0], x[1], 0.0), x)
}

/// [`att_rate_jacobian`] with the angles' sines and cosines given.
fn att_rate_jacobian_t(p: &Params, t: &Trig, x: &StateAtt) -> SMatrix<f64, 6, 6> {
    let (sf, cf, st, ct) = (t.sf, t.cf, t.st, t.ct);
    let tt = st / ct;
    let sec2 = 1.0 / (ct * ct);
    let (wp, wq, wr) = (x[3], x[4], x[5]);
    let (ixx, iyy, izz) = (p.inertia_xx, p.inertia_yy, p.inertia_zz);
    let mut a = SMatrix::<f64, 6, 6>::zeros();
    a[(0, 0)] = wq * cf * tt - wr * sf * tt;
    a[(0, 1)] = (wq * sf + wr * cf) * sec2;
    a[(0, 3)] = 1.0;
    a[(0, 4)] = sf * tt;
    a[(0, 5)] = cf * tt;
    a[(1, 0)] = -wq * sf - wr * cf;
    a[(1, 4)] = cf;
    a[(1, 5)] = -sf;
    a[(2, 0)] = (wq * cf - wr * sf) / ct;
    a[(2, 1)] = (wq * sf + wr * cf) * st * sec2;
    a[(2, 4)] = sf / ct;
    a[(2, 5)] = cf / ct;
    a[(3, 4)] = (iyy - izz) * wr / ixx;
    a[(3, 5)] = (iyy - izz) * wq / ixx;
    a[(4, 3)] = (izz - ixx) * wr / iyy;
    a[(4, 5)] = (izz - ixx) * wp / iyy;
    a[(5, 3)] = (ixx - iyy) * wq / izz;
    a[(5, 4)] = (ixx - iyy) * wp / izz;
    a
}

/// Continuous position dynamics of (3.74) (with gravity), the attitude a parameter.
fn pos_rate(p: &Params, x: &StatePos, thrust: f64, ang: &Vector3<f64>) -> StatePos {
    pos_rate_t(p, &Trig::new(ang[0], ang[1], ang[2]), x, thrust)
}

/// [`pos_rate`] with the angles' sines and cosines given.
fn pos_rate_t(p: &Params, t: &Trig, x: &StatePos, thrust: f64) -> StatePos {
    let axis = t.thrust_axis();
    let drag = p.air_friction / p.mass;
    let tm = thrust / p.mass;
    let mut d = StatePos::zeros();
    for i in 0..3 {
        d[i] = x[3 + i];
        d[3 + i] = -drag * x[3 + i] + tm * axis[i] + x[6 + i];
    }
    d[5] -= p.gravity;
    d
}

/// Jacobians of [`pos_rate`] with respect to the position state and to the angles.
fn pos_rate_jacobian(
    p: &Params,
    thrust: f64,
    ang: &Vector3<f64>,
) -> (SMatrix<f64, 9, 9>, Matrix3<f64>) {
    let drag = p.air_friction / p.mass;
    let mut a = SMatrix::<f64, 9, 9>::zeros();
    for i in 0..3 {
        a[(i, 3 + i)] = 1.0;
        a[(3 + i, 3 + i)] = -drag;
        a[(3 + i, 6 + i)] = 1.0;
    }
    let b = thrust_axis_jacobian(p, &Trig::new(ang[0], ang[1], ang[2]), thrust);
    (a, b)
}

/// `(T/m) ∂(R e₃)/∂(φ, θ, ψ)`, the angle block of [`pos_rate_jacobian`].
fn thrust_axis_jacobian(p: &Params, t: &Trig, thrust: f64) -> Matrix3<f64> {
    let (sf, cf, st, ct, sp, cp) = (t.sf, t.cf, t.st, t.ct, t.sp, t.cp);
    let tm = thrust / p.mass;
    // ∂(R e₃)/∂φ, ∂θ, ∂ψ as columns, times T/m.
    Matrix3::new(
        sp * cf - cp * sf * st,
        cp * cf * ct,
        cp * sf - sp * cf * st,
        -sf * sp * st - cp * cf,
        cf * sp * ct,
        cf * cp * st + sp * sf,
        -ct * sf,
        -st * cf,
        0.0,
    ) * tm
}

const POS_IDX: [usize; 9] = [0, 1, 2, 3, 4, 5, 12, 13, 14];

fn pos_of(x: &State15) -> StatePos {
    StatePos::from_fn(|i, _| x[POS_IDX[i]])
}

fn att_of(x: &State15) -> StateAtt {
    StateAtt::from_fn(|i, _| x[6 + i])
}

/// The discrete 15-state model (3.69) (with the departures listed in the module docs):
/// `f(x̂, u)` of (2.8).
pub fn model15(p: &Params, x: &State15, u: &Input, dt: f64) -> State15 {
    model15_t(p, &Trig::new(x[6], x[7], x[8]), x, u, dt)
}

/// [`model15`] with the angles' sines and cosines given.
fn model15_t(p: &Params, t: &Trig, x: &State15, u: &Input, dt: f64) -> State15 {
    let att = att_of(x);
    let tau = Vector3::new(u[1], u[2], u[3]);
    let da = att_rate_t(p, t, &att, &tau);
    let dp = pos_rate_t(p, t, &pos_of(x), u[0]);
    let mut out = *x;
    for i in 0..9 {
        out[POS_IDX[i]] += dt * dp[i];
    }
    for i in 0..6 {
        out[6 + i] += dt * da[i];
    }
    out
}

/// Analytic Jacobian `F = ∂f/∂x̂` of [`model15`] (2.8).
pub fn jacobian15(p: &Params, x: &State15, u: &Input, dt: f64) -> Matrix15 {
    let att = att_of(x);
    let ang = Vector3::new(x[6], x[7], x[8]);
    let aa = att_rate_jacobian(p, &att);
    let (ap, ab) = pos_rate_jacobian(p, u[0], &ang);
    let mut f = Matrix15::identity();
    for r in 0..9 {
        for c in 0..9 {
            f[(POS_IDX[r], POS_IDX[c])] += dt * ap[(r, c)];
        }
    }
    for r in 0..3 {
        for c in 0..3 {
            f[(3 + r, 6 + c)] += dt * ab[(r, c)];
        }
    }
    for r in 0..6 {
        for c in 0..6 {
            f[(6 + r, 6 + c)] += dt * aa[(r, c)];
        }
    }
    f
}

/// The discrete attitude model (3.72).
pub fn model_att(p: &Params, x: &StateAtt, u: &Input, dt: f64) -> StateAtt {
    x + att_rate(p, x, &Vector3::new(u[1], u[2], u[3])) * dt
}

/// Jacobian of [`model_att`].
pub fn jacobian_att(p: &Params, x: &StateAtt, dt: f64) -> SMatrix<f64, 6, 6> {
    SMatrix::<f64, 6, 6>::identity() + att_rate_jacobian(p, x) * dt
}

/// The discrete position-and-disturbance model (3.74), attitude `ang` a parameter.
pub fn model_pos(p: &Params, x: &StatePos, thrust: f64, ang: &Vector3<f64>, dt: f64) -> StatePos {
    x + pos_rate(p, x, thrust, ang) * dt
}

/// Jacobian of [`model_pos`] with respect to its state.
pub fn jacobian_pos(p: &Params, thrust: f64, ang: &Vector3<f64>, dt: f64) -> SMatrix<f64, 9, 9> {
    SMatrix::<f64, 9, 9>::identity() + pos_rate_jacobian(p, thrust, ang).0 * dt
}

// ---- covariance propagation ----------------------------------------------------------------

/// A nonzero 3 × 3 block of a continuous Jacobian `J`: a scaled identity or a full block.
#[derive(Clone, Copy)]
enum Blk {
    Eye(f64),
    Full(Matrix3<f64>),
}

impl Blk {
    /// `self · m`.
    fn left(&self, m: &Matrix3<f64>) -> Matrix3<f64> {
        match self {
            Blk::Eye(s) => m * *s,
            Blk::Full(a) => a * m,
        }
    }

    /// `m · selfᵀ`.
    fn right_t(&self, m: &Matrix3<f64>) -> Matrix3<f64> {
        match self {
            Blk::Eye(s) => m * *s,
            Blk::Full(a) => m * a.transpose(),
        }
    }
}

/// `F P Fᵀ + diag(q)` with `F = I + Δt J`, `J` given by its nonzero 3 × 3 blocks
/// `(block row, block column, block)`, computed as `P + Δt (J P + (J P)ᵀ) + Δt² J P Jᵀ` on the
/// upper block triangle and mirrored (`P` symmetric, `N = 3 NB`).
fn propagate<const N: usize, const NB: usize>(
    p: &SMatrix<f64, N, N>,
    jac: &[(usize, usize, Blk)],
    dt: f64,
    q: &SVector<f64, N>,
) -> SMatrix<f64, N, N> {
    debug_assert_eq!(N, 3 * NB);
    let blk =
        |i: usize, j: usize| -> Matrix3<f64> { p.fixed_view::<3, 3>(3 * i, 3 * j).into_owned() };
    let mut pb = [[Matrix3::zeros(); NB]; NB];
    for (i, row) in pb.iter_mut().enumerate() {
        for (j, b) in row.iter_mut().enumerate() {
            *b = blk(i, j);
        }
    }
    // G = J P, block rows.
    let mut g = [[Matrix3::zeros(); NB]; NB];
    for &(i, k, ref a) in jac {
        for j in 0..NB {
            g[i][j] += a.left(&pb[k][j]);
        }
    }
    let dt2 = dt * dt;
    let mut out = SMatrix::<f64, N, N>::zeros();
    for i in 0..NB {
        for j in i..NB {
            // H_ij = Σ_k G_ik J_jkᵀ.
            let mut h = Matrix3::zeros();
            for &(r, k, ref a) in jac {
                if r == j {
                    h += a.right_t(&g[i][k]);
                }
            }
            let mut m = pb[i][j] + (g[i][j] + g[j][i].transpose()) * dt + h * dt2;
            if i == j {
                for d in 0..3 {
                    m[(d, d)] += q[3 * i + d];
                }
                m = (m + m.transpose()) * 0.5;
            }
            out.fixed_view_mut::<3, 3>(3 * i, 3 * j).copy_from(&m);
            if i != j {
                out.fixed_view_mut::<3, 3>(3 * j, 3 * i)
                    .copy_from(&m.transpose());
            }
        }
    }
    out
}

/// Sub-block `(r0.., c0..)` of a 6 × 6 matrix.
fn sub3(a: &SMatrix<f64, 6, 6>, r0: usize, c0: usize) -> Matrix3<f64> {
    a.fixed_view::<3, 3>(r0, c0).into_owned()
}

// ---- update -------------------------------------------------------------------------------

/// Outcome of one 3-row block update.
enum Block {
    Accepted,
    Gated,
    NonFinite,
}

/// Update with `H` selecting states `off..off + 3` (3.71): `S = P_bb + R`, `K = P_{:,b} S⁻¹`,
/// Joseph form `P⁺ = (I − KH) P (I − KH)ᵀ + K R Kᵀ`, expanded for the selection `H` as
/// `P − K P_{b,:} − P_{:,b} Kᵀ + K S Kᵀ`, computed by columns with the upper triangle
/// mirrored. `angles` wraps the innovation.
fn block_update<const N: usize>(
    x: &mut SVector<f64, N>,
    p: &mut SMatrix<f64, N, N>,
    off: usize,
    y: &Vector3<f64>,
    r: &Vector3<f64>,
    gate: Option<f64>,
    angles: bool,
) -> Result<Block, KfError> {
    if !(y.x.is_finite() && y.y.is_finite() && y.z.is_finite()) {
        return Ok(Block::NonFinite);
    }
    let mut v = Vector3::new(y[0] - x[off], y[1] - x[off + 1], y[2] - x[off + 2]);
    if angles {
        v = v.map(wrap_pi);
    }
    let pb: SMatrix<f64, N, 3> = p.fixed_columns::<3>(off).into_owned(); // P Hᵀ
    let mut s: Matrix3<f64> = pb.fixed_rows::<3>(off).into_owned();
    for i in 0..3 {
        s[(i, i)] += r[i];
    }
    let chol = s.cholesky().ok_or(KfError::NotPositiveDefinite)?;
    let s_inv = chol.inverse();
    let nis = v.dot(&(s_inv * v));
    if !nis.is_finite() {
        return Err(KfError::NonFinite);
    }
    if gate.is_some_and(|g| nis > g) {
        return Ok(Block::Gated);
    }
    let k = pb * s_inv;
    let xn = *x + k * v;
    // P − K (P Hᵀ)ᵀ − (P Hᵀ) Kᵀ + (K S) Kᵀ column by column, then the upper triangle mirrored.
    let ks = k * s;
    let mut pn = *p;
    let (kc, pbc, ksc) = (k.as_slice(), pb.as_slice(), ks.as_slice());
    for (j, col) in pn.as_mut_slice().chunks_exact_mut(N).enumerate() {
        for a in 0..3 {
            let (kja, pbja) = (kc[a * N + j], pbc[a * N + j]);
            let ka = &kc[a * N..(a + 1) * N];
            let pba = &pbc[a * N..(a + 1) * N];
            let ksa = &ksc[a * N..(a + 1) * N];
            for i in 0..N {
                col[i] += ksa[i] * kja - ka[i] * pbja - pba[i] * kja;
            }
        }
    }
    for j in 0..N {
        for i in j + 1..N {
            pn[(i, j)] = pn[(j, i)];
        }
    }
    if !all_finite(xn.as_slice()) || !all_finite(pn.as_slice()) {
        return Err(KfError::NonFinite);
    }
    *x = xn;
    *p = pn;
    Ok(Block::Accepted)
}

/// Sequential scalar updates of states `off..off + 3` with `y` and variances `r` (axes with an
/// infinite variance skipped), Joseph form `P⁺ = (I − kh) P (I − kh)ᵀ + k r kᵀ` per axis.
/// `Ok(false)`: `y` not finite, nothing changed.
/// Adds `delta` to the disturbance block of `x` at `off` when it is finite.
fn shift_disturbance<const N: usize>(
    x: &mut SVector<f64, N>,
    off: usize,
    delta: &Vector3<f64>,
) -> bool {
    if !delta.iter().all(|v| v.is_finite()) {
        return false;
    }
    for i in 0..3 {
        x[off + i] += delta[i];
    }
    true
}

/// [`disturbance_fusion`] with the filter's counters, and the state and covariance restored when
/// it fails: what both filters' `update_disturbance` do.
fn disturbance_update<const N: usize>(
    x: &mut SVector<f64, N>,
    p: &mut SMatrix<f64, N, N>,
    stats: &mut EkfStats,
    off: usize,
    y: &Vector3<f64>,
    r: &Vector3<f64>,
) -> Result<bool, EkfError> {
    let (x0, p0) = (*x, *p);
    match disturbance_fusion(x, p, off, y, r) {
        Ok(true) => {
            stats.disturbance_updates = stats.disturbance_updates.saturating_add(1);
            Ok(true)
        }
        Ok(false) => {
            stats.non_finite = stats.non_finite.saturating_add(1);
            Ok(false)
        }
        Err(e) => {
            (*x, *p) = (x0, p0);
            Err(e)
        }
    }
}

fn disturbance_fusion<const N: usize>(
    x: &mut SVector<f64, N>,
    p: &mut SMatrix<f64, N, N>,
    off: usize,
    y: &Vector3<f64>,
    r: &Vector3<f64>,
) -> Result<bool, EkfError> {
    if !all_finite(y.as_slice()) {
        return Ok(false);
    }
    if !r.iter().all(|v| *v > 0.0 && !v.is_nan()) {
        return Err(EkfError::BadSettings);
    }
    for a in 0..3 {
        if r[a].is_infinite() {
            continue;
        }
        let i = off + a;
        let s = p[(i, i)] + r[a];
        let pc: SVector<f64, N> = p.column(i).into_owned(); // P hᵀ
        let k = pc / s;
        *x += k * (y[a] - x[i]);
        // Joseph form expanded for h = e_i: P − k (P h)ᵀ − (P h) kᵀ + s k kᵀ, then symmetric.
        let kp = k * pc.transpose();
        *p += k * k.transpose() * s - kp - kp.transpose();
        *p = (*p + p.transpose()) * 0.5;
    }
    if !all_finite(x.as_slice()) || !all_finite(p.as_slice()) {
        return Err(KfError::NonFinite.into());
    }
    Ok(true)
}

/// Whether every element is finite; no early exit, so the check vectorises.
fn all_finite(v: &[f64]) -> bool {
    v.iter().fold(true, |ok, e| ok & e.is_finite())
}

fn count(stats: &mut EkfStats, b: Block, accepted: impl FnOnce(&mut EkfStats)) {
    match b {
        Block::Accepted => accepted(stats),
        Block::Gated => stats.gated = stats.gated.saturating_add(1),
        Block::NonFinite => stats.non_finite = stats.non_finite.saturating_add(1),
    }
}

fn input_ok(u: &Input) -> bool {
    u.iter().all(|e| e.is_finite())
}

fn check_initial(x: &State) -> Result<(), EkfError> {
    if x.iter().all(|e| e.is_finite()) {
        Ok(())
    } else {
        Err(EkfError::BadSettings)
    }
}

// ---- 15-state EKF -------------------------------------------------------------------------

/// The 15-state EKF (3.69)–(3.71).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ekf15 {
    /// Model parameters.
    pub params: Params,
    /// Settings.
    pub settings: EkfSettings,
    /// State estimate (3.70).
    pub x: State15,
    /// Covariance.
    pub p: Matrix15,
    /// Counters.
    pub stats: EkfStats,
}

impl Ekf15 {
    /// An observer at `x0` with zero disturbance and the settings' initial covariance.
    pub fn new(params: Params, settings: EkfSettings, x0: &State) -> Result<Self, EkfError> {
        settings.validate()?;
        check_initial(x0)?;
        let mut x = State15::zeros();
        x.fixed_rows_mut::<12>(0).copy_from(x0);
        Ok(Self {
            params,
            settings,
            x,
            p: Matrix15::from_diagonal(&settings.initial_covariance),
            stats: EkfStats::default(),
        })
    }

    /// One observer step: prediction (2.8) with the commanded input `u` of the previous period,
    /// then the update (2.9) with whatever measurement blocks are present (2.10).
    pub fn step(&mut self, u: &Input, y: &Measurement) -> Result<EkfOutput, EkfError> {
        if !input_ok(u) {
            return Err(EkfError::NonFiniteInput);
        }
        let backup = (self.x, self.p, self.stats);
        let r = self.run(u, y);
        if r.is_err() {
            (self.x, self.p, self.stats) = backup;
        }
        r.map(|()| self.output())
    }

    fn run(&mut self, u: &Input, y: &Measurement) -> Result<(), EkfError> {
        let dt = self.settings.dt;
        // F = I + Δt J (as `jacobian15`), J by its nonzero blocks over p, v, angles, ω, d̃.
        let t = Trig::new(self.x[6], self.x[7], self.x[8]);
        let aa = att_rate_jacobian_t(&self.params, &t, &att_of(&self.x));
        let ab = thrust_axis_jacobian(&self.params, &t, u[0]);
        let drag = -(self.params.air_friction / self.params.mass);
        let jac = [
            (0, 1, Blk::Eye(1.0)),
            (1, 1, Blk::Eye(drag)),
            (1, 2, Blk::Full(ab)),
            (1, 4, Blk::Eye(1.0)),
            (2, 2, Blk::Full(sub3(&aa, 0, 0))),
            (2, 3, Blk::Full(sub3(&aa, 0, 3))),
            (3, 3, Blk::Full(sub3(&aa, 3, 3))),
        ];
        let x = model15_t(&self.params, &t, &self.x, u, dt);
        let p = propagate::<15, 5>(&self.p, &jac, dt, &self.settings.process_noise);
        if !all_finite(x.as_slice()) || !all_finite(p.as_slice()) {
            return Err(KfError::NonFinite.into());
        }
        self.x = x;
        self.p = p;
        let s = self.settings;
        match y.position {
            Some(pos) => {
                let b = block_update(
                    &mut self.x,
                    &mut self.p,
                    0,
                    &pos,
                    &s.r_position,
                    s.gate,
                    false,
                )?;
                count(&mut self.stats, b, |st| st.position_updates += 1);
            }
            None => self.stats.position_missing = self.stats.position_missing.saturating_add(1),
        }
        if let Some(att) = y.attitude {
            let b = block_update(
                &mut self.x,
                &mut self.p,
                6,
                &att,
                &s.r_attitude,
                s.gate,
                true,
            )?;
            count(&mut self.stats, b, |st| st.attitude_updates += 1);
        }
        if let Some(w) = y.rates {
            let b = block_update(&mut self.x, &mut self.p, 9, &w, &s.r_rates, s.gate, false)?;
            count(&mut self.stats, b, |st| st.rate_updates += 1);
        }
        for i in 6..9 {
            self.x[i] = wrap_pi(self.x[i]);
        }
        self.stats.steps = self.stats.steps.saturating_add(1);
        Ok(())
    }

    /// A measurement `d` of the disturbance `d̃`; see [`DecoupledEkf::update_disturbance`].
    pub fn update_disturbance(
        &mut self,
        d: &Vector3<f64>,
        r: &Vector3<f64>,
    ) -> Result<bool, EkfError> {
        disturbance_update(&mut self.x, &mut self.p, &mut self.stats, 12, d, r)
    }

    /// A known change `delta` of the disturbance d̃ \[m/s²\]; see
    /// [`DecoupledEkf::shift_disturbance`].
    pub fn shift_disturbance(&mut self, delta: &Vector3<f64>) -> bool {
        shift_disturbance(&mut self.x, 12, delta)
    }

    /// Current estimate.
    pub fn output(&self) -> EkfOutput {
        let d = Vector3::new(self.x[12], self.x[13], self.x[14]);
        EkfOutput {
            state: State::from_fn(|i, _| self.x[i]),
            disturbance: d,
            disturbance_force: d * self.params.mass,
        }
    }
}

// ---- decoupled 6 + 9 ----------------------------------------------------------------------

/// The decoupled observer of section 3.4.2: an attitude EKF (3.72)–(3.73) and a position and
/// disturbance EKF (3.74)–(3.75) that takes the attitude estimate as a parameter. The position
/// prediction uses the attitude posterior of the previous step, as the 15-state prediction does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DecoupledEkf {
    /// Model parameters.
    pub params: Params,
    /// Settings (the 15-state diagonals, split between the two observers).
    pub settings: EkfSettings,
    /// Attitude estimate `[φ θ ψ ω_φ ω_θ ω_ψ]`.
    pub x_att: StateAtt,
    /// Attitude covariance.
    pub p_att: SMatrix<f64, 6, 6>,
    /// Position and disturbance estimate `[x y z v_x v_y v_z d̃_x d̃_y d̃_z]`.
    pub x_pos: StatePos,
    /// Position and disturbance covariance.
    pub p_pos: SMatrix<f64, 9, 9>,
    /// Counters.
    pub stats: EkfStats,
}

impl DecoupledEkf {
    /// An observer at `x0` with zero disturbance.
    pub fn new(params: Params, settings: EkfSettings, x0: &State) -> Result<Self, EkfError> {
        settings.validate()?;
        check_initial(x0)?;
        let mut x15 = State15::zeros();
        x15.fixed_rows_mut::<12>(0).copy_from(x0);
        let p0 = settings.initial_covariance;
        Ok(Self {
            params,
            settings,
            x_att: att_of(&x15),
            p_att: SMatrix::from_diagonal(&att_of(&p0)),
            x_pos: pos_of(&x15),
            p_pos: SMatrix::from_diagonal(&pos_of(&p0)),
            stats: EkfStats::default(),
        })
    }

    /// One step of both observers; see [`Ekf15::step`].
    pub fn step(&mut self, u: &Input, y: &Measurement) -> Result<EkfOutput, EkfError> {
        if !input_ok(u) {
            return Err(EkfError::NonFiniteInput);
        }
        let backup = *self;
        let r = self.run(u, y);
        if r.is_err() {
            *self = backup;
        }
        r.map(|()| self.output())
    }

    fn run(&mut self, u: &Input, y: &Measurement) -> Result<(), EkfError> {
        let (dt, s) = (self.settings.dt, self.settings);
        let ang = Vector3::new(self.x_att[0], self.x_att[1], self.x_att[2]);
        let q = s.process_noise;
        // Attitude observer.
        let t = Trig::new(ang[0], ang[1], ang[2]);
        let aa = att_rate_jacobian_t(&self.params, &t, &self.x_att);
        let jac_att = [
            (0, 0, Blk::Full(sub3(&aa, 0, 0))),
            (0, 1, Blk::Full(sub3(&aa, 0, 3))),
            (1, 1, Blk::Full(sub3(&aa, 3, 3))),
        ];
        let tau = Vector3::new(u[1], u[2], u[3]);
        let xa = self.x_att + att_rate_t(&self.params, &t, &self.x_att, &tau) * dt; // model_att
        let pa = propagate::<6, 2>(&self.p_att, &jac_att, dt, &att_of(&q));
        // Position observer with the previous attitude posterior as parameter.
        let drag = -(self.params.air_friction / self.params.mass);
        let jac_pos = [
            (0, 1, Blk::Eye(1.0)),
            (1, 1, Blk::Eye(drag)),
            (1, 2, Blk::Eye(1.0)),
        ];
        let xp = self.x_pos + pos_rate_t(&self.params, &t, &self.x_pos, u[0]) * dt; // model_pos
        let pp = propagate::<9, 3>(&self.p_pos, &jac_pos, dt, &pos_of(&q));
        let finite = all_finite(xa.as_slice())
            & all_finite(pa.as_slice())
            & all_finite(xp.as_slice())
            & all_finite(pp.as_slice());
        if !finite {
            return Err(KfError::NonFinite.into());
        }
        (self.x_att, self.p_att, self.x_pos, self.p_pos) = (xa, pa, xp, pp);
        if let Some(att) = y.attitude {
            let b = block_update(
                &mut self.x_att,
                &mut self.p_att,
                0,
                &att,
                &s.r_attitude,
                s.gate,
                true,
            )?;
            count(&mut self.stats, b, |st| st.attitude_updates += 1);
        }
        if let Some(w) = y.rates {
            let b = block_update(
                &mut self.x_att,
                &mut self.p_att,
                3,
                &w,
                &s.r_rates,
                s.gate,
                false,
            )?;
            count(&mut self.stats, b, |st| st.rate_updates += 1);
        }
        match y.position {
            Some(pos) => {
                let b = block_update(
                    &mut self.x_pos,
                    &mut self.p_pos,
                    0,
                    &pos,
                    &s.r_position,
                    s.gate,
                    false,
                )?;
                count(&mut self.stats, b, |st| st.position_updates += 1);
            }
            None => self.stats.position_missing = self.stats.position_missing.saturating_add(1),
        }
        for i in 0..3 {
            self.x_att[i] = wrap_pi(self.x_att[i]);
        }
        self.stats.steps = self.stats.steps.saturating_add(1);
        Ok(())
    }

    /// A measurement `d` of the disturbance `d̃` with per-axis variances `r` (for example from
    /// [`accelerometer_disturbance`]); an axis with an infinite variance is not updated. Joseph
    /// form, no gate. Returns whether it was fused (false: `d` not finite).
    pub fn update_disturbance(
        &mut self,
        d: &Vector3<f64>,
        r: &Vector3<f64>,
    ) -> Result<bool, EkfError> {
        disturbance_update(&mut self.x_pos, &mut self.p_pos, &mut self.stats, 6, d, r)
    }

    /// A known change `delta` of the disturbance d̃ \[m/s²\] (a feed-forward model's: a
    /// planned tether pull that changed), added to the estimate without touching its
    /// covariance. With the model's changes added as they happen, d̃'s random walk (3.74)
    /// models only what the model does not know, so d̃ is the model's value plus the residual
    /// the filter learns. Returns false (and changes nothing) for a non-finite `delta`.
    pub fn shift_disturbance(&mut self, delta: &Vector3<f64>) -> bool {
        shift_disturbance(&mut self.x_pos, 6, delta)
    }

    /// Current estimate.
    pub fn output(&self) -> EkfOutput {
        let mut st = State::zeros();
        for i in 0..6 {
            st[i] = self.x_pos[i];
            st[6 + i] = self.x_att[i];
        }
        let d = Vector3::new(self.x_pos[6], self.x_pos[7], self.x_pos[8]);
        EkfOutput {
            state: st,
            disturbance: d,
            disturbance_force: d * self.params.mass,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accelerometer_disturbance_is_fused_per_axis() {
        let p = Params::default();
        // Hover, level, a 0.5 N push in x: the accelerometer reads (d_x, 0, T/m) in the body.
        let thrust = p.mass * p.gravity;
        let accel = Vector3::new(0.5 / p.mass, 0.0, thrust / p.mass);
        let d = accelerometer_disturbance(&p, &Vector3::zeros(), &Vector3::zeros(), thrust, &accel);
        assert!((d - Vector3::new(0.5 / p.mass, 0.0, 0.0)).norm() < 1e-12);
        let mut ekf = DecoupledEkf::new(p, EkfSettings::default(), &State::zeros()).unwrap();
        let r = Vector3::new(4e-4, f64::INFINITY, 4e-4);
        for _ in 0..100 {
            assert!(
                ekf.update_disturbance(&Vector3::new(1.0, 1.0, 1.0), &r)
                    .unwrap()
            );
        }
        assert!((ekf.x_pos[6] - 1.0).abs() < 1e-3 && (ekf.x_pos[8] - 1.0).abs() < 1e-3);
        assert_eq!(
            ekf.x_pos[7], 0.0,
            "an infinite variance leaves the axis alone"
        );
        assert!((ekf.p_pos - ekf.p_pos.transpose()).norm() == 0.0 && ekf.p_pos[(6, 6)] > 0.0);
        assert!(
            !ekf.update_disturbance(&Vector3::new(f64::NAN, 0.0, 0.0), &r)
                .unwrap()
        );
        assert_eq!(ekf.stats.disturbance_updates, 100);
    }
    use crate::testutil::{normal, rk4};
    use rand::{Rng, SeedableRng, rngs::SmallRng};

    fn randn3(rng: &mut SmallRng, var: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(
            var[0].sqrt() * normal(rng),
            var[1].sqrt() * normal(rng),
            var[2].sqrt() * normal(rng),
        )
    }

    #[test]
    fn jacobians_match_central_differences() {
        let p = Params::default();
        let mut rng = SmallRng::seed_from_u64(5);
        let dt = 0.01;
        let h = 1e-6;
        for _ in 0..50 {
            let mut x = State15::zeros();
            for i in 0..15 {
                x[i] = rng.random_range(-1.0..1.0);
            }
            x[7] = rng.random_range(-1.2..1.2);
            let u = Input::new(rng.random_range(0.0..8.0), 0.01, -0.02, 0.003);
            let f = jacobian15(&p, &x, &u, dt);
            for j in 0..15 {
                let (mut xp, mut xm) = (x, x);
                xp[j] += h;
                xm[j] -= h;
                let col = (model15(&p, &xp, &u, dt) - model15(&p, &xm, &u, dt)) / (2.0 * h);
                for i in 0..15 {
                    assert!(
                        (col[i] - f[(i, j)]).abs() < 1e-7,
                        "F[{i},{j}] {} vs {}",
                        f[(i, j)],
                        col[i]
                    );
                }
            }
            // Decoupled models are the corresponding blocks.
            let xa = att_of(&x);
            let fa = jacobian_att(&p, &xa, dt);
            let ang = Vector3::new(x[6], x[7], x[8]);
            let fp = jacobian_pos(&p, u[0], &ang, dt);
            for r in 0..6 {
                for c in 0..6 {
                    assert!((fa[(r, c)] - f[(6 + r, 6 + c)]).abs() < 1e-14);
                }
            }
            for r in 0..9 {
                for c in 0..9 {
                    assert!((fp[(r, c)] - f[(POS_IDX[r], POS_IDX[c])]).abs() < 1e-14);
                }
            }
            let x15 = model15(&p, &x, &u, dt);
            assert!((model_att(&p, &xa, &u, dt) - att_of(&x15)).norm() < 1e-14);
            assert!((model_pos(&p, &pos_of(&x), u[0], &ang, dt) - pos_of(&x15)).norm() < 1e-14);
        }
    }

    #[test]
    fn block_sparse_propagation_matches_dense_f_p_ft() {
        let params = Params::default();
        let s = EkfSettings::default();
        let mut rng = SmallRng::seed_from_u64(77);
        for _ in 0..20 {
            let mut x = State15::zeros();
            for i in 0..15 {
                x[i] = rng.random_range(-1.0..1.0);
            }
            let u = Input::new(rng.random_range(0.0..8.0), 0.01, -0.02, 0.003);
            let a = Matrix15::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let p0 = a * a.transpose() + Matrix15::identity();
            let mut ekf = Ekf15::new(params, s, &State::from_fn(|i, _| x[i])).unwrap();
            ekf.x = x;
            ekf.p = p0;
            ekf.run(&u, &Measurement::default()).unwrap();
            let f = jacobian15(&params, &x, &u, s.dt);
            let dense = f * p0 * f.transpose() + Matrix15::from_diagonal(&s.process_noise);
            assert!((ekf.p - dense).amax() < 1e-12 * dense.amax());
            assert_eq!(ekf.p, ekf.p.transpose());
            // Block update against the dense Joseph form (I − KH) P (I − KH)ᵀ + K R Kᵀ.
            let (mut xu, mut pu) = (ekf.x, ekf.p);
            let (y, r) = (Vector3::new(0.1, -0.2, 0.3), s.r_position);
            let ok = block_update(&mut xu, &mut pu, 6, &y, &r, None, true).unwrap();
            assert!(matches!(ok, Block::Accepted));
            let h = SMatrix::<f64, 3, 15>::from_fn(|i, j| if j == 6 + i { 1.0 } else { 0.0 });
            let rm = Matrix3::from_diagonal(&r);
            let k = ekf.p * h.transpose() * (h * ekf.p * h.transpose() + rm).try_inverse().unwrap();
            let ikh = Matrix15::identity() - k * h;
            let joseph = ikh * ekf.p * ikh.transpose() + k * rm * k.transpose();
            assert!((pu - joseph).amax() < 1e-12 * joseph.amax());
            assert_eq!(pu, pu.transpose());
            // Decoupled: the same with the 6 × 6 and 9 × 9 blocks.
            let mut dec = DecoupledEkf::new(params, s, &State::from_fn(|i, _| x[i])).unwrap();
            let (pa0, pp0) = (
                SMatrix::<f64, 6, 6>::from_fn(|r, c| p0[(6 + r, 6 + c)]),
                SMatrix::<f64, 9, 9>::from_fn(|r, c| p0[(POS_IDX[r], POS_IDX[c])]),
            );
            (dec.x_att, dec.x_pos, dec.p_att, dec.p_pos) = (att_of(&x), pos_of(&x), pa0, pp0);
            dec.run(&u, &Measurement::default()).unwrap();
            let ang = Vector3::new(x[6], x[7], x[8]);
            let fa = jacobian_att(&params, &att_of(&x), s.dt);
            let fp = jacobian_pos(&params, u[0], &ang, s.dt);
            let da = fa * pa0 * fa.transpose() + SMatrix::from_diagonal(&att_of(&s.process_noise));
            let dp = fp * pp0 * fp.transpose() + SMatrix::from_diagonal(&pos_of(&s.process_noise));
            assert!((dec.p_att - da).amax() < 1e-12 * da.amax());
            assert!((dec.p_pos - dp).amax() < 1e-12 * dp.amax());
        }
    }

    /// Noisy measurements of the 12-state truth; position every `fix_every` steps.
    fn measure(
        rng: &mut SmallRng,
        s: &EkfSettings,
        truth: &State,
        k: usize,
        fix_every: usize,
    ) -> Measurement {
        let pos = Vector3::new(truth[0], truth[1], truth[2]);
        let att = Vector3::new(truth[6], truth[7], truth[8]);
        let w = Vector3::new(truth[9], truth[10], truth[11]);
        Measurement {
            position: k
                .is_multiple_of(fix_every)
                .then(|| pos + randn3(rng, &s.r_position)),
            attitude: Some(att + randn3(rng, &s.r_attitude)),
            rates: Some(w + randn3(rng, &s.r_rates)),
        }
    }

    #[test]
    fn nees_of_50_monte_carlo_hover_runs_is_inside_95_percent_bounds() {
        let params = Params::default();
        let s = EkfSettings::default();
        let (runs, steps, n) = (50usize, 300usize, 15usize);
        let mut nees = [0.0f64; 300];
        let (x_hat0, u) = model::dynamics::hover(&params, Vector3::new(0.0, 0.0, 1.0), 0.0);
        for run in 0..runs {
            let mut rng = SmallRng::seed_from_u64(1000 + run as u64);
            // Truth drawn from the initial estimate's distribution.
            let mut xt = State15::zeros();
            for i in 0..15 {
                let mean = if i < 12 { x_hat0[i] } else { 0.0 };
                xt[i] = mean + s.initial_covariance[i].sqrt() * normal(&mut rng);
            }
            let mut ekf = Ekf15::new(params, s, &x_hat0).unwrap();
            for k in 0..steps {
                // Truth: RK4 of model::dynamics with the disturbance force m d̃, plus Q noise.
                let x12 = State::from_fn(|i, _| xt[i]);
                let d = Vector3::new(xt[12], xt[13], xt[14]) * params.mass;
                let x12 = rk4(&params, &x12, &u, &d, s.dt);
                for i in 0..15 {
                    let base = if i < 12 { x12[i] } else { xt[i] };
                    xt[i] = base + s.process_noise[i].sqrt() * normal(&mut rng);
                }
                let y = measure(&mut rng, &s, &State::from_fn(|i, _| xt[i]), k + 1, 10);
                ekf.step(&u, &y).unwrap();
                let mut e = xt - ekf.x;
                for i in 6..9 {
                    e[i] = wrap_pi(e[i]);
                }
                let pinv = ekf.p.cholesky().unwrap();
                nees[k] += e.dot(&pinv.solve(&e)) / runs as f64;
            }
        }
        let dof = (runs * n) as f64;
        let lo = crate::chi2::wilson_hilferty(dof, -1.959_964) / runs as f64;
        let hi = crate::chi2::wilson_hilferty(dof, 1.959_964) / runs as f64;
        let inside = nees.iter().filter(|v| **v >= lo && **v <= hi).count();
        let mean = nees.iter().sum::<f64>() / steps as f64;
        std::println!(
            "NEES mean {mean:.3} (n = 15), bounds [{lo:.3}, {hi:.3}], {inside}/{steps} steps inside"
        );
        assert!(mean > lo && mean < hi);
        assert!(inside as f64 >= 0.9 * steps as f64);
    }

    #[test]
    fn decoupled_matches_full_in_steady_hover() {
        let params = Params::default();
        let s = EkfSettings::default();
        let (x0, u) = model::dynamics::hover(&params, Vector3::new(1.0, 2.0, 1.5), 0.3);
        let mut full = Ekf15::new(params, s, &x0).unwrap();
        let mut dec = DecoupledEkf::new(params, s, &x0).unwrap();
        let mut rng = SmallRng::seed_from_u64(9);
        let (mut dp, mut da, mut dw, mut dd) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for k in 1..=1000 {
            let y = measure(&mut rng, &s, &x0, k, 10);
            let a = full.step(&u, &y).unwrap();
            let b = dec.step(&u, &y).unwrap();
            if k > 300 {
                let diff = a.state - b.state;
                dp = dp.max(diff.fixed_rows::<3>(0).amax());
                da = da.max(diff.fixed_rows::<3>(6).amax());
                dw = dw.max(diff.fixed_rows::<3>(9).amax());
                dd = dd.max((a.disturbance - b.disturbance).amax());
            }
        }
        std::println!(
            "15 vs 6+9 after 3 s: position {dp:.2e} m, angles {da:.2e} rad, rates {dw:.2e} rad/s, d {dd:.2e} m/s²"
        );
        assert!(dp < 0.01 && da < 2e-3 && dw < 1e-3 && dd < 0.05);
    }

    /// Hover 2 s, then a constant 0.5 N push along x for 4 s, 10 Hz fixes. Returns the relative
    /// error of the x force estimate 3 s after the push starts and that of its mean over 3–4 s.
    fn push_run<F: FnMut(&Input, &Measurement) -> EkfOutput>(mut step: F, seed: u64) -> (f64, f64) {
        let params = Params::default();
        let s = EkfSettings::default();
        let (mut xt, u) = model::dynamics::hover(&params, Vector3::new(0.0, 0.0, 1.0), 0.0);
        let mut rng = SmallRng::seed_from_u64(seed);
        let push = Vector3::new(0.5, 0.0, 0.0);
        let (mut at3, mut cross) = (0.0f64, 0.0f64);
        let mut sum = 0.0;
        for k in 1..=600 {
            let d = if k > 200 { push } else { Vector3::zeros() };
            xt = rk4(&params, &xt, &u, &d, s.dt);
            let out = step(&u, &measure(&mut rng, &s, &xt, k, 10));
            if k == 500 {
                at3 = (out.disturbance_force.x - push.x).abs() / 0.5;
                cross = cross
                    .max(out.disturbance_force.y.abs())
                    .max(out.disturbance_force.z.abs());
            }
            if k > 500 {
                sum += out.disturbance_force.x;
            }
        }
        assert!(cross < 0.05, "cross-axis force estimate {cross} N");
        (at3, (sum / 100.0 - push.x).abs() / 0.5)
    }

    #[test]
    fn constant_push_is_estimated_within_10_percent_in_3_s() {
        let params = Params::default();
        let s = EkfSettings::default();
        let x0 = model::dynamics::hover(&params, Vector3::new(0.0, 0.0, 1.0), 0.0).0;
        let (mut worst_full, mut worst_dec, mut mean_at3) = (0.0f64, 0.0f64, 0.0f64);
        for seed in 21..31 {
            let mut full = Ekf15::new(params, s, &x0).unwrap();
            let mut dec = DecoupledEkf::new(params, s, &x0).unwrap();
            let (f3, fw) = push_run(|u, y| full.step(u, y).unwrap(), seed);
            let (d3, dw) = push_run(|u, y| dec.step(u, y).unwrap(), seed);
            std::println!(
                "push 0.5 N, seed {seed}: error at 3 s 15-state {:.1} %, 6+9 {:.1} %; of the mean over 3–4 s {:.1} %, {:.1} %",
                f3 * 100.0,
                d3 * 100.0,
                fw * 100.0,
                dw * 100.0
            );
            worst_full = worst_full.max(fw);
            worst_dec = worst_dec.max(dw);
            mean_at3 += 0.05 * (f3 + d3);
            assert!(f3 < 0.15 && d3 < 0.15);
            // A 99.9 % gate rejects about 1 in 1000 good blocks (1 800 blocks per run here).
            assert!(full.stats.gated <= 6, "gated {}", full.stats.gated);
        }
        std::println!(
            "mean error at 3 s over 10 seeds {:.1} %, worst 3–4 s mean 15-state {:.1} %, 6+9 {:.1} %",
            mean_at3 * 100.0,
            worst_full * 100.0,
            worst_dec * 100.0
        );
        assert!(mean_at3 < 0.1 && worst_full < 0.1 && worst_dec < 0.12);
    }

    #[test]
    fn coasts_through_a_1_s_fix_dropout() {
        let params = Params::default();
        let s = EkfSettings::default();
        let (mut xt, u) = model::dynamics::hover(&params, Vector3::new(0.0, 0.0, 1.0), 0.0);
        xt[3] = 0.3; // drifting at 0.3 m/s along x
        let mut ekf = Ekf15::new(params, s, &xt).unwrap();
        let mut rng = SmallRng::seed_from_u64(31);
        let mut prev = ekf.output().state;
        let (mut worst_step, mut worst_ratio) = (0.0f64, 0.0f64);
        for k in 1..=600 {
            xt = rk4(&params, &xt, &u, &Vector3::zeros(), s.dt);
            let mut y = measure(&mut rng, &s, &xt, k, 10);
            let dropout = (301..=400).contains(&k);
            if dropout {
                y.position = None;
            }
            let sigma = Vector3::new(ekf.p[(0, 0)], ekf.p[(1, 1)], ekf.p[(2, 2)]).map(f64::sqrt);
            let out = ekf.step(&u, &y).unwrap();
            let dpos = out.state.fixed_rows::<3>(0) - prev.fixed_rows::<3>(0);
            if dropout {
                // Coasting: the position moves by v̂ Δt (up to attitude-update coupling).
                let coast = prev.fixed_rows::<3>(3) * s.dt;
                worst_step = worst_step.max((dpos - coast).amax());
            }
            if k == 401 {
                // First fix after the dropout: the correction stays within 3 σ of the predicted
                // position uncertainty (σ grown over the dropout).
                let predicted_sigma = sigma + Vector3::repeat(1e-12);
                let jump = dpos - prev.fixed_rows::<3>(3) * s.dt;
                worst_ratio = jump.component_div(&predicted_sigma).amax();
                assert!(sigma.x > 0.02, "σ grew over the dropout: {sigma:?}");
            }
            prev = out.state;
        }
        std::println!(
            "dropout: worst coast deviation {worst_step:.2e} m, re-acquisition jump {worst_ratio:.2} σ"
        );
        assert!(worst_step < 1e-3);
        assert!(worst_ratio < 3.0);
        assert_eq!(ekf.stats.position_missing, 600 - 60 + 10);
        assert!((ekf.output().state[0] - xt[0]).abs() < 0.1);
    }

    #[test]
    fn non_finite_input_and_measurements_are_rejected() {
        let params = Params::default();
        let s = EkfSettings::default();
        let (x0, u) = model::dynamics::hover(&params, Vector3::zeros(), 0.0);
        let mut ekf = Ekf15::new(params, s, &x0).unwrap();
        let mut dec = DecoupledEkf::new(params, s, &x0).unwrap();
        let before = ekf;
        let bad_u = Input::new(f64::NAN, 0.0, 0.0, 0.0);
        assert_eq!(
            ekf.step(&bad_u, &Measurement::default()),
            Err(EkfError::NonFiniteInput)
        );
        assert_eq!(ekf, before);
        let dbefore = dec;
        assert_eq!(
            dec.step(&bad_u, &Measurement::default()),
            Err(EkfError::NonFiniteInput)
        );
        assert_eq!(dec, dbefore);
        let y = Measurement {
            position: Some(Vector3::new(f64::NAN, 0.0, 0.0)),
            attitude: Some(Vector3::new(0.0, f64::INFINITY, 0.0)),
            rates: Some(Vector3::zeros()),
        };
        let out = ekf.step(&u, &y).unwrap();
        assert!(out.state.iter().all(|v| v.is_finite()));
        assert_eq!(ekf.stats.non_finite, 2);
        assert_eq!(ekf.stats.rate_updates, 1);
        dec.step(&u, &y).unwrap();
        assert_eq!(dec.stats.non_finite, 2);
        // A far outlier is gated and counted.
        let y = Measurement {
            position: Some(Vector3::new(50.0, 0.0, 0.0)),
            ..Default::default()
        };
        ekf.step(&u, &y).unwrap();
        assert_eq!(ekf.stats.gated, 1);
        assert!(ekf.x[0].abs() < 1e-6);
        // Bad settings.
        let mut bad = s;
        bad.r_position.x = -1.0;
        assert_eq!(Ekf15::new(params, bad, &x0), Err(EkfError::BadSettings));
    }

    #[test]
    fn wrap_pi_wraps() {
        use core::f64::consts::PI;
        assert_eq!(wrap_pi(PI), PI);
        assert!((wrap_pi(-PI) - PI).abs() < 1e-15);
        assert!((wrap_pi(3.0 * PI + 0.1) - (-PI + 0.1)).abs() < 1e-12);
        assert!((wrap_pi(-7.0) - (-7.0 + 2.0 * PI)).abs() < 1e-12);
    }
}
