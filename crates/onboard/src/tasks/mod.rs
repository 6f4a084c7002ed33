//! The vehicle's task processes (thesis 3.7, Table 3.14) and what starts them on a vehicle
//! ([`crate::launch`]).
//!
//! * [`sensor`] (100 Hz, owns the motors): IMU → Madgwick → EKF ([`vehicle::Observer`]), the
//!   failsafe state machine ([`vehicle::failsafe`]), the PWM written to the ESCs, and a fallback
//!   autopilot that lands the vehicle when the control task is gone.
//! * [`control`] (40 Hz): planner and fast-MPC cascade ([`vehicle::Agent`]) on the estimate,
//!   publishing the PWM command and the predicted trajectory, and journalling what each step
//!   consumed; the step itself is [`control::ControlLoop`], which `flight replay` re-runs on a log.
//! * [`comm`]: the signed MAVLink 2 links ([`link`]) to the peers and the positioning system
//!   over UDP: our state and prediction out, the peers' and the position fixes or anchor ranges
//!   in.
//! * [`logger`] (normal scheduling, nice +10): every topic of the vehicle into one MCAP file,
//!   polled every 10 ms, never in a real-time task's way.
//!
//! They talk only through the topics of [`crate::topics`] over iceoryx2 ([`crate::ipc`]); each
//! is started as its own process by `flight task <kind> --plan <file> --vehicle <i>`, where the
//! plan ([`Plan`]) says what every task of a flight needs to know (scenario, namespace, common
//! start time, UDP ports, the swarm key). [`crate::launch`] writes such a plan from a vehicle's
//! configuration and starts the tasks on board; `flight sil` writes one for a whole swarm,
//! starts the simulated world around the tasks, and collects their [`TaskReport`]s.

pub mod comm;
pub mod control;
pub mod ground_link;
pub mod hardware;
pub mod logger;
pub mod operator;
pub mod process;
pub mod sensor;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

use serde::{Deserialize, Serialize};

use crate::ipc::IpcError;
use crate::rt::{LoopStats, Percentiles};

/// Which task a process runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TaskKind {
    /// [`sensor`].
    Sensor,
    /// [`control`].
    Control,
    /// [`comm`].
    Comm,
    /// [`logger`].
    Logger,
    /// [`hardware`]: the MPU9250 and the ESCs, on the vehicle (`flight run`; SIL's world
    /// stands in for it, so it is not in [`TaskKind::ALL`]).
    Hardware,
}

impl TaskKind {
    /// Every kind, in start order (the sensor task owns the motors: it comes first; the
    /// logger, which only listens, last).
    pub const ALL: [TaskKind; 4] = [
        TaskKind::Sensor,
        TaskKind::Control,
        TaskKind::Comm,
        TaskKind::Logger,
    ];

    /// The name on the command line and in node names.
    pub fn name(self) -> &'static str {
        match self {
            TaskKind::Sensor => "sensor",
            TaskKind::Control => "control",
            TaskKind::Comm => "comm",
            TaskKind::Logger => "logger",
            TaskKind::Hardware => "hardware",
        }
    }

    /// The iceoryx2 node name of this task of `vehicle`.
    pub fn node_name(self, vehicle: usize) -> String {
        format!("v{vehicle}/{}", self.name())
    }
}

impl std::str::FromStr for TaskKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .chain([TaskKind::Hardware])
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                format!("unknown task `{s}` (sensor, control, comm, logger or hardware)")
            })
    }
}

/// A fault the SIL supervisor injects at a time of the flight.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Fault {
    /// SIGKILL the vehicle's control process at `t` \[s\].
    KillControl {
        /// Vehicle index.
        vehicle: usize,
        /// Flight time \[s\].
        t: f64,
    },
    /// Start a new control process for the vehicle at `t` (after a [`Fault::KillControl`]).
    RestartControl {
        /// Vehicle index.
        vehicle: usize,
        /// Flight time \[s\].
        t: f64,
    },
    /// The positioning system sends the vehicle nothing from `t` for `duration` seconds.
    FixLoss {
        /// Vehicle index.
        vehicle: usize,
        /// Flight time \[s\].
        t: f64,
        /// Length \[s\].
        duration: f64,
    },
    /// The vehicle's radio stops transmitting to its peers at `t` (they lose it as a peer).
    Silence {
        /// Vehicle index.
        vehicle: usize,
        /// Flight time \[s\].
        t: f64,
    },
}

