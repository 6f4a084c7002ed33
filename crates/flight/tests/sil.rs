//! `flight sil` end to end: the vehicles' sensor, control and comm processes over iceoryx2 and
//! signed MAVLink on loopback, in real time against the simulator, with injected faults. Each
//! test flies the three-vehicle `sil_formation` scenario for a few seconds.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn fly(name: &str, duration: f64, faults: &[&str]) -> Value {
    let dir: PathBuf =
        std::env::temp_dir().join(format!("quadswarm-sil-test-{name}-{}", std::process::id()));
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_flight"));
    cmd.current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."))
        .args(["sil", "--duration", &duration.to_string(), "--report-dir"])
        .arg(&dir)
        .arg("--json");
    for f in faults {
        cmd.args(["--fault", f]);
    }
    let out = cmd.output().expect("flight sil runs");
    assert!(
        out.status.success(),
        "flight sil failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(dir.join("outcome.json")).expect("outcome.json");
    let _ = std::fs::remove_dir_all(&dir);
    serde_json::from_str(&text).expect("outcome is JSON")
}

/// (vehicle, t, mode, trigger, reaction, detail) of every failsafe transition.
fn transitions(outcome: &Value) -> Vec<(u64, f64, u64, u64, u64, u64)> {
    outcome["transitions"]
        .as_array()
        .expect("transitions")
        .iter()
        .map(|t| {
            (
                t["vehicle"].as_u64().unwrap(),
                t["t"].as_f64().unwrap(),
                t["mode"].as_u64().unwrap(),
                t["trigger"].as_u64().unwrap(),
                t["reaction"].as_u64().unwrap(),
                t["detail"].as_u64().unwrap(),
            )
        })
        .collect()
}

fn reports<'a>(outcome: &'a Value, task: &str, vehicle: u64) -> Vec<&'a Value> {
    outcome["reports"]
        .as_array()
        .expect("reports")
        .iter()
        .filter(|r| r["task"] == task && r["vehicle"].as_u64() == Some(vehicle))
        .collect()
}

