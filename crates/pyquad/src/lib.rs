//! The Python module `pyquad` (native part `pyquad._pyquad`): numpy in, numpy out.
//!
//! Every array argument is converted with `numpy.asarray(..., float64)` and checked for shape and
//! finiteness here, at the boundary; errors are `ValueError`s naming the argument.

mod estimation;
mod log;
mod planning;
mod simulation;
mod solver;

use model::payload::{self, IkLimits, Payload, PayloadPose};
use model::{Input, Params, State};
use nalgebra::Vector3;
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArrayDyn};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Reads `obj` as a float64 array of the given shape (`None` = any length on that axis), in
/// row-major order, refusing non-finite values.
pub(crate) fn read_array(
    obj: &Bound<'_, PyAny>,
    name: &str,
    shape: &[Option<usize>],
) -> PyResult<(Vec<usize>, Vec<f64>)> {
    read_array_with(obj, name, shape, false)
}

/// As [`read_array`]; `allow_infinite` accepts ±inf (bounds), never NaN.
pub(crate) fn read_array_with(
    obj: &Bound<'_, PyAny>,
    name: &str,
    shape: &[Option<usize>],
    allow_infinite: bool,
) -> PyResult<(Vec<usize>, Vec<f64>)> {
    let numpy = obj.py().import("numpy")?;
    let converted = numpy
        .call_method1("asarray", (obj, "float64"))
        .map_err(|e| PyValueError::new_err(format!("`{name}` must be an array of numbers: {e}")))?;
    let array: PyReadonlyArrayDyn<'_, f64> = converted.extract()?;
    let view = array.as_array();
    let actual = view.shape().to_vec();
    let fits = actual.len() == shape.len()
        && actual
            .iter()
            .zip(shape)
            .all(|(a, s)| s.is_none_or(|s| s == *a));
    if !fits {
        let expected: Vec<String> = shape
            .iter()
            .map(|s| s.map_or("N".to_string(), |s| s.to_string()))
            .collect();
        return Err(PyValueError::new_err(format!(
            "`{name}` must have shape ({}), got {actual:?}",
            expected.join(", ")
        )));
    }
    let data: Vec<f64> = view.iter().copied().collect();
    if let Some(index) = data
        .iter()
        .position(|v| v.is_nan() || (!allow_infinite && v.is_infinite()))
    {
        return Err(PyValueError::new_err(format!(
            "`{name}` has a non-finite value at flat index {index}"
        )));
    }
    Ok((actual, data))
}

pub(crate) fn read_vector<const N: usize>(
    obj: &Bound<'_, PyAny>,
    name: &str,
) -> PyResult<nalgebra::SVector<f64, N>> {
    let (_, data) = read_array(obj, name, &[Some(N)])?;
    Ok(nalgebra::SVector::from_column_slice(&data))
}

pub(crate) fn read_scalar(value: f64, name: &str) -> PyResult<f64> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(PyValueError::new_err(format!(
            "`{name}` must be finite, got {value}"
        )))
    }
}

pub(crate) fn params_or_default(params: Option<&Bound<'_, PyParams>>) -> Params {
    params.map_or_else(Params::default, |p| p.get().inner)
}

/// A pair of numpy arrays returned to Python.
type ArrayPair<'py, A, B> = (Bound<'py, A>, Bound<'py, B>);

pub(crate) fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// Physical parameters of a quadcopter (thesis 3.6), validated.
///
/// `Params(**overrides)` starts from the defaults; `Params.default()`, `Params.from_toml(text)`
/// and `Params.from_files(*paths)` (later files override earlier ones) as in Rust. Fields read
/// as attributes: `Params.default().mass`.
#[pyclass(name = "Params", module = "pyquad", frozen, eq)]
#[derive(Clone, PartialEq)]
pub(crate) struct PyParams {
    inner: Params,
}

#[pymethods]
impl PyParams {
    #[new]
    #[pyo3(signature = (**overrides))]
    fn new(overrides: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        Self {
            inner: Params::default(),
        }
        .replace(overrides)
    }

    /// The thesis defaults.
    #[staticmethod]
    fn default() -> Self {
        Self {
            inner: Params::default(),
        }
    }

    /// Parses one complete TOML parameter file given as text.
    #[staticmethod]
    fn from_toml(text: &str) -> PyResult<Self> {
        Params::from_toml_str(text)
            .map(|inner| Self { inner })
            .map_err(value_error)
    }

