//! Statics of a payload hanging from N agents by inextensible tethers, thesis 3.1.2,
//! (3.24)–(3.38).
//!
//! The payload is a rigid body of mass `m` with attachment points `p_i` given in its own frame,
//! relative to its centre of mass. At pose (position `c`, Z-Y-X orientation `R`) the attachment
//! points are, (3.24),
//!
//! ```text
//! p̃_i = c + R p_i
//! ```
//!
//! Tether i pulls on the payload with force `λ_i u_i`, `u_i = (x_i − p̃_i)/‖x_i − p̃_i‖`,
//! `λ_i ≥ 0`. Static equilibrium, (3.26)–(3.27), balances the wrench of the tethers against
//! gravity, moments taken about the centre of mass:
//!
//! ```text
//! W λ = −g_w,   W = [w₁ … w_N],   w_i = ⎡ u_i              ⎤,   g_w = ⎡ −m g e₃ ⎤
//!                                       ⎣ (p̃_i − c) × u_i ⎦          ⎣ 0       ⎦
//! ```
//!
//! The thesis normalises `w_i` by the tether length `l_i` and takes moments about the world
//! origin; on the tether-length constraint both are the same equilibrium. Its (3.30) writes the
//! constraint as `‖x_i − p̃_i‖ = l_i²` and (3.31) normalises `x_i`; this module uses
//! `‖x_i − p̃_i‖ = l_i` and `x̃_i = p̃_i + l_i (x_i − p̃_i)/‖x_i − p̃_i‖` (`docs/deviations.md`).
//!
//! Inverse kinematics works on the tether forces `f_i = λ_i u_i` directly: equilibrium is then
//! linear, `A f = b` with `A f = (Σ f_i, Σ (p̃_i − c) × f_i)` and `b = (m g e₃, 0)`, a
//! (3N − 6)-dimensional family (the infinitely many solutions the thesis mentions). Agents follow
//! from the forces as `x_i = p̃_i + l_i f_i/‖f_i‖`. See [`Payload::inverse_kinematics`].

use crate::rotation::zyx;
use nalgebra::{SMatrix, SVector, Vector3};

/// Largest number of agents for which tensions are computed (their non-negative least-squares
/// problem is solved exactly by enumerating the 2ᴺ supports).
pub const MAX_AGENTS: usize = 12;

/// Payload pose: position of the centre of mass and Z-Y-X Euler angles.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PayloadPose {
    /// Centre of mass in the world frame \[m\] (the translation T of (3.24)).
    pub position: Vector3<f64>,
    /// Roll φ about x \[rad\].
    pub roll: f64,
    /// Pitch θ about y \[rad\].
    pub pitch: f64,
    /// Yaw ψ about z \[rad\].
    pub yaw: f64,
}

impl PayloadPose {
    /// Level payload at `position`.
    pub fn level(position: Vector3<f64>) -> Self {
        Self {
            position,
            roll: 0.0,
            pitch: 0.0,
            yaw: 0.0,
        }
    }

    fn is_finite(&self) -> bool {
        self.position.iter().all(|v| v.is_finite())
            && self.roll.is_finite()
            && self.pitch.is_finite()
            && self.yaw.is_finite()
    }
}

