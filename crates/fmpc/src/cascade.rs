//! The quadcopter cascade of thesis 3.2: position MPC → heading rotation → attitude MPC, and
//! altitude MPC, with feed-forward disturbance compensation, attitude integrators and
//! time-variant input constraints, ending in the mixer.
//!
//! One control step ([`Cascade::step`]), in the thesis' order (3.2.5):
//!
//! 1. **Position** on the formation-augmented model (3.63)/(3.64), state
//!    `[x, v_x, y, v_y, x_f, y_f]` with `x_f, y_f` initialised to the current position and weighted
//!    against the formation reference, inputs `[θ, φ]`. The feed-forward of a disturbance
//!    acceleration `d̃` follows from the model `v̇_x = g θ + d̃_x`, `v̇_y = −g φ + d̃_y`:
//!    `θ_ff = −d̃_x/g`, `φ_ff = +d̃_y/g` (the signs and units of (3.54) do not cancel a
//!    disturbance, SPEC item 3). The MPC's input box is shifted by it so that the commanded
//!    angle `θ + θ_ff` stays within `±θ_max` (3.56).
//! 2. **Heading rotation** of the angle references into the body heading, (3.49) with the sign
//!    that the nonlinear model (3.14)–(3.15) needs: `θ̄ = cψ θ − sψ φ`, `φ̄ = sψ θ + cψ φ`.
//! 3. **Attitude** MPC (3.52) on `[φ, ω_φ, θ, ω_θ, ψ, ω_ψ]`, torque inputs bounded by the PWM
//!    headroom at the base thrust (SPEC item 5, [`torque_bounds`]); roll and pitch integrators
//!    (3.55) with the stabilising sign `τ̃ = τ − k_i ∫(angle − reference) dt`, clamped.
//! 4. **Altitude** MPC (3.50) on `[z, v_z]` with input `G = T/m + d̃_z` (3.40), `d̃_z = −g + d_z/m`
//!    (3.38), bounded by the PWM range left by the torques, (3.57)–(3.58) ([`thrust_bounds`]);
//!    thrust `T = m (G − d̃_z)` (3.53), divided by `cos φ cos θ` when tilt compensation is on.
//! 5. **Mixer** (3.10): PWM per motor, clipped to the PWM range.
//!
//! Position and attitude are solved per axis: [`Split::new`] checks that the loop's model and
//! weights are block diagonal per axis (the thesis weights are diagonal, so this is exact) and
//! builds the axis solvers (each position axis then solved on `[x, v_x]` by a [`Reduced`]
//! solver, its formation state eliminated, also exact); the cascade then writes each axis's box and reference itself and
//! solves the axes in order, which is what [`Split::solve`] does after copying full-size data
//! into the same per-axis storage (the copy and its re-validation are skipped, the numbers are
//! the same). The step allocates nothing; with [`ConstHorizon`](crate::ConstHorizon) it runs
//! without a heap.

