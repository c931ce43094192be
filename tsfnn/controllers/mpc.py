"""``mpc``: linear model predictive control on the nominal plant of eq. (4), with road preview, solved by OSQP.

Design model: eq. (4) of :mod:`tsfnn.linear_model` on the *nominal* PlantConfig, x = [z_s, dz_s, z_u, dz_u], the road
w = [z_r, dz_r] an input the controller may know ahead (the preview):

    dx/dt = A x + B u + E w

Cost: the LQR's (:mod:`tsfnn.controllers.lqr`, the same keys and Bryson scaling): the performance outputs

    z = C x + D u + F w,   z = [ddz_s / a_max, (z_s - z_u) / travel_max, (z_u - z_r) / tire_max, u / force_max]

with F = [0, 0, -1 / tire_max, 0] on z_r: the tire deflection is measured against the road, which the LQR, blind to
the road, takes as zero. J = int z^T z dt (dimensionless x s).

Prediction (condensed): N steps, u_j and w_j held over step j. Step 0 lasts one control period T (the force
that is applied before the next solve), steps 1 .. N-1 last h = ``step_periods`` T, N = 1 + round((horizon - T) /
h). The exact zero-order-hold discretisation of the model *and* of the cost over a step of length s (Van Loan's
integral: the matrix exponential of [[-G^T, G_z^T G_z], [0, G]] s with G = [[A, B, E], 0] (7 x 7) and
G_z = [C, D, F]) gives

    x_{j+1} = Ad x_j + Bd u_j + Ed w_j,     int over step j of z^T z dt = xi_j^T M xi_j,  xi_j = [x_j; u_j; w_j]

exactly (one set for T, one for h). The finite-horizon cost is sum_{j<N} xi_j^T M xi_j + x_N^T P x_N with P the
solution of the discrete algebraic Riccati equation of (Ad, Bd, M_xx, M_uu, M_xu) at h: the cost-to-go of the
infinite-horizon LQR from x_N on a flat road. So with ``step_periods = 1``, without active constraints and without
road, the MPC *is* the LQR of the cost sampled at T (the principle of optimality): ``MPCDesign.K`` (the first
move of the unconstrained plan, u_0 = -K x) equals that LQR's gain to rounding, whatever the horizon. It tends to
the continuous LQR's gain (:mod:`tsfnn.controllers.lqr`) as O(T): the largest difference, in the z_u entry (the
stiff tire weight), is 13 % at T = 1 ms, 1.3 % at 0.1 ms, 0.26 % at 20 us, while the closed-loop poles differ
by under 1 % at 1 ms (-20.24 +- 64.16j, -3.05 +- 3.34j against -20.06 +- 63.80j, -3.06 +- 3.33j). With the
default 5 ms steps K is within 0.76 % of the 1 ms LQR's (``tests/test_controller_mpc.py``).

Why the first step is one control period: the plan is re-solved every period, so only u_0 is ever applied, and
for one period. Planning it over a 5 ms step instead (a uniform grid) makes the plan's first move the force for
5 ms: measured on a 3 cm, 0.3 m bump at 20 m/s, the preview then *raised* the comfort cost 2.8 times (the plan
meets the bump with a 5 ms force that the loop holds for 1 ms and replans); with the short first step the
preview lowers it (test). The gain without road is almost unchanged (0.76 %, above).

Road preview: the loop attaches ``road_ahead(t, tau_s) -> (z_r, dz_r)`` (:meth:`attach_road`, the controller
interface's hook). For the Np steps that end within ``preview`` (s), w_j is the road's mean over the step from its
heights at the step's ends t_j, t_{j+1}: [(z_r(t_j) + z_r(t_{j+1})) / 2, (z_r(t_{j+1}) - z_r(t_j)) / s_j] (the
mean rate is exact; the mean height is the trapezoid's), so a bump shorter than a step still enters with its
whole rise. Beyond the preview, and without a road attached, w = 0 (the road's mean: what a controller that
cannot see it assumes). The hook's dz_r is not used: the step's mean rate comes from the heights.

Constraints, on the scaled variables v = [u_0 .. u_{N-1}] / u_max and e = eps / travel_limit (N + 1 of them):

    -1 <= v_j <= 1                                        hard force limit, u_max of the plant (N)
    |z_s - z_u|_j <= travel_limit (1 + e), j = 1 .. N     soft travel limit, one slack for the horizon (2 N rows)
    e >= 0,   cost + slack_weight e^2                     (slack_weight in the cost's unit, s)

The travel at j = 0 is the measured state, which no force changes, so it has no row. One slack for the whole
horizon (the largest violation) keeps the QP at N + 1 variables; a quadratic penalty lets a violation through in
proportion to how much it saves, never an infeasible QP. The QP is (1/2) v^T H v + q^T v with H constant and
q, l, u linear in [x; w_0 .. w_{Np-1}]: each control period updates only q, l, u (``OSQP.update``) and solves,
warm-started from the previous solution (OSQP's ``warm_starting``).

Fallback: when OSQP does not reach ``SOLVED`` within ``max_iter`` iterations (or reports anything else), the
force is the unconstrained minimiser of the same cost (the linear law u = -K x - K_w w, preview included),
clipped to +-u_max. Why this one: it is the MPC's own optimum whenever no constraint is active, so it agrees with
the QP where the QP is easy; it keeps the force limit by the clip; it needs nothing from the failed solve (a
half-converged ADMM iterate can violate the force limit or be far from optimal), and it costs one dot product.
The travel limit is not kept by it (soft anyway). The signal ``mpc_fallbacks`` counts the fallbacks of the run.
When it happens: OSQP (ADMM) is slow where the travel slack is active, or the force saturates against a large
travel: measured 0 fallbacks on the nominal ISO C road and on the paper scenario, 1, 16 and 12 of 20000 periods on
ISO C with the x50 fault (seeds 0, 1, 2); on a 5 cm bump with the travel limit at half its travel the test allows 12
of 1200.

The force of a converged solve is v_0 u_max as OSQP returns it (within its tolerance of the limit; the loop
saturates at u_max). ``reset()`` forgets the warm start and the counts, not the attached road.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, ClassVar

import numpy as np
import scipy.linalg
import scipy.sparse

from ..configtools import require
from ..linear_model import plant_matrices
from . import Controller, lqr

__all__ = ["Config", "MPCController", "MPCDesign", "design", "build"]

RoadAhead = Callable[[float, np.ndarray], tuple[np.ndarray, np.ndarray]]


def _osqp():
    try:
        import osqp
    except ImportError:
        return None
    return osqp


@dataclass(frozen=True)
class Config:
    TYPE: ClassVar[str] = "mpc"
    # The cost: lqr.Config's keys, meaning and defaults.
    a_max: float = 1.0  # m/s^2, largest acceptable body acceleration
    travel_max: float = 0.05  # m, largest acceptable suspension travel z_s - z_u
    tire_max: float = 0.0123  # m, largest acceptable tire deflection z_u - z_r
    force_max: float = 3000.0  # N, largest acceptable actuator force (the hard limit is the plant's u_max)
    r_extra: float = 0.0  # 1/N^2, added to the effort weight
    # The prediction.
    horizon: float = 0.2  # s, prediction horizon: one control period, then whole steps of h (at least one step)
    preview: float = 0.2  # s, road preview inside the horizon; 0 = none
    step_periods: int = 5  # prediction step in control periods
    # The soft travel limit.
    travel_limit: float = 0.08  # m, |z_s - z_u| above which the slack pays
    slack_weight: float = 100.0  # s, cost of the slack e = violation / travel_limit: slack_weight e^2
    # The solver.
    max_iter: int = 200  # OSQP iterations per control period before the fallback
    tolerance: float = 1e-4  # OSQP eps_abs = eps_rel (on the scaled problem: u / u_max, travel / travel_limit)

    def validate(self) -> None:
        for name in ("a_max", "travel_max", "tire_max", "force_max", "horizon", "travel_limit", "tolerance"):
            value = getattr(self, name)
            require(value > 0, name, f"must be > 0, got {value!r}")
        require(self.r_extra >= 0, "r_extra", f"must be >= 0, got {self.r_extra!r}")
        require(self.slack_weight > 0, "slack_weight", f"must be > 0 s, got {self.slack_weight!r}")
        require(
            0 <= self.preview <= self.horizon,
            "preview",
            f"must be in [0, horizon = {self.horizon!r}] s, got {self.preview!r}",
        )
        require(self.step_periods >= 1, "step_periods", f"must be >= 1, got {self.step_periods!r}")
        require(self.max_iter >= 1, "max_iter", f"must be >= 1, got {self.max_iter!r}")
        require(_osqp() is not None, "type", "'mpc' needs the osqp package: pip install -e '.[mpc]'")


@dataclass(frozen=True)
class MPCDesign:
    """The matrices of the module docstring (all float arrays; v = U / u_max, e the slack)."""

    h: float  # s, prediction step
    N: int  # prediction steps
    Np: int  # previewed steps (<= N)
    u_max: float  # N
    travel_limit: float  # m
    Ad: np.ndarray  # (4, 4)
    Bd: np.ndarray  # (4,)
    Ed: np.ndarray  # (4, 2)
    M: np.ndarray  # (7, 7) stage weight of xi = [x; u; w]
    P: np.ndarray  # (4, 4) terminal weight, the discrete Riccati solution
    K_lqr: np.ndarray  # (4,) the discrete LQR gain of the same cost, u = -K_lqr x
    H: np.ndarray  # (N + 1, N + 1) QP Hessian in [v; e]
    G_q: np.ndarray  # (N, ny) q[:N] = G_q y, y = [x; z_r(t + tau)], ny = 4 + len(tau)
    G_t: np.ndarray  # (N, ny) predicted travel / travel_limit without force: G_t y
    T: np.ndarray  # (N, N) travel / travel_limit per unit v
    K_y: np.ndarray  # (ny,) the unconstrained first move: u_0 = -K_y y (N)
    tau: np.ndarray  # (Np + 1,) s, the previewed step boundaries i h (empty without preview)

    @property
    def K(self) -> np.ndarray:
        """The unconstrained state gain (first move, no road): u_0 = -K x, (4,)."""
        return self.K_y[:4]


def _discretise(A, B, E, C, D, F, h):
    """(Ad, Bd, Ed, M) of the module docstring by Van Loan's matrix exponential."""
    n, m = 4, 3
    G = np.zeros((n + m, n + m))
    G[:n, :n] = A
    G[:n, n] = B
    G[:n, n + 1 :] = E
    Gz = np.hstack([C, D[:, None], F])  # (4, 7)
    W = np.zeros((2 * (n + m), 2 * (n + m)))
    W[: n + m, : n + m] = -G.T
    W[: n + m, n + m :] = Gz.T @ Gz
    W[n + m :, n + m :] = G
    Ex = scipy.linalg.expm(W * h)
    Phi = Ex[n + m :, n + m :]  # (7, 7) = expm(G h)
    M = Phi.T @ Ex[: n + m, n + m :]
    M = 0.5 * (M + M.T)
    return Phi[:n, :n], Phi[:n, n], Phi[:n, n + 1 :], M


