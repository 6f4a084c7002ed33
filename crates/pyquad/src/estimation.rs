//! Estimators from Python (thesis 2.2, 3.4–3.6, 4.2.1): Madgwick, position KF, EKF,
//! multilateration, identification.

use crate::{PyParams, params_or_default, read_array, read_scalar, read_vector, value_error};
use estimator::{
    CaKf, CvKf, DecoupledEkf, Ekf15, EkfSettings, Madgwick, MadgwickSettings, Measurement,
    Quaternion,
};
use model::{Input, State};
use nalgebra::Vector3;
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

fn quaternion_vec(q: &Quaternion) -> Vec<f64> {
    vec![q.w, q.x, q.y, q.z]
}

/// Madgwick IMU filter (3.76)–(3.80): `Madgwick(beta=0.05, dt=0.01, q0=None)`; `.update(gyr, acc)
/// -> q` and `.run(gyr(N,3), acc(N,3)) -> (N,4)`, quaternions (w, x, y, z), body → world. A zero
/// acceleration skips the correction; NaN input raises `ValueError` and leaves the filter unchanged.
#[pyclass(name = "Madgwick", module = "pyquad")]
pub struct PyMadgwick {
    filter: Madgwick,
}

#[pymethods]
impl PyMadgwick {
    #[new]
    #[pyo3(signature = (beta = 0.05, dt = 0.01, q0 = None))]
    fn new(beta: f64, dt: f64, q0: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        let mut filter = Madgwick::new(MadgwickSettings { beta, dt }).map_err(value_error)?;
        if let Some(q0) = q0 {
            let q: nalgebra::SVector<f64, 4> = read_vector(q0, "q0")?;
            let norm = q.norm();
            if !(norm > 0.0) {
                return Err(PyValueError::new_err("`q0` must be a non-zero quaternion"));
            }
            filter.q = Quaternion {
                w: q[0] / norm,
                x: q[1] / norm,
                y: q[2] / norm,
                z: q[3] / norm,
            };
        }
        Ok(Self { filter })
    }

    /// One update with gyro \[rad/s\] and accelerometer (any unit) samples; returns q.
    fn update<'py>(
        &mut self,
        py: Python<'py>,
        gyr: &Bound<'py, PyAny>,
        acc: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let gyr: Vector3<f64> = read_vector(gyr, "gyr")?;
        let acc: Vector3<f64> = read_vector(acc, "acc")?;
        self.filter.update_imu(&gyr, &acc).map_err(value_error)?;
        Ok(quaternion_vec(&self.filter.q).into_pyarray(py))
    }

    /// Runs over N samples; returns the (N, 4) quaternions after each.
    fn run<'py>(
        &mut self,
        py: Python<'py>,
        gyr: &Bound<'py, PyAny>,
        acc: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let (shape, g) = read_array(gyr, "gyr", &[None, Some(3)])?;
        let (_, a) = read_array(acc, "acc", &[Some(shape[0]), Some(3)])?;
        let n = shape[0];
        let mut out = Array2::zeros((n, 4));
        for k in 0..n {
            let gk = Vector3::new(g[3 * k], g[3 * k + 1], g[3 * k + 2]);
            let ak = Vector3::new(a[3 * k], a[3 * k + 1], a[3 * k + 2]);
            self.filter.update_imu(&gk, &ak).map_err(value_error)?;
            let q = quaternion_vec(&self.filter.q);
            for j in 0..4 {
                out[(k, j)] = q[j];
            }
        }
        Ok(out.into_pyarray(py))
    }

    /// The current quaternion (w, x, y, z).
    #[getter]
    fn q<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        quaternion_vec(&self.filter.q).into_pyarray(py)
    }
}

/// Z-Y-X Euler angles `(roll, pitch, yaw)` of a quaternion (w, x, y, z), (3.81).
#[pyfunction]
pub fn quat_to_euler(q: &Bound<'_, PyAny>) -> PyResult<(f64, f64, f64)> {
    let q: nalgebra::SVector<f64, 4> = read_vector(q, "q")?;
    let norm = q.norm();
    if !(norm > 0.0) {
        return Err(PyValueError::new_err("`q` must be a non-zero quaternion"));
    }
    Ok(Quaternion {
        w: q[0] / norm,
        x: q[1] / norm,
        y: q[2] / norm,
        z: q[3] / norm,
    }
    .to_euler_zyx())
}

