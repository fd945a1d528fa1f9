"""The compiled per-sample servo loop (numba). Pure array code: no Python objects, no allocation
in the sample loop. :mod:`hdd_rro_env.simulate` wraps it.

Per PES sample k and batch member b (Thum et al. Fig. 2 with a multirate input):
    r = table[sector];  sector ← (sector + 1) mod S          RRO of the current track (nm)
    m = Σ C_m·x_m + σ_e·e[k];  x_m ← Φ_m x_m + G_m σ_e e[k]  NRRO modes, innovations form
    z = Cy·xf + r + m + d[k]            true position error (nm; d: any extra output disturbance)
    y = z + n[k]                        measured PES
    uF = Σ_i F_i(y)                     LTV group filter, trapezoidal (prewarped bilinear)
    a = AFC output (table/LMS/Kalman, :func:`afc_output`)
    e = y + uF - a   (a injected at the reference)   or  e = y + uF, v += a (at the plant input)
    v = -(Cc·xc + Dc·e);  xc ← Ac·xc + Bc·e
    AFC update from e (:func:`afc_update`)
    for j in 0..N-1:                    input held / changed N times per PES sample
        u = Cu·xf + Du0·v + Du1·w[kN+j];  xf ← Af·xf + Bv·v + Bw·w[kN+j]
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["run_loop", "afc_output", "afc_update"]

# AFC configuration flags (af_cfg[b] = [adapt, kalman, inject])
ADAPT_NONE, ADAPT_FX, ADAPT_MFX = 0, 1, 2
INJECT_REFERENCE, INJECT_INPUT = 0, 1


@njit(cache=True, inline="always")
def _table_dot(s, w, off, val):
    """Σ_i val[i]·w[(s - off[i]) mod S]: a periodic regressor (given by its nonzeros) times the
    table at sector s."""
    S = w.shape[0]
    acc = 0.0
    for i in range(off.shape[0]):
        j = s - off[i]
        if j < 0:
            j += S
        acc += val[i] * w[j]
    return acc


@njit(cache=True, inline="always")
def afc_output(s, kal, r, w, xo, xv, dh, P):
    """AFC output for the sample at sector ``s``: returns (z, a).

    z = xᵀ(k)·w (Wu & Tomizuka eq. 2) with the periodic regressor given by its nonzeros: x(k-m)
    = xv[i] for m = (s - xo[i]) mod S. With ``kal``, the injected a is the Kalman estimate of
    this sector (eq. 13, R = r·I, one update per visit, i.e. per revolution):
    a = d̂(l-1);  K = P/(P + r);  d̂(l) = (1 - K)·d̂(l-1) + K·z;  P ← (1 - K)·P.
    ``kal`` = 2 runs the same filter as an estimator only and injects a = z; 0: no filter, a = z."""
    z = _table_dot(s, w, xo, xv)
    if kal == 0:
        return z, z
    d0 = dh[s]
    p = P[s]
    g = p / (p + r)
    dh[s] = d0 + g * (z - d0)
    P[s] = p - g * p
    return z, (d0 if kal == 1 else z)


@njit(cache=True, inline="always")
def afc_update(s, mode, mu, e, a, w, fo, fv, sh, zh, zi):
    """Coefficient update after the error ``e`` of the sample at sector ``s``; returns the next
    history index. FX-LMS (eq. 4): w ← w + μ·x'(k)·e(k). MFX-LMS (eqs. 24-27): the error is
    ε = e + ŝ∗a - x'ᵀw, where a is the signal actually injected (z itself without a Kalman
    filter, as in eq. 26), so the adaptation does not see the loop's delay. The filtered regressor
    x' = ŝ∗x is periodic and given by its nonzeros x'(k-m) = fv[i] for m = (s - fo[i]) mod S
    (for the harmonic AFC of Pérez Arancibia et al. eqs. 14-15 it is the dense phase-advanced
    cosine pattern)."""
    S = w.shape[0]
    eps = e
    if mode == ADAPT_MFX:
        L = zh.shape[0]
        zh[zi] = a
        zp = 0.0
        for j in range(L):
            t = zi - j
            if t < 0:
                t += L
            zp += sh[j] * zh[t]
        eps = e + zp - _table_dot(s, w, fo, fv)
        zi += 1
        if zi == L:
            zi = 0
    g = mu * eps
    for i in range(fo.shape[0]):
        j = s - fo[i]
        if j < 0:
            j += S
        w[j] += g * fv[i]
    return zi


# reassociation and FMA contraction only: NaN/inf semantics stay IEEE so the instability check
# holds; results are deterministic for a given build whatever the block sizes
@njit(cache=True, fastmath={"reassoc", "contract"})
def run_loop(n_steps, N, Af, Af_lo, Af_hi, Bv, Bw, Cy, Cu, Du0, Du1, Ac, Bc, Cc, Dc,
             gf_w, gf_sin, gf_cos, gf_c, K, Z, hold,
             table, sector, mPhi, mG, mC, mse, xm, em,
             d, n, w,
             af_cfg, af_w, af_xo, af_xv, af_fo, af_fv, af_s, af_zh, af_zi, af_dh, af_P, MU, RK,
             xf, xc, gp, active, limit,
             z_out, y_out, u_out, uf_out, rro_out, nrro_out, a_out, fail_step):
    """Advance every active batch member ``n_steps`` PES samples.

    Shapes (B batch, nf fast states, nc controller states, ng sub-filters):
    Af (B,nf,nf) with row i nonzero only in columns Af_lo[b,i]:Af_hi[b,i] (modal or Schur form),
    Bv/Bw/Cy/Cu (B,nf), Du0/Du1 (B,), Ac (B,nc,nc), Bc/Cc (B,nc), Dc (B,);
    gf_* (B,ng); K, Z (B,ceil(n_steps/hold),ng): gains, each row held for ``hold`` samples;
    table (B,S) RRO per sector, sector (B,) carried; modes mPhi (B,M,2,2), mG/mC (B,M,2), mse (B,),
    xm (B,M,2) carried, em (B,n_steps) unit normals; d, n (B,n_steps); w (B,n_steps*N);
    AFC: af_cfg (B,3) int [adapt, kalman, inject], table af_w (B,S) and Kalman estimate/variance
    af_dh, af_P (B,S) carried, regressor nonzeros af_xo/af_xv (B,nx), filtered-regressor
    nonzeros af_fo/af_fv (B,nfr), Ŝ taps af_s (B,L) with the injected-signal history af_zh (B,L)
    and its index af_zi (B,) carried, step size MU and Kalman r RK (B,rows) held like K; nx = 0:
    no AFC;
    state xf (B,nf), xc (B,nc), gp (B,ng,2) (the trapezoid's carried term), active (B,) bool;
    outputs z/y/uf/rro/nrro/a (B,n_steps), u (B,n_steps*N), fail_step (B,) int (-1: none).
    A member whose |z| exceeds ``limit`` or turns non-finite stops (active = False) and records
    the sample in fail_step; its outputs from then on are zero (the caller may pass np.empty).
    """
    B = xf.shape[0]
    nf = xf.shape[1]
    nc = xc.shape[1]
    ng = gp.shape[1]
    S = table.shape[1]
    M = xm.shape[1]
    tmpf = np.empty(nf)
    tmpc = np.empty(nc)
    co = np.empty((ng, 9))
    for b in range(B):
        if not active[b]:
            _zero_from(0, b, N, z_out, y_out, u_out, uf_out, rro_out, nrro_out, a_out)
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
        tab = table[b]
        sec = sector[b]
        Pm = mPhi[b]
        Gm = mG[b]
        Cm = mC[b]
        se = mse[b]
        xmb = xm[b]
        eb = em[b]
        has_afc = af_xo.shape[1] > 0
        adapt = af_cfg[b, 0]
        kal = af_cfg[b, 1]
        at_input = af_cfg[b, 2] == INJECT_INPUT
        aw = af_w[b]
        axo = af_xo[b]
        axv = af_xv[b]
        afo = af_fo[b]
        afv = af_fv[b]
        ash = af_s[b]
        azh = af_zh[b]
        azi = af_zi[b]
        adh = af_dh[b]
        aP = af_P[b]
        MUb = MU[b]
        RKb = RK[b]
        gi = 0
        cnt = 0
        for k in range(n_steps):
            # plant output at the sample instant
            sk = sec
            rk = tab[sec]
            sec += 1
            if sec == S:
                sec = 0
            ek = se * eb[k]
            mk = ek
            for m in range(M):
                x0 = xmb[m, 0]
                x1 = xmb[m, 1]
                mk += Cm[m, 0] * x0 + Cm[m, 1] * x1
                xmb[m, 0] = Pm[m, 0, 0] * x0 + Pm[m, 0, 1] * x1 + Gm[m, 0] * ek
                xmb[m, 1] = Pm[m, 1, 0] * x0 + Pm[m, 1, 1] * x1 + Gm[m, 1] * ek
            zk = rk + mk + db[k]
            for i in range(nf):
                zk += cy[i] * x[i]
            yk = zk + nb[k]
            # group filter (trapezoidal LTV update, state kept across gain changes); the
            # coefficients depend on the gains only, so they are refreshed when a gain row starts
            if cnt == 0:
                for i in range(ng):
                    wi = gw[i]
                    ci = gc[i]
                    zeta = Zb[gi, i]
                    Kk = Kb[gi, i]
                    si = gs[i]
                    m11 = 1.0 + 2.0 * ci * wi * zeta
                    inv = 1.0 / (m11 + ci * ci * wi * wi)
                    co[i, 0] = m11 * inv                    # x0 = co0·p0 + co1·p1
                    co[i, 1] = ci * inv
                    co[i, 2] = -ci * wi * wi * inv          # x1 = co2·p0 + co3·p1
                    co[i, 3] = inv
                    co[i, 4] = Kk * wi * wi * si            # uF_i = co4·x0 + co5·x1 - co6·y
                    co[i, 5] = Kk * (wi * gco[i] + 2.0 * wi * zeta * si)
                    co[i, 6] = Kk * si
                    co[i, 7] = -ci * wi * wi                # p1' = co7·x0 + co8·x1 + c·y
                    co[i, 8] = 1.0 - 2.0 * ci * wi * zeta
            uf = 0.0
            for i in range(ng):
                ci = gc[i]
                # x = M^-1 (p + c·[0, y]),  M = I - c·A
                p0 = g[i, 0]
                p1 = g[i, 1] + ci * yk
                x0 = co[i, 0] * p0 + co[i, 1] * p1
                x1 = co[i, 2] * p0 + co[i, 3] * p1
                uf += co[i, 4] * x0 + co[i, 5] * x1 - co[i, 6] * yk
                # carried term p = (I + cA) x + c·[0, y]
                g[i, 0] = x0 + ci * x1
                g[i, 1] = co[i, 7] * x0 + co[i, 8] * x1 + ci * yk
            e = yk + uf
            ak = 0.0
            if has_afc:
                _, ak = afc_output(sk, kal, RKb[gi], aw, axo, axv, adh, aP)
                if not at_input:
                    e -= ak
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
            if has_afc:
                if at_input:
                    v += ak
                if adapt != ADAPT_NONE:
                    azi = afc_update(sk, adapt, MUb[gi], e, ak, aw, afo, afv, ash, azh, azi)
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
            rro_out[b, k] = rk
            nrro_out[b, k] = mk
            a_out[b, k] = ak
            cnt += 1
            if cnt == hold:
                cnt = 0
                gi += 1
            if not (math.isfinite(zk) and abs(zk) <= limit and math.isfinite(uf) and math.isfinite(ak)):
                active[b] = False
                fail_step[b] = k
                _zero_from(k + 1, b, N, z_out, y_out, u_out, uf_out, rro_out, nrro_out, a_out)
                break
        sector[b] = sec
        af_zi[b] = azi


@njit(cache=True)
def _zero_from(k0, b, N, z_out, y_out, u_out, uf_out, rro_out, nrro_out, a_out):
    for k in range(k0, z_out.shape[1]):
        a_out[b, k] = 0.0
        z_out[b, k] = 0.0
        y_out[b, k] = 0.0
        uf_out[b, k] = 0.0
        rro_out[b, k] = 0.0
        nrro_out[b, k] = 0.0
        for j in range(N):
            u_out[b, k * N + j] = 0.0