use crate::{
    Bounds, DareError, Error, Fmpc, Horizon, Problem, Reduced, Reference, Settings, Solver, Split,
    Status, dare, dare_discounted,
};
use model::linear::{self, LinearModel};
use model::{Input, Params, Pwm, State, mixer};
use nalgebra::{Const, SMatrix, SVector, U1, U2, U3, U6, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Embedding `[x, v_x] ↦ [x, v_x, x_f = x]` of a position axis ([`crate::reduce`]): the
/// formation state integrates the same velocity as the position (3.64), so `x_f − x` is
/// constant along every prediction (the reduced state is `[(x + x_f)/2, v_x]`, i.e. `[x, v_x]`
/// when `x_f` starts at `x`).
pub fn position_axis_embedding() -> SMatrix<f64, 3, 2> {
    SMatrix::<f64, 3, 2>::new(1.0, 0.0, 0.0, 1.0, 1.0, 0.0)
}

/// Default early-exit tolerance of the three MPCs ([`Settings::tolerance`]). Looser values save
/// Newton steps but leave steady-state offsets (1e-6: 4 cm after an obstacle detour, 1e-7: 8 cm
/// on a 1 m step), so the default stays tight.
pub const DEFAULT_TOLERANCE: f64 = 1e-9;

fn default_tolerance() -> f64 {
    DEFAULT_TOLERANCE
}

/// Discount of the formation-augmented terminal cost (see [`dare_discounted`]).
pub const FORMATION_DISCOUNT: f64 = 0.9999;

macro_rules! tuning {
    ($(#[$doc:meta])* $name:ident, $n:literal, $m:literal) => {
        $(#[$doc])*
        #[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
        #[serde(deny_unknown_fields)]
        pub struct $name {
            /// Diagonal of the state weight Q (2.1).
            pub q: [f64; $n],
            /// Diagonal of the input weight R (2.1).
            pub r: [f64; $m],
            /// Prediction horizon T.
            pub horizon: usize,
            /// Barrier weight κ (2.4).
            pub kappa: f64,
            /// Newton steps per solve K_max.
            pub max_newton_steps: usize,
            /// Early exit when the Newton residual falls below this (relative, see
            /// [`Settings::tolerance`]); 0 = always K_max steps. Default [`DEFAULT_TOLERANCE`].
            #[serde(default = "default_tolerance")]
            pub tolerance: f64,
        }

        impl $name {
            fn validate(&self, section: &'static str) -> Result<(), CascadeError> {
                let positive = |v: f64| v.is_finite() && v > 0.0;
                if !self.q.iter().chain(&self.r).all(|&w| positive(w)) {
                    return Err(CascadeError::Config { field: section, reason: "weights q and r must be finite and positive" });
                }
                if !positive(self.kappa) {
                    return Err(CascadeError::Config { field: section, reason: "kappa must be finite and positive" });
                }
                if self.horizon == 0 || self.horizon > 1000 {
                    return Err(CascadeError::Config { field: section, reason: "horizon must be 1 … 1000" });
                }
                if !(self.tolerance.is_finite() && self.tolerance >= 0.0) {
                    return Err(CascadeError::Config { field: section, reason: "tolerance must be finite and ≥ 0" });
                }
                if self.max_newton_steps == 0 || self.max_newton_steps > 100 {
                    return Err(CascadeError::Config { field: section, reason: "max_newton_steps must be 1 … 100" });
                }
                Ok(())
            }

            fn settings(&self) -> Settings {
                Settings { tolerance: self.tolerance, ..Settings::new(self.kappa, self.max_newton_steps) }
            }
        }
    };
}

tuning!(
    /// Position MPC tuning: Q over `[x, v_x, y, v_y, x_f, y_f]`, R over `[θ, φ]`.
    PositionTuning, 6, 2
);
tuning!(
    /// Attitude MPC tuning: Q over `[φ, ω_φ, θ, ω_θ, ψ, ω_ψ]`, R over `[τ_φ, τ_θ, τ_ψ]`.
    AttitudeTuning, 6, 3
);
tuning!(
    /// Altitude MPC tuning: Q over `[z, v_z]`, R over `[G]`.
    AltitudeTuning, 2, 1
);

/// Everything that tunes the cascade. The shipped profiles are `config/controller_sim.toml`
/// (Table 4.1) and `config/controller_flight.toml` (Table 4.4).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CascadeConfig {
    /// Control rate \[Hz\] (3.2.7: 40 Hz); the models are discretised with 1/rate.
    pub rate_hz: f64,
    /// Tilt box ±θ_max = ±φ_max of the position MPC \[deg\] (3.2.5: 10°).
    pub max_tilt_deg: f64,
    /// Feed the horizontal disturbance forward into the angle references (3.54)/(3.56).
    pub feedforward: bool,
    /// Divide the thrust by `cos φ cos θ` so that tilting does not lose altitude.
    pub tilt_compensation: bool,
    /// Share of the PWM headroom given to roll and pitch torque (the rest goes to yaw).
    pub torque_share_roll_pitch: f64,
    /// Attitude integrator gain k_i of (3.55) \[N m/(rad s)\]; 0 disables.
    pub integrator_gain: f64,
    /// Largest integrator torque \[N m\] (anti-windup).
    pub integrator_limit: f64,
    /// Position MPC.
    pub position: PositionTuning,
    /// Attitude MPC.
    pub attitude: AttitudeTuning,
    /// Altitude MPC.
    pub altitude: AltitudeTuning,
}

impl CascadeConfig {
    /// Table 4.1, the thesis' simulation setup, plus this project's choices for what it does not
    /// give (`docs/deviations.md`).
    pub fn thesis_simulation() -> Self {
        Self {
            rate_hz: 40.0,
            max_tilt_deg: 10.0,
            feedforward: true,
            tilt_compensation: true,
            torque_share_roll_pitch: 0.8,
            integrator_gain: 0.0,
            integrator_limit: 0.02,
            position: PositionTuning {
                q: [1e4, 1.0, 1e4, 1.0, 1e4, 1e4],
                r: [100.0, 100.0],
                horizon: 20,
                kappa: 0.1,
                max_newton_steps: 5,
                tolerance: DEFAULT_TOLERANCE,
            },
            attitude: AttitudeTuning {
                q: [1000.0, 1.0, 1000.0, 1.0, 1000.0, 1.0],
                r: [1000.0, 1000.0, 1000.0],
                horizon: 20,
                kappa: 0.001,
                max_newton_steps: 5,
                tolerance: DEFAULT_TOLERANCE,
            },
            altitude: AltitudeTuning {
                q: [1e5, 100.0],
                r: [0.1],
                horizon: 20,
                kappa: 0.001,
                max_newton_steps: 5,
                tolerance: DEFAULT_TOLERANCE,
            },
        }
    }

    /// Checks every value; errors name the field.
    pub fn validate(&self) -> Result<(), CascadeError> {
        let check = |ok: bool, field: &'static str, reason: &'static str| {
            if ok {
                Ok(())
            } else {
                Err(CascadeError::Config { field, reason })
            }
        };
        check(
            self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= 10_000.0,
            "rate_hz",
            "must be in (0, 10000]",
        )?;
        check(
            self.max_tilt_deg.is_finite() && self.max_tilt_deg > 0.0 && self.max_tilt_deg < 60.0,
            "max_tilt_deg",
            "must be in (0, 60)",
        )?;
        check(
            self.torque_share_roll_pitch.is_finite()
                && self.torque_share_roll_pitch > 0.0
                && self.torque_share_roll_pitch < 1.0,
            "torque_share_roll_pitch",
            "must be in (0, 1)",
        )?;
        check(
            self.integrator_gain.is_finite() && self.integrator_gain >= 0.0,
            "integrator_gain",
            "must be finite and ≥ 0",
        )?;
        check(
            self.integrator_limit.is_finite() && self.integrator_limit >= 0.0,
            "integrator_limit",
            "must be finite and ≥ 0",
        )?;
        self.position.validate("position")?;
        self.attitude.validate("attitude")?;
        self.altitude.validate("altitude")
    }

    /// Control period \[s\].
    pub fn dt(&self) -> f64 {
        1.0 / self.rate_hz
    }
}

/// Why a cascade could not be built.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum CascadeError {
    /// A configuration value is out of range.
    #[error("controller config `{field}`: {reason}")]
    Config {
        /// The field or section.
        field: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
    /// The configured horizon differs from the storage the cascade was instantiated with.
    #[error(
        "controller config `{field}.horizon` = {configured}, but this build's horizon is {built}"
    )]
    HorizonMismatch {
        /// The section.
        field: &'static str,
        /// Configured horizon.
        configured: usize,
        /// Horizon of the storage type.
        built: usize,
    },
    /// The vehicle parameters are invalid.
    #[error(transparent)]
    Params(#[from] model::ParamError),
    /// A loop's MPC problem could not be built.
    #[error("{loop_name} MPC: {source}")]
    Solver {
        /// Which loop.
        loop_name: &'static str,
        /// The solver's error.
        source: Error,
    },
}

/// Target of one control step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Target {
    /// Target position \[m\].
    pub position: Vector3<f64>,
    /// Target heading \[rad\].
    pub yaw: f64,
    /// Formation reference for `x_f, y_f` (3.63); `None` uses the target's x-y.
    pub formation: Option<Vector2<f64>>,
}

