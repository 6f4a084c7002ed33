//! MCAP flight logs that Foxglove opens usefully.
//!
//! Messages are JSON. Poses, transforms, scene entities and log lines use Foxglove's well-known
//! schemas by name (`foxglove.PoseInFrame`, `foxglove.FrameTransform`, `foxglove.SceneUpdate`,
//! `foxglove.Log`), so the 3D and Log panels understand them; everything plotted (states,
//! setpoints, PWM, solver diagnostics) has a JSON schema of this project (`quad.*`) so the Plot
//! panel offers its fields. Scenario, parameters and controller profile are MCAP metadata.
//! Times are `log_time` in nanoseconds since the start of the run.
//!
//! This module is the writer ([`McapLog`]) and the catalogue of messages ([`message`]) that the
//! flight logger and the simulator's run logs (`flight::log::RunLog`) both write: one schema
//! for a vehicle's state wherever it was flown. Messages are written straight from structs, not
//! built as JSON value trees, by a writer with compile-time keys ([`json`]) that produces
//! serde_json's bytes.

use mcap::records::{MessageHeader, Metadata};
use model::State;
use nalgebra::UnitQuaternion;
use serde_json::{Value, json};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

pub mod json;
use json::WriteJson;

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

/// Target size of an MCAP chunk \[bytes\] (a chunk closes when it exceeds it), in every log:
/// a reader loses at most the open chunk of a crashed writer, and closing one writes only its
/// own message index (the writer's time, beside the simulation) rather than the whole run's at
/// the end (mcap's default chunk is 768 kB: all of a single-vehicle run).
pub const CHUNK_SIZE: u64 = 64 * 1024;

/// The JSON schema of each schema name this module writes, generated from its message struct
/// (`message`, [`json::JsonSchema`]) and titled with the name.
pub fn schema(name: &str) -> Value {
    use json::JsonSchema;
    let mut schema = match name {
        "foxglove.PoseInFrame" => message::PoseInFrame::json_schema(),
        "foxglove.FrameTransform" => message::FrameTransform::json_schema(),
        "foxglove.Log" => message::Log::json_schema(),
        "foxglove.SceneUpdate" => message::SceneUpdate::json_schema(),
        "quad.VehicleState" => message::VehicleState::json_schema(),
        "quad.Setpoint" => message::Setpoint::json_schema(),
        "quad.Pwm" => message::Pwm::json_schema(),
        "quad.Mpc" => message::Mpc::json_schema(),
        "quad.PayloadState" => message::PayloadState::json_schema(),
        _ => json!({"type": "object"}),
    };
    schema["title"] = json!(name);
    schema
}

/// An MCAP file being written: channels are created on first use.
pub struct McapLog {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: HashMap<String, u16>,
    schemas: HashMap<String, u16>,
    sequence: u32,
    /// Where a message is serialized before it is written (reused).
    buffer: Vec<u8>,
}

/// Nanoseconds of `t` seconds (negative or non-finite times clamp to 0).
pub fn nanos(t: f64) -> u64 {
    if t.is_finite() && t > 0.0 {
        (t * 1e9).round() as u64
    } else {
        0
    }
}