impl std::str::FromStr for Fault {
    type Err = String;
    /// `kill-control:V@T`, `restart-control:V@T`, `fix-loss:V@T+D`, `silence:V@T`.
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || {
            format!(
                "bad fault `{s}`: expected kill-control:V@T, restart-control:V@T, fix-loss:V@T+D or silence:V@T"
            )
        };
        let (kind, rest) = s.split_once(':').ok_or_else(bad)?;
        let (vehicle, when) = rest.split_once('@').ok_or_else(bad)?;
        let vehicle: usize = vehicle.trim().parse().map_err(|_| bad())?;
        let number = |v: &str| -> Result<f64, String> {
            v.trim()
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && *x >= 0.0)
                .ok_or_else(bad)
        };
        Ok(match kind.trim() {
            "kill-control" => Fault::KillControl {
                vehicle,
                t: number(when)?,
            },
            "restart-control" => Fault::RestartControl {
                vehicle,
                t: number(when)?,
            },
            "silence" => Fault::Silence {
                vehicle,
                t: number(when)?,
            },
            "fix-loss" => {
                let (t, d) = when.split_once('+').ok_or_else(bad)?;
                Fault::FixLoss {
                    vehicle,
                    t: number(t)?,
                    duration: number(d)?,
                }
            }
            _ => return Err(bad()),
        })
    }
}

/// What every task of one flight needs to know; written by the supervisor as JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// Root of the iceoryx2 service names of this flight (unique per SIL run).
    pub namespace: String,
    /// The scenario file.
    pub scenario_path: PathBuf,
    /// Scenario overrides (`key`, `value`), as `flight sim --set`.
    pub overrides: Vec<(String, String)>,
    /// Controller profile (None: the scenario's).
    pub profile: Option<String>,
    /// Flight time zero \[ns, `CLOCK_MONOTONIC`\]: every loop's deadlines are aligned to it.
    pub epoch_ns: u64,
    /// The tasks stop at this time \[ns, `CLOCK_MONOTONIC`\].
    pub end_ns: u64,
    /// Where each vehicle's comm task is reached, `host:port` per vehicle (loopback ports in
    /// SIL, the vehicles' network addresses in flight).
    pub comm_addresses: Vec<String>,
    /// Where this plan's comm task binds when that is not its entry of `comm_addresses` (on a
    /// vehicle: `0.0.0.0:<port>`). `None` in SIL.
    #[serde(default)]
    pub comm_bind: Option<String>,
    /// The vehicles start on the ground, disarmed, motors off, and fly once the operator arms
    /// them and commands the take-off (`flight command`). SIL's default (false) starts them
    /// hovering at their initial positions, armed, in flight.
    #[serde(default)]
    pub ground_start: bool,
    /// The vehicle's I²C devices (`flight run`); `None` in SIL, where the world stands in.
    #[serde(default)]
    pub hardware: Option<hardware::HardwareSettings>,
    /// The ground-station link ([`ground`]); `None`: no ground link.
    #[serde(default)]
    pub ground: Option<ground_link::GroundSettings>,
    /// The swarm's MAVLink signing key (hex).
    pub key_hex: String,
    /// Where each task writes its [`TaskReport`].
    pub report_dir: PathBuf,
    /// Ask for SCHED_FIFO and mlockall.
    pub realtime: bool,
    /// The faults of the flight (the comm task acts on [`Fault::Silence`] itself).
    pub faults: Vec<Fault>,
    /// Each vehicle's log goes on in a new file after this long \[s\] (the logger task's
    /// segments: one MCAP file's index stays in memory until the file is closed).
    #[serde(default = "default_log_segment_s")]
    pub log_segment_s: f64,
}

/// [`Plan::log_segment_s`]'s default: five minutes.
pub const DEFAULT_LOG_SEGMENT_S: f64 = 300.0;

fn default_log_segment_s() -> f64 {
    DEFAULT_LOG_SEGMENT_S
}

