//! The payload as the mission describes it (thesis 3.1.2): its mass, attachment points and
//! tethers ([`PayloadBody`]), and the statics every vehicle's plan comes from: the inverse
//! kinematics (3.27)–(3.35) and the static tensions. The rigid body the world flies is
//! `sim::payload`'s.

use model::payload::PayloadPose;
use nalgebra::{Matrix3, Vector3};

/// Rapier solver substeps per plant step chosen by the validation (`docs/deviations.md` S7):
/// the default of a scenario's `[payload] solver_iterations`, read by the world.
pub const DEFAULT_SOLVER_ITERATIONS: usize = 4;

/// The time constant \[s\] of the mean of the true tether pull that the named oracle mode
/// (`[payload] oracle = true`) feeds forward: the observer's on estimates
/// (`vehicle::ObserverSettings::fast_feedforward_time_constant`). Fed forward at once, the
/// swing's pull pumps the plate's pendulum mode (2 s period on 1 m tethers) under the `flight`
/// profile's soft position loop: the truth-fed flagship ended 0.36 m short, worse than on
/// estimates (`docs/deviations.md` T7, T11).
pub const ORACLE_TETHER_MEAN_TIME_CONSTANT: f64 = 10.0;

/// Physical description of a payload and its tethers (validated by [`PayloadBody::new`]).
#[derive(Clone, Debug, PartialEq)]
pub struct PayloadBody {
    /// Mass \[kg\].
    pub mass: f64,
    /// Attachment points p_i in the payload frame, relative to the centre of mass \[m\]; tether i
    /// goes to vehicle i.
    pub attachments: Vec<Vector3<f64>>,
    /// Tether lengths l_i \[m\].
    pub tether_lengths: Vec<f64>,
    /// Inertia tensor about the centre of mass, payload frame \[kg m²\].
    pub inertia: Matrix3<f64>,
}

impl PayloadBody {
    /// A payload of `mass` with `attachments` and `tether_lengths`; `inertia` defaults to the
    /// thin triangular plate through three attachment points, (m/12) Σ (‖p_i‖² I − p_i p_iᵀ)
    /// (exact for a uniform lamina whose centroid is the origin), or to point masses m/N at the
    /// attachment points for other N.
    pub fn new(
        mass: f64,
        attachments: Vec<Vector3<f64>>,
        tether_lengths: Vec<f64>,
        inertia: Option<Matrix3<f64>>,
    ) -> Result<Self, String> {
        if !(mass.is_finite() && mass > 0.0) {
            return Err(format!("mass must be finite and > 0 (is {mass})"));
        }
        if attachments.len() < 3 {
            return Err(format!(
                "needs at least 3 attachment points (has {})",
                attachments.len()
            ));
        }
        if tether_lengths.len() != attachments.len() {
            return Err(format!(
                "{} tether lengths for {} attachment points",
                tether_lengths.len(),
                attachments.len()
            ));
        }
        if let Some((i, _)) = attachments
            .iter()
            .enumerate()
            .find(|(_, p)| !p.iter().all(|v| v.is_finite()))
        {
            return Err(format!("attachment {i} is not finite"));
        }
        if let Some((i, l)) = tether_lengths
            .iter()
            .enumerate()
            .find(|(_, l)| !(l.is_finite() && **l > 0.0))
        {
            return Err(format!("tether {i} length must be finite and > 0 (is {l})"));
        }
        let inertia = match inertia {
            Some(j) => j,
            None => {
                let n = attachments.len() as f64;
                let weight = if attachments.len() == 3 {
                    mass / 12.0
                } else {
                    mass / n
                };
                attachments.iter().fold(Matrix3::zeros(), |acc, p| {
                    acc + (Matrix3::identity() * p.norm_squared() - p * p.transpose()) * weight
                })
            }
        };
        let symmetric = (inertia - inertia.transpose()).abs().max() <= 1e-12 * inertia.abs().max();
        let eigen = inertia.symmetric_eigen();
        if !inertia.iter().all(|v| v.is_finite())
            || !symmetric
            || eigen.eigenvalues.iter().any(|&e| e <= 0.0)
        {
            return Err(format!(
                "inertia must be symmetric positive definite (eigenvalues {:?})",
                eigen.eigenvalues.as_slice()
            ));
        }
        Ok(Self {
            mass,
            attachments,
            tether_lengths,
            inertia,
        })
    }

