//! The position → attitude cascade must not limit-cycle (docs/deviations.md, C14).
//!
//! With Table 4.1's position input weights (r = 100) the position MPC's velocity loop is faster
//! than the attitude loop it commands (r = 1000 on the torques): the linearised cascade has an
//! unstable pair of poles at ≈3.2 Hz, and the motion grows until the pitch reference rides the
//! ±10° tilt box, a self-sustained ≈3 Hz limit cycle (pitch ±0.12 rad, position ±3 mm) even in
//! the single-vehicle `x_step` after it settles. The shipped `sim` profile raises the position
//! input weights to 500; the exact `table4_1` profile keeps the cycle (2.1 Hz).

use flight::{SimOptions, SimOutcome, run_scenario};

fn fly(scenario: &str, profile: Option<&str>, duration: f64) -> SimOutcome {
    let options = SimOptions {
        no_log: true,
        profile: profile.map(str::to_string),
        overrides: vec![("duration".into(), duration.to_string())],
        ..SimOptions::default()
    };
    run_scenario(scenario, &options, &mut |_| {}).unwrap_or_else(|e| panic!("{scenario}: {e}"))
}

/// RMS and largest magnitude of state `index` of vehicle 0 over `from <= t <= to`.
fn rms_max(out: &SimOutcome, index: usize, from: f64, to: f64) -> (f64, f64) {
    let (mut sum, mut n, mut max) = (0.0, 0usize, 0.0f64);
    for (t, x) in out.run.t.iter().zip(&out.run.vehicles[0].states) {
        if (from..=to).contains(t) {
            sum += x[index] * x[index];
            n += 1;
            max = max.max(x[index].abs());
        }
    }
    assert!(n > 0, "no samples in [{from}, {to}]");
    ((sum / n as f64).sqrt(), max)
}

const ROLL: usize = 6;
const PITCH: usize = 7;

#[test]
fn shipped_profile_has_no_cascade_limit_cycle() {
    // The 1 m step is given at t = 1 s and settles (±2 %) by t ≈ 3.2 s. With the position input
    // weights of Table 4.1 the pitch RMS is 0.087 rad over 4–6 s and 0.085 rad over 10–20 s.
    // Shipped profile, measured: 0.0085 rad over 4–6 s (the scenario's own 6 s), 1e-5 rad over
    // 10–20 s. The cascade's slowest oscillatory mode is still lightly damped (linearised:
    // ζ ≈ 0.06 pitch, 0.04 roll at ≈2.7 Hz), so the ring-down after a step takes a few seconds:
    // y_step roll RMS 0.018 rad over 4–6 s, 1e-4 rad over 10–20 s.
    let out = fly("x_step", None, 6.0);
    let (rms, max) = rms_max(&out, PITCH, 4.0, 6.0);
    println!("x_step: pitch RMS {rms:.5} rad, max {max:.5} rad over 4-6 s");
    assert!(rms < 0.01, "x_step: pitch RMS {rms} rad after settling");
    for (scenario, index) in [("x_step", PITCH), ("y_step", ROLL)] {
        let out = fly(scenario, None, 20.0);
        let (rms, max) = rms_max(&out, index, 10.0, 20.0);
        println!("{scenario}: angle RMS {rms:.6} rad, max {max:.6} rad over 10-20 s");
        assert!(
            rms < 0.001 && max < 0.003,
            "{scenario}: angle RMS {rms}, max {max} rad over 10-20 s: a sustained oscillation"
        );
    }
}

#[test]
fn table_4_1_weights_limit_cycle_and_table_4_4_weights_do_not() {
    // Why the shipped profile departs from Table 4.1 (C14); `table4_1` stays the exact table.
    let out = fly("x_step", Some("table4_1"), 20.0);
    let (rms, max) = rms_max(&out, PITCH, 10.0, 20.0);
    println!("table4_1 x_step: pitch RMS {rms:.5} rad, max {max:.5} rad over 10-20 s");
    assert!(
        rms > 0.05,
        "table4_1: pitch RMS {rms} rad, the limit cycle is gone"
    );
    // Table 4.4 (attitude r = 1, position r = 2000) is slow but has no limit cycle: pitch RMS
    // 0.0005 rad over 10–30 s, 2e-6 over 20–30 s.
    let out = fly("x_step", Some("flight"), 30.0);
    let (rms, max) = rms_max(&out, PITCH, 20.0, 30.0);
    println!("flight x_step: pitch RMS {rms:.6} rad, max {max:.6} rad over 20-30 s");
    assert!(rms < 0.001 && max < 0.003, "flight: pitch {rms}, {max} rad");
}
