//! The autopilot of one vehicle, without I/O: what runs in the `flight` binary's control task, in
//! the simulator and from Python alike.
//!
//! For now full-state feedback, as the thesis' simulations (4.1): the estimator plugs in between
//! the measurements and [`Cascade::step`] later.

use fmpc::DynHorizon;
use fmpc::cascade::{Cascade, CascadeConfig, CascadeError, CascadeOutput, Target};
use model::{Params, Pwm};
use nalgebra::Vector3;
use sim::{Autopilot, Observation, Reference};

/// The cascade with horizons read from the controller profile.
pub type FlightCascade = Cascade<DynHorizon, DynHorizon, DynHorizon>;

/// One vehicle's autopilot.
#[derive(Clone, Debug)]
pub struct Agent {
    cascade: FlightCascade,
}

/// What the agent records each control step.
#[derive(Clone, Debug, PartialEq)]
pub struct AgentTelemetry {
    /// The cascade's output (command, references, bounds, solver statuses).
    pub output: CascadeOutput,
    /// The target it flew to.
    pub target: Reference,
    /// Predicted x-y positions of the position MPC, `x_1 … x_T`.
    pub prediction: Vec<[f64; 2]>,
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
        })
    }

    /// The cascade.
    pub fn cascade(&self) -> &FlightCascade {
        &self.cascade
    }
}

impl Autopilot for Agent {
    type Telemetry = AgentTelemetry;

    fn step(&mut self, observation: &Observation<'_>) -> (Pwm, AgentTelemetry) {
        let reference = *observation.reference;
        let target = Target::hold(reference.position, reference.yaw);
        let disturbance = observation.known_disturbance.unwrap_or_else(Vector3::zeros);
        let output = *self.cascade.step(observation.state, &target, &disturbance);
        let (xs, ys) = (
            self.cascade.position_prediction(0),
            self.cascade.position_prediction(1),
        );
        let prediction = xs.iter().zip(ys).map(|(x, y)| [x[0], y[0]]).collect();
        (
            output.pwm,
            AgentTelemetry {
                output,
                target: reference,
                prediction,
            },
        )
    }
}
