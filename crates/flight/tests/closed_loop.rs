//! Closed loop on the nonlinear plant with the shipped simulation profile: the step,
//! formation and avoidance scenarios and their bounds (thesis 4.1.1).

use flight::{SimOptions, SimOutcome, run_scenario};
use sim::VehicleMetrics;

fn fly(scenario: &str, options: SimOptions) -> SimOutcome {
    let options = SimOptions {
        no_log: true,
        ..options
    };
    run_scenario(scenario, &options, &mut |_| {}).unwrap_or_else(|e| panic!("{scenario}: {e}"))
}

fn metrics(outcome: &SimOutcome) -> &VehicleMetrics {
    &outcome.run.metrics.vehicles[0]
}

/// PWM inside [0, 100] % and commanded angles (MPC input + feed-forward) inside the ±10° box.
fn assert_bounded(outcome: &SimOutcome) {
    let tilt = 10f64.to_radians() + 1e-9;
    for trace in &outcome.run.vehicles {
        assert_eq!(
            trace.out_of_range_commands, 0,
            "{}: PWM commands outside the range",
            outcome.scenario.name
        );
        for (pwm, tel) in trace.pwm.iter().zip(&trace.telemetry) {
            assert!(pwm.iter().all(|v| (0.0..=100.0).contains(v)));
            let angles = tel.output.position_input + tel.output.feedforward;
            assert!(
                angles.amax() <= tilt,
                "{}: angle reference {angles} outside the box",
                outcome.scenario.name
            );
            assert!(tel.output.valid);
        }
    }
}

#[test]
fn hover_reaches_2_m_from_1_5_m() {
    let out = fly("hover", SimOptions::default());
    assert_bounded(&out);
    let trace = &out.run.vehicles[0];
    for (t, x) in out.run.t.iter().zip(&trace.states) {
        if *t >= 3.0 {
            assert!((x[2] - 2.0).abs() < 0.02, "z = {} at t = {t}", x[2]);
        }
    }
}

#[test]
fn one_metre_steps_in_x_and_y_settle_fast_without_overshoot() {
    for (scenario, axis) in [("x_step", 0), ("y_step", 1)] {
        let out = fly(scenario, SimOptions::default());
        assert_bounded(&out);
        let m = metrics(&out);
        let a = if axis == 0 { &m.x } else { &m.y };
        let settling = a.settling_time.expect("settles");
        assert!(settling < 3.0, "{scenario}: settling time {settling} s");
        assert!(
            a.overshoot.unwrap() < 10.0,
            "{scenario}: overshoot {:?} %",
            a.overshoot
        );
        assert!(
            m.altitude_dip.unwrap() < 0.05,
            "{scenario}: altitude dip {:?}",
            m.altitude_dip
        );
    }
}

#[test]
fn table_4_1_weights_overshoot_a_one_metre_step() {
    // Why the shipped profile departs from Table 4.1 (docs/deviations.md, C1).
    let out = fly(
        "x_step",
        SimOptions {
            profile: Some("table4_1".into()),
            ..SimOptions::default()
        },
    );
    assert_bounded(&out);
    assert!(metrics(&out).x.overshoot.unwrap() > 10.0);
}

#[test]
fn yaw_step_holds_position() {
    let out = fly("yaw_step", SimOptions::default());
    assert_bounded(&out);
    let m = metrics(&out);
    assert!(
        m.max_horizontal_error < 0.1,
        "position deviation {}",
        m.max_horizontal_error
    );
    assert!(m.yaw.steady_state_error < 0.01);
}

#[test]
fn constant_push_is_rejected_by_the_feedforward() {
    let with = fly("disturbance_feedforward", SimOptions::default());
    let without = fly("disturbance_no_feedforward", SimOptions::default());
    assert_bounded(&with);
    assert_bounded(&without);
    let (e_with, e_without) = (
        metrics(&with).x.steady_state_error,
        metrics(&without).x.steady_state_error,
    );
    assert!(e_with < 0.01, "with feed-forward: {e_with} m");
    assert!(
        e_without > 5.0 * e_with && e_without > 0.005,
        "without: {e_without} m, with: {e_with} m"
    );
}

