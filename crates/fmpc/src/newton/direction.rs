//! The Newton direction of the infeasible-start barrier method: the block-tridiagonal KKT
//! system solved by a Riccati-like recursion (Wang & Boyd §III-B), the scalar-input variant,
//! and the residual of the linear system the direction solves.

use super::*;

/// Diagonal of `Φ_{x_{t+1}}⁻¹` when it is the constant diagonal `(2Q)⁻¹`/`(2Q_f)⁻¹`.
#[inline(always)]
pub(super) fn diag_inv<'a, N: Dim, M: Dim>(
    st: &Stage<N, M>,
    c: &'a Consts<N, M>,
    last: bool,
) -> Option<&'a OVector<f64, N>>
where
    DefaultAllocator: Alloc<N, M>,
{
    match (st.x_bounded, last) {
        (false, false) if c.q_diag => Some(&c.q2_inv_d),
        (false, true) if c.qf_diag => Some(&c.qf2_inv_d),
        _ => None,
    }
}

/// Newton direction of (2.4) from the KKT system
/// `[Φ Cᵀ; C 0] [Δz; Δν] = −[r_d; r_p]`, `Φ = 2H + κPᵀdiag(d)²P`, solved by its
/// structure (Wang & Boyd §III-B), at the point whose residual and barrier Hessians
/// ([`residual`], [`move_along`]) the stages hold:
///
/// 1. `Φ` is block diagonal (`Φ_{u_t} = 2R + κ diag(∇²φ)`, `Φ_{x_t} = 2Q + κ diag(∇²φ)`);
///    invert each block (diagonal fast path; constant blocks precomputed).
/// 2. `Y = CΦ⁻¹Cᵀ` is block tridiagonal with
///    `Y_tt = BΦ_{u_t}⁻¹Bᵀ + Φ_{x_{t+1}}⁻¹ + AΦ_{x_t}⁻¹Aᵀ` and `Y_{t,t−1} = −AΦ_{x_t}⁻¹`;
///    factor `Y = LLᵀ` blockwise: `L_{t,t−1} = Y_{t,t−1}L_{t−1,t−1}⁻ᵀ`,
///    `L_tt L_ttᵀ = Y_tt − L_{t,t−1}L_{t,t−1}ᵀ`.
/// 3. Solve `YΔν = r_p − CΦ⁻¹r_d` by forward/backward substitution.
/// 4. `Δz = −Φ⁻¹(r_d + CᵀΔν)`.
///
/// Cost `O(T(n+m)³)`. Returns `false` on a failed factorisation or non-finite step.
#[inline]
pub(super) fn newton_direction<N: Dim, M: Dim, H: Horizon>(
    stages: &mut [Stage<N, M>],
    c: &Consts<N, M>,
    p: &Problem<N, M, H>,
    sc: &mut Scratch<N, M>,
) -> bool
where
    DefaultAllocator: Alloc<N, M>,
{
    if p.b.ncols() == 1 {
        return newton_direction_scalar(stages, c, p, sc);
    }
    let horizon = stages.len();
    // Forward pass: Φ⁻¹ blocks, Y blocks, block Cholesky, forward substitution.
    for t in 0..horizon {
        let (head, tail) = stages.split_at_mut(t);
        let prev = head.last();
        let cur = &mut tail[0];
        let last = t + 1 == horizon;

        // Φ_{u_t}⁻¹
        let m = cur.u.nrows();
        if c.r_diag {
            cur.phi_u_inv.fill(0.0);
            for j in 0..m {
                cur.phi_u_inv[(j, j)] = 1.0 / (c.r2[(j, j)] + cur.hess_u[j]);
            }
        } else {
            sc.mmm.copy_from(&c.r2);
            for j in 0..m {
                sc.mmm[(j, j)] += cur.hess_u[j];
            }
            if !inverse_spd(&sc.mmm, &mut sc.mmm2, &mut cur.phi_u_inv) {
                return false;
            }
        }

        // Φ_{x_{t+1}}⁻¹ (only recomputed when x_{t+1} carries a barrier)
        if cur.x_bounded {
            let (w, diag) = if last {
                (&c.qf2, c.qf_diag)
            } else {
                (&c.q2, c.q_diag)
            };
            let n = cur.x.nrows();
            if diag {
                cur.phi_x_inv.fill(0.0);
                for j in 0..n {
                    cur.phi_x_inv[(j, j)] = 1.0 / (w[(j, j)] + cur.hess_x[j]);
                }
            } else {
                sc.mnn.copy_from(w);
                for j in 0..n {
                    sc.mnn[(j, j)] += cur.hess_x[j];
                }
                if !inverse_spd(&sc.mnn, &mut sc.mnn2, &mut cur.phi_x_inv) {
                    return false;
                }
            }
        }
        let phi_x_inv = if cur.x_bounded {
            &cur.phi_x_inv
        } else if last {
            &c.qf2_inv
        } else {
            &c.q2_inv
        };

        // Y_tt = B Φ_u⁻¹ Bᵀ + Φ_{x_{t+1}}⁻¹ (+ A Φ_{x_t}⁻¹ Aᵀ below); the barrier-free
        // part is a precomputed constant when neither x_t nor x_{t+1} is bounded.
        let const_y = !cur.x_bounded && prev.is_some_and(|pv| !pv.x_bounded);
        // (lower triangles only: `cholesky_inv` never reads the strict upper one)
        if const_y {
            copy_lower(&mut cur.l_diag, if last { &c.y_last } else { &c.y_mid });
        } else {
            copy_lower(&mut cur.l_diag, phi_x_inv);
        }
        if c.r_diag {
            // B diag(φ) Bᵀ = Σ_k φ_k b_k b_kᵀ; Φ_u⁻¹ r_{d,u} elementwise.
            for k in 0..m {
                let phi = cur.phi_u_inv[(k, k)];
                syr_lower_col(&mut cur.l_diag, phi, &p.b, k);
                sc.vm[k] = phi * cur.rd_u[k];
            }
        } else {
            sc.mnm.gemm(1.0, &p.b, &cur.phi_u_inv, 0.0);
            for k in 0..m {
                cur.l_diag.ger(1.0, &sc.mnm.column(k), &p.b.column(k), 1.0);
            }
            gemv(&mut sc.vm, 1.0, &cur.phi_u_inv, &cur.rd_u, 0.0);
        }

        // w_x = Φ_{x_{t+1}}⁻¹ r_{d,x_{t+1}}, Φ_u⁻¹ r_{d,u}: β_t = r_{p,t} − (CΦ⁻¹r_d)_t
        match diag_inv(cur, c, last) {
            Some(d) => cur.w_x.zip_zip_apply(d, &cur.rd_x, |w, d, r| *w = d * r),
            None => gemv(&mut cur.w_x, 1.0, phi_x_inv, &cur.rd_x, 0.0),
        }
        cur.dnu.copy_from(&cur.rp);
        cur.dnu -= &cur.w_x;
        gemv(&mut cur.dnu, 1.0, &p.b, &sc.vm, 1.0);

        if let Some(prev) = prev {
            // Blocks coupling to x_t (owned by the previous stage).
            // L_{t,t−1} = Y_{t,t−1} L_{t−1,t−1}⁻ᵀ ; Y_tt − L_{t,t−1} L_{t,t−1}ᵀ
            if prev.x_bounded {
                cur.l_off.gemm(-1.0, &p.a, &prev.phi_x_inv, 0.0);
                cur.l_diag.gemm(-1.0, &cur.l_off, &c.at, 1.0);
                right_solve_lower_tr_inv(&prev.l_diag, &prev.l_dinv, &mut cur.l_off);
            } else {
                if !const_y {
                    cur.l_diag += &c.a_q2inv_at;
                }
                right_solve_lower_tr_inv_from(
                    &c.neg_a_q2inv,
                    &prev.l_diag,
                    &prev.l_dinv,
                    &mut cur.l_off,
                );
            }
            gemv(&mut cur.dnu, 1.0, &p.a, &prev.w_x, 1.0);
            sub_xxt_lower(&mut cur.l_diag, &cur.l_off);
            // forward substitution: y_t = L_tt⁻¹(β_t − L_{t,t−1} y_{t−1})
            gemv(&mut cur.dnu, -1.0, &cur.l_off, &prev.dnu, 1.0);
        }
        if !cholesky_inv(&mut cur.l_diag, &mut cur.l_dinv) {
            return false;
        }
        solve_lower_inv(&cur.l_diag, &cur.l_dinv, &mut cur.dnu);
    }

    // Backward pass: Δν_t = L_tt⁻ᵀ(y_t − L_{t+1,t}ᵀ Δν_{t+1}); Δz = −Φ⁻¹(r_d + CᵀΔν).
    let mut finite = 0.0;
    for t in (0..horizon).rev() {
        let (head, tail) = stages.split_at_mut(t + 1);
        let cur = &mut head[t];
        let next = tail.first();
        let last = next.is_none();
        if let Some(nx) = next {
            gemv_tr(&mut cur.dnu, -1.0, &nx.l_off, &nx.dnu, 1.0);
        }
        solve_lower_tr_inv(&cur.l_diag, &cur.l_dinv, &mut cur.dnu);

        // Δu_t = −Φ_u⁻¹(r_{d,u} − BᵀΔν_t)
        sc.vm.copy_from(&cur.rd_u);
        gemv(&mut sc.vm, -1.0, &c.bt, &cur.dnu, 1.0);
        if c.r_diag {
            for k in 0..sc.vm.nrows() {
                cur.du[k] = -cur.phi_u_inv[(k, k)] * sc.vm[k];
            }
        } else {
            gemv(&mut cur.du, -1.0, &cur.phi_u_inv, &sc.vm, 0.0);
        }

        // Δx_{t+1} = −Φ_x⁻¹(r_{d,x} + Δν_t − AᵀΔν_{t+1})
        sc.vn.copy_from(&cur.rd_x);
        sc.vn += &cur.dnu;
        if let Some(nx) = next {
            gemv(&mut sc.vn, -1.0, &c.at, &nx.dnu, 1.0);
        }
        let phi_x_inv = if cur.x_bounded {
            &cur.phi_x_inv
        } else if last {
            &c.qf2_inv
        } else {
            &c.q2_inv
        };
        match diag_inv(cur, c, last) {
            Some(d) => cur.dx.zip_zip_apply(d, &sc.vn, |x, d, v| *x = -d * v),
            None => gemv(&mut cur.dx, -1.0, phi_x_inv, &sc.vn, 0.0),
        }
        finite += cur.du.sum() + cur.dx.sum() + cur.dnu.sum();
    }
    finite.is_finite()
}

