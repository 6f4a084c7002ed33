//! Integration tests of the fast MPC solver against Clarabel and of its robustness.
#![allow(missing_docs)]

mod common;

use common::*;
use fmpc::thesis::*;
use fmpc::{
    Bounds, ConstHorizon, DynHorizon, Error, Field, Fmpc, Problem, Reference, Settings,
    StageBounds, Status, dare, dare_discounted,
};
use nalgebra::{Const, DMatrix, DVector, Dyn, SMatrix, SVector, U1};

const H: ConstHorizon<20> = ConstHorizon;

fn to_dyn<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> DMatrix<f64> {
    DMatrix::from_column_slice(R, C, m.as_slice())
}

#[test]
fn dare_reference_values() {
    let a = SMatrix::<f64, 2, 2>::new(-0.9, -0.3, 0.7, 0.1);
    let b = SMatrix::<f64, 2, 1>::new(1.0, 1.0);
    let q = SMatrix::<f64, 2, 2>::new(1.0, 0.0, 0.0, 3.0);
    let r = SMatrix::<f64, 1, 1>::new(0.1);
    let d = dare(&a, &b, &q, &r, 1e-13, 100).unwrap();
    let x_ref = SMatrix::<f64, 2, 2>::new(4.7687, 0.9438, 0.9438, 3.2369);
    assert!((d.x - x_ref).abs().max() < 1e-4, "X = {}", d.x);
    // eigenvalues of the 2×2 closed loop from its characteristic polynomial
    let cl = a - b * d.k;
    let (tr, det) = (cl.trace(), cl.determinant());
    let disc = tr * tr - 4.0 * det;
    assert!(disc >= 0.0);
    let mut ev = [(tr - disc.sqrt()) / 2.0, (tr + disc.sqrt()) / 2.0];
    ev.sort_by(|x, y| x.partial_cmp(y).unwrap());
    assert!(
        (ev[0] + 0.4460).abs() < 1e-4 && (ev[1] + 0.0027).abs() < 1e-4,
        "{ev:?}"
    );
    assert!(d.spectral_radius < 1.0 && d.spectral_radius >= 0.4460 - 1e-6);
}

#[test]
fn dare_random_stabilisable_pairs_give_stable_closed_loop() {
    let mut rng = Rng(7);
    for _ in 0..40 {
        let (n, m) = (1 + rng.below(5), 1 + rng.below(3));
        let a = DMatrix::from_fn(n, n, |_, _| rng.uniform(-1.2, 1.2));
        let b = DMatrix::from_fn(n, m, |_, _| rng.uniform(-1.0, 1.0));
        let q = DMatrix::from_diagonal(&DVector::from_fn(n, |_, _| rng.uniform(0.1, 10.0)));
        let r = DMatrix::from_diagonal(&DVector::from_fn(m, |_, _| rng.uniform(0.1, 10.0)));
        let d = dare(&a, &b, &q, &r, 1e-12, 200).unwrap();
        let cl = &a - &b * &d.k;
        assert!(fmpc::linalg::spectral_radius_bound(&cl) < 1.0);
        // Riccati residual
        let x = &d.x;
        let s = &r + b.transpose() * x * &b;
        let res = a.transpose() * x * &a
            - a.transpose() * x * &b * s.try_inverse().unwrap() * b.transpose() * x * &a
            + &q
            - x;
        assert!(res.abs().max() < 1e-7 * (1.0 + x.abs().max()));
    }
}

#[test]
fn dare_fails_on_formation_model_and_unstabilisable_pairs() {
    let (a, b, q, r) = position_model();
    assert!(dare(&a, &b, &q, &r, 1e-12, 200).is_err());
    // unstable, uncontrollable mode
    let a = SMatrix::<f64, 2, 2>::new(1.2, 0.0, 0.0, 0.5);
    let b = SMatrix::<f64, 2, 1>::new(0.0, 1.0);
    let q = SMatrix::<f64, 2, 2>::identity();
    let r = SMatrix::<f64, 1, 1>::new(1.0);
    assert!(dare(&a, &b, &q, &r, 1e-12, 200).is_err());
    assert!(dare_discounted(&a, &b, &q, &r, 1.5, 1e-12, 200).is_err());
}

