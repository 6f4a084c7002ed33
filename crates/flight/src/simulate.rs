//! Software-in-the-loop from a scenario file: load the scenario and its controller profile, fly
//! every vehicle with an [`Agent`], and write the MCAP log.

use crate::SimVehicle;
use crate::agent::{Agent, AgentTelemetry};
use crate::config::{ConfigError, load_profile};
use crate::failsafe::FailsafeSettings;
use crate::log::{LogError, RunLogStream, write_run};
use sim::{MissionError, RunResult, Scenario, SimError};
use std::path::{Path, PathBuf};

/// The scenario run when none is named: the most complete one that exists.
pub const FLAGSHIP_SCENARIO: &str = "payload_obstacle_sensors";

/// Why a simulation could not be run.
#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    /// The scenario is missing or invalid.
    #[error(transparent)]
    Scenario(#[from] SimError),
    /// The controller profile is missing or invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// An agent could not be built for a vehicle.
    #[error("vehicle {vehicle}: {source}")]
    Agent {
        /// Which vehicle.
        vehicle: usize,
        /// Why.
        source: fmpc::cascade::CascadeError,
    },
    /// The log could not be written.
    #[error(transparent)]
    Log(#[from] LogError),
}

impl From<MissionError> for SimulateError {
    fn from(e: MissionError) -> Self {
        SimulateError::Scenario(SimError::Mission(e))
    }
}

/// How to run a scenario.
#[derive(Clone, Debug, Default)]
pub struct SimOptions {
    /// Dotted-path overrides of scenario keys (`("duration", "3")`, `("vehicles[0].initial_yaw", "1.0")`).
    pub overrides: Vec<(String, String)>,
    /// Controller profile name or path, overriding the scenario's `controller_profile`.
    pub profile: Option<String>,
    /// Where to write the log; default `results/logs/<scenario>.mcap` in the current folder.
    pub log_path: Option<PathBuf>,
    /// Skip writing the log.
    pub no_log: bool,
}

/// A finished simulation.
pub struct SimOutcome {
    /// Everything recorded.
    pub run: RunResult<AgentTelemetry>,
    /// The scenario as run.
    pub scenario: Scenario,
    /// The MCAP log, unless disabled.
    pub log_path: Option<PathBuf>,
    /// Each vehicle's failsafe transitions ([`crate::SimVehicle`]), in time order: none
    /// without faults.
    pub transitions: Vec<Vec<crate::failsafe::Transition>>,
}

/// Each vehicle of `scenario` as the flight stack flies it: its agent under its failsafe.
fn vehicles(
    scenario: &Scenario,
    configs: impl Fn(usize, &sim::VehicleSpec) -> Result<Agent, SimulateError>,
) -> Result<Vec<SimVehicle>, SimulateError> {
    scenario
        .vehicles
        .iter()
        .enumerate()
        .map(|(i, spec)| {
            Ok(SimVehicle::new(
                configs(i, spec)?,
                FailsafeSettings::default(),
            ))
        })
        .collect()
}

pub use mission::scenario::{load_scenario, scenario_path};

/// Flies a loaded `scenario` in process with controller `config` (its rate set to the
/// scenario's): every vehicle as [`SimVehicle`]. Returns the run and each vehicle's failsafe
/// transitions.
pub fn fly(
    scenario: &Scenario,
    config: fmpc::cascade::CascadeConfig,
    progress: &mut dyn FnMut(f64),
) -> Result<
    (
        RunResult<AgentTelemetry>,
        Vec<Vec<crate::failsafe::Transition>>,
    ),
    SimulateError,
> {
    fly_observed(scenario, config, progress, &mut |_| {})
}

/// [`fly`], with `observer` shown each control step as it is recorded
/// ([`sim::run_observed`]).
pub fn fly_observed(
    scenario: &Scenario,
    mut config: fmpc::cascade::CascadeConfig,
    progress: &mut dyn FnMut(f64),
    observer: &mut dyn FnMut(sim::StepView<'_, AgentTelemetry>),
) -> Result<
    (
        RunResult<AgentTelemetry>,
        Vec<Vec<crate::failsafe::Transition>>,
    ),
    SimulateError,
> {
    config.rate_hz = scenario.controller_rate_hz;
    let mut agents = vehicles(scenario, |vehicle, spec| {
        Agent::new(spec.params, config).map_err(|source| SimulateError::Agent { vehicle, source })
    })?;
    let run = sim::run_observed(scenario, &mut agents, progress, observer)?;
    let transitions = agents.iter().map(|a| a.transitions().to_vec()).collect();
    Ok((run, transitions))
}

/// The faults a scenario flies and the failsafe's reactions to them, as `(time [s], level,
/// text)` lines (level 3: warning), faults first, each list in time order: what `flight sim`
/// prints and what its log carries on `/log`.
pub fn reaction_lines(
    scenario: &Scenario,
    transitions: &[Vec<crate::failsafe::Transition>],
) -> Vec<(f64, u8, String)> {
    let mut lines: Vec<(f64, u8, String)> = scenario
        .faults
        .iter()
        .map(|f| {
            let duration = if f.duration.is_finite() {
                format!(" for {:.2} s", f.duration)
            } else {
                String::new()
            };
            let text = format!(
                "fault: {} on vehicle {} from {:.2} s{duration}",
                f.kind.name(),
                f.vehicle,
                f.start
            );
            (f.start, 3, text)
        })
        .collect();
    lines.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (vehicle, list) in transitions.iter().enumerate() {
        for t in list {
            let text = format!(
                "failsafe: {:.2} s, vehicle {vehicle}: {:?} → {:?} (mode {:?})",
                t.t, t.trigger, t.reaction, t.mode
            );
            lines.push((t.t, 3, text));
        }
    }
    lines
}

/// Runs scenario `name_or_path` with `options`; `progress` receives the fraction done.
pub fn run_scenario(
    name_or_path: &str,
    options: &SimOptions,
    progress: &mut dyn FnMut(f64),
) -> Result<SimOutcome, SimulateError> {
    let (scenario, path) = load_scenario(name_or_path, &options.overrides)?;
    let scenario_text = std::fs::read_to_string(&path).unwrap_or_default();
    let profile = options
        .profile
        .clone()
        .unwrap_or_else(|| scenario.controller_profile.clone());
    let (config, profile_text) = load_profile(&profile)?;
    let Some(target) = (!options.no_log).then(|| {
        options.log_path.clone().unwrap_or_else(|| {
            PathBuf::from("results/logs").join(format!("{}.mcap", scenario.name))
        })
    }) else {
        // The scenario's controller rate wins: the runner calls the autopilot at that rate.
        let (run, transitions) = fly(&scenario, config, progress)?;
        return Ok(SimOutcome {
            run,
            scenario,
            log_path: None,
            transitions,
        });
    };
    let params: Vec<String> = scenario
        .vehicles
        .iter()
        .map(|v| v.params.to_toml_string())
        .collect();
    let overrides_text: Vec<String> = options
        .overrides
        .iter()
        .map(|(k, v)| format!("{k}={v}"))
        .collect();
    let metadata = [
        ("scenario", scenario_text),
        ("scenario_path", path.display().to_string()),
        ("overrides", overrides_text.join("\n")),
        ("controller_profile", profile_text),
        ("params", params.join("\n# next vehicle\n")),
        ("software_version", env!("CARGO_PKG_VERSION").to_string()),
        ("autopilot_inputs", scenario.autopilot_inputs().to_string()),
        (
            "realtime_priorities",
            "not applicable (simulation)".to_string(),
        ),
    ];
    // The log is written on a thread of its own while the simulation runs: logging must not
    // slow a scenario down (under 5 % of its wall time, `cargo xtask bench`).
    let mut stream = RunLogStream::start(&target, &scenario, &metadata)?;
    let (run, transitions) =
        fly_observed(&scenario, config, progress, &mut |view| stream.send(&view))?;
    let lines = reaction_lines(&scenario, &transitions);
    let log_path = Some(stream.finish(&run, &lines)?);
    Ok(SimOutcome {
        run,
        scenario,
        log_path,
        transitions,
    })
}

/// Re-runs the simulation a log of [`run_scenario`] was written from (its `run` metadata: the
/// scenario file's text, the overrides, the controller profile's text), with `scenario_sets`
/// added to the overrides and `parameter_sets` (PARAM names, [`crate::parameters`]) applied to
/// every vehicle's controller (not to the simulated vehicle), and writes the new log to `out`.
pub fn rerun_log(
    run: &std::collections::BTreeMap<String, String>,
    scenario_sets: &[(String, String)],
    parameter_sets: &[(String, f64)],
    out: &Path,
) -> Result<SimOutcome, SimulateError> {
    let missing = |key: &str| MissionError::Invalid {
        origin: "log metadata `run`".to_owned(),
        field: key.to_owned(),
        message: "missing: not a log of `flight sim`".to_owned(),
    };
    let scenario_text = run.get("scenario").ok_or_else(|| missing("scenario"))?;
    let profile_text = run
        .get("controller_profile")
        .ok_or_else(|| missing("controller_profile"))?;
    let mut overrides: Vec<(String, String)> = run
        .get("overrides")
        .map(|text| {
            text.lines()
                .filter_map(|l| l.split_once('='))
                .map(|(k, v)| (k.to_owned(), v.to_owned()))
                .collect()
        })
        .unwrap_or_default();
    overrides.extend(scenario_sets.iter().cloned());
    let pairs: Vec<(&str, &str)> = overrides
        .iter()
        .map(|(k, v)| (k.as_str(), v.as_str()))
        .collect();
    let scenario = Scenario::from_toml_str_with_overrides(scenario_text, &pairs)?;
    let mut config =
        crate::config::parse_profile(profile_text, Path::new("run.controller_profile"))?;
    config.rate_hz = scenario.controller_rate_hz;
    let mut agents = vehicles(&scenario, |vehicle, spec| {
        let mut table = crate::parameters::ParameterTable::new(spec.params, config);
        for (name, value) in parameter_sets {
            table.set(name, *value).map_err(|e| MissionError::Invalid {
                origin: "--set".to_owned(),
                field: name.clone(),
                message: format!("{value}: {e}"),
            })?;
        }
        Agent::new(*table.params(), *table.config())
            .map_err(|source| SimulateError::Agent { vehicle, source })
    })?;
    let result = sim::run(&scenario, &mut agents, &mut |_| {})?;
    let transitions: Vec<Vec<_>> = agents.iter().map(|a| a.transitions().to_vec()).collect();
    let mut metadata: Vec<(&str, String)> = run
        .iter()
        .map(|(k, v)| (k.as_str(), v.clone()))
        .filter(|(k, _)| *k != "overrides")
        .collect();
    let overrides_text: Vec<String> = overrides.iter().map(|(k, v)| format!("{k}={v}")).collect();
    metadata.push(("overrides", overrides_text.join("\n")));
    let lines = reaction_lines(&scenario, &transitions);
    let log_path = write_run(out, &result, &scenario.coordination, &metadata, &lines)?;
    Ok(SimOutcome {
        run: result,
        scenario,
        log_path: Some(log_path),
        transitions,
    })
}
