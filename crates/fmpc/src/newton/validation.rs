//! Validation of a problem, its reference and warm start, and the boxes loaded per stage.

use super::*;

#[inline(always)]
pub(super) fn check_box<D: Dim>(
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
pub(super) fn finite<D: Dim>(v: &OVector<f64, D>) -> bool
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
#[inline]
pub(super) fn validate<N: Dim, M: Dim, H: Horizon>(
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
#[inline]
pub(super) fn load_bounds<N: Dim, M: Dim>(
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
