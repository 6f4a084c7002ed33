//! `flight soak`: the long flight with random faults, in process or on the task processes.

use super::refused;
use clap::Args;
use indicatif::ProgressBar;
use std::path::PathBuf;
use std::process::ExitCode;

/// The soak: `sil_formation` for minutes on the task processes in real time
/// (or, with --in-process, as long as asked in process) with random faults at a fixed
/// seed; checks no crash, PWM in [0, 100] %, no collision, no hard touchdown, every vehicle
/// landed or holding at the end, and (on the processes) memory flat and logs complete.
/// Writes `<report-dir>/soak.md` and `soak.json`; exits non-zero when a check fails.
#[derive(Args)]
pub(crate) struct SoakArgs {
    /// Flight time [min].
    #[arg(long, default_value_t = 10.0)]
    pub minutes: f64,
    /// Seed of the fault schedule.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Fly in process (deterministic, faster than real time) instead of on the processes.
    #[arg(long)]
    pub in_process: bool,
    // Not `ScenarioArgs`: the soak takes no --set or --profile, and its scenario is an option.
    /// Scenario name or path (default sil_formation).
    #[arg(long, default_value = "sil_formation")]
    pub scenario: String,
    /// Where the plan, reports, logs and the soak report go (default results/soak/<mode>).
    #[arg(long)]
    pub report_dir: Option<PathBuf>,
}

/// `flight soak`.
pub(crate) fn soak(args: SoakArgs) -> ExitCode {
    let SoakArgs {
        minutes,
        seed,
        in_process,
        scenario,
        report_dir,
    } = args;
    if !(minutes.is_finite() && minutes > 0.0 && minutes <= 24.0 * 60.0) {
        return refused(format_args!(
            "--minutes must be in (0, 1440] (is {minutes})"
        ));
    }
    let duration = minutes * 60.0;
    let dir = report_dir.unwrap_or_else(|| {
        PathBuf::from("results/soak").join(if in_process { "in_process" } else { "sil" })
    });
    let path = flight::simulate::scenario_path(&scenario);
    let report = if in_process {
        let base = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) => return refused(format_args!("{}: {e}", path.display())),
        };
        let profile = match ::sim::Scenario::from_toml_str(&base) {
            Ok(s) => s.controller_profile,
            Err(e) => return refused(e),
        };
        let config = match flight::config::load_profile(&profile) {
            Ok((c, _)) => c,
            Err(e) => return refused(e),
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
        Err(e) => return refused(e),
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
        return refused(format_args!("{}: {e}", dir.display()));
    }
    print!("{md}");
    println!("report: {}", dir.join("soak.md").display());
    if report.problems.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}
