//! The solver: fixed-κ infeasible-start primal barrier Newton method with the
//! structured KKT solve of Wang & Boyd (2010), §III.

use nalgebra::{DefaultAllocator, Dim, OVector};

use crate::linalg::{
    Alloc, cholesky_inv, copy_lower, gemv, gemv_tr, inverse_spd, right_solve_lower_tr_inv,
    right_solve_lower_tr_inv_from, solve_lower_inv, solve_lower_tr_inv, sub_xxt_lower,
    syr_lower_col,
};
use crate::workspace::{Consts, Scratch, Stage};
use crate::{
    Bounds, Error, Field, Horizon, Problem, Reference, Settings, Solution, StageBounds, StageRef,
    Status, WarmStart, Workspace,
};

/// Step fraction kept away from the boundary of the inequality constraints.
const BOUNDARY_FRACTION: f64 = 0.99;

/// A Newton step with `‖Δ‖∞ ≤ NEGLIGIBLE_STEP·(1 + ‖(z, ν)‖∞)` whose full length gives
/// no residual decrease means the residual is at its roundoff floor.
const NEGLIGIBLE_STEP: f64 = 1e-9;

/// Largest state dimension whose scalar-input Riccati recursion runs in local arrays
/// (see [`newton_direction_scalar`]).
const LOCAL_STATES: usize = 6;

/// A full Newton step keeps `1 − BOUNDARY_FRACTION` of every slack when this multiple of it
/// stays inside the boxes (the step is then 1, found without dividing).
const FULL_STEP_PROBE: f64 = 1.0 / BOUNDARY_FRACTION;

/// Slacks above this enter the barrier terms as this, so that their product stays finite for
/// one-sided and unbounded boxes (an infinite slack's `1/slack` is then `1/SLACK_CAP`).
const SLACK_CAP: f64 = 1e150;

/// Gradient and Hessian diagonal of the log barrier `κφ`, `−κ(ln sl + ln sh)` with slacks
/// `sl = v − lo > 0`, `sh = hi − v > 0` (Wang & Boyd §III-A): `κ(1/sh − 1/sl)` and
/// `κ(1/sl² + 1/sh²)`, from one division: with `d = 1/(sl·sh)`, `1/sh = sl·d` and
/// `1/sl = sh·d`.
///
/// Callers pass strictly positive slacks (the iterates stay strictly inside boxes with an
/// interior); a product of slacks below the smallest normal number would make them non-finite.
#[inline(always)]
fn barrier_terms(sl: f64, sh: f64, kappa: f64) -> (f64, f64) {
    // (compare-and-select: `f64::min`'s NaN handling costs more and a NaN slack is refused
    // by every caller anyway)
    let cap = |s: f64| if s < SLACK_CAP { s } else { SLACK_CAP };
    let (l, h) = (cap(sl), cap(sh));
    let d = 1.0 / (l * h);
    let (inv_h, inv_l) = (l * d, h * d);
    (
        kappa * (inv_h - inv_l),
        kappa * (inv_l * inv_l + inv_h * inv_h),
    )
}

/// Fast MPC solver: problem data, settings, preallocated workspace and last solution as
/// separate plain structs.
#[derive(Clone, Debug)]
pub struct Fmpc<N: Dim, M: Dim, H: Horizon>
where
    DefaultAllocator: Alloc<N, M>,
{
    /// Constant problem data.
    pub problem: Problem<N, M, H>,
    /// Settings; may be changed between solves.
    pub settings: Settings,
    /// Scratch memory and warm start.
    pub workspace: Workspace<N, M, H>,
    /// Result of the last solve.
    pub solution: Solution<N, M, H>,
}

/// Map a (possibly non-finite) value strictly into the interior of `[lo, hi]` (`lo < hi`).
fn interior(v: f64, lo: f64, hi: f64, frac: f64) -> f64 {
    let v = if v.is_finite() { v } else { 0.0 };
    match (lo.is_finite(), hi.is_finite()) {
        (true, true) => {
            let d = frac * (hi - lo);
            v.max(lo + d).min(hi - d)
        }
        (true, false) => v.max(lo + frac * (1.0 + lo.abs())),
        (false, true) => v.min(hi - frac * (1.0 + hi.abs())),
        (false, false) => v,
    }
}

/// Clamp without panicking (NaN maps to the lower finite bound or 0).
fn clamp(v: f64, lo: f64, hi: f64) -> f64 {
    let v = if v.is_finite() {
        v
    } else {
        interior(0.0, lo, hi, 0.0)
    };
    v.max(lo).min(hi)
}

/// Widen a box without interior to `mid ± δ`; returns `(lo, hi, degenerate)`.
fn effective_box(lo: f64, hi: f64) -> (f64, f64, bool) {
    if lo.is_finite() && hi.is_finite() && hi - lo <= 1e-9 * (1.0 + lo.abs() + hi.abs()) {
        let mid = 0.5 * (lo + hi);
        let d = 1e-6 * (1.0 + mid.abs());
        (mid - d, mid + d, true)
    } else {
        (lo, hi, false)
    }
}

/// Largest `s` with `lo < v + s·d < hi`.
fn max_step(v: f64, d: f64, lo: f64, hi: f64) -> f64 {
    if d > 0.0 {
        (hi - v) / d
    } else if d < 0.0 {
        (lo - v) / d
    } else {
        f64::INFINITY
    }
}

#[inline(always)]
fn check_box<D: Dim>(
    lo: &OVector<f64, D>,
    hi: &OVector<f64, D>,
    field: Field,
    stage: usize,
) -> Result<(), Error>
where
    DefaultAllocator: nalgebra::allocator::Allocator<D>,
{
    let (lo, hi) = (lo.as_slice(), hi.as_slice());
    let mut bad = false;
    for (l, h) in lo.iter().zip(hi) {
        bad |= !(l <= h) | (*l == f64::INFINITY) | (*h == f64::NEG_INFINITY);
    }
    if bad {
        let index = lo
            .iter()
            .zip(hi)
            .position(|(l, h)| !(l <= h) || *l == f64::INFINITY || *h == f64::NEG_INFINITY)
            .unwrap_or(0);
        return Err(Error::InvalidBounds {
            field,
            stage,
            index,
        });
    }
    Ok(())
}

/// `true` when every entry is finite (branch-free scan).
#[inline(always)]
fn finite<D: Dim>(v: &OVector<f64, D>) -> bool
where
    DefaultAllocator: nalgebra::allocator::Allocator<D>,
{
    let mut ok = true;
    for x in v.as_slice() {
        ok &= x.is_finite();
    }
    ok
}

/// Check sizes and finiteness of the per-solve data.
fn validate<N: Dim, M: Dim, H: Horizon>(
    n: usize,
    m: usize,
    horizon: usize,
    x0: &OVector<f64, N>,
    bounds: &Bounds<N, M, H>,
    reference: &Reference<N, M, H>,
) -> Result<(), Error>
where
    DefaultAllocator: Alloc<N, M>,
{
    if x0.nrows() != n {
        return Err(Error::DimensionMismatch(Field::InitialState));
    }
    if !finite(x0) {
        return Err(Error::NonFinite(Field::InitialState));
    }
    let bs = bounds.stages.as_ref();
    let rs = reference.stages.as_ref();
    if bs.len() != horizon || rs.len() != horizon {
        return Err(Error::DimensionMismatch(Field::Horizon));
    }
    for (t, (b, r)) in bs.iter().zip(rs).enumerate() {
        if b.u_min.nrows() != m || b.u_max.nrows() != m {
            return Err(Error::DimensionMismatch(Field::InputBounds));
        }
        if b.x_min.nrows() != n || b.x_max.nrows() != n {
            return Err(Error::DimensionMismatch(Field::StateBounds));
        }
        if r.u.nrows() != m {
            return Err(Error::DimensionMismatch(Field::InputReference));
        }
        if r.x.nrows() != n {
            return Err(Error::DimensionMismatch(Field::StateReference));
        }
        check_box(&b.u_min, &b.u_max, Field::InputBounds, t)?;
        check_box(&b.x_min, &b.x_max, Field::StateBounds, t)?;
        if !finite(&r.u) {
            return Err(Error::NonFinite(Field::InputReference));
        }
        if !finite(&r.x) {
            return Err(Error::NonFinite(Field::StateReference));
        }
    }
    Ok(())
}

