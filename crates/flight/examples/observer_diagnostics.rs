//! Observer diagnostics (not checks): estimate against truth, the observer open loop at rest,
//! and the filter's innovations, gate counters and covariance over time. They print tables for
//! tuning the observer (`docs/deviations.md` O*); the checks are in `tests/output_feedback.rs`.
//!
//! ```sh
//! cargo run --release -p flight --example observer_diagnostics -- estimate   # DIAG_SCEN, DIAG_SEEDS, DIAG_SET, DIAG_FROM, DIAG_TRACE=1
//! cargo run --release -p flight --example observer_diagnostics -- rest
//! cargo run --release -p flight --example observer_diagnostics -- filter     # DIAG_EVERY control steps per line
//! cargo run --release -p flight --example observer_diagnostics -- floor      # DIAG_FIX_STD, DIAG_RATES
//! ```
//!
//! A diagnostic tool: a bad environment variable stops it with a panic message.

use flight::{Observer, ObserverSettings, SimOptions, run_scenario};
use model::Params;
use nalgebra::Vector3;
use std::cell::RefCell;
use std::rc::Rc;

fn main() {
    match std::env::args().nth(1).as_deref() {
        Some("estimate") | None => diagnose(),
        Some("rest") => diagnose_rest(),
        Some("filter") => diagnose_filter(),
        Some("floor") => estimation_floor(),
        Some(other) => {
            eprintln!("unknown diagnostic `{other}`: estimate | rest | filter | floor");
            std::process::exit(2);
        }
    }
}

/// Diagnostic (not a check): estimate vs truth per seed. `DIAG_SCEN`, `DIAG_SEEDS`, `DIAG_SET`
/// (comma-separated key=value), `DIAG_TRACE=1` for a time series.
fn diagnose() {
    let scen = std::env::var("DIAG_SCEN").unwrap_or("hover_sensors".into());
    let seeds: Vec<u64> = std::env::var("DIAG_SEEDS")
        .unwrap_or("0,1,2,3,4".into())
        .split(',')
        .map(|s| s.parse().unwrap())
        .collect();
    let sets: Vec<(String, String)> = std::env::var("DIAG_SET")
        .unwrap_or_default()
        .split(',')
        .filter(|s| !s.is_empty())
        .map(|kv| {
            let (k, v) = kv.split_once('=').unwrap();
            (k.to_string(), v.to_string())
        })
        .collect();
    let from: f64 = std::env::var("DIAG_FROM").map_or(3.0, |s| s.parse().unwrap());
    for seed in seeds {
        let mut overrides = vec![("seed".to_string(), seed.to_string())];
        overrides.extend(sets.iter().cloned());
        let options = SimOptions {
            no_log: true,
            overrides,
            ..SimOptions::default()
        };
        let out = run_scenario(&scen, &options, &mut |_| {}).unwrap();
        let tr = &out.run.vehicles[0];
        let m = &out.run.metrics.vehicles[0];
        let mut acc = [[0.0f64; 3]; 6]; // per axis: sum e, sum e², for true-ref, est-true, est-ref
        let mut n = 0.0;
        let mut zmax = 0.0f64;
        let mut tilt_sq = 0.0f64; // true roll² + pitch², the attitude limit cycle's size
        for (((t, x), r), tel) in out
            .run
            .t
            .iter()
            .zip(&tr.states)
            .zip(&tr.references)
            .zip(&tr.telemetry)
        {
            let Some(e) = tel.estimate else { continue };
            if std::env::var("DIAG_TRACE").is_ok() && (t * 40.0).round() as i64 % 4 == 0 {
                println!(
                    "t {t:5.2} true {:7.4} {:7.4} {:7.4} est-true {:7.4} {:7.4} {:7.4} v {:7.4} {:7.4} {:7.4} att {:7.4} {:7.4}",
                    x[0],
                    x[1],
                    x[2],
                    e[0] - x[0],
                    e[1] - x[1],
                    e[2] - x[2],
                    e[3] - x[3],
                    e[4] - x[4],
                    e[5] - x[5],
                    e[6] - x[6],
                    e[7] - x[7]
                );
            }
            if *t < from {
                continue;
            }
            n += 1.0;
            zmax = zmax.max((x[2] - r.position[2]).abs());
            tilt_sq += x[6] * x[6] + x[7] * x[7];
            for i in 0..3 {
                let d = [x[i] - r.position[i], e[i] - x[i], e[i] - r.position[i]];
                for (j, v) in d.iter().enumerate() {
                    acc[2 * j][i] += v;
                    acc[2 * j + 1][i] += v * v;
                }
            }
        }
        let stat = |j: usize, i: usize| {
            let mean = acc[2 * j][i] / n;
            let var = acc[2 * j + 1][i] / n - mean * mean;
            (mean, var.max(0.0).sqrt())
        };
        let mut line = format!("seed {seed}:");
        for (j, name) in ["true-ref", "est-true", "est-ref"].iter().enumerate() {
            line += &format!(" {name}");
            for i in 0..3 {
                let (mu, sd) = stat(j, i);
                line += &format!(" {mu:+.3}/{sd:.3}");
            }
        }
        println!(
            "{line} | |z-ref|max {zmax:.3} tilt rms {:.4} | settle {:?} os {:?} dip {:?}",
            (tilt_sq / n).sqrt(),
            m.x.settling_time.map(|v| (v * 100.0).round() / 100.0),
            m.x.overshoot.map(|v| (v * 10.0).round() / 10.0),
            m.altitude_dip.map(|v| (v * 1000.0).round() / 1000.0)
        );
    }
}

