//! `flight replay`: a vehicle's flight log fed back through its control step.
//!
//! The control task journals what each step consumed ([`ControlStep`]: the wake-up time, the
//! skipped deadlines, the estimate flown on and the peer packets, failsafe events, operator
//! targets and parameter sets drained). Replay reads the log ([`crate::log_reader`]), rebuilds
//! the controller from the files the log carries (metadata `run`: plan, `scenario_toml`,
//! `profile_toml`), feeds each journalled step's logged inputs, in the task's order, through
//! the same [`ControlLoop`], and compares every output — PWM command, control target,
//! prediction — with the logged one as the logger writes it. With the same build the two are
//! equal bit for bit (JSON numbers read back exactly); otherwise the first difference is
//! reported: the step, the topic, the field, both values.
//!
//! `--set NAME=VALUE` changes a parameter of the PARAM table ([`crate::parameters`]: `MASS`,
//! `POS_Q0`, …) or a scenario key (`flight sim --set`'s syntax) before the replay; the replayed
//! outputs then go to a new log for comparison.
//!
//! A step whose inputs the logger did not record (it lost them) cannot be replayed: the replay
//! stops there and says so. A restarted control task starts a new journal (step 0): replay
//! starts a new controller there, as the restarted task did.

use std::path::{Path, PathBuf};

use serde_json::Value;

use super::control::{ControlLoop, ControlOutputs};
use super::logger::{FlightLog, Logged};
use super::{Plan, TaskError, TaskReport};
use crate::log_reader::{LogFile, LogMessage, LogReadError};
use crate::topics::{
    ControlStep, ControlTarget, FailsafeEvent, MAX_PARAMETERS, MAX_PREDICTION, NO_MESSAGE,
    ParameterValues, PeerState, Prediction, PwmCommand, STATES, Stamp, StateEstimate,
    TargetReference, Trajectory, control_inputs, service,
};

/// Why a log could not be replayed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The log could not be read.
    #[error(transparent)]
    Log(#[from] LogReadError),
    /// The log is not a vehicle's flight log with a control journal.
    #[error("{path}: {reason}")]
    NotReplayable {
        /// The log.
        path: PathBuf,
        /// What is missing.
        reason: String,
    },
    /// A logged message could not be decoded.
    #[error("{topic} message {seq}: field `{field}` missing or invalid")]
    Decode {
        /// Its topic.
        topic: &'static str,
        /// Its sequence number.
        seq: u64,
        /// The field.
        field: String,
    },
    /// A `--set` that is neither a parameter nor a scenario key, or an invalid value.
    #[error("--set {0}")]
    Set(String),
    /// The controller could not be built.
    #[error(transparent)]
    Task(#[from] TaskError),
    /// The new log could not be written.
    #[error(transparent)]
    Write(#[from] crate::log::LogError),
}

/// What to replay.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// The vehicle's log (`<report_dir>/v<i>.mcap`).
    pub log: PathBuf,
    /// Changes before the replay: `(NAME, VALUE)`, a parameter or a scenario key.
    pub set: Vec<(String, String)>,
    /// Where the replayed outputs go (default with `set`: `<log>.replay.mcap`; without: none).
    pub out: Option<PathBuf>,
}

/// The first output that differs from the log.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Difference {
    /// The control step (index in its journal).
    pub step: u64,
    /// Its flight time \[s\].
    pub t: f64,
    /// The output's topic.
    pub topic: String,
    /// The field (dotted path) that differs first.
    pub field: String,
    /// The logged value.
    pub logged: Value,
    /// The replayed value.
    pub replayed: Value,
}

/// What a replay found.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ReplayOutcome {
    /// The log replayed.
    pub log: PathBuf,
    /// The vehicle.
    pub vehicle: usize,
    /// Control steps replayed.
    pub steps: u64,
    /// Control tasks in the log (a restart starts another).
    pub incarnations: u64,
    /// Outputs compared with the log.
    pub compared: u64,
    /// Outputs equal to the logged ones, bit for bit.
    pub identical: u64,
    /// Replayed outputs the logger had not recorded (it lost them).
    pub not_logged: u64,
    /// The first difference (none: the replay reproduced the log).
    pub first_difference: Option<Difference>,
    /// Differing outputs in all.
    pub differences: u64,
    /// Where the replay stopped early and why (an input the logger lost).
    pub stopped: Option<String>,
    /// The changes replayed with.
    pub set: Vec<(String, String)>,
    /// The log of the replayed outputs, if written.
    pub out: Option<PathBuf>,
}

