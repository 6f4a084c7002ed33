//! Formation reference: on-reference distances, convergence from random starts, fallbacks.

use nalgebra::Vector2;
use planner::*;
use proptest::prelude::*;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

fn max_pair_error<const N: usize>(p: &[Point; N], d: &DesiredDistances<N>) -> f64 {
    let mut e: f64 = 0.0;
    for i in 0..N {
        for j in (i + 1)..N {
            e = e.max(((p[i] - p[j]).norm() - d.get(i, j)).abs());
        }
    }
    e
}

fn transformed<const N: usize>(p: [Point; N], angle: f64, offset: Point) -> [Point; N] {
    let (s, c) = angle.sin_cos();
    p.map(|q| Point::new(c * q.x - s * q.y, s * q.x + c * q.y) + offset)
}

fn on_reference<const N: usize>() {
    let prm = FormationParams::default();
    let d = DesiredDistances::<N>::regular_polygon(prm.distance);
    let pos = transformed(
        regular_polygon_positions::<N>(prm.distance),
        0.7,
        Point::new(3.0, -1.5),
    );
    let refs = formation_references(&pos, &d, &prm);
    for (i, r) in refs.iter().enumerate() {
        assert_eq!(r.reason, FormationReason::Nominal, "N={N} agent {i}");
        assert!(
            (r.point - pos[i]).norm() < 1e-9,
            "N={N} agent {i} off by {}",
            (r.point - pos[i]).norm()
        );
    }
    let pts = refs.map(|r| r.point);
    let e = max_pair_error(&pts, &d);
    println!("on reference N={N}: max pair error {e:.3e} m");
    assert!(e < 0.02);
}

#[test]
fn on_reference_triangle_square_pentagon() {
    on_reference::<3>();
    on_reference::<4>();
    on_reference::<5>();
}

/// Agents move a fraction `gain` of the way to their references each step (all simultaneously, from the
/// same snapshot: a crude stand-in for the position MPC). Returns (steps to reach 0.02 m, final error).
/// `gain = 1.0` is run sequentially (each agent jumps onto its reference computed from the latest
/// positions, Gauss-Seidel); simultaneous full jumps can cycle, as real agents never jump.
fn iterate<const N: usize>(
    mut pos: [Point; N],
    d: &DesiredDistances<N>,
    gain: f64,
    steps: usize,
) -> (Option<usize>, f64) {
    let prm = FormationParams::default();
    let mut reached = None;
    for k in 0..steps {
        if gain >= 1.0 {
            for i in 0..N {
                let r = formation_reference(i, &pos, d, &prm);
                assert!(r.point.x.is_finite() && r.point.y.is_finite());
                pos[i] = r.point;
            }
        } else {
            let refs = formation_references(&pos, d, &prm);
            for i in 0..N {
                assert!(refs[i].point.x.is_finite() && refs[i].point.y.is_finite());
                pos[i] += (refs[i].point - pos[i]) * gain;
            }
        }
        if reached.is_none() && max_pair_error(&pos, d) < 0.02 {
            reached = Some(k);
        }
    }
    (reached, max_pair_error(&pos, d))
}

fn converges<const N: usize>(d: DesiredDistances<N>, seeds: u64) {
    let mut worst_steps = 0;
    let mut worst_err: f64 = 0.0;
    for seed in 0..seeds {
        let mut rng = SmallRng::seed_from_u64(seed);
        let pos: [Point; N] = core::array::from_fn(|_| {
            Point::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0))
        });
        for gain in [0.2, 0.5, 1.0] {
            let (reached, err) = iterate(pos, &d, gain, 400);
            assert!(
                err < 0.02,
                "N={N} seed {seed} gain {gain}: final error {err}"
            );
            worst_steps = worst_steps.max(reached.unwrap_or(usize::MAX));
            worst_err = worst_err.max(err);
        }
    }
    println!(
        "N={N}: {seeds} random starts x 3 update rules converge; worst steps to 0.02 m {worst_steps}, worst final error {worst_err:.2e} m"
    );
}