def design(config: Config, plant, control_period: float) -> MPCDesign:
    """The condensed QP of the module docstring on the nominal ``plant`` (a PlantConfig)."""
    cost = lqr.design(
        lqr.Config(config.a_max, config.travel_max, config.tire_max, config.force_max, config.r_extra), plant
    )
    A, b, E = plant_matrices(plant)
    F = np.zeros((4, 2))
    F[2, 0] = -1.0 / config.tire_max
    h = config.step_periods * control_period
    # Step 0 lasts one control period (the force that is applied), the others h.
    N = 1 + max(0, int(round((config.horizon - control_period) / h)))
    steps = np.r_[control_period, np.full(N - 1, h)]  # (N,) s
    ends = np.cumsum(steps)
    Np = int(np.sum(ends <= config.preview * (1 + 1e-9)))
    first = _discretise(A, b, E, cost.C, cost.D.ravel(), F, control_period)
    Ad, Bd, Ed, M = _discretise(A, b, E, cost.C, cost.D.ravel(), F, h)
    for Mj, hj in ((first[3], control_period), (M, h)):
        Mj[4, 4] += config.r_extra * hj  # r_extra u^2 integrated over the step
    Mxx, Mxu, Muu = M[:4, :4], M[:4, 4:5], M[4:5, 4:5]
    P = scipy.linalg.solve_discrete_are(Ad, Bd[:, None], Mxx, Muu, s=Mxu)
    K_lqr = np.linalg.solve(Muu + Bd @ P @ Bd, Bd @ P @ Ad + Mxu.T).ravel()

    # xi_j = L_j z with z = [x0 (4); U (N); W (2N)], W = [w_0; w_1; ...] interleaved (z_r, dz_r) per step.
    nz = 4 + 3 * N
    X = np.zeros((4, nz))
    X[:, :4] = np.eye(4)
    Hz = np.zeros((nz, nz))
    travel = np.zeros((N, nz))  # travel after step j, j = 1..N
    c_tr = np.array([1.0, 0.0, -1.0, 0.0])
    for j in range(N):
        Adj, Bdj, Edj, Mj = first if j == 0 else (Ad, Bd, Ed, M)
        L = np.zeros((7, nz))
        L[:4] = X
        L[4, 4 + j] = 1.0
        L[5:7, 4 + N + 2 * j : 4 + N + 2 * j + 2] = np.eye(2)
        Hz += L.T @ Mj @ L
        X = Adj @ X + np.outer(Bdj, L[4]) + Edj @ L[5:7]
        travel[j] = c_tr @ X
    Hz += X.T @ P @ X
    iu = slice(4, 4 + N)
    # The previewed w_j from the road at the step boundaries z_r(t + i h), i = 0 .. Np: W = S r (2 Np, Np + 1).
    S = np.zeros((2 * Np, Np + 1)) if Np else np.zeros((0, 0))
    for j in range(Np):
        S[2 * j, j : j + 2] = 0.5  # the step's mean height (trapezoid)
        S[2 * j + 1, j : j + 2] = [-1.0 / steps[j], 1.0 / steps[j]]  # the step's mean rate, exact
    iw = slice(4 + N, 4 + N + 2 * Np)

    def on_y(rows):  # rows over z -> rows over y = [x; r]
        return np.hstack([rows[:, :4], rows[:, iw] @ S]) if Np else rows[:, :4]

    u_max = plant.u_max
    Huu = Hz[iu, iu]  # cost = U^T Huu U + 2 U^T Huy y + ...
    Huy = on_y(Hz[iu])
    H = np.zeros((N + 1, N + 1))
    H[:N, :N] = 2.0 * u_max**2 * Huu
    H[N, N] = 2.0 * config.slack_weight
    G_q = 2.0 * u_max * Huy
    K_y = np.linalg.solve(Huu, Huy)[0]
    T = travel[:, iu] * u_max / config.travel_limit
    G_t = on_y(travel) / config.travel_limit
    tau = np.r_[0.0, ends[:Np]] if Np else np.zeros(0)
    return MPCDesign(
        h=h,
        N=N,
        Np=Np,
        u_max=u_max,
        travel_limit=config.travel_limit,
        Ad=Ad,
        Bd=Bd,
        Ed=Ed,
        M=M,
        P=P,
        K_lqr=K_lqr,
        H=H,
        G_q=G_q,
        G_t=G_t,
        T=T,
        K_y=K_y,
        tau=tau,
    )


