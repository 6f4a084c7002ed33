//! Preallocated scratch ([`Workspace`]) and the result type ([`Solution`], [`Status`]).

use nalgebra::{DefaultAllocator, Dim, OMatrix, OVector, U1};

use crate::linalg::{Alloc, inverse_spd, is_diagonal};
use crate::{Horizon, Problem};

/// Outcome of a solve. Listed from least to most severe; when several apply the most
/// severe one is reported (the other information is in `newton_steps`/`residual_norm`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Status {
    /// Residual norm fell below `Settings::tolerance`.
    Converged,
    /// K_max Newton steps taken (the normal outcome of fixed-K_max fast MPC).
    MaxIterations,
    /// The residual line search found no decrease within its trial budget; the last
    /// accepted iterate is returned.
    LineSearchStalled,
    /// Some input bound had (numerically) no interior (`u_min == u_max`); that input was
    /// solved on a tiny widened box and the result clamped to the bound.
    DegenerateBounds,
    /// `x_0` violates the (stage-0) state bounds; state bounds were dropped for this solve.
    StateBoundsViolated,
    /// A non-finite value or a failed factorisation occurred; the returned input is the
    /// (interior, clamped) warm-start input and the warm start was discarded.
    Fallback,
}

impl Status {
    /// The status's name (its `Debug` name), for logs and reports without formatting.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Converged => "Converged",
            Self::MaxIterations => "MaxIterations",
            Self::LineSearchStalled => "LineSearchStalled",
            Self::DegenerateBounds => "DegenerateBounds",
            Self::StateBoundsViolated => "StateBoundsViolated",
            Self::Fallback => "Fallback",
        }
    }
}

/// Result of a solve.
#[derive(Clone, Debug)]
pub struct Solution<N: Dim, M: Dim, H: Horizon>
where
    DefaultAllocator: Alloc<N, M>,
{
    /// First input `u_0`, always finite and inside `[u_min,0, u_max,0]`.
    pub u0: OVector<f64, M>,
    /// Predicted states `x_1 … x_T`.
    pub x: H::Store<OVector<f64, N>>,
    /// Predicted inputs `u_0 … u_{T−1}`.
    pub u: H::Store<OVector<f64, M>>,
    /// Newton steps taken.
    pub newton_steps: usize,
    /// Final residual norm `‖(r_d, r_p)‖₂`.
    pub residual_norm: f64,
    /// What happened.
    pub status: Status,
}

impl<N: Dim, M: Dim, H: Horizon> Solution<N, M, H>
where
    DefaultAllocator: Alloc<N, M>,
{
    pub(crate) fn new(n: N, m: M, h: H) -> Self {
        Self {
            u0: OVector::zeros_generic(m, U1),
            x: h.build(|_| OVector::zeros_generic(n, U1)),
            u: h.build(|_| OVector::zeros_generic(m, U1)),
            newton_steps: 0,
            residual_norm: 0.0,
            status: Status::Converged,
        }
    }
}

/// Per-stage scratch of stage `t`: variables `u_t`, `x_{t+1}`, dual `ν_t` of the dynamics
/// row `x_{t+1} = A x_t + B u_t`, their Newton steps, residual blocks,
/// inverse Φ blocks and the block-Cholesky factors of `Y`.
#[derive(Clone, Debug)]
pub struct Stage<N: Dim, M: Dim>
where
    DefaultAllocator: Alloc<N, M>,
{
    pub(crate) u: OVector<f64, M>,
    pub(crate) x: OVector<f64, N>,
    pub(crate) nu: OVector<f64, N>,
    pub(crate) du: OVector<f64, M>,
    pub(crate) dx: OVector<f64, N>,
    pub(crate) dnu: OVector<f64, N>,
    pub(crate) rd_u: OVector<f64, M>,
    pub(crate) rd_x: OVector<f64, N>,
    pub(crate) rp: OVector<f64, N>,
    /// Barrier part `κ∇φ(u_t)` of `rd_u` (and `κ∇φ(x_{t+1})` of `rd_x` when bounded).
    pub(crate) bar_u: OVector<f64, M>,
    pub(crate) bar_x: OVector<f64, N>,
    /// Barrier Hessian diagonals `κ∇²φ(u_t)`, `κ∇²φ(x_{t+1})` at the same point (the Newton
    /// direction's Φ blocks, without dividing again; `hess_x` only where `x_bounded`).
    pub(crate) hess_u: OVector<f64, M>,
    pub(crate) hess_x: OVector<f64, N>,
    /// Change of the affine part of the residual along the Newton direction:
    /// `(2HΔz + CᵀΔν)_t` and `(CΔz)_t` (line-search trials without matrix products).
    pub(crate) gd_u: OVector<f64, M>,
    pub(crate) gd_x: OVector<f64, N>,
    pub(crate) gp: OVector<f64, N>,
    pub(crate) u_lo: OVector<f64, M>,
    pub(crate) u_hi: OVector<f64, M>,
    pub(crate) x_lo: OVector<f64, N>,
    pub(crate) x_hi: OVector<f64, N>,
    pub(crate) x_bounded: bool,
    pub(crate) phi_u_inv: OMatrix<f64, M, M>,
    pub(crate) phi_x_inv: OMatrix<f64, N, N>,
    pub(crate) w_x: OVector<f64, N>,
    pub(crate) l_diag: OMatrix<f64, N, N>,
    /// `1 / diag(L_tt)` (division-free triangular solves).
    pub(crate) l_dinv: OVector<f64, N>,
    pub(crate) l_off: OMatrix<f64, N, N>,
}

