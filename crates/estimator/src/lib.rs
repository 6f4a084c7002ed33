//! State estimation for the quadcopter, after sections 2.2, 3.4–3.6 and 4.2.1 of the thesis
//! "Distributed Model Predictive Control for a Coordinated Multi-Agent System" (Chalmers, 2018).
//!
//! * [`madgwick`]: Madgwick's IMU / MARG orientation filter (3.76)–(3.81), gyro-bias calibration
//!   at rest, quaternion → Z-Y-X Euler angles.
//! * [`kf`]: the linear Kalman filter (2.6)–(2.7) with the missing-measurement rule (2.10), Joseph
//!   update and χ² gate; constant-velocity and constant-acceleration models for UWB fixes (4.2.1).
//! * [`ekf`]: the 15-state state-and-disturbance EKF (3.69)–(3.71) and the decoupled 6 + 9 version
//!   (3.72)–(3.75), with analytic Jacobians (2.8)–(2.10).
//! * [`multilateration`]: Norrdine's algebraic trilateration (thesis ref. \[17\]) and weighted least
//!   squares for four or more anchors.
//! * [`identification`]: motor constant from hover (3.82), inertia by linear least squares
//!   (3.85)–(3.90).
//! * [`chi2`]: χ² quantiles for innovation gates and consistency tests.
//! * [`floor`]: the horizontal position error no estimator can beat with a given IMU and fixes
//!   (the optimal filter's steady state), a yardstick for the filters and for tests.
//!
//! Conventions: SI units, radians, world frame z up, Z-Y-X Euler angles (roll φ, pitch θ, yaw ψ)
//! as [`model::rotation::zyx`]. Every step function is allocation-free, validates its inputs
//! (non-finite values give a typed error or a counted rejection and leave the state unchanged) and
//! never writes NaN into its state. Departures from the thesis are listed in `docs/deviations.md`.
#![no_std]

#[cfg(test)]
extern crate std;

pub mod chi2;
pub mod ekf;
pub mod floor;
pub mod identification;
pub mod kf;
pub mod madgwick;
pub mod multilateration;

pub use ekf::{DecoupledEkf, Ekf15, EkfError, EkfOutput, EkfSettings, EkfStats, Measurement};
pub use floor::{
    FloorError, FloorSensors, PositionFloor, fix_noise_std, horizontal_position_floor,
};
pub use identification::{IdentificationError, InertiaLls};
pub use kf::{CaKf, CvKf, Kf, KfError, KfStats, UpdateOutcome};
pub use madgwick::{GyroBiasCalibrator, Madgwick, MadgwickError, MadgwickSettings, Quaternion};
pub use multilateration::{Fix, MultilaterationError, multilaterate, trilaterate3};

#[cfg(test)]
pub(crate) mod testutil {
    //! Shared helpers for the tests: Gaussian samples and an RK4 step of the 12-state model.
    use model::{Input, Params, State};
    use nalgebra::Vector3;
    use rand::{Rng, rngs::SmallRng};

    /// Standard normal sample (Box–Muller).
    pub fn normal(rng: &mut SmallRng) -> f64 {
        let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
        let u2: f64 = rng.random_range(0.0..1.0);
        libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(2.0 * core::f64::consts::PI * u2)
    }

    /// Classical RK4 step of `model::dynamics::derivative` with the input and force held.
    pub fn rk4(p: &Params, x: &State, u: &Input, d: &Vector3<f64>, dt: f64) -> State {
        use model::dynamics::derivative;
        let k1 = derivative(p, x, u, d);
        let k2 = derivative(p, &(x + k1 * (0.5 * dt)), u, d);
        let k3 = derivative(p, &(x + k2 * (0.5 * dt)), u, d);
        let k4 = derivative(p, &(x + k3 * dt), u, d);
        x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0)
    }
}