    /// The thesis' example: 1 kg plate, attachment points (−1.7321, −1, 0), (1.7321, −1, 0),
    /// (0, 2, 0), 1 m tethers.
    pub fn thesis_triangle() -> Self {
        let p = model::payload::Payload::thesis_triangle();
        Self::new(
            p.mass,
            p.attachments.to_vec(),
            p.tether_lengths.to_vec(),
            None,
        )
        .expect("the thesis payload is valid")
    }

    /// Number of tethers.
    pub fn tethers(&self) -> usize {
        self.attachments.len()
    }

    /// Attachment points in the world frame at `pose` (3.24).
    pub fn attachment_points(&self, pose: &PayloadPose) -> Vec<Vector3<f64>> {
        let r = model::rotation::zyx(pose.roll, pose.pitch, pose.yaw);
        self.attachments
            .iter()
            .map(|p| pose.position + r * p)
            .collect()
    }
}

/// Calls the const-generic `$f::<N>(args)` of [`model::payload`]'s statics for the run-time
/// tether count `n` (3 to 8), or `$other(n)` outside that range.
macro_rules! with_tether_count {
    ($n:expr, $f:ident($($arg:expr),*), $other:expr) => {
        match $n {
            3 => $f::<3>($($arg),*),
            4 => $f::<4>($($arg),*),
            5 => $f::<5>($($arg),*),
            6 => $f::<6>($($arg),*),
            7 => $f::<7>($($arg),*),
            8 => $f::<8>($($arg),*),
            n => ($other)(n),
        }
    };
}

/// Agent positions that hold the payload at `pose`, with their tensions: [`model::payload`]'s
/// inverse kinematics (3.27)–(3.35) for N = 3 … 8 tethers (tether i to agent i).
pub fn inverse_kinematics(
    body: &PayloadBody,
    pose: &PayloadPose,
    gravity: f64,
) -> Result<(Vec<Vector3<f64>>, Vec<f64>), String> {
    fn solve<const N: usize>(
        body: &PayloadBody,
        pose: &PayloadPose,
        gravity: f64,
    ) -> Result<(Vec<Vector3<f64>>, Vec<f64>), String> {
        let payload = model::payload::Payload::<N>::new(
            body.mass,
            core::array::from_fn(|i| body.attachments[i]),
            core::array::from_fn(|i| body.tether_lengths[i]),
        )
        .map_err(|e| e.to_string())?;
        let c = payload
            .inverse_kinematics(pose, gravity, &model::payload::IkLimits::default())
            .map_err(|e| e.to_string())?;
        Ok((c.agents.to_vec(), c.tensions.to_vec()))
    }
    with_tether_count!(body.tethers(), solve(body, pose, gravity), |n| Err(
        format!("inverse kinematics is built for 3 to 8 tethers (has {n})")
    ))
}

/// Static tether tensions holding the payload at `pose` with the agents at `agents`, by
/// [`model::payload::tensions`] (non-negative least squares on (3.27)); zeros when no
/// equilibrium holds there (a payload that will swing or fall from its start).
pub fn static_tensions(
    body: &PayloadBody,
    pose: &PayloadPose,
    agents: &[Vector3<f64>],
    gravity: f64,
) -> Vec<f64> {
    fn solve<const N: usize>(
        body: &PayloadBody,
        pose: &PayloadPose,
        agents: &[Vector3<f64>],
        gravity: f64,
    ) -> Vec<f64> {
        let attach = body.attachment_points(pose);
        model::payload::tensions::<N>(
            &core::array::from_fn(|i| attach[i]),
            &core::array::from_fn(|i| agents[i]),
            &pose.position,
            body.mass,
            gravity,
            1e-3,
        )
        .map_or_else(|_| vec![0.0; N], |e| e.tensions.to_vec())
    }
    with_tether_count!(body.tethers(), solve(body, pose, agents, gravity), |n| {
        vec![0.0; n]
    })
}
