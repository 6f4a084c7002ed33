//! `cargo xtask reliability`: the fuzz targets of `fuzz/` (cargo fuzz, libFuzzer with
//! AddressSanitizer on nightly) from seeds made of the project's own files and frames, each for
//! a fixed number of inputs, the property-test suites, the fault trials (`flight faults`), the
//! in-process soak of an hour and the SIL soak of ten minutes (`flight soak`); writes what was
//! tried and what broke to `results/reliability.md`.
//!
//! Installs what it needs: the nightly toolchain (minimal profile) and `cargo-fuzz`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use crate::{cargo, output, root, run};

/// A fuzz target: its name in `fuzz/Cargo.toml`, what it feeds, the largest input \[bytes\].
struct Target {
    name: &'static str,
    feeds: &'static str,
    max_len: usize,
}

const TARGETS: &[Target] = &[
    Target {
        name: "vehicle_link",
        feeds: "datagrams on a vehicle's peer link (signed only), typed conversion",
        max_len: 4096,
    },
    Target {
        name: "ground_link",
        feeds: "datagrams on the ground link (unsigned accepted), every accepted frame through the request parser",
        max_len: 4096,
    },
    Target {
        name: "scenario_file",
        feeds: "scenario TOML with a `--set` override, validation",
        max_len: 16384,
    },
    Target {
        name: "parameter_files",
        feeds: "parameter TOML (`model::Params`) and controller profiles",
        max_len: 16384,
    },
    Target {
        name: "mcap_log",
        feeds: "MCAP files through `flight::log_reader` (what `flight log`, `flight replay`, `pyquad.log` read), columns, CSV, summary",
        max_len: 65536,
    },
];

/// The property-test suites (proptest) and seeded fuzz loops the table reports.
const PROPERTY_SUITES: &[(&str, &str, &str)] = &[
    (
        "fmpc",
        "solver",
        "solver: finite, inside its bounds, honest status",
    ),
    (
        "model",
        "properties",
        "mixer: every PWM finite and in [0, 100] % for any request, NaN and ∞ included",
    ),
    (
        "estimator",
        "properties",
        "Madgwick, EKF (6 + 9 and 15), multilateration: finite or a typed refusal for any finite input",
    ),
    ("link", "codec", "link codec round trips"),
    (
        "link",
        "fuzz",
        "link decoder, 10⁶ seeded random and mutated inputs",
    ),
    (
        "planner",
        "formation",
        "formation references for any geometry",
    ),
    (
        "planner",
        "avoidance",
        "avoidance references for any geometry",
    ),
];

/// One fuzz target's run.
struct FuzzRun {
    target: &'static Target,
    executed: Option<u64>,
    coverage: Option<u64>,
    corpus: usize,
    seconds: f64,
    failure: Option<String>,
}

/// cargo of the nightly toolchain, through rustup's proxy (`cargo` of `$CARGO` is the stable
/// toolchain's own binary, which does not take `+nightly`).
fn nightly_cargo() -> Command {
    let mut cmd = Command::new("cargo");
    cmd.arg("+nightly").current_dir(root());
    cmd
}

fn ensure_fuzz_tools() -> Result<(), String> {
    if output(Command::new("rustup").args(["run", "nightly", "rustc", "--version"])).is_none() {
        run(
            "install the nightly toolchain (cargo fuzz needs it)",
            Command::new("rustup").args([
                "toolchain",
                "install",
                "nightly",
                "--profile",
                "minimal",
            ]),
        )?;
    }
    if output(nightly_cargo().args(["fuzz", "--version"])).is_none() {
        run(
            "install cargo-fuzz",
            cargo().args(["install", "cargo-fuzz", "--locked"]),
        )?;
    }
    Ok(())
}

/// Seeds: frames from `link`'s `fuzz_seeds` example, the scenario and configuration files, and
/// a short simulation's log (whole and cut in half).
fn seed(corpus: &Path) -> Result<(), String> {
    run(
        "fuzz seeds: link frames",
        cargo()
            .args(["run", "-q", "-p", "link", "--example", "fuzz_seeds", "--"])
            .arg(corpus),
    )?;
    let copy = |from: &Path, to: &Path| -> Result<(), String> {
        std::fs::create_dir_all(to).map_err(|e| format!("{}: {e}", to.display()))?;
        for entry in std::fs::read_dir(from).map_err(|e| format!("{}: {e}", from.display()))? {
            let path = entry.map_err(|e| e.to_string())?.path();
            if path.extension().is_some_and(|e| e == "toml") {
                let name = path.file_name().unwrap_or_default();
                std::fs::copy(&path, to.join(name)).map_err(|e| e.to_string())?;
            }
        }
        Ok(())
    };
    copy(&root().join("scenarios"), &corpus.join("scenario_file"))?;
    copy(&root().join("config"), &corpus.join("parameter_files"))?;
    let logs = corpus.join("mcap_log");
    std::fs::create_dir_all(&logs).map_err(|e| e.to_string())?;
    let log = logs.join("hover.mcap");
    run(
        "fuzz seeds: a short simulation's log",
        cargo()
            .args(["run", "-q", "-p", "flight", "--", "sim", "hover", "--quiet"])
            .args(["--set", "duration=0.25", "--log"])
            .arg(&log),
    )?;
    let bytes = std::fs::read(&log).map_err(|e| e.to_string())?;
    std::fs::write(logs.join("hover_cut.mcap"), &bytes[..bytes.len() / 2])
        .map_err(|e| e.to_string())?;
    Ok(())
}

