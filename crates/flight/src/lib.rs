//! The vehicle software of the flight stack.
//!
//! * [`agent`]: the autopilot of one vehicle (the fast-MPC cascade of thesis 3.2; the estimator
//!   and planner plug in here), without I/O, so the same code flies in the `flight` binary, in
//!   the simulator and from Python.
//! * [`config`]: controller profiles (`config/controller_*.toml`).
//! * [`failsafe`]: the flight-mode state machine and its reactions to faults.
//! * `keyboard`: `flight ground`, the operator keyboard as a MAVLink ground station.
//! * [`log`]: MCAP logs for Foxglove.
//! * [`log_reader`]: those logs read back (messages, metadata, columns per topic, summaries),
//!   also when cut short by a crash: `flight log`, `flight replay`, `pyquad.log`.
//! * [`parameters`]: the parameters of the MAVLink PARAM protocol over the TOML files.
//! * [`observer`]: output feedback: gyro-bias calibration, Madgwick, UWB multilateration and the
//!   decoupled EKF between the sensors and the cascade (issue 5).
//! * [`simulate`]: simulated runs of `scenarios/*.toml`, autopilots in the simulator's loop.
//! * [`tasks`]: the sensor, control and comm task processes and `flight sil`, which flies them
//!   in real time against the simulator.
//!
//! The binary `flight` is the command line: `flight sim [scenario]`, `flight scenarios`,
//! `flight sil`, `flight replay`, `flight log info|export`, …

pub mod agent;
pub mod config;
pub mod failsafe;
pub mod fault_trials;
#[cfg(feature = "runtime")]
pub mod ipc;
#[cfg(feature = "runtime")]
pub mod keyboard;
pub mod log;
pub mod log_reader;
pub mod observer;
pub mod parameters;
pub mod rt;
pub mod sim_vehicle;
pub mod simulate;
pub mod soak;
#[cfg(feature = "runtime")]
pub mod tasks;
#[cfg(feature = "runtime")]
pub mod topics;

pub use agent::{Agent, AgentTelemetry};
pub use observer::{Observer, ObserverSettings, ObserverStats};
pub use sim_vehicle::SimVehicle;
pub use simulate::{FLAGSHIP_SCENARIO, SimOptions, SimOutcome, SimulateError, run_scenario};
