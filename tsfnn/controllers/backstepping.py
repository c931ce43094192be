"""``backstepping``: the paper's baseline [1], the nonlinear backstepping design of Lin and Kanellakopoulos.

J.-S. Lin and I. Kanellakopoulos, "Nonlinear Design of Active Suspensions", IEEE Control Systems 17(3), 1997
(reference [5] of the paper; its [1], Ting and Lin 2004, uses the same suspension design). Their idea: the body
should follow a *filtered* wheel position, through a nonlinear filter whose bandwidth grows with the suspension
travel. With small travel the bandwidth is low, the body ignores the road (a soft suspension, ride comfort); as the
travel approaches its limit the bandwidth rises, the body follows the wheel and the travel shrinks (a stiff
suspension, rattle space). The body is then backstepped onto the filter's output.

Readings taken (the original is not at hand in full; these are documented choices, not quotations)
------------------------------------------------------------------------------------------------------
- Force input. The original designs through the hydraulic actuator's pressure and spool dynamics; the paper (and
  the MuJoCo model) has a force actuator, so the backstepping stops at the force: two steps instead of four.
- Nominal plant. The controller cancels the nominal K_a and C_a; it does not know of the fault.
- Bandwidth function. Even, smooth, increasing in |travel| and *bounded* (the loop is sampled at 1 kHz, an
  unbounded bandwidth would be a sampled-data instability):

      eps(y) = eps_min + (eps_max - eps_min) s^4 / (1 + s^4),   s = y / travel_ref,   y = z_s - z_u    (1)

  eps(0) = eps_min, eps(+-travel_ref) = (eps_min + eps_max) / 2, eps -> eps_max for |y| >> travel_ref. The quartic
  keeps eps flat (soft) for small travel and switches over within about a factor of two of travel_ref.
- Filter initial state z_f(0) = z_s(0): the body starts on its reference, as the original's filter state would
  after a long smooth ride; the initial error is then in the body velocity only.

Equations (x = [x1, x2, x3, x4] = [z_s, dz_s, z_u, dz_u], y = x1 - x3, nominal K_a, C_a, m_s)
---------------------------------------------------------------------------------------------
Body, eq. (1) of the paper:  m_s dx2/dt = -K_a y - C_a (x2 - x4) + u.

Filter (reference for the body):

    dz_f/dt = f(x1, x3, z_f) = -eps(y) (z_f - x3)                                                  (2)

Step 1. Error z1 = x1 - z_f, virtual control for x2: alpha1 = f - c1 z1, and z2 = x2 - alpha1. Then

    dz1/dt = x2 - f = z2 - c1 z1.

Step 2. alpha1 depends on (x1, x3, z_f) only, so its derivative needs no acceleration:

    df/dt      = -eps'(y) (x2 - x4) (z_f - x3) - eps(y) (f - x4)
    dalpha1/dt = df/dt - c1 (x2 - f)
    eps'(y)    = (eps_max - eps_min) 4 s^3 / (travel_ref (1 + s^4)^2)

and m_s dz2/dt = -K_a y - C_a (x2 - x4) + u - m_s dalpha1/dt. The control law

    u = K_a y + C_a (x2 - x4) + m_s (dalpha1/dt - z1 - c2 z2)                                      (3)

gives the error system dz1/dt = -c1 z1 + z2, dz2/dt = -z1 - c2 z2, and with V = (z1^2 + z2^2) / 2,
dV/dt = -c1 z1^2 - c2 z2^2 < 0: the body converges exponentially to the filter's output whatever the road (the
road enters the wheel equation only), as long as the plant is the nominal one and u is not saturated. The error
poles are the roots of s^2 + (c1 + c2) s + c1 c2 + 1, -c +- j for c1 = c2 = c. The rest of the motion is the
filter and the wheel, which then sits on its tire (K_t, C_t) with the body's reaction m_s d^2x1/dt^2: stable.

Gains (defaults) and why
------------------------
- eps_min = 1.0 rad/s: with small travel the body follows a 0.16 Hz low-pass of the wheel, far below the 1.1 Hz
  passive body mode, below the 4-8 Hz band where ISO 2631-1's Wk is largest.
- eps_max = 20.0 rad/s (3.2 Hz): near the travel limit the body follows the wheel up to about the passive body
  frequency times three; higher is a stiffer "bump stop" and more force.
- travel_ref = 0.05 m: the +-5 cm rattle space also used by the LQR's Bryson scaling.
- c1 = c2 = 30 rad/s: error poles at -30 +- 1j, faster than the fastest filter (eps_max = 20) so that the body does
  follow it, slower than the wheel-hop mode (sqrt(K_t / m_us) = 66 rad/s) and 1/33 of the 1 kHz control rate so
  that the zero-order hold costs little (the discrete error poles exp(-0.03) are well inside the unit circle).

Discretisation: at each control call the filter is advanced over the control period with the exact solution of
(2) for eps and x3 frozen at the current measurement, z_f <- x3 + (z_f - x3) exp(-eps(y) dt_c), then (3) is
evaluated.

Measured (defaults, Table 1): on the nominal plant with the rock and the pothole and no saturation the body-filter
error stays below 1e-5 m through the road features (2.3 cm of travel) and decays to 3e-8 m after, the sampling
residual. On the paper scenario (faults x50 at 10.05 s, +-3000 N) the loop does not diverge; it saturates 0.6% of
the time (commands up to 24.7 kN right after the pothole, where the x50 spring it does not know of pushes back),
peak |F_z - (m_s + m_us) g| after 10 s is 5.5e4 N (passive: 5.5e4 N too: the x50 tire on the pothole sets it),
|F_z - static| over 17-19 s is 1e-4 N and the total variation of u over 10-20 s is 3700 N/s. On ISO 8608 class C at
20 m/s (seed 0) the Wk RMS body acceleration is 0.49 m/s^2 against passive 0.65.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..configtools import require
from .base import Controller

__all__ = ["Config", "BacksteppingController", "build", "bandwidth"]


@dataclass(frozen=True)
class Config:
    TYPE: ClassVar[str] = "backstepping"
    eps_min: float = 1.0  # rad/s, filter bandwidth at zero travel
    eps_max: float = 20.0  # rad/s, filter bandwidth for travel >> travel_ref
    travel_ref: float = 0.05  # m, travel at which the bandwidth is half-way
    c1: float = 30.0  # 1/s, step-1 gain (body position error)
    c2: float = 30.0  # 1/s, step-2 gain (body velocity error)

    def validate(self) -> None:
        for name in ("eps_min", "travel_ref", "c1", "c2"):
            value = getattr(self, name)
            require(value > 0, name, f"must be > 0, got {value!r}")
        require(
            self.eps_max >= self.eps_min,
            "eps_max",
            f"must be >= eps_min = {self.eps_min!r} rad/s, got {self.eps_max!r}",
        )


def bandwidth(y: float, eps_min: float, eps_max: float, travel_ref: float) -> tuple[float, float]:
    """(eps(y), d eps / dy) of eq. (1), rad/s and rad/(s m)."""
    s = y / travel_ref
    s3 = s * s * s
    s4 = s3 * s
    den = 1.0 + s4
    eps = eps_min + (eps_max - eps_min) * s4 / den
    deps = (eps_max - eps_min) * 4.0 * s3 / (travel_ref * den * den)
    return eps, deps


class BacksteppingController(Controller):
    """Eqs. (1)-(3) of the module docstring on the nominal plant."""

    signal_names = ("z_f", "e_1", "eps")

    def __init__(self, config: Config, plant, control_period: float):
        self.cfg = config
        self.m_s = float(plant.m_s)
        self.K_a = float(plant.K_a)
        self.C_a = float(plant.C_a)
        self.dt = float(control_period)
        self.reset()

    def reset(self) -> None:
        self.z_f = math.nan  # set from the first state
        self._sig = np.zeros(3)

    def compute(self, t: float, x: np.ndarray, u_prev: float) -> float:
        c = self.cfg
        x1, x2, x3, x4 = float(x[0]), float(x[1]), float(x[2]), float(x[3])
        y = x1 - x3
        eps, deps = bandwidth(y, c.eps_min, c.eps_max, c.travel_ref)
        if self.z_f != self.z_f:  # first call: the body starts on its reference
            self.z_f = x1
        else:
            self.z_f = x3 + (self.z_f - x3) * math.exp(-eps * self.dt)
        z_f = self.z_f
        f = -eps * (z_f - x3)  # dz_f/dt, eq. (2)
        z1 = x1 - z_f
        alpha1 = f - c.c1 * z1
        z2 = x2 - alpha1
        df = -deps * (x2 - x4) * (z_f - x3) - eps * (f - x4)
        dalpha1 = df - c.c1 * (x2 - f)
        u = self.K_a * y + self.C_a * (x2 - x4) + self.m_s * (dalpha1 - z1 - c.c2 * z2)  # eq. (3)
        self._sig = np.array([z_f, z1, eps])
        return u

    def signals(self) -> np.ndarray:
        return self._sig.copy()


def build(config: Config, plant, control_period: float) -> BacksteppingController:
    return BacksteppingController(config, plant, control_period)
