//! The hanging payload as a rigid body in rapier3d (thesis 3.1.2 and future-work item 2 of
//! chapter 6: the thesis studied only its statics).
//!
//! The payload is one dynamic rigid body of mass `m` and principal inertia `J` with attachment
//! points `p_i` (payload frame, relative to the centre of mass). Each agent is a
//! position-driven kinematic body; tether i is a rapier [`RopeJoint`]: a pull-only distance
//! limit `‖x_i − p̃_i‖ ≤ l_i` between agent i's centre and attachment point `p̃_i = c + R p_i`
//! (3.24). There are no colliders: tethers do not touch each other or the payload.
//!
//! # Two-way coupling
//!
//! Per plant step of length h (the runner's):
//! 1. every vehicle is integrated over h with the tether force of the previous payload step
//!    added to its external force, the D of (3.1) mapped from the tension by (3.36):
//!    `D_i = λ_i (p̃_i − x_i)/‖p̃_i − x_i‖`;
//! 2. the anchors are moved to the vehicles' new positions (kinematic targets, so rapier sees
//!    their velocities) and the payload is stepped over h;
//! 3. the tension of each tether is read from its joint impulse: rapier's solver splits a
//!    step into `solver_iterations` substeps and writes back the impulse of the last one, so
//!    `λ_i = ‖impulse_i‖ / (h / solver_iterations)`.
//!
//! The one-step lag of the coupling (2.5 ms at 400 Hz) is far below the vehicles' and the
//! pendulum's time constants. The integration parameters are justified by the validation
//! tests (static tensions against the statics of [`model::payload`], Newton's second law on
//! the payload, energy of a free swing): see `docs/deviations.md` (S6–S8).

use model::payload::PayloadPose;
use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use rapier3d_f64::math::{Rotation as DQuat, Vector as DVec3};
use rapier3d_f64::prelude::{
    ImpulseJointHandle, IntegrationParameters, MassProperties, PhysicsWorld, RigidBodyBuilder,
    RigidBodyHandle, RopeJointBuilder,
};

pub use mission::payload::{
    DEFAULT_SOLVER_ITERATIONS, PayloadBody, inverse_kinematics, static_tensions,
};

/// Tension below which a tether counts as slack \[N\].
pub const SLACK_TENSION: f64 = 1e-3;

/// Pose and velocity of the payload at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PayloadState {
    /// Centre of mass \[m\].
    pub position: Vector3<f64>,
    /// Orientation (payload frame to world).
    pub orientation: UnitQuaternion<f64>,
    /// Velocity of the centre of mass \[m/s\].
    pub velocity: Vector3<f64>,
    /// Angular velocity, world frame \[rad/s\].
    pub angular_velocity: Vector3<f64>,
}

impl PayloadState {
    /// Z-Y-X Euler angles (roll, pitch, yaw) of the orientation \[rad\].
    pub fn euler(&self) -> (f64, f64, f64) {
        self.orientation.euler_angles()
    }

    /// The pose as [`PayloadPose`].
    pub fn pose(&self) -> PayloadPose {
        let (roll, pitch, yaw) = self.euler();
        PayloadPose {
            position: self.position,
            roll,
            pitch,
            yaw,
        }
    }
}

/// Orientation of a [`PayloadPose`] as a quaternion (Z-Y-X, as [`model::rotation::zyx`]).
pub fn pose_orientation(pose: &PayloadPose) -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(model::rotation::zyx(
        pose.roll, pose.pitch, pose.yaw,
    )))
}

fn dvec(v: &Vector3<f64>) -> DVec3 {
    DVec3::new(v.x, v.y, v.z)
}

fn vec3(v: DVec3) -> Vector3<f64> {
    Vector3::new(v.x, v.y, v.z)
}

/// The payload world: the rigid body, one kinematic anchor per vehicle, the rope joints.
pub struct PayloadWorld {
    body: PayloadBody,
    world: PhysicsWorld,
    payload: RigidBodyHandle,
    anchors: Vec<RigidBodyHandle>,
    joints: Vec<ImpulseJointHandle>,
    gravity: f64,
    substep: f64,
    tensions: Vec<f64>,
    /// Tether ends at the agents after the last step (world frame).
    agents: Vec<Vector3<f64>>,
}

