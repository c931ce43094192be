"""The T-S FNN's rule grid compiled with numba: one control period of the controller of :mod:`.controller`.

Imported only when a T-S FNN is built with numba (:mod:`tsfnn.numba_switch`); it registers its kind
(:class:`Kernel`) with the compiled loop (``tsfnn._numba.register_kernel``), which then runs the controller's step
without leaving compiled code.

The kernel (:func:`grid_step`): one control period of eqs. (9), (12), (17), (19)-(21) for the full Gaussian (or
triangular, memberships given) grid of 5^5 rules, in the grid's Kronecker form. The per-step pass only READS the
stored model; the rank-1 updates of eq. (21) wait in ``pend`` as their five m_j,p (25 numbers) and their
g_p = dt_c eta (e or Gamma e) x_xi^T, and A_hat adds sum_p (prod_j m_j . m_j,p) g_p (w . w_p, 25 multiplies). Every K
steps they go into the stored model at once: Ts(625, 5 nc) += W4^T (625, n) G80 (n, 5 nc), W4_p = m_1,p (x) ... (x)
m_4,p, G80_p = m_5,p (x) g_p, one BLAS-3 product (numba's np.dot).

The stored model has nc columns: 16 (``mode`` 0: the live A itself), or 10 (``mode`` 1, symmetric): when r = 0 and
the update uses e (not Gamma e), e = x and x_xi = (1 - t1) x, so every g_p = dt_c eta (1 - t1) x x^T is symmetric, A
stays symmetric from A = 0, and only its 10 entries a <= b are stored and updated (37.5% less to read and to update
per step). Entry (b, a) of an update is then rounded as entry (a, b), which the reference rounds separately: the same
law, other rounding. Reading ``TSFNNController.A`` expands the 10 columns into the live (h, 16) array and switches to
mode 0 for good (a write through ``A`` may break the symmetry); ``reset`` returns to mode 1.

pend layout: [0] n pending, [1] K, [2] mode, [3] nc, [4:20] fm (full column c -> stored column), [20:36] sp (stored
column k -> full column 4 a + b), then K x 25 m's, K x 16 g's, then the flush's scratch: W4T (625 x K), G80 (K x 80),
D = W4T G80 (625 x 80), MT (20 x K), B (150 x K); last the per-step scratch (_N_WORK). Compiled without ``fastmath``
(IEEE order kept within each sum): it differs from the reference path only by rounding
(tests/test_speed_equivalence.py).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba
import numpy as np

from ... import _numba

#: Layout of the parameter vector (one float64 array: numba's dispatch costs per argument).
P_CXI, P_ALPHA, P_GAUSS, P_WGAMMA = 0, 1, 2, 3
P_R, P_GAMMA_M, P_LAM, P_K, P_GAMMA, P_INVG, P_BP, P_C, P_IH = 4, 8, 24, 28, 32, 36, 40, 44, 69
N_PARAMS = 74

#: Deferred updates per flush (measured, docs/speed.md: K = 32 and the symmetric mode give the fastest paper run).
DEFER_K = 32
SYM_PAIRS = tuple(4 * a + b for a in range(4) for b in range(a, 4))  # the 10 stored columns of mode 1
_D_M = 36
_N_WORK = 4 + 4 + 4 + 80 + 16 + 16 + 4 + 5  # per-step scratch at the end of pend: xi, e, ed, y, hs, hat, us, mx

#: The kernel's arrays, bound to ``compute`` and passed to the compiled loop: p (N_PARAMS,), mu (5, 5), Theta (h, 16)
#: the live A, Theta10 (h, 10) the stored model of mode 1, sig (27,) the signals, pend the pending updates.
Kernel = namedtuple("Kernel", "p mu Theta Theta10 sig pend")


def pack_params(c_xi, alpha, gaussian, with_gamma, r, Gamma, lam, k, gamma, inv_gamma, bp, centres, inv_half):
    """The parameter vector of :func:`grid_step`, (N_PARAMS,)."""
    p = np.concatenate(
        [
            [c_xi, alpha, float(gaussian), float(with_gamma)],
            r,
            np.asarray(Gamma).reshape(16),
            lam,
            k,
            gamma,
            inv_gamma,
            bp,
            np.asarray(centres).reshape(25),
            np.asarray(inv_half).reshape(5),
        ]
    )
    assert p.shape == (N_PARAMS,)
    return np.ascontiguousarray(p, dtype=np.float64)


def pend_size(K):
    return _D_M + K * 41 + 625 * K + K * 80 + 625 * 80 + 170 * K + _N_WORK


def new_pend(symmetric):
    """An empty ``pend`` for :data:`DEFER_K` deferred updates, in mode 1 (``symmetric``) or 0."""
    pend = np.zeros(pend_size(DEFER_K))
    pend[1] = DEFER_K
    set_mode(pend, symmetric)
    return pend


def set_mode(pend, symmetric):
    """Write the column maps of mode 1 (symmetric, 10 stored columns) or mode 0 (16) into ``pend``."""
    if symmetric:
        pend[2], pend[3] = 1.0, 10.0
        for k, c in enumerate(SYM_PAIRS):
            pend[20 + k] = c
            a, b = divmod(c, 4)
            pend[4 + 4 * a + b] = pend[4 + 4 * b + a] = k
    else:
        pend[2], pend[3] = 0.0, 16.0
        pend[4:20] = np.arange(16)
        pend[20:36] = np.arange(16)


@numba.njit(cache=True, nogil=True, inline="always")
def _prologue(p, mu, x, u_prev, xi, e, ed):
    """x_xi = (1 - t1) x; the per-input normalised memberships mu (5, 5) for Gaussian sets (else mu is read as
    given); e = x - r; e_Delta = e^T Gamma, eq. (20). Writes xi, mu, e, ed in place."""
    c_xi = p[P_CXI]
    for i in range(4):
        xi[i] = x[i] * c_xi  # x_xi = (1 - t1) x
    if p[P_GAUSS] != 0.0:  # per-input normalised memberships, as Partition.normalised_into (shift by the max)
        for j in range(5):
            zj = xi[j] if j < 4 else u_prev
            ih = p[P_IH + j]
            mn = np.inf
            for t in range(5):
                d = (zj - p[P_C + 5 * j + t]) * ih
                d = d * d
                mu[j, t] = d
                if d < mn:
                    mn = d
            tot = 0.0
            for t in range(5):
                v = math.exp(mn - mu[j, t])
                mu[j, t] = v
                tot += v
            for t in range(5):
                mu[j, t] = mu[j, t] / tot
    for i in range(4):
        e[i] = x[i] - p[P_R + i]
    for i in range(4):  # e_Delta = e^T Gamma, eq. (20)
        acc = 0.0
        for j in range(4):
            acc += e[j] * p[P_GAMMA_M + 4 * j + i]
        ed[i] = acc


@numba.njit(cache=True, nogil=True, inline="always")
def _epilogue(p, mu, hat, xi, e, ed, us, mx, sig):
    """From A_hat (``hat``, 16 row-major): u_s of eq. (19) with the boundary layer, the force of eq. (17), and the 27
    signals; returns u (N, before saturation). us (4,) and mx (5,) are scratch."""
    for j in range(4):  # u_s of eq. (19) with design step 2's boundary layer
        gj, kj = p[P_GAMMA + j], p[P_K + j]
        if gj > 0.0:
            s = ed[j] * p[P_INVG + j]
            s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
            us[j] = kj * s
        else:
            us[j] = kj * (1.0 if ed[j] > 0.0 else (-1.0 if ed[j] < 0.0 else 0.0))
    u = 0.0
    for a in range(4):  # u = -B^+ (A_hat x_xi + u_s + lambda e), eq. (17), dr/dt = 0, Lambda = -diag(lambda)
        b = p[P_BP + a]
        if b != 0.0:
            va = hat[4 * a] * xi[0] + hat[4 * a + 1] * xi[1] + hat[4 * a + 2] * xi[2] + hat[4 * a + 3] * xi[3]
            u -= b * (va + us[a] + p[P_LAM + a] * e[a])
    for j in range(5):
        best = mu[j, 0]
        for t in range(1, 5):
            if mu[j, t] > best:
                best = mu[j, t]
        mx[j] = best
    for c in range(16):
        sig[c] = hat[c]
    sig[16] = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2] + e[3] * e[3])
    for j in range(4):
        sig[17 + j] = ed[j]
        sig[21 + j] = us[j]
    sig[25] = u
    sig[26] = mx[0] * (mx[1] * (mx[2] * (mx[3] * mx[4])))  # w_max = prod_j max_t m_j,t
    return u


@numba.njit(cache=True, nogil=True)
def grid_flush(pend, Ts):
    """Apply the pending updates to the stored model Ts (h, nc) in place; n = 0 after."""
    n = int(pend[0])
    if n == 0:
        return
    K = int(pend[1])
    nc = Ts.shape[1]
    M = pend[_D_M : _D_M + 25 * K].reshape(K, 25)
    G = pend[_D_M + 25 * K : _D_M + 41 * K].reshape(K, 16)
    o = _D_M + 41 * K
    W4T = pend[o : o + 625 * n].reshape(625, n)
    o += 625 * K
    G80 = pend[o : o + 5 * nc * n].reshape(n, 5 * nc)
    for q in range(n):
        for t in range(5):
            m5 = M[q, 20 + t]
            for k in range(nc):
                G80[q, nc * t + k] = m5 * G[q, k]
    o += 80 * K
    D = pend[o : o + 625 * 5 * nc].reshape(625, 5 * nc)
    o += 625 * 80
    MT = pend[o : o + 20 * n].reshape(20, n)  # m_j,t of the pending updates, inputs 1-4, as (j t, q)
    B = pend[o + 20 * K : o + 20 * K + 150 * n].reshape(150, n)  # m_3 (x) m_4 (25, n), then m_2 (x) m_3 (x) m_4
    for q in range(n):
        for r in range(20):
            MT[r, q] = M[q, r]
    for t2 in range(5):  # W4_q = m_1,q (x) (m_2,q (x) (m_3,q (x) m_4,q)), each level over q (contiguous)
        for t3 in range(5):
            for q in range(n):
                B[5 * t2 + t3, q] = MT[10 + t2, q] * MT[15 + t3, q]
    for t1 in range(5):
        for r in range(25):
            for q in range(n):
                B[25 + 25 * t1 + r, q] = MT[5 + t1, q] * B[r, q]
    for t0 in range(5):
        for r in range(125):
            for q in range(n):
                W4T[125 * t0 + r, q] = MT[t0, q] * B[25 + r, q]
    T = Ts.reshape(625, 5 * nc)
    np.dot(W4T, G80, D)
    for i in range(625):
        for c in range(5 * nc):
            T[i, c] += D[i, c]
    pend[0] = 0.0


def _make_contract(nr):
    def contract(mu, T):
        y = np.zeros(nr)
        i = 0
        for t0 in range(5):
            for t1 in range(5):
                for t2 in range(5):
                    v2 = mu[0, t0] * (mu[1, t1] * mu[2, t2])
                    for t3 in range(5):
                        v = v2 * mu[3, t3]
                        for c in range(nr):
                            y[c] += v * T[i, c]
                        i += 1
        return y

    # the row length a compile-time constant per mode: with a run-time length the same loop was 1.9x slower
    return numba.njit(cache=True, nogil=True, inline="always")(contract)


_contract50 = _make_contract(50)
_contract80 = _make_contract(80)


@numba.njit(cache=True, nogil=True)
def grid_step(p, mu, Theta, Theta10, sig, pend, t, x, u_prev):
    """u of eq. (17) (before saturation) at (t, x, u_prev), the updates of eq. (21) deferred (module docstring);
    writes the 27 signals. ``compute(t, x, u_prev)`` with the six :class:`Kernel` arrays bound; t is not used."""
    alpha = p[P_ALPHA]
    K = int(pend[1])
    o = pend.size - _N_WORK  # per-step scratch (no allocation per call)
    xi = pend[o : o + 4]
    e = pend[o + 4 : o + 8]
    ed = pend[o + 8 : o + 12]
    hat = pend[o + 108 : o + 124]
    us = pend[o + 124 : o + 128]
    mx = pend[o + 128 : o + 133]
    _prologue(p, mu, x, u_prev, xi, e, ed)
    Ts = Theta10 if pend[2] != 0.0 else Theta
    nc = Ts.shape[1]
    update = alpha != 0.0
    if update and int(pend[0]) == K:
        grid_flush(pend, Ts)
    n = int(pend[0])
    # y[nc t5 + k] = sum over t1..t4 of m_1 m_2 m_3 m_4 Ts[(t1..t5), k]
    y = _contract50(mu, Ts.reshape(625, 50)) if nc == 10 else _contract80(mu, Ts.reshape(625, 80))
    hs = np.zeros(nc)
    for t in range(5):
        m = mu[4, t]
        for k in range(nc):
            hs[k] += m * y[nc * t + k]
    M = pend[_D_M : _D_M + 25 * K].reshape(K, 25)
    G = pend[_D_M + 25 * K : _D_M + 41 * K].reshape(K, 16)
    for q in range(n):  # the pending updates: A_hat += (w . w_q) g_q, w . w_q = prod_j m_j . m_j,q
        cq = 1.0
        for j in range(5):
            d = 0.0
            for t in range(5):
                d += mu[j, t] * M[q, 5 * j + t]
            cq *= d
        for k in range(nc):
            hs[k] += cq * G[q, k]
    for c in range(16):
        hat[c] = hs[int(pend[4 + c])]
    if update:
        with_gamma = p[P_WGAMMA] != 0.0
        for j in range(5):
            for t in range(5):
                M[n, 5 * j + t] = mu[j, t]
        for k in range(nc):
            ab = int(pend[20 + k])
            a = ab // 4
            ea = ed[a] if with_gamma else e[a]
            G[n, k] = alpha * ea * xi[ab - 4 * a]
        pend[0] = n + 1.0
    return _epilogue(p, mu, hat, xi, e, ed, us, mx, sig)


@numba.njit(cache=True, nogil=True)
def kernel_step(kern, t, x, u_prev):
    """:func:`grid_step` with the :class:`Kernel`'s arrays: the step the compiled loop calls."""
    return grid_step(kern.p, kern.mu, kern.Theta, kern.Theta10, kern.sig, kern.pend, t, x, u_prev)


def _warm(kern: Kernel) -> None:
    grid_flush(kern.pend, kern.Theta10)


_numba.register_kernel(Kernel, kernel_step, _warm)