impl<N: Dim, M: Dim> Stage<N, M>
where
    DefaultAllocator: Alloc<N, M>,
{
    fn new(n: N, m: M) -> Self {
        let vn = || OVector::<f64, N>::zeros_generic(n, U1);
        let vm = || OVector::<f64, M>::zeros_generic(m, U1);
        Self {
            u: vm(),
            x: vn(),
            nu: vn(),
            du: vm(),
            dx: vn(),
            dnu: vn(),
            rd_u: vm(),
            rd_x: vn(),
            rp: vn(),
            bar_u: vm(),
            bar_x: vn(),
            hess_u: vm(),
            hess_x: vn(),
            gd_u: vm(),
            gd_x: vn(),
            gp: vn(),
            u_lo: vm(),
            u_hi: vm(),
            x_lo: vn(),
            x_hi: vn(),
            x_bounded: false,
            phi_u_inv: OMatrix::zeros_generic(m, m),
            phi_x_inv: OMatrix::zeros_generic(n, n),
            w_x: vn(),
            l_diag: OMatrix::zeros_generic(n, n),
            l_dinv: vn(),
            l_off: OMatrix::zeros_generic(n, n),
        }
    }
}

/// Constant data derived once from the [`Problem`]: doubled weights, diagonal flags,
/// and the Φ/Y blocks of stages without state bounds (which never change).
#[derive(Clone, Debug)]
pub struct Consts<N: Dim, M: Dim>
where
    DefaultAllocator: Alloc<N, M>,
{
    pub(crate) r2: OMatrix<f64, M, M>,
    /// `Aᵀ` and `Bᵀ` (the transposed products become column-oriented `gemv`s).
    pub(crate) at: OMatrix<f64, N, N>,
    pub(crate) bt: OMatrix<f64, M, N>,
    pub(crate) q2: OMatrix<f64, N, N>,
    pub(crate) qf2: OMatrix<f64, N, N>,
    pub(crate) r_diag: bool,
    pub(crate) q_diag: bool,
    pub(crate) qf_diag: bool,
    /// `(2Q)⁻¹`: Φ⁻¹ block of an unbounded `x_t`, `t < T`.
    pub(crate) q2_inv: OMatrix<f64, N, N>,
    /// `(2Q_f)⁻¹`: Φ⁻¹ block of an unbounded `x_T`.
    pub(crate) qf2_inv: OMatrix<f64, N, N>,
    /// `A (2Q)⁻¹ Aᵀ`.
    pub(crate) a_q2inv_at: OMatrix<f64, N, N>,
    /// `−A (2Q)⁻¹` (= `Y_{t,t−1}` for unbounded `x_t`).
    pub(crate) neg_a_q2inv: OMatrix<f64, N, N>,
    /// `diag((2Q)⁻¹)` and `diag((2Q_f)⁻¹)` (used when `q_diag`/`qf_diag`).
    pub(crate) q2_inv_d: OVector<f64, N>,
    pub(crate) qf2_inv_d: OVector<f64, N>,
    /// Barrier-independent part of `Y_tt` for `t ≥ 1` when neither `x_t` nor `x_{t+1}`
    /// is bounded: `(2Q)⁻¹ + A(2Q)⁻¹Aᵀ` (and with `(2Q_f)⁻¹` at the last stage).
    pub(crate) y_mid: OMatrix<f64, N, N>,
    pub(crate) y_last: OMatrix<f64, N, N>,
    /// Scale of the residual: `max(1, max |2Q|, |2R|, |2Q_f|)`.
    pub(crate) scale: f64,
}