/// Effective bounds of this solve (degenerate boxes widened, state bounds dropped when
/// `x_0` violates them); returns `true` if some box was degenerate.
fn load_bounds<N: Dim, M: Dim>(
    stages: &mut [Stage<N, M>],
    bs: &[StageBounds<N, M>],
    drop_state: bool,
) -> bool
where
    DefaultAllocator: Alloc<N, M>,
{
    let mut degenerate = false;
    for (st, b) in stages.iter_mut().zip(bs) {
        for j in 0..st.u_lo.nrows() {
            let (lo, hi, d) = effective_box(b.u_min[j], b.u_max[j]);
            degenerate |= d;
            st.u_lo[j] = lo;
            st.u_hi[j] = hi;
        }
        st.x_bounded = !drop_state && b.has_state_bounds();
        if st.x_bounded {
            for j in 0..st.x_lo.nrows() {
                let (lo, hi, d) = effective_box(b.x_min[j], b.x_max[j]);
                degenerate |= d;
                st.x_lo[j] = lo;
                st.x_hi[j] = hi;
            }
        }
    }
    degenerate
}

/// `x_{t+1} = A x_t + B u_t` from `x_0`.
fn rollout<N: Dim, M: Dim, H: Horizon>(
    stages: &mut [Stage<N, M>],
    p: &Problem<N, M, H>,
    x0: &OVector<f64, N>,
    sc: &mut Scratch<N, M>,
) where
    DefaultAllocator: Alloc<N, M>,
{
    sc.vn.copy_from(x0);
    for st in stages.iter_mut() {
        gemv(&mut st.x, 1.0, &p.a, &sc.vn, 0.0);
        gemv(&mut st.x, 1.0, &p.b, &st.u, 1.0);
        sc.vn.copy_from(&st.x);
    }
}

/// Residual `r = (r_d, r_p)` of the barrier problem (2.4)–(2.5) at the current point,
/// written into the residual blocks of every stage, with the barrier terms there (the
/// Hessians [`newton_direction`] reads; [`move_along`] keeps them current from then on);
/// returns `‖r‖₂` (`+∞` if the point is not strictly inside the bounds).
///
/// `r_d = 2Hz + g + κPᵀd + Cᵀν` with `d_i = 1/(h_i − p_iᵀz)` and `r_p = Cz − b`, i.e.
/// per stage
/// `r_{d,u_t} = 2R(u_t − u_ref,t) + κ∇φ(u_t) − Bᵀν_t`,
/// `r_{d,x_{t+1}} = 2Q(x_{t+1} − x_ref,t+1) + κ∇φ(x_{t+1}) + ν_t − Aᵀν_{t+1}` (Q_f, no
/// `ν_T` term at `t = T−1`), `r_{p,t} = x_{t+1} − A x_t − B u_t`.
fn residual<N: Dim, M: Dim, H: Horizon>(
    stages: &mut [Stage<N, M>],
    c: &Consts<N, M>,
    p: &Problem<N, M, H>,
    x0: &OVector<f64, N>,
    refs: &[StageRef<N, M>],
    kappa: f64,
    sc: &mut Scratch<N, M>,
) -> f64
where
    DefaultAllocator: Alloc<N, M>,
{
    let horizon = stages.len();
    let mut sum = 0.0;
    for t in 0..horizon {
        let (head, tail) = stages.split_at_mut(t);
        let Some((cur, next)) = tail.split_first_mut() else {
            break;
        };
        let x_prev = if t == 0 { x0 } else { &head[t - 1].x };

        // r_{d,u_t}
        sc.vm.copy_from(&cur.u);
        sc.vm -= &refs[t].u;
        if c.r_diag {
            for j in 0..sc.vm.nrows() {
                cur.rd_u[j] = c.r2[(j, j)] * sc.vm[j];
            }
        } else {
            gemv(&mut cur.rd_u, 1.0, &c.r2, &sc.vm, 0.0);
        }
        for j in 0..cur.u.nrows() {
            let (v, lo, hi) = (cur.u[j], cur.u_lo[j], cur.u_hi[j]);
            let (sl, sh) = (v - lo, hi - v);
            if !(sl > 0.0 && sh > 0.0) {
                return f64::INFINITY;
            }
            let (bar, hess) = barrier_terms(sl, sh, kappa);
            cur.bar_u[j] = bar;
            cur.hess_u[j] = hess;
            cur.rd_u[j] += bar;
        }
        gemv(&mut cur.rd_u, -1.0, &c.bt, &cur.nu, 1.0);

        // r_{d,x_{t+1}}
        sc.vn.copy_from(&cur.x);
        sc.vn -= &refs[t].x;
        let (w, diag) = if t + 1 == horizon {
            (&c.qf2, c.qf_diag)
        } else {
            (&c.q2, c.q_diag)
        };
        if diag {
            for j in 0..sc.vn.nrows() {
                cur.rd_x[j] = w[(j, j)] * sc.vn[j];
            }
        } else {
            gemv(&mut cur.rd_x, 1.0, w, &sc.vn, 0.0);
        }
        if cur.x_bounded {
            for j in 0..cur.x.nrows() {
                let (v, lo, hi) = (cur.x[j], cur.x_lo[j], cur.x_hi[j]);
                let (sl, sh) = (v - lo, hi - v);
                if !(sl > 0.0 && sh > 0.0) {
                    return f64::INFINITY;
                }
                let (bar, hess) = barrier_terms(sl, sh, kappa);
                cur.bar_x[j] = bar;
                cur.hess_x[j] = hess;
                cur.rd_x[j] += bar;
            }
        }
        cur.rd_x += &cur.nu;
        if let Some(nx) = next.first() {
            gemv(&mut cur.rd_x, -1.0, &c.at, &nx.nu, 1.0);
        }

        // r_{p,t}
        cur.rp.copy_from(&cur.x);
        gemv(&mut cur.rp, -1.0, &p.a, x_prev, 1.0);
        gemv(&mut cur.rp, -1.0, &p.b, &cur.u, 1.0);

        sum += cur.rd_u.norm_squared() + cur.rd_x.norm_squared() + cur.rp.norm_squared();
    }
    libm::sqrt(sum)
}

/// Diagonal of `Φ_{x_{t+1}}⁻¹` when it is the constant diagonal `(2Q)⁻¹`/`(2Q_f)⁻¹`.
#[inline(always)]
fn diag_inv<'a, N: Dim, M: Dim>(
    st: &Stage<N, M>,
    c: &'a Consts<N, M>,
    last: bool,
) -> Option<&'a OVector<f64, N>>
where
    DefaultAllocator: Alloc<N, M>,
{
    match (st.x_bounded, last) {
        (false, false) if c.q_diag => Some(&c.q2_inv_d),
        (false, true) if c.qf_diag => Some(&c.qf2_inv_d),
        _ => None,
    }
}

