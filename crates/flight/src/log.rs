//! MCAP flight logs that Foxglove opens usefully.
//!
//! Messages are JSON. Poses, transforms, scene entities and log lines use Foxglove's well-known
//! schemas by name (`foxglove.PoseInFrame`, `foxglove.FrameTransform`, `foxglove.SceneUpdate`,
//! `foxglove.Log`), so the 3D and Log panels understand them; everything plotted (states,
//! setpoints, PWM, solver diagnostics) has a JSON schema of this project (`quad.*`) so the Plot
//! panel offers its fields. Scenario, parameters and controller profile are MCAP metadata.
//! Times are `log_time` in nanoseconds since the start of the run.
//!
//! A simulated run's log ([`RunLog`]) is written step by step while the simulation runs, on a
//! thread of its own ([`RunLogStream`]), or from a finished run ([`write_run`]); both write the
//! same messages. Its messages are written straight from structs (`message`), not built as
//! JSON value trees, by a writer with compile-time keys ([`json`]) that produces serde_json's
//! bytes: that, and the second core, keep the log's cost to a few per cent of the
//! simulation's wall time (`cargo xtask bench`, `target/flight-bench.md`).

pub use onboard::log::*;

use crate::agent::AgentTelemetry;
use model::State;
use nalgebra::UnitQuaternion;
use onboard::log::message::{Colour, Entity, Vector3 as Point};
use sim::{Event, PayloadTrace, RunResult, VehicleTrace};
use std::path::{Path, PathBuf};

/// One vehicle at one control step of a simulated run, as its log shows it.
#[derive(Clone, Debug)]
pub struct VehicleStep {
    /// The true state.
    pub state: State,
    /// What the agent reported.
    pub telemetry: AgentTelemetry,
    /// PWM applied and commanded \[%\].
    pub pwm: model::Pwm,
    /// PWM the agent commanded \[%\].
    pub commanded_pwm: model::Pwm,
    /// Whether a motor saturated.
    pub saturated: bool,
    /// True external force \[N\].
    pub disturbance: nalgebra::Vector3<f64>,
}

/// The payload at one control step.
#[derive(Clone, Debug)]
pub struct PayloadStep {
    /// Pose and velocities.
    pub state: sim::PayloadState,
    /// The pose reference in force.
    pub reference: model::payload::PayloadPose,
    /// Each tether's tension \[N\].
    pub tensions: Vec<f64>,
}

/// One control step of a simulated run: what its log writes for it, owned, so that a writer
/// thread can take it from the simulation ([`RunLogStream`]).
#[derive(Clone, Debug)]
pub struct StepRecord {
    /// The control step.
    pub k: usize,
    /// Time \[s\].
    pub t: f64,
    /// Per vehicle.
    pub vehicles: Vec<VehicleStep>,
    /// The payload, in a payload scenario.
    pub payload: Option<PayloadStep>,
}

impl StepRecord {
    /// Step `k` of a run's series ([`RunResult`]'s, or a [`sim::StepView`]'s as the run goes).
    pub fn of(
        t: &[f64],
        vehicles: &[VehicleTrace<AgentTelemetry>],
        payload: Option<&PayloadTrace>,
        k: usize,
    ) -> Self {
        let mut record = Self {
            k,
            t: t[k],
            vehicles: Vec::with_capacity(vehicles.len()),
            payload: None,
        };
        record.fill(t, vehicles, payload, k);
        record
    }

    /// The step a [`sim::StepView`] shows.
    pub fn of_view(view: &sim::StepView<'_, AgentTelemetry>) -> Self {
        Self::of(view.t, view.vehicles, view.payload, view.k)
    }

