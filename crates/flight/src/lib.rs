//! The vehicle software of the flight stack.
//!
//! * [`agent`], [`observer`], [`failsafe`], [`config`], [`parameters`]: the [`vehicle`] crate's,
//!   re-exported (the autopilot without I/O, the same code on board, in the simulator and from
//!   Python).
//! * `keyboard`: `flight ground`, the operator keyboard as a MAVLink ground station.
//! * [`log`]: MCAP logs for Foxglove.
//! * [`log_reader`]: those logs read back (messages, metadata, columns per topic, summaries),
//!   also when cut short by a crash: `flight log`, `flight replay`, `pyquad.log`.
//! * [`simulate`]: simulated runs of `scenarios/*.toml`, autopilots in the simulator's loop.
//! * [`tasks`]: the sensor, control and comm task processes and `flight sil`, which flies them
//!   in real time against the simulator.
//!
//! The binary `flight` is the command line: `flight sim [scenario]`, `flight scenarios`,
//! `flight sil`, `flight replay`, `flight log info|export`, …

pub use vehicle::{agent, config, failsafe, observer, parameters};

pub mod fault_trials;
#[cfg(feature = "runtime")]
pub mod ipc;
#[cfg(feature = "runtime")]
pub mod keyboard;
pub mod log;
pub mod log_reader;
pub mod rt;
pub mod sim_vehicle;
pub mod simulate;
pub mod soak;
#[cfg(feature = "runtime")]
pub mod tasks;
#[cfg(feature = "runtime")]
pub mod topics;

pub use sim_vehicle::SimVehicle;
pub use simulate::{FLAGSHIP_SCENARIO, SimOptions, SimOutcome, SimulateError, run_scenario};
pub use vehicle::{Agent, AgentTelemetry, Observer, ObserverSettings, ObserverStats};
