//! The autopilot of one vehicle, without I/O: what runs in the `flight` binary's control task, in
//! the simulator and from Python alike.
//!
//! Full-state feedback on [`Observation::state`] when it is given (the thesis' simulations
//! (4.1), the oracle mode, and on board the sensor task's estimate); otherwise the agent flies
//! on the estimate of its [`Observer`] (`crate::observer`), fed by [`Autopilot::sense`], and
//! holds the hover command (weight plus the planned tether pull) from the first step until the
//! observer has initialised.
//!
//! # Payload feed-forward (thesis 3.36)
//!
//! With a tether plan ([`Observation::tether`]: the mission's inverse kinematics of the payload
//! at its planned pose), the agent feeds forward `D = λ (p̃ − x̃)/‖p̃ − x̃‖` with the planned
//! tension λ and the planned attachment point p̃ relative to the vehicle's planned position x̃.
//! The observer is told ([`Observer::set_model_force`]), so that its disturbance estimate is
//! the residual over the model and the pull is not counted twice.
//!
//! # Planner (thesis 2.3, 3.2.6, 3.3.1, 3.3.3)
//!
//! Each step, when the observation carries peers and the scenario a formation
//! ([`mission::Coordination`]), the agent computes its formation reference x_i,ref with
//! [`planner::formation_reference`] from the peers' positions, chosen by the strategy:
//!
//! * decentralized: each peer's delayed packet state `x_{j, k − t_z}` (2.3.2, Fig. 4.2);
//! * distributed: the peer's delayed prediction at the index matching the measured delay,
//!   `p = t_z` or `p = t_z − 1` ([`planner::select_prediction`], 3.2.6, Fig. 4.5);
//! * centralized: the peer's current state (the runner delivers it with zero delay, 2.3.1).
//!
//! A peer that has not delivered yet is left out (its position is NaN, which the formation
//! skips). The formation point becomes [`Target::formation`] (the x_f, y_f reference of (3.63)).
//! With `[planner] ramp = true` the x-y target is ramped (3.68) by α = `ramp_step` ahead of the
//! vehicle. Formations of 2 … [`MAX_FORMATION`] vehicles are supported; larger ones fly without
//! formation reference.
//!
//! # Collision avoidance (thesis 3.3.2)
//!
//! The scenario's static obstacles (OCA) and the peers, at the positions the strategy gives with
//! their packet velocities (IVCA), go through [`planner::AvoidanceState::reference`] with the
//! scenario's r_obs, r_obs,lim and step. While a temporary avoidance reference is active the
//! agent drops its formation reference, so that the formation cannot pull it into the critical
//! region — the limit of the thesis' suggestion to weight the target above the formation while
//! avoiding (4.1.4, future work); `docs/deviations.md`.
//!
//! The agent's [`Autopilot::packet`] shares its state and the position MPC's predicted
//! `[x, v_x, y, v_y]` of the last solve (x_1 … x_T, [`Cascade::position_prediction`]).
//!
//! # No allocation per step
//!
//! [`Autopilot::step`] allocates nothing (the real-time control task of the flight binary calls
//! it): peers, obstacles, formation positions and the telemetry's lists live in fixed-capacity
//! storage ([`FixedList`]) bounded by [`MAX_PEERS`], [`MAX_OBSTACLES`], [`MAX_FORMATION`] and
//! [`MAX_TELEMETRY_PREDICTION`]. Asserted for every shipped scenario by `tests/no_alloc.rs`.

use fmpc::DynHorizon;
use fmpc::cascade::{Cascade, CascadeConfig, CascadeError, CascadeOutput, Target};
use mission::{
    Autopilot, Coordination, Observation, PREDICTION_CAPACITY, Packet, Reference, Strategy,
};
use model::{Params, Pwm};
use nalgebra::{SVector, Vector2, Vector3};
use planner::{
    AgentState, AvoidanceMode, AvoidanceParams, AvoidanceState, DesiredDistances, FormationParams,
    Obstacle, PeerInfo, Point, PredictionParams, RampParams,
};

use crate::observer::{Observer, ObserverSettings};

/// The cascade with horizons read from the controller profile.
pub type FlightCascade = Cascade<DynHorizon, DynHorizon, DynHorizon>;

/// Largest formation the agent plans (the planner is generic over a compile-time N).
pub const MAX_FORMATION: usize = 8;

