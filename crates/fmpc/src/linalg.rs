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
///
/// The kernels below are plain index loops, always inlined: for `Const` dimensions the
/// sizes are compile-time constants, so the loops unroll and the bounds checks vanish.
#[inline(always)]
pub fn cholesky_inv<D: Dim>(m: &mut OMatrix<f64, D, D>, dinv: &mut OVector<f64, D>) -> bool
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    let n = m.nrows();
    let a = &mut m.as_mut_slice()[..n * n];
    let dinv = &mut dinv.as_mut_slice()[..n];
    for j in 0..n {
        // col_j[j..] −= Σ_{k<j} L[j.., k] L[j, k]
        for k in 0..j {
            let ljk = a[j + k * n];
            for i in j..n {
                a[i + j * n] -= a[i + k * n] * ljk;
            }
        }
        let d = a[j + j * n];
        if !(d > 0.0) || !d.is_finite() {
            return false;
        }
        let ljj = libm::sqrt(d);
        let inv = 1.0 / ljj;
        a[j + j * n] = ljj;
        dinv[j] = inv;
        for i in (j + 1)..n {
            a[i + j * n] *= inv;
        }
        for i in 0..j {
            a[i + j * n] = 0.0;
        }
    }
    true
}

/// Solve `L y = v` in place with `dinv = 1/diag(L)` (from [`cholesky_inv`]).
#[inline(always)]
pub fn solve_lower_inv<D: Dim>(
    l: &OMatrix<f64, D, D>,
    dinv: &OVector<f64, D>,
    v: &mut OVector<f64, D>,
) where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    let n = l.nrows();
    let l = &l.as_slice()[..n * n];
    let dinv = &dinv.as_slice()[..n];
    let v = &mut v.as_mut_slice()[..n];
    for k in 0..n {
        let vk = v[k] * dinv[k];
        v[k] = vk;
        for i in (k + 1)..n {
            v[i] -= l[i + k * n] * vk;
        }
    }
}

/// Solve `Lᵀ x = v` in place with `dinv = 1/diag(L)`.
#[inline(always)]
pub fn solve_lower_tr_inv<D: Dim>(
    l: &OMatrix<f64, D, D>,
    dinv: &OVector<f64, D>,
    v: &mut OVector<f64, D>,
) where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    let n = l.nrows();
    let l = &l.as_slice()[..n * n];
    let dinv = &dinv.as_slice()[..n];
    let v = &mut v.as_mut_slice()[..n];
    for i in (0..n).rev() {
        let mut s = v[i];
        for k in (i + 1)..n {
            s -= l[k + i * n] * v[k];
        }
        v[i] = s * dinv[i];
    }
}

/// `X ← X L⁻ᵀ` in place with `dinv = 1/diag(L)` (column-oriented).
#[inline(always)]
pub fn right_solve_lower_tr_inv<R: Dim, D: Dim>(
    l: &OMatrix<f64, D, D>,
    dinv: &OVector<f64, D>,
    x: &mut OMatrix<f64, R, D>,
) where
    DefaultAllocator: Allocator<D, D> + Allocator<R, D> + Allocator<D>,
{
    let (r, n) = (x.nrows(), l.nrows());
    let ls = &l.as_slice()[..n * n];
    let dinv = &dinv.as_slice()[..n];
    let xs = &mut x.as_mut_slice()[..r * n];
    for i in 0..n {
        // col_i −= Σ_{k<i} L[i, k] col_k
        for k in 0..i {
            let lik = ls[i + k * n];
            for q in 0..r {
                xs[q + i * r] -= lik * xs[q + k * r];
            }
        }
        let di = dinv[i];
        for q in 0..r {
            xs[q + i * r] *= di;
        }
    }
}

/// Lower triangle of `Y ← Y − X Xᵀ` (the strict upper triangle is left stale; only for
/// use before [`cholesky_inv`], which reads the lower triangle only).
#[inline(always)]
pub fn sub_xxt_lower<D: Dim>(y: &mut OMatrix<f64, D, D>, x: &OMatrix<f64, D, D>)
where
    DefaultAllocator: Allocator<D, D>,
{
    let n = y.nrows();
    let ys = &mut y.as_mut_slice()[..n * n];
    let xs = &x.as_slice()[..n * n];
    for k in 0..n {
        for j in 0..n {
            let xjk = xs[j + k * n];
            for i in j..n {
                ys[i + j * n] -= xs[i + k * n] * xjk;
            }
        }
    }
}