/// Newton direction of (2.4) from the KKT system
/// `[Φ Cᵀ; C 0] [Δz; Δν] = −[r_d; r_p]`, `Φ = 2H + κPᵀdiag(d)²P`, solved by its
/// structure (Wang & Boyd §III-B), at the point whose residual and barrier Hessians
/// ([`residual`], [`move_along`]) the stages hold:
///
/// 1. `Φ` is block diagonal (`Φ_{u_t} = 2R + κ diag(∇²φ)`, `Φ_{x_t} = 2Q + κ diag(∇²φ)`);
///    invert each block (diagonal fast path; constant blocks precomputed).
/// 2. `Y = CΦ⁻¹Cᵀ` is block tridiagonal with
///    `Y_tt = BΦ_{u_t}⁻¹Bᵀ + Φ_{x_{t+1}}⁻¹ + AΦ_{x_t}⁻¹Aᵀ` and `Y_{t,t−1} = −AΦ_{x_t}⁻¹`;
///    factor `Y = LLᵀ` blockwise: `L_{t,t−1} = Y_{t,t−1}L_{t−1,t−1}⁻ᵀ`,
///    `L_tt L_ttᵀ = Y_tt − L_{t,t−1}L_{t,t−1}ᵀ`.
/// 3. Solve `YΔν = r_p − CΦ⁻¹r_d` by forward/backward substitution.
/// 4. `Δz = −Φ⁻¹(r_d + CᵀΔν)`.
///
/// Cost `O(T(n+m)³)`. Returns `false` on a failed factorisation or non-finite step.
fn newton_direction<N: Dim, M: Dim, H: Horizon>(
    stages: &mut [Stage<N, M>],
    c: &Consts<N, M>,
    p: &Problem<N, M, H>,
    sc: &mut Scratch<N, M>,
) -> bool
where
    DefaultAllocator: Alloc<N, M>,
{
    if p.b.ncols() == 1 {
        return newton_direction_scalar(stages, c, p, sc);
    }
    let horizon = stages.len();
    // Forward pass: Φ⁻¹ blocks, Y blocks, block Cholesky, forward substitution.
    for t in 0..horizon {
        let (head, tail) = stages.split_at_mut(t);
        let prev = head.last();
        let cur = &mut tail[0];
        let last = t + 1 == horizon;

        // Φ_{u_t}⁻¹
        let m = cur.u.nrows();
        if c.r_diag {
            cur.phi_u_inv.fill(0.0);
            for j in 0..m {
                cur.phi_u_inv[(j, j)] = 1.0 / (c.r2[(j, j)] + cur.hess_u[j]);
            }
        } else {
            sc.mmm.copy_from(&c.r2);
            for j in 0..m {
                sc.mmm[(j, j)] += cur.hess_u[j];
            }
            if !inverse_spd(&sc.mmm, &mut sc.mmm2, &mut cur.phi_u_inv) {
                return false;
            }
        }

        // Φ_{x_{t+1}}⁻¹ (only recomputed when x_{t+1} carries a barrier)
        if cur.x_bounded {
            let (w, diag) = if last {
                (&c.qf2, c.qf_diag)
            } else {
                (&c.q2, c.q_diag)
            };
            let n = cur.x.nrows();
            if diag {
                cur.phi_x_inv.fill(0.0);
                for j in 0..n {
                    cur.phi_x_inv[(j, j)] = 1.0 / (w[(j, j)] + cur.hess_x[j]);
                }
            } else {
                sc.mnn.copy_from(w);
                for j in 0..n {
                    sc.mnn[(j, j)] += cur.hess_x[j];
                }
                if !inverse_spd(&sc.mnn, &mut sc.mnn2, &mut cur.phi_x_inv) {
                    return false;
                }
            }
        }
        let phi_x_inv = if cur.x_bounded {
            &cur.phi_x_inv
        } else if last {
            &c.qf2_inv
        } else {
            &c.q2_inv
        };

        // Y_tt = B Φ_u⁻¹ Bᵀ + Φ_{x_{t+1}}⁻¹ (+ A Φ_{x_t}⁻¹ Aᵀ below); the barrier-free
        // part is a precomputed constant when neither x_t nor x_{t+1} is bounded.
        let const_y = !cur.x_bounded && prev.is_some_and(|pv| !pv.x_bounded);
        // (lower triangles only: `cholesky_inv` never reads the strict upper one)
        if const_y {
            copy_lower(&mut cur.l_diag, if last { &c.y_last } else { &c.y_mid });
        } else {
            copy_lower(&mut cur.l_diag, phi_x_inv);
        }
        if c.r_diag {
            // B diag(φ) Bᵀ = Σ_k φ_k b_k b_kᵀ; Φ_u⁻¹ r_{d,u} elementwise.
            for k in 0..m {
                let phi = cur.phi_u_inv[(k, k)];
                syr_lower_col(&mut cur.l_diag, phi, &p.b, k);
                sc.vm[k] = phi * cur.rd_u[k];
            }
        } else {
            sc.mnm.gemm(1.0, &p.b, &cur.phi_u_inv, 0.0);
            for k in 0..m {
                cur.l_diag.ger(1.0, &sc.mnm.column(k), &p.b.column(k), 1.0);
            }
            gemv(&mut sc.vm, 1.0, &cur.phi_u_inv, &cur.rd_u, 0.0);
        }

        // w_x = Φ_{x_{t+1}}⁻¹ r_{d,x_{t+1}}, Φ_u⁻¹ r_{d,u}: β_t = r_{p,t} − (CΦ⁻¹r_d)_t
        match diag_inv(cur, c, last) {
            Some(d) => cur.w_x.zip_zip_apply(d, &cur.rd_x, |w, d, r| *w = d * r),
            None => gemv(&mut cur.w_x, 1.0, phi_x_inv, &cur.rd_x, 0.0),
        }
        cur.dnu.copy_from(&cur.rp);
        cur.dnu -= &cur.w_x;
        gemv(&mut cur.dnu, 1.0, &p.b, &sc.vm, 1.0);

        if let Some(prev) = prev {
            // Blocks coupling to x_t (owned by the previous stage).
            // L_{t,t−1} = Y_{t,t−1} L_{t−1,t−1}⁻ᵀ ; Y_tt − L_{t,t−1} L_{t,t−1}ᵀ
            if prev.x_bounded {
                cur.l_off.gemm(-1.0, &p.a, &prev.phi_x_inv, 0.0);
                cur.l_diag.gemm(-1.0, &cur.l_off, &c.at, 1.0);
                right_solve_lower_tr_inv(&prev.l_diag, &prev.l_dinv, &mut cur.l_off);
            } else {
                if !const_y {
                    cur.l_diag += &c.a_q2inv_at;
                }
                right_solve_lower_tr_inv_from(
                    &c.neg_a_q2inv,
                    &prev.l_diag,
                    &prev.l_dinv,
                    &mut cur.l_off,
                );
            }
            gemv(&mut cur.dnu, 1.0, &p.a, &prev.w_x, 1.0);
            sub_xxt_lower(&mut cur.l_diag, &cur.l_off);
            // forward substitution: y_t = L_tt⁻¹(β_t − L_{t,t−1} y_{t−1})
            gemv(&mut cur.dnu, -1.0, &cur.l_off, &prev.dnu, 1.0);
        }
        if !cholesky_inv(&mut cur.l_diag, &mut cur.l_dinv) {
            return false;
        }
        solve_lower_inv(&cur.l_diag, &cur.l_dinv, &mut cur.dnu);
    }

    // Backward pass: Δν_t = L_tt⁻ᵀ(y_t − L_{t+1,t}ᵀ Δν_{t+1}); Δz = −Φ⁻¹(r_d + CᵀΔν).
    let mut finite = 0.0;
    for t in (0..horizon).rev() {
        let (head, tail) = stages.split_at_mut(t + 1);
        let cur = &mut head[t];
        let next = tail.first();
        let last = next.is_none();
        if let Some(nx) = next {
            gemv_tr(&mut cur.dnu, -1.0, &nx.l_off, &nx.dnu, 1.0);
        }
        solve_lower_tr_inv(&cur.l_diag, &cur.l_dinv, &mut cur.dnu);

        // Δu_t = −Φ_u⁻¹(r_{d,u} − BᵀΔν_t)
        sc.vm.copy_from(&cur.rd_u);
        gemv(&mut sc.vm, -1.0, &c.bt, &cur.dnu, 1.0);
        if c.r_diag {
            for k in 0..sc.vm.nrows() {
                cur.du[k] = -cur.phi_u_inv[(k, k)] * sc.vm[k];
            }
        } else {
            gemv(&mut cur.du, -1.0, &cur.phi_u_inv, &sc.vm, 0.0);
        }

        // Δx_{t+1} = −Φ_x⁻¹(r_{d,x} + Δν_t − AᵀΔν_{t+1})
        sc.vn.copy_from(&cur.rd_x);
        sc.vn += &cur.dnu;
        if let Some(nx) = next {
            gemv(&mut sc.vn, -1.0, &c.at, &nx.dnu, 1.0);
        }
        let phi_x_inv = if cur.x_bounded {
            &cur.phi_x_inv
        } else if last {
            &c.qf2_inv
        } else {
            &c.q2_inv
        };
        match diag_inv(cur, c, last) {
            Some(d) => cur.dx.zip_zip_apply(d, &sc.vn, |x, d, v| *x = -d * v),
            None => gemv(&mut cur.dx, -1.0, phi_x_inv, &sc.vn, 0.0),
        }
        finite += cur.du.sum() + cur.dx.sum() + cur.dnu.sum();
    }
    finite.is_finite()
}