/// `gd_x = WΔx_{t+1} + Δν_t − AᵀΔν_{t+1}` of one stage (`W` = 2Q or 2Q_f).
#[inline(always)]
pub(super) fn gd_x_stage<N: Dim, M: Dim>(
    st: &mut Stage<N, M>,
    w: &[f64],
    diag: bool,
    dnu_next: Option<&OVector<f64, N>>,
    at: &[f64],
    n: usize,
) where
    DefaultAllocator: Alloc<N, M>,
{
    let dx = &st.dx.as_slice()[..n];
    let dnu = &st.dnu.as_slice()[..n];
    let gd = &mut st.gd_x.as_mut_slice()[..n];
    if diag {
        for j in 0..n {
            gd[j] = w[j + j * n] * dx[j] + dnu[j];
        }
    } else {
        gd.fill(0.0);
        for j in 0..n {
            let xj = dx[j];
            for i in 0..n {
                gd[i] += w[i + j * n] * xj;
            }
        }
        for j in 0..n {
            gd[j] += dnu[j];
        }
    }
    if let Some(nx) = dnu_next {
        // gd −= Aᵀ nx, as axpys over the columns of the stored Aᵀ (contiguous, no
        // horizontal reductions).
        let nx = &nx.as_slice()[..n];
        for r in 0..n {
            let col = &at[r * n..(r + 1) * n];
            let v = nx[r];
            for j in 0..n {
                gd[j] -= col[j] * v;
            }
        }
    }
}