impl ReplayOutcome {
    /// Whether the replay reproduced every logged output.
    pub fn reproduced(&self) -> bool {
        self.first_difference.is_none() && self.stopped.is_none() && self.compared > 0
    }
}

/// One topic's logged messages in log order, found by sequence number from a cursor.
struct Stream<'a> {
    messages: Vec<(u64, &'a Value)>,
    cursor: usize,
}

impl<'a> Stream<'a> {
    fn of(log: &'a LogFile, topic: &'a str) -> Self {
        let messages = log
            .messages_of(topic)
            .map(|m: &LogMessage| (m.data["stamp"]["seq"].as_u64().unwrap_or(u64::MAX), &m.data))
            .collect();
        Self {
            messages,
            cursor: 0,
        }
    }

    /// The message with sequence number `seq`: the first from the cursor on, else the first
    /// anywhere (a restarted publisher counts from 0 again); the cursor moves past it.
    fn find(&mut self, seq: u64) -> Option<&'a Value> {
        let at = self.messages[self.cursor..]
            .iter()
            .position(|(s, _)| *s == seq)
            .map(|i| i + self.cursor)
            .or_else(|| self.messages.iter().position(|(s, _)| *s == seq))?;
        self.cursor = at + 1;
        Some(self.messages[at].1)
    }

    /// `count` messages from the one with sequence number `first` on.
    fn take(&mut self, first: u64, count: u32) -> Option<Vec<&'a Value>> {
        if count == 0 {
            return Some(Vec::new());
        }
        let head = self.find(first)?;
        let mut out = vec![head];
        for _ in 1..count {
            let (_, m) = self.messages.get(self.cursor)?;
            out.push(*m);
            self.cursor += 1;
        }
        Some(out)
    }
}

