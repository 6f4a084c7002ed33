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
        /// Hand the autopilots the simulator's state and tether forces (`--set
        /// payload.oracle=true`): the truth-fed comparison of a payload scenario on estimates.
        #[arg(long)]
        oracle: bool,
    },
    /// List the scenarios.
    Scenarios,
    /// The soak (issue 11): `sil_formation` for minutes on the task processes in real time
    /// (or, with --in-process, as long as asked in process) with random faults at a fixed
    /// seed; checks no crash, PWM in [0, 100] %, no collision, no hard touchdown, every vehicle
    /// landed or holding at the end, and (on the processes) memory flat and logs complete.
    /// Writes `<report-dir>/soak.md` and `soak.json`; exits non-zero when a check fails.
    Soak {
        /// Flight time [min].
        #[arg(long, default_value_t = 10.0)]
        minutes: f64,
        /// Seed of the fault schedule.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Fly in process (deterministic, faster than real time) instead of on the processes.
        #[arg(long)]
        in_process: bool,
        /// Scenario name or path (default sil_formation).
        #[arg(long, default_value = "sil_formation")]
        scenario: String,
        /// Where the plan, reports, logs and the soak report go (default results/soak/<mode>).
        #[arg(long)]
        report_dir: Option<PathBuf>,
    },
    /// Fault trials (issue 11): fly a scenario in process once without faults, then once per
    /// standard fault (IMU NaN burst and dropouts, accelerometer saturation, UWB outliers, 3 s
    /// fix loss, delay spike to 30 steps, packet loss, reordering, a peer vanishing, a motor at
    /// 70 %, a deadline-miss streak) on one vehicle, and judge each: recovered, or the
    /// failsafe's reaction; PWM in [0, 100] %, no collision, no hard touchdown. Exits non-zero
    /// when a trial is not as expected.
    Faults {
        /// Scenario name in scenarios/ or path (it should simulate the sensors).
        #[arg(default_value = "sil_formation")]
        scenario: String,
        /// Override a scenario key, as for `sim` (default duration: 30 s).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// Controller profile name or path (default: the scenario's).
        #[arg(long)]
        profile: Option<String>,
        /// The vehicle the faults hit.
        #[arg(long, default_value_t = 1)]
        vehicle: usize,
        /// When the faults start [s].
        #[arg(long, default_value_t = 10.0)]
        at: f64,
        /// Print the outcomes as JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Software in the loop: fly a scenario in real time with the vehicles' task processes
    /// (sensor, control, comm per vehicle) over iceoryx2, the simulator standing in for the
    /// IMU, motors and positioning system.
    Sil {
        /// Scenario name in scenarios/ or path to a .toml file (it must simulate the sensors).
        #[arg(long, default_value = "sil_formation")]
        scenario: String,
        /// Override a scenario key, as for `sim`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// Controller profile name or path.
        #[arg(long)]
        profile: Option<String>,
        /// Flight length [s] (default: the scenario's duration).
        #[arg(long)]
        duration: Option<f64>,
        /// Inject a fault: kill-control:V@T, restart-control:V@T, fix-loss:V@T+D, silence:V@T
        /// (vehicle index V, flight time T and length D in seconds). Repeatable.
        #[arg(long = "fault", value_name = "FAULT")]
        faults: Vec<String>,
        /// Where the plan, the task reports and outcome.json go (default results/sil/<scenario>).
        #[arg(long)]
        report_dir: Option<PathBuf>,
        /// Seconds between starting the processes and flight time zero.
        #[arg(long, default_value_t = 1.5)]
        startup: f64,
        /// Do not ask for real-time priorities.
        #[arg(long)]
        no_realtime: bool,
        /// Run the tasks as threads of this process (no process faults).
        #[arg(long)]
        threads: bool,
        /// Print the outcome as JSON.
        #[arg(long)]
        json: bool,
        /// Start the vehicles on the ground, disarmed: arm and take off with `flight command`.
        #[arg(long)]
        ground_start: bool,
        /// Each vehicle's log goes on in a new file (v0.2.mcap, …) after this long [s]; `flight
        /// log` and pyquad.log read the chain from its first file.
        #[arg(long, value_name = "SECONDS", default_value_t = flight::tasks::DEFAULT_LOG_SEGMENT_S)]
        log_segment: f64,
        /// A ground station to stream MAVLink telemetry to, host:port (QGroundControl:
        /// 127.0.0.1:14550). Repeatable. Each vehicle's ground port is printed at start and
        /// written to the plan.
        #[arg(long = "ground", value_name = "HOST:PORT")]
        ground_stations: Vec<String>,
        /// The ground link's signing key, 64 hex digits (visible to local users in the process
        /// list: prefer --ground-key-file).
        #[arg(long, conflicts_with_all = ["ground_passphrase", "ground_key_file"])]
        ground_key: Option<String>,
        /// A file holding the ground link's key (64 hex digits).
        #[arg(long, conflicts_with = "ground_passphrase")]
        ground_key_file: Option<PathBuf>,
        /// The ground link's signing key as SHA-256 of a passphrase (MAVProxy's and
        /// QGroundControl's convention).
        #[arg(long)]
        ground_passphrase: Option<String>,
        /// Accept unsigned frames on the ground link (a lab bench only).
        #[arg(long)]
        ground_unsigned: bool,
    },
    /// Fly this vehicle: the task processes with the MPU9250 and the PCA9685 on the I²C bus,
    /// signed links to the other vehicles, starting on the ground, disarmed (arm and take off
    /// with `flight command`). Stops at the configured duration or at Ctrl-C / SIGTERM.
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
    /// The operator keyboard as a ground station of the signed MAVLink link: a arm, d disarm,
    /// t take off, l land, k kill, arrows and +/- step the target, 1-9 pick a vehicle, 0 all,
    /// q quit. Listens where the vehicles send telemetry (`flight sil --ground`).
    Ground {
        /// Where to listen (the vehicles' `--ground` address).
        #[arg(long, default_value = "127.0.0.1:14550")]
        listen: String,
        /// The ground key, 64 hex digits (visible in the process list: prefer --key-file).
        #[arg(long, conflicts_with_all = ["passphrase", "key_file"])]
        key: Option<String>,
        /// A file holding the ground key (64 hex digits).
        #[arg(long, conflicts_with = "passphrase")]
        key_file: Option<PathBuf>,
        /// The ground key as SHA-256 of a passphrase.
        #[arg(long)]
        passphrase: Option<String>,
        /// A vehicle's ground port to send to before hearing it (repeatable).
        #[arg(long = "vehicle", value_name = "HOST:PORT")]
        vehicles: Vec<String>,
        /// One target step [m].
        #[arg(long, default_value_t = 0.5)]
        step: f64,
    },
    /// Replay a vehicle's flight log (`<report dir>/v<i>.mcap` of `flight sil` or `flight run`)
    /// through its control step: reproduces the logged PWM commands, control targets and
    /// predictions bit for bit on the same build, or reports the first sample that differs.
    Replay {
        /// The vehicle's log.
        log: PathBuf,
        /// Replay with a changed parameter: a PARAM name (MASS, POS_Q0, MPC_MAX_TILT, …) or a
        /// scenario key, as `flight sim --set`. Repeatable. The replayed outputs go to a new
        /// log.
        #[arg(long = "set", value_name = "NAME=VALUE")]
        set: Vec<String>,
        /// Where the replayed outputs go (default with --set: <log>.replay.mcap).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print the outcome as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Inspect and export MCAP logs.
    Log {
        #[command(subcommand)]
        command: LogCommand,
    },
    /// Run one task process of a flight (started by `flight sil`, or on the vehicle).
    Task {
        /// sensor, control, comm, logger or hardware.
        kind: String,
        /// The flight's plan (JSON, written by `flight sil`).
        #[arg(long)]
        plan: PathBuf,
        /// Vehicle index.
        #[arg(long)]
        vehicle: usize,
    },
}

#[derive(Subcommand)]
enum LogCommand {
    /// Topics, message counts, rates, sequence gaps, dropouts, duration; also of a log cut
    /// short by a crash (read up to its last complete chunk).
    Info {
        /// The log.
        log: PathBuf,
        /// Print the summary as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Export topics as CSV, one file per topic (`<out>/<topic>.csv`, `/` in a topic as `.`):
    /// one row per message, nested fields as `a.b` columns, arrays as `a[i]`.
    Export {
        /// The log.
        log: PathBuf,
        /// A topic to export (repeatable; default: all).
        #[arg(long = "topic")]
        topics: Vec<String>,
        /// The folder for the CSV files.
        #[arg(long, default_value = ".")]
        out: PathBuf,
    },
}

fn parse_overrides(items: Vec<String>) -> Result<Vec<(String, String)>, String> {
    items
        .into_iter()
        .map(|item| {
            item.split_once('=')
                .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
                .ok_or_else(|| format!("--set takes KEY=VALUE, got `{item}`"))
        })
        .collect()
}

/// `flight soak` (see [`Command::Soak`]).
fn soak(
    minutes: f64,
    seed: u64,
    in_process: bool,
    scenario: &str,
    report_dir: Option<PathBuf>,
) -> ExitCode {
    let fail = |e: String| {
        eprintln!("error: {e}");
        ExitCode::from(2)
    };
    if !(minutes.is_finite() && minutes > 0.0 && minutes <= 24.0 * 60.0) {
        return fail(format!("--minutes must be in (0, 1440] (is {minutes})"));
    }
    let duration = minutes * 60.0;
    let dir = report_dir.unwrap_or_else(|| {
        PathBuf::from("results/soak").join(if in_process { "in_process" } else { "sil" })
    });
    let path = flight::simulate::scenario_path(scenario);
    let report = if in_process {
        let base = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) => return fail(format!("{}: {e}", path.display())),
        };
        let profile = match sim::Scenario::from_toml_str(&base) {
            Ok(s) => s.controller_profile,
            Err(e) => return fail(e.to_string()),
        };
        let config = match flight::config::load_profile(&profile) {
            Ok((c, _)) => c,
            Err(e) => return fail(e.to_string()),
        };
        let bar = ProgressBar::new(1000);
        let r = flight::soak::in_process(&base, duration, seed, config, &mut |f| {
            bar.set_position((f * 1000.0) as u64)
        });
        bar.finish_and_clear();
        r.map_err(|e| e.to_string())
    } else {
        flight::tasks::install_stop_handler();
        eprintln!(
            "SIL soak: {minutes} min in real time, reports in {}",
            dir.display()
        );
        flight::soak::sil(&path, duration, seed, &dir).map_err(|e| e.to_string())
    };
    let report = match report {
        Ok(r) => r,
        Err(e) => return fail(e),
    };
    let md = report.markdown();
    let written = std::fs::create_dir_all(&dir)
        .and_then(|()| std::fs::write(dir.join("soak.md"), &md))
        .and_then(|()| {
            std::fs::write(
                dir.join("soak.json"),
                serde_json::to_string_pretty(&report).unwrap_or_default(),
            )
        });
    if let Err(e) = written {
        return fail(format!("{}: {e}", dir.display()));
    }
    print!("{md}");
    println!("report: {}", dir.join("soak.md").display());
    if report.problems.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}

