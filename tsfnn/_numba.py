"""All numba code of tsfnn: the controllers' kernels and the ideal closed loop compiled around them.

Private. Imported only when a controller with a kernel is built with numba installed (the T-S FNN grid, ``hinf``,
the Gymnasium environment's agent; ``tsfnn.numba_switch.NUMBA``) and by the loop that runs it (``tsfnn.sim``); MuJoCo is
not imported here at import time (the loop binds ``mj_step`` on first use, :func:`closed_loop`). numba is optional
(the ``speed`` extra); ``TSFNN_NUMBA=0`` turns it off (the numpy paths run; the tests compare the two).

Kernels, each a namedtuple of arrays that a controller binds to its ``compute`` and offers to the loop
(``compiled_kernel()``): :class:`Kernel` (the T-S FNN grid, :func:`grid_step`), :class:`Linear` (a discrete linear
state-space law on measurements of the state, :func:`linear_step`; ``hinf``), :class:`Held` (a force written from
outside between chunks: the Gymnasium environment's action), and :class:`Corners` (one kernel of one kind per
corner of a half or full car, ``tsfnn.controllers.base.PerCorner``). The loop has one body, for any plant through
its addresses (:class:`MjView`: the state, the road joints, the actuators, the acceleration sensors; the quarter car
is the case of one corner); :func:`commands` is its one call of the controller, numba picks the kind's step
(:func:`control_step`) by the kernel's type, so the loop is compiled (and cached) once per kind.

Everything is compiled on first use and cached on disk next to this file (numba's ``cache=True``; the cache is
keyed on this file, so editing the law's module does not invalidate it). The first compile takes about 10 s:
:func:`compiling` prints an honest line on stderr and measures it, so that it is not counted as simulation time.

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

The loop (:func:`closed_loop`): rows k0 .. k1 - 1 of ``tsfnn.sim``'s ideal loop (the steps of its docstring) with
MuJoCo's ``mj_step`` called from the C library the bindings loaded, and the kernel's step called directly: the same
operations in the same order on the same memory (``data.qpos`` etc. are views of MuJoCo's arrays), so the trajectory
is bit for bit the Python loop's (tests/test_fastloop.py). ``mj_step`` is called without the bindings' wrapper, so a
MuJoCo *error* (not a warning; for this fixed-size model only an internal failure such as an exhausted arena) cannot
become a Python exception and would end the process; warnings (mjWARN_BADQACC) are read from ``data.warning`` as in
the Python loop. The GIL stays held: a warning or error handler that MuJoCo calls from mj_step may be Python code.
``mj_step`` is registered with LLVM (``llvmlite.binding.add_symbol``) and called as an ``ExternalFunction``, so that
the loop is cached on disk like the kernel (a ctypes function pointer would forbid the cache).
"""

from __future__ import annotations

import ctypes
import glob
import math
import os
import sys
import time
from collections import namedtuple
from contextlib import contextmanager

_IMPORT_T0 = time.perf_counter()

import numba  # noqa: E402
import numpy as np  # noqa: E402
from numba.extending import overload  # noqa: E402

# --------------------------------------------------------------------------------------------- the kernel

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


# --------------------------------------------------------------------------------------------- the linear law

#: A discrete linear state-space law on measurements of the state (``hinf``), bound to ``compute`` and passed to the
#: compiled loop: A (n, n), B (n, m), C (n,), D (m,) the law; My (m, 4), Md (m, 4) the measurement; xc (n,) the
#: controller state, xn (n,) scratch; xp (4,) the state at the last call; st = [T (s), 1 after the first call];
#: sig (m,) the signals, the y of the last call.
Linear = namedtuple("Linear", "A B C D My Md xc xn xp st sig")


def linear_kernel(A, B, C, D, My, Md, period) -> Linear:
    """The :class:`Linear` kernel of the law x_c+ = A x_c + B y, u = C x_c + D y with y = My x + Md (x - x_prev) / T
    (T = ``period``, s), x_c = 0 and no x_prev yet."""
    f = [np.ascontiguousarray(a, dtype=np.float64) for a in (A, B, np.reshape(C, -1), np.reshape(D, -1), My, Md)]
    n, m = f[0].shape[0], f[3].size
    assert f[1].shape == (n, m) and f[2].shape == (n,) and f[4].shape == f[5].shape == (m, 4)
    return Linear(*f, np.zeros(n), np.zeros(n), np.zeros(4), np.array([float(period), 0.0]), np.zeros(m))


def reset_linear(kern: Linear) -> None:
    """x_c = 0, no x_prev, the signals 0."""
    kern.xc[:] = 0.0
    kern.xp[:] = 0.0
    kern.st[1] = 0.0
    kern.sig[:] = 0.0