/// Newton direction for a scalar input (`m = 1`) by the Riccati recursion of the same
/// KKT system (identical direction to [`newton_direction`] up to roundoff).
///
/// Backward: with `V_{t+1}(y) = ½yᵀP_{t+1}y + p_{t+1}ᵀy` the cost-to-go of `Δx_{t+1}`
/// (`P_T = Φ_{x_T}`, `p_T = r_{d,x_T}`), `Δx_{t+1} = AΔx_t + bΔu_t − r_{p,t}` gives
/// `s_t = Φ_{u_t} + bᵀP b`, `Δu_t = K_tΔx_t + k_t` with `K_t = −(P b)ᵀA/s_t`,
/// `k_t = −(bᵀh + r_{d,u_t})/s_t`, `h = p − P r_{p,t}`, and
/// `P_t = Φ_{x_t} + AᵀPA − (AᵀPb)(AᵀPb)ᵀ/s_t`, `p_t = r_{d,x_t} + Aᵀ(h + Pb k_t)`.
/// Forward: `Δx_0 = 0`, `Δν_t = −(P_{t+1}Δx_{t+1} + p_{t+1})`.
///
/// One scalar division per stage (no `n×n` Cholesky, no square roots, no Φ_x
/// inversion), `O(T n³)` with small constants. Per stage it stores `P_{t+1}` in
/// `l_diag`, `p_{t+1}` in `w_x`, `K_t` in `l_dinv` and `k_t` in `du`.
#[inline]
pub(super) fn newton_direction_scalar<N: Dim, M: Dim, H: Horizon>(
    stages: &mut [Stage<N, M>],
    c: &Consts<N, M>,
    p: &Problem<N, M, H>,
    sc: &mut Scratch<N, M>,
) -> bool
where
    DefaultAllocator: Alloc<N, M>,
{
    let horizon = stages.len();
    let n = p.a.nrows();
    let a = &p.a.as_slice()[..n * n];
    // Aᵀ (loop invariant, stored once in `Consts`): every Aᵀ·v below is a sum of
    // contiguous column axpys instead of strided dot products.
    let at = &c.at.as_slice()[..n * n];
    let b = &p.b.as_slice()[..n];
    let r2 = c.r2.as_slice()[0];
    let q2 = &c.q2.as_slice()[..n * n];
    let qf2 = &c.qf2.as_slice()[..n * n];
    // The recursion's running P_{t+1}, p_{t+1} and its PA, Pb, h, K live in locals for
    // n ≤ LOCAL_STATES (registers, for `Const` sizes): each stage reads what the stage
    // after wrote, and through memory those loads waited for the stores to retire (stores
    // of single entries cannot be forwarded to the wider loads that read them, a stall on
    // the critical path). Larger n use the scratch; the arithmetic is the same.
    let mut local_p = [0.0f64; LOCAL_STATES * LOCAL_STATES];
    let mut local_pa = [0.0f64; LOCAL_STATES * LOCAL_STATES];
    let mut local_v = [[0.0f64; LOCAL_STATES]; 4];
    let [local_pv, local_pb, local_hv, local_k] = &mut local_v;
    let (pmat, pa, pvec, pb, hv, kv) = if n <= LOCAL_STATES {
        (
            &mut local_p[..n * n],
            &mut local_pa[..n * n],
            &mut local_pv[..n],
            &mut local_pb[..n],
            &mut local_hv[..n],
            &mut local_k[..n],
        )
    } else {
        (
            &mut sc.mnn.as_mut_slice()[..n * n],
            &mut sc.mnn2.as_mut_slice()[..n * n],
            &mut sc.vn.as_mut_slice()[..n],
            &mut sc.vn2.as_mut_slice()[..n],
            &mut sc.vn3.as_mut_slice()[..n],
            // N × M is an n-vector for m = 1
            &mut sc.mnm.as_mut_slice()[..n],
        )
    };
    pmat.copy_from_slice(qf2);
    pvec.copy_from_slice(&stages[horizon - 1].rd_x.as_slice()[..n]);
    for t in (0..horizon).rev() {
        let (head, tail) = stages.split_at_mut(t);
        let cur = &mut tail[0];
        // P = Φ_{x_{t+1}} (+ P⁻), p = r_{d,x_{t+1}} (+ p⁻): the stage after left `2Q + P⁻`
        // and `r_{d,x} + p⁻` in `pmat`, `pvec` (Q_f and r_{d,x_T} at the last stage).
        if cur.x_bounded {
            for j in 0..n {
                pmat[j + j * n] += cur.hess_x[j];
            }
        }
        // kept for the forward pass
        cur.l_diag.as_mut_slice()[..n * n].copy_from_slice(pmat);
        cur.w_x.as_mut_slice()[..n].copy_from_slice(pvec);
        // Φ_{u_t}, s_t = Φ_u + bᵀPb, h = p − P r_p
        let phi_u = r2 + cur.hess_u[0];
        let rp = &cur.rp.as_slice()[..n];
        hv.copy_from_slice(pvec);
        pb.fill(0.0);
        for j in 0..n {
            let (bj, rj) = (b[j], rp[j]);
            for i in 0..n {
                pb[i] += pmat[i + j * n] * bj;
                hv[i] -= pmat[i + j * n] * rj;
            }
        }
        let mut s = phi_u;
        let mut bh = cur.rd_u[0];
        for i in 0..n {
            s += b[i] * pb[i];
            bh += b[i] * hv[i];
        }
        if !(s > 0.0) || !s.is_finite() {
            return false;
        }
        let inv_s = 1.0 / s;
        let k = -bh * inv_s;
        cur.du[0] = k;
        cur.phi_u_inv.as_mut_slice()[0] = inv_s;
        if t == 0 {
            break;
        }
        // g = AᵀPb, K = −g/s; p⁻ = Aᵀ(h + Pb k) = Aᵀh + g k; P⁻ = AᵀPA + K gᵀ
        // (= AᵀPA − g gᵀ/s), on top of 2Q and r_{d,x} of stage t − 1. Everything but the
        // last `g k` and `K gᵀ` terms is summed first: it does not wait for the division,
        // and each stage's critical path (P → s → 1/s → P⁻) ends in one multiply-add.
        let g = &mut *kv;
        pvec.copy_from_slice(&head[t - 1].rd_x.as_slice()[..n]);
        g.fill(0.0);
        for r in 0..n {
            let col = &at[r * n..(r + 1) * n];
            let (pr, hr) = (pb[r], hv[r]);
            for i in 0..n {
                g[i] += col[i] * pr;
                pvec[i] += col[i] * hr;
            }
        }
        for i in 0..n {
            pvec[i] += g[i] * k;
        }
        // PA (column j of PA = Σ_r P[:, r] A[r, j]), then P is overwritten by P⁻.
        pa.fill(0.0);
        for j in 0..n {
            for r in 0..n {
                let arj = a[r + j * n];
                for i in 0..n {
                    pa[i + j * n] += pmat[i + r * n] * arj;
                }
            }
        }
        let gain = &mut cur.l_dinv.as_mut_slice()[..n];
        for i in 0..n {
            gain[i] = -g[i] * inv_s;
        }
        // whole columns (column j of AᵀPA is Σ_r Aᵀ[:, r] PA[r, j]); the two triangles
        // agree to roundoff
        for j in 0..n {
            let col = &mut pmat[j * n..(j + 1) * n];
            col.copy_from_slice(&q2[j * n..(j + 1) * n]);
            for r in 0..n {
                let prj = pa[r + j * n];
                for i in 0..n {
                    col[i] += at[i + r * n] * prj;
                }
            }
            let gj = g[j];
            for i in 0..n {
                col[i] += gj * gain[i];
            }
        }
    }
    // Forward: Δu_t = K_tΔx_t + k_t, Δx_{t+1} = AΔx_t + bΔu_t − r_p, Δν_t = −(PΔx + p);
    // fused with the direction residual (see [`direction_residual`]): `gd_u`, `gp` of
    // stage t and `gd_x` of stage t − 1 (which needs Δν_t).
    let mut finite = 0.0;
    // fused step-length scan (see [`step_scan`]; whether the full step fits, without
    // dividing); plain compares: all values finite here unless `finite` reports otherwise.
    let mut full_step = true;
    let (mut d_max, mut v_max) = (0.0f64, 0.0f64);
    let ax = &mut sc.vn.as_mut_slice()[..n];
    for t in 0..horizon {
        let (head, tail) = stages.split_at_mut(t);
        let cur = &mut tail[0];
        let prev = head.last_mut();
        let mut du = cur.du[0];
        ax.fill(0.0);
        if let Some(pv) = prev.as_deref() {
            let kv = &cur.l_dinv.as_slice()[..n];
            let dxp = &pv.dx.as_slice()[..n];
            for i in 0..n {
                du += kv[i] * dxp[i];
            }
            for j in 0..n {
                let xj = dxp[j];
                for i in 0..n {
                    ax[i] += a[i + j * n] * xj;
                }
            }
        }
        cur.du[0] = du;
        let rp = &cur.rp.as_slice()[..n];
        let dx = &mut cur.dx.as_mut_slice()[..n];
        let gp = &mut cur.gp.as_mut_slice()[..n];
        for i in 0..n {
            // (Δu_t last: the forward recursion waits only for b·Δu_t)
            let bu = b[i] * du;
            let v = (ax[i] - rp[i]) + bu;
            dx[i] = v;
            gp[i] = v - ax[i] - bu;
        }
        let pmat = &cur.l_diag.as_slice()[..n * n];
        let pvec = &cur.w_x.as_slice()[..n];
        let dnu = &mut cur.dnu.as_mut_slice()[..n];
        for i in 0..n {
            dnu[i] = -pvec[i];
        }
        for j in 0..n {
            let xj = dx[j];
            for i in 0..n {
                dnu[i] -= pmat[i + j * n] * xj;
            }
        }
        let mut btn = 0.0;
        for i in 0..n {
            btn += b[i] * dnu[i];
        }
        cur.gd_u[0] = r2 * du - btn;
        finite += du;
        for i in 0..n {
            finite += dx[i] + dnu[i];
        }
        let u = cur.u[0];
        full_step &= fits(u, du, cur.u_lo[0], cur.u_hi[0]);
        d_max = fmax(d_max, du.abs());
        v_max = fmax(v_max, u.abs());
        let (xs, nus) = (&cur.x.as_slice()[..n], &cur.nu.as_slice()[..n]);
        if cur.x_bounded {
            let (lo, hi) = (&cur.x_lo.as_slice()[..n], &cur.x_hi.as_slice()[..n]);
            for i in 0..n {
                full_step &= fits(xs[i], dx[i], lo[i], hi[i]);
            }
        }
        for i in 0..n {
            d_max = fmax(d_max, fmax(dx[i].abs(), dnu[i].abs()));
            v_max = fmax(v_max, fmax(xs[i].abs(), nus[i].abs()));
        }
        if let Some(pv) = prev {
            // gd_x,t−1 = 2QΔx_t + Δν_{t−1} − AᵀΔν_t
            gd_x_stage(pv, q2, c.q_diag, Some(&cur.dnu), at, n);
        }
        if t + 1 == horizon {
            gd_x_stage(cur, qf2, c.qf_diag, None, at, n);
        }
    }
    sc.full_step = full_step;
    sc.d_max = d_max;
    sc.v_max = v_max;
    finite.is_finite()
}