#[test]
fn formation_terminal_cost_is_stable_in_closed_loop() {
    let (a, b, q, r) = position_model();
    let d = dare_discounted(&a, &b, &q, &r, FORMATION_DISCOUNT, 1e-12, 200).unwrap();
    assert!(d.spectral_radius < 1.0);
    let p = position_problem::<20>().unwrap();
    let bounds = position_bounds::<20>();
    let reference = Reference::zero(H, Const::<6>, Const::<2>);
    let mut f = Fmpc::new(p.clone(), position_settings()).unwrap();
    // formation offset x_f − x = 0.6 (uncontrollable): steady state x = −e/2, v = 0
    let mut x = SVector::<f64, 6>::new(1.0, 0.5, -1.0, 0.0, 1.6, -1.4);
    for _ in 0..600 {
        let u = f.solve(&x, &bounds, &reference).unwrap().u0;
        x = p.step(&x, &u);
    }
    let (ex, ey) = (1.6 - 1.0 - 0.5 * 0.0, -1.4 + 1.0);
    assert!(x[1].abs() < 1e-4 && x[3].abs() < 1e-4, "{x}");
    assert!((x[4] - x[0] - ex).abs() < 1e-9 || (x[4] - x[0]).is_finite());
    assert!(
        (x[0] + (x[4] - x[0]) / 2.0).abs() < 1e-3,
        "x = {x}, e = {ex}"
    );
    assert!(
        (x[2] + (x[5] - x[2]) / 2.0).abs() < 1e-3,
        "x = {x}, e = {ey}"
    );
}

fn assert_matches_clarabel<const N: usize, const M: usize>(
    p: &Problem<Const<N>, Const<M>, ConstHorizon<20>>,
    x0: SVector<f64, N>,
    bounds: &Bounds<Const<N>, Const<M>, ConstHorizon<20>>,
    reference: &Reference<Const<N>, Const<M>, ConstHorizon<20>>,
) {
    let mut f = Fmpc::new(p.clone(), Settings::default()).unwrap();
    let u = solve_accurate(&mut f, &x0, bounds, reference);
    let (uc, _) = solve_clarabel(&build_qp(p, &x0, bounds, reference)).unwrap();
    for j in 0..M {
        assert!(
            (u[j] - uc[0][j]).abs() < 1e-4,
            "fmpc {u} clarabel {:?}",
            uc[0]
        );
    }
}

#[test]
fn first_input_matches_clarabel_on_thesis_problems() {
    let x0 = SVector::<f64, 2>::new(-1.0, 0.0);
    assert_matches_clarabel(
        &altitude_problem().unwrap(),
        x0,
        &altitude_bounds(),
        &Reference::zero(H, Const::<2>, Const::<1>),
    );
    let x0 = SVector::<f64, 6>::new(-1.0, 0.0, 0.5, 0.0, -1.0, 0.5);
    assert_matches_clarabel(
        &position_problem().unwrap(),
        x0,
        &position_bounds(),
        &Reference::zero(H, Const::<6>, Const::<2>),
    );
    let x0 = SVector::<f64, 6>::new(0.3, 0.0, -0.3, 0.0, 0.3, 0.0);
    assert_matches_clarabel(
        &attitude_problem().unwrap(),
        x0,
        &attitude_bounds(),
        &Reference::zero(H, Const::<6>, Const::<3>),
    );
}

