//! Discrete algebraic Riccati equation (3.60) for the terminal cost `Q_f`.

use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim, OMatrix};

use crate::DareError;
use crate::linalg::{Alloc, all_finite, inverse_spd, spectral_radius_bound};

/// Stabilising solution of the DARE and its LQR gain.
#[derive(Clone, Debug)]
pub struct Dare<N: Dim, M: Dim>
where
    DefaultAllocator: Alloc<N, M>,
{
    /// `X`, to be used as terminal weight `Q_f`.
    pub x: OMatrix<f64, N, N>,
    /// Gain `K = (R + BᵀXB)⁻¹BᵀXA` (`u = −Kx`); for [`dare_discounted`] the gain of
    /// the discounted problem, `K = γ(R + γBᵀXB)⁻¹BᵀXA`.
    pub k: OMatrix<f64, M, N>,
    /// Doubling iterations used.
    pub iterations: usize,
    /// Upper bound on the spectral radius of the (discounted) closed loop `√γ(A − BK)`.
    pub spectral_radius: f64,
}

/// Solve (3.60), `X = AᵀXA − AᵀXB(R + BᵀXB)⁻¹BᵀXA + Q`, by the structure-preserving
/// doubling algorithm (quadratic convergence; `tol` is the relative change of `X`,
/// `max_iter` the number of doubling steps).
///
/// Errors: non-finite data or iterate, singular `R`/`I + GH`, no convergence, or a
/// closed loop `A − BK` with spectral radius ≥ 1 (e.g. `(A, B)` not stabilisable, such
/// as the formation-augmented position model whose mode `x_f − x` is uncontrollable on
/// the unit circle — use [`dare_discounted`] there).
pub fn dare<N: Dim, M: Dim>(
    a: &OMatrix<f64, N, N>,
    b: &OMatrix<f64, N, M>,
    q: &OMatrix<f64, N, N>,
    r: &OMatrix<f64, M, M>,
    tol: f64,
    max_iter: usize,
) -> Result<Dare<N, M>, DareError>
where
    DefaultAllocator: Alloc<N, M>,
{
    dare_discounted(a, b, q, r, 1.0, tol, max_iter)
}

/// Discounted DARE: the value function `xᵀXx` of
/// `min Σ_k γ^k (x_kᵀQx_k + u_kᵀRu_k)`, i.e. (3.60) for `(√γ A, √γ B)`.
///
/// **Terminal cost for models with an uncontrollable unit-circle mode.** For the
/// formation-augmented position model (3.64) the mode `e = x_f − x` is constant and not
/// reachable, so (3.60) has no stabilising solution and [`dare`] fails. With `γ < 1`
/// the discounted problem is well posed and, as `γ → 1`,
/// `X_γ = c/(1−γ)·(terms in e only) + X_h + O(1−γ)`, where `xᵀX_h x` is the relative
/// value (bias) function of the average-cost LQ problem. Terms depending on `e` alone
/// are constant along every trajectory (`e_T = e_0`), so the MPC with `Q_f = X_γ`
/// optimises the same thing as with the exact bias function, whose Bellman equation
/// makes the unconstrained MPC equal to the infinite-horizon LQ controller that
/// stabilises the controllable part. `X_γ` is positive definite, as the solver needs.
/// The closed-loop check is on `√γ(A − BK)`.
pub fn dare_discounted<N: Dim, M: Dim>(
    a: &OMatrix<f64, N, N>,
    b: &OMatrix<f64, N, M>,
    q: &OMatrix<f64, N, N>,
    r: &OMatrix<f64, M, M>,
    gamma: f64,
    tol: f64,
    max_iter: usize,
) -> Result<Dare<N, M>, DareError>
where
    DefaultAllocator: Alloc<N, M>,
{
    let n = a.nrows();
    let m = b.ncols();
    if a.ncols() != n || b.nrows() != n || q.shape() != (n, n) || r.shape() != (m, m) {
        return Err(DareError::DimensionMismatch);
    }
    if !(gamma > 0.0 && gamma <= 1.0) {
        return Err(DareError::InvalidDiscount);
    }
    if !(all_finite(a) && all_finite(b) && all_finite(q) && all_finite(r)) {
        return Err(DareError::NonFinite);
    }
    let (nd, md) = (a.shape_generic().0, b.shape_generic().1);
    let sg = libm::sqrt(gamma);
    let ad = a * sg;
    let bd = b * sg;
    let mut r_inv = OMatrix::zeros_generic(md, md);
    let mut work = OMatrix::zeros_generic(md, md);
    if !inverse_spd(r, &mut work, &mut r_inv) {
        return Err(DareError::Singular);
    }
    let eye = OMatrix::<f64, N, N>::identity_generic(nd, nd);
    // Structure-preserving doubling (Chu, Fan & Lin 2005).
    let mut ak = ad.clone();
    let mut gk = &bd * &r_inv * bd.transpose();
    let mut hk = q.clone();
    let mut iterations = 0;
    let mut converged = false;
    while iterations < max_iter {
        iterations += 1;
        let w = &eye + &gk * &hk;
        let Some(w_inv) = w.try_inverse() else {
            return Err(DareError::Singular);
        };
        let w_inv_a = &w_inv * &ak;
        let a1 = &ak * &w_inv_a;
        let g1 = &gk + &ak * &w_inv * &gk * ak.transpose();
        let h1 = &hk + ak.transpose() * &hk * &w_inv_a;
        if !(all_finite(&a1) && all_finite(&g1) && all_finite(&h1)) {
            return Err(DareError::NonFinite);
        }
        let change = (&h1 - &hk).norm();
        let scale = h1.norm().max(1.0);
        ak = a1;
        gk = g1;
        hk = h1;
        if change <= tol * scale {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err(DareError::NotConverged { iterations });
    }
    let x = (&hk + hk.transpose()) * 0.5;
    let s = r + bd.transpose() * &x * &bd;
    let mut s_inv = OMatrix::zeros_generic(md, md);
    if !inverse_spd(&s, &mut work, &mut s_inv) {
        return Err(DareError::Singular);
    }
    let k = &s_inv * bd.transpose() * &x * &ad;
    let closed = &ad - &bd * &k;
    let spectral_radius = spectral_radius_bound(&closed);
    if !(all_finite(&x) && all_finite(&k)) {
        return Err(DareError::NonFinite);
    }
    if !(spectral_radius < 1.0) {
        return Err(DareError::Unstable { spectral_radius });
    }
    Ok(Dare {
        x,
        k,
        iterations,
        spectral_radius,
    })
}

/// Closed-loop matrix `A − BK`.
pub fn closed_loop<N: Dim, M: Dim>(
    a: &OMatrix<f64, N, N>,
    b: &OMatrix<f64, N, M>,
    k: &OMatrix<f64, M, N>,
) -> OMatrix<f64, N, N>
where
    DefaultAllocator: Alloc<N, M> + Allocator<N, N>,
{
    a - b * k
}
