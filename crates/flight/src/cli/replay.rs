//! `flight replay`: a vehicle's log through its control step again.

use super::{failed, parse_overrides, print_json, refused};
use clap::Args;
use flight::tasks::replay::{ReplayOptions, ReplayOutcome};
use std::path::PathBuf;
use std::process::ExitCode;

/// Replay a vehicle's flight log (`<report dir>/v<i>.mcap` of `flight sil` or `flight run`)
/// through its control step: reproduces the logged PWM commands, control targets and
/// predictions bit for bit on the same build, or reports the first sample that differs.
#[derive(Args)]
pub(crate) struct ReplayArgs {
    /// The vehicle's log.
    pub log: PathBuf,
    // Not `ScenarioArgs`' --set: it also takes PARAM names, and its value name differs.
    /// Replay with a changed parameter: a PARAM name (MASS, POS_Q0, MPC_MAX_TILT, …) or a
    /// scenario key, as `flight sim --set`. Repeatable. The replayed outputs go to a new
    /// log.
    #[arg(long = "set", value_name = "NAME=VALUE")]
    pub set: Vec<String>,
    /// Where the replayed outputs go (default with --set: <log>.replay.mcap).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the outcome as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `flight replay`.
pub(crate) fn replay(args: ReplayArgs) -> ExitCode {
    let ReplayArgs {
        log,
        set,
        out,
        json,
    } = args;
    let set = match parse_overrides(set) {
        Ok(s) => s,
        Err(e) => return refused(e),
    };
    let options = ReplayOptions { log, set, out };
    match flight::tasks::replay::replay(&options) {
        Ok(outcome) => {
            if json {
                print_json(&outcome);
            } else {
                print_replay(&outcome);
            }
            // A replay without changes that does not reproduce the log fails; with
            // changes a difference is the expected answer.
            if outcome.reproduced() || !options.set.is_empty() {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            }
        }
        Err(e) => failed(e),
    }
}

fn print_replay(outcome: &ReplayOutcome) {
    println!(
        "{} (vehicle {}): {} control steps replayed, {} outputs compared, {} identical, {} \
         not in the log",
        outcome.log.display(),
        outcome.vehicle,
        outcome.steps,
        outcome.compared,
        outcome.identical,
        outcome.not_logged
    );
    if let Some(why) = &outcome.stopped {
        println!("stopped early: {why}");
    }
    match &outcome.first_difference {
        None if outcome.reproduced() => println!("reproduced bit for bit"),
        None => {}
        Some(d) => println!(
            "{} of {} outputs differ; the first at step {} (t = {:.3} s), {} field {}: logged {}, \
             replayed {}",
            outcome.differences,
            outcome.compared,
            d.step,
            d.t,
            d.topic,
            d.field,
            d.logged,
            d.replayed
        ),
    }
    if let Some(out) = &outcome.out {
        println!("replayed outputs: {}", out.display());
    }
}
