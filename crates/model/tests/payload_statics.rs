//! Payload statics against the thesis' Tables 3.3 and 3.4 and the constraints (3.30)–(3.35).

use model::payload::{IkConstraint, IkLimits, Payload, PayloadError, PayloadPose, tensions};
use nalgebra::Vector3;
use std::f64::consts::PI;

const G: f64 = 9.81;

/// Table 3.3, read transposed (SPEC.md item 2): per configuration, agent positions and tensions.
fn table_3_3() -> [([Vector3<f64>; 3], [f64; 3]); 3] {
    let block = |x: [f64; 3], y: [f64; 3], z: [f64; 3]| -> [Vector3<f64>; 3] {
        core::array::from_fn(|i| Vector3::new(x[i], y[i], z[i]))
    };
    [
        (
            block(
                [-2.3321, 1.9779, 0.3273],
                [-1.0, -0.41754, 1.4331],
                [0.8, 0.7755, 0.7559],
            ),
            [4.0875, 4.2169, 4.3258],
        ),
        (
            block([-1.7321, 1.7321, 0.0], [-1.0, -1.0, 2.0], [1.0, 1.0, 1.0]),
            [3.27, 3.27, 3.27],
        ),
        (
            block(
                [-1.1321, 1.4862, -0.3273],
                [-1.0, -1.5816, 2.5669],
                [0.8, 0.7755, 0.7559],
            ),
            [4.0875, 4.2169, 4.3258],
        ),
    ]
}

#[test]
fn table_3_3_configurations_give_the_tabulated_tensions() {
    let payload = Payload::thesis_triangle();
    let pose = PayloadPose::level(Vector3::zeros());
    for (j, (agents, expected)) in table_3_3().iter().enumerate() {
        // Every agent is 1 m from its attachment point when the table is read transposed.
        for (agent, attach) in agents.iter().zip(payload.attachment_points(&pose)) {
            assert!(((agent - attach).norm() - 1.0).abs() < 2e-3, "config {j}");
        }
        let eq = payload.tensions(&pose, agents, G, 1e-2).unwrap();
        for i in 0..3 {
            assert!(
                (eq.tensions[i] - expected[i]).abs() < 1e-2,
                "config {j} agent {i}: {} vs {}",
                eq.tensions[i],
                expected[i]
            );
        }
        assert!(eq.residual < 1e-2, "config {j}: residual {}", eq.residual);
    }
}

#[test]
fn agents_that_cannot_hold_the_payload_are_reported() {
    let payload = Payload::thesis_triangle();
    let pose = PayloadPose::level(Vector3::zeros());
    let attach = payload.attachment_points(&pose);
    // All three tethers leaning the same way cannot cancel the horizontal force.
    let agents = attach.map(|p| p + Vector3::new(0.6, 0.0, 0.8));
    assert!(matches!(
        payload.tensions(&pose, &agents, G, 1e-3),
        Err(PayloadError::NoEquilibrium { .. })
    ));
    // Agents below the payload would need pushing tethers.
    let agents = attach.map(|p| p - Vector3::new(0.0, 0.0, 1.0));
    assert!(matches!(
        payload.tensions(&pose, &agents, G, 1e-3),
        Err(PayloadError::NoEquilibrium { .. })
    ));
}

#[test]
fn tensions_reject_non_finite_agents() {
    let payload = Payload::thesis_triangle();
    let pose = PayloadPose::level(Vector3::zeros());
    let mut agents = payload.attachment_points(&pose).map(|p| p + Vector3::z());
    agents[1].x = f64::NAN;
    assert_eq!(
        payload.tensions(&pose, &agents, G, 1e-3),
        Err(PayloadError::NotFinite { what: "agents" })
    );
}

/// (3.30) with the length, not its square; equilibrium; every agent above its attachment point.
fn assert_valid<const N: usize>(
    payload: &Payload<N>,
    pose: &PayloadPose,
    c: &model::payload::Configuration<N>,
) {
    let attach = payload.attachment_points(pose);
    for i in 0..N {
        let d = c.agents[i] - attach[i];
        assert!(
            (d.norm() - payload.tether_lengths[i]).abs() < 1e-9,
            "tether {i} length {}",
            d.norm()
        );
        assert!(d.z > 0.0 && c.tensions[i] > 0.0);
    }
    assert!(c.residual < 1e-6, "residual {}", c.residual);
    // Independent check through the tension solver.
    let eq = payload.tensions(pose, &c.agents, G, 1e-6).unwrap();
    for i in 0..N {
        assert!((eq.tensions[i] - c.tensions[i]).abs() < 1e-6);
    }
}

