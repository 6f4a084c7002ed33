//! The deterministic multi-rate scenario runner (timing model in the crate docs).

use crate::SimError;
use crate::autopilot::{Autopilot, Observation, Reference};
use crate::metrics::Metrics;
use crate::network::{Network, Packet, Strategy};
use crate::payload::{PayloadBody, PayloadState, PayloadWorld, SLACK_TENSION};
use crate::plant::GroundContact;
use crate::scenario::Scenario;
use crate::sensors::Measurement;
use crate::world::{World, WorldOutput};
use model::payload::PayloadPose;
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
    /// The formation reference x_i,ref the autopilot flew ([`Autopilot::formation_reference`]).
    pub formation_references: Vec<Option<[f64; 2]>>,
    /// The packets the autopilot sent, one per control step, when the scenario has a network
    /// (empty otherwise).
    pub packets: Vec<Packet>,
    /// Commands with at least one motor outside `[pwm_min, pwm_max]` or not finite.
    pub out_of_range_commands: usize,
    /// IMU samples delivered to the autopilot.
    pub imu_samples: usize,
    /// UWB fixes delivered to the autopilot.
    pub range_fixes: usize,
}

impl<T> VehicleTrace<T> {
    /// An empty record of a vehicle with `params`, room for `steps` control steps.
    pub fn with_capacity(params: Params, steps: usize) -> Self {
        Self {
            params,
            states: Vec::with_capacity(steps),
            pwm: Vec::with_capacity(steps),
            commanded_pwm: Vec::with_capacity(steps),
            motor_pwm: Vec::with_capacity(steps),
            saturated: Vec::with_capacity(steps),
            references: Vec::with_capacity(steps),
            disturbances: Vec::with_capacity(steps),
            telemetry: Vec::with_capacity(steps),
            formation_references: Vec::with_capacity(steps),
            packets: Vec::new(),
            out_of_range_commands: 0,
            imu_samples: 0,
            range_fixes: 0,
        }
    }
}

/// The payload's record, one entry per control step (aligned with [`RunResult::t`]).
#[derive(Clone, Debug, PartialEq)]
pub struct PayloadTrace {
    /// The payload.
    pub body: PayloadBody,
    /// Pose and velocities at the control steps.
    pub states: Vec<PayloadState>,
    /// Pose reference in force.
    pub references: Vec<PayloadPose>,
    /// Tether tensions, `tensions[i][k]` for tether i at control step k \[N\].
    pub tensions: Vec<Vec<f64>>,
    /// Tethers going from taut to slack, counted at the plant rate.
    pub slack_events: usize,
    /// When each of those happened \[s\].
    pub slack_times: Vec<f64>,
    /// Smallest tension at the plant rate (after the first payload step) \[N\].
    pub min_tension: f64,
    /// Largest tension at the plant rate \[N\].
    pub max_tension: f64,
    /// Whether each tether was taut after the last watched plant step.
    taut: Vec<bool>,
}

impl PayloadTrace {
    /// An empty record of `body`, with room for `steps` control steps; every tether taut.
    pub fn new(body: PayloadBody, steps: usize) -> Self {
        let tethers = body.tethers();
        Self {
            body,
            states: Vec::with_capacity(steps),
            references: Vec::with_capacity(steps),
            tensions: vec![Vec::with_capacity(steps); tethers],
            slack_events: 0,
            slack_times: Vec::new(),
            min_tension: f64::INFINITY,
            max_tension: 0.0,
            taut: vec![true; tethers],
        }
    }

    /// Records a control step: the payload's state and tensions, and the pose reference in
    /// force (the payload's own pose without one).
    pub fn record(&mut self, payload: &PayloadWorld, reference: Option<PayloadPose>) {
        let state = payload.state();
        self.states.push(state);
        self.references
            .push(reference.unwrap_or_else(|| state.pose()));
        for (series, &tension) in self.tensions.iter_mut().zip(payload.tensions()) {
            series.push(tension);
        }
    }

    /// Watches the tensions after a plant step ending at `t` \[s\]: their range, and each
    /// tether going from taut to slack (below [`SLACK_TENSION`]).
    pub fn watch(&mut self, payload: &PayloadWorld, t: f64) {
        for (taut, &tension) in self.taut.iter_mut().zip(payload.tensions()) {
            self.min_tension = self.min_tension.min(tension);
            self.max_tension = self.max_tension.max(tension);
            let now_taut = tension >= SLACK_TENSION;
            if *taut && !now_taut {
                self.slack_events += 1;
                self.slack_times.push(t);
            }
            *taut = now_taut;
        }
    }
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
    /// The payload's record, with a scenario payload.
    pub payload: Option<PayloadTrace>,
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
    run_observed(scenario, autopilots, progress, &mut |_| {})
}

