//! Small dense kernels on nalgebra matrices of any [`Dim`] (no allocation for `Const`).

use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim, OMatrix, OVector};

/// All allocator capabilities the solver needs for state dim `N` and input dim `M`.
///
/// Blanket-implemented; write `where DefaultAllocator: Alloc<N, M>`.
pub trait Alloc<N: Dim, M: Dim>:
    Allocator<N, N> + Allocator<N, M> + Allocator<M, N> + Allocator<M, M> + Allocator<N> + Allocator<M>
{
}

impl<N: Dim, M: Dim, T> Alloc<N, M> for T where
    T: Allocator<N, N>
        + Allocator<N, M>
        + Allocator<M, N>
        + Allocator<M, M>
        + Allocator<N>
        + Allocator<M>
{
}

/// `true` when all off-diagonal entries are exactly zero.
pub fn is_diagonal<D: Dim>(m: &OMatrix<f64, D, D>) -> bool
where
    DefaultAllocator: Allocator<D, D>,
{
    let n = m.nrows();
    (0..n).all(|j| (0..n).all(|i| i == j || m[(i, j)] == 0.0))
}

/// `true` when all entries are finite.
pub fn all_finite<R: Dim, C: Dim>(m: &OMatrix<f64, R, C>) -> bool
where
    DefaultAllocator: Allocator<R, C>,
{
    m.iter().all(|v| v.is_finite())
}

/// Symmetric to a relative tolerance of 1e-9.
pub fn is_symmetric<D: Dim>(m: &OMatrix<f64, D, D>) -> bool
where
    DefaultAllocator: Allocator<D, D>,
{
    let n = m.nrows();
    let scale = m.iter().fold(0.0f64, |a, v| a.max(v.abs())).max(1e-300);
    (0..n).all(|j| (0..j).all(|i| (m[(i, j)] - m[(j, i)]).abs() <= 1e-9 * scale))
}

/// In-place Cholesky `M = L Lᵀ`; the lower triangle receives `L`, the strict upper
/// triangle is zeroed. Returns `false` if `M` is not (numerically) positive definite.
pub fn cholesky_in_place<D: Dim>(m: &mut OMatrix<f64, D, D>) -> bool
where
    DefaultAllocator: Allocator<D, D>,
{
    let n = m.nrows();
    for j in 0..n {
        let mut d = m[(j, j)];
        for k in 0..j {
            d -= m[(j, k)] * m[(j, k)];
        }
        if !(d > 0.0) || !d.is_finite() {
            return false;
        }
        let ljj = libm::sqrt(d);
        m[(j, j)] = ljj;
        let inv = 1.0 / ljj;
        for i in (j + 1)..n {
            let mut s = m[(i, j)];
            for k in 0..j {
                s -= m[(i, k)] * m[(j, k)];
            }
            m[(i, j)] = s * inv;
        }
        for i in 0..j {
            m[(i, j)] = 0.0;
        }
    }
    true
}

/// Solve `L y = v` in place (forward substitution).
pub fn solve_lower<D: Dim>(l: &OMatrix<f64, D, D>, v: &mut OVector<f64, D>)
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    let n = l.nrows();
    for i in 0..n {
        let mut s = v[i];
        for k in 0..i {
            s -= l[(i, k)] * v[k];
        }
        v[i] = s / l[(i, i)];
    }
}

/// Solve `Lᵀ x = v` in place (backward substitution).
pub fn solve_lower_tr<D: Dim>(l: &OMatrix<f64, D, D>, v: &mut OVector<f64, D>)
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    let n = l.nrows();
    for i in (0..n).rev() {
        let mut s = v[i];
        for k in (i + 1)..n {
            s -= l[(k, i)] * v[k];
        }
        v[i] = s / l[(i, i)];
    }
}

/// `X ← X L⁻ᵀ` in place (each row `r` of `X` solves `L rᵀ = rowᵀ`).
pub fn right_solve_lower_tr<R: Dim, D: Dim>(l: &OMatrix<f64, D, D>, x: &mut OMatrix<f64, R, D>)
where
    DefaultAllocator: Allocator<D, D> + Allocator<R, D>,
{
    let n = l.nrows();
    for r in 0..x.nrows() {
        for i in 0..n {
            let mut s = x[(r, i)];
            for k in 0..i {
                s -= l[(i, k)] * x[(r, k)];
            }
            x[(r, i)] = s / l[(i, i)];
        }
    }
}

/// `out ← M⁻¹` for symmetric positive definite `M` (via Cholesky; `work` is scratch).
/// Returns `false` when `M` is not positive definite.
pub fn inverse_spd<D: Dim>(
    m: &OMatrix<f64, D, D>,
    work: &mut OMatrix<f64, D, D>,
    out: &mut OMatrix<f64, D, D>,
) -> bool
where
    DefaultAllocator: Allocator<D, D>,
{
    work.copy_from(m);
    if !cholesky_in_place(work) {
        return false;
    }
    let n = m.nrows();
    // out = L⁻ᵀ L⁻¹, column by column: solve L y = e_j, then Lᵀ x = y.
    out.fill(0.0);
    for j in 0..n {
        for i in 0..n {
            let mut s = if i == j { 1.0 } else { 0.0 };
            for k in 0..i {
                s -= work[(i, k)] * out[(k, j)];
            }
            out[(i, j)] = s / work[(i, i)];
        }
        for i in (0..n).rev() {
            let mut s = out[(i, j)];
            for k in (i + 1)..n {
                s -= work[(k, i)] * out[(k, j)];
            }
            out[(i, j)] = s / work[(i, i)];
        }
    }
    true
}