    /// Overwrites this record with step `k` ([`StepRecord::of`]), in the memory it has: a
    /// record handed back by the log writer is refilled without allocating.
    pub fn fill(
        &mut self,
        t: &[f64],
        vehicles: &[VehicleTrace<AgentTelemetry>],
        payload: Option<&PayloadTrace>,
        k: usize,
    ) {
        self.k = k;
        self.t = t[k];
        self.vehicles.clear();
        self.vehicles.extend(vehicles.iter().map(|v| VehicleStep {
            state: v.states[k],
            telemetry: v.telemetry[k].clone(),
            pwm: v.pwm[k],
            commanded_pwm: v.commanded_pwm[k],
            saturated: v.saturated[k],
            disturbance: v.disturbances[k],
        }));
        self.payload = payload.map(|p| {
            // (the tensions' vector of the step this record held, refilled)
            let mut tensions = self
                .payload
                .take()
                .map(|held| held.tensions)
                .unwrap_or_default();
            tensions.clear();
            tensions.extend(p.tensions.iter().map(|series| series[k]));
            PayloadStep {
                state: p.states[k],
                reference: p.references[k],
                tensions,
            }
        });
    }
}

/// Channel ids of one vehicle's topics.
struct VehicleChannels {
    name: String,
    pose: u16,
    state: u16,
    /// Created with the first estimate (a full-state-feedback run has none).
    estimate: Option<u16>,
    setpoint: u16,
    pwm: u16,
    mpc: u16,
}

/// The log of a simulated run, written step by step ([`RunLog::step`]), by
/// [`write_run`] after a run or by a [`RunLogStream`] beside it: per vehicle pose, transform,
/// state, estimate, setpoint, PWM, MPC diagnostics; the payload's pose, transform and state; a
/// scene (each vehicle's target and predicted path, the obstacles, the payload's plate and
/// tethers); `/log` lines; metadata `run` and `metrics`.
pub struct RunLog {
    log: McapLog,
    vehicles: Vec<VehicleChannels>,
    tf: u16,
    scene: u16,
    payload_channels: Option<(u16, u16)>,
    payload: Option<sim::PayloadBody>,
    obstacles: Vec<[f64; 2]>,
    radii: (f64, f64),
    /// The scene goes out every this many control steps ([`SCENE_RATE_HZ`]).
    scene_every: usize,
}

/// The rate of the `/scene` updates \[Hz\]: they are drawn, and entities stay until replaced,
/// so 10 Hz is what a viewer needs (RViz and Foxglove markers are usually sent at 10 Hz);
/// every number the scene shows is on a `quad.*` topic at the control rate.
pub const SCENE_RATE_HZ: f64 = 10.0;

/// Control steps between two scene updates for control period `control_dt` \[s\].
fn scene_every(control_dt: f64) -> usize {
    let steps = (1.0 / (control_dt * SCENE_RATE_HZ)).round();
    if steps.is_finite() && steps >= 1.0 {
        steps as usize
    } else {
        1
    }
}

impl RunLog {
    /// Starts `log` with the `run` metadata and the first `/log` line, for a run with control
    /// period `control_dt` \[s\].
    pub fn new(
        mut log: McapLog,
        control_dt: f64,
        coordination: &sim::Coordination,
        payload: Option<&sim::PayloadBody>,
        vehicles: usize,
        metadata: &[(&str, String)],
        first_line: &str,
    ) -> Result<Self, LogError> {
        log.metadata("run", metadata)?;
        log.log_line(0.0, 2, "sim", first_line)?;
        let tf = log.channel("/tf", "foxglove.FrameTransform")?;
        let mut channels = Vec::with_capacity(vehicles);
        for i in 0..vehicles {
            let name = format!("vehicle{i}");
            channels.push(VehicleChannels {
                pose: log.channel(&format!("/{name}/pose"), "foxglove.PoseInFrame")?,
                state: log.channel(&format!("/{name}/state"), "quad.VehicleState")?,
                estimate: None,
                setpoint: log.channel(&format!("/{name}/setpoint"), "quad.Setpoint")?,
                pwm: log.channel(&format!("/{name}/pwm"), "quad.Pwm")?,
                mpc: log.channel(&format!("/{name}/mpc"), "quad.Mpc")?,
                name,
            });
        }
        let payload_channels = match payload {
            Some(_) => Some((
                log.channel("/payload/pose", "foxglove.PoseInFrame")?,
                log.channel("/payload/state", "quad.PayloadState")?,
            )),
            None => None,
        };
        let scene = log.channel("/scene", "foxglove.SceneUpdate")?;
        Ok(Self {
            log,
            vehicles: channels,
            tf,
            scene,
            payload_channels,
            payload: payload.cloned(),
            obstacles: coordination.obstacles.clone(),
            radii: (coordination.planner.r_obs, coordination.planner.r_obs_lim),
            scene_every: scene_every(control_dt),
        })
    }

