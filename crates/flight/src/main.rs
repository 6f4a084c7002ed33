//! `flight`: the command line of the flight stack.

use clap::{Parser, Subcommand};
use flight::{FLAGSHIP_SCENARIO, SimOptions, run_scenario};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "flight",
    version,
    about = "Distributed-MPC quadcopter flight stack"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate a scenario (software in the loop) and write its MCAP log.
    Sim {
        /// Scenario name in scenarios/ or path to a .toml file.
        #[arg(default_value = FLAGSHIP_SCENARIO)]
        scenario: String,
        /// Override a scenario key, e.g. --set duration=3 --set vehicles[0].initial_yaw=1.0
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// Controller profile name (config/controller_<name>.toml) or path.
        #[arg(long)]
        profile: Option<String>,
        /// Where to write the MCAP log (default results/logs/<scenario>.mcap).
        #[arg(long)]
        log: Option<PathBuf>,
        /// Print the metrics as JSON instead of a table (stdout holds only the JSON).
        #[arg(long)]
        json: bool,
        /// Do not write the MCAP log.
        #[arg(long)]
        no_log: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// List the scenarios.
    Scenarios,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let command = cli.command.unwrap_or(Command::Sim {
        scenario: FLAGSHIP_SCENARIO.to_string(),
        overrides: Vec::new(),
        profile: None,
        log: None,
        json: false,
        no_log: false,
        quiet: false,
    });
    match command {
        Command::Scenarios => {
            for (name, description, _) in sim::list_scenarios() {
                println!("{name:28} {description}");
            }
            ExitCode::SUCCESS
        }
        Command::Sim {
            scenario,
            overrides,
            profile,
            log,
            json,
            no_log,
            quiet,
        } => {
            let mut parsed = Vec::new();
            for item in overrides {
                let Some((key, value)) = item.split_once('=') else {
                    eprintln!("error: --set takes KEY=VALUE, got `{item}`");
                    return ExitCode::from(2);
                };
                parsed.push((key.trim().to_string(), value.trim().to_string()));
            }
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
                    let wall = started.elapsed().as_secs_f64();
                    let simulated = outcome.run.t.last().copied().unwrap_or(0.0);
                    if json {
                        println!(
                            "{}",
                            serde_json::to_string_pretty(&outcome.run.metrics).unwrap_or_default()
                        );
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
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}