/// The number after `key` in libFuzzer's output (`stat::number_of_executed_units: 123`,
/// `cov: 456`).
fn number_after(text: &str, key: &str) -> Option<u64> {
    text.rsplit(key)
        .next()
        .and_then(|rest| {
            let digits: String = rest
                .trim_start()
                .chars()
                .take_while(char::is_ascii_digit)
                .collect();
            digits.parse().ok()
        })
        .filter(|_| text.contains(key))
}

fn fuzz_target(
    target: &'static Target,
    runs: u64,
    max_seconds: Option<u64>,
    corpus: &Path,
) -> Result<FuzzRun, String> {
    let dir = corpus.join(target.name);
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    eprintln!("\n== fuzz {} ({runs} inputs)", target.name);
    let started = Instant::now();
    let out = nightly_cargo()
        .args(["fuzz", "run", "-O", target.name])
        .arg(&dir)
        .arg("--")
        .arg(format!("-runs={runs}"))
        .arg(format!("-max_len={}", target.max_len))
        .args(["-timeout=10", "-print_final_stats=1"])
        .args(max_seconds.map(|s| format!("-max_total_time={s}")))
        .output()
        .map_err(|e| format!("cargo fuzz: {e}"))?;
    let seconds = started.elapsed().as_secs_f64();
    let log = String::from_utf8_lossy(&out.stderr).into_owned();
    let failure = (!out.status.success()).then(|| {
        log.lines()
            .filter(|l| l.contains("panicked") || l.contains("ERROR") || l.contains("artifact"))
            .take(3)
            .collect::<Vec<_>>()
            .join(" / ")
    });
    Ok(FuzzRun {
        target,
        executed: number_after(&log, "stat::number_of_executed_units:"),
        coverage: number_after(&log, "cov:"),
        corpus: std::fs::read_dir(&dir).map_or(0, |d| d.count()),
        seconds,
        failure,
    })
}

/// What `cargo xtask reliability` runs.
pub struct Options {
    /// Inputs per fuzz target.
    pub runs: u64,
    /// At most this long per fuzz target \[s\].
    pub max_seconds: Option<u64>,
    /// SIL soak \[min\], 0: none.
    pub soak_minutes: f64,
    /// In-process soak \[min\], 0: none.
    pub long_minutes: f64,
    /// Run the fuzz targets.
    pub fuzz: bool,
}

/// A `flight` command's markdown output and whether it passed.
fn flight_report(what: &str, args: &[&str]) -> (String, bool) {
    eprintln!("\n== {what}: flight {}", args.join(" "));
    let out = cargo()
        .args(["run", "-q", "-p", "flight", "--"])
        .args(args)
        .output();
    match out {
        Ok(out) => (
            String::from_utf8_lossy(&out.stdout)
                .lines()
                .filter(|l| !l.starts_with("report: "))
                .collect::<Vec<_>>()
                .join("\n"),
            out.status.success(),
        ),
        Err(e) => (format!("could not run flight: {e}"), false),
    }
}

