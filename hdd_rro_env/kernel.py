"""The compiled per-sample servo loop (numba). Pure array code: no Python objects, no allocation
in the sample loop. :mod:`hdd_rro_env.simulate` wraps it.

Per PES sample k and batch member b (Thum et al. Fig. 2 with a multirate input):
    z = Cy·xf + d[k]                    true position error (nm)
    y = z + n[k]                        measured PES
    uF = Σ_i F_i(y)                     LTV group filter, trapezoidal (prewarped bilinear)
    e = y + uF
    v = -(Cc·xc + Dc·e);  xc ← Ac·xc + Bc·e
    for j in 0..N-1:                    input held / changed N times per PES sample
        u = Cu·xf + Du0·v + Du1·w[kN+j];  xf ← Af·xf + Bv·v + Bw·w[kN+j]
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["run_loop", "run_modes"]


# reassociation and FMA contraction only: NaN/inf semantics stay IEEE so the instability check
# holds; results are deterministic for a given build whatever the block sizes
@njit(cache=True, fastmath={"reassoc", "contract"})
def run_loop(n_steps, N, Af, Af_lo, Af_hi, Bv, Bw, Cy, Cu, Du0, Du1, Ac, Bc, Cc, Dc,
             gf_w, gf_sin, gf_cos, gf_c, K, Z,
             d, n, w,
             xf, xc, gp, active, limit,
             z_out, y_out, u_out, uf_out, fail_step):
    """Advance every active batch member ``n_steps`` PES samples.

    Shapes (B batch, nf fast states, nc controller states, ng sub-filters):
    Af (B,nf,nf) with row i nonzero only in columns Af_lo[b,i]:Af_hi[b,i] (modal or Schur form),
    Bv/Bw/Cy/Cu (B,nf), Du0/Du1 (B,), Ac (B,nc,nc), Bc/Cc (B,nc), Dc (B,);
    gf_* (B,ng); K, Z (B,n_steps,ng); d, n (B,n_steps); w (B,n_steps*N);
    state xf (B,nf), xc (B,nc), gp (B,ng,2) (the trapezoid's carried term), active (B,) bool;
    outputs z/y/uf (B,n_steps), u (B,n_steps*N), fail_step (B,) int (-1: none).
    A member whose |z| exceeds ``limit`` or turns non-finite stops (active = False) and records
    the sample in fail_step; its outputs from then on are left as they were (zero-filled by the caller).
    """
    B = xf.shape[0]
    nf = xf.shape[1]
    nc = xc.shape[1]
    ng = gp.shape[1]
    tmpf = np.empty(nf)
    tmpc = np.empty(nc)
    for b in range(B):
        if not active[b]:
            continue
        # per-member views: 1-D/2-D contiguous indexing in the hot loop
        A = Af[b]
        lo = Af_lo[b]
        hi = Af_hi[b]
        bv = Bv[b]
        bw = Bw[b]
        cy = Cy[b]
        cu = Cu[b]
        du0 = Du0[b]
        du1 = Du1[b]
        Acb = Ac[b]
        bc = Bc[b]
        cc = Cc[b]
        dc = Dc[b]
        x = xf[b]
        q = xc[b]
        g = gp[b]
        gw = gf_w[b]
        gs = gf_sin[b]
        gco = gf_cos[b]
        gc = gf_c[b]
        Kb = K[b]
        Zb = Z[b]
        db = d[b]
        nb = n[b]
        wb = w[b]
        for k in range(n_steps):
            # plant output at the sample instant
            zk = db[k]
            for i in range(nf):
                zk += cy[i] * x[i]
            yk = zk + nb[k]
            # group filter (trapezoidal LTV update, state kept across gain changes)
            uf = 0.0
            for i in range(ng):
                wi = gw[i]
                ci = gc[i]
                zeta = Zb[k, i]
                Kk = Kb[k, i]
                # x = M^-1 (p + c·[0, y]),  M = I - c·A
                p0 = g[i, 0]
                p1 = g[i, 1] + ci * yk
                m11 = 1.0 + 2.0 * ci * wi * zeta
                det = m11 + ci * ci * wi * wi
                x0 = (m11 * p0 + ci * p1) / det
                x1 = (-ci * wi * wi * p0 + p1) / det
                si = gs[i]
                uf += Kk * (wi * wi * si * x0 + (wi * gco[i] + 2.0 * wi * zeta * si) * x1) - Kk * si * yk
                # carried term p = (I + cA) x + c·[0, y]
                g[i, 0] = x0 + ci * x1
                g[i, 1] = x1 + ci * (-wi * wi * x0 - 2.0 * wi * zeta * x1) + ci * yk
            e = yk + uf
            # slow controller
            v = -dc * e
            for i in range(nc):
                v -= cc[i] * q[i]
            for i in range(nc):
                acc = bc[i] * e
                for j in range(nc):
                    acc += Acb[i, j] * q[j]
                tmpc[i] = acc
            for i in range(nc):
                q[i] = tmpc[i]
            # fast part: N input sub-samples
            for j in range(N):
                wj = wb[k * N + j]
                u = du0 * v + du1 * wj
                for i in range(nf):
                    u += cu[i] * x[i]
                u_out[b, k * N + j] = u
                for i in range(nf):
                    acc = bv[i] * v + bw[i] * wj
                    for m in range(lo[i], hi[i]):
                        acc += A[i, m] * x[m]
                    tmpf[i] = acc
                for i in range(nf):
                    x[i] = tmpf[i]
            z_out[b, k] = zk
            y_out[b, k] = yk
            uf_out[b, k] = uf
            if not (math.isfinite(zk) and abs(zk) <= limit and math.isfinite(uf)):
                active[b] = False
                fail_step[b] = k
                break


@njit(cache=True)
def run_modes(Phi, G, C, se, x, e, out):
    """NRRO modes in innovations form: out[k] = Σ_m C_m·x_m[k] + σ_e·e[k],
    x_m[k+1] = Φ_m x_m[k] + G_m σ_e e[k]. Phi (M,2,2), G, C (M,2), x (M,2) carried, e (n,) N(0,1)."""
    M = Phi.shape[0]
    for k in range(e.shape[0]):
        ek = se * e[k]
        acc = ek
        for m in range(M):
            x0 = x[m, 0]
            x1 = x[m, 1]
            acc += C[m, 0] * x0 + C[m, 1] * x1
            x[m, 0] = Phi[m, 0, 0] * x0 + Phi[m, 0, 1] * x1 + G[m, 0] * ek
            x[m, 1] = Phi[m, 1, 0] * x0 + Phi[m, 1, 1] * x1 + G[m, 1] * ek
        out[k] = acc
