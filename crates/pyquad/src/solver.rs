//! `pyquad.dare` and `pyquad.Fmpc`: the fast MPC with sizes chosen at run time (the same generic
//! solver instantiated with nalgebra `Dyn` sizes and a `Vec` horizon).

use crate::{read_array, read_array_with, read_scalar, value_error};
use fmpc::{Bounds, DynHorizon, Fmpc, Problem, Reduced, Reference, Settings, Solver, Status};
use nalgebra::{DMatrix, DVector, Dyn};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// The longest horizon `Fmpc` takes (the controller profiles allow 1000): the workspace is
/// allocated per stage, and a horizon from a typo should be an error, not an out-of-memory abort.
const MAX_HORIZON: usize = 100_000;

/// Reads a matrix of shape `(rows, cols)` (`None` = any).
fn read_matrix(
    obj: &Bound<'_, PyAny>,
    name: &str,
    rows: Option<usize>,
    cols: Option<usize>,
) -> PyResult<DMatrix<f64>> {
    let (shape, data) = read_array(obj, name, &[rows, cols])?;
    Ok(DMatrix::from_row_slice(shape[0], shape[1], &data))
}

/// Reads a per-stage array: `(width,)` repeated over the horizon, or `(horizon, width)`.
fn read_stages(
    obj: &Bound<'_, PyAny>,
    name: &str,
    horizon: usize,
    width: usize,
) -> PyResult<Vec<DVector<f64>>> {
    // Bounds may be ±inf ("none"); references must be finite.
    let allow_infinite = name.contains("min") || name.contains("max");
    if let Ok((_, data)) = read_array_with(obj, name, &[Some(width)], allow_infinite) {
        return Ok(vec![DVector::from_vec(data); horizon]);
    }
    let (_, data) = read_array_with(obj, name, &[Some(horizon), Some(width)], allow_infinite)
        .map_err(|_| {
            PyValueError::new_err(format!(
                "`{name}` must have shape ({width},) or ({horizon}, {width})"
            ))
        })?;
    Ok(data.chunks(width).map(DVector::from_column_slice).collect())
}

fn stages_to_py<'py>(py: Python<'py>, stages: &[DVector<f64>]) -> Bound<'py, PyArray2<f64>> {
    let width = stages.first().map_or(0, |s| s.len());
    Array2::from_shape_fn((stages.len(), width), |(i, j)| stages[i][j]).into_pyarray(py)
}

fn matrix_to_py<'py>(py: Python<'py>, m: &DMatrix<f64>) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((m.nrows(), m.ncols()), |(i, j)| m[(i, j)]).into_pyarray(py)
}

/// Solution `P` of the discrete algebraic Riccati equation (3.60),
/// `P = AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA + Q`. Raises `ValueError` when there is no stabilising
/// solution (e.g. `(A, B)` not stabilisable).
#[pyfunction]
#[pyo3(name = "dare")]
pub fn py_dare<'py>(
    py: Python<'py>,
    a: &Bound<'py, PyAny>,
    b: &Bound<'py, PyAny>,
    q: &Bound<'py, PyAny>,
    r: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let a = read_matrix(a, "A", None, None)?;
    let n = a.nrows();
    if a.ncols() != n {
        return Err(PyValueError::new_err(format!(
            "`A` must be square, got {}x{}",
            n,
            a.ncols()
        )));
    }
    let b = read_matrix(b, "B", Some(n), None)?;
    let m = b.ncols();
    let q = read_matrix(q, "Q", Some(n), Some(n))?;
    let r = read_matrix(r, "R", Some(m), Some(m))?;
    let solution = fmpc::dare(&a, &b, &q, &r, 1e-12, 200).map_err(value_error)?;
    Ok(matrix_to_py(py, &solution.x))
}