    /// Loads layered parameter files (fleet → type → vehicle).
    #[staticmethod]
    #[pyo3(signature = (*paths))]
    fn from_files(paths: Vec<String>) -> PyResult<Self> {
        Params::from_files(&paths)
            .map(|inner| Self { inner })
            .map_err(value_error)
    }

    /// A copy with some fields changed, validated.
    #[pyo3(signature = (**overrides))]
    fn replace(&self, overrides: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let mut inner = self.inner;
        if let Some(overrides) = overrides {
            for (key, value) in overrides.iter() {
                let key: String = key.extract()?;
                let slot = inner
                    .field_mut(&key)
                    .ok_or_else(|| PyValueError::new_err(format!("unknown parameter `{key}`")))?;
                *slot = value.extract::<f64>().map_err(|_| {
                    PyValueError::new_err(format!("parameter `{key}` must be a number"))
                })?;
            }
        }
        inner.validate().map_err(value_error)?;
        Ok(Self { inner })
    }

    /// The fields as a dict.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let dict = PyDict::new(py);
        for (name, value) in self.inner.fields() {
            dict.set_item(name, value)?;
        }
        Ok(dict)
    }

    /// The parameters as a complete TOML file.
    fn to_toml(&self) -> String {
        self.inner.to_toml_string()
    }

    /// Field names.
    #[staticmethod]
    fn field_names() -> Vec<&'static str> {
        Params::default().fields().map(|(name, _)| name).to_vec()
    }

    /// PWM that holds the vehicle in hover (3.59).
    #[getter]
    fn hover_pwm(&self) -> f64 {
        self.inner.hover_pwm()
    }

    fn __getattr__(&self, name: &str) -> PyResult<f64> {
        self.inner
            .fields()
            .iter()
            .find(|(field, _)| *field == name)
            .map(|(_, value)| *value)
            .ok_or_else(|| {
                pyo3::exceptions::PyAttributeError::new_err(format!("Params has no field `{name}`"))
            })
    }

    fn __dir__(&self) -> Vec<&'static str> {
        let mut names = Self::field_names();
        names.extend([
            "replace",
            "to_dict",
            "to_toml",
            "hover_pwm",
            "default",
            "from_toml",
            "from_files",
            "field_names",
        ]);
        names
    }

    fn __repr__(&self) -> String {
        let fields: Vec<String> = self
            .inner
            .fields()
            .iter()
            .map(|(n, v)| format!("{n}={v}"))
            .collect();
        format!("Params({})", fields.join(", "))
    }
}

/// State derivative (3.11)–(3.22): `dynamics(x(12), u(4), d(3)=None, params=None) -> ndarray(12)`.
/// `u = [T, tau_roll, tau_pitch, tau_yaw]`, `d` an external world-frame force in N.
#[pyfunction]
#[pyo3(signature = (x, u, d = None, params = None))]
fn dynamics<'py>(
    py: Python<'py>,
    x: &Bound<'py, PyAny>,
    u: &Bound<'py, PyAny>,
    d: Option<&Bound<'py, PyAny>>,
    params: Option<&Bound<'py, PyParams>>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let x: State = read_vector(x, "x")?;
    let u: Input = read_vector(u, "u")?;
    let d: Vector3<f64> = d
        .map(|d| read_vector(d, "d"))
        .transpose()?
        .unwrap_or_else(Vector3::zeros);
    let dx = model::dynamics::derivative(&params_or_default(params), &x, &u, &d);
    Ok(dx.as_slice().to_vec().into_pyarray(py))
}

fn matrix_to_py<'py, const R: usize, const C: usize>(
    py: Python<'py>,
    m: &nalgebra::SMatrix<f64, R, C>,
) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((R, C), |(i, j)| m[(i, j)]).into_pyarray(py)
}

/// Analytic Jacobians `(A(12,12), B(12,4))` of [`dynamics`] at `(x, u)`.
#[pyfunction]
#[pyo3(signature = (x, u, params = None))]
fn jacobians<'py>(
    py: Python<'py>,
    x: &Bound<'py, PyAny>,
    u: &Bound<'py, PyAny>,
    params: Option<&Bound<'py, PyParams>>,
) -> PyResult<ArrayPair<'py, PyArray2<f64>, PyArray2<f64>>> {
    let x: State = read_vector(x, "x")?;
    let u: Input = read_vector(u, "u")?;
    let (a, b) = model::dynamics::jacobians(&params_or_default(params), &x, &u);
    Ok((matrix_to_py(py, &a), matrix_to_py(py, &b)))
}