impl PayloadWorld {
    /// A world with the payload at rest at `pose`, its tethers to the vehicles at `agents`
    /// (world frame, vehicle i holds tether i), gravity `gravity` along −z, stepped by `dt`
    /// with `solver_iterations` substeps. Errors name what is inconsistent: an agent farther
    /// from its attachment point than its tether is long (the tether would have to stretch).
    pub fn new(
        body: PayloadBody,
        pose: &PayloadPose,
        agents: &[Vector3<f64>],
        gravity: f64,
        dt: f64,
        solver_iterations: usize,
    ) -> Result<Self, String> {
        if agents.len() != body.tethers() {
            return Err(format!(
                "{} tethers for {} vehicles",
                body.tethers(),
                agents.len()
            ));
        }
        if !(dt.is_finite() && dt > 0.0) || solver_iterations == 0 {
            return Err(format!(
                "step {dt} s with {solver_iterations} solver iterations: both must be > 0"
            ));
        }
        let attach = body.attachment_points(pose);
        for (i, (agent, p)) in agents.iter().zip(&attach).enumerate() {
            let distance = (agent - p).norm();
            let length = body.tether_lengths[i];
            if distance > length * (1.0 + 1e-3) {
                return Err(format!(
                    "tether {i} is {length} m long but vehicle {i} is {distance:.4} m from its attachment point: \
                     the tether is shorter than the geometry needs"
                ));
            }
        }
        let mut world = PhysicsWorld::new();
        world.gravity = DVec3::new(0.0, 0.0, -gravity);
        world.integration_parameters = IntegrationParameters {
            dt,
            num_solver_iterations: solver_iterations,
            ..IntegrationParameters::default()
        };
        let eigen = body.inertia.symmetric_eigen();
        let frame = UnitQuaternion::from_matrix(&eigen.eigenvectors);
        let q = pose_orientation(pose);
        let payload = world.insert_body(
            RigidBodyBuilder::dynamic()
                .translation(dvec(&pose.position))
                .rotation(DVec3::ZERO)
                .additional_mass_properties(MassProperties::with_principal_inertia_frame(
                    DVec3::ZERO,
                    body.mass,
                    dvec(&eigen.eigenvalues),
                    DQuat::from_xyzw(frame.i, frame.j, frame.k, frame.w),
                ))
                .can_sleep(false),
        );
        if let Some(rb) = world.bodies.get_mut(payload) {
            rb.set_rotation(DQuat::from_xyzw(q.i, q.j, q.k, q.w), true);
        }
        let mut anchors = Vec::with_capacity(agents.len());
        let mut joints = Vec::with_capacity(agents.len());
        for (i, agent) in agents.iter().enumerate() {
            let anchor = world.insert_body(
                RigidBodyBuilder::kinematic_position_based()
                    .translation(dvec(agent))
                    .can_sleep(false),
            );
            let rope = RopeJointBuilder::new(body.tether_lengths[i])
                .local_anchor1(DVec3::ZERO)
                .local_anchor2(dvec(&body.attachments[i]))
                .build();
            let joint = world.impulse_joints.insert(anchor, payload, rope, true);
            anchors.push(anchor);
            joints.push(joint);
        }
        let tensions = static_tensions(&body, pose, agents, gravity);
        Ok(Self {
            tensions,
            agents: agents.to_vec(),
            body,
            world,
            payload,
            anchors,
            joints,
            gravity,
            substep: dt / solver_iterations as f64,
        })
    }

    /// The payload's description.
    pub fn body(&self) -> &PayloadBody {
        &self.body
    }

    /// Moves the anchors to `agents` (their positions at the end of the step) and advances the
    /// payload by one step; then reads the tensions. Agents given as non-finite are held where
    /// they were.
    pub fn step(&mut self, agents: &[Vector3<f64>]) {
        for (i, (&handle, agent)) in self.anchors.iter().zip(agents).enumerate() {
            if agent.iter().all(|v| v.is_finite()) {
                self.agents[i] = *agent;
            }
            if let Some(rb) = self.world.bodies.get_mut(handle) {
                rb.set_next_kinematic_translation(dvec(&self.agents[i]));
            }
        }
        self.world.step();
        for (tension, &joint) in self.tensions.iter_mut().zip(&self.joints) {
            *tension = self
                .world
                .impulse_joints
                .get(joint)
                // The rope is a limit on its coupled linear axes: its impulse is the limit's.
                .map(|j| {
                    j.data.limits[..3]
                        .iter()
                        .map(|l| l.impulse.abs())
                        .sum::<f64>()
                        / self.substep
                })
                .filter(|t| t.is_finite())
                .unwrap_or(0.0);
        }
    }

    /// Tether tensions λ_i after the last step \[N\] (0 when slack); before the first step,
    /// the static tensions of the initial configuration ([`static_tensions`]).
    pub fn tensions(&self) -> &[f64] {
        &self.tensions
    }