/// Replays `options.log` (module docs).
pub fn replay(options: &ReplayOptions) -> Result<ReplayOutcome, ReplayError> {
    let log = crate::log_reader::read(&options.log)?;
    let not_replayable = |reason: &str| ReplayError::NotReplayable {
        path: options.log.clone(),
        reason: reason.to_owned(),
    };
    let run = log
        .metadata
        .get("run")
        .ok_or_else(|| not_replayable("no `run` metadata: not a vehicle's flight log"))?;
    if !log.channels.contains_key(service::CONTROL_STEP) {
        if run.contains_key("controller_profile") && run.contains_key("scenario") {
            return replay_simulation(options, &log);
        }
        return Err(not_replayable(
            "no control_step channel: a log from before the control journal",
        ));
    }
    let mut plan: Plan = run
        .get("plan")
        .and_then(|p| serde_json::from_str(p).ok())
        .ok_or_else(|| not_replayable("metadata run.plan missing or invalid"))?;
    let vehicle: usize = run
        .get("vehicle")
        .and_then(|v| v.parse().ok())
        .ok_or_else(|| not_replayable("metadata run.vehicle missing"))?;
    let scenario_text = run.get("scenario_toml").filter(|t| !t.is_empty());
    let profile_text = run.get("profile_toml").filter(|t| !t.is_empty());
    let (Some(scenario_text), Some(profile_text)) = (scenario_text, profile_text) else {
        return Err(not_replayable(
            "metadata run.scenario_toml or run.profile_toml missing",
        ));
    };

    // The controller as flown, then the changes: PARAM names first, else scenario keys.
    let build = |plan: &Plan| -> Result<_, ReplayError> {
        let pairs: Vec<(&str, &str)> = plan
            .overrides
            .iter()
            .map(|(k, v)| (k.as_str(), v.as_str()))
            .collect();
        let scenario = sim::Scenario::from_toml_str_with_overrides(scenario_text, &pairs)
            .map_err(|e| ReplayError::Set(e.to_string()))?;
        let mut config = crate::config::parse_profile(profile_text, Path::new("run.profile_toml"))
            .map_err(|e| not_replayable(&e.to_string()))?;
        config.rate_hz = scenario.controller_rate_hz;
        let params = scenario
            .vehicles
            .get(vehicle)
            .ok_or_else(|| not_replayable("the vehicle is not in the scenario"))?
            .params;
        Ok((
            scenario,
            crate::parameters::ParameterTable::new(params, config),
        ))
    };
    let (_, probe) = build(&plan)?;
    let (parameter_sets, scenario_sets) = split_sets(&options.set, &probe)?;
    plan.overrides.extend(scenario_sets);
    let (scenario, mut table) = build(&plan)?;
    for (name, value) in &parameter_sets {
        table
            .set(name, *value)
            .map_err(|e| ReplayError::Set(format!("{name}={value}: {e}")))?;
    }
    let (params, config) = (*table.params(), *table.config());
    let new_controller = || ControlLoop::new(&plan, vehicle, scenario.clone(), params, config);

    let mut outcome = ReplayOutcome {
        log: options.log.clone(),
        vehicle,
        set: options.set.clone(),
        ..ReplayOutcome::default()
    };
    let out_path = options
        .out
        .clone()
        .or_else(|| (!options.set.is_empty()).then(|| options.log.with_extension("replay.mcap")));
    let mut out_log = match &out_path {
        Some(path) => Some(ReplayLog::create(
            path,
            &options.log,
            &options.set,
            &plan,
            vehicle,
        )?),
        None => None,
    };

    let mut estimates = Stream::of(&log, service::STATE_ESTIMATE);
    let mut inputs: Vec<Stream> = control_inputs::TOPICS
        .iter()
        .map(|topic| Stream::of(&log, topic))
        .collect();
    let mut logged_outputs = [
        Stream::of(&log, service::PWM_COMMAND),
        Stream::of(&log, service::CONTROL_TARGET),
        Stream::of(&log, service::PREDICTION),
    ];
    let mut report = TaskReport::default();
    let mut control: Option<ControlLoop> = None;
    let mut estimate: Option<StateEstimate> = None;
    for message in log.messages_of(service::CONTROL_STEP) {
        let step = control_step(&message.data)?;
        if step.stamp.seq == 0 || control.is_none() {
            control = Some(new_controller()?);
            outcome.incarnations += 1;
            estimate = None;
        }
        let Some(controller) = control.as_mut() else {
            break;
        };
        let t = plan.flight_time(step.stamp.t_ns);
        // The inputs, in the task's order.
        let mut missing = None;
        for (i, stream) in inputs.iter_mut().enumerate() {
            let Some(messages) = stream.take(step.consumed_first[i], step.consumed_count[i]) else {
                missing = Some(control_inputs::TOPICS[i]);
                break;
            };
            for m in messages {
                match i {
                    control_inputs::PEER_STATE => controller.peer(&peer_state(m)?),
                    control_inputs::FAILSAFE => {
                        controller.failsafe_event(&failsafe_event(m)?, &mut report)
                    }
                    control_inputs::TARGET_REFERENCE => {
                        controller.target(&target_reference(m)?, &mut report)
                    }
                    _ => controller.parameters(parameter_values(m)?),
                }
            }
        }
        if step.estimate_seq != NO_MESSAGE
            && estimate.is_none_or(|e| e.stamp.seq != step.estimate_seq)
        {
            match estimates.find(step.estimate_seq) {
                Some(m) => estimate = Some(state_estimate(m)?),
                None => missing = Some(service::STATE_ESTIMATE),
            }
        }
        if let Some(topic) = missing {
            outcome.stopped = Some(format!(
                "step {} (t = {t:.3} s): an input on {topic} is not in the log (the logger lost \
                 it)",
                step.stamp.seq
            ));
            break;
        }
        let flown = (step.estimate_seq != NO_MESSAGE)
            .then_some(estimate.as_ref())
            .flatten();
        let out = controller.step(step.stamp.t_ns, step.skipped, flown, &mut report)?;
        outcome.steps += 1;
        let Some(out) = out else { continue };
        let replayed = outputs_json(&out, plan.epoch_ns);
        for (k, (topic, json)) in replayed.iter().enumerate() {
            let Some(json) = json else { continue };
            let seq = json["stamp"]["seq"].as_u64().unwrap_or(u64::MAX);
            match logged_outputs[k].find(seq) {
                None => outcome.not_logged += 1,
                Some(logged) => {
                    outcome.compared += 1;
                    if logged == json {
                        outcome.identical += 1;
                    } else {
                        outcome.differences += 1;
                        if outcome.first_difference.is_none() {
                            let (field, a, b) =
                                first_difference("", logged, json).unwrap_or_default();
                            outcome.first_difference = Some(Difference {
                                step: step.stamp.seq,
                                t,
                                topic: (*topic).to_owned(),
                                field,
                                logged: a,
                                replayed: b,
                            });
                        }
                    }
                }
            }
        }
        if let Some(out_log) = out_log.as_mut() {
            out_log.write(&plan, &step, &out)?;
        }
    }
    if let Some(out_log) = out_log {
        outcome.out = Some(out_log.finish()?);
    }
    Ok(outcome)
}

