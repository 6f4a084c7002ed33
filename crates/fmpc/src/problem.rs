//! Constant model data ([`Problem`]) and time-varying per-stage data ([`Bounds`], [`Reference`]).

use nalgebra::{DefaultAllocator, Dim, OMatrix, OVector};

use crate::linalg::{Alloc, all_finite, cholesky_in_place, is_symmetric};
use crate::{Error, Field, Horizon};

/// Constant data of the MPC problem (2.1)–(2.2):
/// minimise `Σ_{t=0}^{T-1} (x_t−x_ref,t)ᵀQ(x_t−x_ref,t) + (u_t−u_ref,t)ᵀR(u_t−u_ref,t)
/// + (x_T−x_ref,T)ᵀ Q_f (x_T−x_ref,T)` subject to `x_{t+1} = A x_t + B u_t`.
///
/// `Q`, `R`, `Q_f` must be symmetric positive definite (Φ of (2.4) must be invertible
/// without state bounds). Built with [`Problem::new`], which validates; fields are
/// read-only so precomputed factorisations stay consistent.
#[derive(Clone, Debug)]
pub struct Problem<N: Dim, M: Dim, H: Horizon>
where
    DefaultAllocator: Alloc<N, M>,
{
    pub(crate) a: OMatrix<f64, N, N>,
    pub(crate) b: OMatrix<f64, N, M>,
    pub(crate) q: OMatrix<f64, N, N>,
    pub(crate) r: OMatrix<f64, M, M>,
    pub(crate) qf: OMatrix<f64, N, N>,
    pub(crate) horizon: H,
}

fn check_spd<D: Dim>(m: &OMatrix<f64, D, D>, field: Field) -> Result<(), Error>
where
    DefaultAllocator: nalgebra::allocator::Allocator<D, D>,
{
    if !all_finite(m) {
        return Err(Error::NonFinite(field));
    }
    if !is_symmetric(m) {
        return Err(Error::NotSymmetric(field));
    }
    let mut w = m.clone();
    if !cholesky_in_place(&mut w) {
        return Err(Error::NotPositiveDefinite(field));
    }
    Ok(())
}

impl<N: Dim, M: Dim, H: Horizon> Problem<N, M, H>
where
    DefaultAllocator: Alloc<N, M>,
{
    /// Validated constructor.
    pub fn new(
        a: OMatrix<f64, N, N>,
        b: OMatrix<f64, N, M>,
        q: OMatrix<f64, N, N>,
        r: OMatrix<f64, M, M>,
        qf: OMatrix<f64, N, N>,
        horizon: H,
    ) -> Result<Self, Error> {
        let n = a.nrows();
        let m = b.ncols();
        if a.ncols() != n || b.nrows() != n {
            return Err(Error::DimensionMismatch(Field::B));
        }
        if q.shape() != (n, n) {
            return Err(Error::DimensionMismatch(Field::Q));
        }
        if qf.shape() != (n, n) {
            return Err(Error::DimensionMismatch(Field::Qf));
        }
        if r.shape() != (m, m) {
            return Err(Error::DimensionMismatch(Field::R));
        }
        if horizon.is_empty() {
            return Err(Error::EmptyHorizon);
        }
        if !all_finite(&a) {
            return Err(Error::NonFinite(Field::A));
        }
        if !all_finite(&b) {
            return Err(Error::NonFinite(Field::B));
        }
        check_spd(&q, Field::Q)?;
        check_spd(&r, Field::R)?;
        check_spd(&qf, Field::Qf)?;
        Ok(Self {
            a,
            b,
            q,
            r,
            qf,
            horizon,
        })
    }
    /// `A`.
    pub fn a(&self) -> &OMatrix<f64, N, N> {
        &self.a
    }
    /// `B`.
    pub fn b(&self) -> &OMatrix<f64, N, M> {
        &self.b
    }
    /// `Q`.
    pub fn q(&self) -> &OMatrix<f64, N, N> {
        &self.q
    }
    /// `R`.
    pub fn r(&self) -> &OMatrix<f64, M, M> {
        &self.r
    }
    /// `Q_f`.
    pub fn qf(&self) -> &OMatrix<f64, N, N> {
        &self.qf
    }
    /// Horizon.
    pub fn horizon(&self) -> H {
        self.horizon
    }
    /// State dimension n.
    pub fn n(&self) -> usize {
        self.a.nrows()
    }
    /// Input dimension m.
    pub fn m(&self) -> usize {
        self.b.ncols()
    }
    /// Dimension objects (`Const` or `Dyn`).
    pub fn dims(&self) -> (N, M) {
        (self.a.shape_generic().0, self.b.shape_generic().1)
    }
    /// `x_{t+1} = A x_t + B u_t`.
    pub fn step(&self, x: &OVector<f64, N>, u: &OVector<f64, M>) -> OVector<f64, N> {
        let mut xn = &self.a * x;
        xn.gemv(1.0, &self.b, u, 1.0);
        xn
    }
}

