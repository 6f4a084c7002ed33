//! The payload carried on what a vehicle can know: IMU, UWB fixes, peers' packets and the
//! mission's payload model, with no simulator truth in the loop (thesis future work 2).

use flight::simulate::{fly, load_scenario};
use flight::{AgentTelemetry, SimVehicle};
use sim::{Autopilot, Measurement, Observation, Packet, Scenario, TransportBounds, TransportCheck};

/// What an autopilot was handed, step by step.
#[derive(Default)]
struct Seen {
    true_state: usize,
    known_force: usize,
    tether_plans: usize,
    steps: usize,
}

/// The flight stack's vehicle, with a record of every observation it was handed.
struct Spy {
    vehicle: SimVehicle,
    seen: Seen,
}

impl Autopilot for Spy {
    type Telemetry = AgentTelemetry;
    fn step(&mut self, observation: &Observation<'_>) -> (model::Pwm, AgentTelemetry) {
        self.seen.steps += 1;
        self.seen.true_state += usize::from(observation.state.is_some());
        self.seen.known_force += usize::from(observation.known_disturbance.is_some());
        self.seen.tether_plans += usize::from(observation.tether.is_some());
        self.vehicle.step(observation)
    }
    fn sense(&mut self, measurement: &Measurement) {
        self.vehicle.sense(measurement)
    }
    fn packet(&self) -> Option<Packet> {
        self.vehicle.packet()
    }
    fn formation_reference(&self) -> Option<[f64; 2]> {
        self.vehicle.formation_reference()
    }
}

fn scenario(name: &str, overrides: &[(&str, &str)]) -> Scenario {
    let overrides: Vec<(String, String)> = overrides
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    load_scenario(name, &overrides)
        .unwrap_or_else(|e| panic!("{name}: {e}"))
        .0
}

fn spied(scenario: &Scenario) -> Vec<Seen> {
    let (mut config, _) = flight::config::load_profile(&scenario.controller_profile).unwrap();
    config.rate_hz = scenario.controller_rate_hz;
    let mut spies: Vec<Spy> = scenario
        .vehicles
        .iter()
        .map(|v| Spy {
            vehicle: SimVehicle::new(
                flight::Agent::new(v.params, config).unwrap(),
                Default::default(),
            ),
            seen: Seen::default(),
        })
        .collect();
    sim::run(scenario, &mut spies, &mut |_| {}).unwrap();
    spies.into_iter().map(|s| s.seen).collect()
}

/// Every payload scenario in `scenarios/`.
fn payload_scenarios() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(sim::scenarios_dir())
        .unwrap()
        .filter_map(|e| {
            let path = e.ok()?.path();
            let text = std::fs::read_to_string(&path).ok()?;
            (path.extension()? == "toml" && text.contains("\n[payload]"))
                .then(|| path.file_stem()?.to_str().map(str::to_owned))?
        })
        .collect();
    names.sort();
    names
}

#[test]
fn no_payload_scenario_hands_its_autopilots_the_truth_unless_it_names_the_oracle() {
    let names = payload_scenarios();
    assert!(names.len() >= 10, "{names:?}");
    let mut on_estimates = 0;
    for name in &names {
        let s = scenario(name, &[("duration", "1.5")]);
        let oracle = s.payload.as_ref().unwrap().oracle;
        let feedforward = s.payload.as_ref().unwrap().feedforward;
        for (i, seen) in spied(&s).iter().enumerate() {
            assert_eq!(seen.steps, s.control_steps() + 1, "{name}");
            if oracle {
                // The named comparison: the truth, and the true tether forces with the
                // feed-forward; never the model's plan beside them.
                assert_eq!(seen.true_state, seen.steps, "{name}: vehicle {i}");
                let forces = if feedforward { seen.steps } else { 0 };
                assert_eq!(seen.known_force, forces, "{name}: vehicle {i}");
                assert_eq!(seen.tether_plans, 0, "{name}: vehicle {i}");
            } else {
                // Its own sensors and the mission's model: no state, no simulated force.
                assert_eq!(
                    seen.true_state, 0,
                    "{name}: vehicle {i} was handed the true state"
                );
                assert_eq!(
                    seen.known_force, 0,
                    "{name}: vehicle {i} was handed a true force"
                );
                assert_eq!(seen.tether_plans, seen.steps, "{name}: vehicle {i}");
            }
        }
        on_estimates += usize::from(!oracle);
    }
    assert!(
        on_estimates >= 6,
        "{on_estimates} payload scenarios fly on estimates"
    );
}

/// Each seed's run of `name`, judged against `bounds` and against the same bounds from t = 0.
fn check_seeds(
    name: &str,
    seeds: u64,
    bounds: TransportBounds,
) -> Vec<(TransportCheck, TransportCheck)> {
    (0..seeds)
        .map(|seed| {
            let s = scenario(name, &[("seed", &seed.to_string())]);
            let (config, _) = flight::config::load_profile(&s.controller_profile).unwrap();
            let (run, _) = fly(&s, config, &mut |_| {}).unwrap();
            let whole = TransportBounds {
                from: 0.0,
                ..bounds
            };
            (
                TransportCheck::of(&run, &s, bounds).unwrap(),
                TransportCheck::of(&run, &s, whole).unwrap(),
            )
        })
        .collect()
}

