//! The tethered payload in the closed loop (thesis 3.1.2 and future-work item 2): hover in the flat and tilted
//! configurations, transport 3 m level and tilted, with and without the tension feed-forward.

use flight::{SimOptions, SimOutcome, run_scenario};

fn fly(scenario: &str, overrides: &[(&str, &str)]) -> SimOutcome {
    let options = SimOptions {
        no_log: true,
        overrides: overrides
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect(),
        ..SimOptions::default()
    };
    run_scenario(scenario, &options, &mut |_| {}).unwrap_or_else(|e| panic!("{scenario}: {e}"))
}

/// Every PWM command inside [0, 100] %, as commanded (before the plant clamps it).
fn assert_pwm_in_range(outcome: &SimOutcome) {
    for (i, trace) in outcome.run.vehicles.iter().enumerate() {
        assert_eq!(trace.out_of_range_commands, 0, "vehicle {i}");
        for pwm in &trace.commanded_pwm {
            assert!(
                pwm.iter().all(|v| (0.0..=100.0).contains(v)),
                "vehicle {i}: {pwm}"
            );
        }
    }
}

/// RMS over vehicles and samples of the distance between each vehicle and its reference after
/// `from` seconds \[m\].
fn tracking_error_rms(outcome: &SimOutcome, from: f64) -> f64 {
    let run = &outcome.run;
    let mut sum = 0.0;
    let mut count = 0usize;
    for trace in &run.vehicles {
        for ((x, r), &t) in trace.states.iter().zip(&trace.references).zip(&run.t) {
            if t >= from {
                sum += (x.fixed_rows::<3>(0) - r.position).norm_squared();
                count += 1;
            }
        }
    }
    (sum / count as f64).sqrt()
}

#[test]
fn hovering_agents_carry_a_third_of_the_plate_each_flat_and_tilted() {
    for scenario in ["payload_hover", "payload_hover_tilted"] {
        let outcome = fly(scenario, &[]);
        let payload = outcome.run.payload.as_ref().expect("payload trace");
        let m = outcome.run.metrics.payload.expect("payload metrics");
        // Equal-tension configuration: 3.27 N per tether for 1 kg, ± 2 %, at the end.
        for (i, series) in payload.tensions.iter().enumerate() {
            let last = *series.last().unwrap();
            assert!(
                (last - 3.27).abs() < 0.02 * 3.27,
                "{scenario}: tether {i} {last} N"
            );
        }
        assert_eq!(m.slack_events, 0, "{scenario}");
        assert!(m.max_position_error < 0.02, "{scenario}: {m:?}");
        assert!(m.max_orientation_error_deg < 1.0, "{scenario}: {m:?}");
        assert_pwm_in_range(&outcome);
    }
}

#[test]
fn transport_brings_the_payload_to_its_target_level_and_tilted() {
    for scenario in ["payload_transport", "payload_transport_tilted"] {
        let outcome = fly(scenario, &[]);
        let m = outcome.run.metrics.payload.expect("payload metrics");
        assert!(m.final_position_error < 0.1, "{scenario}: {m:?}");
        assert!(m.arrival_time.is_some(), "{scenario}: {m:?}");
        assert!(m.max_tilt_error_deg < 5.0, "{scenario}: {m:?}");
        assert!(m.max_orientation_error_deg < 5.0, "{scenario}: {m:?}");
        assert_eq!(m.slack_events, 0, "{scenario}: a tether went slack");
        assert!(m.min_tension > 0.5, "{scenario}: {m:?}");
        assert_pwm_in_range(&outcome);
        let min_distance = outcome.run.metrics.min_distance.unwrap();
        assert!(
            min_distance > 3.0,
            "{scenario}: vehicles {min_distance} m apart"
        );
    }
}

#[test]
fn tension_feedforward_reduces_the_agents_tracking_error() {
    let with = fly("payload_transport", &[("payload.feedforward", "true")]);
    let without = fly("payload_transport", &[("payload.feedforward", "false")]);
    let (e_with, e_without) = (
        tracking_error_rms(&with, 0.0),
        tracking_error_rms(&without, 0.0),
    );
    // Altitude: the unknown pull of 3.27 N per agent sags it until the integrator catches up.
    let dip = |o: &SimOutcome| {
        o.run
            .metrics
            .vehicles
            .iter()
            .map(|v| v.z.max_abs_error)
            .fold(0.0, f64::max)
    };
    eprintln!(
        "tracking rms {e_with:.4} (feed-forward) vs {e_without:.4} m; altitude error {:.4} vs {:.4} m",
        dip(&with),
        dip(&without)
    );
    assert!(
        dip(&with) < 0.5 * dip(&without),
        "{} vs {}",
        dip(&with),
        dip(&without)
    );
    let slack = |o: &SimOutcome| o.run.metrics.payload.unwrap().slack_events;
    assert!(slack(&with) <= slack(&without));
    assert!(e_with < e_without, "{e_with} vs {e_without}");
}
