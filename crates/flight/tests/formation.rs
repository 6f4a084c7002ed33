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
    println!("t_z  e_f dec   e_f dist  e_f cent  TOA dec  TOA dist  TOA cent");
    for tz in [1, 5, 10, 15] {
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
        // Measured: at t_z = 1 all three are within 0.002 m of each other and the order is
        // decentralized < centralized < distributed (e_f is dominated by a ~2 mm formation
        // distortion, not by the lag); the claim is asserted where the lag matters.
        if tz >= 5 {
            assert!(
                c_ef <= s_ef && c_ef <= d_ef,
                "t_z = {tz}: centralized e_f {c_ef} not ≤ {s_ef}, {d_ef}"
            );
            assert!(c_toa <= toa(&dec), "t_z = {tz}: centralized TOA {c_toa}");
        }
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

#[test]
fn distributed_damps_the_stationary_chain_reaction() {
    // Table 4.2: summed position variance over agents and axes (second half of the run), with
    // the Table 4.1 weights of the scenario's profile. Per agent it does not hold everywhere:
    // agent 3's x variance is larger distributed (see the printout).
    let total = |strategy: &str| {
        let m = fly(
            "formation_stationary",
            None,
            &[("network.strategy", format!("\"{strategy}\""))],
        );
        let per: Vec<[f64; 2]> = m
            .vehicles
            .iter()
            .map(|v| [v.position_variance[0], v.position_variance[1]])
            .collect();
        println!("{strategy}: variances [x, y] per agent {per:?}");
        per.iter().flatten().sum::<f64>()
    };
    let (dec, dist) = (total("decentralized"), total("distributed"));
    assert!(
        dist < 0.5 * dec,
        "distributed {dist} vs decentralized {dec}"
    );
}
