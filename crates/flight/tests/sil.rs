//! `flight sil` end to end: the vehicles' sensor, control and comm processes over iceoryx2 and
//! signed MAVLink on loopback, in real time against the simulator, with injected faults. Each
//! test flies the three-vehicle `sil_formation` scenario for a few seconds; one carries the
//! plate (`sil_payload`, 30 s).

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

/// SIL flights run one at a time: each is nine real-time processes and a real-time world on
/// this machine's two cores, and two at once would measure the machine, not the flight stack.
fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static SIL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    SIL.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn fly(name: &str, duration: f64, faults: &[&str]) -> Value {
    fly_scenario(name, "sil_formation", duration, faults)
}

fn fly_scenario(name: &str, scenario: &str, duration: f64, faults: &[&str]) -> Value {
    let dir: PathBuf =
        std::env::temp_dir().join(format!("quadswarm-sil-test-{name}-{}", std::process::id()));
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_flight"));
    cmd.current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."))
        .args(["sil", "--scenario", scenario])
        .args(["--duration", &duration.to_string(), "--report-dir"])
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
const DEADLINE_MISSES: u64 = 3;
const TASK_GONE: u64 = 4;
const HOLD: u64 = 1;
const DESCEND: u64 = 2;
const LAND: u64 = 3;

/// All nine processes run their loops, every message kind flows, the links drop nothing, and
/// without faults no failsafe triggers.
#[test]
fn three_vehicles_fly_on_their_task_processes() {
    let _flight = one_at_a_time();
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
    let _flight = one_at_a_time();
    let outcome = fly("kill", 8.0, &["kill-control:0@3", "restart-control:0@5"]);
    let seen = transitions(&outcome);
    let gone = seen
        .iter()
        .find(|t| t.0 == 0 && t.3 == TASK_GONE)
        .unwrap_or_else(|| panic!("no TaskGone: {seen:?}"));
    assert_eq!((gone.2, gone.4), (LANDING, LAND), "{gone:?}");
    assert!(
        gone.1 >= 3.0 && gone.1 <= 3.0 + 0.1 + 0.03,
        "noticed at {:.3} s, the kill was at 3.0 s (plant steps the world ran late: {})",
        gone.1,
        outcome["world_late_steps"]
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
    let _flight = one_at_a_time();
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

/// The scenario's `[[faults]]` act on the task processes as in process: vehicle 0's UWB fixes
/// carry a 2 m outlier range for 2 s (its observer drops that range: no failsafe), vehicle 1's
/// control steps overrun for 0.5 s (the sensor task sees the miss streak: it lands), vehicle
/// 2 flies on with one motor at 70 % and loses half its packets for 3 s (nobody loses it).
#[test]
fn scenario_faults_act_on_the_task_processes() {
    let _flight = one_at_a_time();
    let base = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/sil_formation.toml"),
    )
    .unwrap();
    let path =
        std::env::temp_dir().join(format!("quadswarm-sil-faults-{}.toml", std::process::id()));
    let faults = r#"
[[faults]]
kind = "uwb_outliers"
vehicle = 0
start = 2.0
duration = 2.0
magnitude = 2.0
[[faults]]
kind = "deadline_misses"
vehicle = 1
start = 3.0
duration = 0.5
[[faults]]
kind = "motor_loss"
vehicle = 2
start = 2.0
motor = 1
[[faults]]
kind = "packet_loss"
vehicle = 2
start = 2.0
duration = 3.0
probability = 0.5
"#;
    std::fs::write(
        &path,
        format!(
            "{base}
{faults}"
        ),
    )
    .unwrap();
    let outcome = fly_scenario("scenario-faults", path.to_str().unwrap(), 7.0, &[]);
    let _ = std::fs::remove_file(&path);
    let seen = transitions(&outcome);
    let land = seen
        .iter()
        .find(|t| t.0 == 1 && t.3 == DEADLINE_MISSES)
        .unwrap_or_else(|| panic!("vehicle 1 did not land: {seen:?}"));
    assert_eq!((land.2, land.4), (LANDING, LAND), "{land:?}");
    // Five overrunning 25 ms steps after 3 s, and the next fusion tick.
    assert!(land.1 > 3.1 && land.1 < 3.4, "{land:?}");
    assert!(
        seen.iter().all(|t| t.0 == 1),
        "only vehicle 1 reacts: {seen:?}"
    );
    let control = reports(&outcome, "control", 1);
    assert!(
        counter(control[0], "deadline_misses_injected") >= 5,
        "{}",
        control[0]
    );
    let comm = reports(&outcome, "comm", 2);
    let lost = counter(comm[0], "peer_packets_lost_by_fault");
    assert!(
        (30..=90).contains(&lost),
        "half of 3 s at 40 Hz: {lost} ({})",
        comm[0]
    );
    // Vehicle 2 flies on with the weak motor, airborne and clear of the others. It is pushed
    // off its place while the attitude integrator takes up the lost torque: 2.9 m at 7 s here,
    // 0.5 m in process (a faster attitude integrator would shorten it).
    let last = outcome["positions"][2]
        .as_array()
        .unwrap()
        .last()
        .unwrap()
        .clone();
    let z = last[2].as_f64().unwrap();
    assert!((z - 2.0).abs() < 0.4, "{last:?}");
    let closest = outcome["metrics"]["min_inter_vehicle_distance"]
        .as_f64()
        .unwrap();
    assert!(closest > 0.5, "vehicles {closest} m apart");
}

/// An attacker without the key on the vehicles' network: during a flight, vehicle 0's comm
/// port receives unsigned `QUAD_PEER_STATE` frames that claim to be vehicle 2 sitting on top of
/// vehicle 0, one validly signed frame (an insider's, or one captured on the air) followed by
/// copies of it, and malformed datagrams (truncated, corrupted, noise). Only the original passes the link; every other frame is dropped and
/// counted, so none reaches the control task: vehicle 0's comm task hands on exactly what its
/// peers sent plus that one frame.
#[test]
fn unsigned_and_replayed_frames_never_reach_the_control_task() {
    let _flight = one_at_a_time();
    use std::net::UdpSocket;
    use std::time::{Duration, Instant};

    const FORGED: u64 = 300;
    const COPIES: u64 = 300;
    const MALFORMED: u64 = 150;
    let dir: PathBuf =
        std::env::temp_dir().join(format!("quadswarm-sil-test-attack-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut child = Command::new(env!("CARGO_BIN_EXE_flight"))
        .current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."))
        .args(["sil", "--duration", "6", "--json", "--report-dir"])
        .arg(&dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("flight sil starts");
    // The supervisor writes the plan (ports, key, start time) before it starts the tasks.
    let started = Instant::now();
    let plan: Value = loop {
        if let Ok(text) = std::fs::read_to_string(dir.join("plan.json"))
            && let Ok(plan) = serde_json::from_str::<Value>(&text)
        {
            break plan;
        }
        assert!(started.elapsed() < Duration::from_secs(30), "no plan.json");
        std::thread::sleep(Duration::from_millis(20));
    };
    let target = plan["comm_addresses"][0].as_str().unwrap().to_string();
    let key = link::SigningKey::from_hex(plan["key_hex"].as_str().unwrap()).unwrap();
    let epoch_ns = plan["epoch_ns"].as_u64().unwrap();
    // Start once the flight runs (1 s in), spread over 3 s so no socket buffer overflows.
    while flight::rt::now_ns() < epoch_ns + 1_000_000_000 {
        std::thread::sleep(Duration::from_millis(5));
    }
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let fake = |t_us| link::PeerState {
        sender: 3,
        t_us,
        step: 0,
        state: [0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        prediction: [[0.0, 0.0]; link::messages::PREDICTION_POINTS],
        len: link::messages::PREDICTION_POINTS,
    };
    let mut keyless = link::Link::new(link::LinkConfig::new(key.clone(), 3, 1, 1));
    for _ in 0..FORGED {
        let msg = fake(flight::rt::ClockPair::now().unix_ns / 1000)
            .to_message()
            .unwrap();
        socket
            .send_to(keyless.encode_unsigned(&msg).as_bytes(), &target)
            .unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    // A signed frame on a stream of its own (link id 9), then its copies.
    let mut insider = link::Link::new(link::LinkConfig::new(key.clone(), 3, 1, 9));
    let msg = fake(flight::rt::ClockPair::now().unix_ns / 1000)
        .to_message()
        .unwrap();
    let original = insider.encode(&msg);
    for _ in 0..=COPIES {
        socket.send_to(original.as_bytes(), &target).unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    // Malformed datagrams: cut short, a payload byte flipped, noise. The reason each is
    // dropped for is what a link with the key says of it.
    let mut judge = link::Link::new(link::LinkConfig::new(key, 1, 1, 1));
    let mut expected_malformed: std::collections::BTreeMap<String, u64> = Default::default();
    for k in 0..MALFORMED {
        let frame = insider.encode(
            &fake(flight::rt::ClockPair::now().unix_ns / 1000)
                .to_message()
                .unwrap(),
        );
        let bytes = frame.as_bytes();
        let datagram: Vec<u8> = match k % 3 {
            0 => bytes[..bytes.len() / 2].to_vec(),
            1 => {
                let mut b = bytes.to_vec();
                b[12] ^= 0x5A;
                b
            }
            _ => (0..40).map(|i| (i * 37 + k as usize * 11) as u8).collect(),
        };
        let reason = judge
            .decode(&datagram)
            .expect_err("a malformed datagram is refused");
        *expected_malformed
            .entry(format!("link_drop_{}", reason.name()))
            .or_default() += 1;
        socket.send_to(&datagram, &target).unwrap();
        std::thread::sleep(Duration::from_millis(3));
    }
    let status = child.wait().expect("flight sil ends");
    assert!(status.success(), "flight sil failed");
    let text = std::fs::read_to_string(dir.join("outcome.json")).expect("outcome.json");
    let _ = std::fs::remove_dir_all(&dir);
    let outcome: Value = serde_json::from_str(&text).unwrap();
    let comm = reports(&outcome, "comm", 0);
    assert_eq!(comm.len(), 1);
    let c = comm[0];
    assert_eq!(counter(c, "link_drop_unsigned"), FORGED, "{c}");
    assert_eq!(counter(c, "link_drop_replayed"), COPIES, "{c}");
    for (name, n) in &expected_malformed {
        assert_eq!(counter(c, name), *n, "{name}: {c}");
    }
    assert!(expected_malformed.len() >= 2, "{expected_malformed:?}");
    assert_eq!(
        counter(c, "link_dropped_total"),
        FORGED + COPIES + MALFORMED,
        "{c}"
    );
    let sent_by_peers: u64 = [1, 2]
        .iter()
        .map(|&v| counter(reports(&outcome, "comm", v)[0], "peer_packets_sent"))
        .sum();
    assert!(sent_by_peers > 300, "the peers flew: {sent_by_peers}");
    // Every forged frame and every copy is in the drop counts above; what passed is the
    // peers' packets and the original (the peers' last few may still be in flight when vehicle
    // 0's comm task stops).
    let received = counter(c, "peer_packets_received");
    assert!(
        received <= sent_by_peers + 1 && received + 3 >= sent_by_peers,
        "vehicle 0 hands on the peers' {sent_by_peers} packets and the one original, nothing \
         forged: {c}"
    );
    // The flight itself went on without a failsafe.
    assert!(
        transitions(&outcome).is_empty(),
        "{:?}",
        transitions(&outcome)
    );
}

/// The formation flown by nine task processes in real time matches the same scenario flown in
/// process (`flight sim sil_formation`) within a stated tolerance: pair distance error within
/// 50 % + 1 cm of the in-process run, minimum inter-vehicle distance within 0.1 m, maximum
/// altitude error within 0.1 m of it.
#[test]
fn sil_formation_metrics_match_the_in_process_run() {
    let _flight = one_at_a_time();
    const SECONDS: f64 = 20.0; // the 2 m move out (from 8 s) and the settling after it
    let outcome = fly("metrics", SECONDS, &[]);
    let options = flight::SimOptions {
        no_log: true,
        overrides: vec![("duration".into(), SECONDS.to_string())],
        ..flight::SimOptions::default()
    };
    let in_process = flight::run_scenario("sil_formation", &options, &mut |_| {})
        .expect("in process")
        .run
        .metrics;
    let sil = &outcome["metrics"];
    let pair_sil = sil["formation_distance_error"].as_f64().unwrap();
    let pair_in = in_process.formation_distance_error.unwrap();
    let dist_sil = sil["min_inter_vehicle_distance"].as_f64().unwrap();
    let dist_in = in_process.min_inter_vehicle_distance.unwrap();
    println!(
        "pair distance error SIL {pair_sil:.4} / in process {pair_in:.4} m; min distance \
         {dist_sil:.3} / {dist_in:.3} m"
    );
    assert!(
        pair_sil <= 1.5 * pair_in + 0.01,
        "pair distance error {pair_sil} vs {pair_in}"
    );
    assert!(
        (dist_sil - dist_in).abs() < 0.1,
        "min distance {dist_sil} vs {dist_in}"
    );
    for (v, m) in in_process.vehicles.iter().enumerate() {
        let z_sil = sil["vehicles"][v]["z"]["max_abs_error"].as_f64().unwrap();
        println!(
            "vehicle {v}: max |z error| SIL {z_sil:.3} / in process {:.3} m",
            m.z.max_abs_error
        );
        // (Before the world applied each command only from its stamp on, a late world flew
        // commands before they were written: 0.1-1.3 m here.)
        assert!(
            z_sil < m.z.max_abs_error + 0.1,
            "vehicle {v}: max |z error| {z_sil} vs {}",
            m.z.max_abs_error
        );
    }
}

/// `flight command` against a flight started on the ground: a take-off before arming is
/// refused; arm and take-off are accepted; each vehicle climbs on the take-off ramp, becomes
/// Flying at 1 m, then flies the mission (which starts at that moment) at 2 m.
#[test]
fn ground_start_arms_takes_off_and_flies_the_mission() {
    let _flight = one_at_a_time();
    use std::time::{Duration, Instant};
    let dir: PathBuf =
        std::env::temp_dir().join(format!("quadswarm-sil-test-ground-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut child = Command::new(env!("CARGO_BIN_EXE_flight"))
        .current_dir(&root)
        .args(["sil", "--scenario", "sil_takeoff", "--ground-start"])
        .args(["--duration", "12", "--json", "--report-dir"])
        .arg(&dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("flight sil starts");
    let plan_path = dir.join("plan.json");
    let started = Instant::now();
    let epoch_ns = loop {
        if let Ok(text) = std::fs::read_to_string(&plan_path)
            && let Ok(plan) = serde_json::from_str::<Value>(&text)
        {
            break plan["epoch_ns"].as_u64().unwrap();
        }
        assert!(started.elapsed() < Duration::from_secs(30), "no plan.json");
        std::thread::sleep(Duration::from_millis(20));
    };
    let command = |what: &str, vehicle: usize| {
        Command::new(env!("CARGO_BIN_EXE_flight"))
            .current_dir(&root)
            .args(["command", what, "--vehicle", &vehicle.to_string(), "--plan"])
            .arg(&plan_path)
            .output()
            .expect("flight command runs")
    };
    // The observer calibrates at rest and takes its first fixes within the first second.
    while flight::rt::now_ns() < epoch_ns + 1_500_000_000 {
        std::thread::sleep(Duration::from_millis(10));
    }
    let early = command("takeoff", 0);
    assert!(
        !early.status.success(),
        "take-off while disarmed is refused"
    );
    for v in 0..3 {
        for what in ["arm", "takeoff"] {
            let out = command(what, v);
            assert!(
                out.status.success(),
                "vehicle {v} {what}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
    }
    assert!(child.wait().expect("flight sil ends").success());
    let text = std::fs::read_to_string(dir.join("outcome.json")).expect("outcome.json");
    let _ = std::fs::remove_dir_all(&dir);
    let outcome: Value = serde_json::from_str(&text).unwrap();
    const ARMED: u64 = 1;
    const TAKE_OFF: u64 = 2;
    let end = outcome["t"]
        .as_array()
        .unwrap()
        .last()
        .unwrap()
        .as_f64()
        .unwrap();
    for v in 0..3u64 {
        // The shutdown at the end (tasks stopping in turn) is not part of the flight.
        let modes: Vec<(u64, u64)> = transitions(&outcome)
            .iter()
            .filter(|t| t.0 == v && t.1 < end - 0.3)
            .map(|t| (t.2, t.3))
            .collect();
        assert_eq!(
            modes,
            vec![
                (ARMED, TRIGGER_COMMAND),
                (TAKE_OFF, TRIGGER_COMMAND),
                (FLYING, TRIGGER_COMMAND)
            ],
            "vehicle {v}: {:?}",
            transitions(&outcome)
        );
        let z: Vec<f64> = outcome["positions"][v as usize]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p[2].as_f64().unwrap())
            .collect();
        let peak = z.iter().cloned().fold(f64::MIN, f64::max);
        let last = *z.last().unwrap();
        assert!(z[0] < 0.05, "vehicle {v} starts on the ground: {}", z[0]);
        assert!((last - 2.0).abs() < 0.25, "vehicle {v} ends at z {last}");
        assert!(peak < 2.5, "vehicle {v} overshoots to {peak}");
        let m = &outcome["metrics"]["vehicles"][v as usize];
        assert!(
            m["max_impact_speed"].as_f64().unwrap_or(0.0) < 0.5,
            "vehicle {v}: {m}"
        );
    }
}

/// The plate carried by nine task processes in real time, its tethers' pull reaching the
/// vehicles only through the simulated IMU and the plant: it arrives within 0.10 m, no tether
/// goes slack after 1 s, its tilt error stays below 5°, and its final error is within 50 % +
/// 2 cm of the same scenario and seed flown in process.
#[test]
fn sil_payload_carries_the_plate_as_in_process() {
    let _flight = one_at_a_time();
    let outcome = fly_scenario("payload", "sil_payload", 30.0, &[]);
    let transport = &outcome["transport"];
    let final_sil = transport["final_error"]
        .as_f64()
        .expect("a payload outcome");
    let options = flight::SimOptions {
        no_log: true,
        ..flight::SimOptions::default()
    };
    let in_process =
        flight::run_scenario("sil_payload", &options, &mut |_| {}).expect("in process");
    let final_in = in_process.run.metrics.payload.unwrap().final_position_error;
    println!("payload final error SIL {final_sil:.3} / in process {final_in:.3} m; {transport}");
    assert!(final_sil <= 0.10, "{transport}");
    assert_eq!(transport["slack_events"].as_u64(), Some(0), "{transport}");
    assert!(
        transport["max_tilt_deg"].as_f64().unwrap() < 5.0,
        "{transport}"
    );
    assert_eq!(
        transport["ground_contacts"].as_u64(),
        Some(0),
        "{transport}"
    );
    assert!(
        final_sil <= 1.5 * final_in + 0.02,
        "SIL {final_sil} m against {final_in} m in process"
    );
}
