//! Solver benchmark: a realistic flight loop per thesis problem, timed solve by solve.
//!
//! Per row: ONE cold start (reported separately as "cold start"), then
//! [`COUNT`] consecutive warm-started solves of a closed loop (linear plant, the
//! reference steps every [`PERIOD`] solves between two setpoints that saturate the input
//! box; never restarted). Two modes:
//!
//! * `shipped`: the thesis settings (early exit once `‖r‖` is below the tolerance);
//! * `K=5 exact`: the same with `Settings::exact_steps`, i.e. every warm solve takes
//!   exactly K_max = 5 Newton steps (no tolerance or roundoff-floor exit) — the
//!   fixed-K_max mode of fast MPC, whose time per solve is fixed by K_max.
//!
//! Each solve is timed individually with `Instant` (overhead ≈ 20–30 ns, included);
//! the conversion of the state to/from the solver types is outside the timed region.
//! Before each row the identical loop is run once on a clone of the solver (warm-up of
//! caches and branch predictors, not recorded). Clarabel is timed (`solve()` only,
//! setup excluded) on the identical QPs at states/references sampled from the same loop.
//! The T sweep reports two log-log slopes of the fixed-K_max rows: of the median solve
//! time (the work per solve is K_max Newton steps, so this is the cost per step, O(T)),
//! and of the median time divided by the mean Newton steps (the same up to noise).
//!
//! A short criterion group of single warm solves is in `benches/criterion.rs`.
//!
//! Profiling aids (environment): `FMPC_BENCH_ONLY=<substring>[|<substring>…]` runs only the
//! rows whose name contains one of them (the slope then is meaningless), `FMPC_BENCH_COUNT=<n>` sets the
//! solves per row (e.g. for `valgrind --tool=callgrind`), `FMPC_BENCH_HIST=1` prints the
//! median time per Newton-step count to stderr.
//!
//! Writes `target/fmpc-bench.md` (printed by `cargo xtask bench`).
#![allow(missing_docs)]

#[path = "../tests/common/mod.rs"]
mod common;

use std::fmt::Write as _;
use std::hint::black_box;
use std::time::Instant;

use clarabel::solver::IPSolver;
use common::{build_qp, clarabel_solver};
use fmpc::linalg::Alloc;
use fmpc::thesis::*;
use fmpc::{Bounds, ConstHorizon, Fmpc, Horizon, Reduced, Reference, Settings, Split};
use nalgebra::{Const, DefaultAllocator, Dim, OVector, SVector, U1, U2, U3, U6};

/// Timed warm-started solves per row.
const COUNT: usize = 20_000;
/// Warm-up solves (on a clone, not recorded).
const WARMUP: usize = 4_000;
/// Solves between reference steps.
const PERIOD: usize = 200;
/// Loop states (and references) sampled for Clarabel.
const CLARABEL_SAMPLES: usize = 60;

/// A closed loop: the solver under test plus the linear plant and the reference.
trait Loop: Clone {
    /// Set a constant state reference `x_ref` (input reference 0).
    fn set_reference(&mut self, x_ref: &[f64]);
    /// Solve for state `x`; writes `u0`; returns (time in µs, Newton steps).
    fn solve(&mut self, x: &[f64], u: &mut [f64]) -> (f64, usize);
    /// Linear plant `x⁺ = A x + B u`.
    fn step(&self, x: &[f64], u: &[f64]) -> Vec<f64>;
    /// Input box (upper bound, symmetric or not, stage 0): (lo, hi).
    fn input_box(&self) -> (Vec<f64>, Vec<f64>);
    fn m(&self) -> usize;
}

/// Constant state reference `x_ref`, input reference 0.
fn constant_reference<const N: usize, const M: usize, const T: usize>(
    x_ref: &[f64],
) -> Reference<Const<N>, Const<M>, ConstHorizon<T>> {
    Reference::constant(
        ConstHorizon,
        SVector::from_column_slice(x_ref),
        SVector::zeros(),
    )
}

