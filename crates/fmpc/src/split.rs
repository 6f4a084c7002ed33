//! Axis-decomposed solver: a problem whose `A, B, Q, R, Q_f` are block diagonal under a
//! permutation of states/inputs (and whose bounds are boxes) is solved *exactly* by
//! independent solves of the blocks, using the same generic [`Fmpc`] at the smaller size.

use nalgebra::{DefaultAllocator, Dim, OMatrix, OVector, U1};

use crate::linalg::Alloc;
use crate::{
    Bounds, Error, Field, Fmpc, Horizon, Problem, Reference, Settings, StageBounds, StageRef,
    Status,
};

/// `K` independent axis solvers of size `Ns × Ms` for a full `N × M` problem.
#[derive(Clone, Debug)]
pub struct Split<N: Dim, M: Dim, Ns: Dim, Ms: Dim, H: Horizon, const K: usize>
where
    DefaultAllocator: Alloc<N, M> + Alloc<Ns, Ms>,
{
    /// Per-axis solvers (their `solution` holds the per-axis trajectories).
    pub axes: [Fmpc<Ns, Ms, H>; K],
    /// Full-size first input of the last solve.
    pub u0: OVector<f64, M>,
    /// Most severe per-axis status of the last solve.
    pub status: Status,
    states: [OVector<usize, Ns>; K],
    inputs: [OVector<usize, Ms>; K],
    x0: [OVector<f64, Ns>; K],
    bounds: [Bounds<Ns, Ms, H>; K],
    reference: [Reference<Ns, Ms, H>; K],
    n: usize,
    _state: core::marker::PhantomData<N>,
}

fn owner(maps: &[&[usize]], i: usize) -> Option<usize> {
    maps.iter().position(|m| m.contains(&i))
}

fn check_sep<R: Dim, C: Dim>(
    mat: &OMatrix<f64, R, C>,
    rows: &[&[usize]],
    cols: &[&[usize]],
    field: Field,
) -> Result<(), Error>
where
    DefaultAllocator: nalgebra::allocator::Allocator<R, C>,
{
    let scale = mat.amax();
    for i in 0..mat.nrows() {
        for j in 0..mat.ncols() {
            if owner(rows, i) != owner(cols, j) && mat[(i, j)].abs() > 1e-12 * scale {
                return Err(Error::NotSeparable(field));
            }
        }
    }
    Ok(())
}

fn sub<R: Dim, C: Dim, Rs: Dim, Cs: Dim>(
    mat: &OMatrix<f64, R, C>,
    rows: &[usize],
    cols: &[usize],
    rs: Rs,
    cs: Cs,
) -> OMatrix<f64, Rs, Cs>
where
    DefaultAllocator: nalgebra::allocator::Allocator<R, C> + nalgebra::allocator::Allocator<Rs, Cs>,
{
    OMatrix::from_fn_generic(rs, cs, |i, j| mat[(rows[i], cols[j])])
}