    /// Writes one control step.
    pub fn step(&mut self, step: &StepRecord) -> Result<(), LogError> {
        let t = step.t;
        let drawn = step.k.is_multiple_of(self.scene_every);
        // (only a drawn step fills it: no allocation otherwise)
        let mut scene: Vec<Entity> = if drawn {
            Vec::with_capacity(2 * step.vehicles.len() + 4)
        } else {
            Vec::new()
        };
        for (i, v) in step.vehicles.iter().enumerate() {
            let x = &v.state;
            let q = UnitQuaternion::from_euler_angles(x[6], x[7], x[8]);
            let pose = pose_of(&nalgebra::Vector3::new(x[0], x[1], x[2]), &q);
            let (pose_id, state_id, estimate_id, setpoint_id, pwm_id, mpc_id) = {
                let c = &self.vehicles[i];
                (c.pose, c.state, c.estimate, c.setpoint, c.pwm, c.mpc)
            };
            self.log.write_message(
                pose_id,
                t,
                &message::PoseInFrame {
                    timestamp: time(t),
                    frame_id: "world",
                    pose,
                },
            )?;
            let transform = message::FrameTransform {
                timestamp: time(t),
                parent_frame_id: "world",
                child_frame_id: &self.vehicles[i].name,
                translation: pose.position,
                rotation: pose.orientation,
            };
            self.log.write_message(self.tf, t, &transform)?;
            let state = |x: &State| message::VehicleState {
                t,
                x: x[0],
                y: x[1],
                z: x[2],
                vx: x[3],
                vy: x[4],
                vz: x[5],
                roll: x[6],
                pitch: x[7],
                yaw: x[8],
                roll_rate: x[9],
                pitch_rate: x[10],
                yaw_rate: x[11],
            };
            self.log.write_message(state_id, t, &state(x))?;
            let tel = &v.telemetry;
            // The estimate the agent flew on (output feedback), beside the true state.
            if let Some(e) = &tel.estimate {
                let id = match estimate_id {
                    Some(id) => id,
                    None => {
                        let topic = format!("/{}/estimate", self.vehicles[i].name);
                        let id = self.log.channel(&topic, "quad.VehicleState")?;
                        self.vehicles[i].estimate = Some(id);
                        id
                    }
                };
                self.log.write_message(id, t, &state(e))?;
            }
            let o = &tel.output;
            let d = v.disturbance;
            self.log.write_message(
                setpoint_id,
                t,
                &message::Setpoint {
                    t,
                    x: tel.target.position.x,
                    y: tel.target.position.y,
                    z: tel.target.position.z,
                    yaw: tel.target.yaw,
                    roll_ref: o.attitude_reference.x,
                    pitch_ref: o.attitude_reference.y,
                    yaw_ref: o.attitude_reference.z,
                    theta_mpc: o.position_input.x,
                    phi_mpc: o.position_input.y,
                    theta_ff: o.feedforward.x,
                    phi_ff: o.feedforward.y,
                    thrust: o.input[0],
                    torque_roll: o.input[1],
                    torque_pitch: o.input[2],
                    torque_yaw: o.input[3],
                    altitude_input: o.altitude_input.x,
                    altitude_input_min: o.altitude_input.y,
                    altitude_input_max: o.altitude_input.z,
                    torque_limit_roll_pitch: o.torque_bounds.x,
                    torque_limit_yaw: o.torque_bounds.z,
                    disturbance_x: d.x,
                    disturbance_y: d.y,
                    disturbance_z: d.z,
                },
            )?;
            let (pwm, cmd) = (v.pwm, v.commanded_pwm);
            self.log.write_message(
                pwm_id,
                t,
                &message::Pwm {
                    t,
                    m1: pwm[0],
                    m2: pwm[1],
                    m3: pwm[2],
                    m4: pwm[3],
                    commanded_m1: cmd[0],
                    commanded_m2: cmd[1],
                    commanded_m3: cmd[2],
                    commanded_m4: cmd[3],
                    saturated: v.saturated,
                },
            )?;
            self.log.write_message(
                mpc_id,
                t,
                &message::Mpc {
                    t,
                    position_status: o.status[0].name(),
                    attitude_status: o.status[1].name(),
                    altitude_status: o.status[2].name(),
                    position_newton_steps: o.newton_steps[0],
                    attitude_newton_steps: o.newton_steps[1],
                    altitude_newton_steps: o.newton_steps[2],
                    valid: o.valid,
                    avoidance: tel.avoidance.name(),
                    prediction: &tel.prediction,
                },
            )?;
            if !drawn {
                continue;
            }
            let z = tel.target.position.z;
            let mut path = entity(t, format!("{}/prediction", self.vehicles[i].name));
            path.lines.push(message::Line {
                kind: 0,
                pose: IDENTITY,
                thickness: 0.02,
                scale_invariant: false,
                points: tel
                    .prediction
                    .iter()
                    .map(|p| Point {
                        x: visual(p[0]),
                        y: visual(p[1]),
                        z: visual(z),
                    })
                    .collect(),
                color: colour(i),
                colors: [],
                indices: [],
            });
            scene.push(path);
            let mut target = entity(t, format!("{}/target", self.vehicles[i].name));
            target.spheres.push(message::Sphere {
                pose: message::Pose {
                    position: Point {
                        x: visual(tel.target.position.x),
                        y: visual(tel.target.position.y),
                        z: visual(z),
                    },
                    orientation: IDENTITY.orientation,
                },
                size: Point {
                    x: 0.08,
                    y: 0.08,
                    z: 0.08,
                },
                color: colour(i),
            });
            scene.push(target);
        }
        if let (Some(p), Some((pose_id, state_id))) = (&step.payload, self.payload_channels) {
            self.payload_step(&mut scene, step, p, pose_id, state_id, drawn)?;
        }
        if !drawn {
            return Ok(());
        }
        // Obstacles: the critical region r_obs as a red cylinder, r_obs,lim as a faint one.
        let (r_obs, r_obs_lim) = self.radii;
        for (j, o) in self.obstacles.iter().enumerate() {
            let mut e = entity(t, format!("obstacle{j}"));
            let cylinder = |r: f64, alpha: f64| message::Cylinder {
                pose: message::Pose {
                    position: Point {
                        x: visual(o[0]),
                        y: visual(o[1]),
                        z: 1.0,
                    },
                    orientation: IDENTITY.orientation,
                },
                size: Point {
                    x: visual(2.0 * r),
                    y: visual(2.0 * r),
                    z: 2.0,
                },
                bottom_scale: 1.0,
                top_scale: 1.0,
                color: Colour {
                    r: 0.8,
                    g: 0.1,
                    b: 0.1,
                    a: alpha,
                },
            };
            e.cylinders = vec![cylinder(r_obs, 0.6), cylinder(r_obs_lim, 0.15)];
            scene.push(e);
        }
        let update = message::SceneUpdate {
            deletions: [],
            entities: &scene,
        };
        self.log.write_message(self.scene, t, &update)
    }

