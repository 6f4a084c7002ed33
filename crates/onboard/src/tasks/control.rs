//! The control task (thesis 3.7: the control thread, priority 60 of Table 3.14), 40 Hz: the
//! planner and the fast-MPC cascade ([`vehicle::Agent`]) on the newest state estimate, the
//! peers' newest packets and the failsafe's setpoint; publishes the PWM command (with its
//! deadline-miss streak, which the failsafe watches) and the predicted trajectory for the comm
//! task.
//!
//! Between two deadlines the task sleeps on the estimate's event service, so it takes every
//! estimate the moment it is published and measures the sensor → control latency (publication
//! stamp to receipt); the control step itself runs on the deadline grid aligned to the flight's
//! epoch, so a restarted control task keeps the phase of the others.

use mission::{Autopilot, Coordination, Observation, PREDICTION_CAPACITY, Packet, Reference};
use model::Pwm;
use nalgebra::Vector3;

use super::{Plan, TaskError, TaskKind, TaskReport};
use crate::rt::{Histogram, PeriodicLoop, priority};
use crate::topics::{
    ControlStep, ControlTarget, FailsafeEvent, LoopId, LoopTiming, NO_MESSAGE, ParameterValues,
    PeerState, Prediction, PwmCommand, STATES, Stamp, StateEstimate, TargetReference, Trajectory,
    control_inputs, estimate_flags,
};
use vehicle::Agent;
use vehicle::failsafe::{FailsafeSettings, Mode, Reaction, Setpoint, setpoint};

/// Peers the control task keeps (by vehicle index).
const MAX_PEERS: usize = vehicle::agent::MAX_PEERS;

/// What one control step publishes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutputs {
    /// The PWM command (bounded, with the deadline-miss streak).
    pub command: PwmCommand,
    /// What the controller flies (on the ground: the resting target).
    pub target: ControlTarget,
    /// The position MPC's prediction for the peers (none on the ground or before the first
    /// solve).
    pub prediction: Option<Prediction>,
}

/// The control task's algorithm without its I/O: the planner and the cascade on the inputs one
/// step drained, so that the task, and `flight replay` on a log, run the same code. The task
/// feeds it in a fixed order each step — [`ControlLoop::peer`], [`ControlLoop::failsafe_event`],
/// [`ControlLoop::target`], [`ControlLoop::parameters`], then [`ControlLoop::step`] — and
/// journals what it fed ([`ControlStep`]).
pub struct ControlLoop {
    vehicle: usize,
    // The flight's clock (epoch) and start.
    plan: Plan,
    period_ns: u64,
    scenario: mission::Scenario,
    params: model::Params,
    config: fmpc::cascade::CascadeConfig,
    parameters: vehicle::parameters::ParameterTable,
    pending_parameters: Option<ParameterValues>,
    agent: Agent,
    // The operator's newest target (ground link), flown in place of the mission's reference:
    // (position, yaw, flight time received).
    operator_target: Option<(Vector3<f64>, Option<f64>, f64)>,
    // All four motors at full PWM: the scale of ATTITUDE_TARGET's thrust.
    full_thrust: f64,
    // While the failsafe holds or descends, the vehicle flies alone to its setpoint.
    holding: Coordination,
    settings: FailsafeSettings,
    table: [Option<Packet>; MAX_PEERS],
    peer_list: Vec<Packet>,
    // The failsafe's mode, reaction, anchor and start (flight time).
    mode: (Mode, Reaction, Vector3<f64>, f64),
    // The mission's clock starts when the vehicle first flies (at the epoch in SIL, after the
    // take-off on the ground start): its references are times since then.
    mission_start: Option<f64>,
    // The altitude reference of the mission, rate-limited (`climb_rate`).
    mission_z: Option<f64>,
    seq: u64,
    streak: u16,
    set: usize,
    on_arrival: bool,
}

/// All four motors at full PWM \[N\].
fn full_thrust_of(params: &model::Params) -> f64 {
    model::mixer::thrust_torque(params, &Pwm::repeat(params.pwm_max))[0].max(f64::EPSILON)
}