    /// The payload's pose and velocities now.
    pub fn state(&self) -> PayloadState {
        let rb = &self.world.bodies[self.payload];
        let pose = rb.position();
        let q = pose.rotation;
        PayloadState {
            position: vec3(pose.translation),
            orientation: UnitQuaternion::new_normalize(nalgebra::Quaternion::new(
                q.w, q.x, q.y, q.z,
            )),
            velocity: vec3(rb.linvel()),
            angular_velocity: vec3(rb.angvel()),
        }
    }

    /// Attachment points in the world frame now.
    pub fn attachment_points(&self) -> Vec<Vector3<f64>> {
        let s = self.state();
        self.body
            .attachments
            .iter()
            .map(|p| s.position + s.orientation * p)
            .collect()
    }

    /// Tether ends at the agents (where the anchors were put last).
    pub fn agents(&self) -> &[Vector3<f64>] {
        &self.agents
    }

    /// Force of each tether on its agent, (3.36): `λ_i (p̃_i − x_i)/‖p̃_i − x_i‖` \[N\].
    pub fn forces_on_agents(&self) -> Vec<Vector3<f64>> {
        let mut forces = vec![Vector3::zeros(); self.agents.len()];
        self.forces_on_agents_into(&mut forces);
        forces
    }

    /// [`PayloadWorld::forces_on_agents`] into `out` (one entry per tether; extra entries are
    /// left alone), without allocating: the runner calls it every plant step.
    pub fn forces_on_agents_into(&self, out: &mut [Vector3<f64>]) {
        let s = self.state();
        for (((force, p), x), &t) in out
            .iter_mut()
            .zip(&self.body.attachments)
            .zip(&self.agents)
            .zip(&self.tensions)
        {
            let attachment = s.position + s.orientation * p;
            *force = model::payload::tether_force_on_agent(x, &attachment, t);
        }
    }

    /// Mechanical energy of the payload: ½ m v² + ½ ωᵀ J_w ω + m g z \[J\].
    pub fn energy(&self) -> f64 {
        let s = self.state();
        let r = s.orientation.to_rotation_matrix();
        let j_world = r.matrix() * self.body.inertia * r.matrix().transpose();
        0.5 * self.body.mass * s.velocity.norm_squared()
            + 0.5 * s.angular_velocity.dot(&(j_world * s.angular_velocity))
            + self.body.mass * self.gravity * s.position.z
    }