impl Target {
    /// Hold `position` at heading `yaw`, no formation.
    pub fn hold(position: Vector3<f64>, yaw: f64) -> Self {
        Self {
            position,
            yaw,
            formation: None,
        }
    }
}

/// Outcome of one control step: the command and what produced it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CascadeOutput {
    /// PWM per motor \[%\], always within the PWM range.
    pub pwm: Pwm,
    /// Motors the mixer clipped.
    pub clipped: [bool; 4],
    /// Thrust and torques sent to the mixer `[T, τ_φ, τ_θ, τ_ψ]`.
    pub input: Input,
    /// Position MPC inputs `[θ, φ]` before feed-forward \[rad\].
    pub position_input: Vector2<f64>,
    /// Feed-forward angles `[θ_ff, φ_ff]` \[rad\].
    pub feedforward: Vector2<f64>,
    /// Attitude references `[φ̄, θ̄, ψ]` after feed-forward and heading rotation \[rad\].
    pub attitude_reference: Vector3<f64>,
    /// Altitude input G and its bounds `[G, G_min, G_max]` \[m/s²\].
    pub altitude_input: Vector3<f64>,
    /// Torque bounds `[τ_φ, τ_θ, τ_ψ]` (symmetric) \[N m\].
    pub torque_bounds: Vector3<f64>,
    /// Integrator torques `[φ, θ]` \[N m\].
    pub integrator: Vector2<f64>,
    /// Status of the position, attitude and altitude MPC (most severe per loop).
    pub status: [Status; 3],
    /// Newton steps of the three loops (summed over axes).
    pub newton_steps: [usize; 3],
    /// `false` when the step refused its inputs (non-finite) and repeated the last command.
    pub valid: bool,
}

/// The `K` single-input axis solvers of one loop (state size `NS` per axis) with the per-axis
/// input box and reference the cascade writes before each solve.
#[derive(Clone, Debug)]
struct Axes<S, const NS: usize, H: Horizon, const K: usize> {
    solvers: [S; K],
    bounds: [Bounds<Const<NS>, U1, H>; K],
    reference: [Reference<Const<NS>, U1, H>; K],
    /// First inputs of the last solve, axis k's in entry k (an axis whose solve failed keeps
    /// its previous value, as [`Split::u0`]).
    u0: SVector<f64, K>,
}

impl<S: Solver<Const<NS>, U1, H>, const NS: usize, H: Horizon, const K: usize> Axes<S, NS, H, K> {
    /// Takes over axis solvers built from a [`Split`]'s (checked separable by [`Split::new`]).
    fn new(solvers: [S; K], horizon: H) -> Self {
        Self {
            solvers,
            bounds: core::array::from_fn(|_| {
                Bounds::inputs(
                    horizon,
                    SVector::<f64, 1>::new(-1.0),
                    SVector::<f64, 1>::new(1.0),
                    Const::<NS>,
                )
            }),
            reference: core::array::from_fn(|_| Reference::zero(horizon, Const::<NS>, U1)),
            u0: SVector::zeros(),
        }
    }

    /// Solves axis k from `x0[k]` with the input box `[lo[k], hi[k]]` at every stage and the
    /// constant state reference `x_ref[k]` (input reference 0), axis by axis in order; returns
    /// the most severe status, or the first error (later axes are then not solved), as
    /// [`Split::solve`].
    fn solve(
        &mut self,
        x0: &[SVector<f64, NS>; K],
        lo: &[f64; K],
        hi: &[f64; K],
        x_ref: &[SVector<f64, NS>; K],
    ) -> Result<Status, Error> {
        let mut status = Status::Converged;
        for k in 0..K {
            for stage in self.bounds[k].stages.as_mut() {
                stage.u_min[0] = lo[k];
                stage.u_max[0] = hi[k];
            }
            for stage in self.reference[k].stages.as_mut() {
                stage.x = x_ref[k];
            }
            let solution = self.solvers[k].solve(&x0[k], &self.bounds[k], &self.reference[k])?;
            self.u0[k] = solution.u0[0];
            status = status.max(solution.status);
        }
        Ok(status)
    }

    fn newton_steps(&self) -> usize {
        self.solvers.iter().map(|a| a.solution().newton_steps).sum()
    }

    fn reset(&mut self) {
        for a in &mut self.solvers {
            a.reset();
        }
    }
}

/// The cascade of one vehicle. `HP`, `HA`, `HZ` are the position, attitude and altitude horizons
/// (`ConstHorizon<T>` without heap, or `DynHorizon` for a horizon read from a file).
#[derive(Clone, Debug)]
pub struct Cascade<HP: Horizon, HA: Horizon, HZ: Horizon> {
    params: Params,
    config: CascadeConfig,
    /// Position axes `[x, v_x, x_f]` / θ and `[y, v_y, y_f]` / φ, each solved on `[x, v_x]`
    /// with its formation state eliminated ([`crate::reduce`]).
    position: Axes<Reduced<U3, U2, U1, HP>, 3, HP, 2>,
    /// Attitude axes `[φ, ω_φ]` / τ_φ, `[θ, ω_θ]` / τ_θ, `[ψ, ω_ψ]` / τ_ψ.
    attitude: Axes<Fmpc<U2, U1, HA>, 2, HA, 3>,
    altitude: Fmpc<nalgebra::U2, U1, HZ>,
    altitude_bounds: Bounds<U2, U1, HZ>,
    altitude_reference: Reference<U2, U1, HZ>,
    integral: Vector2<f64>,
    /// Largest commanded sink acceleration \[m/s²\] ([`Cascade::set_sink_limit`]).
    sink_limit: f64,
    last: CascadeOutput,
}

