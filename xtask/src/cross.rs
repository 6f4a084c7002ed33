//! `cargo xtask cross [--release] [--qemu]`: the vehicle's `onboard` binary (no simulator) and
//! the `flight` CLI cross-built for the Raspberry Pi (`aarch64-unknown-linux-gnu`), and with
//! `--qemu` smoke-run under `qemu-aarch64`.
//!
//! Installs what it needs when missing: the rustup target, Debian's `gcc-aarch64-linux-gnu`
//! (linker and C compiler: mcap's zstd and lz4 compile C code) with `libc6-dev-arm64-cross`
//! (only recommended by it) and, for `--qemu`, `qemu-user`.
//! Builds into `target/cross`, apart from the host build, so it never waits for the host build's
//! lock nor invalidates its artefacts.
//!
//! Processes the binary spawns of itself (`std::env::current_exe`) are aarch64 executables too:
//! the kernel runs them only when `binfmt_misc` has a `qemu-aarch64` entry (Debian's
//! `qemu-user-binfmt`, on a host whose `binfmt_misc` is mounted); `QEMU_LD_PREFIX` then lets
//! them find the aarch64 loader. Without the entry they fail with "Exec format error"; the
//! check says which case it is in.

use crate::{cargo, output, root, run};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// The Raspberry Pi's target (64-bit Raspberry Pi OS).
pub const TARGET: &str = "aarch64-unknown-linux-gnu";
/// The aarch64 C library (Debian's `libc6-dev-arm64-cross`), for the linker and for qemu.
const SYSROOT: &str = "/usr/aarch64-linux-gnu";
/// A file of `libc6-dev-arm64-cross` the linker needs (the start-up code).
const CRT1: &str = "/usr/aarch64-linux-gnu/lib/crt1.o";
/// The aarch64 dynamic loader the binary names as its interpreter (`libc6-arm64-cross`).
const LOADER: &str = "/usr/aarch64-linux-gnu/lib/ld-linux-aarch64.so.1";
const LINKER: &str = "aarch64-linux-gnu-gcc";
const ARCHIVER: &str = "aarch64-linux-gnu-ar";
const QEMU: &str = "qemu-aarch64";

/// The binaries built: the vehicle's (what goes on the Pi) and the CLI (for the SIL smoke run).
const BINARIES: [(&str, &str); 2] = [("onboard", "onboard"), ("flight", "flight")];

/// The smoke commands run under qemu (`<binary> <args>`, from the workspace root); each must
/// exit 0. Append new ones here.
const SMOKE_COMMANDS: &[(&str, &[&str])] = &[
    ("onboard", &["--version"]),
    ("onboard", &["run", "--help"]),
    ("flight", &["--version"]),
    ("flight", &["scenarios"]),
    (
        "flight",
        &["sim", "hover", "--no-log", "--quiet", "--set", "duration=2"],
    ),
    // A short SIL flight: nine task processes (started through FLIGHT_TASK_WRAPPER, so under
    // qemu too) over iceoryx2 and signed MAVLink; a longer start-up for qemu's slow start.
    (
        "flight",
        &[
            "sil",
            "--duration",
            "3",
            "--startup",
            "4",
            "--report-dir",
            "target/cross/sil",
        ],
    ),
];