#[test]
fn converges_from_random_starts() {
    converges(DesiredDistances::<3>::regular_polygon(1.0), 100);
    converges(DesiredDistances::<4>::regular_polygon(1.0), 100);
    converges(DesiredDistances::<5>::regular_polygon(1.0), 100);
}

#[test]
fn converges_with_per_pair_payload_distances() {
    // Non-regular payload attachment configurations.
    let tri = [
        Point::new(0.0, 0.0),
        Point::new(1.4, 0.0),
        Point::new(0.5, 0.9),
    ];
    converges(DesiredDistances::from_positions(&tri), 50);
    let quad = [
        Point::new(0.0, 0.0),
        Point::new(1.5, 0.0),
        Point::new(1.5, 1.0),
        Point::new(0.0, 1.0),
    ];
    converges(DesiredDistances::from_positions(&quad), 50);
}

#[test]
fn thesis_three_agents_exact_intersection() {
    // N = 3 reduces to (3.61)-(3.62): exact circle intersection nearest to the agent.
    let d = DesiredDistances::<3>::uniform(1.0);
    let pos = [
        Point::new(0.2, 0.3),
        Point::new(0.0, 0.0),
        Point::new(1.2, 0.0),
    ];
    let r = formation_reference(0, &pos, &d, &FormationParams::default());
    assert_eq!(r.reason, FormationReason::Nominal);
    assert!(
        (r.point - pos[1]).norm() - 1.0 < 1e-9 && ((r.point - pos[2]).norm() - 1.0).abs() < 1e-9
    );
    assert!(r.point.y > 0.0, "nearest intersection is the upper one");
    assert!(r.residual < 1e-9);
}

#[test]
fn non_intersecting_circles_fallback() {
    let eps = 1e-9;
    let c1 = Point::new(0.0, 0.0);
    let c2 = Point::new(3.0, 0.0);
    assert_eq!(
        circle_intersection(&c1, 1.0, &c2, 1.0, eps),
        CircleIntersection::Apart(Point::new(1.5, 0.0))
    );
    assert_eq!(
        circle_intersection(&c1, 1.0, &c2, 0.5, eps),
        CircleIntersection::Apart(Point::new(1.75, 0.0))
    );
    // Nested: circle 2 (r = 0.5) inside circle 1 (r = 3).
    let c2 = Point::new(1.0, 0.0);
    assert_eq!(
        circle_intersection(&c1, 3.0, &c2, 0.5, eps),
        CircleIntersection::Nested(Point::new(2.25, 0.0))
    );
    assert_eq!(
        circle_intersection(&c2, 0.5, &c1, 3.0, eps),
        CircleIntersection::Nested(Point::new(2.25, 0.0))
    );
    assert_eq!(
        circle_intersection(&c1, 1.0, &c1, 1.0, eps),
        CircleIntersection::Coincident
    );
    // Through the reference: agents 1, 2 too far apart for d = 1.
    let d = DesiredDistances::<3>::uniform(1.0);
    let pos = [
        Point::new(1.0, 2.0),
        Point::new(0.0, 0.0),
        Point::new(4.0, 0.0),
    ];
    let r = formation_reference(
        0,
        &pos,
        &d,
        &FormationParams {
            refine_iterations: 0,
            ..Default::default()
        },
    );
    assert_eq!(
        (r.reason, r.fallback_pairs),
        (FormationReason::CirclesApart, 1)
    );
    assert_eq!(r.point, Point::new(2.0, 0.0));
    let r = formation_reference(0, &pos, &d, &FormationParams::default());
    assert_eq!(r.reason, FormationReason::CirclesApart);
    assert!(r.point.x.is_finite() && (r.point - Point::new(2.0, 0.0)).norm() < 1e-6);
}

#[test]
fn coincident_agents_defined() {
    let d = DesiredDistances::<4>::regular_polygon(1.0);
    let all_same = [Point::new(1.0, 1.0); 4];
    for i in 0..4 {
        let r = formation_reference(i, &all_same, &d, &FormationParams::default());
        assert!(r.point.x.is_finite() && r.point.y.is_finite());
        assert_eq!(r.reason, FormationReason::CoincidentPeers);
    }
    let (reached, err) = iterate(all_same, &d, 0.5, 50);
    println!("4 coincident agents: final error {err:.2e} m, reached 0.02 m after step {reached:?}");
    assert!(err < 0.02, "coincident agents spread into the square");
    let two_same = [
        Point::new(0.0, 0.0),
        Point::new(1.0, 0.0),
        Point::new(1.0, 0.0),
    ];
    let r = formation_reference(
        0,
        &two_same,
        &DesiredDistances::uniform(1.0),
        &FormationParams::default(),
    );
    assert_eq!(r.reason, FormationReason::CoincidentPeers);
    assert!(r.point.x.is_finite());
}

