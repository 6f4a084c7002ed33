//! Collision avoidance in the closed loop (thesis 4.1.4–4.1.5): obstacle avoidance of one agent
//! and of the formation, and two agents crossing.

use flight::{SimOptions, SimOutcome, run_scenario};

fn fly(scenario: &str) -> SimOutcome {
    let options = SimOptions {
        no_log: true,
        ..SimOptions::default()
    };
    run_scenario(scenario, &options, &mut |_| {}).unwrap_or_else(|e| panic!("{scenario}: {e}"))
}

/// Smallest x-y distance of vehicle `i` to the point `o` over the run.
fn min_distance_to(out: &SimOutcome, i: usize, o: [f64; 2]) -> f64 {
    out.run.vehicles[i]
        .states
        .iter()
        .map(|x| (x[0] - o[0]).hypot(x[1] - o[1]))
        .fold(f64::INFINITY, f64::min)
}

fn final_error(out: &SimOutcome, i: usize) -> f64 {
    let trace = &out.run.vehicles[i];
    let (x, r) = (
        trace.states.last().unwrap(),
        trace.references.last().unwrap(),
    );
    (x[0] - r.position.x).hypot(x[1] - r.position.y)
}

#[test]
fn single_agent_goes_around_the_obstacle_and_arrives() {
    let out = fly("oca_single");
    let r_obs = out.scenario.coordination.planner.r_obs;
    let obstacle = out.scenario.coordination.obstacles[0];
    let closest = min_distance_to(&out, 0, obstacle);
    assert!(
        closest >= r_obs - 0.05,
        "came within {closest} m of the obstacle"
    );
    assert!(final_error(&out, 0) < 0.02);
    assert!(
        out.run.vehicles[0]
            .telemetry
            .iter()
            .any(|t| t.avoidance != planner::AvoidanceMode::Target)
    );
}

#[test]
fn formation_passes_the_obstacle_and_reforms() {
    let out = fly("formation_obstacle");
    let r_obs = out.scenario.coordination.planner.r_obs;
    let obstacle = out.scenario.coordination.obstacles[0];
    for i in 0..3 {
        let closest = min_distance_to(&out, i, obstacle);
        assert!(
            closest >= r_obs - 0.05,
            "vehicle {i} came within {closest} m of the obstacle"
        );
        assert!(final_error(&out, i) < 0.02, "vehicle {i} did not arrive");
    }
    assert!(out.run.metrics.min_inter_vehicle_distance.unwrap() > 3.0);
    // Back in formation at the end: every side within 0.02 m of the triangle's 3.4641 m.
    let last: Vec<_> = out
        .run
        .vehicles
        .iter()
        .map(|v| *v.states.last().unwrap())
        .collect();
    for (a, b) in [(0, 1), (1, 2), (0, 2)] {
        let d = (last[a][0] - last[b][0]).hypot(last[a][1] - last[b][1]);
        assert!((d - 3.4641).abs() < 0.02, "side {a}-{b} = {d}");
    }
}

#[test]
fn crossing_agents_keep_r_obs_lim_and_the_lower_priority_one_yields() {
    let out = fly("ivca_crossing");
    let r_obs_lim = out.scenario.coordination.planner.r_obs_lim;
    let closest = out.run.metrics.min_inter_vehicle_distance.unwrap();
    assert!(closest >= r_obs_lim, "agents came within {closest} m");
    for i in 0..2 {
        assert!(final_error(&out, i) < 0.02, "vehicle {i} did not arrive");
    }
    // Equal speeds: the higher ID has the lower priority and deviates from its diagonal.
    let deviation = |i: usize| {
        let trace = &out.run.vehicles[i];
        let (s, e) = (trace.states[0], trace.references[0].position);
        let (dx, dy) = (e.x - s[0], e.y - s[1]);
        let len = dx.hypot(dy);
        trace
            .states
            .iter()
            .map(|x| ((x[0] - s[0]) * dy - (x[1] - s[1]) * dx).abs() / len)
            .fold(0.0, f64::max)
    };
    assert!(
        deviation(1) > deviation(0) + 0.05,
        "deviations {} (id 0) and {} (id 1)",
        deviation(0),
        deviation(1)
    );
}

fn fly_with(scenario: &str, overrides: &[(&str, &str)]) -> SimOutcome {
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

#[test]
fn two_formations_cross_without_collision_and_reform() {
    // Scenario (g): two triangles pass each other, their apexes head-on. Measured closest
    // approach: distributed 0.803 m, decentralized 0.756 m — the latter inside r_obs,lim = 0.8 m
    // (which the two-agent crossing keeps) but never inside r_obs = 0.5 m. (Before the position
    // input weights of the `sim` profile went 100 → 500, docs/deviations.md C14: 0.772, 0.733 m.)
    let mut closest = Vec::new();
    for strategy in ["\"distributed\"", "\"decentralized\""] {
        let out = fly_with("formation_crossing", &[("network.strategy", strategy)]);
        let r_obs = out.scenario.coordination.planner.r_obs;
        let d = out.run.metrics.min_inter_vehicle_distance.unwrap();
        assert!(d >= r_obs, "{strategy}: agents came within {d} m");
        for i in 0..6 {
            assert!(
                final_error(&out, i) < 0.02,
                "{strategy}: vehicle {i} did not arrive"
            );
        }
        let last: Vec<_> = out
            .run
            .vehicles
            .iter()
            .map(|v| *v.states.last().unwrap())
            .collect();
        for (a, b) in [(0, 1), (1, 2), (0, 2), (3, 4), (4, 5), (3, 5)] {
            let side = (last[a][0] - last[b][0]).hypot(last[a][1] - last[b][1]);
            assert!(
                (side - 3.4641).abs() < 0.02,
                "{strategy}: side {a}-{b} = {side}"
            );
        }
        closest.push(d);
    }
    // Sharing the predictions keeps the head-on pair farther apart than the delayed states.
    assert!(closest[0] > closest[1], "closest approaches {closest:?}");
}
