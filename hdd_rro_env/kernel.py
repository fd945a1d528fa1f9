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
    v += adaptive-repetitive add-on U1 + U2 from e (:func:`arc_step`)
    RPTC (:func:`rptc_reference`): e -= y_0 before C, the lifted feedforward u_0 added to the
    plant input at each fast sub-sample, the PSG table learned from y (:func:`rptc_learn`)
    for j in 0..N-1:                    input held / changed N times per PES sample
        u = Cu·xf + Du0·v + Du1·w[kN+j];  xf ← Af·xf + Bv·v + Bw·w[kN+j]
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .adaptive_filters import inverse_qr_rls_update, lms_update, ring_dot

__all__ = ["run_loop", "afc_output", "afc_update", "arc_step", "rptc_reference", "rptc_learn"]

# AFC configuration flags (af_cfg[b] = [adapt, kalman, inject])
ADAPT_NONE, ADAPT_FX, ADAPT_MFX = 0, 1, 2
INJECT_REFERENCE, INJECT_INPUT = 0, 1
# adaptive-repetitive configuration (ap[0] = ARC_* indices) and its adaptation modes
ARC_U1, ARC_K, ARC_ADAPT, ARC_N, ARC_MQ, ARC_MH, ARC_CLO, ARC_CHI, ARC_ROLE = range(9)
ARC_FROZEN, ARC_LMS, ARC_RLS = 0, 1, 2
# what the schedulable gain does: scale U1's output, scale K_o's output, LMS μ, RLS 1 - λ
ARC_ROLE_U1, ARC_ROLE_KO, ARC_ROLE_MU, ARC_ROLE_FORGET = 0, 1, 2, 3
# ring buffers of the adaptive-repetitive stage: ŵ1, ŵ2, Dŵ2, R_o ŵ2, δ = R_o D ŵ2, φ = Ĝ2 D ŵ2
RW1, RW2, RDW, RRHO, RDEL, RPHI = range(6)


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
    this sector (eq. 13, R = r·I, one measurement per revolution). The measurement of revolution
    l is the table after revolution l, read when the sector comes round again (the LMS updates
    w[s] at and after the visit): on the first visit after a reset (P < 0, the table still the
    initial one, no information) the filter only starts, P = P(0) = -P; on every later visit
    K = P/(P + r);  d̂(l) = (1 - K)·d̂(l-1) + K·z;  P ← (1 - K)·P;  a = d̂(l).
    ``kal`` = 2 runs the same filter as an estimator only and injects a = z; 0: no filter, a = z."""
    z = _table_dot(s, w, xo, xv)
    if kal == 0:
        return z, z
    p = P[s]
    if p < 0.0:  # first visit since the reset: no measurement yet
        P[s] = -p
        return z, (dh[s] if kal == 1 else z)
    g = p / (p + r)
    dh[s] += g * (z - dh[s])
    P[s] = p - g * p
    return z, (dh[s] if kal == 1 else z)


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


@njit(cache=True, inline="always")
def _ss_out(C, x):
    """C·x (a small dense SISO model's output without feedthrough)."""
    acc = 0.0
    for i in range(x.shape[0]):
        acc += C[i] * x[i]
    return acc


@njit(cache=True, inline="always")
def _ss_advance(A, B, x, u, tmp):
    """x ← A x + B u (small dense SISO model)."""
    n = x.shape[0]
    for i in range(n):
        acc = B[i] * u
        for j in range(n):
            acc += A[i, j] * x[j]
        tmp[i] = acc
    for i in range(n):
        x[i] = tmp[i]


@njit(cache=True, inline="always")
def _lagged(ring, p, lag):
    j = p - lag
    L = ring.shape[0]
    while j < 0:
        j += L
    return ring[j]


@njit(cache=True)
def arc_step(e, gain, ap, x1, x2, x3, xo, rg, th, Ls, work, tmp, t):
    """The adaptive-repetitive add-on of Pérez Arancibia et al. (Figs. 1, 3, 7) for the error
    ``e`` (nm) of sample ``t``; returns the plant-input signal u1 + u2 (input unit).

    U1 = F_o(1 + F_o Ĝ1)⁻¹ as internal-model feedback: ŵ1 = e - Ĝ1 u1, u1 = F_o ŵ1.
    K = K_o + Q·D on the loop G2 (C and U1 on), also internal-model: ŵ2 = e - Ĝ2 u2, u2 = -K ŵ2,
    so that e = (1 - G2 K) w2 = R D w2 (eq. 1) when Ĝ2 = G2. With H = (1 - γ G_i* G_i) q and
    c = γ q G_i* (eq. 4, both non-causal FIRs made causal by z^-N):
      Dŵ2(k) = ŵ2(k) - Σ_j q_j ŵ2(k-N-j)                  internal model D = 1 - q z^-N
      ρ(k) = ŵ2(k) + Σ_j h_j ρ(k-N-j)                      R_o ŵ2
      δ(k) = Dŵ2(k) + Σ_j h_j δ(k-N-j)                     R_o D ŵ2, the desired value of eq. 9
      u_Ko = G_o⁻¹ [Σ_l c_l ρ(k-N+l)]                       K_o ŵ2
      φ(k) = Ĝ2 Dŵ2(k)                                     the regressor of eq. 9
      u2 = -(u_Ko + Σ_i θ_i Dŵ2(k-i))
    and θ adapted by LMS (eq. 9) or inverse QR-RLS. The schedulable ``gain`` (ap[0][ARC_ROLE])
    scales u1 or u_Ko, or is the LMS step (times the design's normalization ap[14][1]) or the
    RLS 1 - λ."""
    cfg = ap[0]
    A1, B1, C1, fo = ap[1], ap[2], ap[3], ap[4]
    A2, B2, C2 = ap[5], ap[6], ap[7]
    qt, ht, ct = ap[8], ap[9], ap[10]
    Ao, Bo, Co, fc = ap[11], ap[12], ap[13], ap[14]
    Lb = rg.shape[1]
    p = t % Lb
    u = 0.0
    if cfg[ARC_U1]:
        w1 = e - _ss_out(C1, x1)
        rg[RW1, p] = w1
        u1 = ring_dot(fo, rg[RW1], p)
        if cfg[ARC_ROLE] == ARC_ROLE_U1:
            u1 *= gain
        _ss_advance(A1, B1, x1, u1, tmp)
        u += u1
    if cfg[ARC_K]:
        N, mq, mH, clo, chi = cfg[ARC_N], cfg[ARC_MQ], cfg[ARC_MH], cfg[ARC_CLO], cfg[ARC_CHI]
        w2 = e - _ss_out(C2, x2)
        rg[RW2, p] = w2
        dw = w2
        for j in range(-mq, mq + 1):
            dw -= qt[j + mq] * _lagged(rg[RW2], p, N + j)
        rg[RDW, p] = dw
        rho = w2
        dl = dw
        for j in range(-mH, mH + 1):
            h = ht[j + mH]
            rho += h * _lagged(rg[RRHO], p, N + j)
            dl += h * _lagged(rg[RDEL], p, N + j)
        rg[RRHO, p] = rho
        rg[RDEL, p] = dl
        kap = 0.0
        for j in range(clo, chi + 1):
            kap += ct[j - clo] * _lagged(rg[RRHO], p, N - j)
        uko = _ss_out(Co, xo) + fc[0] * kap
        _ss_advance(Ao, Bo, xo, kap, tmp)
        if cfg[ARC_ROLE] == ARC_ROLE_KO:
            uko *= gain
        rg[RPHI, p] = _ss_out(C2, x3)
        _ss_advance(A2, B2, x3, dw, tmp)
        u2 = -(uko + ring_dot(th, rg[RDW], p))
        mode = cfg[ARC_ADAPT]
        if mode == ARC_LMS:
            lms_update(th, rg[RPHI], p, gain * fc[1], dl)
        elif mode == ARC_RLS:
            inverse_qr_rls_update(th, Ls, rg[RPHI], p, 1.0 - gain, dl, work)
        _ss_advance(A2, B2, x2, u2, tmp)
        u += u2
    return u


@njit(cache=True, inline="always")
def _q_filtered(P, j, q, m):
    """Σ_t q_t P[(j + t) mod S], t = -m..m: the zero-phase Q filter on the periodic table."""
    S = P.shape[0]
    acc = 0.0
    for t in range(-m, m + 1):
        i = (j + t) % S
        acc += q[t + m] * P[i]
    return acc


@njit(cache=True, inline="always")
def rptc_reference(rp, P, xd, s, u0):
    """RPTC feedforward for the PES sample at sector ``s`` (Fujimoto eqs. 8-11, Fig. 3): the
    desired state x_d[k+1] = [p_f, (p_f[s+2] - p_f[s])/2T_y] at sector s+1 from the PSG table P
    (Q-filtered, preview from the stored period), u_0 = B⁻¹(x_d[k+1] - A x_d[k]) into ``u0`` (N
    values), and y_0 = c x_d[k] returned; x_d advances."""
    m = rp[0][2]
    Binv, A, q, Ty = rp[1], rp[2], rp[3], rp[4][0]
    p0 = _q_filtered(P, s, q, m)
    p1 = _q_filtered(P, s + 1, q, m)
    p2 = _q_filtered(P, s + 2, q, m)
    v1 = (p2 - p0) / (2.0 * Ty)
    d0 = p1 - (A[0, 0] * xd[0] + A[0, 1] * xd[1])
    d1 = v1 - (A[1, 0] * xd[0] + A[1, 1] * xd[1])
    u0[0] = Binv[0, 0] * d0 + Binv[0, 1] * d1
    u0[1] = Binv[1, 0] * d0 + Binv[1, 1] * d1
    y0 = xd[0]
    xd[0] = p1
    xd[1] = v1
    return y0


@njit(cache=True, inline="always")
def rptc_learn(immediate, P, Pn, s, g, y, dirty):
    """PSG learning from the PES ``y`` of the sample at sector ``s`` with gain ``g`` (0: not
    learning): FB-RPTC (``immediate``) P[s] -= g·y in place (eq. 13); otherwise into the copy Pn,
    which replaces P at the first sample without learning (FF-RPTC's stored period, the
    N0-average, eq. 16's re-learning). Returns the learning-in-progress flag."""
    if g > 0.0:
        if immediate:
            P[s] -= g * y
            return 0
        if dirty == 0:
            for i in range(P.shape[0]):
                Pn[i] = P[i]
        Pn[s] -= g * y
        return 1
    if dirty != 0:
        for i in range(P.shape[0]):
            P[i] = Pn[i]
    return 0


# reassociation and FMA contraction only: NaN/inf semantics stay IEEE so the instability check
# holds; results are deterministic for a given build whatever the block sizes
@njit(cache=True, fastmath={"reassoc", "contract"})
def run_loop(n_steps, N, Af, Af_lo, Af_hi, Bv, Bw, Cy, Cu, Du0, Du1, Ac, Bc, Cc, Dc,
             gf_w, gf_sin, gf_cos, gf_c, K, Z, hold,
             table, sector, mPhi, mG, mC, mse, xm, em,
             d, n, w,
             af_cfg, af_w, af_xo, af_xv, af_fo, af_fv, af_s, af_zh, af_zi, af_dh, af_P, MU, RK,
             ap, ar_x1, ar_x2, ar_x3, ar_xo, ar_rg, ar_th, ar_L, ar_t, AG,
             rp, rp_P, rp_Pn, rp_x, rp_dirty, RL,
             xf, xc, gp, active, limit,
             z_out, y_out, u_out, uf_out, rro_out, nrro_out, a_out, ar_out, fail_step):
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
    adaptive-repetitive stage (:func:`arc_step`): parameters ``ap`` (a tuple shared by all
    members; ap[0] all zero: none), states ar_x1/x2/x3/xo (B,·), rings ar_rg (B,6,Lb), taps ar_th
    (B,M), RLS root ar_L (B,M,M), sample counter ar_t (B,), adaptation gain AG (B,rows) held like K;
    RPTC (:func:`rptc_reference`, :func:`rptc_learn`; N = 2): parameters ``rp`` (shared; rp[0][0]
    = 0: none), PSG table rp_P and its learning copy rp_Pn (B,S), x_d rp_x (B,2), learning flag
    rp_dirty (B,) carried, learning gain per sample RL (B,n_steps);
    state xf (B,nf), xc (B,nc), gp (B,ng,2) (the trapezoid's carried term), active (B,) bool;
    outputs z/y/uf/rro/nrro/a/ar (B,n_steps) (ar: the adaptive-repetitive signal), u (B,n_steps*N),
    fail_step (B,) int (-1: none).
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
    has_arc = ap[0][ARC_U1] != 0 or ap[0][ARC_K] != 0
    M_arc = ar_th.shape[1]
    ar_work = np.empty(2 * M_arc)
    ar_tmp = np.empty(max(ar_x1.shape[1], ar_x2.shape[1], ar_xo.shape[1], 1))
    has_rptc = rp[0][0] != 0
    rp_fb = rp[0][1] != 0
    u0 = np.zeros(max(N, 2))
    for b in range(B):
        if not active[b]:
            _zero_from(0, b, N, z_out, y_out, u_out, uf_out, rro_out, nrro_out, a_out, ar_out)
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
        AGb = AG[b]
        x1b, x2b, x3b, xob, rgb, thb, Lb_ = ar_x1[b], ar_x2[b], ar_x3[b], ar_xo[b], ar_rg[b], ar_th[b], ar_L[b]
        tb = ar_t[b]
        Pb, Pnb, xdb, RLb = rp_P[b], rp_Pn[b], rp_x[b], RL[b]
        dirty = rp_dirty[b]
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
            if has_rptc:
                e -= rptc_reference(rp, Pb, xdb, sk, u0)
            ak = 0.0
            if has_afc:
                _, ak = afc_output(sk, kal, RKb[gi], aw, axo, axv, adh, aP)
                if not at_input:
                    e -= ak
            # slow controller
            v = -dc * e - _ss_out(cc, q)
            _ss_advance(Acb, bc, q, e, tmpc)
            if has_afc:
                if at_input:
                    v += ak
                if adapt != ADAPT_NONE:
                    azi = afc_update(sk, adapt, MUb[gi], e, ak, aw, afo, afv, ash, azh, azi)
            ar = 0.0
            if has_arc:
                ar = arc_step(e, AGb[gi], ap, x1b, x2b, x3b, xob, rgb, thb, Lb_, ar_work, ar_tmp, tb)
                tb += 1
                v += ar
            if has_rptc:
                dirty = rptc_learn(rp_fb, Pb, Pnb, sk, RLb[k], yk, dirty)
            # fast part: N input sub-samples
            for j in range(N):
                wj = wb[k * N + j]
                if has_rptc:
                    wj += u0[j]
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
            ar_out[b, k] = ar
            cnt += 1
            if cnt == hold:
                cnt = 0
                gi += 1
            if not (math.isfinite(zk) and abs(zk) <= limit and math.isfinite(uf) and math.isfinite(ak)
                    and math.isfinite(ar)):
                active[b] = False
                fail_step[b] = k
                _zero_from(k + 1, b, N, z_out, y_out, u_out, uf_out, rro_out, nrro_out, a_out, ar_out)
                break
        sector[b] = sec
        af_zi[b] = azi
        ar_t[b] = tb
        rp_dirty[b] = dirty


@njit(cache=True)
def _zero_from(k0, b, N, z_out, y_out, u_out, uf_out, rro_out, nrro_out, a_out, ar_out):
    for k in range(k0, z_out.shape[1]):
        a_out[b, k] = 0.0
        ar_out[b, k] = 0.0
        z_out[b, k] = 0.0
        y_out[b, k] = 0.0
        uf_out[b, k] = 0.0
        rro_out[b, k] = 0.0
        nrro_out[b, k] = 0.0
        for j in range(N):
            u_out[b, k * N + j] = 0.0
