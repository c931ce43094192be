"""``passive``: no active force, u = 0. The suspension is the spring K_a and damper C_a alone."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from ..numba_switch import NUMBA
from .base import RUN_PERIODS, Controller

__all__ = ["Config", "PassiveController", "build"]


@dataclass(frozen=True)
class Config:
    TYPE: ClassVar[str] = "passive"


class PassiveController(Controller):
    def __init__(self):
        self._kernel = None
        if NUMBA.wanted(RUN_PERIODS.get()):  # numba on for this run: the compiled loop may run it (law_kernels)
            from . import law_kernels

            self._kernel = law_kernels.zero()

    def compute(self, t, x, u_prev):
        return 0.0

    def compiled_kernel(self):
        """The law as a compiled kernel (``tsfnn.controllers.law_kernels.Zero``) when numba runs, else None."""
        return self._kernel


def build(config: Config, plant, control_period: float) -> PassiveController:
    return PassiveController()
