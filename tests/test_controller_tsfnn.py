"""tsfnn.controllers.fuzzy_neural.controller: the paper's control law (17), compensator (19)-(20), update law
(21), in and out of the loop."""

from __future__ import annotations

import dataclasses
import tomllib

import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov

from tsfnn.config import ConfigError, PlantConfig, dumps_toml, experiment_from_mapping, to_mapping
from tsfnn.controllers import build_controller
from tsfnn.controllers.fuzzy_neural import controller as tsfnn
from tsfnn.linear_model import A_HAT_SIGNALS
from tsfnn.sim import simulate

PLANT = PlantConfig()


def _controller(**kw) -> tsfnn.TSFNNController:
    return tsfnn.build(tsfnn.Config(**kw), PLANT, 0.001)


def _experiment(controller: dict, duration: float = 10.0, **sim) -> dict:
    return {
        "sim": {"duration": duration, "initial_state": [0.02] * 4, **sim},
        "controller": {"type": "tsfnn", **controller},
    }


def _random_spd(rng, n=4):
    M = rng.normal(size=(n, n))
    return M @ M.T + n * np.eye(n)


# ------------------------------------------------------------------------------------------- config


def test_defaults_are_the_papers():
    c = tsfnn.Config()
    assert c.TYPE == "tsfnn"
    assert (c.eta, c.lam, c.Q, c.t1) == (0.001, 2.0, 20.0, 0.5)
    assert (c.k, c.gamma) == (10.0, 10.0)  # not in the paper: docs/tsfnn_gains.md
    assert (c.rules, c.membership, c.b_sign, c.update_with_gamma) == ("grid", "gaussian", "physical", False)
    assert c.ranges == (-10000.0, 10000.0) and c.reference == (0.0,) * 4 and c.implementation == "fast"
    assert experiment_from_mapping({}).controller == c  # the default controller of an experiment


