//! The sensor task (thesis 3.7: the sensor-fusion and PWM threads, priorities 50 and 40 of
//! Table 3.14), 100 Hz. It owns the motors, so it is also where the failsafe decides:
//!
//! 1. reads the IMU (in SIL the `hw/imu` topic stands in for the MPU9250 driver), the position
//!    fixes or anchor ranges from the comm task, the control task's PWM command, the peers'
//!    packets (only to see they are alive) and the operator's commands;
//! 2. runs the observer (gyro calibration, Madgwick, multilateration, EKF: [`vehicle::Observer`])
//!    and publishes the estimate;
//! 3. feeds the failsafe ([`vehicle::failsafe`]) and publishes each of its transitions;
//! 4. writes the PWM (in SIL the `hw/motors` topic stands in for the PCA9685): motors off or
//!    idle when the failsafe says so; the hover hold while the observer initialises; the
//!    control task's command while it is alive; otherwise the fallback autopilot — the same
//!    cascade, here, on the same estimate — flying the failsafe's setpoint.
//!
//! The control task's liveness is the freshness of its commands (100 ms) and, ten times a
//! second, iceoryx2's view of its node: a dead node's stale resources are cleaned up at once so
//! that a restarted control task can take its publisher slots.

use mission::{Autopilot, Coordination, Measurement, Observation, Reference, Strategy};
use model::Pwm;
use nalgebra::Vector3;

use super::{Plan, TaskError, TaskKind, TaskReport};
use crate::ipc::TopicSubscriber;
use crate::rt::{PeriodicLoop, now_ns, period, priority};
use crate::topics::ESTIMATED;
use crate::topics::{
    CommandAnswer, FailsafeEvent, FixKind, ImuSample, LoopId, LoopTiming, OperatorCommand,
    ParameterValues, PeerState, PositionFix, PwmCommand, Stamp, StateEstimate, estimate_flags,
    service,
};
use vehicle::Agent;
use vehicle::failsafe::{Failsafe, FailsafeSettings, Mode, Setpoint};
use vehicle::observer::{INIT_TIMEOUT, Observer, ObserverSettings, hover_output};

/// The estimate's covariance is not reported yet: +∞ ("unobserved") rather than a made-up
/// number.
const COVARIANCE_NOT_REPORTED: [f64; ESTIMATED] = [f64::INFINITY; ESTIMATED];