    /// The payload: `/payload/pose`, its transform, `/payload/state` (pose, velocities,
    /// reference, tensions) and, when the scene is `drawn`, the plate as a triangle fan and
    /// the tethers as lines coloured from slack (grey) to taut (red at twice the static
    /// share).
    fn payload_step(
        &mut self,
        scene: &mut Vec<Entity>,
        step: &StepRecord,
        p: &PayloadStep,
        pose_id: u16,
        state_id: u16,
        drawn: bool,
    ) -> Result<(), LogError> {
        let Some(body) = &self.payload else {
            return Ok(());
        };
        let t = step.t;
        let s = &p.state;
        let pose = pose_of(&s.position, &s.orientation);
        self.log.write_message(
            pose_id,
            t,
            &message::PoseInFrame {
                timestamp: time(t),
                frame_id: "world",
                pose,
            },
        )?;
        self.log.write_message(
            self.tf,
            t,
            &message::FrameTransform {
                timestamp: time(t),
                parent_frame_id: "world",
                child_frame_id: "payload",
                translation: pose.position,
                rotation: pose.orientation,
            },
        )?;
        let (roll, pitch, yaw) = s.euler();
        let r = &p.reference;
        self.log.write_message(
            state_id,
            t,
            &message::PayloadState {
                t,
                x: s.position.x,
                y: s.position.y,
                z: s.position.z,
                vx: s.velocity.x,
                vy: s.velocity.y,
                vz: s.velocity.z,
                roll,
                pitch,
                yaw,
                wx: s.angular_velocity.x,
                wy: s.angular_velocity.y,
                wz: s.angular_velocity.z,
                x_ref: r.position.x,
                y_ref: r.position.y,
                z_ref: r.position.z,
                roll_ref: r.roll,
                pitch_ref: r.pitch,
                yaw_ref: r.yaw,
                tensions: &p.tensions,
            },
        )?;
        if !drawn {
            return Ok(());
        }
        let attach: Vec<nalgebra::Vector3<f64>> = body
            .attachments
            .iter()
            .map(|a| s.position + s.orientation * a)
            .collect();
        let mut plate = entity(t, "payload/plate".to_owned());
        // A fan from the centre of mass over consecutive attachment points.
        let mut points = Vec::with_capacity(3 * attach.len());
        for i in 0..attach.len() {
            points.push(visual_point(&s.position));
            points.push(visual_point(&attach[i]));
            points.push(visual_point(&attach[(i + 1) % attach.len()]));
        }
        plate.triangles.push(message::Triangles {
            pose: IDENTITY,
            points,
            color: Colour {
                r: 0.9,
                g: 0.75,
                b: 0.2,
                a: 0.8,
            },
            colors: [],
            indices: [],
        });
        scene.push(plate);
        let share = body.mass * 9.81 / attach.len() as f64;
        let mut tethers = entity(t, "payload/tethers".to_owned());
        for (i, a) in attach.iter().enumerate() {
            let Some(vehicle) = step.vehicles.get(i) else {
                continue;
            };
            let x = &vehicle.state;
            let agent = nalgebra::Vector3::new(x[0], x[1], x[2]);
            let tension = p.tensions.get(i).copied().unwrap_or(0.0);
            let load = (tension / (2.0 * share)).clamp(0.0, 1.0);
            tethers.lines.push(message::Line {
                kind: 0,
                pose: IDENTITY,
                thickness: 0.015,
                scale_invariant: false,
                points: vec![visual_point(a), visual_point(&agent)],
                color: Colour {
                    r: 0.5 + 0.5 * load,
                    g: 0.5 * (1.0 - load),
                    b: 0.5 * (1.0 - load),
                    a: 1.0,
                },
                colors: [],
                indices: [],
            });
        }
        scene.push(tethers);
        Ok(())
    }

