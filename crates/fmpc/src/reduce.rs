//! Elimination of states the dynamics tie to others: a problem whose every trajectory stays
//! on `x_t = E y_t + e` is solved *exactly* at the size of `y`, by the same generic [`Fmpc`].
//!
//! The formation-augmented position model (3.63)/(3.64) is the case in point: per axis the
//! state is `[x, v_x, x_f]` and `x_f` integrates the same velocity as `x`, so `x_f − x` never
//! changes (the uncontrollable mode of SPEC item 4). With
//!
//! ```text
//! E = [1 0; 0 1; 1 0],   y = E⁺x,   e = x_0 − E E⁺ x_0   (E⁺ = (EᵀE)⁻¹Eᵀ)
//! ```
//!
//! (`y = [(x + x_f)/2, v_x]`, which is `[x, v_x]` when `x_f,0 = x_0`, as in the cascade)
//! every `x_t = E y_t + e`, the 3-state problem is the 2-state problem
//!
//! ```text
//! y_{t+1} = A_r y_t + B_r u_t,  A_r = E⁺AE,  B_r = E⁺B   (AE = EA_r, B = EB_r)
//! (x_t − r_t)ᵀQ(x_t − r_t) = (y_t − ŷ_t)ᵀ(EᵀQE)(y_t − ŷ_t) + const,
//! ŷ_t = (EᵀQE)⁻¹EᵀQ(r_t − e)                       (Q_f at the last stage)
//! ```
//!
//! and a box on `x_i = c y_j + e_i` is the box `(x_min,i − e_i)/c … (x_max,i − e_i)/c` on
//! `y_j` (its ends swapped for `c < 0`), with the same barrier terms (their Hessian and gradient in `y` are those of the
//! full problem). Every feasible Newton direction of the full problem lies in the subspace
//! too (`Δx_0 = 0` and the dynamics rows), so from a point on it the Newton directions are
//! the full problem's. The residual norm of the line search and of the early exit is measured
//! in fewer coordinates, so step lengths and step counts may differ: the two solvers reach the
//! same solution to the tolerance, not bit for bit. (The full problem's `Q_f` for the position
//! model has entries near 5e7 along `x_f − x` (deviation F1), which `EᵀQ_fE` cancels.)

use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim, OMatrix, OVector, U1};

use crate::linalg::{Alloc, all_finite, gemv, inverse_spd};
use crate::{
    Bounds, Error, Field, Fmpc, Horizon, Problem, Reference, Settings, Solution, Solver,
    StageBounds,
};

/// All allocator capabilities of a reduction from `N` to `Nr` states with `M` inputs.
pub trait ReduceAlloc<N: Dim, Nr: Dim, M: Dim>:
    Alloc<N, M> + Alloc<Nr, M> + Allocator<N, Nr> + Allocator<Nr, N> + Allocator<Nr, Nr>
{
}

impl<N: Dim, Nr: Dim, M: Dim, T> ReduceAlloc<N, Nr, M> for T where
    T: Alloc<N, M> + Alloc<Nr, M> + Allocator<N, Nr> + Allocator<Nr, N> + Allocator<Nr, Nr>
{
}

/// Row `i` of `E` has no single nonzero entry: a bound on `x_i` is not a box on `y`.
const NO_TARGET: usize = usize::MAX;

/// Solver of an `N`-state problem on the `Nr` states `y` of `x = E y + e` (module docs).
///
/// Same interface as [`Fmpc`]: full-size initial state, bounds and references in, the
/// full-size [`Solution`] (`x_t = E y_t + e`) out.
#[derive(Clone, Debug)]
pub struct Reduced<N: Dim, Nr: Dim, M: Dim, H: Horizon>
where
    DefaultAllocator: ReduceAlloc<N, Nr, M>,
{
    /// The solver of the reduced problem (its settings, warm start and reduced solution).
    pub inner: Fmpc<Nr, M, H>,
    /// The last solution in full coordinates.
    pub solution: Solution<N, M, H>,
    /// `E`.
    embed: OMatrix<f64, N, Nr>,
    /// `E⁺ = (EᵀE)⁻¹Eᵀ`.
    project: OMatrix<f64, Nr, N>,
    /// `(EᵀQE)⁻¹EᵀQ`: full stage reference → reduced stage reference.
    stage_fit: OMatrix<f64, Nr, N>,
    /// `(EᵀQ_fE)⁻¹EᵀQ_f`: the same at the last stage.
    terminal_fit: OMatrix<f64, Nr, N>,
    /// Per full state `i`: the reduced state `j` and factor `c` of `x_i = c y_j + e_i`, or
    /// [`NO_TARGET`].
    bound_target: OVector<usize, N>,
    bound_scale: OVector<f64, N>,
    y0: OVector<f64, Nr>,
    offset: OVector<f64, N>,
    bounds: Bounds<Nr, M, H>,
    reference: Reference<Nr, M, H>,
}

