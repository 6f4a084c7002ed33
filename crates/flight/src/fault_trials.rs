//! Fault trials: a scenario flown in process once without faults and once per injected fault
//! ([`sim::faults`]), each run judged against the flight stack's promises — it recovers (the
//! vehicles end where the fault-free run ends), or the failsafe reacts as
//! [`crate::failsafe`] defines for the fault; no PWM outside \[0, 100\] % or not finite, no
//! vehicles closer than [`COLLISION_DISTANCE`], no ground contact faster than
//! [`MAX_IMPACT_SPEED`]. `flight faults` prints the table; `cargo xtask reliability` puts it in
//! `results/reliability.md`.

use serde::Serialize;

use crate::failsafe::{Reaction, Transition, Trigger};
use crate::simulate::{SimulateError, fly};
use sim::Scenario;

/// Closer than this, two vehicles collide \[m\] (two 0.2 m rotor discs touching, with margin).
pub const COLLISION_DISTANCE: f64 = 0.5;
/// A ground contact faster than this is a crash \[m/s\] (the bound).
pub const MAX_IMPACT_SPEED: f64 = 0.5;
/// A recovered run ends within this of the fault-free run's final positions \[m\].
pub const RECOVERY_TOLERANCE: f64 = 0.25;

/// What a trial expects of the flight stack.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Expected {
    /// No failsafe; the vehicles end where the fault-free run ends.
    Recovered,
    /// This failsafe trigger and reaction, on a vehicle other than the faulty one when `peers`.
    Failsafe {
        /// The trigger.
        trigger: Trigger,
        /// Its reaction.
        reaction: Reaction,
        /// Whether the faulty vehicle's peers react (a peer vanishing), not the vehicle.
        peers: bool,
    },
    /// Either: recovered, or this failsafe reaction (on the faulty vehicle) — a fault at the
    /// edge of what the estimator bridges.
    RecoveredOrFailsafe {
        /// The trigger.
        trigger: Trigger,
        /// Its reaction.
        reaction: Reaction,
    },
    /// The fault needs the flight's processes (`flight sil`).
    SilOnly,
}

/// One fault to try.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Trial {
    /// Short name (the fault kind and its size).
    pub name: String,
    /// The `[[faults]]` entry, as TOML.
    pub fault_toml: String,
    /// What the flight stack must do.
    pub expected: Expected,
}

/// The standard fault trials (one of each kind the runner injects, `mission::faults`), on `vehicle` from `start` \[s\].
pub fn standard_trials(vehicle: usize, start: f64) -> Vec<Trial> {
    let trial = |name: &str, body: &str, expected| Trial {
        name: name.to_string(),
        fault_toml: format!("[[faults]]\nvehicle = {vehicle}\nstart = {start:?}\n{body}\n"),
        expected,
    };
    let failsafe = |trigger, reaction, peers| Expected::Failsafe {
        trigger,
        reaction,
        peers,
    };
    use Expected::Recovered;
    vec![
        trial(
            "imu_nan 0.2 s",
            "kind = \"imu_nan\"\nduration = 0.2",
            Recovered,
        ),
        trial(
            "imu_dropout 0.1 s",
            "kind = \"imu_dropout\"\nduration = 0.1",
            Recovered,
        ),
        // Half a second without the gyro: the vehicle turns unseen (0.04 rad of pitch here) and
        // its estimate drifts from the fixes; it recovers when the gate's lock-out recovery
        // re-initialises the position in time, and descends (as when the fixes stop) when not.
        trial(
            "imu_dropout 0.5 s",
            "kind = \"imu_dropout\"\nduration = 0.5",
            Expected::RecoveredOrFailsafe {
                trigger: Trigger::PositionLost,
                reaction: Reaction::Descend,
            },
        ),
        trial(
            "accel_saturation 0.5 s",
            "kind = \"accel_saturation\"\nduration = 0.5",
            Recovered,
        ),
        trial(
            "uwb_outliers 2 m, 3 s",
            "kind = \"uwb_outliers\"\nduration = 3.0\nmagnitude = 2.0",
            Recovered,
        ),
        trial(
            "fix_loss 3 s",
            "kind = \"fix_loss\"\nduration = 3.0",
            failsafe(Trigger::PositionLost, Reaction::Descend, false),
        ),
        trial(
            "delay_spike 30 steps, 2 s",
            "kind = \"delay_spike\"\nduration = 2.0\nsteps = 30",
            Recovered,
        ),
        trial(
            "packet_loss 50 %, 5 s",
            "kind = \"packet_loss\"\nduration = 5.0\nprobability = 0.5",
            Recovered,
        ),
        trial(
            "reordering 5 steps, 5 s",
            "kind = \"reordering\"\nduration = 5.0\nsteps = 5",
            Recovered,
        ),
        trial(
            "peer_vanish",
            "kind = \"peer_vanish\"",
            failsafe(Trigger::PeerLost, Reaction::Hold, true),
        ),
        trial(
            "motor_loss 30 % (motor 0)",
            "kind = \"motor_loss\"\nmotor = 0\nthrust_factor = 0.7",
            Recovered,
        ),
        trial(
            "deadline_misses 0.5 s",
            "kind = \"deadline_misses\"\nduration = 0.5",
            failsafe(Trigger::DeadlineMisses, Reaction::Land, false),
        ),
        trial(
            "task_kill",
            "kind = \"task_kill\"\nrestart_after = 2.0",
            Expected::SilOnly,
        ),
    ]
}