@numba.njit(cache=True, nogil=True)
def linear_step(A, B, C, D, My, Md, xc, xn, xp, st, sig, t, x, u_prev):
    """One control period of the :class:`Linear` law at x: y = My x + Md (x - x_prev) / T (the difference term 0 at
    the first call), u = C x_c + D y, then x_c <- A x_c + B y; writes y into sig; returns u. ``compute(t, x, u_prev)``
    with the kernel's arrays bound; t and u_prev are not used."""
    n, m, nx = xc.size, sig.size, xp.size
    started = st[1] != 0.0
    for i in range(m):
        a = 0.0
        for j in range(nx):
            a += My[i, j] * x[j]
        d = 0.0
        if started:
            for j in range(nx):
                d += Md[i, j] * (x[j] - xp[j])
        sig[i] = a + d / st[0]
    for j in range(nx):
        xp[j] = x[j]
    st[1] = 1.0
    u = 0.0
    for j in range(n):
        u += C[j] * xc[j]
    for i in range(m):
        u += D[i] * sig[i]
    for r in range(n):
        a = 0.0
        for j in range(n):
            a += A[r, j] * xc[j]
        for i in range(m):
            a += B[r, i] * sig[i]
        xn[r] = a
    for r in range(n):
        xc[r] = xn[r]
    return u


# --------------------------------------------------------------------------------------------- a held force

#: A force held from outside (the Gymnasium environment's action): force (1,) in N, written between chunks; sig (0,).
Held = namedtuple("Held", "force sig")


def held_kernel(force) -> Held:
    """The :class:`Held` kernel of ``force``, a (1,) float64 array (N) that its owner writes."""
    return Held(force, np.zeros(0))


# --------------------------------------------------------------------------------------------- a vehicle's corners

#: One kernel per corner of a vehicle (``tsfnn.controllers.base.PerCorner`` whose corners' controllers all offer a
#: kernel of one kind): kernels (a tuple, corner order), lever (n_corners, n_chassis) the chassis point above each
#: corner as sum_j lever[c, j] q_j (``tsfnn.vehicles``' ``corner_levers``), xs (n_corners, 4) scratch, sig the
#: corners' signals one after the other.
Corners = namedtuple("Corners", "kernels lever xs sig")


def corners_kernel(kernels, lever) -> Corners:
    """The :class:`Corners` kernel of these corners' kernels (all of one kind) and lever arms."""
    lever = np.ascontiguousarray(lever, dtype=np.float64)
    assert lever.shape[0] == len(kernels) and len({type(k) for k in kernels}) == 1
    return Corners(tuple(kernels), lever, np.zeros((len(kernels), 4)), np.zeros(sum(k.sig.size for k in kernels)))


@numba.njit(cache=True, nogil=True, inline="always")
def corner_states(lever, x, xs):
    """Each corner's [z_s_c, dz_s_c, z_u_c, dz_u_c] from the vehicle's x = [q, dq] into xs (n_corners, 4), the
    sums of ``tsfnn.vehicles``' ``corner_states`` term by term in its order."""
    n_c, n_ch = lever.shape
    n = x.size // 2
    for c in range(n_c):
        zs = lever[c, 0] * x[0]
        dzs = lever[c, 0] * x[n]
        for j in range(1, n_ch):
            zs = zs + lever[c, j] * x[j]
            dzs = dzs + lever[c, j] * x[n + j]
        xs[c, 0] = zs
        xs[c, 1] = dzs
        xs[c, 2] = x[n_ch + c]
        xs[c, 3] = x[n + n_ch + c]


# --------------------------------------------------------------------------------------------- one step, any kind


def control_step(kern, t, x, u_prev):
    """The command (N, before saturation) of one control period of ``kern``, any kind: :class:`Kernel` (the T-S
    FNN's :func:`grid_step`), :class:`Linear` (:func:`linear_step`), :class:`Held` (its force). Compiled code only:
    the loop's one body calls it, and numba picks the kind's step by the kernel's type (the loop is compiled, and
    cached, once per kind)."""
    raise TypeError("control_step is called from compiled code only")


@overload(control_step, jit_options={"nogil": True})
def _control_step(kern, t, x, u_prev):
    kind = getattr(kern, "instance_class", None)
    if kind is Kernel:

        def grid(kern, t, x, u_prev):
            return grid_step(kern.p, kern.mu, kern.Theta, kern.Theta10, kern.sig, kern.pend, t, x, u_prev)

        return grid
    if kind is Linear:

        def linear(kern, t, x, u_prev):
            k = kern
            return linear_step(k.A, k.B, k.C, k.D, k.My, k.Md, k.xc, k.xn, k.xp, k.st, k.sig, t, x, u_prev)

        return linear
    if kind is Held:

        def held(kern, t, x, u_prev):
            return kern.force[0]

        return held
    return None


