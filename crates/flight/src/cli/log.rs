//! `flight log info|export`: read MCAP logs.

use super::{failed, print_json};
use clap::{Args, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Inspect and export MCAP logs.
#[derive(Args)]
pub(crate) struct LogArgs {
    #[command(subcommand)]
    pub command: LogCommand,
}

#[derive(Subcommand)]
pub(crate) enum LogCommand {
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

/// `flight log …`.
pub(crate) fn log(args: LogArgs) -> ExitCode {
    match args.command {
        LogCommand::Info { log, json } => info(&log, json),
        LogCommand::Export { log, topics, out } => export(&log, topics, &out),
    }
}

/// `flight log info`.
fn info(log: &Path, json: bool) -> ExitCode {
    match flight::log_reader::read(log) {
        Ok(file) => {
            let summary = file.summary();
            if json {
                print_json(&summary);
            } else {
                print!("{summary}");
            }
            ExitCode::SUCCESS
        }
        Err(e) => failed(e),
    }
}

/// `flight log export`.
fn export(log: &Path, topics: Vec<String>, out: &Path) -> ExitCode {
    let file = match flight::log_reader::read(log) {
        Ok(f) => f,
        Err(e) => return failed(e),
    };
    let topics: Vec<String> = if topics.is_empty() {
        file.topics().iter().map(|t| (*t).to_owned()).collect()
    } else {
        topics
    };
    if let Err(e) = std::fs::create_dir_all(out) {
        return failed(format_args!("{}: {e}", out.display()));
    }
    for topic in &topics {
        let Some(table) = file.table(topic) else {
            return failed(format_args!(
                "no topic `{topic}` in {} (it has: {})",
                log.display(),
                file.topics().join(", ")
            ));
        };
        let name = topic.trim_start_matches('/').replace('/', ".");
        let path = out.join(format!("{name}.csv"));
        let written = std::fs::File::create(&path).and_then(|f| {
            let mut w = std::io::BufWriter::new(f);
            table.write_csv(&mut w)?;
            std::io::Write::flush(&mut w)
        });
        if let Err(e) = written {
            return failed(format_args!("{}: {e}", path.display()));
        }
        println!("{}: {} rows", path.display(), table.rows);
    }
    ExitCode::SUCCESS
}