/// Small scratch vectors/matrices.
#[derive(Clone, Debug)]
pub struct Scratch<N: Dim, M: Dim>
where
    DefaultAllocator: Alloc<N, M>,
{
    pub(crate) vn: OVector<f64, N>,
    pub(crate) vm: OVector<f64, M>,
    /// Extra `n`-vectors of the scalar-input Riccati direction.
    pub(crate) vn2: OVector<f64, N>,
    pub(crate) vn3: OVector<f64, N>,
    pub(crate) mnn: OMatrix<f64, N, N>,
    pub(crate) mnn2: OMatrix<f64, N, N>,
    pub(crate) mmm: OMatrix<f64, M, M>,
    pub(crate) mmm2: OMatrix<f64, M, M>,
    pub(crate) mnm: OMatrix<f64, N, M>,
    pub(crate) u_safe: OVector<f64, M>,
    /// Step-length scan of the last scalar-input direction: whether the full step stays
    /// strictly inside every box with room to spare (`1/BOUNDARY_FRACTION` of it does),
    /// `max |Δ|` and `max |(z, ν)|`.
    pub(crate) full_step: bool,
    pub(crate) d_max: f64,
    pub(crate) v_max: f64,
}

/// All scratch memory of the solver plus the warm start. Allocated once (on the stack
/// or inline for `Const` sizes); a solve never allocates.
#[derive(Clone, Debug)]
pub struct Workspace<N: Dim, M: Dim, H: Horizon>
where
    DefaultAllocator: Alloc<N, M>,
{
    pub(crate) stages: H::Store<Stage<N, M>>,
    pub(crate) consts: Consts<N, M>,
    pub(crate) scratch: Scratch<N, M>,
    pub(crate) has_warm_start: bool,
}

impl<N: Dim, M: Dim, H: Horizon> Workspace<N, M, H>
where
    DefaultAllocator: Alloc<N, M>,
{
    /// Allocate for `problem` and precompute its constant blocks.
    pub fn new(problem: &Problem<N, M, H>) -> Self {
        let (n, m) = problem.dims();
        let mut scratch = Scratch {
            vn: OVector::zeros_generic(n, U1),
            vm: OVector::zeros_generic(m, U1),
            vn2: OVector::zeros_generic(n, U1),
            vn3: OVector::zeros_generic(n, U1),
            mnn: OMatrix::zeros_generic(n, n),
            mnn2: OMatrix::zeros_generic(n, n),
            mmm: OMatrix::zeros_generic(m, m),
            mmm2: OMatrix::zeros_generic(m, m),
            mnm: OMatrix::zeros_generic(n, m),
            u_safe: OVector::zeros_generic(m, U1),
            full_step: false,
            d_max: 0.0,
            v_max: 0.0,
        };
        let q2 = &problem.q * 2.0;
        let qf2 = &problem.qf * 2.0;
        let mut q2_inv = OMatrix::zeros_generic(n, n);
        let mut qf2_inv = OMatrix::zeros_generic(n, n);
        // Problem::new checked positive definiteness, so these succeed.
        let ok_q = inverse_spd(&q2, &mut scratch.mnn, &mut q2_inv);
        let ok_qf = inverse_spd(&qf2, &mut scratch.mnn, &mut qf2_inv);
        debug_assert!(ok_q && ok_qf);
        let neg_a_q2inv = -(&problem.a * &q2_inv);
        let a_q2inv_at = -(&neg_a_q2inv * problem.a.transpose());
        let amax =
            |it: &mut dyn Iterator<Item = &f64>| it.fold(1.0f64, |a, v| a.max(2.0 * v.abs()));
        let scale = amax(&mut problem.q.iter())
            .max(amax(&mut problem.r.iter()))
            .max(amax(&mut problem.qf.iter()));
        let y_mid = &q2_inv + &a_q2inv_at;
        let y_last = &qf2_inv + &a_q2inv_at;
        let consts = Consts {
            q2_inv_d: q2_inv.diagonal(),
            qf2_inv_d: qf2_inv.diagonal(),
            y_mid,
            y_last,
            scale,
            r2: &problem.r * 2.0,
            at: problem.a.transpose(),
            bt: problem.b.transpose(),
            r_diag: is_diagonal(&problem.r),
            q_diag: is_diagonal(&problem.q),
            qf_diag: is_diagonal(&problem.qf),
            q2,
            qf2,
            q2_inv,
            qf2_inv,
            a_q2inv_at,
            neg_a_q2inv,
        };
        Self {
            stages: problem.horizon.build(|_| Stage::new(n, m)),
            consts,
            scratch,
            has_warm_start: false,
        }
    }

    /// Forget the warm start (next solve is a cold start).
    pub fn reset(&mut self) {
        self.has_warm_start = false;
    }

    /// `true` when the next solve can warm start.
    pub fn has_warm_start(&self) -> bool {
        self.has_warm_start
    }
}