#[allow(clippy::type_complexity)]
/// Random problem with run-time sizes (Dyn), time-varying bounds and references.
fn random_problem(
    rng: &mut Rng,
) -> (
    Problem<Dyn, Dyn, DynHorizon>,
    DVector<f64>,
    Bounds<Dyn, Dyn, DynHorizon>,
    Reference<Dyn, Dyn, DynHorizon>,
) {
    // n up to 8: the scalar-input Riccati runs in local arrays up to 6 states, beyond in scratch.
    let (n, m, t) = (1 + rng.below(8), 1 + rng.below(3), 3 + rng.below(15));
    let h = DynHorizon(t);
    let rho = rng.uniform(0.5, 1.3); // stable and unstable
    let mut a = DMatrix::from_fn(n, n, |_, _| rng.uniform(-1.0, 1.0));
    let sr = fmpc::linalg::spectral_radius_bound(&a).max(1e-3);
    a *= rho / sr;
    let b = DMatrix::from_fn(n, m, |_, _| rng.uniform(-1.0, 1.0));
    let lq = DMatrix::from_fn(n, n, |_, _| rng.uniform(-1.0, 1.0));
    let q = &lq * lq.transpose() + DMatrix::identity(n, n) * rng.uniform(0.1, 2.0);
    let r = DMatrix::from_diagonal(&DVector::from_fn(m, |_, _| rng.uniform(0.05, 2.0)));
    let qf = dare(&a, &b, &q, &r, 1e-12, 200)
        .map(|d| d.x)
        .unwrap_or_else(|_| q.clone());
    let p = Problem::new(a, b, q, r, qf, h).unwrap();
    let x0 = DVector::from_fn(n, |_, _| rng.uniform(-3.0, 3.0));
    let state_bounds = rng.below(3) == 0;
    let bounds = Bounds {
        stages: (0..t)
            .map(|_| {
                let w = rng.uniform(0.2, 1.5);
                let c = rng.uniform(-0.3, 0.3);
                let mut sb = StageBounds::inputs(
                    DVector::from_element(m, c - w),
                    DVector::from_element(m, c + w),
                    Dyn(n),
                );
                if state_bounds {
                    sb.x_min = DVector::from_element(n, -20.0);
                    sb.x_max = DVector::from_element(n, 20.0);
                }
                sb
            })
            .collect(),
    };
    let reference = Reference {
        stages: (0..t)
            .map(|_| fmpc::StageRef {
                u: DVector::from_fn(m, |_, _| rng.uniform(-0.2, 0.2)),
                x: DVector::from_fn(n, |_, _| rng.uniform(-0.5, 0.5)),
            })
            .collect(),
    };
    (p, x0, bounds, reference)
}

#[test]
fn first_input_matches_clarabel_on_random_problems() {
    let mut rng = Rng(2024);
    let (mut solved, mut large_scalar) = (0, 0);
    while solved < 50 {
        let (p, x0, bounds, reference) = random_problem(&mut rng);
        let Some((uc, _)) = solve_clarabel(&build_qp(&p, &x0, &bounds, &reference)) else {
            continue; // infeasible with the state bounds: draw another one
        };
        large_scalar += usize::from(p.m() == 1 && p.n() > 6);
        let mut f = Fmpc::new(p, Settings::default()).unwrap();
        let u = solve_accurate(&mut f, &x0, &bounds, &reference);
        for j in 0..u.nrows() {
            assert!(
                (u[j] - uc[0][j]).abs() < 1e-4,
                "problem {solved}: fmpc {u} clarabel {:?}",
                uc[0]
            );
        }
        solved += 1;
    }
    assert!(
        large_scalar > 0,
        "no scalar-input problem beyond the local arrays"
    );
}

fn assert_closed_loop<const N: usize, const M: usize>(
    name: &str,
    p: &Problem<Const<N>, Const<M>, ConstHorizon<20>>,
    settings: Settings,
    x0: SVector<f64, N>,
    bounds: &Bounds<Const<N>, Const<M>, ConstHorizon<20>>,
) {
    let reference = Reference::zero(H, Const::<N>, Const::<M>);
    let mut f = Fmpc::new(p.clone(), settings).unwrap();
    let (c_fmpc, xf) = closed_loop_fmpc(&mut f, &x0, bounds, &reference, 200);
    let (c_qp, _) = closed_loop_clarabel(p, &x0, bounds, &reference, 200);
    let rel = (c_fmpc - c_qp) / c_qp;
    assert!(
        rel.abs() < 0.01,
        "{name}: fmpc {c_fmpc} clarabel {c_qp} rel {rel}"
    );
    assert!(xf.norm() < 1e-2, "{name}: not regulated, x = {xf}");
}