/// Upper bound on the spectral radius ρ(M) from Gelfand's formula
/// `ρ(M) ≤ ‖M^p‖^{1/p}` with `p = 2^40` computed by normalised repeated squaring.
/// The bound is tight to a relative error of about `(ln κ(V) + n ln p) / p`.
pub fn spectral_radius_bound<D: Dim>(m: &OMatrix<f64, D, D>) -> f64
where
    DefaultAllocator: Allocator<D, D>,
{
    let mut s = m.clone();
    let mut log_scale = 0.0f64;
    let mut p = 1.0f64;
    for _ in 0..40 {
        let nrm = s.norm();
        if nrm == 0.0 {
            return 0.0;
        }
        if !nrm.is_finite() {
            return f64::INFINITY;
        }
        s /= nrm;
        log_scale += libm::log(nrm) / p;
        s = &s * &s;
        p *= 2.0;
    }
    let nrm = s.norm();
    if nrm == 0.0 {
        return 0.0;
    }
    libm::exp(log_scale + libm::log(nrm) / p)
}

/// In-place Cholesky `M = L Lᵀ` (column-oriented, reads only the lower triangle) that
/// also stores the reciprocals `1/L_jj` in `dinv`, so the triangular solves below are
/// division free. The strict upper triangle is zeroed. Returns `false` if `M` is not
/// (numerically) positive definite.
pub fn cholesky_inv<D: Dim>(m: &mut OMatrix<f64, D, D>, dinv: &mut OVector<f64, D>) -> bool
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    let n = m.nrows();
    let a = m.as_mut_slice();
    let dinv = dinv.as_mut_slice();
    for j in 0..n {
        let (left, right) = a.split_at_mut(j * n);
        let colj = &mut right[..n];
        // colj[j..] -= Σ_{k<j} L[j.., k] L[j, k]
        for colk in left.chunks_exact(n) {
            let ljk = colk[j];
            for (c, &v) in colj[j..].iter_mut().zip(&colk[j..]) {
                *c -= v * ljk;
            }
        }
        let d = colj[j];
        if !(d > 0.0) || !d.is_finite() {
            return false;
        }
        let ljj = libm::sqrt(d);
        let inv = 1.0 / ljj;
        colj[j] = ljj;
        dinv[j] = inv;
        for v in &mut colj[j + 1..] {
            *v *= inv;
        }
        for v in &mut colj[..j] {
            *v = 0.0;
        }
    }
    true
}

/// Solve `L y = v` in place with `dinv = 1/diag(L)` (from [`cholesky_inv`]).
pub fn solve_lower_inv<D: Dim>(
    l: &OMatrix<f64, D, D>,
    dinv: &OVector<f64, D>,
    v: &mut OVector<f64, D>,
) where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    let n = l.nrows();
    let v = v.as_mut_slice();
    for (k, (colk, &di)) in l.as_slice().chunks_exact(n).zip(dinv.iter()).enumerate() {
        let vk = v[k] * di;
        v[k] = vk;
        for (x, &c) in v[k + 1..].iter_mut().zip(&colk[k + 1..]) {
            *x -= c * vk;
        }
    }
}

/// Solve `Lᵀ x = v` in place with `dinv = 1/diag(L)`.
pub fn solve_lower_tr_inv<D: Dim>(
    l: &OMatrix<f64, D, D>,
    dinv: &OVector<f64, D>,
    v: &mut OVector<f64, D>,
) where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    let n = l.nrows();
    let v = v.as_mut_slice();
    for (i, (coli, &di)) in l
        .as_slice()
        .chunks_exact(n)
        .zip(dinv.iter())
        .enumerate()
        .rev()
    {
        let dot: f64 = coli[i + 1..]
            .iter()
            .zip(&v[i + 1..])
            .map(|(a, b)| a * b)
            .sum();
        v[i] = (v[i] - dot) * di;
    }
}

/// `X ← X L⁻ᵀ` in place with `dinv = 1/diag(L)` (column-oriented).
pub fn right_solve_lower_tr_inv<R: Dim, D: Dim>(
    l: &OMatrix<f64, D, D>,
    dinv: &OVector<f64, D>,
    x: &mut OMatrix<f64, R, D>,
) where
    DefaultAllocator: Allocator<D, D> + Allocator<R, D> + Allocator<D>,
{
    let (r, n) = (x.nrows(), l.nrows());
    let xs = x.as_mut_slice();
    let ls = l.as_slice();
    for (i, &di) in dinv.iter().enumerate() {
        let (left, right) = xs.split_at_mut(i * r);
        let coli = &mut right[..r];
        // col_i −= Σ_{k<i} L[i, k] col_k
        for (k, colk) in left.chunks_exact(r).enumerate() {
            let lik = ls[i + k * n];
            for (c, &v) in coli.iter_mut().zip(colk) {
                *c -= lik * v;
            }
        }
        for c in coli.iter_mut() {
            *c *= di;
        }
    }
}

/// Lower triangle of `Y ← Y − X Xᵀ` (the strict upper triangle is left stale; only for
/// use before [`cholesky_inv`], which reads the lower triangle only).
pub fn sub_xxt_lower<D: Dim>(y: &mut OMatrix<f64, D, D>, x: &OMatrix<f64, D, D>)
where
    DefaultAllocator: Allocator<D, D>,
{
    let n = y.nrows();
    let ys = y.as_mut_slice();
    for colk in x.as_slice().chunks_exact(n) {
        for (j, colj) in ys.chunks_exact_mut(n).enumerate() {
            let xjk = colk[j];
            for (c, &v) in colj[j..].iter_mut().zip(&colk[j..]) {
                *c -= v * xjk;
            }
        }
    }
}
