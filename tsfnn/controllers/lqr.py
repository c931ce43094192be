"""``lqr``: continuous-time LQR on the nominal plant of eq. (4), with Bryson-scaled performance outputs.

Design model: eq. (4) of :mod:`tsfnn.linear_model` on the *nominal* PlantConfig, x = [z_s, dz_s, z_u, dz_u] the
deviation from static equilibrium, the road w = [z_r, dz_r] treated as an unmeasured disturbance (set to zero in
the design: the state feedback does not see the road):

    dx/dt = A x + B u (+ E w)

Performance outputs, each divided by its largest acceptable value (Bryson's rule), z = C x + D u:

    z_1 = ddz_s / a_max       = (A[1, :] x + B[1] u) / a_max     body acceleration: depends on u, so D_1 = B[1] / a_max
    z_2 = (z_s - z_u) / travel_max                               suspension travel
    z_3 = z_u / tire_max                                         tire deflection z_u - z_r with the road at zero
    z_4 = u / force_max                                          actuator force

    C = [A[1, :] / a_max; [1, 0, -1, 0] / travel_max; [0, 0, 1, 0] / tire_max; 0]
    D = [B[1] / a_max; 0; 0; 1 / force_max]

Cost J = int_0^inf z^T z dt = int_0^inf (x^T Q x + 2 x^T N u + u^T R u) dt with

    Q = C^T C,   N = C^T D,   R = D^T D                                                            (4 x 4, 4 x 1, 1 x 1)

(the weight W = diag(1 / max^2) is folded into C and D). The body-acceleration row makes N non-zero and adds
B[1]^2 / a_max^2 to R: dropping them would design against a different cost than the one the acceleration weight
asks for. The algebraic Riccati equation with the cross term,

    A^T P + P A - (P B + N) R^-1 (B^T P + N^T) + Q = 0,

is solved by ``scipy.linalg.solve_continuous_are(A, B, Q, R, s=N)``, and the control law is

    u = -K x,   K = R^-1 (B^T P + N^T)                                                             (1 x 4)

with the optimal cost from x0 (no road, no saturation) J* = x0^T P x0. The loop saturates u at +-u_max; the test
suite checks J* against the cost integrated along a MuJoCo run that stays inside the limit.

Defaults (max acceptable values, SI): a_max = 1.0 m/s^2 (ISO 2631-1 Annex C reads 0.5-1 m/s^2 weighted as "fairly
uncomfortable" and 0.8-1.6 m/s^2 as "uncomfortable"; the design penalises the unweighted acceleration), travel_max =
0.05 m (a typical +-5 cm rattle space of a passenger car suspension), tire_max = 0.0123 m (half the static tire
deflection (m_s + m_us) g / K_t = 24.6 mm of Table 1, i.e. a dynamic load of half the static load),
force_max = 3000 N (the actuator limit of the paper). ``r_extra`` (1/N^2) adds to R, for a pure effort penalty
beyond Bryson's.

Measured with the defaults on Table 1: K = [-11603 N/m, 1451 N s/m, 16120 N/m, 950 N s/m], closed-loop poles
-20.1 +- 63.8j (wheel hop) and -3.06 +- 3.33j (body). The body row of A - BK reads -8357 z_s + 3840 z_u for the
springs: the force cancels most of K_a and hangs the body on an absolute spring (it feeds back z_s, a deviation
from the static position, which a car would have to estimate). From x0 = 0.02 each on a flat road the MuJoCo cost
is 0.48% above x0^T P x0 (the 1 kHz zero-order hold). On ISO 8608 class C at 20 m/s (20 s, seed 0) the Wk RMS body
acceleration is 0.085 m/s^2 against passive 0.65, the travel RMS 14.6 mm against 15.6, the dynamic tire load ratio
0.195 against 0.180 (9% worse road holding: the price of the acceleration weight), peak |u| 1430 N.

Whole vehicle (``design = "vehicle"`` on a half or full car; :func:`design_vehicle`): the same cost summed over the
corners, on the vehicle's whole linear model x = [q, dq] (tsfnn.vehicles): for each corner c the body acceleration
above it ddz_s_c = J_s,c ddq / a_max (ddq = A_q x + B_q u, the acceleration rows of A and B), the travel J_a,c q /
travel_max, the tire deflection z_u_c / tire_max, and u_c / force_max; one gain K (n_corners x 2 n) on the whole
state, so that each actuator acts on every mode (heave, pitch, roll) rather than on its corner's view of them.
``design = "corner"`` (the default) designs each corner's quarter car apart (tsfnn.controllers.base.PerCorner). On
a car whose corners are uncoupled (half car with I_yy = m a b, the dynamic index 1) both are the same law: the
test suite checks that, and the Riccati residual of the whole design.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
import scipy.linalg

from ..configtools import require
from ..linear_model import plant_matrices
from ..numba_switch import NUMBA
from .base import RUN_PERIODS, Controller

__all__ = ["Config", "LQRController", "LQRDesign", "design", "design_vehicle", "build", "build_vehicle"]


@dataclass(frozen=True)
class Config:
    TYPE: ClassVar[str] = "lqr"
    a_max: float = 1.0  # m/s^2, largest acceptable body acceleration
    travel_max: float = 0.05  # m, largest acceptable suspension travel z_s - z_u
    tire_max: float = 0.0123  # m, largest acceptable tire deflection (half the static one of Table 1)
    force_max: float = 3000.0  # N, largest acceptable actuator force
    r_extra: float = 0.0  # 1/N^2, added to R
    design: Literal["corner", "vehicle"] = "corner"  # a half or full car: each corner apart, or the whole vehicle

    def validate(self) -> None:
        for name in ("a_max", "travel_max", "tire_max", "force_max"):
            value = getattr(self, name)
            require(value > 0, name, f"must be > 0, got {value!r}")
        require(self.r_extra >= 0, "r_extra", f"must be >= 0, got {self.r_extra!r}")

    def resolved_keys(self) -> tuple[str, ...]:
        """Every key; ``design`` only when it is "vehicle" (a per-corner or quarter-car design reads as before)."""
        keys = ("a_max", "travel_max", "tire_max", "force_max", "r_extra")
        return keys + (("design",) if self.design != "corner" else ())


@dataclass(frozen=True)
class LQRDesign:
    """The matrices of the design (module docstring), all float arrays."""

    A: np.ndarray  # (4, 4) nominal eq. (4)
    B: np.ndarray  # (4, 1)
    C: np.ndarray  # (4, 4) scaled performance outputs
    D: np.ndarray  # (4, 1)
    Q: np.ndarray  # (4, 4) = C^T C
    N: np.ndarray  # (4, 1) = C^T D
    R: np.ndarray  # (1, 1) = D^T D + r_extra
    P: np.ndarray  # (4, 4) Riccati solution
    K: np.ndarray  # (4,)   u = -K x

    @property
    def closed_loop(self) -> np.ndarray:
        """A - B K, (4, 4) (or the whole vehicle's)."""
        return self.A - self.B @ np.atleast_2d(self.K)

    def cost(self, x0) -> float:
        """Optimal cost x0^T P x0 from x0 (no road, no saturation)."""
        x0 = np.asarray(x0, dtype=float)
        return float(x0 @ self.P @ x0)


def design(config: Config, plant) -> LQRDesign:
    """Solve the LQR of the module docstring on the nominal ``plant`` (a PlantConfig)."""
    A, b, _ = plant_matrices(plant)
    B = b[:, None]  # (4, 1)
    C = np.vstack(
        [
            A[1, :] / config.a_max,
            np.array([1.0, 0.0, -1.0, 0.0]) / config.travel_max,
            np.array([0.0, 0.0, 1.0, 0.0]) / config.tire_max,
            np.zeros(4),
        ]
    )  # (4, 4)
    D = np.array([[b[1] / config.a_max], [0.0], [0.0], [1.0 / config.force_max]])  # (4, 1)
    Q, N, R, P, K = _riccati(A, B, C, D, config.r_extra)
    return LQRDesign(A=A, B=B, C=C, D=D, Q=Q, N=N, R=R, P=P, K=K.ravel())  # K (4,)


def _riccati(A, B, C, D, r_extra: float) -> tuple[np.ndarray, ...]:
    """Q, N, R, P, K of the cost int z^T z with z = C x + D u (module docstring)."""
    Q = C.T @ C
    N = C.T @ D
    R = D.T @ D + r_extra * np.eye(B.shape[1])
    P = scipy.linalg.solve_continuous_are(A, B, Q, R, s=N)
    K = np.linalg.solve(R, B.T @ P + N.T)
    return Q, N, R, P, K


def design_vehicle(config: Config, vehicle) -> LQRDesign:
    """The whole-vehicle LQR (module docstring) on ``vehicle``'s nominal linear model: ``vehicle.linear_model()``
    and its corner maps ``J_s``, ``J_a``, ``J_u`` (n_corners x n over q; tsfnn.vehicles). K is (n_corners, 2 n)."""
    A, B, _ = vehicle.linear_model()
    n = A.shape[0] // 2
    J_s, J_a, J_u = vehicle.J_s, vehicle.J_a, vehicle.J_u
    zeros = np.zeros_like(J_a)
    n_c = B.shape[1]
    C = np.vstack(
        [
            J_s @ A[n:] / config.a_max,
            np.hstack([J_a, zeros]) / config.travel_max,
            np.hstack([J_u, zeros]) / config.tire_max,
            np.zeros((n_c, 2 * n)),
        ]
    )
    D = np.vstack([J_s @ B[n:] / config.a_max, np.zeros((2 * n_c, n_c)), np.eye(n_c) / config.force_max])
    Q, N, R, P, K = _riccati(A, B, C, D, config.r_extra)
    return LQRDesign(A=A, B=B, C=C, D=D, Q=Q, N=N, R=R, P=P, K=K)


class LQRController(Controller):
    """u = -K x (one force, or one per actuator for a whole-vehicle design)."""

    def __init__(self, lqr: LQRDesign):
        self.design = lqr
        self.K = lqr.K
        self.P = lqr.P
        self.whole = lqr.K.ndim == 2
        self._kernel = None
        if not self.whole and NUMBA.wanted(RUN_PERIODS.get()):  # numba on for this run (tsfnn.numba_switch)
            from . import law_kernels

            self._kernel = law_kernels.gain(self.K)
            self.compute = self._bound = functools.partial(law_kernels.gain_step, self._kernel.K)

    def compute(self, t: float, x: np.ndarray, u_prev: float):
        if self.whole:
            return -(self.K @ x)
        return -float(self.K @ x)

    def compiled_kernel(self):
        """The law's gain (``tsfnn.controllers.law_kernels.Gain``) when ``compute`` is its compiled step, else None."""
        return self._kernel if self._kernel is not None and self.compute is self._bound else None


def build(config: Config, plant, control_period: float) -> LQRController:
    return LQRController(design(config, plant))


def build_vehicle(config: Config, vehicle, control_period: float) -> LQRController:
    """The whole-vehicle design on a half or full car (``design = "vehicle"``), given the plant itself."""
    return LQRController(design_vehicle(config, vehicle))