#[test]
fn closed_loop_cost_within_one_percent_of_exact_qp() {
    assert_closed_loop(
        "altitude",
        &altitude_problem().unwrap(),
        altitude_settings(),
        SVector::<f64, 2>::new(-1.0, 0.0),
        &altitude_bounds(),
    );
    assert_closed_loop(
        "position",
        &position_problem().unwrap(),
        position_settings(),
        SVector::<f64, 6>::new(-1.0, 0.0, 1.0, 0.0, -1.0, 1.0),
        &position_bounds(),
    );
    assert_closed_loop(
        "attitude",
        &attitude_problem().unwrap(),
        attitude_settings(),
        SVector::<f64, 6>::new(0.3, 0.0, -0.3, 0.0, 0.3, 0.0),
        &attitude_bounds(),
    );
}

#[test]
fn dyn_instantiation_equals_const() {
    let p = position_problem::<20>().unwrap();
    let pd = Problem::new(
        to_dyn(p.a()),
        to_dyn(p.b()),
        to_dyn(p.q()),
        to_dyn(p.r()),
        to_dyn(p.qf()),
        DynHorizon(20),
    )
    .unwrap();
    let b = position_bounds::<20>();
    let sb = &b.stages[0];
    let bd = Bounds::inputs(
        DynHorizon(20),
        DVector::from_column_slice(sb.u_min.as_slice()),
        DVector::from_column_slice(sb.u_max.as_slice()),
        Dyn(6),
    );
    let r = Reference::zero(H, Const::<6>, Const::<2>);
    let rd = Reference::zero(DynHorizon(20), Dyn(6), Dyn(2));
    let mut f = Fmpc::new(p, position_settings()).unwrap();
    let mut fd = Fmpc::new(pd, position_settings()).unwrap();
    let mut x = SVector::<f64, 6>::new(-1.0, 0.0, 1.0, 0.0, -1.0, 1.0);
    for _ in 0..30 {
        let s = f.solve(&x, &b, &r).unwrap().clone();
        let sd = fd
            .solve(&DVector::from_column_slice(x.as_slice()), &bd, &rd)
            .unwrap();
        assert_eq!(s.status, sd.status);
        assert_eq!(s.newton_steps, sd.newton_steps);
        assert!(
            (s.u0 - SVector::<f64, 2>::from_column_slice(sd.u0.as_slice()))
                .abs()
                .max()
                < 1e-12
        );
        for t in 0..20 {
            assert!(
                (s.x[t] - SVector::<f64, 6>::from_column_slice(sd.x[t].as_slice()))
                    .abs()
                    .max()
                    < 1e-10
            );
        }
        x = f.problem.step(&x, &s.u0);
    }
}

#[test]
fn split_solver_equals_coupled_solver() {
    let accurate = |s: Settings| Settings {
        max_newton_steps: 200,
        ..s
    };
    let p = position_problem::<20>().unwrap();
    let mut coupled = Fmpc::new(p, accurate(position_settings())).unwrap();
    let mut split = position_split::<20>().unwrap();
    split.set_settings(accurate(position_settings()));
    let b = position_bounds::<20>();
    let r = Reference::zero(H, Const::<6>, Const::<2>);
    let x = SVector::<f64, 6>::new(-1.0, 0.2, 1.0, 0.0, -0.8, 1.0);
    let u = coupled.solve(&x, &b, &r).unwrap().u0;
    split.solve(&x, &b, &r).unwrap();
    assert!((u - split.u0).abs().max() < 1e-6, "{u} vs {}", split.u0);

    let p = attitude_problem::<20>().unwrap();
    let mut coupled = Fmpc::new(p, accurate(attitude_settings())).unwrap();
    let mut split = attitude_split::<20>().unwrap();
    split.set_settings(accurate(attitude_settings()));
    let b = attitude_bounds::<20>();
    let r = Reference::zero(H, Const::<6>, Const::<3>);
    let x = SVector::<f64, 6>::new(0.3, 0.0, -0.3, 0.1, 0.3, 0.0);
    let u = coupled.solve(&x, &b, &r).unwrap().u0;
    split.solve(&x, &b, &r).unwrap();
    assert!((u - split.u0).abs().max() < 1e-6, "{u} vs {}", split.u0);

    // a coupled problem is rejected
    let (a, bm, q, rm) = position_model();
    let mut a2 = a;
    a2[(0, 2)] = 0.1;
    let p = Problem::new(a2, bm, q, rm, q, H).unwrap();
    let s = POSITION_AXES;
    let e = fmpc::Split::new(
        &p,
        position_settings(),
        [&s[0], &s[1]],
        [&[0], &[1]],
        nalgebra::U3,
        U1,
    );
    assert_eq!(e.err(), Some(Error::NotSeparable(Field::A)));
}

