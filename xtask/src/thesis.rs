//! `cargo xtask thesis`: the simulations of thesis 4.1 as sweeps, a markdown report that puts our
//! numbers beside the thesis', and (with matplotlib in the project virtualenv) its figures.
//!
//! Every run is `flight sim <scenario> --json --no-log` with overrides, two at a time.

use serde_json::Value;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// One simulation of the sweep.
struct Job {
    key: String,
    scenario: &'static str,
    overrides: Vec<String>,
    /// `--profile` (a controller profile file), when not the scenario's own.
    profile: Option<PathBuf>,
}

fn job(key: impl Into<String>, scenario: &'static str, overrides: &[String]) -> Job {
    Job {
        key: key.into(),
        scenario,
        overrides: overrides.to_vec(),
        profile: None,
    }
}

/// The strategies compared in Figs 4.5–4.6.
const VARIANTS: &[(&str, &str, &str)] = &[
    ("decentralized", "decentralized", "delay"),
    ("distributed p=t_z", "distributed", "delay"),
    ("distributed p=t_z-1", "distributed", "delay_minus_one"),
    ("centralized", "centralized", "delay"),
];

/// Gusts of (c) under excitation: standard deviation of the force per horizontal axis \[N\]
/// (0.11 m/s² on a 0.45 kg vehicle: an indoor draught) and correlation time \[s\].
const GUST_STD: f64 = 0.05;
const GUST_TIME_CONSTANT: f64 = 0.5;

fn jobs() -> Vec<Job> {
    let mut jobs = Vec::new();
    // The centralized strategy has no links: one run serves every t_z.
    jobs.push(job(
        "a/centralized",
        "formation_targets",
        &["network.strategy=centralized".to_string()],
    ));
    for tz in 1..=15 {
        for (name, strategy, index) in &VARIANTS[..3] {
            let overrides = [
                format!("network.strategy={strategy}"),
                format!("network.delay_steps={tz}"),
                format!("network.prediction_index={index}"),
            ];
            jobs.push(job(
                format!("a/{name}/{tz}"),
                "formation_targets",
                &overrides,
            ));
        }
    }
    for (name, strategy, _) in &VARIANTS[..2] {
        let overrides = [
            format!("network.strategy={strategy}"),
            "planner.ramp=false".to_string(),
        ];
        jobs.push(job(format!("b/{name}"), "formation_targets", &overrides));
    }
    // (c) with the shipped profile and with the scenario's own `table4_1` (the exact Table 4.1,
    // whose cascade limit-cycles: docs/deviations.md, C14).
    // And both again under gusts (a random force that keeps exciting the formation, as the
    // thesis' noise did), for 60 s.
    let gusts = [
        format!("gusts.std=[{GUST_STD},{GUST_STD},0.0]"),
        format!("gusts.time_constant={GUST_TIME_CONSTANT}"),
        "duration=60.0".to_string(),
    ];
    for (prefix, profile, gusty) in [
        ("c", Some("sim"), false),
        ("c_table", None, false),
        ("c_gust", Some("sim"), true),
        ("c_gust_table", None, true),
    ] {
        for (name, strategy) in [
            ("decentralized", "decentralized"),
            ("distributed p=t_z", "distributed"),
            ("none", "none"),
        ] {
            let mut overrides = vec![format!("network.strategy={strategy}")];
            if gusty {
                overrides.extend(gusts.iter().cloned());
            }
            let mut j = job(
                format!("{prefix}/{name}"),
                "formation_stationary",
                &overrides,
            );
            j.profile = profile.map(PathBuf::from);
            jobs.push(j);
        }
    }
    jobs.push(job("d/single", "oca_single", &[]));
    jobs.push(job("d/formation", "formation_obstacle", &[]));
    jobs.push(job("e/crossing", "ivca_crossing", &[]));
    jobs.push(job("f/square", "formation_square", &[]));
    jobs.push(job("f/pentagon", "formation_pentagon", &[]));
    for strategy in ["distributed", "decentralized"] {
        jobs.push(job(
            format!("g/{strategy}"),
            "formation_crossing",
            &[format!("network.strategy={strategy}")],
        ));
    }
    jobs
}

