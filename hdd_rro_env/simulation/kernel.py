"""The compiled per-sample servo loop (numba). Pure array code: no Python objects, no allocation
in the sample loop. :mod:`hdd_rro_env.simulation.simulate` wraps it.

The loop and every compensator slot travel as named bundles (``collections.namedtuple``, read by
field name in compiled code): :class:`Plant` (the drive's fast system and controller),
:class:`LoopState` (carried states), :class:`Inputs` (runout tables, mode filters and the block's
random and extra inputs), :class:`Records` (per-sample outputs) and one :class:`Stage` per
compensator slot — ``params`` (fixed by the built design), ``state`` (carried per member) and
``gains`` (the schedulable gains of this block). A slot without a compensator gets its family's
empty stage (same types, zero sizes, so one compiled signature serves every combination).

Per PES sample k and batch member b (Thum et al. Fig. 2 with a multirate input):
    r = table[sector];  sector ← (sector + 1) mod S          RRO of the current track (nm)
    m = Σ C_m·x_m + σ_e·e[k];  x_m ← Φ_m x_m + G_m σ_e e[k]  NRRO modes, innovations form
    z = Cy·xf + r + m + d[k]            true position error (nm; d: any extra output disturbance)
    y = z + n[k]                        measured PES
    uF = Σ_i F_i(y)                     LTV group filter, trapezoidal (prewarped bilinear)
    uL = Σ_i g_i (C_i x_L + D_i y)      linear add-on (a user's filter), x_L ← A x_L + B y
    e = y + uF (+ uL at the error)
    a = AFC output (table/LMS/Kalman, :func:`afc_output`)
    e = e - a   (a injected at the reference)   or  v += a (at the plant input)
    v_p = -(Cc_p·xc + Dc_p·e), p = 0..P-1   one command per actuator path (VCM, PZT, ...);
    xc ← Ac·xc + Bc·e  (+ uL at the plant input of path 0)
    AFC update from e (:func:`afc_update`)
    v += adaptive-repetitive add-on U1 + U2 from e (:func:`arc_step`)
    RPTC (:func:`rptc_reference`): e -= y_0 before C, the lifted feedforward u_0 added to the
    plant input at each fast sub-sample, the PSG table learned from y (:func:`rptc_learn`)
    for j in 0..N-1:                    commands changed N times per PES sample (Tu = Ty/N)
        c = Ch·xh + Dh·v;  xh ← Ah·xh + Bh·v          command filters at Tu (none: c = v)
        c = clip(c, -umax, umax)                    actuator saturation (a stroke limit)
        for r in 0..R-1:                plant substeps at Tc = Tu/R, commands held
            i = (kN + j)R + r
            fine[i] = Cq·xf   (each path's position, or the position)  recorded when asked
            u = Cu·xf + Du0·c + Du1·w[i];  xf ← Af·xf + Σ_p Bv_p·c_p + Bw·w[i]
A single-stage drive is P = 1 with its fast controller part folded into xf (no command filter,
R = 1); a dual-stage drive (the IEEJ benchmark: VCM + PZT, filters at Ty/2, plants at Ty/20) has
P = 2, its multirate filters in (Ah, Bh, Ch, Dh) and R > 1. At a PES sample the measurement is
taken from the state before this sample's substeps (no computation delay beyond the model's).

Two loops compute this, with the same operations in the same order for every member, so the same
numbers bit for bit: :func:`run_loop`, one member after another, and :func:`run_tiled`, the batch
innermost in tiles of :data:`TILE` members (every per-member state and coefficient held
member-last, each step one contiguous loop over the tile's members).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from .adaptive_filters import inverse_qr_rls_update, lms_update, ring_dot

__all__ = ["run_block", "run_loop", "run_tiled", "TILE", "afc_output", "afc_update", "arc_step", "rptc_reference",
           "rptc_learn", "Plant", "LoopState", "Inputs", "Records", "Stage", "GroupFilterParams", "GroupFilterState",
           "AFCParams", "AFCState", "ARCParams", "ARCState", "RPTCParams", "RPTCState", "LinearParams",
           "LinearState", "SLOTS"]

# ---- flags (the only definitions; the family modules import them) ------------------------------
#: AFC adaptation: none, FX-LMS, MFX-LMS
ADAPT_NONE, ADAPT_FX, ADAPT_MFX = 0, 1, 2
#: where an add-on's output enters: at the reference (the controller's error) or the plant input
INJECT_REFERENCE, INJECT_INPUT = 0, 1
#: AFC Kalman filter: none, its estimate injected, estimator only (the LMS output injected)
KALMAN_NONE, KALMAN_INJECTED, KALMAN_ESTIMATOR = 0, 1, 2
#: adaptive-repetitive adaptation of Q
ARC_FROZEN, ARC_LMS, ARC_RLS = 0, 1, 2
#: what the adaptive-repetitive schedulable gain does: scale U1's output, scale K_o's output,
#: LMS μ, RLS 1 - λ
ARC_ROLE_U1, ARC_ROLE_KO, ARC_ROLE_MU, ARC_ROLE_FORGET = 0, 1, 2, 3
# ring buffers of the adaptive-repetitive stage: ŵ1, ŵ2, Dŵ2, R_o ŵ2, δ = R_o D ŵ2, φ = Ĝ2 D ŵ2
RW1, RW2, RDW, RRHO, RDEL, RPHI = range(6)

#: the kernel's compensator slots, in the order run_loop takes them
SLOTS = ("group_filter", "linear", "afc", "arc", "rptc")

# ---- bundles --------------------------------------------------------------------------------
#: the drive of every member (B batch, P actuator paths, nf fast states, nc controller states, nh
#: command-filter states, nq fine outputs): Af (B,nf,nf) with row i nonzero only in columns
#: Af_lo[b,i]:Af_hi[b,i] (modal or Schur form), Bv (B,nf,P), Bw/Cy/Cu (B,nf), Du0 (B,P), Du1 (B,),
#: Cq (B,nq,nf); controller Ac (B,nc,nc), Bc (B,nc), Cc (B,P,nc), Dc (B,P); command filters Ah
#: (B,nh,nh), Bh (B,nh,P), Ch (B,P,nh), Dh (B,P,P); umax (B,P) each command's saturation (inf:
#: none; an actuator's stroke); N command changes per PES sample, R plant substeps per command.
#: The layout of each member's drive, found once when it is set (:func:`plant_layout`): Cu's
#: nonzero span cu_span (B,2), each command-filter row's nonzero columns Ah_lo:Ah_hi (B,nh), and
#: for a plant in 2×2 blocks blk (B,) True, its entries a2 (B,4,nf/2) and the blocks feeding each
#: fine output row grp (B,nq+1)
Plant = namedtuple("Plant", "N R Af Af_lo Af_hi Bv Bw Cy Cu Du0 Du1 Cq Ac Bc Cc Dc Ah Bh Ch Dh umax "
                            "cu_span Ah_lo Ah_hi blk a2 grp")
#: carried loop state: xf (B,nf), xc (B,nc), xh (B,nh) command filters, sector (B,) angular
#: position, xm (B,M,2) NRRO mode states, active (B,) bool (False: stopped)
LoopState = namedtuple("LoopState", "xf xc xh sector xm active")
#: runout and extra inputs of one block: table (B,S) RRO per sector, modes mPhi (B,M,2,2),
#: mG/mC (B,M,2), mse (B,), em (B,n) unit innovations, d/n (B,n) extra output disturbance and
#: sensor noise (nm), w (B,n·N·R) plant-input signal per substep (path 0's input unit), dfine
#: (B,n·N·R) output disturbance per substep (nm; (B,0): none)
Inputs = namedtuple("Inputs", "table mPhi mG mC mse em d n w dfine")
#: per-sample outputs (B,n) — u (B,n·N·R), fine (B,n·N·R,nq) — and fail_step (B,) int (-1: none);
#: a record of width 0 ((B,0), fine (B,0,nq)) was not asked for and is not written
Records = namedtuple("Records", "z y u uf ul rro nrro a ar fine fail_step")
#: one compensator slot: its params, per-member state and this block's gains
Stage = namedtuple("Stage", "params state gains")

#: LTV group filter (Thum et al.): ω_i, sin φ_i, cos φ_i, trapezoid constants c_i (ng,);
#: state gp (B,ng,2), the trapezoid's carried term; gains (K, ζ), each (B,rows,ng)
GroupFilterParams = namedtuple("GroupFilterParams", "w sin cos c")
GroupFilterState = namedtuple("GroupFilterState", "gp")
#: linear add-on: x ← A x + B y, outputs C x + D y (p,), weighted by the gains (B,rows,p), injected
#: at ``inject``; state x (B,n)
LinearParams = namedtuple("LinearParams", "inject A B C D")
LinearState = namedtuple("LinearState", "x")
#: AFC family: adapt (ADAPT_*), kalman (KALMAN_*), inject (INJECT_*); regressor and filtered-regressor
#: nonzeros xo/xv, fo/fv; Ŝ taps s_hat (L,). State: table w, Kalman estimate dh and variance P
#: (B,S), injected-signal history zh (B,L) and its index zi (B,); gains (B,rows,2) = [μ, r]
AFCParams = namedtuple("AFCParams", "adapt kalman inject xo xv fo fv s_hat")
AFCState = namedtuple("AFCState", "w dh P zh zi")
#: adaptive-repetitive stage (:func:`arc_step`)
ARCParams = namedtuple("ARCParams", "u1 k adapt period mq mH c_lo c_hi role A1 B1 C1 fo A2 B2 C2 q H c "
                                    "Ao Bo Co Do mu_scale")
ARCState = namedtuple("ARCState", "x1 x2 x3 xo rg th L t")
#: repetitive PTC (:func:`rptc_reference`): on, fb (learn in place), Q order m, B⁻¹, A (2,2), Q taps,
#: T_y; state: PSG table P and its learning copy Pn (B,S), x_d (B,2), learning flag (B,);
#: gains (B,n) the learning gain per PES sample
RPTCParams = namedtuple("RPTCParams", "on fb m Binv A q Ty")
RPTCState = namedtuple("RPTCState", "P Pn xd dirty")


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
    if kal == KALMAN_NONE:
        return z, z
    p = P[s]
    if p < 0.0:  # first visit since the reset: no measurement yet
        P[s] = -p
        return z, (dh[s] if kal == KALMAN_INJECTED else z)
    g = p / (p + r)
    dh[s] += g * (z - dh[s])
    P[s] = p - g * p
    return z, (dh[s] if kal == KALMAN_INJECTED else z)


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
def arc_step(e, gain, p, x1, x2, x3, xo, rg, th, Ls, work, tmp, t):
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
    and θ adapted by LMS (eq. 9) or inverse QR-RLS. The schedulable ``gain`` (``p.role``)
    scales u1 or u_Ko, or is the LMS step (times the design's normalization ``p.mu_scale``) or
    the RLS 1 - λ. ``p``: :class:`ARCParams`."""
    A1, B1, C1, fo = p.A1, p.B1, p.C1, p.fo
    A2, B2, C2 = p.A2, p.B2, p.C2
    qt, ht, ct = p.q, p.H, p.c
    Ao, Bo, Co = p.Ao, p.Bo, p.Co
    Lb = rg.shape[1]
    pos = t % Lb
    u = 0.0
    if p.u1:
        w1 = e - _ss_out(C1, x1)
        rg[RW1, pos] = w1
        u1 = ring_dot(fo, rg[RW1], pos)
        if p.role == ARC_ROLE_U1:
            u1 *= gain
        _ss_advance(A1, B1, x1, u1, tmp)
        u += u1
    if p.k:
        N, mq, mH, clo, chi = p.period, p.mq, p.mH, p.c_lo, p.c_hi
        w2 = e - _ss_out(C2, x2)
        rg[RW2, pos] = w2
        dw = w2
        for j in range(-mq, mq + 1):
            dw -= qt[j + mq] * _lagged(rg[RW2], pos, N + j)
        rg[RDW, pos] = dw
        rho = w2
        dl = dw
        for j in range(-mH, mH + 1):
            h = ht[j + mH]
            rho += h * _lagged(rg[RRHO], pos, N + j)
            dl += h * _lagged(rg[RDEL], pos, N + j)
        rg[RRHO, pos] = rho
        rg[RDEL, pos] = dl
        kap = 0.0
        for j in range(clo, chi + 1):
            kap += ct[j - clo] * _lagged(rg[RRHO], pos, N - j)
        uko = _ss_out(Co, xo) + p.Do * kap
        _ss_advance(Ao, Bo, xo, kap, tmp)
        if p.role == ARC_ROLE_KO:
            uko *= gain
        rg[RPHI, pos] = _ss_out(C2, x3)
        _ss_advance(A2, B2, x3, dw, tmp)
        u2 = -(uko + ring_dot(th, rg[RDW], pos))
        mode = p.adapt
        if mode == ARC_LMS:
            lms_update(th, rg[RPHI], pos, gain * p.mu_scale, dl)
        elif mode == ARC_RLS:
            inverse_qr_rls_update(th, Ls, rg[RPHI], pos, 1.0 - gain, dl, work)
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
    values), and y_0 = c x_d[k] returned; x_d advances. ``rp``: :class:`RPTCParams`."""
    m = rp.m
    Binv, A, q, Ty = rp.Binv, rp.A, rp.q, rp.Ty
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


@njit(cache=True)
def _linear_step(lp, g, x, y, tmp):
    """The linear add-on for the PES ``y``: Σ_i g_i (C_i x + D_i y), then x ← A x + B y."""
    u = 0.0
    for i in range(lp.C.shape[0]):
        o = lp.D[i] * y
        for j in range(x.shape[0]):
            o += lp.C[i, j] * x[j]
        u += g[i] * o
    _ss_advance(lp.A, lp.B, x, y, tmp)
    return u


#: members per tile of the batch-innermost loop: a tile's states and coefficients stay in the
#: first cache levels (thum2009: 12 plant states × 64 members × 8 B = 6 kB a state vector) and its
#: loops over members run on contiguous lanes (4 doubles a vector with AVX2, 8 with AVX-512)
TILE = 64
#: the batch size from which :class:`~hdd_rro_env.simulation.simulate.ServoLoop` takes :func:`run_tiled`.
#: In calls of 20 samples (an env step's) the tiled loop is faster from 12 members (two runs on the
#: 2-core machine: thum2009 with the group filter 0.96–0.97× member by member's speed at 8 members,
#: 1.08–1.09× at 12, 1.22–1.23× at 16, 1.76–1.78× at 32; the dual-stage loop 1.50× at 8, 1.72× at
#: 12, 3.2–3.4× at 16). Each loop compiles on an empty cache (the tiled one in ~44 s, the
#: member-by-member one in ~30 s), and a process pays for every loop it calls: from 12, the
#: quick bench's batches (12 and 36 episodes), a 16-env training run and the field bench all take
#: the tiled loop only, and a single env or a few envs the member-by-member one only.
TILED_FROM = 12
#: samples per chunk of a tile's inputs and records (8 doubles: one cache line of a member's row)
_CHUNK = 8

# no fast-math at all: with FMA contraction the vectorized lanes and the scalar code rounded
# differently (measured: 4e-13 nm apart within 30 samples); IEEE arithmetic makes every member the
# same sequence of operations whatever the batch size, its lane in a tile or the vector width, and
# keeps NaN/inf semantics for the instability check
_FASTMATH = False


@njit(cache=True)
def _same_layout(plant, a, b):
    """Whether members ``a`` and ``b`` step their plants with the same loops: the same form (2×2
    blocks or rows), row spans, block groups and command-filter spans."""
    if plant.blk[a] != plant.blk[b] or plant.cu_span[a, 0] != plant.cu_span[b, 0] or \
            plant.cu_span[a, 1] != plant.cu_span[b, 1]:
        return False
    if plant.blk[a]:
        for i in range(plant.grp.shape[1]):
            if plant.grp[a, i] != plant.grp[b, i]:
                return False
    else:
        for i in range(plant.Af_lo.shape[1]):
            if plant.Af_lo[a, i] != plant.Af_lo[b, i] or plant.Af_hi[a, i] != plant.Af_hi[b, i]:
                return False
    for i in range(plant.Ah_lo.shape[1]):
        if plant.Ah_lo[a, i] != plant.Ah_lo[b, i] or plant.Ah_hi[a, i] != plant.Ah_hi[b, i]:
            return False
    return True


@njit(cache=True)
def _tiles(plant, active, width):
    """The active members grouped by plant layout (:func:`_same_layout`), in batch order within a
    group, each group cut into the fewest tiles of at most ``width`` members, of sizes that differ
    by at most one (65 members: 32 and 33, not 64 and a lone one): (members, tile starts)."""
    B = active.shape[0]
    group = np.full(B, -1, dtype=np.int64)
    first = np.empty(B, dtype=np.int64)
    n_groups = 0
    for b in range(B):
        if not active[b]:
            continue
        for g in range(n_groups):
            if _same_layout(plant, first[g], b):
                group[b] = g
                break
        if group[b] < 0:
            first[n_groups] = b
            group[b] = n_groups
            n_groups += 1
    members = np.empty(B, dtype=np.int64)
    starts = np.empty(B + 1, dtype=np.int64)
    n = 0
    n_tiles = 0
    for g in range(n_groups):
        size = 0
        for b in range(B):
            if group[b] == g:
                members[n + size] = b
                size += 1
        k = (size + width - 1) // width  # tiles of the group
        for t in range(k):
            starts[n_tiles] = n + t * size // k
            n_tiles += 1
        n += size
    starts[n_tiles] = n
    return members[:n], starts[:n_tiles + 1]


@njit(cache=True)
def run_loop(n_steps, hold, limit, plant, loop, inputs, out, group_filter, linear, afc, arc, rptc):
    """Advance every active batch member ``n_steps`` PES samples, one member after another
    (:func:`_run_members`; :func:`run_tiled` gives the same numbers batch-innermost).

    ``plant`` :class:`Plant`, ``loop`` :class:`LoopState` (carried, updated in place),
    ``inputs`` :class:`Inputs`, ``out`` :class:`Records` (filled; the caller may pass np.empty).
    The compensator slots are :class:`Stage` bundles (params, state, gains): ``group_filter``,
    ``linear``, ``afc`` and ``arc`` gains are rows, each held for ``hold`` samples (B,
    ceil(n_steps/hold), ·); ``rptc`` gains are per sample (B, n_steps).
    A member whose |z| exceeds ``limit`` or turns non-finite stops (``loop.active`` = False) and
    records the sample in ``out.fail_step``; its outputs from then on are zero.
    """
    NR = plant.N * plant.R
    for b in range(loop.active.shape[0]):
        if not loop.active[b]:
            _zero_from(0, b, NR, out)
    _run_members(np.flatnonzero(loop.active), n_steps, hold, limit, plant, loop, inputs, out, group_filter, linear,
                 afc, arc, rptc)


@njit(cache=True)
def run_tiled(width, n_steps, hold, limit, plant_t, loop_t, inputs_t, out_t, group_filter_t, linear_t, afc_t, arc_t,
              rptc_t):
    """:func:`run_loop` batch-innermost: the active members grouped by plant layout, each group in
    tiles of at most ``width`` members (:data:`TILE`) whose states and coefficients are held
    member-last, so each step of the loop runs over a tile's members in contiguous vectors
    (:func:`_run_tile`), a tile of one member too: linking the member-by-member loop in for
    narrow tiles cost ~10 s more compilation (54 against 44 s on an empty cache), and
    :func:`_tiles` balances the tiles so that only a layout group of fewer than four members
    makes one narrower than a vector (a 1–3-member tile runs 1.3–2.6× slower than member by
    member). The same numbers as :func:`run_loop` bit for bit, whatever the width. The bundles come as plain
    tuples (:func:`run_block`) and are named here, not in a compiled wrapper, which would
    re-optimize all the code it links in (the member-by-member loop's wrapper,
    :func:`_run_loop_tuples`: ~5 s more on an empty cache)."""
    plant, loop, inputs, out = Plant(*plant_t), LoopState(*loop_t), Inputs(*inputs_t), Records(*out_t)
    group_filter = _stage(GroupFilterParams, GroupFilterState, group_filter_t)
    linear, afc = _stage(LinearParams, LinearState, linear_t), _stage(AFCParams, AFCState, afc_t)
    arc, rptc = _stage(ARCParams, ARCState, arc_t), _stage(RPTCParams, RPTCState, rptc_t)
    NR = plant.N * plant.R
    for b in range(loop.active.shape[0]):
        if not loop.active[b]:
            _zero_from(0, b, NR, out)
    members, starts = _tiles(plant, loop.active, width)
    for t in range(starts.shape[0] - 1):
        _run_tile(members[starts[t]:starts[t + 1]], n_steps, hold, limit, plant, loop, inputs, out, group_filter,
                  linear, afc, arc, rptc)


def run_block(n_steps: int, hold: int, limit: float, plant: Plant, loop: LoopState, inputs: Inputs, out: Records,
              stages, tiled: bool) -> None:
    """Advance the batch ``n_steps`` samples, batch-innermost (:func:`run_tiled`, tiles of
    :data:`TILE`) or one member after another (:func:`run_loop`). ``stages``: the five
    :class:`Stage` bundles in :data:`SLOTS`' order. The bundles reach the compiled loop as plain
    tuples and are named again there: numba's dispatcher types a named tuple of arrays much more
    slowly than a plain one (these bundles: ~22 against ~9 µs a call, about a tenth of a
    20-sample call of the tiled loop on 128 members)."""
    flat = (tuple(plant), tuple(loop), tuple(inputs), tuple(out)) + \
        tuple((tuple(st.params), tuple(st.state), st.gains) for st in stages)
    if tiled:
        run_tiled(TILE, n_steps, hold, limit, *flat)
    else:
        _run_loop_tuples(n_steps, hold, limit, *flat)


@njit(cache=True, inline="always")
def _stage(params, state, st):
    """A slot's :class:`Stage` from its plain tuple (params, state, gains), named by its bundle
    classes ``params`` and ``state``."""
    return Stage(params(*st[0]), state(*st[1]), st[2])


@njit(cache=True)
def _run_loop_tuples(n_steps, hold, limit, plant, loop, inputs, out, group_filter, linear, afc, arc, rptc):
    """:func:`run_loop` on the bundles as plain tuples (:func:`run_block`)."""
    run_loop(n_steps, hold, limit, Plant(*plant), LoopState(*loop), Inputs(*inputs), Records(*out),
             _stage(GroupFilterParams, GroupFilterState, group_filter), _stage(LinearParams, LinearState, linear),
             _stage(AFCParams, AFCState, afc), _stage(ARCParams, ARCState, arc), _stage(RPTCParams, RPTCState, rptc))


# ---- one tile: every per-member array member-last ([..., lane]) -------------------------------
@njit(cache=True, inline="always")
def _runout(lanes, table, sec, sk, rk, mse, em, ek, xm, mPhi, mG, mC, mk):
    """The RRO of each lane's sector (sectors advance) and the NRRO modes in innovations form:
    m = Σ C_m·x_m + σ_e·e[k];  x_m ← Φ_m x_m + G_m σ_e e[k] (``em``: each lane's e[k])."""
    S = table.shape[1]
    for ln in range(lanes.shape[0]):
        b = lanes[ln]
        s = sec[ln]
        sk[ln] = s
        rk[ln] = table[b, s]
        sec[ln] = s + 1 if s + 1 < S else 0
        ek[ln] = mse[ln] * em[ln]
        mk[ln] = ek[ln]
    for m in range(xm.shape[0]):
        for ln in range(lanes.shape[0]):
            x0 = xm[m, 0, ln]
            x1 = xm[m, 1, ln]
            mk[ln] += mC[m, 0, ln] * x0 + mC[m, 1, ln] * x1
            xm[m, 0, ln] = mPhi[m, 0, 0, ln] * x0 + mPhi[m, 0, 1, ln] * x1 + mG[m, 0, ln] * ek[ln]
            xm[m, 1, ln] = mPhi[m, 1, 0, ln] * x0 + mPhi[m, 1, 1, ln] * x1 + mG[m, 1, ln] * ek[ln]


@njit(cache=True, inline="always")
def _load_chunk(lanes, k0, m, NR, inputs, has_dfine, ibuf, wbuf):
    """Samples k0 … k0+m-1 of each lane's random and extra inputs into the chunk buffers."""
    for ln in range(lanes.shape[0]):
        b = lanes[ln]
        for kk in range(m):
            ibuf[0, kk, ln] = inputs.em[b, k0 + kk]
            ibuf[1, kk, ln] = inputs.d[b, k0 + kk]
            ibuf[2, kk, ln] = inputs.n[b, k0 + kk]
            if has_dfine:
                ibuf[3, kk, ln] = inputs.dfine[b, (k0 + kk) * NR]
        for i in range(m * NR):
            wbuf[i, ln] = inputs.w[b, k0 * NR + i]


@njit(cache=True, inline="always")
def _store_chunk(lanes, k0, m, NR, out, rbuf, ubuf, fbuf, has_lin):
    """Samples k0 … k0+m-1 of each lane's records from the chunk buffers into its rows (the
    records asked for: a record of width 0 is not written)."""
    rec_fine = fbuf.shape[0] > 0
    rec_u = out.u.shape[1] > 0
    rec = _recorded(out)
    rec[3] = rec[3] and has_lin
    for i in range(8):
        if not rec[i]:
            continue
        r = _record(out, i)
        for ln in range(lanes.shape[0]):
            b = lanes[ln]
            for kk in range(m):
                r[b, k0 + kk] = rbuf[i, kk, ln]
    if not (rec_u or rec_fine):
        return
    for ln in range(lanes.shape[0]):
        b = lanes[ln]
        for i in range(m * NR):
            if rec_u:
                out.u[b, k0 * NR + i] = ubuf[i, ln]
            if rec_fine:
                for iq in range(fbuf.shape[1]):
                    out.fine[b, k0 * NR + i, iq] = fbuf[i, iq, ln]


@njit(cache=True, inline="always")
def _record(out, i):
    """Per-sample record number ``i`` of z, y, uf, ul, rro, nrro, a, ar (the order of the tiled
    loop's record buffer)."""
    if i == 0:
        return out.z
    if i == 1:
        return out.y
    if i == 2:
        return out.uf
    if i == 3:
        return out.ul
    if i == 4:
        return out.rro
    if i == 5:
        return out.nrro
    if i == 6:
        return out.a
    return out.ar


@njit(cache=True, inline="always")
def _recorded(out):
    """Which per-sample records (:func:`_record`'s order) were asked for: those of nonzero width."""
    rec = np.empty(8, dtype=np.bool_)
    for i in range(8):
        rec[i] = _record(out, i).shape[1] > 0
    return rec


@njit(cache=True, inline="always")
def _add_dot(acc, C, X):
    """acc[ln] += Σ_i C[i, ln]·X[i, ln]."""
    for i in range(C.shape[0]):
        for ln in range(acc.shape[0]):
            acc[ln] += C[i, ln] * X[i, ln]


@njit(cache=True, inline="always")
def _group_filter_coefficients(co, lanes, gi, K, Z, gfp):
    """The trapezoidal update's coefficients of each sub-filter for the gain row ``gi`` (they
    depend on the gains only: refreshed when a row starts)."""
    for i in range(gfp.w.shape[0]):
        wi, ci, si, cs = gfp.w[i], gfp.c[i], gfp.sin[i], gfp.cos[i]
        for ln in range(lanes.shape[0]):
            zeta = Z[lanes[ln], gi, i]
            Kk = K[lanes[ln], gi, i]
            m11 = 1.0 + 2.0 * ci * wi * zeta
            inv = 1.0 / (m11 + ci * ci * wi * wi)
            co[i, 0, ln] = m11 * inv                    # x0 = co0·p0 + co1·p1
            co[i, 1, ln] = ci * inv
            co[i, 2, ln] = -ci * wi * wi * inv          # x1 = co2·p0 + co3·p1
            co[i, 3, ln] = inv
            co[i, 4, ln] = Kk * wi * wi * si            # uF_i = co4·x0 + co5·x1 - co6·y
            co[i, 5, ln] = Kk * (wi * cs + 2.0 * wi * zeta * si)
            co[i, 6, ln] = Kk * si
            co[i, 7, ln] = -ci * wi * wi                # p1' = co7·x0 + co8·x1 + c·y
            co[i, 8, ln] = 1.0 - 2.0 * ci * wi * zeta


@njit(cache=True, inline="always")
def _group_filter_output(uf, gp, co, c, y):
    """uF = Σ_i F_i(y) (Thum et al. eq. 28, trapezoidal with the state kept across gain changes):
    x = M⁻¹ (p + c·[0, y]) with M = I - c·A, then the carried term p = (I + cA) x + c·[0, y]."""
    for ln in range(uf.shape[0]):
        uf[ln] = 0.0
    for i in range(c.shape[0]):
        ci = c[i]
        for ln in range(uf.shape[0]):
            p0 = gp[i, 0, ln]
            p1 = gp[i, 1, ln] + ci * y[ln]
            x0 = co[i, 0, ln] * p0 + co[i, 1, ln] * p1
            x1 = co[i, 2, ln] * p0 + co[i, 3, ln] * p1
            uf[ln] += co[i, 4, ln] * x0 + co[i, 5, ln] * x1 - co[i, 6, ln] * y[ln]
            gp[i, 0, ln] = x0 + ci * x1
            gp[i, 1, ln] = co[i, 7, ln] * x0 + co[i, 8, ln] * x1 + ci * y[ln]


@njit(cache=True, inline="always")
def _controller(v, xc, tmp, acc, Ac, Bc, Cc, Dc, e):
    """One command per actuator path, v_p = -(Cc_p·xc + Dc_p·e); then xc ← Ac·xc + Bc·e."""
    nc = xc.shape[0]
    for p in range(v.shape[0]):
        for ln in range(e.shape[0]):
            acc[ln] = 0.0
        for i in range(nc):
            for ln in range(e.shape[0]):
                acc[ln] += Cc[p, i, ln] * xc[i, ln]
        for ln in range(e.shape[0]):
            v[p, ln] = -Dc[p, ln] * e[ln] - acc[ln]
    for i in range(nc):
        for ln in range(e.shape[0]):
            tmp[i, ln] = Bc[i, ln] * e[ln]
        for j in range(nc):
            for ln in range(e.shape[0]):
                tmp[i, ln] += Ac[i, j, ln] * xc[j, ln]
    for i in range(nc):
        for ln in range(e.shape[0]):
            xc[i, ln] = tmp[i, ln]


@njit(cache=True, inline="always")
def _command_filters(cmd, xh, tmp, Ah, Bh, Ch, Dh, h_lo, h_hi, v):
    """The command filters at Tu: c = Ch·xh + Dh·v, xh ← Ah·xh + Bh·v (rows over their nonzero
    spans); without filters c = v."""
    P, nh, T = v.shape[0], xh.shape[0], v.shape[1]
    if nh == 0:
        for p in range(P):
            for ln in range(T):
                cmd[p, ln] = v[p, ln]
        return
    for p in range(P):
        for ln in range(T):
            cmd[p, ln] = 0.0
        for i in range(P):
            for ln in range(T):
                cmd[p, ln] += Dh[p, i, ln] * v[i, ln]
        for i in range(nh):
            for ln in range(T):
                cmd[p, ln] += Ch[p, i, ln] * xh[i, ln]
    for i in range(nh):
        for ln in range(T):
            tmp[i, ln] = 0.0
        for p in range(P):
            for ln in range(T):
                tmp[i, ln] += Bh[i, p, ln] * v[p, ln]
        for m in range(h_lo[i], h_hi[i]):
            for ln in range(T):
                tmp[i, ln] += Ah[i, m, ln] * xh[m, ln]
    for i in range(nh):
        for ln in range(T):
            xh[i, ln] = tmp[i, ln]


@njit(cache=True, inline="always")
def _saturate(cmd, umax):
    """Each command clipped to ±umax (an actuator's stroke; inf: none)."""
    for p in range(cmd.shape[0]):
        for ln in range(cmd.shape[1]):
            if cmd[p, ln] > umax[p, ln]:
                cmd[p, ln] = umax[p, ln]
            elif cmd[p, ln] < -umax[p, ln]:
                cmd[p, ln] = -umax[p, ln]


@njit(cache=True, inline="always")
def _block_command_inputs(gin0, gin1, Bv, cmd):
    """The commands' part of every 2×2 block's update, held over the R substeps."""
    for jb in range(gin0.shape[0]):
        for ln in range(cmd.shape[1]):
            gin0[jb, ln] = Bv[2 * jb, 0, ln] * cmd[0, ln]
            gin1[jb, ln] = Bv[2 * jb + 1, 0, ln] * cmd[0, ln]
        for p in range(1, cmd.shape[0]):
            for ln in range(cmd.shape[1]):
                gin0[jb, ln] += Bv[2 * jb, p, ln] * cmd[p, ln]
                gin1[jb, ln] += Bv[2 * jb + 1, p, ln] * cmd[p, ln]


@njit(cache=True, inline="always")
def _plant_input(u, cmd, Du0, Du1, wj):
    """The primary plant's input before its states' share: Du0·c_0 + Du1·w."""
    for ln in range(u.shape[0]):
        u[ln] = Du0[0, ln] * cmd[0, ln] + Du1[ln] * wj[ln]


@njit(cache=True, inline="always")
def _block_substeps(i0, R, s0, s1, gin0, gin1, a2, Bw0, Bw1, Cq0, Cq1, Cu, Du0, Du1, cmd, wbuf, u0j, has_rptc, wR,
                    ubuf, fbuf, rec_u, rec_fine, cu_lo, cu_hi, grp):
    """The R substeps i0 … i0+R-1 of a plant in 2×2 blocks, the commands held: each block
    [s0, s1] ← a2·[s0, s1] + gin + Bw·w_r, one block through all R substeps before the next (the
    blocks are uncoupled), two substeps a pass where nothing of the block is recorded between
    them. The plant input u_r = Du0·c_0 + Du1·w_r + Σ Cu·x_r and each fine output f_r = Σ Cq·x_r
    (taken before the substep) are accumulated block after block in the order of
    :func:`_run_members`, so the same numbers bit for bit; neither is computed when not recorded."""
    T = s0.shape[1]
    for r in range(R):
        for ln in range(T):
            wR[r, ln] = wbuf[i0 + r, ln]
            if has_rptc:
                wR[r, ln] += u0j[ln]
        if rec_u:
            _plant_input(ubuf[i0 + r], cmd, Du0, Du1, wR[r])
    jb_u0, jb_u1 = (cu_lo // 2, (cu_hi + 1) // 2) if rec_u else (0, 0)
    for iq in range(grp.shape[0] - 1):
        if rec_fine:
            for r in range(R):
                for ln in range(T):
                    fbuf[i0 + r, iq, ln] = 0.0
        for jb in range(grp[iq], grp[iq + 1]):
            in_u = jb_u0 <= jb < jb_u1
            r0 = 0
            # two substeps a pass while no output of the block is recorded between them: its
            # coefficients and state are read once for both
            while r0 + 1 < R and not (in_u or rec_fine):
                for ln in range(T):
                    g0, g1, b0, b1 = gin0[jb, ln], gin1[jb, ln], Bw0[jb, ln], Bw1[jb, ln]
                    c0, c1, c2, c3 = a2[0, jb, ln], a2[1, jb, ln], a2[2, jb, ln], a2[3, jb, ln]
                    x0 = s0[jb, ln]
                    x1 = s1[jb, ln]
                    acc0 = g0 + b0 * wR[r0, ln]
                    acc1 = g1 + b1 * wR[r0, ln]
                    acc0 += c0 * x0
                    acc0 += c1 * x1
                    acc1 += c2 * x0
                    acc1 += c3 * x1
                    x0 = g0 + b0 * wR[r0 + 1, ln]
                    x1 = g1 + b1 * wR[r0 + 1, ln]
                    x0 += c0 * acc0
                    x0 += c1 * acc1
                    x1 += c2 * acc0
                    x1 += c3 * acc1
                    s0[jb, ln] = x0
                    s1[jb, ln] = x1
                r0 += 2
            for r in range(r0, R):
                for ln in range(T):
                    x0 = s0[jb, ln]
                    x1 = s1[jb, ln]
                    if in_u:
                        ubuf[i0 + r, ln] += Cu[2 * jb, ln] * x0 + Cu[2 * jb + 1, ln] * x1
                    if rec_fine:
                        fbuf[i0 + r, iq, ln] += Cq0[iq, jb, ln] * x0 + Cq1[iq, jb, ln] * x1
                    acc0 = gin0[jb, ln] + Bw0[jb, ln] * wR[r, ln]
                    acc1 = gin1[jb, ln] + Bw1[jb, ln] * wR[r, ln]
                    acc0 += a2[0, jb, ln] * x0
                    acc0 += a2[1, jb, ln] * x1
                    acc1 += a2[2, jb, ln] * x0
                    acc1 += a2[3, jb, ln] * x1
                    s0[jb, ln] = acc0
                    s1[jb, ln] = acc1


@njit(cache=True, inline="always")
def _step_rows(x, tmp, A, lo, hi, Bv, Bw, cmd, wj):
    """One substep of a plant in rows (Schur or sparse): x ← A·x + Bv·c + Bw·w, each row over its
    nonzero span."""
    for i in range(x.shape[0]):
        for ln in range(x.shape[1]):
            tmp[i, ln] = Bv[i, 0, ln] * cmd[0, ln] + Bw[i, ln] * wj[ln]
        for p in range(1, cmd.shape[0]):
            for ln in range(x.shape[1]):
                tmp[i, ln] += Bv[i, p, ln] * cmd[p, ln]
        for m in range(lo[i], hi[i]):
            for ln in range(x.shape[1]):
                tmp[i, ln] += A[i, m, ln] * x[m, ln]
    for i in range(x.shape[0]):
        for ln in range(x.shape[1]):
            x[i, ln] = tmp[i, ln]


@njit(cache=True, inline="always")
def _failed(zk, uf, ak, ar, ul, limit):
    """|z| beyond the limit or a non-finite output (x - x is NaN exactly when x is not finite;
    ul is 0 without a linear add-on)."""
    return not (abs(zk) <= limit and (zk - zk) + (uf - uf) + (ak - ak) + (ar - ar) + (ul - ul) == 0.0)


@njit(cache=True, fastmath=_FASTMATH)
def _run_tile(lanes, n_steps, hold, limit, plant, loop, inputs, out, group_filter, linear, afc, arc, rptc):
    """``n_steps`` samples of one tile of members with the same plant layout. The loop's and
    the plant's arrays are gathered member-last ([..., lane]) so every loop over the tile's members
    is contiguous; the compensator slots with per-member tables (linear, AFC, adaptive-repetitive,
    RPTC) run member by member on their own arrays. A member that fails writes its state back and
    leaves the tile's mask; its lanes keep computing on zeros."""
    T = lanes.shape[0]
    N, R = plant.N, plant.R
    NR = N * R
    P = plant.Dc.shape[1]
    nh = plant.Ah.shape[1]
    nq = plant.Cq.shape[1]
    nf = loop.xf.shape[1]
    nc = loop.xc.shape[1]
    M = loop.xm.shape[1]
    gfp = group_filter.params
    ng = gfp.w.shape[0]
    b0 = lanes[0]
    blk = plant.blk[b0]
    nb2 = plant.a2.shape[2] if blk else 0
    nr = 0 if blk else nf
    cu_lo, cu_hi = plant.cu_span[b0, 0], plant.cu_span[b0, 1]
    lo, hi = plant.Af_lo[b0], plant.Af_hi[b0]
    h_lo, h_hi = plant.Ah_lo[b0], plant.Ah_hi[b0]
    grp = plant.grp[b0]
    rec_fine = out.fine.shape[1] > 0
    rec_u = out.u.shape[1] > 0
    has_dfine = inputs.dfine.shape[1] > 0
    # gathered, member-last
    s0, s1 = np.empty((nb2, T)), np.empty((nb2, T))
    a2 = np.empty((4, nb2, T))
    Bw0, Bw1, Cy0, Cy1 = np.empty((nb2, T)), np.empty((nb2, T)), np.empty((nb2, T)), np.empty((nb2, T))
    Cq0, Cq1 = np.empty((nq, nb2, T)), np.empty((nq, nb2, T))
    x, A = np.empty((nr, T)), np.zeros((nr, nr, T))
    Bw, Cy, Cq = np.empty((nr, T)), np.empty((nr, T)), np.empty((nq, nr, T))
    Bv, Cu = np.empty((nf, P, T)), np.empty((nf, T))
    Du0, Du1, umax = np.empty((P, T)), np.empty(T), np.empty((P, T))
    xc, Ac, Bc = np.empty((nc, T)), np.empty((nc, nc, T)), np.empty((nc, T))
    Cc, Dc = np.empty((P, nc, T)), np.empty((P, T))
    xh, Ah, Bh = np.empty((nh, T)), np.zeros((nh, nh, T)), np.empty((nh, P, T))
    Ch, Dh = np.empty((P, nh, T)), np.empty((P, P, T))
    xm, mPhi = np.empty((M, 2, T)), np.empty((M, 2, 2, T))
    mG, mC, mse = np.empty((M, 2, T)), np.empty((M, 2, T)), np.empty(T)
    gp = np.empty((ng, 2, T))
    sec = np.empty(T, dtype=np.int64)
    azi = np.empty(T, dtype=np.int64)
    tb = np.empty(T, dtype=np.int64)
    dirty = np.empty(T, dtype=np.int64)
    alive = np.ones(T, dtype=np.bool_)
    bad = np.zeros(T, dtype=np.int64)
    # each bundle is handed to a helper once per tile, not once per member: numba counts a
    # reference to every array of a bundle each time one is passed (an atomic add and subtract
    # per array), which per member cost more than the members' samples of a decision interval
    if blk:
        _gather_blocks(lanes, plant, loop, s0, s1, a2, Bw0, Bw1, Cy0, Cy1, Cq0, Cq1)
    else:
        _gather_rows(lanes, plant, loop, x, A, Bw, Cy, Cq)
    _gather_drive(lanes, plant, Bv, Cu, Du0, Du1, umax, Ac, Bc, Cc, Dc, Ah, Bh, Ch, Dh)
    _gather_states(lanes, loop, inputs, group_filter, afc, arc, rptc, xc, xh, xm, mPhi, mG, mC, mse, gp, sec, azi,
                   tb, dirty)
    # per-sample work arrays
    sk = np.empty(T, dtype=np.int64)
    rk, mk, ek, zk, yk, uf, e = np.empty(T), np.empty(T), np.empty(T), np.empty(T), np.empty(T), np.empty(T), \
        np.empty(T)
    ul, ak, ar, wj, u, f, acc = np.zeros(T), np.zeros(T), np.zeros(T), np.empty(T), np.empty(T), np.empty(T), \
        np.empty(T)
    co = np.empty((ng, 9, T))
    # inputs read and records written _CHUNK samples at a time: each member's rows (B, n) are read
    # and written a cache line at a time instead of one value per sample
    ibuf = np.zeros((4, _CHUNK, T))  # e (mode innovations), d, n, the substep disturbance at the sample
    wbuf = np.empty((_CHUNK * NR, T))
    rbuf = np.empty((8, _CHUNK, T))  # z, y, uF, uL, RRO, NRRO, a, ar
    ubuf = np.empty((_CHUNK * NR, T))
    fbuf = np.empty((_CHUNK * NR if rec_fine else 0, nq, T))
    v, cmd = np.empty((P, T)), np.empty((P, T))
    gin0, gin1 = np.empty((nb2, T)), np.empty((nb2, T))
    wR = np.empty((R if blk else 0, T))
    tmpf, tmpc, tmph = np.empty((nr, T)), np.empty((nc, T)), np.empty((nh, T))
    u0 = np.zeros((T, max(N, 2)))
    lp = linear.params
    has_lin = lp.C.shape[0] > 0
    lin_at_input = lp.inject == INJECT_INPUT
    tmpl = np.empty(max(lp.A.shape[0], 1))
    ap = afc.params
    has_afc = ap.xo.shape[0] > 0
    afc_at_input = ap.inject == INJECT_INPUT
    rp = arc.params
    has_arc = rp.u1 != 0 or rp.k != 0
    ars = arc.state
    ar_work = np.empty(2 * ars.th.shape[1])
    ar_tmp = np.empty(max(ars.x1.shape[1], ars.x2.shape[1], ars.xo.shape[1], 1))
    tp = rptc.params
    has_rptc = tp.on != 0
    afs, rps = afc.state, rptc.state
    K, Z = group_filter.gains[0], group_filter.gains[1]
    at_reference = has_lin or has_rptc or has_afc
    at_input = has_lin or has_afc or has_arc or has_rptc
    n_alive = T
    gi = 0
    cnt = 0
    for k in range(n_steps):
        # plant output at the sample instant
        kk = k % _CHUNK
        if kk == 0:
            _load_chunk(lanes, k, min(_CHUNK, n_steps - k), NR, inputs, has_dfine, ibuf, wbuf)
        _runout(lanes, inputs.table, sec, sk, rk, mse, ibuf[0, kk], ek, xm, mPhi, mG, mC, mk)
        for ln in range(T):
            zk[ln] = rk[ln] + mk[ln] + ibuf[1, kk, ln]
            if has_dfine:
                zk[ln] += ibuf[3, kk, ln]
        if blk:
            for jb in range(nb2):
                for ln in range(T):
                    zk[ln] += Cy0[jb, ln] * s0[jb, ln] + Cy1[jb, ln] * s1[jb, ln]
        else:
            _add_dot(zk, Cy, x)
        for ln in range(T):
            yk[ln] = zk[ln] + ibuf[2, kk, ln]
        if cnt == 0:
            _group_filter_coefficients(co, lanes, gi, K, Z, gfp)
        _group_filter_output(uf, gp, co, gfp.c, yk)
        for ln in range(T):
            e[ln] = yk[ln] + uf[ln]
        # add-ons at the reference, member by member
        for ln in range(T if at_reference else 0):
            if not alive[ln]:
                continue
            b = lanes[ln]
            if has_lin:
                ul[ln] = _linear_step(lp, linear.gains[b, gi], linear.state.x[b], yk[ln], tmpl)
                if not lin_at_input:
                    e[ln] += ul[ln]
            if has_rptc:
                e[ln] -= rptc_reference(tp, rps.P[b], rps.xd[b], sk[ln], u0[ln])
            if has_afc:
                _, a_l = afc_output(sk[ln], ap.kalman, afc.gains[b, gi, 1], afs.w[b], ap.xo, ap.xv, afs.dh[b], afs.P[b])
                ak[ln] = a_l
                if not afc_at_input:
                    e[ln] -= ak[ln]
        _controller(v, xc, tmpc, acc, Ac, Bc, Cc, Dc, e)
        # add-ons at the plant input (path 0) and the adaptations, member by member
        for ln in range(T if at_input else 0):
            if not alive[ln]:
                continue
            b = lanes[ln]
            if has_lin and lin_at_input:
                v[0, ln] += ul[ln]
            if has_afc:
                if afc_at_input:
                    v[0, ln] += ak[ln]
                if ap.adapt != ADAPT_NONE:
                    azi[ln] = afc_update(sk[ln], ap.adapt, afc.gains[b, gi, 0], e[ln], ak[ln], afs.w[b], ap.fo, ap.fv,
                                        ap.s_hat, afs.zh[b], azi[ln])
            if has_arc:
                ar[ln] = arc_step(e[ln], arc.gains[b, gi], rp, ars.x1[b], ars.x2[b], ars.x3[b], ars.xo[b], ars.rg[b],
                                 ars.th[b], ars.L[b], ar_work, ar_tmp, tb[ln])
                tb[ln] += 1
                v[0, ln] += ar[ln]
            if has_rptc:
                dirty[ln] = rptc_learn(tp.fb != 0, rps.P[b], rps.Pn[b], sk[ln], rptc.gains[b, k], yk[ln], dirty[ln])
        # fast part: N command changes, R plant substeps each
        for j in range(N):
            _command_filters(cmd, xh, tmph, Ah, Bh, Ch, Dh, h_lo, h_hi, v)
            _saturate(cmd, umax)
            if blk:
                _block_command_inputs(gin0, gin1, Bv, cmd)
                _block_substeps((kk * N + j) * R, R, s0, s1, gin0, gin1, a2, Bw0, Bw1, Cq0, Cq1, Cu, Du0, Du1, cmd,
                                wbuf, u0[:, j], has_rptc, wR, ubuf, fbuf, rec_u, rec_fine, cu_lo, cu_hi, grp)
                continue
            for r in range(R):
                idx = (kk * N + j) * R + r  # the substep within the chunk
                for ln in range(T):
                    wj[ln] = wbuf[idx, ln]
                    if has_rptc:
                        wj[ln] += u0[ln, j]
                if rec_fine:
                    for iq in range(nq):
                        for ln in range(T):
                            f[ln] = 0.0
                        _add_dot(f, Cq[iq], x)
                        for ln in range(T):
                            fbuf[idx, iq, ln] = f[ln]
                _plant_input(u, cmd, Du0, Du1, wj)
                for i in range(cu_lo, cu_hi):
                    for ln in range(T):
                        u[ln] += Cu[i, ln] * x[i, ln]
                for ln in range(T):
                    ubuf[idx, ln] = u[ln]
                _step_rows(x, tmpf, A, lo, hi, Bv, Bw, cmd, wj)
        for ln in range(T):
            rbuf[0, kk, ln], rbuf[1, kk, ln], rbuf[2, kk, ln], rbuf[3, kk, ln] = zk[ln], yk[ln], uf[ln], ul[ln]
            rbuf[4, kk, ln], rbuf[5, kk, ln], rbuf[6, kk, ln], rbuf[7, kk, ln] = rk[ln], mk[ln], ak[ln], ar[ln]
        if kk == _CHUNK - 1 or k == n_steps - 1:
            _store_chunk(lanes, k - kk, kk + 1, NR, out, rbuf, ubuf, fbuf, has_lin)
        cnt += 1
        if cnt == hold:
            cnt = 0
            gi += 1
        n_bad = 0
        for ln in range(T):
            bad[ln] = _failed(zk[ln], uf[ln], ak[ln], ar[ln], ul[ln], limit)
            n_bad += bad[ln]
        if n_bad == 0:
            continue
        for ln in range(T):
            bad[ln] = 1 if alive[ln] and bad[ln] != 0 else 0  # the members failing now
            if bad[ln]:
                b = lanes[ln]
                alive[ln] = False
                n_alive -= 1
                loop.active[b] = False
                out.fail_step[b] = k
        _scatter_lanes(lanes, bad, blk, loop, group_filter, afc, arc, rptc, s0, s1, x, xc, xh, xm, gp, sec, azi, tb,
                       dirty)
        _rest_lanes(bad, s0, s1, x, xc, xh, xm, gp)
        if n_alive == 0:
            if kk != _CHUNK - 1 and k != n_steps - 1:
                _store_chunk(lanes, k - kk, kk + 1, NR, out, rbuf, ubuf, fbuf, has_lin)
            break
    _scatter_lanes(lanes, alive, blk, loop, group_filter, afc, arc, rptc, s0, s1, x, xc, xh, xm, gp, sec, azi, tb,
                   dirty)
    for ln in range(T):
        if not alive[ln]:  # its lane went on writing after the failure
            _zero_from(out.fail_step[lanes[ln]] + 1, lanes[ln], NR, out)


@njit(cache=True, inline="always")
def _gather_blocks(lanes, plant, loop, s0, s1, a2, Bw0, Bw1, Cy0, Cy1, Cq0, Cq1):
    """Each lane's member's plant in 2×2 blocks (state and coefficients) into its lane."""
    for ln in range(lanes.shape[0]):
        b = lanes[ln]
        for jb in range(s0.shape[0]):
            i0 = 2 * jb
            s0[jb, ln], s1[jb, ln] = loop.xf[b, i0], loop.xf[b, i0 + 1]
            for c in range(4):
                a2[c, jb, ln] = plant.a2[b, c, jb]
            Bw0[jb, ln], Bw1[jb, ln] = plant.Bw[b, i0], plant.Bw[b, i0 + 1]
            Cy0[jb, ln], Cy1[jb, ln] = plant.Cy[b, i0], plant.Cy[b, i0 + 1]
            for iq in range(Cq0.shape[0]):
                Cq0[iq, jb, ln], Cq1[iq, jb, ln] = plant.Cq[b, iq, i0], plant.Cq[b, iq, i0 + 1]


@njit(cache=True, inline="always")
def _gather_rows(lanes, plant, loop, x, A, Bw, Cy, Cq):
    """Each lane's member's plant in rows (state, each row's nonzero span of A) into its lane."""
    for ln in range(lanes.shape[0]):
        b = lanes[ln]
        for i in range(x.shape[0]):
            x[i, ln] = loop.xf[b, i]
            for m in range(plant.Af_lo[b, i], plant.Af_hi[b, i]):
                A[i, m, ln] = plant.Af[b, i, m]
            Bw[i, ln], Cy[i, ln] = plant.Bw[b, i], plant.Cy[b, i]
            for iq in range(Cq.shape[0]):
                Cq[iq, i, ln] = plant.Cq[b, iq, i]


@njit(cache=True, inline="always")
def _gather_drive(lanes, plant, Bv, Cu, Du0, Du1, umax, Ac, Bc, Cc, Dc, Ah, Bh, Ch, Dh):
    """Each lane's member's plant inputs and outputs, controller and command filters into its lane."""
    P = Dc.shape[0]
    for ln in range(lanes.shape[0]):
        b = lanes[ln]
        for i in range(Cu.shape[0]):
            Cu[i, ln] = plant.Cu[b, i]
            for p in range(P):
                Bv[i, p, ln] = plant.Bv[b, i, p]
        for p in range(P):
            Du0[p, ln], umax[p, ln], Dc[p, ln] = plant.Du0[b, p], plant.umax[b, p], plant.Dc[b, p]
            for i in range(Cc.shape[1]):
                Cc[p, i, ln] = plant.Cc[b, p, i]
            for i in range(Ch.shape[1]):
                Ch[p, i, ln] = plant.Ch[b, p, i]
            for i in range(P):
                Dh[p, i, ln] = plant.Dh[b, p, i]
        Du1[ln] = plant.Du1[b]
        for i in range(Bc.shape[0]):
            Bc[i, ln] = plant.Bc[b, i]
            for j in range(Bc.shape[0]):
                Ac[i, j, ln] = plant.Ac[b, i, j]
        for i in range(Bh.shape[0]):
            for m in range(plant.Ah_lo[b, i], plant.Ah_hi[b, i]):
                Ah[i, m, ln] = plant.Ah[b, i, m]
            for p in range(P):
                Bh[i, p, ln] = plant.Bh[b, i, p]


@njit(cache=True, inline="always")
def _gather_states(lanes, loop, inputs, group_filter, afc, arc, rptc, xc, xh, xm, mPhi, mG, mC, mse, gp, sec, azi,
                   tb, dirty):
    """Each lane's member's controller, filter and mode states, its NRRO modes, group-filter
    state and slot counters into its lane."""
    for ln in range(lanes.shape[0]):
        b = lanes[ln]
        for i in range(xc.shape[0]):
            xc[i, ln] = loop.xc[b, i]
        for i in range(xh.shape[0]):
            xh[i, ln] = loop.xh[b, i]
        for m in range(xm.shape[0]):
            for r in range(2):
                xm[m, r, ln] = loop.xm[b, m, r]
                mG[m, r, ln], mC[m, r, ln] = inputs.mG[b, m, r], inputs.mC[b, m, r]
                for c in range(2):
                    mPhi[m, r, c, ln] = inputs.mPhi[b, m, r, c]
        mse[ln] = inputs.mse[b]
        for i in range(gp.shape[0]):
            gp[i, 0, ln], gp[i, 1, ln] = group_filter.state.gp[b, i, 0], group_filter.state.gp[b, i, 1]
        sec[ln] = loop.sector[b]
        azi[ln] = afc.state.zi[b]
        tb[ln] = arc.state.t[b]
        dirty[ln] = rptc.state.dirty[b]


@njit(cache=True, inline="always")
def _scatter_lanes(lanes, which, blk, loop, group_filter, afc, arc, rptc, s0, s1, x, xc, xh, xm, gp, sec, azi, tb,
                   dirty):
    """The carried states of the lanes ``which`` marks back into their members'."""
    for ln in range(lanes.shape[0]):
        if not which[ln]:
            continue
        b = lanes[ln]
        if blk:
            for jb in range(s0.shape[0]):
                loop.xf[b, 2 * jb], loop.xf[b, 2 * jb + 1] = s0[jb, ln], s1[jb, ln]
        else:
            for i in range(x.shape[0]):
                loop.xf[b, i] = x[i, ln]
        for i in range(xc.shape[0]):
            loop.xc[b, i] = xc[i, ln]
        for i in range(xh.shape[0]):
            loop.xh[b, i] = xh[i, ln]
        for m in range(xm.shape[0]):
            loop.xm[b, m, 0], loop.xm[b, m, 1] = xm[m, 0, ln], xm[m, 1, ln]
        for i in range(gp.shape[0]):
            group_filter.state.gp[b, i, 0], group_filter.state.gp[b, i, 1] = gp[i, 0, ln], gp[i, 1, ln]
        loop.sector[b] = sec[ln]
        afc.state.zi[b] = azi[ln]
        arc.state.t[b] = tb[ln]
        rptc.state.dirty[b] = dirty[ln]


@njit(cache=True, inline="always")
def _rest_lanes(which, s0, s1, x, xc, xh, xm, gp):
    """Stopped members' lanes (``which``) at rest: they keep computing, on zeros, until the tile
    ends."""
    for ln in range(which.shape[0]):
        if not which[ln]:
            continue
        for a in (s0, s1, x, xc, xh):
            for i in range(a.shape[0]):
                a[i, ln] = 0.0
        for m in range(xm.shape[0]):
            xm[m, 0, ln], xm[m, 1, ln] = 0.0, 0.0
        for i in range(gp.shape[0]):
            gp[i, 0, ln], gp[i, 1, ln] = 0.0, 0.0


@njit(cache=True, fastmath=_FASTMATH)
def _run_members(members, n_steps, hold, limit, plant, loop, inputs, out, group_filter, linear, afc, arc, rptc):
    """``n_steps`` samples of each of ``members`` in turn, one member's samples after another (the
    episode-outermost order, scalars in registers): the loop for a batch too small to fill a
    vector (:data:`TILED_FROM`), and the reference the tiled loop (:func:`_run_tile`) equals bit for bit — the same
    operations in the same order for every member. One function, not a helper per stage as the
    tile has: written as eight inlined helpers it ran thum2009 at 2.4–2.8 against 12.7–13.7 M
    samples/s (measured alternately; most likely the reference counts numba takes on the arrays
    each helper is handed, which a tile pays once a sample for all its lanes and a member once a
    sample for itself)."""
    N = plant.N
    R = plant.R
    NR = N * R
    P = plant.Dc.shape[1]
    nh = plant.Ah.shape[1]
    nq = plant.Cq.shape[1]
    rec_fine = out.fine.shape[1] > 0
    rec_u = out.u.shape[1] > 0
    rec = _recorded(out)
    has_dfine = inputs.dfine.shape[1] > 0
    xf, xc, xh_all, sector, xm, active = loop.xf, loop.xc, loop.xh, loop.sector, loop.xm, loop.active
    nf = xf.shape[1]
    nc = xc.shape[1]
    gfp = group_filter.params
    ng = gfp.w.shape[0]
    S = inputs.table.shape[1]
    M = xm.shape[1]
    tmpf = np.empty(nf)
    tmpc = np.empty(nc)
    tmph = np.empty(nh)
    v = np.empty(P)
    cmd = np.empty(P)
    co = np.empty((ng, 9))
    lp = linear.params
    n_lin = lp.C.shape[0]
    has_lin = n_lin > 0
    lin_at_input = lp.inject == INJECT_INPUT
    tmpl = np.empty(max(lp.A.shape[0], 1))
    ap = afc.params
    has_afc = ap.xo.shape[0] > 0
    adapt = ap.adapt
    kal = ap.kalman
    at_input = ap.inject == INJECT_INPUT
    rp = arc.params
    has_arc = rp.u1 != 0 or rp.k != 0
    ars = arc.state
    M_arc = ars.th.shape[1]
    ar_work = np.empty(2 * M_arc)
    ar_tmp = np.empty(max(ars.x1.shape[1], ars.x2.shape[1], ars.xo.shape[1], 1))
    tp = rptc.params
    has_rptc = tp.on != 0
    rp_fb = tp.fb != 0
    u0 = np.zeros(max(N, 2))
    for b in members:
        # per-member views: 1-D/2-D contiguous indexing in the hot loop
        A = plant.Af[b]
        lo = plant.Af_lo[b]
        hi = plant.Af_hi[b]
        bv = plant.Bv[b]
        bw = plant.Bw[b]
        cy = plant.Cy[b]
        cu = plant.Cu[b]
        du0 = plant.Du0[b]
        du1 = plant.Du1[b]
        Acb = plant.Ac[b]
        bc = plant.Bc[b]
        cc = plant.Cc[b]
        dc = plant.Dc[b]
        Ahb = plant.Ah[b]
        bh = plant.Bh[b]
        ch = plant.Ch[b]
        dh = plant.Dh[b]
        umax = plant.umax[b]
        cq = plant.Cq[b]
        x = xf[b]
        q = xc[b]
        xh = xh_all[b]
        cu_lo, cu_hi = plant.cu_span[b, 0], plant.cu_span[b, 1]
        blk2 = plant.blk[b]
        a2 = plant.a2[b]
        grp = plant.grp[b]
        h_lo = plant.Ah_lo[b]
        h_hi = plant.Ah_hi[b]
        # in block form the state is held as two contiguous arrays (first and second state of each
        # block), with every per-state coefficient split the same way: the block loop vectorizes
        nb2 = a2.shape[1]
        s0, s1 = np.zeros(nb2), np.zeros(nb2)
        gin0, gin1 = np.zeros(nb2), np.zeros(nb2)
        bw0, bw1, cy0, cy1 = np.zeros(nb2), np.zeros(nb2), np.zeros(nb2), np.zeros(nb2)
        cq0, cq1 = np.zeros((nq, nb2)), np.zeros((nq, nb2))
        if blk2:
            for jb in range(nb2):
                s0[jb], s1[jb] = x[2 * jb], x[2 * jb + 1]
                bw0[jb], bw1[jb] = bw[2 * jb], bw[2 * jb + 1]
                cy0[jb], cy1[jb] = cy[2 * jb], cy[2 * jb + 1]
                for iq in range(nq):
                    cq0[iq, jb], cq1[iq, jb] = cq[iq, 2 * jb], cq[iq, 2 * jb + 1]
        g = group_filter.state.gp[b]
        gw = gfp.w
        gs = gfp.sin
        gco = gfp.cos
        gc = gfp.c
        Kb = group_filter.gains[0][b]
        Zb = group_filter.gains[1][b]
        db = inputs.d[b]
        nb = inputs.n[b]
        wb = inputs.w[b]
        dfb = inputs.dfine[b]
        tab = inputs.table[b]
        sec = sector[b]
        Pm = inputs.mPhi[b]
        Gm = inputs.mG[b]
        Cm = inputs.mC[b]
        se = inputs.mse[b]
        xmb = xm[b]
        eb = inputs.em[b]
        xl = linear.state.x[b]
        Lg = linear.gains[b]
        afs = afc.state
        aw = afs.w[b]
        azh = afs.zh[b]
        azi = afs.zi[b]
        adh = afs.dh[b]
        aP = afs.P[b]
        AFb = afc.gains[b]
        AGb = arc.gains[b]
        x1b, x2b, x3b, xob, rgb, thb, Lb_ = ars.x1[b], ars.x2[b], ars.x3[b], ars.xo[b], ars.rg[b], ars.th[b], ars.L[b]
        tb = ars.t[b]
        rps = rptc.state
        Pb, Pnb, xdb, RLb = rps.P[b], rps.Pn[b], rps.xd[b], rptc.gains[b]
        dirty = rps.dirty[b]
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
            if has_dfine:
                zk += dfb[k * NR]
            if blk2:
                for jb in range(nb2):
                    zk += cy0[jb] * s0[jb] + cy1[jb] * s1[jb]
            else:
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
            ul = 0.0
            if has_lin:
                ul = _linear_step(lp, Lg[gi], xl, yk, tmpl)
                if not lin_at_input:
                    e += ul
            if has_rptc:
                e -= rptc_reference(tp, Pb, xdb, sk, u0)
            ak = 0.0
            if has_afc:
                _, ak = afc_output(sk, kal, AFb[gi, 1], aw, ap.xo, ap.xv, adh, aP)
                if not at_input:
                    e -= ak
            # slow controller: one command per actuator path; add-ons at the input act on path 0
            for p in range(P):
                v[p] = -dc[p] * e - _ss_out(cc[p], q)
            _ss_advance(Acb, bc, q, e, tmpc)
            if has_lin and lin_at_input:
                v[0] += ul
            if has_afc:
                if at_input:
                    v[0] += ak
                if adapt != ADAPT_NONE:
                    azi = afc_update(sk, adapt, AFb[gi, 0], e, ak, aw, ap.fo, ap.fv, ap.s_hat, azh, azi)
            ar = 0.0
            if has_arc:
                ar = arc_step(e, AGb[gi], rp, x1b, x2b, x3b, xob, rgb, thb, Lb_, ar_work, ar_tmp, tb)
                tb += 1
                v[0] += ar
            if has_rptc:
                dirty = rptc_learn(rp_fb, Pb, Pnb, sk, RLb[k], yk, dirty)
            # fast part: N command changes, R plant substeps each
            for j in range(N):
                if nh == 0:
                    for p in range(P):
                        cmd[p] = v[p]
                else:  # command filters at Tu: c = Ch xh + Dh v, xh ← Ah xh + Bh v
                    for p in range(P):
                        acc = 0.0
                        for i in range(P):
                            acc += dh[p, i] * v[i]
                        for i in range(nh):
                            acc += ch[p, i] * xh[i]
                        cmd[p] = acc
                    for i in range(nh):
                        acc = 0.0
                        for p in range(P):
                            acc += bh[i, p] * v[p]
                        for m in range(h_lo[i], h_hi[i]):
                            acc += Ahb[i, m] * xh[m]
                        tmph[i] = acc
                    for i in range(nh):
                        xh[i] = tmph[i]
                for p in range(P):
                    if cmd[p] > umax[p]:
                        cmd[p] = umax[p]
                    elif cmd[p] < -umax[p]:
                        cmd[p] = -umax[p]
                c0 = cmd[0]
                if blk2:  # the commands' part of every state update, held over the R substeps
                    for jb in range(nb2):
                        acc0 = bv[2 * jb, 0] * c0
                        acc1 = bv[2 * jb + 1, 0] * c0
                        for p in range(1, P):
                            acc0 += bv[2 * jb, p] * cmd[p]
                            acc1 += bv[2 * jb + 1, p] * cmd[p]
                        gin0[jb] = acc0
                        gin1[jb] = acc1
                for r in range(R):
                    idx = (k * N + j) * R + r
                    wj = wb[idx]
                    if has_rptc:
                        wj += u0[j]
                    if rec_fine and not blk2:
                        for iq in range(nq):
                            acc = 0.0
                            for i in range(nf):
                                acc += cq[iq, i] * x[i]
                            out.fine[b, idx, iq] = acc
                    u = du0[0] * c0 + du1 * wj
                    if blk2:
                        for jb in range(cu_lo // 2, (cu_hi + 1) // 2):
                            u += cu[2 * jb] * s0[jb] + cu[2 * jb + 1] * s1[jb]
                        if rec_u:
                            out.u[b, idx] = u
                        for iq in range(grp.shape[0] - 1):
                            f = 0.0
                            for jb in range(grp[iq], grp[iq + 1]):
                                x0 = s0[jb]
                                x1 = s1[jb]
                                f += cq0[iq, jb] * x0 + cq1[iq, jb] * x1
                                acc0 = gin0[jb] + bw0[jb] * wj
                                acc1 = gin1[jb] + bw1[jb] * wj
                                acc0 += a2[0, jb] * x0
                                acc0 += a2[1, jb] * x1
                                acc1 += a2[2, jb] * x0
                                acc1 += a2[3, jb] * x1
                                s0[jb] = acc0
                                s1[jb] = acc1
                            if rec_fine:
                                out.fine[b, idx, iq] = f
                        continue
                    for i in range(cu_lo, cu_hi):
                        u += cu[i] * x[i]
                    if rec_u:
                        out.u[b, idx] = u
                    for i in range(nf):
                        acc = bv[i, 0] * c0 + bw[i] * wj
                        for p in range(1, P):
                            acc += bv[i, p] * cmd[p]
                        l0 = lo[i]
                        if hi[i] - l0 == 2:  # a 2×2 modal block: the common row, unrolled
                            acc += A[i, l0] * x[l0]
                            acc += A[i, l0 + 1] * x[l0 + 1]
                        else:
                            for m in range(l0, hi[i]):
                                acc += A[i, m] * x[m]
                        tmpf[i] = acc
                    for i in range(nf):
                        x[i] = tmpf[i]
            if rec[0]:
                out.z[b, k] = zk
            if rec[1]:
                out.y[b, k] = yk
            if rec[2]:
                out.uf[b, k] = uf
            if has_lin and rec[3]:
                out.ul[b, k] = ul
            if rec[4]:
                out.rro[b, k] = rk
            if rec[5]:
                out.nrro[b, k] = mk
            if rec[6]:
                out.a[b, k] = ak
            if rec[7]:
                out.ar[b, k] = ar
            cnt += 1
            if cnt == hold:
                cnt = 0
                gi += 1
            if not (math.isfinite(zk) and abs(zk) <= limit and math.isfinite(uf) and math.isfinite(ak)
                    and math.isfinite(ar) and (not has_lin or math.isfinite(ul))):
                active[b] = False
                out.fail_step[b] = k
                _zero_from(k + 1, b, NR, out)
                break
        if blk2:  # the block form's state back into the member's state
            for jb in range(nb2):
                x[2 * jb], x[2 * jb + 1] = s0[jb], s1[jb]
        sector[b] = sec
        afs.zi[b] = azi
        ars.t[b] = tb
        rps.dirty[b] = dirty


@njit(cache=True)
def plant_layout(A, lo, hi, cu, Ah, cq, cu_span, Ah_lo, Ah_hi, a2, grp) -> bool:
    """One member's layout (filled in place; returns blk): Cu's nonzero span, each command-filter
    row's nonzero columns, and whether the plant steps in 2×2 blocks — every row's nonzeros in its
    aligned pair and each block feeding at most one fine-output row, the rows in block order
    (blocks grp[q]:grp[q+1] feed row q; a block feeding none joins its neighbour's group) — with
    the blocks' entries a2."""
    nf, nq, nh = A.shape[0], cq.shape[0], Ah.shape[0]
    cu_span[0], cu_span[1] = nf, 0
    for i in range(nf):
        if cu[i] != 0.0:
            cu_span[0] = min(cu_span[0], i)
            cu_span[1] = i + 1
    for i in range(nh):
        Ah_lo[i], Ah_hi[i] = nh, 0
        for m in range(nh):
            if Ah[i, m] != 0.0:
                Ah_lo[i] = min(Ah_lo[i], m)
                Ah_hi[i] = m + 1
    a2[:] = 0.0
    grp[:] = 0
    if nf % 2 != 0 or nf == 0 or nq == 0:
        return False
    for i in range(nf):
        base = i - i % 2
        if lo[i] < hi[i] and (lo[i] < base or hi[i] > base + 2):
            return False
    row = 0
    for jb in range(nf // 2):
        i0 = 2 * jb
        a2[0, jb], a2[1, jb] = A[i0, i0], A[i0, i0 + 1]
        a2[2, jb], a2[3, jb] = A[i0 + 1, i0], A[i0 + 1, i0 + 1]
        feeds = -1
        for iq in range(nq):
            if cq[iq, i0] != 0.0 or cq[iq, i0 + 1] != 0.0:
                if feeds >= 0:
                    return False
                feeds = iq
        if feeds >= 0:
            if feeds < row:
                return False
            while row < feeds:
                row += 1
                grp[row] = jb
    while row < nq:
        row += 1
        grp[row] = nf // 2
    return True


@njit(cache=True)
def _zero_from(k0, b, N, out):
    """Zero member ``b``'s records from sample ``k0`` on (N substeps per sample), each record
    asked for over its own width."""
    for i in range(8):
        r = _record(out, i)
        for k in range(k0, r.shape[1]):
            r[b, k] = 0.0
    for i in range(k0 * N, out.u.shape[1]):
        out.u[b, i] = 0.0
    for i in range(k0 * N, out.fine.shape[1]):
        for iq in range(out.fine.shape[2]):
            out.fine[b, i, iq] = 0.0


@njit(cache=True)
def head_position(fine, dfine, fail_step, N):
    """The fine record a caller sees (B, n·N, 1 + P paths, or 1 when P = 1): column 0 the head
    position, every path's output (``fine`` (B, n·N, P), the loop's) plus the substep output
    disturbance ``dfine`` (B, n·N, or width 0: none) — zero after a member's ``fail_step`` when
    there is one — and then each path's own output. One pass over memory, where numpy's sum over
    the short path axis and the concatenation took ~5× longer on the dual-stage records; the
    same numbers as that sum (in order, as numpy sums fewer than 8 terms)."""
    B, n, P = fine.shape
    extra = P if P > 1 else 0
    out = np.empty((B, n, 1 + extra))
    has_d = dfine.shape[1] > 0
    for b in range(B):
        stop = n if fail_step[b] < 0 else min(n, (fail_step[b] + 1) * N)
        for i in range(n):
            h = fine[b, i, 0]
            for p in range(1, P):
                h += fine[b, i, p]
            if has_d:
                h = h + dfine[b, i] if i < stop else 0.0
            out[b, i, 0] = h
            for p in range(extra):
                out[b, i, 1 + p] = fine[b, i, p]
    return out


# ---- empty stages (a slot without a compensator) ------------------------------------------------
def _z(*shape, dtype=np.float64):
    return np.zeros(shape, dtype=dtype)


def empty_group_filter(B: int, rows: int) -> Stage:
    z = _z(0)
    return Stage(GroupFilterParams(z, z, z, z), GroupFilterState(_z(B, 0, 2)), (_z(B, rows, 0), _z(B, rows, 0)))


def empty_linear(B: int, rows: int) -> Stage:
    return Stage(LinearParams(INJECT_REFERENCE, _z(0, 0), _z(0), _z(0, 0), _z(0)), LinearState(_z(B, 0)),
                 _z(B, rows, 0))


def empty_afc(B: int, rows: int) -> Stage:
    zi = _z(0, dtype=np.int64)
    return Stage(AFCParams(ADAPT_NONE, KALMAN_NONE, INJECT_REFERENCE, zi, _z(0), zi, _z(0), _z(1)),
                 AFCState(_z(B, 0), _z(B, 0), _z(B, 0), _z(B, 1), _z(B, dtype=np.int64)), _z(B, rows, 2))


def empty_arc(B: int, rows: int) -> Stage:
    z1, z2 = _z(0), _z(0, 0)
    p = ARCParams(0, 0, ARC_FROZEN, 0, 0, 0, 0, 0, 0, z2, z1, z1, _z(1), z2, z1, z1, _z(1), _z(1), _z(1),
                  z2, z1, z1, 0.0, 0.0)
    z = _z(B, 0)
    return Stage(p, ARCState(z, z, z, z, _z(B, 6, 1), _z(B, 1), _z(B, 1, 1), _z(B, dtype=np.int64)), _z(B, rows))


def empty_rptc(B: int, n_steps: int) -> Stage:
    return Stage(RPTCParams(0, 0, 0, _z(2, 2), _z(2, 2), np.ones(1), 1.0),
                 RPTCState(_z(B, 1), _z(B, 1), _z(B, 2), _z(B, dtype=np.int64)), _z(B, n_steps))