/// Box bounds of one stage `t`: `u_min ≤ u_t ≤ u_max` and `x_min ≤ x_{t+1} ≤ x_max`.
///
/// Infinite entries mean "no bound". The state bounds of stage 0 are also the ones
/// `x_0` is checked against (status [`crate::Status::StateBoundsViolated`]).
#[derive(Clone, Debug, PartialEq)]
pub struct StageBounds<N: Dim, M: Dim>
where
    DefaultAllocator: Alloc<N, M>,
{
    /// Lower input bound.
    pub u_min: OVector<f64, M>,
    /// Upper input bound.
    pub u_max: OVector<f64, M>,
    /// Lower bound on `x_{t+1}`.
    pub x_min: OVector<f64, N>,
    /// Upper bound on `x_{t+1}`.
    pub x_max: OVector<f64, N>,
}

impl<N: Dim, M: Dim> StageBounds<N, M>
where
    DefaultAllocator: Alloc<N, M>,
{
    /// Input box only (state bounds infinite).
    pub fn inputs(u_min: OVector<f64, M>, u_max: OVector<f64, M>, n: N) -> Self {
        Self {
            u_min,
            u_max,
            x_min: OVector::from_element_generic(n, nalgebra::U1, f64::NEG_INFINITY),
            x_max: OVector::from_element_generic(n, nalgebra::U1, f64::INFINITY),
        }
    }
    /// `true` when some state bound is finite.
    pub fn has_state_bounds(&self) -> bool {
        let mut any = false;
        for (lo, hi) in self.x_min.as_slice().iter().zip(self.x_max.as_slice()) {
            any |= lo.is_finite() | hi.is_finite();
        }
        any
    }
}

/// Per-stage bounds, time-variant (the controller may change them every step).
#[derive(Clone, Debug)]
pub struct Bounds<N: Dim, M: Dim, H: Horizon>
where
    DefaultAllocator: Alloc<N, M>,
{
    /// `stages[t]` bounds `u_t` and `x_{t+1}`.
    pub stages: H::Store<StageBounds<N, M>>,
}

impl<N: Dim, M: Dim, H: Horizon> Bounds<N, M, H>
where
    DefaultAllocator: Alloc<N, M>,
{
    /// The same bounds at every stage.
    pub fn constant(horizon: H, stage: StageBounds<N, M>) -> Self {
        Self {
            stages: horizon.build(|_| stage.clone()),
        }
    }
    /// Same input box at every stage, no state bounds.
    pub fn inputs(horizon: H, u_min: OVector<f64, M>, u_max: OVector<f64, M>, n: N) -> Self {
        Self::constant(horizon, StageBounds::inputs(u_min, u_max, n))
    }
}

/// References of one stage `t`: `u_ref,t` and `x_ref,t+1`.
#[derive(Clone, Debug, PartialEq)]
pub struct StageRef<N: Dim, M: Dim>
where
    DefaultAllocator: Alloc<N, M>,
{
    /// Input reference `u_ref,t`.
    pub u: OVector<f64, M>,
    /// State reference `x_ref,t+1`.
    pub x: OVector<f64, N>,
}

/// Reference trajectory (linear cost terms), may vary along the horizon.
#[derive(Clone, Debug)]
pub struct Reference<N: Dim, M: Dim, H: Horizon>
where
    DefaultAllocator: Alloc<N, M>,
{
    /// `stages[t]` holds `u_ref,t` and `x_ref,t+1`.
    pub stages: H::Store<StageRef<N, M>>,
}

impl<N: Dim, M: Dim, H: Horizon> Reference<N, M, H>
where
    DefaultAllocator: Alloc<N, M>,
{
    /// Constant references.
    pub fn constant(horizon: H, x: OVector<f64, N>, u: OVector<f64, M>) -> Self {
        Self {
            stages: horizon.build(|_| StageRef {
                u: u.clone(),
                x: x.clone(),
            }),
        }
    }
    /// Regulation to the origin.
    pub fn zero(horizon: H, n: N, m: M) -> Self {
        Self::constant(
            horizon,
            OVector::zeros_generic(n, nalgebra::U1),
            OVector::zeros_generic(m, nalgebra::U1),
        )
    }
}