/// Why a payload computation failed.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum PayloadError {
    /// An input is NaN or infinite.
    #[error("payload input `{what}` is not finite")]
    NotFinite {
        /// Which input.
        what: &'static str,
    },
    /// The payload mass is not positive.
    #[error("payload mass must be positive, got {mass}")]
    InvalidMass {
        /// The mass given.
        mass: f64,
    },
    /// A tether length is not positive.
    #[error("tether {index} length must be positive, got {length}")]
    InvalidTetherLength {
        /// Which tether.
        index: usize,
        /// The length given.
        length: f64,
    },
    /// Too few or too many agents.
    #[error("payload needs 3 to {MAX_AGENTS} agents, got {agents}")]
    AgentCount {
        /// Number of agents.
        agents: usize,
    },
    /// The attachment points are collinear or an agent sits on its attachment point: the
    /// tethers cannot balance every wrench.
    #[error("degenerate geometry: attachment points collinear or an agent on its attachment point")]
    DegenerateGeometry,
    /// No tensions λ ≥ 0 balance gravity at these agent positions.
    #[error("no static equilibrium: residual {residual:.3e} (N and N m) exceeds the tolerance")]
    NoEquilibrium {
        /// Smallest residual ‖Wλ + g_w‖ over λ ≥ 0.
        residual: f64,
        /// The least-squares tensions, for inspection.
        best_tensions_sum: f64,
    },
    /// An agent cannot reach the requested altitude on its tether (3.35).
    #[error(
        "agent {agent} cannot be at altitude {altitude} m: its attachment point is at {attachment_z} m with a {length} m tether"
    )]
    AltitudeUnreachable {
        /// Which agent.
        agent: usize,
        /// Requested altitude.
        altitude: f64,
        /// Height of its attachment point.
        attachment_z: f64,
        /// Its tether length.
        length: f64,
    },
    /// A tether would have to push (its force points down or vanishes).
    #[error("tether {agent} would have to push: no hanging equilibrium with these constraints")]
    Slack {
        /// Which tether.
        agent: usize,
    },
    /// The Newton iteration for the altitude constraint did not converge.
    #[error("inverse kinematics did not converge: altitude residual {residual:.3e} m")]
    NotConverged {
        /// Remaining altitude error.
        residual: f64,
    },
    /// A solution exists but violates one of the limits (3.32)–(3.34).
    #[error("configuration violates {constraint:?}: {value} > {limit}")]
    ConstraintViolated {
        /// Which limit.
        constraint: IkConstraint,
        /// The configuration's value.
        value: f64,
        /// The limit.
        limit: f64,
    },
}

/// The limits of (3.32)–(3.34).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IkConstraint {
    /// (3.32): max λ − min λ.
    TensionSpread,
    /// (3.33): largest tension.
    TensionMax,
    /// (3.34): max z − min z of the agents.
    AltitudeSpread,
}

/// Requests and limits for [`Payload::inverse_kinematics`]; `None` means "no limit".
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct IkLimits {
    /// Put every agent at this altitude (3.35) with spread zero (3.34). Without it, the tethers
    /// are as close to vertical with equal shares as equilibrium allows.
    pub altitude: Option<f64>,
    /// (3.32): `max λ − min λ < λ_lim` \[N\].
    pub tension_spread_max: Option<f64>,
    /// (3.33): `λ_i ≤ λ_max` \[N\]; the thesis uses `m g / 2`.
    pub tension_max: Option<f64>,
    /// (3.34): `max z − min z < limit` \[m\].
    pub altitude_spread_max: Option<f64>,
}

/// Tensions that hold the payload at given agent positions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Equilibrium<const N: usize> {
    /// λ_i ≥ 0 \[N\].
    pub tensions: [f64; N],
    /// ‖Wλ + g_w‖ (forces in N, moments in N m).
    pub residual: f64,
}

/// Agent positions that hold the payload at a pose, with their tensions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Configuration<const N: usize> {
    /// Agent (tether end) positions x̃_i in the world frame \[m\].
    pub agents: [Vector3<f64>; N],
    /// Tether tensions λ_i \[N\].
    pub tensions: [f64; N],
    /// Equilibrium residual ‖Wλ + g_w‖.
    pub residual: f64,
}

impl<const N: usize> Configuration<N> {
    /// Horizontal (x-y) distance between agents `i` and `j`: the formation distance the
    /// planner keeps between them.
    pub fn horizontal_distance(&self, i: usize, j: usize) -> f64 {
        let d = self.agents[i] - self.agents[j];
        libm::hypot(d.x, d.y)
    }
}

/// A rigid payload hanging from N tethers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Payload<const N: usize> {
    /// Mass \[kg\].
    pub mass: f64,
    /// Attachment points p_i in the payload frame, relative to the centre of mass \[m\].
    pub attachments: [Vector3<f64>; N],
    /// Tether lengths l_i \[m\].
    pub tether_lengths: [f64; N],
}

