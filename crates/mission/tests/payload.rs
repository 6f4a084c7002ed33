//! The `[payload]` table of scenarios: derivation of the vehicles from the payload's inverse
//! kinematics, and refusal of impossible payloads before a run starts.

use mission::{MissionError, Scenario};

const HOVER: &str = r#"
name = "t"
duration = 1.0
[payload]
oracle = true
initial_position = [0.0, 0.0, 1.0]
[[payload.references]]
t = 0.0
position = [0.0, 0.0, 1.0]
[[payload.references]]
t = 0.5
position = [3.0, 0.0, 1.0]
[[vehicles]]
[[vehicles]]
[[vehicles]]
"#;

fn invalid(text: &str, overrides: &[(&str, &str)]) -> (String, String) {
    match Scenario::from_toml_str_with_overrides(text, overrides) {
        Err(e @ MissionError::Invalid { .. }) => (e.field().unwrap().to_string(), e.to_string()),
        Err(e) => panic!("expected an invalid field, got {e}"),
        Ok(_) => panic!("accepted {overrides:?}"),
    }
}

#[test]
fn vehicles_references_and_formation_come_from_the_payload() {
    let s = Scenario::from_toml_str(HOVER).unwrap();
    let p = s.payload.as_ref().unwrap();
    let attach = p.body.attachment_points(&p.initial_pose);
    for (v, a) in s.vehicles.iter().zip(&attach) {
        // Equal tension: each agent 1 m right above its attachment point.
        assert!((v.initial_position - (a + nalgebra::Vector3::z())).norm() < 1e-6);
        assert_eq!(v.references.len(), 2);
        assert!((v.references[1].reference.position.x - v.initial_position.x - 3.0).abs() < 1e-6);
    }
    let d = s.coordination.formation.as_ref().unwrap();
    for (i, j) in [(0, 1), (0, 2), (1, 2)] {
        assert!((d[i][j] - 3.4641).abs() < 1e-3, "{d:?}");
    }
}

#[test]
fn tethers_shorter_than_the_geometry_needs_are_refused() {
    let text = HOVER.replace("[[vehicles]]\n[[vehicles]]\n[[vehicles]]", "");
    // Explicit vehicles 1.5 m above their attachment points on 1 m tethers.
    let text = text
        + r#"
[[vehicles]]
initial_position = [-1.7321, -1.0, 2.5]
[[vehicles]]
initial_position = [1.7321, -1.0, 2.0]
[[vehicles]]
initial_position = [0.0, 2.0, 2.0]
"#;
    let (field, message) = invalid(&text, &[]);
    assert_eq!(field, "payload.tether_lengths");
    assert!(
        message.contains("tether 0") && message.contains("shorter"),
        "{message}"
    );
}

#[test]
fn a_payload_too_heavy_for_the_thrust_is_refused() {
    let (field, message) = invalid(HOVER, &[("payload.mass", "6.0")]);
    assert_eq!(field, "payload.mass");
    assert!(
        message.contains("too heavy") && message.contains("vehicle"),
        "{message}"
    );
}

#[test]
fn inconsistent_payload_tables_name_the_field() {
    let (field, _) = invalid(
        HOVER,
        &[("payload.attachments", "[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]")],
    );
    assert_eq!(field, "payload.attachments");
    let (field, _) = invalid(HOVER, &[("payload.mass", "nan")]);
    assert_eq!(field, "payload");
    let (field, _) = invalid(HOVER, &[("payload.solver_iterations", "0")]);
    assert_eq!(field, "payload.solver_iterations");
    let (field, _) = invalid(HOVER, &[("payload.initial_position", "[0.0, 0.0, -0.5]")]);
    assert_eq!(field, "payload.initial_position");
    let (field, _) = invalid(HOVER, &[("payload.references[1].t", "0.0")]);
    assert_eq!(field, "payload.references[1].t");
    let (field, message) = invalid(HOVER, &[("payload.no_such_key", "1")]);
    assert_eq!(field, "payload.no_such_key");
    assert!(message.contains("unknown key"));
    // Without a payload, a vehicle needs its initial position.
    let (field, _) = invalid(
        "name = \"t\"\nduration = 1.0\n[[vehicles]]\n[[vehicles.references]]\nt = 0.0\nposition = [0.0, 0.0, 1.0]\n",
        &[],
    );
    assert_eq!(field, "vehicles[0].initial_position");
}

