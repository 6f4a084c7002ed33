//! The vehicle software of the flight stack.
//!
//! * [`agent`]: the autopilot of one vehicle (the fast-MPC cascade of thesis 3.2; the estimator
//!   and planner plug in here), without I/O, so the same code flies in the `flight` binary, in
//!   the simulator and from Python.
//! * [`config`]: controller profiles (`config/controller_*.toml`).
//! * [`log`]: MCAP logs for Foxglove.
//! * [`observer`]: output feedback: gyro-bias calibration, Madgwick, UWB multilateration and the
//!   decoupled EKF between the sensors and the cascade (issue 5).
//! * [`simulate`]: software-in-the-loop runs of `scenarios/*.toml`.
//!
//! The binary `flight` is the command line: `flight sim [scenario]`, `flight scenarios`.

pub mod agent;
pub mod config;
#[cfg(feature = "runtime")]
pub mod ipc;
pub mod log;
pub mod observer;
pub mod rt;
pub mod simulate;
#[cfg(feature = "runtime")]
pub mod topics;

pub use agent::{Agent, AgentTelemetry};
pub use observer::{Observer, ObserverSettings, ObserverStats};
pub use simulate::{FLAGSHIP_SCENARIO, SimOptions, SimOutcome, SimulateError, run_scenario};