impl Payload<3> {
    /// The thesis' example (3.1.2): 1 kg triangular plate, attachment points
    /// (−1.7321, −1, 0), (1.7321, −1, 0), (0, 2, 0), 1 m tethers.
    pub fn thesis_triangle() -> Self {
        Self {
            mass: 1.0,
            attachments: [
                Vector3::new(-1.7321, -1.0, 0.0),
                Vector3::new(1.7321, -1.0, 0.0),
                Vector3::new(0.0, 2.0, 0.0),
            ],
            tether_lengths: [1.0; 3],
        }
    }
}

impl<const N: usize> Payload<N> {
    /// A validated payload.
    pub fn new(
        mass: f64,
        attachments: [Vector3<f64>; N],
        tether_lengths: [f64; N],
    ) -> Result<Self, PayloadError> {
        let payload = Self {
            mass,
            attachments,
            tether_lengths,
        };
        payload.validate()?;
        Ok(payload)
    }

    /// Checks agent count, finiteness, mass and tether lengths.
    pub fn validate(&self) -> Result<(), PayloadError> {
        if !(3..=MAX_AGENTS).contains(&N) {
            return Err(PayloadError::AgentCount { agents: N });
        }
        if !self.mass.is_finite() {
            return Err(PayloadError::NotFinite { what: "mass" });
        }
        if self.mass <= 0.0 {
            return Err(PayloadError::InvalidMass { mass: self.mass });
        }
        if !self
            .attachments
            .iter()
            .all(|p| p.iter().all(|v| v.is_finite()))
        {
            return Err(PayloadError::NotFinite {
                what: "attachments",
            });
        }
        for (index, &length) in self.tether_lengths.iter().enumerate() {
            if !length.is_finite() {
                return Err(PayloadError::NotFinite {
                    what: "tether_lengths",
                });
            }
            if length <= 0.0 {
                return Err(PayloadError::InvalidTetherLength { index, length });
            }
        }
        Ok(())
    }

    /// Attachment points in the world frame at `pose`, (3.24): `p̃_i = c + R p_i`.
    pub fn attachment_points(&self, pose: &PayloadPose) -> [Vector3<f64>; N] {
        let r = zyx(pose.roll, pose.pitch, pose.yaw);
        core::array::from_fn(|i| pose.position + r * self.attachments[i])
    }

    /// Tensions that hold the payload at `pose` with the agents at `agents`; see [`tensions`].
    pub fn tensions(
        &self,
        pose: &PayloadPose,
        agents: &[Vector3<f64>; N],
        gravity: f64,
        tolerance: f64,
    ) -> Result<Equilibrium<N>, PayloadError> {
        self.validate()?;
        if !pose.is_finite() {
            return Err(PayloadError::NotFinite { what: "pose" });
        }
        tensions(
            &self.attachment_points(pose),
            agents,
            &pose.position,
            self.mass,
            gravity,
            tolerance,
        )
    }