/// `gd_x = WΔx_{t+1} + Δν_t − AᵀΔν_{t+1}` of one stage (`W` = 2Q or 2Q_f).
#[inline(always)]
fn gd_x_stage<N: Dim, M: Dim>(
    st: &mut Stage<N, M>,
    w: &[f64],
    diag: bool,
    dnu_next: Option<&OVector<f64, N>>,
    at: &[f64],
    n: usize,
) where
    DefaultAllocator: Alloc<N, M>,
{
    let dx = &st.dx.as_slice()[..n];
    let dnu = &st.dnu.as_slice()[..n];
    let gd = &mut st.gd_x.as_mut_slice()[..n];
    if diag {
        for j in 0..n {
            gd[j] = w[j + j * n] * dx[j] + dnu[j];
        }
    } else {
        gd.fill(0.0);
        for j in 0..n {
            let xj = dx[j];
            for i in 0..n {
                gd[i] += w[i + j * n] * xj;
            }
        }
        for j in 0..n {
            gd[j] += dnu[j];
        }
    }
    if let Some(nx) = dnu_next {
        // gd −= Aᵀ nx, as axpys over the columns of the stored Aᵀ (contiguous, no
        // horizontal reductions).
        let nx = &nx.as_slice()[..n];
        for r in 0..n {
            let col = &at[r * n..(r + 1) * n];
            let v = nx[r];
            for j in 0..n {
                gd[j] -= col[j] * v;
            }
        }
    }
}

/// Newton direction for a scalar input (`m = 1`) by the Riccati recursion of the same
/// KKT system (identical direction to [`newton_direction`] up to roundoff).
///
/// Backward: with `V_{t+1}(y) = ½yᵀP_{t+1}y + p_{t+1}ᵀy` the cost-to-go of `Δx_{t+1}`
/// (`P_T = Φ_{x_T}`, `p_T = r_{d,x_T}`), `Δx_{t+1} = AΔx_t + bΔu_t − r_{p,t}` gives
/// `s_t = Φ_{u_t} + bᵀP b`, `Δu_t = K_tΔx_t + k_t` with `K_t = −(P b)ᵀA/s_t`,
/// `k_t = −(bᵀh + r_{d,u_t})/s_t`, `h = p − P r_{p,t}`, and
/// `P_t = Φ_{x_t} + AᵀPA − (AᵀPb)(AᵀPb)ᵀ/s_t`, `p_t = r_{d,x_t} + Aᵀ(h + Pb k_t)`.
/// Forward: `Δx_0 = 0`, `Δν_t = −(P_{t+1}Δx_{t+1} + p_{t+1})`.
///
/// One scalar division per stage (no `n×n` Cholesky, no square roots, no Φ_x
/// inversion), `O(T n³)` with small constants. Per stage it stores `P_{t+1}` in
/// `l_diag`, `p_{t+1}` in `w_x`, `K_t` in `l_dinv` and `k_t` in `du`.
fn newton_direction_scalar<N: Dim, M: Dim, H: Horizon>(
    stages: &mut [Stage<N, M>],
    c: &Consts<N, M>,
    p: &Problem<N, M, H>,
    sc: &mut Scratch<N, M>,
) -> bool
where
    DefaultAllocator: Alloc<N, M>,
{
    let horizon = stages.len();
    let n = p.a.nrows();
    let a = &p.a.as_slice()[..n * n];
    // Aᵀ (loop invariant, stored once in `Consts`): every Aᵀ·v below is a sum of
    // contiguous column axpys instead of strided dot products.
    let at = &c.at.as_slice()[..n * n];
    let b = &p.b.as_slice()[..n];
    let r2 = c.r2.as_slice()[0];
    let q2 = &c.q2.as_slice()[..n * n];
    let qf2 = &c.qf2.as_slice()[..n * n];
    // The recursion's running P_{t+1}, p_{t+1} and its PA, Pb, h, K live in locals for
    // n ≤ LOCAL_STATES (registers, for `Const` sizes): each stage reads what the stage
    // after wrote, and through memory those loads waited for the stores to retire (stores
    // of single entries cannot be forwarded to the wider loads that read them, a stall on
    // the critical path). Larger n use the scratch; the arithmetic is the same.
    let mut local_p = [0.0f64; LOCAL_STATES * LOCAL_STATES];
    let mut local_pa = [0.0f64; LOCAL_STATES * LOCAL_STATES];
    let mut local_v = [[0.0f64; LOCAL_STATES]; 4];
    let [local_pv, local_pb, local_hv, local_k] = &mut local_v;
    let (pmat, pa, pvec, pb, hv, kv) = if n <= LOCAL_STATES {
        (
            &mut local_p[..n * n],
            &mut local_pa[..n * n],
            &mut local_pv[..n],
            &mut local_pb[..n],
            &mut local_hv[..n],
            &mut local_k[..n],
        )
    } else {
        (
            &mut sc.mnn.as_mut_slice()[..n * n],
            &mut sc.mnn2.as_mut_slice()[..n * n],
            &mut sc.vn.as_mut_slice()[..n],
            &mut sc.vn2.as_mut_slice()[..n],
            &mut sc.vn3.as_mut_slice()[..n],
            // N × M is an n-vector for m = 1
            &mut sc.mnm.as_mut_slice()[..n],
        )
    };
    pmat.copy_from_slice(qf2);
    pvec.copy_from_slice(&stages[horizon - 1].rd_x.as_slice()[..n]);
    for t in (0..horizon).rev() {
        let (head, tail) = stages.split_at_mut(t);
        let cur = &mut tail[0];
        // P = Φ_{x_{t+1}} (+ P⁻), p = r_{d,x_{t+1}} (+ p⁻): the stage after left `2Q + P⁻`
        // and `r_{d,x} + p⁻` in `pmat`, `pvec` (Q_f and r_{d,x_T} at the last stage).
        if cur.x_bounded {
            for j in 0..n {
                pmat[j + j * n] += cur.hess_x[j];
            }
        }
        // kept for the forward pass
        cur.l_diag.as_mut_slice()[..n * n].copy_from_slice(pmat);
        cur.w_x.as_mut_slice()[..n].copy_from_slice(pvec);
        // Φ_{u_t}, s_t = Φ_u + bᵀPb, h = p − P r_p
        let phi_u = r2 + cur.hess_u[0];
        let rp = &cur.rp.as_slice()[..n];
        hv.copy_from_slice(pvec);
        pb.fill(0.0);
        for j in 0..n {
            let (bj, rj) = (b[j], rp[j]);
            for i in 0..n {
                pb[i] += pmat[i + j * n] * bj;
                hv[i] -= pmat[i + j * n] * rj;
            }
        }
        let mut s = phi_u;
        let mut bh = cur.rd_u[0];
        for i in 0..n {
            s += b[i] * pb[i];
            bh += b[i] * hv[i];
        }
        if !(s > 0.0) || !s.is_finite() {
            return false;
        }
        let inv_s = 1.0 / s;
        let k = -bh * inv_s;
        cur.du[0] = k;
        cur.phi_u_inv.as_mut_slice()[0] = inv_s;
        if t == 0 {
            break;
        }
        // g = AᵀPb, K = −g/s; p⁻ = Aᵀ(h + Pb k) = Aᵀh + g k; P⁻ = AᵀPA + K gᵀ
        // (= AᵀPA − g gᵀ/s), on top of 2Q and r_{d,x} of stage t − 1. Everything but the
        // last `g k` and `K gᵀ` terms is summed first: it does not wait for the division,
        // and each stage's critical path (P → s → 1/s → P⁻) ends in one multiply-add.
        let g = &mut *kv;
        pvec.copy_from_slice(&head[t - 1].rd_x.as_slice()[..n]);
        g.fill(0.0);
        for r in 0..n {
            let col = &at[r * n..(r + 1) * n];
            let (pr, hr) = (pb[r], hv[r]);
            for i in 0..n {
                g[i] += col[i] * pr;
                pvec[i] += col[i] * hr;
            }
        }
        for i in 0..n {
            pvec[i] += g[i] * k;
        }
        // PA (column j of PA = Σ_r P[:, r] A[r, j]), then P is overwritten by P⁻.
        pa.fill(0.0);
        for j in 0..n {
            for r in 0..n {
                let arj = a[r + j * n];
                for i in 0..n {
                    pa[i + j * n] += pmat[i + r * n] * arj;
                }
            }
        }
        let gain = &mut cur.l_dinv.as_mut_slice()[..n];
        for i in 0..n {
            gain[i] = -g[i] * inv_s;
        }
        // whole columns (column j of AᵀPA is Σ_r Aᵀ[:, r] PA[r, j]); the two triangles
        // agree to roundoff
        for j in 0..n {
            let col = &mut pmat[j * n..(j + 1) * n];
            col.copy_from_slice(&q2[j * n..(j + 1) * n]);
            for r in 0..n {
                let prj = pa[r + j * n];
                for i in 0..n {
                    col[i] += at[i + r * n] * prj;
                }
            }
            let gj = g[j];
            for i in 0..n {
                col[i] += gj * gain[i];
            }
        }
    }
    // Forward: Δu_t = K_tΔx_t + k_t, Δx_{t+1} = AΔx_t + bΔu_t − r_p, Δν_t = −(PΔx + p);
    // fused with the direction residual (see [`direction_residual`]): `gd_u`, `gp` of
    // stage t and `gd_x` of stage t − 1 (which needs Δν_t).
    let mut finite = 0.0;
    // fused step-length scan (see [`step_scan`]; whether the full step fits, without
    // dividing); plain compares: all values finite here unless `finite` reports otherwise.
    let mut full_step = true;
    let (mut d_max, mut v_max) = (0.0f64, 0.0f64);
    let ax = &mut sc.vn.as_mut_slice()[..n];
    for t in 0..horizon {
        let (head, tail) = stages.split_at_mut(t);
        let cur = &mut tail[0];
        let prev = head.last_mut();
        let mut du = cur.du[0];
        ax.fill(0.0);
        if let Some(pv) = prev.as_deref() {
            let kv = &cur.l_dinv.as_slice()[..n];
            let dxp = &pv.dx.as_slice()[..n];
            for i in 0..n {
                du += kv[i] * dxp[i];
            }
            for j in 0..n {
                let xj = dxp[j];
                for i in 0..n {
                    ax[i] += a[i + j * n] * xj;
                }
            }
        }
        cur.du[0] = du;
        let rp = &cur.rp.as_slice()[..n];
        let dx = &mut cur.dx.as_mut_slice()[..n];
        let gp = &mut cur.gp.as_mut_slice()[..n];
        for i in 0..n {
            // (Δu_t last: the forward recursion waits only for b·Δu_t)
            let bu = b[i] * du;
            let v = (ax[i] - rp[i]) + bu;
            dx[i] = v;
            gp[i] = v - ax[i] - bu;
        }
        let pmat = &cur.l_diag.as_slice()[..n * n];
        let pvec = &cur.w_x.as_slice()[..n];
        let dnu = &mut cur.dnu.as_mut_slice()[..n];
        for i in 0..n {
            dnu[i] = -pvec[i];
        }
        for j in 0..n {
            let xj = dx[j];
            for i in 0..n {
                dnu[i] -= pmat[i + j * n] * xj;
            }
        }
        let mut btn = 0.0;
        for i in 0..n {
            btn += b[i] * dnu[i];
        }
        cur.gd_u[0] = r2 * du - btn;
        finite += du;
        for i in 0..n {
            finite += dx[i] + dnu[i];
        }
        let u = cur.u[0];
        full_step &= fits(u, du, cur.u_lo[0], cur.u_hi[0]);
        d_max = fmax(d_max, du.abs());
        v_max = fmax(v_max, u.abs());
        let (xs, nus) = (&cur.x.as_slice()[..n], &cur.nu.as_slice()[..n]);
        if cur.x_bounded {
            let (lo, hi) = (&cur.x_lo.as_slice()[..n], &cur.x_hi.as_slice()[..n]);
            for i in 0..n {
                full_step &= fits(xs[i], dx[i], lo[i], hi[i]);
            }
        }
        for i in 0..n {
            d_max = fmax(d_max, fmax(dx[i].abs(), dnu[i].abs()));
            v_max = fmax(v_max, fmax(xs[i].abs(), nus[i].abs()));
        }
        if let Some(pv) = prev {
            // gd_x,t−1 = 2QΔx_t + Δν_{t−1} − AᵀΔν_t
            gd_x_stage(pv, q2, c.q_diag, Some(&cur.dnu), at, n);
        }
        if t + 1 == horizon {
            gd_x_stage(cur, qf2, c.qf_diag, None, at, n);
        }
    }
    sc.full_step = full_step;
    sc.d_max = d_max;
    sc.v_max = v_max;
    finite.is_finite()
}