/// Runs the sensor task of `vehicle` until the flight ends.
pub fn run(plan: &Plan, vehicle: usize) -> Result<TaskReport, TaskError> {
    let super::TaskContext {
        scenario,
        mut params,
        config,
        node,
        mut report,
    } = super::TaskContext::new(plan, TaskKind::Sensor, vehicle, priority::SENSOR_FUSION)?;
    let mut parameter_values = node.subscriber::<ParameterValues>()?;
    let mut parameters = vehicle::parameters::ParameterTable::new(params, config);
    let mut pending_parameters: Option<ParameterValues> = None;
    let mut imu_in = node.subscriber_on::<ImuSample>(service::HW_IMU)?;
    let mut motors = node.publisher_on::<PwmCommand>(service::HW_MOTORS)?;
    let mut fixes = node.subscriber::<PositionFix>()?;
    let mut commands = node.subscriber::<PwmCommand>()?;
    let mut peers = node.subscriber::<PeerState>()?;
    let mut operator = node.subscriber::<OperatorCommand>()?;
    let mut estimates = node.publisher::<StateEstimate>()?;
    let mut events = node.publisher::<FailsafeEvent>()?;
    let mut answers = node.publisher::<CommandAnswer>()?;
    let mut timing = node.publisher::<LoopTiming>()?;

    let initial = scenario.initial_state(vehicle);
    let launch_yaw = initial[8];
    let mut observer = Observer::new(params, ObserverSettings::default(), launch_yaw)
        .map_err(|e| TaskError::Observer(e.to_string()))?;
    observer.set_on_ground(plan.ground_start);
    let mut fallback = Agent::new(params, config)?;
    // The fallback flies alone: no peers, no formation, the scenario's obstacles kept.
    let solo = Coordination {
        network: mission::NetworkConfig {
            strategy: Strategy::None,
            ..scenario.coordination.network
        },
        formation: None,
        ..scenario.coordination.clone()
    };
    let initial_position = Vector3::new(initial[0], initial[1], initial[2]);
    // SIL starts in the air, the vehicle on the ground (disarmed until the operator arms it).
    let mut failsafe = if plan.ground_start {
        Failsafe::new(FailsafeSettings::default())
    } else {
        Failsafe::airborne(FailsafeSettings::default(), 0.0, &initial_position)
    };
    let control_node = TaskKind::Control.node_name(vehicle);

    // The mission's payload model: the planned tether pull (3.36), which the observer's
    // disturbance estimate is the residual of (`Observer::set_model_force`) and which the hover
    // hold carries from the first command.
    let planned_pull = |t: f64| {
        scenario
            .tether_plan_at(vehicle, t)
            .map_or_else(Vector3::zeros, |plan| plan.force())
    };
    observer.set_model_force(&planned_pull(0.0));
    let hover = hover_output(
        &params,
        fallback.cascade().last_output(),
        planned_pull(0.0).z,
    )
    .pwm;
    let mut applied: Pwm = if plan.ground_start {
        Pwm::zeros()
    } else {
        hover
    };
    observer.set_input(0.0, &model::mixer::thrust_torque(&params, &applied));
    // The world holds the first command until the loops start.
    motors.send(&PwmCommand::from_pwm(Stamp::now(0), &applied, [false; 4])?)?;

    let mut control_command: Option<PwmCommand> = None;
    let mut fallback_pwm: Option<(f64, Pwm)> = None;
    let mut estimate_seq = 0u64;
    let mut event_seq = 0u64;
    let mut answer_seq = 0u64;
    let mut last_position = initial_position;
    let mut last_vz = 0.0;

    super::wait_for_epoch(plan);
    let mut lp = PeriodicLoop::starting_at(
        period::SENSOR_FUSION,
        super::aligned_start(plan, 10_000_000),
    )
    .map_err(|e| TaskError::Invalid(e.to_string()))?;
    let mut ticks = 0u64;
    // Whether the control task's commands go to the motors as they arrive (decided each tick).
    let mut pass_through = false;
    while !plan.finished() {
        // The PWM thread of Table 3.14: between two fusion ticks, a command of the control task
        // goes to the motors the moment it arrives, not at the next tick (up to 10 ms later).
        let mut ipc_error = None;
        let tick = lp.wait_using(|deadline| {
            let served = commands.serve_until(deadline, |c, received_ns| {
                let now = plan.flight_time(received_ns);
                failsafe.control_command(now, u32::from(c.miss_streak));
                if let Ok(pwm) = c.to_pwm() {
                    let thrust = model::mixer::thrust_torque(&params, &pwm)[0];
                    failsafe.thrust(thrust / (params.mass * params.gravity));
                }
                control_command = Some(c);
                report.count("control_commands", 1);
                if pass_through && let Ok(pwm) = c.to_pwm() {
                    // The samples taken before this instant were flown on the previous command:
                    // the observer takes them first (its input is causal, `set_input`).
                    let drained =
                        feed_imu(&mut imu_in, &mut observer, plan, &planned_pull, &mut report);
                    if let Err(e) = drained {
                        ipc_error.get_or_insert(e);
                    }
                    applied = pwm;
                    observer.set_input(now, &model::mixer::thrust_torque(&params, &applied));
                    match PwmCommand::from_pwm(Stamp::now(ticks), &applied, [false; 4]) {
                        Ok(m) => {
                            if let Err(e) = motors.send(&m) {
                                ipc_error.get_or_insert(e);
                            }
                        }
                        Err(_) => report.count("control_commands_invalid", 1),
                    }
                }
            });
            if let Err(e) = served {
                ipc_error.get_or_insert(e);
            }
        });
        if let Some(e) = ipc_error {
            return Err(e.into());
        }
        // A tick that wakes after the flight's end (a late wake-up on a loaded machine) is not
        // flown: the control task has stopped by then, and its silence is not a failure.
        if plan.finished() {
            break;
        }
        ticks += 1;
        let t = plan.flight_time(tick.wake_ns);

        // 1. Inputs.
        feed_imu(&mut imu_in, &mut observer, plan, &planned_pull, &mut report)?;
        fixes.drain(|f| {
            let ok = match FixKind::try_from(f.kind) {
                Ok(FixKind::Ranges) => match f.to_ranges() {
                    Ok(mut s) => {
                        s.t = plan.flight_time(f.stamp.t_ns);
                        // A fix counts for the failsafe when the observer took it (not refused
                        // as an outlier or by its gate).
                        let before = observer.stats().fixes;
                        observer.sense(&Measurement::Ranges(s));
                        observer.stats().fixes > before
                    }
                    Err(_) => false,
                },
                // Position fixes (mocap) are not fused by this observer yet: counted only.
                Ok(FixKind::Position) => false,
                Err(_) => false,
            };
            if ok {
                failsafe.fix(t);
                report.count("fixes", 1);
            } else {
                report.count("fixes_unused", 1);
            }
        })?;
        peers.drain(|p| failsafe.peer(t, p.sender))?;
        if ticks.is_multiple_of(10)
            && !crate::ipc::is_alive(&crate::ipc::config(), &control_node).unwrap_or(true)
        {
            failsafe.control_dead();
            if let Ok(cleaned) = node.cleanup_dead_nodes()
                && !cleaned.cleaned.is_empty()
            {
                report.count("dead_nodes_cleaned", cleaned.cleaned.len() as u64);
            }
        }

        // 2. The estimate.
        observer.follow_mode(failsafe.mode(), last_position.z);
        let estimate = observer.state_at(t);
        if let Some(x) = &estimate
            && x.iter().all(|v| v.is_finite())
        {
            last_position = Vector3::new(x[0], x[1], x[2]);
            last_vz = x[5];
            let force = observer.disturbance_force();
            let disturbance = force.map_or(Vector3::zeros(), |f| f / params.mass);
            let mut flags = estimate_flags::CALIBRATED | estimate_flags::ATTITUDE_VALID;
            if observer.last_fix().is_some() {
                flags |= estimate_flags::POSITION_VALID;
            }
            // The take-off flies without feed-forward: until the vehicle is up, d̃ holds the
            // ground's push.
            if force.is_some() && matches!(failsafe.mode(), Mode::Flying | Mode::Landing) {
                flags |= estimate_flags::DISTURBANCE_VALID;
            }
            if failsafe.reaction() == vehicle::failsafe::Reaction::Descend {
                flags |= estimate_flags::POSITION_STALE;
            }
            // Stamped at publication: the control task measures the latency from it.
            let m = StateEstimate::new(
                Stamp::new(now_ns(), estimate_seq),
                x,
                &disturbance,
                &COVARIANCE_NOT_REPORTED,
                flags,
            );
            if let Ok(m) = m {
                estimates.send(&m)?;
                estimate_seq += 1;
            }
        }

        // 3. The failsafe.
        let mut answer_error = None;
        operator.drain(|c| match c.decode() {
            Ok(command) => {
                let result =
                    match failsafe.command(t, command, &last_position, observer.is_initialised()) {
                        Ok(tr) => {
                            let _ = publish(&mut events, &mut event_seq, &tr);
                            report.count("operator_commands", 1);
                            Ok(())
                        }
                        Err(refusal) => {
                            report.count("operator_refused", 1);
                            Err(refusal)
                        }
                    };
                let answer =
                    CommandAnswer::new(Stamp::now(answer_seq), &c, result, failsafe.mode());
                answer_seq += 1;
                if let Err(e) = answers.send(&answer) {
                    answer_error.get_or_insert(e);
                }
            }
            Err(_) => report.count("operator_rejected", 1),
        })?;
        if let Some(e) = answer_error {
            return Err(e.into());
        }
        let mut changes = [None; 4];
        let mut n = 0;
        failsafe.tick(t, &last_position, last_vz, &mut |tr| {
            if n < changes.len() {
                changes[n] = Some(tr);
                n += 1;
            }
        });
        for tr in changes.iter().flatten() {
            publish(&mut events, &mut event_seq, tr)?;
            report.count("failsafe_transitions", 1);
        }
        // Parameters set over the ground link: applied with the motors off on the ground. New
        // physical parameters restart the observer (it calibrates again before arming).
        parameter_values.drain(|v| pending_parameters = Some(v))?;
        if let Some(values) = pending_parameters
            && vehicle::parameters::applies_in(failsafe.mode())
        {
            pending_parameters = None;
            match values.apply_to(&mut parameters) {
                Ok(true) => match Agent::new(*parameters.params(), *parameters.config()) {
                    Ok(agent) => {
                        fallback = agent;
                        if *parameters.params() != params {
                            params = *parameters.params();
                            // The IMU cannot observe the heading: the new observer starts
                            // from the current one's, not the launch heading.
                            let yaw = estimate.as_ref().map_or(launch_yaw, |x| x[8]);
                            observer = Observer::new(params, ObserverSettings::default(), yaw)
                                .map_err(|e| TaskError::Observer(e.to_string()))?;
                            observer.set_on_ground(true);
                            observer.set_input(t, &model::mixer::thrust_torque(&params, &applied));
                        }
                        report.count("parameters_applied", 1);
                    }
                    Err(_) => report.count("parameters_refused", 1),
                },
                Ok(false) => {}
                Err(_) => report.count("parameters_refused", 1),
            }
        }

        // 4. The PWM.
        let initialising = !observer.is_initialised() && observer.running_for() < INIT_TIMEOUT;
        let setpoint = failsafe.setpoint(t);
        pass_through = !initialising
            && failsafe.control_alive()
            && !matches!(setpoint, Setpoint::MotorsOff | Setpoint::Idle);
        let pwm = match setpoint {
            Setpoint::MotorsOff | Setpoint::Idle => Pwm::zeros(),
            _ if initialising => {
                hover_output(
                    &params,
                    fallback.cascade().last_output(),
                    observer.hold_force_z(),
                )
                .pwm
            }
            setpoint => match (failsafe.control_alive(), control_command) {
                (true, Some(c)) => c.to_pwm().unwrap_or(applied),
                _ => {
                    report.count("fallback_steps", 1);
                    let target = match setpoint {
                        Setpoint::Position(p) => p,
                        _ => failsafe.anchor(),
                    };
                    fly_fallback(
                        &mut fallback,
                        &mut fallback_pwm,
                        FallbackInput {
                            vehicle,
                            t,
                            estimate: estimate.as_ref(),
                            target,
                            yaw: launch_yaw,
                            disturbance: observer.disturbance_force(),
                            coordination: &solo,
                            hover: applied,
                        },
                    )
                }
            },
        };
        let pwm = super::bounded(&pwm);
        if pwm != applied {
            applied = pwm;
            observer.set_input(t, &model::mixer::thrust_torque(&params, &applied));
        }
        motors.send(&PwmCommand::from_pwm(
            Stamp::now(ticks),
            &applied,
            [false; 4],
        )?)?;

        if ticks.is_multiple_of(100) {
            timing.send(&LoopTiming::from_stats(
                Stamp::now(ticks / 100),
                LoopId::SensorFusion,
                lp.stats(),
                report.rt_flags(),
            ))?;
        }
    }
    report.main_loop = lp.stats().into();
    let stats = observer.stats();
    report.count("observer_fixes_gated", u64::from(stats.fixes_gated));
    report.count("observer_recoveries", u64::from(stats.recoveries));
    report.count(
        "observer_calibration_restarts",
        u64::from(stats.calibration_restarts),
    );
    Ok(report)
}