/// `flight faults` (see [`Command::Faults`]).
fn fault_trials(
    scenario: &str,
    overrides: Vec<String>,
    profile: Option<String>,
    vehicle: usize,
    at: f64,
    json: bool,
) -> ExitCode {
    use flight::fault_trials::{markdown, run_trials, standard_trials};
    let fail = |e: String| {
        eprintln!("error: {e}");
        ExitCode::from(2)
    };
    let mut pairs = vec![("duration".to_string(), "30".to_string())];
    match parse_overrides(overrides) {
        Ok(o) => pairs.extend(o),
        Err(e) => return fail(e),
    }
    let path = flight::simulate::scenario_path(scenario);
    let base = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) => return fail(format!("{}: {e}", path.display())),
    };
    let scenario_profile = match flight::simulate::load_scenario(scenario, &pairs) {
        Ok((s, _)) => s.controller_profile,
        Err(e) => return fail(e.to_string()),
    };
    if !(at.is_finite() && at >= 0.0) {
        return fail(format!("--at must be a time ≥ 0 s (is {at})"));
    }
    let config = match flight::config::load_profile(profile.as_deref().unwrap_or(&scenario_profile))
    {
        Ok((c, _)) => c,
        Err(e) => return fail(e.to_string()),
    };
    let trials = standard_trials(vehicle, at);
    let bar = ProgressBar::new(trials.len() as u64 + 1);
    let outcomes = match run_trials(&base, &pairs, config, &trials, &mut |done, _| {
        bar.set_position(done as u64)
    }) {
        Ok(o) => o,
        Err(e) => return fail(e.to_string()),
    };
    bar.finish_and_clear();
    if json {
        match serde_json::to_string_pretty(&outcomes) {
            Ok(text) => println!("{text}"),
            Err(e) => return fail(e.to_string()),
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
        oracle: false,
    });
    match command {
        Command::Soak {
            minutes,
            seed,
            in_process,
            scenario,
            report_dir,
        } => soak(minutes, seed, in_process, &scenario, report_dir),
        Command::Faults {
            scenario,
            overrides,
            profile,
            vehicle,
            at,
            json,
        } => fault_trials(&scenario, overrides, profile, vehicle, at, json),
        Command::Task {
            kind,
            plan,
            vehicle,
        } => onboard::cli::task(&kind, &plan, vehicle),
        Command::Sil {
            scenario,
            overrides,
            profile,
            duration,
            faults,
            report_dir,
            startup,
            no_realtime,
            threads,
            json,
            ground_start,
            log_segment,
            ground_stations,
            ground_key,
            ground_key_file,
            ground_passphrase,
            ground_unsigned,
        } => {
            let mut options = flight::tasks::sil::SilOptions::new(&scenario);
            options.ground_start = ground_start;
            options.log_segment_s = log_segment;
            let key = match ground_key_of(ground_key, ground_key_file, ground_passphrase) {
                Ok(k) => k,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            if key.is_some() || ground_unsigned || !ground_stations.is_empty() {
                if key.is_none() && !ground_unsigned {
                    eprintln!(
                        "error: the ground link needs --ground-key-file, --ground-key or --ground-passphrase (or --ground-unsigned on a lab bench)"
                    );
                    return ExitCode::from(2);
                }
                options.ground = Some(flight::tasks::sil::GroundOptions {
                    stations: ground_stations,
                    key,
                    allow_unsigned: ground_unsigned,
                });
            }
            match parse_overrides(overrides) {
                Ok(o) => options.overrides = o,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            }
            if let Some(d) = duration {
                options.overrides.push(("duration".into(), d.to_string()));
            }
            for f in faults {
                match f.parse() {
                    Ok(f) => options.faults.push(f),
                    Err(e) => {
                        eprintln!("error: {e}");
                        return ExitCode::from(2);
                    }
                }
            }
            if let Some(dir) = report_dir {
                options.report_dir = dir;
            }
            options.profile = profile;
            options.startup = startup;
            options.realtime = !no_realtime;
            options.threads = threads;
            flight::tasks::install_stop_handler();
            match flight::tasks::sil::run(&options) {
                Ok(outcome) => {
                    if json {
                        println!(
                            "{}",
                            serde_json::to_string_pretty(&outcome).unwrap_or_default()
                        );
                    } else {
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
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Run { config } => onboard::cli::run(&config),
        Command::Operator {
            command,
            vehicle,
            plan,
            wait,
        } => onboard::cli::operator(&command, vehicle, &plan, wait),
        Command::Ground {
            listen,
            key,
            key_file,
            passphrase,
            vehicles,
            step,
        } => {
            let key = match ground_key_of(key, key_file, passphrase) {
                Ok(Some(k)) => k,
                Ok(None) => {
                    eprintln!("error: the ground link needs --key-file, --key or --passphrase");
                    return ExitCode::from(2);
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            let parse = flight::tasks::resolve;
            let addresses: Result<Vec<_>, _> = vehicles.iter().map(|v| parse(v)).collect();
            let (listen, vehicles) = match (parse(&listen), addresses) {
                (Ok(l), Ok(v)) => (l, v),
                (Err(e), _) | (_, Err(e)) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            if !(step.is_finite() && step > 0.0 && step <= 10.0) {
                eprintln!("error: --step must be in (0, 10] m");
                return ExitCode::from(2);
            }
            let options = flight::keyboard::StationOptions {
                listen,
                vehicles,
                key,
                step,
                system_id: 255,
            };
            match flight::keyboard::run(&options) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: the ground station: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Replay {
            log,
            set,
            out,
            json,
        } => {
            let set = match parse_overrides(set) {
                Ok(s) => s,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            let options = flight::tasks::replay::ReplayOptions { log, set, out };
            match flight::tasks::replay::replay(&options) {
                Ok(outcome) => {
                    if json {
                        println!(
                            "{}",
                            serde_json::to_string_pretty(&outcome).unwrap_or_default()
                        );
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
                Err(e) => {
                    eprintln!("error: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Log { command } => log_command(command),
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
            oracle,
        } => {
            let mut overrides = overrides;
            if oracle {
                match flight::simulate::load_scenario(&scenario, &[]) {
                    Ok((s, _)) if s.payload.is_none() => {
                        eprintln!(
                            "error: --oracle: scenario `{}` has no [payload] (the oracle mode \
                             hands a payload scenario's autopilots the truth)",
                            s.name
                        );
                        return ExitCode::from(2);
                    }
                    // An unreadable scenario is reported by the run below.
                    _ => overrides.push("payload.oracle=true".to_string()),
                }
            }
            let parsed = match parse_overrides(overrides) {
                Ok(o) => o,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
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

/// The ground key from `--…key` (hex), `--…key-file` or `--…passphrase` (clap lets one through);
/// `None` when none is given.
fn ground_key_of(
    hex: Option<String>,
    file: Option<PathBuf>,
    passphrase: Option<String>,
) -> Result<Option<link::SigningKey>, String> {
    let hex = match (hex, file) {
        (Some(hex), _) => Some(hex),
        (None, Some(path)) => Some(
            std::fs::read_to_string(&path)
                .map_err(|e| format!("the ground key file {}: {e}", path.display()))?,
        ),
        (None, None) => None,
    };
    let key = match (hex, passphrase) {
        (Some(hex), _) => Some(link::SigningKey::from_hex(&hex)),
        (None, Some(text)) => Some(link::SigningKey::from_passphrase(&text)),
        (None, None) => None,
    };
    key.transpose().map_err(|e| format!("the ground key: {e}"))
}

fn print_replay(outcome: &flight::tasks::replay::ReplayOutcome) {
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

fn log_command(command: LogCommand) -> ExitCode {
    match command {
        LogCommand::Info { log, json } => match flight::log_reader::read(&log) {
            Ok(file) => {
                let summary = file.summary();
                if json {
                    println!(
                        "{}",
                        serde_json::to_string_pretty(&summary).unwrap_or_default()
                    );
                } else {
                    print!("{summary}");
                }
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::FAILURE
            }
        },
        LogCommand::Export { log, topics, out } => {
            let file = match flight::log_reader::read(&log) {
                Ok(f) => f,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::FAILURE;
                }
            };
            let topics: Vec<String> = if topics.is_empty() {
                file.topics().iter().map(|t| (*t).to_owned()).collect()
            } else {
                topics
            };
            if let Err(e) = std::fs::create_dir_all(&out) {
                eprintln!("error: {}: {e}", out.display());
                return ExitCode::FAILURE;
            }
            for topic in &topics {
                let Some(table) = file.table(topic) else {
                    eprintln!(
                        "error: no topic `{topic}` in {} (it has: {})",
                        log.display(),
                        file.topics().join(", ")
                    );
                    return ExitCode::FAILURE;
                };
                let name = topic.trim_start_matches('/').replace('/', ".");
                let path = out.join(format!("{name}.csv"));
                let written = std::fs::File::create(&path).and_then(|f| {
                    let mut w = std::io::BufWriter::new(f);
                    table.write_csv(&mut w)?;
                    std::io::Write::flush(&mut w)
                });
                if let Err(e) = written {
                    eprintln!("error: {}: {e}", path.display());
                    return ExitCode::FAILURE;
                }
                println!("{}: {} rows", path.display(), table.rows);
            }
            ExitCode::SUCCESS
        }
    }
}
