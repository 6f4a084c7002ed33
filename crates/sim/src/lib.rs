//! The world for software-in-the-loop: N quadcopter plants integrated at the plant rate, driven
//! by any [`Autopilot`] at the controller rate, from scenarios written in TOML, with metrics.
//!
//! The crate never depends on the `flight` crate; the vehicle's software is plugged in through
//! the [`Autopilot`] trait.
//!
//! * [`autopilot`]: the [`Autopilot`] trait, [`Observation`] and [`Reference`].
//! * [`plant`]: one vehicle's plant: the nonlinear model (3.11)–(3.22) integrated by RK4, actuator
//!   saturation, optional first-order motor lag, external force, flat ground at z = 0.
//! * [`scenario`]: the TOML schema below, validation naming the offending field, overrides.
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
//! # Scenario schema
//!
//! Files live in the workspace folder `scenarios/` (see [`scenarios_dir`]); unknown keys are
//! refused and every error names the offending field path, e.g. `vehicles[0].references[1].position`.
//!
//! ```toml
//! name = "x_step"                 # required
//! description = "1 m step in x"   # optional, default ""
//! duration = 6.0                  # s, required, > 0
//! seed = 0                        # optional, default 0
//! controller_profile = "sim"      # optional, default "sim"; read by the flight crate
//!                                 # (Table 4.1 = "sim", Table 4.4 = "flight")
//! [plant]                         # optional
//! rate_hz = 400.0                 # default 400, an integer multiple of controller.rate_hz
//! motor_time_constant = 0.0       # s, default 0 (no motor lag), ≥ 0
//! [controller]                    # optional
//! rate_hz = 40.0                  # default 40
//!
//! [[vehicles]]                    # at least one
//! initial_position = [0.0, 0.0, 2.0]   # m, z ≥ 0
//! initial_yaw = 0.0                    # rad, default 0
//! [vehicles.params]                    # optional: any model::Params fields (validated)
//! mass = 0.45
//! [[vehicles.references]]              # at least one; first at t = 0, times increasing
//! t = 0.0
//! position = [0.0, 0.0, 2.0]           # m, z ≥ 0
//! yaw = 0.0                            # rad, default 0
//!
//! [[disturbances]]                # optional: constant external force windows
//! vehicle = 0                     # index into vehicles
//! force = [0.5, 0.0, 0.0]         # N, world frame
//! start = 0.0                     # s, default 0
//! end = 1.0e9                     # s, optional (default: never ends), > start
//! feedforward = true              # default false: pass the true force to the autopilot
//!
//! [gusts]                         # optional: turbulence on every vehicle (crate::gusts)
//! std = [0.05, 0.05, 0.0]         # N, stationary standard deviation per world axis
//! time_constant = 0.5             # s, correlation time (Gauss–Markov), never fed forward
//! ```
//!
//! Coordination of several vehicles ([`network`]; all tables optional):
//!
//! ```toml
//! [network]
//! strategy = "distributed"        # none (default) | decentralized | distributed | centralized
//! delay_steps = 5                 # t_z [control steps], ≥ 1 (decentralized, distributed)
//! jitter_steps = 0                # ± uniform jitter per packet [steps]
//! loss_probability = 0.0          # per packet and link, [0, 1)
//! prediction_index = "delay"      # p = t_z | "delay_minus_one": p = t_z − 1
//! [formation]                     # desired pair distances, read by the autopilot
//! side = 3.4641                   # regular N-gon, vehicles in order around it; or
//! # distances = [[0, d01, d02], [d01, 0, d12], [d02, d12, 0]]   # N × N, symmetric, 0 = free
//! [planner]
//! ramp = true                     # target ramp (3.68), default false
//! ramp_step = 0.2                 # α [m]
//! [schedule]
//! advance = "on_arrival"          # default "time"; "on_arrival": reference set m + 1 (entry m + 1
//!                                 # of every vehicle) once all are within `vicinity` of set m
//!                                 # and its `t` has passed
//! vicinity = 0.02                 # m, also the TOA vicinity of the metrics
//! ```
//!
//! When several feed-forward windows of a vehicle overlap, the known disturbance is their sum;
//! a vehicle with at least one feed-forward window sees `Some(force)` (zero outside the windows).

pub mod autopilot;
pub mod faults;
pub mod gusts;
pub mod metrics;
pub mod network;
pub mod payload;
pub mod plant;
pub mod runner;
pub mod scenario;
pub mod sensors;
pub mod world;

pub use autopilot::{Autopilot, Observation, Reference, TetherPlan};
pub use faults::{Fault, FaultKind};
pub use gusts::{GustField, Gusts};
pub use metrics::{
    AxisMetrics, Metrics, PayloadMetrics, TransportBounds, TransportCheck, VehicleMetrics,
};
pub use network::{
    Advance, Coordination, Network, NetworkConfig, PREDICTION_CAPACITY, Packet, PlannerConfig,
    PredictionIndex, ScheduleConfig, Strategy,
};
pub use payload::{PayloadBody, PayloadState, PayloadWorld};
pub use plant::{CommandReport, GroundContact, Plant};
pub use runner::{Event, PayloadTrace, RunResult, StepView, VehicleTrace, run, run_observed};
pub use scenario::{
    Disturbance, PayloadSpec, Scenario, TimedPayloadPose, TimedReference, VehicleSpec,
    list_scenarios, scenarios_dir,
};
pub use sensors::{ImuSample, Measurement, RangeSample, SensorConfig};
pub use world::{World, WorldOutput};

/// Everything that can go wrong loading a scenario or running it.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A scenario file could not be read.
    #[error("cannot read scenario file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The scenario text is not valid TOML or does not fit the schema (wrong type, missing key).
    #[error("scenario {origin}: {message}")]
    Parse {
        /// File name, or `<text>`.
        origin: String,
        /// The parser's message.
        message: String,
    },
    /// A field of the scenario is unknown, out of range or inconsistent.
    #[error("scenario {origin}: field `{field}`: {message}")]
    Invalid {
        /// File name, or `<text>`.
        origin: String,
        /// Path of the offending field, e.g. `vehicles[0].references[1].position`.
        field: String,
        /// What is wrong with it.
        message: String,
    },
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
    /// The offending field path of an [`SimError::Invalid`] error.
    pub fn field(&self) -> Option<&str> {
        match self {
            SimError::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }
}