enum PositionFilter {
    Cv(Box<CvKf>),
    Ca(Box<CaKf>),
}

impl PositionFilter {
    fn new(
        constant_acceleration: bool,
        dt: f64,
        q: f64,
        r: Vector3<f64>,
        p0: Vector3<f64>,
    ) -> Self {
        if constant_acceleration {
            Self::Ca(Box::new(CaKf::constant_acceleration(dt, q, r, p0)))
        } else {
            Self::Cv(Box::new(CvKf::constant_velocity(dt, q, r, p0)))
        }
    }
}

/// Linear KF on 3-D position fixes (4.2.1): `PositionKf(model="cv"|"ca", dt=0.1, q=0.05, r=0.01,
/// p0=None)` with `r` a variance or three; `.step(z_or_None) -> state` (position,
/// velocity[, acceleration]). The filter starts at `p0` (position variance `r`), or at the
/// first fix when `p0` is None (a `step(None)` before any fix then raises `ValueError`).
/// `None` predicts only (2.10); outliers beyond the χ² gate are rejected and counted
/// (`.rejected`).
#[pyclass(name = "PositionKf", module = "pyquad", unsendable)]
pub struct PyPositionKf {
    /// None until the first fix when no `p0` was given.
    filter: Option<PositionFilter>,
    constant_acceleration: bool,
    dt: f64,
    q: f64,
    r: Vector3<f64>,
}

#[pymethods]
impl PyPositionKf {
    #[new]
    #[pyo3(signature = (model = "ca", dt = 0.1, q = 0.05, r = None, p0 = None))]
    fn new(
        model: &str,
        dt: f64,
        q: f64,
        r: Option<&Bound<'_, PyAny>>,
        p0: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let dt = read_scalar(dt, "dt")?;
        let q = read_scalar(q, "q")?;
        if !(dt > 0.0 && q > 0.0) {
            return Err(PyValueError::new_err("`dt` and `q` must be positive"));
        }
        let r = match r {
            None => Vector3::new(0.0105, 0.0066, 0.0105),
            Some(obj) => match obj.extract::<f64>() {
                Ok(v) => Vector3::repeat(read_scalar(v, "r")?),
                Err(_) => read_vector(obj, "r")?,
            },
        };
        if r.iter().any(|v| !(*v > 0.0)) {
            return Err(PyValueError::new_err("`r` must be positive"));
        }
        let constant_acceleration = match model {
            "cv" => false,
            "ca" => true,
            other => {
                return Err(PyValueError::new_err(format!(
                    "`model` must be \"cv\" or \"ca\", got {other:?}"
                )));
            }
        };
        let p0: Option<Vector3<f64>> = p0.map(|p| read_vector(p, "p0")).transpose()?;
        Ok(Self {
            filter: p0.map(|p0| PositionFilter::new(constant_acceleration, dt, q, r, p0)),
            constant_acceleration,
            dt,
            q,
            r,
        })
    }

    #[pyo3(signature = (z = None))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        z: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let z: Option<Vector3<f64>> = z.map(|z| read_vector(z, "z")).transpose()?;
        let filter = match (&mut self.filter, z) {
            (Some(filter), _) => filter,
            (None, Some(first)) => self.filter.insert(PositionFilter::new(
                self.constant_acceleration,
                self.dt,
                self.q,
                self.r,
                first,
            )),
            (None, None) => {
                return Err(PyValueError::new_err(
                    "no position yet: give `p0` or a first fix",
                ));
            }
        };
        let state = match filter {
            PositionFilter::Cv(f) => {
                f.step(z.as_ref()).map_err(value_error)?;
                f.x.as_slice().to_vec()
            }
            PositionFilter::Ca(f) => {
                f.step(z.as_ref()).map_err(value_error)?;
                f.x.as_slice().to_vec()
            }
        };
        Ok(state.into_pyarray(py))
    }

    /// Fixes rejected by the χ² gate.
    #[getter]
    fn rejected(&self) -> u64 {
        match &self.filter {
            Some(PositionFilter::Cv(f)) => u64::from(f.stats.gated),
            Some(PositionFilter::Ca(f)) => u64::from(f.stats.gated),
            None => 0,
        }
    }
}

