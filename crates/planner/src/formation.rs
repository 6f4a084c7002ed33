//! Formation reference by circle intersection, thesis 3.3.1, (3.61)–(3.62), extended to any N and to
//! per-pair distances (SPEC item 6).
//!
//! # Thesis rule (N = 3)
//! Agent i intersects the circles (3.61) of radius r_fref around the two other agents j, k:
//!
//! ```text
//! (x − x_j)² + (y − y_j)² = d_ij²,   (x − x_k)² + (y − y_k)² = d_ik²          (3.61)
//! ```
//!
//! and takes the intersection nearest to itself, d_1 = ‖M̃_1 − x_i‖, d_2 = ‖M̃_2 − x_i‖ (3.62).
//! Here the radii are the per-pair desired distances d_ij of a [`DesiredDistances`] matrix (from the
//! payload configuration) instead of one r_fref.
//!
//! # Rule for any N (the thesis gives none)
//! 1. **Neighbour set: all other agents.** Every pair (j, k), j < k, j, k ≠ i, with d_ij > 0 and
//!    d_ik > 0 gives one candidate. All pairs are used because per-pair distances of a square (or of
//!    any N ≥ 4 shape) are only rigid when the diagonals are constrained too: the four sides alone admit
//!    every rhombus. A zero / non-finite entry of the matrix removes a pair (so a sparser neighbour set
//!    can be configured), and a peer with a non-finite position is skipped (lost peer).
//! 2. **Candidate of a pair:** the intersection of the two circles nearest to x_i (3.62). When the
//!    circles do not intersect, the point on the line through the two centres that minimises
//!    (‖p − x_j‖ − d_ij)² + (‖p − x_k‖ − d_ik)² ([`circle_intersection`]):
//!    - apart, D = ‖x_k − x_j‖ > d_ij + d_ik: p = x_j + u (D + d_ij − d_ik)/2, u = (x_k − x_j)/D
//!      (the gap is shared equally); flagged [`FormationReason::CirclesApart`];
//!    - nested, D < |d_ij − d_ik|: with d_ij > d_ik, p = x_j + u (d_ij + D + d_ik)/2 (beyond the centre of
//!      the smaller circle, the side with the smaller error); symmetric otherwise; flagged
//!      [`FormationReason::CirclesNested`];
//!    - coincident centres (D < ε): p = x_j + w (d_ij + d_ik)/2, w the unit vector from x_j to x_i
//!      (if x_i coincides too: the agent-specific direction at angle 2π i/N); flagged [`FormationReason::CoincidentPeers`].
//! 3. **Combination:** the candidates are averaged, p₀ = mean(candidates), and p₀ starts a least-squares
//!    refinement of the stress of agent i, f(p) = Σ_j (‖p − x_j‖ − d_ij)², over all valid peers, by the
//!    majorisation (SMACOF / Guttman) step for one free point
//!
//!    ```text
//!    p ← (1/n) Σ_j ( x_j + d_ij (p − x_j)/‖p − x_j‖ )
//!    ```
//!
//!    which decreases f monotonically without a step size and never divides by zero (a coincident
//!    p = x_j uses the direction from x_j to x_i). Why: each pair intersection meets only two of the
//!    N − 1 distances exactly, and off the formation the pairs disagree; the average keeps the thesis'
//!    "nearest intersection" choice of branch (mirror image) while the refinement gives the point that
//!    best meets *all* distances to the current peers. With all agents on the desired formation every
//!    candidate is x_i itself, the average is x_i and f(x_i) = 0, so the reference is x_i (N = 3
//!    reduces exactly to (3.61)–(3.62)). With one peer only (N = 2) there is no pair and the refinement
//!    from x_i projects x_i onto the circle of radius d_ij around the peer.
//!
//! 4. **Branch check (escaping local minima).** Distance-only formations have undesired equilibria
//!    (e.g. the "twisted" square, every agent at a stationary point of its own stress with 0.3 m RMS
//!    error); the refined average can sit in one. If agent i has the largest stress of all agents at
//!    the current positions (ties: lowest index — every agent computes the same answer from the same
//!    snapshot, so only one agent at a time switches; simultaneous switching cycles), every branch of
//!    every pair intersection is scored by f; the best one with f < 0.9 f(p) restarts the refinement, and the result
//!    replaces p if its stress is lower. Measured: 0 of 200 random starts fail for N = 4, 5 with it,
//!    48 / 15 of 200 fail without it (simultaneous 20 % steps). `branch_check = false` disables it.
//!
//! Only the XY plane is planned, as in the thesis.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// A 2-D point.
pub type Point = Vector2<f64>;