fn diagonal<const N: usize>(values: &[f64; N]) -> SMatrix<f64, N, N> {
    SMatrix::from_diagonal(&SVector::from_column_slice(values))
}

fn solver_error(loop_name: &'static str) -> impl Fn(Error) -> CascadeError {
    move |source| CascadeError::Solver { loop_name, source }
}

fn dare_error(loop_name: &'static str) -> impl Fn(DareError) -> CascadeError {
    move |e| CascadeError::Solver {
        loop_name,
        source: Error::Dare(e),
    }
}

fn check_horizon(field: &'static str, configured: usize, built: usize) -> Result<(), CascadeError> {
    if configured == built {
        Ok(())
    } else {
        Err(CascadeError::HorizonMismatch {
            field,
            configured,
            built,
        })
    }
}

impl<HP: Horizon, HA: Horizon, HZ: Horizon> Cascade<HP, HA, HZ> {
    /// Builds the three MPCs for a vehicle with `params`, discretised at the configured rate,
    /// with DARE terminal costs (3.60) (discounted for the formation-augmented position model,
    /// which has no stabilising DARE solution; `docs/deviations.md`).
    pub fn new(
        params: Params,
        config: CascadeConfig,
        horizons: (HP, HA, HZ),
    ) -> Result<Self, CascadeError> {
        params.validate()?;
        config.validate()?;
        let (hp, ha, hz) = horizons;
        check_horizon("position", config.position.horizon, hp.len())?;
        check_horizon("attitude", config.attitude.horizon, ha.len())?;
        check_horizon("altitude", config.altitude.horizon, hz.len())?;
        let dt = config.dt();

        let pos: LinearModel<6, 2> = linear::formation_position(&params).discretize_euler(dt);
        let (q, r) = (diagonal(&config.position.q), diagonal(&config.position.r));
        let qf = dare_discounted(&pos.a, &pos.b, &q, &r, FORMATION_DISCOUNT, 1e-12, 200)
            .map_err(dare_error("position"))?
            .x;
        let problem = Problem::new(pos.a, pos.b, q, r, qf, hp).map_err(solver_error("position"))?;
        let axes = [[0usize, 1, 4], [2, 3, 5]];
        let position: Split<U6, U2, U3, U1, HP, 2> = Split::new(
            &problem,
            config.position.settings(),
            [&axes[0], &axes[1]],
            [&[0], &[1]],
            U3,
            U1,
        )
        .map_err(solver_error("position"))?;
        // x_f integrates the same velocity as x (3.64): each axis is solved on [x, v_x].
        let [px, py] = &position.axes;
        let reduce = |axis: &Fmpc<U3, U1, HP>| {
            Reduced::new(&axis.problem, position_axis_embedding(), axis.settings)
                .map_err(solver_error("position"))
        };
        let position_axes = [reduce(px)?, reduce(py)?];

        let att: LinearModel<6, 3> = linear::attitude(&params).discretize_euler(dt);
        let (q, r) = (diagonal(&config.attitude.q), diagonal(&config.attitude.r));
        let qf = dare(&att.a, &att.b, &q, &r, 1e-12, 200)
            .map_err(dare_error("attitude"))?
            .x;
        let problem = Problem::new(att.a, att.b, q, r, qf, ha).map_err(solver_error("attitude"))?;
        let axes = [[0usize, 1], [2, 3], [4, 5]];
        let attitude: Split<U6, U3, U2, U1, HA, 3> = Split::new(
            &problem,
            config.attitude.settings(),
            [&axes[0], &axes[1], &axes[2]],
            [&[0], &[1], &[2]],
            U2,
            U1,
        )
        .map_err(solver_error("attitude"))?;

        let alt: LinearModel<2, 1> = linear::altitude(&params).discretize_euler(dt);
        let (q, r) = (diagonal(&config.altitude.q), diagonal(&config.altitude.r));
        let qf = dare(&alt.a, &alt.b, &q, &r, 1e-12, 200)
            .map_err(dare_error("altitude"))?
            .x;
        let problem = Problem::new(alt.a, alt.b, q, r, qf, hz).map_err(solver_error("altitude"))?;
        let altitude =
            Fmpc::new(problem, config.altitude.settings()).map_err(solver_error("altitude"))?;

        let hover = mixer::mix(
            &params,
            &Input::new(params.mass * params.gravity, 0.0, 0.0, 0.0),
        );
        let last = CascadeOutput {
            pwm: hover.pwm,
            clipped: hover.clipped,
            input: Input::new(params.mass * params.gravity, 0.0, 0.0, 0.0),
            position_input: Vector2::zeros(),
            feedforward: Vector2::zeros(),
            attitude_reference: Vector3::zeros(),
            altitude_input: Vector3::zeros(),
            torque_bounds: Vector3::zeros(),
            integrator: Vector2::zeros(),
            status: [Status::Converged; 3],
            newton_steps: [0; 3],
            valid: true,
        };
        Ok(Self {
            params,
            config,
            position: Axes::new(position_axes, hp),
            attitude: Axes::new(attitude.axes, ha),
            altitude,
            altitude_bounds: Bounds::inputs(
                hz,
                SVector::<f64, 1>::new(-1.0),
                SVector::<f64, 1>::new(1.0),
                U2,
            ),
            altitude_reference: Reference::zero(hz, U2, U1),
            integral: Vector2::zeros(),
            sink_limit: f64::INFINITY,
            last,
        })
    }

    /// The vehicle parameters.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The configuration.
    pub fn config(&self) -> &CascadeConfig {
        &self.config
    }