fn status_name(status: Status) -> &'static str {
    match status {
        Status::Converged => "converged",
        Status::MaxIterations => "max_iterations",
        Status::LineSearchStalled => "line_search_stalled",
        Status::DegenerateBounds => "degenerate_bounds",
        Status::StateBoundsViolated => "state_bounds_violated",
        Status::Fallback => "fallback",
    }
}

/// Fast MPC (Wang & Boyd, thesis 2.1.2) of `x⁺ = A x + B u` over horizon `T`:
/// `Fmpc(A, B, Q, R, Qf, T, kappa, kmax, u_min, u_max, x_min=None, x_max=None,
/// embedding=None)`.
///
/// `.solve(x0, x_ref=None, u_ref=None, u_min=None, u_max=None)` returns
/// `dict(u0, x (T, n) = x_1…x_T, u (T, m), iterations, residual, status)`. References and bounds
/// are `(n,)`/`(m,)` for every stage or `(T, n)`/`(T, m)` per stage (stage t bounds `u_t` and
/// `x_{t+1}`). Consecutive solves warm-start from the previous one; `.reset()` forgets it.
///
/// `embedding` `E` `(n, k)`: the dynamics keep `x_t = E y_t + e` (as the formation model keeps
/// `x_f − x`), and the same problem is solved on the `k` states `y` (`fmpc::Reduced`, exact);
/// data and results stay `n`-sized. `ValueError` when the dynamics do not keep it.
#[pyclass(name = "Fmpc", module = "pyquad")]
pub struct PyFmpc {
    /// `Fmpc`, or `Reduced` with an embedding.
    solver: Box<dyn Solver<Dyn, Dyn, DynHorizon> + Send + Sync>,
    bounds: Bounds<Dyn, Dyn, DynHorizon>,
    reference: Reference<Dyn, Dyn, DynHorizon>,
    n: usize,
    m: usize,
    horizon: usize,
}

#[pymethods]
impl PyFmpc {
    #[new]
    #[pyo3(signature = (a, b, q, r, qf, t, kappa, kmax, u_min, u_max, x_min = None, x_max = None, embedding = None))]
    fn new(
        a: &Bound<'_, PyAny>,
        b: &Bound<'_, PyAny>,
        q: &Bound<'_, PyAny>,
        r: &Bound<'_, PyAny>,
        qf: &Bound<'_, PyAny>,
        t: usize,
        kappa: f64,
        kmax: usize,
        u_min: &Bound<'_, PyAny>,
        u_max: &Bound<'_, PyAny>,
        x_min: Option<&Bound<'_, PyAny>>,
        x_max: Option<&Bound<'_, PyAny>>,
        embedding: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let a = read_matrix(a, "A", None, None)?;
        let n = a.nrows();
        let b = read_matrix(b, "B", Some(n), None)?;
        let m = b.ncols();
        let q = read_matrix(q, "Q", Some(n), Some(n))?;
        let r = read_matrix(r, "R", Some(m), Some(m))?;
        let qf = read_matrix(qf, "Qf", Some(n), Some(n))?;
        if n == 0 || m == 0 {
            return Err(PyValueError::new_err(format!(
                "`A` and `B` must have at least one state and one input, got n = {n}, m = {m}"
            )));
        }
        if !(1..=MAX_HORIZON).contains(&t) {
            return Err(PyValueError::new_err(format!(
                "`T` must be 1 to {MAX_HORIZON}, got {t}"
            )));
        }
        let kappa = read_scalar(kappa, "kappa")?;
        let horizon = DynHorizon(t);
        let problem = Problem::new(a, b, q, r, qf, horizon).map_err(value_error)?;
        let settings = Settings::new(kappa, kmax);
        let solver: Box<dyn Solver<Dyn, Dyn, DynHorizon> + Send + Sync> = match embedding {
            None => Box::new(Fmpc::new(problem, settings).map_err(value_error)?),
            Some(e) => {
                let e = read_matrix(e, "embedding", Some(n), None)?;
                Box::new(Reduced::new(&problem, e, settings).map_err(value_error)?)
            }
        };
        let mut this = Self {
            solver,
            bounds: Bounds::inputs(horizon, DVector::zeros(m), DVector::zeros(m), Dyn(n)),
            reference: Reference::zero(horizon, Dyn(n), Dyn(m)),
            n,
            m,
            horizon: t,
        };
        this.set_bounds(Some(u_min), Some(u_max), x_min, x_max)?;
        Ok(this)
    }