/// A `foxglove.Time` as a JSON value (the flight logger's `/pose` and `/log`).
pub fn stamp(t: f64) -> Value {
    let ns = nanos(t);
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

/// Creates a log file and its folder.
pub fn create_file(path: &Path) -> Result<File, LogError> {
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
        Self::over(path, create_file(path)?)
    }

    /// A log written into `file` (empty, at `path`) from its start.
    pub fn over(path: &Path, file: File) -> Result<Self, LogError> {
        let options = mcap::WriteOptions::new()
            .compression(None)
            .chunk_size(Some(CHUNK_SIZE))
            .profile("")
            .library(concat!("quadswarm flight ", env!("CARGO_PKG_VERSION")));
        let writer = options
            .create(BufWriter::with_capacity(64 * 1024, file))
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
            buffer: Vec::with_capacity(16 * 1024),
        })
    }

    fn mcap_error(&self, e: mcap::McapError) -> LogError {
        LogError::Mcap {
            path: self.path.clone(),
            message: e.to_string(),
        }
    }

    /// The channel of `topic` (created with schema `schema_name` on first use).
    pub fn channel(&mut self, topic: &str, schema_name: &str) -> Result<u16, LogError> {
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

    /// Writes one message, already JSON, on channel `channel_id` ([`McapLog::channel`]) at
    /// time `t` \[s\].
    pub fn write_bytes(&mut self, channel_id: u16, t: f64, data: &[u8]) -> Result<(), LogError> {
        self.sequence = self.sequence.wrapping_add(1);
        let header = MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: nanos(t),
            publish_time: nanos(t),
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| self.mcap_error(e))
    }

    /// Serializes `message` as JSON on channel `channel_id` ([`McapLog::channel`]) at time
    /// `t` \[s\].
    pub fn write_serialized(
        &mut self,
        channel_id: u16,
        t: f64,
        message: &impl serde::Serialize,
    ) -> Result<(), LogError> {
        let mut buffer = std::mem::take(&mut self.buffer);
        buffer.clear();
        let written = match serde_json::to_writer(&mut buffer, message) {
            Ok(()) => self.write_bytes(channel_id, t, &buffer),
            Err(e) => Err(LogError::Mcap {
                path: self.path.clone(),
                message: e.to_string(),
            }),
        };
        self.buffer = buffer;
        written
    }

    /// Writes a message struct of this module (`message`, [`json::WriteJson`]) on channel
    /// `channel_id` at time `t` \[s\]: the bytes [`McapLog::write_serialized`] would write, at a
    /// fraction of its cost.
    pub fn write_message(
        &mut self,
        channel_id: u16,
        t: f64,
        message: &impl WriteJson,
    ) -> Result<(), LogError> {
        let mut buffer = std::mem::take(&mut self.buffer);
        buffer.clear();
        message.write_json(&mut buffer);
        let written = self.write_bytes(channel_id, t, &buffer);
        self.buffer = buffer;
        written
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
        self.write_serialized(channel_id, t, message)
    }

    /// A `foxglove.Log` line on `/log` (level: 1 debug, 2 info, 3 warning, 4 error, 5 fatal).
    pub fn log_line(
        &mut self,
        t: f64,
        level: u8,
        name: &str,
        message: &str,
    ) -> Result<(), LogError> {
        let channel_id = self.channel("/log", "foxglove.Log")?;
        let line = message::Log {
            timestamp: time(t),
            level,
            message,
            name,
            file: "",
            line: 0,
        };
        self.write_message(channel_id, t, &line)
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

/// A `foxglove.PoseInFrame` of `state` at flight time `t` \[s\] as JSON appended to `out` (the
/// flight logger's `/pose`), as a scenario log writes its poses.
pub fn write_pose_in_frame(t: f64, state: &State, out: &mut Vec<u8>) {
    use json::WriteJson;
    let q = UnitQuaternion::from_euler_angles(state[6], state[7], state[8]);
    let position = nalgebra::Vector3::new(state[0], state[1], state[2]);
    message::PoseInFrame {
        timestamp: time(t),
        frame_id: "world",
        pose: pose_of(&position, &q),
    }
    .write_json(out);
}

/// The colour of vehicle `vehicle`'s entities in the scene.
pub fn colour(vehicle: usize) -> Colour {
    const PALETTE: [[f64; 3]; 6] = [
        [0.12, 0.47, 0.71],
        [1.0, 0.5, 0.05],
        [0.17, 0.63, 0.17],
        [0.84, 0.15, 0.16],
        [0.58, 0.4, 0.74],
        [0.55, 0.34, 0.29],
    ];
    let [r, g, b] = PALETTE[vehicle % PALETTE.len()];
    Colour { r, g, b, a: 1.0 }
}

// ---------------------------------------------------------------------------------------------
// Messages of a simulated run, written straight from these structs (no JSON value trees: the
// log is written while the simulation runs and must keep up with it), by `json::WriteJson` in
// the bytes serde_json would write. A non-finite f64 is `null`, as JSON has no NaN.
// ---------------------------------------------------------------------------------------------

/// The messages of every log, flight and simulated: Foxglove's well-known schemas
/// (`foxglove.*`, whose fields Foxglove documents) and this project's (`quad.*`).
#[allow(missing_docs)]
pub mod message {
    use super::json::json_messages;

    json_messages! {
        #[derive(Clone, Copy)]
        pub struct Time {
            sec: u64,
            nsec: u64,
        }

        #[derive(Clone, Copy)]
        pub struct Vector3 {
            x: f64,
            y: f64,
            z: f64,
        }

        #[derive(Clone, Copy)]
        pub struct Quaternion {
            x: f64,
            y: f64,
            z: f64,
            w: f64,
        }

        #[derive(Clone, Copy)]
        pub struct Pose {
            position: Vector3,
            orientation: Quaternion,
        }

        #[derive(Clone, Copy)]
        pub struct Colour {
            r: f64,
            g: f64,
            b: f64,
            a: f64,
        }

        /// `foxglove.PoseInFrame`.
        pub struct PoseInFrame {
            timestamp: Time,
            frame_id: &'static str,
            pose: Pose,
        }

        /// `foxglove.FrameTransform`.
        pub struct FrameTransform<'a> {
            timestamp: Time,
            parent_frame_id: &'static str,
            child_frame_id: &'a str,
            translation: Vector3,
            rotation: Quaternion,
        }

        /// `foxglove.Log`.
        pub struct Log<'a> {
            timestamp: Time,
            level: u8,
            message: &'a str,
            name: &'a str,
            file: &'static str,
            line: u32,
        }

        /// `quad.VehicleState` (the true state and the estimate).
        pub struct VehicleState {
            t: f64,
            x: f64,
            y: f64,
            z: f64,
            vx: f64,
            vy: f64,
            vz: f64,
            roll: f64,
            pitch: f64,
            yaw: f64,
            roll_rate: f64,
            pitch_rate: f64,
            yaw_rate: f64,
        }

        /// `quad.Setpoint`.
        pub struct Setpoint {
            t: f64,
            x: f64,
            y: f64,
            z: f64,
            yaw: f64,
            roll_ref: f64,
            pitch_ref: f64,
            yaw_ref: f64,
            theta_mpc: f64,
            phi_mpc: f64,
            theta_ff: f64,
            phi_ff: f64,
            thrust: f64,
            torque_roll: f64,
            torque_pitch: f64,
            torque_yaw: f64,
            altitude_input: f64,
            altitude_input_min: f64,
            altitude_input_max: f64,
            torque_limit_roll_pitch: f64,
            torque_limit_yaw: f64,
            disturbance_x: f64,
            disturbance_y: f64,
            disturbance_z: f64,
        }

        /// `quad.Pwm`.
        pub struct Pwm {
            t: f64,
            m1: f64,
            m2: f64,
            m3: f64,
            m4: f64,
            commanded_m1: f64,
            commanded_m2: f64,
            commanded_m3: f64,
            commanded_m4: f64,
            saturated: bool,
        }

        /// `quad.Mpc`.
        pub struct Mpc<'a> {
            t: f64,
            position_status: &'a str,
            attitude_status: &'a str,
            altitude_status: &'a str,
            position_newton_steps: usize,
            attitude_newton_steps: usize,
            altitude_newton_steps: usize,
            valid: bool,
            avoidance: &'a str,
            prediction: &'a [[f64; 2]],
        }

        /// `quad.PayloadState`.
        pub struct PayloadState<'a> {
            t: f64,
            x: f64,
            y: f64,
            z: f64,
            vx: f64,
            vy: f64,
            vz: f64,
            roll: f64,
            pitch: f64,
            yaw: f64,
            wx: f64,
            wy: f64,
            wz: f64,
            x_ref: f64,
            y_ref: f64,
            z_ref: f64,
            roll_ref: f64,
            pitch_ref: f64,
            yaw_ref: f64,
            tensions: &'a [f64],
        }

        /// A line strip of `foxglove.SceneEntity`.
        pub struct Line {
            kind as "type": u8,
            pose: Pose,
            thickness: f64,
            scale_invariant: bool,
            points: Vec<Vector3>,
            color: Colour,
            colors: [Colour; 0],
            indices: [u32; 0],
        }

        pub struct Sphere {
            pose: Pose,
            size: Vector3,
            color: Colour,
        }

        pub struct Cylinder {
            pose: Pose,
            size: Vector3,
            bottom_scale: f64,
            top_scale: f64,
            color: Colour,
        }

        pub struct Triangles {
            pose: Pose,
            points: Vec<Vector3>,
            color: Colour,
            colors: [Colour; 0],
            indices: [u32; 0],
        }

        /// `foxglove.SceneEntity`: the kinds of primitive this project draws; the others empty.
        pub struct Entity {
            timestamp: Time,
            frame_id: &'static str,
            id: String,
            lifetime: Time,
            frame_locked: bool,
            metadata: [(); 0],
            arrows: [(); 0],
            cubes: [(); 0],
            spheres: Vec<Sphere>,
            cylinders: Vec<Cylinder>,
            lines: Vec<Line>,
            triangles: Vec<Triangles>,
            texts: [(); 0],
            models: [(); 0],
        }

        /// `foxglove.SceneUpdate`.
        pub struct SceneUpdate<'a> {
            deletions: [(); 0],
            entities: &'a [Entity],
        }
    }
}

