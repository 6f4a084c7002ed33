//! # fmpc — fast MPC by structured Newton steps
//!
//! Implementation of Wang & Boyd, *Fast model predictive control using online
//! optimization* (IEEE TCST 2010), reference \[19\] of the thesis, §2.1.2.
//!
//! ## Problem
//!
//! The MPC problem (2.1)–(2.2) with tracking references and per-stage boxes:
//!
//! ```text
//! minimise   Σ_{t=0}^{T−1} (x_t − x_ref,t)ᵀQ(x_t − x_ref,t) + (u_t − u_ref,t)ᵀR(u_t − u_ref,t)
//!            + (x_T − x_ref,T)ᵀ Q_f (x_T − x_ref,T)
//! subject to x_{t+1} = A x_t + B u_t,  x_0 given,
//!            u_min,t ≤ u_t ≤ u_max,t,   x_min,t ≤ x_{t+1} ≤ x_max,t   (optional)
//! ```
//!
//! With `z = (u_0, x_1, u_1, x_2, …, u_{T−1}, x_T)` this is the QP (2.3),
//! `min zᵀHz + gᵀz s.t. Cz = b, Pz ≤ h`, where `H = blkdiag(R, Q, …, R, Q_f)`,
//! `g` collects the reference terms, `C` the dynamics (`b = (A x_0, 0, …, 0)`) and `P`
//! the box rows.
//!
//! ## Method
//!
//! The inequalities are replaced by the log barrier (2.4)–(2.5),
//! `min zᵀHz + gᵀz + κφ(z) s.t. Cz = b`, `φ(z) = −Σ log(h_i − p_iᵀz)`, with **fixed**
//! κ (the solution is at most `κ·l` suboptimal), solved by the infeasible-start
//! Newton method with at most `K_max` steps, so the worst-case time is `K_max` times
//! the time per step. Each step solves
//!
//! ```text
//! [Φ Cᵀ] [Δz]     [r_d]      r_d = 2Hz + g + κPᵀd + Cᵀν,  d_i = 1/(h_i − p_iᵀz)
//! [C  0] [Δν] = − [r_p],     r_p = Cz − b,               Φ = 2H + κPᵀdiag(d)²P
//! ```
//!
//! by block elimination: `Φ` is block diagonal, `Y = CΦ⁻¹Cᵀ` is block tridiagonal and
//! is factored by a block Cholesky `Y = LLᵀ`; then `YΔν = r_p − CΦ⁻¹r_d` by forward
//! and backward substitution and `Δz = −Φ⁻¹(r_d + CᵀΔν)`. Cost `O(T(n+m)³)` per step.
//! A backtracking line search first shrinks the step until every slack stays
//! positive, then until `‖r‖₂` decreases by the factor `1 − αs`; both are bounded.
//! The initial point is the previous solution shifted by one stage (last input
//! repeated, last state propagated) or a cold start, pulled into the box interior.
//!
//! ## Layout
//!
//! TinyMPC-like plain structs: [`Settings`], [`Problem`] (constant data),
//! [`Bounds`]/[`Reference`] (per-stage, time-variant), [`Workspace`] (all scratch),
//! [`Solution`] with a [`Status`]; [`Fmpc`] bundles them. The code is generic over the
//! nalgebra dimensions `N`, `M` (`Const` or, with feature `alloc`, `Dyn`) and a
//! [`Horizon`] (`[_; T]` or `Vec<_>`): one implementation for both. [`Split`] solves
//! block-diagonal problems exactly as independent axis problems, [`Reduced`] solves a
//! problem whose dynamics tie some states to others (the formation states) at the size of
//! the rest, and [`dare`] gives
//! the terminal cost (3.60). [`thesis`] holds the three thesis problems.
//!
//! Nothing panics on bad data: invalid input gives an [`Error`], numerical trouble a
//! finite in-bounds input with [`Status::Fallback`].
#![no_std]

#[cfg(feature = "alloc")]
extern crate alloc;

pub mod cascade;
pub mod dare;
mod error;
mod horizon;
pub mod linalg;
mod newton;
mod problem;
pub mod reduce;
mod settings;
mod split;
pub mod thesis;
mod workspace;

pub use dare::{Dare, dare, dare_discounted};
pub use error::{DareError, Error, Field};
#[cfg(feature = "alloc")]
pub use horizon::DynHorizon;
pub use horizon::{ConstHorizon, Horizon};
pub use newton::{Fmpc, Solver};
pub use problem::{Bounds, Problem, Reference, StageBounds, StageRef};
pub use reduce::Reduced;
pub use settings::{Settings, WarmStart};
pub use split::Split;
pub use workspace::{Solution, Stage, Status, Workspace};