/// Diagnostic: the observer open loop, vehicle at rest at (0, 0, 2) with hover thrust.
fn diagnose_rest() {
    let params = Params::default();
    let p = Vector3::new(0.0, 0.0, 2.0);
    let config = sim::sensors::SensorConfig {
        imu: Some(sim::sensors::ImuConfig::default()),
        uwb: Some(sim::sensors::UwbConfig {
            anchors: vec![
                [-3.0, -3.0, 0.2],
                [3.0, -3.0, 3.8],
                [3.0, 3.0, 0.2],
                [-3.0, 3.0, 3.8],
            ],
            ..sim::sensors::UwbConfig::default()
        }),
    };
    let mut x = model::State::zeros();
    x[2] = 2.0;
    let (mut sxy, mut sz, mut svxy, mut satt, mut n, mut zmax) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0f64);
    let (mut fxy, mut fz) = (0.0, 0.0);
    for seed in 0..20u64 {
        let mut sensors = sim::sensors::Sensors::new(config.clone(), seed, 0);
        let mut obs = Observer::new(params, ObserverSettings::default(), 0.0).unwrap();
        obs.set_input(
            0.0,
            &model::Input::new(params.mass * params.gravity, 0.0, 0.0, 0.0),
        );
        let mut fixsum = Vector3::zeros();
        let mut nf = 0.0;
        for k in 0..600 {
            let t = f64::from(k + 1) * 0.01;
            let s = sensors
                .imu(t, &x, &Vector3::zeros(), params.gravity)
                .unwrap();
            obs.sense(&sim::Measurement::Imu(s));
            if (k + 1) % 10 == 0 {
                let r = sensors.ranges(t, &p).unwrap();
                obs.sense(&sim::Measurement::Ranges(r));
                if let Some(f) = obs.last_fix() {
                    fixsum += f - p;
                    nf += 1.0;
                }
            }
            if k >= 299 && (k + 1) % 4 == 0 {
                let e = obs.state().unwrap();
                sxy += (e[0] - p[0]).powi(2) + (e[1] - p[1]).powi(2);
                sz += (e[2] - p[2]).powi(2);
                svxy += e[3].powi(2) + e[4].powi(2);
                satt += e[6].powi(2) + e[7].powi(2);
                fxy += (fixsum[0] / nf).powi(2) + (fixsum[1] / nf).powi(2);
                fz += (fixsum[2] / nf).powi(2);
                zmax = zmax.max((e[2] - p[2]).abs());
                n += 1.0;
            }
        }
    }
    println!(
        "rest 20 seeds t in [3,6]: rms xy {:.4} z {:.4} (|z|max {zmax:.3}) vxy {:.4} tilt {:.5}; running fix mean rms xy {:.4} z {:.4}",
        (sxy / n).sqrt(),
        (sz / n).sqrt(),
        (svxy / n).sqrt(),
        (satt / n).sqrt(),
        (fxy / n).sqrt(),
        (fz / n).sqrt()
    );
}