/// `--set` pairs split into PARAM names of `table` (upper-cased, with their numbers) and
/// scenario keys.
type Sets = (Vec<(String, f64)>, Vec<(String, String)>);

fn split_sets(
    set: &[(String, String)],
    table: &crate::parameters::ParameterTable,
) -> Result<Sets, ReplayError> {
    let (mut parameters, mut scenario) = (Vec::new(), Vec::new());
    for (key, value) in set {
        let name = key.to_uppercase();
        if table.index_of(&name).is_some() {
            let v: f64 = value
                .parse()
                .map_err(|_| ReplayError::Set(format!("{key}={value}: not a number")))?;
            parameters.push((name, v));
        } else {
            scenario.push((key.clone(), value.clone()));
        }
    }
    Ok((parameters, scenario))
}

/// A log of `flight sim`: the simulation re-run from its metadata (the simulator is
/// deterministic), every message compared with the logged one in order.
fn replay_simulation(options: &ReplayOptions, log: &LogFile) -> Result<ReplayOutcome, ReplayError> {
    let run = &log.metadata["run"];
    let probe = crate::parameters::ParameterTable::new(
        model::Params::default(),
        crate::config::parse_profile(
            &run["controller_profile"],
            Path::new("run.controller_profile"),
        )
        .map_err(|e| ReplayError::NotReplayable {
            path: options.log.clone(),
            reason: e.to_string(),
        })?,
    );
    let (parameter_sets, scenario_sets) = split_sets(&options.set, &probe)?;
    let keep = options.out.is_some() || !options.set.is_empty();
    let out = options
        .out
        .clone()
        .unwrap_or_else(|| options.log.with_extension("replay.mcap"));
    let rerun = crate::simulate::rerun_log(run, &scenario_sets, &parameter_sets, &out)
        .map_err(|e| ReplayError::Set(e.to_string()))?;
    let replayed = crate::log_reader::read(&out)?;
    let mut outcome = ReplayOutcome {
        log: options.log.clone(),
        set: options.set.clone(),
        incarnations: 1,
        steps: rerun.run.t.len() as u64,
        out: keep.then(|| out.clone()),
        ..ReplayOutcome::default()
    };
    let dt = rerun.run.t.get(1).copied().unwrap_or(1.0);
    for (logged, new) in log.messages.iter().zip(&replayed.messages) {
        outcome.compared += 1;
        if logged.topic == new.topic
            && logged.log_time_ns == new.log_time_ns
            && logged.data == new.data
        {
            outcome.identical += 1;
            continue;
        }
        outcome.differences += 1;
        if outcome.first_difference.is_none() {
            let t = logged.log_time_ns as f64 * 1e-9;
            let (field, a, b) = if logged.topic != new.topic {
                (
                    "topic".to_owned(),
                    Value::from(logged.topic.clone()),
                    Value::from(new.topic.clone()),
                )
            } else {
                first_difference("", &logged.data, &new.data).unwrap_or_default()
            };
            outcome.first_difference = Some(Difference {
                step: (t / dt).round() as u64,
                t,
                topic: logged.topic.clone(),
                field,
                logged: a,
                replayed: b,
            });
        }
    }
    let extra = log.messages.len().abs_diff(replayed.messages.len()) as u64;
    if extra > 0 {
        outcome.differences += extra;
        outcome.first_difference.get_or_insert_with(|| Difference {
            step: outcome.steps,
            t: rerun.run.t.last().copied().unwrap_or(0.0),
            topic: "(messages)".to_owned(),
            field: "count".to_owned(),
            logged: log.messages.len().into(),
            replayed: replayed.messages.len().into(),
        });
    }
    if !keep {
        let _ = std::fs::remove_file(&out);
    }
    Ok(outcome)
}

