//! The payload scenarios over many seeds, on estimates and in the named oracle mode: the table
//! `cargo xtask payload` puts in `results/payload.md` (success rate against
//! [`sim::TransportBounds`], p50 and p95 of the final payload error, of the largest tilt error
//! and of the smallest PWM headroom).
//!
//! ```sh
//! cargo run --release -p flight --example payload_campaign -- 100   # seeds per row (default 100)
//! ```

use flight::simulate::{fly, load_scenario};
use sim::{TransportBounds, TransportCheck};

/// (scenario, bounds from [s], what it is).
const ROWS: &[(&str, f64, &str)] = &[
    ("payload_transport_sensors", 1.0, "3 m level transport"),
    (
        "payload_transport_tilted_sensors",
        1.0,
        "3 m tilted transport",
    ),
    (
        "payload_obstacle_sensors",
        1.0,
        "the flagship: 6 m past an obstacle",
    ),
    (
        "payload_light_sensors",
        3.0,
        "0.7 kg plate, the mission believes 1 kg",
    ),
    (
        "payload_heavy_sensors",
        3.0,
        "1.3 kg plate, the mission believes 1 kg",
    ),
    ("payload_gusts_sensors", 3.0, "gusts σ 0.05 N"),
];

/// The `q`-quantile of `values` (nearest rank; NaN for none).
fn quantile(values: &mut [f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let rank = ((q * values.len() as f64).ceil() as usize).clamp(1, values.len());
    values[rank - 1]
}

fn main() -> Result<(), String> {
    let seeds: u64 = match std::env::args().nth(1) {
        Some(text) => text
            .parse()
            .map_err(|_| format!("seeds: a positive count, not `{text}`"))?,
        None => 100,
    };
    if seeds == 0 {
        return Err("seeds: at least one".into());
    }
    println!(
        "| scenario | what | mode | bounds from | success | final error p50 / p95 [m] | tilt max p50 / p95 [°] | PWM headroom min p50 / p5 [%] | first unmet bound (worst seed) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (name, from, what) in ROWS {
        for (mode, oracle) in [("estimates", "false"), ("oracle", "true")] {
            let bounds = TransportBounds {
                from: *from,
                ..TransportBounds::default()
            };
            let (mut finals, mut tilts, mut headrooms) = (Vec::new(), Vec::new(), Vec::new());
            let mut met = 0;
            let mut worst: Option<(f64, String)> = None;
            for seed in 0..seeds {
                let overrides = vec![
                    ("seed".to_string(), seed.to_string()),
                    ("payload.oracle".to_string(), oracle.to_string()),
                ];
                let (scenario, _) = load_scenario(name, &overrides).map_err(|e| e.to_string())?;
                let (config, _) = flight::config::load_profile(&scenario.controller_profile)
                    .map_err(|e| e.to_string())?;
                let (run, _) = fly(&scenario, config, &mut |_| {}).map_err(|e| e.to_string())?;
                let check = TransportCheck::of(&run, &scenario, bounds)
                    .ok_or_else(|| format!("{name}: no payload"))?;
                let violations = check.violations();
                if violations.is_empty() {
                    met += 1;
                } else if worst.as_ref().is_none_or(|(e, _)| check.final_error > *e) {
                    worst = Some((check.final_error, format!("seed {seed}: {}", violations[0])));
                }
                finals.push(check.final_error);
                tilts.push(check.max_tilt_deg);
                headrooms.push(check.min_pwm_headroom);
            }
            println!(
                "| `{name}` | {what} | {mode} | {from:.0} s | {met}/{seeds} | {:.3} / {:.3} | {:.2} / {:.2} | {:.1} / {:.1} | {} |",
                quantile(&mut finals, 0.5),
                quantile(&mut finals, 0.95),
                quantile(&mut tilts, 0.5),
                quantile(&mut tilts, 0.95),
                quantile(&mut headrooms, 0.5),
                // The 5 % of seeds with the least headroom.
                quantile(&mut headrooms, 0.05),
                worst.map_or("–".to_string(), |(_, text)| text),
            );
        }
    }
    Ok(())
}