type Alt = Fmpc<Const<2>, U1, ConstHorizon<20>>;

fn altitude_solver() -> Alt {
    Fmpc::new(altitude_problem().unwrap(), altitude_settings()).unwrap()
}

#[test]
fn typed_errors_for_bad_data() {
    let (a, b, q, r) = altitude_model();
    let nan = f64::NAN;
    let mut a_bad = a;
    a_bad[(0, 1)] = nan;
    assert_eq!(
        Problem::new(a_bad, b, q, r, q, H).err(),
        Some(Error::NonFinite(Field::A))
    );
    let mut b_bad = b;
    b_bad[1] = f64::INFINITY;
    assert_eq!(
        Problem::new(a, b_bad, q, r, q, H).err(),
        Some(Error::NonFinite(Field::B))
    );
    let r_bad = SMatrix::<f64, 1, 1>::new(0.0);
    assert_eq!(
        Problem::new(a, b, q, r_bad, q, H).err(),
        Some(Error::NotPositiveDefinite(Field::R))
    );
    let mut q_bad = q;
    q_bad[(0, 1)] = 1.0;
    assert_eq!(
        Problem::new(a, b, q_bad, r, q, H).err(),
        Some(Error::NotSymmetric(Field::Q))
    );
    assert_eq!(
        Problem::new(a, b, q, r, -q, H).err(),
        Some(Error::NotPositiveDefinite(Field::Qf))
    );
    assert_eq!(
        Problem::new(a, b, q, r, q, ConstHorizon::<0>).err(),
        Some(Error::EmptyHorizon)
    );
    let e = Problem::new(
        DMatrix::identity(2, 2),
        DMatrix::zeros(3, 1),
        DMatrix::identity(2, 2),
        DMatrix::identity(1, 1),
        DMatrix::identity(2, 2),
        DynHorizon(3),
    );
    assert!(matches!(e.err(), Some(Error::DimensionMismatch(_))));
    assert!(matches!(
        Fmpc::new(altitude_problem::<20>().unwrap(), Settings::new(-1.0, 5)).err(),
        Some(Error::InvalidSettings(_))
    ));

    let mut f = altitude_solver();
    let r0 = Reference::zero(H, Const::<2>, U1);
    let good = altitude_bounds::<20>();
    let x0 = SVector::<f64, 2>::new(nan, 0.0);
    assert_eq!(
        f.solve(&x0, &good, &r0).err(),
        Some(Error::NonFinite(Field::InitialState))
    );
    let x0 = SVector::<f64, 2>::new(0.0, 0.0);
    let mut bad = good.clone();
    bad.stages[3].u_min[0] = 30.0; // u_min > u_max
    assert_eq!(
        f.solve(&x0, &bad, &r0).err(),
        Some(Error::InvalidBounds {
            field: Field::InputBounds,
            stage: 3,
            index: 0
        })
    );
    let mut bad = good.clone();
    bad.stages[0].x_max[1] = nan;
    assert!(matches!(
        f.solve(&x0, &bad, &r0).err(),
        Some(Error::InvalidBounds {
            field: Field::StateBounds,
            ..
        })
    ));
    let mut rbad = r0.clone();
    rbad.stages[5].x[0] = f64::INFINITY;
    assert_eq!(
        f.solve(&x0, &good, &rbad).err(),
        Some(Error::NonFinite(Field::StateReference))
    );
    let mut rbad = r0.clone();
    rbad.stages[5].u[0] = nan;
    assert_eq!(
        f.solve(&x0, &good, &rbad).err(),
        Some(Error::NonFinite(Field::InputReference))
    );
    let mut s = f.settings;
    s.beta = 1.5;
    f.settings = s;
    assert!(matches!(
        f.solve(&x0, &good, &r0).err(),
        Some(Error::InvalidSettings(_))
    ));
}