    /// Limits the altitude input (the commanded vertical acceleration) to at least `−limit`
    /// \[m/s²\] from the next step on, inside the bounds (3.58); `f64::INFINITY` (the
    /// default, the thesis) lifts the limit, and a NaN or negative `limit` is taken as no limit.
    /// A landing flies with one: its estimate may be several centimetres low near the ground,
    /// where it is held at z = 0 while the reference sinks on, and without the limit the
    /// altitude loop then cut the thrust and the vehicle fell the rest of the way.
    pub fn set_sink_limit(&mut self, limit: f64) {
        self.sink_limit = if limit >= 0.0 { limit } else { f64::INFINITY };
    }

    /// The last output.
    pub fn last_output(&self) -> &CascadeOutput {
        &self.last
    }

    /// Predicted position-axis trajectories of the last solve: `axis` 0 is `[x, v_x, x_f]`,
    /// 1 is `[y, v_y, y_f]`, one entry per stage `x_1 … x_T`. Shared with peers by the
    /// distributed strategy.
    pub fn position_prediction(&self, axis: usize) -> &[SVector<f64, 3>] {
        self.position.solvers[axis.min(1)].solution.x.as_ref()
    }

    /// Forgets warm starts and integrators (after a reset or re-arm).
    pub fn reset(&mut self) {
        self.position.reset();
        self.attitude.reset();
        self.altitude.reset();
        self.integral = Vector2::zeros();
    }

    /// One control step for the vehicle at `state` towards `target`, with a known or estimated
    /// external force `disturbance` \[N, world frame\] (zero when none is known). Always returns a
    /// bounded command: non-finite inputs repeat the last command with `valid = false`.
    pub fn step(
        &mut self,
        state: &State,
        target: &Target,
        disturbance: &Vector3<f64>,
    ) -> &CascadeOutput {
        let finite = state.iter().all(|v| v.is_finite())
            && target.position.iter().all(|v| v.is_finite())
            && target.yaw.is_finite()
            && target
                .formation
                .is_none_or(|f| f.iter().all(|v| v.is_finite()))
            && disturbance.iter().all(|v| v.is_finite());
        if !finite {
            self.last.valid = false;
            return &self.last;
        }
        let p = self.params;
        let dt = self.config.dt();
        let g = p.gravity;
        // (3.38): disturbance accelerations, gravity included in z.
        let d_acc = disturbance / p.mass;
        let dz = -g + d_acc.z;

        // 1. Position MPC (3.64) with feed-forward (3.54) and shifted box (3.56).
        let tilt = self.config.max_tilt_deg.to_radians();
        let ff = if self.config.feedforward {
            Vector2::new(-d_acc.x / g, d_acc.y / g)
        } else {
            Vector2::zeros()
        };
        // Per axis: x0 = [x, v_x, x_f = x], reference [x_target, 0, x_formation], box on θ; and
        // the same for y and φ.
        let formation = target.formation.unwrap_or(target.position.xy());
        let position_status = self.position.solve(
            &[
                Vector3::new(state[0], state[3], state[0]),
                Vector3::new(state[1], state[4], state[1]),
            ],
            &[-tilt - ff.x, -tilt - ff.y],
            &[tilt - ff.x, tilt - ff.y],
            &[
                Vector3::new(target.position.x, 0.0, formation.x),
                Vector3::new(target.position.y, 0.0, formation.y),
            ],
        );
        let position_input = self.position.u0;
        let angles = position_input + ff; // [θ, φ], inside ±tilt by construction

        // 2. Heading rotation (3.49), sign from (3.14)–(3.15).
        let (roll, pitch, yaw) = (state[6], state[7], state[8]);
        let (s, c) = (libm::sin(yaw), libm::cos(yaw));
        let pitch_ref = c * angles.x - s * angles.y;
        let roll_ref = s * angles.x + c * angles.y;
        let yaw_ref = yaw + wrap_angle(target.yaw - yaw);

        // 3. Attitude MPC (3.52), torque bounds from the PWM headroom at the base thrust.
        let tilt_factor = if self.config.tilt_compensation {
            tilt_factor(roll, pitch)
        } else {
            1.0
        };
        let base_thrust = (p.mass * (0.0 - dz) / tilt_factor).max(0.0);
        let torque_limit = torque_bounds(&p, base_thrust, self.config.torque_share_roll_pitch);
        // Per axis: [angle, rate] towards [angle reference, 0], torque within ±its bound.
        let attitude_status = self.attitude.solve(
            &[
                Vector2::new(roll, state[9]),
                Vector2::new(pitch, state[10]),
                Vector2::new(yaw, state[11]),
            ],
            &[-torque_limit.x, -torque_limit.y, -torque_limit.z],
            &[torque_limit.x, torque_limit.y, torque_limit.z],
            &[
                Vector2::new(roll_ref, 0.0),
                Vector2::new(pitch_ref, 0.0),
                Vector2::new(yaw_ref, 0.0),
            ],
        );
        // (3.55) with the sign that rejects a constant torque, anti-windup by clamping.
        let ki = self.config.integrator_gain;
        if ki > 0.0 {
            let limit = self.config.integrator_limit / ki;
            self.integral.x = (self.integral.x + (roll - roll_ref) * dt).clamp(-limit, limit);
            self.integral.y = (self.integral.y + (pitch - pitch_ref) * dt).clamp(-limit, limit);
        }
        let integrator = -self.integral * ki;
        let mut torque = self.attitude.u0;
        torque.x = (torque.x + integrator.x).clamp(-torque_limit.x, torque_limit.x);
        torque.y = (torque.y + integrator.y).clamp(-torque_limit.y, torque_limit.y);

        // 4. Altitude MPC (3.50) with bounds (3.58) from what the torques leave.
        let (t_min, t_max) = thrust_bounds(&p, &torque, base_thrust);
        let g_max = tilt_factor * t_max / p.mass + dz;
        let g_min = (tilt_factor * t_min / p.mass + dz)
            .max(-self.sink_limit)
            .min(g_max);
        for stage in self.altitude_bounds.stages.as_mut() {
            stage.u_min[0] = g_min;
            stage.u_max[0] = g_max;
        }
        let z_ref = SVector::<f64, 2>::new(target.position.z, 0.0);
        for stage in self.altitude_reference.stages.as_mut() {
            stage.x = z_ref;
        }
        let x0 = SVector::<f64, 2>::new(state[2], state[5]);
        let altitude = self
            .altitude
            .solve(&x0, &self.altitude_bounds, &self.altitude_reference);
        let (g_cmd, altitude_status, altitude_steps) = match altitude {
            Ok(sol) => (sol.u0[0], Ok(sol.status), sol.newton_steps),
            Err(e) => (0.0, Err(e), 0),
        };
        // (3.53), clamped to the range the bounds were built from.
        let thrust = (p.mass * (g_cmd - dz) / tilt_factor).clamp(t_min, t_max);

        // 5. Mixer (3.10).
        let input = Input::new(thrust, torque.x, torque.y, torque.z);
        let mixed = mixer::mix(&p, &input);
        let status_of = |s: Result<Status, Error>| s.unwrap_or(Status::Fallback);
        self.last = CascadeOutput {
            pwm: mixed.pwm,
            clipped: mixed.clipped,
            input,
            position_input,
            feedforward: ff,
            attitude_reference: Vector3::new(roll_ref, pitch_ref, yaw_ref),
            altitude_input: Vector3::new(g_cmd, g_min, g_max),
            torque_bounds: torque_limit,
            integrator,
            status: [
                status_of(position_status),
                status_of(attitude_status),
                status_of(altitude_status),
            ],
            newton_steps: [
                self.position.newton_steps(),
                self.attitude.newton_steps(),
                altitude_steps,
            ],
            valid: true,
        };
        &self.last
    }
}

