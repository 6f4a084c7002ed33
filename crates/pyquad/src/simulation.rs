//! `pyquad.sim`: scenarios run through the same `flight` agent and `sim` world as the CLI.

use crate::value_error;
use flight::{SimOptions, run_scenario};
use numpy::IntoPyArray;
use numpy::ndarray::{Array1, Array2, Array3};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;

/// Runs scenario `name_or_path` with `overrides` (dotted key paths and TOML values as text);
/// returns a dict of numpy arrays: `t (K,)`, `x (V, K, 12)`, `pwm (V, K, 4)`,
/// `refs (V, K, 4)` = target x, y, z, yaw, `disturbance (V, K, 3)`, plus `metrics` as JSON text,
/// `log_path` (or None), `scenario`, `description`; with a payload also `payload_pose (K, 6)` =
/// x, y, z, roll, pitch, yaw, `payload_reference (K, 6)` and `tensions (N, K)` (tether × sample),
/// else None for those three; `faults`, the scenario's `[[faults]]` as dicts (`kind`, `vehicle`,
/// `start`, `duration`: infinite for the rest of the run), and `failsafe`, every failsafe
/// transition as a dict (`t`, `vehicle`, `previous`, `mode`, `trigger`, `reaction`, `detail`).
#[pyfunction]
#[pyo3(signature = (scenario, overrides = Vec::new(), profile = None, log_path = None, no_log = false))]
pub fn run<'py>(
    py: Python<'py>,
    scenario: String,
    overrides: Vec<(String, String)>,
    profile: Option<String>,
    log_path: Option<PathBuf>,
    no_log: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let options = SimOptions {
        overrides,
        profile,
        log_path,
        no_log,
    };
    // The GIL is released while the simulation runs: only plain data crosses.
    let outcome = py
        .detach(|| run_scenario(&scenario, &options, &mut |_| {}))
        .map_err(value_error)?;
    let run = &outcome.run;
    let (vehicles, samples) = (run.vehicles.len(), run.t.len());
    let x = Array3::from_shape_fn((vehicles, samples, 12), |(v, k, i)| {
        run.vehicles[v].states[k][i]
    });
    let pwm = Array3::from_shape_fn((vehicles, samples, 4), |(v, k, i)| {
        run.vehicles[v].pwm[k][i]
    });
    let refs = Array3::from_shape_fn((vehicles, samples, 4), |(v, k, i)| {
        let r = &run.vehicles[v].references[k];
        if i < 3 { r.position[i] } else { r.yaw }
    });
    let disturbance = Array3::from_shape_fn((vehicles, samples, 3), |(v, k, i)| {
        run.vehicles[v].disturbances[k][i]
    });
    let out = PyDict::new(py);
    out.set_item("t", Array1::from_vec(run.t.clone()).into_pyarray(py))?;
    out.set_item("x", x.into_pyarray(py))?;
    out.set_item("pwm", pwm.into_pyarray(py))?;
    out.set_item("refs", refs.into_pyarray(py))?;
    out.set_item("disturbance", disturbance.into_pyarray(py))?;
    let pose_row = |p: &model::payload::PayloadPose, i: usize| match i {
        0..=2 => p.position[i],
        3 => p.roll,
        4 => p.pitch,
        _ => p.yaw,
    };
    match &run.payload {
        Some(payload) => {
            let pose = Array2::from_shape_fn((samples, 6), |(k, i)| {
                pose_row(&payload.states[k].pose(), i)
            });
            let reference =
                Array2::from_shape_fn((samples, 6), |(k, i)| pose_row(&payload.references[k], i));
            let tensions = Array2::from_shape_fn((payload.tensions.len(), samples), |(j, k)| {
                payload.tensions[j][k]
            });
            out.set_item("payload_pose", pose.into_pyarray(py))?;
            out.set_item("payload_reference", reference.into_pyarray(py))?;
            out.set_item("tensions", tensions.into_pyarray(py))?;
        }
        None => {
            for key in ["payload_pose", "payload_reference", "tensions"] {
                out.set_item(key, py.None())?;
            }
        }
    }
    out.set_item(
        "metrics",
        serde_json::to_string(&run.metrics).map_err(value_error)?,
    )?;
    out.set_item(
        "log_path",
        outcome.log_path.map(|p| p.display().to_string()),
    )?;
    let faults = pyo3::types::PyList::empty(py);
    for f in &outcome.scenario.faults {
        let d = PyDict::new(py);
        d.set_item("kind", f.kind.name())?;
        d.set_item("vehicle", f.vehicle)?;
        d.set_item("start", f.start)?;
        d.set_item("duration", f.duration)?;
        faults.append(d)?;
    }
    out.set_item("faults", faults)?;
    let failsafe = pyo3::types::PyList::empty(py);
    for (vehicle, list) in outcome.transitions.iter().enumerate() {
        for t in list {
            let d = PyDict::new(py);
            d.set_item("t", t.t)?;
            d.set_item("vehicle", vehicle)?;
            d.set_item("previous", format!("{:?}", t.previous))?;
            d.set_item("mode", format!("{:?}", t.mode))?;
            d.set_item("trigger", format!("{:?}", t.trigger))?;
            d.set_item("reaction", format!("{:?}", t.reaction))?;
            d.set_item("detail", t.detail)?;
            failsafe.append(d)?;
        }
    }
    out.set_item("failsafe", failsafe)?;
    out.set_item("scenario", outcome.scenario.name.clone())?;
    out.set_item("description", outcome.scenario.description.clone())?;
    Ok(out)
}

/// The shipped scenarios: list of `(name, description, path)`.
#[pyfunction]
pub fn scenarios() -> Vec<(String, String, String)> {
    sim::list_scenarios()
        .into_iter()
        .map(|(name, description, path)| (name, description, path.display().to_string()))
        .collect()
}
