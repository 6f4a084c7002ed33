//! The world for software-in-the-loop: N quadcopter plants integrated at the plant rate, driven
//! by any [`Autopilot`] at the controller rate, from scenarios written in TOML, with metrics.
//!
//! The crate never depends on the `flight` crate; the vehicle's software is plugged in through
//! the [`Autopilot`] trait.
//!
//! * [`autopilot`], [`scenario`], [`faults`] and the settings of [`network`], [`sensors`],
//!   [`gusts`] and [`payload`] are the [`mission`] crate's, re-exported: what a vehicle and its
//!   world share (the autopilot's interface, the mission file), apart from the simulator.
//! * [`plant`]: one vehicle's plant: the nonlinear model (3.11)–(3.22) integrated by RK4, actuator
//!   saturation, optional first-order motor lag, external force, flat ground at z = 0.
//! * [`runner`]: the deterministic multi-rate [`run`].
//! * [`metrics`]: step metrics per axis and per vehicle, inter-vehicle distance, as data.
//! * [`payload`]: the hanging payload as a rapier3d rigid body on rope joints, coupled both
//!   ways with the vehicles.
//!
//! # Conventions
//!
//! SI units, radians, world frame with z up and gravity along −z, PWM in percent.
//! State `[x y z vx vy vz roll pitch yaw wx wy wz]` ([`model::State`]).
//!
//! # Timing model
//!
//! Let `h = 1 / plant.rate_hz` and `Δ = 1 / controller.rate_hz`, with `Δ = n h` for an integer
//! `n ≥ 1` (validated). Control step `k = 0, 1, …, K` happens at `t_k = k Δ`, where
//! `K = ⌈duration / Δ⌉`. At each control step, for each vehicle in index order, the runner
//! samples the state, evaluates the reference (the last schedule entry with `t ≤ t_k`) and the
//! disturbance, calls [`Autopilot::step`], clamps the returned PWM to `[pwm_min, pwm_max]` (a
//! non-finite motor command becomes `pwm_min`) and records everything in the [`RunResult`]
//! (one sample per control step, `K + 1` samples). The clamped command is then held (zero-order
//! hold) during the `n` RK4 plant steps to `t_{k+1}`; the motors follow it through the
//! first-order lag `τ` (`plant.motor_time_constant`, exact exponential solution, also inside the
//! RK4 stages; `τ = 0`: none). Disturbance forces are evaluated at the start of each plant step.
//! The command of the last sample is recorded but never applied. The ground is a plane at z = 0:
//! a vehicle that ends a plant step below it is put back on it with its downward velocity
//! removed, and an [`Event::GroundContact`] is recorded when it was airborne before. A non-finite
//! state stops the run with [`SimError::NonFiniteState`].
//!
//! Everything is deterministic: the same scenario (including `seed`) gives bit-identical results.
//! `seed` is reserved for stochastic models (sensor noise, network) and carried to the result.
//!
//! # Scenarios
//!
//! The schema of the TOML mission files is in the [`mission`] crate's documentation.

pub use mission::{autopilot, faults, scenario};

pub mod gusts;
pub mod metrics;
pub mod network;
pub mod payload;
pub mod plant;
pub mod runner;
pub mod sensors;
pub mod trace;
pub mod world;

pub use gusts::{GustField, Gusts};
pub use metrics::{
    AxisMetrics, Metrics, PayloadMetrics, TransportBounds, TransportCheck, VehicleMetrics,
};
pub use mission::{
    Autopilot, Disturbance, Fault, FaultKind, MissionError, Observation, PayloadSpec, Reference,
    Scenario, TetherPlan, TimedPayloadPose, TimedReference, VehicleSpec, list_scenarios,
    scenarios_dir,
};
pub use network::{
    Advance, Coordination, Network, NetworkConfig, PREDICTION_CAPACITY, Packet, PlannerConfig,
    ScheduleConfig, Strategy,
};
pub use payload::{PayloadBody, PayloadState, PayloadWorld};
pub use plant::{CommandReport, GroundContact, Plant};
pub use runner::{Event, PayloadTrace, RunResult, StepView, VehicleTrace, run, run_observed};
pub use sensors::{ImuSample, Measurement, RangeSample, SensorConfig};
pub use world::{World, WorldOutput};

/// Everything that can go wrong loading a scenario or running it.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The scenario could not be read, parsed or validated.
    #[error(transparent)]
    Mission(#[from] MissionError),
    /// The number of autopilots does not match the number of vehicles.
    #[error("the scenario has {vehicles} vehicle(s) but {autopilots} autopilot(s) were given")]
    AutopilotCount {
        /// Vehicles in the scenario.
        vehicles: usize,
        /// Autopilots passed to the runner.
        autopilots: usize,
    },
    /// The plant state of a vehicle became NaN or infinite.
    #[error(
        "vehicle {vehicle}: state is not finite at t = {t:.6} s (last finite state {last_finite:?})"
    )]
    NonFiniteState {
        /// Index of the vehicle.
        vehicle: usize,
        /// Simulation time at the end of the failing plant step \[s\].
        t: f64,
        /// The state at the start of that plant step.
        last_finite: [f64; 12],
    },
}

impl SimError {
    /// The offending field path of a scenario that failed validation
    /// ([`MissionError::Invalid`]).
    pub fn field(&self) -> Option<&str> {
        match self {
            SimError::Mission(e) => e.field(),
            _ => None,
        }
    }
}