/// The linear plant `x⁺ = A x + B u` of `problem`.
fn plant_step<const N: usize, const M: usize, const T: usize>(
    problem: &fmpc::Problem<Const<N>, Const<M>, ConstHorizon<T>>,
    x: &[f64],
    u: &[f64],
) -> Vec<f64> {
    let x = SVector::<f64, N>::from_column_slice(x);
    let u = SVector::<f64, M>::from_column_slice(u);
    problem.step(&x, &u).as_slice().to_vec()
}

/// The stage-0 input box `(lo, hi)`.
fn stage_zero_box<const N: usize, const M: usize, const T: usize>(
    b: &Bounds<Const<N>, Const<M>, ConstHorizon<T>>,
) -> (Vec<f64>, Vec<f64>) {
    let s = &b.stages[0];
    (s.u_min.as_slice().to_vec(), s.u_max.as_slice().to_vec())
}

#[derive(Clone)]
struct Coupled<const N: usize, const M: usize, const T: usize> {
    f: Fmpc<Const<N>, Const<M>, ConstHorizon<T>>,
    b: Bounds<Const<N>, Const<M>, ConstHorizon<T>>,
    r: Reference<Const<N>, Const<M>, ConstHorizon<T>>,
}

impl<const N: usize, const M: usize, const T: usize> Loop for Coupled<N, M, T> {
    fn set_reference(&mut self, x_ref: &[f64]) {
        self.r = constant_reference(x_ref);
    }
    fn solve(&mut self, x: &[f64], u: &mut [f64]) -> (f64, usize) {
        let x = SVector::<f64, N>::from_column_slice(x);
        let t0 = Instant::now();
        let sol = black_box(self.f.solve(black_box(&x), &self.b, &self.r).unwrap());
        let dt = t0.elapsed();
        u.copy_from_slice(sol.u0.as_slice());
        (dt.as_secs_f64() * 1e6, sol.newton_steps)
    }
    fn step(&self, x: &[f64], u: &[f64]) -> Vec<f64> {
        plant_step(&self.f.problem, x, u)
    }
    fn input_box(&self) -> (Vec<f64>, Vec<f64>) {
        stage_zero_box(&self.b)
    }
    fn m(&self) -> usize {
        M
    }
}

#[derive(Clone)]
struct Splitted<const N: usize, const M: usize, const NS: usize, const K: usize> {
    s: Split<Const<N>, Const<M>, Const<NS>, Const<1>, ConstHorizon<20>, K>,
    full: fmpc::Problem<Const<N>, Const<M>, ConstHorizon<20>>,
    b: Bounds<Const<N>, Const<M>, ConstHorizon<20>>,
    r: Reference<Const<N>, Const<M>, ConstHorizon<20>>,
}

impl<const N: usize, const M: usize, const NS: usize, const K: usize> Loop
    for Splitted<N, M, NS, K>
{
    fn set_reference(&mut self, x_ref: &[f64]) {
        self.r = constant_reference(x_ref);
    }
    fn solve(&mut self, x: &[f64], u: &mut [f64]) -> (f64, usize) {
        let x = SVector::<f64, N>::from_column_slice(x);
        let t0 = Instant::now();
        black_box(self.s.solve(black_box(&x), &self.b, &self.r).unwrap());
        let dt = t0.elapsed();
        u.copy_from_slice(self.s.u0.as_slice());
        let steps = self.s.axes.iter().map(|a| a.solution.newton_steps).sum();
        (dt.as_secs_f64() * 1e6, steps)
    }
    fn step(&self, x: &[f64], u: &[f64]) -> Vec<f64> {
        plant_step(&self.full, x, u)
    }
    fn input_box(&self) -> (Vec<f64>, Vec<f64>) {
        stage_zero_box(&self.b)
    }
    fn m(&self) -> usize {
        M
    }
}

