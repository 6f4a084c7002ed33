//! MCAP flight logs that Foxglove opens usefully.
//!
//! Messages are JSON. Poses, transforms, scene entities and log lines use Foxglove's well-known
//! schemas by name (`foxglove.PoseInFrame`, `foxglove.FrameTransform`, `foxglove.SceneUpdate`,
//! `foxglove.Log`), so the 3D and Log panels understand them; everything plotted (states,
//! setpoints, PWM, solver diagnostics) has a JSON schema of this project (`quad.*`) so the Plot
//! panel offers its fields. Scenario, parameters and controller profile are MCAP metadata.
//! Times are `log_time` in nanoseconds since the start of the run.

use crate::agent::AgentTelemetry;
use mcap::records::{MessageHeader, Metadata};
use model::State;
use nalgebra::UnitQuaternion;
use serde_json::{Value, json};
use sim::{Event, RunResult};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Why a log could not be written.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The file could not be created or written.
    #[error("log {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("log {path}: {message}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The writer's message.
        message: String,
    },
}

const TIME_SCHEMA: &str =
    r#"{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}}"#;

fn vector3_schema() -> Value {
    json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}})
}

fn quaternion_schema() -> Value {
    json!({"type": "object", "properties": {
        "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}, "w": {"type": "number"}}})
}

fn pose_schema() -> Value {
    json!({"type": "object", "properties": {"position": vector3_schema(), "orientation": quaternion_schema()}})
}

fn time_schema() -> Value {
    serde_json::from_str(TIME_SCHEMA).unwrap_or(Value::Null)
}

fn numbers(fields: &[&str]) -> Value {
    let properties: serde_json::Map<String, Value> = fields
        .iter()
        .map(|f| (f.to_string(), json!({"type": "number"})))
        .collect();
    json!({"type": "object", "properties": properties})
}

/// The JSON schema of each schema name this module writes.
pub(crate) fn schema(name: &str) -> Value {
    match name {
        "foxglove.PoseInFrame" => json!({"title": name, "type": "object", "properties": {
            "timestamp": time_schema(), "frame_id": {"type": "string"}, "pose": pose_schema()}}),
        "foxglove.FrameTransform" => json!({"title": name, "type": "object", "properties": {
            "timestamp": time_schema(), "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
            "translation": vector3_schema(), "rotation": quaternion_schema()}}),
        "foxglove.Log" => json!({"title": name, "type": "object", "properties": {
            "timestamp": time_schema(), "level": {"type": "integer"}, "message": {"type": "string"},
            "name": {"type": "string"}, "file": {"type": "string"}, "line": {"type": "integer"}}}),
        "foxglove.SceneUpdate" => json!({"title": name, "type": "object", "properties": {
            "deletions": {"type": "array"}, "entities": {"type": "array", "items": {"type": "object"}}}}),
        "quad.VehicleState" => {
            let mut s = numbers(&[
                "t",
                "x",
                "y",
                "z",
                "vx",
                "vy",
                "vz",
                "roll",
                "pitch",
                "yaw",
                "roll_rate",
                "pitch_rate",
                "yaw_rate",
            ]);
            s["title"] = json!(name);
            s
        }
        "quad.Setpoint" => {
            let mut s = numbers(&[
                "t",
                "x",
                "y",
                "z",
                "yaw",
                "roll_ref",
                "pitch_ref",
                "yaw_ref",
                "theta_mpc",
                "phi_mpc",
                "theta_ff",
                "phi_ff",
                "thrust",
                "torque_roll",
                "torque_pitch",
                "torque_yaw",
                "altitude_input",
                "altitude_input_min",
                "altitude_input_max",
                "torque_limit_roll_pitch",
                "torque_limit_yaw",
                "disturbance_x",
                "disturbance_y",
                "disturbance_z",
            ]);
            s["title"] = json!(name);
            s
        }
        "quad.Pwm" => {
            let mut s = numbers(&[
                "t",
                "m1",
                "m2",
                "m3",
                "m4",
                "commanded_m1",
                "commanded_m2",
                "commanded_m3",
                "commanded_m4",
            ]);
            s["properties"]["saturated"] = json!({"type": "boolean"});
            s["title"] = json!(name);
            s
        }
        "quad.Mpc" => json!({"title": name, "type": "object", "properties": {
            "t": {"type": "number"},
            "position_status": {"type": "string"}, "attitude_status": {"type": "string"}, "altitude_status": {"type": "string"},
            "position_newton_steps": {"type": "integer"}, "attitude_newton_steps": {"type": "integer"},
            "altitude_newton_steps": {"type": "integer"}, "valid": {"type": "boolean"},
            "avoidance": {"type": "string"},
            "prediction": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}}}}),
        "quad.PayloadState" => {
            let mut s = numbers(&[
                "t",
                "x",
                "y",
                "z",
                "vx",
                "vy",
                "vz",
                "roll",
                "pitch",
                "yaw",
                "wx",
                "wy",
                "wz",
                "x_ref",
                "y_ref",
                "z_ref",
                "roll_ref",
                "pitch_ref",
                "yaw_ref",
            ]);
            s["properties"]["tensions"] = json!({"type": "array", "items": {"type": "number"}});
            s["title"] = json!(name);
            s
        }
        _ => json!({"title": name, "type": "object"}),
    }
}

/// An MCAP file being written: channels are created on first use.
pub struct McapLog {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: HashMap<String, u16>,
    schemas: HashMap<String, u16>,
    sequence: u32,
}

/// Nanoseconds of `t` seconds (negative or non-finite times clamp to 0).
fn nanos(t: f64) -> u64 {
    if t.is_finite() && t > 0.0 {
        (t * 1e9).round() as u64
    } else {
        0
    }
}

pub(crate) fn stamp(t: f64) -> Value {
    let ns = nanos(t);
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

/// A JSON number, with non-finite values written as null (JSON has no NaN).
fn num(v: f64) -> Value {
    if v.is_finite() { json!(v) } else { Value::Null }
}

/// Creates a log file and its folder.
pub(crate) fn create_file(path: &Path) -> Result<File, LogError> {
    let io = |source| LogError::Io {
        path: path.to_path_buf(),
        source,
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    File::create(path).map_err(io)
}

impl McapLog {
    /// Creates the file (and its folder).
    pub fn create(path: &Path) -> Result<Self, LogError> {
        let file = create_file(path)?;
        let options = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .library(concat!("quadswarm flight ", env!("CARGO_PKG_VERSION")));
        let writer = options
            .create(BufWriter::new(file))
            .map_err(|e| LogError::Mcap {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            channels: HashMap::new(),
            schemas: HashMap::new(),
            sequence: 0,
        })
    }

    fn mcap_error(&self, e: mcap::McapError) -> LogError {
        LogError::Mcap {
            path: self.path.clone(),
            message: e.to_string(),
        }
    }

    fn channel(&mut self, topic: &str, schema_name: &str) -> Result<u16, LogError> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let schema_id = match self.schemas.get(schema_name) {
            Some(&id) => id,
            None => {
                let text = schema(schema_name).to_string();
                let id = self
                    .writer
                    .add_schema(schema_name, "jsonschema", text.as_bytes())
                    .map_err(|e| self.mcap_error(e))?;
                self.schemas.insert(schema_name.to_string(), id);
                id
            }
        };
        let id = self
            .writer
            .add_channel(schema_id, topic, "json", &BTreeMap::new())
            .map_err(|e| self.mcap_error(e))?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Writes one JSON message on `topic` with schema `schema_name` at time `t` \[s\].
    pub fn write(
        &mut self,
        topic: &str,
        schema_name: &str,
        t: f64,
        message: &Value,
    ) -> Result<(), LogError> {
        let channel_id = self.channel(topic, schema_name)?;
        let data = serde_json::to_vec(message).unwrap_or_default();
        self.sequence = self.sequence.wrapping_add(1);
        let header = MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: nanos(t),
            publish_time: nanos(t),
        };
        self.writer
            .write_to_known_channel(&header, &data)
            .map_err(|e| self.mcap_error(e))
    }

    /// A `foxglove.Log` line on `/log` (level: 1 debug, 2 info, 3 warning, 4 error, 5 fatal).
    pub fn log_line(
        &mut self,
        t: f64,
        level: u8,
        name: &str,
        message: &str,
    ) -> Result<(), LogError> {
        let line = json!({"timestamp": stamp(t), "level": level, "message": message, "name": name, "file": "", "line": 0});
        self.write("/log", "foxglove.Log", t, &line)
    }

    /// Writes a metadata record.
    pub fn metadata(&mut self, name: &str, entries: &[(&str, String)]) -> Result<(), LogError> {
        let metadata = Metadata {
            name: name.to_string(),
            metadata: entries
                .iter()
                .map(|(k, v)| (k.to_string(), v.clone()))
                .collect(),
        };
        self.writer
            .write_metadata(&metadata)
            .map_err(|e| self.mcap_error(e))
    }

    /// Finishes the file (summary, index); the log is complete only after this.
    pub fn finish(mut self) -> Result<PathBuf, LogError> {
        self.writer.finish().map_err(|e| self.mcap_error(e))?;
        Ok(self.path)
    }
}

pub(crate) fn pose(state: &State) -> Value {
    let q = UnitQuaternion::from_euler_angles(state[6], state[7], state[8]);
    json!({
        "position": {"x": num(state[0]), "y": num(state[1]), "z": num(state[2])},
        "orientation": {"x": num(q.i), "y": num(q.j), "z": num(q.k), "w": num(q.w)},
    })
}

fn colour(vehicle: usize) -> Value {
    const PALETTE: [[f64; 3]; 6] = [
        [0.12, 0.47, 0.71],
        [1.0, 0.5, 0.05],
        [0.17, 0.63, 0.17],
        [0.84, 0.15, 0.16],
        [0.58, 0.4, 0.74],
        [0.55, 0.34, 0.29],
    ];
    let [r, g, b] = PALETTE[vehicle % PALETTE.len()];
    json!({"r": r, "g": g, "b": b, "a": 1.0})
}

fn empty_entity(t: f64, id: String) -> Value {
    json!({"timestamp": stamp(t), "frame_id": "world", "id": id, "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false,
        "metadata": [], "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [], "triangles": [],
        "texts": [], "models": []})
}

/// The payload at control step `k`: `/payload/pose`, its transform, `/payload/state` (pose,
/// velocities, reference, tensions) and, in the scene, the plate as a triangle fan and the
/// tethers as lines coloured from slack (grey) to taut (red at twice the static share).
fn write_payload(
    log: &mut McapLog,
    scene: &mut Vec<Value>,
    run: &RunResult<AgentTelemetry>,
    payload: &sim::PayloadTrace,
    k: usize,
    t: f64,
) -> Result<(), LogError> {
    let s = &payload.states[k];
    let q = s.orientation;
    let pose = json!({
        "position": {"x": num(s.position.x), "y": num(s.position.y), "z": num(s.position.z)},
        "orientation": {"x": num(q.i), "y": num(q.j), "z": num(q.k), "w": num(q.w)},
    });
    log.write(
        "/payload/pose",
        "foxglove.PoseInFrame",
        t,
        &json!({"timestamp": stamp(t), "frame_id": "world", "pose": pose}),
    )?;
    log.write(
        "/tf",
        "foxglove.FrameTransform",
        t,
        &json!({"timestamp": stamp(t), "parent_frame_id": "world", "child_frame_id": "payload",
            "translation": pose["position"], "rotation": pose["orientation"]}),
    )?;
    let (roll, pitch, yaw) = s.euler();
    let r = &payload.references[k];
    let tensions: Vec<Value> = payload
        .tensions
        .iter()
        .map(|series| num(series[k]))
        .collect();
    log.write("/payload/state", "quad.PayloadState", t, &json!({
        "t": t, "x": num(s.position.x), "y": num(s.position.y), "z": num(s.position.z),
        "vx": num(s.velocity.x), "vy": num(s.velocity.y), "vz": num(s.velocity.z),
        "roll": num(roll), "pitch": num(pitch), "yaw": num(yaw),
        "wx": num(s.angular_velocity.x), "wy": num(s.angular_velocity.y), "wz": num(s.angular_velocity.z),
        "x_ref": num(r.position.x), "y_ref": num(r.position.y), "z_ref": num(r.position.z),
        "roll_ref": num(r.roll), "pitch_ref": num(r.pitch), "yaw_ref": num(r.yaw),
        "tensions": tensions}))?;
    let attach: Vec<_> = payload
        .body
        .attachments
        .iter()
        .map(|p| s.position + s.orientation * p)
        .collect();
    let point = |v: &nalgebra::Vector3<f64>| json!({"x": num(v.x), "y": num(v.y), "z": num(v.z)});
    let identity = json!({"position": {"x": 0, "y": 0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}});
    let mut plate = empty_entity(t, "payload/plate".to_string());
    // A fan from the centre of mass over consecutive attachment points.
    let mut points = Vec::new();
    for i in 0..attach.len() {
        points.push(point(&s.position));
        points.push(point(&attach[i]));
        points.push(point(&attach[(i + 1) % attach.len()]));
    }
    plate["triangles"] = json!([{"pose": identity, "points": points,
        "color": {"r": 0.9, "g": 0.75, "b": 0.2, "a": 0.8}, "colors": [], "indices": []}]);
    scene.push(plate);
    let share = payload.body.mass * 9.81 / attach.len() as f64;
    let mut tethers = empty_entity(t, "payload/tethers".to_string());
    let lines: Vec<Value> = attach
        .iter()
        .enumerate()
        .map(|(i, a)| {
            let x = &run.vehicles[i].states[k];
            let agent = nalgebra::Vector3::new(x[0], x[1], x[2]);
            let load = (payload.tensions[i][k] / (2.0 * share)).clamp(0.0, 1.0);
            json!({"type": 0, "pose": identity, "thickness": 0.015, "scale_invariant": false,
                "points": [point(a), point(&agent)],
                "color": {"r": num(0.5 + 0.5 * load), "g": num(0.5 * (1.0 - load)), "b": num(0.5 * (1.0 - load)), "a": 1.0},
                "colors": [], "indices": []})
        })
        .collect();
    tethers["lines"] = json!(lines);
    scene.push(tethers);
    Ok(())
}

/// Writes a whole simulated run: per vehicle pose, transform, state, setpoint, PWM, MPC
/// diagnostics and a scene with the target and the predicted path; events, and `lines`
/// (time \[s\], level, text: the faults flown and the failsafe's reactions,
/// [`crate::simulate::reaction_lines`]), as `/log` lines; `metadata` entries as one `run`
/// metadata record plus the metrics.
pub fn write_run(
    path: &Path,
    run: &RunResult<AgentTelemetry>,
    coordination: &sim::Coordination,
    metadata: &[(&str, String)],
    lines: &[(f64, u8, String)],
) -> Result<PathBuf, LogError> {
    let mut log = McapLog::create(path)?;
    log.metadata("run", metadata)?;
    log.log_line(
        0.0,
        2,
        "sim",
        &format!(
            "scenario {} (seed {}), {} vehicle(s)",
            run.scenario,
            run.seed,
            run.vehicles.len()
        ),
    )?;
    let mut events: Vec<(f64, u8, String)> = run
        .events
        .iter()
        .map(|e| match e {
            Event::GroundContact(c) => (
                c.t,
                3,
                format!(
                    "vehicle {} touched the ground at {:.2} m/s",
                    c.vehicle, c.impact_speed
                ),
            ),
            Event::Saturation {
                vehicle,
                start,
                end,
            } => (
                *start,
                3,
                format!("vehicle {vehicle}: motors saturated from {start:.3} s to {end:.3} s"),
            ),
        })
        .collect();
    events.extend(lines.iter().cloned());
    events.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut next_event = 0;
    for (k, &t) in run.t.iter().enumerate() {
        while next_event < events.len() && events[next_event].0 <= t {
            let (te, level, ref message) = events[next_event];
            log.log_line(te, level, "sim", message)?;
            next_event += 1;
        }
        let mut scene = Vec::new();
        for (i, trace) in run.vehicles.iter().enumerate() {
            let x = &trace.states[k];
            let name = format!("vehicle{i}");
            log.write(
                &format!("/{name}/pose"),
                "foxglove.PoseInFrame",
                t,
                &json!({
                "timestamp": stamp(t), "frame_id": "world", "pose": pose(x)}),
            )?;
            let p = pose(x);
            log.write(
                "/tf",
                "foxglove.FrameTransform",
                t,
                &json!({
                "timestamp": stamp(t), "parent_frame_id": "world", "child_frame_id": name,
                "translation": p["position"], "rotation": p["orientation"]}),
            )?;
            log.write(&format!("/{name}/state"), "quad.VehicleState", t, &json!({
                "t": t, "x": num(x[0]), "y": num(x[1]), "z": num(x[2]), "vx": num(x[3]), "vy": num(x[4]), "vz": num(x[5]),
                "roll": num(x[6]), "pitch": num(x[7]), "yaw": num(x[8]),
                "roll_rate": num(x[9]), "pitch_rate": num(x[10]), "yaw_rate": num(x[11])}))?;
            let tel = &trace.telemetry[k];
            // The estimate the agent flew on (output feedback), beside the true state.
            if let Some(e) = &tel.estimate {
                log.write(&format!("/{name}/estimate"), "quad.VehicleState", t, &json!({
                    "t": t, "x": num(e[0]), "y": num(e[1]), "z": num(e[2]), "vx": num(e[3]), "vy": num(e[4]),
                    "vz": num(e[5]), "roll": num(e[6]), "pitch": num(e[7]), "yaw": num(e[8]),
                    "roll_rate": num(e[9]), "pitch_rate": num(e[10]), "yaw_rate": num(e[11])}))?;
            }
            let o = &tel.output;
            let d = trace.disturbances[k];
            log.write(&format!("/{name}/setpoint"), "quad.Setpoint", t, &json!({
                "t": t, "x": num(tel.target.position.x), "y": num(tel.target.position.y), "z": num(tel.target.position.z),
                "yaw": num(tel.target.yaw),
                "roll_ref": num(o.attitude_reference.x), "pitch_ref": num(o.attitude_reference.y), "yaw_ref": num(o.attitude_reference.z),
                "theta_mpc": num(o.position_input.x), "phi_mpc": num(o.position_input.y),
                "theta_ff": num(o.feedforward.x), "phi_ff": num(o.feedforward.y),
                "thrust": num(o.input[0]), "torque_roll": num(o.input[1]), "torque_pitch": num(o.input[2]), "torque_yaw": num(o.input[3]),
                "altitude_input": num(o.altitude_input.x), "altitude_input_min": num(o.altitude_input.y),
                "altitude_input_max": num(o.altitude_input.z),
                "torque_limit_roll_pitch": num(o.torque_bounds.x), "torque_limit_yaw": num(o.torque_bounds.z),
                "disturbance_x": num(d.x), "disturbance_y": num(d.y), "disturbance_z": num(d.z)}))?;
            let (pwm, cmd) = (trace.pwm[k], trace.commanded_pwm[k]);
            log.write(&format!("/{name}/pwm"), "quad.Pwm", t, &json!({
                "t": t, "m1": num(pwm[0]), "m2": num(pwm[1]), "m3": num(pwm[2]), "m4": num(pwm[3]),
                "commanded_m1": num(cmd[0]), "commanded_m2": num(cmd[1]), "commanded_m3": num(cmd[2]), "commanded_m4": num(cmd[3]),
                "saturated": trace.saturated[k]}))?;
            let z = tel.target.position.z;
            let prediction: Vec<Value> = tel
                .prediction
                .iter()
                .map(|p| json!([num(p[0]), num(p[1])]))
                .collect();
            log.write(&format!("/{name}/mpc"), "quad.Mpc", t, &json!({
                "t": t, "position_status": format!("{:?}", o.status[0]), "attitude_status": format!("{:?}", o.status[1]),
                "altitude_status": format!("{:?}", o.status[2]), "position_newton_steps": o.newton_steps[0],
                "attitude_newton_steps": o.newton_steps[1], "altitude_newton_steps": o.newton_steps[2], "valid": o.valid, "avoidance": format!("{:?}", tel.avoidance),
                "prediction": prediction}))?;
            let mut path_entity = empty_entity(t, format!("{name}/prediction"));
            let points: Vec<Value> = tel
                .prediction
                .iter()
                .map(|p| json!({"x": num(p[0]), "y": num(p[1]), "z": num(z)}))
                .collect();
            path_entity["lines"] = json!([{"type": 0, "pose": {"position": {"x": 0, "y": 0, "z": 0},
                "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}, "thickness": 0.02, "scale_invariant": false,
                "points": points, "color": colour(i), "colors": [], "indices": []}]);
            scene.push(path_entity);
            let mut target_entity = empty_entity(t, format!("{name}/target"));
            target_entity["spheres"] = json!([{"pose": {"position": {"x": num(tel.target.position.x),
                "y": num(tel.target.position.y), "z": num(z)}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}},
                "size": {"x": 0.08, "y": 0.08, "z": 0.08}, "color": colour(i)}]);
            scene.push(target_entity);
        }
        // Obstacles: the critical region r_obs as a red cylinder, r_obs,lim as a faint one.
        for (j, o) in coordination.obstacles.iter().enumerate() {
            let mut entity = empty_entity(t, format!("obstacle{j}"));
            let cylinder = |r: f64, alpha: f64| {
                json!({
                    "pose": {"position": {"x": num(o[0]), "y": num(o[1]), "z": 1.0},
                        "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}},
                    "size": {"x": 2.0 * r, "y": 2.0 * r, "z": 2.0}, "bottom_scale": 1.0, "top_scale": 1.0,
                    "color": {"r": 0.8, "g": 0.1, "b": 0.1, "a": alpha}})
            };
            entity["cylinders"] = json!([
                cylinder(coordination.planner.r_obs, 0.6),
                cylinder(coordination.planner.r_obs_lim, 0.15)
            ]);
            scene.push(entity);
        }
        if let Some(payload) = &run.payload {
            write_payload(&mut log, &mut scene, run, payload, k, t)?;
        }
        log.write(
            "/scene",
            "foxglove.SceneUpdate",
            t,
            &json!({"deletions": [], "entities": scene}),
        )?;
    }
    let end = run.t.last().copied().unwrap_or(0.0);
    log.log_line(end, 2, "sim", "run complete")?;
    let metrics = serde_json::to_string(&run.metrics).unwrap_or_default();
    log.metadata("metrics", &[("metrics", metrics)])?;
    log.finish()
}