/// Why a task could not run.
#[derive(Debug, thiserror::Error)]
pub enum TaskError {
    /// The plan file.
    #[error("plan {path}: {detail}")]
    Plan {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        detail: String,
    },
    /// The scenario.
    #[error(transparent)]
    Scenario(#[from] mission::MissionError),
    /// The controller profile.
    #[error(transparent)]
    Config(#[from] vehicle::config::ConfigError),
    /// The autopilot refused the configuration.
    #[error("the autopilot: {0}")]
    Agent(#[from] fmpc::cascade::CascadeError),
    /// The observer refused its settings.
    #[error("the observer: {0}")]
    Observer(String),
    /// iceoryx2.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The logger's MCAP file.
    #[error(transparent)]
    Log(#[from] crate::log::LogError),
    /// A message failed its validation.
    #[error(transparent)]
    Topic(#[from] crate::topics::TopicError),
    /// A socket.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The error.
        source: std::io::Error,
    },
    /// The simulated world of a software-in-the-loop flight.
    #[error("the simulated world: {0}")]
    World(String),
    /// Anything else that makes the flight impossible.
    #[error("{0}")]
    Invalid(String),
}

impl Plan {
    /// Reads a plan file.
    pub fn load(path: &Path) -> Result<Self, TaskError> {
        let text = std::fs::read_to_string(path).map_err(|e| TaskError::Plan {
            path: path.to_path_buf(),
            detail: e.to_string(),
        })?;
        serde_json::from_str(&text).map_err(|e| TaskError::Plan {
            path: path.to_path_buf(),
            detail: e.to_string(),
        })
    }

    /// Writes it, readable by its owner only (it holds the swarm and ground keys).
    pub fn save(&self, path: &Path) -> Result<(), TaskError> {
        use std::io::Write;
        use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
        let error = |e: &dyn std::fmt::Display| TaskError::Plan {
            path: path.to_path_buf(),
            detail: e.to_string(),
        };
        let text = serde_json::to_string_pretty(self).map_err(|e| error(&e))?;
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .mode(0o600)
            .open(path)
            .map_err(|e| error(&e))?;
        // An existing file keeps its mode on open: narrow it too.
        file.set_permissions(std::fs::Permissions::from_mode(0o600))
            .map_err(|e| error(&e))?;
        file.write_all(text.as_bytes()).map_err(|e| error(&e))
    }

    /// The scenario with its overrides.
    pub fn scenario(&self) -> Result<mission::Scenario, TaskError> {
        let path = self.scenario_path.to_string_lossy();
        Ok(mission::scenario::load_scenario(&path, &self.overrides)?.0)
    }

    /// The controller profile at the scenario's control rate.
    pub fn cascade_config(
        &self,
        scenario: &mission::Scenario,
    ) -> Result<fmpc::cascade::CascadeConfig, TaskError> {
        let profile = self
            .profile
            .clone()
            .unwrap_or_else(|| scenario.controller_profile.clone());
        let (mut config, _) = vehicle::config::load_profile(&profile)?;
        config.rate_hz = scenario.controller_rate_hz;
        Ok(config)
    }

    /// The swarm key.
    pub fn key(&self) -> Result<link::SigningKey, TaskError> {
        link::SigningKey::from_hex(&self.key_hex)
            .map_err(|e| TaskError::Invalid(format!("plan key_hex: {e}")))
    }

    /// Flight time of the monotonic instant `t_ns` \[s\] (negative before the epoch).
    pub fn flight_time(&self, t_ns: u64) -> f64 {
        (t_ns as i128 - self.epoch_ns as i128) as f64 * 1e-9
    }

    /// The monotonic instant of flight time `t` \[ns\].
    pub fn instant(&self, t: f64) -> u64 {
        let ns = self.epoch_ns as f64 + t.max(0.0) * 1e9;
        if ns.is_finite() { ns as u64 } else { u64::MAX }
    }

    /// Whether the flight is over (its end passed or a stop was requested).
    pub fn finished(&self) -> bool {
        stop_requested() || crate::rt::now_ns() >= self.end_ns
    }

    /// The address vehicle `i`'s comm task is reached at.
    pub fn comm_address(&self, i: usize) -> Result<SocketAddr, TaskError> {
        let text = self.comm_addresses.get(i).ok_or_else(|| {
            TaskError::Invalid(format!(
                "vehicle {i}: the plan has {} comm addresses",
                self.comm_addresses.len()
            ))
        })?;
        resolve(text).map_err(|e| TaskError::Invalid(format!("comm address of vehicle {i}: {e}")))
    }

    /// The address vehicle `i`'s comm task binds to.
    pub fn comm_bind_address(&self, i: usize) -> Result<SocketAddr, TaskError> {
        match &self.comm_bind {
            Some(text) => resolve(text).map_err(|e| TaskError::Invalid(format!("comm_bind: {e}"))),
            None => self.comm_address(i),
        }
    }

    /// MAVLink system id of vehicle `i` (1-based; 0 is broadcast).
    pub fn system_id(vehicle: usize) -> u8 {
        (vehicle + 1).min(199) as u8
    }
}

/// MAVLink system id of the positioning system (the SIL world sends the anchor ranges as it).
pub const POSITIONING_SYSTEM_ID: u8 = 200;

/// `host:port` (a name resolved by the system, first address taken) as a socket address.
pub fn resolve(text: &str) -> Result<SocketAddr, String> {
    use std::net::ToSocketAddrs;
    text.to_socket_addrs()
        .map_err(|e| format!("`{text}`: {e}"))?
        .next()
        .ok_or_else(|| format!("`{text}` resolves to no address"))
}

static STOP: OnceLock<Arc<AtomicBool>> = OnceLock::new();

fn stop_flag() -> &'static Arc<AtomicBool> {
    STOP.get_or_init(|| Arc::new(AtomicBool::new(false)))
}

/// Whether SIGTERM or SIGINT arrived (or [`request_stop`] was called).
pub fn stop_requested() -> bool {
    stop_flag().load(Ordering::Relaxed)
}

/// Asks every task loop of this process to end.
pub fn request_stop() {
    stop_flag().store(true, Ordering::Relaxed);
}

/// SIGTERM and SIGINT end the task loops cleanly (report written, nodes removed).
pub fn install_stop_handler() {
    for signal in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        if let Err(e) = signal_hook::flag::register(signal, Arc::clone(stop_flag())) {
            eprintln!("warning: cannot install the handler of signal {signal}: {e}");
        }
    }
}

/// A loop's timing in a report.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LoopSummary {
    /// Nominal period \[ns\].
    pub period_ns: u64,
    /// Iterations.
    pub iterations: u64,
    /// Deadline misses.
    pub deadline_misses: u64,
    /// |period − T| \[ns\]: p50, p99, max.
    pub jitter_ns: [u64; 3],
    /// Wake-up latency after the deadline \[ns\]: p50, p99, max.
    pub wake_latency_ns: [u64; 3],
}

impl From<&LoopStats> for LoopSummary {
    fn from(s: &LoopStats) -> Self {
        let three = |p: Percentiles| [p.p50, p.p99, p.max];
        Self {
            period_ns: s.period_ns,
            iterations: s.iterations,
            deadline_misses: s.deadline_misses,
            jitter_ns: three(s.jitter_percentiles()),
            wake_latency_ns: three(s.latency_percentiles()),
        }
    }
}

/// What a task did, written as JSON when it ends.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TaskReport {
    /// `sensor`, `control`, `comm` or `logger`.
    pub task: String,
    /// Vehicle index.
    pub vehicle: usize,
    /// Process id.
    pub pid: u32,
    /// The real-time request's outcome ([`crate::rt::RealtimeReport`]).
    pub realtime: String,
    /// Whether SCHED_FIFO and mlockall were both granted.
    pub realtime_granted: bool,
    /// The periodic loop.
    pub main_loop: LoopSummary,
    /// State estimate published → received by the control task \[ns\]: p50, p99, max (control
    /// task only).
    pub estimate_latency_ns: Option<[u64; 3]>,
    /// Named counters (messages, drops by reason, fallbacks …).
    pub counters: Vec<(String, u64)>,
    /// CPU time the task's thread used \[ns\] (what logging costs: the logger's).
    #[serde(default)]
    pub cpu_time_ns: u64,
}

