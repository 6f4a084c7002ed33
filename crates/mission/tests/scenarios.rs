//! Scenario loading, validation and overrides.

use mission::{MissionError, Scenario, list_scenarios, scenarios_dir};

const SHIPPED: [&str; 6] = [
    "disturbance_feedforward",
    "disturbance_no_feedforward",
    "hover",
    "x_step",
    "y_step",
    "yaw_step",
];

#[test]
fn every_shipped_scenario_loads() {
    let list = list_scenarios();
    for (name, description, path) in &list {
        assert!(!description.starts_with("invalid"), "{name}: {description}");
        assert_eq!(
            path.file_stem().unwrap().to_str().unwrap(),
            name,
            "file name = scenario name"
        );
        Scenario::load(path).unwrap();
    }
    for name in SHIPPED {
        assert!(list.iter().any(|(n, _, _)| n == name), "{name} missing");
    }
}

#[test]
fn shipped_scenarios_say_what_the_brief_says() {
    let load = |n: &str| Scenario::load(scenarios_dir().join(format!("{n}.toml"))).unwrap();
    let hover = load("hover");
    assert_eq!(hover.vehicles[0].initial_position.z, 1.5);
    assert_eq!(hover.vehicles[0].references[0].reference.position.z, 2.0);
    assert_eq!(hover.duration, 6.0);
    let x = load("x_step");
    assert_eq!(x.reference_at(0, 0.99).position.x, 0.0);
    assert_eq!(x.reference_at(0, 1.0).position.x, 1.0);
    assert_eq!(x.plant_steps_per_control(), 10);
    assert_eq!(x.control_steps(), 240);
    assert_eq!(x.controller_profile, "sim");
    let y = load("y_step");
    assert_eq!(y.reference_at(0, 2.0).position.y, 1.0);
    let yaw = load("yaw_step");
    assert!((yaw.reference_at(0, 2.0).yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
    let ff = load("disturbance_feedforward");
    let no = load("disturbance_no_feedforward");
    assert_eq!(ff.duration, 10.0);
    assert_eq!(
        ff.known_disturbance_at(0, 3.0),
        Some(nalgebra::Vector3::new(0.5, 0.0, 0.0))
    );
    assert_eq!(no.known_disturbance_at(0, 3.0), None);
    assert_eq!(
        no.disturbance_at(0, 3.0),
        nalgebra::Vector3::new(0.5, 0.0, 0.0)
    );
}

const BASE: &str = r#"
name = "t"
duration = 2.0
[plant]
rate_hz = 400.0
[controller]
rate_hz = 40.0
[[vehicles]]
initial_position = [0.0, 0.0, 2.0]
[[vehicles.references]]
t = 0.0
position = [0.0, 0.0, 2.0]
[[vehicles.references]]
t = 1.0
position = [1.0, 0.0, 2.0]
[[disturbances]]
vehicle = 0
force = [0.5, 0.0, 0.0]
"#;

fn field_of(text: &str) -> String {
    match Scenario::from_toml_str(text) {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => {
            let msg = e.to_string();
            let field = e
                .field()
                .unwrap_or_else(|| panic!("no field in {msg}"))
                .to_string();
            assert!(msg.contains(&field), "{msg}");
            field
        }
    }
}

#[test]
fn base_is_valid() {
    let s = Scenario::from_toml_str(BASE).unwrap();
    assert_eq!(s.plant_rate_hz, 400.0);
    assert_eq!(s.motor_time_constant, 0.0);
    assert_eq!(s.disturbances[0].end, f64::INFINITY);
    assert!(!s.disturbances[0].feedforward);
}

#[test]
fn unknown_keys_are_named_by_path() {
    assert_eq!(field_of(&format!("colour = 1\n{BASE}")), "colour");
    assert_eq!(
        field_of(&BASE.replace("rate_hz = 400.0", "rate = 400.0")),
        "plant.rate"
    );
    assert_eq!(
        field_of(&BASE.replace("t = 1.0\nposition", "t = 1.0\npositon")),
        "vehicles[0].references[1].positon"
    );
    assert_eq!(
        field_of(&BASE.replace(
            "[[vehicles.references]]\nt = 0.0",
            "[vehicles.params]\nmasss = 1.0\n[[vehicles.references]]\nt = 0.0"
        )),
        "vehicles[0].params.masss"
    );
}

#[test]
fn nan_values_are_named() {
    assert_eq!(
        field_of(&BASE.replace("duration = 2.0", "duration = nan")),
        "duration"
    );
    assert_eq!(
        field_of(&BASE.replace("position = [1.0, 0.0, 2.0]", "position = [1.0, nan, 2.0]")),
        "vehicles[0].references[1].position"
    );
    assert_eq!(
        field_of(&BASE.replace("force = [0.5, 0.0, 0.0]", "force = [0.5, inf, 0.0]")),
        "disturbances[0].force"
    );
}

#[test]
fn impossible_requests_are_named() {
    let cases = [
        (
            "position = [1.0, 0.0, 2.0]",
            "position = [1.0, 0.0, -0.1]",
            "vehicles[0].references[1].position",
        ),
        (
            "initial_position = [0.0, 0.0, 2.0]",
            "initial_position = [0.0, 0.0, -1.0]",
            "vehicles[0].initial_position",
        ),
        ("duration = 2.0", "duration = 0.0", "duration"),
        ("rate_hz = 400.0", "rate_hz = 410.0", "plant.rate_hz"),
        ("rate_hz = 400.0", "rate_hz = 20.0", "plant.rate_hz"),
        ("rate_hz = 40.0", "rate_hz = -40.0", "controller.rate_hz"),
        ("t = 1.0", "t = 0.0", "vehicles[0].references[1].t"),
        ("t = 0.0", "t = 0.5", "vehicles[0].references[0].t"),
        ("vehicle = 0", "vehicle = 1", "disturbances[0].vehicle"),
        (
            "rate_hz = 400.0",
            "rate_hz = 400.0\nmotor_time_constant = -0.01",
            "plant.motor_time_constant",
        ),
        (
            "force = [0.5, 0.0, 0.0]",
            "force = [0.5, 0.0, 0.0]\nstart = 2.0\nend = 1.0",
            "disturbances[0].end",
        ),
    ];
    for (from, to, field) in cases {
        let text = BASE.replacen(from, to, 1);
        assert_ne!(text, BASE);
        assert_eq!(field_of(&text), field, "{to}");
    }
}

#[test]
fn zero_vehicles_are_refused() {
    let text = "name = \"empty\"\nduration = 1.0\n";
    assert_eq!(field_of(text), "vehicles");
}

#[test]
fn invalid_params_are_named() {
    let text = BASE.replacen(
        "[[vehicles.references]]",
        "[vehicles.params]\nmass = -1.0\n[[vehicles.references]]",
        1,
    );
    assert_eq!(field_of(&text), "vehicles[0].params.mass");
}

#[test]
fn syntax_and_type_errors_are_parse_errors() {
    assert!(matches!(
        Scenario::from_toml_str("name = "),
        Err(MissionError::Parse { .. })
    ));
    let err = Scenario::from_toml_str(&BASE.replace("duration = 2.0", "duration = \"long\""))
        .unwrap_err();
    assert!(matches!(err, MissionError::Parse { .. }), "{err}");
    assert!(err.to_string().contains("duration"), "{err}");
}

#[test]
fn overrides_apply_before_validation() {
    let path = scenarios_dir().join("x_step.toml");
    let s = Scenario::load_with_overrides(
        &path,
        &[
            ("plant.rate_hz", "800"),
            ("duration", "3"),
            ("controller_profile", "flight"),
            ("vehicles[0].initial_position", "[0.5, 0.0, 1.0]"),
            ("vehicles.0.references.1.t", "2.0"),
            ("vehicles[0].params.mass", "0.45"),
            ("plant.motor_time_constant", "0.02"),
        ],
    )
    .unwrap();
    assert_eq!(s.plant_rate_hz, 800.0);
    assert_eq!(s.duration, 3.0);
    assert_eq!(s.controller_profile, "flight");
    assert_eq!(s.vehicles[0].initial_position.x, 0.5);
    assert_eq!(s.vehicles[0].references[1].t, 2.0);
    assert_eq!(s.vehicles[0].params.mass, 0.45);
    assert_eq!(s.motor_time_constant, 0.02);
    assert_eq!(s.plant_steps_per_control(), 20);
}

#[test]
fn bad_overrides_are_refused() {
    let path = scenarios_dir().join("x_step.toml");
    let field = |key: &str, value: &str| {
        Scenario::load_with_overrides(&path, &[(key, value)])
            .unwrap_err()
            .field()
            .map(str::to_string)
    };
    assert_eq!(
        field("plant.rte_hz", "800").as_deref(),
        Some("plant.rte_hz")
    );
    assert_eq!(field("speed", "1").as_deref(), Some("speed"));
    assert_eq!(
        field("vehicles[3].initial_yaw", "1").as_deref(),
        Some("vehicles[3]")
    );
    assert_eq!(
        field("vehicles[0].params.masss", "1").as_deref(),
        Some("vehicles[0].params.masss")
    );
    assert_eq!(field("plant", "1").as_deref(), Some("plant"));
    // Valid path, invalid value: validation names it.
    assert_eq!(
        field("plant.rate_hz", "410").as_deref(),
        Some("plant.rate_hz")
    );
    assert_eq!(field("duration", "nan").as_deref(), Some("duration"));
    // Runs that would not fit in memory (every control step is kept): 2.5e7 s of x_step is
    // 1e9 control steps; 1e5 s at 400 Hz is 4e7 plant steps. An hour is fine.
    assert_eq!(field("duration", "2.5e7").as_deref(), Some("duration"));
    assert_eq!(field("duration", "1e5").as_deref(), Some("duration"));
    assert!(Scenario::load_with_overrides(&path, &[("duration", "3600")]).is_ok());
}

#[test]
fn missing_file_is_an_io_error() {
    let err = Scenario::load(scenarios_dir().join("no_such_scenario.toml")).unwrap_err();
    assert!(matches!(err, MissionError::Io { .. }), "{err}");
}

#[test]
fn validate_checks_scenarios_built_in_code() {
    let mut s = Scenario::from_toml_str(BASE).unwrap();
    s.validate().unwrap();
    s.vehicles.clear();
    assert_eq!(s.validate().unwrap_err().field(), Some("vehicles"));
}
