"""Whether the compiled kernels of :mod:`tsfnn._numba` are used: the one switch, read without importing numba.

``NUMBA.available``: numba is installed (the ``speed`` extra). The controllers that have a compiled kernel (the T-S
FNN's grid, ``hinf``) ask ``NUMBA.wanted(run_periods)`` when they are built, and the loop may then run compiled whole
around the kernel (``tsfnn.sim``). ``TSFNN_NUMBA`` chooses:

- ``0``: never (the numpy paths run; the tests compare the two);
- ``1``: always (the test suite sets it: every run of the tests takes the compiled paths where numba is installed);
- unset (the default): for a controller built outside a run, and for a run of at least :data:`NUMBA_MIN_PERIODS`
  control periods (``tsfnn.controllers.base.RUN_PERIODS``); a shorter run takes the numpy path and never imports
  numba. The choice depends on the run's config alone, never on what the process loaded before, so a run gives the
  same numbers in a batch and alone. The two paths agree to rounding (tests/test_speed_equivalence.py).

numba is imported when such a controller is built with it.
"""

from __future__ import annotations

import importlib.util
import os

__all__ = ["NUMBA", "NUMBA_MIN_PERIODS"]

#: The shortest run, in control periods, whose controllers use numba when ``TSFNN_NUMBA`` is unset. numba's start-up
#: (its import, the scipy BLAS it loads, the cached kernels: about 0.9 s per process on the 2-core machine,
#: benchmarks/startup.py) is then at most about four times what the T-S FNN's numpy path costs more over the run
#: (about 40 us per control period: 4.45x against 1.54x the bare loop, docs/speed.md). Shorter runs are checks and
#: smoke runs, which the numpy path finishes sooner; longer ones are the experiments and sweeps numba is for.
NUMBA_MIN_PERIODS = 5000


class _Flag:
    def __init__(self) -> None:
        self.available = importlib.util.find_spec("numba") is not None
        mode = os.environ.get("TSFNN_NUMBA", "")
        self.enabled = self.available and mode != "0"
        self.forced = self.enabled and mode == "1"

    def wanted(self, run_periods: int | None) -> bool:
        """Whether a controller built for a run of ``run_periods`` control periods (None: outside a run) uses its
        compiled kernel."""
        return self.enabled and (self.forced or run_periods is None or run_periods >= NUMBA_MIN_PERIODS)


NUMBA = _Flag()