def _solver_calls(solver, public: bool):
    """(update(q, l, u), solve() -> (status, iterations, x)) of a set-up ``osqp.OSQP``.

    The public wrapper costs more than the QP here: per period ``OSQP.update`` looks OSQP_INFTY up twice through
    importlib to clip l and u, and ``OSQP.solve`` copies every info field into a new namespace (measured: 37 % of
    the controller's time, the solve itself 37 %). The non-public path calls the extension object the wrapper
    holds (``OSQP._solver``: ``update_data_vec``, ``solve``, its live ``info`` and ``solution``) with the same
    arguments, l and u already within +-OSQP_INFTY (the controller writes its missing bounds as +-OSQP_INFTY, so
    the wrapper's clip is a no-op). Where that object is missing (another OSQP version) the public path runs.
    """
    raw = None if public else getattr(solver, "_solver", None)
    if raw is None or not all(hasattr(raw, a) for a in ("update_data_vec", "solve", "info", "solution")):

        def update(q, lo, up):
            solver.update(q=q, l=lo, u=up)

        def solve():
            res = solver.solve(raise_error=False)
            return res.info.status_val, res.info.iter, res.x

        return update, solve
    info, solution = raw.info, raw.solution

    def solve_raw():
        raw.solve()
        return info.status_val, info.iter, solution.x

    return raw.update_data_vec, solve_raw