/// The position MPC as the cascade flies it: split into its two axes, each solved on
/// `[x, v_x]` with the formation state eliminated ([`Reduced`]). The per-axis copies of
/// the state, bounds and references are inside the timed region, as in [`Split::solve`].
#[derive(Clone)]
struct PositionReduced {
    axes: [Reduced<U3, U2, U1, ConstHorizon<20>>; 2],
    full: fmpc::Problem<U6, U2, ConstHorizon<20>>,
    b: Bounds<U6, U2, ConstHorizon<20>>,
    r: Reference<U6, U2, ConstHorizon<20>>,
    axis_b: [Bounds<U3, U1, ConstHorizon<20>>; 2],
    axis_r: [Reference<U3, U1, ConstHorizon<20>>; 2],
}

fn position_reduced_loop(s: Settings) -> PositionReduced {
    let mut axes = position_reduced::<20>().unwrap();
    for a in &mut axes {
        a.inner.settings = s;
    }
    let one = SVector::<f64, 1>::zeros();
    PositionReduced {
        axes,
        full: position_problem::<20>().unwrap(),
        b: position_bounds(),
        r: Reference::zero(ConstHorizon, Const::<6>, Const::<2>),
        axis_b: core::array::from_fn(|_| {
            Bounds::constant(ConstHorizon, fmpc::StageBounds::inputs(one, one, U3))
        }),
        axis_r: core::array::from_fn(|_| Reference::zero(ConstHorizon, U3, U1)),
    }
}

impl Loop for PositionReduced {
    fn set_reference(&mut self, x_ref: &[f64]) {
        self.r = constant_reference(x_ref);
    }
    fn solve(&mut self, x: &[f64], u: &mut [f64]) -> (f64, usize) {
        let x = SVector::<f64, 6>::from_column_slice(x);
        let t0 = Instant::now();
        let x = black_box(&x);
        let mut steps = 0;
        for (k, idx) in POSITION_AXES.iter().enumerate() {
            let x0 = SVector::<f64, 3>::from_fn(|i, _| x[idx[i]]);
            for (ab, b) in self.axis_b[k].stages.iter_mut().zip(&self.b.stages) {
                ab.u_min[0] = b.u_min[k];
                ab.u_max[0] = b.u_max[k];
                for i in 0..3 {
                    ab.x_min[i] = b.x_min[idx[i]];
                    ab.x_max[i] = b.x_max[idx[i]];
                }
            }
            for (ar, r) in self.axis_r[k].stages.iter_mut().zip(&self.r.stages) {
                ar.u[0] = r.u[k];
                for i in 0..3 {
                    ar.x[i] = r.x[idx[i]];
                }
            }
            let sol = black_box(
                self.axes[k]
                    .solve(&x0, &self.axis_b[k], &self.axis_r[k])
                    .unwrap(),
            );
            u[k] = sol.u0[0];
            steps += sol.newton_steps;
        }
        (t0.elapsed().as_secs_f64() * 1e6, steps)
    }
    fn step(&self, x: &[f64], u: &[f64]) -> Vec<f64> {
        plant_step(&self.full, x, u)
    }
    fn input_box(&self) -> (Vec<f64>, Vec<f64>) {
        stage_zero_box(&self.b)
    }
    fn m(&self) -> usize {
        2
    }
}

fn coupled<const N: usize, const M: usize, const T: usize>(
    p: fmpc::Problem<Const<N>, Const<M>, ConstHorizon<T>>,
    s: Settings,
    b: Bounds<Const<N>, Const<M>, ConstHorizon<T>>,
) -> Coupled<N, M, T> {
    Coupled {
        f: Fmpc::new(p, s).unwrap(),
        b,
        r: Reference::zero(ConstHorizon, Const::<N>, Const::<M>),
    }
}

/// Fixed-K_max mode: every warm solve takes exactly K_max Newton steps.
fn fixed(s: Settings) -> Settings {
    Settings {
        exact_steps: true,
        ..s
    }
}

