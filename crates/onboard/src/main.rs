//! `onboard`: the vehicle's binary, without the simulator. Cross-built for the Raspberry Pi
//! (`cargo xtask cross`); `flight` offers the same commands on a development machine.

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

/// The quadcopter's on-board runtime.
#[derive(Parser)]
#[command(name = "onboard", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Fly this vehicle: the task processes with the MPU9250 and the PCA9685 on the I²C bus,
    /// signed links to the other vehicles, starting on the ground, disarmed (arm and take off
    /// with `onboard command`). Stops at the configured duration or at Ctrl-C / SIGTERM.
    Run {
        /// The vehicle's configuration (see `config/vehicle.example.toml`).
        #[arg(long)]
        config: PathBuf,
    },
    /// Send an operator command (arm, disarm, takeoff, land, kill) to a vehicle of a running
    /// flight and print the failsafe's answer.
    #[command(name = "command")]
    Operator {
        /// arm, disarm, takeoff, land or kill.
        command: String,
        /// Vehicle index.
        #[arg(long, default_value_t = 0)]
        vehicle: usize,
        /// The running flight's plan (`<report dir>/plan.json`).
        #[arg(long, default_value = "results/run/plan.json")]
        plan: PathBuf,
        /// How long to wait for the answer [s].
        #[arg(long, default_value_t = 1.0)]
        wait: f64,
    },
    /// Run one task process of a flight (started by `onboard run`).
    Task {
        /// sensor, control, comm, logger or hardware.
        kind: String,
        /// The flight's plan (JSON, written by `onboard run`).
        #[arg(long)]
        plan: PathBuf,
        /// Vehicle index.
        #[arg(long)]
        vehicle: usize,
    },
}

fn main() -> ExitCode {
    match Cli::parse().command {
        Command::Run { config } => onboard::cli::run(&config),
        Command::Operator {
            command,
            vehicle,
            plan,
            wait,
        } => onboard::cli::operator(&command, vehicle, &plan, wait),
        Command::Task {
            kind,
            plan,
            vehicle,
        } => onboard::cli::task(&kind, &plan, vehicle),
    }
}