/// Wraps an angle to (−π, π].
pub fn wrap_angle(angle: f64) -> f64 {
    let two_pi = 2.0 * core::f64::consts::PI;
    let wrapped = angle - two_pi * libm::floor((angle + core::f64::consts::PI) / two_pi);
    if wrapped <= -core::f64::consts::PI {
        wrapped + two_pi
    } else {
        wrapped
    }
}

/// `cos φ cos θ`, kept ≥ 0.5 so that tilt compensation never asks for more than twice the thrust.
fn tilt_factor(roll: f64, pitch: f64) -> f64 {
    (libm::cos(roll) * libm::cos(pitch)).max(0.5)
}

/// Symmetric torque bounds `[τ_φ, τ_θ, τ_ψ]` that keep every motor inside the PWM range at total
/// thrust `thrust` (SPEC item 5).
///
/// With `s₀ = T/(4 k c_m)` the squared PWM per motor and headroom `h = min(s₀ − u_min², u_max² − s₀)`,
/// (3.10) gives `u_i² = s₀ ∓ τ_φ,θ/(2 L k c_m) ± τ_ψ/(4 b c_m)`; roll/pitch get the share `σ` of `h`
/// and yaw the rest: `|τ_φ|, |τ_θ| ≤ 2 L k c_m σ h`, `|τ_ψ| ≤ 4 b c_m (1 − σ) h`.
pub fn torque_bounds(params: &Params, thrust: f64, share_roll_pitch: f64) -> Vector3<f64> {
    let kc = params.thrust_per_pwm_squared();
    let s0 = thrust / (4.0 * kc);
    let headroom = (s0 - params.pwm_min * params.pwm_min).min(params.pwm_max * params.pwm_max - s0);
    // No headroom (cannot even hold the base thrust): leave a token range so the MPC stays well posed.
    let h = headroom.max(1e-6 * params.pwm_max * params.pwm_max);
    let roll_pitch = 2.0 * params.arm_length * kc * share_roll_pitch * h;
    let yaw = 4.0 * params.drag_constant * params.motor_constant * (1.0 - share_roll_pitch) * h;
    Vector3::new(roll_pitch, roll_pitch, yaw)
}