def commands(kern, t, x, u_prev, u_cmd):
    """The commands (N, before saturation) of one control period of ``kern`` into ``u_cmd``, one per actuator, from
    ``u_prev`` (N, one per actuator): a :class:`Corners` kernel steps each corner's kernel on its corner's state
    (:func:`corner_states`) and its own actuator's force; any other kind is the one actuator's
    :func:`control_step`. Compiled code only (the loop's one call of the controller)."""
    raise TypeError("commands is called from compiled code only")


@overload(commands, jit_options={"nogil": True})
def _commands(kern, t, x, u_prev, u_cmd):
    if getattr(kern, "instance_class", None) is Corners:

        def corners(kern, t, x, u_prev, u_cmd):
            xs, sig = kern.xs, kern.sig
            corner_states(kern.lever, x, xs)
            o = 0
            for c in range(len(kern.kernels)):
                k = kern.kernels[c]
                u_cmd[c] = control_step(k, t, xs[c], u_prev[c])
                for j in range(k.sig.size):
                    sig[o + j] = k.sig[j]
                o += k.sig.size

        return corners

    def one(kern, t, x, u_prev, u_cmd):
        u_cmd[0] = control_step(kern, t, x, u_prev[0])

    return one


# --------------------------------------------------------------------------------------------- the loop

#: Return codes of :func:`closed_loop` (why it stopped before k1).
DONE, STATE_LIMIT, NAN_COMMAND, BAD_QACC = 0, 1, 2, 3

#: MuJoCo's side of the loop: the struct addresses, live views of its arrays, and the plant's indices: state entry
#: x[pos_x[j]] = qpos[pos_i[j]] and x[vel_x[j]] = qvel[vel_i[j]]; the road joints ir (qpos), irv (qvel), one per
#: wheel; acc the sensordata addresses of the accelerations logged. The actuators are ctrl[0 .. n_act - 1].
MjView = namedtuple(
    "MjView",
    "model_address data_address qpos qvel ctrl sensordata warning_number i_badqacc pos_i pos_x vel_i vel_x ir irv acc",
)
#: The run's time base, road (n, n_wheels) and logs (rows of the trajectory: x_log (n, n_x), acc_log (n, n_acc),
#: u_cmd_log and u_log (n, n_act), sig_log (n, n_sig)) and the loop's constants.
Logs = namedtuple("Logs", "t z_r dz_r x_log acc_log u_cmd_log u_log sig_log every u_max lim")

_mj_step = numba.types.ExternalFunction("mj_step", numba.types.void(numba.types.uint64, numba.types.uint64))


@numba.njit(cache=True)
def _closed_loop(mj, kern, logs, k0, k1, x, state):
    """Rows k0 .. k1 - 1; ``state`` = (u_prev, u, u_cmd) per actuator (n_act each), carried between calls, then the
    plant's state x at the row reached (n_x, what ``plant.state()`` reads after the call); ``x`` (n_x,) the
    controller's x at the last control row; returns (first row not done, code)."""
    qpos, qvel, ctrl, sensordata = mj.qpos, mj.qvel, mj.ctrl, mj.sensordata
    pos_i, pos_x, vel_i, vel_x, ir, irv, acc = mj.pos_i, mj.pos_x, mj.vel_i, mj.vel_x, mj.ir, mj.irv, mj.acc
    t, z_r, dz_r, x_log, acc_log = logs.t, logs.z_r, logs.dz_r, logs.x_log, logs.acc_log
    u_cmd_log, u_log, sig_log = logs.u_cmd_log, logs.u_log, logs.sig_log
    every, u_max, lim = logs.every, logs.u_max, logs.lim
    sig = kern.sig
    n = t.size
    n_sig, n_x = sig.size, x.size
    n_act = (state.size - n_x) // 3
    nlim = -lim
    u_prev, u, u_cmd, x_reached = (
        state[:n_act],
        state[n_act : 2 * n_act],
        state[2 * n_act : 3 * n_act],
        state[3 * n_act :],
    )
    xk = np.empty(n_x)  # the state at row k
    code = DONE
    k = k0
    while k < k1:
        for j in range(ir.size):
            qpos[ir[j]] = z_r[k, j]
            qvel[irv[j]] = dz_r[k, j]
        for j in range(pos_i.size):
            xk[pos_x[j]] = qpos[pos_i[j]]
        for j in range(vel_i.size):
            xk[vel_x[j]] = qvel[vel_i[j]]
        inside = True
        for j in range(n_x):
            inside = inside and nlim <= xk[j] <= lim
        if not inside:
            code = STATE_LIMIT
            break
        if k % every == 0:
            for j in range(n_x):
                x[j] = xk[j]
            commands(kern, t[k], x, u_prev, u_cmd)
            nan = False
            for i in range(n_act):
                c = u_cmd[i]
                u[i] = u_max if c > u_max else (-u_max if c < -u_max else c)
                nan = nan or u[i] != u[i]
            if nan:
                code = NAN_COMMAND
                break
            for i in range(n_act):
                ctrl[i] = u[i]
                u_prev[i] = u[i]
            end = min(k + every, n)
            for r in range(k, end):
                for i in range(n_act):
                    u_cmd_log[r, i] = u_cmd[i]
                    u_log[r, i] = u[i]
                for j in range(n_sig):
                    sig_log[r, j] = sig[j]
            if mj.warning_number[mj.i_badqacc] != 0:
                code = BAD_QACC
                break
        _mj_step(mj.model_address, mj.data_address)
        for j in range(n_x):
            x_log[k, j] = xk[j]
        for j in range(acc.size):
            acc_log[k, j] = sensordata[acc[j]]
        k += 1
    for j in range(pos_i.size):
        x_reached[pos_x[j]] = qpos[pos_i[j]]
    for j in range(vel_i.size):
        x_reached[vel_x[j]] = qvel[vel_i[j]]
    return k, code


