//! Scenarios: TOML files under the workspace folder `scenarios/`, validated, every error naming
//! the offending field path (the schema is in the crate docs and `scenarios/README.md`).

use crate::MissionError;
use crate::autopilot::Reference;
use crate::coordination::{
    Advance, Coordination, NetworkConfig, PlannerConfig, ScheduleConfig, regular_polygon_distances,
};
use crate::payload::{PayloadBody, inverse_kinematics};
use model::payload::PayloadPose;
use model::{Params, State};
use nalgebra::Vector3;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Plant steps a scenario may simulate (14 h at 400 Hz).
const MAX_PLANT_STEPS: f64 = 2.0e7;
/// Control steps of all vehicles together a scenario may simulate (each is kept in the run's
/// traces).
const MAX_VEHICLE_CONTROL_STEPS: f64 = 4.0e6;

/// Default plant rate \[Hz\].
pub const DEFAULT_PLANT_RATE_HZ: f64 = 400.0;
/// Default controller rate \[Hz\] (the thesis' 40 Hz MPC).
pub const DEFAULT_CONTROLLER_RATE_HZ: f64 = 40.0;
/// Default controller profile (Table 4.1).
pub const DEFAULT_CONTROLLER_PROFILE: &str = "sim";
/// Environment variable that overrides [`scenarios_dir`].
pub const SCENARIOS_DIR_ENV: &str = "QUAD_SCENARIOS_DIR";

/// Tolerance on times when comparing sample times with schedule times \[s\].
const TIME_EPS: f64 = 1e-9;

/// One entry of a vehicle's reference schedule: `reference` holds from `t` to the next entry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimedReference {
    /// Start of this reference \[s\].
    pub t: f64,
    /// The reference.
    pub reference: Reference,
}

/// One vehicle of a scenario.
#[derive(Clone, Debug, PartialEq)]
pub struct VehicleSpec {
    /// Initial position \[m\] (at rest, level).
    pub initial_position: Vector3<f64>,
    /// Initial heading \[rad\].
    pub initial_yaw: f64,
    /// Physical parameters: the defaults with the file's `[vehicles.params]` applied.
    pub params: Params,
    /// Piecewise-constant reference schedule, first entry at t = 0, times increasing.
    pub references: Vec<TimedReference>,
}

/// A constant external force on one vehicle during `[start, end)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Disturbance {
    /// Index of the vehicle.
    pub vehicle: usize,
    /// Force \[N, world frame\].
    pub force: Vector3<f64>,
    /// Start \[s\].
    pub start: f64,
    /// End \[s\] (`f64::INFINITY`: never).
    pub end: f64,
    /// Pass the true force to the autopilot as [`crate::Observation::known_disturbance`].
    pub feedforward: bool,
}

impl Disturbance {
    /// Whether the window is active at `t`.
    pub fn active_at(&self, t: f64) -> bool {
        t + TIME_EPS >= self.start && t + TIME_EPS < self.end
    }
}

/// One entry of the payload's pose schedule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimedPayloadPose {
    /// Start of this reference \[s\].
    pub t: f64,
    /// Desired payload pose.
    pub pose: PayloadPose,
}

/// The `[payload]` of a scenario: a rigid body hanging from every vehicle (tether i to
/// vehicle i), simulated by [`crate::payload::PayloadWorld`].
#[derive(Clone, Debug, PartialEq)]
pub struct PayloadSpec {
    /// Mass, attachment points, tethers, inertia.
    pub body: PayloadBody,
    /// Pose at t = 0 (at rest).
    pub initial_pose: PayloadPose,
    /// Desired poses; the vehicles' references and the formation distances are derived from
    /// them by inverse kinematics when the file does not give them.
    pub references: Vec<TimedPayloadPose>,
    /// The mission's payload mass \[kg\]: what the vehicles believe (their tether plans'
    /// tensions); `body.mass` is what the simulator flies. Equal unless the file gives
    /// `mission_mass` (a mass-mismatch study).
    pub mission_mass: f64,
    /// Feed the planned tether pull forward (3.36) from the mission's payload model
    /// ([`crate::Observation::tether`]): default true.
    pub feedforward: bool,
    /// The named oracle mode, for comparison only: the autopilots are handed the simulator's
    /// true state and, with `feedforward`, its true tether forces instead of the model's (their
    /// mean over [`crate::payload::ORACLE_TETHER_MEAN_TIME_CONSTANT`], as the observer feeds
    /// forward its estimate's).
    /// Required without `[sensors]` (the vehicles then fly on the true state); default false.
    pub oracle: bool,
    /// Each vehicle's tether plan at the initial pose (index 0) and at each reference (index
    /// j + 1): inverse kinematics with [`PayloadSpec::mission_mass`].
    pub tether_plans: Vec<Vec<crate::TetherPlan>>,
    /// Rapier solver substeps per plant step.
    pub solver_iterations: usize,
}

/// A validated scenario.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// Short name.
    pub name: String,
    /// One line of description.
    pub description: String,
    /// Length of the run \[s\].
    pub duration: f64,
    /// Seed of the run's random models (sensor noise, the network's jitter and loss, gusts).
    pub seed: u64,
    /// Controller tuning profile name, read by the flight crate ("sim": Table 4.1, "flight": Table 4.4).
    pub controller_profile: String,
    /// Plant integration rate \[Hz\].
    pub plant_rate_hz: f64,
    /// First-order motor time constant \[s\], 0 = none.
    pub motor_time_constant: f64,
    /// Controller (autopilot) rate \[Hz\].
    pub controller_rate_hz: f64,
    /// The vehicles.
    pub vehicles: Vec<VehicleSpec>,
    /// The external force windows.
    pub disturbances: Vec<Disturbance>,
    /// Turbulence on every vehicle (`[gusts]`, [`crate::gusts`]), if any.
    pub gusts: Option<crate::gusts::Gusts>,
    /// Simulated sensors (none by default: full-state feedback, as thesis 4.1).
    pub sensors: crate::sensors::SensorConfig,
    /// `[network]`, `[formation]`, `[planner]`, `[schedule]` (defaults: no network, no formation,
    /// no ramp, time schedule).
    pub coordination: Coordination,
    /// The hanging payload, if any.
    pub payload: Option<PayloadSpec>,
    /// Injected faults (`[[faults]]`, [`crate::faults`]), in file order.
    pub faults: Vec<crate::faults::Fault>,
}

// ---------------------------------------------------------------------------------------------
// Raw file format.