    /// Agent positions that hold the payload at `pose`, (3.27)–(3.35).
    ///
    /// Starting from vertical tethers each carrying `m g / N`, the tether forces are projected
    /// onto the equilibrium set `A f = b` (the closest equilibrium in the least-squares sense;
    /// for a payload whose centre of mass is the centroid of its attachment points, this is the
    /// equal-tension configuration, 3.27 N per tether for 1 kg and three agents, whatever the
    /// orientation). With [`IkLimits::altitude`], a Newton iteration inside the equilibrium set
    /// then moves every agent to that altitude (3.35) by the least change of forces. The result
    /// is checked against the limits (3.32)–(3.34).
    pub fn inverse_kinematics(
        &self,
        pose: &PayloadPose,
        gravity: f64,
        limits: &IkLimits,
    ) -> Result<Configuration<N>, PayloadError> {
        self.validate()?;
        if !pose.is_finite() {
            return Err(PayloadError::NotFinite { what: "pose" });
        }
        if !(gravity.is_finite() && gravity > 0.0) {
            return Err(PayloadError::NotFinite { what: "gravity" });
        }
        let attach = self.attachment_points(pose);
        let lever: [Vector3<f64>; N] = core::array::from_fn(|i| attach[i] - pose.position);
        let eq = EquilibriumMap::new(&lever)?;
        let weight = self.mass * gravity;
        let mut target = SVector::<f64, 6>::zeros();
        target[2] = weight;

        // Closest equilibrium to equal vertical shares.
        let mut forces = SMatrix::<f64, 3, N>::zeros();
        for mut column in forces.column_iter_mut() {
            column[2] = weight / N as f64;
        }
        let correction = eq.apply_transpose(&eq.solve_gram(&(eq.apply(&forces) - target)));
        forces -= correction;

        if let Some(altitude) = limits.altitude {
            if !altitude.is_finite() {
                return Err(PayloadError::NotFinite { what: "altitude" });
            }
            for (agent, p) in attach.iter().enumerate() {
                let length = self.tether_lengths[agent];
                let rise = altitude - p.z;
                if !(rise > 0.0 && rise <= length) {
                    return Err(PayloadError::AltitudeUnreachable {
                        agent,
                        altitude,
                        attachment_z: p.z,
                        length,
                    });
                }
            }
            // Vertical tethers put every agent at its highest point, where the altitude has zero
            // gradient. Start Newton instead from tethers whose lines all meet in one point
            // P = c + h e₃ above the centre of mass: in moment balance for any tensions, since
            // every force acts through the vertical of c. On a tilted payload only such inward
            // leaning tethers can bring the agents to one altitude (the lower attachment points
            // need the steeper tethers). h is chosen by bisection for the requested mean altitude.
            let mean_altitude = |h: f64| -> f64 {
                let apex = pose.position + Vector3::z() * h;
                attach
                    .iter()
                    .zip(&self.tether_lengths)
                    .map(|(p, l)| p.z + l * (apex - p).normalize().z)
                    .sum::<f64>()
                    / N as f64
            };
            let (mut low, mut high) = (1e-6, 1e6);
            for _ in 0..200 {
                let mid = libm::sqrt(low * high);
                if mean_altitude(mid) < altitude {
                    low = mid
                } else {
                    high = mid
                }
            }
            let apex = pose.position + Vector3::z() * high;
            let mut seed = SMatrix::<f64, 3, N>::zeros();
            for (i, p) in attach.iter().enumerate() {
                let u = (apex - p).normalize();
                seed.set_column(i, &(u * (weight / N as f64 / u.z.max(1e-3))));
            }
            let seed = seed - eq.apply_transpose(&eq.solve_gram(&(eq.apply(&seed) - target)));
            forces = self.solve_altitude(&eq, &attach, seed, altitude)?;
        }

        let mut agents = [Vector3::zeros(); N];
        let mut tension = [0.0; N];
        for i in 0..N {
            let f = forces.column(i).into_owned();
            let magnitude = f.norm();
            if !(magnitude > 1e-9 * weight && f.z > 0.0) {
                return Err(PayloadError::Slack { agent: i });
            }
            agents[i] = attach[i] + f * (self.tether_lengths[i] / magnitude);
            tension[i] = magnitude;
        }
        let residual = equilibrium_residual(
            &wrench_matrix(&attach, &agents, &pose.position)?,
            &tension,
            self.mass,
            gravity,
        );
        let configuration = Configuration {
            agents,
            tensions: tension,
            residual,
        };
        check_limits(&configuration, limits)?;
        Ok(configuration)
    }

