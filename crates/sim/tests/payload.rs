//! The `[payload]` table of scenarios: derivation of the vehicles from the payload's inverse
//! kinematics, and refusal of impossible payloads before a run starts.

use sim::{Scenario, SimError};

const HOVER: &str = r#"
name = "t"
duration = 1.0
[payload]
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
        Err(e @ SimError::Invalid { .. }) => (e.field().unwrap().to_string(), e.to_string()),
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
