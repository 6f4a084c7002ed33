//! The line search: the longest step that keeps every slack strictly positive, and the
//! backtracking on the residual norm along it (Wang & Boyd §III-C).

use super::*;

/// `max(a, b)` by one compare (no NaN handling; `maxsd`).
#[inline(always)]
pub(super) fn fmax(a: f64, b: f64) -> f64 {
    if a > b { a } else { b }
}

/// Whether `v + FULL_STEP_PROBE·d` lies strictly inside `(lo, hi)`, i.e. [`max_step`] is
/// above `FULL_STEP_PROBE` (by compares, no division).
#[inline(always)]
pub(super) fn fits(v: f64, d: f64, lo: f64, hi: f64) -> bool {
    let probe = v + FULL_STEP_PROBE * d;
    (probe > lo) & (probe < hi)
}

/// Largest `s` keeping every variable strictly inside its box along the direction (part of
/// [`step_scan`]; alone for a scalar-input direction whose full step does not fit).
#[inline]
pub(super) fn max_feasible_step<N: Dim, M: Dim>(stages: &[Stage<N, M>]) -> f64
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

/// Barrier gradient and Hessian diagonal ([`barrier_terms`]) at `v`, or `None` outside the
/// open box.
#[inline(always)]
pub(super) fn barrier_at(v: f64, lo: f64, hi: f64, kappa: f64) -> Option<(f64, f64)> {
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
pub(super) fn move_box(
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
#[inline]
pub(super) fn move_along<N: Dim, M: Dim>(stages: &mut [Stage<N, M>], kappa: f64, ds: f64) -> f64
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
#[inline]
pub(super) fn affine_sums<N: Dim, M: Dim>(stages: &[Stage<N, M>]) -> (f64, f64, f64)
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
#[inline]
pub(super) fn trial_norm<N: Dim, M: Dim>(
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
#[inline]
pub(super) fn step_scan<N: Dim, M: Dim>(stages: &[Stage<N, M>]) -> (f64, f64, f64)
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
