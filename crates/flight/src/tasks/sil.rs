//! Software in the loop: the vehicles' task processes, as they run on the vehicles, flown in
//! real time against the simulator.
//!
//! The supervisor ([`run`]) loads the scenario, writes the [`Plan`], starts the simulated
//! world, then one sensor, control and comm process per vehicle (`flight task …`), and after
//! the flight collects their reports. The world ([`sim::World`]: plants, payload, sensors)
//! steps on the plant-rate grid of the real clock and stands in for the hardware:
//!
//! * IMU: each sample is published on the vehicle's `hw/imu` topic (the MPU9250 driver's place);
//! * motors: the newest command on `hw/motors` (the PCA9685's place) drives the plant;
//! * UWB: each fix's anchor ranges are sent as a signed `QUAD_ANCHOR_RANGES` datagram to the
//!   vehicle's comm task, as a positioning system would;
//! * the network between the vehicles is real: the comm tasks' UDP over loopback.
//!
//! Faults ([`Fault`]) are injected by the supervisor (killing and restarting a control process,
//! withholding fixes) or by the comm task (a silent radio). The vehicles' true states are
//! recorded at the control rate and scored with the same metrics as `flight sim`.

use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::time::Duration;

use link::{Link, LinkConfig, UdpLink};
use serde::{Deserialize, Serialize};
use sim::{
    Measurement, Metrics, Scenario, TransportBounds, TransportCheck, VehicleTrace, World,
    WorldOutput,
};

use super::{Fault, POSITIONING_SYSTEM_ID, Plan, TaskError, TaskKind, TaskReport};
use crate::failsafe::{Mode, Reaction, Trigger};
use crate::ipc::{TaskNode, TopicPublisher, TopicSubscriber};
use crate::rt::{now_ns, sleep_until_ns};
use crate::topics::{FailsafeEvent, ImuSample, PwmCommand, Stamp, service};

pub use onboard::tasks::process::TASK_WRAPPER_ENV;
use onboard::tasks::process::{Running, start_task};

/// How to fly a SIL run.
#[derive(Debug, Clone)]
pub struct SilOptions {
    /// Scenario name in `scenarios/` or a path.
    pub scenario: String,
    /// Scenario overrides.
    pub overrides: Vec<(String, String)>,
    /// Controller profile (None: the scenario's).
    pub profile: Option<String>,
    /// Where the plan and the reports go.
    pub report_dir: PathBuf,
    /// Time between starting the processes and flight time zero \[s\].
    pub startup: f64,
    /// Ask for real-time priorities.
    pub realtime: bool,
    /// Run the tasks as threads of this process instead of processes (tests; no faults that
    /// kill processes).
    pub threads: bool,
    /// Faults to inject.
    pub faults: Vec<Fault>,
    /// The vehicles start on the ground, disarmed ([`Plan::ground_start`]): arm and take off
    /// with `flight command`.
    pub ground_start: bool,
    /// A ground-station link for every vehicle ([`super::ground_link`]).
    pub ground: Option<GroundOptions>,
    /// The length of a log segment \[s\] ([`Plan::log_segment_s`]).
    pub log_segment_s: f64,
}

/// The ground link of a SIL flight: each vehicle binds a free loopback port.
#[derive(Debug, Clone)]
pub struct GroundOptions {
    /// Stations the telemetry goes to (QGroundControl: `127.0.0.1:14550`).
    pub stations: Vec<String>,
    /// The ground key; `None` with `allow_unsigned`: the vehicles sign with the flight's key,
    /// which no station knows (they accept unsigned frames only).
    pub key: Option<link::SigningKey>,
    /// Accept unsigned frames (a lab bench).
    pub allow_unsigned: bool,
}

