//! Reference ramp, thesis 3.3.3, (3.68).
//!
//! ```text
//! x_ref = x̂ + α (x_tref − x̂) / ‖x_tref − x̂‖   if ‖x_tref − x̂‖ ≥ α
//! x_ref = x_tref                                  otherwise
//! ```
//!
//! The ramp hands a far target to the controller in steps of at most α ahead of the current estimate x̂.
//! It is generic over the dimension `D` (2-D for the XY planner of the thesis, 3-D when altitude is
//! ramped too). It never divides by zero: the division only happens when ‖x_tref − x̂‖ ≥ α > 0.

use nalgebra::SVector;
use serde::{Deserialize, Serialize};

/// Parameters of the reference ramp (3.68).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RampParams {
    /// Step α [m] by which the reference leads the estimate. Default 0.2 m (thesis 4.1.4: the constant
    /// 0.2 m target offset "equal to the step size of the ramp"). Non-finite or ≤ 0 falls back to the default.
    pub alpha: f64,
}

impl RampParams {
    /// Default ramp step α = 0.2 m.
    pub const DEFAULT_ALPHA: f64 = 0.2;
}

impl Default for RampParams {
    fn default() -> Self {
        Self {
            alpha: Self::DEFAULT_ALPHA,
        }
    }
}

/// What the ramp did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RampStatus {
    /// The target was at least α away: the reference is α ahead of the estimate, towards the target.
    Ramped,
    /// The target was within α: the reference is the target itself (includes zero distance).
    Reached,
    /// α was invalid (non-finite or ≤ 0) and the default was used instead.
    InvalidAlpha,
    /// The target was non-finite: the reference is the estimate (hold position).
    InvalidTarget,
    /// The estimate was non-finite: the reference is the target if finite, else zero.
    InvalidEstimate,
}

/// Output of [`ramp`]: the reference and why it is what it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RampOutput<const D: usize> {
    /// The ramped reference x_tref,ramp. Always finite.
    pub reference: SVector<f64, D>,
    /// What happened.
    pub status: RampStatus,
}

fn finite<const D: usize>(v: &SVector<f64, D>) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// Reference ramp (3.68) for estimate `x_hat` and final target `target`.
pub fn ramp<const D: usize>(
    x_hat: &SVector<f64, D>,
    target: &SVector<f64, D>,
    params: &RampParams,
) -> RampOutput<D> {
    let (alpha, alpha_ok) = if params.alpha.is_finite() && params.alpha > 0.0 {
        (params.alpha, true)
    } else {
        (RampParams::DEFAULT_ALPHA, false)
    };
    if !finite(x_hat) {
        let reference = if finite(target) {
            *target
        } else {
            SVector::zeros()
        };
        return RampOutput {
            reference,
            status: RampStatus::InvalidEstimate,
        };
    }
    if !finite(target) {
        return RampOutput {
            reference: *x_hat,
            status: RampStatus::InvalidTarget,
        };
    }
    // Overflow-safe distance and direction: halves of finite values cannot overflow when subtracted,
    // and the scaled vector u has components in [-1, 1].
    let e_half = target * 0.5 - x_hat * 0.5;
    let m = e_half.amax();
    let (reference, status) = if !(m > 0.0) {
        (*target, RampStatus::Reached)
    } else {
        let u = e_half / m;
        let nu = u.norm();
        let dist = 2.0 * m * nu; // may be +inf for absurd inputs; only compared
        if dist >= alpha {
            let r = x_hat + u * (alpha / nu);
            if finite(&r) {
                (r, RampStatus::Ramped)
            } else {
                (*target, RampStatus::Reached)
            }
        } else {
            (*target, RampStatus::Reached)
        }
    };
    let status = if alpha_ok {
        status
    } else {
        RampStatus::InvalidAlpha
    };
    RampOutput { reference, status }
}

/// 2-D convenience wrapper of [`ramp`] (the XY planner of the thesis).
pub fn ramp_xy(
    x_hat: &nalgebra::Vector2<f64>,
    target: &nalgebra::Vector2<f64>,
    params: &RampParams,
) -> RampOutput<2> {
    ramp(x_hat, target, params)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::{Vector2, Vector3};

    #[test]
    fn far_target_steps_alpha() {
        let p = RampParams::default();
        let out = ramp(&Vector2::new(0.0, 0.0), &Vector2::new(3.0, 4.0), &p);
        assert_eq!(out.status, RampStatus::Ramped);
        assert_relative_eq!(out.reference, Vector2::new(0.12, 0.16), epsilon = 1e-12);
    }

    #[test]
    fn near_and_zero_distance_return_target() {
        let p = RampParams::default();
        let x = Vector3::new(1.0, 2.0, 3.0);
        let out = ramp(&x, &x, &p);
        assert_eq!(out.status, RampStatus::Reached);
        assert_eq!(out.reference, x);
        let t = Vector3::new(1.1, 2.0, 3.0);
        let out = ramp(&x, &t, &p);
        assert_eq!(out.status, RampStatus::Reached);
        assert_eq!(out.reference, t);
    }

    #[test]
    fn three_d_and_exact_alpha() {
        let p = RampParams { alpha: 0.5 };
        let out = ramp(&Vector3::zeros(), &Vector3::new(0.0, 0.0, 0.5), &p);
        assert_eq!(out.status, RampStatus::Ramped);
        assert_relative_eq!(out.reference, Vector3::new(0.0, 0.0, 0.5), epsilon = 1e-12);
    }

    #[test]
    fn invalid_inputs_are_defined() {
        let p = RampParams { alpha: f64::NAN };
        let out = ramp(&Vector2::zeros(), &Vector2::new(1.0, 0.0), &p);
        assert_eq!(out.status, RampStatus::InvalidAlpha);
        assert_relative_eq!(out.reference, Vector2::new(0.2, 0.0), epsilon = 1e-12);
        let p = RampParams::default();
        let out = ramp(&Vector2::new(1.0, 1.0), &Vector2::new(f64::NAN, 0.0), &p);
        assert_eq!(out.status, RampStatus::InvalidTarget);
        assert_eq!(out.reference, Vector2::new(1.0, 1.0));
        let out = ramp(
            &Vector2::new(f64::INFINITY, 1.0),
            &Vector2::new(2.0, 0.0),
            &p,
        );
        assert_eq!(out.status, RampStatus::InvalidEstimate);
        assert_eq!(out.reference, Vector2::new(2.0, 0.0));
        let out = ramp(&Vector2::new(-1e308, 0.0), &Vector2::new(1e308, 1e308), &p);
        assert!(out.reference.iter().all(|v| v.is_finite()));
    }
}
