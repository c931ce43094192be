"""``tsfnn``: the paper's robust adaptive T-S fuzzy-neural controller, eqs. (7)-(21) and its design algorithm.

Every control period dt_c, from the state x = [z_s, dz_s, z_u, dz_u] (m, m/s, m, m/s) and the force applied over
the last period u_prev (N):

    x_xi    = x - xbar = (1 - t1) x                              critical point xbar = t1 x (Definition 1, eq. 6)
    z       = [x_xi1, x_xi2, x_xi3, x_xi4, u_prev]               antecedent inputs (Assumption 1, eq. 10)
    w       = normalised firing strengths of the rules           eq. (9), tsfnn.controllers.fuzzy_neural.fuzzy
    A_hat   = sum_i w_i A_i                                      eq. (12), (4, 4)
    e       = x - r                                              r constant (``reference``), so dr/dt = 0
    e_Delta = e^T Gamma,  Lambda^T Gamma + Gamma Lambda = -Q     eq. (20), Lemma 1; Lambda = -diag(lambda), eq. (14)
    u_s,j   = k_j sat(e_Delta,j / gamma_j)                       eq. (19) with the boundary layer of design step 2
    u       = (B^T B)^-1 B^T (-A_hat x_xi + dr/dt + Lambda e - u_s)                                  eq. (17)
    A_i    += dt_c eta w_i e x_xi^T        (Gamma e with ``update_with_gamma``)    eq. (21), explicit Euler

The force u is returned before saturation (``u_ls``); the loop saturates it at +-u_max. The force of this period
uses A_i before this period's update. Initial A_i = 0: the model is identified on line (docs/design.md).

Readings of the paper's gaps (docs/design.md, "The controller"), each taken where the code is:

- B = [0, 1/m_s, 0, -1/m_us] from eq. (4) (``b_sign = "physical"``); eq. (6) prints +1/m_us (``"paper"``). With the
  paper's sign the Lambda e term feeds the wheel velocity back with the wrong sign (a negative damper).
- [B B]^-1 B^T of eqs. (15)-(17) is read (B^T B)^-1 B^T. B is 4x1, so B B^+ is a rank-1 projection, not I: the
  error dynamics (18) hold only in the direction of B, and the proof's (24)-(28) assume B B^+ = I. The force only
  sees rows 2 and 4 of -A_hat x_xi + Lambda e - u_s (B^+ is zero in rows 1 and 3); the positions z_s, z_u enter u
  only through columns 1 and 3 of those rows of A_hat (Lambda and Gamma are diagonal), so with A_hat near zero the
  law is feedback of the velocities alone.
- Step 2's boundary layer: u_s,j = k_j e_Delta,j / gamma_j for |e_Delta,j| <= gamma_j (the paper's "<"; at
  equality both branches give +-k_j, so the law is continuous), k_j sign(e_Delta,j) outside. gamma_j = 0 is the
  discontinuous eq. (19), with sign(0) = 0.
- Update law and Lyapunov function: with V of eq. (22), which weights the parameter error by Gamma,
  (1/2 eta) sum_i tr(Atilde_i^T Gamma Atilde_i), eq. (21) as printed (no Gamma) makes the adaptation terms of
  dV/dt cancel exactly, for any Gamma. ``update_with_gamma`` (A_i += dt_c eta w_i Gamma e x_xi^T) is the law that
  cancels them for the unweighted V = 1/2 e^T Gamma e + (1/2 eta) sum_i tr(Atilde_i^T Atilde_i). With Lambda and Q
  diagonal and equal, Gamma = Q / (2 lambda) I is a multiple of I and the two laws differ only by a factor in eta
  (5 with the paper's values). tests/test_controller_tsfnn.py checks all four combinations.
- The antecedent input u is the force applied over the last period (after saturation); its fuzzy sets span the
  same default range as the states', [-10000, 10000].

``update = "identification"`` (default ``"paper"``: eq. (21) above) keeps the rules, the memberships, eq. (17) and
the compensator, and drives the consequents by the identification error of a series-parallel model instead of
eq. (21) (:mod:`.identification`: what is identified, how dx/dt is obtained, how it forgets). Every control period:

    y, phi  = (x - x_prev) / dt_c - B u_prev,  (x_prev + x) / 2       the last period's one-period regression
    A_fit   = least squares of y = A phi over the last N periods      None while the window does not determine A
    A_i    += A_fit - sum_j w_j A_j   for every rule i                (when A_fit is not None)
    u       = eq. (17) with A_hat = sum_i w_i A_i                      = A_fit, since sum_i w_i = 1

Every rule takes the same correction, so the consequents stay equal (they start at 0) and sum_i w_i A_i is the
identified A whatever the firing: for the linear eq. (4) the virtual linear system of eq. (6) has one A for every
state. (A split in proportion to the firing, w_i / ||w||^2, gives the same A_hat at this period's firing but leaves
the consequents unequal, so that the next period's model depends on the force through the memberships: measured on
the paper run, 0.0106 instead of 0.0100 at 20 s.) ``eta`` and ``update_with_gamma`` are not used. The force uses the
model identified from the periods up to now (A_i after this period's update). numpy only, no compiled path
(its cost: docs/robustness.md).

The TOML key ``lambda`` is a Python keyword: the field is ``lambda_`` (also ``config.lam``), with the TOML key in its
metadata (``tsfnn.configtools.from_mapping`` reads it).

Implementations, chosen once when the controller is built (``backend``), all of the same law and equal to rounding
(tests/test_speed_equivalence.py, tests/test_controller_tsfnn.py):

- ``reference`` (``implementation = "reference"``): :meth:`TSFNNController._compute_reference`, the equations
  above written out rule by rule; the oracle of the others;
- ``numpy``: the grid in its Kronecker form with deferred rank-1 updates (:meth:`~TSFNNController._compute_grid`),
  or the 5 diagonal rules densely (:meth:`~TSFNNController._compute_dense`);
- ``numba``: the grid's compiled kernel (:func:`.kernel.grid_step`), used for the grid when numba is installed
  and the run is long enough to be worth its start-up (``tsfnn.numba_switch``: ``TSFNN_NUMBA``, ``NUMBA_MIN_PERIODS``);
  with Gaussian sets the loop may run it compiled whole (:meth:`compiled_kernel`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, ClassVar, Literal

import numpy as np

from ... import numba_switch
from ...configtools import ConfigError, require
from ...linear_model import A_HAT_SIGNALS, input_matrix
from ..base import RUN_PERIODS, Controller
from .fuzzy import DEFAULT_RANGE, N_INPUTS, N_TERMS, Partition, RuleBase
from .identification import WindowLeastSquares, one_period_regression

__all__ = [
    "Config",
    "TSFNNController",
    "build",
    "SIGNAL_NAMES",
    "lambda_matrix",
    "q_matrix",
    "lyapunov_matrix",
    "pseudo_inverse",
    "compensator",
]

#: ``signal_names`` of the controller, in order: the identified model sum_i w_i A_i (row-major, the one this
#: period's force used, before this period's update), ||e|| (m and m/s mixed), e_Delta = e^T Gamma, the
#: compensator u_s of eq. (19) (units of dx/dt), the force before saturation u_ls (N) and the strongest normalised
#: firing strength w_max (1).
SIGNAL_NAMES = (
    A_HAT_SIGNALS
    + ("e_norm",)
    + tuple(f"e_delta_{j}" for j in range(1, 5))
    + tuple(f"u_s_{j}" for j in range(1, 5))
    + ("u_ls", "w_max")
)
_I_E_NORM = 16
_S_E_DELTA = slice(17, 21)
_S_U_S = slice(21, 25)
_I_U_LS = 25
_I_W_MAX = 26


# --------------------------------------------------------------------------------------------- config


def _freeze(value: Any) -> Any:
    """Lists (from TOML) as tuples, recursively, so that a config is immutable and hashable."""
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(v) for v in value)
    return value


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _vector4(value: Any, key: str) -> np.ndarray:
    """A scalar (the same for all four) or four numbers, as (4,)."""
    if _number(value):
        return np.full(4, float(value))
    if isinstance(value, (list, tuple)) and len(value) == 4 and all(_number(v) for v in value):
        return np.array(value, dtype=float)
    raise ConfigError(key, f"must be a finite number or 4 finite numbers, got {value!r}")


def _matrix4(value: Any, key: str) -> np.ndarray:
    """A scalar (times I), four diagonal values, or a 4x4 nested array, as (4, 4)."""
    if _number(value) or (isinstance(value, (list, tuple)) and len(value) == 4 and all(_number(v) for v in value)):
        return np.diag(_vector4(value, key))
    if (
        isinstance(value, (list, tuple))
        and len(value) == 4
        and all(isinstance(row, (list, tuple)) and len(row) == 4 and all(_number(v) for v in row) for row in value)
    ):
        return np.array(value, dtype=float)
    raise ConfigError(key, f"must be a number, 4 diagonal values or a 4x4 array of finite numbers, got {value!r}")


def _ranges(value: Any, key: str) -> np.ndarray:
    """One [lo, hi] pair for every antecedent input, or one pair per input, as (N_INPUTS, 2)."""
    pair = lambda p: isinstance(p, (list, tuple)) and len(p) == 2 and all(_number(v) for v in p)  # noqa: E731
    if pair(value):
        r = np.tile(np.array(value, dtype=float), (N_INPUTS, 1))
    elif isinstance(value, (list, tuple)) and len(value) == N_INPUTS and all(pair(p) for p in value):
        r = np.array(value, dtype=float)
    else:
        raise ConfigError(key, f"must be one [lo, hi] pair or {N_INPUTS} pairs (x_xi1..4, u), got {value!r}")
    bad = [i for i in range(N_INPUTS) if not r[i, 0] < r[i, 1]]
    require(not bad, key, f"every range needs lo < hi; not so for input {bad[0] + 1 if bad else ''}: {r.tolist()}")
    return r


@dataclasses.dataclass(frozen=True)
class Config:
    """``[controller] type = "tsfnn"``. Defaults: the paper's values (Section 3) or docs/design.md's readings.

    ``lambda``, ``k`` and ``gamma`` take a scalar (the same for the four states) or four values; ``Q`` a scalar
    (times I), four diagonal values or a 4x4 array; ``ranges`` one [lo, hi] pair for all five antecedent inputs or
    five pairs (x_xi1 m, x_xi2 m/s, x_xi3 m, x_xi4 m/s, u N).
    """

    TYPE: ClassVar[str] = "tsfnn"
    eta: float = 0.001  # eta_1 of eq. (21), learning rate; >= 0 (0 switches adaptation off, for ablation)
    # 1/s, Lambda = -diag(lambda) of eq. (14); every lambda > 0 (Hurwitz). TOML key: lambda (a Python keyword)
    lambda_: Any = dataclasses.field(default=2.0, metadata={"key": "lambda"})
    Q: Any = 20.0  # Q of Lemma 1, symmetric positive definite
    # k and gamma are not in the paper; chosen by the sweep of docs/tsfnn_gains.md (benchmarks/gain_sweep.py):
    # linear gain k/gamma = 1, 400x inside the 1 ms sampled-data limit k/gamma ~ 400, no actuator saturation.
    k: Any = 10.0  # compensator gains of eq. (19), units of dx/dt (m/s, m/s^2, m/s, m/s^2); >= 0
    gamma: Any = 10.0  # boundary-layer widths of design step 2, units of e_Delta = e^T Gamma; >= 0 (0: eq. (19))
    t1: float = 0.5  # critical point xbar = t1 x, 0 < t1 < 1 (Definition 1)
    rules: Literal["grid", "diagonal"] = "grid"  # h = 5^5 = 3125 or 5 rules (tsfnn.controllers.fuzzy_neural.fuzzy)
    membership: Literal["gaussian", "triangular"] = "gaussian"
    ranges: Any = DEFAULT_RANGE  # fuzzy-set ranges of x_xi1..4 (m, m/s) and u (N)
    update_with_gamma: bool = False  # eq. (21) as printed (False) or with Gamma e (True)
    b_sign: Literal["physical", "paper"] = "physical"  # sign of B's 1/m_us, see tsfnn.linear_model.B_SIGNS
    reference: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # r: m, m/s, m, m/s (constant)
    implementation: Literal["fast", "reference"] = "fast"  # "reference": the plain product over rules, for tests
    update: Literal["paper", "identification"] = "paper"  # the consequents' update: eq. (21), or A identified
    ident_window_periods: int = 20  # update = "identification": least-squares window, control periods (>= 4)
    ident_max_condition: float = 1e6  # update = "identification": largest condition number of a fit taken (>= 1)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # TOML arrays as tuples: a config is immutable and hashable
            object.__setattr__(self, f.name, _freeze(getattr(self, f.name)))

    @property
    def lam(self) -> Any:
        """The ``lambda`` field (TOML key ``lambda``, a Python keyword)."""
        return self.lambda_

    def validate(self) -> None:
        require(_number(self.eta) and self.eta >= 0, "eta", f"must be a finite number >= 0, got {self.eta!r}")
        lam = _vector4(self.lam, "lambda")
        require(
            bool(np.all(lam > 0)),
            "lambda",
            f"Lambda = -diag(lambda) must be Hurwitz (eq. 14, Lemma 1): every lambda must be > 0, got {self.lam!r}",
        )
        Q = _matrix4(self.Q, "Q")
        require(
            np.allclose(Q, Q.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(Q).max())),
            "Q",
            f"must be symmetric, got {self.Q!r}",
        )
        eig = np.linalg.eigvalsh(0.5 * (Q + Q.T))
        require(
            eig.min() > 0,
            "Q",
            f"must be positive definite (Lemma 1); smallest eigenvalue {eig.min():.6g}, got {self.Q!r}",
        )
        k = _vector4(self.k, "k")
        require(bool(np.all(k >= 0)), "k", f"every k must be >= 0, got {self.k!r}")
        gamma = _vector4(self.gamma, "gamma")
        require(
            bool(np.all(gamma >= 0)),
            "gamma",
            f"every gamma must be >= 0 (0: the sign law of eq. 19), got {self.gamma!r}",
        )
        require(
            bool(np.all((gamma == 0) | (gamma >= 1e-12))),
            "gamma",
            f"every gamma must be 0 (the sign law of eq. 19) or a boundary layer >= 1e-12, got {self.gamma!r}",
        )
        require(_number(self.t1) and 0.0 < self.t1 < 1.0, "t1", f"must be in (0, 1) (Definition 1), got {self.t1!r}")
        _ranges(self.ranges, "ranges")
        n = self.ident_window_periods
        require(
            isinstance(n, int) and not isinstance(n, bool) and n >= 4,
            "ident_window_periods",
            f"must be an integer >= 4 (four unknowns in every row of A), got {n!r}",
        )
        c = self.ident_max_condition
        require(_number(c) and c >= 1.0, "ident_max_condition", f"must be a finite number >= 1, got {c!r}")
        require(
            all(_number(v) for v in self.reference) and len(self.reference) == 4,
            "reference",
            f"must be 4 finite numbers (m, m/s, m, m/s), got {self.reference!r}",
        )


# --------------------------------------------------------------------------------------------- design


def lambda_matrix(lam: Any) -> np.ndarray:
    """Lambda = -diag(lambda_1..4) of eq. (14), (4, 4); a scalar is the same for all four."""
    return -np.diag(_vector4(lam, "lambda"))


def q_matrix(Q: Any) -> np.ndarray:
    """Q as (4, 4) from a scalar (times I), four diagonal values or a 4x4 array."""
    return _matrix4(Q, "Q")


def lyapunov_matrix(Lambda: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Gamma solving Lambda^T Gamma + Gamma Lambda = -Q (Lemma 1), (4, 4), symmetric positive definite.

    Solved as the 16 linear equations (I (x) Lambda^T + Lambda^T (x) I) vec(Gamma) = -vec(Q) (numpy; the same
    solution as :func:`scipy.linalg.solve_continuous_lyapunov`, tested, without importing scipy.linalg at start-up);
    with Lambda = -diag(lambda) and Q = q I this is Gamma = q / (2 lambda) I.
    """
    a = np.asarray(Lambda, float).T
    n = a.shape[0]
    eye = np.eye(n)
    Gamma = np.linalg.solve(np.kron(a, eye) + np.kron(eye, a), -np.asarray(Q, float).reshape(-1)).reshape(n, n)
    return 0.5 * (Gamma + Gamma.T)  # symmetric to rounding, as Lemma 1 says it is


