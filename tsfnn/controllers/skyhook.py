"""``skyhook``: an ideal skyhook damper, u = -c_sky dz_s.

Karnopp's skyhook: a damper from the body to an inertial "sky", which damps the body mode without the road input
that a relative damper passes to the body. With a force actuator in parallel with the passive K_a and C_a the
total force on the body is

    m_s ddz_s = -K_a (z_s - z_u) - C_a (dz_s - dz_u) + u,      u = -c_sky dz_s                      (1)

and the loop saturates u at +-u_max. The controller needs the absolute body velocity dz_s only (x[1]).

Default c_sky = 10000 N s/m, and why
------------------------------------
On the body mode alone (wheel held, Table 1: m_s = 400 kg, K_a = 19960 N/m, C_a = 1050 N s/m) the undamped body
frequency is w_b = sqrt(K_a / m_s) = 7.06 rad/s (1.12 Hz) and the damping ratio is
zeta = (C_a + c_sky) / (2 sqrt(K_a m_s)), 2 sqrt(K_a m_s) = 5651 N s/m:

    c_sky (N s/m)      0      3000   8000   10000  12000  14000  16000
    zeta_body          0.19   0.72   1.60   1.96   2.31   2.66   3.02

A sweep on an ISO 8608 class C road at 20 m/s (20 s from rest, seeds 0, 1, 2; the MuJoCo loop at 1 kHz; Table 1),
each metric relative to passive (seed 0 / 1 / 2; ISO 2631-1 Wk-weighted RMS body acceleration, suspension travel
RMS, dynamic tire load ratio std(F_z) / (m_s + m_us) g):

    c_sky (N s/m)   Wk RMS / passive     travel RMS / passive   tire load ratio / passive   peak |u| (N)
    3000            0.83 / 0.83 / 0.83   0.68 / 0.65 / 0.66     0.94 / 0.94 / 0.95          580 / 440 / 480
    8000            0.76 / 0.75 / 0.76   0.84 / 0.74 / 0.75     0.96 / 0.96 / 0.97          910 / 680 / 650
    10000           0.74 / 0.73 / 0.73   0.88 / 0.76 / 0.78     0.97 / 0.97 / 0.97          980 / 740 / 670
    12000           0.71 / 0.70 / 0.71   0.92 / 0.79 / 0.80     0.98 / 0.98 / 0.98          1020 / 780 / 720
    16000           0.67 / 0.65 / 0.67   0.98 / 0.82 / 0.84     1.00 / 1.00 / 1.00          1090 / 860 / 820

(passive: Wk RMS 0.65 / 0.64 / 0.63 m/s^2, travel RMS 15.6 / 15.3 / 15.0 mm, tire load ratio 0.18 / 0.17 / 0.18.)

The weighted acceleration keeps falling as c_sky grows (a body held in inertial space feels nothing), so comfort
alone gives no optimum; what bounds c_sky is what the body pays for ignoring the road: the suspension travel and
the tire load variation grow back towards passive, and past them. The default is the largest c_sky of the sweep
whose travel RMS stays at most 90% of passive and whose tire load ratio stays at most passive on every seed:
c_sky = 10000 N s/m (zeta_body = 1.96, an overdamped body whose slow pole K_a / (C_a + c_sky) = 1.8 rad/s brings
an offset back in about 0.55 s), 26-27% less weighted acceleration than passive, peak force under 1000 N on
class C, a third of u_max. ``tests/test_controllers_baselines.py`` checks the improvement over passive.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..configtools import require
from ..numba_switch import NUMBA
from .base import RUN_PERIODS, Controller

__all__ = ["Config", "SkyhookController", "build"]


@dataclass(frozen=True)
class Config:
    TYPE: ClassVar[str] = "skyhook"
    c_sky: float = 10000.0  # N s/m, skyhook damping coefficient

    def validate(self) -> None:
        require(self.c_sky >= 0, "c_sky", f"must be >= 0 N s/m, got {self.c_sky!r}")


class SkyhookController(Controller):
    """u = -c_sky dz_s, eq. (1) of the module docstring."""

    def __init__(self, c_sky: float):
        self.c_sky = float(c_sky)
        self._kernel = None
        if NUMBA.wanted(RUN_PERIODS.get()):  # numba on for this run: the compiled loop may run it (law_kernels)
            from . import law_kernels

            self._kernel = law_kernels.skyhook(self.c_sky)

    def compute(self, t: float, x: np.ndarray, u_prev: float) -> float:
        return -self.c_sky * float(x[1])

    def compiled_kernel(self):
        """The law as a compiled kernel (``tsfnn.controllers.law_kernels.Skyhook``) when numba runs, else None."""
        return self._kernel


def build(config: Config, plant, control_period: float) -> SkyhookController:
    return SkyhookController(config.c_sky)