/// The two setpoints of a problem (the reference alternates `+sp`, `−sp`). Position:
/// the formation states `x_f, y_f` follow `x, y` (their difference is the
/// uncontrollable mode, 0 here).
fn setpoint(name: &str) -> Vec<f64> {
    if name.starts_with("altitude") {
        vec![1.0, 0.0]
    } else if name.starts_with("position") {
        vec![1.0, 0.0, -1.0, 0.0, 1.0, -1.0]
    } else {
        vec![0.3, 0.0, -0.3, 0.0, 0.3, 0.0]
    }
}

/// A loop state and the sign of its setpoint (Clarabel sample).
type Sample = (Vec<f64>, f64);

/// Result of one flight loop.
struct Run {
    cold: f64,
    times: Vec<f64>,
    steps: usize,
    step_list: Vec<usize>,
    saturated: usize,
    /// `(state, setpoint sign)` samples for Clarabel.
    samples: Vec<Sample>,
}

/// Cold start at `x = 0` (reference `+sp`), then `count` warm-started solves.
fn flight<L: Loop>(name: &str, l: &mut L, count: usize) -> Run {
    let sp = setpoint(name);
    let n = sp.len();
    let (lo, hi) = l.input_box();
    let mut u = vec![0.0; l.m()];
    let mut x = vec![0.0; n];
    let mut sign = 1.0;
    l.set_reference(&sp);
    let (cold, _) = l.solve(&x, &mut u);
    x = l.step(&x, &u);
    let mut run = Run {
        cold,
        times: Vec::with_capacity(count),
        steps: 0,
        step_list: Vec::new(),
        saturated: 0,
        samples: Vec::new(),
    };
    let every = count / CLARABEL_SAMPLES;
    for k in 1..=count {
        if k % PERIOD == 0 {
            sign = -sign;
            let r: Vec<f64> = sp.iter().map(|v| sign * v).collect();
            l.set_reference(&r);
        }
        if k % every == 0 {
            run.samples.push((x.clone(), sign));
        }
        let (t, s) = l.solve(&x, &mut u);
        run.times.push(t);
        run.steps += s;
        run.step_list.push(s);
        if u.iter()
            .zip(lo.iter().zip(&hi))
            .any(|(v, (l, h))| *v <= l + 1e-3 * (h - l) || *v >= h - 1e-3 * (h - l))
        {
            run.saturated += 1;
        }
        x = l.step(&x, &u);
    }
    run
}

