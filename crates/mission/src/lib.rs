//! The mission and the vocabulary a vehicle and its world share: the autopilot's interface
//! ([`Autopilot`], [`Observation`], [`Reference`], [`TetherPlan`]), the samples its sensors
//! deliver ([`ImuSample`], [`RangeSample`], [`Measurement`]), the [`Packet`] it sends its peers,
//! the coordination settings ([`Coordination`]: strategy, formation, planner, schedule) and the
//! mission file itself ([`Scenario`], its [`Fault`]s, its payload).
//!
//! The simulator (`sim`) drives anything that implements [`Autopilot`] from these types; the
//! vehicle's software (`flight`) implements it and reads the same mission on board. Neither
//! the simulator's physics nor rapier3d are here.
//!
//! * [`autopilot`]: the [`Autopilot`] trait, [`Observation`], [`Reference`], [`TetherPlan`].
//! * [`sensors`]: `[sensors]` and the samples.
//! * [`coordination`]: the packet and `[network]`, `[formation]`, `[planner]`, `[schedule]`.
//! * [`payload`]: the payload's description and statics (`[payload]`).
//! * [`faults`]: `[[faults]]`, for the simulator's and the SIL's trials only.
//! * [`gusts`]: the turbulence of a scenario.
//! * [`scenario`]: the TOML schema below, validation naming the offending field, overrides.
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
pub mod coordination;
pub mod faults;
pub mod gusts;
pub mod payload;
pub mod scenario;
pub mod sensors;

pub use autopilot::{Autopilot, Observation, Reference, TetherPlan};
pub use coordination::{
    Advance, Coordination, NetworkConfig, PREDICTION_CAPACITY, Packet, PlannerConfig,
    ScheduleConfig, Strategy,
};
pub use faults::{Fault, FaultKind};
pub use gusts::Gusts;
pub use payload::PayloadBody;
pub use scenario::{
    Disturbance, PayloadSpec, Scenario, TimedPayloadPose, TimedReference, VehicleSpec,
    list_scenarios, scenarios_dir,
};
pub use sensors::{ImuSample, Measurement, RangeSample, SensorConfig};

/// Everything that can go wrong reading a mission file.
#[derive(Debug, thiserror::Error)]
pub enum MissionError {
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
}

impl MissionError {
    /// The offending field path of an [`MissionError::Invalid`] error.
    pub fn field(&self) -> Option<&str> {
        match self {
            MissionError::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }
}