/// `max(a, b)` by one compare (no NaN handling; `maxsd`).
#[inline(always)]
fn fmax(a: f64, b: f64) -> f64 {
    if a > b { a } else { b }
}

/// Whether `v + FULL_STEP_PROBE·d` lies strictly inside `(lo, hi)`, i.e. [`max_step`] is
/// above `FULL_STEP_PROBE` (by compares, no division).
#[inline(always)]
fn fits(v: f64, d: f64, lo: f64, hi: f64) -> bool {
    let probe = v + FULL_STEP_PROBE * d;
    (probe > lo) & (probe < hi)
}

/// Largest `s` keeping every variable strictly inside its box along the direction (part of
/// [`step_scan`]; alone for a scalar-input direction whose full step does not fit).
fn max_feasible_step<N: Dim, M: Dim>(stages: &[Stage<N, M>]) -> f64
where
    DefaultAllocator: Alloc<N, M>,
{
    let mut s_max = f64::INFINITY;
    for st in stages {
        for j in 0..st.u.nrows() {
            s_max = s_max.min(max_step(st.u[j], st.du[j], st.u_lo[j], st.u_hi[j]));
        }
        if st.x_bounded {
            for j in 0..st.x.nrows() {
                s_max = s_max.min(max_step(st.x[j], st.dx[j], st.x_lo[j], st.x_hi[j]));
            }
        }
    }
    s_max
}

/// Change of the affine part of the residual along the Newton direction, per stage:
/// `gd_u = 2RΔu_t − BᵀΔν_t`, `gd_x = 2QΔx_{t+1} + Δν_t − AᵀΔν_{t+1}` (Q_f, no `Δν_T`
/// at the last stage), `gp = Δx_{t+1} − AΔx_t − BΔu_t` (`Δx_0 = 0`). With them,
/// `r(z + sΔz, ν + sΔν) = r + s·(gd, gp) + κPᵀ(d(z + sΔz) − d(z))` exactly (the
/// residual is affine except for the barrier gradient), so a line-search trial costs
/// `O(T(n + m))` without matrix products. Once per direction, `O(T(n + m)²)`.
fn direction_residual<N: Dim, M: Dim, H: Horizon>(
    stages: &mut [Stage<N, M>],
    c: &Consts<N, M>,
    p: &Problem<N, M, H>,
) where
    DefaultAllocator: Alloc<N, M>,
{
    let horizon = stages.len();
    for t in 0..horizon {
        let (head, tail) = stages.split_at_mut(t);
        let Some((cur, next)) = tail.split_first_mut() else {
            break;
        };
        let last = t + 1 == horizon;
        if c.r_diag {
            for j in 0..cur.du.nrows() {
                cur.gd_u[j] = c.r2[(j, j)] * cur.du[j];
            }
        } else {
            gemv(&mut cur.gd_u, 1.0, &c.r2, &cur.du, 0.0);
        }
        gemv(&mut cur.gd_u, -1.0, &c.bt, &cur.dnu, 1.0);

        let (w, diag) = if last {
            (&c.qf2, c.qf_diag)
        } else {
            (&c.q2, c.q_diag)
        };
        if diag {
            for j in 0..cur.dx.nrows() {
                cur.gd_x[j] = w[(j, j)] * cur.dx[j] + cur.dnu[j];
            }
        } else {
            gemv(&mut cur.gd_x, 1.0, w, &cur.dx, 0.0);
            cur.gd_x += &cur.dnu;
        }
        if let Some(nx) = next.first() {
            gemv(&mut cur.gd_x, -1.0, &c.at, &nx.dnu, 1.0);
        }

        cur.gp.copy_from(&cur.dx);
        if let Some(prev) = head.last() {
            gemv(&mut cur.gp, -1.0, &p.a, &prev.dx, 1.0);
        }
        gemv(&mut cur.gp, -1.0, &p.b, &cur.du, 1.0);
    }
}

/// Barrier gradient and Hessian diagonal ([`barrier_terms`]) at `v`, or `None` outside the
/// open box.
#[inline(always)]
fn barrier_at(v: f64, lo: f64, hi: f64, kappa: f64) -> Option<(f64, f64)> {
    let (sl, sh) = (v - lo, hi - v);
    if sl > 0.0 && sh > 0.0 {
        Some(barrier_terms(sl, sh, kappa))
    } else {
        None
    }
}