    /// Solves from `x0`; see the class docstring.
    #[pyo3(signature = (x0, x_ref = None, u_ref = None, u_min = None, u_max = None))]
    fn solve<'py>(
        &mut self,
        py: Python<'py>,
        x0: &Bound<'py, PyAny>,
        x_ref: Option<&Bound<'py, PyAny>>,
        u_ref: Option<&Bound<'py, PyAny>>,
        u_min: Option<&Bound<'py, PyAny>>,
        u_max: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let (_, x0) = read_array(x0, "x0", &[Some(self.n)])?;
        let x0 = DVector::from_vec(x0);
        self.set_bounds(u_min, u_max, None, None)?;
        let xs = match x_ref {
            Some(obj) => read_stages(obj, "x_ref", self.horizon, self.n)?,
            None => vec![DVector::zeros(self.n); self.horizon],
        };
        let us = match u_ref {
            Some(obj) => read_stages(obj, "u_ref", self.horizon, self.m)?,
            None => vec![DVector::zeros(self.m); self.horizon],
        };
        for ((stage, x), u) in self.reference.stages.iter_mut().zip(xs).zip(us) {
            stage.x = x;
            stage.u = u;
        }
        let solution = self
            .solver
            .solve(&x0, &self.bounds, &self.reference)
            .map_err(value_error)?;
        let out = PyDict::new(py);
        out.set_item("u0", solution.u0.as_slice().to_vec().into_pyarray(py))?;
        out.set_item("x", stages_to_py(py, &solution.x))?;
        out.set_item("u", stages_to_py(py, &solution.u))?;
        out.set_item("iterations", solution.newton_steps)?;
        out.set_item("residual", solution.residual_norm)?;
        out.set_item("status", status_name(solution.status))?;
        Ok(out)
    }

    /// Forgets the warm start.
    fn reset(&mut self) {
        self.solver.reset();
    }

    /// `(n, m, T)`.
    #[getter]
    fn dims(&self) -> (usize, usize, usize) {
        (self.n, self.m, self.horizon)
    }
}

impl PyFmpc {
    /// Replaces the bounds that are given (others keep their values).
    fn set_bounds(
        &mut self,
        u_min: Option<&Bound<'_, PyAny>>,
        u_max: Option<&Bound<'_, PyAny>>,
        x_min: Option<&Bound<'_, PyAny>>,
        x_max: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<()> {
        let (t, n, m) = (self.horizon, self.n, self.m);
        let read = |obj: Option<&Bound<'_, PyAny>>, name: &str, width: usize| {
            obj.map(|o| read_stages(o, name, t, width)).transpose()
        };
        let (u_lo, u_hi, x_lo, x_hi) = (
            read(u_min, "u_min", m)?,
            read(u_max, "u_max", m)?,
            read(x_min, "x_min", n)?,
            read(x_max, "x_max", n)?,
        );
        for (k, stage) in self.bounds.stages.iter_mut().enumerate() {
            if let Some(v) = &u_lo {
                stage.u_min = v[k].clone();
            }
            if let Some(v) = &u_hi {
                stage.u_max = v[k].clone();
            }
            if let Some(v) = &x_lo {
                stage.x_min = v[k].clone();
            }
            if let Some(v) = &x_hi {
                stage.x_max = v[k].clone();
            }
            for i in 0..m {
                if stage.u_min[i] > stage.u_max[i] {
                    return Err(PyValueError::new_err(format!(
                        "`u_min` > `u_max` at stage {k}, input {i}"
                    )));
                }
            }
        }
        Ok(())
    }
}
