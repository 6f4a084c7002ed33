//! One full control step of the agent (three MPCs, feed-forward, bounds, mixer) in a closed loop
//! on the nonlinear plant; scenarios' speed against real time, and what their MCAP log adds to
//! their wall time (the budget: < 5 %).
//!
//! Prints a markdown table and writes it to `target/flight-bench.md` (`cargo xtask bench` shows it).
//!
//! The mean Newton steps per loop are reported beside the times: they are what the control
//! step's cost follows (the cascade and the agent around the three MPCs are ≈ 3 % of its
//! instructions), and in this closed loop they differ from the solver benchmark's own loops
//! (`target/fmpc-bench.md`), whose references step only every 200 solves: here the attitude
//! reference moves at every step, so its medians do not add up to the control step's.

use criterion::Criterion;
use flight::{Agent, SimOptions, run_scenario};
use fmpc::cascade::CascadeConfig;
use model::{Params, dynamics};
use nalgebra::Vector3;
use sim::{Autopilot, Observation, Reference};
use std::hint::black_box;
use std::time::Instant;

fn profile() -> CascadeConfig {
    flight::config::load_profile("sim")
        .expect("shipped sim profile")
        .0
}

/// Times `samples` consecutive agent steps in a closed loop that keeps the MPCs busy: the target
/// jumps between two points 1 m apart every 4 s; the plant is integrated with RK4 between steps.
/// Returns the times \[µs\] and the mean Newton steps of the position, attitude and altitude MPC
/// (summed over axes).
fn control_step_times(samples: usize) -> (Vec<f64>, [f64; 3]) {
    let params = Params::default();
    let config = profile();
    let mut agent = Agent::new(params, config).expect("agent");
    let dt = config.dt();
    let (mut x, _) = dynamics::hover(&params, Vector3::new(0.0, 0.0, 2.0), 0.0);
    let mut times = Vec::with_capacity(samples);
    let mut steps = [0usize; 3];
    for k in 0..samples + 400 {
        let phase = (k / 160) % 2;
        let reference = Reference {
            position: Vector3::new(phase as f64, -(phase as f64), 2.0),
            yaw: 0.3 * phase as f64,
        };
        let observation = Observation {
            vehicle: 0,
            t: k as f64 * dt,
            state: Some(&x),
            initial_position: Vector3::new(0.0, 0.0, 2.0),
            initial_yaw: 0.0,
            reference: &reference,
            known_disturbance: None,
            tether: None,
            peers: &[],
            coordination: &sim::Coordination::NONE,
        };
        let start = Instant::now();
        let (pwm, telemetry) = black_box(agent.step(black_box(&observation)));
        let elapsed = start.elapsed().as_secs_f64() * 1e6;
        if k >= 400 {
            times.push(elapsed);
            for (sum, n) in steps.iter_mut().zip(telemetry.output.newton_steps) {
                *sum += n;
            }
        }
        let u = model::mixer::thrust_torque(&params, &pwm);
        let h = dt / 10.0;
        for _ in 0..10 {
            let f = |x: &model::State| dynamics::derivative(&params, x, &u, &Vector3::zeros());
            let k1 = f(&x);
            let k2 = f(&(x + k1 * (h / 2.0)));
            let k3 = f(&(x + k2 * (h / 2.0)));
            let k4 = f(&(x + k3 * h));
            x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        }
    }
    let mean = steps.map(|n| n as f64 / samples.max(1) as f64);
    (times, mean)
}

