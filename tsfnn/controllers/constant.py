"""``constant``: a fixed force command, for step tests of the actuator and the loop."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from ..configtools import require
from ..numba_switch import NUMBA
from .base import RUN_PERIODS, Controller

__all__ = ["Config", "ConstantController", "build"]


@dataclass(frozen=True)
class Config:
    TYPE: ClassVar[str] = "constant"
    force: float = 0.0  # N, commanded from t = start
    start: float = 0.0  # s

    def validate(self) -> None:
        require(self.start >= 0, "start", f"must be >= 0, got {self.start!r}")


class ConstantController(Controller):
    def __init__(self, force: float, start: float):
        self.force, self.start = force, start
        self._kernel = None
        if NUMBA.wanted(RUN_PERIODS.get()):  # numba on for this run: the compiled loop may run it (law_kernels)
            from . import law_kernels

            self._kernel = law_kernels.constant(force, start)

    def compute(self, t, x, u_prev):
        return self.force if t >= self.start - 1e-12 else 0.0

    def compiled_kernel(self):
        """The law as a compiled kernel (``tsfnn.controllers.law_kernels.Constant``) when numba runs, else None."""
        return self._kernel


def build(config: Config, plant, control_period: float) -> ConstantController:
    return ConstantController(config.force, config.start)
