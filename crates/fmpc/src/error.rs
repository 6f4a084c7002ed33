//! Typed errors. Nothing in this crate panics on bad data; it returns one of these.

use core::fmt;

/// Which piece of input data an [`Error`] refers to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Field {
    /// Dynamics matrix `A`.
    A,
    /// Input matrix `B`.
    B,
    /// Stage state weight `Q`.
    Q,
    /// Stage input weight `R`.
    R,
    /// Terminal weight `Q_f`.
    Qf,
    /// Initial state `x_0`.
    InitialState,
    /// State reference trajectory.
    StateReference,
    /// Input reference trajectory.
    InputReference,
    /// Input bounds.
    InputBounds,
    /// State bounds.
    StateBounds,
    /// Horizon length / per-stage storage length.
    Horizon,
    /// Embedding `E` of a [`crate::Reduced`] problem.
    Embedding,
}

impl fmt::Display for Field {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = match self {
            Field::A => "A",
            Field::B => "B",
            Field::Q => "Q",
            Field::R => "R",
            Field::Qf => "Q_f",
            Field::InitialState => "initial state",
            Field::StateReference => "state reference",
            Field::InputReference => "input reference",
            Field::InputBounds => "input bounds",
            Field::StateBounds => "state bounds",
            Field::Horizon => "horizon",
            Field::Embedding => "embedding",
        };
        f.write_str(s)
    }
}

/// Errors of problem construction and of [`crate::Fmpc::solve`].
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum Error {
    /// Sizes of the given data do not agree (only possible with `Dyn` sizes).
    #[error("dimension mismatch in {0}")]
    DimensionMismatch(Field),
    /// The horizon must contain at least one stage.
    #[error("horizon must have at least one stage")]
    EmptyHorizon,
    /// NaN or infinity in data that must be finite.
    #[error("non-finite value in {0}")]
    NonFinite(Field),
    /// A weight matrix is not symmetric.
    #[error("{0} is not symmetric")]
    NotSymmetric(Field),
    /// A weight matrix is not positive definite (`Q`, `R`, `Q_f` must all be).
    #[error("{0} is not positive definite")]
    NotPositiveDefinite(Field),
    /// A lower bound exceeds its upper bound, or a bound is NaN.
    #[error("invalid {field} at stage {stage}, component {index} (min > max or NaN)")]
    InvalidBounds {
        /// Input or state bounds.
        field: Field,
        /// Stage index `t`.
        stage: usize,
        /// Component index.
        index: usize,
    },
    /// Invalid solver settings (κ ≤ 0, line-search parameters out of range, ...).
    #[error("invalid settings: {0}")]
    InvalidSettings(&'static str),
    /// The problem is not block diagonal with respect to the requested axis split.
    #[error("problem is not separable along the requested axes ({0} couples axes)")]
    NotSeparable(Field),
    /// The problem cannot be solved on the requested embedding ([`crate::Reduced`]): `{0}`
    /// is not compatible with it.
    #[error("problem is not reducible to the requested embedding ({0} does not fit it)")]
    NotReducible(Field),
    /// Terminal-cost computation failed.
    #[error("terminal cost: {0}")]
    Dare(#[from] DareError),
}

/// Errors of the Riccati solvers in [`crate::dare`].
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum DareError {
    /// Input sizes do not agree.
    #[error("dimension mismatch")]
    DimensionMismatch,
    /// Non-finite input or iterate.
    #[error("non-finite value in DARE data or iterate")]
    NonFinite,
    /// `R` (or `R + BᵀXB`) not positive definite, or `I + G H` singular.
    #[error("singular matrix in DARE iteration")]
    Singular,
    /// The iteration did not converge (e.g. an uncontrollable mode on or outside the unit circle).
    #[error("DARE did not converge in {iterations} iterations")]
    NotConverged {
        /// Iterations performed.
        iterations: usize,
    },
    /// The closed loop `A − BK` is not Schur stable (e.g. `(A, B)` not stabilisable).
    #[error("closed loop not stable (spectral radius bound {spectral_radius})")]
    Unstable {
        /// Upper bound on the spectral radius of the closed loop.
        spectral_radius: f64,
    },
    /// Discount factor out of `(0, 1]`.
    #[error("discount factor must lie in (0, 1]")]
    InvalidDiscount,
}