/// Peers the agent considers per step, in the order of [`Observation::peers`] (further packets
/// are ignored; the formation needs at most [`MAX_FORMATION`] − 1 and the avoidance at most
/// [`MAX_OBSTACLES`]).
pub const MAX_PEERS: usize = 16;

/// Predicted positions kept in [`AgentTelemetry::prediction`]: the first stages of the position
/// horizon (all of them for the shipped profiles' T = 20). What the vehicle shares with its peers
/// is the first [`mission::PREDICTION_CAPACITY`] of them.
pub const MAX_TELEMETRY_PREDICTION: usize = 64;

/// A list of at most `N` values stored inline, so that filling it never allocates. Reads as a
/// slice (`Deref<Target = [T]>`); [`FixedList::push`] refuses values beyond the capacity.
#[derive(Clone, Copy)]
pub struct FixedList<T: Copy + Default, const N: usize> {
    items: [T; N],
    len: usize,
}

impl<T: Copy + Default, const N: usize> FixedList<T, N> {
    /// An empty list.
    pub fn new() -> Self {
        Self {
            items: [T::default(); N],
            len: 0,
        }
    }

    /// Appends `value`; returns `false` (and drops it) when the list is full.
    pub fn push(&mut self, value: T) -> bool {
        match self.items.get_mut(self.len) {
            Some(slot) => {
                *slot = value;
                self.len += 1;
                true
            }
            None => false,
        }
    }

    /// The capacity `N`.
    pub const fn capacity(&self) -> usize {
        N
    }
}

impl<T: Copy + Default, const N: usize> Default for FixedList<T, N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Copy + Default, const N: usize> core::ops::Deref for FixedList<T, N> {
    type Target = [T];
    fn deref(&self) -> &[T] {
        &self.items[..self.len]
    }
}

impl<T: Copy + Default + core::fmt::Debug, const N: usize> core::fmt::Debug for FixedList<T, N> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_list().entries(self.iter()).finish()
    }
}

impl<T: Copy + Default + PartialEq, const N: usize> PartialEq for FixedList<T, N> {
    fn eq(&self, other: &Self) -> bool {
        **self == **other
    }
}

/// One vehicle's autopilot.
#[derive(Clone, Debug)]
pub struct Agent {
    cascade: FlightCascade,
    formation: Option<[f64; 2]>,
    packet: Option<Packet>,
    avoidance: AvoidanceState<MAX_OBSTACLES>,
    /// Output feedback (the observer between the sensors and the cascade): created on the first [`Autopilot::sense`].
    observer: Option<Observer>,
    /// Heading at the first step, the observer's initial yaw (the IMU cannot observe it).
    launch_yaw: Option<f64>,
    /// The newest estimate flown on: where a hold after a lost estimate holds.
    last_estimate: Option<model::State>,
    /// The external force the mission's model predicted at the last step \[N\]
    /// ([`Observer::set_model_force`]).
    model_force: Vector3<f64>,
}

/// Obstacles and peers the avoidance considers at once (more are ignored, farthest first).
pub const MAX_OBSTACLES: usize = 16;

/// What the agent records each control step.
#[derive(Clone, Debug, PartialEq)]
pub struct AgentTelemetry {
    /// The cascade's output (command, references, bounds, solver statuses).
    pub output: CascadeOutput,
    /// The target it flew to (the scenario reference, ramped (3.68) when the planner ramps).
    pub target: Reference,
    /// Predicted x-y positions of the position MPC, `x_1 … x_T` (at most [`MAX_TELEMETRY_PREDICTION`]).
    pub prediction: FixedList<[f64; 2], MAX_TELEMETRY_PREDICTION>,
    /// The scenario's reference (the final target of the ramp).
    pub final_target: Reference,
    /// The formation reference x_i,ref (x-y) given to the position MPC, if any.
    pub formation: Option<[f64; 2]>,
    /// The peers' positions the formation was computed from (sender index, x, y; at most
    /// [`MAX_PEERS`]).
    pub peer_positions: FixedList<(usize, [f64; 2]), MAX_PEERS>,
    /// The avoidance mode of this step (`Target` when nothing is avoided).
    pub avoidance: AvoidanceMode,
    /// The observer's state estimate the step flew on (None: full-state feedback, or the
    /// observer was not initialised yet).
    pub estimate: Option<model::State>,
}