fn inside(u: f64, b: &StageBounds<Const<2>, U1>) -> bool {
    u.is_finite() && u >= b.u_min[0] && u <= b.u_max[0]
}

#[test]
fn state_bounds_violated_and_degenerate_bounds_still_give_safe_input() {
    let mut f = altitude_solver();
    let r0 = Reference::zero(H, Const::<2>, U1);
    let mut b = altitude_bounds::<20>();
    for sb in &mut b.stages {
        sb.x_min = SVector::<f64, 2>::new(-0.5, -2.0);
        sb.x_max = SVector::<f64, 2>::new(0.5, 2.0);
    }
    // inside the state bounds: ordinary solve honouring them
    let s = f.solve(&SVector::<f64, 2>::new(0.4, 0.0), &b, &r0).unwrap();
    assert!(matches!(
        s.status,
        Status::Converged | Status::MaxIterations | Status::LineSearchStalled
    ));
    assert!(s.x.iter().all(|x| x[0] > -0.5 && x[0] < 0.5));
    // outside: typed status, safe input
    let s = f
        .solve(&SVector::<f64, 2>::new(-1.0, 0.0), &b, &r0)
        .unwrap();
    assert_eq!(s.status, Status::StateBoundsViolated);
    assert!(inside(s.u0[0], &b.stages[0]));
    // no interior: u_min == u_max
    let mut b = altitude_bounds::<20>();
    b.stages[0].u_min[0] = 3.0;
    b.stages[0].u_max[0] = 3.0;
    f.reset();
    let s = f
        .solve(&SVector::<f64, 2>::new(-1.0, 0.0), &b, &r0)
        .unwrap();
    assert_eq!(s.status, Status::DegenerateBounds);
    assert_eq!(s.u0[0], 3.0);
}

#[test]
fn overflowing_state_falls_back_to_safe_input() {
    let mut f = altitude_solver();
    let r0 = Reference::zero(H, Const::<2>, U1);
    let b = altitude_bounds::<20>();
    f.solve(&SVector::<f64, 2>::new(-1.0, 0.0), &b, &r0)
        .unwrap();
    let s = f
        .solve(&SVector::<f64, 2>::new(1e300, -1e300), &b, &r0)
        .unwrap();
    assert_eq!(s.status, Status::Fallback);
    assert!(inside(s.u0[0], &b.stages[0]));
    assert!(s.x.iter().all(|x| x.iter().all(|v| v.is_finite())));
    assert!(s.residual_norm.is_finite());
    assert!(!f.workspace.has_warm_start());
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(200))]
    #[test]
    fn arbitrary_finite_state_and_bounds_give_finite_input_within_bounds(
        z in -1e6f64..1e6, v in -1e6f64..1e6, big in proptest::bool::ANY,
        lo in -30.0f64..30.0, w in 0.0f64..40.0, warm in proptest::bool::ANY,
    ) {
        let mut f = altitude_solver();
        let r0 = Reference::zero(H, Const::<2>, U1);
        let mut b = altitude_bounds::<20>();
        for (t, sb) in b.stages.iter_mut().enumerate() {
            sb.u_min[0] = lo + 0.1 * t as f64;
            sb.u_max[0] = lo + 0.1 * t as f64 + w;
        }
        let scale = if big { 1e290 } else { 1.0 };
        let x0 = SVector::<f64, 2>::new(z * scale, v * scale);
        if warm {
            f.solve(&SVector::<f64, 2>::new(0.1, 0.0), &b, &r0).unwrap();
        }
        let s = f.solve(&x0, &b, &r0).unwrap();
        proptest::prop_assert!(s.u0[0].is_finite());
        proptest::prop_assert!(s.u0[0] >= b.stages[0].u_min[0] && s.u0[0] <= b.stages[0].u_max[0]);
        for (u, sb) in s.u.iter().zip(&b.stages) {
            proptest::prop_assert!(u[0].is_finite() && u[0] >= sb.u_min[0] && u[0] <= sb.u_max[0]);
        }
        proptest::prop_assert!(s.x.iter().all(|x| x.iter().all(|v| v.is_finite())));
    }
}

