//! The deterministic multi-rate scenario runner (timing model in the crate docs).

use crate::SimError;
use crate::autopilot::{Autopilot, Observation};
use crate::metrics::{Metrics, TransportBounds, TransportCheck};
use crate::network::{Network, Packet, Strategy};
use crate::scenario::Scenario;
use crate::sensors::Measurement;
pub use crate::trace::{Event, PayloadTrace, VehicleTrace};
use crate::world::{World, WorldOutput};
use model::Pwm;
use nalgebra::Vector3;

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

// The scores of a finished run, kept here rather than in `metrics` so that `metrics` reads the
// traces only (no module cycle between the record and its scores).
impl Metrics {
    /// Recomputes the metrics of a run.
    pub fn from_run<T>(run: &RunResult<T>) -> Self {
        Self::compute(&run.t, &run.vehicles, &run.events, run.control_dt)
    }
}

impl TransportCheck {
    /// The figures of `run` of `scenario` (which must carry a payload: None otherwise).
    pub fn of<T>(
        run: &RunResult<T>,
        scenario: &crate::Scenario,
        bounds: TransportBounds,
    ) -> Option<Self> {
        let payload = run.payload.as_ref()?;
        let after = |k: usize| run.t[k] >= bounds.from - 1e-9;
        let mut max_tilt: f64 = 0.0;
        for (k, (s, r)) in payload.states.iter().zip(&payload.references).enumerate() {
            if after(k) {
                let desired = crate::payload::pose_orientation(r);
                let normal = s.orientation * nalgebra::Vector3::z();
                max_tilt = max_tilt.max(normal.angle(&(desired * nalgebra::Vector3::z())));
            }
        }
        let final_error = match (payload.states.last(), payload.references.last()) {
            (Some(s), Some(r)) => (s.position - r.position).norm(),
            _ => f64::INFINITY,
        };
        let mut max_altitude: f64 = 0.0;
        let mut headroom = f64::INFINITY;
        for v in &run.vehicles {
            for (k, (x, r)) in v.states.iter().zip(&v.references).enumerate() {
                if after(k) {
                    max_altitude = max_altitude.max((x[2] - r.position.z).abs());
                }
            }
            // The last sample's command is never applied.
            for (k, pwm) in v.pwm.iter().enumerate().take(v.pwm.len().saturating_sub(1)) {
                if after(k) {
                    for u in pwm.iter() {
                        headroom = headroom.min(u.min(100.0 - u));
                    }
                }
            }
        }
        let r_obs = scenario.coordination.planner.r_obs;
        Some(Self {
            bounds,
            final_error,
            max_tilt_deg: max_tilt.to_degrees(),
            slack_events: payload
                .slack_times
                .iter()
                .filter(|&&t| t > bounds.from)
                .count(),
            ground_contacts: run
                .events
                .iter()
                .filter(|e| matches!(e, Event::GroundContact(_)))
                .count(),
            max_altitude_error: max_altitude,
            min_pwm_headroom: headroom,
            obstacle: run.metrics.min_obstacle_distance.map(|d| (d, r_obs)),
            min_separation: run.metrics.min_inter_vehicle_distance,
        })
    }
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
        if true_tether_forces {
            for (mean, force) in tether_means.iter_mut().zip(&tether_forces) {
                *mean = if k == 0 {
                    *force
                } else {
                    *mean + (force - *mean) * tether_mean_gain
                };
            }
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
