//! The soak: the three-vehicle `sil_formation` flown for minutes (or an hour in
//! process) with random faults at a fixed seed — recoverable ones through the flight, then,
//! near the end, a peer vanishing (its peers hold) and a 3 s fix loss (that vehicle lands) —
//! judged on what must hold over a long flight: no crash or NaN, PWM in \[0, 100\] %, no
//! collision, no hard touchdown, every vehicle landed or holding at the end, and, on the task
//! processes, memory flat and logs complete.

use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::failsafe::Mode;
use crate::fault_trials::{COLLISION_DISTANCE, MAX_IMPACT_SPEED};

/// Time between two random faults \[s\].
pub const FAULT_PERIOD: f64 = 40.0;
/// Largest growth of a task process's resident memory from the first sample after
/// [`MEMORY_WARM_UP`] to the last that counts as flat \[kB\] (allocator noise, page-ins of code
/// paths taken late such as a failsafe's).
pub const MEMORY_FLAT_KB: u64 = 2048;
/// Memory samples before this flight time are the start-up's \[s\].
pub const MEMORY_WARM_UP: f64 = 30.0;
/// Largest growth over the second half of the flight that counts as flat \[kB\]: a leak shows
/// there as well as in the first half, start-up's allocations do not.
pub const MEMORY_FLAT_SECOND_HALF_KB: u64 = 512;
/// The SIL soak's log segment \[s\] (the loggers' memory is bounded by one segment's MCAP
/// index: ten of them in a 10-minute soak show it stays so).
pub const SOAK_LOG_SEGMENT_S: f64 = 60.0;

/// One task process's resident memory over a soak.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MemoryUse {
    /// The task.
    pub task: String,
    /// Its vehicle.
    pub vehicle: usize,
    /// Resident set after [`MEMORY_WARM_UP`] \[kB\].
    pub after_warm_up_kb: u64,
    /// At half the flight \[kB\].
    pub at_half_kb: u64,
    /// At the end \[kB\].
    pub at_end_kb: u64,
}

/// One vehicle's log after a soak.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LogCheck {
    /// Its first file.
    pub path: String,
    /// Whether its last segment was finished.
    pub complete: bool,
    /// Sequence numbers missing over all segments.
    pub sequence_gaps: u64,
    /// Its files.
    pub segments: usize,
}

/// One fault of the schedule, for the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlannedFault {
    /// The fault kind.
    pub kind: String,
    /// Vehicle index.
    pub vehicle: usize,
    /// Start \[s\].
    pub start: f64,
    /// The `[[faults]]` entry.
    pub toml: String,
}

/// The random fault schedule of a `duration` s soak of `vehicles` vehicles with `seed`: every
/// [`FAULT_PERIOD`] from 20 s a recoverable fault on a random vehicle, until 60 s before the
/// end; then vehicle 0 vanishes (45 s before the end) and vehicle `vehicles − 1` loses its
/// fixes for 3 s (40 s before the end).
pub fn schedule(duration: f64, vehicles: usize, seed: u64) -> Vec<PlannedFault> {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed ^ 0x736F_616B);
    let mut faults = Vec::new();
    let entry = |kind: &str, vehicle: usize, start: f64, body: &str| PlannedFault {
        kind: kind.to_string(),
        vehicle,
        start,
        toml: format!(
            "[[faults]]\nkind = \"{kind}\"\nvehicle = {vehicle}\nstart = {start:?}\n{body}\n"
        ),
    };
    let mut t = 20.0;
    while t + 60.0 <= duration {
        let vehicle = rng.random_range(0..vehicles);
        let f = match rng.random_range(0..8) {
            0 => entry("imu_nan", vehicle, t, "duration = 0.2"),
            1 => entry("imu_dropout", vehicle, t, "duration = 0.1"),
            2 => entry("accel_saturation", vehicle, t, "duration = 0.5"),
            3 => entry(
                "uwb_outliers",
                vehicle,
                t,
                "duration = 3.0\nmagnitude = 2.0",
            ),
            4 => entry("delay_spike", vehicle, t, "duration = 2.0\nsteps = 30"),
            5 => entry(
                "packet_loss",
                vehicle,
                t,
                "duration = 5.0\nprobability = 0.5",
            ),
            6 => entry("reordering", vehicle, t, "duration = 5.0\nsteps = 5"),
            _ => entry(
                "motor_loss",
                vehicle,
                t,
                &format!(
                    "duration = 10.0\nmotor = {}\nthrust_factor = 0.7",
                    rng.random_range(0..4)
                ),
            ),
        };
        faults.push(f);
        t += FAULT_PERIOD;
    }
    if vehicles >= 2 && duration >= 60.0 {
        faults.push(entry("peer_vanish", 0, duration - 45.0, ""));
        faults.push(entry(
            "fix_loss",
            vehicles - 1,
            duration - 40.0,
            "duration = 3.0",
        ));
    }
    faults
}