enum EkfKind {
    Full(Box<Ekf15>),
    Decoupled(Box<DecoupledEkf>),
}

/// The thesis' EKF (3.69)–(3.71) with the disturbance states, or its decoupled 6 + 9 form
/// (3.72)–(3.75): `Ekf(decoupled=False, params=None, x0=None, dt=0.01)`;
/// `.step(u(4), position=None, attitude=None, rates=None) -> dict(state(12), disturbance(3) m/s²,
/// disturbance_force(3) N)`. Missing measurements are predicted through (2.10).
#[pyclass(name = "Ekf", module = "pyquad", unsendable)]
pub struct PyEkf {
    filter: EkfKind,
}

#[pymethods]
impl PyEkf {
    #[new]
    #[pyo3(signature = (decoupled = false, params = None, x0 = None, dt = 0.01))]
    fn new(
        decoupled: bool,
        params: Option<&Bound<'_, PyParams>>,
        x0: Option<&Bound<'_, PyAny>>,
        dt: f64,
    ) -> PyResult<Self> {
        let params = params_or_default(params);
        let x0: State = x0
            .map(|x| read_vector(x, "x0"))
            .transpose()?
            .unwrap_or_else(State::zeros);
        let settings = EkfSettings {
            dt: read_scalar(dt, "dt")?,
            ..EkfSettings::default()
        };
        let filter = if decoupled {
            EkfKind::Decoupled(Box::new(
                DecoupledEkf::new(params, settings, &x0).map_err(value_error)?,
            ))
        } else {
            EkfKind::Full(Box::new(
                Ekf15::new(params, settings, &x0).map_err(value_error)?,
            ))
        };
        Ok(Self { filter })
    }

    #[pyo3(signature = (u, position = None, attitude = None, rates = None))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        u: &Bound<'py, PyAny>,
        position: Option<&Bound<'py, PyAny>>,
        attitude: Option<&Bound<'py, PyAny>>,
        rates: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let u: Input = read_vector(u, "u")?;
        let read3 = |obj: Option<&Bound<'py, PyAny>>, name: &str| {
            obj.map(|o| read_vector::<3>(o, name)).transpose()
        };
        let y = Measurement {
            position: read3(position, "position")?,
            attitude: read3(attitude, "attitude")?,
            rates: read3(rates, "rates")?,
        };
        let out = match &mut self.filter {
            EkfKind::Full(f) => f.step(&u, &y),
            EkfKind::Decoupled(f) => f.step(&u, &y),
        }
        .map_err(value_error)?;
        let dict = PyDict::new(py);
        dict.set_item("state", out.state.as_slice().to_vec().into_pyarray(py))?;
        dict.set_item(
            "disturbance",
            out.disturbance.as_slice().to_vec().into_pyarray(py),
        )?;
        dict.set_item(
            "disturbance_force",
            out.disturbance_force.as_slice().to_vec().into_pyarray(py),
        )?;
        Ok(dict)
    }
}

