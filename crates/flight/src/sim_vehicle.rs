//! One vehicle of an in-process simulation as the flight stack flies it: the control task's
//! [`Agent`] under the sensor task's failsafe state machine ([`crate::failsafe`]), so that a
//! fault injected in a scenario (`[[faults]]`, [`sim::faults`]) meets the same reactions in
//! `flight sim` as on the vehicle's processes in `flight sil`: a position lost makes it
//! descend, a peer lost makes it hold where it is (alone, without the formation), a streak of
//! deadline misses makes it land.
//!
//! The failsafe hears what the flight's sensor task hears: a UWB fix on every range
//! measurement (with full-state feedback, every step: the given state is a perfect fix), a peer
//! whenever a newer packet of it is delivered, and the control step's command with its
//! deadline-miss streak. Without faults no trigger fires, and the vehicle flies exactly the
//! [`Agent`]'s commands.

use model::Pwm;
use nalgebra::Vector3;
use sim::{Autopilot, Coordination, Measurement, Observation, Packet, Reference};

use crate::agent::{Agent, AgentTelemetry, MAX_PEERS};
use crate::failsafe::{Failsafe, FailsafeSettings, Setpoint, Transition};

/// The [`Agent`] of a vehicle with its failsafe (module docs).
#[derive(Clone, Debug)]
pub struct SimVehicle {
    agent: Agent,
    settings: FailsafeSettings,
    /// Created at the first step (the mission starts in the air).
    failsafe: Option<Failsafe>,
    /// The coordination flown while holding: the scenario's without the formation.
    holding: Option<Coordination>,
    /// Newest packet step heard of each peer.
    heard: [Option<u64>; MAX_PEERS],
    /// Consecutive missed deadlines up to the last step.
    streak: u32,
    /// Whether the last step missed its deadline.
    missed: bool,
    /// Every failsafe transition, with its time.
    transitions: Vec<Transition>,
}

impl SimVehicle {
    /// `agent` under a failsafe with `settings`.
    pub fn new(agent: Agent, settings: FailsafeSettings) -> Self {
        Self {
            agent,
            settings,
            failsafe: None,
            holding: None,
            heard: [None; MAX_PEERS],
            streak: 0,
            missed: false,
            transitions: Vec::new(),
        }
    }

    /// The agent.
    pub fn agent(&self) -> &Agent {
        &self.agent
    }

    /// The failsafe transitions so far, in time order.
    pub fn transitions(&self) -> &[Transition] {
        &self.transitions
    }
}

impl Autopilot for SimVehicle {
    type Telemetry = AgentTelemetry;

    fn step(&mut self, observation: &Observation<'_>) -> (Pwm, AgentTelemetry) {
        let t = observation.t;
        // The failsafe judges on what the vehicle knows: its estimate (output feedback), the
        // state it is given (full-state feedback), or before either the launch pose.
        let known = self
            .agent
            .observer()
            .and_then(|o| o.state_at(t))
            .filter(|x| x.iter().all(|v| v.is_finite()))
            .or(observation.state.copied())
            .unwrap_or_else(|| observation.launch_state());
        let position = Vector3::new(known[0], known[1], known[2]);
        let settings = self.settings;
        let failsafe = self
            .failsafe
            .get_or_insert_with(|| Failsafe::airborne(settings, t, &position));
        if self.agent.observer().is_none() && observation.state.is_some() {
            failsafe.fix(t);
        }
        for peer in observation.peers {
            if let Some(slot) = self.heard.get_mut(peer.sender)
                && slot.is_none_or(|s| peer.step > s)
            {
                *slot = Some(peer.step);
                failsafe.peer(t, peer.sender as u32);
            }
        }
        if !self.missed {
            self.streak = 0;
        }
        self.missed = false;
        failsafe.control_command(t, self.streak);
        let transitions = &mut self.transitions;
        failsafe.tick(t, &position, known[5], &mut |tr| transitions.push(tr));
        // What the sensor task tells its observer: resting on the ground, or a landing near it.
        let mode = failsafe.mode();
        if let Some(observer) = self.agent.observer_mut() {
            observer.follow_mode(mode, position.z);
        }
        self.agent
            .set_sink_limit(failsafe.settings().sink_limit(mode));
        let (pwm, telemetry) = match failsafe.setpoint(t) {
            Setpoint::Mission => self.agent.step(observation),
            setpoint => {
                let holding = self.holding.get_or_insert_with(|| Coordination {
                    formation: None,
                    ..observation.coordination.clone()
                });
                let target = match setpoint {
                    Setpoint::Position(p) => p,
                    _ => position,
                };
                let reference = Reference {
                    position: target,
                    yaw: observation.reference.yaw,
                };
                let alone = Observation {
                    reference: &reference,
                    coordination: holding,
                    ..*observation
                };
                let (pwm, telemetry) = self.agent.step(&alone);
                let motors_off = matches!(setpoint, Setpoint::MotorsOff | Setpoint::Idle);
                (if motors_off { Pwm::zeros() } else { pwm }, telemetry)
            }
        };
        // The sensor task sees each command's thrust (its landing detector).
        let params = self.agent.cascade().params();
        let hover = params.mass * params.gravity;
        let thrust = model::mixer::thrust_torque(params, &crate::agent::bounded(&pwm))[0];
        if let Some(failsafe) = &mut self.failsafe {
            failsafe.thrust(thrust / hover);
        }
        (pwm, telemetry)
    }

    fn sense(&mut self, measurement: &Measurement) {
        // A fix counts for the failsafe when the observer took it (not refused as an outlier).
        let fixes = |agent: &Agent| agent.observer().map_or(0, |o| o.stats().fixes);
        let before = fixes(&self.agent);
        self.agent.sense(measurement);
        if let (Measurement::Ranges(fix), Some(failsafe)) = (measurement, &mut self.failsafe)
            && fixes(&self.agent) > before
        {
            failsafe.fix(fix.t);
        }
    }

    fn packet(&self) -> Option<Packet> {
        self.agent.packet()
    }

    fn formation_reference(&self) -> Option<[f64; 2]> {
        self.agent.formation_reference()
    }

    fn missed_deadline(&mut self, _t: f64) {
        self.missed = true;
        self.streak = self.streak.saturating_add(1);
    }
}
