"""A force held from outside between the loop's chunks, as a compiled kernel: the Gymnasium environment's action.

Imported only when the environment runs with numba (:mod:`tsfnn.numba_switch`); it registers its kind
(:class:`Held`) with the compiled loop (``tsfnn._numba.register_kernel``).
"""

from __future__ import annotations

from collections import namedtuple

import numba
import numpy as np

from .. import _numba

#: A force held from outside (the Gymnasium environment's action): force (1,) in N, written between chunks; sig (0,).
Held = namedtuple("Held", "force sig")


def held_kernel(force) -> Held:
    """The :class:`Held` kernel of ``force``, a (1,) float64 array (N) that its owner writes."""
    return Held(force, np.zeros(0))


@numba.njit(cache=True, nogil=True)
def kernel_step(kern, t, x, u_prev):
    """The held force (N): the step the compiled loop calls."""
    return kern.force[0]


_numba.register_kernel(Held, kernel_step)