impl SilOptions {
    /// Defaults for `scenario`: reports in `results/sil/<scenario>/`, 1.5 s start-up, real time
    /// requested, processes.
    pub fn new(scenario: &str) -> Self {
        let stem = Path::new(scenario)
            .file_stem()
            .map_or_else(|| scenario.to_owned(), |s| s.to_string_lossy().into_owned());
        Self {
            scenario: scenario.to_owned(),
            overrides: Vec::new(),
            profile: None,
            report_dir: PathBuf::from("results/sil").join(stem),
            startup: 1.5,
            realtime: true,
            threads: false,
            faults: Vec::new(),
            ground_start: false,
            ground: None,
            log_segment_s: super::DEFAULT_LOG_SEGMENT_S,
        }
    }
}

/// A failsafe transition seen by the supervisor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SeenTransition {
    /// Vehicle.
    pub vehicle: usize,
    /// Flight time of the event \[s\].
    pub t: f64,
    /// Mode after.
    pub mode: u8,
    /// Trigger code.
    pub trigger: u8,
    /// Reaction code.
    pub reaction: u8,
    /// Detail.
    pub detail: u32,
    /// Where the reaction holds or descends (the estimate when it began) \[m\].
    pub anchor: [f64; 3],
}

impl SeenTransition {
    /// Whether it is (mode, trigger, reaction).
    pub fn is(&self, mode: Mode, trigger: Trigger, reaction: Reaction) -> bool {
        self.mode == mode as u8 && self.trigger == trigger as u8 && self.reaction == reaction as u8
    }
}

/// The outcome of a SIL flight.
#[derive(Debug, Clone, Serialize)]
pub struct SilOutcome {
    /// Scenario name.
    pub scenario: String,
    /// The metrics of the vehicles' true trajectories (as `flight sim` computes them).
    pub metrics: Metrics,
    /// Every task's report (a killed task has none; a restarted one adds its own).
    pub reports: Vec<TaskReport>,
    /// The failsafe transitions, in order.
    pub transitions: Vec<SeenTransition>,
    /// Plant steps the world ran late by more than one step (it catches up).
    pub world_late_steps: u64,
    /// The world's IMU samples and UWB fixes sent.
    pub measurements_sent: u64,
    /// True positions of each vehicle at the control rate (x, y, z), for the tests.
    pub positions: Vec<Vec<[f64; 3]>>,
    /// Flight time of each recorded position \[s\].
    pub t: Vec<f64>,
    /// Resident memory of the task processes, sampled every [`MEMORY_SAMPLE_PERIOD`] of
    /// flight time (empty with `--threads`).
    pub memory: Vec<MemorySample>,
    /// With a payload: its trace at the control rate (and its metrics in `metrics.payload`).
    #[serde(skip)]
    pub payload: Option<sim::PayloadTrace>,
    /// With a payload: the transport's figures against [`sim::TransportBounds`]' defaults.
    pub transport: Option<sim::TransportCheck>,
}

/// Flight time between two memory samples of the task processes \[s\].
pub const MEMORY_SAMPLE_PERIOD: f64 = 5.0;

/// The resident memory of every task process at one instant.
#[derive(Debug, Clone, Serialize)]
pub struct MemorySample {
    /// Flight time \[s\].
    pub t: f64,
    /// (task, vehicle, resident set \[kB\]) of each running task process.
    pub processes: Vec<(String, usize, u64)>,
}

