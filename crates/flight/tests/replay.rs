//! `flight replay` on a 60 s SIL flight: each vehicle's log, fed back through the control step,
//! reproduces every logged PWM command, control target and prediction bit for bit — through a
//! peer vanishing at 30 s, so the failsafe's events are among the inputs. With a changed
//! parameter the replay diverges, says where, and writes the replayed outputs to a new log;
//! `flight log info` and `flight log export` read the same logs.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use serde_json::Value;

const SECONDS: &str = "60";

fn flight(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_flight"))
        .current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("flight runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn json(args: &[&str]) -> (bool, Value) {
    let (ok, stdout, stderr) = flight(args);
    let value = serde_json::from_str(&stdout)
        .unwrap_or_else(|e| panic!("flight {args:?}: {e}\n{stdout}\n{stderr}"));
    (ok, value)
}

#[test]
fn a_sixty_second_flight_replays_bit_for_bit_and_a_changed_parameter_diverges() {
    let dir: PathBuf =
        std::env::temp_dir().join(format!("quadswarm-replay-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let report_dir = dir.to_string_lossy().into_owned();
    let (ok, _, stderr) = flight(&[
        "sil",
        "--duration",
        SECONDS,
        "--fault",
        "silence:2@30",
        "--json",
        "--report-dir",
        &report_dir,
    ]);
    assert!(ok, "flight sil failed: {stderr}");

    for vehicle in 0..3 {
        let log = dir.join(format!("v{vehicle}.mcap"));
        let log = log.to_string_lossy();
        let (ok, outcome) = json(&["replay", "--json", &log]);
        println!(
            "v{vehicle}: {} steps, {} outputs compared, {} identical",
            outcome["steps"], outcome["compared"], outcome["identical"]
        );
        assert!(ok, "{outcome}");
        assert_eq!(outcome["first_difference"], Value::Null, "{outcome}");
        assert_eq!(outcome["stopped"], Value::Null, "{outcome}");
        // Outputs the logger lost (counted as sequence gaps) are not compared; there are few.
        let (_, info) = json(&["log", "info", "--json", &log]);
        let lost: u64 = info["topics"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|t| {
                ["pwm_command", "control_target", "prediction"]
                    .contains(&t["topic"].as_str().unwrap())
            })
            .map(|t| t["sequence_gaps"].as_u64().unwrap())
            .sum();
        assert!(
            outcome["not_logged"].as_u64().unwrap() <= lost + 3,
            "{outcome} {info}"
        );
        assert!(lost <= 10, "{info}");
        assert_eq!(outcome["incarnations"], 1, "{outcome}");
        // 60 s at 40 Hz: a command and a target per step, a prediction on most.
        let steps = outcome["steps"].as_u64().unwrap();
        assert!(steps >= 2300, "{outcome}");
        let compared = outcome["compared"].as_u64().unwrap();
        assert!(compared >= 2 * steps, "{outcome}");
        assert_eq!(outcome["identical"].as_u64(), Some(compared));
    }

    // The peer's silence reached vehicle 0's failsafe, and so its control step's inputs.
    let log0 = dir.join("v0.mcap");
    let (ok, info) = json(&["log", "info", "--json", &log0.to_string_lossy()]);
    assert!(ok);
    assert_eq!(info["end"], "complete");
    let count = |topic: &str| {
        info["topics"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["topic"] == topic)
            .map_or(0, |t| t["messages"].as_u64().unwrap())
    };
    assert!(count("failsafe") >= 1, "{info}");
    assert!(count("control_step") >= 2300, "{info}");
    assert_eq!(count("/log"), count("failsafe"));
    assert_eq!(count("/pose"), count("state_estimate"));

    // A heavier vehicle: the replay diverges and reports where, into a new log.
    let out = dir.join("heavier.mcap");
    let (ok, changed) = json(&[
        "replay",
        "--json",
        "--set",
        "MASS=0.5",
        "--out",
        &out.to_string_lossy(),
        &log0.to_string_lossy(),
    ]);
    assert!(ok, "{changed}");
    let first = &changed["first_difference"];
    assert!(first.is_object(), "{changed}");
    assert_eq!(first["topic"], "pwm_command", "{changed}");
    assert_ne!(first["logged"], first["replayed"]);
    assert!(changed["differences"].as_u64().unwrap() > 0);
    let (ok, replayed) = json(&["log", "info", "--json", &out.to_string_lossy()]);
    assert!(ok);
    let commands = replayed["topics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["topic"] == "pwm_command")
        .map(|t| t["messages"].as_u64().unwrap());
    assert_eq!(commands, Some(count("pwm_command")), "{replayed}");

    // A key that is neither a parameter nor a scenario key is refused by name.
    let (ok, _, stderr) = flight(&["replay", "--set", "NO_SUCH_KEY=1", &log0.to_string_lossy()]);
    assert!(!ok);
    assert!(stderr.contains("NO_SUCH_KEY"), "{stderr}");

    // CSV export: one row per message.
    let csv_dir = dir.join("csv");
    let (ok, _, stderr) = flight(&[
        "log",
        "export",
        "--topic",
        "pwm_command",
        "--out",
        &csv_dir.to_string_lossy(),
        &log0.to_string_lossy(),
    ]);
    assert!(ok, "{stderr}");
    let csv = std::fs::read_to_string(csv_dir.join("pwm_command.csv")).unwrap();
    let mut lines = csv.lines();
    let header = lines.next().unwrap();
    assert!(header.starts_with("log_time,"), "{header}");
    assert!(header.contains("pwm.m1"), "{header}");
    assert_eq!(lines.count() as u64, count("pwm_command"));

    let _ = std::fs::remove_dir_all(&dir);
}

/// A `flight sim` log has no journal: its replay is the deterministic simulation re-run from
/// the log's metadata, every message compared; a changed controller parameter or scenario key
/// diverges and says where.
#[test]
fn a_simulation_log_replays_by_rerunning_its_scenario() {
    let dir: PathBuf =
        std::env::temp_dir().join(format!("quadswarm-replay-sim-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let log = dir.join("x_step.mcap");
    let log_text = log.to_string_lossy().into_owned();
    let (ok, _, stderr) = flight(&[
        "sim",
        "x_step",
        "--set",
        "duration=3",
        "--quiet",
        "--log",
        &log_text,
    ]);
    assert!(ok, "{stderr}");
    let (ok, same) = json(&["replay", "--json", &log_text]);
    assert!(ok, "{same}");
    assert_eq!(same["first_difference"], Value::Null, "{same}");
    assert!(same["compared"].as_u64().unwrap() > 700, "{same}");
    assert_eq!(same["identical"], same["compared"]);
    assert!(
        !log.with_extension("replay.mcap").exists(),
        "no new log without a change"
    );

    let (ok, changed) = json(&["replay", "--json", "--set", "POS_Q0=3", &log_text]);
    assert!(ok, "{changed}");
    let first = &changed["first_difference"];
    assert!(first["t"].as_f64().unwrap() > 0.0, "{changed}");
    assert_ne!(first["logged"], first["replayed"], "{changed}");
    assert!(log.with_extension("replay.mcap").exists());

    // Not a log at all: a typed error naming the file.
    let not_a_log = dir.join("notes.mcap");
    std::fs::write(&not_a_log, "just text").unwrap();
    let (ok, _, stderr) = flight(&["replay", &not_a_log.to_string_lossy()]);
    assert!(!ok);
    assert!(stderr.contains("not an MCAP file"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}