class MPCController(Controller):
    """The QP of the module docstring, solved by OSQP every control period; the fallback when it does not converge."""

    signal_names = ("mpc_iterations", "mpc_fallbacks", "mpc_slack_m", "mpc_u_unconstrained_N")
    #: True: OSQP's public ``update``/``solve`` every period (the reference); False: the same calls on the solver
    #: object underneath (see :func:`_solver_calls`), bit for bit the same run (tests/test_controller_mpc.py).
    public_api: bool = False

    def __init__(self, mpc: MPCDesign, max_iter: int, tolerance: float):
        osqp = _osqp()
        self.design = mpc
        self.K = mpc.K
        N = mpc.N
        # Constraint rows: v (N), travel upper (N), travel lower (N), e (1); columns [v; e].
        A = np.zeros((3 * N + 1, N + 1))
        A[:N, :N] = np.eye(N)
        A[N : 2 * N, :N] = mpc.T
        A[N : 2 * N, N] = -1.0
        A[2 * N : 3 * N, :N] = mpc.T
        A[2 * N : 3 * N, N] = 1.0
        A[3 * N, N] = 1.0
        self._q, self._l, self._u = np.zeros(N + 1), np.zeros(3 * N + 1), np.zeros(3 * N + 1)  # (set by reset)
        self._G = np.vstack([mpc.G_q, mpc.G_t])  # (2N, ny): q and the travel without force, one product
        self._y = np.zeros(4 + len(mpc.tau))
        self._setup = (scipy.sparse.csc_matrix(np.triu(mpc.H)), scipy.sparse.csc_matrix(A))
        self._settings = dict(
            max_iter=max_iter,
            eps_abs=tolerance,
            eps_rel=tolerance,
            warm_starting=True,
            polishing=False,
            check_termination=5,  # every 25 (OSQP's default) costs 25 iterations per solve; warm, 5-7 are enough
            verbose=False,
        )
        self._osqp = osqp
        self._solved = osqp.SolverStatus.OSQP_SOLVED
        self._road: RoadAhead | None = None
        self._sig = np.zeros(len(self.signal_names))
        self.reset()

    @property
    def preview_s(self) -> float:
        """How far ahead the controller asks for the road (s): the largest tau_s it passes to ``road_ahead``."""
        return float(self.design.tau[-1]) if self.design.Np else 0.0

    def attach_road(self, road_ahead: RoadAhead) -> None:
        """The road under the wheel ahead: ``road_ahead(t, tau_s) -> (z_r, dz_r)`` at times t + tau_s (m, m/s)."""
        self._road = road_ahead

    @property
    def plan(self) -> np.ndarray:
        """The forces u_0 .. u_{N-1} (N) of the last converged solve, (N,)."""
        return self._plan[: self.design.N] * self.design.u_max

    def reset(self) -> None:
        self._fallbacks = 0
        self._plan = np.zeros(self.design.N + 1)
        self._sig[:] = 0.0
        # A new solver: OSQP adapts its step size rho during a run, and a run must not depend on the one before.
        # Its cost scaling depends on q at setup: the same q, l, u every time.
        N = self.design.N
        self._q[:] = 0.0
        inf = self._osqp.constant("OSQP_INFTY")  # OSQP's "no bound" (1e30): what its update would clip inf to
        self._l[:] = np.r_[-np.ones(N), np.full(N, -inf), -np.ones(N), 0.0]
        self._u[:] = np.r_[np.ones(N), np.ones(N), np.full(N, inf), inf]
        self._solver = self._osqp.OSQP()
        self._solver.setup(self._setup[0], self._q, self._setup[1], self._l, self._u, **self._settings)
        self._update, self._solve = _solver_calls(self._solver, self.public_api)

    def compute(self, t: float, x: np.ndarray, u_prev: float) -> float:
        mpc, N, y = self.design, self.design.N, self._y
        y[:4] = x
        if self._road is not None and mpc.Np:
            y[4:] = self._road(t, mpc.tau)[0]
        g = self._G @ y  # (2N,)
        self._q[:N] = g[:N]
        travel0 = g[N:]
        self._u[N : 2 * N] = 1.0 - travel0
        self._l[2 * N : 3 * N] = -1.0 - travel0
        self._update(self._q, self._l, self._u)
        status, iterations, v = self._solve()
        u_free = -float(mpc.K_y @ y)
        sig = self._sig
        sig[0] = iterations
        sig[3] = u_free
        if status == self._solved:
            self._plan = v
            sig[2] = v[N] * mpc.travel_limit
            return float(v[0]) * mpc.u_max
        self._fallbacks += 1
        sig[1] = self._fallbacks
        sig[2] = 0.0
        return min(mpc.u_max, max(-mpc.u_max, u_free))

    def signals(self) -> np.ndarray:
        return self._sig.copy()


def build(config: Config, plant, control_period: float) -> MPCController:
    return MPCController(design(config, plant, control_period), config.max_iter, config.tolerance)
