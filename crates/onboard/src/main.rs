//! `onboard`: the vehicle's binary, without the simulator. Cross-built for the Raspberry Pi
//! (`cargo xtask cross`); `flight` offers the same commands on a development machine.

use clap::{Parser, Subcommand};
use onboard::cli::{OperatorArgs, RunArgs, TaskArgs};
use std::process::ExitCode;

/// The quadcopter's on-board runtime.
#[derive(Parser)]
#[command(name = "onboard", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// The subcommands; each one's help is its arguments' doc comment ([`onboard::cli`]).
#[derive(Subcommand)]
enum Command {
    Run(RunArgs),
    #[command(name = "command")]
    Operator(OperatorArgs),
    Task(TaskArgs),
}

fn main() -> ExitCode {
    match Cli::parse().command {
        Command::Run(args) => args.run(),
        Command::Operator(args) => args.run(),
        Command::Task(args) => args.run(),
    }
}
