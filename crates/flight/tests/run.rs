//! `flight run --config` on a machine without the vehicle's I²C devices: the hardware task
//! refuses with the bus it could not open, the supervisor stops the other tasks, and the run
//! fails — the motors were never driven.

use std::path::Path;
use std::process::Command;

#[test]
fn a_missing_i2c_bus_stops_the_vehicle_with_an_error_naming_it() {
    let dir = std::env::temp_dir().join(format!("quadswarm-run-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("swarm.key"), "cd".repeat(32)).unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let config = format!(
        "vehicle = 0\nmission = {:?}\nkey_file = {:?}\nduration = 5.0\nreport_dir = {:?}\n\
         [network]\nlisten = \"127.0.0.1:0\"\n\
         vehicles = [\"127.0.0.1:1\", \"127.0.0.1:2\", \"127.0.0.1:3\"]\n\
         [hardware]\ni2c_bus = \"/dev/i2c-quadswarm-test\"\n",
        root.join("scenarios/sil_formation.toml"),
        dir.join("swarm.key"),
        dir.join("out"),
    );
    std::fs::write(dir.join("vehicle.toml"), config).unwrap();
    let started = std::time::Instant::now();
    let out = Command::new(env!("CARGO_BIN_EXE_flight"))
        .current_dir(&root)
        .args(["run", "--config"])
        .arg(dir.join("vehicle.toml"))
        .output()
        .expect("flight run runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(!out.status.success(), "{stdout}\n{stderr}");
    assert!(
        stderr.contains("/dev/i2c-quadswarm-test") && stderr.contains("I²C bus"),
        "{stderr}"
    );
    assert!(stdout.contains("hardware: exit 1"), "{stdout}");
    // The others were stopped at once, not at the end of the 5 s flight.
    assert!(
        started.elapsed().as_secs_f64() < 4.5,
        "{:?}",
        started.elapsed()
    );
    // The plan for `flight command` is where the configuration said.
    let plan: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("out/plan.json")).unwrap()).unwrap();
    assert_eq!(plan["ground_start"], true);
    assert_eq!(plan["hardware"]["i2c_bus"], "/dev/i2c-quadswarm-test");
    let _ = std::fs::remove_dir_all(&dir);
}