/// One box-constrained block of [`move_along`]: `v += ds·Δv`, its barrier gradient, barrier
/// Hessian and residual updated, `‖r‖²` accumulated into `sum`; `false` if some slack is not
/// strictly positive (that barrier gradient and Hessian are then left unchanged).
#[inline(always)]
fn move_box(
    values: &mut [f64],
    direction: &[f64],
    barrier: &mut [f64],
    hessian: &mut [f64],
    lo: &[f64],
    hi: &[f64],
    residual: &mut [f64],
    residual_direction: &[f64],
    kappa: f64,
    ds: f64,
    sum: &mut f64,
) -> bool {
    let mut feasible = true;
    for j in 0..values.len() {
        let v = values[j] + ds * direction[j];
        let old = barrier[j];
        let (bar, hess) = match barrier_at(v, lo[j], hi[j], kappa) {
            Some(terms) => terms,
            None => {
                feasible = false;
                (old, hessian[j])
            }
        };
        let r = residual[j] + ds * residual_direction[j] + (bar - old);
        residual[j] = r;
        barrier[j] = bar;
        hessian[j] = hess;
        values[j] = v;
        *sum += r * r;
    }
    feasible
}

/// Move the current point by `ds` along the Newton direction, updating the variables,
/// residual blocks and barrier terms (gradients and the Hessians the next direction reads)
/// in place (`r(z + sΔz) = r + s·(gd, gp) + change of κPᵀd`, see [`direction_residual`]);
/// returns the new `‖r‖₂` (`+∞` if some slack is not strictly positive, whose barrier terms
/// are then left unchanged). One pass serves as line-search trial and accept; a rejected
/// trial is undone by moving back. `O(T(n + m))`.
fn move_along<N: Dim, M: Dim>(stages: &mut [Stage<N, M>], kappa: f64, ds: f64) -> f64
where
    DefaultAllocator: Alloc<N, M>,
{
    // One accumulator per block: a single one made every stage wait for the previous
    // stage's additions (a loop-carried chain of adds).
    let (mut sum_u, mut sum_x, mut sum_p) = (0.0, 0.0, 0.0);
    let mut feasible = true;
    for st in stages {
        let (u, du, bar_u) = (
            st.u.as_mut_slice(),
            st.du.as_slice(),
            st.bar_u.as_mut_slice(),
        );
        let (lo, hi) = (st.u_lo.as_slice(), st.u_hi.as_slice());
        feasible &= move_box(
            u,
            du,
            bar_u,
            st.hess_u.as_mut_slice(),
            lo,
            hi,
            st.rd_u.as_mut_slice(),
            st.gd_u.as_slice(),
            kappa,
            ds,
            &mut sum_u,
        );
        if st.x_bounded {
            let (x, dx, bar_x) = (
                st.x.as_mut_slice(),
                st.dx.as_slice(),
                st.bar_x.as_mut_slice(),
            );
            let (lo, hi) = (st.x_lo.as_slice(), st.x_hi.as_slice());
            feasible &= move_box(
                x,
                dx,
                bar_x,
                st.hess_x.as_mut_slice(),
                lo,
                hi,
                st.rd_x.as_mut_slice(),
                st.gd_x.as_slice(),
                kappa,
                ds,
                &mut sum_x,
            );
        } else {
            for j in 0..st.x.nrows() {
                let r = st.rd_x[j] + ds * st.gd_x[j];
                st.rd_x[j] = r;
                st.x[j] += ds * st.dx[j];
                sum_x += r * r;
            }
        }
        for j in 0..st.rp.nrows() {
            let r = st.rp[j] + ds * st.gp[j];
            st.rp[j] = r;
            st.nu[j] += ds * st.dnu[j];
            sum_p += r * r;
        }
    }
    if feasible {
        libm::sqrt(sum_u + sum_x + sum_p)
    } else {
        f64::INFINITY
    }
}

/// Sums over the barrier-free residual blocks (`r_{d,x}` of stages without state bounds,
/// every `r_p`) that give their part of `‖r(z + sΔz, ν + sΔν)‖²` in closed form: with
/// `e = r + g` (`g` the change along the direction, so `e ≈ 0` for an exact Newton
/// step), `r + s·g = (1 − s)r + s·e` and the part is `(1 − s)²Σr² + 2s(1 − s)Σr·e + s²Σe²`
/// (no cancellation for `0 ≤ s ≤ 1`). `O(T n)` once per direction.
fn affine_sums<N: Dim, M: Dim>(stages: &[Stage<N, M>]) -> (f64, f64, f64)
where
    DefaultAllocator: Alloc<N, M>,
{
    let (mut rr, mut re, mut ee) = (0.0, 0.0, 0.0);
    let mut acc = |r: &[f64], g: &[f64]| {
        for (r, g) in r.iter().zip(g) {
            let e = r + g;
            rr += r * r;
            re += r * e;
            ee += e * e;
        }
    };
    for st in stages {
        if !st.x_bounded {
            acc(st.rd_x.as_slice(), st.gd_x.as_slice());
        }
        acc(st.rp.as_slice(), st.gp.as_slice());
    }
    (rr, re, ee)
}

/// `‖r(z + sΔz, ν + sΔν)‖₂` without moving (`+∞` if some slack is not strictly
/// positive): the barrier blocks explicitly, the others from [`affine_sums`]. `O(T m)`
/// for problems without state bounds.
fn trial_norm<N: Dim, M: Dim>(
    stages: &[Stage<N, M>],
    kappa: f64,
    s: f64,
    (rr, re, ee): (f64, f64, f64),
) -> f64
where
    DefaultAllocator: Alloc<N, M>,
{
    let c = 1.0 - s;
    let mut sum = c * c * rr + 2.0 * s * c * re + s * s * ee;
    let mut feasible = true;
    let mut block =
        |v: &[f64], d: &[f64], bar: &[f64], lo: &[f64], hi: &[f64], r: &[f64], g: &[f64]| {
            for j in 0..v.len() {
                let vn = v[j] + s * d[j];
                let (sl, sh) = (vn - lo[j], hi[j] - vn);
                feasible &= sl > 0.0 && sh > 0.0;
                let (b, _) = barrier_terms(sl, sh, kappa);
                let rn = r[j] + s * g[j] + (b - bar[j]);
                sum += rn * rn;
            }
        };
    for st in stages {
        block(
            st.u.as_slice(),
            st.du.as_slice(),
            st.bar_u.as_slice(),
            st.u_lo.as_slice(),
            st.u_hi.as_slice(),
            st.rd_u.as_slice(),
            st.gd_u.as_slice(),
        );
        if st.x_bounded {
            block(
                st.x.as_slice(),
                st.dx.as_slice(),
                st.bar_x.as_slice(),
                st.x_lo.as_slice(),
                st.x_hi.as_slice(),
                st.rd_x.as_slice(),
                st.gd_x.as_slice(),
            );
        }
    }
    if feasible && sum.is_finite() {
        libm::sqrt(sum)
    } else {
        f64::INFINITY
    }
}

/// Largest feasible step to the boxes and the magnitudes of the direction and the
/// current point, `(s_max, max |Δ|, max |(z, ν)|)` (generic path; the scalar-input
/// direction fuses this into its forward pass).
fn step_scan<N: Dim, M: Dim>(stages: &[Stage<N, M>]) -> (f64, f64, f64)
where
    DefaultAllocator: Alloc<N, M>,
{
    let (mut d_max, mut v_max) = (0.0f64, 0.0f64);
    for st in stages {
        for j in 0..st.u.nrows() {
            d_max = d_max.max(st.du[j].abs());
            v_max = v_max.max(st.u[j].abs());
        }
        for j in 0..st.x.nrows() {
            d_max = d_max.max(st.dx[j].abs()).max(st.dnu[j].abs());
            v_max = v_max.max(st.x[j].abs()).max(st.nu[j].abs());
        }
    }
    (max_feasible_step(stages), d_max, v_max)
}

/// Result of one run of Newton iterations.
struct Outcome {
    res: f64,
    stalled: bool,
    /// Stopped at the roundoff floor of the residual (reported as converged).
    at_floor: bool,
    fallback: bool,
}

