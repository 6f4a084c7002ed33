//! The ground-station link of the comm task (docs/link.md, "Ground link"): MAVLink 2 over UDP,
//! signed with the ground key (link id 2), so QGroundControl, pymavlink and MAVSDK can watch
//! and command the vehicle. The vehicle never reads a keyboard: `flight ground` is the
//! thesis' operator keyboard as a client of this link.
//!
//! * telemetry ([`TELEMETRY`] rates, changeable with `MAV_CMD_SET_MESSAGE_INTERVAL`) to every
//!   configured station and to every address an authenticated frame came from;
//! * `COMMAND_LONG` arm, disarm, take-off, land, kill → an [`OperatorCommand`] to the failsafe,
//!   acknowledged with `COMMAND_ACK` from its [`CommandAnswer`] (denied with the reason);
//! * `SET_POSITION_TARGET_LOCAL_NED` → a [`TargetReference`] for the control task;
//! * the PARAM protocol over [`ParameterTable`], written to files on
//!   `MAV_CMD_PREFLIGHT_STORAGE`.
//!
//! Unsigned (unless [`GroundSettings::allow_unsigned`]), badly signed, replayed and stale frames
//! never get past the codec; they are counted by reason, reported in `SYS_STATUS` and in the
//! task report (`ground_drop_*`).

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::path::PathBuf;

use link::dialect::{MavMessage, MavParamError, MavResult, MavSeverity};
use link::ground::{self, CommandRequest, GroundRequest, ParamRef, VehicleCommand};
use link::{Inbound, Link, LinkConfig, UdpLink, WorldConvention};
use serde::{Deserialize, Serialize};

use super::{Plan, TaskError, TaskReport};
use crate::ipc::{TaskNode, TopicPublisher, TopicSubscriber};
use crate::rt::now_ns;
use crate::topics::{
    CommandAnswer, ControlTarget, FailsafeEvent, OperatorCommand, ParameterValues, PwmCommand,
    Stamp, StateEstimate, TargetReference, Topic, answer_codes, estimate_flags, service,
};
use vehicle::failsafe::{Command, Mode, Reaction, Trigger};
use vehicle::parameters::{ParameterError, ParameterTable, from_wire};

/// Link id of the ground link in the vehicle's signatures (docs/link.md).
pub const GROUND_LINK_ID: u8 = 2;
/// Stations learned from authenticated frames that are remembered (the oldest is forgotten).
pub const MAX_CLIENTS: usize = 8;
/// A learned station silent for this long is forgotten \[ns\].
pub const CLIENT_TIMEOUT_NS: u64 = 5_000_000_000;
/// How long an ack is kept to answer a retransmission of its command \[ns\].
const ACK_MEMORY_NS: u64 = 2_000_000_000;
/// How old the estimate or the control target may be and still be sent \[ns\].
const TELEMETRY_FRESH_NS: u64 = 500_000_000;
/// The slowest interval `MAV_CMD_SET_MESSAGE_INTERVAL` may ask for \[ns\].
const MAX_INTERVAL_NS: u64 = 60_000_000_000;
/// How long a command waits for the failsafe's answer before it is acknowledged as failed.
pub const ANSWER_TIMEOUT_NS: u64 = 500_000_000;
/// PARAM_VALUE messages sent per pass of the comm loop while a list is being sent.
const PARAMS_PER_PASS: usize = 8;
/// The fastest rate `MAV_CMD_SET_MESSAGE_INTERVAL` may ask for \[Hz\].
const MAX_RATE_HZ: f64 = 100.0;

/// The telemetry streams and their default rates \[Hz\] (message id, name, rate).
pub const TELEMETRY: [(u32, &str, f64); 8] = [
    (0, "HEARTBEAT", 1.0),
    (1, "SYS_STATUS", 1.0),
    (30, "ATTITUDE", 20.0),
    (31, "ATTITUDE_QUATERNION", 20.0),
    (32, "LOCAL_POSITION_NED", 20.0),
    (85, "POSITION_TARGET_LOCAL_NED", 10.0),
    (83, "ATTITUDE_TARGET", 10.0),
    (36, "SERVO_OUTPUT_RAW", 10.0),
];

