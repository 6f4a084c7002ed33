//! The logger task: every topic of its vehicle into an MCAP file, `<report_dir>/v<i>.mcap`
//! ([`log_path`]), that Foxglove opens — at a low priority, so that it can never hold up a
//! real-time task. Every [`Plan::log_segment_s`] the file is finished and the log goes on in
//! the next segment, `v<i>.2.mcap`, … ([`FlightLog`], [`segment_path`]), so that its memory does
//! not grow with the flight.
//!
//! * It asks for no real-time priority and no `mlockall`: SCHED_OTHER at nice +10 ([`NICE`]),
//!   set explicitly so a policy inherited from the parent process does not carry over.
//! * It polls its subscribers every 10 ms ([`POLL_PERIOD`]) and drains them; it never waits on
//!   an event service and publishes nothing.
//! * It cannot make a publisher wait. Every service of [`crate::ipc`] has safe overflow: a full
//!   subscriber buffer (a slow, stopped or killed logger) loses its oldest sample and the send
//!   goes on (iceoryx2 0.10 applies a publisher's backpressure strategy only when safe overflow
//!   is off). The wake-up notifications it never waits for cost a publisher an atomic
//!   increment in shared memory: a listener has at most one datagram pending (and one that finds
//!   its socket full is dropped, never retried). With the logger no service reaches its
//!   subscriber limit ([`crate::ipc::Qos`]; the fullest, the peer states: sensor, control and
//!   logger, three of four, the fourth for a restarted control task before its dead
//!   predecessor is cleaned up). The logger's subscribers are deeper than the consumers'
//!   ([`crate::ipc::Qos::logger_buffer`]: 64 samples, 0.64 s at 100 Hz), because at nice +10 on a
//!   loaded machine it can miss several polls, and replay needs every input the control task
//!   journals.
//! * What it missed: iceoryx2 does not count what safe overflow discards, so the logger counts
//!   the gaps in each publisher's sequence numbers ([`Stamp::seq`]); on
//!   [`LoopTiming`] per loop, since several loops publish it. A gap is a message overwritten
//!   before the logger drained it, or one its publisher skipped (a control step that sent no
//!   prediction; `hw/motors` carries the sensor task's tick count, so only lost ticks show).
//!   The counts go to the task report (`logged_<topic>`, `missing_<topic>`, `missing_total`)
//!   and to the file's `logger` metadata.
//!
//! The file follows [`crate::log`]: JSON messages, a JSON schema per message type (`quad.*`),
//! metadata records. One channel per topic, named as the catalogue's service
//! ([`crate::topics::service`]: `state_estimate`, `hw/imu`, …), with the full iceoryx2 service
//! name in the channel's metadata. `log_time` is the message's stamp and `publish_time` its
//! receipt, both in ns since the flight epoch ([`Plan::epoch_ns`]; a message stamped before
//! the epoch is logged at 0, its stamp is in the message); the MCAP sequence number is the
//! stamp's. Each message also carries `t`, its flight time \[s\]. Non-finite numbers are
//! `null` (JSON has no ∞: an unobserved variance).
//!
//! Two Foxglove companions: each estimate also as a `foxglove.PoseInFrame` on `/pose` (3D panel)
//! and each failsafe transition as a `foxglove.Log` on `/log` (Log panel).
//!
//! Metadata `run`: the plan (JSON), scenario, vehicle, software version, this process's
//! scheduling (`realtime_granted`, `scheduling`), and the scenario and controller-profile files
//! as flown (`scenario_toml`, `profile_toml`: `flight replay` needs nothing but the log); at a
//! clean end, `logger`: the counts.
//!
//! Crash safety: chunks of [`CHUNK_SIZE`] and, every [`FLUSH_PERIOD_NS`], a flush that closes the
//! open chunk and hands it to the kernel; a logger killed with SIGKILL leaves a file whose every
//! complete chunk reads (`mcap::MessageStream` with `mcap::read::Options::IgnoreEndMagic`): at
//! most the last half second is lost. At [`Plan::finished`] it drains once more and writes the
//! summary and footer.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::Duration;

use mcap::records::{MessageHeader, Metadata};
use serde_json::{Value, json};

use super::{Plan, TaskError, TaskKind, TaskReport};
use crate::ipc::{TaskNode, TopicSubscriber};
use crate::log::LogError;
use crate::rt::{PeriodicLoop, now_ns, rt_flags};
use crate::topics::{
    CommandAnswer, ControlStep, ControlTarget, FailsafeEvent, FixKind, ImuSample, LoopId,
    LoopTiming, NO_MESSAGE, OperatorCommand, ParameterValues, PeerState, PositionFix, Prediction,
    PwmCommand, STATES, Stamp, StateEstimate, TargetReference, Topic, Trajectory, control_inputs,
    estimate_flags, service, service_name,
};
use vehicle::failsafe::Command;

/// How often the logger drains its subscribers.
pub const POLL_PERIOD: Duration = Duration::from_millis(10);
pub use crate::log::CHUNK_SIZE;
/// The open chunk is closed and flushed to the file at least this often \[ns\].
pub const FLUSH_PERIOD_NS: u64 = 500_000_000;
/// The logger's nice value (SCHED_OTHER).
pub const NICE: i32 = 10;
/// The topics the logger records, as its channels are named: every topic of the catalogue.
pub const TOPICS: [&str; 16] = [
    service::STATE_ESTIMATE,
    service::PWM_COMMAND,
    service::PREDICTION,
    service::PEER_STATE,
    service::POSITION_FIX,
    service::FAILSAFE,
    service::LOOP_TIMING,
    service::OPERATOR_COMMAND,
    service::COMMAND_ANSWER,
    service::TARGET_REFERENCE,
    service::CONTROL_TARGET,
    service::CONTROL_STEP,
    service::PARAMETER_VALUES,
    service::IMU,
    service::HW_IMU,
    service::HW_MOTORS,
];
/// Messages taken from one subscriber per poll at most (far above any buffer of
/// [`crate::ipc::Qos`]: only a publisher outrunning the writer would reach it).
const MAX_PER_POLL: usize = 256;
/// Publishers told apart by [`Logged::source`].
const SOURCES: usize = 4;

/// The MCAP file of vehicle `vehicle`'s logger: `<report_dir>/v<vehicle>.mcap`.
pub fn log_path(plan: &Plan, vehicle: usize) -> PathBuf {
    plan.report_dir.join(format!("v{vehicle}.mcap"))
}

/// Runs the logger of `vehicle` until the flight ends (module docs).
pub fn run(plan: &Plan, vehicle: usize) -> Result<TaskReport, TaskError> {
    let (scheduling, realtime_granted) = lower_priority();
    let scenario = plan.scenario()?;
    let node = TaskNode::new(
        &TaskKind::Logger.node_name(vehicle),
        &plan.namespace,
        vehicle as u8,
    )?;
    let mut report = TaskReport {
        task: TaskKind::Logger.name().to_owned(),
        vehicle,
        pid: std::process::id(),
        realtime: scheduling.clone(),
        realtime_granted,
        ..TaskReport::default()
    };
    let segment = segment_ns(plan.log_segment_s).map_err(TaskError::Invalid)?;
    let mut log = FlightLog::segmented(&log_path(plan, vehicle), segment, now_ns())?;
    let scenario_text = std::fs::read_to_string(&plan.scenario_path).unwrap_or_default();
    let profile = plan
        .profile
        .clone()
        .unwrap_or_else(|| scenario.controller_profile.clone());
    let profile_text = vehicle::config::load_profile(&profile)
        .map(|(_, text)| text)
        .unwrap_or_default();
    // The plan without the swarm's signing key: a log is for sharing.
    let mut plan_json =
        serde_json::to_value(plan).map_err(|e| TaskError::Invalid(format!("plan: {e}")))?;
    if let Some(key) = plan_json.get_mut("key_hex") {
        *key = json!("(not logged)");
    }
    log.metadata_every_segment(
        "run",
        &[
            ("scenario", scenario.name.clone()),
            ("vehicle", vehicle.to_string()),
            ("version", env!("CARGO_PKG_VERSION").to_owned()),
            ("realtime_granted", realtime_granted.to_string()),
            ("scheduling", scheduling),
            (
                "time",
                "log_time: the message's stamp, publish_time: its receipt, both ns since the \
                 flight epoch (plan.epoch_ns)"
                    .to_owned(),
            ),
            ("plan", plan_json.to_string()),
            // The files as flown, so `flight replay` needs nothing but the log.
            ("scenario_toml", scenario_text),
            ("profile_toml", profile_text),
        ],
    )?;
    let open = Opener {
        node: &node,
        plan,
        vehicle,
    };
    let mut streams = TOPICS
        .into_iter()
        .map(|topic| open.stream_of(&mut log, topic))
        .collect::<Result<Vec<_>, _>>()?;

    // No wait for the epoch: what the tasks publish while they start is logged too.
    let mut lp = PeriodicLoop::starting_at(POLL_PERIOD, now_ns())
        .map_err(|e| TaskError::Invalid(e.to_string()))?;
    let mut next_flush = now_ns().saturating_add(FLUSH_PERIOD_NS);
    while !plan.finished() {
        lp.wait();
        for s in &mut streams {
            s.poll(&mut log, plan)?;
        }
        let now = now_ns();
        if now >= next_flush {
            log.flush()?;
            next_flush = now.saturating_add(FLUSH_PERIOD_NS);
        }
        if log.rotate_if_due(now)? {
            report.count("log_segments", 1);
        }
    }
    // What the tasks published in their last period.
    crate::rt::sleep_until_ns(now_ns().saturating_add(POLL_PERIOD.as_nanos() as u64));
    for s in &mut streams {
        s.poll(&mut log, plan)?;
    }

    report.main_loop = lp.stats().into();
    let mut counts = Vec::with_capacity(streams.len());
    let (mut logged, mut missing) = (0, 0);
    for s in &streams {
        let c = s.counts();
        report.count(&format!("logged_{}", s.topic()), c.logged);
        report.count(&format!("missing_{}", s.topic()), c.missing);
        if c.rejected > 0 {
            report.count(&format!("rejected_{}", s.topic()), c.rejected);
        }
        if c.restarts > 0 {
            report.count(&format!("publisher_restarts_{}", s.topic()), c.restarts);
        }
        logged += c.logged;
        missing += c.missing;
        counts.push((
            s.topic(),
            json!({"logged": c.logged, "missing": c.missing, "rejected": c.rejected,
                "publisher_restarts": c.restarts})
            .to_string(),
        ));
    }
    report.count("logged_total", logged);
    report.count("missing_total", missing);
    log.metadata("logger", &counts)?;
    report.count("log_segments", 1);
    log.finish()?;
    Ok(report)
}