def test_lambda_key_round_trips_through_toml():
    data = {
        "type": "tsfnn",
        "lambda": [1, 2, 3, 4],
        "Q": [[20, 1, 0, 0], [1, 20, 0, 0], [0, 0, 20, 0], [0, 0, 0, 20]],
        "k": [0, 1, 2, 3],
        "ranges": [[-1, 1]] * 5,
    }
    c = experiment_from_mapping({"controller": data}).controller
    assert c.lambda_ == (1, 2, 3, 4) and c.lam == (1, 2, 3, 4)
    text = dumps_toml({"controller": to_mapping(c)})
    assert tomllib.loads(text)["controller"]["lambda"] == [1, 2, 3, 4]  # the key is "lambda"
    again = experiment_from_mapping(tomllib.loads(text)).controller
    assert again == c and hash(again) == hash(c)
    assert dataclasses.replace(c, lambda_=3.0).lam == 3.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.eta = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(
    "bad, key",
    [
        ({"lambda": 0.0}, "controller.lambda"),
        ({"lambda": -2.0}, "controller.lambda"),
        ({"lambda": [2, 2, -1, 2]}, "controller.lambda"),
        ({"lambda": [2, 2]}, "controller.lambda"),
        ({"Q": 0.0}, "controller.Q"),
        ({"Q": [20, 20, -1, 20]}, "controller.Q"),
        ({"Q": [[1, 2, 0, 0], [2, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, "controller.Q"),  # symmetric, indefinite
        ({"Q": [[1, 0.5, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, "controller.Q"),  # not symmetric
        ({"Q": "20"}, "controller.Q"),
        ({"t1": 0.0}, "controller.t1"),
        ({"t1": 1.0}, "controller.t1"),
        ({"k": -1.0}, "controller.k"),
        ({"gamma": [1, 1, 1, -0.1]}, "controller.gamma"),
        ({"eta": -0.1}, "controller.eta"),
        ({"ranges": [1.0, -1.0]}, "controller.ranges"),
        ({"ranges": [[-1, 1]] * 4}, "controller.ranges"),
        ({"rules": "full"}, "controller.rules"),
        ({"b_sign": "negative"}, "controller.b_sign"),
        ({"lambda_": 2.0}, "controller.lambda_"),
    ],
)
def test_invalid_config_names_the_key(bad, key):
    with pytest.raises(ConfigError) as err:
        experiment_from_mapping({"controller": {"type": "tsfnn", **bad}})
    assert err.value.key == key
    assert str(err.value).startswith(key + ": ")


# ------------------------------------------------------------------------------------------- design


def test_gamma_solves_the_lyapunov_equation():
    rng = np.random.default_rng(0)
    for _ in range(20):
        lam = rng.uniform(0.1, 10.0, size=4)
        Q = _random_spd(rng)
        Lambda = tsfnn.lambda_matrix(lam.tolist())
        Gamma = tsfnn.lyapunov_matrix(Lambda, Q)
        residual = Lambda.T @ Gamma + Gamma @ Lambda + Q
        assert np.abs(residual).max() <= 1e-12 * np.abs(Q).max()
        np.testing.assert_allclose(Gamma, solve_continuous_lyapunov(Lambda.T, -Q), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(Gamma, Gamma.T, rtol=0, atol=0)
        assert np.linalg.eigvalsh(Gamma).min() > 0  # Lemma 1: Gamma = Gamma^T > 0
    # the paper's values: Lambda = -2 I, Q = 20 I gives Gamma = 20 / (2 * 2) I = 5 I
    np.testing.assert_allclose(_controller().Gamma, 5.0 * np.eye(4), rtol=1e-14)


def test_input_matrix_and_its_pseudo_inverse():
    c = _controller()
    np.testing.assert_allclose(c.B, [0, 1 / 400.0, 0, -1 / 40.0])
    assert abs(c.B_pinv @ c.B - 1.0) < 1e-14  # (B^T B)^-1 B^T B = 1
    np.testing.assert_allclose(c.B_pinv, np.linalg.pinv(c.B.reshape(4, 1)).ravel(), rtol=1e-14)
    np.testing.assert_allclose(_controller(b_sign="paper").B, [0, 1 / 400.0, 0, 1 / 40.0])


def test_compensator_is_continuous_across_the_boundary_layer():
    k = np.array([1.0, 10.0, 100.0, 1000.0])
    gamma = np.array([0.01, 0.1, 1.0, 10.0])
    for eps in (1e-3, 1e-6, 1e-9):
        for side in (1.0, -1.0):
            inside = tsfnn.compensator(side * gamma * (1 - eps), k, gamma)
            outside = tsfnn.compensator(side * gamma * (1 + eps), k, gamma)
            np.testing.assert_allclose(outside, side * k)
            assert np.all(np.abs(outside - inside) <= k * eps * (1 + 1e-9))  # Lipschitz k / gamma, no jump
    np.testing.assert_allclose(tsfnn.compensator(0.5 * gamma, k, gamma), 0.5 * k)  # linear inside
    np.testing.assert_allclose(tsfnn.compensator(gamma, k, gamma), k)  # at the edge both branches agree
    # gamma = 0 is eq. (19), the sign law, discontinuous at 0
    np.testing.assert_allclose(tsfnn.compensator([-1e-9, 0, 1e-9, 5], k, 0.0), [-1, 0, 100, 1000])
    # the controller's u_s signal follows the same law: x = e chosen so that e_Delta = Gamma e crosses gamma
    c = _controller(k=[1.0, 2.0, 3.0, 4.0], gamma=0.5, eta=0.0)
    for s in (0.9999, 1.0, 1.0001):
        c.compute(0.0, np.full(4, s * 0.5 / 5.0), 0.0)  # Gamma = 5 I
        np.testing.assert_allclose(c.signals()[21:25], np.array([1.0, 2.0, 3.0, 4.0]) * min(s, 1.0), rtol=1e-12)


def test_force_is_eq_17():
    """u = (B^T B)^-1 B^T (-sum w_i A_i x_xi + Lambda e - u_s), written out against the controller's signals."""
    rng = np.random.default_rng(1)
    c = _controller(
        k=[0.5, 1.0, 2.0, 3.0], gamma=[0.1, 0.2, 0.3, 0.4], reference=[0.01, 0, -0.01, 0], lambda_=[1, 2, 3, 4], eta=0.0
    )
    c.A[...] = rng.normal(size=c.A.shape)
    for _ in range(10):
        x, u_prev = rng.normal(size=4) * 0.05, float(rng.uniform(-3000, 3000))
        u = c.compute(0.0, x, u_prev)
        z = np.append(0.5 * x, u_prev)
        w = c.rules.firing_reference(z)
        A_hat = np.einsum("i,ijk->jk", w, c.A.reshape(-1, 4, 4))
        e = x - np.array([0.01, 0, -0.01, 0])
        e_delta = c.Gamma @ e
        u_s = np.array([kj * np.clip(d / g, -1, 1) for kj, d, g in zip([0.5, 1, 2, 3], e_delta, [0.1, 0.2, 0.3, 0.4])])
        B = c.B.reshape(4, 1)
        expected = (np.linalg.inv(B.T @ B) @ B.T @ (-A_hat @ (0.5 * x) - np.diag([1, 2, 3, 4]) @ e - u_s)).item()
        assert abs(u - expected) <= 1e-12 * max(1.0, abs(expected))
        sig = dict(zip(c.signal_names, c.signals()))
        np.testing.assert_allclose([sig[n] for n in A_HAT_SIGNALS], A_hat.ravel(), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose([sig[f"e_delta_{j}"] for j in range(1, 5)], e_delta, rtol=1e-12)
        np.testing.assert_allclose([sig[f"u_s_{j}"] for j in range(1, 5)], u_s, rtol=1e-12)
        assert sig["u_ls"] == u and abs(sig["e_norm"] - np.linalg.norm(e)) < 1e-15
        assert abs(sig["w_max"] - w.max()) < 1e-15


def test_signal_names():
    c = _controller()
    assert set(A_HAT_SIGNALS) <= set(c.signal_names)
    assert c.signal_names[:16] == A_HAT_SIGNALS
    assert c.signal_names[16:] == (
        "e_norm",
        "e_delta_1",
        "e_delta_2",
        "e_delta_3",
        "e_delta_4",
        "u_s_1",
        "u_s_2",
        "u_s_3",
        "u_s_4",
        "u_ls",
        "w_max",
    )
    assert c.signals().shape == (len(c.signal_names),) and c.signals().dtype == np.float64


# ------------------------------------------------------------------------------------------- update law and Lyapunov


def _adaptation_terms(with_gamma: bool, weighted_V: bool, gamma_is_identity: bool = False):
    """The adaptation terms of dV/dt, eqs. (24)-(26), with the controller's own update dA_i/dt.

    cross = e^T Gamma sum_i w_i Atilde_i x_xi  (from de/dt of eq. 18),
    param = (1/eta) sum_i tr(Atilde_i^T W dAtilde_i/dt),  W = Gamma (V of eq. 22) or I (the unweighted V),
    with Atilde_i = A*_i - A_i, so dAtilde_i/dt = -dA_i/dt, and dA_i/dt measured from one control period.
    """
    rng = np.random.default_rng(7)
    if gamma_is_identity:
        lam, Q = [0.5] * 4, np.eye(4)  # Gamma = Q / (2 lambda) = I
    else:
        lam, Q = rng.uniform(0.5, 5.0, size=4).tolist(), _random_spd(rng)
    eta, dt = 0.37, 0.001
    c = tsfnn.build(
        tsfnn.Config(
            eta=eta, lambda_=lam, Q=Q.tolist(), update_with_gamma=with_gamma, rules="diagonal", ranges=[-0.1, 0.1]
        ),
        PLANT,
        dt,
    )
    Gamma = c.Gamma
    assert gamma_is_identity or np.abs(Gamma - Gamma[0, 0] * np.eye(4)).max() > 0.1  # not a multiple of I
    c.A[...] = rng.normal(size=c.A.shape)
    A_star = rng.normal(size=(c.rules.n_rules, 4, 4))
    x, u_prev = rng.normal(size=4) * 0.5, 120.0
    A_before = c.A.reshape(-1, 4, 4).copy()
    w = c.rules.firing(np.append(0.5 * x, u_prev))
    c.compute(0.0, x, u_prev)
    dA_dt = (c.A.reshape(-1, 4, 4) - A_before) / dt  # the controller's law, per unit time
    A_tilde, dA_tilde = A_star - A_before, -dA_dt
    e, x_xi = x - c.r, 0.5 * x
    cross = e @ Gamma @ np.einsum("i,ijk->jk", w, A_tilde) @ x_xi
    W = Gamma if weighted_V else np.eye(4)
    param = sum(np.trace(A_tilde[i].T @ W @ dA_tilde[i]) for i in range(len(w))) / eta
    return cross, param


def test_update_law_21_cancels_the_adaptation_terms_of_V_22():
    """With V of eq. (22), whose parameter term is weighted by Gamma, eq. (21) as printed cancels for any Gamma."""
    cross, param = _adaptation_terms(with_gamma=False, weighted_V=True)
    assert abs(cross) > 1e-2
    assert abs(cross + param) <= 1e-9 * abs(cross)


def test_update_law_with_gamma_cancels_the_adaptation_terms_of_the_unweighted_V():
    cross, param = _adaptation_terms(with_gamma=True, weighted_V=False)
    assert abs(cross) > 1e-2
    assert abs(cross + param) <= 1e-9 * abs(cross)


def test_mismatched_law_and_V_do_not_cancel_unless_gamma_is_identity():
    for with_gamma, weighted in ((False, False), (True, True)):
        cross, param = _adaptation_terms(with_gamma, weighted)
        assert abs(cross + param) > 0.05 * abs(cross)
        cross, param = _adaptation_terms(with_gamma, weighted, gamma_is_identity=True)
        assert abs(cross + param) <= 1e-9 * abs(cross)


def test_dV_dt_along_the_ideal_error_dynamics_is_minus_half_eQe():
    """Eqs. (22)-(28) with the compensator and disturbance terms set to 0: a finite difference of V itself.

    de/dt = Lambda e + sum_i w_i Atilde_i x_xi (eq. 18 with d~ = u_s = 0), dAtilde_i/dt = -eta w_i e x_xi^T (eq. 21).
    V is quadratic, so the central difference along the flow is exact to rounding.
    """
    rng = np.random.default_rng(11)
    lam, Q, eta = rng.uniform(0.5, 5.0, size=4), _random_spd(rng), 0.37
    Lambda = tsfnn.lambda_matrix(lam.tolist())
    Gamma = tsfnn.lyapunov_matrix(Lambda, Q)
    h = 5
    w = rng.dirichlet(np.ones(h))
    A_tilde = rng.normal(size=(h, 4, 4))
    e, x_xi = rng.normal(size=4), rng.normal(size=4)

    def V(e_, At):
        return 0.5 * e_ @ Gamma @ e_ + sum(np.trace(At[i].T @ Gamma @ At[i]) for i in range(h)) / (2 * eta)

    de = Lambda @ e + np.einsum("i,ijk->jk", w, A_tilde) @ x_xi
    dAt = -eta * w[:, None, None] * np.outer(e, x_xi)[None]
    d = 1e-4
    numeric = (V(e + d * de, A_tilde + d * dAt) - V(e - d * de, A_tilde - d * dAt)) / (2 * d)
    np.testing.assert_allclose(numeric, -0.5 * e @ Q @ e, rtol=1e-7)


# ------------------------------------------------------------------------------------------- fast == reference


@pytest.mark.parametrize(
    "options",
    [
        {"eta": 200.0, "k": [0.5, 1.0, 0.5, 1.0], "gamma": 0.5},
        {
            "eta": 50.0,
            "k": [0.5, 1.0, 0.0, 2.0],
            "gamma": [0.1, 0.0, 1.0, 2.0],
            "rules": "diagonal",
            "membership": "triangular",
            "ranges": [[-0.05, 0.05], [-0.5, 0.5], [-0.05, 0.05], [-1, 1], [-3000, 3000]],
            "update_with_gamma": True,
            "reference": [0.005, 0.0, -0.002, 0.0],
            "t1": 0.3,
        },
        {"eta": 50.0, "k": 1.0, "gamma": 1.0, "b_sign": "paper", "ranges": [[-0.5, 0.5]] * 4 + [[-3000, 3000]]},
    ],
    ids=["grid-gaussian", "diagonal-triangular-gamma-law", "grid-paper-sign"],
)
def test_fast_equals_reference_over_a_run(options):
    fast = simulate(experiment_from_mapping(_experiment(options, duration=0.6)))
    ref = simulate(experiment_from_mapping(_experiment({**options, "implementation": "reference"}, duration=0.6)))
    assert fast.divergence is None and ref.divergence is None
    np.testing.assert_allclose(fast.state, ref.state, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast["u_cmd"], ref["u_cmd"], rtol=1e-12, atol=1e-9)
    A_fast = np.column_stack([fast.signals[s] for s in A_HAT_SIGNALS])
    A_ref = np.column_stack([ref.signals[s] for s in A_HAT_SIGNALS])
    assert np.abs(A_fast).max() > 1e-4  # the adaptation did move the model, so the comparison means something
    np.testing.assert_allclose(A_fast, A_ref, rtol=0, atol=1e-12 * max(1.0, np.abs(A_ref).max()))
    for name in fast.signals:
        np.testing.assert_allclose(fast.signals[name], ref.signals[name], rtol=1e-11, atol=1e-12, err_msg=name)


def test_reset_forgets_the_adaptation():
    c = _controller(eta=100.0, k=1.0)
    xs = np.random.default_rng(5).normal(size=(50, 4)) * 0.02
    first = [c.compute(0.0, x, 0.0) for x in xs]
    assert np.abs(c.A).max() > 0
    c.reset()
    assert np.all(c.A == 0) and np.all(c.signals() == 0)
    assert [c.compute(0.0, x, 0.0) for x in xs] == first


# ------------------------------------------------------------------------------------------- closed loop


def test_closed_loop_brings_e_below_1_mm_within_10_s():
    """Nominal plant, flat road, x0 = 0.02 each, the default controller."""
    cfg = experiment_from_mapping(_experiment({}, duration=10.0))
    traj = simulate(cfg)
    assert traj.divergence is None
    e = np.linalg.norm(traj.state, axis=1)
    above = np.nonzero(e >= 1e-3)[0]
    t_settle = traj["t"][above[-1] + 1]
    assert t_settle < 9.0  # and it stays below to 10 s
    assert e[-1] < 1e-4
    assert np.abs(traj["u"]).max() <= cfg.plant.u_max


def test_applied_force_never_exceeds_u_max():
    cfg = experiment_from_mapping(_experiment({"k": 100.0, "gamma": 0.01}, duration=1.0))
    traj = simulate(cfg)
    assert np.abs(traj["u_cmd"]).max() > cfg.plant.u_max  # the command does ask for more
    assert np.abs(traj["u"]).max() <= cfg.plant.u_max


def test_same_config_gives_a_bit_identical_trajectory():
    cfg = experiment_from_mapping(_experiment({"eta": 10.0, "k": 1.0}, duration=1.0))
    a, b = simulate(cfg), simulate(cfg)
    for name in a.columns:
        assert np.array_equal(a.columns[name], b.columns[name]), name
    for name in a.signals:
        assert np.array_equal(a.signals[name], b.signals[name]), name


def test_build_through_the_registry():
    cfg = experiment_from_mapping({"controller": {"type": "tsfnn", "rules": "diagonal"}})
    c = build_controller(cfg.controller, cfg.plant, cfg.sim.control_period)
    assert isinstance(c, tsfnn.TSFNNController) and c.rules.n_rules == 5 and c.A.shape == (5, 16)


@pytest.mark.slow
def test_paper_scenario_runs_its_20_s():
    """Table 1, x0 = 0.02, rock at 10 s, pothole at 10.5 s, K_a and K_t x50 at 10.05 s, the default T-S FNN."""
    cfg = experiment_from_mapping(
        {
            "sim": {"duration": 20.0, "initial_state": [0.02] * 4},
            "road": {
                "type": "sequence",
                "segments": [
                    {"type": "bump", "start": 10.0, "height": 0.03, "length": 0.3, "speed": 20.0},
                    {"type": "pothole", "start": 10.5, "height": 0.03, "length": 0.5, "speed": 20.0},
                ],
            },
            "faults": [{"time": 10.05, "K_a_factor": 50.0, "K_t_factor": 50.0}],
            "controller": {"type": "tsfnn"},
        }
    )
    traj = simulate(cfg)
    assert traj.divergence is None and len(traj) == 40000
    assert np.abs(traj["u"]).max() <= cfg.plant.u_max
    assert np.linalg.norm(traj.state[-1]) < 1e-3  # back on zero at 20 s