/// Resident set size of process `pid` \[kB\] (`/proc/<pid>/status`), if it runs.
fn resident_kb(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

impl SilOutcome {
    /// The reports of task `kind` of `vehicle`.
    pub fn reports_of(&self, kind: TaskKind, vehicle: usize) -> impl Iterator<Item = &TaskReport> {
        self.reports
            .iter()
            .filter(move |r| r.task == kind.name() && r.vehicle == vehicle)
    }

    /// A summary table of the loops and links.
    pub fn table(&self) -> String {
        let mut s = String::from(
            "| task | vehicle | iterations | deadline misses | jitter p99 [µs] | estimate latency p50 / p99 [µs] | real time |\n|---|---|---|---|---|---|---|\n",
        );
        for r in &self.reports {
            let latency = r.estimate_latency_ns.map_or("–".to_owned(), |l| {
                format!("{:.1} / {:.1}", l[0] as f64 / 1e3, l[1] as f64 / 1e3)
            });
            s += &format!(
                "| {} | {} | {} | {} | {:.1} | {} | {} |\n",
                r.task,
                r.vehicle,
                r.main_loop.iterations,
                r.main_loop.deadline_misses,
                r.main_loop.jitter_ns[1] as f64 / 1e3,
                latency,
                if r.realtime_granted {
                    "granted"
                } else {
                    "refused"
                },
            );
        }
        s
    }
}

/// A world's error as the supervisor reports it: the scenario's own errors as they are.
fn world_error(e: sim::SimError) -> TaskError {
    match e {
        sim::SimError::Mission(e) => TaskError::Scenario(e),
        e => TaskError::World(e.to_string()),
    }
}

/// Free UDP ports on loopback (bound and released; the tasks bind them right after).
fn free_ports(n: usize) -> Result<Vec<u16>, TaskError> {
    let sockets = (0..n)
        .map(|_| UdpSocket::bind("127.0.0.1:0"))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|source| TaskError::Io {
            what: "finding free UDP ports".into(),
            source,
        })?;
    sockets
        .iter()
        .map(|s| s.local_addr().map(|a| a.port()))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|source| TaskError::Io {
            what: "finding free UDP ports".into(),
            source,
        })
}

/// A fresh key per SIL flight (the swarm key of a real flight comes from its configuration).
fn flight_key(namespace: &str) -> link::SigningKey {
    // Not a secret: the processes are local; it only has to differ between runs.
    let seed = format!("quadswarm sil {namespace} {}", now_ns());
    link::SigningKey::from_passphrase(&seed)
        .unwrap_or_else(|_| link::SigningKey::new([7; 32]).expect("a constant key is valid"))
}

/// The hardware of one vehicle as the world sees it.
struct Hardware {
    imu: TopicPublisher<ImuSample>,
    motors: TopicSubscriber<PwmCommand>,
    events: TopicSubscriber<FailsafeEvent>,
    comm: SocketAddr,
    imu_seq: u64,
    /// Commands received but stamped after the plant step being simulated (the world runs
    /// late): (stamp \[ns\], PWM), oldest first.
    pending_motors: std::collections::VecDeque<(u64, model::Pwm)>,
    _node: TaskNode,
}