/// SCHED_OTHER at nice [`NICE`] for the calling thread (the logger's only one). Returns what
/// it got, for the report and the metadata, and whether the thread runs under a real-time
/// policy anyway (it never should).
fn lower_priority() -> (String, bool) {
    use thread_priority::{
        NormalThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id, thread_schedule_policy,
    };
    let policy = ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other);
    // thread-priority maps its portable 0–99 scale onto nice −20…19 for the normal policies:
    // the value that is nice +10.
    let value = (0..=99u8)
        .filter_map(|p| ThreadPriorityValue::try_from(p).ok())
        .find(|v| ThreadPriority::Crossplatform(*v).to_posix(policy).ok() == Some(NICE));
    let outcome = match value {
        Some(v) => set_thread_priority_and_policy(
            thread_native_id(),
            ThreadPriority::Crossplatform(v),
            policy,
        )
        .map_err(|e| format!("{e:?}")),
        None => Err(format!("no thread-priority value maps to nice {NICE}")),
    };
    let realtime = matches!(
        thread_schedule_policy(),
        Ok(ThreadSchedulePolicy::Realtime(_))
    );
    let text = match outcome {
        Ok(()) => format!("SCHED_OTHER, nice +{NICE} (the logger asks for no real-time priority)"),
        Err(e) => format!(
            "SCHED_OTHER at nice +{NICE} refused ({e}); {} (the logger asks for no real-time \
             priority)",
            if realtime {
                "running under an inherited real-time policy"
            } else {
                "running at the inherited nice value"
            }
        ),
    };
    if realtime {
        eprintln!("warning: the logger runs under a real-time policy: {text}");
    }
    (text, realtime)
}

// ---------------------------------------------------------------------------------------------
// The file
// ---------------------------------------------------------------------------------------------

