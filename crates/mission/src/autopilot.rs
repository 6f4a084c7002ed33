//! The interface between the simulator and a vehicle's flight software.
//!
//! The simulator never depends on the `flight` crate: it drives anything that implements
//! [`Autopilot`], once per control step (see the timing model in the crate docs).

use crate::coordination::{Coordination, Packet};
use nalgebra::Vector3;

/// Target reference of one vehicle (piecewise constant, from the scenario).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reference {
    /// Target position \[m\], world frame, z up.
    pub position: Vector3<f64>,
    /// Target heading ψ \[rad\].
    pub yaw: f64,
}

/// The mission's plan for the tether of one vehicle at the payload pose in force: what the
/// vehicle is told of the payload (its believed mass, the attachment points and tether lengths,
/// the planned pose, through the inverse kinematics (3.27)–(3.35)), never what the simulator
/// flies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TetherPlan {
    /// Planned tension λ_i \[N\] (inverse kinematics with the mission's payload mass).
    pub tension: f64,
    /// The attachment point p̃_i relative to the vehicle's planned position x̃_i \[m, world
    /// frame\]: `p̃_i − x̃_i`, of length l_i.
    pub offset: Vector3<f64>,
}

impl TetherPlan {
    /// The planned pull on the vehicle, (3.36) at the planned configuration:
    /// `D = λ (p̃ − x̃)/‖p̃ − x̃‖`. Zero for a degenerate or non-finite plan.
    pub fn force(&self) -> Vector3<f64> {
        let force =
            model::payload::tether_force_on_agent(&Vector3::zeros(), &self.offset, self.tension);
        if force.iter().all(|v| v.is_finite()) {
            force
        } else {
            Vector3::zeros()
        }
    }
}

/// What an autopilot sees at a control step.
///
/// On its own sensors (a scenario with `[sensors]`, not in oracle mode) a vehicle gets no
/// state here: it flies on what [`Autopilot::sense`] delivered, its peers' packets and the
/// mission (reference, launch pose, tether plan). The simulator's truth reaches it only in the
/// full-state scenarios of thesis 4.1 (no `[sensors]`) and in the named oracle mode
/// (`[payload] oracle = true`).
pub struct Observation<'a> {
    /// Index of the vehicle in the scenario (and in the autopilot slice).
    pub vehicle: usize,
    /// Time since the start of the run \[s\].
    pub t: f64,
    /// The state to fly on when the autopilot does not estimate it itself: the simulator's
    /// true state in full-state scenarios and in oracle mode, the sensor task's estimate on
    /// board; None when the vehicle flies on its own sensors.
    pub state: Option<&'a model::State>,
    /// Where the mission placed the vehicle, at rest and level, at t = 0 \[m\].
    pub initial_position: Vector3<f64>,
    /// The vehicle's heading at t = 0, from the mission \[rad\].
    pub initial_yaw: f64,
    /// The reference in force at `t`.
    pub reference: &'a Reference,
    /// An external force the mission declares and feeds forward (`[[disturbances]]` with
    /// `feedforward = true`) [N, world frame]; in oracle mode also the simulator's true
    /// tether force (its mean over [`crate::payload::ORACLE_TETHER_MEAN_TIME_CONSTANT`]). None
    /// otherwise.
    pub known_disturbance: Option<Vector3<f64>>,
    /// The mission's plan of this vehicle's tether at the payload pose in force, when the
    /// scenario carries a payload with the model feed-forward (`[payload] feedforward`).
    pub tether: Option<TetherPlan>,
    /// The newest delivered packet of each peer (by sender index; peers that have not delivered
    /// yet are absent), or the current packets for the centralized strategy; empty without a
    /// network (see [`crate::coordination`] and `sim::network`).
    pub peers: &'a [Packet],
    /// The scenario's strategy, formation, planner and schedule settings.
    pub coordination: &'a Coordination,
}

impl Observation<'_> {
    /// The state the mission placed the vehicle in: at rest and level at
    /// [`Observation::initial_position`], heading [`Observation::initial_yaw`].
    pub fn launch_state(&self) -> model::State {
        let mut x = model::State::zeros();
        x.fixed_rows_mut::<3>(0).copy_from(&self.initial_position);
        x[8] = self.initial_yaw;
        x
    }
}

/// A vehicle's flight software as the simulator drives it, at the controller rate.
pub trait Autopilot {
    /// Whatever the autopilot wants recorded each control step (setpoints, predictions …).
    type Telemetry: Clone;
    /// Returns the PWM command per motor \[%\] and its telemetry.
    fn step(&mut self, observation: &Observation<'_>) -> (model::Pwm, Self::Telemetry);
    /// Receives a simulated measurement at its sensor's rate (between control steps). The
    /// default ignores it (full-state feedback).
    fn sense(&mut self, _measurement: &crate::sensors::Measurement) {}
    /// The packet to send to the peers, asked after each [`Autopilot::step`]. The default sends
    /// nothing (then the runner sends the true state without a prediction when a network is
    /// configured).
    fn packet(&self) -> Option<Packet> {
        None
    }
    /// The formation reference x_i,ref (x-y) of the last step, when the autopilot flies one;
    /// recorded for the formation error e_f (4.1).
    fn formation_reference(&self) -> Option<[f64; 2]> {
        None
    }
    /// The command of the step at `t` missed its deadline (a `deadline_misses` fault): the
    /// motors keep the previous one. The default ignores it.
    fn missed_deadline(&mut self, _t: f64) {}
}

impl<A: Autopilot + ?Sized> Autopilot for Box<A> {
    type Telemetry = A::Telemetry;
    fn step(&mut self, observation: &Observation<'_>) -> (model::Pwm, Self::Telemetry) {
        (**self).step(observation)
    }
    fn sense(&mut self, measurement: &crate::sensors::Measurement) {
        (**self).sense(measurement)
    }
    fn packet(&self) -> Option<Packet> {
        (**self).packet()
    }
    fn formation_reference(&self) -> Option<[f64; 2]> {
        (**self).formation_reference()
    }
    fn missed_deadline(&mut self, t: f64) {
        (**self).missed_deadline(t)
    }
}