/// Change of the affine part of the residual along the Newton direction, per stage:
/// `gd_u = 2RΔu_t − BᵀΔν_t`, `gd_x = 2QΔx_{t+1} + Δν_t − AᵀΔν_{t+1}` (Q_f, no `Δν_T`
/// at the last stage), `gp = Δx_{t+1} − AΔx_t − BΔu_t` (`Δx_0 = 0`). With them,
/// `r(z + sΔz, ν + sΔν) = r + s·(gd, gp) + κPᵀ(d(z + sΔz) − d(z))` exactly (the
/// residual is affine except for the barrier gradient), so a line-search trial costs
/// `O(T(n + m))` without matrix products. Once per direction, `O(T(n + m)²)`.
#[inline]
pub(super) fn direction_residual<N: Dim, M: Dim, H: Horizon>(
    stages: &mut [Stage<N, M>],
    c: &Consts<N, M>,
    p: &Problem<N, M, H>,
) where
    DefaultAllocator: Alloc<N, M>,
{
    let horizon = stages.len();
    for t in 0..horizon {
        let (head, tail) = stages.split_at_mut(t);
        let Some((cur, next)) = tail.split_first_mut() else {
            break;
        };
        let last = t + 1 == horizon;
        if c.r_diag {
            for j in 0..cur.du.nrows() {
                cur.gd_u[j] = c.r2[(j, j)] * cur.du[j];
            }
        } else {
            gemv(&mut cur.gd_u, 1.0, &c.r2, &cur.du, 0.0);
        }
        gemv(&mut cur.gd_u, -1.0, &c.bt, &cur.dnu, 1.0);

        let (w, diag) = if last {
            (&c.qf2, c.qf_diag)
        } else {
            (&c.q2, c.q_diag)
        };
        if diag {
            for j in 0..cur.dx.nrows() {
                cur.gd_x[j] = w[(j, j)] * cur.dx[j] + cur.dnu[j];
            }
        } else {
            gemv(&mut cur.gd_x, 1.0, w, &cur.dx, 0.0);
            cur.gd_x += &cur.dnu;
        }
        if let Some(nx) = next.first() {
            gemv(&mut cur.gd_x, -1.0, &c.at, &nx.dnu, 1.0);
        }

        cur.gp.copy_from(&cur.dx);
        if let Some(prev) = head.last() {
            gemv(&mut cur.gp, -1.0, &p.a, &prev.dx, 1.0);
        }
        gemv(&mut cur.gp, -1.0, &p.b, &cur.du, 1.0);
    }
}
