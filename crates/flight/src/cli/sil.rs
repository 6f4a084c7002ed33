//! `flight sil`: a scenario flown in real time by the vehicles' task processes.

use super::{ScenarioArgs, failed, ground, parse_overrides, print_json, refused};
use clap::Args;
use flight::tasks::sil::{GroundOptions, SilOptions, SilOutcome};
use std::path::PathBuf;
use std::process::ExitCode;

/// Software in the loop: fly a scenario in real time with the vehicles' task processes
/// (sensor, control, comm per vehicle) over iceoryx2, the simulator standing in for the
/// IMU, motors and positioning system.
#[derive(Args)]
// The scenario, positional in `ScenarioArgs`, is an option here: made one after clap has
// numbered the options, it gets the first place by hand and the others count from 1.
#[command(
    next_display_order = 1,
    mut_arg("scenario", |a| a
        .long("scenario")
        .display_order(0)
        .default_value("sil_formation")
        .help("Scenario name in scenarios/ or path to a .toml file (it must simulate the sensors)")),
    mut_arg("overrides", |a| a.help("Override a scenario key, as for `sim`")),
    mut_arg("profile", |a| a.help("Controller profile name or path")),
)]
pub(crate) struct SilArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Flight length [s] (default: the scenario's duration).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Inject a fault: kill-control:V@T, restart-control:V@T, fix-loss:V@T+D, silence:V@T
    /// (vehicle index V, flight time T and length D in seconds). Repeatable.
    #[arg(long = "fault", value_name = "FAULT")]
    pub faults: Vec<String>,
    /// Where the plan, the task reports and outcome.json go (default results/sil/<scenario>).
    #[arg(long)]
    pub report_dir: Option<PathBuf>,
    /// Seconds between starting the processes and flight time zero.
    #[arg(long, default_value_t = 1.5)]
    pub startup: f64,
    /// Do not ask for real-time priorities.
    #[arg(long)]
    pub no_realtime: bool,
    /// Run the tasks as threads of this process (no process faults).
    #[arg(long)]
    pub threads: bool,
    /// Print the outcome as JSON.
    #[arg(long)]
    pub json: bool,
    /// Start the vehicles on the ground, disarmed: arm and take off with `flight command`.
    #[arg(long)]
    pub ground_start: bool,
    /// Each vehicle's log goes on in a new file (v0.2.mcap, …) after this long [s]; `flight
    /// log` and pyquad.log read the chain from its first file.
    #[arg(long, value_name = "SECONDS", default_value_t = flight::tasks::DEFAULT_LOG_SEGMENT_S)]
    pub log_segment: f64,
    /// A ground station to stream MAVLink telemetry to, host:port (QGroundControl:
    /// 127.0.0.1:14550). Repeatable. Each vehicle's ground port is printed at start and
    /// written to the plan.
    #[arg(long = "ground", value_name = "HOST:PORT")]
    pub ground_stations: Vec<String>,
    /// The ground link's signing key, 64 hex digits (visible to local users in the process
    /// list: prefer --ground-key-file).
    #[arg(long, conflicts_with_all = ["ground_passphrase", "ground_key_file"])]
    pub ground_key: Option<String>,
    /// A file holding the ground link's key (64 hex digits).
    #[arg(long, conflicts_with = "ground_passphrase")]
    pub ground_key_file: Option<PathBuf>,
    /// The ground link's signing key as SHA-256 of a passphrase (MAVProxy's and
    /// QGroundControl's convention).
    #[arg(long)]
    pub ground_passphrase: Option<String>,
    /// Accept unsigned frames on the ground link (a lab bench only).
    #[arg(long)]
    pub ground_unsigned: bool,
}

/// `flight sil`.
pub(crate) fn sil(args: SilArgs) -> ExitCode {
    let json = args.json;
    let options = match options(args) {
        Ok(o) => o,
        Err(e) => return refused(e),
    };
    flight::tasks::install_stop_handler();
    match flight::tasks::sil::run(&options) {
        Ok(outcome) => {
            if json {
                print_json(&outcome);
            } else {
                print_outcome(&outcome, &options);
            }
            ExitCode::SUCCESS
        }
        Err(e) => failed(e),
    }
}

/// The run's options from the command line; `Err` is a refused flag (exit code 2).
fn options(args: SilArgs) -> Result<SilOptions, String> {
    let SilArgs {
        scenario:
            ScenarioArgs {
                scenario,
                overrides,
                profile,
            },
        duration,
        faults,
        report_dir,
        startup,
        no_realtime,
        threads,
        json: _,
        ground_start,
        log_segment,
        ground_stations,
        ground_key,
        ground_key_file,
        ground_passphrase,
        ground_unsigned,
    } = args;
    let mut options = SilOptions::new(&scenario);
    options.ground_start = ground_start;
    options.log_segment_s = log_segment;
    let key = ground::key_of(ground_key, ground_key_file, ground_passphrase)?;
    if key.is_some() || ground_unsigned || !ground_stations.is_empty() {
        if key.is_none() && !ground_unsigned {
            return Err(
                "the ground link needs --ground-key-file, --ground-key or --ground-passphrase (or --ground-unsigned on a lab bench)"
                    .to_string(),
            );
        }
        options.ground = Some(GroundOptions {
            stations: ground_stations,
            key,
            allow_unsigned: ground_unsigned,
        });
    }
    options.overrides = parse_overrides(overrides)?;
    if let Some(d) = duration {
        options.overrides.push(("duration".into(), d.to_string()));
    }
    for f in faults {
        options.faults.push(
            f.parse::<flight::tasks::Fault>()
                .map_err(|e| e.to_string())?,
        );
    }
    if let Some(dir) = report_dir {
        options.report_dir = dir;
    }
    options.profile = profile;
    options.startup = startup;
    options.realtime = !no_realtime;
    options.threads = threads;
    Ok(options)
}

/// The outcome as tables: metrics, vehicles, the failsafe's transitions, the world's counts.
fn print_outcome(outcome: &SilOutcome, options: &SilOptions) {
    println!(
        "{}: SIL, {} vehicles",
        outcome.scenario,
        outcome.positions.len()
    );
    println!("{}", outcome.metrics.table());
    println!("{}", outcome.table());
    for tr in &outcome.transitions {
        println!(
            "failsafe: vehicle {} at {:.2} s: mode {} trigger {} reaction {} (detail {}) at [{:.2}, {:.2}, {:.2}]",
            tr.vehicle,
            tr.t,
            tr.mode,
            tr.trigger,
            tr.reaction,
            tr.detail,
            tr.anchor[0],
            tr.anchor[1],
            tr.anchor[2]
        );
    }
    println!(
        "world: {} measurements sent, {} plant steps late; reports in {}",
        outcome.measurements_sent,
        outcome.world_late_steps,
        options.report_dir.display()
    );
}
