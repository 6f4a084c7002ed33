//! Models of the quadcopter and of the payload it carries, after chapter 3.1–3.2.3 of the thesis
//! "Distributed Model Predictive Control for a Coordinated Multi-Agent System" (Chalmers, 2018).
//!
//! * [`params`]: the physical parameters, validated, loadable and layerable from TOML (`std` feature).
//! * [`dynamics`]: the 12-state nonlinear model (3.11)–(3.22) and its analytic Jacobians.
//! * [`mixer`]: thrust and torques ↔ motor PWM, (3.9), (3.10)/(3.57), with saturation.
//! * [`linear`]: the decoupled linear models (3.42), (3.45), (3.48), (3.63) and their Euler
//!   discretisation (3.50)–(3.52), (3.64).
//! * [`payload`]: statics of the hanging payload (3.24)–(3.36): attachment points, wrench matrix,
//!   tensions, inverse kinematics and the tension → disturbance map.
//!
//! Conventions: SI units, radians, world frame with z up and gravity along −z, PWM in percent.
//! Every departure from the thesis is listed in `docs/deviations.md`.
#![no_std]
#![cfg_attr(docsrs, feature(doc_cfg))]

#[cfg(feature = "std")]
extern crate std;

pub mod dynamics;
pub mod linear;
pub mod mixer;
pub mod params;
pub mod payload;
pub mod rotation;

pub use dynamics::{Input, State, StateIndex};
pub use mixer::{MixerOutput, Pwm};
pub use params::{ParamError, Params};