/// At most `max_steps` Newton steps on (2.4) with barrier weight `kappa` from the
/// current point; `steps` counts the steps taken.
fn newton_loop<N: Dim, M: Dim, H: Horizon>(
    stages: &mut [Stage<N, M>],
    c: &Consts<N, M>,
    p: &Problem<N, M, H>,
    x0: &OVector<f64, N>,
    refs: &[StageRef<N, M>],
    s: &Settings,
    sc: &mut Scratch<N, M>,
    kappa: f64,
    max_steps: usize,
    exact: bool,
    total_steps: &mut usize,
) -> Outcome
where
    DefaultAllocator: Alloc<N, M>,
{
    let mut taken = 0;
    // Residual at the current point; from here on the residual blocks are kept current by
    // `move_along`.
    let mut res = residual(stages, c, p, x0, refs, kappa, sc);
    let mut stalled = false;
    let mut at_floor = false;
    let mut fallback = !res.is_finite();
    let floor = s.residual_floor * c.scale;
    while !fallback && taken < max_steps && (exact || res > s.tolerance * c.scale) {
        if !exact && res <= floor {
            at_floor = true;
            break;
        }
        if !newton_direction(stages, c, p, sc) {
            fallback = true;
            break;
        }
        taken += 1;
        *total_steps += 1;
        // Strict feasibility: the largest step keeping `1 − BOUNDARY_FRACTION` of every slack,
        // in closed form (no trials); the scalar-input direction has already said whether the
        // full step does, and found `max |Δ|`, `max |(z, ν)|` in its forward pass.
        let boundary_step = |s_max: f64| (BOUNDARY_FRACTION * s_max).min(1.0);
        let (mut step, d_max, v_max) = if p.b.ncols() != 1 {
            let (s_max, d_max, v_max) = step_scan(stages);
            (boundary_step(s_max), d_max, v_max)
        } else if sc.full_step {
            (1.0, sc.d_max, sc.v_max)
        } else {
            (boundary_step(max_feasible_step(stages)), sc.d_max, sc.v_max)
        };
        if !(step > 0.0) {
            stalled = true;
            break;
        }
        if p.b.ncols() != 1 {
            // (the scalar-input direction computes these blocks in its forward pass)
            direction_residual(stages, c, p);
        }
        // Residual decrease: ‖r(z + sΔz, ν + sΔν)‖ ≤ (1 − αs)‖r(z, ν)‖. The first trial
        // moves (usually accepted); if it is rejected, the point moves back and the
        // further trials only evaluate the norm (the barrier-free blocks in closed form,
        // see `affine_sums`), and the accepted step is applied once: the worst case is
        // two moves plus `max_line_search` cheap evaluations.
        let r_first = move_along(stages, kappa, step);
        let mut accepted = r_first <= (1.0 - s.alpha * step) * res;
        if accepted {
            res = r_first;
        } else if d_max <= NEGLIGIBLE_STEP * (1.0 + v_max) {
            // A negligible Newton step that does not decrease ‖r‖: roundoff floor.
            at_floor = true;
            if exact {
                // (fixed work: the negligible step is taken, the loop goes on)
                res = r_first;
                accepted = true;
            } else {
                move_along(stages, kappa, -step);
            }
        } else {
            move_along(stages, kappa, -step);
            let sums = affine_sums(stages);
            for _ in 0..s.max_line_search {
                step *= s.beta;
                if trial_norm(stages, kappa, step, sums) <= (1.0 - s.alpha * step) * res {
                    accepted = true;
                    break;
                }
            }
            if accepted {
                res = move_along(stages, kappa, step);
            }
        }
        if !accepted {
            stalled = true;
        }
        if !exact && (at_floor || stalled) {
            break;
        }
    }

    Outcome {
        res,
        stalled,
        at_floor,
        fallback,
    }
}

/// A solver of the MPC problem with [`Fmpc`]'s interface: [`Fmpc`] itself, or
/// [`crate::Reduced`], which solves the same problem on fewer states. Lets the cascade and
/// pyquad hold either.
pub trait Solver<N: Dim, M: Dim, H: Horizon>
where
    DefaultAllocator: Alloc<N, M>,
{
    /// Solve from `x0` with per-stage `bounds` and `reference` (see [`Fmpc::solve`]).
    fn solve(
        &mut self,
        x0: &OVector<f64, N>,
        bounds: &Bounds<N, M, H>,
        reference: &Reference<N, M, H>,
    ) -> Result<&Solution<N, M, H>, Error>;
    /// The last solution.
    fn solution(&self) -> &Solution<N, M, H>;
    /// Forget the warm start.
    fn reset(&mut self);
}

impl<N: Dim, M: Dim, H: Horizon> Solver<N, M, H> for Fmpc<N, M, H>
where
    DefaultAllocator: Alloc<N, M>,
{
    fn solve(
        &mut self,
        x0: &OVector<f64, N>,
        bounds: &Bounds<N, M, H>,
        reference: &Reference<N, M, H>,
    ) -> Result<&Solution<N, M, H>, Error> {
        Fmpc::solve(self, x0, bounds, reference)
    }
    fn solution(&self) -> &Solution<N, M, H> {
        &self.solution
    }
    fn reset(&mut self) {
        Fmpc::reset(self);
    }
}

