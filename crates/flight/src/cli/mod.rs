//! The subcommands of `flight`, one module each (or per group), and what several share: the
//! scenario and its changes, the `--set` parser, the JSON printer and the error exits.

pub(crate) mod faults;
pub(crate) mod ground;
pub(crate) mod log;
pub(crate) mod replay;
pub(crate) mod sil;
pub(crate) mod sim;
pub(crate) mod soak;

use clap::Args;
use flight::FLAGSHIP_SCENARIO;
use std::fmt::Display;
use std::process::ExitCode;

/// The scenario `sim`, `faults` and `sil` fly and the changes to it, declared once. The help
/// texts and the default are `sim`'s; `faults` and `sil` word theirs with `mut_arg` (and `sil`
/// takes the scenario as `--scenario`), so that their `--help` reads as before.
#[derive(Args)]
pub(crate) struct ScenarioArgs {
    /// Scenario name in scenarios/ or path to a .toml file.
    #[arg(default_value = FLAGSHIP_SCENARIO)]
    pub scenario: String,
    /// Override a scenario key, e.g. --set duration=3 --set vehicles[0].initial_yaw=1.0
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Controller profile name (config/controller_<name>.toml) or path.
    #[arg(long)]
    pub profile: Option<String>,
}

/// `--set KEY=VALUE` items as (key, value) pairs, trimmed.
pub(crate) fn parse_overrides(items: Vec<String>) -> Result<Vec<(String, String)>, String> {
    items
        .into_iter()
        .map(|item| {
            item.split_once('=')
                .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
                .ok_or_else(|| format!("--set takes KEY=VALUE, got `{item}`"))
        })
        .collect()
}

/// Prints `value` as pretty JSON on stdout (the `--json` of `sim`, `sil`, `replay`, `log info`).
pub(crate) fn print_json(value: &impl serde::Serialize) {
    println!(
        "{}",
        serde_json::to_string_pretty(value).unwrap_or_default()
    );
}

/// Prints `error: …` and exits 2: the input was refused (a flag's value, the scenario, the key);
/// `soak` and `faults` exit 2 on any error, keeping 1 for a check that failed.
pub(crate) fn refused(e: impl Display) -> ExitCode {
    eprintln!("error: {e}");
    ExitCode::from(2)
}

/// Prints `error: …` and exits 1: the command ran and failed.
pub(crate) fn failed(e: impl Display) -> ExitCode {
    eprintln!("error: {e}");
    ExitCode::FAILURE
}
