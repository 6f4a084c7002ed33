//! The interface between the simulator and a vehicle's flight software.
//!
//! The simulator never depends on the `flight` crate: it drives anything that implements
//! [`Autopilot`], once per control step (see the timing model in the crate docs).

use crate::network::{Coordination, Packet};
use nalgebra::Vector3;

/// Target reference of one vehicle (piecewise constant, from the scenario).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reference {
    /// Target position \[m\], world frame, z up.
    pub position: Vector3<f64>,
    /// Target heading ψ \[rad\].
    pub yaw: f64,
}

/// What an autopilot sees at a control step. Full-state feedback for now (thesis 4.1).
pub struct Observation<'a> {
    /// Index of the vehicle in the scenario (and in the autopilot slice).
    pub vehicle: usize,
    /// Time since the start of the run \[s\].
    pub t: f64,
    /// The true state.
    pub state: &'a model::State,
    /// The reference in force at `t`.
    pub reference: &'a Reference,
    /// The true external force on the vehicle [N, world frame] when the scenario feeds it
    /// forward, else None.
    pub known_disturbance: Option<Vector3<f64>>,
    /// The newest delivered packet of each peer (by sender index; peers that have not delivered
    /// yet are absent), or the current packets for the centralized strategy; empty without a
    /// network (see [`crate::network`]).
    pub peers: &'a [Packet],
    /// The scenario's strategy, formation, planner and schedule settings.
    pub coordination: &'a Coordination,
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