    /// Sets the payload's velocities (tests: start a swing).
    pub fn set_velocity(&mut self, velocity: &Vector3<f64>, angular_velocity: &Vector3<f64>) {
        if let Some(rb) = self.world.bodies.get_mut(self.payload) {
            rb.set_linvel(dvec(velocity), true);
            rb.set_angvel(dvec(angular_velocity), true);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const G: f64 = 9.81;

    fn hanging(solver_iterations: usize) -> PayloadWorld {
        let body = PayloadBody::thesis_triangle();
        let pose = PayloadPose::level(Vector3::new(0.0, 0.0, 1.0));
        let agents: Vec<_> = body
            .attachment_points(&pose)
            .iter()
            .map(|p| p + Vector3::new(0.0, 0.0, 1.0))
            .collect();
        PayloadWorld::new(body, &pose, &agents, G, 1.0 / 400.0, solver_iterations).unwrap()
    }

    #[test]
    fn the_thesis_plate_has_the_lamina_inertia() {
        let body = PayloadBody::thesis_triangle();
        // Equilateral lamina, circumradius R = 2: J = m diag(R²/8, R²/8, R²/4) = diag(0.5, 0.5, 1).
        let j = body.inertia;
        assert!((j[(0, 0)] - 0.5).abs() < 1e-4, "{j}");
        assert!((j[(1, 1)] - 0.5).abs() < 1e-4, "{j}");
        assert!((j[(2, 2)] - 1.0).abs() < 1e-4, "{j}");
    }

    #[test]
    fn a_payload_held_still_carries_its_weight_equally() {
        let mut world = hanging(DEFAULT_SOLVER_ITERATIONS);
        let agents = world.agents().to_vec();
        for _ in 0..800 {
            world.step(&agents);
        }
        for &t in world.tensions() {
            assert!(
                (t - G / 3.0).abs() < 0.02 * G / 3.0,
                "{:?}",
                world.tensions()
            );
        }
        let s = world.state();
        assert!(
            (s.position - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-3,
            "{s:?}"
        );
    }

    #[test]
    fn bad_geometry_is_refused_with_the_tether_named() {
        let body = PayloadBody::thesis_triangle();
        let pose = PayloadPose::level(Vector3::new(0.0, 0.0, 1.0));
        let mut agents: Vec<_> = body
            .attachment_points(&pose)
            .iter()
            .map(|p| p + Vector3::new(0.0, 0.0, 1.0))
            .collect();
        agents[2].z += 0.5;
        let err = PayloadWorld::new(body, &pose, &agents, G, 0.0025, 4)
            .err()
            .unwrap();
        assert!(err.contains("tether 2") && err.contains("shorter"), "{err}");
        assert!(PayloadBody::new(-1.0, vec![Vector3::zeros(); 3], vec![1.0; 3], None).is_err());
    }

    /// Energy above the resting configuration: the swing's energy.
    fn swing_energy(world: &PayloadWorld, rest: f64) -> f64 {
        world.energy() - rest
    }

    #[test]
    fn a_free_swing_from_fixed_anchors_keeps_its_energy_within_1_percent_over_10_s() {
        let mut world = hanging(DEFAULT_SOLVER_ITERATIONS);
        let rest = world.energy();
        let agents = world.agents().to_vec();
        // About 25° of swing and a yaw oscillation: tethers stay taut.
        world.set_velocity(&Vector3::new(1.2, 0.5, 0.0), &Vector3::new(0.0, 0.0, 0.3));
        let e0 = swing_energy(&world, rest);
        let (mut lo, mut hi) = (e0, e0);
        let mut slack_steps = 0;
        for _ in 0..4000 {
            world.step(&agents);
            let e = swing_energy(&world, rest);
            lo = lo.min(e);
            hi = hi.max(e);
            if world.tensions().iter().any(|&t| t < SLACK_TENSION) {
                slack_steps += 1;
            }
        }
        assert!(e0 > 0.8, "swing energy {e0}");
        assert!(
            (hi - e0) / e0 < 0.01 && (e0 - lo) / e0 < 0.01,
            "swing energy {e0} J ranged over [{lo}, {hi}]"
        );
        assert_eq!(slack_steps, 0);
    }

    #[test]
    fn tensions_read_from_the_joints_obey_newtons_second_law_on_the_payload() {
        let mut world = hanging(DEFAULT_SOLVER_ITERATIONS);
        let agents = world.agents().to_vec();
        world.set_velocity(&Vector3::new(1.0, -0.4, 0.0), &Vector3::new(0.0, 0.0, 0.2));
        let dt = 1.0 / 400.0;
        // The velocity jump of set_velocity is absorbed in the first step: start after it.
        world.step(&agents);
        let mut worst: f64 = 0.0;
        for _ in 0..800 {
            let v0 = world.state().velocity;
            world.step(&agents);
            let acceleration = (world.state().velocity - v0) / dt;
            // The agents pull the payload with the opposite of the force on them.
            let tethers: Vector3<f64> = world.forces_on_agents().iter().map(|f| -f).sum();
            let predicted = tethers / world.body().mass - Vector3::new(0.0, 0.0, G);
            worst = worst.max((predicted - acceleration).norm());
        }
        // 1 % of g.
        assert!(worst < 0.0981, "worst acceleration mismatch {worst} m/s²");
    }

    #[test]
    fn the_first_table_3_3_configuration_gives_its_tabulated_tensions() {
        // Table 3.3 read transposed (SPEC.md item 2), payload at the origin, level.
        let agents = [
            Vector3::new(-2.3321, -1.0, 0.8),
            Vector3::new(1.9779, -0.41754, 0.7755),
            Vector3::new(0.3273, 1.4331, 0.7559),
        ];
        let expected = [4.0875, 4.2169, 4.3258];
        let body = PayloadBody::thesis_triangle();
        let pose = PayloadPose::level(Vector3::zeros());
        // The table's agents are 1 m from the attachment points to 4 digits: start the tethers
        // just taut (lengths from the table) so rapier does not see a stretched rope.
        let lengths: Vec<f64> = agents
            .iter()
            .zip(body.attachment_points(&pose))
            .map(|(a, p)| (a - p).norm())
            .collect();
        let body = PayloadBody::new(body.mass, body.attachments, lengths, None).unwrap();
        let mut world = PayloadWorld::new(body, &pose, &agents, G, 1.0 / 400.0, 4).unwrap();
        for _ in 0..400 {
            world.step(&agents);
        }
        let s = world.state();
        assert!(
            s.position.norm() < 5e-3,
            "payload moved to {:?}",
            s.position
        );
        for (t, e) in world.tensions().iter().zip(expected) {
            assert!(
                (t - e).abs() < 0.03 * e,
                "{:?} vs {expected:?}",
                world.tensions()
            );
        }
    }
}