fn run_job(flight: &Path, job: &Job) -> Result<Value, String> {
    let mut cmd = Command::new(flight);
    cmd.args(["sim", job.scenario, "--json", "--no-log", "--quiet"]);
    if let Some(profile) = &job.profile {
        cmd.arg("--profile").arg(profile);
    }
    for o in &job.overrides {
        cmd.args(["--set", o]);
    }
    let out = cmd.output().map_err(|e| format!("{}: {e}", job.key))?;
    if !out.status.success() {
        return Err(format!(
            "{}: {}",
            job.key,
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    serde_json::from_slice(&out.stdout).map_err(|e| format!("{}: bad JSON: {e}", job.key))
}

/// A finite JSON number (the reports print `–` for the rest).
pub(crate) fn num(v: &Value) -> Option<f64> {
    v.as_f64().filter(|x| x.is_finite())
}

/// `v` with `digits` decimals, `–` for none.
pub(crate) fn fmt(v: Option<f64>, digits: usize) -> String {
    v.map_or("–".to_string(), |x| format!("{x:.digits$}"))
}

/// A variance in m²: 5 decimals, or scientific below 1e-5 (the shipped profile's stationary
/// formation is at rest to ~1e-9 m²).
fn fmt_var(v: Option<f64>) -> String {
    match v {
        Some(x) if x.abs() < 1e-5 => format!("{x:.1e}"),
        _ => fmt(v, 5),
    }
}

/// Runs the sweep with `workers` processes at a time; writes `results/thesis.md` and
/// `results/thesis/*.csv`; returns the report path.
pub fn thesis(root: &Path, flight: &Path, workers: usize) -> Result<PathBuf, String> {
    let dir = root.join("results").join("thesis");
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    // The damped diagnostic profiles of earlier reports are no longer made: the shipped profile
    // has no cascade limit cycle (docs/deviations.md, C14).
    for stale in [
        "controller_sim_damped.toml",
        "controller_table4_1_damped.toml",
    ] {
        let _ = std::fs::remove_file(dir.join(stale));
    }
    let jobs = jobs();
    let results: Mutex<Vec<Option<Value>>> = Mutex::new(vec![None; jobs.len()]);
    let next = AtomicUsize::new(0);
    let errors: Mutex<Vec<String>> = Mutex::new(Vec::new());
    let started = Instant::now();
    std::thread::scope(|scope| {
        for _ in 0..workers.max(1) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(job) = jobs.get(i) else { break };
                    match run_job(flight, job) {
                        Ok(v) => results.lock().map(|mut r| r[i] = Some(v)).unwrap_or(()),
                        Err(e) => errors.lock().map(|mut v| v.push(e)).unwrap_or(()),
                    }
                    eprint!(
                        "\rthesis sweep: {}/{} runs",
                        (i + 1).min(jobs.len()),
                        jobs.len()
                    );
                }
            });
        }
    });
    eprintln!();
    let wall = started.elapsed().as_secs_f64();
    let errors = errors.into_inner().unwrap_or_default();
    if !errors.is_empty() {
        return Err(errors.join("\n"));
    }
    let results = results.into_inner().unwrap_or_default();
    let get = |key: &str| -> &Value {
        jobs.iter()
            .position(|j| j.key == key)
            .and_then(|i| results[i].as_ref())
            .unwrap_or(&Value::Null)
    };

    // Sweep key of strategy `n` at delay `tz` (the centralized run has no delay).
    let akey = |prefix: &str, n: &str, tz: u32| {
        if n == "centralized" {
            format!("{prefix}/centralized")
        } else {
            format!("{prefix}/{n}/{tz}")
        }
    };
    let mut md = String::new();
    let _ = writeln!(md, "# Thesis 4.1 reproduced\n");
    let _ = writeln!(
        md,
        "Made by `cargo xtask thesis`: {} simulations of the nonlinear plants with the `flight` agent, \
         {wall:.1} s wall time on this machine ({workers} at a time). Controller profile `sim` unless noted; \
         e_f is (4.1) with norms (docs/deviations.md, N1), TOA the time all agents are within 0.02 m of \
         the final target set (– = not reached in the scenario's 45 s).\n",
        jobs.len()
    );

    // (a) Figs 4.5–4.6.
    let mut csv = String::from("t_z");
    for (name, _, _) in VARIANTS {
        let _ = write!(csv, ",e_f {name},toa {name}");
    }
    csv.push('\n');
    let _ = writeln!(
        md,
        "## (a) Formation flying and target tracking against delay (Figs 4.5, 4.6)\n"
    );
    let _ = writeln!(
        md,
        "| t_z | e_f dec. | e_f dist. p=t_z | e_f dist. p=t_z−1 | e_f cent. | TOA dec. | TOA dist. p=t_z | TOA dist. p=t_z−1 | TOA cent. |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|");
    let mut dist_beats_dec = true;
    let mut dist_toa_le = true;
    let mut cent_not_best = Vec::new();
    for tz in 1..=15u32 {
        let e: Vec<Option<f64>> = VARIANTS
            .iter()
            .map(|(n, _, _)| num(&get(&akey("a", n, tz))["e_f"]))
            .collect();
        let toa: Vec<Option<f64>> = VARIANTS
            .iter()
            .map(|(n, _, _)| num(&get(&akey("a", n, tz))["toa_final"]))
            .collect();
        let _ = write!(csv, "{tz}");
        for (a, b) in e.iter().zip(&toa) {
            let _ = write!(csv, ",{},{}", a.unwrap_or(f64::NAN), b.unwrap_or(f64::NAN));
        }
        csv.push('\n');
        let _ = writeln!(
            md,
            "| {tz} | {} | {} | {} | {} | {} | {} | {} | {} |",
            fmt(e[0], 4),
            fmt(e[1], 4),
            fmt(e[2], 4),
            fmt(e[3], 4),
            fmt(toa[0], 2),
            fmt(toa[1], 2),
            fmt(toa[2], 2),
            fmt(toa[3], 2)
        );
        let lt = |a: Option<f64>, b: Option<f64>| matches!((a, b), (Some(a), Some(b)) if a < b);
        let le = |a: Option<f64>, b: Option<f64>| matches!((a, b), (Some(a), Some(b)) if a <= b);
        if tz >= 5 && !lt(e[1], e[0]) {
            dist_beats_dec = false;
        }
        // A run that never arrives has an infinite TOA.
        let inf = |v: Option<f64>| Some(v.unwrap_or(f64::INFINITY));
        if !le(inf(toa[1]), inf(toa[0])) {
            dist_toa_le = false;
        }
        if !(le(e[3], e[0]) && le(e[3], e[1]) && le(e[3], e[2])) {
            cent_not_best.push(tz.to_string());
        }
    }
    let verdict = |ok: bool| {
        if ok {
            "holds"
        } else {
            "does not hold at every t_z"
        }
    };
    let _ = writeln!(md, "\n| thesis | here |\n|---|---|");
    let _ = writeln!(
        md,
        "| distributed (p = t_z) has the smaller e_f for t_z ≥ 5 | {} |",
        verdict(dist_beats_dec)
    );
    let _ = writeln!(
        md,
        "| distributed has the better (smaller) TOA for all delays | {} |",
        verdict(dist_toa_le)
    );
    let cent_verdict = if cent_not_best.is_empty() {
        "holds".to_string()
    } else {
        format!("does not hold at t_z = {}", cent_not_best.join(", "))
    };
    let _ = writeln!(
        md,
        "| (future work) centralized e_f ≤ every other strategy | {cent_verdict} |"
    );
    let _ = writeln!(
        md,
        "| p = t_z − 1 better than p = t_z for all delays | see the table |\n"
    );
    std::fs::write(dir.join("delay_sweep.csv"), csv).map_err(|e| e.to_string())?;

    let cent = get("a/centralized");
    let _ = writeln!(
        md,
        "The three formations' references are translates of one another, so with zero delay the formation \
         reference of a synchronised formation is the agent's own position: centralized e_f {} m, pair-distance \
         error {} m. (With the position input weights of Table 4.1, r = 100, the position → attitude cascade \
         has a ≈3.3 Hz limit cycle, pitch ±0.12 rad, which zero delay locks 120° out of phase between the \
         agents: centralized e_f was 0.0133 m and not the smallest at t_z = 1–4. The shipped `sim` profile \
         uses r = 500; docs/deviations.md, C14.)\n",
        fmt(num(&cent["e_f"]), 4),
        fmt(num(&cent["formation_distance_error"]), 4),
    );

    // (b) without the ramp.
    let _ = writeln!(
        md,
        "## (b) Without the reference ramp, t_z = 5 (Figs 4.7, 4.8)\n"
    );
    let _ = writeln!(md, "| strategy | e_f | TOA |\n|---|---|---|");
    for (name, _, _) in &VARIANTS[..2] {
        let v = get(&format!("b/{name}"));
        let _ = writeln!(
            md,
            "| {name} | {} | {} |",
            fmt(num(&v["e_f"]), 4),
            fmt(num(&v["toa_final"]), 2)
        );
    }
    let _ = writeln!(
        md,
        "\nThesis: without the ramp the decentralized strategy has the smaller formation error and the distributed the shorter TOA.\n"
    );

    // (c) Table 4.2.
    let thesis_42 = [
        (
            "decentralized",
            [[0.00142, 0.00077], [0.00267, 0.00159], [0.00267, 0.00088]],
        ),
        (
            "distributed p=t_z",
            [[0.00010, 0.00004], [0.00010, 0.00005], [0.00009, 0.00010]],
        ),
    ];
    let var1 = |key: &str| {
        fmt_var(num(&get(key)["vehicles"][0]["position_variance"][0]))
            + ", "
            + &fmt_var(num(&get(key)["vehicles"][0]["position_variance"][1]))
    };
    let _ = writeln!(
        md,
        "## (c) Stationary formation, t_z = 5: position variances [m²] (Table 4.2)\n\n\
         Variance of the true x and y of each agent over the second half of the 20 s run (the thesis names \
         no window). The scenario has no sensor noise: with the shipped profile the initial offsets have \
         died out by then, and the variances compare what is left of the chain reaction (≈1e-9 m², tens of \
         µm), not the noise-driven 1e-5–1e-3 m² of the thesis. Without any formation coupling (strategy `none`) the agents are at rest with the shipped \
         profile ({} m², agent 1, x, y); with the exact Table 4.1 weights (`table4_1`, the scenario file's \
         profile) they already hold the cascade's limit cycle ({} m², tilts up to 0.14 rad) and, coupled, \
         both strategies saturate the 10° tilt box.\n",
        var1("c/none"),
        var1("c_table/none"),
    );
    let gust_title = |profile: &str| {
        format!(
            "{profile} under gusts (σ = {GUST_STD} N per horizontal axis, τ = {GUST_TIME_CONSTANT} s, \
             60 s, variances over the second half)"
        )
    };
    for (prefix, title) in [
        ("c", "profile `sim` (shipped)".to_string()),
        (
            "c_table",
            "profile `table4_1` (exact Table 4.1: cascade limit cycle, docs/deviations.md C14, N8)"
                .to_string(),
        ),
        ("c_gust", gust_title("profile `sim` (shipped)")),
        ("c_gust_table", gust_title("profile `table4_1`")),
    ] {
        let _ = writeln!(
            md,
            "{title}:\n\n| agent | σx² dec. (thesis) | σy² dec. (thesis) | σx² dist. (thesis) | σy² dist. (thesis) | ratio dec./dist. x, y |\n|---|---|---|---|---|---|"
        );
        let mut ratios = Vec::new();
        for agent in 0..3 {
            let var = |s: &str, axis: usize| {
                num(&get(&format!("{prefix}/{s}"))["vehicles"][agent]["position_variance"][axis])
            };
            let (dx, dy, sx, sy) = (
                var(thesis_42[0].0, 0),
                var(thesis_42[0].0, 1),
                var(thesis_42[1].0, 0),
                var(thesis_42[1].0, 1),
            );
            let r = |a: Option<f64>, b: Option<f64>| a.zip(b).map(|(a, b)| a / b);
            ratios.extend([r(dx, sx), r(dy, sy)]);
            let t = |k: usize, a: usize| thesis_42[k].1[agent][a];
            let _ = writeln!(
                md,
                "| {} | {} ({}) | {} ({}) | {} ({}) | {} ({}) | {}, {} |",
                agent + 1,
                fmt_var(dx),
                t(0, 0),
                fmt_var(dy),
                t(0, 1),
                fmt_var(sx),
                t(1, 0),
                fmt_var(sy),
                t(1, 1),
                fmt(r(dx, sx), 1),
                fmt(r(dy, sy), 1)
            );
        }
        let below = ratios
            .iter()
            .filter(|r| !r.is_some_and(|r| r >= 5.0))
            .count();
        let _ = writeln!(
            md,
            "\nratio ≥ 5 for every agent and axis: {}\n",
            if below == 0 {
                "holds".to_string()
            } else {
                format!("does not hold ({below} of 6 below 5)")
            }
        );
    }
    // Agent 1 under gusts: does the formation (either strategy) hold it closer than its target
    // alone (strategy `none`)?
    let gust_var = |key: &str| {
        (0..2)
            .filter_map(|axis| num(&get(key)["vehicles"][0]["position_variance"][axis]))
            .sum::<f64>()
    };
    let coupled = thesis_42
        .iter()
        .map(|(s, _)| gust_var(&format!("c_gust/{s}")))
        .fold(f64::INFINITY, f64::min);
    let formation_effect = if coupled < gust_var("c_gust/none") {
        "the formation's pull even holds the agents closer than the targets alone do"
    } else {
        "the formation's coupling adds a little to what the targets alone leave"
    };
    let _ = writeln!(
        md,
        "Under gusts, what the variances show depends on the tuning. With the shipped profile the \
         gusts move every agent by a few millimetres, both strategies alike (ratios near 1): its \
         well-damped cascade leaves no chain reaction to damp, and {formation_effect} \
         (strategy `none`, no formation: {} m², agent 1, x, y). With the exact Table 4.1 weights the variances are of the thesis' order \
         (1e-3 m²) and the limit cycle dominates them, gusts or not. The thesis' damping by \
         8.8–31.8 is reproduced as the decay of the start's chain reaction with the shipped \
         profile (first table), not as the damping of a sustained one.\n",
        var1("c_gust/none"),
    );
    let _ = writeln!(
        md,
        "Thesis: distributed damps the variance by 8.8 to 31.8 times.\n"
    );

    // (d)–(f).
    let _ = writeln!(md, "## (d)–(f) Avoidance and larger formations\n");
    let _ = writeln!(
        md,
        "| scenario | min obstacle distance [m] | min inter-vehicle distance [m] | e_f | pair-distance error [m] | TOA [s] |\n|---|---|---|---|---|---|"
    );
    for (key, label) in [
        ("d/single", "(d) OCA, one agent (Fig. 4.12)"),
        ("d/formation", "(d) OCA, formation of three (Fig. 4.13)"),
        ("e/crossing", "(e) IVCA, two agents crossing (Fig. 4.15)"),
        ("f/square", "(f) formation of four"),
        ("f/pentagon", "(f) formation of five"),
    ] {
        let v = get(key);
        let _ = writeln!(
            md,
            "| {label} | {} | {} | {} | {} | {} |",
            fmt(num(&v["min_obstacle_distance"]), 3),
            fmt(num(&v["min_distance"]), 3),
            fmt(num(&v["e_f"]), 4),
            fmt(num(&v["formation_distance_error"]), 4),
            fmt(num(&v["toa_final"]), 2)
        );
    }
    let _ = writeln!(
        md,
        "\nr_obs = 0.5 m, r_obs,lim = 0.8 m. Thesis: the single agent enters r_obs at t ≈ 10–15 s with Table 4.1's \
         weights; the crossing agents never come closer than r_obs,lim.\n"
    );

    // (g).
    let _ = writeln!(
        md,
        "## (g) Two formations crossing (future work of 4.1.5 and chapter 6)\n\n\
         `formation_crossing`: triangle A (agents 1–3) flies +6 m in x, triangle B (agents 4–6, inverted) −6 m, \
         passing each other; the apexes (agents 3 and 6) meet head-on on y = 2 m, every other cross pair stays \
         ≥ 2.4 m apart. Pair distances are constrained only inside a formation; every agent avoids every other \
         (IVCA) at the position its strategy gives — for the distributed strategy the shared formation \
         prediction at p = t_z = 5.\n\n\
         | strategy | min inter-vehicle distance [m] | pair-distance error [m] | e_f | TOA [s] |\n|---|---|---|---|---|"
    );
    for strategy in ["distributed", "decentralized"] {
        let v = get(&format!("g/{strategy}"));
        let _ = writeln!(
            md,
            "| {strategy} | {} | {} | {} | {} |",
            fmt(num(&v["min_distance"]), 3),
            fmt(num(&v["formation_distance_error"]), 4),
            fmt(num(&v["e_f"]), 4),
            fmt(num(&v["toa_final"]), 2)
        );
    }
    let g = |s: &str| num(&get(&format!("g/{s}"))["min_distance"]);
    let side = |d: Option<f64>| match d {
        Some(d) if d >= 0.8 => "outside r_obs,lim = 0.8 m",
        Some(d) if d >= 0.5 => "inside r_obs,lim = 0.8 m but outside r_obs = 0.5 m",
        Some(_) => "inside r_obs = 0.5 m",
        None => "–",
    };
    let _ = writeln!(
        md,
        "\nClosest approach (the head-on apexes): distributed {} ({}), decentralized {} ({}).\n",
        fmt(g("distributed"), 3),
        side(g("distributed")),
        fmt(g("decentralized"), 3),
        side(g("decentralized"))
    );
    let path = root.join("results").join("thesis.md");
    std::fs::write(&path, md).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(path)
}