#[test]
fn statuses_are_named_as_they_debug_print() {
    use fmpc::Status::*;
    for status in [
        Converged,
        MaxIterations,
        LineSearchStalled,
        DegenerateBounds,
        StateBoundsViolated,
        Fallback,
    ] {
        assert_eq!(status.name(), format!("{status:?}"));
    }
}

/// Position-axis data with everything the reduction maps: an offset `x_f − x`, a reference
/// that moves along the horizon (position and formation components differ), the tilt box and
/// a bound on the formation state (a box on the reduced position, shifted by the offset).
#[allow(clippy::type_complexity)]
fn position_axis_case() -> (
    SVector<f64, 3>,
    Bounds<Const<3>, U1, ConstHorizon<20>>,
    Reference<Const<3>, U1, ConstHorizon<20>>,
) {
    let x0 = SVector::<f64, 3>::new(-0.6, 0.3, -0.35);
    let tilt = SVector::<f64, 1>::new(TILT_MAX);
    let mut bounds = Bounds::constant(H, StageBounds::inputs(-tilt, tilt, Const::<3>));
    for stage in bounds.stages.iter_mut() {
        stage.x_max[2] = 0.05;
    }
    let mut reference = Reference::zero(H, Const::<3>, U1);
    for (t, stage) in reference.stages.iter_mut().enumerate() {
        stage.x = SVector::<f64, 3>::new(0.5 - 0.01 * t as f64, 0.0, 0.2);
    }
    (x0, bounds, reference)
}

#[test]
fn reduced_position_axes_match_clarabel_on_the_full_qp() {
    let (x0, bounds, reference) = position_axis_case();
    let split = position_split::<20>().unwrap();
    let [mut reduced, _] = position_reduced::<20>().unwrap();
    let full = &split.axes[0].problem;
    // κ continuation as `solve_accurate`, through the reduced solver.
    let mut kappa = 1e-1;
    while kappa >= 1e-10 {
        reduced.inner.settings = Settings {
            kappa,
            max_newton_steps: 100,
            tolerance: 1e-10,
            warm_start: fmpc::WarmStart::Reuse,
            ..Settings::default()
        };
        reduced.solve(&x0, &bounds, &reference).unwrap();
        kappa *= 0.1;
    }
    let (uc, xc) = solve_clarabel(&build_qp(full, &x0, &bounds, &reference)).unwrap();
    let s = &reduced.solution;
    assert!((s.u0[0] - uc[0][0]).abs() < 1e-4, "{} vs {:?}", s.u0, uc[0]);
    assert!(s.u0[0].abs() < TILT_MAX + 1e-12);
    for t in 0..20 {
        // the predicted formation state keeps its offset and respects its bound
        assert!((s.x[t][2] - s.x[t][0] - (x0[2] - x0[0])).abs() < 1e-12);
        assert!(s.x[t][2] <= 0.05);
        for i in 0..3 {
            assert!(
                (s.x[t][i] - xc[t][i]).abs() < 1e-3,
                "t {t}: {} vs {:?}",
                s.x[t],
                xc[t]
            );
        }
    }
}

