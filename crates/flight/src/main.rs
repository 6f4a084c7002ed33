//! `flight`: the command line of the flight stack.
//!
//! `main` parses and dispatches; each subcommand's arguments and handling live in a module of
//! [`cli`].

mod cli;

use clap::{Parser, Subcommand};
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

/// The subcommands, in the order `flight --help` lists them; each one's help is its
/// arguments' doc comment.
#[derive(Subcommand)]
enum Command {
    Sim(cli::sim::SimArgs),
    /// List the scenarios.
    Scenarios,
    Soak(cli::soak::SoakArgs),
    Faults(cli::faults::FaultsArgs),
    Sil(cli::sil::SilArgs),
    Run(onboard::cli::RunArgs),
    #[command(name = "command")]
    Operator(onboard::cli::OperatorArgs),
    Ground(cli::ground::GroundArgs),
    Replay(cli::replay::ReplayArgs),
    Log(cli::log::LogArgs),
    Task(onboard::cli::TaskArgs),
}

fn main() -> ExitCode {
    let command = Cli::parse()
        .command
        .unwrap_or_else(|| Command::Sim(cli::sim::SimArgs::flagship()));
    match command {
        Command::Sim(args) => cli::sim::sim(args),
        Command::Scenarios => cli::sim::scenarios(),
        Command::Soak(args) => cli::soak::soak(args),
        Command::Faults(args) => cli::faults::faults(args),
        Command::Sil(args) => cli::sil::sil(args),
        Command::Run(args) => args.run(),
        Command::Operator(args) => args.run(),
        Command::Ground(args) => cli::ground::ground(args),
        Command::Replay(args) => cli::replay::replay(args),
        Command::Log(args) => cli::log::log(args),
        Command::Task(args) => args.run(),
    }
}
