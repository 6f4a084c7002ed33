//! Benchmarks: thesis problems at K_max = 5 (coupled and axis-split), Clarabel on the
//! identical QP, a horizon sweep, and a single-solve timing pass (median/p99/max).
#![allow(missing_docs)]

#[path = "../tests/common/mod.rs"]
mod common;

use std::fmt::Write as _;
use std::hint::black_box;
use std::time::{Duration, Instant};

use clarabel::solver::IPSolver;
use common::{Rng, build_qp, clarabel_solver};
use criterion::Criterion;
use fmpc::linalg::Alloc;
use fmpc::thesis::*;
use fmpc::{Bounds, ConstHorizon, Fmpc, Horizon, Reference, Split};
use nalgebra::{Const, DefaultAllocator, Dim, OVector, SVector};

/// A closed-loop driver: a solve step returning the first input, plus the model step.
trait Loop {
    fn n(&self) -> usize;
    fn solve(&mut self, x: &[f64]) -> Vec<f64>;
    fn step(&self, x: &[f64], u: &[f64]) -> Vec<f64>;
    fn reset(&mut self);
}

struct Coupled<const N: usize, const M: usize, const T: usize> {
    f: Fmpc<Const<N>, Const<M>, ConstHorizon<T>>,
    b: Bounds<Const<N>, Const<M>, ConstHorizon<T>>,
    r: Reference<Const<N>, Const<M>, ConstHorizon<T>>,
}

impl<const N: usize, const M: usize, const T: usize> Loop for Coupled<N, M, T> {
    fn n(&self) -> usize {
        N
    }
    fn solve(&mut self, x: &[f64]) -> Vec<f64> {
        let x = SVector::<f64, N>::from_column_slice(x);
        self.f
            .solve(&x, &self.b, &self.r)
            .unwrap()
            .u0
            .as_slice()
            .to_vec()
    }
    fn step(&self, x: &[f64], u: &[f64]) -> Vec<f64> {
        let x = SVector::<f64, N>::from_column_slice(x);
        let u = SVector::<f64, M>::from_column_slice(u);
        self.f.problem.step(&x, &u).as_slice().to_vec()
    }
    fn reset(&mut self) {
        self.f.reset();
    }
}

struct Splitted<const N: usize, const M: usize, const NS: usize, const K: usize> {
    s: Split<Const<N>, Const<M>, Const<NS>, Const<1>, ConstHorizon<20>, K>,
    full: fmpc::Problem<Const<N>, Const<M>, ConstHorizon<20>>,
    b: Bounds<Const<N>, Const<M>, ConstHorizon<20>>,
    r: Reference<Const<N>, Const<M>, ConstHorizon<20>>,
}

impl<const N: usize, const M: usize, const NS: usize, const K: usize> Loop
    for Splitted<N, M, NS, K>
{
    fn n(&self) -> usize {
        N
    }
    fn solve(&mut self, x: &[f64]) -> Vec<f64> {
        let x = SVector::<f64, N>::from_column_slice(x);
        self.s.solve(&x, &self.b, &self.r).unwrap();
        self.s.u0.as_slice().to_vec()
    }
    fn step(&self, x: &[f64], u: &[f64]) -> Vec<f64> {
        let x = SVector::<f64, N>::from_column_slice(x);
        let u = SVector::<f64, M>::from_column_slice(u);
        self.full.step(&x, &u).as_slice().to_vec()
    }
    fn reset(&mut self) {
        self.s.reset();
    }
}

fn coupled<const N: usize, const M: usize, const T: usize>(
    p: fmpc::Problem<Const<N>, Const<M>, ConstHorizon<T>>,
    s: fmpc::Settings,
    b: Bounds<Const<N>, Const<M>, ConstHorizon<T>>,
) -> Coupled<N, M, T> {
    Coupled {
        f: Fmpc::new(p, s).unwrap(),
        b,
        r: Reference::zero(ConstHorizon, Const::<N>, Const::<M>),
    }
}

/// Initial condition generator per problem: steps that saturate the inputs early.
fn initial(name: &str, rng: &mut Rng) -> Vec<f64> {
    let s = rng.uniform(0.5, 1.0) * if rng.below(2) == 0 { 1.0 } else { -1.0 };
    match name {
        "altitude" => vec![s, 0.0],
        n if n.starts_with("position") || n.starts_with("T=") => vec![s, 0.0, -s, 0.0, s, -s],
        _ => vec![0.3 * s, 0.0, -0.3 * s, 0.0, 0.3 * s, 0.0],
    }
}