/// How a trial ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "verdict", rename_all = "snake_case")]
pub enum Verdict {
    /// No failsafe, and the vehicles ended where the fault-free run ended.
    Recovered,
    /// The failsafe reacted (the transitions, as `vehicle: trigger → reaction`).
    Failsafe {
        /// What happened.
        reactions: Vec<String>,
    },
    /// No failsafe, but a vehicle ended away from the fault-free run's end.
    NotRecovered {
        /// By how much \[m\].
        deviation: f64,
    },
    /// A bound was broken or the run failed.
    Crash {
        /// Which.
        reason: String,
    },
    /// Not run in process (needs `flight sil`).
    SilOnly,
}

/// The record of one trial.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrialOutcome {
    /// The trial.
    pub trial: Trial,
    /// How it ended.
    pub verdict: Verdict,
    /// Whether the verdict is what the trial expects.
    pub as_expected: bool,
    /// Smallest distance between two vehicles \[m\].
    pub min_separation: f64,
    /// Fastest ground contact \[m/s\] (0 without one).
    pub max_impact_speed: f64,
    /// Smallest and largest PWM the autopilots commanded \[%\].
    pub pwm_range: [f64; 2],
    /// Commands with a motor not finite.
    pub nonfinite_commands: usize,
    /// Largest distance of a vehicle's final position from the fault-free run's \[m\].
    pub final_deviation: f64,
    /// Each vehicle's failsafe mode at the end (`Flying` without transitions).
    pub final_modes: Vec<crate::failsafe::Mode>,
    /// Every failsafe transition (vehicle, transition).
    #[serde(skip)]
    pub transitions: Vec<(usize, Transition)>,
}

/// Final positions of a run's vehicles.
fn final_positions(run: &sim::RunResult<crate::AgentTelemetry>) -> Vec<[f64; 3]> {
    run.vehicles
        .iter()
        .map(|v| v.states.last().map_or([0.0; 3], |x| [x[0], x[1], x[2]]))
        .collect()
}

