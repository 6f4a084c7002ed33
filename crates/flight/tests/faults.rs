//! Issue 11's fault injection, in process: the three-vehicle formation of `sil_formation`,
//! flown on its simulated IMU and UWB, meets each standard fault of
//! [`flight::fault_trials::standard_trials`] on vehicle 1 at t = 10 s. Every trial ends as the
//! flight stack promises: recovered (back where the fault-free flight ends), or the failsafe's
//! defined reaction; never a PWM outside [0, 100] %, a collision, or a hard ground contact.

use flight::fault_trials::{Expected, Verdict, markdown, run_trials, standard_trials};

#[test]
fn every_standard_fault_recovers_or_meets_its_failsafe_reaction() {
    let base = std::fs::read_to_string(sim::scenarios_dir().join("sil_formation.toml")).unwrap();
    let (config, _) = flight::config::load_profile("flight").unwrap();
    let overrides = vec![("duration".to_string(), "30".to_string())];
    let trials = standard_trials(1, 10.0);
    let outcomes = run_trials(&base, &overrides, config, &trials, &mut |_, _| {}).unwrap();
    let table = markdown(&outcomes);
    println!("{table}");
    assert_eq!(outcomes.len(), 13);
    for o in &outcomes {
        assert!(o.as_expected, "{}: {:?}\n{table}", o.trial.name, o.verdict);
        if o.trial.expected != Expected::SilOnly {
            assert!(!matches!(o.verdict, Verdict::Crash { .. }), "{table}");
            assert!(o.pwm_range[0] >= 0.0 && o.pwm_range[1] <= 100.0, "{table}");
            assert_eq!(o.nonfinite_commands, 0, "{table}");
        }
    }
}

/// `flight sim` on a scenario file with a `[[faults]]` entry says which faults it flew and how
/// the failsafe reacted, and its log carries the same lines on `/log` at their times.
#[test]
fn flight_sim_reports_the_faults_and_the_failsafe_reactions() {
    let base = std::fs::read_to_string(sim::scenarios_dir().join("sil_formation.toml")).unwrap();
    let path =
        std::env::temp_dir().join(format!("quadswarm-sim-fault-{}.toml", std::process::id()));
    std::fs::write(
        &path,
        format!(
            "{base}\n[[faults]]\nkind = \"fix_loss\"\nvehicle = 2\nstart = 5.0\nduration = 3.0\n"
        ),
    )
    .unwrap();
    let log = path.with_extension("mcap");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_flight"))
        .args([
            "sim",
            path.to_str().unwrap(),
            "--log",
            log.to_str().unwrap(),
            "--quiet",
            "--set",
            "duration=8",
        ])
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&path);
    let file = flight::log_reader::read(&log).expect("the log reads");
    let _ = std::fs::remove_file(&log);
    let lines: Vec<(u64, String)> = file
        .messages_of("/log")
        .map(|m| {
            (
                m.log_time_ns,
                m.data["message"].as_str().unwrap_or("").to_owned(),
            )
        })
        .collect();
    let at = |needle: &str| {
        lines
            .iter()
            .find(|(_, text)| text.contains(needle))
            .map(|l| l.0)
    };
    assert_eq!(
        at("fault: fix_loss on vehicle 2 from 5.00 s for 3.00 s"),
        Some(5_000_000_000),
        "{lines:?}"
    );
    let descend = at("vehicle 2: PositionLost → Descend").expect("the reaction is logged");
    // The fix timeout (1 s) after the last fix before 5 s.
    assert!(
        (5_500_000_000..6_500_000_000).contains(&descend),
        "{lines:?}"
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("fault: fix_loss on vehicle 2 from 5.00 s for 3.00 s"),
        "{text}"
    );
    assert!(
        text.contains("vehicle 2: PositionLost → Descend (mode Landing)"),
        "{text}"
    );
    assert_eq!(text.matches("failsafe: ").count(), 1, "{text}");
}

/// A 3 s fix loss makes a vehicle descend and land on its IMU-propagated estimate, which may be
/// several centimetres off near the ground. Over many noise realisations (seeds) every such
/// landing touches down below the 0.5 m/s: without the landing's sink limit and the
/// thrust condition on "low and slow", 3 of 12 seeds touched down at 0.6–3.6 m/s (a false
/// touchdown from a thrust step clipping the accelerometer, the motors stopped 6 cm up).
#[test]
fn fix_loss_landings_touch_down_gently_whatever_the_noise() {
    let base = std::fs::read_to_string(sim::scenarios_dir().join("sil_formation.toml")).unwrap();
    let text = format!(
        "{base}\n[[faults]]\nkind = \"fix_loss\"\nvehicle = 2\nstart = 12.0\nduration = 3.0\n"
    );
    let (config, _) = flight::config::load_profile("flight").unwrap();
    let mut worst: f64 = 0.0;
    for seed in 0..12 {
        let scenario = sim::Scenario::from_toml_str_with_overrides(
            &text,
            &[("duration", "30"), ("seed", &seed.to_string())],
        )
        .unwrap();
        let (run, transitions) = flight::simulate::fly(&scenario, config, &mut |_| {}).unwrap();
        let landed = transitions[2]
            .last()
            .is_some_and(|t| t.mode == flight::failsafe::Mode::Landed);
        assert!(landed, "seed {seed}: {:?}", transitions[2]);
        let impact = run.metrics.vehicles[2].max_impact_speed.unwrap_or(0.0);
        assert!(impact < 0.5, "seed {seed}: touchdown at {impact:.2} m/s");
        worst = worst.max(impact);
    }
    println!("fastest fix-loss touchdown over 12 seeds: {worst:.3} m/s");
}