    /// Writes the run's events (ground contacts, saturations) and `lines` (time \[s\], level,
    /// text: the faults flown and the failsafe's reactions, [`crate::simulate::reaction_lines`])
    /// as `/log` lines in time order, a last line at `end`, the metrics as metadata, and the
    /// summary. The events are known once the run is over (a saturation when it ends): the
    /// `/log` channel is written last, in time order.
    pub fn finish(
        mut self,
        events: &[Event],
        lines: &[(f64, u8, String)],
        metrics: &sim::Metrics,
        end: f64,
    ) -> Result<PathBuf, LogError> {
        let mut all: Vec<(f64, u8, String)> = events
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
        all.extend(lines.iter().cloned());
        all.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (t, level, text) in &all {
            self.log.log_line(*t, *level, "sim", text)?;
        }
        self.log.log_line(end, 2, "sim", "run complete")?;
        let metrics = serde_json::to_string(metrics).unwrap_or_default();
        self.log.metadata("metrics", &[("metrics", metrics)])?;
        self.log.finish()
    }
}

/// The first `/log` line of a run's log.
fn first_line(scenario: &str, seed: u64, vehicles: usize) -> String {
    format!("scenario {scenario} (seed {seed}), {vehicles} vehicle(s)")
}

/// Writes a whole simulated run ([`RunLog`]) after it: `metadata` entries as the `run` record.
pub fn write_run(
    path: &Path,
    run: &RunResult<AgentTelemetry>,
    coordination: &sim::Coordination,
    metadata: &[(&str, String)],
    lines: &[(f64, u8, String)],
) -> Result<PathBuf, LogError> {
    let mut log = RunLog::new(
        McapLog::create(path)?,
        run.control_dt,
        coordination,
        run.payload.as_ref().map(|p| &p.body),
        run.vehicles.len(),
        metadata,
        &first_line(&run.scenario, run.seed, run.vehicles.len()),
    )?;
    for k in 0..run.t.len() {
        log.step(&StepRecord::of(
            &run.t,
            &run.vehicles,
            run.payload.as_ref(),
            k,
        ))?;
    }
    let end = run.t.last().copied().unwrap_or(0.0);
    log.finish(&run.events, lines, &run.metrics, end)
}