/// The outputs as the logger writes them: (topic, JSON) for pwm_command, control_target,
/// prediction.
fn outputs_json(out: &ControlOutputs, epoch_ns: u64) -> [(&'static str, Option<Value>); 3] {
    [
        (service::PWM_COMMAND, Some(out.command.to_json(epoch_ns))),
        (service::CONTROL_TARGET, Some(out.target.to_json(epoch_ns))),
        (
            service::PREDICTION,
            out.prediction.as_ref().map(|p| p.to_json(epoch_ns)),
        ),
    ]
}

/// The first leaf where `a` and `b` differ: (path, a's value, b's value).
fn first_difference(path: &str, a: &Value, b: &Value) -> Option<(String, Value, Value)> {
    let join = |key: &str| {
        if path.is_empty() {
            key.to_owned()
        } else {
            format!("{path}.{key}")
        }
    };
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for (key, va) in x {
                let vb = y.get(key).unwrap_or(&Value::Null);
                if let Some(d) = first_difference(&join(key), va, vb) {
                    return Some(d);
                }
            }
            y.keys()
                .find(|k| !x.contains_key(*k))
                .map(|k| (join(k), Value::Null, y[k].clone()))
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => x
            .iter()
            .zip(y)
            .enumerate()
            .find_map(|(i, (va, vb))| first_difference(&join(&i.to_string()), va, vb)),
        _ => (a != b).then(|| (path.to_owned(), a.clone(), b.clone())),
    }
}

/// The log of the replayed outputs: the logger's channels and schemas for pwm_command,
/// control_target, prediction and the journal, metadata `replay` naming the source and the
/// changes, and the source's `run`.
struct ReplayLog {
    log: FlightLog,
    channels: [u16; 4],
}

impl ReplayLog {
    fn create(
        path: &Path,
        source: &Path,
        set: &[(String, String)],
        plan: &Plan,
        vehicle: usize,
    ) -> Result<Self, ReplayError> {
        let mut log = FlightLog::create(path)?;
        let name = |topic| crate::topics::service_name(&plan.namespace, vehicle as u8, topic);
        let channels = [
            log.channel::<PwmCommand>(service::PWM_COMMAND, name(service::PWM_COMMAND))?,
            log.channel::<ControlTarget>(service::CONTROL_TARGET, name(service::CONTROL_TARGET))?,
            log.channel::<Prediction>(service::PREDICTION, name(service::PREDICTION))?,
            log.channel::<ControlStep>(service::CONTROL_STEP, name(service::CONTROL_STEP))?,
        ];
        let set_text = set
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect::<Vec<_>>()
            .join(" ");
        log.metadata(
            "replay",
            &[
                ("source", source.display().to_string()),
                ("set", set_text),
                ("vehicle", vehicle.to_string()),
                ("version", env!("CARGO_PKG_VERSION").to_owned()),
            ],
        )?;
        Ok(Self { log, channels })
    }