/// Per control step of vehicle 0: what the observer knew, for [`diagnose_filter`].
struct Probe {
    agent: flight::Agent,
    every: usize,
    steps: usize,
    /// The line of this step, waiting for the true state the runner records after the step
    /// (the autopilot is not shown it).
    pending: Rc<RefCell<Option<PendingLine>>>,
}

/// A diagnostic line, given the true state.
type PendingLine = Box<dyn Fn(&model::State) -> String>;

impl sim::Autopilot for Probe {
    type Telemetry = flight::AgentTelemetry;

    fn step(&mut self, observation: &sim::Observation<'_>) -> (model::Pwm, Self::Telemetry) {
        let r = sim::Autopilot::step(&mut self.agent, observation);
        self.steps += 1;
        if observation.vehicle == 0
            && self.steps.is_multiple_of(self.every)
            && let (Some(obs), Some(e)) = (self.agent.observer(), r.1.estimate)
        {
            {
                let s = obs.stats();
                let es = obs.ekf_stats().unwrap_or_default();
                let (v, nis) = obs.last_innovation();
                let pv = obs.position_filter_variances().unwrap_or([0.0; 9]);
                let d = obs.disturbance_force().unwrap_or_default() / 1.0;
                let b = obs.gyro_bias();
                let tc = obs.tilt_corrected();
                println!(
                    "bias {:+.5} {:+.5} tilt {:+.4} {:+.4} rec {} calrst {}",
                    b.x, b.y, tc.x, tc.y, s.recoveries, s.calibration_restarts
                );
                let t = observation.t;
                let line = move |x: &model::State| {
                    format!(
                        "t {:5.2} e-x p {:+.3} {:+.3} {:+.3} v {:+.3} {:+.3} {:+.3} att {:+.4} {:+.4} | \
                     d̃F {:+.3} {:+.3} {:+.3} | fixes {} gated {} resid {} ekf-gated {} | innov {:+.3} {:+.3} {:+.3} nis {:6.1} | \
                     σp {:.3} {:.3} {:.3} σv {:.3} {:.3} σd {:.4} {:.4} {:.4}",
                        t,
                        e[0] - x[0],
                        e[1] - x[1],
                        e[2] - x[2],
                        e[3] - x[3],
                        e[4] - x[4],
                        e[5] - x[5],
                        e[6] - x[6],
                        e[7] - x[7],
                        d[0],
                        d[1],
                        d[2],
                        s.fixes,
                        s.fixes_gated,
                        s.fixes_rejected_residual,
                        es.gated,
                        v[0],
                        v[1],
                        v[2],
                        nis,
                        pv[0].sqrt(),
                        pv[1].sqrt(),
                        pv[2].sqrt(),
                        pv[3].sqrt(),
                        pv[4].sqrt(),
                        pv[6].sqrt(),
                        pv[7].sqrt(),
                        pv[8].sqrt(),
                    )
                };
                *self.pending.borrow_mut() = Some(Box::new(line));
            }
        }
        r
    }

    fn sense(&mut self, measurement: &sim::Measurement) {
        sim::Autopilot::sense(&mut self.agent, measurement);
    }

    fn packet(&self) -> Option<sim::Packet> {
        sim::Autopilot::packet(&self.agent)
    }

    fn formation_reference(&self) -> Option<[f64; 2]> {
        sim::Autopilot::formation_reference(&self.agent)
    }
}

