//! Shared test/bench helpers: the identical QP for Clarabel, closed-loop simulation,
//! a deterministic RNG. Included by the tests and (via `#[path]`) by the benchmark.
#![allow(dead_code, missing_docs)]

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
    SupportedConeT, ZeroConeT,
};
use fmpc::linalg::Alloc;
use fmpc::{Bounds, Fmpc, Horizon, Problem, Reference, Settings, WarmStart};
use nalgebra::{DefaultAllocator, Dim, OVector};

/// QP (2.3) in Clarabel form: min ½zᵀPz + qᵀz, Az + s = b, s ∈ {0}^{nT} × R₊^l,
/// z = (u_0, x_1, …, u_{T−1}, x_T). The objective equals the fmpc objective minus
/// constants (P = 2·blkdiag(R, Q, …, R, Q_f)).
pub struct Qp {
    pub p: CscMatrix<f64>,
    pub q: Vec<f64>,
    pub a: CscMatrix<f64>,
    pub b: Vec<f64>,
    pub cones: Vec<SupportedConeT<f64>>,
    pub n: usize,
    pub m: usize,
    pub horizon: usize,
}

pub fn build_qp<N: Dim, M: Dim, H: Horizon>(
    prob: &Problem<N, M, H>,
    x0: &OVector<f64, N>,
    bounds: &Bounds<N, M, H>,
    reference: &Reference<N, M, H>,
) -> Qp
where
    DefaultAllocator: Alloc<N, M>,
{
    let (n, m, horizon) = (prob.n(), prob.m(), prob.horizon().len());
    let nz = horizon * (n + m);
    let (ui, xi) = (|t: usize| t * (n + m), |t: usize| t * (n + m) + m); // offsets of u_t, x_{t+1}
    let (mut pi, mut pj, mut pv) = (vec![], vec![], vec![]);
    let mut q = vec![0.0; nz];
    for (t, r) in reference.stages.as_ref().iter().enumerate() {
        for i in 0..m {
            for j in i..m {
                pi.push(ui(t) + i);
                pj.push(ui(t) + j);
                pv.push(2.0 * prob.r()[(i, j)]);
            }
            q[ui(t) + i] = -2.0 * (0..m).map(|j| prob.r()[(i, j)] * r.u[j]).sum::<f64>();
        }
        let w = if t + 1 == horizon {
            prob.qf()
        } else {
            prob.q()
        };
        for i in 0..n {
            for j in i..n {
                pi.push(xi(t) + i);
                pj.push(xi(t) + j);
                pv.push(2.0 * w[(i, j)]);
            }
            q[xi(t) + i] = -2.0 * (0..n).map(|j| w[(i, j)] * r.x[j]).sum::<f64>();
        }
    }
    let p = CscMatrix::new_from_triplets(nz, nz, pi, pj, pv);
    let (mut ai, mut aj, mut av, mut b) = (vec![], vec![], vec![], vec![]);
    for t in 0..horizon {
        for i in 0..n {
            let row = t * n + i;
            ai.push(row);
            aj.push(xi(t) + i);
            av.push(1.0);
            for j in 0..m {
                ai.push(row);
                aj.push(ui(t) + j);
                av.push(-prob.b()[(i, j)]);
            }
            if t == 0 {
                b.push((0..n).map(|j| prob.a()[(i, j)] * x0[j]).sum());
            } else {
                for j in 0..n {
                    ai.push(row);
                    aj.push(xi(t - 1) + j);
                    av.push(-prob.a()[(i, j)]);
                }
                b.push(0.0);
            }
        }
    }
    let neq = b.len();
    let mut row = neq;
    let mut push = |col: usize,
                    sign: f64,
                    rhs: f64,
                    ai: &mut Vec<usize>,
                    aj: &mut Vec<usize>,
                    av: &mut Vec<f64>,
                    b: &mut Vec<f64>| {
        ai.push(row);
        aj.push(col);
        av.push(sign);
        b.push(rhs);
        row += 1;
    };
    for (t, sb) in bounds.stages.as_ref().iter().enumerate() {
        for j in 0..m {
            if sb.u_max[j].is_finite() {
                push(
                    ui(t) + j,
                    1.0,
                    sb.u_max[j],
                    &mut ai,
                    &mut aj,
                    &mut av,
                    &mut b,
                );
            }
            if sb.u_min[j].is_finite() {
                push(
                    ui(t) + j,
                    -1.0,
                    -sb.u_min[j],
                    &mut ai,
                    &mut aj,
                    &mut av,
                    &mut b,
                );
            }
        }
        for j in 0..n {
            if sb.x_max[j].is_finite() {
                push(
                    xi(t) + j,
                    1.0,
                    sb.x_max[j],
                    &mut ai,
                    &mut aj,
                    &mut av,
                    &mut b,
                );
            }
            if sb.x_min[j].is_finite() {
                push(
                    xi(t) + j,
                    -1.0,
                    -sb.x_min[j],
                    &mut ai,
                    &mut aj,
                    &mut av,
                    &mut b,
                );
            }
        }
    }
    let nrows = b.len();
    let a = CscMatrix::new_from_triplets(nrows, nz, ai, aj, av);
    let mut cones = vec![ZeroConeT(neq)];
    if nrows > neq {
        cones.push(NonnegativeConeT(nrows - neq));
    }
    Qp {
        p,
        q,
        a,
        b,
        cones,
        n,
        m,
        horizon,
    }
}