/// The MCAP file being written (the conventions of [`crate::log::McapLog`], with chunks closed
/// on a timer, a `publish_time` of its own and one schema per message type), split into
/// segments when it is given a segment length ([`FlightLog::segmented`]).
///
/// Why segments: an indexed MCAP file keeps one chunk index per chunk in memory until its
/// summary is written at the end (mcap 0.26; a chunk at least every [`FLUSH_PERIOD_NS`]: 7 MB
/// per flight hour here). Closing the file every [`Plan::log_segment_s`] and going on in the next one bounds
/// that to one segment's index, as `ros2 bag record --max-bag-duration` does. Every segment is
/// a complete MCAP file (Foxglove opens one or several together) with the same schemas,
/// channel ids and `run` metadata; metadata `segment` says its place in the chain and, when it
/// is closed, `segment_next` names the next file ([`segment_path`]), which
/// [`crate::log_reader::read`] follows.
pub struct FlightLog {
    first_path: PathBuf,
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    schemas: BTreeMap<&'static str, u16>,
    /// What every segment repeats: the schemas (id, name, JSON schema), the channels (id,
    /// schema id, topic, metadata), and the metadata records written with
    /// [`FlightLog::metadata_every_segment`].
    schema_records: Vec<(u16, &'static str, String)>,
    channel_records: Vec<(u16, u16, String, BTreeMap<String, String>)>,
    repeated_metadata: Vec<Metadata>,
    /// The segment being written (1: the first file) and the segment length \[ns\], if any.
    segment: u32,
    segment_ns: Option<u64>,
    segment_started_ns: u64,
}

/// File `index` (1-based) of the segmented log whose first file is `first`: the first itself,
/// then `<stem>.<index>.mcap` beside it (`v0.mcap`, `v0.2.mcap`, `v0.3.mcap`, …).
pub fn segment_path(first: &Path, index: u32) -> PathBuf {
    if index <= 1 {
        return first.to_path_buf();
    }
    let stem = first
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    first.with_file_name(format!("{stem}.{index}.mcap"))
}

fn open_writer(path: &Path) -> Result<mcap::Writer<BufWriter<File>>, LogError> {
    let file = crate::log::create_file(path)?;
    mcap::WriteOptions::new()
        .compression(None)
        .profile("")
        .library(concat!("quadswarm flight ", env!("CARGO_PKG_VERSION")))
        .chunk_size(Some(CHUNK_SIZE))
        .create(BufWriter::with_capacity(CHUNK_SIZE as usize, file))
        .map_err(|e| LogError::Mcap {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
}

impl FlightLog {
    /// One file, never split (a replay's output).
    pub fn create(path: &Path) -> Result<Self, LogError> {
        Ok(Self {
            first_path: path.to_path_buf(),
            path: path.to_path_buf(),
            writer: open_writer(path)?,
            schemas: BTreeMap::new(),
            schema_records: Vec::new(),
            channel_records: Vec::new(),
            repeated_metadata: Vec::new(),
            segment: 1,
            segment_ns: None,
            segment_started_ns: 0,
        })
    }

    /// A log that goes on in a new file ([`segment_path`]) once a segment has lasted
    /// `segment_ns` of `now_ns` ([`FlightLog::rotate_if_due`]; [`segment_ns`] checks a length).
    pub fn segmented(path: &Path, segment_ns: u64, now_ns: u64) -> Result<Self, LogError> {
        let mut log = Self::create(path)?;
        log.segment_ns = Some(segment_ns.max(1));
        log.segment_started_ns = now_ns;
        log.segment_record()?;
        Ok(log)
    }

    fn error(&self, e: impl std::fmt::Display) -> LogError {
        LogError::Mcap {
            path: self.path.clone(),
            message: e.to_string(),
        }
    }

    fn schema_id(
        &mut self,
        name: &'static str,
        text: impl FnOnce() -> String,
    ) -> Result<u16, LogError> {
        if let Some(&id) = self.schemas.get(name) {
            return Ok(id);
        }
        let text = text();
        let id = self
            .writer
            .add_schema(name, "jsonschema", text.as_bytes())
            .map_err(|e| self.error(e))?;
        self.schemas.insert(name, id);
        self.schema_records.push((id, name, text));
        Ok(id)
    }

    fn add_channel(
        &mut self,
        schema_id: u16,
        topic: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<u16, LogError> {
        let id = self
            .writer
            .add_channel(schema_id, topic, "json", &metadata)
            .map_err(|e| self.error(e))?;
        self.channel_records
            .push((id, schema_id, topic.to_owned(), metadata));
        Ok(id)
    }

    /// The channel of `topic`, with the schema of `T`.
    pub fn channel<T: Logged>(&mut self, topic: &str, service: String) -> Result<u16, LogError> {
        let schema_id = self.schema_id(T::SCHEMA, || T::schema().to_string())?;
        self.add_channel(
            schema_id,
            topic,
            BTreeMap::from([("service".to_owned(), service)]),
        )
    }

    /// A channel of `topic` with the project's schema `schema` ([`crate::log`]: Foxglove's
    /// well-known ones).
    fn channel_named(&mut self, topic: &str, schema: &'static str) -> Result<u16, LogError> {
        let schema_id = self.schema_id(schema, || crate::log::schema(schema).to_string())?;
        self.add_channel(schema_id, topic, BTreeMap::new())
    }

    /// Writes one message of `plan`'s flight on channel `channel_id`.
    pub fn write(
        &mut self,
        channel_id: u16,
        plan: &Plan,
        stamp: Stamp,
        received_ns: u64,
        message: &Value,
    ) -> Result<(), LogError> {
        let data = serde_json::to_vec(message).map_err(|e| self.error(e))?;
        self.write_bytes(channel_id, plan, stamp, received_ns, &data)
    }

    /// [`FlightLog::write`] of a message already serialized as JSON.
    pub fn write_bytes(
        &mut self,
        channel_id: u16,
        plan: &Plan,
        stamp: Stamp,
        received_ns: u64,
        data: &[u8],
    ) -> Result<(), LogError> {
        let header = MessageHeader {
            channel_id,
            // MCAP's sequence is the publisher's counter (for gap detection): the stamp's.
            sequence: stamp.seq as u32,
            log_time: stamp.t_ns.saturating_sub(plan.epoch_ns),
            publish_time: received_ns.saturating_sub(plan.epoch_ns),
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| self.error(e))
    }

    fn metadata_record(name: &str, entries: &[(&str, String)]) -> Metadata {
        Metadata {
            name: name.to_owned(),
            metadata: entries
                .iter()
                .map(|(k, v)| ((*k).to_owned(), v.clone()))
                .collect(),
        }
    }

    /// Writes metadata record `name` with `entries`.
    pub fn metadata(&mut self, name: &str, entries: &[(&str, String)]) -> Result<(), LogError> {
        let record = Self::metadata_record(name, entries);
        self.writer
            .write_metadata(&record)
            .map_err(|e| self.error(e))
    }

    /// A metadata record that every later segment repeats (the `run` record: each file says
    /// what was flown).
    pub fn metadata_every_segment(
        &mut self,
        name: &str,
        entries: &[(&str, String)],
    ) -> Result<(), LogError> {
        self.metadata(name, entries)?;
        self.repeated_metadata
            .push(Self::metadata_record(name, entries));
        Ok(())
    }

    /// Metadata `segment`: this file's place in the chain.
    fn segment_record(&mut self) -> Result<(), LogError> {
        let name = |p: &Path| {
            p.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        };
        let mut entries = vec![
            ("index", self.segment.to_string()),
            ("first", name(&self.first_path)),
        ];
        if self.segment > 1 {
            entries.push((
                "previous",
                name(&segment_path(&self.first_path, self.segment - 1)),
            ));
        }
        self.metadata("segment", &entries)
    }

    /// Closes the open chunk and hands everything written to the kernel.
    fn flush(&mut self) -> Result<(), LogError> {
        self.writer.flush().map_err(|e| self.error(e))
    }

    /// Goes on in the next segment if this one has lasted its length at `now_ns`; returns
    /// whether it did. The closed file is complete (summary, footer); the new one starts with
    /// the schemas, channels and repeated metadata, so it reads on its own.
    pub fn rotate_if_due(&mut self, now_ns: u64) -> Result<bool, LogError> {
        let Some(length) = self.segment_ns else {
            return Ok(false);
        };
        if now_ns.saturating_sub(self.segment_started_ns) < length {
            return Ok(false);
        }
        let next = segment_path(&self.first_path, self.segment + 1);
        let next_name = next
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        // Created before the old one closes: a refused file leaves the old one open.
        let mut writer = open_writer(&next)?;
        self.metadata(crate::log_reader::SEGMENT_NEXT, &[("next", next_name)])?;
        for (id, name, text) in &self.schema_records {
            writer
                .add_schema_with_id(*id, name, "jsonschema", text.as_bytes())
                .map_err(|e| self.error(e))?;
        }
        for (id, schema_id, topic, metadata) in &self.channel_records {
            writer
                .add_channel_with_id(*id, *schema_id, topic, "json", metadata)
                .map_err(|e| self.error(e))?;
        }
        let mut old = std::mem::replace(&mut self.writer, writer);
        old.finish().map_err(|e| self.error(e))?;
        use std::io::Write as _;
        old.into_inner().flush().map_err(|e| self.error(e))?;
        self.path = next;
        self.segment += 1;
        self.segment_started_ns = now_ns;
        self.segment_record()?;
        for record in self.repeated_metadata.clone() {
            self.writer
                .write_metadata(&record)
                .map_err(|e| self.error(e))?;
        }
        Ok(true)
    }

    /// Writes the summary and the footer; returns the last segment's file.
    pub fn finish(mut self) -> Result<PathBuf, LogError> {
        self.writer.finish().map_err(|e| self.error(e))?;
        Ok(self.path)
    }
}

/// A segment length \[s\] as ns, refused (with the reason) unless finite and at least 1 s.
pub fn segment_ns(segment_s: f64) -> Result<u64, String> {
    if segment_s.is_finite() && (1.0..=1e9).contains(&segment_s) {
        Ok((segment_s * 1e9) as u64)
    } else {
        Err(format!(
            "log_segment_s = {segment_s}: a log segment lasts between 1 s and 1e9 s"
        ))
    }
}

// ---------------------------------------------------------------------------------------------
// Topics
// ---------------------------------------------------------------------------------------------

/// A topic as the logger writes it.
pub trait Logged: Topic {
    /// The schema's name.
    const SCHEMA: &'static str;
    /// The JSON schema of [`Logged::to_json`]'s messages.
    fn schema() -> Value;
    /// The message as JSON, its times in flight time since `epoch_ns`. The topics at the
    /// sensor and control rates are written by [`Logged::write_json`] without a `Value`
    /// (`wire`); theirs is that text read back ([`written_value`]).
    fn to_json(&self, epoch_ns: u64) -> Value;
    /// [`Logged::to_json`]'s message as JSON text appended to `out` (through the `Value`,
    /// except for the `wire` topics).
    fn write_json(&self, epoch_ns: u64, out: &mut Vec<u8>) {
        write_value(&self.to_json(epoch_ns), out);
    }
    /// Which publisher's sequence the message's `seq` counts (below [`SOURCES`]).
    fn source(&self) -> usize {
        0
    }
    /// The message in a Foxglove well-known schema as well, for the 3D and Log panels: its
    /// JSON appended to `out`, and (topic, schema name); none for most topics.
    fn foxglove(
        &self,
        _epoch_ns: u64,
        _vehicle: usize,
        _out: &mut Vec<u8>,
    ) -> Option<(&'static str, &'static str)> {
        None
    }
}

/// The JSON `m.write_json` writes, as a `Value`: the `to_json` of the topics written from
/// `wire` structs, so that their layout is written down once. (Replay and the tests read it;
/// the logger writes the text. `log::json` always writes valid JSON; null otherwise.)
fn written_value<T: Logged>(m: &T, epoch_ns: u64) -> Value {
    let mut out = Vec::with_capacity(512);
    m.write_json(epoch_ns, &mut out);
    serde_json::from_slice(&out).unwrap_or(Value::Null)
}

/// What a stream saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Counts {
    logged: u64,
    missing: u64,
    rejected: u64,
    restarts: u64,
}

/// One subscribed topic and its channel.
trait Poll {
    /// Writes every waiting message; returns how many.
    fn poll(&mut self, log: &mut FlightLog, plan: &Plan) -> Result<usize, TaskError>;
    /// The topic (channel name).
    fn topic(&self) -> &'static str;
    /// What it saw.
    fn counts(&self) -> Counts;
}

/// The gaps in the sequence numbers of a topic's publishers.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Gaps {
    last: [Option<u64>; SOURCES],
    /// Sequence numbers skipped.
    missing: u64,
    /// Sequence numbers that went back: a restarted publisher (a new baseline).
    restarts: u64,
}

impl Gaps {
    /// Takes `seq` of publisher `source`; an equal one is a repeat (`hw/motors`), not a gap.
    fn track(&mut self, source: usize, seq: u64) {
        let last = &mut self.last[source.min(SOURCES - 1)];
        if let Some(l) = *last {
            if seq > l.saturating_add(1) {
                self.missing += seq - l - 1;
            } else if seq < l {
                self.restarts += 1;
            }
        }
        *last = Some(seq);
    }
}

struct Stream<T: Logged> {
    topic: &'static str,
    subscriber: TopicSubscriber<T>,
    channel: u16,
    // The channel of the Foxglove companion ([`Logged::foxglove`]), made on first use.
    foxglove_channel: Option<u16>,
    vehicle: usize,
    gaps: Gaps,
    logged: u64,
    /// Where a message is serialized (reused).
    buffer: Vec<u8>,
}

impl<T: Logged> Poll for Stream<T> {
    fn poll(&mut self, log: &mut FlightLog, plan: &Plan) -> Result<usize, TaskError> {
        let mut n = 0;
        while n < MAX_PER_POLL {
            let Some(m) = self.subscriber.receive()? else {
                break;
            };
            let received = now_ns();
            let stamp = m.stamp();
            self.gaps.track(m.source(), stamp.seq);
            self.buffer.clear();
            m.write_json(plan.epoch_ns, &mut self.buffer);
            log.write_bytes(self.channel, plan, stamp, received, &self.buffer)?;
            self.buffer.clear();
            if let Some((topic, schema)) = m.foxglove(plan.epoch_ns, self.vehicle, &mut self.buffer)
            {
                let channel = match self.foxglove_channel {
                    Some(c) => c,
                    None => *self
                        .foxglove_channel
                        .insert(log.channel_named(topic, schema)?),
                };
                log.write_bytes(channel, plan, stamp, received, &self.buffer)?;
            }
            self.logged += 1;
            n += 1;
        }
        Ok(n)
    }

    fn topic(&self) -> &'static str {
        self.topic
    }

    fn counts(&self) -> Counts {
        Counts {
            logged: self.logged,
            missing: self.gaps.missing,
            rejected: self.subscriber.stats().rejected,
            restarts: self.gaps.restarts,
        }
    }
}

/// Opens the streams of one vehicle.
struct Opener<'a> {
    node: &'a TaskNode,
    plan: &'a Plan,
    vehicle: usize,
}