impl ControlLoop {
    /// The loop of `vehicle` for a flight of `plan`: in SIL's airborne start a mission in the
    /// air until the sensor task says otherwise, on the ground start disarmed.
    pub fn new(
        plan: &Plan,
        vehicle: usize,
        scenario: mission::Scenario,
        params: model::Params,
        config: fmpc::cascade::CascadeConfig,
    ) -> Result<Self, TaskError> {
        let holding = Coordination {
            formation: None,
            ..scenario.coordination.clone()
        };
        let mode = if plan.ground_start {
            (Mode::Disarmed, Reaction::None, Vector3::zeros(), 0.0)
        } else {
            (Mode::Flying, Reaction::None, Vector3::zeros(), 0.0)
        };
        let mission_z =
            (!plan.ground_start).then(|| scenario.reference_at(vehicle, 0.0).position.z);
        Ok(Self {
            vehicle,
            plan: plan.clone(),
            period_ns: (config.dt() * 1e9).round() as u64,
            params,
            config,
            parameters: vehicle::parameters::ParameterTable::new(params, config),
            pending_parameters: None,
            agent: Agent::new(params, config)?,
            operator_target: None,
            full_thrust: full_thrust_of(&params),
            holding,
            settings: FailsafeSettings::default(),
            table: [None; MAX_PEERS],
            peer_list: Vec::with_capacity(MAX_PEERS),
            mode,
            mission_start: (!plan.ground_start).then_some(0.0),
            mission_z,
            seq: 0,
            streak: 0,
            set: 0,
            on_arrival: scenario.advances_on_arrival(),
            scenario,
        })
    }

    /// The control period \[ns\].
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The parameters of the controller flying now.
    pub fn parameter_table(&self) -> &vehicle::parameters::ParameterTable {
        &self.parameters
    }

    /// A peer's packet: kept when it is newer (by the sender's clock) than the one held, so
    /// a packet the network reordered does not replace a newer one.
    pub fn peer(&mut self, p: &PeerState) {
        let i = p.sender as usize;
        if i < MAX_PEERS && i != self.vehicle {
            let incoming = packet(&self.plan, p);
            if self.table[i].is_none_or(|held| incoming.t > held.t) {
                self.table[i] = Some(incoming);
            }
        }
    }

    /// A mode change of the failsafe.
    pub fn failsafe_event(&mut self, e: &FailsafeEvent, report: &mut TaskReport) {
        if let Ok((_, m, _, r)) = e.decode() {
            let since = self.plan.flight_time(e.stamp.t_ns);
            if m == Mode::Flying && self.mission_start.is_none() {
                self.mission_start = Some(since);
            }
            if m == Mode::Armed && self.mode.0 != Mode::Armed {
                self.agent.reset();
                report.count("resets_on_arming", 1);
            }
            // An operator's target is for the flight it was given in.
            if matches!(m, Mode::Armed | Mode::Landed | Mode::Disarmed) {
                self.operator_target = None;
            }
            self.mode = (m, r, Vector3::from(e.anchor), since);
            self.agent.set_sink_limit(self.settings.sink_limit(m));
        }
    }

    /// An operator's target (ground link).
    pub fn target(&mut self, target: &TargetReference, report: &mut TaskReport) {
        if crate::topics::Topic::validate(target).is_ok() {
            let yaw = (target.has_yaw == 1).then_some(target.yaw);
            let received = self.plan.flight_time(target.stamp.t_ns);
            self.operator_target = Some((Vector3::from(target.position), yaw, received));
            report.count("operator_targets", 1);
        }
    }

    /// Parameters set over the ground link: applied at the next step on the ground.
    pub fn parameters(&mut self, values: ParameterValues) {
        self.pending_parameters = Some(values);
    }