impl<N: Dim, M: Dim, H: Horizon> Fmpc<N, M, H>
where
    DefaultAllocator: Alloc<N, M>,
{
    /// Create a solver (allocates the workspace once).
    pub fn new(problem: Problem<N, M, H>, settings: Settings) -> Result<Self, Error> {
        settings.validate()?;
        Ok(Self::from_valid(problem, settings))
    }

    pub(crate) fn from_valid(problem: Problem<N, M, H>, settings: Settings) -> Self {
        let (n, m) = problem.dims();
        let workspace = Workspace::new(&problem);
        let solution = Solution::new(n, m, problem.horizon);
        Self {
            problem,
            settings,
            workspace,
            solution,
        }
    }

    /// Forget the warm start.
    pub fn reset(&mut self) {
        self.workspace.reset();
    }

    /// Solve the MPC problem for initial state `x0` with per-stage `bounds` and
    /// `reference`. Returns a typed error for invalid data; otherwise the solution is
    /// always finite with `u0` inside the stage-0 input bounds (see [`Status`]).
    pub fn solve(
        &mut self,
        x0: &OVector<f64, N>,
        bounds: &Bounds<N, M, H>,
        reference: &Reference<N, M, H>,
    ) -> Result<&Solution<N, M, H>, Error> {
        let Self {
            problem: p,
            settings: s,
            workspace: ws,
            solution: sol,
        } = self;
        s.validate()?;
        let horizon = p.horizon.len();
        validate(p.n(), p.m(), horizon, x0, bounds, reference)?;
        let bs = bounds.stages.as_ref();
        let refs = reference.stages.as_ref();
        let Workspace {
            stages,
            consts: c,
            scratch: sc,
            has_warm_start,
        } = ws;
        let stages = stages.as_mut();

        // 1. Effective bounds of this solve.
        let b0 = &bs[0];
        let state_violated = x0
            .iter()
            .zip(b0.x_min.iter().zip(b0.x_max.iter()))
            .any(|(v, (lo, hi))| v < lo || v > hi);
        let degenerate = load_bounds(stages, bs, state_violated);

        // 2. Starting point: shifted warm start or cold start, pulled into the interior.
        let warm = *has_warm_start && s.warm_start != WarmStart::Cold;
        if warm && s.warm_start == WarmStart::Shift {
            for t in 0..horizon - 1 {
                let (a, b) = stages.split_at_mut(t + 1);
                a[t].u.copy_from(&b[0].u);
                a[t].x.copy_from(&b[0].x);
                a[t].nu.copy_from(&b[0].nu);
            }
            // last stage: input repeated, state propagated, dual repeated
            let st = &mut stages[horizon - 1];
            gemv(&mut sc.vn, 1.0, &p.a, &st.x, 0.0);
            gemv(&mut sc.vn, 1.0, &p.b, &st.u, 1.0);
            st.x.copy_from(&sc.vn);
        }
        if !warm {
            // Cold start: the unconstrained optimum (one Newton step without barrier, exact
            // for the equality-constrained QP), pulled into the interior below.
            for st in stages.iter_mut() {
                st.u_lo.fill(f64::NEG_INFINITY);
                st.u_hi.fill(f64::INFINITY);
                st.x_bounded = false;
            }
            // (from the input reference, the states it gives and zero duals)
            for (t, st) in stages.iter_mut().enumerate() {
                st.u.copy_from(&refs[t].u);
                st.nu.fill(0.0);
            }
            rollout(stages, p, x0, sc);
            residual(stages, c, p, x0, refs, s.kappa, sc);
            let ok = newton_direction(stages, c, p, sc);
            for (t, st) in stages.iter_mut().enumerate() {
                if ok {
                    st.u += &st.du;
                    st.nu += &st.dnu;
                } else {
                    st.u.copy_from(&refs[t].u);
                    st.nu.fill(0.0);
                }
            }
            load_bounds(stages, bs, state_violated);
        }
        // A warm-start value already strictly inside the (new) box is kept as is (it may
        // sit close to an active bound, as the barrier solution does); anything else is
        // pulled to `interior_margin` of the box width.
        let keep = |v: f64, lo: f64, hi: f64| {
            warm && v - lo > 1e-12 * (1.0 + lo.abs()) && hi - v > 1e-12 * (1.0 + hi.abs())
        };
        for st in stages.iter_mut() {
            for j in 0..st.u.nrows() {
                if !keep(st.u[j], st.u_lo[j], st.u_hi[j]) {
                    st.u[j] = interior(st.u[j], st.u_lo[j], st.u_hi[j], s.interior_margin);
                }
            }
        }
        if !warm {
            rollout(stages, p, x0, sc);
        }
        for st in stages.iter_mut() {
            if st.x_bounded {
                for j in 0..st.x.nrows() {
                    if !keep(st.x[j], st.x_lo[j], st.x_hi[j]) {
                        st.x[j] = interior(st.x[j], st.x_lo[j], st.x_hi[j], s.interior_margin);
                    }
                }
            }
            if !(st.x.iter().all(|v| v.is_finite()) && st.nu.iter().all(|v| v.is_finite())) {
                st.x.fill(0.0);
                st.nu.fill(0.0);
            }
        }
        sc.u_safe.copy_from(&stages[0].u); // safe fallback input (strictly interior)

        // 3. Newton iterations with backtracking line search on ‖r‖. A cold start first
        //    follows the central path from κ·10^d down to κ (bounded, see Settings).
        let mut steps = 0;
        let mut outcome = Outcome {
            res: f64::INFINITY,
            stalled: false,
            at_floor: false,
            fallback: false,
        };
        if !warm {
            let mut k = s.kappa * libm::pow(10.0, s.cold_start_decades as f64);
            for _ in 0..s.cold_start_decades {
                let o = newton_loop(
                    stages,
                    c,
                    p,
                    x0,
                    refs,
                    s,
                    sc,
                    k,
                    s.cold_start_steps,
                    false,
                    &mut steps,
                );
                if o.fallback {
                    outcome = o;
                    break;
                }
                k *= 0.1;
            }
        }
        if !outcome.fallback {
            outcome = newton_loop(
                stages,
                c,
                p,
                x0,
                refs,
                s,
                sc,
                s.kappa,
                s.max_newton_steps,
                s.exact_steps && warm,
                &mut steps,
            );
        }
        let Outcome {
            res,
            stalled,
            at_floor,
            mut fallback,
        } = outcome;

        // 4. Write the solution (clamped to the original bounds; checked finite).
        let mut finite = true;
        for (t, (st, b)) in stages.iter().zip(bs).enumerate() {
            let u = &mut sol.u.as_mut()[t];
            for j in 0..u.nrows() {
                u[j] = clamp(st.u[j], b.u_min[j], b.u_max[j]);
                finite &= st.u[j].is_finite();
            }
            sol.x.as_mut()[t].copy_from(&st.x);
            finite &= st.x.iter().all(|v| v.is_finite());
        }
        fallback |= !finite;
        if fallback {
            // Safe input: the interior warm-start input, held over the horizon.
            let x_sol = sol.x.as_mut();
            let u_sol = sol.u.as_mut();
            for (t, b) in bs.iter().enumerate() {
                for j in 0..sc.u_safe.nrows() {
                    u_sol[t][j] = clamp(sc.u_safe[j], b.u_min[j], b.u_max[j]);
                }
                let x_prev = if t == 0 {
                    x0.clone()
                } else {
                    x_sol[t - 1].clone()
                };
                let xn = p.step(&x_prev, &u_sol[t]);
                let ok = xn.iter().all(|v| v.is_finite());
                x_sol[t].copy_from(&xn);
                if !ok {
                    x_sol[t].fill(0.0);
                }
            }
        }
        sol.u0.copy_from(&sol.u.as_ref()[0]);
        sol.newton_steps = steps;
        sol.residual_norm = if res.is_finite() { res } else { f64::MAX };
        let mut status = if res <= s.tolerance * c.scale || at_floor {
            Status::Converged
        } else if stalled {
            Status::LineSearchStalled
        } else {
            Status::MaxIterations
        };
        if degenerate {
            status = status.max(Status::DegenerateBounds);
        }
        if state_violated {
            status = status.max(Status::StateBoundsViolated);
        }
        if fallback {
            status = Status::Fallback;
        }
        sol.status = status;
        *has_warm_start = !fallback;
        Ok(sol)
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::SVector;

    use crate::thesis::{altitude_bounds, altitude_problem, altitude_settings};
    use crate::thesis::{position_bounds, position_split};
    use crate::{ConstHorizon, Fmpc, Reference, Settings, Status};

    /// The one-division barrier terms equal the textbook `κ(1/sh − 1/sl)`, `κ(1/sl² + 1/sh²)`
    /// to roundoff over 24 decades of slack, and stay finite (and right) for one-sided and
    /// unbounded boxes, where a slack is infinite.
    #[test]
    fn barrier_terms_match_the_two_division_form() {
        let kappa = 0.3;
        let slacks: [f64; 26] = core::array::from_fn(|i| match i {
            25 => f64::INFINITY,
            _ => 1.7 * libm::pow(10.0, i as f64 - 12.0),
        });
        for &sl in &slacks {
            for &sh in &slacks {
                let (grad, hess) = super::barrier_terms(sl, sh, kappa);
                let (g, h) = (
                    kappa * (1.0 / sh - 1.0 / sl),
                    kappa * (1.0 / (sl * sl) + 1.0 / (sh * sh)),
                );
                assert!(grad.is_finite() && hess.is_finite(), "{sl} {sh}");
                // (an infinite slack enters as SLACK_CAP: 1/SLACK_CAP for its 0)
                let floor = 2.0 / (super::SLACK_CAP * super::SLACK_CAP);
                assert!(
                    (grad - g).abs() <= 1e-14 * g.abs() + floor,
                    "{sl} {sh}: {grad} vs {g}"
                );
                assert!(
                    (hess - h).abs() <= 1e-14 * h + floor,
                    "{sl} {sh}: {hess} vs {h}"
                );
            }
        }
    }

    /// `exact_steps`: every warm solve of a closed loop through reference steps (saturated
    /// inputs, roundoff-floor solves at rest) takes exactly K_max Newton steps, stays finite
    /// and in the box, and agrees with the early-exit solve of the same state.
    #[test]
    fn exact_steps_take_k_max_steps_every_warm_solve() {
        let b = altitude_bounds::<20>();
        let exact = Settings {
            exact_steps: true,
            ..altitude_settings()
        };
        let mut f = Fmpc::new(altitude_problem::<20>().unwrap(), exact).unwrap();
        let mut g = Fmpc::new(altitude_problem::<20>().unwrap(), altitude_settings()).unwrap();
        let mut x = SVector::<f64, 2>::zeros();
        let width = b.stages[0].u_max[0] - b.stages[0].u_min[0];
        for k in 0..400 {
            let z = if (k / 100) % 2 == 0 { 1.0 } else { -1.0 };
            let r = Reference::constant(ConstHorizon, SVector::from([z, 0.0]), SVector::zeros());
            let sg = g.solve(&x, &b, &r).unwrap().u0[0];
            let s = f.solve(&x, &b, &r).unwrap().clone();
            if k > 0 {
                assert_eq!(s.newton_steps, 5, "solve {k}");
            }
            assert!(s.status != Status::Fallback);
            let u = s.u0[0];
            assert!(u.is_finite() && u >= b.stages[0].u_min[0] && u <= b.stages[0].u_max[0]);
            assert!(s.residual_norm.is_finite());
            if k % 100 > 10 {
                // (away from the reference steps both have converged)
                assert!((u - sg).abs() <= 1e-3 * width, "solve {k}: {u} vs {sg}");
            }
            x = f.problem.step(&x, &s.u0);
        }

        // split position problem: every axis takes K_max steps
        let mut sp = position_split::<20>().unwrap();
        sp.set_settings(Settings {
            exact_steps: true,
            ..sp.axes[0].settings
        });
        let pb = position_bounds::<20>();
        let r = Reference::constant(
            ConstHorizon,
            SVector::from([1.0, 0.0, -1.0, 0.0, 1.0, -1.0]),
            SVector::zeros(),
        );
        let p = crate::thesis::position_problem::<20>().unwrap();
        let mut x = SVector::<f64, 6>::zeros();
        for k in 0..100 {
            sp.solve(&x, &pb, &r).unwrap();
            for a in &sp.axes {
                if k > 0 {
                    assert_eq!(a.solution.newton_steps, 5);
                }
                assert!(a.solution.u0.iter().all(|v| v.is_finite()));
            }
            x = p.step(&x, &sp.u0);
        }
    }
}