/// `true` when `a ≈ b` to `1e-9` relative to `reference` (at least 1).
fn close<R: Dim, C: Dim>(a: &OMatrix<f64, R, C>, b: &OMatrix<f64, R, C>, reference: f64) -> bool
where
    DefaultAllocator: Allocator<R, C>,
{
    let tol = 1e-9 * reference.max(1.0);
    a.iter().zip(b.iter()).all(|(x, y)| (x - y).abs() <= tol)
}

/// `(EᵀWE)⁻¹EᵀW` for symmetric positive definite `W`; `None` when `EᵀWE` is singular.
fn fit<N: Dim, Nr: Dim>(
    embed: &OMatrix<f64, N, Nr>,
    weight: &OMatrix<f64, N, N>,
) -> Option<OMatrix<f64, Nr, N>>
where
    DefaultAllocator: Allocator<N, N> + Allocator<N, Nr> + Allocator<Nr, N> + Allocator<Nr, Nr>,
{
    let etw = embed.tr_mul(weight);
    let gram = &etw * embed;
    let (nr, _) = gram.shape_generic();
    let mut work = OMatrix::zeros_generic(nr, nr);
    let mut inv = OMatrix::zeros_generic(nr, nr);
    if !inverse_spd(&gram, &mut work, &mut inv) {
        return None;
    }
    let out = inv * etw;
    all_finite(&out).then_some(out)
}