/// Flies `base` (the text of a scenario file, with `overrides`) without faults, then with each
/// of `trials`; `progress(done, total)` after each run.
pub fn run_trials(
    base: &str,
    overrides: &[(String, String)],
    config: fmpc::cascade::CascadeConfig,
    trials: &[Trial],
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Vec<TrialOutcome>, SimulateError> {
    let pairs: Vec<(&str, &str)> = overrides
        .iter()
        .map(|(k, v)| (k.as_str(), v.as_str()))
        .collect();
    let nominal_scenario = Scenario::from_toml_str_with_overrides(base, &pairs)?;
    let (nominal, _) = fly(&nominal_scenario, config, &mut |_| {})?;
    let reference = final_positions(&nominal);
    progress(1, trials.len() + 1);
    let mut outcomes = Vec::with_capacity(trials.len());
    for (k, trial) in trials.iter().enumerate() {
        let text = format!("{base}\n{}", trial.fault_toml);
        // A trial's fault entry is ours: an error in it is the caller's to see, not a crash.
        let scenario = Scenario::from_toml_str_with_overrides(&text, &pairs)?;
        let outcome = if trial.expected == Expected::SilOnly {
            TrialOutcome {
                trial: trial.clone(),
                verdict: Verdict::SilOnly,
                as_expected: true,
                min_separation: f64::NAN,
                max_impact_speed: 0.0,
                pwm_range: [f64::NAN; 2],
                nonfinite_commands: 0,
                final_deviation: f64::NAN,
                final_modes: Vec::new(),
                transitions: Vec::new(),
            }
        } else {
            judge(
                trial,
                &scenario,
                fly(&scenario, config, &mut |_| {}),
                &reference,
            )
        };
        outcomes.push(outcome);
        progress(k + 2, trials.len() + 1);
    }
    Ok(outcomes)
}

type Flown = Result<(sim::RunResult<crate::AgentTelemetry>, Vec<Vec<Transition>>), SimulateError>;

/// The verdict on one trial's run.
fn judge(trial: &Trial, scenario: &Scenario, flown: Flown, reference: &[[f64; 3]]) -> TrialOutcome {
    let mut outcome = TrialOutcome {
        trial: trial.clone(),
        verdict: Verdict::Recovered,
        as_expected: false,
        min_separation: f64::INFINITY,
        max_impact_speed: 0.0,
        pwm_range: [f64::INFINITY, f64::NEG_INFINITY],
        nonfinite_commands: 0,
        final_deviation: 0.0,
        final_modes: Vec::new(),
        transitions: Vec::new(),
    };
    let (run, transitions) = match flown {
        Ok(r) => r,
        Err(e) => {
            outcome.verdict = Verdict::Crash {
                reason: e.to_string(),
            };
            return outcome;
        }
    };
    for v in &run.vehicles {
        for pwm in &v.commanded_pwm {
            for &m in pwm.iter() {
                if m.is_finite() {
                    outcome.pwm_range[0] = outcome.pwm_range[0].min(m);
                    outcome.pwm_range[1] = outcome.pwm_range[1].max(m);
                } else {
                    outcome.nonfinite_commands += 1;
                }
            }
        }
    }
    // The same bounds the soak judges (`soak::SoakReport::judge`), from the run's metrics.
    outcome.min_separation = run.metrics.min_separation();
    outcome.max_impact_speed = run.metrics.max_impact_speed();
    outcome.final_deviation = final_positions(&run)
        .iter()
        .zip(reference)
        .map(|(p, r)| {
            ((p[0] - r[0]).powi(2) + (p[1] - r[1]).powi(2) + (p[2] - r[2]).powi(2)).sqrt()
        })
        .fold(0.0, f64::max);
    outcome.final_modes = transitions
        .iter()
        .map(|list| {
            list.last()
                .map_or(crate::failsafe::Mode::Flying, |t| t.mode)
        })
        .collect();
    outcome.transitions = transitions
        .iter()
        .enumerate()
        .flat_map(|(i, list)| list.iter().map(move |t| (i, *t)))
        .collect();
    outcome.verdict = if outcome.nonfinite_commands > 0 {
        Verdict::Crash {
            reason: format!("{} commands not finite", outcome.nonfinite_commands),
        }
    } else if outcome.pwm_range[0] < 0.0 || outcome.pwm_range[1] > 100.0 {
        Verdict::Crash {
            reason: format!(
                "PWM outside [0, 100] %: {:.1} … {:.1}",
                outcome.pwm_range[0], outcome.pwm_range[1]
            ),
        }
    } else if outcome.min_separation < COLLISION_DISTANCE {
        Verdict::Crash {
            reason: format!("vehicles {:.2} m apart", outcome.min_separation),
        }
    } else if outcome.max_impact_speed > MAX_IMPACT_SPEED {
        Verdict::Crash {
            reason: format!("ground contact at {:.2} m/s", outcome.max_impact_speed),
        }
    } else if !outcome.transitions.is_empty() {
        Verdict::Failsafe {
            reactions: outcome
                .transitions
                .iter()
                .map(|(i, t)| format!("{i}: {:?} → {:?}", t.trigger, t.reaction))
                .collect(),
        }
    } else if outcome.final_deviation > RECOVERY_TOLERANCE {
        Verdict::NotRecovered {
            deviation: outcome.final_deviation,
        }
    } else {
        Verdict::Recovered
    };
    let faulty: Vec<usize> = scenario.faults.iter().map(|f| f.vehicle).collect();
    outcome.as_expected = match (trial.expected, &outcome.verdict) {
        (Expected::Recovered | Expected::RecoveredOrFailsafe { .. }, Verdict::Recovered) => true,
        (Expected::RecoveredOrFailsafe { trigger, reaction }, Verdict::Failsafe { .. }) => {
            outcome.transitions.iter().all(|(i, t)| {
                faulty.contains(i)
                    && (t.trigger == trigger
                        && (t.reaction == reaction || t.reaction == Reaction::MotorsOff))
            }) && faulty
                .iter()
                .all(|i| outcome.final_modes.get(*i) == Some(&crate::failsafe::Mode::Landed))
        }
        (
            Expected::Failsafe {
                trigger,
                reaction,
                peers,
            },
            Verdict::Failsafe { .. },
        ) => {
            // The expected reaction happened on the right vehicles, and nothing else did; a
            // descent or landing ends on the ground with the motors off.
            let right_vehicle = |i: usize| faulty.contains(&i) != peers;
            let landed = |i: usize| {
                !matches!(reaction, Reaction::Descend | Reaction::Land)
                    || outcome.final_modes.get(i) == Some(&crate::failsafe::Mode::Landed)
            };
            outcome.transitions.iter().any(|(i, t)| {
                right_vehicle(*i) && t.trigger == trigger && t.reaction == reaction && landed(*i)
            }) && outcome.transitions.iter().all(|(_, t)| {
                t.trigger == trigger
                    || (t.trigger == Trigger::Command && t.reaction == Reaction::MotorsOff)
                    || t.reaction == Reaction::None
            })
        }
        _ => false,
    };
    outcome
}

/// The outcomes as a markdown table.
pub fn markdown(outcomes: &[TrialOutcome]) -> String {
    let mut s = String::from(
        "| fault | expected | outcome | as expected | final modes | min separation [m] | max ground impact [m/s] | PWM range [%] | final deviation [m] |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for o in outcomes {
        let expected = match o.trial.expected {
            Expected::Recovered => "recovered".to_string(),
            Expected::Failsafe {
                trigger, reaction, ..
            } => format!("failsafe {trigger:?} → {reaction:?}"),
            Expected::RecoveredOrFailsafe { trigger, reaction } => {
                format!("recovered, or failsafe {trigger:?} → {reaction:?}")
            }
            Expected::SilOnly => "SIL only".to_string(),
        };
        let verdict = match &o.verdict {
            Verdict::Recovered => "recovered".to_string(),
            Verdict::Failsafe { reactions } => format!("failsafe ({})", reactions.join("; ")),
            Verdict::NotRecovered { deviation } => format!("not recovered ({deviation:.2} m off)"),
            Verdict::Crash { reason } => format!("**crash**: {reason}"),
            Verdict::SilOnly => "see the SIL tests".to_string(),
        };
        let num = |v: f64, digits: usize| {
            if v.is_finite() {
                format!("{v:.digits$}")
            } else {
                "–".to_string()
            }
        };
        s.push_str(&format!(
            "| {} | {expected} | {verdict} | {} | {} | {} | {} | {} … {} | {} |\n",
            o.trial.name,
            if o.as_expected { "yes" } else { "**no**" },
            o.final_modes
                .iter()
                .map(|m| format!("{m:?}"))
                .collect::<Vec<_>>()
                .join(", "),
            num(o.min_separation, 2),
            num(o.max_impact_speed, 2),
            num(o.pwm_range[0], 1),
            num(o.pwm_range[1], 1),
            num(o.final_deviation, 3),
        ));
    }
    s
}