class _Binding:
    """Whether ``mj_step`` is bound (``ok``), or why not (``reason``); decided on the first :func:`closed_loop`."""

    tried = False
    ok = False
    reason = ""


_BINDING = _Binding()


def _bind_mj_step() -> None:
    """Register the ``mj_step`` of the MuJoCo library the bindings loaded, and only that instance (``RTLD_NOLOAD``
    fails when it is not loaded under this path): the loop then runs with the bindings' handlers in place."""
    _BINDING.tried = True
    import mujoco

    if not (hasattr(mujoco.MjModel, "_address") and hasattr(mujoco.MjData, "_address")):  # pragma: no cover
        _BINDING.reason = f"mujoco {mujoco.__version__} does not expose the struct addresses (_address)"
        return
    here = os.path.dirname(mujoco.__file__)
    found = [
        p for pat in ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll") for p in sorted(glob.glob(f"{here}/{pat}"))
    ]
    if not found:  # pragma: no cover - depends on the platform
        _BINDING.reason = "the MuJoCo library was not found next to the mujoco package"
        return
    try:
        lib = ctypes.CDLL(found[0], mode=getattr(os, "RTLD_NOLOAD", 0) | getattr(os, "RTLD_LAZY", 1))
        import llvmlite.binding as llvm

        llvm.add_symbol("mj_step", ctypes.cast(lib.mj_step, ctypes.c_void_p).value)
    except (OSError, AttributeError, ImportError) as err:  # pragma: no cover - depends on the platform
        _BINDING.reason = f"cannot bind mj_step from {found[0]}: {err}"
        return
    _BINDING.ok = True


def closed_loop():
    """The compiled loop ``run(mj, kern, logs, k0, k1, x, state) -> (k, code)``, or None when ``mj_step`` cannot be
    bound here (``loop_unavailable()`` says why)."""
    if not _BINDING.tried:
        _bind_mj_step()
    return _closed_loop if _BINDING.ok else None


def entry_point(dispatcher, *args):
    """The compiled code of ``dispatcher`` for the types of ``args`` (compiled or loaded already), called without
    numba's type dispatch: for a caller that passes the same arrays again and again (the loop's chunks), whose
    typing of a dozen arrays costs more than a short chunk itself. The dispatcher when there is none."""
    cres = dispatcher.overloads.get(tuple(numba.typeof(a) for a in args))
    return dispatcher if cres is None else cres.entry_point


def loop_unavailable() -> str:
    """Why :func:`closed_loop` is None ("" when it is not)."""
    if not _BINDING.tried:
        _bind_mj_step()
    return _BINDING.reason