/// The ground link of a flight (in the [`Plan`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroundSettings {
    /// Where each vehicle's ground link binds, `host:port` per vehicle.
    pub bind: Vec<String>,
    /// Ground stations the telemetry goes to (QGroundControl listens on UDP 14550).
    pub stations: Vec<String>,
    /// The ground key (hex, 32 bytes): the stations sign with it.
    pub key_hex: String,
    /// Accept unsigned frames (a lab bench only).
    #[serde(default)]
    pub allow_unsigned: bool,
    /// Where `MAV_CMD_PREFLIGHT_STORAGE` writes `params_v<i>.toml` and `controller_v<i>.toml`
    /// (default: the report folder).
    #[serde(default)]
    pub param_dir: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy)]
struct Stream {
    id: u32,
    default_ns: u64,
    /// None: stopped.
    interval_ns: Option<u64>,
    next_ns: u64,
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    request_id: u64,
    request: CommandRequest,
    deadline_ns: u64,
}

/// One vehicle's ground link: its socket, what it knows of the vehicle, and the parameter table.
pub struct GroundLink {
    vehicle: usize,
    system_id: u8,
    convention: WorldConvention,
    udp: UdpLink,
    stations: Vec<SocketAddr>,
    /// Stations learned from authenticated frames, least recently heard first.
    clients: VecDeque<(SocketAddr, u64)>,
    estimates: TopicSubscriber<StateEstimate>,
    events: TopicSubscriber<FailsafeEvent>,
    motors: TopicSubscriber<PwmCommand>,
    control_targets: TopicSubscriber<ControlTarget>,
    answers: TopicSubscriber<CommandAnswer>,
    commands: TopicPublisher<OperatorCommand>,
    targets: TopicPublisher<TargetReference>,
    parameter_values: TopicPublisher<ParameterValues>,
    parameter_seq: u64,
    estimate: Option<StateEstimate>,
    control_target: Option<ControlTarget>,
    pwm: [f64; 4],
    mode: Mode,
    /// A failsafe reaction (not the operator's command) is in force.
    failsafe: bool,
    streams: Vec<Stream>,
    pending: Vec<Pending>,
    /// Acks sent lately (request, result, reason, when): a retransmitted command (its ack was
    /// lost) gets the same ack again instead of running twice.
    recent_acks: VecDeque<(CommandRequest, MavResult, i32, u64)>,
    next_request: u64,
    command_seq: u64,
    target_seq: u64,
    parameters: ParameterTable,
    param_queue: VecDeque<usize>,
    param_dir: PathBuf,
    boot_ns: u64,
    /// Id of the last chunked STATUSTEXT.
    text_id: u16,
    /// Requests read in a poll, handled after it (the socket is borrowed while polling).
    inbox: Vec<(Result<GroundRequest, ground::RequestError>, (u8, u8))>,
}

fn io_error(what: &str) -> impl FnOnce(std::io::Error) -> TaskError + '_ {
    move |source| TaskError::Io {
        what: what.to_owned(),
        source,
    }
}

fn command_of(c: VehicleCommand) -> Option<Command> {
    Some(match c {
        VehicleCommand::Arm => Command::Arm,
        VehicleCommand::Disarm => Command::Disarm,
        VehicleCommand::TakeOff => Command::TakeOff,
        VehicleCommand::Land => Command::Land,
        VehicleCommand::Kill => Command::Kill,
        _ => return None,
    })
}

fn severity_of(reaction: Reaction) -> MavSeverity {
    match reaction {
        Reaction::None => MavSeverity::MAV_SEVERITY_INFO,
        Reaction::Hold => MavSeverity::MAV_SEVERITY_WARNING,
        Reaction::Descend | Reaction::Land => MavSeverity::MAV_SEVERITY_CRITICAL,
        Reaction::MotorsOff => MavSeverity::MAV_SEVERITY_EMERGENCY,
    }
}

