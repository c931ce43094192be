"""Whether the compiled kernels of :mod:`tsfnn._numba` are used: the one switch, read without importing numba.

``NUMBA.available``: numba is installed (the ``speed`` extra); ``NUMBA.enabled``: the controllers that have a compiled
kernel (the T-S FNN's grid, ``hinf``) use it, and the loop may run compiled whole
around it (``tsfnn.sim``). ``TSFNN_NUMBA=0`` turns it off (the numpy paths run; the tests compare the two). numba is
imported when such a controller is built.
"""

from __future__ import annotations

import importlib.util
import os

__all__ = ["NUMBA"]


class _Flag:
    def __init__(self) -> None:
        self.available = importlib.util.find_spec("numba") is not None
        self.enabled = self.available and os.environ.get("TSFNN_NUMBA", "1") != "0"


NUMBA = _Flag()