/// What a soak showed.
#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    /// `sil` (task processes in real time) or `in_process`.
    pub mode: String,
    /// Flight time \[s\].
    pub duration: f64,
    /// The fault schedule's seed.
    pub seed: u64,
    /// The faults injected.
    pub faults: Vec<PlannedFault>,
    /// Failsafe transitions (vehicle, t, mode, trigger, reaction), in time order.
    pub transitions: Vec<(usize, f64, String, String, String)>,
    /// Each vehicle's mode at the end.
    pub final_modes: Vec<String>,
    /// Smallest distance between two vehicles \[m\].
    pub min_separation: f64,
    /// Fastest ground contact \[m/s\] (0 without one).
    pub max_impact_speed: f64,
    /// Commands with a motor outside \[0, 100\] % or not finite.
    pub pwm_out_of_range: usize,
    /// Per task process (SIL).
    pub memory: Vec<MemoryUse>,
    /// Per vehicle log (SIL).
    pub logs: Vec<LogCheck>,
    /// What did not hold (empty: the soak passed).
    pub problems: Vec<String>,
}

impl SoakReport {
    /// Checks the bounds of the module docs and fills [`SoakReport::problems`].
    pub fn judge(&mut self) {
        let mut problems = Vec::new();
        if self.min_separation < COLLISION_DISTANCE {
            problems.push(format!("vehicles {:.2} m apart", self.min_separation));
        }
        if self.max_impact_speed > MAX_IMPACT_SPEED {
            problems.push(format!(
                "ground contact at {:.2} m/s",
                self.max_impact_speed
            ));
        }
        if self.pwm_out_of_range > 0 {
            problems.push(format!(
                "{} commands outside [0, 100] % or not finite",
                self.pwm_out_of_range
            ));
        }
        for (i, mode) in self.final_modes.iter().enumerate() {
            // Flying at the end is holding: the mission's last reference, or a failsafe hold.
            if mode != "Landed" && mode != "Flying" {
                problems.push(format!("vehicle {i} ends {mode}, not landed or holding"));
            }
        }
        for m in &self.memory {
            if m.at_end_kb.saturating_sub(m.after_warm_up_kb) > MEMORY_FLAT_KB
                || m.at_end_kb.saturating_sub(m.at_half_kb) > MEMORY_FLAT_SECOND_HALF_KB
            {
                problems.push(format!(
                    "{} {}: resident memory grew {} → {} → {} kB",
                    m.task, m.vehicle, m.after_warm_up_kb, m.at_half_kb, m.at_end_kb
                ));
            }
        }
        for log in &self.logs {
            if !log.complete {
                problems.push(format!("{} is cut short", log.path));
            }
        }
        self.problems = problems;
    }

