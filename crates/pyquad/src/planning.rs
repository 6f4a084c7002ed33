//! `pyquad.planner`: formation references, collision avoidance and the reference ramp (thesis 3.3).

use crate::{read_array, read_scalar};
use nalgebra::{Vector2, Vector3};
use numpy::IntoPyArray;
use planner::{
    AgentState, AvoidanceParams, AvoidanceState, DesiredDistances, FormationParams, Obstacle,
    RampParams,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

fn formation_n<const N: usize>(
    i: usize,
    positions: &[f64],
    distances: &[f64],
) -> planner::FormationReference {
    let points: [Vector2<f64>; N] =
        core::array::from_fn(|k| Vector2::new(positions[2 * k], positions[2 * k + 1]));
    let d: [[f64; N]; N] = core::array::from_fn(|r| core::array::from_fn(|c| distances[r * N + c]));
    planner::formation_reference(
        i,
        &points,
        &DesiredDistances::new(d),
        &FormationParams::default(),
    )
}

/// Formation reference of agent `i` (3.61)–(3.62), generalised to N agents:
/// `formation_reference(i, positions(N,2), distances) -> dict(point(2), reason, fallback_pairs, residual)`.
/// `distances` is an (N, N) matrix of desired pair distances or one number for a regular polygon.
/// Never NaN: degenerate geometry gives a defined point and says why in `reason`.
#[pyfunction]
pub fn formation_reference<'py>(
    py: Python<'py>,
    i: usize,
    positions: &Bound<'py, PyAny>,
    distances: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyDict>> {
    let (shape, positions) = read_array(positions, "positions", &[None, Some(2)])?;
    let n = shape[0];
    // (before the distances: a scalar side builds an n × n table)
    if !(3..=6).contains(&n) {
        return Err(PyValueError::new_err(format!(
            "pyquad supports 3 to 6 agents, got {n}"
        )));
    }
    if i >= n {
        return Err(PyValueError::new_err(format!(
            "`i` = {i} but there are {n} agents"
        )));
    }
    let distances = match distances.extract::<f64>() {
        Ok(side) => {
            let side = read_scalar(side, "distances")?;
            // Regular polygon: pair distances from the polygon's own geometry.
            let radius = side / (2.0 * (core::f64::consts::PI / n as f64).sin());
            let corner = |k: usize| {
                let a = 2.0 * core::f64::consts::PI * k as f64 / n as f64;
                Vector2::new(radius * a.cos(), radius * a.sin())
            };
            (0..n * n)
                .map(|rc| (corner(rc / n) - corner(rc % n)).norm())
                .collect()
        }
        Err(_) => read_array(distances, "distances", &[Some(n), Some(n)])?.1,
    };
    let reference = match n {
        3 => formation_n::<3>(i, &positions, &distances),
        4 => formation_n::<4>(i, &positions, &distances),
        5 => formation_n::<5>(i, &positions, &distances),
        6 => formation_n::<6>(i, &positions, &distances),
        n => {
            return Err(PyValueError::new_err(format!(
                "pyquad supports 3 to 6 agents, got {n}"
            )));
        }
    };
    let out = PyDict::new(py);
    out.set_item(
        "point",
        reference.point.as_slice().to_vec().into_pyarray(py),
    )?;
    out.set_item("reason", format!("{:?}", reference.reason))?;
    out.set_item("fallback_pairs", reference.fallback_pairs)?;
    out.set_item("residual", reference.residual)?;
    Ok(out)
}

/// Obstacle and inter-vehicle collision avoidance of one agent (3.65)–(3.67), with the latched
/// IVCA priority kept between calls:
/// `Avoidance(r_obs=0.5, r_obs_lim=0.8, step=0.2, speed_tolerance=0.1)` then
/// `.reference(position(2), velocity(2), target(2), obstacles(k,2), velocities=None (k,2),
/// ids=None (k,), agents=None (k,) bool, agent_id=0) -> dict(point, mode, reason, obstacle)`.
#[pyclass(name = "Avoidance", module = "pyquad.planner")]
pub struct PyAvoidance {
    state: AvoidanceState<8>,
    params: AvoidanceParams,
}

#[pymethods]
impl PyAvoidance {
    #[new]
    #[pyo3(signature = (r_obs = 0.5, r_obs_lim = 0.8, step = 0.2, speed_tolerance = 0.1))]
    fn new(r_obs: f64, r_obs_lim: f64, step: f64, speed_tolerance: f64) -> PyResult<Self> {
        for (v, name) in [
            (r_obs, "r_obs"),
            (r_obs_lim, "r_obs_lim"),
            (step, "step"),
            (speed_tolerance, "speed_tolerance"),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(PyValueError::new_err(format!(
                    "`{name}` must be finite and positive, got {v}"
                )));
            }
        }
        if r_obs_lim <= r_obs {
            return Err(PyValueError::new_err("`r_obs_lim` must exceed `r_obs`"));
        }
        let params = AvoidanceParams {
            r_obs,
            r_obs_lim,
            step,
            speed_tolerance,
            ..AvoidanceParams::default()
        };
        Ok(Self {
            state: AvoidanceState::new(),
            params,
        })
    }

    #[pyo3(signature = (position, velocity, target, obstacles, velocities = None, ids = None, agents = None, agent_id = 0))]
    fn reference<'py>(
        &mut self,
        py: Python<'py>,
        position: &Bound<'py, PyAny>,
        velocity: &Bound<'py, PyAny>,
        target: &Bound<'py, PyAny>,
        obstacles: &Bound<'py, PyAny>,
        velocities: Option<&Bound<'py, PyAny>>,
        ids: Option<Vec<u32>>,
        agents: Option<Vec<bool>>,
        agent_id: u32,
    ) -> PyResult<Bound<'py, PyDict>> {
        let xy = |obj: &Bound<'py, PyAny>, name: &str| -> PyResult<Vector2<f64>> {
            let (_, v) = read_array(obj, name, &[Some(2)])?;
            Ok(Vector2::new(v[0], v[1]))
        };
        let agent = AgentState {
            id: agent_id,
            position: xy(position, "position")?,
            velocity: xy(velocity, "velocity")?,
        };
        let target = xy(target, "target")?;
        let (shape, points) = read_array(obstacles, "obstacles", &[None, Some(2)])?;
        let k = shape[0];
        let speeds = match velocities {
            Some(v) => read_array(v, "velocities", &[Some(k), Some(2)])?.1,
            None => vec![0.0; 2 * k],
        };
        if ids.as_ref().is_some_and(|v| v.len() != k)
            || agents.as_ref().is_some_and(|v| v.len() != k)
        {
            return Err(PyValueError::new_err(
                "`ids` and `agents` must have one entry per obstacle",
            ));
        }
        if k > 16 {
            return Err(PyValueError::new_err(format!(
                "at most 16 obstacles per call, got {k}"
            )));
        }
        let mut list = [Obstacle::fixed(0, Vector2::zeros()); 16];
        for j in 0..k {
            let p = Vector2::new(points[2 * j], points[2 * j + 1]);
            let id = ids.as_ref().map_or(j as u32, |v| v[j]);
            list[j] = if agents.as_ref().is_some_and(|a| a[j]) {
                Obstacle::agent(id, p, Vector2::new(speeds[2 * j], speeds[2 * j + 1]))
            } else {
                Obstacle::fixed(id, p)
            };
        }
        let r = self
            .state
            .reference(&agent, &target, &list[..k], &self.params);
        let out = PyDict::new(py);
        out.set_item("point", r.point.as_slice().to_vec().into_pyarray(py))?;
        out.set_item("mode", format!("{:?}", r.mode))?;
        out.set_item("reason", format!("{:?}", r.reason))?;
        out.set_item("obstacle", r.obstacle)?;
        Ok(out)
    }
}