/// Diagnostic: the observer's innovations, gate counters and covariance over time (vehicle 0).
/// `DIAG_SCEN`, `DIAG_SEEDS`, `DIAG_SET` as [`diagnose`], `DIAG_EVERY` control steps per line.
fn diagnose_filter() {
    let scen = std::env::var("DIAG_SCEN").unwrap_or("hover_sensors".into());
    let seed = std::env::var("DIAG_SEEDS").unwrap_or("0".into());
    let every: usize = std::env::var("DIAG_EVERY").map_or(20, |s| s.parse().unwrap());
    let mut overrides = vec![("seed".to_string(), seed)];
    for kv in std::env::var("DIAG_SET").unwrap_or_default().split(',') {
        if let Some((k, v)) = kv.split_once('=') {
            overrides.push((k.to_string(), v.to_string()));
        }
    }
    let o: Vec<(&str, &str)> = overrides
        .iter()
        .map(|(k, v)| (k.as_str(), v.as_str()))
        .collect();
    let scenario =
        sim::Scenario::load_with_overrides(flight::simulate::scenario_path(scen.as_str()), &o)
            .unwrap();
    let (mut config, _) = flight::config::load_profile(&scenario.controller_profile).unwrap();
    config.rate_hz = scenario.controller_rate_hz;
    let pending: Rc<RefCell<Option<PendingLine>>> = Rc::default();
    let mut probes: Vec<Probe> = scenario
        .vehicles
        .iter()
        .map(|v| Probe {
            agent: flight::Agent::new(v.params, config).unwrap(),
            every,
            steps: 0,
            pending: pending.clone(),
        })
        .collect();
    let run = sim::run_observed(&scenario, &mut probes, &mut |_| {}, &mut |view| {
        if let Some(line) = pending.borrow_mut().take() {
            println!("{}", line(&view.vehicles[0].states[view.k]));
        }
    })
    .unwrap();
    let obs = probes[0].agent.observer().unwrap();
    println!("observer {:?}\nekf {:?}", obs.stats(), obs.ekf_stats());
    let _ = run;
}

/// Diagnostic: the horizontal position error no filter can beat with these sensors
/// ([`estimator::floor`]): Table 3.7's pitch gyro and x accelerometer (`sim::sensors`), a fix
/// of σ `DIAG_FIX_STD` (default 0.077 m, O10's measured scatter) at each rate of `DIAG_RATES`
/// (Hz). Printed: σ of x over a fix period (after a fix … before the next) and the chance that
/// a slowly varying error of that σ lies inside ±2 cm and ±3 cm.
fn estimation_floor() {
    let fix_std: f64 = std::env::var("DIAG_FIX_STD").map_or(0.077, |s| s.parse().unwrap());
    let rates: Vec<f64> = std::env::var("DIAG_RATES")
        .unwrap_or("10,20,50,100".into())
        .split(',')
        .map(|s| s.parse().unwrap())
        .collect();
    let sensors = estimator::FloorSensors {
        accel_noise_std: sim::sensors::ACCEL_NOISE_STD[0],
        gyro_noise_std: sim::sensors::GYRO_NOISE_STD[1],
        imu_rate_hz: 100.0,
        fix_noise_std: fix_std,
        fix_rate_hz: 10.0,
        gravity: Params::default().gravity,
    };
    let inside = |band: f64, sigma: f64| libm::erf(band / (sigma * core::f64::consts::SQRT_2));
    println!(
        "optimal filter, one axis: accelerometer σ {:.4} m/s², gyro σ {:.2e} rad/s per 100 Hz \
         sample, fix σ {fix_std} m",
        sensors.accel_noise_std, sensors.gyro_noise_std
    );
    println!("| fix rate | σ_x (after a fix … before the next) | P(|e| < 2 cm) | P(|e| < 3 cm) |");
    println!("|---|---|---|---|");
    for rate in rates {
        let floor = estimator::horizontal_position_floor(&estimator::FloorSensors {
            fix_rate_hz: rate,
            ..sensors
        })
        .unwrap();
        println!(
            "| {rate} Hz | {:.4} m ({:.4} … {:.4}) | {:.0} % | {:.0} % |",
            floor.sigma,
            floor.sigma_after_fix,
            floor.sigma_before_fix,
            100.0 * inside(0.02, floor.sigma),
            100.0 * inside(0.03, floor.sigma),
        );
    }
}
