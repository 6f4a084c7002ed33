//! The deterministic multi-rate scenario runner (timing model in the crate docs).

use crate::SimError;
use crate::autopilot::{Autopilot, Observation, Reference};
use crate::metrics::Metrics;
use crate::plant::{GroundContact, Plant};
use crate::scenario::Scenario;
use model::{Params, Pwm, State};
use nalgebra::Vector3;

/// Something that happened during a run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Event {
    /// A vehicle reached the ground from the air.
    GroundContact(GroundContact),
    /// A vehicle's actuators were saturated (a motor at a PWM limit or a command clipped) from
    /// the control step at `start` until the first unsaturated one at `end` (or the run's end).
    Saturation {
        /// Index of the vehicle.
        vehicle: usize,
        /// First saturated control step \[s\].
        start: f64,
        /// First unsaturated control step after it, or the end of the run \[s\].
        end: f64,
    },
}

impl Event {
    /// When the event began \[s\].
    pub fn time(&self) -> f64 {
        match self {
            Event::GroundContact(c) => c.t,
            Event::Saturation { start, .. } => *start,
        }
    }
}

/// One vehicle's record, one entry per control step (aligned with [`RunResult::t`]).
#[derive(Clone, Debug, PartialEq)]
pub struct VehicleTrace<T> {
    /// The vehicle's parameters.
    pub params: Params,
    /// True state at the control step, before the autopilot is called.
    pub states: Vec<State>,
    /// The command as applied to the motors' input, after clamping \[%\].
    pub pwm: Vec<Pwm>,
    /// The command the autopilot returned, before clamping \[%\].
    pub commanded_pwm: Vec<Pwm>,
    /// The PWM the motors ran at when the command was given (differs from `pwm` only with a
    /// motor lag) \[%\].
    pub motor_pwm: Vec<Pwm>,
    /// Whether the actuators were saturated: a motor of `pwm` at a limit or a command clipped.
    pub saturated: Vec<bool>,
    /// Reference in force.
    pub references: Vec<Reference>,
    /// True external force at the control step \[N, world frame\].
    pub disturbances: Vec<Vector3<f64>>,
    /// The autopilot's telemetry.
    pub telemetry: Vec<T>,
    /// Commands with at least one motor outside `[pwm_min, pwm_max]` or not finite.
    pub out_of_range_commands: usize,
}

/// The record of a run.
#[derive(Clone, Debug, PartialEq)]
pub struct RunResult<T> {
    /// Scenario name.
    pub scenario: String,
    /// Scenario seed.
    pub seed: u64,
    /// Controller period \[s\].
    pub control_dt: f64,
    /// Time of each control step \[s\]: `k Δ`, `k = 0..=K`.
    pub t: Vec<f64>,
    /// Per vehicle, in scenario order.
    pub vehicles: Vec<VehicleTrace<T>>,
    /// Ground contacts and saturation intervals, by start time.
    pub events: Vec<Event>,
    /// Metrics computed from the above.
    pub metrics: Metrics,
}

/// Runs `scenario` with one autopilot per vehicle (same order). `progress` receives the
/// fraction done in `[0, 1]`, at most about 100 times. Deterministic: the same scenario and
/// autopilots give bit-identical results.
pub fn run<A: Autopilot>(
    scenario: &Scenario,
    autopilots: &mut [A],
    progress: &mut dyn FnMut(f64),
) -> Result<RunResult<A::Telemetry>, SimError> {
    scenario.validate()?;
    let n = scenario.vehicles.len();
    if autopilots.len() != n {
        return Err(SimError::AutopilotCount {
            vehicles: n,
            autopilots: autopilots.len(),
        });
    }
    let h = scenario.plant_dt();
    let sub = scenario.plant_steps_per_control();
    let steps = scenario.control_steps();
    let rate = scenario.controller_rate_hz;
    let mut plants: Vec<Plant> = (0..n)
        .map(|i| {
            Plant::new(
                i,
                scenario.vehicles[i].params,
                scenario.initial_state(i),
                h,
                scenario.motor_time_constant,
            )
        })
        .collect();
    let mut traces: Vec<VehicleTrace<A::Telemetry>> = plants
        .iter()
        .map(|p| VehicleTrace {
            params: *p.params(),
            states: Vec::with_capacity(steps + 1),
            pwm: Vec::with_capacity(steps + 1),
            commanded_pwm: Vec::with_capacity(steps + 1),
            motor_pwm: Vec::with_capacity(steps + 1),
            saturated: Vec::with_capacity(steps + 1),
            references: Vec::with_capacity(steps + 1),
            disturbances: Vec::with_capacity(steps + 1),
            telemetry: Vec::with_capacity(steps + 1),
            out_of_range_commands: 0,
        })
        .collect();
    let mut times = Vec::with_capacity(steps + 1);
    let mut events = Vec::new();
    let mut saturated_since: Vec<Option<f64>> = vec![None; n];
    let report_every = steps.div_ceil(100).max(1);

    for k in 0..=steps {
        let t = k as f64 / rate;
        times.push(t);
        for (i, (plant, autopilot)) in plants.iter_mut().zip(autopilots.iter_mut()).enumerate() {
            let reference = scenario.reference_at(i, t);
            let state = *plant.state();
            let observation = Observation {
                vehicle: i,
                t,
                state: &state,
                reference: &reference,
                known_disturbance: scenario.known_disturbance_at(i, t),
            };
            let motors = plant.motor_pwm();
            let (command, telemetry) = autopilot.step(&observation);
            let report = plant.command(&command);
            let saturated = plant.is_saturated(&report);
            match (saturated, saturated_since[i]) {
                (true, None) => saturated_since[i] = Some(t),
                (false, Some(start)) => {
                    events.push(Event::Saturation {
                        vehicle: i,
                        start,
                        end: t,
                    });
                    saturated_since[i] = None;
                }
                _ => {}
            }
            let trace = &mut traces[i];
            trace.states.push(state);
            trace.pwm.push(report.applied);
            trace.commanded_pwm.push(command);
            trace.motor_pwm.push(motors);
            trace.saturated.push(saturated);
            trace.references.push(reference);
            trace.disturbances.push(scenario.disturbance_at(i, t));
            trace.telemetry.push(telemetry);
            trace.out_of_range_commands = plant.out_of_range_commands();
        }
        if k.is_multiple_of(report_every) {
            progress(k as f64 / steps as f64);
        }
        if k == steps {
            break;
        }
        for s in 0..sub {
            let tp = (k * sub + s) as f64 * h;
            for (i, plant) in plants.iter_mut().enumerate() {
                let d = scenario.disturbance_at(i, tp);
                if let Some(contact) = plant.step(&d)? {
                    events.push(Event::GroundContact(contact));
                }
            }
        }
    }
    let end = steps as f64 / rate;
    for (vehicle, since) in saturated_since.iter().enumerate() {
        if let Some(start) = *since {
            events.push(Event::Saturation {
                vehicle,
                start,
                end,
            });
        }
    }
    events.sort_by(|a, b| a.time().total_cmp(&b.time()));
    if !steps.is_multiple_of(report_every) {
        progress(1.0);
    }
    let control_dt = scenario.control_dt();
    let metrics = Metrics::compute(&times, &traces, &events, control_dt);
    Ok(RunResult {
        scenario: scenario.name.clone(),
        seed: scenario.seed,
        control_dt,
        t: times,
        vehicles: traces,
        events,
        metrics,
    })
}