/// Feeds the IMU samples waiting on `hw/imu` to the observer, in flight time, each with the
/// model's force (`planned_pull`) in force at its time.
fn feed_imu(
    imu_in: &mut TopicSubscriber<ImuSample>,
    observer: &mut Observer,
    plan: &Plan,
    planned_pull: &dyn Fn(f64) -> Vector3<f64>,
    report: &mut TaskReport,
) -> Result<usize, crate::ipc::IpcError> {
    imu_in.drain(|m| match m.to_sim() {
        Ok(mut s) => {
            s.t = plan.flight_time(m.stamp.t_ns);
            observer.set_model_force(&planned_pull(s.t));
            observer.sense(&Measurement::Imu(s));
            report.count("imu_samples", 1);
        }
        Err(_) => report.count("imu_rejected", 1),
    })
}

/// What the fallback autopilot needs for one step.
struct FallbackInput<'a> {
    vehicle: usize,
    t: f64,
    estimate: Option<&'a model::State>,
    target: Vector3<f64>,
    yaw: f64,
    disturbance: Option<Vector3<f64>>,
    coordination: &'a Coordination,
    hover: Pwm,
}

/// One step of the fallback cascade at the control rate (its model's period), the command held
/// in between; without an estimate it holds the last command.
fn fly_fallback(agent: &mut Agent, last: &mut Option<(f64, Pwm)>, input: FallbackInput<'_>) -> Pwm {
    let dt = agent.cascade().config().dt();
    if let Some((t_last, pwm)) = *last
        && input.t - t_last < dt - 1e-6
    {
        return pwm;
    }
    let Some(state) = input.estimate else {
        return last.map_or(input.hover, |(_, p)| p);
    };
    let reference = Reference {
        position: input.target,
        yaw: input.yaw,
    };
    let observation = Observation {
        vehicle: input.vehicle,
        t: input.t,
        state: Some(state),
        initial_position: state.fixed_rows::<3>(0).into(),
        initial_yaw: state[8],
        reference: &reference,
        known_disturbance: input.disturbance,
        tether: None,
        peers: &[],
        coordination: input.coordination,
    };
    let (pwm, _) = agent.step(&observation);
    *last = Some((input.t, pwm));
    pwm
}

fn publish(
    events: &mut crate::ipc::TopicPublisher<FailsafeEvent>,
    seq: &mut u64,
    tr: &vehicle::failsafe::Transition,
) -> Result<(), TaskError> {
    let mut m = FailsafeEvent::new(
        Stamp::now(*seq),
        tr.previous,
        tr.mode,
        tr.trigger,
        tr.reaction,
        tr.detail,
    );
    if tr.anchor.iter().all(|v| v.is_finite()) {
        m.anchor = tr.anchor.into();
    }
    events.send(&m)?;
    *seq += 1;
    Ok(())
}