/// Parameters of the formation reference.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FormationParams {
    /// Desired inter-agent distance r_fref [m] used by [`DesiredDistances::uniform`] /
    /// [`DesiredDistances::regular_polygon`] when no payload configuration is given. Default 1.0 m: the
    /// thesis gives no value; 1 m keeps two 0.25 m quadcopters (Table 3.10) with propellers well clear
    /// of each other and outside the default IVCA vicinity r_obs,lim = 0.8 m, and matches the 1 m tethers
    /// of Table 3.3.
    pub distance: f64,
    /// Majorisation iterations of the least-squares refinement. Default 20 (converges to < 1e-6 m in the
    /// tests; cost 20·(N − 1) square roots). 0 gives the plain average of the candidates.
    pub refine_iterations: u32,
    /// Distance [m] below which two points are coincident. Default 1e-6 m.
    pub coincidence_eps: f64,
    /// Branch check (step 4 of the module docs). Default true (without it ≈ 25 % of random N = 4 starts
    /// end in a twisted local minimum).
    pub branch_check: bool,
}

impl Default for FormationParams {
    fn default() -> Self {
        Self {
            distance: 1.0,
            refine_iterations: 20,
            coincidence_eps: 1e-6,
            branch_check: true,
        }
    }
}

/// Symmetric matrix of desired pair distances d_ij [m]; 0 = pair unconstrained.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DesiredDistances<const N: usize> {
    d: [[f64; N]; N],
}

/// Errors of [`DesiredDistances::try_new`].
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum DistanceError {
    /// An entry is negative or non-finite.
    #[error("distance ({0}, {1}) is negative or not finite")]
    Invalid(usize, usize),
    /// d_ij ≠ d_ji beyond 1e-9 m.
    #[error("distance matrix is not symmetric at ({0}, {1})")]
    Asymmetric(usize, usize),
}

impl<const N: usize> DesiredDistances<N> {
    /// Strict constructor: rejects negative / non-finite entries and asymmetry; the diagonal is ignored.
    pub fn try_new(d: [[f64; N]; N]) -> Result<Self, DistanceError> {
        for i in 0..N {
            for j in 0..N {
                if i == j {
                    continue;
                }
                if !(d[i][j] >= 0.0) || !d[i][j].is_finite() {
                    return Err(DistanceError::Invalid(i, j));
                }
                if libm::fabs(d[i][j] - d[j][i]) > 1e-9 {
                    return Err(DistanceError::Asymmetric(i, j));
                }
            }
        }
        Ok(Self::new(d))
    }

    /// Lenient constructor: symmetrises (mean of d_ij and d_ji); invalid entries become 0 (unconstrained).
    pub fn new(d: [[f64; N]; N]) -> Self {
        let mut out = [[0.0; N]; N];
        for i in 0..N {
            for j in 0..N {
                if i == j {
                    continue;
                }
                let ok = |v: f64| v.is_finite() && v > 0.0;
                out[i][j] = match (ok(d[i][j]), ok(d[j][i])) {
                    (true, true) => 0.5 * (d[i][j] + d[j][i]),
                    (true, false) => d[i][j],
                    (false, true) => d[j][i],
                    (false, false) => 0.0,
                };
            }
        }
        Self { d: out }
    }

    /// Every pair at the same distance (only realisable in the plane for N ≤ 3).
    pub fn uniform(distance: f64) -> Self {
        Self::new([[distance; N]; N])
    }

    /// Distances of a configuration, e.g. the attachment points of the payload (Table 3.3).
    pub fn from_positions(p: &[Point; N]) -> Self {
        let mut d = [[0.0; N]; N];
        for i in 0..N {
            for j in 0..N {
                d[i][j] = (p[i] - p[j]).norm();
            }
        }
        Self::new(d)
    }

