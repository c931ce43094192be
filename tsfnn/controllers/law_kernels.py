"""The closed-form laws (``passive``, ``skyhook``, ``constant``, ``lqr``) as compiled kernels, so that their runs
take the compiled loop and share packs (:mod:`tsfnn.pack`).

Imported only when such a controller is built with numba (:mod:`tsfnn.numba_switch`); it registers its kinds with
the compiled loop (``tsfnn._numba.register_kernel``). Each step is the controller's ``compute`` written with the
same operations in the same order, so the compiled rows are the Python loop's bit for bit; the LQR's ``compute``
is the compiled :func:`gain_step` itself when numba runs (numpy's ``K @ x`` may sum in another order).
"""

from __future__ import annotations

from collections import namedtuple

import numba
import numpy as np

from .. import _numba
from ..numba_switch import NUMBA
from .base import RUN_PERIODS

#: u = 0 (``passive``); sig (0,).
Zero = namedtuple("Zero", "sig")
#: u = -c dz_s with c (1,) in N s/m (``skyhook``); sig (0,).
Skyhook = namedtuple("Skyhook", "c sig")
#: u = force for t >= start - 1e-12 s, else 0, with p = [force (N), start (s)] (``constant``); sig (0,).
Constant = namedtuple("Constant", "p sig")
#: u = -(K x) with K (4,), the sum from the first term (``lqr`` on one corner); sig (0,).
Gain = namedtuple("Gain", "K sig")

_NO_SIGNALS = np.zeros(0)


def wanted() -> bool:
    """Whether a controller built now offers its kernel: numba is on for a run of this length
    (``tsfnn.numba_switch.NUMBA.wanted``)."""
    return NUMBA.wanted(RUN_PERIODS.get())


def zero() -> Zero:
    return Zero(_NO_SIGNALS.copy())


def skyhook(c_sky: float) -> Skyhook:
    return Skyhook(np.array([float(c_sky)]), _NO_SIGNALS.copy())


def constant(force: float, start: float) -> Constant:
    return Constant(np.array([float(force), float(start)]), _NO_SIGNALS.copy())


def gain(K) -> Gain:
    return Gain(np.ascontiguousarray(K, dtype=np.float64).reshape(-1), _NO_SIGNALS.copy())


@numba.njit(cache=True, nogil=True)
def zero_step(kern, t, x, u_prev):
    return 0.0


@numba.njit(cache=True, nogil=True)
def skyhook_step(kern, t, x, u_prev):
    return -kern.c[0] * x[1]


@numba.njit(cache=True, nogil=True)
def constant_step(kern, t, x, u_prev):
    return kern.p[0] if t >= kern.p[1] - 1e-12 else 0.0


@numba.njit(cache=True, nogil=True)
def gain_step(K, t, x, u_prev):
    """-(K x), summed from K[0] x[0] on: the LQR's ``compute`` with numba (its K bound)."""
    u = 0.0
    for j in range(K.size):
        u += K[j] * x[j]
    return -u


@numba.njit(cache=True, nogil=True)
def gain_kernel_step(kern, t, x, u_prev):
    return gain_step(kern.K, t, x, u_prev)


for _kind, _step in ((Zero, zero_step), (Skyhook, skyhook_step), (Constant, constant_step), (Gain, gain_kernel_step)):
    _numba.register_kernel(_kind, _step)