impl Opener<'_> {
    /// The stream of `topic`, with the topic's message type.
    fn stream_of(
        &self,
        log: &mut FlightLog,
        topic: &'static str,
    ) -> Result<Box<dyn Poll>, TaskError> {
        match topic {
            service::STATE_ESTIMATE => self.stream::<StateEstimate>(log, topic),
            service::PWM_COMMAND | service::HW_MOTORS => self.stream::<PwmCommand>(log, topic),
            service::PREDICTION => self.stream::<Prediction>(log, topic),
            service::PEER_STATE => self.stream::<PeerState>(log, topic),
            service::POSITION_FIX => self.stream::<PositionFix>(log, topic),
            service::FAILSAFE => self.stream::<FailsafeEvent>(log, topic),
            service::LOOP_TIMING => self.stream::<LoopTiming>(log, topic),
            service::OPERATOR_COMMAND => self.stream::<OperatorCommand>(log, topic),
            service::COMMAND_ANSWER => self.stream::<CommandAnswer>(log, topic),
            service::TARGET_REFERENCE => self.stream::<TargetReference>(log, topic),
            service::CONTROL_TARGET => self.stream::<ControlTarget>(log, topic),
            service::CONTROL_STEP => self.stream::<ControlStep>(log, topic),
            service::PARAMETER_VALUES => self.stream::<ParameterValues>(log, topic),
            service::IMU | service::HW_IMU => self.stream::<ImuSample>(log, topic),
            other => Err(TaskError::Invalid(format!(
                "the logger knows no message type of topic `{other}`"
            ))),
        }
    }

    fn stream<T: Logged>(
        &self,
        log: &mut FlightLog,
        topic: &'static str,
    ) -> Result<Box<dyn Poll>, TaskError> {
        let subscriber = self.node.logger_subscriber_on::<T>(topic)?;
        let full_name = service_name(&self.plan.namespace, self.vehicle as u8, topic);
        let channel = log.channel::<T>(topic, full_name)?;
        Ok(Box::new(Stream {
            topic,
            subscriber,
            channel,
            foxglove_channel: None,
            vehicle: self.vehicle,
            gaps: Gaps::default(),
            logged: 0,
            buffer: Vec::with_capacity(1024),
        }))
    }
}

// ---------------------------------------------------------------------------------------------
// JSON and schemas
// ---------------------------------------------------------------------------------------------

fn number(description: &str) -> Value {
    json!({"type": "number", "description": description})
}

fn integer(description: &str) -> Value {
    json!({"type": "integer", "description": description})
}

fn string(description: &str) -> Value {
    json!({"type": "string", "description": description})
}

fn boolean(description: &str) -> Value {
    json!({"type": "boolean", "description": description})
}

fn array(items: Value, description: &str) -> Value {
    json!({"type": "array", "items": items, "description": description})
}

fn object_of(fields: &[&str], description: &str) -> Value {
    let properties: serde_json::Map<String, Value> = fields
        .iter()
        .map(|f| ((*f).to_owned(), json!({"type": "number"})))
        .collect();
    json!({"type": "object", "properties": properties, "description": description})
}

/// `{x, y, z}`.
fn vector3_schema(description: &str) -> Value {
    object_of(&["x", "y", "z"], description)
}

fn xyz(v: &[f64; 3]) -> Value {
    json!({"x": v[0], "y": v[1], "z": v[2]})
}

fn angles(roll: f64, pitch: f64, yaw: f64) -> Value {
    json!({"roll": roll, "pitch": pitch, "yaw": yaw})
}

/// A message schema: `t`, `stamp` and `properties`.
fn message_schema(name: &str, description: &str, properties: Value) -> Value {
    let mut properties = properties;
    properties["t"] = number("flight time of the stamp [s] (negative before the epoch)");
    properties["stamp"] = json!({"type": "object", "properties": {
        "t_ns": integer("CLOCK_MONOTONIC time of the data [ns]"),
        "seq": integer("the publisher's sequence number (a gap is a missing message)")}});
    json!({"title": name, "description": description, "type": "object", "properties": properties})
}

/// Flight time of the monotonic instant `t_ns` \[s\] ([`Plan::flight_time`]).
fn flight_time(epoch_ns: u64, t_ns: u64) -> f64 {
    (i128::from(t_ns) - i128::from(epoch_ns)) as f64 * 1e-9
}

fn stamp(s: Stamp) -> Value {
    json!({"t_ns": s.t_ns, "seq": s.seq})
}

/// `value` as JSON text appended to `out`.
fn write_value(value: &Value, out: &mut Vec<u8>) {
    if serde_json::to_writer(&mut *out, value).is_err() {
        // (writing into a Vec does not fail; should it, the message is still valid JSON)
        out.extend_from_slice(b"null");
    }
}

/// The messages of the topics at the sensor and control rates, written straight from these
/// structs by `crate::log::json` (the scenario logs' writer) instead of through `Value` trees:
/// the same JSON as their `to_json` (tested), without a tree's allocations per message.
mod wire {
    use crate::log::json::json_messages;
    /// (the scenario logs' `{x, y, z}`)
    pub use crate::log::message::Vector3 as Xyz;

    json_messages! {
        #[derive(Clone, Copy)]
        pub struct Stamp {
            t_ns: u64,
            seq: u64,
        }

        #[derive(Clone, Copy)]
        pub struct Angles {
            roll: f64,
            pitch: f64,
            yaw: f64,
        }

        pub struct Imu {
            t: f64,
            stamp: Stamp,
            gyro: Xyz,
            accel: Xyz,
            mag: Xyz,
            saturation: u8,
            mag_fresh: u8,
        }

        pub struct Motors {
            m1: f64,
            m2: f64,
            m3: f64,
            m4: f64,
        }

        pub struct Pwm {
            t: f64,
            stamp: Stamp,
            pwm: Motors,
            clipped: u8,
            miss_streak: u16,
        }

        pub struct Estimate<'a> {
            position: Xyz,
            velocity: Xyz,
            attitude: Angles,
            angular_rate: Angles,
            t: f64,
            stamp: Stamp,
            disturbance: Xyz,
            covariance: &'a [f64],
            flags: u32,
            calibrated: bool,
            attitude_valid: bool,
            position_valid: bool,
            position_stale: bool,
            disturbance_valid: bool,
        }
    }

    impl From<super::Stamp> for Stamp {
        fn from(s: super::Stamp) -> Self {
            Self {
                t_ns: s.t_ns,
                seq: s.seq,
            }
        }
    }

    impl From<&[f64; 3]> for Xyz {
        fn from(v: &[f64; 3]) -> Self {
            Self {
                x: v[0],
                y: v[1],
                z: v[2],
            }
        }
    }
}