/// Asserts every bound of `bounds` on each of `name`'s seeds 0-9, and with `tilt_from_start` the
/// tilt bound from t = 0 as well.
fn assert_bounds_on_ten_seeds(name: &str, from: f64, tilt_from_start: bool) {
    let bounds = TransportBounds {
        from,
        ..TransportBounds::default()
    };
    for (seed, (check, whole)) in check_seeds(name, 10, bounds).iter().enumerate() {
        assert!(
            check.violations().is_empty(),
            "{name} seed {seed}: {:?} ({check:?})",
            check.violations()
        );
        if tilt_from_start {
            assert!(whole.max_tilt_deg < 5.0, "{name} seed {seed}: {whole:?}");
        }
    }
}

/// Transport on estimates, seeds 0-9, 30 s: the plate within 0.10 m of its target at the end,
/// tilt error below 5° throughout, no slack after 1 s, no ground contact, every altitude error
/// below 0.15 m and PWM headroom at least 5 % after 1 s, the vehicles at least 1 m apart.
#[test]
fn the_plate_is_carried_on_estimates_level_and_tilted() {
    assert_bounds_on_ten_seeds("payload_transport_sensors", 1.0, true);
    assert_bounds_on_ten_seeds("payload_transport_tilted_sensors", 1.0, true);
}

/// The flagship on estimates, seeds 0-9: the transport's bounds, and the vehicle that avoids
/// keeps r_obs (0.5 m) from the obstacle's centre.
#[test]
fn the_flagship_on_estimates_carries_the_plate_past_the_obstacle() {
    assert_bounds_on_ten_seeds("payload_obstacle_sensors", 1.0, true);
}

/// The plate 0.7 and 1.3 kg while the mission believes 1 kg, and gusts of σ 0.05 N: the same
/// bounds from t = 3 s, once the estimator has taken up the residual.
#[test]
fn the_plate_is_carried_on_estimates_with_a_wrong_mass_and_through_gusts() {
    for name in [
        "payload_light_sensors",
        "payload_heavy_sensors",
        "payload_gusts_sensors",
    ] {
        assert_bounds_on_ten_seeds(name, 3.0, false);
    }
}

/// A minute of flight: the plate's swing does not grow (before the accelerometer carried the
/// swing's pull, the level transport lost the plate between 30 and 60 s on every seed).
#[test]
fn a_minute_with_the_plate_on_estimates_stays_within_the_bounds() {
    for seed in 0..2 {
        let s = scenario(
            "payload_transport_sensors",
            &[("seed", &seed.to_string()), ("duration", "60")],
        );
        let (config, _) = flight::config::load_profile(&s.controller_profile).unwrap();
        let (run, _) = fly(&s, config, &mut |_| {}).unwrap();
        let check = TransportCheck::of(&run, &s, TransportBounds::default()).unwrap();
        assert!(
            check.violations().is_empty(),
            "seed {seed}: {:?} ({check:?})",
            check.violations()
        );
        let swing = run.payload.as_ref().unwrap().states.last().unwrap();
        assert!(
            swing.angular_velocity.norm() < 0.1,
            "seed {seed}: {swing:?}"
        );
    }
}

/// The named oracle comparison is a fair one: handed the true state and the true tether pull
/// (its 10 s mean, as the vehicles feed forward theirs), the flagship and the level transport
/// meet every bound the estimate runs meet (one seed: the truth has no noise). Fed the pull of
/// each step, the swing was pumped and the truth-fed flagship ended 0.36 m short
/// (`docs/deviations.md` T11).
#[test]
fn the_truth_fed_comparison_meets_the_bounds_of_the_runs_on_estimates() {
    for name in ["payload_obstacle_sensors", "payload_transport_sensors"] {
        let s = scenario(name, &[("payload.oracle", "true")]);
        assert!(s.feeds_true_tether_forces(), "{name}");
        let (config, _) = flight::config::load_profile(&s.controller_profile).unwrap();
        let (run, _) = fly(&s, config, &mut |_| {}).unwrap();
        let check = TransportCheck::of(&run, &s, TransportBounds::default()).unwrap();
        assert!(
            check.violations().is_empty(),
            "{name} in oracle mode: {:?} ({check:?})",
            check.violations()
        );
    }
}

/// `flight sim` with no scenario flies the flagship on estimates and says so; `--oracle` is its
/// truth-fed comparison and says that; `--oracle` on a scenario without a payload is refused.
#[test]
fn the_default_run_is_the_flagship_on_estimates_and_the_oracle_one_flag_away() {
    let sim = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_flight"))
            .arg("sim")
            .args(args)
            .args(["--no-log", "--quiet", "--set", "duration=2"])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned()
            + &String::from_utf8_lossy(&out.stderr);
        (out.status.code(), text)
    };
    let (code, text) = sim(&[]);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("payload_obstacle_sensors"), "{text}");
    assert!(text.contains("autopilots: on estimates"), "{text}");
    let (code, text) = sim(&["--oracle"]);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("autopilots: ORACLE"), "{text}");
    let (code, text) = sim(&["hover", "--oracle"]);
    assert_eq!(code, Some(2), "{text}");
    assert!(
        text.contains("--oracle") && text.contains("no [payload]"),
        "{text}"
    );
}