impl Agent {
    /// An agent for a vehicle with `params`, tuned by `config`.
    pub fn new(params: Params, config: CascadeConfig) -> Result<Self, CascadeError> {
        let horizons = (
            DynHorizon(config.position.horizon),
            DynHorizon(config.attitude.horizon),
            DynHorizon(config.altitude.horizon),
        );
        Ok(Self {
            cascade: Cascade::new(params, config, horizons)?,
            formation: None,
            packet: None,
            avoidance: AvoidanceState::new(),
            observer: None,
            launch_yaw: None,
            last_estimate: None,
            model_force: Vector3::zeros(),
        })
    }

    /// Forgets the last flight: warm starts, integrators, the formation reference and the
    /// shared packet (on arming, so a take-off never starts from a landing's state).
    pub fn reset(&mut self) {
        self.cascade.reset();
        self.formation = None;
        self.packet = None;
    }

    /// The cascade's sink limit \[m/s²\] ([`fmpc::cascade::Cascade::set_sink_limit`]): the
    /// failsafe's landing flies with [`crate::failsafe::FailsafeSettings::landing_sink_limit`].
    pub fn set_sink_limit(&mut self, limit: f64) {
        self.cascade.set_sink_limit(limit);
    }

    /// The cascade.
    pub fn cascade(&self) -> &FlightCascade {
        &self.cascade
    }

    /// The observer, once a measurement arrived.
    pub fn observer(&self) -> Option<&Observer> {
        self.observer.as_ref()
    }

    /// The observer, to tell it what the failsafe knows ([`Observer::set_on_ground`],
    /// [`Observer::set_expect_contact`]).
    pub fn observer_mut(&mut self) -> Option<&mut Observer> {
        self.observer.as_mut()
    }
}

/// A PWM command made safe for the motors: each entry within \[0, 100\] %, NaN as 0.
pub fn bounded(pwm: &Pwm) -> Pwm {
    pwm.map(|v| {
        if v.is_finite() {
            v.clamp(0.0, 100.0)
        } else {
            0.0
        }
    })
}

fn us(t: f64) -> u64 {
    (t.max(0.0) * 1e6).round() as u64
}

/// The position the agent uses for `peer` now, by strategy.
fn peer_position(peer: &Packet, now: f64, coordination: &Coordination, ts: f64) -> Option<Point> {
    let p = match coordination.network.strategy {
        Strategy::None => return None,
        Strategy::Decentralized | Strategy::Centralized => Point::new(peer.state[0], peer.state[1]),
        Strategy::Distributed => {
            let state =
                SVector::<f64, 4>::new(peer.state[0], peer.state[3], peer.state[1], peer.state[4]);
            let mut prediction = [SVector::<f64, 4>::zeros(); PREDICTION_CAPACITY];
            for (slot, entry) in prediction.iter_mut().zip(peer.predicted()) {
                *slot = SVector::<f64, 4>::from(*entry);
            }
            let info = PeerInfo::<4, PREDICTION_CAPACITY> {
                id: peer.sender as u32,
                timestamp_us: us(peer.t),
                state,
                prediction,
                len: peer.len.min(PREDICTION_CAPACITY),
            };
            let params = PredictionParams {
                ts,
                shift: coordination.network.prediction_index,
            };
            let selected = planner::select_prediction(&info, us(now), &params);
            Point::new(selected.state[0], selected.state[2])
        }
    };
    p.iter().all(|v| v.is_finite()).then_some(p)
}

fn formation_n<const N: usize>(i: usize, positions: &[Point], distances: &[Vec<f64>]) -> Point {
    let mut p = [Point::new(f64::NAN, f64::NAN); N];
    let mut d = [[0.0; N]; N];
    for a in 0..N {
        p[a] = positions[a];
        for b in 0..N {
            d[a][b] = distances[a][b];
        }
    }
    planner::formation_reference::<N>(
        i,
        &p,
        &DesiredDistances::new(d),
        &FormationParams::default(),
    )
    .point
}

/// Formation reference of vehicle `i` (positions of all vehicles, NaN = unknown).
fn formation_point(i: usize, positions: &[Point], distances: &[Vec<f64>]) -> Option<Point> {
    let n = positions.len();
    if distances.len() != n || distances.iter().any(|r| r.len() != n) {
        return None;
    }
    Some(match n {
        2 => formation_n::<2>(i, positions, distances),
        3 => formation_n::<3>(i, positions, distances),
        4 => formation_n::<4>(i, positions, distances),
        5 => formation_n::<5>(i, positions, distances),
        6 => formation_n::<6>(i, positions, distances),
        7 => formation_n::<7>(i, positions, distances),
        8 => formation_n::<8>(i, positions, distances),
        _ => return None,
    })
}