/// The 12 states ([`model::StateIndex`] order) by name.
fn state(s: &[f64; STATES]) -> Value {
    json!({
        "position": xyz(&[s[0], s[1], s[2]]),
        "velocity": xyz(&[s[3], s[4], s[5]]),
        "attitude": angles(s[6], s[7], s[8]),
        "angular_rate": angles(s[9], s[10], s[11]),
    })
}

fn state_schema() -> Value {
    json!({
        "position": vector3_schema("world position [m]"),
        "velocity": vector3_schema("world velocity [m/s]"),
        "attitude": object_of(&["roll", "pitch", "yaw"], "φ, θ, ψ [rad]"),
        "angular_rate": object_of(&["roll", "pitch", "yaw"], "ω_φ, ω_θ, ω_ψ [rad/s]"),
    })
}

fn trajectory(t: &Trajectory) -> Value {
    // Arrays, as crate::log writes predictions: a third smaller than objects.
    json!({"step_ns": t.step_ns, "points": t.valid()})
}

/// `points` is not described: it is an array of arrays, which Foxglove's JSON-schema reader
/// refuses (with the whole channel); it is named under `x-undescribed` instead
/// (`crate::log::json::foxglove_field`).
fn trajectory_schema(description: &str) -> Value {
    let description = format!(
        "{description}; points: [[x, v_x, y, v_y], …] [m, m/s], point k the XY state predicted \
         k + 1 steps after the stamp"
    );
    let mut schema = json!({"type": "object", "description": description, "properties": {
        "step_ns": integer("time between points [ns]")}});
    schema[crate::log::json::UNDESCRIBED] = json!(["points"]);
    schema
}

impl Logged for ImuSample {
    const SCHEMA: &'static str = "quad.ImuSample";
    fn schema() -> Value {
        message_schema(
            Self::SCHEMA,
            "an IMU sample (gyroscope, accelerometer, magnetometer)",
            json!({
                "gyro": vector3_schema("body angular rates [rad/s]"),
                "accel": vector3_schema("specific force, body frame [m/s²]"),
                "mag": vector3_schema("magnetic field, body frame [µT] (when mag_fresh is 1)"),
                "saturation": integer("axes at their range limit (topics::imu_saturation bits)"),
                "mag_fresh": integer("1: mag is a new magnetometer sample, 0: none"),
            }),
        )
    }
    fn to_json(&self, epoch_ns: u64) -> Value {
        written_value(self, epoch_ns)
    }
    fn write_json(&self, epoch_ns: u64, out: &mut Vec<u8>) {
        use crate::log::json::WriteJson;
        wire::Imu {
            t: flight_time(epoch_ns, self.stamp.t_ns),
            stamp: self.stamp.into(),
            gyro: (&self.gyro).into(),
            accel: (&self.accel).into(),
            mag: (&self.mag).into(),
            saturation: self.saturation,
            mag_fresh: self.mag_fresh,
        }
        .write_json(out);
    }
}

impl Logged for StateEstimate {
    const SCHEMA: &'static str = "quad.StateEstimate";
    fn schema() -> Value {
        let mut p = state_schema();
        p["disturbance"] = vector3_schema("disturbance d̃, world frame [m/s²]");
        // Items `number`, not `["number", "null"]`: Foxglove's JSON-schema reader takes one type.
        p["covariance"] = array(
            json!({"type": "number"}),
            "covariance diagonal: 12 states, 3 disturbances; null: +∞ (not observed)",
        );
        p["flags"] = integer("topics::estimate_flags bits");
        p["calibrated"] = boolean("gyro-bias calibration done");
        p["attitude_valid"] = boolean("attitude valid");
        p["position_valid"] = boolean("corrected by a fix at least once");
        p["position_stale"] = boolean("no fix for longer than the failsafe's limit");
        p["disturbance_valid"] = boolean("disturbance estimate active");
        message_schema(Self::SCHEMA, "the EKF's estimate (thesis 3.4)", p)
    }
    fn to_json(&self, epoch_ns: u64) -> Value {
        written_value(self, epoch_ns)
    }
    fn write_json(&self, epoch_ns: u64, out: &mut Vec<u8>) {
        use crate::log::json::WriteJson;
        let s = &self.state;
        let angles = |roll, pitch, yaw| wire::Angles { roll, pitch, yaw };
        let flag = |bit: u32| self.flags & bit != 0;
        wire::Estimate {
            position: (&[s[0], s[1], s[2]]).into(),
            velocity: (&[s[3], s[4], s[5]]).into(),
            attitude: angles(s[6], s[7], s[8]),
            angular_rate: angles(s[9], s[10], s[11]),
            t: flight_time(epoch_ns, self.stamp.t_ns),
            stamp: self.stamp.into(),
            disturbance: (&self.disturbance).into(),
            covariance: &self.covariance,
            flags: self.flags,
            calibrated: flag(estimate_flags::CALIBRATED),
            attitude_valid: flag(estimate_flags::ATTITUDE_VALID),
            position_valid: flag(estimate_flags::POSITION_VALID),
            position_stale: flag(estimate_flags::POSITION_STALE),
            disturbance_valid: flag(estimate_flags::DISTURBANCE_VALID),
        }
        .write_json(out);
    }
    fn foxglove(
        &self,
        epoch_ns: u64,
        _vehicle: usize,
        out: &mut Vec<u8>,
    ) -> Option<(&'static str, &'static str)> {
        let t = flight_time(epoch_ns, self.stamp.t_ns);
        crate::log::write_pose_in_frame(t, &model::State::from(self.state), out);
        Some(("/pose", "foxglove.PoseInFrame"))
    }
}

impl Logged for PwmCommand {
    const SCHEMA: &'static str = "quad.PwmCommand";
    fn schema() -> Value {
        message_schema(
            Self::SCHEMA,
            "PWM of the four ESCs [%]",
            json!({
                "pwm": object_of(&["m1", "m2", "m3", "m4"], "motors 1–4 [%], in [0, 100]"),
                "clipped": integer("motors the mixer clipped: bit i for motor i + 1"),
                "miss_streak": integer("the control loop's streak of deadline misses"),
            }),
        )
    }
    fn to_json(&self, epoch_ns: u64) -> Value {
        written_value(self, epoch_ns)
    }
    fn write_json(&self, epoch_ns: u64, out: &mut Vec<u8>) {
        use crate::log::json::WriteJson;
        let [m1, m2, m3, m4] = self.pwm;
        wire::Pwm {
            t: flight_time(epoch_ns, self.stamp.t_ns),
            stamp: self.stamp.into(),
            pwm: wire::Motors { m1, m2, m3, m4 },
            clipped: self.clipped,
            miss_streak: self.miss_streak,
        }
        .write_json(out);
    }
}

impl Logged for Prediction {
    const SCHEMA: &'static str = "quad.Prediction";
    fn schema() -> Value {
        message_schema(
            Self::SCHEMA,
            "the position MPC's predicted XY trajectory, for the peers (3.2.6)",
            json!({
                "state": {"type": "object", "properties": state_schema(),
                    "description": "the state the control step flew on"},
                "trajectory": trajectory_schema("the prediction"),
            }),
        )
    }
    fn to_json(&self, epoch_ns: u64) -> Value {
        json!({
            "t": flight_time(epoch_ns, self.stamp.t_ns), "stamp": stamp(self.stamp),
            "state": state(&self.state), "trajectory": trajectory(&self.trajectory),
        })
    }
}

impl Logged for PeerState {
    const SCHEMA: &'static str = "quad.PeerState";
    fn schema() -> Value {
        message_schema(
            Self::SCHEMA,
            "a peer's packet as received (stamp: receipt)",
            json!({
                "sender": integer("the sender's vehicle index"),
                "sender_t": number("flight time of the sender's stamp [s]"),
                "sender_t_ns": integer("the sender's stamp [ns, CLOCK_MONOTONIC]"),
                "state": {"type": "object", "properties": state_schema(),
                    "description": "the sender's estimate"},
                "prediction": trajectory_schema("the sender's prediction"),
            }),
        )
    }
    fn to_json(&self, epoch_ns: u64) -> Value {
        json!({
            "t": flight_time(epoch_ns, self.stamp.t_ns), "stamp": stamp(self.stamp),
            "sender": self.sender, "sender_t": flight_time(epoch_ns, self.sender_t_ns),
            "sender_t_ns": self.sender_t_ns,
            "state": state(&self.state), "prediction": trajectory(&self.prediction),
        })
    }
}