/// What a run has recorded so far, shown to the observer of [`run_observed`] once every
/// vehicle has flown control step `k`: entry `k` of each series is that step's (the traces of
/// [`RunResult`] as they grow).
pub struct StepView<'a, T> {
    /// The control step.
    pub k: usize,
    /// [`RunResult::t`] up to `k`.
    pub t: &'a [f64],
    /// [`RunResult::vehicles`] up to `k`.
    pub vehicles: &'a [VehicleTrace<T>],
    /// [`RunResult::payload`] up to `k`.
    pub payload: Option<&'a PayloadTrace>,
}

/// [`run`], with `observer` shown every control step as soon as it is recorded (a log written
/// while the simulation goes on, rather than after it). The observer sees the run; it cannot
/// change it.
pub fn run_observed<A: Autopilot>(
    scenario: &Scenario,
    autopilots: &mut [A],
    progress: &mut dyn FnMut(f64),
    observer: &mut dyn FnMut(StepView<'_, A::Telemetry>),
) -> Result<RunResult<A::Telemetry>, SimError> {
    scenario.validate()?;
    let n = scenario.vehicles.len();
    if autopilots.len() != n {
        return Err(SimError::AutopilotCount {
            vehicles: n,
            autopilots: autopilots.len(),
        });
    }
    if let Some(i) = scenario
        .faults
        .iter()
        .position(|f| matches!(f.kind, crate::FaultKind::TaskKill { .. }))
    {
        return Err(SimError::Mission(crate::MissionError::Invalid {
            origin: format!("`{}`", scenario.name),
            field: format!("faults[{i}].kind"),
            message: "`task_kill` kills a flight process: fly this scenario with `flight sil`"
                .to_string(),
        }));
    }
    let sub = scenario.plant_steps_per_control();
    let steps = scenario.control_steps();
    let rate = scenario.controller_rate_hz;
    let mut world = World::new(scenario)?;
    let mut traces: Vec<VehicleTrace<A::Telemetry>> = world
        .plants()
        .iter()
        .map(|p| VehicleTrace::with_capacity(*p.params(), steps + 1))
        .collect();
    let mut times = Vec::with_capacity(steps + 1);
    let mut events = Vec::new();
    let mut saturated_since: Vec<Option<f64>> = vec![None; n];
    let report_every = steps.div_ceil(100).max(1);
    let coordination = &scenario.coordination;
    let strategy = coordination.network.strategy;
    let mut network =
        Network::new(coordination.network, n, scenario.seed).with_faults(&scenario.faults);
    // The last command each autopilot returned: held through a missed deadline.
    let mut previous_commands: Vec<Option<Pwm>> = vec![None; n];
    let mut last_packets: Vec<Option<Packet>> = vec![None; n];
    let mut current: Vec<Packet> = Vec::with_capacity(n);
    let mut peers: Vec<Packet> = Vec::with_capacity(n);
    let on_arrival = scenario.advances_on_arrival();
    let mut set = 0usize;
    let mut payload_trace = scenario
        .payload
        .as_ref()
        .map(|p| PayloadTrace::new(p.body.clone(), steps + 1));
    let mut tether_forces = vec![Vector3::<f64>::zeros(); n];
    let mut disturbances = vec![Vector3::<f64>::zeros(); n];
    // What the autopilots may be handed of the simulator's truth (Observation's docs).
    let true_state = scenario.feeds_true_state();
    let true_tether_forces = scenario.feeds_true_tether_forces();
    // The oracle's tether feed-forward: the true pull's mean over
    // ORACLE_TETHER_MEAN_TIME_CONSTANT, as the observer feeds forward its estimate's.
    let mut tether_means = vec![Vector3::<f64>::zeros(); n];
    let tether_mean_gain = 1.0 / (mission::payload::ORACLE_TETHER_MEAN_TIME_CONSTANT * rate + 1.0);

    for k in 0..=steps {
        let t = k as f64 / rate;
        times.push(t);
        if on_arrival {
            set = scenario.next_set(set, t, |i| {
                let s = world.plants()[i].state();
                Some([s[0], s[1]])
            });
        }
        if let (Some(payload), Some(trace)) = (world.payload(), &mut payload_trace) {
            trace.record(
                payload,
                if on_arrival {
                    scenario.payload_reference_of_set(set)
                } else {
                    scenario.payload_reference_at(t)
                },
            );
        }
        network.deliver(k as u64);
        if strategy == Strategy::Centralized {
            current.clear();
            for (j, plant) in world.plants().iter().enumerate() {
                let mut packet =
                    last_packets[j].unwrap_or_else(|| Packet::new(j, 0, 0.0, *plant.state()));
                packet.step = k as u64;
                packet.t = t;
                packet.state = *plant.state();
                current.push(packet);
            }
        }
        // The plants are borrowed mutably below; the tether forces of this step are copied.
        tether_forces.copy_from_slice(world.tether_forces());
        for (mean, force) in tether_means.iter_mut().zip(&tether_forces) {
            *mean = if k == 0 {
                *force
            } else {
                *mean + (force - *mean) * tether_mean_gain
            };
        }
        for (i, d) in disturbances.iter_mut().enumerate() {
            *d = world.disturbance(i, t);
        }
        for (i, (plant, autopilot)) in world
            .plants_mut()
            .iter_mut()
            .zip(autopilots.iter_mut())
            .enumerate()
        {
            let reference = if on_arrival {
                scenario.reference_of_set(i, set)
            } else {
                scenario.reference_at(i, t)
            };
            let state = *plant.state();
            peers.clear();
            match strategy {
                Strategy::None => {}
                Strategy::Centralized => {
                    peers.extend(current.iter().filter(|p| p.sender != i).copied())
                }
                Strategy::Decentralized | Strategy::Distributed => peers.extend(network.peers(i)),
            }
            let spec = &scenario.vehicles[i];
            let observation = Observation {
                vehicle: i,
                t,
                state: true_state.then_some(&state),
                initial_position: spec.initial_position,
                initial_yaw: spec.initial_yaw,
                reference: &reference,
                known_disturbance: match (scenario.known_disturbance_at(i, t), true_tether_forces) {
                    (known, false) => known,
                    (known, true) => Some(known.unwrap_or_else(Vector3::zeros) + tether_means[i]),
                },
                tether: if on_arrival {
                    scenario.tether_plan_of_set(i, set)
                } else {
                    scenario.tether_plan_at(i, t)
                },
                peers: &peers,
                coordination,
            };
            let motors = plant.motor_pwm();
            let (mut command, telemetry) = autopilot.step(&observation);
            // A missed deadline: this step's command comes too late, the motors keep the
            // previous one (and the autopilot is told, as the flight's loop measures it).
            let missed = crate::faults::active(&scenario.faults, i, t)
                .any(|kind| *kind == crate::FaultKind::DeadlineMisses);
            let fresh = command;
            if missed {
                autopilot.missed_deadline(t);
                if let Some(previous) = previous_commands[i] {
                    command = previous;
                }
            }
            previous_commands[i] = Some(fresh);
            if strategy != Strategy::None {
                // The runner's stamp is authoritative: vehicle i after step k.
                let mut packet = autopilot
                    .packet()
                    .unwrap_or_else(|| Packet::new(i, k as u64, t, state));
                packet.sender = i;
                packet.step = k as u64;
                packet.t = t;
                network.send(packet);
                last_packets[i] = Some(packet);
                traces[i].packets.push(packet);
            }
            traces[i]
                .formation_references
                .push(autopilot.formation_reference());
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
            trace.disturbances.push(disturbances[i]);
            trace.telemetry.push(telemetry);
            trace.out_of_range_commands = plant.out_of_range_commands();
        }
        observer(StepView {
            k,
            t: &times,
            vehicles: &traces,
            payload: payload_trace.as_ref(),
        });
        if k.is_multiple_of(report_every) {
            progress(k as f64 / steps as f64);
        }
        if k == steps {
            break;
        }
        for substep in 0..sub {
            world.step(&mut |out| match out {
                WorldOutput::Contact(contact) => events.push(Event::GroundContact(contact)),
                WorldOutput::Measurement(i, measurement) => {
                    autopilots[i].sense(&measurement);
                    match measurement {
                        Measurement::Imu(_) => traces[i].imu_samples += 1,
                        Measurement::Ranges(_) => traces[i].range_fixes += 1,
                    }
                }
            })?;
            if let (Some(payload), Some(trace)) = (world.payload(), &mut payload_trace) {
                trace.watch(payload, t + (substep + 1) as f64 / scenario.plant_rate_hz);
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
    let mut metrics = Metrics::compute_with(
        &times,
        &traces,
        &events,
        control_dt,
        scenario.coordination.schedule.vicinity,
        scenario.coordination.formation.as_deref(),
    );
    metrics.min_obstacle_distance =
        crate::metrics::min_obstacle_distance(&traces, &scenario.coordination.obstacles);
    if let Some(trace) = &payload_trace {
        metrics.payload = Some(crate::metrics::payload_metrics(&times, trace));
    }
    Ok(RunResult {
        scenario: scenario.name.clone(),
        seed: scenario.seed,
        control_dt,
        t: times,
        vehicles: traces,
        events,
        metrics,
        payload: payload_trace,
    })
}