pub fn clarabel_solver(qp: &Qp) -> DefaultSolver<f64> {
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(1e-10)
        .tol_gap_rel(1e-10)
        .tol_feas(1e-10)
        .build()
        .unwrap();
    DefaultSolver::new(&qp.p, &qp.q, &qp.a, &qp.b, &qp.cones, settings).unwrap()
}

/// Solve with Clarabel; returns `(u_0..u_{T−1}, x_1..x_T)` or `None` if not solved.
/// `(u_0..u_{T−1}, x_1..x_T)`.
pub type Trajectories = (Vec<Vec<f64>>, Vec<Vec<f64>>);

pub fn solve_clarabel(qp: &Qp) -> Option<Trajectories> {
    let mut s = clarabel_solver(qp);
    s.solve();
    if !matches!(
        s.solution.status,
        SolverStatus::Solved | SolverStatus::AlmostSolved
    ) {
        return None;
    }
    let z = &s.solution.x;
    let w = qp.n + qp.m;
    let u = (0..qp.horizon)
        .map(|t| z[t * w..t * w + qp.m].to_vec())
        .collect();
    let x = (0..qp.horizon)
        .map(|t| z[t * w + qp.m..(t + 1) * w].to_vec())
        .collect();
    Some((u, x))
}

/// Accurate barrier solve by κ continuation (κ = 1e-1 … 1e-10, reusing the iterate).
pub fn solve_accurate<N: Dim, M: Dim, H: Horizon>(
    f: &mut Fmpc<N, M, H>,
    x0: &OVector<f64, N>,
    bounds: &Bounds<N, M, H>,
    reference: &Reference<N, M, H>,
) -> OVector<f64, M>
where
    DefaultAllocator: Alloc<N, M>,
{
    let saved = f.settings;
    f.reset();
    let mut kappa = 1e-1;
    while kappa >= 1e-10 {
        f.settings = Settings {
            kappa,
            max_newton_steps: 100,
            tolerance: 1e-10,
            warm_start: WarmStart::Reuse,
            ..Settings::default()
        };
        f.solve(x0, bounds, reference).unwrap();
        kappa *= 0.1;
    }
    f.settings = saved;
    f.solution.u0.clone()
}

/// Stage cost `(x − x_ref)ᵀQ(x − x_ref) + (u − u_ref)ᵀR(u − u_ref)` with the stage-0 refs.
pub fn stage_cost<N: Dim, M: Dim, H: Horizon>(
    prob: &Problem<N, M, H>,
    x: &OVector<f64, N>,
    u: &OVector<f64, M>,
    reference: &Reference<N, M, H>,
) -> f64
where
    DefaultAllocator: Alloc<N, M>,
{
    let r0 = &reference.stages.as_ref()[0];
    let dx = x - &r0.x;
    let du = u - &r0.u;
    dx.dot(&(prob.q() * &dx)) + du.dot(&(prob.r() * &du))
}

/// Closed loop with fmpc (warm started): returns the accumulated stage cost.
pub fn closed_loop_fmpc<N: Dim, M: Dim, H: Horizon>(
    f: &mut Fmpc<N, M, H>,
    x0: &OVector<f64, N>,
    bounds: &Bounds<N, M, H>,
    reference: &Reference<N, M, H>,
    steps: usize,
) -> (f64, OVector<f64, N>)
where
    DefaultAllocator: Alloc<N, M>,
{
    f.reset();
    let mut x = x0.clone();
    let mut cost = 0.0;
    for _ in 0..steps {
        let u = f.solve(&x, bounds, reference).unwrap().u0.clone();
        cost += stage_cost(&f.problem, &x, &u, reference);
        x = f.problem.step(&x, &u);
    }
    (cost, x)
}

/// Closed loop with Clarabel's exact QP solution.
pub fn closed_loop_clarabel<N: Dim, M: Dim, H: Horizon>(
    prob: &Problem<N, M, H>,
    x0: &OVector<f64, N>,
    bounds: &Bounds<N, M, H>,
    reference: &Reference<N, M, H>,
    steps: usize,
) -> (f64, OVector<f64, N>)
where
    DefaultAllocator: Alloc<N, M>,
{
    let mut x = x0.clone();
    let mut cost = 0.0;
    for _ in 0..steps {
        let qp = build_qp(prob, &x, bounds, reference);
        let (us, _) = solve_clarabel(&qp).expect("clarabel solved");
        let u = OVector::<f64, M>::from_iterator_generic(
            prob.dims().1,
            nalgebra::U1,
            us[0].iter().copied(),
        );
        cost += stage_cost(prob, &x, &u, reference);
        x = prob.step(&x, &u);
    }
    (cost, x)
}

/// SplitMix64.
pub struct Rng(pub u64);
impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
}