    /// The report as markdown.
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "{} soak of {:.0} s (seed {}): **{}**\n\n",
            if self.mode == "sil" {
                "SIL (task processes, real time)"
            } else {
                "In-process"
            },
            self.duration,
            self.seed,
            if self.problems.is_empty() {
                "passed".to_string()
            } else {
                format!("failed: {}", self.problems.join("; "))
            }
        );
        let kinds: Vec<String> = self
            .faults
            .iter()
            .map(|f| format!("{} (v{} at {:.0} s)", f.kind, f.vehicle, f.start))
            .collect();
        s += &format!(
            "- faults injected ({}): {}\n- final modes: {}\n- min separation {:.2} m, fastest ground contact {:.2} m/s, PWM out of range {}\n- failsafe transitions: {}\n",
            self.faults.len(),
            kinds.join(", "),
            self.final_modes.join(", "),
            self.min_separation,
            self.max_impact_speed,
            self.pwm_out_of_range,
            self.transitions.len(),
        );
        for (v, t, mode, trigger, reaction) in &self.transitions {
            s += &format!("  - {t:.2} s, vehicle {v}: {trigger} → {reaction} (mode {mode})\n");
        }
        if !self.memory.is_empty() {
            let growth: Vec<String> = self
                .memory
                .iter()
                .map(|m| {
                    format!(
                        "{} {}: {} → {} → {} kB",
                        m.task, m.vehicle, m.after_warm_up_kb, m.at_half_kb, m.at_end_kb
                    )
                })
                .collect();
            s += &format!(
                "- resident memory after {MEMORY_WARM_UP:.0} s → at half the flight → at the end: {}\n",
                growth.join(", ")
            );
        }
        if !self.logs.is_empty() {
            let logs: Vec<String> = self
                .logs
                .iter()
                .map(|l| {
                    format!(
                        "{} in {} segments {} ({} sequence gaps)",
                        l.path,
                        l.segments,
                        if l.complete { "complete" } else { "**cut**" },
                        l.sequence_gaps
                    )
                })
                .collect();
            s += &format!("- logs: {}\n", logs.join(", "));
        }
        s
    }
}

/// The name of a failsafe mode code.
pub fn mode_name(mode: Mode) -> String {
    format!("{mode:?}")
}

/// The soak's scenario: `base` (a scenario file's text) lasting `duration` s with the faults
/// of [`schedule`] appended; returns its text and the schedule.
pub fn scenario_text(
    base: &str,
    vehicles: usize,
    duration: f64,
    seed: u64,
) -> (String, Vec<PlannedFault>) {
    let faults = schedule(duration, vehicles, seed);
    let mut text = base.to_string();
    for f in &faults {
        text.push('\n');
        text.push_str(&f.toml);
    }
    (text, faults)
}

fn metrics_bounds(metrics: &sim::Metrics) -> (f64, f64, usize) {
    let out_of_range = metrics.vehicles.iter().map(|v| v.pwm_out_of_range).sum();
    (
        metrics.min_separation(),
        metrics.max_impact_speed(),
        out_of_range,
    )
}

/// Flies the soak in process: `base` (a scenario file's text, its vehicles) for `duration` s.
pub fn in_process(
    base: &str,
    duration: f64,
    seed: u64,
    config: fmpc::cascade::CascadeConfig,
    progress: &mut dyn FnMut(f64),
) -> Result<SoakReport, crate::SimulateError> {
    let vehicles = sim::Scenario::from_toml_str(base)?.vehicles.len();
    let (text, faults) = scenario_text(base, vehicles, duration, seed);
    let scenario =
        sim::Scenario::from_toml_str_with_overrides(&text, &[("duration", &duration.to_string())])?;
    let (run, transitions) = crate::simulate::fly(&scenario, config, progress)?;
    let (min_separation, max_impact_speed, mut pwm_out_of_range) = metrics_bounds(&run.metrics);
    pwm_out_of_range += run
        .vehicles
        .iter()
        .flat_map(|v| v.commanded_pwm.iter())
        .filter(|p| {
            p.iter()
                .any(|m| !(m.is_finite() && (0.0..=100.0).contains(m)))
        })
        .count();
    let mut report = SoakReport {
        mode: "in_process".into(),
        duration,
        seed,
        faults,
        transitions: transitions
            .iter()
            .enumerate()
            .flat_map(|(i, list)| {
                list.iter().map(move |t| {
                    (
                        i,
                        t.t,
                        mode_name(t.mode),
                        format!("{:?}", t.trigger),
                        format!("{:?}", t.reaction),
                    )
                })
            })
            .collect(),
        final_modes: transitions
            .iter()
            .map(|list| mode_name(list.last().map_or(Mode::Flying, |t| t.mode)))
            .collect(),
        min_separation,
        max_impact_speed,
        pwm_out_of_range,
        memory: Vec::new(),
        logs: Vec::new(),
        problems: Vec::new(),
    };
    report.judge();
    Ok(report)
}