#[test]
fn unreachable_distances_defined() {
    // d_01 = 3 > d_02 + d_12 = 2: no triangle exists.
    let d = DesiredDistances::new([[0.0, 3.0, 1.0], [3.0, 0.0, 1.0], [1.0, 1.0, 0.0]]);
    assert_eq!(d.triangle_violations(), 1);
    let pos = [
        Point::new(0.0, 0.0),
        Point::new(1.0, 0.0),
        Point::new(0.5, 0.8),
    ];
    for i in 0..3 {
        let r = formation_reference(i, &pos, &d, &FormationParams::default());
        assert!(r.point.x.is_finite() && r.point.y.is_finite());
        assert_eq!(r.reason, FormationReason::InconsistentDistances);
    }
    let (_, err) = iterate(pos, &d, 0.5, 200);
    assert!(err.is_finite());
    println!("inconsistent distances: iterated residual {err:.3} m (bounded)");
}

#[test]
fn degenerate_inputs() {
    let d = DesiredDistances::<3>::uniform(1.0);
    let nan = Point::new(f64::NAN, 0.0);
    let r = formation_reference(
        0,
        &[nan, Point::new(1.0, 0.0), Point::new(3.0, 0.0)],
        &d,
        &FormationParams::default(),
    );
    assert_eq!(
        (r.reason, r.point),
        (FormationReason::InvalidInput, Point::new(2.0, 0.0))
    );
    let r = formation_reference(5, &[Point::zeros(); 3], &d, &FormationParams::default());
    assert_eq!(r.reason, FormationReason::InvalidInput);
    // A lost peer leaves one peer: projection onto its circle.
    let r = formation_reference(
        0,
        &[Point::new(0.5, 0.0), nan, Point::new(2.0, 0.0)],
        &d,
        &FormationParams::default(),
    );
    assert_eq!(r.reason, FormationReason::SinglePeer);
    assert!((r.point - Point::new(1.0, 0.0)).norm() < 1e-9);
    let r = formation_reference(
        0,
        &[Point::new(0.5, 0.0), nan, nan],
        &d,
        &FormationParams::default(),
    );
    assert_eq!(
        (r.reason, r.point),
        (FormationReason::NoPeers, Point::new(0.5, 0.0))
    );
    assert!(DesiredDistances::<2>::try_new([[0.0, 1.0], [2.0, 0.0]]).is_err());
    assert!(DesiredDistances::<2>::try_new([[0.0, -1.0], [-1.0, 0.0]]).is_err());
    assert_eq!(
        DesiredDistances::<2>::new([[0.0, 1.0], [2.0, 0.0]]).get(0, 1),
        1.5
    );
}

proptest! {
    #[test]
    fn formation_reference_is_finite(
        xs in prop::array::uniform5((-1e3f64..1e3, -1e3f64..1e3)),
        ds in prop::array::uniform10(0.0f64..10.0),
        i in 0usize..5,
        coincide in any::<bool>(),
    ) {
        let mut pos: [Point; 5] = xs.map(|(x, y)| Vector2::new(x, y));
        if coincide { pos[1] = pos[0]; pos[3] = pos[0]; }
        let mut m = [[0.0; 5]; 5];
        let mut k = 0;
        for a in 0..5 { for b in (a + 1)..5 { m[a][b] = ds[k]; m[b][a] = ds[k]; k += 1; } }
        let d = DesiredDistances::new(m);
        let r = formation_reference(i, &pos, &d, &FormationParams::default());
        prop_assert!(r.point.x.is_finite() && r.point.y.is_finite());
        prop_assert!(!r.residual.is_nan());
    }
}
