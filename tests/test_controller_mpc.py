"""The MPC with road preview (tsfnn.controllers.mpc): against the LQR of the same cost, its constraints, its preview,
its fallback, its keys."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from tsfnn.config import ConfigError, PlantConfig, experiment_from_mapping
from tsfnn.controllers import Controller, build_controller, controller_config_from_mapping, lqr, mpc
from tsfnn.linear_model import plant_matrices
from tsfnn.road import make_road
from tsfnn.sim import simulate

pytest.importorskip("osqp")

X0 = [0.02, 0.02, 0.02, 0.02]
BUMP = {"type": "bump", "start": 0.5, "height": 0.03, "length": 0.3, "speed": 20.0}


def _config(controller: dict, duration: float, x0=X0, road=None):
    data = {"controller": {"type": "mpc", **controller}, "sim": {"duration": duration, "initial_state": list(x0)}}
    if road is not None:
        data["road"] = road
    return experiment_from_mapping(data)


def _run(controller: dict, duration: float, x0=X0, road=None, attach=True):
    """simulate() with the controller built here and the road attached by hand (the loop's hook does it too)."""
    cfg = _config(controller, duration, x0, road)
    ctrl = build_controller(cfg.controller, cfg.plant, cfg.sim.control_period)
    if attach:
        r = make_road(cfg.road)
        ctrl.attach_road(lambda t, tau: r.sample(t + tau))
    else:  # the loop attaches the road to any controller that has the hook: hide it
        ctrl.attach_road = None
    return cfg, ctrl, simulate(cfg, controller=ctrl)


# --------------------------------------------------------------------------------------------- theory


def test_discretisation_is_the_exact_zero_order_hold_of_model_and_cost():
    p = PlantConfig()
    d = mpc.design(mpc.Config(), p, 0.001)
    A, b, E = plant_matrices(p)
    h = d.h
    np.testing.assert_allclose(d.Ad, scipy.linalg.expm(A * h), rtol=1e-10, atol=1e-12)
    # The cost of one step by quadrature of z^T z along the exact solution, against xi^T M xi.
    cost = lqr.design(lqr.Config(), p)
    G = np.zeros((7, 7))
    G[:4, :4], G[:4, 4], G[:4, 5:] = A, b, E
    F = np.zeros((4, 2))
    F[2, 0] = -1.0 / 0.0123
    Gz = np.hstack([cost.C, cost.D, F])
    rng = np.random.default_rng(0)
    xi = rng.normal(size=7) * np.array([0.01, 0.1, 0.01, 0.1, 500.0, 0.01, 0.1])
    s = np.linspace(0.0, h, 401)
    step = scipy.linalg.expm(G * (s[1] - s[0]))
    path = [xi]
    for _ in s[1:]:
        path.append(step @ path[-1])
    z2 = np.sum((np.array(path) @ Gz.T) ** 2, axis=1)
    integral = scipy.integrate.simpson(z2, x=s)
    np.testing.assert_allclose(xi @ d.M @ xi, integral, rtol=1e-8)
    step = scipy.linalg.expm(G * h)[:4]
    np.testing.assert_allclose(d.Bd, step[:, 4], rtol=1e-10)
    np.testing.assert_allclose(d.Ed, step[:, 5:], rtol=1e-10, atol=1e-15)


def _discrete_lqr(d):
    """The LQR of the sampled cost by the Riccati difference equation, iterated to convergence (not scipy's DARE)."""
    Mxx, mxu, muu = d.M[:4, :4], d.M[:4, 4], d.M[4, 4]
    P = np.zeros((4, 4))
    for _ in range(3000):
        K = (d.Bd @ P @ d.Ad + mxu) / (muu + d.Bd @ P @ d.Bd)
        P = Mxx + d.Ad.T @ P @ d.Ad - np.outer(d.Ad.T @ P @ d.Bd + mxu, K)
    return K


def test_unconstrained_mpc_gain_is_the_infinite_horizon_discrete_lqr():
    """A terminal cost from the discrete Riccati equation makes the finite horizon exact: u_0 = -K_lqr x."""
    d = mpc.design(mpc.Config(step_periods=1, horizon=0.05, preview=0.0), PlantConfig(), 0.001)
    K = _discrete_lqr(d)
    np.testing.assert_allclose(d.K, K, rtol=1e-6)
    np.testing.assert_allclose(d.K_lqr, K, rtol=1e-6)
    # Another horizon, the same first move (the terminal cost is the exact tail); 0.01 s is 10 steps.
    d2 = mpc.design(mpc.Config(step_periods=1, horizon=0.01, preview=0.0), PlantConfig(), 0.001)
    assert d2.N == 10
    np.testing.assert_allclose(d2.K, d.K, rtol=1e-9)
    # Without the terminal cost 10 steps (10 ms) are far from the infinite horizon: the test would see a wrong P.
    Mxx, mxu, muu = d2.M[:4, :4], d2.M[:4, 4], d2.M[4, 4]
    P = np.zeros((4, 4))
    for _ in range(10):
        K10 = (d2.Bd @ P @ d2.Ad + mxu) / (muu + d2.Bd @ P @ d2.Bd)
        P = Mxx + d2.Ad.T @ P @ d2.Ad - np.outer(d2.Ad.T @ P @ d2.Bd + mxu, K10)
    assert np.max(np.abs(K10 - K) / np.abs(K)) > 0.05


def test_default_mpc_gain_is_the_lqr_of_the_same_cost_within_one_percent():
    """The default grid (one control period, then 5 ms steps) against the LQR sampled at the control period."""
    p = PlantConfig()
    d = mpc.design(mpc.Config(), p, 0.001)
    ref = _discrete_lqr(mpc.design(mpc.Config(step_periods=1, horizon=0.01, preview=0.0), p, 0.001))
    assert d.N == 41 and d.Np == 40
    assert np.max(np.abs(d.K - ref) / np.abs(ref)) < 0.01


def test_unconstrained_mpc_tends_to_the_continuous_lqr_as_the_step_shrinks():
    Kc = lqr.design(lqr.Config(), PlantConfig()).K
    errors = []
    for period in (1e-3, 1e-4, 2e-5):
        d = mpc.design(mpc.Config(step_periods=1, horizon=10 * period, preview=0.0), PlantConfig(), period)
        errors.append(np.max(np.abs(d.K - Kc) / np.abs(Kc)))
    assert errors[-1] < 0.01, errors
    assert errors[0] > errors[1] > errors[2]  # O(h)
    np.testing.assert_allclose(errors[0] / errors[1], 10.0, rtol=0.1)


class _DiscreteLQR(Controller):
    def __init__(self, K):
        self.K = K

    def compute(self, t, x, u_prev):
        return -float(self.K @ x)


def test_osqp_closed_loop_equals_the_lqr_without_active_constraints():
    """MuJoCo runs of the MPC (QP solved by OSQP every period) and of u = -K_lqr x: the same forces within 1 %."""
    cfg, ctrl, traj = _run({}, 1.0)  # the default MPC, flat road
    K = _discrete_lqr(mpc.design(mpc.Config(step_periods=1, horizon=0.01, preview=0.0), cfg.plant, 0.001))
    ref = simulate(cfg, controller=_DiscreteLQR(K))
    u, u_ref = traj["u_cmd"], ref["u_cmd"]
    assert np.max(np.abs(u_ref)) < 0.5 * cfg.plant.u_max  # the force limit is not active
    assert np.max(np.abs(u - u_ref)) < 0.01 * np.max(np.abs(u_ref))
    assert traj.signals["mpc_fallbacks"][-1] == 0
    assert np.all(traj.signals["mpc_slack_m"] < 1e-9)


# --------------------------------------------------------------------------------------------- constraints


def test_force_limit_holds_where_the_unconstrained_plan_exceeds_it():
    x0 = [0.2, 1.5, 0.0, 0.0]
    cfg, ctrl, traj = _run({"preview": 0.0, "travel_limit": 1.0}, 0.5, x0=x0)  # the force limit alone
    u_max = cfg.plant.u_max
    free = traj.signals["mpc_u_unconstrained_N"]
    assert np.max(np.abs(free)) > 1.2 * u_max  # the limit is active
    assert np.max(np.abs(traj["u_cmd"])) <= u_max * (1 + 1e-3)
    assert np.max(np.abs(traj["u_cmd"])) > 0.99 * u_max
    assert traj.signals["mpc_fallbacks"][-1] == 0
    # The whole plan keeps the limit, where the unconstrained plan leaves it for several steps.
    ctrl.reset()
    ctrl.compute(0.0, np.array(x0), 0.0)
    d = ctrl.design
    free_plan = -np.linalg.solve(d.H[: d.N, : d.N], d.G_q[:, :4] @ np.array(x0)) * u_max
    assert np.sum(np.abs(free_plan) > u_max) >= 3
    assert np.max(np.abs(ctrl.plan)) <= u_max * (1 + 1e-3)
    assert np.sum(np.abs(ctrl.plan) > 0.99 * u_max) >= 3


def test_soft_travel_limit_cuts_the_travel_peak_and_pays_slack_only_when_exceeded():
    x0 = [0.0, 0.0, 0.0, 0.0]
    road = dict(BUMP, height=0.05)
    _, _, loose = _run({}, 1.2, x0=x0, road=road)
    travel_loose = np.max(np.abs(loose["z_s"] - loose["z_u"]))
    limit = 0.5 * travel_loose
    _, _, tight = _run({"travel_limit": limit}, 1.2, x0=x0, road=road)
    travel_tight = np.abs(tight["z_s"] - tight["z_u"])
    assert np.max(travel_tight) < 0.85 * travel_loose
    assert np.max(tight.signals["mpc_slack_m"]) > 0  # the limit was reached in a plan
    assert np.all(loose.signals["mpc_slack_m"] < 1e-9)
    # An active slack is ADMM's slow case: a few periods of 1200 reach max_iter and fall back (module docstring).
    assert loose.signals["mpc_fallbacks"][-1] == 0
    assert tight.signals["mpc_fallbacks"][-1] <= 12


def test_preview_lowers_the_comfort_cost_on_a_known_bump():
    x0 = [0.0, 0.0, 0.0, 0.0]
    costs = {}
    for preview in (0.0, 0.2):
        _, _, traj = _run({"preview": preview}, 1.5, x0=x0, road=BUMP)
        costs[preview] = np.sum(traj["ddz_s"] ** 2) * 0.0005  # (m/s^2)^2 s, the comfort term
        assert traj.signals["mpc_fallbacks"][-1] == 0
    assert costs[0.2] < 0.9 * costs[0.0], costs


def test_no_road_attached_is_no_preview():
    """Called without attach_road (a loop that has no road to give), the previewing MPC is the one without preview."""
    p = PlantConfig()
    blind = build_controller(controller_config_from_mapping({"type": "mpc", "preview": 0.2}), p, 0.001)
    none = build_controller(controller_config_from_mapping({"type": "mpc", "preview": 0.0}), p, 0.001)
    assert blind.preview_s == pytest.approx(0.196) and none.preview_s == 0.0
    rng = np.random.default_rng(1)
    for k in range(50):
        x = rng.normal(size=4) * [0.01, 0.1, 0.005, 0.1]
        u_blind, u_none = blind.compute(k * 1e-3, x, 0.0), none.compute(k * 1e-3, x, 0.0)
        assert abs(u_blind - u_none) <= 1e-6 * max(1.0, abs(u_none))
    # And with a road attached the same states give other forces: the test would see a preview that leaks.
    blind.attach_road(lambda t, tau: (np.full(len(tau), 0.01), np.zeros(len(tau))))
    assert abs(blind.compute(0.05, x, 0.0) - none.compute(0.05, x, 0.0)) > 1.0


# --------------------------------------------------------------------------------------------- fallback, reset


def test_fallback_is_the_clipped_unconstrained_law_and_is_counted():
    x0 = [0.2, 1.5, 0.0, 0.0]
    cfg, ctrl, traj = _run({"max_iter": 1, "preview": 0.0, "travel_limit": 1.0}, 0.2, x0=x0)
    n_control = cfg.sim.n_steps // cfg.sim.control_every
    fallbacks = traj.signals["mpc_fallbacks"]
    assert fallbacks[-1] == n_control  # one iteration never converges
    u_max = cfg.plant.u_max
    free = traj.signals["mpc_u_unconstrained_N"]
    np.testing.assert_array_equal(traj["u_cmd"], np.clip(free, -u_max, u_max))
    assert np.max(np.abs(free)) > u_max  # the clip is exercised
    # With the default iteration limit the same run converges every period.
    _, _, ok = _run({"preview": 0.0, "travel_limit": 1.0}, 0.2, x0=x0)
    assert ok.signals["mpc_fallbacks"][-1] == 0


def test_reset_gives_the_same_run_bit_for_bit():
    cfg, ctrl, first = _run({}, 1.0, road=BUMP)
    second = simulate(cfg, controller=ctrl)  # simulate() resets it
    np.testing.assert_array_equal(first["u_cmd"], second["u_cmd"])
    np.testing.assert_array_equal(first.signals["mpc_iterations"], second.signals["mpc_iterations"])


# --------------------------------------------------------------------------------------------- keys


@pytest.mark.parametrize(
    "key,value,fragment",
    [
        ("horizon", 0.0, "controller.horizon: must be > 0"),
        ("preview", 0.5, "controller.preview: must be in [0, horizon"),
        ("preview", -0.1, "controller.preview: must be in [0, horizon"),
        ("step_periods", 0, "controller.step_periods: must be >= 1"),
        ("max_iter", 0, "controller.max_iter: must be >= 1"),
        ("travel_limit", -1.0, "controller.travel_limit: must be > 0"),
        ("slack_weight", 0.0, "controller.slack_weight: must be > 0"),
        ("tolerance", 0.0, "controller.tolerance: must be > 0"),
        ("horizn", 0.1, "controller.horizn"),
    ],
)
def test_bad_keys_are_one_line_errors(key, value, fragment):
    with pytest.raises(ConfigError) as err:
        controller_config_from_mapping({"type": "mpc", key: value})
    assert fragment in str(err.value)
    assert "\n" not in str(err.value)


def test_without_osqp_an_mpc_config_is_a_one_line_error(monkeypatch):
    monkeypatch.setattr(mpc, "_osqp", lambda: None)
    with pytest.raises(ConfigError) as err:
        controller_config_from_mapping({"type": "mpc"})
    assert str(err.value) == "controller.type: 'mpc' needs the osqp package: pip install -e '.[mpc]'"


def _cli(tmp_path, *sets, block_osqp=False):
    paper = Path(__file__).resolve().parents[1] / "experiments" / "paper.toml"
    args = ["run", str(paper), "--out", str(tmp_path / "never"), "--no-record", "--quiet"]
    for s in sets:
        args += ["--set", s]
    code = "import sys\n" + ("sys.modules['osqp'] = None\n" if block_osqp else "")
    code += f"from tsfnn.cli import main\nsys.exit(main({args!r}))"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)


def test_the_command_line_refuses_bad_mpc_keys_and_a_missing_osqp_in_one_line(tmp_path):
    for sets, block, fragment in (
        (['controller={type="mpc", preview=0.5}'], False, "controller.preview"),
        (['controller={type="mpc"}'], True, "controller.type: 'mpc' needs the osqp package"),
    ):
        r = _cli(tmp_path, *sets, block_osqp=block)
        assert r.returncode == 2, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and fragment in r.stderr, r.stderr
        assert not (tmp_path / "never").exists()


def test_the_direct_solver_calls_give_the_public_api_run_bit_for_bit(monkeypatch):
    _, _, fast = _run({}, 0.6, road=BUMP)
    monkeypatch.setattr(mpc.MPCController, "public_api", True)
    cfg, ctrl, ref = _run({}, 0.6, road=BUMP)
    assert ctrl._solve.__name__ == "solve"  # the public path ran
    np.testing.assert_array_equal(fast["u_cmd"], ref["u_cmd"])
    np.testing.assert_array_equal(fast.signals["mpc_iterations"], ref.signals["mpc_iterations"])