/// Total-thrust range that keeps every motor inside the PWM range with the given torques, the
/// thrust form of (3.58): `u_i² = T/(4 k c_m) + c_i(τ)` within `[u_min², u_max²]` for all i.
/// Falls back to `[fallback, fallback]` if the range is empty.
pub fn thrust_bounds(params: &Params, torque: &Vector3<f64>, fallback: f64) -> (f64, f64) {
    let kc = params.thrust_per_pwm_squared();
    let lkc = 2.0 * params.arm_length * kc;
    let bc = 4.0 * params.drag_constant * params.motor_constant;
    let offsets = [
        -torque.x / lkc + torque.z / bc,
        -torque.y / lkc - torque.z / bc,
        torque.x / lkc + torque.z / bc,
        torque.y / lkc - torque.z / bc,
    ];
    let (lo2, hi2) = (
        params.pwm_min * params.pwm_min,
        params.pwm_max * params.pwm_max,
    );
    let t_min = offsets
        .iter()
        .map(|c| 4.0 * kc * (lo2 - c))
        .fold(0.0f64, f64::max);
    let t_max = offsets
        .iter()
        .map(|c| 4.0 * kc * (hi2 - c))
        .fold(f64::INFINITY, f64::min);
    if t_min <= t_max {
        (t_min, t_max)
    } else {
        (fallback, fallback)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ConstHorizon;
    use model::dynamics;

    type ThesisCascade = Cascade<ConstHorizon<20>, ConstHorizon<20>, ConstHorizon<20>>;

    fn cascade(config: CascadeConfig) -> ThesisCascade {
        Cascade::new(
            Params::default(),
            config,
            (ConstHorizon, ConstHorizon, ConstHorizon),
        )
        .unwrap()
    }

    /// RK4 on the nonlinear model for one control period, PWM held.
    fn simulate(params: &Params, x: &State, pwm: &Pwm, d: &Vector3<f64>, dt: f64) -> State {
        let u = mixer::thrust_torque(params, pwm);
        let steps = 10;
        let h = dt / steps as f64;
        let mut x = *x;
        for _ in 0..steps {
            let k1 = dynamics::derivative(params, &x, &u, d);
            let k2 = dynamics::derivative(params, &(x + k1 * (h / 2.0)), &u, d);
            let k3 = dynamics::derivative(params, &(x + k2 * (h / 2.0)), &u, d);
            let k4 = dynamics::derivative(params, &(x + k3 * h), &u, d);
            x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        }
        x
    }

    fn fly(
        c: &mut ThesisCascade,
        x0: State,
        target: Target,
        d: Vector3<f64>,
        known: Vector3<f64>,
        seconds: f64,
    ) -> (State, f64) {
        let p = *c.params();
        let dt = c.config().dt();
        let mut x = x0;
        let mut max_tilt = 0.0f64;
        for _ in 0..(seconds / dt) as usize {
            let out = *c.step(&x, &target, &known);
            assert!(out.pwm.iter().all(|v| (0.0..=100.0).contains(v)));
            let commanded = out.position_input + out.feedforward;
            max_tilt = max_tilt.max(commanded.amax());
            x = simulate(&p, &x, &out.pwm, &d, dt);
        }
        (x, max_tilt)
    }

    #[test]
    fn hover_holds_with_56_7_percent() {
        let mut c = cascade(CascadeConfig::thesis_simulation());
        let (x, _) = dynamics::hover(c.params(), Vector3::new(0.0, 0.0, 2.0), 0.0);
        let out = *c.step(
            &x,
            &Target::hold(Vector3::new(0.0, 0.0, 2.0), 0.0),
            &Vector3::zeros(),
        );
        for v in out.pwm.iter() {
            assert!((v - 56.7).abs() < 0.1, "{v}");
        }
    }

    #[test]
    fn steps_to_a_target_and_keeps_the_tilt_box() {
        let mut c = cascade(CascadeConfig::thesis_simulation());
        let (x0, _) = dynamics::hover(c.params(), Vector3::new(0.0, 0.0, 2.0), 0.0);
        let target = Target::hold(Vector3::new(1.0, -1.0, 2.5), 0.0);
        let (x, max_tilt) = fly(&mut c, x0, target, Vector3::zeros(), Vector3::zeros(), 6.0);
        assert!(
            (x.fixed_rows::<3>(0) - target.position).norm() < 0.02,
            "{x}"
        );
        assert!(max_tilt <= 10f64.to_radians() + 1e-9, "{max_tilt}");
    }

    #[test]
    fn heading_rotation_moves_the_right_way_at_any_yaw() {
        // At ψ = 90° a +x target needs +φ (3.14); the corrected (3.49) gets there.
        let mut c = cascade(CascadeConfig::thesis_simulation());
        let yaw = core::f64::consts::FRAC_PI_2;
        let (x0, _) = dynamics::hover(c.params(), Vector3::new(0.0, 0.0, 2.0), yaw);
        let target = Target::hold(Vector3::new(1.0, 0.0, 2.0), yaw);
        let (x, _) = fly(&mut c, x0, target, Vector3::zeros(), Vector3::zeros(), 5.0);
        assert!(
            (x.fixed_rows::<3>(0) - target.position).norm() < 0.02,
            "{x}"
        );
    }

    #[test]
    fn feedforward_rejects_a_known_constant_push() {
        let push = Vector3::new(0.5, -0.3, 0.0);
        let target = Target::hold(Vector3::new(0.0, 0.0, 2.0), 0.0);
        let mut with = cascade(CascadeConfig::thesis_simulation());
        let (x0, _) = dynamics::hover(with.params(), target.position, 0.0);
        let (x, _) = fly(&mut with, x0, target, push, push, 10.0);
        let error_with = (x.fixed_rows::<3>(0) - target.position).norm();
        let mut without = cascade(CascadeConfig {
            feedforward: false,
            ..CascadeConfig::thesis_simulation()
        });
        let (y, _) = fly(&mut without, x0, target, push, push, 10.0);
        let error_without = (y.fixed_rows::<3>(0) - target.position).norm();
        // Without it the MPC (no integral action) holds a steady offset: 14 mm here, twice the
        // error with it, and outside its 1 cm.
        assert!(error_with < 0.01, "with feed-forward: {error_with}");
        assert!(
            error_without > 2.0 * error_with && error_without > 0.01,
            "without: {error_without}, with: {error_with}"
        );
    }

    #[test]
    fn attitude_integrator_rejects_a_constant_torque() {
        // A constant roll torque (e.g. an off-centre battery) on the linear attitude model.
        let config = CascadeConfig {
            integrator_gain: 0.3,
            integrator_limit: 0.05,
            ..CascadeConfig::thesis_simulation()
        };
        let final_roll = |config: CascadeConfig| {
            let mut c = cascade(config);
            let p = *c.params();
            let dt = config.dt();
            let (mut x, _) = dynamics::hover(&p, Vector3::new(0.0, 0.0, 2.0), 0.0);
            let target = Target::hold(Vector3::new(0.0, 0.0, 2.0), 0.0);
            for _ in 0..(20.0 / dt) as usize {
                let out = *c.step(&x, &target, &Vector3::zeros());
                // Attitude only: integrate the roll axis with an extra 0.002 N m.
                let roll_acc = (out.input[1] + 0.002) / p.inertia_xx;
                x[9] += roll_acc * dt;
                x[6] += x[9] * dt;
            }
            x[6]
        };
        let with = final_roll(config).abs();
        let without = final_roll(CascadeConfig {
            integrator_gain: 0.0,
            ..config
        })
        .abs();
        assert!(with < 1e-3, "with integrator: {with} rad");
        assert!(
            without > 10.0 * with,
            "without: {without} rad, with: {with} rad"
        );
    }

    #[test]
    fn bounds_keep_every_motor_in_range() {
        let p = Params::default();
        for thrust in [0.5, 2.0, 4.15, 8.0, 12.0] {
            let tau = torque_bounds(&p, thrust, 0.8);
            let (lo, hi) = thrust_bounds(&p, &tau, thrust);
            assert!(
                lo <= thrust + 1e-9 && thrust <= hi + 1e-9,
                "thrust {thrust} outside [{lo}, {hi}]"
            );
            for t in [lo, hi] {
                for sign in [-1.0, 1.0] {
                    let out = mixer::mix(
                        &p,
                        &Input::new(t, sign * tau.x, -sign * tau.y, sign * tau.z),
                    );
                    assert!(!out.saturated() || (t - lo).abs() < 1e-9 || (t - hi).abs() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn non_finite_input_repeats_the_last_command() {
        let mut c = cascade(CascadeConfig::thesis_simulation());
        let (mut x, _) = dynamics::hover(c.params(), Vector3::new(0.0, 0.0, 2.0), 0.0);
        let target = Target::hold(Vector3::new(0.0, 0.0, 2.0), 0.0);
        let first = c.step(&x, &target, &Vector3::zeros()).pwm;
        x[3] = f64::NAN;
        let out = *c.step(&x, &target, &Vector3::zeros());
        assert!(!out.valid);
        assert_eq!(out.pwm, first);
    }

    #[test]
    fn config_errors_name_the_field() {
        let mut config = CascadeConfig::thesis_simulation();
        config.attitude.kappa = f64::NAN;
        assert!(matches!(
            config.validate(),
            Err(CascadeError::Config {
                field: "attitude",
                ..
            })
        ));
        let config = CascadeConfig {
            max_tilt_deg: -1.0,
            ..CascadeConfig::thesis_simulation()
        };
        assert!(matches!(
            config.validate(),
            Err(CascadeError::Config {
                field: "max_tilt_deg",
                ..
            })
        ));
        let mut config = CascadeConfig::thesis_simulation();
        config.position.horizon = 10;
        let err = Cascade::new(
            Params::default(),
            config,
            (ConstHorizon::<20>, ConstHorizon::<20>, ConstHorizon::<20>),
        )
        .unwrap_err();
        assert!(matches!(
            err,
            CascadeError::HorizonMismatch {
                field: "position",
                ..
            }
        ));
    }

    #[test]
    fn axis_solves_equal_the_split_solve() {
        // The cascade's per-axis solves against `Split::solve` on the full-size data, over a
        // sequence of warm-started solves with moving boxes and references: identical bits.
        let p = Params::default();
        let config = CascadeConfig::thesis_simulation();
        let att: LinearModel<6, 3> = linear::attitude(&p).discretize_euler(config.dt());
        let (q, r) = (diagonal(&config.attitude.q), diagonal(&config.attitude.r));
        let qf = dare(&att.a, &att.b, &q, &r, 1e-12, 200).unwrap().x;
        let problem = Problem::new(att.a, att.b, q, r, qf, ConstHorizon::<20>).unwrap();
        let mut split: Split<U6, U3, U2, U1, ConstHorizon<20>, 3> = Split::new(
            &problem,
            config.attitude.settings(),
            [&[0, 1], &[2, 3], &[4, 5]],
            [&[0], &[1], &[2]],
            U2,
            U1,
        )
        .unwrap();
        let mut axes = Axes::new(split.axes.clone(), ConstHorizon::<20>);
        let mut bounds = Bounds::inputs(
            ConstHorizon::<20>,
            Vector3::repeat(-0.1),
            Vector3::repeat(0.1),
            U6,
        );
        let mut reference = Reference::zero(ConstHorizon::<20>, U6, U3);
        let mut newton_steps = 0;
        for k in 0..60 {
            let s = k as f64 * 0.37;
            let limit = Vector3::new(0.05, 0.05, 0.01) * (1.0 + 0.2 * libm::sin(s));
            let x0 = SVector::<f64, 6>::new(
                0.1 * libm::sin(s),
                0.3 * libm::cos(1.3 * s),
                -0.05 * libm::cos(s),
                0.2 * libm::sin(0.7 * s),
                0.4 * libm::sin(0.2 * s),
                0.0,
            );
            let x_ref = SVector::<f64, 6>::new(0.1, 0.0, -0.1 * libm::sin(s), 0.0, 0.5, 0.0);
            for stage in bounds.stages.iter_mut() {
                stage.u_min = -limit;
                stage.u_max = limit;
            }
            for stage in reference.stages.iter_mut() {
                stage.x = x_ref;
            }
            let expected = split.solve(&x0, &bounds, &reference).unwrap();
            let got = axes
                .solve(
                    &[
                        x0.fixed_rows::<2>(0).into(),
                        x0.fixed_rows::<2>(2).into(),
                        x0.fixed_rows::<2>(4).into(),
                    ],
                    &[-limit.x, -limit.y, -limit.z],
                    &[limit.x, limit.y, limit.z],
                    &[
                        x_ref.fixed_rows::<2>(0).into(),
                        x_ref.fixed_rows::<2>(2).into(),
                        x_ref.fixed_rows::<2>(4).into(),
                    ],
                )
                .unwrap();
            assert_eq!(got, expected, "step {k}");
            assert_eq!(axes.u0, split.u0, "step {k}");
            for (a, b) in axes.solvers.iter().zip(&split.axes) {
                assert_eq!(a.solution.x, b.solution.x, "step {k}");
                assert_eq!(a.solution.newton_steps, b.solution.newton_steps, "step {k}");
            }
            newton_steps += axes.newton_steps();
        }
        assert!(newton_steps > 60, "{newton_steps}");
    }

    #[test]
    fn wrap_angle_is_in_range() {
        for a in [
            -7.0,
            -3.2,
            -1.0,
            0.0,
            1.0,
            3.2,
            7.0,
            core::f64::consts::PI,
            -core::f64::consts::PI,
        ] {
            let w = wrap_angle(a);
            assert!(w > -core::f64::consts::PI - 1e-12 && w <= core::f64::consts::PI + 1e-12);
            assert!(
                (libm::sin(w) - libm::sin(a)).abs() < 1e-12
                    && (libm::cos(w) - libm::cos(a)).abs() < 1e-12
            );
        }
    }
}