/// `y ← α·A·x + β·y` (`β = 0` overwrites `y`, ignoring its content), `A` is `R×C`.
/// Plain inlined loops (unrolled for `Const` sizes).
#[inline(always)]
pub fn gemv<R: Dim, C: Dim>(
    y: &mut OVector<f64, R>,
    alpha: f64,
    a: &OMatrix<f64, R, C>,
    x: &OVector<f64, C>,
    beta: f64,
) where
    DefaultAllocator: Allocator<R, C> + Allocator<R> + Allocator<C>,
{
    let (r, c) = (a.nrows(), a.ncols());
    let a = &a.as_slice()[..r * c];
    let x = &x.as_slice()[..c];
    let y = &mut y.as_mut_slice()[..r];
    if beta == 0.0 {
        y.fill(0.0);
    } else if beta != 1.0 {
        for v in y.iter_mut() {
            *v *= beta;
        }
    }
    for j in 0..c {
        let xj = alpha * x[j];
        for i in 0..r {
            y[i] += a[i + j * r] * xj;
        }
    }
}

/// `y ← α·Aᵀ·x + β·y` (`β = 0` overwrites `y`), `A` is `R×C`.
#[inline(always)]
pub fn gemv_tr<R: Dim, C: Dim>(
    y: &mut OVector<f64, C>,
    alpha: f64,
    a: &OMatrix<f64, R, C>,
    x: &OVector<f64, R>,
    beta: f64,
) where
    DefaultAllocator: Allocator<R, C> + Allocator<R> + Allocator<C>,
{
    let (r, c) = (a.nrows(), a.ncols());
    let a = &a.as_slice()[..r * c];
    let x = &x.as_slice()[..r];
    let y = &mut y.as_mut_slice()[..c];
    for j in 0..c {
        let mut s = 0.0;
        for i in 0..r {
            s += a[i + j * r] * x[i];
        }
        y[j] = if beta == 0.0 {
            alpha * s
        } else {
            alpha * s + beta * y[j]
        };
    }
}

/// Lower triangle of `Y ← Y + α·b bᵀ` for column `k` of `B` (`N×M`).
#[inline(always)]
pub fn syr_lower_col<N: Dim, M: Dim>(
    y: &mut OMatrix<f64, N, N>,
    alpha: f64,
    b: &OMatrix<f64, N, M>,
    k: usize,
) where
    DefaultAllocator: Allocator<N, N> + Allocator<N, M>,
{
    let n = y.nrows();
    let ys = &mut y.as_mut_slice()[..n * n];
    let bk = &b.as_slice()[k * n..(k + 1) * n];
    for j in 0..n {
        let s = alpha * bk[j];
        for i in j..n {
            ys[i + j * n] += bk[i] * s;
        }
    }
}

/// Lower triangle (diagonal included) of `dst ← src`; the strict upper triangle of
/// `dst` is left as is.
#[inline(always)]
pub fn copy_lower<D: Dim>(dst: &mut OMatrix<f64, D, D>, src: &OMatrix<f64, D, D>)
where
    DefaultAllocator: Allocator<D, D>,
{
    let n = dst.nrows();
    let d = &mut dst.as_mut_slice()[..n * n];
    let s = &src.as_slice()[..n * n];
    for j in 0..n {
        for i in j..n {
            d[i + j * n] = s[i + j * n];
        }
    }
}

/// `X ← S L⁻ᵀ` with `dinv = 1/diag(L)` (out-of-place [`right_solve_lower_tr_inv`]).
#[inline(always)]
pub fn right_solve_lower_tr_inv_from<R: Dim, D: Dim>(
    s: &OMatrix<f64, R, D>,
    l: &OMatrix<f64, D, D>,
    dinv: &OVector<f64, D>,
    x: &mut OMatrix<f64, R, D>,
) where
    DefaultAllocator: Allocator<D, D> + Allocator<R, D> + Allocator<D>,
{
    let (r, n) = (x.nrows(), l.nrows());
    let ls = &l.as_slice()[..n * n];
    let dinv = &dinv.as_slice()[..n];
    let ss = &s.as_slice()[..r * n];
    let xs = &mut x.as_mut_slice()[..r * n];
    for i in 0..n {
        for q in 0..r {
            xs[q + i * r] = ss[q + i * r];
        }
        for k in 0..i {
            let lik = ls[i + k * n];
            for q in 0..r {
                xs[q + i * r] -= lik * xs[q + k * r];
            }
        }
        let di = dinv[i];
        for q in 0..r {
            xs[q + i * r] *= di;
        }
    }
}