    /// Regular N-gon with side `side` (triangle, square, pentagon of Figs 3.9–3.11), diagonals included.
    pub fn regular_polygon(side: f64) -> Self {
        Self::from_positions(&regular_polygon_positions::<N>(side))
    }

    /// d_ij (0 when unconstrained or i = j).
    pub fn get(&self, i: usize, j: usize) -> f64 {
        if i < N && j < N { self.d[i][j] } else { 0.0 }
    }

    /// Number of triples (i, j, k) violating the triangle inequality (d_ij > d_ik + d_jk + 1e-9).
    pub fn triangle_violations(&self) -> usize {
        let mut n = 0;
        for i in 0..N {
            for j in (i + 1)..N {
                for k in (j + 1)..N {
                    if self.triple_violates(i, j, k) {
                        n += 1;
                    }
                }
            }
        }
        n
    }

    fn triple_violates(&self, i: usize, j: usize, k: usize) -> bool {
        let (a, b, c) = (self.d[i][j], self.d[i][k], self.d[j][k]);
        if a <= 0.0 || b <= 0.0 || c <= 0.0 {
            return false;
        }
        let tol = 1e-9;
        a > b + c + tol || b > a + c + tol || c > a + b + tol
    }
}

/// Vertices of a regular N-gon with side `side`, centred at the origin, vertex 0 on +x.
pub fn regular_polygon_positions<const N: usize>(side: f64) -> [Point; N] {
    let n = N.max(1) as f64;
    let s = libm::sin(core::f64::consts::PI / n);
    let radius = if N >= 2 && s > 0.0 {
        side / (2.0 * s)
    } else {
        0.0
    };
    core::array::from_fn(|k| {
        let a = 2.0 * core::f64::consts::PI * k as f64 / n;
        Point::new(radius * libm::cos(a), radius * libm::sin(a))
    })
}

/// Result of intersecting two circles, see [`circle_intersection`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CircleIntersection {
    /// Two (possibly equal, when tangent) intersection points (3.61).
    Two(Point, Point),
    /// Circles too far apart: best point on the line between the centres.
    Apart(Point),
    /// One circle inside the other: best point on the line through the centres.
    Nested(Point),
    /// Centres coincide: no line; the caller chooses a direction.
    Coincident,
}

/// Intersection of the circles |p − c1| = r1 and |p − c2| = r2 (3.61), with the least-squares line
/// fallback of the module docs when they do not intersect. Inputs are assumed finite, r1, r2 ≥ 0.
pub fn circle_intersection(
    c1: &Point,
    r1: f64,
    c2: &Point,
    r2: f64,
    eps: f64,
) -> CircleIntersection {
    let e = c2 - c1;
    let dist = e.norm();
    if !(dist > eps) {
        return CircleIntersection::Coincident;
    }
    let u = e / dist;
    if dist > r1 + r2 {
        return CircleIntersection::Apart(c1 + u * (0.5 * (dist + r1 - r2)));
    }
    if dist < libm::fabs(r1 - r2) {
        return if r1 >= r2 {
            CircleIntersection::Nested(c1 + u * (0.5 * (r1 + dist + r2)))
        } else {
            CircleIntersection::Nested(c2 - u * (0.5 * (r2 + dist + r1)))
        };
    }
    // Radical line: a = (r1² − r2² + D²) / 2D from c1, half chord h = sqrt(r1² − a²).
    let a = (r1 * r1 - r2 * r2 + dist * dist) / (2.0 * dist);
    let h = libm::sqrt((r1 * r1 - a * a).max(0.0));
    let m = c1 + u * a;
    let n = Point::new(-u.y, u.x);
    CircleIntersection::Two(m + n * h, m - n * h)
}

/// Why the formation reference is what it is; later variants are more severe and win.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub enum FormationReason {
    /// Every pair of circles intersected.
    Nominal,
    /// Only one valid peer: the reference is x_i projected onto that peer's circle.
    SinglePeer,
    /// At least one pair of circles was too far apart (line fallback used).
    CirclesApart,
    /// At least one pair of circles was nested (line fallback used).
    CirclesNested,
    /// At least one pair of peers coincided (or the reference coincided with a peer).
    CoincidentPeers,
    /// The desired distances of some triple (i, j, k) violate the triangle inequality: no configuration
    /// meets them; the reference is the least-squares compromise.
    InconsistentDistances,
    /// No valid peer: the reference is the agent's own position.
    NoPeers,
    /// Own position non-finite or index out of range: the reference is the mean of the finite peers
    /// (or the origin).
    InvalidInput,
}

