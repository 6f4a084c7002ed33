//! UWB multilateration (section 4.2.1, thesis ref. \[17\]: A. Norrdine, "An algebraic solution to
//! the multilateration problem", IPIN 2012).
//!
//! With the unknown `X = [‖p‖², p_x, p_y, p_z]ᵀ` every range gives one linear equation
//! `[1, −2aᵢᵀ] X = rᵢ² − ‖aᵢ‖²`, so `A X = b`.
//!
//! * Three anchors ([`trilaterate3`]): `X = X_p + t X_h` with the minimum-norm solution `X_p` and
//!   the null vector `X_h` of the 3 × 4 system; the constraint `X₀ = X₁² + X₂² + X₃²` is a
//!   quadratic in `t`, whose two roots are the two mirror solutions. A negative discriminant
//!   (spheres that do not meet because of range noise) is clamped to zero.
//! * Four or more anchors ([`multilaterate`]): weighted least squares on `A X = b`, then
//!   Gauss–Newton iterations on the weighted range residuals (a refinement beyond Norrdine's
//!   linear solution, which is biased with noisy ranges).
//!
//! Computations are done relative to the first anchor (or the anchor centroid) for conditioning.

use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};

/// Why a position was not computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum MultilaterationError {
    /// A range is not finite and positive, or an anchor coordinate or weight is not finite
    /// (weights must also be positive).
    #[error("range, anchor or weight not finite or not positive")]
    BadInput,
    /// Fewer anchors than required, or anchors and ranges of different lengths.
    #[error("not enough anchors")]
    NotEnoughAnchors,
    /// The anchors are collinear.
    #[error("anchors are collinear")]
    Collinear,
    /// Four or more anchors in one plane: the height above the plane is ambiguous.
    #[error("anchors are coplanar")]
    Coplanar,
}

/// A least-squares fix.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fix {
    /// Position \[m\].
    pub position: Vector3<f64>,
    /// Root-mean-square range residual \[m\].
    pub rms_residual: f64,
}

fn check(anchors: &[Vector3<f64>], ranges: &[f64]) -> Result<(), MultilaterationError> {
    if anchors.len() != ranges.len() {
        return Err(MultilaterationError::NotEnoughAnchors);
    }
    let ok = anchors.iter().all(|a| a.iter().all(|c| c.is_finite()))
        && ranges.iter().all(|r| r.is_finite() && *r > 0.0);
    if ok {
        Ok(())
    } else {
        Err(MultilaterationError::BadInput)
    }
}

/// Relative tolerance for collinear / coplanar anchor geometry.
const GEOMETRY_TOL: f64 = 1e-9;

/// Norrdine's closed-form solution for exactly three anchors: both roots of the quadratic
/// (equal when the discriminant was clamped).
pub fn trilaterate3(
    anchors: &[Vector3<f64>; 3],
    ranges: &[f64; 3],
) -> Result<[Vector3<f64>; 2], MultilaterationError> {
    check(anchors, ranges)?;
    let o = anchors[0];
    let a = [Vector3::zeros(), anchors[1] - o, anchors[2] - o];
    let scale = a[1].norm_squared().max(a[2].norm_squared());
    if a[1].cross(&a[2]).norm_squared() <= GEOMETRY_TOL * scale * scale || scale == 0.0 {
        return Err(MultilaterationError::Collinear);
    }
    // Rows [1, −2aᵢᵀ] and b.
    let rows: [Vector4<f64>; 3] =
        core::array::from_fn(|i| Vector4::new(1.0, -2.0 * a[i].x, -2.0 * a[i].y, -2.0 * a[i].z));
    let b = Vector3::from_fn(|i, _| ranges[i] * ranges[i] - a[i].norm_squared());
    // Minimum-norm particular solution X_p = Aᵀ (A Aᵀ)⁻¹ b.
    let aat = Matrix3::from_fn(|i, j| rows[i].dot(&rows[j]));
    let w = aat
        .cholesky()
        .ok_or(MultilaterationError::Collinear)?
        .solve(&b);
    let xp = rows[0] * w[0] + rows[1] * w[1] + rows[2] * w[2];
    // Null vector: generalised cross product (signed 3 × 3 minors).
    let minor = |skip: usize| {
        let cols: [usize; 3] = match skip {
            0 => [1, 2, 3],
            1 => [0, 2, 3],
            2 => [0, 1, 3],
            _ => [0, 1, 2],
        };
        Matrix3::from_fn(|i, j| rows[i][cols[j]]).determinant()
    };
    let xh = Vector4::new(-minor(0), minor(1), -minor(2), minor(3));
    // X₀ = X₁² + X₂² + X₃² for X = X_p + t X_h.
    let qa = xh[1] * xh[1] + xh[2] * xh[2] + xh[3] * xh[3];
    let qb = 2.0 * (xp[1] * xh[1] + xp[2] * xh[2] + xp[3] * xh[3]) - xh[0];
    let qc = xp[1] * xp[1] + xp[2] * xp[2] + xp[3] * xp[3] - xp[0];
    if !(qa > 0.0) || !qa.is_finite() {
        return Err(MultilaterationError::Collinear);
    }
    let disc = (qb * qb - 4.0 * qa * qc).max(0.0);
    let sq = libm::sqrt(disc);
    let t = [(-qb + sq) / (2.0 * qa), (-qb - sq) / (2.0 * qa)];
    let out = t.map(|t| o + Vector3::new(xp[1] + t * xh[1], xp[2] + t * xh[2], xp[3] + t * xh[3]));
    if out.iter().all(|p| p.iter().all(|c| c.is_finite())) {
        Ok(out)
    } else {
        Err(MultilaterationError::BadInput)
    }
}