#[test]
fn flat_payload_equal_tension_configuration_is_3_27_newton_per_tether() {
    let payload = Payload::thesis_triangle();
    let pose = PayloadPose::level(Vector3::new(0.0, 0.0, 0.0));
    let c = payload
        .inverse_kinematics(&pose, G, &IkLimits::default())
        .unwrap();
    assert_valid(&payload, &pose, &c);
    for i in 0..3 {
        assert!((c.tensions[i] - 3.27).abs() < 1e-9, "{}", c.tensions[i]);
    }
    // It is configuration 2 of Table 3.3: agents right above their attachment points, z = 1.
    for (agent, expected) in c.agents.iter().zip(table_3_3()[1].0) {
        assert!((agent - expected).norm() < 1e-4);
    }
}

#[test]
fn tilted_payload_inverse_kinematics_meets_the_constraints() {
    let payload = Payload::thesis_triangle();
    // The (0, π/12, π/8) read as (roll, pitch, yaw), and the reading under which Table 3.4's
    // agent positions lie on their tethers (roll π/8, pitch π/12, yaw 0).
    let poses = [
        PayloadPose {
            position: Vector3::new(0.5, -0.2, 1.0),
            roll: 0.0,
            pitch: PI / 12.0,
            yaw: PI / 8.0,
        },
        PayloadPose {
            position: Vector3::zeros(),
            roll: PI / 8.0,
            pitch: PI / 12.0,
            yaw: 0.0,
        },
    ];
    for pose in poses {
        // Equal tension with vertical tethers exists for any orientation (centre of mass at the centroid).
        let c = payload
            .inverse_kinematics(&pose, G, &IkLimits::default())
            .unwrap();
        assert_valid(&payload, &pose, &c);
        for t in c.tensions {
            assert!((t - 3.27).abs() < 1e-9);
        }
        // (3.34)–(3.35): all agents at one altitude. With 1 m tethers this tilt spreads the
        // attachment points by about a tether length, so use 3 m tethers here…
        let long = Payload {
            tether_lengths: [3.0; 3],
            ..payload
        };
        let top = long
            .attachment_points(&pose)
            .iter()
            .fold(f64::NEG_INFINITY, |a, p| a.max(p.z));
        let limits = IkLimits {
            altitude: Some(top + 0.8),
            tension_max: Some(payload.mass * G),
            altitude_spread_max: Some(1e-6),
            ..IkLimits::default()
        };
        let c = long.inverse_kinematics(&pose, G, &limits).unwrap();
        assert_valid(&long, &pose, &c);
        for agent in c.agents {
            assert!((agent.z - (top + 0.8)).abs() < 1e-9);
        }
        // …and with 1 m tethers, Table 3.4's tilt cannot have its agents at one altitude.
        let bottom = payload
            .attachment_points(&pose)
            .iter()
            .fold(f64::INFINITY, |a, p| a.min(p.z));
        if top - bottom > 1.0 {
            let limits = IkLimits {
                altitude: Some(bottom + 0.99),
                ..IkLimits::default()
            };
            assert!(matches!(
                payload.inverse_kinematics(&pose, G, &limits),
                Err(PayloadError::AltitudeUnreachable { .. })
            ));
        }
    }
}

#[test]
fn inverse_kinematics_reports_unreachable_altitude_and_violated_limits() {
    let payload = Payload::thesis_triangle();
    let pose = PayloadPose::level(Vector3::zeros());
    let high = IkLimits {
        altitude: Some(1.5),
        ..IkLimits::default()
    };
    assert!(matches!(
        payload.inverse_kinematics(&pose, G, &high),
        Err(PayloadError::AltitudeUnreachable { .. })
    ));
    // Lower agents splay the tethers, raising the tensions above m g / 2 (3.33).
    let low = IkLimits {
        altitude: Some(0.3),
        tension_max: Some(0.5 * G),
        ..IkLimits::default()
    };
    assert!(matches!(
        payload.inverse_kinematics(&pose, G, &low),
        Err(PayloadError::ConstraintViolated {
            constraint: IkConstraint::TensionMax,
            ..
        })
    ));
}