/// Three quadcopters carrying the payload in formation past an obstacle: the plate at its
/// target, taut, level within 5°, the obstacle's r_obs kept; each vehicle within `own_target`
/// of its own target at the end, and the vehicles at least `separation` apart.
fn assert_carries_the_plate_past_the_obstacle(out: &SimOutcome, own_target: f64, separation: f64) {
    assert_bounded(out);
    assert_eq!(out.run.vehicles.len(), 3);
    for m in &out.run.metrics.vehicles {
        assert!(
            m.x.steady_state_error < own_target
                && m.y.steady_state_error < own_target
                && m.yaw.steady_state_error < 0.02,
            "{m:?}"
        );
        assert_eq!(m.ground_contacts, 0);
    }
    let closest = out.run.metrics.min_inter_vehicle_distance.unwrap();
    assert!(closest > separation, "{closest} m");
    let payload = out
        .run
        .metrics
        .payload
        .as_ref()
        .expect("the flagship carries the payload");
    assert!(payload.final_position_error < 0.1, "{payload:?}");
    assert_eq!(payload.slack_events, 0);
    assert!(payload.max_tilt_error_deg < 5.0, "{payload:?}");
    let obstacle = out.run.metrics.min_obstacle_distance.unwrap();
    assert!(
        obstacle >= out.scenario.coordination.planner.r_obs,
        "{obstacle}"
    );
}

/// The flagship (the README's default run) flies on the vehicles' own estimates. The plate
/// ends on its target; the vehicles, which give way to the plate's pull (the accelerometer's
/// part of the feed-forward is slow, docs/deviations.md T7), end within 0.2 m of their own;
/// the formation, 3.46 m a side, closes to 2.87 m while one vehicle goes round the obstacle.
#[test]
fn flagship_scenario_flies_three_vehicles_within_bounds() {
    let out = fly(flight::FLAGSHIP_SCENARIO, SimOptions::default());
    assert!(!out.scenario.feeds_true_state() && !out.scenario.feeds_true_tether_forces());
    assert_carries_the_plate_past_the_obstacle(&out, 0.2, 2.5);
}

/// Its truth-fed comparison: on the simulator's state and tether forces every vehicle ends
/// within 1 cm of its target.
#[test]
fn the_truth_fed_flagship_flies_to_within_a_centimetre() {
    let out = fly("payload_obstacle", SimOptions::default());
    assert!(out.scenario.feeds_true_state());
    assert_carries_the_plate_past_the_obstacle(&out, 0.01, 3.0);
}

#[test]
fn bad_scenarios_are_rejected_naming_the_problem() {
    let err = |overrides: &[(&str, &str)]| {
        let options = SimOptions {
            overrides: overrides
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
            no_log: true,
            ..SimOptions::default()
        };
        match run_scenario("hover", &options, &mut |_| {}) {
            Ok(_) => panic!("{overrides:?} accepted"),
            Err(e) => e.to_string(),
        }
    };
    assert!(err(&[("no_such_key", "1")]).contains("no_such_key"));
    assert!(err(&[("duration", "nan")]).contains("duration"));
    // The avoidance margin: not negative, and the circle it puts the reference on stays inside
    // the vicinity that arms the avoidance.
    assert!(err(&[("planner.avoidance_margin", "-0.1")]).contains("planner.avoidance_margin"));
    let e = err(&[("planner.avoidance_margin", "0.3")]);
    assert!(
        e.contains("planner.avoidance_margin") && e.contains("r_obs_lim"),
        "{e}"
    );
    assert!(
        err(&[("vehicles[0].references[0].position", "[0.0, 0.0, -1.0]")]).contains("position")
    );
    let missing = run_scenario("no_such_scenario", &SimOptions::default(), &mut |_| {});
    assert!(missing.is_err());
    let profile = SimOptions {
        profile: Some("no_such_profile".into()),
        no_log: true,
        ..SimOptions::default()
    };
    let Err(e) = run_scenario("hover", &profile, &mut |_| {}) else {
        panic!("missing profile accepted")
    };
    assert!(e.to_string().contains("no_such_profile"), "{e}");
}
