//! The solver: fixed-κ infeasible-start primal barrier Newton method with the
//! structured KKT solve of Wang & Boyd (2010), §III.
//!
//! The solve ([`Fmpc::solve`], its loop `newton_loop`) reads top to bottom here; its three
//! parts live beside it:
//! * [`validation`]: the problem's and the reference's checks, and the boxes loaded per stage;
//! * [`direction`]: the Newton direction from the block-tridiagonal KKT system (Riccati-like
//!   recursion, with a scalar-input variant), and its residual;
//! * [`line_search`]: the step length that keeps the iterates strictly inside the boxes, and the
//!   residual-decrease test along it.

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

mod direction;
mod line_search;
mod validation;

use direction::*;
use line_search::*;
use validation::*;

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
#[inline]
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
#[inline]
fn clamp(v: f64, lo: f64, hi: f64) -> f64 {
    let v = if v.is_finite() {
        v
    } else {
        interior(0.0, lo, hi, 0.0)
    };
    v.max(lo).min(hi)
}

/// Widen a box without interior to `mid ± δ`; returns `(lo, hi, degenerate)`.
#[inline]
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
#[inline]
fn max_step(v: f64, d: f64, lo: f64, hi: f64) -> f64 {
    if d > 0.0 {
        (hi - v) / d
    } else if d < 0.0 {
        (lo - v) / d
    } else {
        f64::INFINITY
    }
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