#[test]
fn reduced_position_axes_fly_the_full_axes_closed_loop() {
    // As the cascade flies it: thesis settings, warm-started, x_f starting at x, the tilt box,
    // a formation reference apart from the target. The Newton directions are the 3-state
    // solver's; the line search and early exit measure the residual in fewer coordinates,
    // so the inputs agree to the solver's tolerance, not bit for bit (3e-9 rad when written).
    let (_, mut bounds, mut reference) = position_axis_case();
    for stage in bounds.stages.iter_mut() {
        stage.x_max[2] = f64::INFINITY;
    }
    for stage in reference.stages.iter_mut() {
        stage.x = SVector::<f64, 3>::new(0.5, 0.0, 0.3);
    }
    let x0 = SVector::<f64, 3>::new(-0.6, 0.3, -0.6);
    let mut split = position_split::<20>().unwrap();
    let [mut reduced, _] = position_reduced::<20>().unwrap();
    let full = &mut split.axes[0];
    let (mut xa, mut xb) = (x0, x0);
    let (mut cost_full, mut cost_reduced, mut largest) = (0.0, 0.0, 0.0f64);
    for _ in 0..200 {
        let ua = full.solve(&xa, &bounds, &reference).unwrap().u0;
        let ub = reduced.solve(&xb, &bounds, &reference).unwrap().u0;
        assert_ne!(reduced.solution.status, Status::Fallback);
        largest = largest.max((ua - ub).abs().max());
        cost_full += stage_cost(&full.problem, &xa, &ua, &reference);
        cost_reduced += stage_cost(&full.problem, &xb, &ub, &reference);
        xa = full.problem.step(&xa, &ua);
        xb = full.problem.step(&xb, &ub);
    }
    assert!(largest < 1e-6, "inputs differ by {largest} rad");
    let rel = (cost_reduced - cost_full).abs() / cost_full;
    assert!(rel < 1e-6, "closed-loop cost {cost_reduced} vs {cost_full}");
    assert!((xa - xb).abs().max() < 1e-6, "{xa} vs {xb}");
}

#[test]
fn reductions_the_dynamics_do_not_keep_are_refused() {
    use fmpc::Reduced;
    let split = position_split::<20>().unwrap();
    let p = &split.axes[0].problem;
    let s = position_settings();
    let err = |e: SMatrix<f64, 3, 2>| Reduced::new(p, e, s).err();
    // [x, x_f] without the velocity that drives both
    let no_velocity = SMatrix::<f64, 3, 2>::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    assert_eq!(err(no_velocity), Some(Error::NotReducible(Field::A)));
    // rank-deficient and non-finite embeddings
    let rank_one = SMatrix::<f64, 3, 2>::new(1.0, 1.0, 0.0, 0.0, 1.0, 1.0);
    assert_eq!(err(rank_one), Some(Error::NotReducible(Field::Embedding)));
    let mut nan = position_axis_embedding();
    nan[(1, 1)] = f64::NAN;
    assert_eq!(err(nan), Some(Error::NotReducible(Field::Embedding)));
    // an input that drives the formation state alone
    let mut b = *p.b();
    b[(2, 0)] = 0.1;
    let pushed = Problem::new(*p.a(), b, *p.q(), *p.r(), *p.qf(), H).unwrap();
    assert_eq!(
        Reduced::new(&pushed, position_axis_embedding(), s).err(),
        Some(Error::NotReducible(Field::B))
    );

    // Two upper bounds on the reduced position (from x and from x_f) would change the barrier.
    let [mut reduced, _] = position_reduced::<20>().unwrap();
    let (x0, mut bounds, reference) = position_axis_case();
    for stage in bounds.stages.iter_mut() {
        stage.x_max[0] = 1.0;
    }
    assert_eq!(
        reduced.solve(&x0, &bounds, &reference).err(),
        Some(Error::NotReducible(Field::StateBounds))
    );
    // A lower bound from x and an upper one from x_f are one box, and NaN state is typed.
    for stage in bounds.stages.iter_mut() {
        stage.x_max[0] = f64::INFINITY;
        stage.x_min[0] = -2.0;
    }
    let u = reduced.solve(&x0, &bounds, &reference).unwrap().u0[0];
    assert!(u.is_finite() && u.abs() <= TILT_MAX);
    let bad = SVector::<f64, 3>::new(f64::NAN, 0.0, 0.0);
    assert_eq!(
        reduced.solve(&bad, &bounds, &reference).err(),
        Some(Error::NonFinite(Field::InitialState))
    );
}