fn default_plant_rate() -> f64 {
    DEFAULT_PLANT_RATE_HZ
}
fn default_controller_rate() -> f64 {
    DEFAULT_CONTROLLER_RATE_HZ
}
fn default_profile() -> String {
    DEFAULT_CONTROLLER_PROFILE.to_string()
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    name: String,
    #[serde(default)]
    description: String,
    duration: f64,
    #[serde(default)]
    seed: u64,
    #[serde(default = "default_profile")]
    controller_profile: String,
    #[serde(default)]
    plant: RawPlant,
    #[serde(default)]
    controller: RawController,
    #[serde(default)]
    vehicles: Vec<RawVehicle>,
    #[serde(default)]
    disturbances: Vec<RawDisturbance>,
    #[serde(default)]
    gusts: Option<crate::gusts::Gusts>,
    #[serde(default)]
    sensors: crate::sensors::SensorConfig,
    #[serde(default)]
    network: NetworkConfig,
    #[serde(default)]
    formation: Option<RawFormation>,
    #[serde(default)]
    planner: PlannerConfig,
    #[serde(default)]
    schedule: ScheduleConfig,
    #[serde(default)]
    obstacles: Vec<RawObstacle>,
    #[serde(default)]
    payload: Option<RawPayload>,
    #[serde(default)]
    faults: Vec<crate::faults::RawFault>,
}