    /// One control step released at `wake_ns` after `skipped` missed deadlines, on the newest
    /// estimate; `None` without a (valid) estimate.
    pub fn step(
        &mut self,
        wake_ns: u64,
        skipped: u64,
        estimate: Option<&StateEstimate>,
        report: &mut TaskReport,
    ) -> Result<Option<ControlOutputs>, TaskError> {
        self.streak = if skipped > 0 {
            self.streak.saturating_add(1)
        } else {
            0
        };
        let t = self.plan.flight_time(wake_ns);
        // Mission time (0 until the vehicle first flies).
        let t_mission = self.mission_start.map_or(0.0, |t0| (t - t0).max(0.0));
        // Parameters set over the ground link: a new controller, built on the ground (motors
        // off), so no flight sees its warm starts and integrators reset.
        if let Some(values) = self.pending_parameters
            && vehicle::parameters::applies_in(self.mode.0)
        {
            self.pending_parameters = None;
            match values.apply_to(&mut self.parameters) {
                Ok(true) => {
                    match Agent::new(*self.parameters.params(), *self.parameters.config()) {
                        Ok(a) => {
                            self.agent = a;
                            self.params = *self.parameters.params();
                            self.config = *self.parameters.config();
                            self.full_thrust = full_thrust_of(&self.params);
                            report.count("parameters_applied", 1);
                        }
                        Err(_) => report.count("parameters_refused", 1),
                    }
                }
                Ok(false) => {}
                Err(_) => report.count("parameters_refused", 1),
            }
        }
        let Some(estimate) = estimate else {
            report.count("steps_without_estimate", 1);
            return Ok(None);
        };
        let Ok(mut state) = estimate.model_state() else {
            report.count("invalid_estimates", 1);
            return Ok(None);
        };
        // The estimate is up to a fusion period old: carried to this step's instant at constant
        // velocity and rates (positions by the velocities, angles by the rates), as the
        // in-process loop's estimate is taken at the step itself.
        let age = (wake_ns.saturating_sub(estimate.stamp.t_ns) as f64 * 1e-9).min(0.05);
        for k in 0..3 {
            state[k] += state[k + 3] * age;
            state[k + 6] += state[k + 9] * age;
        }
        self.peer_list.clear();
        self.peer_list.extend(self.table.iter().flatten().copied());

        // The reference: the mission's, or the failsafe's setpoint.
        let vehicle = self.vehicle;
        if self.on_arrival {
            // Arrival as this vehicle knows it: its own estimate, the peers' newest packets.
            let table = &self.table;
            self.set = self.scenario.next_set(self.set, t_mission, |j| {
                if j == vehicle {
                    Some([state[0], state[1]])
                } else {
                    table
                        .get(j)
                        .copied()
                        .flatten()
                        .map(|p| [p.state[0], p.state[1]])
                }
            });
        }
        let mut mission = if self.on_arrival {
            self.scenario.reference_of_set(vehicle, self.set)
        } else {
            self.scenario.reference_at(vehicle, t_mission)
        };
        if let Some((position, yaw, _)) = self.operator_target {
            mission.position = position;
            if let Some(yaw) = yaw {
                mission.yaw = yaw;
            }
        }
        let mode = self.mode;
        // A target the operator gave after a hold began is flown instead of the hold point:
        // the operator has seen the hold and takes over (alone, without the formation).
        let operator_after_hold = self
            .operator_target
            .is_some_and(|(_, _, received)| mode.1 == Reaction::Hold && received >= mode.3);
        // The reference flown, the coordination it is flown with, and the target as commanded
        // (reported in POSITION_TARGET_LOCAL_NED: not the climb limit's point on the way).
        let (reference, coordination, commanded) =
            match setpoint(mode.0, mode.1, &mode.2, t - mode.3, &self.settings) {
                Setpoint::MotorsOff | Setpoint::Idle => {
                    let command = self.command(estimate.stamp.t_ns, &Pwm::zeros())?;
                    // On the ground the controller asks for nothing: stay here, level, no thrust.
                    let target = ControlTarget {
                        stamp: Stamp::new(estimate.stamp.t_ns, self.seq),
                        position: [state[0], state[1], state[2]],
                        yaw: state[8],
                        attitude: [0.0, 0.0, state[8]],
                        thrust: 0.0,
                        thrust_fraction: 0.0,
                    };
                    return Ok(Some(ControlOutputs {
                        command,
                        target,
                        prediction: None,
                    }));
                }
                Setpoint::Position(p) if !operator_after_hold => {
                    // Back on the mission later, its altitude is approached from there.
                    self.mission_z = None;
                    let r = Reference {
                        position: p,
                        yaw: mission.yaw,
                    };
                    (r, &self.holding, p)
                }
                // The mission's target, or through a hold the operator's: its altitude is
                // approached at the climb rate from where the vehicle was when it began flying
                // (after a take-off, 1 m): a step up would ask for the thrust that saturates the
                // accelerometer.
                _ => {
                    let dz = self.settings.climb_rate * self.config.dt();
                    let z = self.mission_z.get_or_insert(state[2]);
                    *z = mission.position.z.clamp(*z - dz, *z + dz);
                    let mut r = mission;
                    r.position.z = *z;
                    let coordination = if operator_after_hold {
                        &self.holding
                    } else {
                        &self.scenario.coordination
                    };
                    (r, coordination, mission.position)
                }
            };
        let disturbance = (estimate.flags & estimate_flags::DISTURBANCE_VALID != 0)
            .then(|| Vector3::from(estimate.disturbance) * self.params.mass);
        let observation = Observation {
            vehicle,
            t,
            // The sensor task's estimate: the control task flies on it.
            state: Some(&state),
            initial_position: state.fixed_rows::<3>(0).into(),
            initial_yaw: state[8],
            reference: &reference,
            known_disturbance: disturbance,
            // The mission's plan: flown on when the estimate carries no disturbance.
            tether: self.scenario.tether_plan_at(vehicle, t_mission),
            peers: &self.peer_list,
            coordination,
        };
        let (pwm, flown) = self.agent.step(&observation);
        let attitude = flown.output.attitude_reference;
        let thrust = flown.output.input[0];
        let command = self.command(estimate.stamp.t_ns, &pwm)?;
        let target = ControlTarget {
            stamp: Stamp::new(estimate.stamp.t_ns, self.seq),
            position: commanded.into(),
            yaw: reference.yaw,
            attitude: attitude.into(),
            thrust,
            thrust_fraction: thrust / self.full_thrust,
        };
        let prediction = self.agent.packet().and_then(|p| {
            let mut points = [Vector3::zeros().push(0.0); PREDICTION_CAPACITY];
            for (dst, src) in points.iter_mut().zip(p.predicted()) {
                *dst = nalgebra::Vector4::from(*src);
            }
            let trajectory =
                Trajectory::from_xy(self.period_ns, &points[..p.len.min(points.len())]).ok()?;
            let mut state_array = [0.0; STATES];
            state_array.copy_from_slice(state.as_slice());
            Some(Prediction {
                stamp: Stamp::new(self.plan.instant(t), self.seq),
                state: state_array,
                trajectory,
            })
        });
        Ok(Some(ControlOutputs {
            command,
            target,
            prediction,
        }))
    }