/// Flies the soak on the task processes (`flight sil`) of the scenario file `scenario_path`
/// for `duration` s, the plan, reports and logs in `report_dir`.
#[cfg(feature = "runtime")]
pub fn sil(
    scenario_path: &std::path::Path,
    duration: f64,
    seed: u64,
    report_dir: &std::path::Path,
) -> Result<SoakReport, crate::tasks::TaskError> {
    use crate::tasks::TaskError;
    let base = std::fs::read_to_string(scenario_path).map_err(|source| TaskError::Io {
        what: format!("reading {}", scenario_path.display()),
        source,
    })?;
    let vehicles = sim::Scenario::from_toml_str(&base)?.vehicles.len();
    let (text, faults) = scenario_text(&base, vehicles, duration, seed);
    std::fs::create_dir_all(report_dir).map_err(|source| TaskError::Io {
        what: format!("creating {}", report_dir.display()),
        source,
    })?;
    let path = report_dir.join("soak.toml");
    std::fs::write(&path, &text).map_err(|source| TaskError::Io {
        what: format!("writing {}", path.display()),
        source,
    })?;
    let mut options = crate::tasks::sil::SilOptions::new(&path.to_string_lossy());
    options.overrides = vec![("duration".into(), duration.to_string())];
    options.report_dir = report_dir.to_path_buf();
    options.log_segment_s = SOAK_LOG_SEGMENT_S;
    let outcome = crate::tasks::sil::run(&options)?;
    let (min_separation, max_impact_speed, pwm_out_of_range) = metrics_bounds(&outcome.metrics);
    let mode_of = |code: u8| {
        crate::failsafe::Mode::try_from(code).map_or_else(|c| format!("mode {c}"), mode_name)
    };
    let mut final_modes = vec!["Flying".to_string(); vehicles];
    for t in &outcome.transitions {
        if let Some(m) = final_modes.get_mut(t.vehicle) {
            *m = mode_of(t.mode);
        }
    }
    let mut memory: Vec<MemoryUse> = Vec::new();
    for sample in outcome.memory.iter().filter(|s| s.t >= MEMORY_WARM_UP) {
        let before_half = sample.t < duration / 2.0;
        for (task, vehicle, kb) in &sample.processes {
            match memory
                .iter_mut()
                .find(|m| &m.task == task && m.vehicle == *vehicle)
            {
                Some(m) => {
                    if before_half {
                        m.at_half_kb = *kb;
                    }
                    m.at_end_kb = *kb;
                }
                None => memory.push(MemoryUse {
                    task: task.clone(),
                    vehicle: *vehicle,
                    after_warm_up_kb: *kb,
                    at_half_kb: *kb,
                    at_end_kb: *kb,
                }),
            }
        }
    }
    let logs = (0..vehicles)
        .map(|i| {
            let log = report_dir.join(format!("v{i}.mcap"));
            let path = log.display().to_string();
            match crate::log_reader::read(&log) {
                Ok(file) => LogCheck {
                    path,
                    complete: file.end == crate::log_reader::LogEnd::Complete,
                    sequence_gaps: file.summary().topics.iter().map(|t| t.sequence_gaps).sum(),
                    segments: file.segments.len(),
                },
                Err(_) => LogCheck {
                    path,
                    complete: false,
                    sequence_gaps: 0,
                    segments: 0,
                },
            }
        })
        .collect();
    let mut report = SoakReport {
        mode: "sil".into(),
        duration,
        seed,
        faults,
        transitions: outcome
            .transitions
            .iter()
            .map(|t| {
                (
                    t.vehicle,
                    t.t,
                    mode_of(t.mode),
                    crate::failsafe::Trigger::try_from(t.trigger)
                        .map_or_else(|c| format!("trigger {c}"), |x| format!("{x:?}")),
                    crate::failsafe::Reaction::try_from(t.reaction)
                        .map_or_else(|c| format!("reaction {c}"), |x| format!("{x:?}")),
                )
            })
            .collect(),
        final_modes,
        min_separation,
        max_impact_speed,
        pwm_out_of_range,
        memory,
        logs,
        problems: Vec::new(),
    };
    report.judge();
    Ok(report)
}