/// Time `count` warm-started solves in a closed loop restarted every 200 steps.
fn timing_pass(name: &str, l: &mut dyn Loop, count: usize, states: &mut Vec<Vec<f64>>) -> Vec<f64> {
    let mut rng = Rng(42);
    let mut times = Vec::with_capacity(count);
    let mut x = initial(name, &mut rng);
    l.reset();
    for k in 0..count {
        if k % 200 == 0 && k > 0 {
            x = initial(name, &mut rng);
            l.reset();
        }
        let t0 = Instant::now();
        let u = l.solve(black_box(&x));
        times.push(t0.elapsed().as_secs_f64() * 1e6);
        if k % 200 < 20 && states.len() < 100 {
            states.push(x.clone());
        }
        x = l.step(&x, &u);
    }
    times
}

fn pct(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn clarabel_median<N: Dim, M: Dim, H: Horizon>(
    p: &fmpc::Problem<N, M, H>,
    b: &Bounds<N, M, H>,
    r: &Reference<N, M, H>,
    states: &[Vec<f64>],
) -> f64
where
    DefaultAllocator: Alloc<N, M>,
{
    let mut t = Vec::new();
    for _ in 0..3 {
        for x in states {
            let x = OVector::<f64, N>::from_iterator_generic(
                p.dims().0,
                nalgebra::U1,
                x.iter().copied(),
            );
            let qp = build_qp(p, &x, b, r);
            let mut s = clarabel_solver(&qp);
            let t0 = Instant::now();
            s.solve();
            t.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    pct(&t, 0.5)
}

fn criterion_groups(c: &mut Criterion) {
    let mut g = c.benchmark_group("fmpc_kmax5");
    let run = |g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
               name: &str,
               l: &mut dyn Loop| {
        let mut rng = Rng(1);
        let mut x = initial(name, &mut rng);
        let mut k = 0usize;
        g.bench_function(name, |bch| {
            bch.iter(|| {
                if k.is_multiple_of(200) {
                    x = initial(name, &mut rng);
                    l.reset();
                }
                k += 1;
                let u = l.solve(black_box(&x));
                x = l.step(&x, &u);
            })
        });
    };
    run(
        &mut g,
        "altitude",
        &mut coupled(
            altitude_problem::<20>().unwrap(),
            altitude_settings(),
            altitude_bounds(),
        ),
    );
    run(
        &mut g,
        "position",
        &mut coupled(
            position_problem::<20>().unwrap(),
            position_settings(),
            position_bounds(),
        ),
    );
    run(&mut g, "position_split", &mut position_splitted());
    run(
        &mut g,
        "attitude",
        &mut coupled(
            attitude_problem::<20>().unwrap(),
            attitude_settings(),
            attitude_bounds(),
        ),
    );
    run(&mut g, "attitude_split", &mut attitude_splitted());
    g.finish();

    let mut g = c.benchmark_group("clarabel");
    let p = position_problem::<20>().unwrap();
    let x = SVector::<f64, 6>::new(-1.0, 0.0, 1.0, 0.0, -1.0, 1.0);
    let qp = build_qp(
        &p,
        &x,
        &position_bounds(),
        &Reference::zero(ConstHorizon, Const::<6>, Const::<2>),
    );
    g.bench_function("position", |bch| {
        bch.iter_batched(
            || clarabel_solver(&qp),
            |mut s| s.solve(),
            criterion::BatchSize::SmallInput,
        )
    });
    g.finish();

    let mut g = c.benchmark_group("horizon_sweep_position");
    macro_rules! sweep {
        ($($t:literal),*) => {$(
            run(&mut g, concat!("T=", $t), &mut coupled(position_problem::<$t>().unwrap(), position_settings(), position_bounds()));
        )*};
    }
    sweep!(10, 20, 40, 80, 160);
    g.finish();
}

fn position_splitted() -> Splitted<6, 2, 3, 2> {
    Splitted {
        s: position_split::<20>().unwrap(),
        full: position_problem::<20>().unwrap(),
        b: position_bounds(),
        r: Reference::zero(ConstHorizon, Const::<6>, Const::<2>),
    }
}

fn attitude_splitted() -> Splitted<6, 3, 2, 3> {
    Splitted {
        s: attitude_split::<20>().unwrap(),
        full: attitude_problem::<20>().unwrap(),
        b: attitude_bounds(),
        r: Reference::zero(ConstHorizon, Const::<6>, Const::<3>),
    }
}

fn table() {
    const COUNT: usize = 20_000;
    let mut out = String::new();
    writeln!(
        out,
        "| problem | n×m, T | median (µs) | p99 (µs) | max (µs) | Clarabel median (µs) | ratio |"
    )
    .unwrap();
    writeln!(out, "|---|---|---|---|---|---|---|").unwrap();
    let mut row = |name: &str, sizes: &str, l: &mut dyn Loop, clar: &dyn Fn(&[Vec<f64>]) -> f64| {
        let mut states = Vec::new();
        let _ = l.n();
        let mut t = timing_pass(name, l, COUNT, &mut states);
        t.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let med = pct(&t, 0.5);
        let c = clar(&states);
        writeln!(
            out,
            "| {name} | {sizes} | {med:.2} | {:.2} | {:.2} | {c:.1} | {:.0}× |",
            pct(&t, 0.99),
            t[t.len() - 1],
            c / med
        )
        .unwrap();
        med
    };
    let (ap, ab, ar) = (
        altitude_problem::<20>().unwrap(),
        altitude_bounds::<20>(),
        Reference::zero(ConstHorizon::<20>, Const::<2>, Const::<1>),
    );
    let (pp, pb, pr) = (
        position_problem::<20>().unwrap(),
        position_bounds::<20>(),
        Reference::zero(ConstHorizon::<20>, Const::<6>, Const::<2>),
    );
    let (tp, tb, tr) = (
        attitude_problem::<20>().unwrap(),
        attitude_bounds::<20>(),
        Reference::zero(ConstHorizon::<20>, Const::<6>, Const::<3>),
    );
    let ca = |s: &[Vec<f64>]| clarabel_median(&ap, &ab, &ar, s);
    let cp = |s: &[Vec<f64>]| clarabel_median(&pp, &pb, &pr, s);
    let ct = |s: &[Vec<f64>]| clarabel_median(&tp, &tb, &tr, s);
    row(
        "altitude",
        "2×1, 20",
        &mut coupled(ap.clone(), altitude_settings(), ab.clone()),
        &ca,
    );
    row(
        "position (coupled)",
        "6×2, 20",
        &mut coupled(pp.clone(), position_settings(), pb.clone()),
        &cp,
    );
    row(
        "position (split 2×[3×1])",
        "6×2, 20",
        &mut position_splitted(),
        &cp,
    );
    row(
        "attitude (coupled)",
        "6×3, 20",
        &mut coupled(tp.clone(), attitude_settings(), tb.clone()),
        &ct,
    );
    row(
        "attitude (split 3×[2×1])",
        "6×3, 20",
        &mut attitude_splitted(),
        &ct,
    );

    // horizon sweep (coupled position problem)
    let mut pts = Vec::new();
    macro_rules! sweep {
        ($($t:literal),*) => {$({
            let p = position_problem::<$t>().unwrap();
            let b = position_bounds::<$t>();
            let r = Reference::zero(ConstHorizon::<$t>, Const::<6>, Const::<2>);
            let c = |s: &[Vec<f64>]| clarabel_median(&p, &b, &r, s);
            let med = row(concat!("position, T=", $t), concat!("6×2, ", $t), &mut coupled(p.clone(), position_settings(), b.clone()), &c);
            pts.push((($t as f64).ln(), med.ln()));
        })*};
    }
    sweep!(10, 40, 80, 160);
    let p20 = {
        let mut l = coupled(
            position_problem::<20>().unwrap(),
            position_settings(),
            position_bounds::<20>(),
        );
        let mut t = timing_pass("position", &mut l, COUNT, &mut Vec::new());
        t.sort_by(|a, b| a.partial_cmp(b).unwrap());
        pct(&t, 0.5)
    };
    pts.push(((20f64).ln(), p20.ln()));
    let nn = pts.len() as f64;
    let (mx, my) = (
        pts.iter().map(|p| p.0).sum::<f64>() / nn,
        pts.iter().map(|p| p.1).sum::<f64>() / nn,
    );
    let slope = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>()
        / pts.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>();
    writeln!(
        out,
        "\nLog-log slope of median solve time vs T (position, coupled, T = 10…160): {slope:.3}"
    )
    .unwrap();
    writeln!(out, "\n{COUNT} warm-started closed-loop solves per row (restart from a random saturating step every 200 steps); Clarabel: `solve()` only (setup excluded), identical QP, states from the same loops.").unwrap();
    println!("\n{out}");
    let target = std::env::var("CARGO_TARGET_DIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|_| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target"));
    let _ = std::fs::create_dir_all(&target);
    let _ = std::fs::write(target.join("fmpc-bench.md"), out);
}

fn main() {
    let mut c = Criterion::default()
        .measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(20)
        .configure_from_args();
    criterion_groups(&mut c);
    c.final_summary();
    table();
}