    fn write(
        &mut self,
        plan: &Plan,
        step: &ControlStep,
        out: &ControlOutputs,
    ) -> Result<(), ReplayError> {
        let [command, target, prediction, journal] = self.channels;
        let received = step.stamp.t_ns;
        let epoch = plan.epoch_ns;
        self.log
            .write(journal, plan, step.stamp, received, &step.to_json(epoch))?;
        self.log.write(
            command,
            plan,
            out.command.stamp,
            received,
            &out.command.to_json(epoch),
        )?;
        self.log.write(
            target,
            plan,
            out.target.stamp,
            received,
            &out.target.to_json(epoch),
        )?;
        if let Some(p) = &out.prediction {
            self.log
                .write(prediction, plan, p.stamp, received, &p.to_json(epoch))?;
        }
        Ok(())
    }

    fn finish(self) -> Result<PathBuf, ReplayError> {
        Ok(self.log.finish()?)
    }
}

// ---------------------------------------------------------------------------------------------
// The logged messages back to the catalogue's types: the inverse of the logger's `to_json`
// for the control step's inputs (tested by round trips below).
// ---------------------------------------------------------------------------------------------

struct Fields<'a> {
    topic: &'static str,
    value: &'a Value,
    seq: u64,
}

impl<'a> Fields<'a> {
    fn new(topic: &'static str, value: &'a Value) -> Self {
        Self {
            topic,
            value,
            seq: value["stamp"]["seq"].as_u64().unwrap_or(u64::MAX),
        }
    }

    fn error(&self, field: &str) -> ReplayError {
        ReplayError::Decode {
            topic: self.topic,
            seq: self.seq,
            field: field.to_owned(),
        }
    }

    fn at(&self, path: &str) -> &'a Value {
        path.split('.').fold(self.value, |v, key| &v[key])
    }

    fn f64(&self, path: &str) -> Result<f64, ReplayError> {
        self.at(path).as_f64().ok_or_else(|| self.error(path))
    }

    fn u64(&self, path: &str) -> Result<u64, ReplayError> {
        self.at(path).as_u64().ok_or_else(|| self.error(path))
    }

    fn code(&self, path: &str) -> Result<u8, ReplayError> {
        u8::try_from(self.u64(path)?).map_err(|_| self.error(path))
    }

    fn stamp(&self) -> Result<Stamp, ReplayError> {
        Ok(Stamp::new(self.u64("stamp.t_ns")?, self.u64("stamp.seq")?))
    }

    fn xyz(&self, path: &str) -> Result<[f64; 3], ReplayError> {
        Ok([
            self.f64(&format!("{path}.x"))?,
            self.f64(&format!("{path}.y"))?,
            self.f64(&format!("{path}.z"))?,
        ])
    }

    fn state(&self, path: &str) -> Result<[f64; STATES], ReplayError> {
        let prefix = |p: &str| {
            if path.is_empty() {
                p.to_owned()
            } else {
                format!("{path}.{p}")
            }
        };
        let mut s = [0.0; STATES];
        s[0..3].copy_from_slice(&self.xyz(&prefix("position"))?);
        s[3..6].copy_from_slice(&self.xyz(&prefix("velocity"))?);
        for (i, group) in ["attitude", "angular_rate"].iter().enumerate() {
            for (k, axis) in ["roll", "pitch", "yaw"].iter().enumerate() {
                s[6 + 3 * i + k] = self.f64(&format!("{}.{axis}", prefix(group)))?;
            }
        }
        Ok(s)
    }

    fn numbers(&self, path: &str, null: f64) -> Result<Vec<f64>, ReplayError> {
        self.at(path)
            .as_array()
            .ok_or_else(|| self.error(path))?
            .iter()
            .map(|v| match v {
                Value::Null => Ok(null),
                v => v.as_f64().ok_or_else(|| self.error(path)),
            })
            .collect()
    }

    fn trajectory(&self, path: &str) -> Result<Trajectory, ReplayError> {
        let points = self
            .at(&format!("{path}.points"))
            .as_array()
            .ok_or_else(|| self.error(path))?;
        if points.len() > MAX_PREDICTION {
            return Err(self.error(path));
        }
        let mut t = Trajectory {
            step_ns: self.u64(&format!("{path}.step_ns"))?,
            len: points.len() as u32,
            ..Trajectory::default()
        };
        for (dst, src) in t.points.iter_mut().zip(points) {
            let p = src.as_array().filter(|p| p.len() == dst.len());
            let p = p.ok_or_else(|| self.error(path))?;
            for (d, s) in dst.iter_mut().zip(p) {
                *d = s.as_f64().ok_or_else(|| self.error(path))?;
            }
        }
        Ok(t)
    }
}