impl<N: Dim, Nr: Dim, M: Dim, H: Horizon> Reduced<N, Nr, M, H>
where
    DefaultAllocator: ReduceAlloc<N, Nr, M>,
{
    /// Reduce `problem` (validated by [`Problem::new`]) by the embedding `E` (`N × Nr`).
    ///
    /// Errors with [`Error::NotReducible`]: [`Field::Embedding`] when `E` is not finite or
    /// not of full column rank, [`Field::A`] when `AE ≠ E A_r` (the dynamics leave
    /// `range E`) or some `x` with `E⁺x = 0` is not a fixed point of `A` (the offset `e`
    /// would move), [`Field::B`] when `B ≠ E B_r`, [`Field::Q`] / [`Field::Qf`] when `EᵀQE` /
    /// `EᵀQ_fE` is numerically singular.
    pub fn new(
        problem: &Problem<N, M, H>,
        embed: OMatrix<f64, N, Nr>,
        settings: Settings,
    ) -> Result<Self, Error> {
        let (n, m) = problem.dims();
        let nr = embed.shape_generic().1;
        if embed.nrows() != n.value() {
            return Err(Error::DimensionMismatch(Field::Embedding));
        }
        if !all_finite(&embed) || nr.value() == 0 {
            return Err(Error::NotReducible(Field::Embedding));
        }
        let identity = OMatrix::<f64, N, N>::identity_generic(n, n);
        let project = fit(&embed, &identity)
            .filter(|p| {
                let eye = OMatrix::<f64, Nr, Nr>::identity_generic(nr, nr);
                close(&(p * &embed), &eye, 1.0)
            })
            .ok_or(Error::NotReducible(Field::Embedding))?;
        let (a, b) = (&problem.a, &problem.b);
        let a_r = &project * a * &embed;
        let b_r = &project * b;
        let a_scale = a.amax() * embed.amax();
        if !close(&(a * &embed), &(&embed * &a_r), a_scale) {
            return Err(Error::NotReducible(Field::A));
        }
        // The complement I − EE⁺ (where e lives) must be fixed by A.
        let complement = &identity - &embed * &project;
        if !close(&(a * &complement), &complement, a.amax()) {
            return Err(Error::NotReducible(Field::A));
        }
        if !close(b, &(&embed * &b_r), b.amax() * embed.amax()) {
            return Err(Error::NotReducible(Field::B));
        }
        let stage_fit = fit(&embed, &problem.q).ok_or(Error::NotReducible(Field::Q))?;
        let terminal_fit = fit(&embed, &problem.qf).ok_or(Error::NotReducible(Field::Qf))?;
        let symmetric = |w: OMatrix<f64, Nr, Nr>| (&w + w.transpose()) * 0.5;
        let reduced = Problem::new(
            a_r,
            b_r,
            symmetric(embed.tr_mul(&problem.q) * &embed),
            problem.r.clone(),
            symmetric(embed.tr_mul(&problem.qf) * &embed),
            problem.horizon,
        )?;
        let inner = Fmpc::new(reduced, settings)?;
        let row_scale = embed.amax();
        let mut bound_target = OVector::<usize, N>::from_element_generic(n, U1, NO_TARGET);
        let mut bound_scale = OVector::<f64, N>::zeros_generic(n, U1);
        for i in 0..n.value() {
            let nonzero = |j: usize| embed[(i, j)].abs() > 1e-12 * row_scale;
            let mut targets = (0..nr.value()).filter(|&j| nonzero(j));
            if let (Some(j), None) = (targets.next(), targets.next()) {
                bound_target[i] = j;
                bound_scale[i] = embed[(i, j)];
            }
        }
        let horizon = problem.horizon;
        let zr = || OVector::<f64, Nr>::zeros_generic(nr, U1);
        let zm = || OVector::<f64, M>::zeros_generic(m, U1);
        Ok(Self {
            inner,
            solution: Solution::new(n, m, horizon),
            embed,
            project,
            stage_fit,
            terminal_fit,
            bound_target,
            bound_scale,
            y0: zr(),
            offset: OVector::zeros_generic(n, U1),
            bounds: Bounds::constant(horizon, StageBounds::inputs(zm(), zm(), nr)),
            reference: Reference::constant(horizon, zr(), zm()),
        })
    }

    /// `E`.
    pub fn embedding(&self) -> &OMatrix<f64, N, Nr> {
        &self.embed
    }

    /// Forget the warm start.
    pub fn reset(&mut self) {
        self.inner.reset();
    }

    /// Solve for the full-size `x0`, `bounds` and `reference` (as [`Fmpc::solve`]).
    ///
    /// Errors as [`Fmpc::solve`] (size mismatches of bounds and references as
    /// [`Error::DimensionMismatch`]`(`[`Field::Horizon`]`)`, box errors on the reduced
    /// bounds), and [`Error::NotReducible`]`(`[`Field::StateBounds`]`)`
    /// when a finite state bound is on a state that is not one reduced state times a
    /// factor, or when two full states put a lower (or an upper) bound on the same reduced
    /// state (the barrier would then differ from the full problem's).
    pub fn solve(
        &mut self,
        x0: &OVector<f64, N>,
        bounds: &Bounds<N, M, H>,
        reference: &Reference<N, M, H>,
    ) -> Result<&Solution<N, M, H>, Error> {
        let Self {
            inner,
            solution,
            embed,
            project,
            stage_fit,
            terminal_fit,
            bound_target,
            bound_scale,
            y0,
            offset,
            bounds: reduced_bounds,
            reference: reduced_reference,
        } = self;
        let (n, m) = (embed.nrows(), solution.u0.nrows());
        let horizon = inner.problem.horizon.len();
        let (bs, rs) = (bounds.stages.as_ref(), reference.stages.as_ref());
        if x0.nrows() != n {
            return Err(Error::DimensionMismatch(Field::InitialState));
        }
        if bs.len() != horizon || rs.len() != horizon {
            return Err(Error::DimensionMismatch(Field::Horizon));
        }
        let sized = |b: &StageBounds<N, M>| {
            b.u_min.nrows() == m
                && b.u_max.nrows() == m
                && b.x_min.nrows() == n
                && b.x_max.nrows() == n
        };
        if !bs.iter().all(sized) {
            return Err(Error::DimensionMismatch(Field::Horizon));
        }
        if rs.iter().any(|r| r.u.nrows() != m || r.x.nrows() != n) {
            return Err(Error::DimensionMismatch(Field::Horizon));
        }
        if !all_finite(x0) {
            return Err(Error::NonFinite(Field::InitialState));
        }
        // y0 = E⁺x0, e = x0 − E y0.
        gemv(y0, 1.0, project, x0, 0.0);
        offset.copy_from(x0);
        gemv(offset, -1.0, embed, y0, 1.0);

        for (rb, b) in reduced_bounds.stages.as_mut().iter_mut().zip(bs) {
            rb.u_min.copy_from(&b.u_min);
            rb.u_max.copy_from(&b.u_max);
            rb.x_min.fill(f64::NEG_INFINITY);
            rb.x_max.fill(f64::INFINITY);
            for i in 0..n {
                let (lo, hi) = (b.x_min[i], b.x_max[i]);
                if lo == f64::NEG_INFINITY && hi == f64::INFINITY {
                    continue;
                }
                let j = bound_target[i];
                if j == NO_TARGET {
                    return Err(Error::NotReducible(Field::StateBounds));
                }
                let c = bound_scale[i];
                // x_i = c y_j + e_i: x_min,i bounds y_j from below when c > 0, from above
                // when c < 0.
                let (from_lo, from_hi) = (lo != f64::NEG_INFINITY, hi != f64::INFINITY);
                let to_y = |v: f64| (v - offset[i]) / c;
                let (lower, upper) = if c > 0.0 {
                    (from_lo.then(|| to_y(lo)), from_hi.then(|| to_y(hi)))
                } else {
                    (from_hi.then(|| to_y(hi)), from_lo.then(|| to_y(lo)))
                };
                if (lower.is_some() && rb.x_min[j] != f64::NEG_INFINITY)
                    || (upper.is_some() && rb.x_max[j] != f64::INFINITY)
                {
                    return Err(Error::NotReducible(Field::StateBounds));
                }
                if let Some(v) = lower {
                    rb.x_min[j] = v;
                }
                if let Some(v) = upper {
                    rb.x_max[j] = v;
                }
            }
        }
        // Entry by entry, each written once: a vector read back after entry-wise writes
        // waits for the stores (no store forwarding), which cost more than the arithmetic.
        let nr = y0.nrows();
        let e = &offset.as_slice()[..n];
        for (t, (rr, r)) in reduced_reference
            .stages
            .as_mut()
            .iter_mut()
            .zip(rs)
            .enumerate()
        {
            rr.u.copy_from(&r.u);
            let weights = if t + 1 == horizon {
                &*terminal_fit
            } else {
                &*stage_fit
            };
            // ŷ_t = fit (r_t − e)
            let w = &weights.as_slice()[..nr * n];
            let x = &r.x.as_slice()[..n];
            for (j, y) in rr.x.as_mut_slice()[..nr].iter_mut().enumerate() {
                let mut sum = 0.0;
                for i in 0..n {
                    sum += w[j + i * nr] * (x[i] - e[i]);
                }
                *y = sum;
            }
        }

        let reduced = inner.solve(y0, reduced_bounds, reduced_reference)?;
        solution.u0.copy_from(&reduced.u0);
        // x_t = E y_t + e
        let em = &embed.as_slice()[..n * nr];
        for (x, y) in solution.x.as_mut().iter_mut().zip(reduced.x.as_ref()) {
            let y = &y.as_slice()[..nr];
            for (i, xi) in x.as_mut_slice()[..n].iter_mut().enumerate() {
                let mut sum = e[i];
                for j in 0..nr {
                    sum += em[i + j * n] * y[j];
                }
                *xi = sum;
            }
        }
        for (u, v) in solution.u.as_mut().iter_mut().zip(reduced.u.as_ref()) {
            u.copy_from(v);
        }
        solution.newton_steps = reduced.newton_steps;
        solution.residual_norm = reduced.residual_norm;
        solution.status = reduced.status;
        Ok(solution)
    }
}

impl<N: Dim, Nr: Dim, M: Dim, H: Horizon> Solver<N, M, H> for Reduced<N, Nr, M, H>
where
    DefaultAllocator: ReduceAlloc<N, Nr, M>,
{
    fn solve(
        &mut self,
        x0: &OVector<f64, N>,
        bounds: &Bounds<N, M, H>,
        reference: &Reference<N, M, H>,
    ) -> Result<&Solution<N, M, H>, Error> {
        Reduced::solve(self, x0, bounds, reference)
    }
    fn solution(&self) -> &Solution<N, M, H> {
        &self.solution
    }
    fn reset(&mut self) {
        Reduced::reset(self);
    }
}