impl Logged for PositionFix {
    const SCHEMA: &'static str = "quad.PositionFix";
    fn schema() -> Value {
        message_schema(
            Self::SCHEMA,
            "a position fix: a position (mocap) or UWB anchor ranges",
            json!({
                "kind": string("position or ranges"),
                "position": vector3_schema("world position [m] (kind position)"),
                "variance": vector3_schema("variance per axis [m²] (kind position)"),
                "anchors": array(vector3_schema("[m]"), "anchor positions (kind ranges)"),
                "ranges": array(json!({"type": "number"}), "measured ranges [m] (kind ranges)"),
            }),
        )
    }
    fn to_json(&self, epoch_ns: u64) -> Value {
        let mut v =
            json!({"t": flight_time(epoch_ns, self.stamp.t_ns), "stamp": stamp(self.stamp)});
        match FixKind::try_from(self.kind) {
            Ok(FixKind::Position) => {
                v["kind"] = json!("position");
                v["position"] = xyz(&self.position);
                v["variance"] = xyz(&self.variance);
            }
            Ok(FixKind::Ranges) => {
                let n = (self.anchor_count as usize).min(self.ranges.len());
                v["kind"] = json!("ranges");
                v["anchors"] = self.anchors[..n].iter().map(xyz).collect();
                v["ranges"] = json!(self.ranges[..n]);
            }
            // Refused by validation before it gets here; kept as its code.
            Err(code) => v["kind"] = json!(code.to_string()),
        }
        v
    }
}

impl Logged for FailsafeEvent {
    const SCHEMA: &'static str = "quad.FailsafeEvent";
    fn schema() -> Value {
        message_schema(
            Self::SCHEMA,
            "a mode change of the failsafe state machine",
            json!({
                "mode": string("new mode"), "previous": string("previous mode"),
                "trigger": string("what caused it"), "reaction": string("what the vehicle does"),
                "codes": object_of(&["mode", "previous", "trigger", "reaction"], "the wire codes"),
                "detail": integer("trigger-specific, e.g. the lost peer"),
                "anchor": vector3_schema("where the reaction holds or descends [m]"),
            }),
        )
    }
    fn to_json(&self, epoch_ns: u64) -> Value {
        let names = self.decode().map(|(previous, mode, trigger, reaction)| {
            [
                format!("{mode:?}"),
                format!("{previous:?}"),
                format!("{trigger:?}"),
                format!("{reaction:?}"),
            ]
        });
        let [mode, previous, trigger, reaction] = names.unwrap_or_else(|_| {
            [self.mode, self.previous, self.trigger, self.reaction].map(|c| c.to_string())
        });
        json!({
            "t": flight_time(epoch_ns, self.stamp.t_ns), "stamp": stamp(self.stamp),
            "mode": mode, "previous": previous, "trigger": trigger, "reaction": reaction,
            "codes": {"mode": self.mode, "previous": self.previous, "trigger": self.trigger,
                "reaction": self.reaction},
            "detail": self.detail, "anchor": xyz(&self.anchor),
        })
    }
    fn foxglove(
        &self,
        epoch_ns: u64,
        vehicle: usize,
        out: &mut Vec<u8>,
    ) -> Option<(&'static str, &'static str)> {
        let t = flight_time(epoch_ns, self.stamp.t_ns);
        let v = self.to_json(epoch_ns);
        let text = |k: &str| v[k].as_str().unwrap_or("?").to_owned();
        let reacting = v["reaction"] != "None";
        let message = format!(
            "{} -> {} ({}, reaction {})",
            text("previous"),
            text("mode"),
            text("trigger"),
            text("reaction")
        );
        // foxglove.Log levels: 2 info, 3 warning.
        let m = json!({"timestamp": crate::log::stamp(t), "level": if reacting { 3 } else { 2 },
            "message": message, "name": format!("failsafe v{vehicle}"), "file": "", "line": 0});
        write_value(&m, out);
        Some(("/log", "foxglove.Log"))
    }
}

impl Logged for OperatorCommand {
    const SCHEMA: &'static str = "quad.OperatorCommand";
    fn schema() -> Value {
        message_schema(
            Self::SCHEMA,
            "an operator's command to the failsafe",
            json!({"command": string("Arm, Disarm, TakeOff, Land or Kill"),
                "code": integer("the wire code")}),
        )
    }
    fn to_json(&self, epoch_ns: u64) -> Value {
        let command = self
            .decode()
            .map_or_else(|_| self.command.to_string(), |c: Command| format!("{c:?}"));
        json!({
            "t": flight_time(epoch_ns, self.stamp.t_ns), "stamp": stamp(self.stamp),
            "command": command, "code": self.command,
        })
    }
}

impl Logged for CommandAnswer {
    const SCHEMA: &'static str = "quad.CommandAnswer";
    fn schema() -> Value {
        message_schema(
            Self::SCHEMA,
            "the failsafe's answer to an operator command",
            json!({"request_id": integer("the command's request id"),
                "command": string("Arm, Disarm, TakeOff, Land or Kill"),
                "outcome": string("accepted, or why it was refused"),
                "mode": string("the mode after the decision")}),
        )
    }
    fn to_json(&self, epoch_ns: u64) -> Value {
        let command = OperatorCommand {
            command: self.command,
            ..OperatorCommand::default()
        }
        .decode()
        .map_or_else(|_| self.command.to_string(), |c| format!("{c:?}"));
        let outcome = if self.outcome == crate::topics::answer_codes::ACCEPTED {
            "accepted"
        } else {
            super::operator::refusal_reason(self.outcome)
        };
        let mode = vehicle::failsafe::Mode::try_from(self.mode)
            .map_or_else(|c| c.to_string(), |m| format!("{m:?}"));
        json!({
            "t": flight_time(epoch_ns, self.stamp.t_ns), "stamp": stamp(self.stamp),
            "request_id": self.request_id, "command": command, "outcome": outcome, "mode": mode,
        })
    }
}

impl Logged for TargetReference {
    const SCHEMA: &'static str = "quad.TargetReference";
    fn schema() -> Value {
        message_schema(
            Self::SCHEMA,
            "an operator's position target from the ground link",
            json!({"position": vector3_schema("target [m, world]"),
                "yaw": number("heading [rad], null when the target keeps the mission's")}),
        )
    }
    fn to_json(&self, epoch_ns: u64) -> Value {
        json!({
            "t": flight_time(epoch_ns, self.stamp.t_ns), "stamp": stamp(self.stamp),
            "position": xyz(&self.position),
            "yaw": (self.has_yaw == 1).then_some(self.yaw),
        })
    }
}

impl Logged for ControlTarget {
    const SCHEMA: &'static str = "quad.ControlTarget";
    fn schema() -> Value {
        message_schema(
            Self::SCHEMA,
            "what the controller flies: position reference, attitude reference, thrust",
            json!({"position": vector3_schema("position reference [m, world]"),
                "yaw": number("heading reference [rad]"),
                "attitude": object_of(&["roll", "pitch", "yaw"], "attitude reference [rad]"),
                "thrust": number("collective thrust [N]"),
                "thrust_fraction": number("thrust over all motors at full PWM")}),
        )
    }
    fn to_json(&self, epoch_ns: u64) -> Value {
        let [roll, pitch, yaw] = self.attitude;
        json!({
            "t": flight_time(epoch_ns, self.stamp.t_ns), "stamp": stamp(self.stamp),
            "position": xyz(&self.position), "yaw": self.yaw,
            "attitude": angles(roll, pitch, yaw),
            "thrust": self.thrust, "thrust_fraction": self.thrust_fraction,
        })
    }
}

impl Logged for ControlStep {
    const SCHEMA: &'static str = "quad.ControlStep";
    fn schema() -> Value {
        let range = object_of(
            &["first", "count"],
            "sequence numbers drained: first, how many",
        );
        let mut consumed = serde_json::Map::new();
        for topic in control_inputs::TOPICS {
            consumed.insert(topic.to_owned(), range.clone());
        }
        message_schema(
            Self::SCHEMA,
            "what a control step consumed (stamp: its wake-up), for flight replay",
            json!({
                "skipped": integer("deadlines skipped before this release"),
                "estimate_seq": integer("the estimate flown on (null: none yet)"),
                "consumed": {"type": "object", "properties": consumed,
                    "description": "the messages drained per input topic"},
            }),
        )
    }
    fn to_json(&self, epoch_ns: u64) -> Value {
        let consumed: serde_json::Map<String, Value> = control_inputs::TOPICS
            .iter()
            .enumerate()
            .map(|(i, topic)| {
                let range =
                    json!({"first": self.consumed_first[i], "count": self.consumed_count[i]});
                ((*topic).to_owned(), range)
            })
            .collect();
        json!({
            "t": flight_time(epoch_ns, self.stamp.t_ns), "stamp": stamp(self.stamp),
            "skipped": self.skipped,
            "estimate_seq": (self.estimate_seq != NO_MESSAGE).then_some(self.estimate_seq),
            "consumed": consumed,
        })
    }
}

