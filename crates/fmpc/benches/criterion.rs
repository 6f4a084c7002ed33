//! Criterion group: ONE warm-started solve of each thesis problem (coupled, and split
//! where the problem separates into axes) and Clarabel on the identical QP.
//!
//! The warm state is taken from the closed loop of `benches/solver.rs` a few solves
//! after a reference step (the transient, where Newton steps are actually taken):
//! the solver is cloned in that state before every measured solve (clone excluded via
//! `iter_batched_ref`), so every sample is the same warm solve. Clarabel: `solve()`
//! only (setup excluded). Kept short (2 s per function, 20 samples); the flight-loop
//! statistics (median, p99, steps) are in `benches/solver.rs` / `target/fmpc-bench.md`.
#![allow(missing_docs)]

#[path = "../tests/common/mod.rs"]
mod common;

use std::hint::black_box;
use std::time::Duration;

use clarabel::solver::IPSolver;
use common::{build_qp, clarabel_solver};
use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use fmpc::thesis::*;
use fmpc::{Bounds, ConstHorizon, Fmpc, Reference, Settings, Split, StageBounds};
use nalgebra::{Const, SVector};

type H = ConstHorizon<20>;

/// Warm coupled solver after `k` closed-loop solves from `x = 0` towards `x_ref`; returns
/// the solver, the state of the next solve and the reference.
fn warm<const N: usize, const M: usize>(
    f: &mut Fmpc<Const<N>, Const<M>, H>,
    b: &Bounds<Const<N>, Const<M>, H>,
    x_ref: SVector<f64, N>,
    k: usize,
) -> (SVector<f64, N>, Reference<Const<N>, Const<M>, H>) {
    let r = Reference::constant(ConstHorizon, x_ref, SVector::zeros());
    let mut x = SVector::<f64, N>::zeros();
    for _ in 0..k {
        let u = f.solve(&x, b, &r).unwrap().u0;
        x = f.problem.step(&x, &u);
    }
    (x, r)
}

fn warm_split<const N: usize, const M: usize, const NS: usize, const K: usize>(
    s: &mut Split<Const<N>, Const<M>, Const<NS>, Const<1>, H, K>,
    full: &fmpc::Problem<Const<N>, Const<M>, H>,
    b: &Bounds<Const<N>, Const<M>, H>,
    r: &Reference<Const<N>, Const<M>, H>,
    k: usize,
) -> SVector<f64, N> {
    let mut x = SVector::<f64, N>::zeros();
    for _ in 0..k {
        s.solve(&x, b, r).unwrap();
        x = full.step(&x, &s.u0);
    }
    x
}

/// Solves into the transient at which the state is sampled.
const K_WARM: usize = 5;

fn bench_problem<const N: usize, const M: usize>(
    c: &mut Criterion,
    name: &str,
    p: fmpc::Problem<Const<N>, Const<M>, H>,
    s: Settings,
    b: Bounds<Const<N>, Const<M>, H>,
    x_ref: SVector<f64, N>,
) {
    let mut f = Fmpc::new(p.clone(), s).unwrap();
    let (x, r) = warm(&mut f, &b, x_ref, K_WARM);
    c.bench_function(&format!("{name}/fmpc"), |bch| {
        bch.iter_batched_ref(
            || f.clone(),
            |f| black_box(f.solve(black_box(&x), &b, &r).unwrap().u0),
            BatchSize::SmallInput,
        )
    });
    let qp = build_qp(&p, &x, &b, &r);
    c.bench_function(&format!("{name}/clarabel"), |bch| {
        bch.iter_batched_ref(
            || clarabel_solver(&qp),
            |s| {
                s.solve();
                black_box(s.solution.x[0])
            },
            BatchSize::SmallInput,
        )
    });
}

fn solves(c: &mut Criterion) {
    bench_problem(
        c,
        "altitude 2x1",
        altitude_problem::<20>().unwrap(),
        altitude_settings(),
        altitude_bounds(),
        SVector::from([1.0, 0.0]),
    );
    let pos_ref = SVector::from([1.0, 0.0, -1.0, 0.0, 1.0, -1.0]);
    bench_problem(
        c,
        "position 6x2",
        position_problem::<20>().unwrap(),
        position_settings(),
        position_bounds(),
        pos_ref,
    );
    let att_ref = SVector::from([0.3, 0.0, -0.3, 0.0, 0.3, 0.0]);
    bench_problem(
        c,
        "attitude 6x3",
        attitude_problem::<20>().unwrap(),
        attitude_settings(),
        attitude_bounds(),
        att_ref,
    );

    // split solvers on the same loops
    let (pp, pb) = (position_problem::<20>().unwrap(), position_bounds::<20>());
    let pr = Reference::constant(ConstHorizon, pos_ref, SVector::zeros());
    let mut ps = position_split::<20>().unwrap();
    let x = warm_split(&mut ps, &pp, &pb, &pr, K_WARM);
    c.bench_function("position 6x2/split 2x[3x1]", |bch| {
        bch.iter_batched_ref(
            || ps.clone(),
            |s| black_box(s.solve(black_box(&x), &pb, &pr).unwrap()),
            BatchSize::SmallInput,
        )
    });
    // the position axes as the cascade solves them, formation states eliminated
    let mut pr_axes = position_reduced::<20>().unwrap();
    let axis_data = |k: usize, x: &SVector<f64, 6>| {
        let idx = POSITION_AXES[k];
        let tilt = SVector::<f64, 1>::new(pb.stages[0].u_max[k]);
        (
            SVector::<f64, 3>::from_fn(|i, _| x[idx[i]]),
            Bounds::constant(ConstHorizon, StageBounds::inputs(-tilt, tilt, Const::<3>)),
            Reference::constant(
                ConstHorizon,
                SVector::<f64, 3>::from_fn(|i, _| pos_ref[idx[i]]),
                SVector::zeros(),
            ),
        )
    };
    let mut x = SVector::<f64, 6>::zeros();
    for _ in 0..K_WARM {
        let mut u = SVector::<f64, 2>::zeros();
        for (k, axis) in pr_axes.iter_mut().enumerate() {
            let (x0, b, r) = axis_data(k, &x);
            u[k] = axis.solve(&x0, &b, &r).unwrap().u0[0];
        }
        x = pp.step(&x, &u);
    }
    let data = [axis_data(0, &x), axis_data(1, &x)];
    c.bench_function("position 6x2/split+reduced 2x[2x1]", |bch| {
        bch.iter_batched_ref(
            || pr_axes.clone(),
            |axes| {
                for (axis, (x0, b, r)) in axes.iter_mut().zip(&data) {
                    black_box(axis.solve(black_box(x0), b, r).unwrap());
                }
            },
            BatchSize::SmallInput,
        )
    });
    let (tp, tb) = (attitude_problem::<20>().unwrap(), attitude_bounds::<20>());
    let tr = Reference::constant(ConstHorizon, att_ref, SVector::zeros());
    let mut ts = attitude_split::<20>().unwrap();
    let x = warm_split(&mut ts, &tp, &tb, &tr, K_WARM);
    c.bench_function("attitude 6x3/split 3x[2x1]", |bch| {
        bch.iter_batched_ref(
            || ts.clone(),
            |s| black_box(s.solve(black_box(&x), &tb, &tr).unwrap()),
            BatchSize::SmallInput,
        )
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(20);
    targets = solves
}
criterion_main!(benches);
