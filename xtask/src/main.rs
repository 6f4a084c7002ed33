//! `cargo xtask <command>`: everything a contributor or CI runs, installing what it needs.
//!
//! * `test`: formatting, clippy (warnings denied), the workspace tests, the no_std crates built
//!   for `thumbv7em-none-eabihf`, and the Python tests of `pyquad` in a project-local virtualenv.
//! * `bench`: the solver benchmarks, printing their summary table.
//! * `thesis`: the simulations of thesis 4.1 and a report beside the thesis' numbers.
//! * `payload`: the tethered-payload scenarios, `results/payload.md` and their figures.

mod cross;
mod deps;
mod payload;
mod reliability;
mod thesis;

use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

/// The crates that must build without std, and the features that keep them so.
const NO_STD_CRATES: &[&str] = &["model", "fmpc", "estimator", "planner", "drivers"];
const EMBEDDED_TARGET: &str = "thumbv7em-none-eabihf";
/// Python packages the pyquad tests need in the virtualenv.
const PYTHON_PACKAGES: &[&str] = &[
    "maturin>=1.9.4,<2",
    "numpy",
    "pytest",
    "mcap",
    "pymavlink>=2.4",
    "matplotlib",
];

#[derive(Parser)]
#[command(about = "Project automation for the flight stack")]
struct Cli {
    #[command(subcommand)]
    command: Task,
}

#[derive(Subcommand)]
enum Task {
    /// Run every check a change must pass (what CI runs).
    Test {
        /// Skip the Python tests (Rust only).
        #[arg(long)]
        no_python: bool,
        /// Skip the aarch64 cross build and its qemu smoke run.
        #[arg(long)]
        no_cross: bool,
    },
    /// Run the solver benchmarks and print the summary table.
    Bench,
    /// Build pyquad into the project virtualenv (.venv) for interactive use.
    Python,
    /// Run the simulations of thesis 4.1 and write results/thesis.md (our numbers beside the thesis').
    Thesis {
        /// Simulations run at once.
        #[arg(long, default_value_t = 2)]
        jobs: usize,
    },
    /// Run the tethered-payload scenarios and write results/payload.md (+ figures).
    Payload,
    /// Fuzz every input parser (cargo fuzz: link datagrams, scenario and parameter files, MCAP
    /// logs) and run the property tests; writes results/reliability.md.
    Reliability {
        /// Inputs per fuzz target.
        #[arg(long, default_value_t = 1_000_000)]
        runs: u64,
        /// At most this long per fuzz target [s] (the report says how many inputs ran).
        #[arg(long)]
        max_seconds: Option<u64>,
        /// Length of the SIL soak on the task processes, in real time [min] (0: skip).
        #[arg(long, default_value_t = 10.0)]
        soak_minutes: f64,
        /// Length of the in-process soak [min of flight time] (0: skip).
        #[arg(long, default_value_t = 60.0)]
        long_minutes: f64,
        /// Skip the fuzz targets (fault trials, soaks and property tests only).
        #[arg(long)]
        no_fuzz: bool,
    },
    /// Cross-build the flight binary for the Raspberry Pi (aarch64-unknown-linux-gnu) into
    /// target/cross.
    Cross {
        /// Build the release profile instead of dev.
        #[arg(long)]
        release: bool,
        /// Run smoke commands of the binary under qemu-aarch64.
        #[arg(long)]
        qemu: bool,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Task::Test {
            no_python,
            no_cross,
        } => test(no_python, no_cross),
        Task::Bench => bench(),
        Task::Python => python_env().map(|_| ()),
        Task::Thesis { jobs } => run_thesis(jobs),
        Task::Payload => run_payload(),
        Task::Cross { release, qemu } => cross::cross(release, qemu),
        Task::Reliability {
            runs,
            max_seconds,
            soak_minutes,
            long_minutes,
            no_fuzz,
        } => reliability::reliability(&reliability::Options {
            runs,
            max_seconds,
            soak_minutes,
            long_minutes,
            fuzz: !no_fuzz,
        }),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("xtask: {message}");
            ExitCode::FAILURE
        }
    }
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("xtask lives in the workspace")
        .to_path_buf()
}

fn cargo() -> Command {
    let mut cmd = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
    cmd.current_dir(root());
    cmd
}

