//! The payload scenarios over many seeds, on estimates and in the named oracle mode: the table
//! `cargo xtask payload` puts in `results/payload.md` (success rate against
//! [`sim::TransportBounds`], p50 and p95 of the final payload error, of the largest tilt error
//! and of the smallest PWM headroom).
//!
//! ```sh
//! cargo run --release -p flight --example payload_campaign -- 100   # seeds per row (default 100)
//! cargo run --release -p flight --example payload_campaign -- 10 --rows payload_heavy_sensors \
//!     --mode estimates --set duration=45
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

/// What to fly: `[seeds] [--rows a,b] [--mode estimates|oracle] [--set key=value]…`.
struct Options {
    seeds: u64,
    rows: Option<Vec<String>>,
    modes: Vec<(&'static str, &'static str)>,
    overrides: Vec<(String, String)>,
}

fn options() -> Result<Options, String> {
    let mut options = Options {
        seeds: 100,
        rows: None,
        modes: vec![("estimates", "false"), ("oracle", "true")],
        overrides: Vec::new(),
    };
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = |what: &str| args.next().ok_or(format!("{arg}: needs {what}"));
        match arg.as_str() {
            "--rows" => {
                options.rows = Some(
                    value("scenario names")?
                        .split(',')
                        .map(String::from)
                        .collect(),
                )
            }
            "--mode" => {
                options.modes = match value("estimates or oracle")?.as_str() {
                    "estimates" => vec![("estimates", "false")],
                    "oracle" => vec![("oracle", "true")],
                    other => return Err(format!("--mode: estimates or oracle, not `{other}`")),
                }
            }
            "--set" => {
                let pair = value("key=value")?;
                let (key, v) = pair
                    .split_once('=')
                    .ok_or(format!("--set: key=value, not `{pair}`"))?;
                options.overrides.push((key.to_string(), v.to_string()));
            }
            text => {
                options.seeds = text
                    .parse()
                    .map_err(|_| format!("seeds: a positive count, not `{text}`"))?;
            }
        }
    }
    if options.seeds == 0 {
        return Err("seeds: at least one".into());
    }
    if let Some(rows) = &options.rows
        && let Some(unknown) = rows
            .iter()
            .find(|r| ROWS.iter().all(|(name, _, _)| name != r))
    {
        return Err(format!("--rows: no row `{unknown}`"));
    }
    Ok(options)
}

fn main() -> Result<(), String> {
    let options = options()?;
    let seeds = options.seeds;
    println!(
        "| scenario | what | mode | bounds from | success | final error p50 / p95 [m] | tilt max p50 / p95 [°] | PWM headroom min p50 / p5 [%] | first unmet bound (worst seed) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let chosen = ROWS.iter().filter(|(name, _, _)| {
        options
            .rows
            .as_ref()
            .is_none_or(|rows| rows.iter().any(|r| r == name))
    });
    for (name, from, what) in chosen {
        for &(mode, oracle) in &options.modes {
            let bounds = TransportBounds {
                from: *from,
                ..TransportBounds::default()
            };
            let (mut finals, mut tilts, mut headrooms) = (Vec::new(), Vec::new(), Vec::new());
            let mut met = 0;
            let mut worst: Option<(f64, String)> = None;
            for seed in 0..seeds {
                let mut overrides = vec![
                    ("seed".to_string(), seed.to_string()),
                    ("payload.oracle".to_string(), oracle.to_string()),
                ];
                overrides.extend(options.overrides.iter().cloned());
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
