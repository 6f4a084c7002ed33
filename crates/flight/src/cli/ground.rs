//! `flight ground`: the operator keyboard as a ground station; and the ground key's flags,
//! which `flight sil` takes too.

use super::{failed, refused};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

/// The operator keyboard as a ground station of the signed MAVLink link: a arm, d disarm,
/// t take off, l land, k kill, arrows and +/- step the target, 1-9 pick a vehicle, 0 all,
/// q quit. Listens where the vehicles send telemetry (`flight sil --ground`).
#[derive(Args)]
pub(crate) struct GroundArgs {
    /// Where to listen (the vehicles' `--ground` address).
    #[arg(long, default_value = "127.0.0.1:14550")]
    pub listen: String,
    /// The ground key, 64 hex digits (visible in the process list: prefer --key-file).
    #[arg(long, conflicts_with_all = ["passphrase", "key_file"])]
    pub key: Option<String>,
    /// A file holding the ground key (64 hex digits).
    #[arg(long, conflicts_with = "passphrase")]
    pub key_file: Option<PathBuf>,
    /// The ground key as SHA-256 of a passphrase.
    #[arg(long)]
    pub passphrase: Option<String>,
    /// A vehicle's ground port to send to before hearing it (repeatable).
    #[arg(long = "vehicle", value_name = "HOST:PORT")]
    pub vehicles: Vec<String>,
    /// One target step [m].
    #[arg(long, default_value_t = 0.5)]
    pub step: f64,
}

/// `flight ground`.
pub(crate) fn ground(args: GroundArgs) -> ExitCode {
    let GroundArgs {
        listen,
        key,
        key_file,
        passphrase,
        vehicles,
        step,
    } = args;
    let key = match key_of(key, key_file, passphrase) {
        Ok(Some(k)) => k,
        Ok(None) => return refused("the ground link needs --key-file, --key or --passphrase"),
        Err(e) => return refused(e),
    };
    let parse = flight::tasks::resolve;
    let addresses: Result<Vec<_>, _> = vehicles.iter().map(|v| parse(v)).collect();
    let (listen, vehicles) = match (parse(&listen), addresses) {
        (Ok(l), Ok(v)) => (l, v),
        (Err(e), _) | (_, Err(e)) => return refused(e),
    };
    if !(step.is_finite() && step > 0.0 && step <= 10.0) {
        return refused("--step must be in (0, 10] m");
    }
    let options = flight::ground_station::StationOptions {
        listen,
        vehicles,
        key,
        step,
        system_id: 255,
    };
    match flight::ground_station::run(&options) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => failed(format_args!("the ground station: {e}")),
    }
}

/// The ground key from `--…key` (hex), `--…key-file` or `--…passphrase` (clap lets one through);
/// `None` when none is given.
pub(crate) fn key_of(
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
