"""A discrete linear state-space law on measurements of the state, compiled with numba (``hinf``'s controller).

Imported only when such a controller is built with numba (:mod:`tsfnn.numba_switch`); it registers its kind
(:class:`Linear`) with the compiled loop (``tsfnn._numba.register_kernel``).
"""

from __future__ import annotations

from collections import namedtuple

import numba
import numpy as np

from .. import _numba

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


@numba.njit(cache=True, nogil=True)
def kernel_step(kern, t, x, u_prev):
    """:func:`linear_step` with the :class:`Linear` kernel's arrays: the step the compiled loop calls."""
    k = kern
    return linear_step(k.A, k.B, k.C, k.D, k.My, k.Md, k.xc, k.xn, k.xp, k.st, k.sig, t, x, u_prev)


_numba.register_kernel(Linear, kernel_step)