use message::{Colour, Entity, Quaternion, Vector3 as Point};

/// Flight time `t` \[s\] as a Foxglove `Time`.
pub fn time(t: f64) -> message::Time {
    let ns = nanos(t);
    message::Time {
        sec: ns / 1_000_000_000,
        nsec: ns % 1_000_000_000,
    }
}

/// A coordinate of the scene, to 0.1 mm: it is drawn, not analysed (the `quad.*` topics carry
/// the full numbers), and its text is a fifth shorter.
pub fn visual(v: f64) -> f64 {
    (v * 1e4).round() / 1e4
}

/// A point of the scene, each coordinate rounded by [`visual`].
pub fn visual_point(v: &nalgebra::Vector3<f64>) -> Point {
    Point {
        x: visual(v.x),
        y: visual(v.y),
        z: visual(v.z),
    }
}

/// The identity pose.
pub const IDENTITY: message::Pose = message::Pose {
    position: Point {
        x: 0.0,
        y: 0.0,
        z: 0.0,
    },
    orientation: Quaternion {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    },
};

/// An empty scene entity `id` at `t` in the world frame.
pub fn entity(t: f64, id: String) -> Entity {
    Entity {
        timestamp: time(t),
        frame_id: "world",
        id,
        lifetime: time(0.0),
        frame_locked: false,
        metadata: [],
        arrows: [],
        cubes: [],
        spheres: Vec::new(),
        cylinders: Vec::new(),
        lines: Vec::new(),
        triangles: Vec::new(),
        texts: [],
        models: [],
    }
}

/// The pose at `position` with orientation `q`.
pub fn pose_of(position: &nalgebra::Vector3<f64>, q: &UnitQuaternion<f64>) -> message::Pose {
    message::Pose {
        position: Point {
            x: position.x,
            y: position.y,
            z: position.z,
        },
        orientation: Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        },
    }
}
