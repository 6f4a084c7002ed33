//! `flight sim` and `flight scenarios`: fly a scenario in process, list the scenarios.

use super::{ScenarioArgs, failed, parse_overrides, print_json, refused};
use clap::Args;
use flight::{FLAGSHIP_SCENARIO, SimOptions, SimOutcome, run_scenario};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::process::ExitCode;

/// Simulate a scenario (software in the loop) and write its MCAP log.
#[derive(Args)]
pub(crate) struct SimArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Where to write the MCAP log (default results/logs/<scenario>.mcap).
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// Print the metrics as JSON instead of a table (stdout holds only the JSON).
    #[arg(long)]
    pub json: bool,
    /// Do not write the MCAP log.
    #[arg(long)]
    pub no_log: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Hand the autopilots the simulator's state and tether forces (`--set
    /// payload.oracle=true`): the truth-fed comparison of a payload scenario on estimates.
    #[arg(long)]
    pub oracle: bool,
}

impl SimArgs {
    /// What `flight` without a subcommand does: `flight sim` of the flagship scenario.
    pub(crate) fn flagship() -> Self {
        Self {
            scenario: ScenarioArgs {
                scenario: FLAGSHIP_SCENARIO.to_string(),
                overrides: Vec::new(),
                profile: None,
            },
            log: None,
            json: false,
            no_log: false,
            quiet: false,
            oracle: false,
        }
    }
}

/// `flight sim`.
pub(crate) fn sim(args: SimArgs) -> ExitCode {
    let SimArgs {
        scenario:
            ScenarioArgs {
                scenario,
                overrides,
                profile,
            },
        log,
        json,
        no_log,
        quiet,
        oracle,
    } = args;
    let mut overrides = overrides;
    if oracle {
        match flight::simulate::load_scenario(&scenario, &[]) {
            Ok((s, _)) if s.payload.is_none() => {
                return refused(format_args!(
                    "--oracle: scenario `{}` has no [payload] (the oracle mode \
                     hands a payload scenario's autopilots the truth)",
                    s.name
                ));
            }
            // An unreadable scenario is reported by the run below.
            _ => overrides.push("payload.oracle=true".to_string()),
        }
    }
    let parsed = match parse_overrides(overrides) {
        Ok(o) => o,
        Err(e) => return refused(e),
    };
    let options = SimOptions {
        overrides: parsed,
        profile,
        log_path: log,
        no_log,
    };
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(1000)
    };
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {percent:>3}% {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_message(format!("simulating {scenario}"));
    let started = std::time::Instant::now();
    let outcome = run_scenario(&scenario, &options, &mut |fraction| {
        bar.set_position((fraction * 1000.0) as u64)
    });
    bar.finish_and_clear();
    match outcome {
        Ok(outcome) => {
            report(outcome, started.elapsed().as_secs_f64(), json);
            ExitCode::SUCCESS
        }
        Err(e) => failed(e),
    }
}

/// Prints a run's metrics, the failsafe's reactions, the speed and the log's path.
fn report(outcome: SimOutcome, wall: f64, json: bool) {
    let simulated = outcome.run.t.last().copied().unwrap_or(0.0);
    if json {
        print_json(&outcome.run.metrics);
    } else {
        println!(
            "{}: {}",
            outcome.scenario.name, outcome.scenario.description
        );
        println!("{}", outcome.run.metrics.table());
    }
    // With --json, stdout carries the JSON alone (for scripts); the rest goes to stderr.
    let summary = format!(
        "simulated {simulated:.1} s in {wall:.2} s ({:.0}x real time)",
        simulated / wall.max(1e-9)
    );
    // The faults flown and the failsafe's reactions to them (also on the log's /log).
    let reactions: String =
        flight::simulate::reaction_lines(&outcome.scenario, &outcome.transitions)
            .into_iter()
            .map(|(_, _, text)| text + "\n")
            .collect();
    let summary = format!(
        "{reactions}{summary}\nautopilots: {}",
        outcome.scenario.autopilot_inputs()
    );
    let log = outcome
        .log_path
        .map(|path| format!("log: {}  (open in Foxglove)", path.display()));
    if json {
        eprintln!("{summary}");
        if let Some(log) = log {
            eprintln!("{log}");
        }
    } else {
        println!("{summary}");
        if let Some(log) = log {
            println!("{log}");
        }
    }
}

/// `flight scenarios`.
pub(crate) fn scenarios() -> ExitCode {
    for (name, description, _) in ::sim::list_scenarios() {
        println!("{name:28} {description}");
    }
    ExitCode::SUCCESS
}