    /// Newton iteration on `z_i(f) = p̃_i,z + l_i f_i,z / ‖f_i‖ = altitude`, with steps kept inside
    /// the equilibrium set (minimum-norm steps `Δ = P Jᵀ μ`, `J P Jᵀ μ = −c`).
    fn solve_altitude(
        &self,
        eq: &EquilibriumMap<N>,
        attach: &[Vector3<f64>; N],
        mut forces: SMatrix<f64, 3, N>,
        altitude: f64,
    ) -> Result<SMatrix<f64, 3, N>, PayloadError> {
        let lengths = self.tether_lengths;
        let residual_of = |f: &SMatrix<f64, 3, N>| -> Option<SVector<f64, N>> {
            let mut c = SVector::<f64, N>::zeros();
            for i in 0..N {
                let column = f.column(i);
                let norm = column.norm();
                if !(norm > 0.0) || column[2] <= 0.0 {
                    return None;
                }
                c[i] = attach[i].z + lengths[i] * column[2] / norm - altitude;
            }
            Some(c)
        };
        let mut c = residual_of(&forces).ok_or(PayloadError::Slack { agent: 0 })?;
        for _ in 0..100 {
            if c.amax() < 1e-13 {
                return Ok(forces);
            }
            // Gradient of z_i with respect to f_i: l_i (e₃/‖f‖ − f_z f/‖f‖³).
            let mut grad = SMatrix::<f64, 3, N>::zeros();
            for (i, length) in lengths.iter().enumerate() {
                let f = forces.column(i).into_owned();
                let norm = f.norm();
                let mut g = f * (-f.z / (norm * norm * norm));
                g.z += 1.0 / norm;
                grad.set_column(i, &(g * *length));
            }
            let mut schur = SMatrix::<f64, N, N>::zeros();
            let mut directions = [SMatrix::<f64, 3, N>::zeros(); N];
            for j in 0..N {
                let mut unit = SMatrix::<f64, 3, N>::zeros();
                unit.set_column(j, &grad.column(j));
                let projected = eq.project_null(&unit);
                for i in 0..N {
                    schur[(i, j)] = grad.column(i).dot(&projected.column(i));
                }
                directions[j] = projected;
            }
            // J P Jᵀ is symmetric positive definite while the altitude constraints are independent.
            let mu = schur
                .cholesky()
                .ok_or(PayloadError::DegenerateGeometry)?
                .solve(&(-c));
            let mut step = SMatrix::<f64, 3, N>::zeros();
            for j in 0..N {
                step += directions[j] * mu[j];
            }
            let mut alpha = 1.0;
            let mut accepted = false;
            for _ in 0..30 {
                let trial = forces + step * alpha;
                if let Some(ct) = residual_of(&trial)
                    && ct.norm() < c.norm()
                {
                    forces = trial;
                    c = ct;
                    accepted = true;
                    break;
                }
                alpha *= 0.5;
            }
            if !accepted {
                break;
            }
        }
        if c.amax() < 1e-9 {
            Ok(forces)
        } else {
            Err(PayloadError::NotConverged { residual: c.amax() })
        }
    }
}

/// The linear equilibrium map on tether forces, `A f = (Σ f_i, Σ r_i × f_i)`, with the Cholesky
/// factor of its Gram matrix `A Aᵀ` (6×6, invertible unless the lever arms are collinear).
struct EquilibriumMap<const N: usize> {
    lever: [Vector3<f64>; N],
    gram: nalgebra::Cholesky<f64, nalgebra::Const<6>>,
}

impl<const N: usize> EquilibriumMap<N> {
    fn new(lever: &[Vector3<f64>; N]) -> Result<Self, PayloadError> {
        let mut map = SMatrix::<f64, 6, 6>::zeros();
        let partial = Self {
            lever: *lever,
            gram: nalgebra::Cholesky::new_unchecked(SMatrix::identity()),
        };
        for k in 0..6 {
            let mut e = SVector::<f64, 6>::zeros();
            e[k] = 1.0;
            map.set_column(k, &partial.apply(&partial.apply_transpose(&e)));
        }
        // Relative pivot check: collinear lever arms leave a (near-)zero eigenvalue.
        let scale = map.diagonal().amax();
        let gram = map.cholesky().ok_or(PayloadError::DegenerateGeometry)?;
        let smallest_pivot = gram
            .l_dirty()
            .diagonal()
            .iter()
            .fold(f64::INFINITY, |a, &b| a.min(b.abs()));
        if !(smallest_pivot * smallest_pivot > 1e-12 * scale) {
            return Err(PayloadError::DegenerateGeometry);
        }
        Ok(Self {
            lever: *lever,
            gram,
        })
    }

