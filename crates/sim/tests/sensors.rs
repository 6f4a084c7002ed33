//! Simulated sensors reach the autopilot at their rates, deterministically.

use model::{Params, Pwm};
use sim::{Autopilot, Measurement, Observation, Scenario};

const SCENARIO: &str = r#"
name = "sensed_hover"
duration = 2.0
seed = 11
[[vehicles]]
initial_position = [0.0, 0.0, 1.0]
[[vehicles.references]]
t = 0.0
position = [0.0, 0.0, 1.0]
[sensors.imu]
[sensors.uwb]
dropout_probability = 0.1
"#;

/// Holds hover PWM and records what it senses.
#[derive(Default)]
struct Recorder {
    imu: Vec<(f64, f64)>,
    fixes: Vec<f64>,
}

impl Autopilot for Recorder {
    type Telemetry = ();
    fn step(&mut self, _: &Observation<'_>) -> (Pwm, ()) {
        (Pwm::repeat(Params::default().hover_pwm()), ())
    }
    fn sense(&mut self, measurement: &Measurement) {
        match measurement {
            Measurement::Imu(s) => self.imu.push((s.t, s.accel.z)),
            Measurement::Ranges(r) => {
                assert_eq!(r.count, 4);
                self.fixes.push(r.ranges[0]);
            }
        }
    }
}

#[test]
fn imu_at_100_hz_and_uwb_at_10_hz_with_dropouts() {
    let scenario = Scenario::from_toml_str(SCENARIO).unwrap();
    let mut autopilots = [Recorder::default()];
    let run = sim::run(&scenario, &mut autopilots, &mut |_| {}).unwrap();
    let recorder = &autopilots[0];
    assert_eq!(recorder.imu.len(), 200);
    assert_eq!(run.vehicles[0].imu_samples, 200);
    assert!((recorder.imu[0].0 - 0.01).abs() < 1e-12);
    // Hovering: the accelerometer reads about +g along body z.
    let mean_az = recorder.imu.iter().map(|s| s.1).sum::<f64>() / 200.0;
    assert!((mean_az - 9.81).abs() < 0.01, "{mean_az}");
    assert!(
        recorder.fixes.len() < 20 && recorder.fixes.len() >= 12,
        "{} fixes",
        recorder.fixes.len()
    );
    assert_eq!(run.vehicles[0].range_fixes, recorder.fixes.len());

    let mut again = [Recorder::default()];
    sim::run(&scenario, &mut again, &mut |_| {}).unwrap();
    assert_eq!(again[0].imu, recorder.imu);
    assert_eq!(again[0].fixes, recorder.fixes);
}

#[test]
fn sensor_settings_are_validated_naming_the_field() {
    let err = Scenario::from_toml_str(
        &SCENARIO.replace("[sensors.imu]", "[sensors.imu]\nrate_hz = 300.0"),
    )
    .unwrap_err();
    assert!(err.to_string().contains("sensors.imu.rate_hz"), "{err}");
    let err = Scenario::from_toml_str(
        &SCENARIO.replace("[sensors.imu]", "[sensors.imu]\ngyro_nois = 1.0"),
    )
    .unwrap_err();
    assert!(err.to_string().contains("gyro_nois"), "{err}");
}