fn counter(report: &Value, name: &str) -> u64 {
    report["counters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c[0] == name)
        .and_then(|c| c[1].as_u64())
        .unwrap_or(0)
}

// Codes of crate::failsafe (Mode, Trigger, Reaction).
const FLYING: u64 = 3;
const LANDING: u64 = 4;
const TRIGGER_COMMAND: u64 = 0;
const POSITION_LOST: u64 = 1;
const PEER_LOST: u64 = 2;
const TASK_GONE: u64 = 4;
const HOLD: u64 = 1;
const DESCEND: u64 = 2;
const LAND: u64 = 3;

/// All nine processes run their loops, every message kind flows, the links drop nothing, and
/// without faults no failsafe triggers.
#[test]
fn three_vehicles_fly_on_their_task_processes() {
    let outcome = fly("nominal", 6.0, &[]);
    assert_eq!(outcome["positions"].as_array().unwrap().len(), 3);
    for v in 0..3 {
        let sensor = reports(&outcome, "sensor", v);
        let control = reports(&outcome, "control", v);
        let comm = reports(&outcome, "comm", v);
        assert_eq!(
            (sensor.len(), control.len(), comm.len()),
            (1, 1, 1),
            "vehicle {v}"
        );
        // 6 s at 100 Hz and 40 Hz (a late start-up may cost the first periods).
        assert!(sensor[0]["main_loop"]["iterations"].as_u64().unwrap() >= 580);
        assert!(control[0]["main_loop"]["iterations"].as_u64().unwrap() >= 230);
        assert!(counter(sensor[0], "imu_samples") >= 580, "{}", sensor[0]);
        assert!(counter(sensor[0], "fixes") >= 55, "{}", sensor[0]);
        assert!(
            counter(sensor[0], "control_commands") >= 200,
            "{}",
            sensor[0]
        );
        assert!(counter(control[0], "predictions") >= 200, "{}", control[0]);
        // Both peers' packets arrive at the control rate.
        assert!(
            counter(comm[0], "peer_packets_received") >= 2 * 200,
            "{}",
            comm[0]
        );
        assert_eq!(counter(comm[0], "link_dropped_total"), 0, "{}", comm[0]);
    }
    assert!(
        transitions(&outcome).is_empty(),
        "{:?}",
        transitions(&outcome)
    );
}

/// SIGKILL of vehicle 0's control process: its sensor task notices within the 100 ms command
/// timeout (plus a fusion tick) and lands on its fallback; the restarted control process
/// rejoins (stale resources cleaned) and the vehicle flies the mission again.
#[test]
fn a_killed_control_process_is_noticed_and_a_restarted_one_rejoins() {
    let outcome = fly("kill", 8.0, &["kill-control:0@3", "restart-control:0@5"]);
    let seen = transitions(&outcome);
    let gone = seen
        .iter()
        .find(|t| t.0 == 0 && t.3 == TASK_GONE)
        .unwrap_or_else(|| panic!("no TaskGone: {seen:?}"));
    assert_eq!((gone.2, gone.4), (LANDING, LAND), "{gone:?}");
    assert!(
        gone.1 >= 3.0 && gone.1 <= 3.0 + 0.1 + 0.03,
        "noticed at {:.3} s, the kill was at 3.0 s",
        gone.1
    );
    let rejoined = seen
        .iter()
        .find(|t| t.0 == 0 && t.1 > 5.0 && t.2 == FLYING && t.3 == TRIGGER_COMMAND)
        .unwrap_or_else(|| panic!("no rejoin: {seen:?}"));
    assert!(rejoined.1 < 7.0, "{rejoined:?}");
    // The killed process wrote no report; the restarted one did, and it flew.
    let control = reports(&outcome, "control", 0);
    assert_eq!(control.len(), 1, "{control:?}");
    assert!(control[0]["main_loop"]["iterations"].as_u64().unwrap() > 40);
    let sensor = reports(&outcome, "sensor", 0);
    assert!(counter(sensor[0], "fallback_steps") > 100, "{}", sensor[0]);
    // Without its control task, vehicle 0 sends no predictions: the others lose it as a peer
    // (after 1 s), hold their positions, and resume when it is back.
    for v in [1, 2] {
        let hold = seen
            .iter()
            .find(|t| t.0 == v && t.3 == PEER_LOST && t.4 == HOLD)
            .unwrap_or_else(|| panic!("vehicle {v}: no hold: {seen:?}"));
        assert_eq!(hold.5, 0, "the lost peer is vehicle 0: {hold:?}");
        assert!(hold.1 > 3.9 && hold.1 < 4.3, "{hold:?}");
        assert!(
            seen.iter()
                .any(|t| t.0 == v && t.1 > 5.0 && t.3 == PEER_LOST && t.4 == 0),
            "vehicle {v} did not resume: {seen:?}"
        );
    }
}

/// Vehicle 1 gets no position fixes from t = 3 s for 3 s: after 1 s it descends (PositionLost).
/// Vehicle 2's radio goes silent at t = 3 s: vehicles 0 and 1 lose it as a peer after 1 s and
/// hold their positions.
#[test]
fn lost_fixes_descend_and_a_lost_peer_holds() {
    let outcome = fly("faults", 6.0, &["fix-loss:1@3+3", "silence:2@3"]);
    let seen = transitions(&outcome);
    let lost = seen
        .iter()
        .find(|t| t.0 == 1 && t.3 == POSITION_LOST)
        .unwrap_or_else(|| panic!("no PositionLost: {seen:?}"));
    assert_eq!((lost.2, lost.4), (LANDING, DESCEND), "{lost:?}");
    // The last fix before the loss is at most one UWB period (0.1 s) before 3 s.
    assert!(lost.1 > 3.9 && lost.1 < 4.1 + 0.05, "{lost:?}");
    for v in [0, 1] {
        let hold = seen.iter().find(|t| t.0 == v && t.3 == PEER_LOST);
        // Vehicle 1 may already be descending when the peer goes (a descent outranks a hold).
        if v == 1 && lost.1 <= 4.0 + 0.05 && hold.is_none() {
            continue;
        }
        let hold = hold.unwrap_or_else(|| panic!("vehicle {v}: no PeerLost: {seen:?}"));
        assert_eq!((hold.2, hold.4, hold.5), (FLYING, HOLD, 2), "{hold:?}");
        assert!(hold.1 > 3.9 && hold.1 < 4.2, "{hold:?}");
    }
    // The silent vehicle itself still hears the others and keeps its fixes.
    assert!(!seen.iter().any(|t| t.0 == 2), "{seen:?}");
}