/// Mixer (3.10)/(3.57): `mixer(u_phys(4), params=None) -> (pwm(4), clipped(4) bool)`.
#[pyfunction]
#[pyo3(signature = (u_phys, params = None))]
fn mixer<'py>(
    py: Python<'py>,
    u_phys: &Bound<'py, PyAny>,
    params: Option<&Bound<'py, PyParams>>,
) -> PyResult<ArrayPair<'py, PyArray1<f64>, PyArray1<bool>>> {
    let u: Input = read_vector(u_phys, "u_phys")?;
    let out = model::mixer::mix(&params_or_default(params), &u);
    Ok((
        out.pwm.as_slice().to_vec().into_pyarray(py),
        out.clipped.to_vec().into_pyarray(py),
    ))
}

/// Thrust and torques (3.9): `thrust_torque(pwm(4), params=None) -> [T, tau_roll, tau_pitch, tau_yaw]`.
#[pyfunction]
#[pyo3(signature = (pwm, params = None))]
fn thrust_torque<'py>(
    py: Python<'py>,
    pwm: &Bound<'py, PyAny>,
    params: Option<&Bound<'py, PyParams>>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let pwm: model::Pwm = read_vector(pwm, "pwm")?;
    Ok(
        model::mixer::thrust_torque(&params_or_default(params), &pwm)
            .as_slice()
            .to_vec()
            .into_pyarray(py),
    )
}

/// Hover PWM (3.59) in percent.
#[pyfunction]
#[pyo3(signature = (params = None))]
fn hover_pwm(params: Option<&Bound<'_, PyParams>>) -> f64 {
    params_or_default(params).hover_pwm()
}

/// Runs `$body` with `N` bound to the agent count `$n` (3 to 6).
macro_rules! with_agents {
    ($n:expr, $body:ident ( $($arg:expr),* )) => {
        match $n {
            3 => $body::<3>($($arg),*),
            4 => $body::<4>($($arg),*),
            5 => $body::<5>($($arg),*),
            6 => $body::<6>($($arg),*),
            n => Err(PyValueError::new_err(format!("pyquad supports 3 to 6 agents, got {n}"))),
        }
    };
}

fn points<const N: usize>(flat: &[f64]) -> [Vector3<f64>; N] {
    core::array::from_fn(|i| Vector3::new(flat[3 * i], flat[3 * i + 1], flat[3 * i + 2]))
}

fn points_to_py<'py>(py: Python<'py>, points: &[Vector3<f64>]) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((points.len(), 3), |(i, j)| points[i][j]).into_pyarray(py)
}

fn tensions_n<const N: usize>(
    attach: &[f64],
    agents: &[f64],
    com: Option<Vector3<f64>>,
    mass: f64,
    gravity: f64,
    tolerance: f64,
) -> PyResult<Vec<f64>> {
    let attach = points::<N>(attach);
    let com = com.unwrap_or_else(|| attach.iter().sum::<Vector3<f64>>() / N as f64);
    payload::tensions(
        &attach,
        &points::<N>(agents),
        &com,
        mass,
        gravity,
        tolerance,
    )
    .map(|eq| eq.tensions.to_vec())
    .map_err(value_error)
}

/// Tether tensions λ ≥ 0 that hold a payload (3.27).
///
/// `tensions(attach_points(N,3), agents(N,3), payload_mass, com=None, gravity=9.81,
/// tolerance=1e-2) -> ndarray(N)`: attachment points and agents in the world frame, moments about
/// `com` (default: the centroid of the attachment points). Raises `ValueError` when no λ ≥ 0
/// balances gravity within `tolerance · m g`.
#[pyfunction]
#[pyo3(signature = (attach_points, agents, payload_mass, com = None, gravity = 9.81, tolerance = 1e-2))]
fn tensions<'py>(
    py: Python<'py>,
    attach_points: &Bound<'py, PyAny>,
    agents: &Bound<'py, PyAny>,
    payload_mass: f64,
    com: Option<&Bound<'py, PyAny>>,
    gravity: f64,
    tolerance: f64,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let (shape, attach) = read_array(attach_points, "attach_points", &[None, Some(3)])?;
    let (_, agents) = read_array(agents, "agents", &[Some(shape[0]), Some(3)])?;
    let com = com.map(|c| read_vector::<3>(c, "com")).transpose()?;
    let mass = read_scalar(payload_mass, "payload_mass")?;
    let gravity = read_scalar(gravity, "gravity")?;
    let tolerance = read_scalar(tolerance, "tolerance")?;
    let lambda = with_agents!(
        shape[0],
        tensions_n(&attach, &agents, com, mass, gravity, tolerance)
    )?;
    Ok(lambda.into_pyarray(py))
}