/// A [`RunLog`] written on a thread of its own while the simulation runs: the simulation hands
/// it each step ([`RunLogStream::send`], from a [`sim::run_observed`] observer) and goes on;
/// the two cores of a Pi-class machine (or this one) each do one. The queue is bounded, so a
/// writer that falls behind slows the simulation rather than filling memory.
pub struct RunLogStream {
    path: PathBuf,
    sender: Option<std::sync::mpsc::SyncSender<Vec<StepRecord>>>,
    /// Batches the writer has written, handed back to be refilled: the records' memory is
    /// reused rather than allocated per step.
    written: std::sync::mpsc::Receiver<Vec<StepRecord>>,
    /// Steps not handed over yet.
    batch: Vec<StepRecord>,
    /// Records of a written batch not refilled yet.
    spare: Vec<StepRecord>,
    writer: std::thread::JoinHandle<Result<RunLog, LogError>>,
}

/// Steps handed to the writer thread at once: one wake-up of the writer per batch rather than
/// per step (a futex round trip per step cost the simulation ≈ 5 % by itself).
const STREAM_BATCH: usize = 10;
/// Batches queued for the writer thread.
const STREAM_QUEUE: usize = 8;

impl RunLogStream {
    /// Creates the log's file here — a path that cannot be written fails before the run — and
    /// starts the writer thread, which writes it ([`RunLog::new`], then each step). An earlier
    /// run's file at `path` is moved aside and deleted by the writer once it has caught up with
    /// the simulation: truncating it would free its pages on this thread, and ext4 flushes a
    /// file rewritten after a truncation when it is closed (`auto_da_alloc`), milliseconds each.
    pub fn start(
        path: &Path,
        scenario: &sim::Scenario,
        metadata: &[(&str, String)],
    ) -> Result<Self, LogError> {
        let io = |source| LogError::Io {
            path: path.to_path_buf(),
            source,
        };
        let previous = path.file_name().and_then(|name| {
            let aside = path.with_file_name(format!(".{}.previous", name.to_string_lossy()));
            std::fs::rename(path, &aside).ok().map(|()| aside)
        });
        let file = create_file(path)?;
        let vehicles = scenario.vehicles.len();
        let control_dt = scenario.control_dt();
        let coordination = scenario.coordination.clone();
        let payload = scenario.payload.as_ref().map(|p| p.body.clone());
        let metadata: Vec<(String, String)> = metadata
            .iter()
            .map(|(k, v)| ((*k).to_owned(), v.clone()))
            .collect();
        let first = first_line(&scenario.name, scenario.seed, vehicles);
        let (sender, batches) = std::sync::mpsc::sync_channel::<Vec<StepRecord>>(STREAM_QUEUE);
        // (room for every batch in flight: handing one back never blocks the writer)
        let (give_back, written) = std::sync::mpsc::sync_channel(STREAM_QUEUE + 2);
        let file_path = path.to_path_buf();
        let writer = std::thread::Builder::new()
            .name("log writer".into())
            .spawn(move || {
                let mut previous = previous;
                let write = || -> Result<RunLog, LogError> {
                    let metadata: Vec<(&str, String)> = metadata
                        .iter()
                        .map(|(k, v)| (k.as_str(), v.clone()))
                        .collect();
                    let mut log = RunLog::new(
                        McapLog::over(&file_path, file)?,
                        control_dt,
                        &coordination,
                        payload.as_ref(),
                        vehicles,
                        &metadata,
                        &first,
                    )?;
                    loop {
                        let batch = match batches.try_recv() {
                            Ok(batch) => batch,
                            Err(std::sync::mpsc::TryRecvError::Disconnected) => break,
                            Err(std::sync::mpsc::TryRecvError::Empty) => {
                                // Ahead of the simulation: the time to delete the earlier
                                // file (≈ 1 ms for a short run's log).
                                if let Some(previous) = previous.take() {
                                    let _ = std::fs::remove_file(previous);
                                    continue;
                                }
                                match batches.recv() {
                                    Ok(batch) => batch,
                                    Err(_) => break,
                                }
                            }
                        };
                        for step in &batch {
                            log.step(step)?;
                        }
                        let _ = give_back.try_send(batch);
                    }
                    Ok(log)
                };
                let written = write();
                // (also when writing failed: the next run would free its pages on its own
                // simulation thread)
                if let Some(previous) = previous {
                    let _ = std::fs::remove_file(previous);
                }
                written
            })
            .map_err(io)?;
        Ok(Self {
            path: path.to_path_buf(),
            sender: Some(sender),
            written,
            batch: Vec::with_capacity(STREAM_BATCH),
            spare: Vec::new(),
            writer,
        })
    }