impl Autopilot for Agent {
    type Telemetry = AgentTelemetry;

    fn step(&mut self, observation: &Observation<'_>) -> (Pwm, AgentTelemetry) {
        let final_target = *observation.reference;
        let coordination = observation.coordination;
        self.launch_yaw
            .get_or_insert(observation.state.map_or(observation.initial_yaw, |x| x[8]));
        // Output feedback: fly on the estimate once the observer is initialised. Without a
        // state to fly on (the first step, before any measurement, and while the observer
        // initialises) the agent holds the hover command, carrying the weight and the tether
        // pull the mission's model predicts, at the last known position: the launch pose.
        let estimate = self
            .observer
            .as_ref()
            .and_then(|o| o.state_at(observation.t));
        let given = observation.state.copied();
        let holding = given.is_none() && estimate.is_none();
        let state = given
            .or(estimate)
            .or(self.last_estimate)
            .unwrap_or_else(|| observation.launch_state());
        let state = &state;
        let here = Vector2::new(state[0], state[1]);
        let ts = self.cascade.config().dt();

        // The peers' positions by strategy (decentralized, distributed, centralized).
        let mut peer_positions = FixedList::<(usize, [f64; 2]), MAX_PEERS>::new();
        for peer in observation.peers {
            if peer.sender == observation.vehicle {
                continue;
            }
            if let Some(p) = peer_position(peer, observation.t, coordination, ts)
                && !peer_positions.push((peer.sender, [p.x, p.y]))
            {
                break;
            }
        }

        // Formation reference (3.61)–(3.62) from them.
        let mut formation = None;
        if let Some(distances) = &coordination.formation
            && distances.len() <= MAX_FORMATION
        {
            let n = distances.len();
            let mut positions = [Point::new(f64::NAN, f64::NAN); MAX_FORMATION];
            if observation.vehicle < n {
                positions[observation.vehicle] = here;
            }
            let mut known = 0;
            for (sender, p) in peer_positions.iter() {
                if *sender < n {
                    positions[*sender] = Point::new(p[0], p[1]);
                    known += 1;
                }
            }
            if known > 0 && observation.vehicle < n {
                formation = formation_point(observation.vehicle, &positions[..n], distances);
            }
        }

        // Collision avoidance (3.65)–(3.67): static obstacles and the peers.
        let mut target_xy = final_target.position.xy();
        let mut obstacles = [Obstacle::fixed(0, Point::zeros()); MAX_OBSTACLES];
        let mut count = 0;
        for (id, o) in coordination
            .obstacles
            .iter()
            .enumerate()
            .take(MAX_OBSTACLES)
        {
            obstacles[count] = Obstacle::fixed(id as u32, Point::new(o[0], o[1]));
            count += 1;
        }
        for (sender, p) in peer_positions.iter() {
            if count == MAX_OBSTACLES {
                break;
            }
            let velocity = observation
                .peers
                .iter()
                .find(|peer| peer.sender == *sender)
                .map_or(Point::zeros(), |peer| {
                    Point::new(peer.state[3], peer.state[4])
                });
            obstacles[count] = Obstacle::agent(*sender as u32, Point::new(p[0], p[1]), velocity);
            count += 1;
        }
        let mut avoidance = AvoidanceMode::Target;
        if count > 0 {
            let params = AvoidanceParams {
                // The reference circles on r_obs + margin; r_obs stays the critical region.
                r_obs: coordination.planner.r_obs + coordination.planner.avoidance_margin,
                r_obs_lim: coordination.planner.r_obs_lim,
                step: coordination.planner.avoidance_step,
                ..AvoidanceParams::default()
            };
            let me = AgentState {
                id: observation.vehicle as u32,
                position: here,
                velocity: Vector2::new(state[3], state[4]),
            };
            let reference = self
                .avoidance
                .reference(&me, &target_xy, &obstacles[..count], &params);
            avoidance = reference.mode;
            target_xy = reference.point;
            if avoidance != AvoidanceMode::Target {
                formation = None;
            }
        }

        // Reference ramp (3.68).
        if coordination.planner.ramp {
            let params = RampParams {
                alpha: coordination.planner.ramp_step,
            };
            target_xy = planner::ramp_xy(&here, &target_xy, &params).reference;
        }
        let target = Reference {
            position: Vector3::new(target_xy.x, target_xy.y, final_target.position.z),
            yaw: final_target.yaw,
        };
        let cascade_target = Target {
            position: target.position,
            yaw: target.yaw,
            formation,
        };
        // What the mission's model predicts of the external force: a declared known force and
        // the planned tether pull (3.36) at the planned configuration (the payload's pose is
        // not observed; the swing about it is the EKF's residual: docs/deviations.md T2).
        let model_force = observation.known_disturbance.unwrap_or_else(Vector3::zeros)
            + observation
                .tether
                .map_or_else(Vector3::zeros, |plan| plan.force());
        self.model_force = model_force;
        let disturbance = if given.is_some() {
            // Fed the state (full-state feedback, oracle mode, the control task on board): the
            // known force, else the observer's estimate when one runs.
            let estimated_force =
                estimate.and(self.observer.as_ref().and_then(|o| o.disturbance_force()));
            observation
                .known_disturbance
                .or(estimated_force)
                .or(observation.tether.map(|_| model_force))
                .unwrap_or_else(Vector3::zeros)
        } else {
            // On its own sensors: the model's force plus the residual the EKF learned.
            match &mut self.observer {
                Some(observer) => {
                    observer.set_model_force(&model_force);
                    observer.disturbance_force().unwrap_or(model_force)
                }
                None => model_force,
            }
        };
        let output = if holding {
            let accelerometer = self
                .observer
                .as_ref()
                .filter(|o| o.stats().imu_samples > 0)
                .map(|o| o.hold_force_z());
            crate::observer::hover_output(
                self.cascade.params(),
                self.cascade.last_output(),
                accelerometer.unwrap_or(model_force.z),
            )
        } else {
            *self.cascade.step(state, &cascade_target, &disturbance)
        };
        if let Some(observer) = &mut self.observer {
            let input = model::mixer::thrust_torque(self.cascade.params(), &output.pwm);
            observer.set_input(observation.t, &input);
        }
        let (xs, ys) = (
            self.cascade.position_prediction(0),
            self.cascade.position_prediction(1),
        );
        let mut prediction = FixedList::<[f64; 2], MAX_TELEMETRY_PREDICTION>::new();
        for (x, y) in xs.iter().zip(ys) {
            if !prediction.push([x[0], y[0]]) {
                break;
            }
        }

        // The packet for the peers: state and predicted [x, v_x, y, v_y].
        let mut packet = Packet::new(observation.vehicle, 0, observation.t, *state);
        for (slot, (x, y)) in packet.prediction.iter_mut().zip(xs.iter().zip(ys)) {
            *slot = [x[0], x[1], y[0], y[1]];
        }
        packet.len = xs.len().min(ys.len()).min(PREDICTION_CAPACITY);
        self.packet = Some(packet);
        self.formation = formation.map(|f| [f.x, f.y]);
        if estimate.is_some() {
            self.last_estimate = estimate;
        }

        (
            output.pwm,
            AgentTelemetry {
                output,
                target,
                prediction,
                final_target,
                formation: self.formation,
                peer_positions,
                avoidance,
                estimate,
            },
        )
    }

    fn sense(&mut self, measurement: &mission::Measurement) {
        if self.observer.is_none() {
            let (params, yaw) = (*self.cascade.params(), self.launch_yaw.unwrap_or(0.0));
            // The command in force since t = 0 (the first step ran before any measurement).
            let input = model::mixer::thrust_torque(&params, &self.cascade.last_output().pwm);
            // The default settings are valid; should they not be, the agent holds the hover
            // command (and its failsafe then meets the missing fixes) rather than fail.
            let model_force = self.model_force;
            self.observer = Observer::new(params, ObserverSettings::default(), yaw)
                .ok()
                .map(|mut observer| {
                    observer.set_input(0.0, &input);
                    observer.set_model_force(&model_force);
                    observer
                });
        }
        if let Some(observer) = &mut self.observer {
            observer.sense(measurement);
        }
    }

    fn packet(&self) -> Option<Packet> {
        self.packet
    }

    fn formation_reference(&self) -> Option<[f64; 2]> {
        self.formation
    }
}
