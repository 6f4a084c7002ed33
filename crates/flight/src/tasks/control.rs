//! The control task (thesis 3.7: the control thread, priority 60 of Table 3.14), 40 Hz: the
//! planner and the fast-MPC cascade ([`crate::Agent`]) on the newest state estimate, the
//! peers' newest packets and the failsafe's setpoint; publishes the PWM command (with its
//! deadline-miss streak, which the failsafe watches) and the predicted trajectory for the comm
//! task.
//!
//! Between two deadlines the task sleeps on the estimate's event service, so it takes every
//! estimate the moment it is published and measures the sensor → control latency (publication
//! stamp to receipt); the control step itself runs on the deadline grid aligned to the flight's
//! epoch, so a restarted control task keeps the phase of the others.

use model::Pwm;
use nalgebra::Vector3;
use sim::{Autopilot, Coordination, Observation, PREDICTION_CAPACITY, Packet, Reference};

use super::{Plan, TaskError, TaskKind, TaskReport};
use crate::Agent;
use crate::failsafe::{FailsafeSettings, Mode, Reaction, Setpoint, setpoint};
use crate::rt::{Histogram, PeriodicLoop, priority};
use crate::topics::{
    ControlTarget, FailsafeEvent, LoopId, LoopTiming, ParameterValues, PeerState, Prediction,
    PwmCommand, STATES, Stamp, StateEstimate, TargetReference, Trajectory, estimate_flags,
};

/// Peers the control task keeps (by vehicle index).
const MAX_PEERS: usize = crate::agent::MAX_PEERS;

