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

/// The bounds on seeds 0-9: level and tilted transport (tilt from the start, the rest from
/// 1 s) and the 0.7 kg plate the mission believes is 1 kg (from 3 s), 30 s each.
#[test]
fn the_plate_is_carried_on_estimates_level_tilted_and_lighter_than_believed() {
    for (name, from) in [
        ("payload_transport_sensors", 1.0),
        ("payload_transport_tilted_sensors", 1.0),
        ("payload_light_sensors", 3.0),
    ] {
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
            if from <= 1.0 {
                assert!(whole.max_tilt_deg < 5.0, "{name} seed {seed}: {whole:?}");
            }
        }
    }
}

/// The flagship on estimates, as it flies today (docs/deviations.md T7): no slack, tilt below
/// 5°, no ground contact, PWM headroom and separation kept on seeds 0-9, but the vehicle that
/// avoids passes 0.35-0.38 m from the obstacle's centre (r_obs 0.5 m; truth-fed 0.48 m), the
/// plate ends 0.16-0.22 m off after 30 s and one seed's altitude error reaches 0.152 m. Pinned
/// as measured, so that a regression shows; the README keeps the truth-fed flagship as its
/// default until every bound holds.
#[test]
fn the_flagship_on_estimates_carries_the_plate_past_the_obstacle() {
    for (seed, (check, _)) in
        check_seeds("payload_obstacle_sensors", 10, TransportBounds::default())
            .iter()
            .enumerate()
    {
        assert!(check.max_tilt_deg < 5.0, "seed {seed}: {check:?}");
        assert_eq!(check.slack_events, 0, "seed {seed}: {check:?}");
        assert_eq!(check.ground_contacts, 0, "seed {seed}: {check:?}");
        assert!(check.min_pwm_headroom >= 5.0, "seed {seed}: {check:?}");
        assert!(
            check.min_separation.unwrap() >= 1.0,
            "seed {seed}: {check:?}"
        );
        assert!(check.max_altitude_error < 0.2, "seed {seed}: {check:?}");
        assert!(check.final_error < 0.3, "seed {seed}: {check:?}");
        assert!(check.obstacle.unwrap().0 > 0.3, "seed {seed}: {check:?}");
    }
}