    fn apply(&self, f: &SMatrix<f64, 3, N>) -> SVector<f64, 6> {
        let mut out = SVector::<f64, 6>::zeros();
        for i in 0..N {
            let fi = f.column(i).into_owned();
            let m = self.lever[i].cross(&fi);
            for k in 0..3 {
                out[k] += fi[k];
                out[3 + k] += m[k];
            }
        }
        out
    }

    /// `Aᵀ y`: column i is `y_f + y_m × r_i`.
    fn apply_transpose(&self, y: &SVector<f64, 6>) -> SMatrix<f64, 3, N> {
        let yf = Vector3::new(y[0], y[1], y[2]);
        let ym = Vector3::new(y[3], y[4], y[5]);
        let mut out = SMatrix::<f64, 3, N>::zeros();
        for i in 0..N {
            out.set_column(i, &(yf + ym.cross(&self.lever[i])));
        }
        out
    }

    fn solve_gram(&self, rhs: &SVector<f64, 6>) -> SVector<f64, 6> {
        self.gram.solve(rhs)
    }

    /// Projection onto the null space of `A`: `v − Aᵀ (A Aᵀ)⁻¹ A v`.
    fn project_null(&self, v: &SMatrix<f64, 3, N>) -> SMatrix<f64, 3, N> {
        v - self.apply_transpose(&self.solve_gram(&self.apply(v)))
    }
}

/// Wrench matrix W of (3.26)–(3.27) for attachment points `attach` (world), agents at `agents`
/// and moments about `com`: column i is `[u_i; (p̃_i − com) × u_i]`.
pub fn wrench_matrix<const N: usize>(
    attach: &[Vector3<f64>; N],
    agents: &[Vector3<f64>; N],
    com: &Vector3<f64>,
) -> Result<SMatrix<f64, 6, N>, PayloadError> {
    let mut w = SMatrix::<f64, 6, N>::zeros();
    for i in 0..N {
        let d = agents[i] - attach[i];
        let norm = d.norm();
        if !(norm > 1e-12) {
            return Err(PayloadError::DegenerateGeometry);
        }
        let u = d / norm;
        let m = (attach[i] - com).cross(&u);
        for k in 0..3 {
            w[(k, i)] = u[k];
            w[(3 + k, i)] = m[k];
        }
    }
    Ok(w)
}

/// Gravity wrench g_w of (3.26) about the centre of mass: `[0, 0, −m g, 0, 0, 0]`.
pub fn gravity_wrench(mass: f64, gravity: f64) -> SVector<f64, 6> {
    let mut g = SVector::<f64, 6>::zeros();
    g[2] = -mass * gravity;
    g
}

/// `‖W λ + g_w‖`.
pub fn equilibrium_residual<const N: usize>(
    w: &SMatrix<f64, 6, N>,
    tensions: &[f64; N],
    mass: f64,
    gravity: f64,
) -> f64 {
    (w * SVector::<f64, N>::from_column_slice(tensions) + gravity_wrench(mass, gravity)).norm()
}