fn run(what: &str, cmd: &mut Command) -> Result<(), String> {
    eprintln!("\n== {what}");
    let status = cmd
        .status()
        .map_err(|e| format!("{what}: cannot start: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("{what} failed ({status})"))
    }
}

fn output(cmd: &mut Command) -> Option<String> {
    let out = cmd.output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).into_owned())
}

/// Installs rustup components and targets the checks need, if missing.
fn ensure_toolchain() -> Result<(), String> {
    let installed =
        output(Command::new("rustup").args(["target", "list", "--installed"])).unwrap_or_default();
    if !installed.lines().any(|l| l.trim() == EMBEDDED_TARGET) {
        run(
            "install target",
            Command::new("rustup").args(["target", "add", EMBEDDED_TARGET]),
        )?;
    }
    let components = output(Command::new("rustup").args(["component", "list", "--installed"]))
        .unwrap_or_default();
    for component in ["rustfmt", "clippy"] {
        if !components.lines().any(|l| l.starts_with(component)) {
            run(
                "install component",
                Command::new("rustup").args(["component", "add", component]),
            )?;
        }
    }
    Ok(())
}

fn test(no_python: bool, no_cross: bool) -> Result<(), String> {
    ensure_toolchain()?;
    run("format", cargo().args(["fmt", "--all", "--", "--check"]))?;
    run(
        "clippy",
        cargo().args([
            "clippy",
            "--workspace",
            "--all-targets",
            "--",
            "-D",
            "warnings",
        ]),
    )?;
    // pyquad builds the flight library without its task runtime; the workspace build unifies
    // the features away, so that build is checked on its own (dead code there is a warning).
    run(
        "clippy (flight without the runtime, as pyquad builds it)",
        cargo().args([
            "clippy",
            "-p",
            "flight",
            "--no-default-features",
            "--lib",
            "--",
            "-D",
            "warnings",
        ]),
    )?;
    eprintln!("==> the on-board runtime's dependencies (no sim, no rapier3d)");
    deps::check_onboard()?;
    run("tests", cargo().args(["test", "--workspace"]))?;
    for krate in NO_STD_CRATES {
        run(
            &format!("no_std build of {krate} for {EMBEDDED_TARGET}"),
            cargo().args([
                "build",
                "-p",
                krate,
                "--no-default-features",
                "--target",
                EMBEDDED_TARGET,
            ]),
        )?;
    }
    if !no_python {
        let python = python_env()?;
        // The ground-link tests fly `flight sil`: the dev binary `cargo test` built for the
        // flight crate's integration tests (a separate `cargo build -p flight` resolves other
        // features and rebuilds some 50 crates).
        let flight = root().join("target/debug/flight");
        if !flight.exists() {
            run("build flight", cargo().args(["build", "-p", "flight"]))?;
        }
        run(
            "python tests",
            Command::new(&python)
                .current_dir(root())
                .env("FLIGHT_BIN", &flight)
                .args(["-m", "pytest", "-q", "crates/pyquad/tests"]),
        )?;
    }
    if !no_cross {
        cross::cross(false, true)?;
    }
    eprintln!("\nxtask test: all checks passed");
    Ok(())
}

/// The project virtualenv's interpreter, creating `.venv` if missing.
fn venv_python() -> Result<PathBuf, String> {
    let venv = root().join(".venv");
    let python = venv.join("bin").join("python");
    if !python.exists() {
        let system = ["python3", "python"]
            .into_iter()
            .find(|p| output(Command::new(p).arg("--version")).is_some())
            .ok_or("no python3 on PATH")?;
        run(
            "create virtualenv",
            Command::new(system).args(["-m", "venv"]).arg(&venv),
        )?;
    }
    Ok(python)
}

/// Creates `.venv` if missing, installs the Python packages, builds pyquad into it; returns the
/// virtualenv's interpreter.
fn python_env() -> Result<PathBuf, String> {
    let venv = root().join(".venv");
    let python = venv_python()?;
    let have = output(Command::new(&python).args(["-m", "pip", "list", "--format=freeze"]))
        .unwrap_or_default();
    let missing: Vec<&str> = PYTHON_PACKAGES
        .iter()
        .copied()
        .filter(|spec| {
            let name = spec
                .split(['>', '<', '='])
                .next()
                .unwrap_or(spec)
                .to_lowercase();
            !have
                .lines()
                .any(|l| l.to_lowercase().starts_with(&format!("{name}==")))
        })
        .collect();
    if !missing.is_empty() {
        run(
            "install python packages",
            Command::new(&python)
                .args(["-m", "pip", "install", "-q"])
                .args(&missing),
        )?;
    }
    run(
        "build pyquad",
        Command::new(venv.join("bin").join("maturin"))
            .current_dir(root().join("crates/pyquad"))
            .args(["develop", "--release", "--quiet"])
            .env("VIRTUAL_ENV", &venv)
            .env(
                "PATH",
                format!(
                    "{}:{}",
                    venv.join("bin").display(),
                    std::env::var("PATH").unwrap_or_default()
                ),
            ),
    )?;
    Ok(python)
}