/// The same hover on the vehicles' own sensors: no oracle.
fn on_sensors() -> String {
    HOVER.replace("oracle = true\n", "")
        + "[sensors.imu]\naccel_range_g = 8.0\n[sensors.uwb]\nrate_hz = 50.0\n"
}

#[test]
fn a_payload_without_sensors_must_name_the_oracle() {
    let text = HOVER.replace("oracle = true\n", "");
    let (field, message) = invalid(&text, &[]);
    assert_eq!(field, "payload.oracle");
    assert!(message.contains("true state"), "{message}");
    let s = Scenario::from_toml_str(&on_sensors()).unwrap();
    assert!(!s.feeds_true_state() && !s.feeds_true_tether_forces());
    let oracle =
        Scenario::from_toml_str_with_overrides(&on_sensors(), &[("payload.oracle", "true")])
            .unwrap();
    assert!(oracle.feeds_true_state() && oracle.feeds_true_tether_forces());
    // Without the model feed-forward the oracle hands the true state only.
    let state_only =
        Scenario::from_toml_str_with_overrides(HOVER, &[("payload.feedforward", "false")]).unwrap();
    assert!(state_only.feeds_true_state() && !state_only.feeds_true_tether_forces());
}

#[test]
fn the_tether_plan_carries_the_mission_mass_not_the_simulated_one() {
    let light = Scenario::from_toml_str_with_overrides(
        &on_sensors(),
        &[("payload.mass", "0.7"), ("payload.mission_mass", "1.0")],
    )
    .unwrap();
    assert_eq!(light.payload.as_ref().unwrap().body.mass, 0.7);
    for i in 0..3 {
        for t in [0.0, 0.7] {
            let plan = light
                .tether_plan_at(i, t)
                .expect("a plan with the model feed-forward");
            // Vertical tethers, a third of the believed 1 kg each: 3.27 N down.
            let force = plan.force();
            assert!(
                (force - nalgebra::Vector3::new(0.0, 0.0, -9.81 / 3.0)).norm() < 1e-3,
                "{force}"
            );
        }
    }
    // The oracle's forces are the simulator's: no plan is handed out.
    let oracle =
        Scenario::from_toml_str_with_overrides(&on_sensors(), &[("payload.oracle", "true")])
            .unwrap();
    assert!(oracle.tether_plan_at(0, 0.0).is_none());
}

#[test]
fn bad_payload_beliefs_and_sensor_settings_are_refused_by_name() {
    let text = on_sensors();
    for mass in ["0.0", "-1.0", "nan"] {
        let (field, message) = invalid(&text, &[("payload.mission_mass", mass)]);
        assert_eq!(field, "payload.mission_mass", "{mass}: {message}");
    }
    for range in ["3.0", "0.0", "32.0"] {
        let (field, message) = invalid(&text, &[("sensors.imu.accel_range_g", range)]);
        assert_eq!(field, "sensors.imu.accel_range_g", "{range}: {message}");
        assert!(message.contains("±8"), "{message}");
    }
    // A planned pose the tethers cannot hold: the plate turned on edge puts its attachment
    // points below the ground.
    let (field, message) = invalid(
        &text,
        &[
            ("payload.references[1].attitude", "[1.4, 0.0, 0.0]"),
            ("payload.references[1].position", "[3.0, 0.0, 0.5]"),
        ],
    );
    assert_eq!(field, "payload.references[1]", "{message}");
    assert!(message.contains("cannot hold"), "{message}");
}