fn control_step(v: &Value) -> Result<ControlStep, ReplayError> {
    let f = Fields::new(service::CONTROL_STEP, v);
    let mut step = ControlStep {
        stamp: f.stamp()?,
        skipped: f.u64("skipped")?,
        estimate_seq: match f.at("estimate_seq") {
            Value::Null => NO_MESSAGE,
            _ => f.u64("estimate_seq")?,
        },
        ..ControlStep::default()
    };
    for (i, topic) in control_inputs::TOPICS.iter().enumerate() {
        step.consumed_first[i] = f.u64(&format!("consumed.{topic}.first"))?;
        step.consumed_count[i] = u32::try_from(f.u64(&format!("consumed.{topic}.count"))?)
            .map_err(|_| f.error("consumed"))?;
    }
    Ok(step)
}

fn state_estimate(v: &Value) -> Result<StateEstimate, ReplayError> {
    let f = Fields::new(service::STATE_ESTIMATE, v);
    let covariance = f.numbers("covariance", f64::INFINITY)?;
    Ok(StateEstimate {
        stamp: f.stamp()?,
        state: f.state("")?,
        disturbance: f.xyz("disturbance")?,
        covariance: covariance
            .try_into()
            .map_err(|_: Vec<f64>| f.error("covariance"))?,
        flags: u32::try_from(f.u64("flags")?).map_err(|_| f.error("flags"))?,
        reserved: [0; 4],
    })
}

fn peer_state(v: &Value) -> Result<PeerState, ReplayError> {
    let f = Fields::new(service::PEER_STATE, v);
    Ok(PeerState {
        stamp: f.stamp()?,
        sender_t_ns: f.u64("sender_t_ns")?,
        sender: u32::try_from(f.u64("sender")?).map_err(|_| f.error("sender"))?,
        reserved: [0; 4],
        state: f.state("state")?,
        prediction: f.trajectory("prediction")?,
    })
}

fn failsafe_event(v: &Value) -> Result<FailsafeEvent, ReplayError> {
    let f = Fields::new(service::FAILSAFE, v);
    Ok(FailsafeEvent {
        stamp: f.stamp()?,
        anchor: f.xyz("anchor")?,
        detail: u32::try_from(f.u64("detail")?).map_err(|_| f.error("detail"))?,
        mode: f.code("codes.mode")?,
        previous: f.code("codes.previous")?,
        trigger: f.code("codes.trigger")?,
        reaction: f.code("codes.reaction")?,
    })
}

fn target_reference(v: &Value) -> Result<TargetReference, ReplayError> {
    let f = Fields::new(service::TARGET_REFERENCE, v);
    let yaw = match f.at("yaw") {
        Value::Null => None,
        _ => Some(f.f64("yaw")?),
    };
    Ok(TargetReference {
        stamp: f.stamp()?,
        position: f.xyz("position")?,
        yaw: yaw.unwrap_or(0.0),
        has_yaw: u8::from(yaw.is_some()),
        reserved: [0; 7],
    })
}

