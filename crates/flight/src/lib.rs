//! The vehicle software of the flight stack.
//!
//! * [`agent`], [`observer`], [`failsafe`], [`config`], [`parameters`]: the [`vehicle`] crate's,
//!   re-exported (the autopilot without I/O, the same code on board, in the simulator and from
//!   Python).
//! * `ground_station`: `flight ground`, the operator keyboard as a MAVLink ground station.
//! * `ipc`, `topics`, [`rt`], [`log_reader`] and the tasks of `tasks`: the [`onboard`]
//!   runtime's, re-exported.
//! * [`log`]: MCAP logs for Foxglove: the simulator's run logs on [`onboard::log`]'s writer and
//!   messages.
//! * [`simulate`]: simulated runs of `scenarios/*.toml`, autopilots in the simulator's loop.
//! * `tasks`: `flight sil`, which flies the on-board tasks in real time against the simulator,
//!   and `flight replay`.
//!
//! The binary `flight` is the command line: `flight sim [scenario]`, `flight scenarios`,
//! `flight sil`, `flight replay`, `flight log info|export`, …

pub use vehicle::{agent, config, failsafe, observer, parameters};

#[cfg(feature = "runtime")]
pub use onboard::{ipc, topics};
pub use onboard::{log_reader, rt};

pub mod fault_trials;
#[cfg(feature = "runtime")]
pub mod ground_station;
pub mod log;
pub mod sim_vehicle;
pub mod simulate;
pub mod soak;
#[cfg(feature = "runtime")]
pub mod tasks;

pub use sim_vehicle::SimVehicle;
pub use simulate::{FLAGSHIP_SCENARIO, SimOptions, SimOutcome, SimulateError, run_scenario};
pub use vehicle::{Agent, AgentTelemetry, Observer, ObserverSettings, ObserverStats};
