//! `flight run`, `flight command` and `flight task`: the on-board runtime's commands, as the
//! `onboard` binary has them, for a development machine.

use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

/// Fly this vehicle: the task processes with the MPU9250 and the PCA9685 on the I²C bus,
/// signed links to the other vehicles, starting on the ground, disarmed (arm and take off
/// with `flight command`). Stops at the configured duration or at Ctrl-C / SIGTERM.
#[derive(Args)]
pub(crate) struct RunArgs {
    /// The vehicle's configuration (see `config/vehicle.example.toml`).
    #[arg(long)]
    pub config: PathBuf,
}

/// Send an operator command (arm, disarm, takeoff, land, kill) to a vehicle of a running
/// flight and print the failsafe's answer.
#[derive(Args)]
pub(crate) struct OperatorArgs {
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

/// Run one task process of a flight (started by `flight sil`, or on the vehicle).
#[derive(Args)]
pub(crate) struct TaskArgs {
    /// sensor, control, comm, logger or hardware.
    pub kind: String,
    /// The flight's plan (JSON, written by `flight sil`).
    #[arg(long)]
    pub plan: PathBuf,
    /// Vehicle index.
    #[arg(long)]
    pub vehicle: usize,
}

/// `flight run`.
pub(crate) fn run(args: RunArgs) -> ExitCode {
    ::onboard::cli::run(&args.config)
}

/// `flight command`.
pub(crate) fn operator(args: OperatorArgs) -> ExitCode {
    ::onboard::cli::operator(&args.command, args.vehicle, &args.plan, args.wait)
}

/// `flight task`.
pub(crate) fn task(args: TaskArgs) -> ExitCode {
    ::onboard::cli::task(&args.kind, &args.plan, args.vehicle)
}
