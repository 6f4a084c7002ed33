//! What a run records, one entry per control step: each vehicle's trace, the payload's, and
//! the events. [`crate::metrics`] scores them; [`crate::runner`] fills them and keeps them with
//! the metrics in its [`crate::RunResult`].

use crate::autopilot::Reference;
use crate::network::Packet;
use crate::payload::{PayloadBody, PayloadState, PayloadWorld, SLACK_TENSION};
use crate::plant::GroundContact;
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