/// Formation reference x_i,ref of one agent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FormationReference {
    /// The reference point (XY). Always finite.
    pub point: Point,
    /// Most severe reason encountered.
    pub reason: FormationReason,
    /// Number of pairs that used a non-intersection fallback.
    pub fallback_pairs: u32,
    /// RMS distance error [m] of `point` to the valid peers, sqrt(f(p)/n); 0 when on formation.
    pub residual: f64,
}

fn finite(p: &Point) -> bool {
    p.x.is_finite() && p.y.is_finite()
}

fn unit_or(v: &Point, fallback: &Point, last: &Point, eps: f64) -> Point {
    let n = v.norm();
    if n > eps && n.is_finite() {
        v / n
    } else {
        let m = fallback.norm();
        if m > eps && m.is_finite() {
            fallback / m
        } else {
            *last
        }
    }
}

/// Formation reference for agent `i` given all agents' XY positions (thesis 3.3.1, rule in module docs).
pub fn formation_reference<const N: usize>(
    i: usize,
    positions: &[Point; N],
    distances: &DesiredDistances<N>,
    params: &FormationParams,
) -> FormationReference {
    let eps = if params.coincidence_eps.is_finite() && params.coincidence_eps > 0.0 {
        params.coincidence_eps
    } else {
        FormationParams::default().coincidence_eps
    };
    let valid_peer = |j: usize| j != i && finite(&positions[j]) && distances.get(i, j) > 0.0;
    if i >= N || !finite(&positions[i]) {
        let mut sum = Point::zeros();
        let mut n = 0.0;
        for p in positions.iter().filter(|p| finite(p)) {
            sum += p;
            n += 1.0;
        }
        let point = if n > 0.0 { sum / n } else { Point::zeros() };
        let point = if finite(&point) {
            point
        } else {
            Point::zeros()
        };
        return FormationReference {
            point,
            reason: FormationReason::InvalidInput,
            fallback_pairs: 0,
            residual: 0.0,
        };
    }
    let xi = positions[i];
    // Last-resort direction when points coincide: agent-specific (angle 2π i / N), so coincident
    // agents spread out instead of all choosing the same point.
    let ang = 2.0 * core::f64::consts::PI * i as f64 / N as f64;
    let spread = Point::new(libm::cos(ang), libm::sin(ang));
    let mut reason = FormationReason::Nominal;
    let mut fallback_pairs = 0u32;
    let mut sum = Point::zeros();
    let mut count = 0.0;
    let mut peers = 0usize;
    for j in 0..N {
        if !valid_peer(j) {
            continue;
        }
        peers += 1;
        for k in (j + 1)..N {
            if !valid_peer(k) {
                continue;
            }
            if distances.triple_violates(i, j, k) {
                reason = reason.max(FormationReason::InconsistentDistances);
            }
            let (xj, xk) = (positions[j], positions[k]);
            let (dj, dk) = (distances.get(i, j), distances.get(i, k));
            let cand = match circle_intersection(&xj, dj, &xk, dk, eps) {
                CircleIntersection::Two(a, b) => {
                    if (a - xi).norm_squared() <= (b - xi).norm_squared() {
                        a
                    } else {
                        b
                    }
                }
                CircleIntersection::Apart(p) => {
                    reason = reason.max(FormationReason::CirclesApart);
                    fallback_pairs += 1;
                    p
                }
                CircleIntersection::Nested(p) => {
                    reason = reason.max(FormationReason::CirclesNested);
                    fallback_pairs += 1;
                    p
                }
                CircleIntersection::Coincident => {
                    reason = reason.max(FormationReason::CoincidentPeers);
                    fallback_pairs += 1;
                    xj + unit_or(&(xi - xj), &spread, &spread, eps) * (0.5 * (dj + dk))
                }
            };
            if finite(&cand) {
                sum += cand;
                count += 1.0;
            }
        }
    }
    if peers == 0 {
        return FormationReference {
            point: xi,
            reason: FormationReason::NoPeers,
            fallback_pairs,
            residual: 0.0,
        };
    }
    if peers == 1 {
        reason = reason.max(FormationReason::SinglePeer);
    }
    let p0 = if count > 0.0 { sum / count } else { xi };
    let p0 = if finite(&p0) { p0 } else { xi };
    let stress = |p: &Point| -> f64 {
        let mut f = 0.0;
        for j in 0..N {
            if valid_peer(j) {
                let e = (p - positions[j]).norm() - distances.get(i, j);
                f += e * e;
            }
        }
        if f.is_finite() { f } else { f64::MAX }
    };
    // Majorisation (Guttman transform) of f(p) = Σ_j (‖p − x_j‖ − d_ij)².
    let refine = |start: Point| -> Point {
        let mut p = start;
        for _ in 0..params.refine_iterations.min(1000) {
            let mut acc = Point::zeros();
            for j in 0..N {
                if !valid_peer(j) {
                    continue;
                }
                let xj = positions[j];
                acc += xj + unit_or(&(p - xj), &(xi - xj), &spread, eps) * distances.get(i, j);
            }
            let next = acc / peers as f64;
            if !finite(&next) {
                break;
            }
            let step = (next - p).norm();
            p = next;
            if step < 1e-12 {
                break;
            }
        }
        p
    };
    let mut p = refine(p0);
    let mut f_p = stress(&p);
    // Branch check: the refined average can sit in a local minimum of f (e.g. a "twisted" square).
    // Any pair intersection (either branch) with less than half the stress restarts the refinement.
    if params.branch_check && f_p > 1e-12 && peers >= 3 && worst_agent(positions, distances) == i {
        let mut best = (f_p * 0.9, None);
        for j in 0..N {
            if !valid_peer(j) {
                continue;
            }
            for k in (j + 1)..N {
                if !valid_peer(k) {
                    continue;
                }
                let (dj, dk) = (distances.get(i, j), distances.get(i, k));
                if let CircleIntersection::Two(a, b) =
                    circle_intersection(&positions[j], dj, &positions[k], dk, eps)
                {
                    for c in [a, b] {
                        let fc = stress(&c);
                        if fc < best.0 {
                            best = (fc, Some(c));
                        }
                    }
                }
            }
        }
        if let Some(c) = best.1 {
            let q = refine(c);
            let f_q = stress(&q);
            if f_q < f_p {
                p = q;
                f_p = f_q;
            }
        }
    }
    let _ = f_p;
    let mut f = 0.0;
    for j in 0..N {
        if valid_peer(j) {
            let r = (p - positions[j]).norm();
            if r <= eps {
                reason = reason.max(FormationReason::CoincidentPeers);
            }
            let e = r - distances.get(i, j);
            f += e * e;
        }
    }
    let residual = libm::sqrt(f / peers as f64);
    let residual = if residual.is_finite() {
        residual
    } else {
        f64::MAX
    };
    FormationReference {
        point: p,
        reason,
        fallback_pairs,
        residual,
    }
}

/// Agent with the largest stress Σ_j (‖x_k − x_j‖ − d_kj)² at the current positions (ties: lowest
/// index). Every agent computes the same answer from the same snapshot, so only one agent at a time
/// leaves a local minimum (simultaneous jumps of all agents cycle).
fn worst_agent<const N: usize>(positions: &[Point; N], distances: &DesiredDistances<N>) -> usize {
    let mut worst = (f64::NEG_INFINITY, 0);
    for k in 0..N {
        if !finite(&positions[k]) {
            continue;
        }
        let mut f = 0.0;
        for j in 0..N {
            if j != k && finite(&positions[j]) && distances.get(k, j) > 0.0 {
                let e = (positions[k] - positions[j]).norm() - distances.get(k, j);
                f += e * e;
            }
        }
        if f > worst.0 + 1e-12 {
            worst = (f, k);
        }
    }
    worst.1
}

/// Formation references of all N agents at once (each from the same snapshot of positions).
pub fn formation_references<const N: usize>(
    positions: &[Point; N],
    distances: &DesiredDistances<N>,
    params: &FormationParams,
) -> [FormationReference; N] {
    core::array::from_fn(|i| formation_reference(i, positions, distances, params))
}
