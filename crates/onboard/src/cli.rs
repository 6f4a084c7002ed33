//! The on-board commands, shared by the `onboard` binary (the vehicle's) and `flight` (the
//! development machine's): fly a vehicle ([`run`]), run one task process ([`task`]), send an
//! operator command to a running flight ([`operator`]). Each returns the process's exit code.
//! Their arguments ([`RunArgs`], [`OperatorArgs`], [`TaskArgs`]) are declared here once, for
//! both command lines.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use crate::tasks;

/// Fly this vehicle: the task processes with the MPU9250 and the PCA9685 on the I²C bus,
/// signed links to the other vehicles, starting on the ground, disarmed (arm and take off
/// with `command`). Stops at the configured duration or at Ctrl-C / SIGTERM.
#[derive(clap::Args)]
pub struct RunArgs {
    /// The vehicle's configuration (see `config/vehicle.example.toml`).
    #[arg(long)]
    pub config: PathBuf,
}

/// Send an operator command (arm, disarm, takeoff, land, kill) to a vehicle of a running
/// flight and print the failsafe's answer.
#[derive(clap::Args)]
pub struct OperatorArgs {
    /// arm, disarm, takeoff, land or kill.
    pub command: String,
    /// Vehicle index.
    #[arg(long, default_value_t = 0)]
    pub vehicle: usize,
    /// The running flight's plan (`<report dir>/plan.json`).
    #[arg(long, default_value = "results/run/plan.json")]
    pub plan: PathBuf,
    /// How long to wait for the answer [s].
    #[arg(long, default_value_t = 1.0)]
    pub wait: f64,
}

/// Run one task process of a flight (started by `run`, or by `flight sil`).
#[derive(clap::Args)]
pub struct TaskArgs {
    /// sensor, control, comm, logger or hardware.
    pub kind: String,
    /// The flight's plan (JSON, written by `run` or `flight sil`).
    #[arg(long)]
    pub plan: PathBuf,
    /// Vehicle index.
    #[arg(long)]
    pub vehicle: usize,
}

impl RunArgs {
    /// [`run`] with these arguments.
    pub fn run(&self) -> ExitCode {
        run(&self.config)
    }
}

impl OperatorArgs {
    /// [`operator`] with these arguments.
    pub fn run(&self) -> ExitCode {
        operator(&self.command, self.vehicle, &self.plan, self.wait)
    }
}

impl TaskArgs {
    /// [`task`] with these arguments.
    pub fn run(&self) -> ExitCode {
        task(&self.kind, &self.plan, self.vehicle)
    }
}

/// Flies this vehicle from its configuration (`config/vehicle.example.toml`): its task
/// processes, until the configured duration or SIGINT / SIGTERM.
pub fn run(config: &Path) -> ExitCode {
    tasks::install_stop_handler();
    match crate::launch::run(config) {
        Ok(outcome) => {
            for (kind, code) in &outcome.exits {
                println!(
                    "{}: {}",
                    kind.name(),
                    code.map_or("killed by a signal".to_owned(), |c| format!("exit {c}"))
                );
            }
            println!("reports in {}", outcome.report_dir.display());
            if outcome.success() {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            }
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// Runs task `kind` of `vehicle` from the flight's plan file (started by `flight sil` or by
/// [`run`]). Exit code 2 for an unknown kind.
pub fn task(kind: &str, plan: &Path, vehicle: usize) -> ExitCode {
    let kind: tasks::TaskKind = match kind.parse() {
        Ok(k) => k,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    tasks::install_stop_handler();
    let result = tasks::Plan::load(plan).and_then(|plan| tasks::run_task(kind, &plan, vehicle));
    match result {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: the {} task of vehicle {vehicle}: {e}", kind.name());
            ExitCode::FAILURE
        }
    }
}

/// Sends operator `command` (arm, disarm, takeoff, land, kill) to `vehicle` of the running
/// flight whose plan is `plan`, and prints the failsafe's answer, waiting up to `wait` \[s\].
/// Exit code 2 for an unknown command, 1 when refused or unanswered.
pub fn operator(command: &str, vehicle: usize, plan: &Path, wait: f64) -> ExitCode {
    let command = match tasks::operator::parse_command(command) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let wait = std::time::Duration::from_secs_f64(if wait.is_finite() {
        wait.clamp(0.0, 60.0)
    } else {
        1.0
    });
    let answer = tasks::Plan::load(plan)
        .and_then(|plan| tasks::operator::send_command(&plan, vehicle, command, wait));
    match answer {
        Ok(tasks::operator::Answer::Transition {
            previous,
            mode,
            trigger,
            reaction,
            t,
        }) => {
            println!(
                "vehicle {vehicle}: {command:?} accepted at {t:.2} s: {previous:?} -> {mode:?} ({trigger:?}, {reaction:?})"
            );
            ExitCode::SUCCESS
        }
        Ok(tasks::operator::Answer::Refused { mode, reason }) => {
            eprintln!("vehicle {vehicle}: {command:?} refused in mode {mode:?}: {reason}");
            ExitCode::FAILURE
        }
        Ok(tasks::operator::Answer::NoAnswer) => {
            eprintln!(
                "vehicle {vehicle}: {command:?} got no answer (no sensor task runs in this flight?)"
            );
            ExitCode::FAILURE
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