/// Weighted least squares for four or more anchors. `weights` (default all 1) weight the range
/// equations, e.g. `1/σᵢ²`. Up to 10 Gauss–Newton iterations refine the linear solution.
pub fn multilaterate(
    anchors: &[Vector3<f64>],
    ranges: &[f64],
    weights: Option<&[f64]>,
) -> Result<Fix, MultilaterationError> {
    if anchors.len() < 4 {
        return Err(MultilaterationError::NotEnoughAnchors);
    }
    check(anchors, ranges)?;
    if let Some(w) = weights {
        if w.len() != anchors.len() {
            return Err(MultilaterationError::NotEnoughAnchors);
        }
        if !w.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(MultilaterationError::BadInput);
        }
    }
    let weight = |i: usize| weights.map_or(1.0, |w| w[i]);
    let n = anchors.len() as f64;
    let c = anchors.iter().sum::<Vector3<f64>>() / n;
    // Geometry: eigenvalues of the anchor scatter.
    let mut scatter = Matrix3::zeros();
    for a in anchors {
        let d = a - c;
        scatter += d * d.transpose();
    }
    let mut ev = scatter.symmetric_eigenvalues();
    ev.as_mut_slice()
        .sort_unstable_by(|x, y| x.partial_cmp(y).unwrap_or(core::cmp::Ordering::Equal));
    if !(ev[2] > 0.0) || ev[1] <= GEOMETRY_TOL * ev[2] {
        return Err(MultilaterationError::Collinear);
    }
    if ev[0] <= GEOMETRY_TOL * ev[2] {
        return Err(MultilaterationError::Coplanar);
    }
    // Linear WLS on A X = b (relative to the centroid).
    let mut nm = Matrix4::zeros();
    let mut rhs = Vector4::zeros();
    for (i, a) in anchors.iter().enumerate() {
        let d = a - c;
        let row = Vector4::new(1.0, -2.0 * d.x, -2.0 * d.y, -2.0 * d.z);
        let bi = ranges[i] * ranges[i] - d.norm_squared();
        nm += row * row.transpose() * weight(i);
        rhs += row * (bi * weight(i));
    }
    let x = nm.lu().solve(&rhs).ok_or(MultilaterationError::Coplanar)?;
    let mut p = Vector3::new(x[1], x[2], x[3]);
    // Gauss–Newton on Σ wᵢ (rᵢ − ‖p − aᵢ‖)².
    for _ in 0..10 {
        let mut jtj = Matrix3::zeros();
        let mut jtr = Vector3::zeros();
        for (i, a) in anchors.iter().enumerate() {
            let d = p - (a - c);
            let dist = d.norm();
            if dist <= 0.0 {
                continue;
            }
            let j = d / dist;
            jtj += j * j.transpose() * weight(i);
            jtr += j * ((ranges[i] - dist) * weight(i));
        }
        let Some(step) = jtj.cholesky().map(|ch| ch.solve(&jtr)) else {
            break;
        };
        if !step.iter().all(|s| s.is_finite()) {
            break;
        }
        p += step;
        if step.norm() < 1e-12 {
            break;
        }
    }
    let position = p + c;
    let ss: f64 = anchors
        .iter()
        .zip(ranges)
        .map(|(a, r)| {
            let e = r - (position - a).norm();
            e * e
        })
        .sum();
    let rms_residual = libm::sqrt(ss / n);
    if position.iter().all(|v| v.is_finite()) && rms_residual.is_finite() {
        Ok(Fix {
            position,
            rms_residual,
        })
    } else {
        Err(MultilaterationError::BadInput)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::normal;
    use rand::{SeedableRng, rngs::SmallRng};

    #[test]
    fn norrdine_three_anchor_example_gives_both_published_roots() {
        let anchors = [
            Vector3::new(27.297, -4.953, 1.47),
            Vector3::new(25.475, -6.124, 2.36),
            Vector3::new(22.590, 0.524, 1.2),
        ];
        let roots = trilaterate3(&anchors, &[3.851, 3.875, 3.514]).unwrap();
        let want = [
            Vector3::new(24.3506, -2.4811, 1.6667),
            Vector3::new(24.3123, -2.5205, 1.5365),
        ];
        std::println!("Norrdine roots: {:?}", roots);
        for w in want {
            let best = roots
                .iter()
                .map(|r| (r - w).amax())
                .fold(f64::INFINITY, f64::min);
            assert!(best < 1e-3, "root {w:?} missing from {roots:?}");
        }
        assert!((roots[0] - roots[1]).norm() > 0.05);
    }

    #[test]
    fn degenerate_geometry_and_bad_ranges_are_refused() {
        let line = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 1.0, 1.0),
            Vector3::new(2.0, 2.0, 2.0),
        ];
        assert_eq!(
            trilaterate3(&line, &[1.0, 1.0, 1.0]),
            Err(MultilaterationError::Collinear)
        );
        let tri = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 1.0, 0.0),
        ];
        assert_eq!(
            trilaterate3(&tri, &[1.0, 0.0, 1.0]),
            Err(MultilaterationError::BadInput)
        );
        assert_eq!(
            trilaterate3(&tri, &[1.0, f64::NAN, 1.0]),
            Err(MultilaterationError::BadInput)
        );
        let plane = [
            Vector3::new(0.0, 0.0, 2.0),
            Vector3::new(5.0, 0.0, 2.0),
            Vector3::new(0.0, 5.0, 2.0),
            Vector3::new(5.0, 5.0, 2.0),
        ];
        assert_eq!(
            multilaterate(&plane, &[3.0; 4], None),
            Err(MultilaterationError::Coplanar)
        );
        assert_eq!(
            multilaterate(&plane[..3], &[3.0; 3], None),
            Err(MultilaterationError::NotEnoughAnchors)
        );
        assert_eq!(
            multilaterate(&plane, &[3.0, -1.0, 3.0, 3.0], None),
            Err(MultilaterationError::BadInput)
        );
        let line4 = [line[0], line[1], line[2], Vector3::new(3.0, 3.0, 3.0)];
        assert_eq!(
            multilaterate(&line4, &[3.0; 4], None),
            Err(MultilaterationError::Collinear)
        );
    }

    fn room() -> [Vector3<f64>; 8] {
        [
            Vector3::new(0.0, 0.0, 0.3),
            Vector3::new(6.0, 0.0, 2.5),
            Vector3::new(6.0, 5.0, 0.4),
            Vector3::new(0.0, 5.0, 2.6),
            Vector3::new(3.0, -0.5, 1.2),
            Vector3::new(6.5, 2.5, 1.8),
            Vector3::new(3.0, 5.5, 2.0),
            Vector3::new(-0.5, 2.5, 0.8),
        ]
    }

    #[test]
    fn least_squares_recovers_a_known_point_from_exact_and_noisy_ranges() {
        let anchors = room();
        let truth = Vector3::new(2.2, 3.1, 1.4);
        let exact: [f64; 8] = core::array::from_fn(|i| (truth - anchors[i]).norm());
        for n in [4, 6, 8] {
            let fix = multilaterate(&anchors[..n], &exact[..n], None).unwrap();
            assert!(
                (fix.position - truth).norm() < 1e-9,
                "{n} anchors: {:?}",
                fix.position
            );
            assert!(fix.rms_residual < 1e-9);
        }
        // σ = 5 cm range noise, 200 trials: the mean error stays small.
        let mut rng = SmallRng::seed_from_u64(51);
        let mut worst = 0.0f64;
        let mut mean = 0.0;
        for _ in 0..200 {
            let noisy: [f64; 8] = core::array::from_fn(|i| exact[i] + 0.05 * normal(&mut rng));
            let w = [1.0 / 0.0025; 8];
            let fix = multilaterate(&anchors, &noisy, Some(&w)).unwrap();
            let e = (fix.position - truth).norm();
            worst = worst.max(e);
            mean += e / 200.0;
        }
        std::println!("noisy 8-anchor WLS: mean error {mean:.4} m, worst {worst:.4} m");
        assert!(mean < 0.1 && worst < 0.3);
    }
}