def mj_view(model, data, state_adr, road_adr, acc) -> MjView:
    """The :class:`MjView` of a MuJoCo model and data with a plant's addresses (the vehicle interface of
    ``tsfnn.plant.QuarterCar``): ``state_adr`` into qpos ++ qvel, ``road_adr`` (qpos, qvel) an index or a slice
    each, ``acc`` a sensordata address or a list of them."""
    import mujoco

    sa = np.asarray(state_adr, dtype=np.int64)
    pos_x, vel_x = np.flatnonzero(sa < model.nq), np.flatnonzero(sa >= model.nq)
    joints = lambda adr, size: np.atleast_1d(np.arange(size)[adr]).astype(np.int64)  # noqa: E731
    return MjView(
        model._address,
        data._address,
        data.qpos,
        data.qvel,
        data.ctrl,
        data.sensordata,
        data.warning.number,
        int(mujoco.mjtWarning.mjWARN_BADQACC),
        sa[pos_x],
        pos_x,
        sa[vel_x] - model.nq,
        vel_x,
        joints(road_adr[0], model.nq),
        joints(road_adr[1], model.nv),
        np.atleast_1d(np.asarray(acc, dtype=np.int64)),
    )


@numba.njit(cache=True, nogil=True)
def reward_terms(x_log, acc, u_log, z_r, dz_r, k0, k1, coef, gs, out):
    """The Gymnasium environment's reward terms over rows k0 .. k1 - 1 (k1 > k0) of the ideal loop's logs, as
    ``tsfnn.envs.suspension.SuspensionEnv._terms`` computes them (the same sums in the same order): mean ddz_s^2,
    mean (z_s - z_u)^2, mean ((F_z - static) / static)^2 with F_z of eq. (2) and the coefficients ``coef`` (the
    plant's coefficient_vector, in force at every one of these rows), mean u; into ``out`` (4,). gs = [g, static]."""
    g, static = gs[0], gs[1]
    K_t, C_t = coef[2], coef[3]
    comfort = travel = tire = u = 0.0
    for k in range(k0, k1):
        z_s, z_u = x_log[k, 0], x_log[k, 2]
        ddz_s = acc[k] - g
        F_z = static - K_t * (z_u - z_r[k]) - C_t * (x_log[k, 3] - dz_r[k])
        dl = (F_z - static) / static
        comfort += ddz_s * ddz_s
        travel += (z_s - z_u) * (z_s - z_u)
        tire += dl * dl
        u += u_log[k]
    m = k1 - k0
    out[0], out[1], out[2], out[3] = comfort / m, travel / m, tire / m, u / m


# --------------------------------------------------------------------------------------------- first use

#: Seconds spent importing numba and compiling (or loading from the disk cache) in this process: one-time start-up,
#: which the loop subtracts from the simulation's wall time.
COMPILE_TIME = [0.0]


def _cached(dispatcher, sig) -> bool:
    """True when the dispatcher's disk cache holds a current entry for these argument types (the index for this
    source; a fresh install or an edited file has none): the first call then loads in well under a second instead of
    compiling."""
    try:  # numba internals: when unsure, say nothing
        return any(tuple(key[0]) == sig for key in dispatcher._cache._cache_file._load_index())
    except Exception:  # noqa: BLE001
        return True


_ANNOUNCED = [False]


def _compiled_for(dispatcher, args) -> bool:
    """Whether the dispatcher holds code for the types of ``args`` in this process."""
    sig = tuple(numba.typeof(a) for a in args)
    return any(tuple(s) == sig for s in dispatcher.signatures)


@contextmanager
def compiling(dispatcher, *args):
    """Around the first call of a compiled function with arguments of these types in this process: one line on
    stderr when its disk cache has none (the compile then takes seconds, once per install), and the time added to
    :data:`COMPILE_TIME`."""
    if _compiled_for(dispatcher, args):
        yield
        return
    t0 = time.perf_counter()
    if not _ANNOUNCED[0] and not _cached(dispatcher, tuple(numba.typeof(a) for a in args)):
        _ANNOUNCED[0] = True
        print(
            "tsfnn: compiling the controller kernels once, about 10 s (cached afterwards)", file=sys.stderr, flush=True
        )
    try:
        yield
    finally:
        COMPILE_TIME[0] += time.perf_counter() - t0


def warm_kernel(kern) -> None:
    """Compile (or load) the step of this kernel's kind for these arrays' types (:func:`grid_step` and
    :func:`grid_flush`, or :func:`linear_step`), on copies (the state of ``kern`` is not touched), so that no control
    step pays for it."""
    step = grid_step if isinstance(kern, Kernel) else linear_step
    args = (0.0, np.zeros(4), 0.0)
    if _compiled_for(step, (*kern, *args)):
        return
    with compiling(step, *kern, *args):
        k = type(kern)(*(np.copy(a) for a in kern))
        step(*k, *args)
        if step is grid_step:
            grid_flush(k.pend, k.Theta10)


COMPILE_TIME[0] += time.perf_counter() - _IMPORT_T0  # the import of numba and the decorations above