fn default_payload_mass() -> f64 {
    1.0
}
fn default_solver_iterations() -> usize {
    crate::payload::DEFAULT_SOLVER_ITERATIONS
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPayload {
    #[serde(default = "default_payload_mass")]
    mass: f64,
    #[serde(default)]
    attachments: Option<Vec<[f64; 3]>>,
    #[serde(default)]
    tether_length: Option<f64>,
    #[serde(default)]
    tether_lengths: Option<Vec<f64>>,
    #[serde(default)]
    inertia: Option<[f64; 3]>,
    initial_position: [f64; 3],
    #[serde(default)]
    initial_attitude: [f64; 3],
    #[serde(default)]
    mission_mass: Option<f64>,
    #[serde(default = "default_true")]
    feedforward: bool,
    #[serde(default)]
    oracle: bool,
    #[serde(default = "default_solver_iterations")]
    solver_iterations: usize,
    #[serde(default)]
    references: Vec<RawPayloadReference>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPayloadReference {
    t: f64,
    position: [f64; 3],
    #[serde(default)]
    attitude: [f64; 3],
}

fn pose_of(position: [f64; 3], attitude: [f64; 3]) -> PayloadPose {
    PayloadPose {
        position: Vector3::from(position),
        roll: attitude[0],
        pitch: attitude[1],
        yaw: attitude[2],
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawObstacle {
    position: [f64; 2],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFormation {
    #[serde(default)]
    distances: Option<Vec<Vec<f64>>>,
    #[serde(default)]
    side: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPlant {
    #[serde(default = "default_plant_rate")]
    rate_hz: f64,
    #[serde(default)]
    motor_time_constant: f64,
}

impl Default for RawPlant {
    fn default() -> Self {
        Self {
            rate_hz: DEFAULT_PLANT_RATE_HZ,
            motor_time_constant: 0.0,
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawController {
    #[serde(default = "default_controller_rate")]
    rate_hz: f64,
}

impl Default for RawController {
    fn default() -> Self {
        Self {
            rate_hz: DEFAULT_CONTROLLER_RATE_HZ,
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawVehicle {
    #[serde(default)]
    initial_position: Option<[f64; 3]>,
    #[serde(default)]
    initial_yaw: f64,
    #[serde(default)]
    params: BTreeMap<String, f64>,
    #[serde(default)]
    references: Vec<RawReference>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawReference {
    t: f64,
    position: [f64; 3],
    #[serde(default)]
    yaw: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDisturbance {
    vehicle: usize,
    force: [f64; 3],
    #[serde(default)]
    start: f64,
    #[serde(default)]
    end: Option<f64>,
    #[serde(default)]
    feedforward: bool,
}

// ---------------------------------------------------------------------------------------------
// Schema of the tables, for naming unknown keys by path and for overrides.

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    Root,
    Plant,
    Controller,
    Vehicle,
    Params,
    Reference,
    Disturbance,
    Gusts,
    Sensors,
    Imu,
    Magnetometer,
    Uwb,
    Network,
    Formation,
    Planner,
    Obstacle,
    Schedule,
    Payload,
    PayloadReference,
    Fault,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Child {
    Leaf,
    Table(Kind),
    Array(Kind),
}

fn schema(kind: Kind) -> Vec<(&'static str, Child)> {
    use Child::*;
    match kind {
        Kind::Root => vec![
            ("name", Leaf),
            ("description", Leaf),
            ("duration", Leaf),
            ("seed", Leaf),
            ("controller_profile", Leaf),
            ("plant", Table(Kind::Plant)),
            ("controller", Table(Kind::Controller)),
            ("vehicles", Array(Kind::Vehicle)),
            ("disturbances", Array(Kind::Disturbance)),
            ("gusts", Table(Kind::Gusts)),
            ("sensors", Table(Kind::Sensors)),
            ("network", Table(Kind::Network)),
            ("formation", Table(Kind::Formation)),
            ("planner", Table(Kind::Planner)),
            ("schedule", Table(Kind::Schedule)),
            ("obstacles", Array(Kind::Obstacle)),
            ("payload", Table(Kind::Payload)),
            ("faults", Array(Kind::Fault)),
        ],
        Kind::Fault => crate::faults::RAW_KEYS.iter().map(|k| (*k, Leaf)).collect(),
        Kind::Payload => vec![
            ("mass", Leaf),
            ("attachments", Leaf),
            ("tether_length", Leaf),
            ("tether_lengths", Leaf),
            ("inertia", Leaf),
            ("initial_position", Leaf),
            ("initial_attitude", Leaf),
            ("mission_mass", Leaf),
            ("feedforward", Leaf),
            ("oracle", Leaf),
            ("solver_iterations", Leaf),
            ("references", Array(Kind::PayloadReference)),
        ],
        Kind::PayloadReference => vec![("t", Leaf), ("position", Leaf), ("attitude", Leaf)],
        Kind::Obstacle => vec![("position", Leaf)],
        Kind::Network => vec![
            ("strategy", Leaf),
            ("delay_steps", Leaf),
            ("jitter_steps", Leaf),
            ("loss_probability", Leaf),
            ("prediction_index", Leaf),
        ],
        Kind::Formation => vec![("distances", Leaf), ("side", Leaf)],
        Kind::Planner => vec![
            ("ramp", Leaf),
            ("ramp_step", Leaf),
            ("r_obs", Leaf),
            ("r_obs_lim", Leaf),
            ("avoidance_step", Leaf),
            ("avoidance_margin", Leaf),
        ],
        Kind::Schedule => vec![("advance", Leaf), ("vicinity", Leaf)],
        Kind::Sensors => vec![("imu", Table(Kind::Imu)), ("uwb", Table(Kind::Uwb))],
        Kind::Imu => vec![
            ("rate_hz", Leaf),
            ("gyro_noise_std", Leaf),
            ("gyro_bias", Leaf),
            ("accel_noise_std", Leaf),
            ("accel_bias", Leaf),
            ("accel_range_g", Leaf),
            ("magnetometer", Table(Kind::Magnetometer)),
        ],
        Kind::Magnetometer => vec![("field", Leaf), ("noise_std", Leaf), ("bias", Leaf)],
        Kind::Uwb => vec![
            ("rate_hz", Leaf),
            ("anchors", Leaf),
            ("range_noise_std", Leaf),
            ("dropout_probability", Leaf),
            ("outlier_probability", Leaf),
            ("outlier_magnitude", Leaf),
        ],
        Kind::Plant => vec![("rate_hz", Leaf), ("motor_time_constant", Leaf)],
        Kind::Controller => vec![("rate_hz", Leaf)],
        Kind::Vehicle => vec![
            ("initial_position", Leaf),
            ("initial_yaw", Leaf),
            ("params", Table(Kind::Params)),
            ("references", Array(Kind::Reference)),
        ],
        Kind::Params => Params::default()
            .fields()
            .iter()
            .map(|&(name, _)| (name, Leaf))
            .collect(),
        Kind::Reference => vec![("t", Leaf), ("position", Leaf), ("yaw", Leaf)],
        Kind::Gusts => vec![("std", Leaf), ("time_constant", Leaf)],
        Kind::Disturbance => vec![
            ("vehicle", Leaf),
            ("force", Leaf),
            ("start", Leaf),
            ("end", Leaf),
            ("feedforward", Leaf),
        ],
    }
}

fn child(kind: Kind, key: &str) -> Option<Child> {
    schema(kind)
        .into_iter()
        .find(|(k, _)| *k == key)
        .map(|(_, c)| c)
}

fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

fn unknown_key(path: &str, key: &str, kind: Kind) -> (String, String) {
    let names: Vec<&str> = schema(kind).into_iter().map(|(k, _)| k).collect();
    (
        join(path, key),
        format!("unknown key, expected one of {}", names.join(", ")),
    )
}

/// Refuses unknown keys anywhere in the tree, naming their path.
fn check_keys(table: &toml::Table, kind: Kind, path: &str) -> Result<(), (String, String)> {
    for (key, value) in table {
        match (child(kind, key), value) {
            (None, _) => return Err(unknown_key(path, key, kind)),
            (Some(Child::Table(k)), toml::Value::Table(t)) => check_keys(t, k, &join(path, key))?,
            (Some(Child::Array(k)), toml::Value::Array(items)) => {
                for (i, item) in items.iter().enumerate() {
                    if let toml::Value::Table(t) = item {
                        check_keys(t, k, &format!("{}[{i}]", join(path, key)))?;
                    }
                }
            }
            _ => {} // Leaves and mistyped values: the deserialiser reports them.
        }
    }
    Ok(())
}

/// Splits `vehicles[0].references.1.t` into `[("vehicles", Some(0)), ("references", Some(1)), ("t", None)]`.
fn parse_path(path: &str) -> Option<Vec<(String, Option<usize>)>> {
    let mut out: Vec<(String, Option<usize>)> = Vec::new();
    for part in path.split('.') {
        if part.is_empty() {
            return None;
        }
        if let Ok(index) = part.parse::<usize>() {
            let last = out.last_mut()?;
            if last.1.is_some() {
                return None;
            }
            last.1 = Some(index);
            continue;
        }
        match part.split_once('[') {
            None => out.push((part.to_string(), None)),
            Some((key, rest)) => {
                let index = rest.strip_suffix(']')?.parse().ok()?;
                if key.is_empty() {
                    return None;
                }
                out.push((key.to_string(), Some(index)));
            }
        }
    }
    Some(out)
}

/// A value given on a command line: a TOML value (`800`, `"x"`, `[1, 2, 3]`, `nan`, `true`), or
/// else the bare text as a string.
fn parse_value(text: &str) -> toml::Value {
    toml::from_str::<toml::Table>(&format!("v = {text}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(text.to_string()))
}

/// Writes `value` at dotted `path` into `table`, which must be a path of the schema.
fn apply_override(
    table: &mut toml::Table,
    path: &str,
    value: toml::Value,
) -> Result<(), (String, String)> {
    let segments =
        parse_path(path).ok_or_else(|| (path.to_string(), "malformed key path".to_string()))?;
    let mut current = table;
    let mut kind = Kind::Root;
    let mut walked = String::new();
    let n = segments.len();
    for (i, (key, index)) in segments.into_iter().enumerate() {
        let last = i + 1 == n;
        let here = join(&walked, &key);
        let Some(c) = child(kind, &key) else {
            return Err(unknown_key(&walked, &key, kind));
        };
        match (c, index, last) {
            (Child::Leaf, None, true) => {
                current.insert(key, value);
                return Ok(());
            }
            (Child::Leaf, _, _) => {
                return Err((here, "is a value, not a table or an array".to_string()));
            }
            (Child::Table(k), None, false) => {
                let entry = current
                    .entry(key)
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()));
                let toml::Value::Table(t) = entry else {
                    return Err((here, "is not a table".to_string()));
                };
                current = t;
                kind = k;
                walked = here;
            }
            (Child::Array(k), Some(idx), false) => {
                let Some(toml::Value::Array(items)) = current.get_mut(&key) else {
                    return Err((here, "no such array in the scenario".to_string()));
                };
                let len = items.len();
                let Some(toml::Value::Table(t)) = items.get_mut(idx) else {
                    return Err((
                        format!("{here}[{idx}]"),
                        format!("index out of range (the array has {len} entries)"),
                    ));
                };
                current = t;
                kind = k;
                walked = format!("{here}[{idx}]");
            }
            _ => {
                return Err((
                    here,
                    "cannot be overridden as a whole; override one of its keys".to_string(),
                ));
            }
        }
    }
    Err((path.to_string(), "empty key path".to_string()))
}

// ---------------------------------------------------------------------------------------------

fn invalid(origin: &str, (field, message): (String, String)) -> MissionError {
    MissionError::Invalid {
        origin: origin.to_string(),
        field,
        message,
    }
}

fn finite3(v: &Vector3<f64>, field: &str) -> Result<(), (String, String)> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err((
            field.to_string(),
            format!("is not finite ({:?})", v.as_slice()),
        ))
    }
}

fn finite(v: f64, field: &str) -> Result<(), (String, String)> {
    if v.is_finite() {
        Ok(())
    } else {
        Err((field.to_string(), format!("is not finite ({v})")))
    }
}

fn above_ground(v: &Vector3<f64>, field: &str) -> Result<(), (String, String)> {
    finite3(v, field)?;
    if v[2] < 0.0 {
        Err((
            field.to_string(),
            format!("z = {} is below the ground (z = 0)", v[2]),
        ))
    } else {
        Ok(())
    }
}

fn positive(v: f64, field: &str) -> Result<(), (String, String)> {
    finite(v, field)?;
    if v > 0.0 {
        Ok(())
    } else {
        Err((field.to_string(), format!("must be > 0 (is {v})")))
    }
}

fn payload_from_raw(p: &RawPayload, n_vehicles: usize) -> Result<PayloadSpec, (String, String)> {
    let attachments: Vec<Vector3<f64>> = match &p.attachments {
        Some(a) => a.iter().map(|v| Vector3::from(*v)).collect(),
        None if n_vehicles == 3 => PayloadBody::thesis_triangle().attachments,
        None => {
            return Err((
                "payload.attachments".to_string(),
                format!(
                    "is required with {n_vehicles} vehicles (the default is the thesis' triangle for 3)"
                ),
            ));
        }
    };
    if attachments.len() != n_vehicles {
        return Err((
            "payload.attachments".to_string(),
            format!(
                "{} attachment points for {n_vehicles} vehicles (tether i goes to vehicle i)",
                attachments.len()
            ),
        ));
    }
    let lengths = match (&p.tether_length, &p.tether_lengths) {
        (Some(_), Some(_)) => {
            return Err((
                "payload.tether_length".to_string(),
                "give tether_length or tether_lengths, not both".to_string(),
            ));
        }
        (Some(l), None) => vec![*l; n_vehicles],
        (None, Some(l)) => l.clone(),
        (None, None) => vec![1.0; n_vehicles],
    };
    let inertia = p
        .inertia
        .map(|j| nalgebra::Matrix3::from_diagonal(&Vector3::from(j)));
    let body = PayloadBody::new(p.mass, attachments, lengths, inertia)
        .map_err(|e| ("payload".to_string(), e))?;
    let mission_mass = p.mission_mass.unwrap_or(p.mass);
    if !(mission_mass.is_finite() && mission_mass > 0.0) {
        return Err((
            "payload.mission_mass".to_string(),
            format!("the mass the mission believes must be finite and > 0 kg (is {mission_mass})"),
        ));
    }
    if !(1..=64).contains(&p.solver_iterations) {
        return Err((
            "payload.solver_iterations".to_string(),
            format!("must be in 1 ..= 64 (is {})", p.solver_iterations),
        ));
    }
    Ok(PayloadSpec {
        body,
        initial_pose: pose_of(p.initial_position, p.initial_attitude),
        references: p
            .references
            .iter()
            .map(|r| TimedPayloadPose {
                t: r.t,
                pose: pose_of(r.position, r.attitude),
            })
            .collect(),
        mission_mass,
        feedforward: p.feedforward,
        oracle: p.oracle,
        tether_plans: Vec::new(),
        solver_iterations: p.solver_iterations,
    })
}

fn default_true() -> bool {
    true
}

/// Each vehicle's [`crate::TetherPlan`] at `pose`: inverse kinematics of the payload with the
/// mission's mass.
fn tether_plans(
    p: &PayloadSpec,
    pose: &PayloadPose,
    gravity: f64,
) -> Result<Vec<crate::TetherPlan>, String> {
    let mut believed = p.body.clone();
    believed.mass = p.mission_mass;
    let (agents, tensions) = inverse_kinematics(&believed, pose, gravity)?;
    let attach = believed.attachment_points(pose);
    Ok(agents
        .iter()
        .zip(&attach)
        .zip(&tensions)
        .map(|((agent, attachment), &tension)| crate::TetherPlan {
            tension,
            offset: attachment - agent,
        })
        .collect())
}

impl Scenario {
    /// Parses and validates a scenario from TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, MissionError> {
        Self::from_text(text, "<text>", &[])
    }

    /// Loads and validates a scenario file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, MissionError> {
        Self::load_with_overrides(path, &[])
    }

    /// Loads a scenario file, then sets each dotted key path (e.g. `plant.rate_hz`,
    /// `vehicles[0].initial_position`, `vehicles.0.references.1.t`) to its value, parsed as a
    /// TOML value (bare text that is not TOML is taken as a string), and validates the result.
    /// A path outside the schema, or an array index past the end, is an error.
    pub fn load_with_overrides(
        path: impl AsRef<Path>,
        overrides: &[(&str, &str)],
    ) -> Result<Self, MissionError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| MissionError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_text(&text, &path.display().to_string(), overrides)
    }

    /// [`Scenario::load_with_overrides`] on TOML text.
    pub fn from_toml_str_with_overrides(
        text: &str,
        overrides: &[(&str, &str)],
    ) -> Result<Self, MissionError> {
        Self::from_text(text, "<text>", overrides)
    }

    fn from_text(
        text: &str,
        origin: &str,
        overrides: &[(&str, &str)],
    ) -> Result<Self, MissionError> {
        let mut table: toml::Table = toml::from_str(text).map_err(|e| MissionError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        check_keys(&table, Kind::Root, "").map_err(|e| invalid(origin, e))?;
        for (key, value) in overrides {
            apply_override(&mut table, key, parse_value(value)).map_err(|(field, message)| {
                MissionError::Invalid {
                    origin: format!("{origin} (override `{key}={value}`)"),
                    field,
                    message,
                }
            })?;
        }
        let raw: RawScenario =
            toml::Value::Table(table)
                .try_into()
                .map_err(|e: toml::de::Error| MissionError::Parse {
                    origin: origin.to_string(),
                    message: e.to_string(),
                })?;
        let scenario = Self::from_raw(raw).map_err(|e| invalid(origin, e))?;
        scenario.check().map_err(|e| invalid(origin, e))?;
        Ok(scenario)
    }

    fn from_raw(raw: RawScenario) -> Result<Self, (String, String)> {
        let n_vehicles = raw.vehicles.len();
        let mut payload = match &raw.payload {
            None => None,
            Some(p) => Some(payload_from_raw(p, n_vehicles)?),
        };
        let mut vehicles = Vec::with_capacity(raw.vehicles.len());
        let mut derived_initial = Vec::new();
        for (i, v) in raw.vehicles.into_iter().enumerate() {
            let mut params = Params::default();
            for (key, value) in &v.params {
                let Some(field) = params.field_mut(key) else {
                    return Err(unknown_key(
                        &format!("vehicles[{i}].params"),
                        key,
                        Kind::Params,
                    ));
                };
                *field = *value;
            }
            if v.initial_position.is_none() {
                if payload.is_none() {
                    return Err((
                        format!("vehicles[{i}].initial_position"),
                        "is required (it can be left out only with a [payload], whose inverse \
                         kinematics then places the vehicle)"
                            .to_string(),
                    ));
                }
                derived_initial.push(i);
            }
            vehicles.push(VehicleSpec {
                initial_position: Vector3::from(v.initial_position.unwrap_or([0.0; 3])),
                initial_yaw: v.initial_yaw,
                params,
                references: v
                    .references
                    .iter()
                    .map(|r| TimedReference {
                        t: r.t,
                        reference: Reference {
                            position: Vector3::from(r.position),
                            yaw: r.yaw,
                        },
                    })
                    .collect(),
            });
        }
        let mut formation_from_payload = None;
        if let Some(p) = &mut payload {
            let gravity = vehicles.first().map_or(9.81, |v| v.params.gravity);
            let poses: Vec<(String, PayloadPose)> =
                core::iter::once(("payload.initial_position".to_string(), p.initial_pose))
                    .chain(
                        p.references
                            .iter()
                            .enumerate()
                            .map(|(j, r)| (format!("payload.references[{j}]"), r.pose)),
                    )
                    .collect();
            for (field, pose) in poses {
                let plans = tether_plans(p, &pose, gravity)
                    .map_err(|e| (field, format!("no hanging configuration: {e}")))?;
                p.tether_plans.push(plans);
            }
        }
        if let Some(p) = &payload {
            let gravity = vehicles.first().map_or(9.81, |v| v.params.gravity);
            let place = |pose: &PayloadPose, field: String| {
                inverse_kinematics(&p.body, pose, gravity)
                    .map(|(agents, _)| agents)
                    .map_err(|e| (field, format!("no hanging configuration: {e}")))
            };
            if !derived_initial.is_empty() {
                let agents = place(&p.initial_pose, "payload.initial_position".to_string())?;
                for &i in &derived_initial {
                    vehicles[i].initial_position = agents[i];
                }
            }
            if !p.references.is_empty() {
                for (i, v) in vehicles.iter().enumerate() {
                    if !v.references.is_empty() {
                        return Err((
                            format!("vehicles[{i}].references"),
                            "give the payload's references or the vehicles', not both".to_string(),
                        ));
                    }
                }
                for (j, r) in p.references.iter().enumerate() {
                    let agents = place(&r.pose, format!("payload.references[{j}]"))?;
                    for (v, agent) in vehicles.iter_mut().zip(&agents) {
                        v.references.push(TimedReference {
                            t: r.t,
                            reference: Reference {
                                position: *agent,
                                yaw: v.initial_yaw,
                            },
                        });
                    }
                    if j == 0 && n_vehicles >= 2 {
                        formation_from_payload = Some(
                            (0..n_vehicles)
                                .map(|a| {
                                    (0..n_vehicles)
                                        .map(|b| (agents[a] - agents[b]).xy().norm())
                                        .collect()
                                })
                                .collect::<Vec<Vec<f64>>>(),
                        );
                    }
                }
            }
        }
        Ok(Self {
            name: raw.name,
            description: raw.description,
            duration: raw.duration,
            seed: raw.seed,
            controller_profile: raw.controller_profile,
            plant_rate_hz: raw.plant.rate_hz,
            motor_time_constant: raw.plant.motor_time_constant,
            controller_rate_hz: raw.controller.rate_hz,
            vehicles,
            disturbances: raw
                .disturbances
                .iter()
                .map(|d| Disturbance {
                    vehicle: d.vehicle,
                    force: Vector3::from(d.force),
                    start: d.start,
                    end: d.end.unwrap_or(f64::INFINITY),
                    feedforward: d.feedforward,
                })
                .collect(),
            gusts: raw.gusts,
            sensors: raw.sensors,
            coordination: Coordination {
                network: raw.network,
                formation: match raw.formation {
                    None => formation_from_payload,
                    Some(RawFormation {
                        distances: Some(_),
                        side: Some(_),
                    }) => {
                        return Err((
                            "formation.side".to_string(),
                            "give either formation.distances or formation.side, not both"
                                .to_string(),
                        ));
                    }
                    Some(RawFormation {
                        distances: Some(d), ..
                    }) => Some(d),
                    Some(RawFormation {
                        side: Some(side), ..
                    }) => {
                        positive(side, "formation.side")?;
                        Some(regular_polygon_distances(n_vehicles, side))
                    }
                    Some(_) => {
                        return Err((
                            "formation".to_string(),
                            "needs formation.distances (N × N) or formation.side".to_string(),
                        ));
                    }
                },
                planner: raw.planner,
                schedule: raw.schedule,
                obstacles: raw.obstacles.iter().map(|o| o.position).collect(),
            },
            payload,
            faults: raw
                .faults
                .iter()
                .enumerate()
                .map(|(i, f)| f.validate(i, n_vehicles))
                .collect::<Result<_, _>>()?,
        })
    }

    /// Validates a scenario built in code (files are validated when loaded). Field paths are
    /// those of the TOML schema.
    pub fn validate(&self) -> Result<(), MissionError> {
        self.check()
            .map_err(|e| invalid(&format!("`{}`", self.name), e))
    }

    fn check(&self) -> Result<(), (String, String)> {
        positive(self.duration, "duration")?;
        positive(self.plant_rate_hz, "plant.rate_hz")?;
        positive(self.controller_rate_hz, "controller.rate_hz")?;
        self.sensors.check(self.plant_rate_hz)?;
        if let Some(gusts) = &self.gusts {
            gusts.check()?;
        }
        let ratio = self.plant_rate_hz / self.controller_rate_hz;
        let n = ratio.round();
        if !(n >= 1.0 && (ratio - n).abs() <= 1e-9 * n) {
            return Err((
                "plant.rate_hz".to_string(),
                format!(
                    "{} Hz is not an integer multiple of controller.rate_hz = {} Hz (ratio {ratio})",
                    self.plant_rate_hz, self.controller_rate_hz
                ),
            ));
        }
        // A run keeps every control step of every vehicle (its trace, ~1 kB each) and the gusts
        // every plant step: bounds that keep a run in memory, far above an hour's soak (1.4e6
        // plant steps, 1.4e5 control steps per vehicle).
        if self.duration * self.plant_rate_hz > MAX_PLANT_STEPS {
            return Err((
                "duration".to_string(),
                format!(
                    "{} s at {} Hz is more than {MAX_PLANT_STEPS:e} plant steps",
                    self.duration, self.plant_rate_hz
                ),
            ));
        }
        let vehicle_steps =
            self.duration * self.controller_rate_hz * self.vehicles.len().max(1) as f64;
        if vehicle_steps > MAX_VEHICLE_CONTROL_STEPS {
            return Err((
                "duration".to_string(),
                format!(
                    "{} s at {} Hz for {} vehicle(s) is more than {MAX_VEHICLE_CONTROL_STEPS:e} \
                     control steps in all",
                    self.duration,
                    self.controller_rate_hz,
                    self.vehicles.len()
                ),
            ));
        }
        finite(self.motor_time_constant, "plant.motor_time_constant")?;
        if self.motor_time_constant < 0.0 {
            return Err((
                "plant.motor_time_constant".to_string(),
                format!("must be ≥ 0 (is {})", self.motor_time_constant),
            ));
        }
        if self.vehicles.is_empty() {
            return Err((
                "vehicles".to_string(),
                "the scenario needs at least one vehicle ([[vehicles]])".to_string(),
            ));
        }
        self.check_payload_references()?;
        for (i, v) in self.vehicles.iter().enumerate() {
            let at = format!("vehicles[{i}]");
            above_ground(&v.initial_position, &format!("{at}.initial_position"))?;
            finite(v.initial_yaw, &format!("{at}.initial_yaw"))?;
            v.params.validate().map_err(|e| {
                let field = match e {
                    model::ParamError::NotFinite { field, .. }
                    | model::ParamError::OutOfRange { field, .. }
                    | model::ParamError::CannotHover { field, .. } => field,
                };
                (format!("{at}.params.{field}"), e.to_string())
            })?;
            if v.references.is_empty() {
                return Err((
                    format!("{at}.references"),
                    "at least one reference is needed ([[vehicles.references]] with t = 0)"
                        .to_string(),
                ));
            }
            for (j, r) in v.references.iter().enumerate() {
                let rat = format!("{at}.references[{j}]");
                finite(r.t, &format!("{rat}.t"))?;
                if j == 0 && r.t != 0.0 {
                    return Err((
                        format!("{rat}.t"),
                        format!("the first reference must be at t = 0 (is {})", r.t),
                    ));
                }
                if j > 0 && !(r.t > v.references[j - 1].t) {
                    return Err((
                        format!("{rat}.t"),
                        format!(
                            "reference times must increase ({} after {})",
                            r.t,
                            v.references[j - 1].t
                        ),
                    ));
                }
                above_ground(&r.reference.position, &format!("{rat}.position"))?;
                finite(r.reference.yaw, &format!("{rat}.yaw"))?;
            }
        }
        self.check_coordination()?;
        self.check_payload()?;
        for (k, d) in self.disturbances.iter().enumerate() {
            let at = format!("disturbances[{k}]");
            if d.vehicle >= self.vehicles.len() {
                return Err((
                    format!("{at}.vehicle"),
                    format!(
                        "vehicle {} does not exist (the scenario has {})",
                        d.vehicle,
                        self.vehicles.len()
                    ),
                ));
            }
            finite3(&d.force, &format!("{at}.force"))?;
            finite(d.start, &format!("{at}.start"))?;
            if d.end.is_nan() || d.end == f64::NEG_INFINITY {
                return Err((format!("{at}.end"), format!("is not finite ({})", d.end)));
            }
            if !(d.end > d.start) {
                return Err((
                    format!("{at}.end"),
                    format!("must be after start = {} (is {})", d.start, d.end),
                ));
            }
        }
        Ok(())
    }

    /// The payload's reference schedule, checked before the vehicles' schedules derived from it.
    fn check_payload_references(&self) -> Result<(), (String, String)> {
        let Some(p) = &self.payload else {
            return Ok(());
        };
        for (j, r) in p.references.iter().enumerate() {
            let at = format!("payload.references[{j}]");
            let pose = &r.pose;
            let finite = pose.position.iter().all(|v| v.is_finite())
                && [pose.roll, pose.pitch, pose.yaw]
                    .iter()
                    .all(|v| v.is_finite());
            if !(r.t.is_finite() && finite) {
                return Err((at, "is not finite".to_string()));
            }
            if j == 0 && r.t != 0.0 {
                return Err((
                    format!("{at}.t"),
                    format!("the first reference must be at t = 0 (is {})", r.t),
                ));
            }
            if j > 0 && !(r.t > p.references[j - 1].t) {
                return Err((
                    format!("{at}.t"),
                    format!(
                        "reference times must increase ({} after {})",
                        r.t,
                        p.references[j - 1].t
                    ),
                ));
            }
        }
        Ok(())
    }

    fn check_payload(&self) -> Result<(), (String, String)> {
        let Some(p) = &self.payload else {
            return Ok(());
        };
        let n = self.vehicles.len();
        if self.sensors.imu.is_none() && !p.oracle {
            return Err((
                "payload.oracle".to_string(),
                "without [sensors] the vehicles would fly on the simulator's true state: give \
                 [sensors] (IMU and UWB) to fly on estimates, or set payload.oracle = true to \
                 name the truth-fed comparison"
                    .to_string(),
            ));
        }
        if p.body.tethers() != n {
            return Err((
                "payload.attachments".to_string(),
                format!("{} tethers for {n} vehicles", p.body.tethers()),
            ));
        }
        let pose_finite = |pose: &PayloadPose| {
            pose.position.iter().all(|v| v.is_finite())
                && [pose.roll, pose.pitch, pose.yaw]
                    .iter()
                    .all(|v| v.is_finite())
        };
        if !pose_finite(&p.initial_pose) {
            return Err((
                "payload.initial_position".to_string(),
                "the initial pose is not finite".to_string(),
            ));
        }
        // A planned pose must hang above the ground: its attachment points and the vehicles
        // that hold it there.
        for (j, r) in p.references.iter().enumerate() {
            let at = format!("payload.references[{j}]");
            if let Some((i, a)) = p
                .body
                .attachment_points(&r.pose)
                .iter()
                .enumerate()
                .find(|(_, a)| a.z < 0.0)
            {
                return Err((
                    at,
                    format!(
                        "the tethers cannot hold this pose: attachment point {i} would be below \
                         the ground (z = {:.3})",
                        a.z
                    ),
                ));
            }
            if let Some((i, v)) = self.vehicles.iter().enumerate().find(|(_, v)| {
                v.references
                    .get(j)
                    .is_some_and(|x| x.reference.position.z < 0.0)
            }) {
                return Err((
                    at,
                    format!(
                        "the tethers cannot hold this pose: vehicle {i} would be below the ground \
                         (z = {:.3})",
                        v.references[j].reference.position.z
                    ),
                ));
            }
        }
        for (i, a) in p.body.attachment_points(&p.initial_pose).iter().enumerate() {
            if a.z < 0.0 {
                return Err((
                    "payload.initial_position".to_string(),
                    format!("attachment point {i} is below the ground (z = {:.3})", a.z),
                ));
            }
            let distance = (self.vehicles[i].initial_position - a).norm();
            let length = p.body.tether_lengths[i];
            if distance > length * (1.0 + 1e-3) {
                return Err((
                    "payload.tether_lengths".to_string(),
                    format!(
                        "tether {i} is {length} m long but vehicle {i} starts {distance:.4} m from its \
                         attachment point: the tether is shorter than the geometry needs"
                    ),
                ));
            }
        }
        // Thrust: each vehicle must hold its weight and its tether's pull with 10 % to spare
        // for control, at the initial pose and at every reference.
        let gravity = self.vehicles[0].params.gravity;
        let poses = core::iter::once(("payload.mass".to_string(), p.initial_pose)).chain(
            p.references
                .iter()
                .enumerate()
                .map(|(j, r)| (format!("payload.references[{j}]"), r.pose)),
        );
        for (field, pose) in poses {
            let (agents, tensions) = inverse_kinematics(&p.body, &pose, gravity)
                .map_err(|e| (field.clone(), format!("no hanging configuration: {e}")))?;
            let attach = p.body.attachment_points(&pose);
            for i in 0..n {
                let params = &self.vehicles[i].params;
                let pull =
                    model::payload::tether_force_on_agent(&agents[i], &attach[i], tensions[i]);
                let needed = (Vector3::new(0.0, 0.0, params.mass * params.gravity) - pull).norm();
                let available = 0.9 * params.max_thrust();
                if needed > available {
                    return Err((
                        "payload.mass".to_string(),
                        format!(
                            "the payload is too heavy: vehicle {i} needs {needed:.2} N of thrust to hold \
                             itself and its tether ({:.2} N) but has {available:.2} N (90 % of its \
                             maximum thrust)",
                            tensions[i]
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The payload pose reference in force at `t` (the initial pose without references).
    pub fn payload_reference_at(&self, t: f64) -> Option<PayloadPose> {
        let p = self.payload.as_ref()?;
        Some(
            p.references
                .iter()
                .rev()
                .find(|r| r.t <= t + TIME_EPS)
                .map_or(p.initial_pose, |r| r.pose),
        )
    }

    /// Vehicle `i`'s tether plan in force at `t`, when the payload's model is fed forward
    /// (not in oracle mode, whose forces are the simulator's).
    pub fn tether_plan_at(&self, i: usize, t: f64) -> Option<crate::TetherPlan> {
        let p = self
            .payload
            .as_ref()
            .filter(|p| p.feedforward && !p.oracle)?;
        let index = p
            .references
            .iter()
            .rposition(|r| r.t <= t + TIME_EPS)
            .map_or(0, |j| j + 1);
        p.tether_plans.get(index)?.get(i).copied()
    }

    /// Vehicle `i`'s tether plan of schedule set `set` (on-arrival schedules); see
    /// [`Scenario::tether_plan_at`].
    pub fn tether_plan_of_set(&self, i: usize, set: usize) -> Option<crate::TetherPlan> {
        let p = self
            .payload
            .as_ref()
            .filter(|p| p.feedforward && !p.oracle)?;
        let index = if p.references.is_empty() {
            0
        } else {
            set.min(p.references.len() - 1) + 1
        };
        p.tether_plans.get(index)?.get(i).copied()
    }

    /// Whether the autopilots are handed the simulator's true state: the full-state scenarios
    /// of thesis 4.1 (no `[sensors.imu]`) and the oracle mode.
    pub fn feeds_true_state(&self) -> bool {
        self.sensors.imu.is_none() || self.payload.as_ref().is_some_and(|p| p.oracle)
    }

    /// What the autopilots fly on, in one line: for the run's printout and its log.
    pub fn autopilot_inputs(&self) -> &'static str {
        match (self.feeds_true_state(), self.payload.as_ref()) {
            (true, Some(p)) if p.feedforward => {
                "ORACLE (payload.oracle = true): the autopilots fly on the simulator's true state \
                 and its true tether forces (their 10 s mean), a comparison, not what a vehicle \
                 can know"
            }
            (true, Some(_)) => {
                "ORACLE (payload.oracle = true): the autopilots fly on the simulator's true state \
                 without the tether pull, a comparison, not what a vehicle can know"
            }
            (true, None) => {
                "full-state feedback: the autopilots fly on the true state (thesis 4.1)"
            }
            (false, Some(_)) => {
                "on estimates: each autopilot flies on its own IMU and UWB, its peers' packets and \
                 the mission's payload model (no simulator truth)"
            }
            (false, None) => {
                "on estimates: each autopilot flies on its own IMU and UWB and its peers' packets \
                 (no simulator truth)"
            }
        }
    }

    /// Whether the autopilots are handed the simulator's true tether forces (oracle mode with
    /// the feed-forward).
    pub fn feeds_true_tether_forces(&self) -> bool {
        self.payload
            .as_ref()
            .is_some_and(|p| p.oracle && p.feedforward)
    }

    /// Payload pose reference of schedule set `set` (on-arrival schedules).
    pub fn payload_reference_of_set(&self, set: usize) -> Option<PayloadPose> {
        let p = self.payload.as_ref()?;
        Some(if p.references.is_empty() {
            p.initial_pose
        } else {
            p.references[set.min(p.references.len() - 1)].pose
        })
    }

    fn check_coordination(&self) -> Result<(), (String, String)> {
        let c = &self.coordination;
        c.network.check()?;
        let n = self.vehicles.len();
        if let Some(d) = &c.formation {
            if n < 2 {
                return Err((
                    "formation".to_string(),
                    "a formation needs at least two vehicles".to_string(),
                ));
            }
            if d.len() != n || d.iter().any(|row| row.len() != n) {
                return Err((
                    "formation.distances".to_string(),
                    format!("must be {n} × {n} (one row and column per vehicle)"),
                ));
            }
            for i in 0..n {
                for j in 0..n {
                    let at = format!("formation.distances[{i}][{j}]");
                    finite(d[i][j], &at)?;
                    if d[i][j] < 0.0 {
                        return Err((at, format!("must be ≥ 0 (is {})", d[i][j])));
                    }
                    if (d[i][j] - d[j][i]).abs() > 1e-9 {
                        return Err((
                            at,
                            format!("must equal distances[{j}][{i}] = {} (symmetric)", d[j][i]),
                        ));
                    }
                }
            }
        }
        positive(c.planner.ramp_step, "planner.ramp_step")?;
        positive(c.planner.r_obs, "planner.r_obs")?;
        positive(c.planner.avoidance_step, "planner.avoidance_step")?;
        if !(c.planner.r_obs_lim > c.planner.r_obs) {
            return Err((
                "planner.r_obs_lim".to_string(),
                format!(
                    "must exceed planner.r_obs = {} (is {})",
                    c.planner.r_obs, c.planner.r_obs_lim
                ),
            ));
        }
        let margin = c.planner.avoidance_margin;
        if !(margin.is_finite() && margin >= 0.0) {
            return Err((
                "planner.avoidance_margin".to_string(),
                format!("must be finite and ≥ 0 (is {margin})"),
            ));
        }
        if !(c.planner.r_obs + margin < c.planner.r_obs_lim) {
            return Err((
                "planner.avoidance_margin".to_string(),
                format!(
                    "r_obs + margin = {} must stay below planner.r_obs_lim = {} (is {margin})",
                    c.planner.r_obs + margin,
                    c.planner.r_obs_lim
                ),
            ));
        }
        for (i, o) in c.obstacles.iter().enumerate() {
            finite(o[0], &format!("obstacles[{i}].position"))?;
            finite(o[1], &format!("obstacles[{i}].position"))?;
        }
        positive(c.schedule.vicinity, "schedule.vicinity")?;
        Ok(())
    }

    /// Plant step `h = 1 / plant_rate_hz` \[s\].
    pub fn plant_dt(&self) -> f64 {
        1.0 / self.plant_rate_hz
    }

    /// Controller period `Δ = 1 / controller_rate_hz` \[s\].
    pub fn control_dt(&self) -> f64 {
        1.0 / self.controller_rate_hz
    }

    /// Plant steps per control step, `n = plant_rate / controller_rate`.
    pub fn plant_steps_per_control(&self) -> usize {
        (self.plant_rate_hz / self.controller_rate_hz)
            .round()
            .max(1.0) as usize
    }

    /// Number of control intervals `K = ⌈duration / Δ⌉`; the run has `K + 1` samples.
    pub fn control_steps(&self) -> usize {
        (self.duration * self.controller_rate_hz - TIME_EPS)
            .ceil()
            .max(1.0) as usize
    }

    /// Initial state of vehicle `i`: at rest, level, at its initial position and heading.
    pub fn initial_state(&self, i: usize) -> State {
        let v = &self.vehicles[i];
        model::dynamics::hover(&v.params, v.initial_position, v.initial_yaw).0
    }

    /// The reference of vehicle `i` in force at `t`.
    pub fn reference_at(&self, i: usize, t: f64) -> Reference {
        let refs = &self.vehicles[i].references;
        refs.iter()
            .rev()
            .find(|r| r.t <= t + TIME_EPS)
            .unwrap_or(&refs[0])
            .reference
    }

    /// Number of reference sets of an arrival schedule: the longest reference list.
    pub fn reference_sets(&self) -> usize {
        self.vehicles
            .iter()
            .map(|v| v.references.len())
            .max()
            .unwrap_or(0)
    }

    /// Entry `set` of vehicle `i`'s schedule (its last entry when it has fewer).
    pub fn reference_of_set(&self, i: usize, set: usize) -> Reference {
        let refs = &self.vehicles[i].references;
        refs[set.min(refs.len() - 1)].reference
    }

    /// The reference set in force after a control step at `t` of an arrival schedule (4.1.2):
    /// `set + 1` once every vehicle's entry `set + 1` is due and every vehicle is within the
    /// schedule's vicinity of its set-`set` target in x-y, else `set`. `position(i)` is vehicle
    /// i's x-y as the caller knows it (None: unknown, so not arrived).
    pub fn next_set(
        &self,
        set: usize,
        t: f64,
        position: impl Fn(usize) -> Option<[f64; 2]>,
    ) -> usize {
        if set + 1 >= self.reference_sets() {
            return set;
        }
        let due = self
            .vehicles
            .iter()
            .filter_map(|v| v.references.get(set + 1))
            .all(|r| r.t <= t + 1e-9);
        let vicinity = self.coordination.schedule.vicinity;
        let arrived = (0..self.vehicles.len()).all(|i| {
            let r = self.reference_of_set(i, set).position;
            position(i)
                .is_some_and(|[x, y]| ((x - r[0]).powi(2) + (y - r[1]).powi(2)).sqrt() <= vicinity)
        });
        if due && arrived { set + 1 } else { set }
    }

    /// Whether the schedule advances on arrival (`[schedule] advance = "on_arrival"`).
    pub fn advances_on_arrival(&self) -> bool {
        self.coordination.schedule.advance == Advance::OnArrival
    }

    /// Total external force on vehicle `i` at `t` \[N, world frame\].
    pub fn disturbance_at(&self, i: usize, t: f64) -> Vector3<f64> {
        self.disturbances
            .iter()
            .filter(|d| d.vehicle == i && d.active_at(t))
            .map(|d| d.force)
            .sum()
    }

    /// The force fed forward to vehicle `i`'s autopilot at `t`: the sum of its active
    /// feed-forward windows, or `None` when it has no feed-forward window at all.
    pub fn known_disturbance_at(&self, i: usize, t: f64) -> Option<Vector3<f64>> {
        let mut windows = self
            .disturbances
            .iter()
            .filter(|d| d.vehicle == i && d.feedforward)
            .peekable();
        windows.peek()?;
        Some(windows.filter(|d| d.active_at(t)).map(|d| d.force).sum())
    }
}

/// The folder of scenario files: `$QUAD_SCENARIOS_DIR` when set, else the workspace's
/// `scenarios/` folder (`CARGO_MANIFEST_DIR/../../scenarios`).
pub fn scenarios_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os(SCENARIOS_DIR_ENV) {
        return PathBuf::from(dir);
    }
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios");
    dir.canonicalize().unwrap_or(dir)
}

/// Every `*.toml` file in [`scenarios_dir`], sorted by path, as `(name, description, path)`.
/// A file that does not load is listed under its file stem with the error as description.
pub fn list_scenarios() -> Vec<(String, String, PathBuf)> {
    let Ok(entries) = std::fs::read_dir(scenarios_dir()) else {
        return Vec::new();
    };
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|e| e == "toml"))
        .collect();
    paths.sort();
    paths
        .into_iter()
        .map(|path| match Scenario::load(&path) {
            Ok(s) => (s.name, s.description, path),
            Err(e) => {
                let stem = path
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default();
                (stem, format!("invalid scenario: {e}"), path)
            }
        })
        .collect()
}

/// The file of scenario `name_or_path`: a path to a `.toml` file, or a name in
/// [`scenarios_dir`].
pub fn scenario_path(name_or_path: &str) -> PathBuf {
    let as_path = Path::new(name_or_path);
    if as_path.extension().is_some_and(|e| e == "toml") {
        as_path.to_path_buf()
    } else {
        scenarios_dir().join(format!("{name_or_path}.toml"))
    }
}

/// Loads scenario `name_or_path` ([`scenario_path`]) with `--set` style overrides; returns it
/// and its file.
pub fn load_scenario(
    name_or_path: &str,
    overrides: &[(String, String)],
) -> Result<(Scenario, PathBuf), MissionError> {
    let path = scenario_path(name_or_path);
    let pairs: Vec<(&str, &str)> = overrides
        .iter()
        .map(|(k, v)| (k.as_str(), v.as_str()))
        .collect();
    Ok((Scenario::load_with_overrides(&path, &pairs)?, path))
}