#[test]
fn square_payload_with_four_agents() {
    let payload = Payload::new(
        2.0,
        [
            Vector3::new(1.0, 1.0, 0.0),
            Vector3::new(-1.0, 1.0, 0.0),
            Vector3::new(-1.0, -1.0, 0.0),
            Vector3::new(1.0, -1.0, 0.0),
        ],
        [1.5; 4],
    )
    .unwrap();
    let pose = PayloadPose {
        position: Vector3::new(0.0, 0.0, 2.0),
        roll: 0.1,
        pitch: -0.05,
        yaw: 0.3,
    };
    let limits = IkLimits {
        altitude: Some(3.2),
        ..IkLimits::default()
    };
    let c = payload.inverse_kinematics(&pose, G, &limits).unwrap();
    assert_valid(&payload, &pose, &c);
}

#[test]
fn collinear_attachments_are_degenerate() {
    let payload = Payload::new(
        1.0,
        [
            Vector3::new(-1.0, 0.0, 0.0),
            Vector3::zeros(),
            Vector3::new(1.0, 0.0, 0.0),
        ],
        [1.0; 3],
    )
    .unwrap();
    let pose = PayloadPose::level(Vector3::zeros());
    assert_eq!(
        payload.inverse_kinematics(&pose, G, &IkLimits::default()),
        Err(PayloadError::DegenerateGeometry)
    );
}

#[test]
fn tether_force_maps_tension_to_the_agent_disturbance() {
    // (3.36): the tether pulls the agent towards the attachment point.
    let d = model::payload::tether_force_on_agent(
        &Vector3::new(0.0, 0.0, 1.0),
        &Vector3::zeros(),
        3.27,
    );
    assert!((d - Vector3::new(0.0, 0.0, -3.27)).norm() < 1e-12);
    let eq = tensions(
        &Payload::thesis_triangle().attachment_points(&PayloadPose::level(Vector3::zeros())),
        &table_3_3()[1].0,
        &Vector3::zeros(),
        1.0,
        G,
        1e-6,
    )
    .unwrap();
    assert!((eq.tensions.iter().sum::<f64>() - G).abs() < 1e-9);
}

/// Table 3.4 is not self-consistent (docs/deviations.md): read transposed, configurations 2 and 3
/// put their agents 1 m from the attachment points for roll π/8, pitch π/12 (not for the printed
/// O = {0, π/12, π/8}), but their tabulated tensions do not balance the 1 kg payload; configuration
/// 1 is not on its tethers under any of these readings.
#[test]
fn table_3_4_is_not_self_consistent() {
    let payload = Payload::thesis_triangle();
    let pose = PayloadPose {
        position: Vector3::zeros(),
        roll: PI / 8.0,
        pitch: PI / 12.0,
        yaw: 0.0,
    };
    let attach = payload.attachment_points(&pose);
    let block = |x: [f64; 3], y: [f64; 3], z: [f64; 3]| -> [Vector3<f64>; 3] {
        core::array::from_fn(|i| Vector3::new(x[i], y[i], z[i]))
    };
    let configs = [
        (
            block(
                [-2.0078, 1.5365, 0.4754],
                [-1.1596, -0.6815, 1.8478],
                [1.0215, 0.1515, 0.7001],
            ),
            [2.9661, 3.5471, 2.6658],
        ),
        (
            block(
                [-2.0078, 1.8097, 0.1981],
                [-0.6882, -0.6882, 1.4005],
                [1.0215, 0.1249, 1.6337],
            ),
            [3.7264, 3.3674, 2.4403],
        ),
        (
            block(
                [-1.5364, 1.6115, -0.0793],
                [-0.6882, -1.1662, 1.8478],
                [1.0215, 0.1515, 1.7001],
            ),
            [3.2985, 2.5058, 3.4033],
        ),
    ];
    for (j, (agents, tabulated)) in configs.iter().enumerate() {
        let on_tethers = agents
            .iter()
            .zip(&attach)
            .all(|(a, p)| ((a - p).norm() - 1.0).abs() < 1e-3);
        assert_eq!(on_tethers, j > 0, "configuration {}", j + 1);
        let w = model::payload::wrench_matrix(&attach, agents, &pose.position).unwrap();
        let residual = model::payload::equilibrium_residual(&w, tabulated, 1.0, G);
        assert!(
            residual > 0.5,
            "configuration {}: tabulated tensions balance (residual {residual})",
            j + 1
        );
    }
}