/// A `flight sil` flight of `seconds`: per vehicle the loggers' CPU time against the flight's
/// length and against all of the vehicle's tasks, and the log's size; a markdown table.
fn sil_logging_cost(seconds: f64) -> String {
    let dir = std::env::temp_dir().join(format!("flight-bench-sil-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_flight"))
        .current_dir(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."))
        .args([
            "sil",
            "--json",
            "--duration",
            &seconds.to_string(),
            "--report-dir",
        ])
        .arg(&dir)
        .output()
        .expect("flight sil runs");
    let outcome: serde_json::Value =
        serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
    let reports = outcome["reports"].as_array().cloned().unwrap_or_default();
    let mut rows = String::new();
    for vehicle in 0..3u64 {
        let cpu = |task: &str| -> f64 {
            reports
                .iter()
                .filter(|r| r["vehicle"] == vehicle && (task.is_empty() || r["task"] == task))
                .map(|r| r["cpu_time_ns"].as_f64().unwrap_or(0.0) * 1e-9)
                .sum()
        };
        let (logger, all) = (cpu("logger"), cpu(""));
        let bytes = std::fs::metadata(dir.join(format!("v{vehicle}.mcap"))).map_or(0, |m| m.len());
        rows += &format!(
            "| v{vehicle} | {logger:.3} s | {:.2} % | {:.1} % | {:.2} MB ({:.0} kB/s) |\n",
            100.0 * logger / seconds,
            100.0 * logger / all.max(1e-9),
            bytes as f64 * 1e-6,
            bytes as f64 * 1e-3 / seconds,
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
    format!(
        "`flight sil`, {seconds:.0} s (wall time is real time: +0 % by construction); the \
         loggers' cost:\n\n\
         | vehicle | logger CPU | of one core | of the vehicle's tasks' CPU | log |\n\
         |---|---|---|---|---|\n{rows}"
    )
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let mut criterion = Criterion::default()
        .configure_from_args()
        .measurement_time(std::time::Duration::from_secs(2))
        .sample_size(20);
    let params = Params::default();
    let mut agent = Agent::new(params, profile()).expect("agent");
    let (x, _) = dynamics::hover(&params, Vector3::new(0.2, -0.1, 1.9), 0.1);
    let reference = Reference {
        position: Vector3::new(0.0, 0.0, 2.0),
        yaw: 0.0,
    };
    let alone = sim::Coordination::NONE;
    let observation = |tether: Option<sim::TetherPlan>| Observation {
        vehicle: 0,
        t: 0.0,
        state: Some(&x),
        initial_position: Vector3::new(0.0, 0.0, 2.0),
        initial_yaw: 0.0,
        reference: &reference,
        known_disturbance: None,
        tether,
        peers: &[],
        coordination: &alone,
    };
    criterion.bench_function("agent step (hover, warm)", |b| {
        b.iter(|| black_box(agent.step(black_box(&observation(None)))))
    });
    // The same step carrying a third of the thesis plate: the planned tether pull (3.36) fed
    // forward as the control task does on board (the estimate given, the plan the mission's).
    let plan = sim::TetherPlan {
        tension: 9.81 / 3.0,
        offset: Vector3::new(0.0, 0.0, -1.0),
    };
    let mut carrying = Agent::new(params, profile()).expect("agent");
    criterion.bench_function("agent step (hover, warm, tether plan)", |b| {
        b.iter(|| black_box(carrying.step(black_box(&observation(Some(black_box(plan)))))))
    });
    criterion.final_summary();

    let (mut times, newton_steps) = control_step_times(20_000);
    times.sort_by(f64::total_cmp);
    let (median, p99, max) = (
        percentile(&times, 0.5),
        percentile(&times, 0.99),
        *times.last().unwrap_or(&0.0),
    );

    // What the MCAP log costs a scenario: runs with and without it interleaved (so the machine's
    // load drifts into both alike), medians compared.
    let overhead = |scenario: &str, pairs: usize| {
        let path = std::env::temp_dir().join(format!("flight-bench-{scenario}.mcap"));
        let without = SimOptions {
            no_log: true,
            ..SimOptions::default()
        };
        let with = SimOptions {
            log_path: Some(path.clone()),
            ..SimOptions::default()
        };
        let (mut plain, mut logged) = (Vec::new(), Vec::new());
        let mut simulated = 0.0;
        for _ in 0..pairs {
            for (options, times) in [(&without, &mut plain), (&with, &mut logged)] {
                let start = Instant::now();
                let outcome = run_scenario(scenario, options, &mut |_| {}).expect("scenario");
                times.push(start.elapsed().as_secs_f64());
                simulated = outcome.run.t.last().copied().unwrap_or(0.0);
            }
        }
        let _ = std::fs::remove_file(path);
        plain.sort_by(f64::total_cmp);
        logged.sort_by(f64::total_cmp);
        let (a, b) = (plain[pairs / 2], logged[pairs / 2]);
        (simulated, a, b)
    };
    let mut scenarios = String::new();
    // The single-vehicle steps simulate in milliseconds, less than their log takes to write;
    // the rest (formations, sensors, payload, the flagship) simulate longer than that, and the
    // log is written beside them on the second core.
    for (scenario, pairs) in [
        ("hover", 7),
        ("x_step", 7),
        ("formation_obstacle", 7),
        ("sil_formation", 5),
        ("payload_transport", 5),
        ("payload_obstacle", 7),
    ] {
        let (simulated, plain, logged) = overhead(scenario, pairs);
        scenarios += &format!(
            "| {scenario} | {simulated:.1} s | {plain:.4} s | {logged:.4} s | {:+.1} % ({:+.1} ms) | {:.0} |\n",
            (logged / plain - 1.0) * 100.0,
            (logged - plain) * 1e3,
            simulated / plain,
        );
    }
    // In SIL the log is written by a logger process per vehicle beside the real-time tasks: the
    // flight's wall time is real time whatever the log costs, so the cost is the loggers' CPU.
    let sil = sil_logging_cost(20.0);
    let table = format!(
        "| measurement | median | p99 | max | Newton steps (mean): position, attitude, altitude |\n|---|---|---|---|---|\n\
         | full control step, sim profile (µs, {} closed-loop steps) | {median:.2} | {p99:.2} | {max:.2} | {:.2}, {:.2}, {:.2} |\n\n\
         Scenario wall time without and with its MCAP log, written on a thread beside the \
         simulation (medians of 5 or 7 interleaved pairs):\n\n\
         | scenario | simulated | wall, no log | wall, with log | logging adds | × real time (no log) |\n|---|---|---|---|---|---|\n\
         {scenarios}\n\
         {sil}",
        times.len(),
        newton_steps[0],
        newton_steps[1],
        newton_steps[2],
    );
    println!("\n{table}");
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target"));
    let _ = std::fs::write(target.join("flight-bench.md"), table);
}
