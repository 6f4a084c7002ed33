//! Solver settings (κ, K_max, line search).

use crate::Error;

/// How the initial point of a solve is chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WarmStart {
    /// Previous solution shifted by one stage (last stage repeated / propagated); the
    /// default for receding-horizon use. Cold start when there is no previous solution.
    Shift,
    /// Previous solution unshifted (e.g. κ continuation on the same problem).
    Reuse,
    /// Always cold start.
    Cold,
}

/// Settings of the fixed-κ infeasible-start barrier method.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Settings {
    /// Barrier weight κ of (2.4) (fixed, not decreased).
    pub kappa: f64,
    /// K_max: maximum number of Newton steps per solve.
    pub max_newton_steps: usize,
    /// Stop early when the residual norm `‖(r_d, r_p)‖₂` falls below this times
    /// `max(1, max|2Q|, max|2R|, max|2Q_f|)`.
    ///
    /// `tolerance = 0` is the fixed-K_max mode of fast MPC: every solve takes K_max
    /// Newton steps **unless the residual reaches its roundoff floor first** (see
    /// [`residual_floor`](Self::residual_floor)); then it stops early with
    /// [`Status::Converged`](crate::Status::Converged) instead of spending the line
    /// search's trial budget on a residual that cannot decrease any more.
    pub tolerance: f64,
    /// Roundoff floor of the residual, relative to the same scale as `tolerance`: a
    /// residual norm at or below `residual_floor · scale` counts as converged even when
    /// `tolerance` is smaller, and so does a Newton step whose full length gives no
    /// decrease while being negligible (`‖Δ‖∞ ≤ 1e-9 (1 + ‖(z, ν)‖∞)`). Default `1e-12`;
    /// `0` disables the first test (the second always applies).
    pub residual_floor: f64,
    /// Every warm-started solve takes exactly K_max Newton steps: the `tolerance` and
    /// roundoff-floor exits are disabled, and a step whose line search finds no decrease
    /// is still counted (negligible steps are taken, others undone), so the work per
    /// solve is fixed. Default `false`. Cold starts (the continuation of
    /// [`cold_start_decades`](Self::cold_start_decades)) are not affected.
    pub exact_steps: bool,
    /// Sufficient-decrease parameter α ∈ (0, ½) of the residual line search.
    pub alpha: f64,
    /// Backtracking factor β ∈ (0, 1).
    pub beta: f64,
    /// Maximum backtracking trials, for each of the feasibility and decrease tests.
    pub max_line_search: usize,
    /// Fraction of the box width by which a starting point is pulled inside the bounds.
    pub interior_margin: f64,
    /// Warm-start policy.
    pub warm_start: WarmStart,
    /// Cold starts (first solve, after a fallback, `WarmStart::Cold`) first follow the
    /// central path with κ·10^d, …, κ·10 for `d = cold_start_decades` (0 disables).
    pub cold_start_decades: usize,
    /// Newton steps per decade of that cold-start continuation.
    pub cold_start_steps: usize,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            kappa: 1e-3,
            max_newton_steps: 5,
            tolerance: 1e-9,
            residual_floor: 1e-12,
            exact_steps: false,
            alpha: 0.01,
            beta: 0.5,
            max_line_search: 12,
            interior_margin: 1e-2,
            warm_start: WarmStart::Shift,
            cold_start_decades: 6,
            cold_start_steps: 20,
        }
    }
}

impl Settings {
    /// Settings with the given κ and K_max, defaults otherwise.
    pub fn new(kappa: f64, max_newton_steps: usize) -> Self {
        Self {
            kappa,
            max_newton_steps,
            ..Self::default()
        }
    }

    /// Check ranges.
    pub fn validate(&self) -> Result<(), Error> {
        if !(self.kappa.is_finite() && self.kappa > 0.0) {
            return Err(Error::InvalidSettings("kappa must be finite and > 0"));
        }
        if !(self.tolerance >= 0.0) {
            return Err(Error::InvalidSettings("tolerance must be >= 0"));
        }
        if !(self.residual_floor >= 0.0) {
            return Err(Error::InvalidSettings("residual_floor must be >= 0"));
        }
        if !(self.alpha > 0.0 && self.alpha < 0.5) {
            return Err(Error::InvalidSettings("alpha must lie in (0, 0.5)"));
        }
        if !(self.beta > 0.0 && self.beta < 1.0) {
            return Err(Error::InvalidSettings("beta must lie in (0, 1)"));
        }
        if !(self.interior_margin > 0.0 && self.interior_margin < 0.5) {
            return Err(Error::InvalidSettings(
                "interior_margin must lie in (0, 0.5)",
            ));
        }
        Ok(())
    }
}