/// Reference ramp (3.68): `ramp(estimate(2 or 3), target, alpha=0.2) -> ndarray`.
#[pyfunction]
#[pyo3(signature = (estimate, target, alpha = RampParams::DEFAULT_ALPHA))]
pub fn ramp<'py>(
    py: Python<'py>,
    estimate: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    alpha: f64,
) -> PyResult<Bound<'py, numpy::PyArray1<f64>>> {
    let alpha = read_scalar(alpha, "alpha")?;
    let (shape, x) = read_array(estimate, "estimate", &[None])?;
    let (_, t) = read_array(target, "target", &[Some(shape[0])])?;
    let params = RampParams { alpha };
    let out = match shape[0] {
        2 => planner::ramp(
            &Vector2::new(x[0], x[1]),
            &Vector2::new(t[0], t[1]),
            &params,
        )
        .reference
        .as_slice()
        .to_vec(),
        3 => planner::ramp(
            &Vector3::new(x[0], x[1], x[2]),
            &Vector3::new(t[0], t[1], t[2]),
            &params,
        )
        .reference
        .as_slice()
        .to_vec(),
        n => {
            return Err(PyValueError::new_err(format!(
                "`estimate` must have 2 or 3 entries, got {n}"
            )));
        }
    };
    Ok(out.into_pyarray(py))
}
