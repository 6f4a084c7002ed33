//! One quadcopter's flight software, without I/O: what the on-board tasks run, what the
//! simulator's in-process vehicles run and what `pyquad` runs, unchanged.
//!
//! * [`agent`]: the autopilot of one vehicle (the fast-MPC cascade of thesis 3.2, the observer
//!   and the planner), an [`mission::Autopilot`].
//! * [`observer`]: output feedback: gyro-bias calibration, Madgwick, UWB multilateration and the
//!   decoupled EKF between the sensors and the cascade.
//! * [`failsafe`]: the flight-mode state machine and its reactions to faults.
//! * [`config`]: controller profiles (`config/controller_*.toml`).
//! * [`parameters`]: the parameters of the MAVLink PARAM protocol over the TOML files.

pub mod agent;
pub mod config;
pub mod failsafe;
pub mod observer;
pub mod parameters;

pub use agent::{Agent, AgentTelemetry};
pub use observer::{Observer, ObserverSettings, ObserverStats};