/// Runs the suite; `runs` inputs per fuzz target, or fewer if `max_seconds` per target pass
/// first (the table says how many ran).
pub fn reliability(options: &Options) -> Result<(), String> {
    let (runs, max_seconds) = (options.runs, options.max_seconds);
    let mut fuzz = Vec::new();
    if options.fuzz {
        ensure_fuzz_tools()?;
        let corpus = root().join("fuzz").join("corpus");
        seed(&corpus)?;
        for target in TARGETS {
            fuzz.push(fuzz_target(target, runs, max_seconds, &corpus)?);
        }
    }
    let mut properties = Vec::new();
    for (krate, test, what) in PROPERTY_SUITES {
        let started = Instant::now();
        let ok = run(
            &format!("property tests {krate}/{test}"),
            cargo().args(["test", "--release", "-q", "-p", krate, "--test", test]),
        )
        .is_ok();
        properties.push((krate, test, what, ok, started.elapsed().as_secs_f64()));
    }

    let mut md = String::from(
        "# Reliability\n\nWritten by `cargo xtask reliability` (issue 11). What was tried, and what broke.\n\n\
         ## Fuzzing (cargo fuzz, libFuzzer + AddressSanitizer)\n\n\
         Seeds: genuine frames (`cargo run -p link --example fuzz_seeds`), `scenarios/*.toml`, \
         `config/*.toml`, a short simulation's MCAP log whole and cut in half. A panic, a sanitizer \
         report or a failed assertion of the target (e.g. a non-finite value accepted) is a crash.\n\n\
         | target | feeds | inputs run | coverage (edges) | corpus | time | crashes |\n|---|---|---|---|---|---|---|\n",
    );
    if fuzz.is_empty() {
        md += "| (not run this time: `--no-fuzz`) | | | | | | |\n";
    }
    for f in &fuzz {
        md += &format!(
            "| `{}` | {} | {} | {} | {} | {:.0} s | {} |\n",
            f.target.name,
            f.target.feeds,
            f.executed.map_or("?".to_owned(), |n| n.to_string()),
            f.coverage.map_or("?".to_owned(), |n| n.to_string()),
            f.corpus,
            f.seconds,
            f.failure
                .as_ref()
                .map_or("0".to_owned(), |why| format!("**1**: {why}")),
        );
    }
    md += "\n## Property tests and seeded fuzz loops\n\n| suite | what | result | time |\n|---|---|---|---|\n";
    for (krate, test, what, ok, seconds) in &properties {
        md += &format!(
            "| `{krate}/{test}` | {what} | {} | {seconds:.0} s |\n",
            if *ok { "passed" } else { "**failed**" }
        );
    }
    let (trials, trials_ok) = flight_report("fault trials", &["faults"]);
    md += &format!(
        "\n## Fault trials (`flight faults`)\n\n`sil_formation` on its simulated IMU and UWB, flown \
         in process once without faults and once per fault on vehicle 1 from t = 10 s (30 s each). \
         The task kill is tried on the processes (`tests/sil.rs`: a SIGKILLed control process is \
         noticed within 100 ms, the vehicle lands on the sensor task's fallback, a restarted one \
         rejoins); the scenario faults on the processes too (`scenario_faults_act_on_the_task_processes`).\n\n{trials}\n"
    );
    let mut soaks_ok = true;
    let mut soak = |title: &str, args: Vec<String>| {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let (text, ok) = flight_report(title, &args);
        soaks_ok &= ok;
        format!("\n## {title}\n\n{text}\n")
    };
    if options.long_minutes > 0.0 {
        md += &soak(
            "In-process soak (`flight soak --in-process`)",
            vec![
                "soak".into(),
                "--in-process".into(),
                "--minutes".into(),
                options.long_minutes.to_string(),
            ],
        );
    }
    if options.long_minutes <= 0.0 {
        md += "\n## In-process soak (`flight soak --in-process`)\n\nNot run this time \
               (`--long-minutes 0`).\n";
    }
    if options.soak_minutes <= 0.0 {
        md += "\n## SIL soak (`flight soak`)\n\nNot run this time (`--soak-minutes 0`); the last \
               one's report is `results/soak/sil/soak.md`.\n";
    }
    if options.soak_minutes > 0.0 {
        md += &soak(
            "SIL soak (`flight soak`)",
            vec![
                "soak".into(),
                "--minutes".into(),
                options.soak_minutes.to_string(),
            ],
        );
    }
    md += "\nIn CI (`cargo xtask test`): the fault trials (`crates/flight/tests/faults.rs`), each \
           fault kind's effect (`crates/sim/tests/faults.rs`), the scenario faults and the unsigned, \
           replayed and malformed frames on the task processes (`crates/flight/tests/sil.rs`), the \
           property tests and the seeded link fuzz loop; this report is the long version.\n";
    let path: PathBuf = root().join("results").join("reliability.md");
    std::fs::create_dir_all(path.parent().unwrap_or(Path::new("."))).map_err(|e| e.to_string())?;
    std::fs::write(&path, &md).map_err(|e| format!("{}: {e}", path.display()))?;
    println!("{md}\nreport: {}", path.display());
    let crashed: Vec<&str> = fuzz
        .iter()
        .filter(|f| f.failure.is_some())
        .map(|f| f.target.name)
        .collect();
    let failed = properties.iter().filter(|p| !p.3).count();
    if crashed.is_empty() && failed == 0 && trials_ok && soaks_ok {
        Ok(())
    } else {
        Err(format!(
            "fuzz targets that crashed: {crashed:?}; property suites failed: {failed}; fault \
             trials as expected: {trials_ok}; soaks passed: {soaks_ok} (see {})",
            path.display()
        ))
    }
}
