"""Compiled adaptive FIR updates (numba): LMS and inverse QR-RLS, and the response of the
filters they are tuned through.

Both estimate θ in the linear model δ(k) ≈ ψ(k)ᵀθ from a regressor ψ and a desired value δ
(Pérez Arancibia et al. eq. 9; Sayed, *Fundamentals of Adaptive Filtering*, 2003, ch. 14). The
regressor is read from a ring buffer, ψ_i(k) = buf[(p - i) mod len(buf)], i = 0..M-1, so the
per-sample loop never copies it. Pure array code, no allocation: called once per servo sample.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["ring_dot", "lms_update", "inverse_qr_rls_update", "rls_fit", "ss_response"]


@njit(cache=True, inline="always")
def ring_dot(theta, buf, p):
    """Σ_i θ_i·buf[(p - i) mod L]: an FIR with taps θ on the signal stored in the ring ``buf``
    whose newest sample is at ``p``."""
    L = buf.shape[0]
    acc = 0.0
    for i in range(theta.shape[0]):
        j = p - i
        if j < 0:
            j += L
        acc += theta[i] * buf[j]
    return acc


@njit(cache=True, inline="always")
def lms_update(theta, buf, p, mu, d):
    """One LMS step (Pérez Arancibia et al. eq. 9): ε = δ - ψᵀθ(k-1); θ(k) = θ(k-1) + μ·ψ·ε.
    Returns the a-priori error ε."""
    eps = d - ring_dot(theta, buf, p)
    g = mu * eps
    L = buf.shape[0]
    for i in range(theta.shape[0]):
        j = p - i
        if j < 0:
            j += L
        theta[i] += g * buf[j]
    return eps


@njit(cache=True)
def inverse_qr_rls_update(theta, Ls, buf, p, lam, d, work):
    """One inverse QR-RLS step (Sayed 2003, Alg. 14.2): with the lower-triangular square root
    P^{1/2} (``Ls``, M×M) of the inverse correlation matrix, Givens rotations take the pre-array

        [ 1   λ^{-1/2} ψᵀ P^{1/2} ]          [ γ^{-1/2}      0        ]
        [ 0   λ^{-1/2} P^{1/2}    ]  · Θ  =  [ g·γ^{-1/2}  P_new^{1/2} ]

    and θ ← θ + (g·γ^{-1/2})/γ^{-1/2} · (δ - ψᵀθ); the gain equals the RLS gain P_new ψ. Only
    rotations act on P^{1/2}, so P stays positive definite in floating point (the classical
    Riccati update of P does not). ``work`` (≥ 2M floats) is scratch. Returns the a-priori error.
    """
    M = theta.shape[0]
    L = buf.shape[0]
    s = 1.0 / math.sqrt(lam)
    # top row a = λ^{-1/2} ψᵀ P^{1/2} (P^{1/2} lower triangular: a_j = Σ_{i>=j} ψ_i P_ij)
    for j in range(M):
        acc = 0.0
        for i in range(j, M):
            k = p - i
            if k < 0:
                k += L
            acc += buf[k] * Ls[i, j]
        work[j] = s * acc
    for i in range(M):
        for j in range(i + 1):
            Ls[i, j] *= s
    # first column: top element 1, bottom part g (work[M:2M]) zero
    x = 1.0
    g = work[M:2 * M]
    for i in range(M):
        g[i] = 0.0
    # rotate column j+1 into column 0, j = M-1 .. 0 (keeps P^{1/2} lower triangular)
    for j in range(M - 1, -1, -1):
        a = work[j]
        if a == 0.0:
            continue
        r = math.hypot(x, a)
        c = x / r
        sn = a / r
        x = r
        for i in range(j, M):
            gi = g[i]
            lij = Ls[i, j]
            g[i] = c * gi + sn * lij
            Ls[i, j] = -sn * gi + c * lij
    eps = d - ring_dot(theta, buf, p)
    f = eps / x
    for i in range(M):
        theta[i] += g[i] * f
    return eps


@njit(cache=True)
def rls_fit(regressor, desired, theta, Ls, lam):
    """Run inverse QR-RLS over a record, continuing from (θ, P^{1/2}) in place: θ minimizing
    Σ λ^{n-k} (δ(k) - Σ_i θ_i x(k-i))² plus the prior P(-1) = Ls Lsᵀ (x, δ the same length;
    samples before the record are zero, so records fitted one after another do not mix)."""
    n = regressor.shape[0]
    M = theta.shape[0]
    L = M + 1
    buf = np.zeros(L)
    work = np.empty(2 * M)
    for k in range(n):
        p = k % L
        buf[p] = regressor[k]
        inverse_qr_rls_update(theta, Ls, buf, p, lam, desired[k], work)
    return theta


@njit(cache=True)
def ss_response(A, B, C, D, u):
    """The response y of the SISO discrete system x ← A x + B u, y = C x + D u from rest to the
    signal ``u`` (A (n, n), B and C (n,), D a scalar): what ``scipy.signal.dlsim`` computes, the
    sums in a fixed order and no Python loop over the samples (the records an adaptive filter is
    tuned on are thousands of samples long)."""
    n = A.shape[0]
    x, nx = np.zeros(n), np.empty(n)
    y = np.empty(u.shape[0])
    for k in range(u.shape[0]):
        acc = D * u[k]
        for i in range(n):
            acc += C[i] * x[i]
        y[k] = acc
        for i in range(n):
            a = B[i] * u[k]
            for j in range(n):
                a += A[i, j] * x[j]
            nx[i] = a
        x, nx = nx, x
    return y