fn pose_from(
    position: Option<&Bound<'_, PyAny>>,
    orientation: Option<&Bound<'_, PyAny>>,
) -> PyResult<PayloadPose> {
    let position = position
        .map(|p| read_vector::<3>(p, "position"))
        .transpose()?
        .unwrap_or_else(Vector3::zeros);
    let o = orientation
        .map(|o| read_vector::<3>(o, "orientation"))
        .transpose()?
        .unwrap_or_else(Vector3::zeros);
    Ok(PayloadPose {
        position,
        roll: o[0],
        pitch: o[1],
        yaw: o[2],
    })
}

struct IkResult {
    agents: Vec<Vector3<f64>>,
    attachment_points: Vec<Vector3<f64>>,
    tensions: Vec<f64>,
    residual: f64,
}

fn ik_n<const N: usize>(
    attachments: &[f64],
    lengths: &[f64],
    mass: f64,
    pose: &PayloadPose,
    gravity: f64,
    limits: &IkLimits,
) -> PyResult<IkResult> {
    let payload = Payload::<N>::new(
        mass,
        points::<N>(attachments),
        core::array::from_fn(|i| lengths[i]),
    )
    .map_err(value_error)?;
    let c = payload
        .inverse_kinematics(pose, gravity, limits)
        .map_err(value_error)?;
    Ok(IkResult {
        agents: c.agents.to_vec(),
        attachment_points: payload.attachment_points(pose).to_vec(),
        tensions: c.tensions.to_vec(),
        residual: c.residual,
    })
}

/// Agent positions that hold a payload at a pose (3.27)–(3.35).
///
/// `inverse_kinematics(attachments(N,3), payload_mass, position=(0,0,0), orientation=(0,0,0),
/// tether_lengths=1.0, altitude=None, tension_spread_max=None, tension_max=None,
/// altitude_spread_max=None, gravity=9.81) -> dict(agents(N,3), tensions(N), residual,
/// attachment_points(N,3))`. `attachments` are in the payload frame relative to its centre of
/// mass; `orientation` is (roll, pitch, yaw). Without `altitude` the tethers are as vertical as
/// equilibrium allows (equal tensions for a centred payload); with it, every agent is put at that
/// altitude (3.35). Limits (3.32)–(3.34) raise `ValueError` when violated.
#[pyfunction]
#[pyo3(signature = (attachments, payload_mass, position = None, orientation = None, tether_lengths = None,
    altitude = None, tension_spread_max = None, tension_max = None, altitude_spread_max = None, gravity = 9.81))]
fn inverse_kinematics<'py>(
    py: Python<'py>,
    attachments: &Bound<'py, PyAny>,
    payload_mass: f64,
    position: Option<&Bound<'py, PyAny>>,
    orientation: Option<&Bound<'py, PyAny>>,
    tether_lengths: Option<&Bound<'py, PyAny>>,
    altitude: Option<f64>,
    tension_spread_max: Option<f64>,
    tension_max: Option<f64>,
    altitude_spread_max: Option<f64>,
    gravity: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let (shape, attach) = read_array(attachments, "attachments", &[None, Some(3)])?;
    let n = shape[0];
    let lengths = match tether_lengths {
        None => vec![1.0; n],
        Some(obj) => match obj.extract::<f64>() {
            Ok(l) => vec![read_scalar(l, "tether_lengths")?; n],
            Err(_) => read_array(obj, "tether_lengths", &[Some(n)])?.1,
        },
    };
    let pose = pose_from(position, orientation)?;
    let opt = |v: Option<f64>, name: &str| v.map(|v| read_scalar(v, name)).transpose();
    let limits = IkLimits {
        altitude: opt(altitude, "altitude")?,
        tension_spread_max: opt(tension_spread_max, "tension_spread_max")?,
        tension_max: opt(tension_max, "tension_max")?,
        altitude_spread_max: opt(altitude_spread_max, "altitude_spread_max")?,
    };
    let mass = read_scalar(payload_mass, "payload_mass")?;
    let gravity = read_scalar(gravity, "gravity")?;
    let result = with_agents!(n, ik_n(&attach, &lengths, mass, &pose, gravity, &limits))?;
    let dict = PyDict::new(py);
    dict.set_item("agents", points_to_py(py, &result.agents))?;
    dict.set_item(
        "attachment_points",
        points_to_py(py, &result.attachment_points),
    )?;
    dict.set_item("tensions", result.tensions.into_pyarray(py))?;
    dict.set_item("residual", result.residual)?;
    Ok(dict)
}

