//! Formation flying and target tracking under communication delay (thesis 4.1.2–4.1.3):
//! the qualitative claims of Figs 4.5–4.6 and Table 4.2 on `scenarios/formation_*.toml`.

use flight::{SimOptions, run_scenario};
use sim::Metrics;

/// Runs `scenario` with `overrides` (no log).
fn fly(scenario: &str, profile: Option<&str>, overrides: &[(&str, String)]) -> Metrics {
    let options = SimOptions {
        overrides: overrides
            .iter()
            .map(|(k, v)| (k.to_string(), v.clone()))
            .collect(),
        profile: profile.map(str::to_string),
        no_log: true,
        ..SimOptions::default()
    };
    run_scenario(scenario, &options, &mut |_| {})
        .unwrap()
        .run
        .metrics
}

/// Fig. 4.1 with a 1 m leg (instead of the file's 3 m) and 20 s, to keep the test short.
fn targets(strategy: &str, delay: u32) -> Metrics {
    let leg = 1.0;
    let mut o = vec![
        ("duration", "20".to_string()),
        ("network.strategy", format!("\"{strategy}\"")),
        ("network.delay_steps", delay.to_string()),
    ];
    let starts = [(-1.7321, -1.0), (1.7321, -1.0), (0.0, 2.0)];
    let keys = [
        "vehicles[0].references[0].position",
        "vehicles[1].references[0].position",
        "vehicles[2].references[0].position",
    ];
    for (key, (x, y)) in keys.iter().zip(starts) {
        o.push((key, format!("[{}, {y}, 2.0]", x + leg)));
    }
    fly("formation_targets", None, &o)
}

fn toa(m: &Metrics) -> f64 {
    m.toa_final.unwrap_or(f64::INFINITY)
}

#[test]
fn distributed_beats_decentralized_and_centralized_is_best() {
    let central = targets("centralized", 5);
    let (c_ef, c_toa) = (central.e_f.unwrap(), toa(&central));
    // The formations are translates of one another: with zero delay (and no cascade limit
    // cycle, docs/deviations.md C14) the formation reference is the agent's own position.
    assert!(c_ef < 1e-4, "centralized e_f {c_ef}");
    println!("t_z  e_f dec   e_f dist  e_f cent  TOA dec  TOA dist  TOA cent");
    for tz in [1, 2, 3, 4, 5, 10, 15] {
        let dec = targets("decentralized", tz);
        let dist = targets("distributed", tz);
        let (d_ef, s_ef) = (dec.e_f.unwrap(), dist.e_f.unwrap());
        println!(
            "{tz:>3}  {d_ef:.5}   {s_ef:.5}   {c_ef:.5}   {:>6.3}   {:>6.3}   {c_toa:>6.3}",
            toa(&dec),
            toa(&dist)
        );
        if tz >= 5 {
            assert!(
                s_ef < d_ef,
                "t_z = {tz}: e_f distributed {s_ef} ≥ decentralized {d_ef}"
            );
        }
        assert!(
            dist.toa_final.is_some(),
            "t_z = {tz}: distributed never arrived"
        );
        assert!(
            toa(&dist) <= toa(&dec),
            "t_z = {tz}: TOA distributed {} > decentralized {}",
            toa(&dist),
            toa(&dec)
        );
        // Issue 6 (future work of the thesis): centralized e_f ≤ both at every t_z. With the
        // shipped profile before C14 (position r = 100) this failed at t_z = 1–4: the cascade's
        // ≈3.3 Hz limit cycle locked 120° out of phase between the agents with zero delay.
        assert!(
            c_ef <= s_ef && c_ef <= d_ef,
            "t_z = {tz}: centralized e_f {c_ef} not ≤ {s_ef}, {d_ef}"
        );
        assert!(c_toa <= toa(&dec), "t_z = {tz}: centralized TOA {c_toa}");
        // Moving in parallel the true formation stays within centimetres in all cases.
        for m in [&dec, &dist] {
            assert!(m.formation_distance_error.unwrap() < 0.01, "{m:?}");
            assert!(m.min_distance.unwrap() > 3.4);
        }
    }
}

#[test]
fn the_next_target_set_is_given_on_arrival() {
    let m = targets("distributed", 5);
    assert_eq!(m.target_sets.len(), 2, "{:?}", m.target_sets);
    assert_eq!(m.target_sets[0], 0.0);
    let first = m.toa[0].expect("first set reached");
    assert!((m.target_sets[1] - first).abs() < 1e-9, "{m:?}");
    let second = m.toa[1].expect("second set reached");
    assert!((m.toa_final.unwrap() - (first + second)).abs() < 1e-9);
    assert_eq!(m.e_f_per_vehicle.len(), 3);
    assert!(m.e_f_per_vehicle.iter().all(|e| e.unwrap() > 0.0));
}

#[test]
fn without_network_there_is_no_formation_reference() {
    let m = fly(
        "formation_targets",
        None,
        &[
            ("duration", "2".to_string()),
            ("network.strategy", "\"none\"".to_string()),
        ],
    );
    assert_eq!(m.e_f, None);
    assert!(m.formation_distance_error.is_some());
}

/// Position variances `[x, y]` per agent of `formation_stationary` (second half of the run)
/// with `strategy` and controller `profile` (`None`: the scenario's `table4_1`).
fn stationary(strategy: &str, profile: Option<&str>) -> Vec<[f64; 2]> {
    let m = fly(
        "formation_stationary",
        profile,
        &[("network.strategy", format!("\"{strategy}\""))],
    );
    let per: Vec<[f64; 2]> = m
        .vehicles
        .iter()
        .map(|v| [v.position_variance[0], v.position_variance[1]])
        .collect();
    println!("{strategy} ({profile:?}): variances [x, y] per agent {per:?}");
    per
}

#[test]
fn distributed_damps_the_stationary_chain_reaction() {
    // Table 4.2: decentralized variance / distributed variance ≥ 5 for every agent and
    // axis (the thesis reports 8.8–31.8), with the shipped `sim` profile: measured 9.0, 46 /
    // 9.0, 44 / 39, 50 (agents 1–3, x, y; `cargo xtask thesis` (c)). The scenario has no sensor
    // noise, so these are ratios of what is left of the initial offsets' chain reaction in the
    // second half (decentralized ≈1e-11–2e-9 m², distributed ≈1e-12–4e-11 m²), not of the
    // thesis' noise-driven 1e-5–1e-3 m² (docs/deviations.md, N8).
    let (dec, dist) = (
        stationary("decentralized", Some("sim")),
        stationary("distributed", Some("sim")),
    );
    for (agent, (d, s)) in dec.iter().zip(&dist).enumerate() {
        for axis in 0..2 {
            let ratio = d[axis] / s[axis];
            assert!(
                ratio >= 5.0,
                "agent {}, axis {axis}: ratio {ratio} (dec {}, dist {})",
                agent + 1,
                d[axis],
                s[axis]
            );
        }
    }
    // With the exact Table 4.1 weights (the scenario's own `table4_1` profile) the cascade
    // limit-cycles (2.1 Hz, docs/deviations.md C14, N8) and both strategies ride it at the 10°
    // tilt box: per agent and axis the ratio is 5.2, 2.5 / 5.2, 3.6 / 0.4, 3.0, so only the
    // sum over agents and axes is asserted there.
    let total = |v: &[[f64; 2]]| v.iter().flatten().sum::<f64>();
    let (dec, dist) = (
        total(&stationary("decentralized", None)),
        total(&stationary("distributed", None)),
    );
    assert!(
        dist < 0.5 * dec,
        "table4_1: distributed {dist} vs decentralized {dec}"
    );
}