    /// Queues the step `view` shows (handed over with the next [`STREAM_BATCH`] − 1), in the
    /// memory of a record the writer has written when there is one. A writer that failed has
    /// stopped taking them; [`RunLogStream::finish`] says why.
    pub fn send(&mut self, view: &sim::StepView<'_, AgentTelemetry>) {
        if self.spare.is_empty()
            && let Ok(batch) = self.written.try_recv()
        {
            self.spare = batch;
        }
        let record = match self.spare.pop() {
            Some(mut record) => {
                record.fill(view.t, view.vehicles, view.payload, view.k);
                record
            }
            None => StepRecord::of_view(view),
        };
        self.batch.push(record);
        if self.batch.len() >= STREAM_BATCH {
            self.hand_over();
        }
    }

    fn hand_over(&mut self) {
        // (the emptied vector of a written batch carries the next one)
        let empty = if self.spare.is_empty() && self.spare.capacity() >= STREAM_BATCH {
            std::mem::take(&mut self.spare)
        } else {
            Vec::with_capacity(STREAM_BATCH)
        };
        let batch = std::mem::replace(&mut self.batch, empty);
        if let Some(sender) = &self.sender
            && sender.send(batch).is_err()
        {
            // The writer stopped (an error it returns at the end): nothing more to queue.
            self.sender = None;
        }
    }