fn pct(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// Median Clarabel `solve()` time over the sampled loop states (3 repetitions).
fn clarabel_median<N: Dim, M: Dim, H: Horizon>(
    p: &fmpc::Problem<N, M, H>,
    b: &Bounds<N, M, H>,
    name: &str,
    samples: &[Sample],
) -> f64
where
    DefaultAllocator: Alloc<N, M>,
{
    let (n, m) = p.dims();
    let sp = setpoint(name);
    let mut t = Vec::new();
    for _ in 0..3 {
        for (x, sign) in samples {
            let x = OVector::<f64, N>::from_iterator_generic(n, nalgebra::U1, x.iter().copied());
            let xr = OVector::<f64, N>::from_iterator_generic(
                n,
                nalgebra::U1,
                sp.iter().map(|v| sign * v),
            );
            let r = Reference::constant(p.horizon(), xr, OVector::zeros_generic(m, nalgebra::U1));
            let qp = build_qp(p, &x, b, &r);
            let mut s = clarabel_solver(&qp);
            let t0 = Instant::now();
            s.solve();
            t.push(t0.elapsed().as_secs_f64() * 1e6);
            black_box(&s.solution.x);
        }
    }
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    pct(&t, 0.5)
}

struct Table {
    out: String,
}

impl Table {
    /// Time both modes of one problem; returns the fixed-K_max (median, mean steps).
    fn problem<L: Loop>(
        &mut self,
        name: &str,
        sizes: &str,
        shipped: L,
        fixed_k: L,
        clar: &dyn Fn(&str, &[Sample]) -> f64,
    ) -> (f64, f64) {
        let mut c = None;
        let mut fixed = (1.0, 1.0);
        let only = std::env::var("FMPC_BENCH_ONLY").ok();
        if only
            .as_deref()
            .is_some_and(|o| !o.split('|').any(|o| name.contains(o)))
        {
            return fixed;
        }
        let count = std::env::var("FMPC_BENCH_COUNT")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(COUNT);
        for (mode, l) in [("shipped", shipped), ("K=5 exact", fixed_k)] {
            // warm-up on a clone (same loop, not recorded)
            flight(name, &mut l.clone(), WARMUP.min(count));
            let mut l = l;
            let mut run = flight(name, &mut l, count);
            let cl = *c.get_or_insert_with(|| clar(name, &run.samples));
            if std::env::var("FMPC_BENCH_HIST").is_ok() {
                let mut h = std::collections::BTreeMap::<usize, Vec<f64>>::new();
                for (t, s) in run.times.iter().zip(&run.step_list) {
                    h.entry(*s).or_default().push(*t);
                }
                for (s, mut v) in h {
                    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
                    eprintln!(
                        "{name} {mode}: steps {s}: {} solves, median {:.2} us",
                        v.len(),
                        pct(&v, 0.5)
                    );
                }
            }
            run.times.sort_by(|a, b| a.partial_cmp(b).unwrap());
            let t = &run.times;
            let med = pct(t, 0.5);
            fixed = (med, run.steps as f64 / count as f64);
            writeln!(
                self.out,
                "| {name} | {sizes} | {mode} | {:.1} | {med:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.0}% | {cl:.0} | {:.0}× |",
                run.cold,
                pct(t, 0.99),
                t[t.len() - 1],
                pct(t, 0.99) / med,
                run.steps as f64 / count as f64,
                100.0 * run.saturated as f64 / count as f64,
                cl / med
            )
            .unwrap();
        }
        fixed
    }
}

fn position_splitted(s: Settings) -> Splitted<6, 2, 3, 2> {
    let mut sp = position_split::<20>().unwrap();
    sp.set_settings(s);
    Splitted {
        s: sp,
        full: position_problem::<20>().unwrap(),
        b: position_bounds(),
        r: Reference::zero(ConstHorizon, Const::<6>, Const::<2>),
    }
}

fn attitude_splitted(s: Settings) -> Splitted<6, 3, 2, 3> {
    let mut sp = attitude_split::<20>().unwrap();
    sp.set_settings(s);
    Splitted {
        s: sp,
        full: attitude_problem::<20>().unwrap(),
        b: attitude_bounds(),
        r: Reference::zero(ConstHorizon, Const::<6>, Const::<3>),
    }
}

fn main() {
    let started = Instant::now();
    let mut tb = Table { out: String::new() };
    writeln!(
        tb.out,
        "| problem | n×m, T | mode | cold start (µs) | median (µs) | p99 (µs) | max (µs) | p99/median | Newton steps (mean) | saturated | Clarabel median (µs) | ratio |"
    )
    .unwrap();
    writeln!(tb.out, "|---|---|---|---|---|---|---|---|---|---|---|---|").unwrap();

    let (ap, ab) = (altitude_problem::<20>().unwrap(), altitude_bounds::<20>());
    let (pp, pb) = (position_problem::<20>().unwrap(), position_bounds::<20>());
    let (tp, tbd) = (attitude_problem::<20>().unwrap(), attitude_bounds::<20>());
    let ca = |n: &str, s: &[Sample]| clarabel_median(&ap, &ab, n, s);
    let cp = |n: &str, s: &[Sample]| clarabel_median(&pp, &pb, n, s);
    let ct = |n: &str, s: &[Sample]| clarabel_median(&tp, &tbd, n, s);

    let (s_alt, s_pos, s_att) = (
        altitude_settings(),
        position_settings(),
        attitude_settings(),
    );
    tb.problem(
        "altitude",
        "2×1, 20",
        coupled(ap.clone(), s_alt, ab.clone()),
        coupled(ap.clone(), fixed(s_alt), ab.clone()),
        &ca,
    );
    let p20 = tb.problem(
        "position (coupled)",
        "6×2, 20",
        coupled(pp.clone(), s_pos, pb.clone()),
        coupled(pp.clone(), fixed(s_pos), pb.clone()),
        &cp,
    );
    tb.problem(
        "position (split 2×[3×1])",
        "6×2, 20",
        position_splitted(s_pos),
        position_splitted(fixed(s_pos)),
        &cp,
    );
    tb.problem(
        "position (split, formation states eliminated: 2×[2×1]; the cascade's)",
        "6×2, 20",
        position_reduced_loop(s_pos),
        position_reduced_loop(fixed(s_pos)),
        &cp,
    );
    tb.problem(
        "attitude (coupled)",
        "6×3, 20",
        coupled(tp.clone(), s_att, tbd.clone()),
        coupled(tp.clone(), fixed(s_att), tbd.clone()),
        &ct,
    );
    tb.problem(
        "attitude (split 3×[2×1])",
        "6×3, 20",
        attitude_splitted(s_att),
        attitude_splitted(fixed(s_att)),
        &ct,
    );

    // Horizon sweep (coupled position problem); slope from the fixed-K_max medians.
    let mut pts = vec![((20f64).ln(), p20.0.ln(), (p20.0 / p20.1).ln())];
    macro_rules! sweep {
        ($($t:literal),*) => {$({
            let p = position_problem::<$t>().unwrap();
            let b = position_bounds::<$t>();
            let c = |n: &str, s: &[Sample]| clarabel_median(&p, &b, n, s);
            let med = tb.problem(
                concat!("position, T=", $t),
                concat!("6×2, ", $t),
                coupled(p.clone(), s_pos, b.clone()),
                coupled(p.clone(), fixed(s_pos), b.clone()),
                &c,
            );
            pts.push((($t as f64).ln(), med.0.ln(), (med.0 / med.1).ln()));
        })*};
    }
    sweep!(10, 40, 80, 160);
    let slope = |y: &dyn Fn(&(f64, f64, f64)) -> f64| {
        let nn = pts.len() as f64;
        let mx = pts.iter().map(|p| p.0).sum::<f64>() / nn;
        let my = pts.iter().map(y).sum::<f64>() / nn;
        pts.iter().map(|p| (p.0 - mx) * (y(p) - my)).sum::<f64>()
            / pts.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>()
    };
    let (s_time, s_step) = (slope(&|p| p.1), slope(&|p| p.2));
    let out = &mut tb.out;
    writeln!(
        out,
        "\nLog-log slope vs T (position, coupled, K=5 exact rows, T = 10, 20, 40, 80, 160): \
         median solve time {s_time:.3}; median time / mean Newton steps (time per Newton step) {s_step:.3}"
    )
    .unwrap();
    writeln!(
        out,
        "\nPer row: one cold start at x = 0 (reported separately, excluded from the statistics), then {COUNT} consecutive \
         warm-started closed-loop solves (linear plant, reference stepping every {PERIOD} solves between ±setpoint, \
         which saturates the input box; no restarts), each timed with `Instant`, after {WARMUP} warm-up solves of the \
         same loop on a clone. `shipped`: thesis settings (early exit at the tolerance); `K=5 exact`: `Settings::exact_steps`, \
         every warm solve takes exactly K_max = 5 Newton steps (no tolerance or roundoff-floor exit). Newton steps: mean per solve (split: \
         summed over the axes). saturated: solves with some |u0| within 0.1% of a bound. Clarabel: `solve()` only \
         (setup excluded), identical QPs at {CLARABEL_SAMPLES} states/references sampled from the same loop, ×3; \
         ratio = Clarabel median / fmpc median. Total bench time {:.0} s.",
        started.elapsed().as_secs_f64()
    )
    .unwrap();
    println!("\n{out}");
    let target = std::env::var("CARGO_TARGET_DIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|_| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target"));
    let _ = std::fs::create_dir_all(&target);
    let _ = std::fs::write(target.join("fmpc-bench.md"), out);
}