impl TaskReport {
    /// Adds to counter `name`.
    pub fn count(&mut self, name: &str, n: u64) {
        match self.counters.iter_mut().find(|(k, _)| k == name) {
            Some((_, v)) => *v += n,
            None => self.counters.push((name.to_owned(), n)),
        }
    }

    /// Counter `name` (0 if absent).
    pub fn counter(&self, name: &str) -> u64 {
        self.counters
            .iter()
            .find(|(k, _)| k == name)
            .map_or(0, |(_, v)| *v)
    }

    /// The [`crate::rt::rt_flags`] of a [`crate::topics::LoopTiming`] for this task.
    pub fn rt_flags(&self) -> u8 {
        if self.realtime_granted {
            crate::rt::rt_flags::FIFO | crate::rt::rt_flags::MLOCK
        } else {
            0
        }
    }

    /// Writes it to `dir/<task>-v<vehicle>-<pid>.json`.
    pub fn save(&self, dir: &Path) -> Result<PathBuf, TaskError> {
        let path = dir.join(format!("{}-v{}-{}.json", self.task, self.vehicle, self.pid));
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| TaskError::Invalid(format!("report: {e}")))?;
        std::fs::write(&path, text).map_err(|source| TaskError::Io {
            what: format!("writing {}", path.display()),
            source,
        })?;
        Ok(path)
    }
}

