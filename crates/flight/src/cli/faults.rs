//! `flight faults`: the fault trials, in process.

use super::{ScenarioArgs, parse_overrides, refused};
use clap::Args;
use indicatif::ProgressBar;
use std::process::ExitCode;

/// Fault trials: fly a scenario in process once without faults, then once per
/// standard fault (IMU NaN burst and dropouts, accelerometer saturation, UWB outliers, 3 s
/// fix loss, delay spike to 30 steps, packet loss, reordering, a peer vanishing, a motor at
/// 70 %, a deadline-miss streak) on one vehicle, and judge each: recovered, or the
/// failsafe's reaction; PWM in [0, 100] %, no collision, no hard touchdown. Exits non-zero
/// when a trial is not as expected.
#[derive(Args)]
#[command(
    mut_arg("scenario", |a| a
        .default_value("sil_formation")
        .help("Scenario name in scenarios/ or path (it should simulate the sensors)")),
    mut_arg("overrides", |a| a
        .help("Override a scenario key, as for `sim` (default duration: 30 s)")),
    mut_arg("profile", |a| a
        .help("Controller profile name or path (default: the scenario's)")),
)]
pub(crate) struct FaultsArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// The vehicle the faults hit.
    #[arg(long, default_value_t = 1)]
    pub vehicle: usize,
    /// When the faults start [s].
    #[arg(long, default_value_t = 10.0)]
    pub at: f64,
    /// Print the outcomes as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `flight faults`.
pub(crate) fn faults(args: FaultsArgs) -> ExitCode {
    use flight::fault_trials::{markdown, run_trials, standard_trials};
    let FaultsArgs {
        scenario:
            ScenarioArgs {
                scenario,
                overrides,
                profile,
            },
        vehicle,
        at,
        json,
    } = args;
    let scenario = scenario.as_str();
    let mut pairs = vec![("duration".to_string(), "30".to_string())];
    match parse_overrides(overrides) {
        Ok(o) => pairs.extend(o),
        Err(e) => return refused(e),
    }
    let path = flight::simulate::scenario_path(scenario);
    let base = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) => return refused(format_args!("{}: {e}", path.display())),
    };
    let scenario_profile = match flight::simulate::load_scenario(scenario, &pairs) {
        Ok((s, _)) => s.controller_profile,
        Err(e) => return refused(e),
    };
    if !(at.is_finite() && at >= 0.0) {
        return refused(format_args!("--at must be a time ≥ 0 s (is {at})"));
    }
    let config = match flight::config::load_profile(profile.as_deref().unwrap_or(&scenario_profile))
    {
        Ok((c, _)) => c,
        Err(e) => return refused(e),
    };
    let trials = standard_trials(vehicle, at);
    let bar = ProgressBar::new(trials.len() as u64 + 1);
    let outcomes = match run_trials(&base, &pairs, config, &trials, &mut |done, _| {
        bar.set_position(done as u64)
    }) {
        Ok(o) => o,
        Err(e) => return refused(e),
    };
    bar.finish_and_clear();
    if json {
        match serde_json::to_string_pretty(&outcomes) {
            Ok(text) => println!("{text}"),
            Err(e) => return refused(e),
        }
    } else {
        print!("{}", markdown(&outcomes));
    }
    if outcomes.iter().all(|o| o.as_expected) {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}