/// Cross-builds [`BINARIES`] for [`TARGET`] and, with `qemu`, runs [`SMOKE_COMMANDS`] under qemu.
pub fn cross(release: bool, qemu: bool) -> Result<(), String> {
    ensure_target()?;
    // (program or file, Debian package); the C library is only a Recommends of the compiler.
    let mut needed = vec![
        (LINKER, "gcc-aarch64-linux-gnu"),
        (ARCHIVER, "binutils-aarch64-linux-gnu"),
        (CRT1, "libc6-dev-arm64-cross"),
    ];
    if qemu {
        needed.extend([(QEMU, "qemu-user"), (LOADER, "libc6-arm64-cross")]);
    }
    let missing = |needed: &[(&str, &'static str)]| -> Vec<&'static str> {
        needed
            .iter()
            .filter(|(what, _)| !present(what))
            .map(|&(_, package)| package)
            .collect()
    };
    apt_install(&missing(&needed))?;
    let still = missing(&needed);
    if !still.is_empty() {
        return Err(format!(
            "still missing after apt-get install: {}",
            still.join(" ")
        ));
    }

    let dir = build(release)?;
    for (_, binary) in BINARIES {
        let path = dir.join(binary);
        let size = std::fs::metadata(&path)
            .map_err(|e| format!("no binary at {}: {e}", path.display()))?
            .len();
        println!(
            "cross binary: {} ({:.1} MiB)",
            path.display(),
            size as f64 / (1024.0 * 1024.0)
        );
    }
    if qemu {
        smoke(&dir)?;
    }
    Ok(())
}

/// `rustup target add` [`TARGET`] unless installed.
fn ensure_target() -> Result<(), String> {
    let installed =
        output(Command::new("rustup").args(["target", "list", "--installed"])).unwrap_or_default();
    if !installed.lines().any(|l| l.trim() == TARGET) {
        run(
            "install target",
            Command::new("rustup").args(["target", "add", TARGET]),
        )?;
    }
    Ok(())
}

/// Whether `what` exists: an absolute path as is, a program name in a `PATH` directory.
fn present(what: &str) -> bool {
    if what.starts_with('/') {
        return Path::new(what).is_file();
    }
    std::env::var_os("PATH")
        .is_some_and(|paths| std::env::split_paths(&paths).any(|dir| dir.join(what).is_file()))
}

/// `apt-get install -y <packages>` (through `sudo` unless root); on failure `apt-get update` once
/// and again.
fn apt_install(packages: &[&str]) -> Result<(), String> {
    if packages.is_empty() {
        return Ok(());
    }
    let is_root = output(Command::new("id").arg("-u")).is_some_and(|uid| uid.trim() == "0");
    let apt_get = |args: &[&str]| {
        let mut cmd = if is_root {
            Command::new("apt-get")
        } else {
            // sudo resets the environment; variables given as arguments pass through.
            let mut cmd = Command::new("sudo");
            cmd.args(["DEBIAN_FRONTEND=noninteractive", "apt-get"]);
            cmd
        };
        cmd.env("DEBIAN_FRONTEND", "noninteractive").args(args);
        cmd
    };
    let what = format!("install {}", packages.join(" "));
    let install = |packages: &[&str]| {
        let mut cmd = apt_get(&["install", "-y"]);
        cmd.args(packages);
        run(&what, &mut cmd)
    };
    if install(packages).is_err() {
        run("apt-get update", &mut apt_get(&["update"]))?;
        install(packages)?;
    }
    Ok(())
}

/// The environment of the cross build: linker, C compiler and archiver for [`TARGET`], and the
/// separate target directory.
fn cross_env() -> [(&'static str, String); 4] {
    [
        (
            "CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER",
            LINKER.to_string(),
        ),
        ("CC_aarch64_unknown_linux_gnu", LINKER.to_string()),
        ("AR_aarch64_unknown_linux_gnu", ARCHIVER.to_string()),
        (
            "CARGO_TARGET_DIR",
            target_dir().to_string_lossy().into_owned(),
        ),
    ]
}

fn target_dir() -> PathBuf {
    root().join("target").join("cross")
}

/// Builds [`BINARIES`] for [`TARGET`]; returns the folder they are in.
fn build(release: bool) -> Result<PathBuf, String> {
    let mut cmd = cargo();
    cmd.arg("build");
    for (package, binary) in BINARIES {
        cmd.args(["-p", package, "--bin", binary]);
    }
    cmd.args(["--target", TARGET]);
    if release {
        cmd.arg("--release");
    }
    cmd.envs(cross_env());
    let profile = if release { "release" } else { "dev" };
    let started = Instant::now();
    run(
        &format!("cross build of onboard and flight for {TARGET} ({profile})"),
        &mut cmd,
    )?;
    eprintln!("built in {:.1} s", started.elapsed().as_secs_f64());
    Ok(target_dir()
        .join(TARGET)
        .join(if release { "release" } else { "debug" }))
}

/// Whether the kernel runs aarch64 executables itself (a `qemu-aarch64` entry in `binfmt_misc`).
fn binfmt_registered() -> bool {
    std::fs::read_to_string("/proc/sys/fs/binfmt_misc/qemu-aarch64")
        .is_ok_and(|entry| entry.lines().next() == Some("enabled"))
}

/// Runs every [`SMOKE_COMMANDS`] entry under qemu from the workspace root, the binaries in `dir`.
fn smoke(dir: &Path) -> Result<(), String> {
    if binfmt_registered() {
        eprintln!(
            "binfmt_misc runs aarch64 executables: processes flight spawns of itself run too"
        );
    } else {
        eprintln!(
            "note: binfmt_misc has no qemu-aarch64 entry here: processes flight spawns of itself \
             would fail with \"Exec format error\" (only the commands themselves run under qemu)"
        );
    }
    for (binary, args) in SMOKE_COMMANDS {
        let started = Instant::now();
        run(
            &format!("qemu: {binary} {}", args.join(" ")),
            Command::new(QEMU)
                .args(["-L", SYSROOT])
                .arg(dir.join(binary))
                .args(*args)
                .current_dir(root())
                // For the children the binary spawns of itself: `flight sil` starts its task
                // processes through this wrapper (binfmt_misc is not needed).
                .env("FLIGHT_TASK_WRAPPER", format!("{QEMU} -L {SYSROOT}"))
                .env("QEMU_LD_PREFIX", SYSROOT),
        )?;
        eprintln!("({:.2} s)", started.elapsed().as_secs_f64());
    }
    Ok(())
}