/// Runs the control task of `vehicle` until the flight ends.
pub fn run(plan: &Plan, vehicle: usize) -> Result<TaskReport, TaskError> {
    let super::TaskContext {
        scenario,
        mut params,
        config,
        node,
        mut report,
    } = super::TaskContext::new(plan, TaskKind::Control, vehicle, priority::CONTROL)?;
    let mut parameter_values = node.subscriber::<ParameterValues>()?;
    let mut parameters = crate::parameters::ParameterTable::new(params, config);
    let mut pending_parameters: Option<ParameterValues> = None;
    let period_ns = (config.dt() * 1e9).round() as u64;
    let mut estimates = node.subscriber::<StateEstimate>()?;
    let mut peers = node.subscriber::<PeerState>()?;
    let mut failsafe_events = node.subscriber::<FailsafeEvent>()?;
    let mut commands = node.publisher::<PwmCommand>()?;
    let mut predictions = node.publisher::<Prediction>()?;
    let mut timing = node.publisher::<LoopTiming>()?;
    let mut targets = node.subscriber::<TargetReference>()?;
    let mut control_targets = node.publisher::<ControlTarget>()?;
    let mut agent = Agent::new(params, config)?;
    // The operator's newest target (ground link), flown in place of the mission's reference.
    // (position, yaw, flight time received).
    let mut operator_target: Option<(Vector3<f64>, Option<f64>, f64)> = None;
    // All four motors at full PWM: the scale of ATTITUDE_TARGET's thrust.
    let full_thrust_of = |params: &model::Params| {
        model::mixer::thrust_torque(params, &Pwm::repeat(params.pwm_max))[0].max(f64::EPSILON)
    };
    let mut full_thrust = full_thrust_of(&params);
    // While the failsafe holds or descends, the vehicle flies alone to its setpoint.
    let holding = Coordination {
        formation: None,
        ..scenario.coordination.clone()
    };
    let settings = FailsafeSettings::default();

    let mut latency = Histogram::new();
    let mut latest: Option<StateEstimate> = None;
    let mut table: [Option<Packet>; MAX_PEERS] = [None; MAX_PEERS];
    let mut peer_list: Vec<Packet> = Vec::with_capacity(MAX_PEERS);
    // The failsafe's mode, reaction, anchor and start (flight time): in SIL a mission in the
    // air until the sensor task says otherwise, on the ground disarmed.
    let mut mode = if plan.ground_start {
        (Mode::Disarmed, Reaction::None, Vector3::zeros(), 0.0)
    } else {
        (Mode::Flying, Reaction::None, Vector3::zeros(), 0.0)
    };
    // The mission's clock starts when the vehicle first flies (at the epoch in SIL, after the
    // take-off on the ground start): its references are times since then.
    let mut mission_start = (!plan.ground_start).then_some(0.0);
    // The altitude reference of the mission, rate-limited (`climb_rate`); in SIL's airborne
    // start it begins on the mission's own.
    let mut mission_z: Option<f64> = if plan.ground_start {
        None
    } else {
        Some(scenario.reference_at(vehicle, 0.0).position.z)
    };
    let mut seq = 0u64;
    let mut streak: u16 = 0;
    let mut set = 0usize;
    let on_arrival = scenario.advances_on_arrival();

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
        streak = if tick.skipped > 0 {
            streak.saturating_add(1)
        } else {
            0
        };
        let t = plan.flight_time(tick.wake_ns);
        // Mission time (0 until the vehicle first flies).
        let t_mission = mission_start.map_or(0.0, |t0| (t - t0).max(0.0));
        peers.drain(|p| {
            let i = p.sender as usize;
            if i < MAX_PEERS && i != vehicle {
                table[i] = Some(packet(plan, &p));
            }
        })?;
        failsafe_events.drain(|e| {
            if let Ok((_, m, _, r)) = e.decode() {
                let since = plan.flight_time(e.stamp.t_ns);
                if m == Mode::Flying && mission_start.is_none() {
                    mission_start = Some(since);
                }
                if m == Mode::Armed && mode.0 != Mode::Armed {
                    agent.reset();
                    report.count("resets_on_arming", 1);
                }
                // An operator's target is for the flight it was given in.
                if matches!(m, Mode::Armed | Mode::Landed | Mode::Disarmed) {
                    operator_target = None;
                }
                mode = (m, r, Vector3::from(e.anchor), since);
            }
        })?;
        targets.drain(|target| {
            if crate::topics::Topic::validate(&target).is_ok() {
                let yaw = (target.has_yaw == 1).then_some(target.yaw);
                let received = plan.flight_time(target.stamp.t_ns);
                operator_target = Some((Vector3::from(target.position), yaw, received));
                report.count("operator_targets", 1);
            }
        })?;
        // Parameters set over the ground link: a new controller, built on the ground (motors
        // off), so no flight sees its warm starts and integrators reset.
        parameter_values.drain(|v| pending_parameters = Some(v))?;
        if let Some(values) = pending_parameters
            && crate::parameters::applies_in(mode.0)
        {
            pending_parameters = None;
            match values.apply_to(&mut parameters) {
                Ok(true) => match Agent::new(*parameters.params(), *parameters.config()) {
                    Ok(a) => {
                        agent = a;
                        params = *parameters.params();
                        full_thrust = full_thrust_of(&params);
                        report.count("parameters_applied", 1);
                    }
                    Err(_) => report.count("parameters_refused", 1),
                },
                Ok(false) => {}
                Err(_) => report.count("parameters_refused", 1),
            }
        }
        let Some(estimate) = latest else {
            report.count("steps_without_estimate", 1);
            continue;
        };
        let Ok(mut state) = estimate.model_state() else {
            report.count("invalid_estimates", 1);
            continue;
        };
        // The estimate is up to a fusion period old: carried to this step's instant at constant
        // velocity and rates (positions by the velocities, angles by the rates), as the
        // in-process loop's estimate is taken at the step itself.
        let age = (tick.wake_ns.saturating_sub(estimate.stamp.t_ns) as f64 * 1e-9).min(0.05);
        for k in 0..3 {
            state[k] += state[k + 3] * age;
            state[k + 6] += state[k + 9] * age;
        }
        peer_list.clear();
        peer_list.extend(table.iter().flatten().copied());

        // The reference: the mission's, or the failsafe's setpoint.
        if on_arrival {
            // Arrival as this vehicle knows it: its own estimate, the peers' newest packets.
            set = scenario.next_set(set, t_mission, |j| {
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
        let mut mission = if on_arrival {
            scenario.reference_of_set(vehicle, set)
        } else {
            scenario.reference_at(vehicle, t_mission)
        };
        if let Some((position, yaw, _)) = operator_target {
            mission.position = position;
            if let Some(yaw) = yaw {
                mission.yaw = yaw;
            }
        }
        // A target the operator gave after a hold began is flown instead of the hold point:
        // the operator has seen the hold and takes over (alone, without the formation).
        let operator_after_hold = operator_target
            .is_some_and(|(_, _, received)| mode.1 == Reaction::Hold && received >= mode.3);
        // The reference flown, the coordination it is flown with, and the target as commanded
        // (reported in POSITION_TARGET_LOCAL_NED: not the climb limit's point on the way).
        let (reference, coordination, commanded) =
            match setpoint(mode.0, mode.1, &mode.2, t - mode.3, &settings) {
                Setpoint::MotorsOff | Setpoint::Idle => {
                    send(
                        &mut commands,
                        &mut seq,
                        estimate.stamp.t_ns,
                        &Pwm::zeros(),
                        streak,
                    )?;
                    // On the ground the controller asks for nothing: stay here, level, no thrust.
                    let resting = ControlTarget {
                        stamp: Stamp::new(estimate.stamp.t_ns, seq),
                        position: [state[0], state[1], state[2]],
                        yaw: state[8],
                        attitude: [0.0, 0.0, state[8]],
                        thrust: 0.0,
                        thrust_fraction: 0.0,
                    };
                    if control_targets.send(&resting).is_err() {
                        report.count("control_targets_invalid", 1);
                    }
                    continue;
                }
                Setpoint::Position(p) if !operator_after_hold => {
                    // Back on the mission later, its altitude is approached from there.
                    mission_z = None;
                    let r = Reference {
                        position: p,
                        yaw: mission.yaw,
                    };
                    (r, &holding, p)
                }
                // The mission's target, or through a hold the operator's: its altitude is
                // approached at the climb rate from where the vehicle was when it began flying
                // (after a take-off, 1 m): a step up would ask for the thrust that saturates the
                // accelerometer.
                _ => {
                    let dz = settings.climb_rate * config.dt();
                    let z = mission_z.get_or_insert(state[2]);
                    *z = mission.position.z.clamp(*z - dz, *z + dz);
                    let mut r = mission;
                    r.position.z = *z;
                    let coordination = if operator_after_hold {
                        &holding
                    } else {
                        &scenario.coordination
                    };
                    (r, coordination, mission.position)
                }
            };
        let disturbance = (estimate.flags & estimate_flags::DISTURBANCE_VALID != 0)
            .then(|| Vector3::from(estimate.disturbance) * params.mass);
        let observation = Observation {
            vehicle,
            t,
            state: &state,
            reference: &reference,
            known_disturbance: disturbance,
            peers: &peer_list,
            coordination,
        };
        let (pwm, flown) = agent.step(&observation);
        send(&mut commands, &mut seq, estimate.stamp.t_ns, &pwm, streak)?;
        let target = ControlTarget {
            stamp: Stamp::new(estimate.stamp.t_ns, seq),
            position: commanded.into(),
            yaw: reference.yaw,
            attitude: flown.output.attitude_reference.into(),
            thrust: flown.output.input[0],
            thrust_fraction: flown.output.input[0] / full_thrust,
        };
        if control_targets.send(&target).is_err() {
            report.count("control_targets_invalid", 1);
        }
        if let Some(p) = agent.packet() {
            let mut points = [Vector3::zeros().push(0.0); PREDICTION_CAPACITY];
            for (dst, src) in points.iter_mut().zip(p.predicted()) {
                *dst = nalgebra::Vector4::from(*src);
            }
            let trajectory = Trajectory::from_xy(period_ns, &points[..p.len.min(points.len())]);
            let mut state_array = [0.0; STATES];
            state_array.copy_from_slice(state.as_slice());
            if let Ok(trajectory) = trajectory {
                let m = Prediction {
                    stamp: Stamp::new(plan.instant(t), seq),
                    state: state_array,
                    trajectory,
                };
                if predictions.send(&m).is_ok() {
                    report.count("predictions", 1);
                }
            }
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

fn send(
    commands: &mut crate::ipc::TopicPublisher<PwmCommand>,
    seq: &mut u64,
    t_ns: u64,
    pwm: &Pwm,
    streak: u16,
) -> Result<(), TaskError> {
    let mut m = PwmCommand::from_pwm(Stamp::new(t_ns, *seq), &super::bounded(pwm), [false; 4])?;
    m.miss_streak = streak;
    commands.send(&m)?;
    *seq += 1;
    Ok(())
}