/// Tensions λ ≥ 0 minimising `‖W λ + g_w‖` (3.27) for agents at `agents`, attachment points
/// `attach` and centre of mass `com`, all in the world frame.
///
/// Solved exactly as a non-negative least-squares problem (the minimiser is the unconstrained
/// least-squares solution on its own support, so every support is tried). Returns
/// [`PayloadError::NoEquilibrium`] when the best residual exceeds `tolerance · m g`.
pub fn tensions<const N: usize>(
    attach: &[Vector3<f64>; N],
    agents: &[Vector3<f64>; N],
    com: &Vector3<f64>,
    mass: f64,
    gravity: f64,
    tolerance: f64,
) -> Result<Equilibrium<N>, PayloadError> {
    if !(3..=MAX_AGENTS).contains(&N) {
        return Err(PayloadError::AgentCount { agents: N });
    }
    let finite = |v: &[Vector3<f64>; N]| v.iter().all(|p| p.iter().all(|x| x.is_finite()));
    if !finite(attach) {
        return Err(PayloadError::NotFinite {
            what: "attachments",
        });
    }
    if !finite(agents) {
        return Err(PayloadError::NotFinite { what: "agents" });
    }
    if !com.iter().all(|x| x.is_finite()) {
        return Err(PayloadError::NotFinite {
            what: "centre of mass",
        });
    }
    if !(mass.is_finite() && gravity.is_finite() && tolerance.is_finite()) {
        return Err(PayloadError::NotFinite {
            what: "mass, gravity or tolerance",
        });
    }
    if mass <= 0.0 {
        return Err(PayloadError::InvalidMass { mass });
    }
    let w = wrench_matrix(attach, agents, com)?;
    let g = gravity_wrench(mass, gravity);
    let normal = w.transpose() * w;
    let rhs = -(w.transpose() * g);
    // The empty support (all tethers slack) is a candidate too.
    let mut best: Option<([f64; N], f64)> = Some(([0.0; N], g.norm()));
    for support in 1u32..(1u32 << N) {
        let mut m = SMatrix::<f64, N, N>::identity();
        let mut b = SVector::<f64, N>::zeros();
        for i in 0..N {
            if support & (1 << i) == 0 {
                continue;
            }
            b[i] = rhs[i];
            for j in 0..N {
                if support & (1 << j) != 0 {
                    m[(i, j)] = normal[(i, j)];
                }
            }
        }
        let Some(chol) = m.cholesky() else { continue };
        let lambda = chol.solve(&b);
        if lambda.iter().any(|&l| !(l >= -1e-12)) {
            continue;
        }
        let lambda: [f64; N] = core::array::from_fn(|i| lambda[i].max(0.0));
        let residual = equilibrium_residual(&w, &lambda, mass, gravity);
        if best.is_none_or(|(_, r)| residual < r) {
            best = Some((lambda, residual));
        }
    }
    let Some((lambda, residual)) = best else {
        return Err(PayloadError::DegenerateGeometry);
    };
    // A tension of zero on every tether holds nothing.
    if residual > tolerance * mass * gravity {
        return Err(PayloadError::NoEquilibrium {
            residual,
            best_tensions_sum: lambda.iter().sum(),
        });
    }
    Ok(Equilibrium {
        tensions: lambda,
        residual,
    })
}

/// Force a tether of tension `tension` exerts on the agent at `agent` attached at `attachment`,
/// (3.36): `D = λ (p̃ − x)/‖p̃ − x‖`. Zero when the two points coincide.
pub fn tether_force_on_agent(
    agent: &Vector3<f64>,
    attachment: &Vector3<f64>,
    tension: f64,
) -> Vector3<f64> {
    let d = attachment - agent;
    let norm = d.norm();
    if norm > 1e-12 && tension.is_finite() {
        d * (tension / norm)
    } else {
        Vector3::zeros()
    }
}

fn check_limits<const N: usize>(
    c: &Configuration<N>,
    limits: &IkLimits,
) -> Result<(), PayloadError> {
    let spread = |values: &mut dyn Iterator<Item = f64>| {
        let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
        (hi - lo, hi)
    };
    let (tension_spread, tension_max) = spread(&mut c.tensions.iter().copied());
    let (altitude_spread, _) = spread(&mut c.agents.iter().map(|p| p.z));
    let checks = [
        (
            IkConstraint::TensionSpread,
            limits.tension_spread_max,
            tension_spread,
            true,
        ),
        (
            IkConstraint::TensionMax,
            limits.tension_max,
            tension_max,
            false,
        ),
        (
            IkConstraint::AltitudeSpread,
            limits.altitude_spread_max,
            altitude_spread,
            true,
        ),
    ];
    for (constraint, limit, value, strict) in checks {
        // (3.32) and (3.34) are strict inequalities, (3.33) is not.
        if let Some(limit) = limit
            && (value > limit || (strict && value >= limit))
        {
            return Err(PayloadError::ConstraintViolated {
                constraint,
                value,
                limit,
            });
        }
    }
    Ok(())
}