/// Position from anchor ranges (ref. [17], 4.2.1): `multilaterate(anchors(k,3), ranges(k),
/// weights=None) -> (s, 3)`: both roots for 3 anchors, the weighted least-squares point for ≥ 4.
/// Degenerate geometry or bad ranges raise `ValueError`.
#[pyfunction]
#[pyo3(signature = (anchors, ranges, weights = None))]
pub fn multilaterate<'py>(
    py: Python<'py>,
    anchors: &Bound<'py, PyAny>,
    ranges: &Bound<'py, PyAny>,
    weights: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (shape, a) = read_array(anchors, "anchors", &[None, Some(3)])?;
    let k = shape[0];
    let (_, r) = read_array(ranges, "ranges", &[Some(k)])?;
    let points: Vec<Vector3<f64>> = (0..k)
        .map(|i| Vector3::new(a[3 * i], a[3 * i + 1], a[3 * i + 2]))
        .collect();
    let solutions: Vec<Vector3<f64>> = if k == 3 {
        estimator::trilaterate3(&[points[0], points[1], points[2]], &[r[0], r[1], r[2]])
            .map_err(value_error)?
            .to_vec()
    } else {
        let w = weights
            .map(|w| read_array(w, "weights", &[Some(k)]))
            .transpose()?
            .map(|(_, w)| w);
        vec![
            estimator::multilaterate(&points, &r, w.as_deref())
                .map_err(value_error)?
                .position,
        ]
    };
    Ok(Array2::from_shape_fn((solutions.len(), 3), |(i, j)| solutions[i][j]).into_pyarray(py))
}

/// The horizontal position error no estimator can beat ([`estimator::floor`]):
/// `position_floor(accel_noise_std, gyro_noise_std, fix_noise_std, fix_rate_hz,
/// imu_rate_hz=100.0, gravity=9.81) -> dict(sigma, sigma_after_fix, sigma_before_fix)` \[m\],
/// the optimal filter's steady state for one axis with the IMU's per-sample white noise and
/// position fixes. `gyro_noise_std=0` gives the vertical axis (no tilt). Bad values raise
/// `ValueError` naming the argument.
#[pyfunction]
#[pyo3(signature = (accel_noise_std, gyro_noise_std, fix_noise_std, fix_rate_hz, imu_rate_hz = 100.0, gravity = 9.81))]
pub fn position_floor<'py>(
    py: Python<'py>,
    accel_noise_std: f64,
    gyro_noise_std: f64,
    fix_noise_std: f64,
    fix_rate_hz: f64,
    imu_rate_hz: f64,
    gravity: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let floor = estimator::horizontal_position_floor(&estimator::FloorSensors {
        accel_noise_std,
        gyro_noise_std,
        imu_rate_hz,
        fix_noise_std,
        fix_rate_hz,
        gravity,
    })
    .map_err(value_error)?;
    let out = PyDict::new(py);
    out.set_item("sigma", floor.sigma)?;
    out.set_item("sigma_after_fix", floor.sigma_after_fix)?;
    out.set_item("sigma_before_fix", floor.sigma_before_fix)?;
    Ok(out)
}

/// How a least-squares fix from ranges scatters ([`estimator::fix_noise_std`]):
/// `fix_noise_std(anchors(k,3), position(3), range_noise_std) -> (3,)` σ per axis \[m\].
/// Degenerate geometry raises `ValueError`.
#[pyfunction]
pub fn fix_noise_std<'py>(
    py: Python<'py>,
    anchors: &Bound<'py, PyAny>,
    position: &Bound<'py, PyAny>,
    range_noise_std: f64,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let (shape, a) = read_array(anchors, "anchors", &[None, Some(3)])?;
    let points: Vec<Vector3<f64>> = (0..shape[0])
        .map(|i| Vector3::new(a[3 * i], a[3 * i + 1], a[3 * i + 2]))
        .collect();
    let position: Vector3<f64> = read_vector(position, "position")?;
    let sigma =
        estimator::fix_noise_std(&points, &position, range_noise_std).map_err(value_error)?;
    Ok(sigma.as_slice().to_vec().into_pyarray(py))
}

/// Moment of inertia of one axis by linear least squares (3.85)–(3.90) from gyro samples `omega`
/// \[rad/s\] and the torques `tau` \[N m\] applied between them, sampled every `dt`.
#[pyfunction]
pub fn identify_inertia(
    omega: &Bound<'_, PyAny>,
    tau: &Bound<'_, PyAny>,
    dt: f64,
) -> PyResult<f64> {
    let (shape, w) = read_array(omega, "omega", &[None])?;
    let (_, t) = read_array(tau, "tau", &[Some(shape[0])])?;
    estimator::identification::inertia_from_rates(&w, &t, read_scalar(dt, "dt")?)
        .map_err(value_error)
}