def pseudo_inverse(B: np.ndarray) -> np.ndarray:
    """B^+ = (B^T B)^-1 B^T of a 4x1 B (the paper's [B B]^-1 B^T in eqs. 15-17), as (4,)."""
    B = np.asarray(B, dtype=float).reshape(-1)
    return B / float(B @ B)


def compensator(e_delta: np.ndarray, k: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """u_s of eq. (19) with the boundary layer of design step 2, elementwise, (4,).

    u_s,j = k_j sign(e_Delta,j) for |e_Delta,j| > gamma_j, k_j e_Delta,j / gamma_j inside; gamma_j = 0 is eq. (19).
    """
    e_delta, k, gamma = (np.broadcast_to(np.asarray(a, float), (4,)) for a in (e_delta, k, gamma))
    safe = np.where(gamma > 0, gamma, 1.0)
    return np.where(gamma > 0, k * np.clip(e_delta / safe, -1.0, 1.0), k * np.sign(e_delta))


def _step2(e_delta_j: float, k_j: float, gamma_j: float) -> float:
    """Design step 2 written out for one component (the reference path)."""
    if gamma_j == 0.0:
        return k_j * float(np.sign(e_delta_j))
    if abs(e_delta_j) > gamma_j:
        return k_j if e_delta_j >= 0 else -k_j
    return k_j * e_delta_j / gamma_j


# --------------------------------------------------------------------------------------------- numba


NUMBA = numba_switch.NUMBA  # the one switch (tsfnn.numba_switch): the grid uses its compiled kernel when NUMBA.wanted


# --------------------------------------------------------------------------------------------- controller


class TSFNNController(Controller):
    """The control law (17) with the update law (21); see the module docstring.

    Args:
        config: the controller's :class:`Config`.
        plant: the nominal :class:`tsfnn.config.PlantConfig`; only m_s and m_us are used (for B).
        control_period: dt_c, s; the update law (21) is integrated with it (explicit Euler).

    Attributes (read-only): ``Lambda``, ``Q``, ``Gamma`` (4, 4); ``B``, ``B_pinv``, ``k``, ``gamma``, ``r`` (4,);
    ``rules`` (a :class:`.fuzzy.RuleBase`); ``A`` the consequent matrices, (h, 16), row i = A_i row-major.
    """

    signal_names = SIGNAL_NAMES

    def __init__(self, config: Config, plant, control_period: float):
        config.validate()
        if not control_period > 0:
            raise ValueError(f"control_period must be > 0, got {control_period!r}")
        self.config = config
        self.dt = float(control_period)
        self.eta = float(config.eta)
        self.c_xi = 1.0 - float(config.t1)  # x_xi = (1 - t1) x
        self.Lambda = lambda_matrix(config.lam)
        self.lam = -np.diag(self.Lambda).copy()  # (4,) lambda_j > 0
        self.Q = q_matrix(config.Q)
        self.Gamma = lyapunov_matrix(self.Lambda, self.Q)
        self.B = input_matrix(plant.m_s, plant.m_us, config.b_sign)  # (4,)
        self.B_pinv = pseudo_inverse(self.B)  # (4,)
        self.k = _vector4(config.k, "k")
        self.gamma = _vector4(config.gamma, "gamma")
        self.r = np.array(config.reference, dtype=float)
        self.with_gamma = bool(config.update_with_gamma)
        self.rules = RuleBase(config.rules, Partition(_ranges(config.ranges, "ranges"), config.membership))
        h = self.rules.n_rules
        self._Theta = np.zeros((h, 16))  # A_i row-major in row i (the stored part; see ``A``)
        self._A3 = self._Theta.reshape(h, 4, 4)  # the same memory as (h, 4, 4), for the reference path
        self._n = 0  # pending rank-1 updates of the grid path (always 0 elsewhere)
        self._pend = None  # pending updates of the numba kernel (.kernel.grid_step)
        self._sig = np.zeros(len(SIGNAL_NAMES))
        # Fast-path buffers and constants.
        self._z = self.rules.partition.z  # (5,) antecedent inputs, read by rules.update()
        self._w = self.rules.w  # (h,) written by rules.update()
        self._e = np.zeros(4)
        self._v = np.zeros(4)
        self._g = np.zeros(16)  # e x_xi^T row-major (the rank-1 increment of eq. 21 before dt_c eta w_i)
        self._g_col = self._g.reshape(16, 1)
        self._g_mat = self._g.reshape(4, 4)
        self._w_row = self._w.reshape(1, h)
        self._A_T = self._Theta.T  # (16, h), Fortran-contiguous: updated in place
        self._rank1 = np.empty((16, h), order="F")  # the update of A_T before it is added
        self._alpha = self.dt * self.eta
        self._hat = self._sig[:16]
        self._hat_mat = self._hat.reshape(4, 4)
        self._ed = self._sig[_S_E_DELTA]
        self._us = self._sig[_S_U_S]
        self._all_gamma_pos = bool(np.all(self.gamma > 0))
        self._inv_gamma = np.where(self.gamma > 0, 1.0 / np.where(self.gamma > 0, self.gamma, 1.0), 0.0)
        self.backend = "reference"
        self._ls = WindowLeastSquares(config.ident_window_periods, config.ident_max_condition)
        self._x_prev: np.ndarray | None = None
        if config.update == "identification":
            self.backend = "numpy"
            self.compute = self._compute_identification
        elif config.implementation != "fast":
            self.compute = self._compute_reference
        elif config.rules == "grid":
            self._init_grid()
            self.backend = "numba" if NUMBA.wanted(RUN_PERIODS.get()) else "numpy"
            if self.backend == "numba":
                from ... import _numba  # only here: numba is imported when a T-S FNN grid runs with it
                from . import kernel as grid_kernel

                # the symmetric mode (.kernel) where every update is symmetric: r = 0 and the law with e
                self._symmetric = not self.with_gamma and not np.any(self.r)
                self._pend = grid_kernel.new_pend(self._symmetric)
                part = self.rules.partition
                p = grid_kernel.pack_params(
                    self.c_xi,
                    self._alpha,
                    self._gaussian,
                    self.with_gamma,
                    self.r,
                    self.Gamma,
                    self.lam,
                    self.k,
                    self.gamma,
                    self._inv_gamma,
                    self.B_pinv,
                    np.ascontiguousarray(part.centres),
                    np.ascontiguousarray(part._inv_half.reshape(-1)),
                )
                self._kernel = grid_kernel.Kernel(p, self._mu, self._Theta, np.zeros((h, 10)), self._sig, self._pend)
                _numba.warm_kernel(self._kernel)
                bound = functools.partial(grid_kernel.grid_step, *self._kernel)
                # Gaussian memberships are computed in the kernel: no Python frame between the loop and it
                self.compute = bound if self._gaussian else self._compute_grid_given_memberships
                self._bound = bound
            else:
                self.compute = self._compute_grid
        else:
            self.backend = "numpy"
            self.compute = self._compute_dense

    def compiled_kernel(self):
        """The kernel's arrays (a :class:`.kernel.Kernel`) when ``compute`` is the compiled kernel itself (the
        Gaussian grid with numba), else None. ``tsfnn.sim`` then may run its ideal loop compiled whole around it;
        ``signals()`` and ``A`` read the same arrays after it."""
        c = self.compute
        if isinstance(c, functools.partial) and c is getattr(self, "_bound", None):
            return self._kernel
        return None

    @property
    def A(self) -> np.ndarray:
        """The consequent matrices A_i, (h, 16), row i = A_i row-major: the live array (writes are seen).

        The grid's fast path defers its rank-1 updates (``_compute_grid``); reading ``A`` applies them first.
        """
        if self._n:
            self._flush()
        pend = self._pend
        if pend is not None:  # the kernel: apply its pending updates, then leave the symmetric mode
            from . import kernel as grid_kernel

            if pend[2]:
                Theta10 = self._kernel.Theta10
                grid_kernel.grid_flush(pend, Theta10)
                self._Theta[...] = Theta10[:, pend[4:20].astype(np.intp)]
                grid_kernel.set_mode(pend, False)
            else:
                grid_kernel.grid_flush(pend, self._Theta)
        return self._Theta

    def _init_grid(self) -> None:
        """Buffers of :meth:`_compute_grid`: the Kronecker structure of the grid and the deferred updates."""
        n_t = N_TERMS
        K = self._K = 16  # deferred updates per BLAS-3 flush (measured: 8..64 cost the same within 30%)
        self._mu = np.empty((N_INPUTS, n_t))  # per-input normalised memberships m_j, (5, 5)
        mu = self._mu
        self._b25 = np.empty(n_t**2)
        self._b125 = np.empty(n_t**3)
        self._v625 = np.empty(n_t**4)  # m_1 (x) m_2 (x) m_3 (x) m_4
        self._kron4 = [
            (mu[2][:, None], mu[3][None, :], self._b25.reshape(n_t, n_t)),
            (mu[1][:, None], self._b25[None, :], self._b125.reshape(n_t, -1)),
            (mu[0][:, None], self._b125[None, :], self._v625.reshape(n_t, -1)),
        ]
        self._Theta80 = self._Theta.reshape(n_t**4, n_t * 16)  # rows: terms of inputs 1-4; columns: (term 5, 16)
        self._y80 = np.empty(n_t * 16)
        self._y5 = self._y80.reshape(n_t, 16)
        self._mu5 = mu[4]
        self._mx = np.empty(N_INPUTS)
        # Deferred updates p: m_j,p (K, 25) and g_p = dt_c eta (e or Gamma e) x_xi^T (K, 16).
        self._Mp = np.zeros((K, N_INPUTS * n_t))
        self._Gp = np.zeros((K, 16))
        self._P = np.empty((K, N_INPUTS))
        self._c = np.empty(K)
        self._tmp16 = np.empty(16)
        # D (25, 5) block diagonal with column j = m_j: Mp @ D gives every m_j,p . m_j(t).
        self._D = np.zeros((N_INPUTS * n_t, N_INPUTS))
        self._D_diag = np.lib.stride_tricks.as_strided(
            self._D, shape=(N_INPUTS, n_t), strides=((n_t * N_INPUTS + 1) * 8, N_INPUTS * 8)
        )
        self._Wk = np.empty((K, self.rules.n_rules))
        self._Wb = [np.empty((K, n_t**j)) for j in (2, 3, 4)]
        self._gamma_l = self.Gamma.T.tolist()  # rows of Gamma^T: e_Delta_i = sum_j e_j Gamma[j, i]
        self._lam_l = self.lam.tolist()
        self._k_l = self.k.tolist()
        self._ig_l = self._inv_gamma.tolist()
        self._bp_l = self.B_pinv.tolist()
        self._r_l = self.r.tolist()
        self._sig_tail = self._sig[_I_E_NORM:]
        part = self.rules.partition
        self._gaussian = part.membership == "gaussian"

    def reset(self) -> None:
        """A_i = 0 (forget the identified model) and zero the signals."""
        self._n = 0
        self._Theta[...] = 0.0
        if self._pend is not None:
            from . import kernel as grid_kernel

            self._pend[0] = 0.0
            self._kernel.Theta10[...] = 0.0
            grid_kernel.set_mode(self._pend, self._symmetric)
        self._sig[...] = 0.0
        self._ls.reset()
        self._x_prev = None

    def signals(self) -> np.ndarray:
        """The :data:`SIGNAL_NAMES` after the last ``compute``, (27,), a copy."""
        return self._sig.copy()

    def _compute_identification(self, t: float, x: np.ndarray, u_prev: float) -> float:
        """``update = "identification"`` (module docstring): the consequents from the identified A, then eq. (17)."""
        x = np.array(x, dtype=float)
        A_fit = None
        if self._x_prev is not None:
            A_fit = self._ls.update(*one_period_regression(self._x_prev, x, u_prev, self.B, self.dt))
        self._x_prev = x
        z = self._z
        x_xi = z[:4]
        np.multiply(x, self.c_xi, out=x_xi)  # x_xi = (1 - t1) x
        z[4] = u_prev
        w = self.rules.update()  # (h,) eq. (9)
        if A_fit is not None:  # the same correction for every rule: sum_i w_i A_i becomes A_fit
            self._Theta += A_fit.reshape(16) - w @ self._Theta
        A_hat = (w @ self._Theta).reshape(4, 4)  # eq. (12)
        e = x - self.r
        e_delta = self.Gamma @ e  # eq. (20) (Gamma symmetric)
        u_s = compensator(e_delta, self.k, self.gamma)  # eq. (19), step 2
        u = float(self.B_pinv @ (-A_hat @ x_xi + self.Lambda @ e - u_s))  # eq. (17), dr/dt = 0
        sig = self._sig
        sig[:16] = A_hat.reshape(16)
        sig[_I_E_NORM] = math.sqrt(float(e @ e))
        sig[_S_E_DELTA] = e_delta
        sig[_S_U_S] = u_s
        sig[_I_U_LS] = u
        sig[_I_W_MAX] = w.max()
        return u

    def _compute_reference(self, t: float, x: np.ndarray, u_prev: float) -> float:
        """The law of the module docstring written out plainly, rule by rule, eqs. (9), (12), (17), (19)-(21): the
        oracle of the fast paths below."""
        x = np.array(x, dtype=float)
        x_xi = (1.0 - self.config.t1) * x
        z = np.append(x_xi, u_prev)
        w = self.rules.firing_reference(z)  # eq. (9): product over each rule's inputs, over the sum
        A_hat = np.sum(w[:, None, None] * self._A3, axis=0)  # sum_i w_i A_i
        e = x - self.r
        e_delta = e @ self.Gamma  # eq. (20), a row vector
        u_s = np.array([_step2(e_delta[j], self.k[j], self.gamma[j]) for j in range(4)])
        B = self.B.reshape(4, 1)
        r_dot = np.zeros(4)
        u = (np.linalg.inv(B.T @ B) @ B.T @ (-A_hat @ x_xi + r_dot + self.Lambda @ e - u_s)).item()  # eq. (17)
        e_upd = self.Gamma @ e if self.with_gamma else e
        self._A3 += self.dt * self.eta * w[:, None, None] * np.outer(e_upd, x_xi)[None, :, :]  # eq. (21)
        sig = self._sig
        sig[:16] = A_hat.reshape(16)
        sig[_I_E_NORM] = np.linalg.norm(e)
        sig[_S_E_DELTA] = e_delta
        sig[_S_U_S] = u_s
        sig[_I_U_LS] = u
        sig[_I_W_MAX] = w.max()
        return u

    def _compute_dense(self, t: float, x: np.ndarray, u_prev: float) -> float:
        """The law with the firing vector built densely (the diagonal's 5 rules)."""
        z, e, v, sig = self._z, self._e, self._v, self._sig
        x_xi = z[:4]
        np.multiply(x, self.c_xi, out=x_xi)  # (4,) x_xi = (1 - t1) x
        z[4] = u_prev
        w = self.rules.update()  # (h,) eq. (9) at z
        np.dot(w, self._Theta, out=self._hat)  # (16,) sum_i w_i A_i, eq. (12)
        np.subtract(x, self.r, out=e)  # (4,) e = x - r
        np.dot(self.Gamma, e, out=self._ed)  # (4,) e_Delta = e^T Gamma, eq. (20) (Gamma symmetric)
        us = self._us
        if self._all_gamma_pos:
            np.multiply(self._ed, self._inv_gamma, out=us)
            np.minimum(us, 1.0, out=us)  # sat(), as two ufuncs: np.clip's Python wrapper costs more than both
            np.maximum(us, -1.0, out=us)
            us *= self.k  # (4,) u_s, step 2
        else:
            us[...] = compensator(self._ed, self.k, self.gamma)
        # v = -A_hat x_xi + dr/dt + Lambda e - u_s, with dr/dt = 0 and Lambda e = -lambda * e
        np.dot(self._hat_mat, x_xi, out=v)
        v += us
        v += self.lam * e
        u = -float(self.B_pinv @ v)  # eq. (17)
        if self._alpha != 0.0:
            # eq. (21): A_i += dt_c eta w_i (e or Gamma e) x_xi^T for every rule i, as one rank-1 update of the
            # (16, h) transpose of A in place
            np.multiply((self._ed if self.with_gamma else e)[:, None], x_xi[None, :], out=self._g_mat)
            np.multiply(self._g_col, self._w_row, out=self._rank1)
            self._rank1 *= self._alpha
            self._A_T += self._rank1
        sig[_I_E_NORM] = math.sqrt(float(e @ e))
        sig[_I_U_LS] = u
        sig[_I_W_MAX] = w.max()
        return u

    def _flush(self) -> None:
        """Apply the n deferred updates: Theta += W^T G, W (n, h) the firing vectors, one BLAS-3 product."""
        n, n_t = self._n, N_TERMS
        M = self._Mp[:n].reshape(n, N_INPUTS, n_t)
        b25, b125, b625 = (b[:n] for b in self._Wb)
        W = self._Wk[:n]
        # w_p = m_1 (x) ... (x) m_5, built from the last input so every product runs over the long axis
        np.multiply(M[:, 3, :, None], M[:, 4, None, :], out=b25.reshape(n, n_t, n_t))
        np.multiply(M[:, 2, :, None], b25[:, None, :], out=b125.reshape(n, n_t, -1))
        np.multiply(M[:, 1, :, None], b125[:, None, :], out=b625.reshape(n, n_t, -1))
        np.multiply(M[:, 0, :, None], b625[:, None, :], out=W.reshape(n, n_t, -1))
        # (16, h) += G^T (16, n) W (n, h), one BLAS-3 product into a buffer, then added in place
        np.matmul(self._Gp[:n].T, W, out=self._rank1)
        self._A_T += self._rank1
        self._n = 0

    def _compute_grid(self, t: float, x: np.ndarray, u_prev: float) -> float:
        """:meth:`_compute_dense` for the grid, with its structure: w = m_1 (x) ... (x) m_5 is never built.

        A_hat = w^T Theta + sum_p (w . w_p) g_p, where Theta holds the updates up to the last flush and the
        deferred updates p (at most K) are kept as their m_j,p and g_p (w . w_p = prod_j m_j . m_j,p, eq. 9's
        Kronecker form). w^T Theta is contracted as (m_1 (x) ... (x) m_4)^T Theta (625, 80), then m_5. Every K
        calls the deferred updates go into Theta as one (16, K)(K, h) product. Same law as the reference, other
        rounding (tests/test_speed_equivalence.py: within 1e-12 over the paper run).
        """
        z = self._z
        x0, x1, x2, x3 = x.tolist()
        c = self.c_xi
        xi0, xi1, xi2, xi3 = xi = (x0 * c, x1 * c, x2 * c, x3 * c)  # x_xi = (1 - t1) x
        z[:] = (xi0, xi1, xi2, xi3, u_prev)
        mu = self.rules.partition.normalised_into(self._mu)  # (5, 5) m_j, eq. (9) per input
        mult = np.multiply
        for a, b, out in self._kron4:
            mult(a, b, out=out)
        np.dot(self._v625, self._Theta80, out=self._y80)
        hat = self._hat
        np.dot(self._mu5, self._y5, out=hat)  # (16,) w^T Theta, eq. (12)
        n = self._n
        if n:
            self._D_diag[...] = mu
            P = np.dot(self._Mp[:n], self._D, out=self._P[:n])  # (n, 5) m_j,p . m_j
            cp = np.multiply.reduce(P, 1, None, self._c[:n])  # (n,) w . w_p
            hat += np.dot(cp, self._Gp[:n], out=self._tmp16)
        h = hat.tolist()
        r0, r1, r2, r3 = self._r_l
        e = (x0 - r0, x1 - r1, x2 - r2, x3 - r3)  # e = x - r
        g = self._gamma_l
        ed = [e[0] * gi[0] + e[1] * gi[1] + e[2] * gi[2] + e[3] * gi[3] for gi in g]  # e^T Gamma, eq. (20)
        if self._all_gamma_pos:
            us = [
                kj * (1.0 if s > 1.0 else (-1.0 if s < -1.0 else s))
                for kj, s in zip(self._k_l, [a * b for a, b in zip(ed, self._ig_l)])
            ]
        else:
            us = compensator(np.array(ed), self.k, self.gamma).tolist()
        lam, bp = self._lam_l, self._bp_l
        u = 0.0
        for i in range(4):  # u = -B^+ (A_hat x_xi + u_s + lambda e), eq. (17) with dr/dt = 0, Lambda = -diag(lambda)
            b = bp[i]
            if b != 0.0:
                j = 4 * i
                u -= b * ((h[j] * xi0 + h[j + 1] * xi1 + h[j + 2] * xi2 + h[j + 3] * xi3) + us[i] + lam[i] * e[i])
        if self._alpha != 0.0:
            a = self._alpha
            eu = ed if self.with_gamma else e
            if n == self._K:
                self._flush()
                n = 0
            self._Mp[n] = mu.reshape(-1)
            self._Gp[n] = [a * eu[i] * xi[j] for i in range(4) for j in range(4)]  # eq. (21), deferred
            self._n = n + 1
        mx = np.maximum.reduce(mu, 1, None, self._mx).tolist()
        self._sig_tail[:] = (
            math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2] + e[3] * e[3]),
            *ed,
            *us,
            u,
            mx[0] * (mx[1] * (mx[2] * (mx[3] * mx[4]))),
        )  # w_max = prod_j max_t m_j,t
        return u

    def _compute_grid_given_memberships(self, t: float, x: np.ndarray, u_prev: float) -> float:
        """The kernel with the memberships computed here (triangular sets; the kernel computes Gaussian ones)."""
        z = self._z
        z[:4] = x
        z[:4] *= self.c_xi
        z[4] = u_prev
        self.rules.partition.normalised_into(self._mu)
        return self._bound(t, x, u_prev)


def build(config: Config, plant, control_period: float) -> TSFNNController:
    return TSFNNController(config, plant, control_period)