/// Flies scenario `options.scenario` in SIL (module docs).
pub fn run(options: &SilOptions) -> Result<SilOutcome, TaskError> {
    let (scenario, path) = crate::simulate::load_scenario(&options.scenario, &options.overrides)?;
    if scenario.sensors.imu.is_none() || scenario.sensors.uwb.is_none() {
        return Err(TaskError::Invalid(format!(
            "scenario `{}`: SIL flies on the sensors, so it needs [sensors.imu] and [sensors.uwb] \
             (e.g. --set sensors.imu.rate_hz=100 --set sensors.uwb.rate_hz=10)",
            scenario.name
        )));
    }
    // The scenario's `task_kill` faults are the supervisor's, as the command line's are.
    let mut faults = options.faults.clone();
    for f in &scenario.faults {
        if let sim::FaultKind::TaskKill { restart_after } = f.kind {
            faults.push(Fault::KillControl {
                vehicle: f.vehicle,
                t: f.start,
            });
            if let Some(after) = restart_after {
                faults.push(Fault::RestartControl {
                    vehicle: f.vehicle,
                    t: f.start + after,
                });
            }
        }
    }
    let options = &SilOptions {
        faults,
        ..options.clone()
    };
    if options.threads
        && options
            .faults
            .iter()
            .any(|f| matches!(f, Fault::KillControl { .. } | Fault::RestartControl { .. }))
    {
        return Err(TaskError::Invalid(
            "killing or restarting a task needs processes, not --threads".into(),
        ));
    }
    // Refused here, before any task starts, rather than by every logger.
    super::logger::segment_ns(options.log_segment_s).map_err(TaskError::Invalid)?;
    std::fs::create_dir_all(&options.report_dir).map_err(|source| TaskError::Io {
        what: format!("creating {}", options.report_dir.display()),
        source,
    })?;
    // Reports of an earlier run in the same folder must not be mistaken for this one's.
    if let Ok(entries) = std::fs::read_dir(&options.report_dir) {
        for entry in entries.flatten() {
            if entry.path().extension().is_some_and(|e| e == "json") {
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }
    let _ = crate::ipc::cleanup_dead_nodes();
    let namespace = format!("quadswarm-sil-{}", std::process::id());
    let n = scenario.vehicles.len();
    let comm_ports = free_ports(n)?;
    let startup_ns = (options.startup.max(0.1) * 1e9) as u64;
    let epoch_ns = now_ns() + startup_ns;
    let end_ns = epoch_ns + (scenario.duration * 1e9) as u64;
    let key = flight_key(&namespace);
    let ground = match &options.ground {
        Some(g) => {
            let ports = free_ports(n)?;
            for (i, p) in ports.iter().enumerate() {
                eprintln!(
                    "ground link: vehicle {i} (system {}) at 127.0.0.1:{p}",
                    Plan::system_id(i)
                );
            }
            Some(super::ground_link::GroundSettings {
                bind: ports.iter().map(|p| format!("127.0.0.1:{p}")).collect(),
                stations: g.stations.clone(),
                key_hex: g.key.as_ref().unwrap_or(&key).to_hex(),
                allow_unsigned: g.allow_unsigned,
                param_dir: None,
            })
        }
        None => None,
    };
    let plan = Plan {
        namespace: namespace.clone(),
        scenario_path: path.clone(),
        overrides: options.overrides.clone(),
        profile: options.profile.clone(),
        epoch_ns,
        end_ns,
        comm_addresses: comm_ports
            .iter()
            .map(|p| format!("127.0.0.1:{p}"))
            .collect(),
        comm_bind: None,
        ground_start: options.ground_start,
        ground,
        hardware: None,
        key_hex: key.to_hex(),
        report_dir: options.report_dir.clone(),
        realtime: options.realtime,
        faults: options.faults.clone(),
        log_segment_s: options.log_segment_s,
    };
    let plan_path = options.report_dir.join("plan.json");
    plan.save(&plan_path)?;

    // The world's side of the hardware, before any task starts (they find the services).
    let mut hardware = Vec::with_capacity(n);
    for (i, port) in comm_ports.iter().enumerate() {
        let node = TaskNode::new(&format!("v{i}/hw"), &namespace, i as u8)?;
        hardware.push(Hardware {
            imu: node.publisher_on::<ImuSample>(service::HW_IMU)?,
            motors: node.subscriber_on::<PwmCommand>(service::HW_MOTORS)?,
            events: node.subscriber::<FailsafeEvent>()?,
            comm: SocketAddr::from(([127, 0, 0, 1], *port)),
            imu_seq: 0,
            pending_motors: std::collections::VecDeque::with_capacity(16),
            _node: node,
        });
    }
    let mut positioning = UdpLink::bind(
        "127.0.0.1:0",
        Link::new(LinkConfig::new(key, POSITIONING_SYSTEM_ID, 1, 0)),
    )
    .map_err(|source| TaskError::Io {
        what: "binding the positioning system's socket".into(),
        source,
    })?;

    let mut running: Vec<(TaskKind, usize, Running)> = Vec::new();
    for i in 0..n {
        for kind in TaskKind::ALL {
            running.push((
                kind,
                i,
                start_task(kind, i, &plan, &plan_path, options.threads)?,
            ));
        }
    }
    let flown = fly_world(
        &scenario,
        &plan,
        &mut hardware,
        &mut positioning,
        &mut running,
        options,
        &plan_path,
    );
    // Whatever happened, the tasks end: at the plan's end they stop by themselves; a failed
    // world stops them with SIGTERM.
    if flown.is_err() {
        for (_, _, r) in &running {
            if let Running::Process(child) = r {
                let _ = nix::sys::signal::kill(
                    nix::unistd::Pid::from_raw(child.id() as i32),
                    nix::sys::signal::Signal::SIGTERM,
                );
            }
        }
    }
    let grace = now_ns() + 5_000_000_000;
    for (kind, vehicle, r) in running {
        match r {
            Running::Process(mut child) => loop {
                match child.try_wait() {
                    Ok(Some(_)) => break,
                    Ok(None) if now_ns() < grace => std::thread::sleep(Duration::from_millis(20)),
                    _ => {
                        eprintln!(
                            "warning: the {} task of vehicle {vehicle} did not stop; killed",
                            kind.name()
                        );
                        let _ = child.kill();
                        let _ = child.wait();
                        break;
                    }
                }
            },
            Running::Thread(handle) => match handle.join() {
                // Threads write their reports like the processes.
                Ok(Ok(_)) => {}
                Ok(Err(e)) => eprintln!(
                    "warning: the {} task of vehicle {vehicle}: {e}",
                    kind.name()
                ),
                Err(_) => eprintln!(
                    "warning: the {} task of vehicle {vehicle} panicked",
                    kind.name()
                ),
            },
        }
    }
    let mut flown = flown?;
    // The reports: the files the tasks wrote.
    let mut reports = Vec::new();
    if let Ok(entries) = std::fs::read_dir(&options.report_dir) {
        let mut paths: Vec<PathBuf> = entries
            .flatten()
            .map(|e| e.path())
            .filter(|p| {
                p.extension().is_some_and(|e| e == "json")
                    && p.file_name()
                        .is_some_and(|f| f != "plan.json" && f != "outcome.json")
            })
            .collect();
        paths.sort();
        for p in paths {
            if let Ok(text) = std::fs::read_to_string(&p)
                && let Ok(r) = serde_json::from_str::<TaskReport>(&text)
            {
                reports.push(r);
            }
        }
    }
    flown.reports = reports;
    if let Ok(text) = serde_json::to_string_pretty(&flown) {
        let _ = std::fs::write(options.report_dir.join("outcome.json"), text);
    }
    let _ = crate::ipc::cleanup_dead_nodes();
    Ok(flown)
}

/// The failsafe transitions vehicle `i`'s sensor task published since the last call.
fn drain_transitions(
    hw: &mut Hardware,
    i: usize,
    plan: &Plan,
    out: &mut Vec<SeenTransition>,
) -> Result<usize, crate::ipc::IpcError> {
    hw.events.drain(|e| {
        out.push(SeenTransition {
            vehicle: i,
            t: plan.flight_time(e.stamp.t_ns),
            mode: e.mode,
            trigger: e.trigger,
            reaction: e.reaction,
            detail: e.detail,
            anchor: e.anchor,
        });
    })
}

/// The world's real-time loop (module docs), with the supervisor's faults.
#[allow(clippy::too_many_arguments)]
fn fly_world(
    scenario: &Scenario,
    plan: &Plan,
    hardware: &mut [Hardware],
    positioning: &mut UdpLink,
    running: &mut Vec<(TaskKind, usize, Running)>,
    options: &SilOptions,
    plan_path: &Path,
) -> Result<SilOutcome, TaskError> {
    let mut world = World::new(scenario).map_err(world_error)?;
    let h = world.dt();
    let h_ns = (h * 1e9).round() as u64;
    let sub = scenario.plant_steps_per_control();
    let total_steps = (scenario.duration / h).round() as usize;
    let mut traces: Vec<VehicleTrace<()>> = world
        .plants()
        .iter()
        .map(|p| VehicleTrace::with_capacity(*p.params(), total_steps / sub + 1))
        .collect();
    let mut times = Vec::new();
    let mut events = Vec::new();
    let mut transitions = Vec::new();
    let mut late = 0u64;
    let mut sent = 0u64;
    let mut pending: Vec<Fault> = options.faults.clone();
    let mut failure: Option<TaskError> = None;
    let mut memory = Vec::new();
    let memory_every = ((MEMORY_SAMPLE_PERIOD / h).round() as usize).max(1);
    let mut payload_trace = world
        .payload()
        .map(|p| sim::PayloadTrace::new(p.body().clone(), total_steps / sub + 1));

    sleep_until_ns(plan.epoch_ns);
    while world.steps() < total_steps && failure.is_none() {
        let k = world.steps();
        let deadline = plan.epoch_ns + (k as u64 + 1) * h_ns;
        let now = now_ns();
        if now > deadline + h_ns {
            late += 1;
        } else {
            sleep_until_ns(deadline);
        }
        let t = world.time();
        if k.is_multiple_of(memory_every) {
            let processes: Vec<(String, usize, u64)> = running
                .iter_mut()
                .filter_map(|(kind, v, r)| match r {
                    Running::Process(child) => matches!(child.try_wait(), Ok(None))
                        .then(|| resident_kb(child.id()))
                        .flatten()
                        .map(|kb| (kind.name().to_string(), *v, kb)),
                    _ => None,
                })
                .collect();
            if !processes.is_empty() {
                memory.push(MemorySample { t, processes });
            }
        }
        // Faults due now. A process fault is due at its flight time (the clock of the tasks and
        // their failsafe), not the world's: a world running late under load would otherwise
        // kill the task late, seconds after the time the fault names (seen: 1.7 s in CI).
        let flight_t = now_ns().saturating_sub(plan.epoch_ns) as f64 * 1e-9;
        pending.retain(|f| match *f {
            Fault::KillControl { vehicle, t: at } if flight_t >= at => {
                for (kind, v, r) in running.iter_mut() {
                    if *kind == TaskKind::Control
                        && *v == vehicle
                        && let Running::Process(child) = r
                    {
                        // SIGKILL: no chance to clean up, as in a crash.
                        let _ = child.kill();
                    }
                }
                false
            }
            Fault::RestartControl { vehicle, t: at } if flight_t >= at => {
                match start_task(TaskKind::Control, vehicle, plan, plan_path, false) {
                    Ok(r) => running.push((TaskKind::Control, vehicle, r)),
                    Err(e) => failure = Some(e),
                }
                false
            }
            _ => true,
        });
        // Motors: each vehicle's newest command written by the start of this plant step. A
        // world running late (catching up) must not apply a command to sim time before the
        // sensor task wrote it: the plant would see it earlier than the vehicle's observer.
        let step_start_ns = plan.epoch_ns + k as u64 * h_ns;
        for (i, hw) in hardware.iter_mut().enumerate() {
            let pending = &mut hw.pending_motors;
            hw.motors.drain(|cmd| {
                if let Ok(pwm) = cmd.to_pwm() {
                    if pending.len() == pending.capacity() {
                        pending.pop_front();
                    }
                    pending.push_back((cmd.stamp.t_ns, pwm));
                }
            })?;
            let mut newest = None;
            while pending.front().is_some_and(|(t, _)| *t <= step_start_ns) {
                newest = pending.pop_front().map(|(_, pwm)| pwm);
            }
            if let Some(pwm) = newest {
                world.plants_mut()[i].command(&pwm);
            }
            drain_transitions(hw, i, plan, &mut transitions)?;
        }
        if k.is_multiple_of(sub) {
            times.push(t);
            for (i, trace) in traces.iter_mut().enumerate() {
                let plant = &world.plants()[i];
                trace.states.push(*plant.state());
                trace.pwm.push(plant.command_pwm());
                trace.commanded_pwm.push(plant.command_pwm());
                trace.motor_pwm.push(plant.motor_pwm());
                trace.saturated.push(false);
                trace.references.push(scenario.reference_at(i, t));
                trace.disturbances.push(world.disturbance(i, t));
                trace.telemetry.push(());
                trace.formation_references.push(None);
            }
            if let (Some(p), Some(trace)) = (world.payload(), &mut payload_trace) {
                trace.record(p, scenario.payload_reference_at(t));
            }
        }
        let mut publish_error = None;
        world
            .step(&mut |out| match out {
                WorldOutput::Contact(c) => events.push(sim::Event::GroundContact(c)),
                WorldOutput::Measurement(i, Measurement::Imu(s)) => {
                    let hw = &mut hardware[i];
                    // Stamped with the sample's instant on the common clock (flight time + epoch).
                    if let Ok(mut m) = ImuSample::from_sim(&s, hw.imu_seq) {
                        m.stamp = Stamp::new(plan.instant(s.t), hw.imu_seq);
                        hw.imu_seq += 1;
                        if let Err(e) = hw.imu.send(&m) {
                            publish_error.get_or_insert(e);
                        }
                        sent += 1;
                        traces[i].imu_samples += 1;
                    }
                }
                WorldOutput::Measurement(i, Measurement::Ranges(r)) => {
                    let withheld = options.faults.iter().any(|f| match *f {
                        Fault::FixLoss {
                            vehicle,
                            t: at,
                            duration,
                        } => vehicle == i && r.t >= at && r.t < at + duration,
                        _ => false,
                    });
                    if withheld {
                        return;
                    }
                    let mut ranges = link::AnchorRanges {
                        sender: POSITIONING_SYSTEM_ID,
                        // (wire times are UNIX time: docs/link.md)
                        t_us: crate::rt::ClockPair::now().to_unix_ns(plan.instant(r.t)) / 1000,
                        anchor_ids: [0; link::messages::MAX_ANCHORS],
                        ranges: [0.0; link::messages::MAX_ANCHORS],
                        count: r.count.min(link::messages::MAX_ANCHORS),
                    };
                    for k in 0..ranges.count {
                        ranges.anchor_ids[k] = k as u16;
                        ranges.ranges[k] = r.ranges[k];
                    }
                    if let Ok(msg) = ranges.to_message() {
                        let _ = positioning.send_to(&msg, hardware[i].comm);
                        sent += 1;
                        traces[i].range_fixes += 1;
                    }
                }
            })
            .map_err(world_error)?;
        if let Some(e) = publish_error {
            return Err(e.into());
        }
        if let (Some(p), Some(trace)) = (world.payload(), &mut payload_trace) {
            trace.watch(p, world.time());
        }
    }
    if let Some(e) = failure {
        return Err(e);
    }
    // Drain the last transitions.
    for (i, hw) in hardware.iter_mut().enumerate() {
        drain_transitions(hw, i, plan, &mut transitions)?;
    }
    let mut metrics = Metrics::compute_with(
        &times,
        &traces,
        &events,
        scenario.control_dt(),
        scenario.coordination.schedule.vicinity,
        scenario.coordination.formation.as_deref(),
    );
    metrics.min_obstacle_distance =
        sim::metrics::min_obstacle_distance(&traces, &scenario.coordination.obstacles);
    if let Some(trace) = &payload_trace {
        metrics.payload = Some(sim::metrics::payload_metrics(&times, trace));
    }
    let positions: Vec<Vec<[f64; 3]>> = traces
        .iter()
        .map(|t| t.states.iter().map(|s| [s[0], s[1], s[2]]).collect())
        .collect();
    // The transport judged as `flight sim`'s runs are (sim::TransportCheck).
    let run = sim::RunResult {
        scenario: scenario.name.clone(),
        seed: scenario.seed,
        control_dt: scenario.control_dt(),
        t: times,
        vehicles: traces,
        events,
        metrics,
        payload: payload_trace,
    };
    let transport = TransportCheck::of(&run, scenario, TransportBounds::default());
    Ok(SilOutcome {
        scenario: scenario.name.clone(),
        metrics: run.metrics,
        reports: Vec::new(),
        transitions,
        world_late_steps: late,
        measurements_sent: sent,
        positions,
        t: run.t,
        memory,
        payload: run.payload,
        transport,
    })
}