impl GroundLink {
    /// The ground link of `vehicle`, if the plan has one.
    pub fn open(
        plan: &Plan,
        vehicle: usize,
        node: &TaskNode,
        params: model::Params,
        config: fmpc::cascade::CascadeConfig,
    ) -> Result<Option<Self>, TaskError> {
        let Some(settings) = &plan.ground else {
            return Ok(None);
        };
        let key = link::SigningKey::from_hex(&settings.key_hex)
            .map_err(|e| TaskError::Invalid(format!("ground key_hex: {e}")))?;
        let bind = settings.bind.get(vehicle).ok_or_else(|| {
            TaskError::Invalid(format!(
                "ground.bind has {} addresses, none for vehicle {vehicle}",
                settings.bind.len()
            ))
        })?;
        let bind = super::resolve(bind)
            .map_err(|e| TaskError::Invalid(format!("ground bind of vehicle {vehicle}: {e}")))?;
        let mut stations = Vec::with_capacity(settings.stations.len());
        for s in &settings.stations {
            stations.push(
                super::resolve(s)
                    .map_err(|e| TaskError::Invalid(format!("ground station `{s}`: {e}")))?,
            );
        }
        let system_id = Plan::system_id(vehicle);
        let mut config_link = LinkConfig::new(key, system_id, 1, GROUND_LINK_ID);
        config_link.allow_unsigned = settings.allow_unsigned;
        let convention = config_link.convention;
        let mut udp = UdpLink::bind(bind, Link::new(config_link))
            .map_err(io_error(&format!("binding the ground link at {bind}")))?;
        udp.set_destinations(stations.clone());
        // A station may be a broadcast address (a lab network's x.x.x.255).
        udp.set_broadcast(true)
            .map_err(io_error("allowing broadcast on the ground link"))?;
        let now = now_ns();
        let streams = TELEMETRY
            .iter()
            .map(|&(id, _, hz)| {
                let ns = (1e9 / hz) as u64;
                Stream {
                    id,
                    default_ns: ns,
                    interval_ns: Some(ns),
                    next_ns: now,
                }
            })
            .collect();
        Ok(Some(Self {
            vehicle,
            system_id,
            convention,
            udp,
            stations,
            clients: VecDeque::with_capacity(MAX_CLIENTS),
            estimates: node.subscriber::<StateEstimate>()?,
            events: node.subscriber::<FailsafeEvent>()?,
            motors: node.subscriber_on::<PwmCommand>(service::HW_MOTORS)?,
            control_targets: node.subscriber::<ControlTarget>()?,
            answers: node.subscriber::<CommandAnswer>()?,
            commands: node.publisher::<OperatorCommand>()?,
            targets: node.publisher::<TargetReference>()?,
            parameter_values: node.publisher::<ParameterValues>()?,
            parameter_seq: 0,
            estimate: None,
            control_target: None,
            pwm: [0.0; 4],
            mode: if plan.ground_start {
                Mode::Disarmed
            } else {
                Mode::Flying
            },
            failsafe: false,
            streams,
            pending: Vec::new(),
            recent_acks: VecDeque::with_capacity(16),
            next_request: u64::from(std::process::id()) << 32,
            command_seq: 0,
            target_seq: 0,
            parameters: ParameterTable::new(params, config),
            param_queue: VecDeque::new(),
            param_dir: settings
                .param_dir
                .clone()
                .unwrap_or_else(|| plan.report_dir.clone()),
            boot_ns: now,
            text_id: 0,
            inbox: Vec::with_capacity(16),
        }))
    }