impl<N: Dim, M: Dim, Ns: Dim, Ms: Dim, H: Horizon, const K: usize> Split<N, M, Ns, Ms, H, K>
where
    DefaultAllocator: Alloc<N, M> + Alloc<Ns, Ms>,
{
    /// Split `problem` into `K` axes; `states[k]`/`inputs[k]` list the full indices of
    /// axis `k` (each state and input exactly once). Errors with
    /// [`Error::NotSeparable`] if any of `A, B, Q, R, Q_f` couples two axes.
    pub fn new(
        problem: &Problem<N, M, H>,
        settings: Settings,
        states: [&[usize]; K],
        inputs: [&[usize]; K],
        ns: Ns,
        ms: Ms,
    ) -> Result<Self, Error> {
        let (n, m) = (problem.n(), problem.m());
        let partition = |maps: &[&[usize]], len: usize, sub_len: usize| {
            maps.iter().all(|mp| mp.len() == sub_len)
                && (0..len).all(|i| {
                    maps.iter()
                        .map(|mp| mp.iter().filter(|&&v| v == i).count())
                        .sum::<usize>()
                        == 1
                })
        };
        if !partition(&states, n, ns.value()) {
            return Err(Error::DimensionMismatch(Field::A));
        }
        if !partition(&inputs, m, ms.value()) {
            return Err(Error::DimensionMismatch(Field::B));
        }
        check_sep(&problem.a, &states, &states, Field::A)?;
        check_sep(&problem.b, &states, &inputs, Field::B)?;
        check_sep(&problem.q, &states, &states, Field::Q)?;
        check_sep(&problem.r, &inputs, &inputs, Field::R)?;
        check_sep(&problem.qf, &states, &states, Field::Qf)?;
        settings.validate()?;
        let h = problem.horizon;
        // Sub-blocks of a validated problem are finite, symmetric and positive definite.
        let axes = core::array::from_fn(|k| {
            let (s, i) = (states[k], inputs[k]);
            let p = Problem {
                a: sub(&problem.a, s, s, ns, ns),
                b: sub(&problem.b, s, i, ns, ms),
                q: sub(&problem.q, s, s, ns, ns),
                r: sub(&problem.r, i, i, ms, ms),
                qf: sub(&problem.qf, s, s, ns, ns),
                horizon: h,
            };
            Fmpc::from_valid(p, settings)
        });
        let zs = || OVector::<f64, Ns>::zeros_generic(ns, U1);
        let zm = || OVector::<f64, Ms>::zeros_generic(ms, U1);
        Ok(Self {
            axes,
            u0: OVector::zeros_generic(problem.dims().1, U1),
            status: Status::Converged,
            states: core::array::from_fn(|k| OVector::from_fn_generic(ns, U1, |i, _| states[k][i])),
            inputs: core::array::from_fn(|k| OVector::from_fn_generic(ms, U1, |i, _| inputs[k][i])),
            x0: core::array::from_fn(|_| zs()),
            bounds: core::array::from_fn(|_| {
                Bounds::constant(h, StageBounds::inputs(zm(), zm(), ns))
            }),
            reference: core::array::from_fn(|_| Reference::constant(h, zs(), zm())),
            n,
            _state: core::marker::PhantomData,
        })
    }

    /// Axis `k`'s part of a full state vector.
    pub fn axis_state(&self, k: usize, x: &OVector<f64, N>, out: &mut OVector<f64, Ns>) {
        for (o, &i) in out.iter_mut().zip(self.states[k].iter()) {
            *o = x[i];
        }
    }

    /// Full-state indices of axis `k`.
    pub fn state_indices(&self, k: usize) -> &[usize] {
        self.states[k].as_slice()
    }

    /// Full-input indices of axis `k`.
    pub fn input_indices(&self, k: usize) -> &[usize] {
        self.inputs[k].as_slice()
    }

    /// Set every axis's settings.
    pub fn set_settings(&mut self, settings: Settings) {
        for a in &mut self.axes {
            a.settings = settings;
        }
    }

    /// Forget all warm starts.
    pub fn reset(&mut self) {
        for a in &mut self.axes {
            a.reset();
        }
    }

    /// Solve all axes for the full-size data; the merged first input is in `self.u0`,
    /// the most severe axis status is returned (and stored in `self.status`).
    pub fn solve(
        &mut self,
        x0: &OVector<f64, N>,
        bounds: &Bounds<N, M, H>,
        reference: &Reference<N, M, H>,
    ) -> Result<Status, Error> {
        let bs = bounds.stages.as_ref();
        let rs = reference.stages.as_ref();
        if x0.nrows() != self.n {
            return Err(Error::DimensionMismatch(Field::InitialState));
        }
        let horizon = self.axes[0].problem.horizon.len();
        if bs.len() != horizon || rs.len() != horizon {
            return Err(Error::DimensionMismatch(Field::Horizon));
        }
        if bs.iter().any(|b| {
            b.u_min.nrows() != self.u0.nrows()
                || b.u_max.nrows() != self.u0.nrows()
                || b.x_min.nrows() != self.n
                || b.x_max.nrows() != self.n
        }) || rs
            .iter()
            .any(|r| r.u.nrows() != self.u0.nrows() || r.x.nrows() != self.n)
        {
            return Err(Error::DimensionMismatch(Field::Horizon));
        }
        let mut status = Status::Converged;
        for k in 0..K {
            let (si, ii) = (&self.states[k], &self.inputs[k]);
            for (o, &i) in self.x0[k].iter_mut().zip(si.iter()) {
                *o = x0[i];
            }
            for (sb, b) in self.bounds[k].stages.as_mut().iter_mut().zip(bs) {
                copy_map(&mut sb.u_min, &b.u_min, ii);
                copy_map(&mut sb.u_max, &b.u_max, ii);
                copy_map(&mut sb.x_min, &b.x_min, si);
                copy_map(&mut sb.x_max, &b.x_max, si);
            }
            for (sr, r) in self.reference[k].stages.as_mut().iter_mut().zip(rs) {
                let StageRef { u, x } = sr;
                copy_map(u, &r.u, ii);
                copy_map(x, &r.x, si);
            }
            let sol = self.axes[k].solve(&self.x0[k], &self.bounds[k], &self.reference[k])?;
            for (j, &i) in ii.iter().enumerate() {
                self.u0[i] = sol.u0[j];
            }
            status = status.max(sol.status);
        }
        self.status = status;
        Ok(status)
    }
}

fn copy_map<D: Dim, Df: Dim>(
    dst: &mut OVector<f64, D>,
    src: &OVector<f64, Df>,
    idx: &OVector<usize, D>,
) where
    DefaultAllocator: nalgebra::allocator::Allocator<D> + nalgebra::allocator::Allocator<Df>,
{
    for (d, &i) in dst.iter_mut().zip(idx.iter()) {
        *d = src[i];
    }
}