impl Logged for ParameterValues {
    const SCHEMA: &'static str = "quad.ParameterValues";
    fn schema() -> Value {
        message_schema(
            Self::SCHEMA,
            "every parameter's value after a set over the ground link, by PARAM index",
            json!({"values": array(number("value"), "by PARAM index")}),
        )
    }
    fn to_json(&self, epoch_ns: u64) -> Value {
        let n = (self.count as usize).min(self.values.len());
        json!({
            "t": flight_time(epoch_ns, self.stamp.t_ns), "stamp": stamp(self.stamp),
            "values": &self.values[..n],
        })
    }
}

impl Logged for LoopTiming {
    const SCHEMA: &'static str = "quad.LoopTiming";
    fn schema() -> Value {
        message_schema(
            Self::SCHEMA,
            "a periodic loop's timing since its start",
            json!({
                "loop": string("SensorFusion, Control or UdpWrite"),
                "loop_id": integer("the wire code"),
                "period_ns": integer("nominal period [ns]"),
                "last_period_ns": integer("last measured period [ns]"),
                "iterations": integer("iterations released"),
                "deadline_misses": integer("iterations that overran their deadline"),
                "skipped_periods": integer("deadlines skipped after overruns"),
                "jitter_p50_ns": integer("|period − nominal|, median [ns]"),
                "jitter_p99_ns": integer("|period − nominal|, 99th percentile [ns]"),
                "jitter_max_ns": integer("|period − nominal|, maximum [ns]"),
                "latency_p99_ns": integer("wake-up latency, 99th percentile [ns]"),
                "latency_max_ns": integer("wake-up latency, maximum [ns]"),
                "rt_flags": integer("rt::rt_flags bits"),
                "fifo": boolean("SCHED_FIFO granted"),
                "mlock": boolean("mlockall granted"),
            }),
        )
    }
    fn to_json(&self, epoch_ns: u64) -> Value {
        let name =
            LoopId::try_from(self.loop_id).map_or_else(|c| c.to_string(), |l| format!("{l:?}"));
        json!({
            "t": flight_time(epoch_ns, self.stamp.t_ns), "stamp": stamp(self.stamp),
            "loop": name, "loop_id": self.loop_id,
            "period_ns": self.period_ns, "last_period_ns": self.last_period_ns,
            "iterations": self.iterations, "deadline_misses": self.deadline_misses,
            "skipped_periods": self.skipped_periods,
            "jitter_p50_ns": self.jitter_p50_ns, "jitter_p99_ns": self.jitter_p99_ns,
            "jitter_max_ns": self.jitter_max_ns,
            "latency_p99_ns": self.latency_p99_ns, "latency_max_ns": self.latency_max_ns,
            "rt_flags": self.rt_flags,
            "fifo": self.rt_flags & rt_flags::FIFO != 0,
            "mlock": self.rt_flags & rt_flags::MLOCK != 0,
        })
    }
    fn source(&self) -> usize {
        usize::from(self.loop_id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EPOCH_NS: u64 = 1_000_000_000;

    /// Every field a message has is declared by its schema, with the schema's name as title,
    /// and Foxglove's JSON-schema reader takes the schema.
    fn fields_are_in_the_schema<T: Logged>(m: &T) {
        let schema = T::schema();
        assert_eq!(schema["title"], T::SCHEMA);
        assert_eq!(
            crate::log::json::foxglove_readable(&schema),
            Ok(()),
            "{}",
            T::SCHEMA
        );
        let json = m.to_json(EPOCH_NS);
        let fields = json.as_object().expect("an object");
        for key in fields.keys() {
            assert!(
                schema["properties"].get(key).is_some(),
                "{}: `{key}` is not in the schema",
                T::SCHEMA
            );
        }
        assert_eq!(json["t"], json!(flight_time(EPOCH_NS, m.stamp().t_ns)));
    }

    #[test]
    fn every_message_matches_its_schema() {
        let s = Stamp::new(1_500_000_000, 7);
        fields_are_in_the_schema(&ImuSample {
            stamp: s,
            ..ImuSample::default()
        });
        let mut e = StateEstimate {
            stamp: s,
            ..StateEstimate::default()
        };
        e.covariance[0] = f64::INFINITY;
        fields_are_in_the_schema(&e);
        // ∞ is not JSON: null.
        assert_eq!(e.to_json(EPOCH_NS)["covariance"][0], Value::Null);
        assert_eq!(e.to_json(EPOCH_NS)["t"], 0.5);
        fields_are_in_the_schema(&PwmCommand::default());
        fields_are_in_the_schema(&ControlStep::default());
        fields_are_in_the_schema(&Prediction::default());
        fields_are_in_the_schema(&PeerState::default());
        fields_are_in_the_schema(&PositionFix {
            kind: FixKind::Ranges as u8,
            anchor_count: 2,
            ..PositionFix::default()
        });
        fields_are_in_the_schema(&PositionFix {
            kind: FixKind::Position as u8,
            ..PositionFix::default()
        });
        fields_are_in_the_schema(&FailsafeEvent::default());
        fields_are_in_the_schema(&OperatorCommand::new(s, Command::Land));
        fields_are_in_the_schema(&LoopTiming::default());
        fields_are_in_the_schema(&CommandAnswer::default());
        fields_are_in_the_schema(&TargetReference::default());
        fields_are_in_the_schema(&ControlTarget::default());
        fields_are_in_the_schema(&ParameterValues::default());
        assert_eq!(
            CommandAnswer {
                command: 1,
                outcome: crate::topics::answer_codes::NOT_READY,
                ..CommandAnswer::default()
            }
            .to_json(EPOCH_NS)["command"],
            "Arm"
        );
        assert_eq!(
            OperatorCommand::new(s, Command::Land).to_json(EPOCH_NS)["command"],
            "Land"
        );
    }

    #[test]
    fn the_topics_written_without_a_value_tree_have_their_layout() {
        // Values whose text is long or special: thirds, tiny, negative zero, NaN and ±∞ (null).
        let s = Stamp::new(EPOCH_NS + 1_234_567_891, 42);
        let t = flight_time(EPOCH_NS, s.t_ns);
        let stamp = json!({"t_ns": s.t_ns, "seq": 42});
        let imu = ImuSample {
            stamp: s,
            gyro: [1.0 / 3.0, -2e-12, f64::NAN],
            accel: [0.0, -0.0, 9.81],
            mag: [f64::INFINITY, 20.5, -44.25],
            saturation: 5,
            mag_fresh: 1,
            ..ImuSample::default()
        };
        assert_eq!(
            imu.to_json(EPOCH_NS),
            json!({
                "t": t, "stamp": stamp,
                "gyro": {"x": 1.0 / 3.0, "y": -2e-12, "z": null},
                "accel": {"x": 0.0, "y": -0.0, "z": 9.81},
                "mag": {"x": null, "y": 20.5, "z": -44.25},
                "saturation": 5, "mag_fresh": 1,
            })
        );
        let mut e = StateEstimate {
            stamp: s,
            flags: estimate_flags::CALIBRATED | estimate_flags::POSITION_STALE,
            ..StateEstimate::default()
        };
        for (i, v) in e.state.iter_mut().enumerate() {
            *v = (i as f64 - 5.5) / 7.0;
        }
        e.disturbance = [0.01, f64::NEG_INFINITY, -0.3];
        e.covariance[0] = f64::INFINITY;
        e.covariance[14] = 1e-9;
        let x = |i: usize| (i as f64 - 5.5) / 7.0;
        let mut covariance = vec![json!(0.0); 15];
        covariance[0] = Value::Null;
        covariance[14] = json!(1e-9);
        assert_eq!(
            e.to_json(EPOCH_NS),
            json!({
                "t": t, "stamp": stamp,
                "position": {"x": x(0), "y": x(1), "z": x(2)},
                "velocity": {"x": x(3), "y": x(4), "z": x(5)},
                "attitude": {"roll": x(6), "pitch": x(7), "yaw": x(8)},
                "angular_rate": {"roll": x(9), "pitch": x(10), "yaw": x(11)},
                "disturbance": {"x": 0.01, "y": null, "z": -0.3},
                "covariance": covariance,
                "flags": e.flags,
                "calibrated": true, "attitude_valid": false, "position_valid": false,
                "position_stale": true, "disturbance_valid": false,
            })
        );
        let pwm = PwmCommand {
            stamp: s,
            pwm: [12.5, 100.0, 0.0, 2.0 / 3.0],
            clipped: 0b1010,
            miss_streak: 300,
            ..PwmCommand::default()
        };
        assert_eq!(
            pwm.to_json(EPOCH_NS),
            json!({
                "t": t, "stamp": stamp,
                "pwm": {"m1": 12.5, "m2": 100.0, "m3": 0.0, "m4": 2.0 / 3.0},
                "clipped": 10, "miss_streak": 300,
            })
        );
        // The estimate's Foxglove pose: the state's position and its attitude as a quaternion.
        let mut out = Vec::new();
        let (topic, schema) = e.foxglove(EPOCH_NS, 0, &mut out).expect("a pose");
        assert_eq!((topic, schema), ("/pose", "foxglove.PoseInFrame"));
        let pose: Value = serde_json::from_slice(&out).expect("JSON");
        let q = nalgebra::UnitQuaternion::from_euler_angles(e.state[6], e.state[7], e.state[8]);
        let expected = json!({
            "timestamp": crate::log::stamp(flight_time(EPOCH_NS, s.t_ns)),
            "frame_id": "world",
            "pose": {
                "position": {"x": e.state[0], "y": e.state[1], "z": e.state[2]},
                "orientation": {"x": q.i, "y": q.j, "z": q.k, "w": q.w},
            },
        });
        assert_eq!(pose, expected);
    }

    #[test]
    fn gaps_are_counted_per_publisher() {
        let mut g = Gaps::default();
        // Loop 0: 1, 2, 5 (3 and 4 missing); loop 1 interleaved: 1, 2, 3.
        for (source, seq) in [(0, 1), (1, 1), (0, 2), (1, 2), (0, 5), (1, 3)] {
            g.track(source, seq);
        }
        assert_eq!((g.missing, g.restarts), (2, 0));
        // A repeat is no gap; a restart is a new baseline.
        g.track(0, 5);
        g.track(0, 0);
        g.track(0, 1);
        assert_eq!((g.missing, g.restarts), (2, 1));
    }

    #[test]
    fn the_estimate_names_its_states() {
        let mut e = StateEstimate::default();
        e.state[2] = 1.5;
        e.state[8] = 0.25;
        let v = e.to_json(EPOCH_NS);
        assert_eq!(v["position"]["z"], 1.5);
        assert_eq!(v["attitude"]["yaw"], 0.25);
    }

    #[test]
    fn a_prediction_has_its_valid_points_only() {
        let mut p = Prediction::default();
        p.trajectory.len = 2;
        p.trajectory.points[1] = [1.0, 0.5, -1.0, 0.0];
        let v = p.to_json(EPOCH_NS);
        assert_eq!(v["trajectory"]["points"].as_array().map(Vec::len), Some(2));
        assert_eq!(v["trajectory"]["points"][1], json!([1.0, 0.5, -1.0, 0.0]));
    }

    fn bare_plan() -> Plan {
        Plan {
            namespace: "segments".into(),
            scenario_path: PathBuf::new(),
            overrides: Vec::new(),
            profile: None,
            epoch_ns: 0,
            end_ns: 0,
            comm_addresses: Vec::new(),
            comm_bind: None,
            ground_start: false,
            hardware: None,
            ground: None,
            key_hex: String::new(),
            report_dir: PathBuf::new(),
            realtime: false,
            faults: Vec::new(),
            log_segment_s: 1.0,
        }
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("quadswarm-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// 5.05 s of 10 Hz IMU samples in 1 s segments; returns the first file's path.
    fn write_segmented(dir: &Path) -> PathBuf {
        let plan = bare_plan();
        let first = dir.join("v0.mcap");
        let mut log = FlightLog::segmented(&first, segment_ns(1.0).unwrap(), 0).unwrap();
        log.metadata_every_segment("run", &[("scenario", "segments".to_owned())])
            .unwrap();
        let imu = log.channel::<ImuSample>("/imu", "v0/imu".into()).unwrap();
        let estimate = log
            .channel::<StateEstimate>("/estimate", "v0/estimate".into())
            .unwrap();
        for seq in 0..=50u64 {
            let t_ns = seq * 100_000_000;
            let stamp = Stamp::new(t_ns, seq);
            let sample = ImuSample {
                stamp,
                ..ImuSample::default()
            };
            log.write(imu, &plan, stamp, t_ns, &sample.to_json(0))
                .unwrap();
            if seq % 10 == 5 {
                // A publisher of its own: its own counter.
                let stamp = Stamp::new(t_ns, seq / 10);
                let e = StateEstimate {
                    stamp,
                    ..StateEstimate::default()
                };
                log.write(estimate, &plan, stamp, t_ns, &e.to_json(0))
                    .unwrap();
            }
            log.rotate_if_due(t_ns).unwrap();
        }
        log.finish().unwrap();
        first
    }

    #[test]
    fn a_segmented_log_is_complete_files_that_read_as_one() {
        let dir = scratch("segments");
        let first = write_segmented(&dir);
        // Rotations at 1, 2, 3, 4, 5 s: six files, each a complete MCAP file on its own with
        // the same schemas and channel ids and the run metadata.
        let files: Vec<PathBuf> = (1..=6).map(|i| segment_path(&first, i)).collect();
        assert_eq!(files[1], dir.join("v0.2.mcap"));
        assert!(!segment_path(&first, 7).exists());
        let mut ids = None;
        for (i, file) in files.iter().enumerate() {
            let bytes = std::fs::read(file).unwrap();
            let summary = mcap::Summary::read(&bytes)
                .unwrap()
                .expect("a summary: the segment was finished");
            let mut channels: Vec<(u16, String)> = summary
                .channels
                .values()
                .map(|c| (c.id, c.topic.clone()))
                .collect();
            channels.sort();
            assert_eq!(channels.len(), 2, "{}", file.display());
            match &ids {
                None => ids = Some(channels),
                Some(ids) => assert_eq!(ids, &channels, "{}", file.display()),
            }
            let alone = crate::log_reader::read_bytes(file, &bytes).unwrap();
            assert_eq!(alone.end, crate::log_reader::LogEnd::Complete);
            assert_eq!(alone.metadata["run"]["scenario"], "segments");
            assert_eq!(alone.metadata["segment"]["index"], (i + 1).to_string());
            assert_eq!(
                alone.metadata.contains_key(crate::log_reader::SEGMENT_NEXT),
                i < 5,
                "only the last segment names no successor"
            );
        }
        // Read from the first file, the chain is the whole flight: no message lost or doubled.
        let log = crate::log_reader::read(&first).unwrap();
        assert_eq!(log.segments, files);
        assert_eq!(log.end, crate::log_reader::LogEnd::Complete);
        let sequences: Vec<u32> = log.messages_of("/imu").map(|m| m.sequence).collect();
        assert_eq!(sequences, (0..=50).collect::<Vec<u32>>());
        assert_eq!(log.messages_of("/estimate").count(), 5);
        let summary = log.summary();
        assert_eq!(summary.segments, 6);
        assert!(summary.topics.iter().all(|t| t.sequence_gaps == 0));
        assert!(!log.metadata.contains_key(crate::log_reader::SEGMENT_NEXT));
        assert_eq!(log.metadata["segment"]["index"], "6");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_broken_segment_chain_is_reported() {
        let dir = scratch("broken-chain");
        let first = write_segmented(&dir);
        // A lost middle segment: what came before it is the log, said to be cut.
        std::fs::remove_file(segment_path(&first, 3)).unwrap();
        let log = crate::log_reader::read(&first).unwrap();
        assert_eq!(log.segments.len(), 2);
        assert_eq!(log.messages_of("/imu").count(), 21);
        match &log.end {
            crate::log_reader::LogEnd::Truncated { reason } => {
                assert!(reason.contains("v0.3.mcap"), "{reason}")
            }
            end => panic!("{end:?}"),
        }
        // A file naming itself, or a path outside its folder, is refused.
        for next in ["cycle.mcap", "../elsewhere.mcap"] {
            let path = dir.join("cycle.mcap");
            let mut log = FlightLog::create(&path).unwrap();
            log.metadata(
                crate::log_reader::SEGMENT_NEXT,
                &[("next", next.to_owned())],
            )
            .unwrap();
            log.finish().unwrap();
            let e = crate::log_reader::read(&path).unwrap_err();
            assert!(
                matches!(e, crate::log_reader::LogReadError::Segment { .. }),
                "{next}: {e}"
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn segment_lengths_outside_one_second_to_forever_are_refused() {
        assert_eq!(segment_ns(300.0), Ok(300_000_000_000));
        for bad in [0.0, 0.5, -1.0, f64::NAN, f64::INFINITY, 2e9] {
            let e = segment_ns(bad).unwrap_err();
            assert!(e.contains("log_segment_s"), "{e}");
        }
    }
}