fn attachment_points_n<const N: usize>(
    attachments: &[f64],
    pose: &PayloadPose,
) -> PyResult<Vec<Vector3<f64>>> {
    let payload = Payload::<N> {
        mass: 1.0,
        attachments: points::<N>(attachments),
        tether_lengths: [1.0; N],
    };
    Ok(payload.attachment_points(pose).to_vec())
}

/// World attachment points (3.24): `attachment_points(attachments(N,3), position=None, orientation=None)`.
#[pyfunction]
#[pyo3(signature = (attachments, position = None, orientation = None))]
fn attachment_points<'py>(
    py: Python<'py>,
    attachments: &Bound<'py, PyAny>,
    position: Option<&Bound<'py, PyAny>>,
    orientation: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (shape, attach) = read_array(attachments, "attachments", &[None, Some(3)])?;
    let pose = pose_from(position, orientation)?;
    let points = with_agents!(shape[0], attachment_points_n(&attach, &pose))?;
    Ok(points_to_py(py, &points))
}

/// Force of a tether on its agent (3.36): `tether_force(agent(3), attachment(3), tension) -> (3)`.
#[pyfunction]
fn tether_force<'py>(
    py: Python<'py>,
    agent: &Bound<'py, PyAny>,
    attachment: &Bound<'py, PyAny>,
    tension: f64,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let agent = read_vector::<3>(agent, "agent")?;
    let attachment = read_vector::<3>(attachment, "attachment")?;
    let tension = read_scalar(tension, "tension")?;
    Ok(payload::tether_force_on_agent(&agent, &attachment, tension)
        .as_slice()
        .to_vec()
        .into_pyarray(py))
}

/// The native module.
#[pymodule]
fn _pyquad(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<PyParams>()?;

    let model = PyModule::new(py, "_model")?;
    model.add_function(wrap_pyfunction!(dynamics, &model)?)?;
    model.add_function(wrap_pyfunction!(jacobians, &model)?)?;
    model.add_function(wrap_pyfunction!(mixer, &model)?)?;
    model.add_function(wrap_pyfunction!(thrust_torque, &model)?)?;
    model.add_function(wrap_pyfunction!(hover_pwm, &model)?)?;
    m.add_submodule(&model)?;

    let payload = PyModule::new(py, "_payload")?;
    payload.add_function(wrap_pyfunction!(tensions, &payload)?)?;
    payload.add_function(wrap_pyfunction!(inverse_kinematics, &payload)?)?;
    payload.add_function(wrap_pyfunction!(attachment_points, &payload)?)?;
    payload.add_function(wrap_pyfunction!(tether_force, &payload)?)?;
    m.add_submodule(&payload)?;

    m.add_function(wrap_pyfunction!(solver::py_dare, m)?)?;
    m.add_class::<estimation::PyMadgwick>()?;
    m.add_class::<estimation::PyPositionKf>()?;
    m.add_class::<estimation::PyEkf>()?;
    m.add_function(wrap_pyfunction!(estimation::quat_to_euler, m)?)?;
    m.add_function(wrap_pyfunction!(estimation::multilaterate, m)?)?;
    m.add_function(wrap_pyfunction!(estimation::identify_inertia, m)?)?;
    m.add_function(wrap_pyfunction!(estimation::position_floor, m)?)?;
    m.add_function(wrap_pyfunction!(estimation::fix_noise_std, m)?)?;
    m.add_class::<solver::PyFmpc>()?;

    let planner = PyModule::new(py, "_planner")?;
    planner.add_function(wrap_pyfunction!(planning::formation_reference, &planner)?)?;
    planner.add_function(wrap_pyfunction!(planning::ramp, &planner)?)?;
    planner.add_class::<planning::PyAvoidance>()?;
    m.add_submodule(&planner)?;

    let sim = PyModule::new(py, "_sim")?;
    sim.add_function(wrap_pyfunction!(simulation::run, &sim)?)?;
    sim.add_function(wrap_pyfunction!(simulation::scenarios, &sim)?)?;
    m.add_submodule(&sim)?;

    m.add_submodule(&log::module(py)?)?;
    Ok(())
}