/// What every task loads before its loop: the scenario, the vehicle's parameters and the
/// controller profile, its iceoryx2 node (after asking for its Table 3.14 priority), and its
/// report, started.
struct TaskContext {
    scenario: mission::Scenario,
    params: model::Params,
    config: fmpc::cascade::CascadeConfig,
    node: crate::ipc::TaskNode,
    report: TaskReport,
}

impl TaskContext {
    fn new(plan: &Plan, kind: TaskKind, vehicle: usize, priority: u8) -> Result<Self, TaskError> {
        let scenario = plan.scenario()?;
        let params = scenario
            .vehicles
            .get(vehicle)
            .ok_or_else(|| TaskError::Invalid(format!("no vehicle {vehicle} in the scenario")))?
            .params;
        let config = plan.cascade_config(&scenario)?;
        let (realtime, realtime_granted) = if plan.realtime {
            let r = crate::rt::try_realtime(priority);
            (r.to_string(), r.fully_granted())
        } else {
            ("not requested".to_owned(), false)
        };
        let node =
            crate::ipc::TaskNode::new(&kind.node_name(vehicle), &plan.namespace, vehicle as u8)?;
        Ok(Self {
            scenario,
            params,
            config,
            node,
            report: TaskReport {
                task: kind.name().to_owned(),
                vehicle,
                pid: std::process::id(),
                realtime,
                realtime_granted,
                ..TaskReport::default()
            },
        })
    }
}

use vehicle::agent::bounded;

/// Runs task `kind` of `vehicle` under `plan` until the flight ends; writes its report.
pub fn run_task(kind: TaskKind, plan: &Plan, vehicle: usize) -> Result<TaskReport, TaskError> {
    if vehicle >= plan.comm_addresses.len() {
        return Err(TaskError::Invalid(format!(
            "vehicle {vehicle}: the plan has {} vehicles",
            plan.comm_addresses.len()
        )));
    }
    let cpu_start = crate::rt::thread_cpu_ns();
    let mut report = match kind {
        TaskKind::Sensor => sensor::run(plan, vehicle)?,
        TaskKind::Control => control::run(plan, vehicle)?,
        TaskKind::Comm => comm::run(plan, vehicle)?,
        TaskKind::Logger => logger::run(plan, vehicle)?,
        TaskKind::Hardware => {
            let settings = plan.hardware.as_ref().ok_or_else(|| {
                TaskError::Invalid("the plan has no [hardware] (SIL simulates it)".into())
            })?;
            hardware::run(plan, vehicle, settings)?
        }
    };
    report.cpu_time_ns = crate::rt::thread_cpu_ns().saturating_sub(cpu_start);
    report.save(&plan.report_dir)?;
    Ok(report)
}

/// Sleeps until `epoch_ns` (tasks start their loops together at flight time zero).
fn wait_for_epoch(plan: &Plan) {
    crate::rt::sleep_until_ns(plan.epoch_ns);
}

/// The first deadline grid point of period `period_ns` at or after now, on the grid that
/// starts at the epoch (a restarted task keeps the others' phase).
fn aligned_start(plan: &Plan, period_ns: u64) -> u64 {
    let now = crate::rt::now_ns();
    if now <= plan.epoch_ns {
        return plan.epoch_ns;
    }
    let periods = (now - plan.epoch_ns).div_ceil(period_ns);
    plan.epoch_ns + periods * period_ns
}