    /// The bounded PWM command of this step, with the streak; advances the sequence number.
    fn command(&mut self, t_ns: u64, pwm: &Pwm) -> Result<PwmCommand, TaskError> {
        let mut m =
            PwmCommand::from_pwm(Stamp::new(t_ns, self.seq), &super::bounded(pwm), [false; 4])?;
        m.miss_streak = self.streak;
        self.seq += 1;
        Ok(m)
    }
}

/// Runs the control task of `vehicle` until the flight ends.
pub fn run(plan: &Plan, vehicle: usize) -> Result<TaskReport, TaskError> {
    let super::TaskContext {
        scenario,
        params,
        config,
        node,
        mut report,
    } = super::TaskContext::new(plan, TaskKind::Control, vehicle, priority::CONTROL)?;
    let mut parameter_values = node.subscriber::<ParameterValues>()?;
    let mut estimates = node.subscriber::<StateEstimate>()?;
    let mut peers = node.subscriber::<PeerState>()?;
    let mut failsafe_events = node.subscriber::<FailsafeEvent>()?;
    let mut commands = node.publisher::<PwmCommand>()?;
    let mut predictions = node.publisher::<Prediction>()?;
    let mut timing = node.publisher::<LoopTiming>()?;
    let mut targets = node.subscriber::<TargetReference>()?;
    let mut control_targets = node.publisher::<ControlTarget>()?;
    let mut journal = node.publisher::<ControlStep>()?;
    let faults = scenario.faults.clone();
    let mut control = ControlLoop::new(plan, vehicle, scenario, params, config)?;
    let period_ns = control.period_ns();

    let mut latency = Histogram::new();
    let mut latest: Option<StateEstimate> = None;
    let mut step_index = 0u64;

    super::wait_for_epoch(plan);
    let mut lp = PeriodicLoop::starting_at(
        std::time::Duration::from_nanos(period_ns),
        super::aligned_start(plan, period_ns),
    )
    .map_err(|e| TaskError::Invalid(e.to_string()))?;
    while !plan.finished() {
        let mut wait_error = None;
        let tick = lp.wait_using(|deadline| {
            let served = estimates.serve_until(deadline, |e, received_ns| {
                latency.record(received_ns.saturating_sub(e.stamp.t_ns));
                latest = Some(e);
            });
            if let Err(e) = served {
                wait_error = Some(e);
            }
        });
        if let Some(e) = wait_error {
            return Err(e.into());
        }
        // What this step drains, journalled for replay.
        let mut step = ControlStep {
            stamp: Stamp::new(tick.wake_ns, step_index),
            skipped: tick.skipped,
            estimate_seq: latest.map_or(NO_MESSAGE, |e| e.stamp.seq),
            ..ControlStep::default()
        };
        step_index += 1;
        let mut consumed = |input: usize, seq: u64| {
            if step.consumed_count[input] == 0 {
                step.consumed_first[input] = seq;
            }
            step.consumed_count[input] += 1;
        };
        peers.drain(|p| {
            consumed(control_inputs::PEER_STATE, p.stamp.seq);
            control.peer(&p);
        })?;
        failsafe_events.drain(|e| {
            consumed(control_inputs::FAILSAFE, e.stamp.seq);
            control.failsafe_event(&e, &mut report);
        })?;
        targets.drain(|target| {
            consumed(control_inputs::TARGET_REFERENCE, target.stamp.seq);
            control.target(&target, &mut report);
        })?;
        parameter_values.drain(|v| {
            consumed(control_inputs::PARAMETER_VALUES, v.stamp.seq);
            control.parameters(v);
        })?;
        if journal.send(&step).is_err() {
            report.count("journal_invalid", 1);
        }
        let Some(out) = control.step(tick.wake_ns, tick.skipped, latest.as_ref(), &mut report)?
        else {
            continue;
        };
        commands.send(&out.command)?;
        // A `deadline_misses` fault of the scenario: this step overruns into the next period,
        // as a step that took too long would; the loop then counts the missed deadline.
        let t = plan.flight_time(tick.wake_ns);
        if mission::faults::active(&faults, vehicle, t)
            .any(|k| *k == mission::FaultKind::DeadlineMisses)
        {
            crate::rt::sleep_until_ns(tick.wake_ns + period_ns + period_ns / 2);
            report.count("deadline_misses_injected", 1);
        }
        if control_targets.send(&out.target).is_err() {
            report.count("control_targets_invalid", 1);
        }
        if let Some(p) = out.prediction
            && predictions.send(&p).is_ok()
        {
            report.count("predictions", 1);
        }
        if lp.stats().iterations.is_multiple_of(40) {
            timing.send(&LoopTiming::from_stats(
                Stamp::now(lp.stats().iterations / 40),
                LoopId::Control,
                lp.stats(),
                report.rt_flags(),
            ))?;
        }
    }
    report.main_loop = lp.stats().into();
    report.estimate_latency_ns = Some([
        latency.percentile(50.0),
        latency.percentile(99.0),
        latency.max(),
    ]);
    report.count("estimates", latency.count());
    Ok(report)
}

/// A peer's packet as the autopilot takes it (flight times; prediction `[x, v_x, y, v_y]`).
fn packet(plan: &Plan, p: &PeerState) -> Packet {
    let mut packet = Packet::new(
        p.sender as usize,
        0,
        plan.flight_time(p.sender_t_ns),
        model::State::from(p.state),
    );
    for (dst, src) in packet.prediction.iter_mut().zip(p.prediction.valid()) {
        *dst = *src;
    }
    packet.len = p.prediction.valid().len().min(PREDICTION_CAPACITY);
    packet
}