    /// Waits for the writer, then writes the end of the log ([`RunLog::finish`]).
    pub fn finish(
        mut self,
        run: &RunResult<AgentTelemetry>,
        lines: &[(f64, u8, String)],
    ) -> Result<PathBuf, LogError> {
        self.hand_over();
        self.sender = None;
        let log = self.writer.join().map_err(|_| LogError::Mcap {
            path: self.path.clone(),
            message: "the log writer thread panicked".to_owned(),
        })??;
        let end = run.t.last().copied().unwrap_or(0.0);
        log.finish(&run.events, lines, &run.metrics, end)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use onboard::log::json::WriteJson;
    use serde_json::Value;
    use std::collections::BTreeMap;

    #[test]
    fn a_step_is_logged_in_the_bytes_serde_json_writes() {
        // Every message a step writes, through the fast writer and through serde_json.
        let state = message::VehicleState {
            t: 0.025,
            x: 1.0 / 3.0,
            y: -2e-12,
            z: 2.0,
            vx: f64::NAN,
            vy: 0.0,
            vz: -0.0,
            roll: 0.1,
            pitch: -0.2,
            yaw: std::f64::consts::PI,
            roll_rate: 1e300,
            pitch_rate: f64::INFINITY,
            yaw_rate: 5e-324,
        };
        let mut fast = Vec::new();
        state.write_json(&mut fast);
        assert_eq!(fast, serde_json::to_vec(&state).expect("serializes"));
        let mut path = entity(1.5, "vehicle0/prediction".to_owned());
        path.lines.push(message::Line {
            kind: 0,
            pose: IDENTITY,
            thickness: 0.02,
            scale_invariant: false,
            points: vec![visual_point(&nalgebra::Vector3::new(0.123456, -7.0, 2.0))],
            color: colour(1),
            colors: [],
            indices: [],
        });
        let scene = [path];
        let update = message::SceneUpdate {
            deletions: [],
            entities: &scene,
        };
        fast.clear();
        update.write_json(&mut fast);
        assert_eq!(fast, serde_json::to_vec(&update).expect("serializes"));
    }

    /// The messages of a log's file, per topic, without `/log` (whose lines the two writers
    /// are given differently).
    fn messages(path: &Path) -> BTreeMap<String, Vec<(u64, Vec<u8>)>> {
        let bytes = std::fs::read(path).expect("the log");
        let mut topics: BTreeMap<String, Vec<(u64, Vec<u8>)>> = BTreeMap::new();
        for message in mcap::MessageStream::new(&bytes).expect("an MCAP file") {
            let message = message.expect("a message");
            if message.channel.topic != "/log" {
                let data = message.data.into_owned();
                let topic = topics.entry(message.channel.topic.clone()).or_default();
                topic.push((message.log_time, data));
            }
        }
        topics
    }

    #[test]
    fn a_log_written_beside_the_run_equals_the_log_written_after_it() {
        // The stream refills the records its writer hands back (payload, three vehicles):
        // no step may show a value left from the step the record held before.
        let dir = std::env::temp_dir();
        let streamed = dir.join(format!("streamed-{}.mcap", std::process::id()));
        let after = dir.join(format!("after-{}.mcap", std::process::id()));
        let options = crate::SimOptions {
            log_path: Some(streamed.clone()),
            overrides: vec![("duration".to_owned(), "3".to_owned())],
            ..crate::SimOptions::default()
        };
        let outcome =
            crate::run_scenario(crate::FLAGSHIP_SCENARIO, &options, &mut |_| {}).expect("runs");
        write_run(
            &after,
            &outcome.run,
            &outcome.scenario.coordination,
            &[],
            &[],
        )
        .expect("log");
        let (a, b) = (messages(&streamed), messages(&after));
        let _ = (
            std::fs::remove_file(&streamed),
            std::fs::remove_file(&after),
        );
        assert!(a.contains_key("/payload/state") && a.contains_key("/vehicle2/mpc"));
        assert_eq!(a["/vehicle0/state"].len(), outcome.run.t.len());
        assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
        for (topic, messages) in &a {
            assert!(messages == &b[topic], "{topic} differs");
        }
    }

    #[test]
    fn every_message_of_a_scenario_log_conforms_to_its_channel_schema() {
        // The flagship flies every kind of message: vehicles, payload, obstacles, scene, lines.
        let path = std::env::temp_dir().join(format!("schema-check-{}.mcap", std::process::id()));
        let options = crate::SimOptions {
            log_path: Some(path.clone()),
            overrides: vec![("duration".to_owned(), "0.5".to_owned())],
            ..crate::SimOptions::default()
        };
        crate::run_scenario(crate::FLAGSHIP_SCENARIO, &options, &mut |_| {}).expect("runs");
        let bytes = std::fs::read(&path).expect("the log");
        let _ = std::fs::remove_file(&path);
        let mut checked = std::collections::BTreeSet::new();
        for message in mcap::MessageStream::new(&bytes).expect("an MCAP file") {
            let message = message.expect("a message");
            let schema = message.channel.schema.as_ref().expect("a schema");
            let schema_json: Value = serde_json::from_slice(&schema.data).expect("JSON schema");
            assert_eq!(schema_json["title"], schema.name.as_str());
            assert_eq!(
                json::foxglove_readable(&schema_json),
                Ok(()),
                "{}",
                schema.name
            );
            let value: Value = serde_json::from_slice(&message.data).expect("JSON message");
            assert!(
                json::conforms(&value, &schema_json),
                "{} ({}): {value}",
                message.channel.topic,
                schema.name
            );
            checked.insert(schema.name.clone());
        }
        let expected = [
            "foxglove.FrameTransform",
            "foxglove.Log",
            "foxglove.PoseInFrame",
            "foxglove.SceneUpdate",
            "quad.Mpc",
            "quad.PayloadState",
            "quad.Pwm",
            "quad.Setpoint",
            "quad.VehicleState",
        ];
        assert_eq!(
            checked.iter().map(String::as_str).collect::<Vec<_>>(),
            expected
        );
    }
}