fn run_thesis(jobs: usize) -> Result<(), String> {
    run(
        "build flight",
        cargo().args(["build", "--release", "-p", "flight"]),
    )?;
    let flight = root().join("target").join("release").join("flight");
    let report = thesis::thesis(&root(), &flight, jobs)?;
    println!("{}", std::fs::read_to_string(&report).unwrap_or_default());
    // Figures: matplotlib in the project virtualenv (installed if missing).
    let python = venv_python()?;
    if output(Command::new(&python).args(["-c", "import matplotlib"])).is_none() {
        run(
            "install matplotlib",
            Command::new(&python).args(["-m", "pip", "install", "-q", "matplotlib"]),
        )?;
    }
    run(
        "thesis figures",
        Command::new(&python)
            .current_dir(root())
            .arg("xtask/thesis_figures.py")
            .arg(root().join("results/thesis")),
    )?;
    println!("report: {}", report.display());
    Ok(())
}

fn run_payload() -> Result<(), String> {
    run(
        "build flight",
        cargo().args(["build", "--release", "-p", "flight"]),
    )?;
    let flight = root().join("target").join("release").join("flight");
    let seeds = std::env::var("PAYLOAD_SEEDS").unwrap_or_else(|_| "100".to_string());
    let started = std::time::Instant::now();
    let campaign = cargo()
        .args([
            "run",
            "--release",
            "--quiet",
            "-p",
            "flight",
            "--example",
            "payload_campaign",
            "--",
            &seeds,
        ])
        .output()
        .map_err(|e| format!("payload campaign: {e}"))?;
    if !campaign.status.success() {
        return Err(format!(
            "payload campaign ({}): {}",
            campaign.status,
            String::from_utf8_lossy(&campaign.stderr).trim()
        ));
    }
    let table = String::from_utf8_lossy(&campaign.stdout).into_owned();
    let campaign = format!(
        "`cargo run --release -p flight --example payload_campaign -- {seeds}` ({:.0} s):\n\n{table}",
        started.elapsed().as_secs_f64()
    );
    let report = payload::payload(&root(), &flight, &campaign)?;
    println!("{}", std::fs::read_to_string(&report).unwrap_or_default());
    let python = venv_python()?;
    if output(Command::new(&python).args(["-c", "import matplotlib, mcap"])).is_none() {
        run(
            "install matplotlib and mcap",
            Command::new(&python).args(["-m", "pip", "install", "-q", "matplotlib", "mcap"]),
        )?;
    }
    run(
        "payload figures",
        Command::new(&python)
            .current_dir(root())
            .arg("xtask/payload_figures.py")
            .arg(root().join("results/payload")),
    )?;
    println!("report: {}", report.display());
    Ok(())
}

/// Benchmarks and the summary tables they write under `target/` (criterion-only benches print
/// their medians as they run).
const BENCHES: &[(&str, &str, Option<&str>)] = &[
    ("fmpc", "criterion", None),
    ("estimator", "estimator", None),
    ("fmpc", "solver", Some("fmpc-bench.md")),
    ("flight", "control_step", Some("flight-bench.md")),
];

fn bench() -> Result<(), String> {
    for (krate, name, _) in BENCHES {
        run(
            &format!("benchmark {krate}/{name}"),
            cargo().args(["bench", "-p", krate, "--bench", name]),
        )?;
    }
    for (krate, name, table) in BENCHES.iter().filter_map(|(k, n, t)| t.map(|t| (k, n, t))) {
        let path = root().join("target").join(table);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| format!("no table at {}: {e}", path.display()))?;
        println!("\n## {krate}/{name}\n\n{text}");
    }
    Ok(())
}