    /// Where the link listens.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.udp.local_addr().ok()
    }

    /// One pass: the vehicle's topics, the socket, the answers due, the telemetry due.
    pub fn serve(&mut self, report: &mut TaskReport) -> Result<(), TaskError> {
        self.read_topics(report)?;
        self.read_socket(report)?;
        let inbox = std::mem::take(&mut self.inbox);
        for (request, sender) in &inbox {
            self.handle(request, *sender, report)?;
        }
        self.inbox = inbox;
        self.inbox.clear();
        self.expire_commands(report)?;
        self.send_params(report)?;
        self.send_telemetry(report)
    }

    /// The link's counters into the report.
    pub fn finish(&self, report: &mut TaskReport) {
        let counters = self.udp.link().counters();
        report.count("ground_accepted", counters.accepted);
        report.count("ground_dropped_total", counters.dropped());
        for (reason, n) in counters.by_reason() {
            if n > 0 {
                report.count(&format!("ground_drop_{reason}"), n);
            }
        }
    }

    /// Sends to the stations and clients. A failed send (an unreachable station, a dropped
    /// route) is counted, never an error: the ground link must not take the comm task, which
    /// carries the fixes and the peers, down with it.
    fn send(&mut self, msg: &MavMessage, report: &mut TaskReport) -> Result<(), TaskError> {
        match self.udp.send(msg) {
            Ok(_) => report.count("ground_sent", 1),
            Err(_) => report.count("ground_send_errors", 1),
        }
        Ok(())
    }

    fn ack(
        &mut self,
        request: &CommandRequest,
        result: MavResult,
        reason: i32,
        report: &mut TaskReport,
    ) -> Result<(), TaskError> {
        let now = now_ns();
        while self.recent_acks.front().is_some_and(|a| {
            now.saturating_sub(a.3) > ACK_MEMORY_NS || self.recent_acks.len() >= 16
        }) {
            self.recent_acks.pop_front();
        }
        self.recent_acks.push_back((*request, result, reason, now));
        self.send(&ground::command_ack(request, result, reason), report)
    }

    fn text(
        &mut self,
        severity: MavSeverity,
        text: &str,
        report: &mut TaskReport,
    ) -> Result<(), TaskError> {
        self.text_id = self.text_id.wrapping_add(1).max(1);
        for msg in ground::statustext(severity, text, self.text_id) {
            self.send(&msg, report)?;
        }
        Ok(())
    }

    fn read_topics(&mut self, report: &mut TaskReport) -> Result<(), TaskError> {
        let estimate = &mut self.estimate;
        self.estimates.drain(|e| *estimate = Some(e))?;
        let target = &mut self.control_target;
        self.control_targets.drain(|t| *target = Some(t))?;
        let pwm = &mut self.pwm;
        self.motors.drain(|m| {
            if let Ok(p) = m.to_pwm() {
                *pwm = [p[0], p[1], p[2], p[3]];
            }
        })?;
        let mut texts: Vec<(MavSeverity, String)> = Vec::new();
        let (mode, failsafe) = (&mut self.mode, &mut self.failsafe);
        self.events.drain(|e| {
            if let Ok((previous, m, trigger, r)) = e.decode() {
                *mode = m;
                // The operator's own commands (a land, a kill) are no failsafe.
                // A touchdown ends a failsafe landing: on the ground it is over.
                let commanded = matches!(trigger, Trigger::Command | Trigger::OperatorKill);
                let landed = m == Mode::Landed;
                *failsafe = !commanded && !landed && r != Reaction::None;
                let severity = match trigger {
                    _ if landed => MavSeverity::MAV_SEVERITY_NOTICE,
                    Trigger::Command => MavSeverity::MAV_SEVERITY_INFO,
                    Trigger::OperatorKill => MavSeverity::MAV_SEVERITY_WARNING,
                    _ => severity_of(r),
                };
                texts.push((
                    severity,
                    format!("{previous:?} -> {m:?}: {trigger:?}, {r:?}"),
                ));
            }
        })?;
        for (severity, text) in texts {
            self.text(severity, &text, report)?;
        }
        let mut answers: Vec<CommandAnswer> = Vec::new();
        self.answers.drain(|a| answers.push(a))?;
        for a in answers {
            let Some(k) = self
                .pending
                .iter()
                .position(|p| p.request_id == a.request_id)
            else {
                continue;
            };
            let pending = self.pending.swap_remove(k);
            if a.outcome == answer_codes::ACCEPTED {
                self.ack(&pending.request, MavResult::MAV_RESULT_ACCEPTED, 0, report)?;
                report.count("ground_commands_accepted", 1);
            } else {
                self.ack(
                    &pending.request,
                    MavResult::MAV_RESULT_DENIED,
                    i32::from(a.outcome),
                    report,
                )?;
                let mode = Mode::try_from(a.mode).unwrap_or_default();
                // Short enough for one STATUSTEXT (pymavlink does not reassemble chunks).
                let command = pending.request.command;
                let text = if a.outcome == answer_codes::NOT_READY {
                    format!("{command:?} refused: not ready (estimator, fix)")
                } else {
                    format!("{command:?} refused: not allowed in {mode:?}")
                };

                self.text(MavSeverity::MAV_SEVERITY_WARNING, &text, report)?;
                report.count("ground_commands_denied", 1);
            }
        }
        Ok(())
    }

    fn read_socket(&mut self, report: &mut TaskReport) -> Result<(), TaskError> {
        let own = self.system_id;
        let convention = self.convention;
        let now = now_ns();
        let (inbox, clients) = (&mut self.inbox, &mut self.clients);
        // Stations silent for CLIENT_TIMEOUT are forgotten.
        let before = clients.len();
        clients.retain(|(_, heard)| now.saturating_sub(*heard) < CLIENT_TIMEOUT_NS);
        let mut learned = clients.len() != before;
        let mut ignored = 0;
        self.udp
            .poll(64, |received, from| {
                // Only a signed frame teaches an address (an unsigned one, on a bench link that
                // lets them in, could name anyone as a telemetry target).
                if received.signature.is_some() {
                    match clients.iter().position(|(a, _)| *a == from) {
                        Some(k) => {
                            if let Some(mut c) = clients.remove(k) {
                                c.1 = now;
                                clients.push_back(c);
                            }
                        }
                        None => {
                            if clients.len() == MAX_CLIENTS {
                                clients.pop_front();
                            }
                            clients.push_back((from, now));
                            learned = true;
                        }
                    }
                }
                let sender = (received.header.system_id, received.header.component_id);
                let msg = match received.inbound {
                    Inbound::Other(msg) => msg,
                    _ => {
                        ignored += 1;
                        return;
                    }
                };
                match ground::request(&msg, own, sender, convention) {
                    Ok(Some(r)) => inbox.push((Ok(r), sender)),
                    Ok(None) => ignored += 1,
                    Err(e) => inbox.push((Err(e), sender)),
                }
            })
            .map_err(io_error("reading the ground link"))?;
        if ignored > 0 {
            report.count("ground_ignored", ignored);
        }
        if learned {
            let mut destinations = self.stations.clone();
            destinations.extend(
                self.clients
                    .iter()
                    .map(|(a, _)| *a)
                    .filter(|a| !self.stations.contains(a)),
            );
            self.udp.set_destinations(destinations);
            report.count("ground_client_changes", 1);
        }
        Ok(())
    }

    fn handle(
        &mut self,
        request: &Result<GroundRequest, ground::RequestError>,
        sender: (u8, u8),
        report: &mut TaskReport,
    ) -> Result<(), TaskError> {
        let request = match request {
            Ok(r) => r,
            Err(e) => {
                report.count("ground_requests_refused", 1);
                return self.text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("refused: {e}"),
                    report,
                );
            }
        };
        match request {
            GroundRequest::StationHeartbeat => report.count("ground_station_heartbeats", 1),
            GroundRequest::Command(c) => self.command(c, report)?,
            GroundRequest::Target(t) => {
                let m = TargetReference {
                    stamp: Stamp::now(self.target_seq),
                    position: t.position,
                    yaw: t.yaw.unwrap_or(0.0),
                    has_yaw: u8::from(t.yaw.is_some()),
                    reserved: [0; 7],
                };
                match m.validate() {
                    Ok(()) => {
                        self.targets.send(&m)?;
                        self.target_seq += 1;
                        report.count("ground_targets", 1);
                    }
                    Err(e) => {
                        report.count("ground_targets_refused", 1);
                        self.text(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("target refused: {e}"),
                            report,
                        )?;
                    }
                }
            }
            GroundRequest::ParamList => {
                self.param_queue.clear();
                self.param_queue.extend(0..self.parameters.len());
            }
            GroundRequest::ParamRead(r) => {
                let index = match r {
                    ParamRef::Index(i) => {
                        Some(usize::from(*i)).filter(|i| *i < self.parameters.len())
                    }
                    ParamRef::Name(n) => self.parameters.index_of(n),
                };
                match index {
                    Some(i) => self.send_param(i, report)?,
                    None => {
                        let (name, index) = match r {
                            ParamRef::Index(i) => (String::new(), Some(*i)),
                            ParamRef::Name(n) => (n.clone(), None),
                        };
                        let e = ground::param_error(
                            &name,
                            index,
                            MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST,
                            sender,
                        );
                        self.send(&e, report)?;
                    }
                }
            }
            GroundRequest::ParamSet { name, value } => {
                match self.parameters.set(name, from_wire(*value)) {
                    Ok(i) => {
                        report.count("ground_params_set", 1);
                        // The control and sensor tasks apply them the next time on the ground.
                        self.parameter_values.send(&ParameterValues::of(
                            Stamp::now(self.parameter_seq),
                            &self.parameters,
                        ))?;
                        self.parameter_seq += 1;
                        self.send_param(i, report)?;
                    }
                    Err(e) => {
                        report.count("ground_params_refused", 1);
                        let (error, index) = match &e {
                            ParameterError::Unknown(_) => {
                                (MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST, None)
                            }
                            _ => (
                                MavParamError::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
                                self.parameters.index_of(name),
                            ),
                        };
                        let msg = ground::param_error(
                            name,
                            index.and_then(|i| u16::try_from(i).ok()),
                            error,
                            sender,
                        );
                        self.send(&msg, report)?;
                        // The protocol's answer to a failed set: the value that stays.
                        if let Some(i) = index {
                            self.send_param(i, report)?;
                        }
                        self.text(MavSeverity::MAV_SEVERITY_WARNING, &e.to_string(), report)?;
                    }
                }
            }
        }
        Ok(())
    }

    fn command(&mut self, c: &CommandRequest, report: &mut TaskReport) -> Result<(), TaskError> {
        report.count("ground_commands", 1);
        if c.confirmation > 0 {
            let now = now_ns();
            let earlier = self.recent_acks.iter().rev().find(|a| {
                a.0.from == c.from && a.0.id == c.id && now.saturating_sub(a.3) <= ACK_MEMORY_NS
            });
            if let Some(&(_, result, reason, _)) = earlier {
                report.count("ground_commands_repeated", 1);
                return self.send(&ground::command_ack(c, result, reason), report);
            }
            // Still waiting for the failsafe: its ack will answer both.
            if self
                .pending
                .iter()
                .any(|p| p.request.from == c.from && p.request.id == c.id)
            {
                return Ok(());
            }
        }
        if let Some(command) = command_of(c.command) {
            let request_id = self.next_request;
            self.next_request += 1;
            self.commands.send(&OperatorCommand::request(
                Stamp::now(self.command_seq),
                command,
                request_id,
            ))?;
            self.command_seq += 1;
            self.pending.push(Pending {
                request_id,
                request: *c,
                deadline_ns: now_ns() + ANSWER_TIMEOUT_NS,
            });
            return Ok(());
        }
        let result = match c.command {
            // Files are written on the ground only (the write blocks this loop).
            VehicleCommand::StoreParameters if self.mode.motors_on() => {
                self.text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "parameters are written on the ground",
                    report,
                )?;
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED
            }
            VehicleCommand::StoreParameters => {
                let physical = self
                    .param_dir
                    .join(format!("params_v{}.toml", self.vehicle));
                let controller = self
                    .param_dir
                    .join(format!("controller_v{}.toml", self.vehicle));
                match self.parameters.save(&physical, &controller) {
                    Ok(()) => {
                        let text = format!("parameters written to {}", physical.display());
                        self.text(MavSeverity::MAV_SEVERITY_INFO, &text, report)?;
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    Err(e) => {
                        self.text(MavSeverity::MAV_SEVERITY_ERROR, &e.to_string(), report)?;
                        MavResult::MAV_RESULT_FAILED
                    }
                }
            }
            VehicleCommand::SetMessageInterval { id, interval_us } => {
                match self.streams.iter_mut().find(|s| s.id == id) {
                    Some(s) => {
                        s.interval_ns = match interval_us {
                            -1 => None,
                            us if us > 0 => Some(
                                (us as u64)
                                    .saturating_mul(1000)
                                    .clamp((1e9 / MAX_RATE_HZ) as u64, MAX_INTERVAL_NS),
                            ),
                            _ => Some(s.default_ns),
                        };
                        s.next_ns = now_ns();
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    None => MavResult::MAV_RESULT_DENIED,
                }
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        };
        self.ack(c, result, 0, report)
    }

    fn expire_commands(&mut self, report: &mut TaskReport) -> Result<(), TaskError> {
        let now = now_ns();
        while let Some(k) = self.pending.iter().position(|p| p.deadline_ns <= now) {
            let p = self.pending.swap_remove(k);
            self.ack(&p.request, MavResult::MAV_RESULT_FAILED, 0, report)?;
            self.text(
                MavSeverity::MAV_SEVERITY_ERROR,
                "command not answered: is the sensor task running?",
                report,
            )?;
            report.count("ground_commands_unanswered", 1);
        }
        Ok(())
    }

    fn send_param(&mut self, index: usize, report: &mut TaskReport) -> Result<(), TaskError> {
        let (Some(name), Some(value)) = (self.parameters.name(index), self.parameters.value(index))
        else {
            return Ok(());
        };
        let count = u16::try_from(self.parameters.len()).unwrap_or(u16::MAX);
        let msg = ground::param_value(name, value, index as u16, count);
        self.send(&msg, report)
    }

    fn send_params(&mut self, report: &mut TaskReport) -> Result<(), TaskError> {
        for _ in 0..PARAMS_PER_PASS {
            let Some(i) = self.param_queue.pop_front() else {
                break;
            };
            self.send_param(i, report)?;
        }
        Ok(())
    }

    fn send_telemetry(&mut self, report: &mut TaskReport) -> Result<(), TaskError> {
        let now = now_ns();
        let boot_ms = ((now - self.boot_ns) / 1_000_000) as u32;
        for k in 0..self.streams.len() {
            let s = self.streams[k];
            let Some(interval) = s.interval_ns else {
                continue;
            };
            if now < s.next_ns {
                continue;
            }
            // The next one an interval after this one's due time (the rate stays exact when a
            // pass is late); after a long stall, from now.
            self.streams[k].next_ns = if now - s.next_ns > interval {
                now.saturating_add(interval)
            } else {
                s.next_ns.saturating_add(interval)
            };
            if let Some(msg) = self.telemetry(s.id, boot_ms, now) {
                self.send(&msg, report)?;
            }
        }
        Ok(())
    }

    fn telemetry(&self, id: u32, boot_ms: u32, now: u64) -> Option<MavMessage> {
        let c = self.convention;
        let fresh = |stamp_ns: u64, limit_ns: u64| now.saturating_sub(stamp_ns) < limit_ns;
        // Old data is not sent as if it were live (a task that stopped publishing).
        let state = self
            .estimate
            .filter(|e| fresh(e.stamp.t_ns, TELEMETRY_FRESH_NS))
            .map(|e| e.state);
        let control_target = self
            .control_target
            .filter(|t| fresh(t.stamp.t_ns, TELEMETRY_FRESH_NS));
        Some(match id {
            0 => ground::heartbeat(&ground::VehicleStatus {
                mode: self.mode as u8,
                armed: matches!(
                    self.mode,
                    Mode::Armed | Mode::TakeOff | Mode::Flying | Mode::Landing
                ),
                airborne: self.mode.motors_on(),
                failsafe: self.failsafe,
            }),
            1 => {
                let flags = self
                    .estimate
                    .filter(|e| fresh(e.stamp.t_ns, 200_000_000))
                    .map_or(0, |e| e.flags);
                let health = ground::Health {
                    attitude: flags & estimate_flags::ATTITUDE_VALID != 0,
                    position: flags & estimate_flags::POSITION_VALID != 0,
                    control: self
                        .control_target
                        .is_some_and(|t| fresh(t.stamp.t_ns, 200_000_000)),
                    motors: self.mode.motors_on(),
                };
                ground::sys_status(&health, self.udp.link().counters())
            }
            30 => {
                let x = state?;
                ground::attitude(boot_ms, [x[6], x[7], x[8]], [x[9], x[10], x[11]], c)
            }
            31 => {
                let x = state?;
                ground::attitude_quaternion(boot_ms, [x[6], x[7], x[8]], [x[9], x[10], x[11]], c)
            }
            32 => {
                let x = state?;
                ground::local_position(boot_ms, [x[0], x[1], x[2]], [x[3], x[4], x[5]], c)
            }
            85 => {
                let t = control_target?;
                ground::position_target(boot_ms, t.position, t.yaw, c)
            }
            83 => {
                let t = control_target?;
                ground::attitude_target(boot_ms, t.attitude, t.thrust_fraction, c)
            }
            36 => ground::servo_output(((now - self.boot_ns) / 1000) as u32, self.pwm),
            _ => return None,
        })
    }
}