fn parameter_values(v: &Value) -> Result<ParameterValues, ReplayError> {
    let f = Fields::new(service::PARAMETER_VALUES, v);
    let values = f.numbers("values", f64::NAN)?;
    if values.len() > MAX_PARAMETERS {
        return Err(f.error("values"));
    }
    let mut m = ParameterValues {
        stamp: f.stamp()?,
        count: values.len() as u32,
        ..ParameterValues::default()
    };
    m.values[..values.len()].copy_from_slice(&values);
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::topics::ESTIMATED;

    const EPOCH: u64 = 5_000_000_000;

    #[test]
    fn the_inputs_read_back_as_they_were_logged() {
        let mut e = StateEstimate {
            stamp: Stamp::new(EPOCH + 123_456_789, 7),
            flags: 0b10101,
            ..StateEstimate::default()
        };
        for (i, v) in e.state.iter_mut().enumerate() {
            *v = (i as f64 + 0.1) / 3.0;
        }
        e.disturbance = [0.1, -0.2, 1.0 / 7.0];
        e.covariance = [f64::INFINITY; ESTIMATED];
        e.covariance[3] = 0.25;
        let back = |v: Value| serde_json::from_str::<Value>(&v.to_string()).unwrap();
        assert_eq!(state_estimate(&back(e.to_json(EPOCH))).unwrap(), e);

        let mut p = PeerState {
            stamp: Stamp::new(EPOCH + 1, 3),
            sender_t_ns: EPOCH - 17,
            sender: 2,
            ..PeerState::default()
        };
        p.state = e.state;
        p.prediction.len = 2;
        p.prediction.step_ns = 25_000_000;
        p.prediction.points[0] = [1.0 / 3.0, 0.5, -2.0, 0.1];
        p.prediction.points[1] = [1.5, 0.25, -1.0, 0.3];
        assert_eq!(peer_state(&back(p.to_json(EPOCH))).unwrap(), p);

        let f = FailsafeEvent {
            stamp: Stamp::new(EPOCH + 9, 1),
            anchor: [1.0, 2.0, 0.7],
            detail: 2,
            mode: 3,
            previous: 2,
            trigger: 4,
            reaction: 1,
        };
        assert_eq!(failsafe_event(&back(f.to_json(EPOCH))).unwrap(), f);

        for has_yaw in [0, 1] {
            let t = TargetReference {
                stamp: Stamp::new(EPOCH + 10, 4),
                position: [1.0, -2.0, 1.5],
                yaw: if has_yaw == 1 { 0.3 } else { 0.0 },
                has_yaw,
                reserved: [0; 7],
            };
            assert_eq!(target_reference(&back(t.to_json(EPOCH))).unwrap(), t);
        }

        let mut values = ParameterValues {
            stamp: Stamp::new(EPOCH + 11, 0),
            count: 3,
            ..ParameterValues::default()
        };
        values.values[..3].copy_from_slice(&[0.4234, 9.81, 1e-5]);
        assert_eq!(
            parameter_values(&back(values.to_json(EPOCH))).unwrap(),
            values
        );

        let mut step = ControlStep {
            stamp: Stamp::new(EPOCH + 25_000_000, 1),
            skipped: 1,
            estimate_seq: 12,
            ..ControlStep::default()
        };
        step.consumed_first = [4, 0, 0, 1];
        step.consumed_count = [2, 0, 0, 1];
        assert_eq!(control_step(&back(step.to_json(EPOCH))).unwrap(), step);
        step.estimate_seq = NO_MESSAGE;
        assert_eq!(control_step(&back(step.to_json(EPOCH))).unwrap(), step);
    }

    #[test]
    fn a_damaged_message_names_its_field() {
        let mut v = StateEstimate::default().to_json(EPOCH);
        v["velocity"]["y"] = Value::String("fast".into());
        match state_estimate(&v) {
            Err(ReplayError::Decode { topic, field, .. }) => {
                assert_eq!(topic, service::STATE_ESTIMATE);
                assert_eq!(field, "velocity.y");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn the_first_difference_is_the_first_differing_leaf() {
        let a = serde_json::json!({"t": 1.0, "pwm": {"m1": 50.0, "m2": 51.0}, "p": [[1.0, 2.0]]});
        let mut b = a.clone();
        assert!(first_difference("", &a, &b).is_none());
        b["pwm"]["m2"] = serde_json::json!(f64::from_bits(51.0f64.to_bits() + 1));
        let (field, x, y) = first_difference("", &a, &b).unwrap();
        assert_eq!(field, "pwm.m2");
        assert_eq!(
            (x.as_f64().unwrap(), y.as_f64().unwrap()),
            (51.0, f64::from_bits(51.0f64.to_bits() + 1))
        );
        let mut c = a.clone();
        c["p"][0][1] = serde_json::json!(2.5);
        assert_eq!(first_difference("", &a, &c).unwrap().0, "p.0.1");
    }
}
