"""tsfnn.controllers.fuzzy_neural.identification against theory, outside MuJoCo: a pure linear plant with a known
A, sampled exactly (scipy's expm) with the force held over each period, as the loop holds it."""

import numpy as np
import pytest
from scipy.linalg import expm

from tsfnn.config import PlantConfig
from tsfnn.controllers.fuzzy_neural.identification import WindowLeastSquares, one_period_regression
from tsfnn.linear_model import plant_matrices

DT = 0.001  # s, the paper scenario's control period


def _sampled(A, B, dt=DT):
    """(Phi, Gamma) of dx/dt = A x + B u with u held over dt."""
    M = np.zeros((5, 5))
    M[:4, :4], M[:4, 4] = A, B
    Md = expm(M * dt)
    return Md[:4, :4], Md[:4, 4]


def _tustin(A, dt=DT):
    """A_T = (2/dt) (Phi - I)(Phi + I)^-1: what the trapezoid regression identifies exactly for u = 0."""
    Phi = expm(A * dt)
    return (2.0 / dt) * (Phi - np.eye(4)) @ np.linalg.inv(Phi + np.eye(4))


def _run(ls, A, B, x, u, Phi=None, Gam=None):
    """Feed the window the periods of x_{k+1} = Phi x_k + Gamma u_k; returns (last fit, x at the end)."""
    if Phi is None:
        Phi, Gam = _sampled(A, B)
    fit = None
    for uk in u:
        xn = Phi @ x + Gam * uk
        out = ls.update(*one_period_regression(x, xn, uk, B, DT))
        fit = out if out is not None else fit
        x = xn
    return fit, x


@pytest.mark.parametrize("factor", [1.0, 50.0])
def test_free_response_identifies_the_bilinear_transform_exactly(factor):
    A, B, _ = plant_matrices(PlantConfig(), {"K_a": factor, "K_t": factor})
    ls = WindowLeastSquares(20, 1e8)
    fit, _ = _run(ls, A, B, np.array([0.02, 0.02, 0.02, 0.02]), np.zeros(20))
    A_T = _tustin(A)
    assert np.linalg.norm(fit - A_T) <= 1e-7 * np.linalg.norm(A)
    # A_T = A (1 + O((omega dt)^2 / 12)): the x50 wheel-hop mode, omega ~ 496 rad/s, gives 2 %
    omega = np.abs(np.linalg.eigvals(A)).max()
    assert np.linalg.norm(A_T - A) <= (omega * DT) ** 2 / 12 * 1.5 * np.linalg.norm(A)


@pytest.mark.parametrize("factor", [1.0, 50.0])
def test_held_random_force_identifies_A_within_the_trapezoid_error(factor):
    A, B, _ = plant_matrices(PlantConfig(), {"K_a": factor, "K_t": factor})
    u = 1000.0 * np.random.default_rng(1).standard_normal(200)  # N, held over each period
    fit, _ = _run(WindowLeastSquares(50, 1e8), A, B, np.zeros(4), u)
    rel = np.linalg.norm(fit - A) / np.linalg.norm(A)
    omega = np.abs(np.linalg.eigvals(A)).max()
    assert rel <= (omega * DT) ** 2 / 12 * 1.5
    assert rel > 0.0


def test_forgets_the_old_plant_one_window_after_a_change():
    plant = PlantConfig()
    A1, B, _ = plant_matrices(plant)
    A2, _, _ = plant_matrices(plant, {"K_a": 50.0, "K_t": 50.0})
    n = 20
    ls = WindowLeastSquares(n, 1e8)
    fit, x = _run(ls, A1, B, np.full(4, 0.02), np.zeros(100))
    assert np.linalg.norm(fit - _tustin(A1)) <= 1e-7 * np.linalg.norm(A1)
    Phi2, Gam2 = _sampled(A2, B)
    fit, x = _run(ls, A2, B, x, np.zeros(n - 1), Phi2, Gam2)  # the window still holds one old period
    assert np.linalg.norm(fit - _tustin(A2)) > 1e-3 * np.linalg.norm(A2)
    fit, x = _run(ls, A2, B, x, np.zeros(1), Phi2, Gam2)  # now only new periods
    assert np.linalg.norm(fit - _tustin(A2)) <= 1e-7 * np.linalg.norm(A2)


def test_holds_when_the_window_does_not_determine_A():
    A, B, _ = plant_matrices(PlantConfig())
    ls = WindowLeastSquares(10, 1e6)
    assert _run(ls, A, B, np.zeros(4), np.zeros(30))[0] is None  # at rest: every column zero
    assert ls.condition == np.inf
    # a state that moves along one direction only: rank 1, so the condition number is far above the limit
    ls.reset()
    v = np.array([1.0, 0.5, 0.2, 0.1])
    for k in range(12):
        x0, x1 = v * 0.9**k, v * 0.9 ** (k + 1)
        assert ls.update(*one_period_regression(x0, x1, 0.0, B, DT)) is None
    assert ls.condition > 1e6
    # the window is not full before n samples
    ls = WindowLeastSquares(10, 1e6)
    assert _run(ls, A, B, np.full(4, 0.02), np.zeros(9))[0] is None


def test_regression_is_the_mean_derivative_and_the_trapezoid():
    B = np.array([0.0, 0.0025, 0.0, -0.025])
    y, phi = one_period_regression([0.0, 1.0, 2.0, 3.0], [1.0, 1.0, 4.0, 3.0], 100.0, B, 0.5)
    np.testing.assert_allclose(y, [2.0, -0.25, 4.0, 2.5])
    np.testing.assert_allclose(phi, [0.5, 1.0, 3.0, 3.0])


@pytest.mark.parametrize("n, cond", [(3, 1e6), (4.5, 1e6), (10, 0.5), (10, float("nan"))])
def test_bad_arguments(n, cond):
    with pytest.raises(ValueError):
        WindowLeastSquares(n, cond)


# --------------------------------------------------------------------------------------------- in the loop
#
# The T-S FNN with update = "identification" on the ideal quarter car (MuJoCo), before and after the paper's x50
# fault: a short run from the paper's x0 on a flat road, the fault at 0.25 s, the free response excites all modes.

from tsfnn.config import ConfigError, load_experiment  # noqa: E402
from tsfnn.controllers import build_controller  # noqa: E402
from tsfnn.linear_model import identification_error  # noqa: E402
from tsfnn.sim import simulate  # noqa: E402

PAPER = __import__("pathlib").Path(__file__).resolve().parents[1] / "experiments" / "paper.toml"
SHORT = ["sim.duration=0.5", "road.type=flat", "faults.0.time=0.25", "controller.update=identification"]


def _ratio(traj, plant):
    """||sum_i w_i A_i - A||_F / ||A||_F per row, A with the coefficients in force."""
    err = identification_error(traj, plant)
    c = traj.columns
    norm = np.array(
        [
            np.linalg.norm(plant_matrices(plant, {"K_a": ka / plant.K_a, "K_t": kt / plant.K_t})[0])
            for ka, kt in zip(c["K_a"][::100], c["K_t"][::100])
        ]
    )
    return err[::100] / norm, c["t"][::100]


def test_identifies_A_in_the_loop_before_and_after_the_fault():
    config = load_experiment(PAPER, SHORT)
    traj = simulate(config)
    assert traj.divergence is None
    ratio, t = _ratio(traj, config.plant)
    # one window (20 ms) after the start and after the fault the model is the plant's within the trapezoid error
    assert np.all(ratio[(t >= 0.05) & (t < 0.25)] < 1e-3)
    assert np.all(ratio[t >= 0.3] < 0.05)
    assert ratio[(t >= 0.25) & (t < 0.3)].max() > 0.5  # the old model, until the window has forgotten it
    # the paper's law does not identify (docs/paper.md): the same run with update = "paper"
    paper = simulate(load_experiment(PAPER, SHORT[:-1]))
    assert _ratio(paper, config.plant)[0][-1] > 0.9


def test_identification_leaves_every_consequent_equal():
    config = load_experiment(PAPER, SHORT + ["sim.duration=0.1"])
    controller = build_controller(config.controller, config.plant, config.sim.control_period)
    simulate(config, controller=controller)
    A = controller.A
    assert np.abs(A).max() > 1.0
    np.testing.assert_allclose(A, np.broadcast_to(A[0], A.shape), rtol=0, atol=1e-9 * np.abs(A).max())


@pytest.mark.parametrize(
    "override, key, words",
    [
        ('controller.update="identify"', "controller.update", "'identification'"),
        ("controller.ident_window_periods=3", "controller.ident_window_periods", ">= 4"),
        ("controller.ident_window_periods=20.5", "controller.ident_window_periods", "integer"),
        ("controller.ident_max_condition=0.5", "controller.ident_max_condition", ">= 1"),
    ],
)
def test_bad_keys_are_one_line_errors(override, key, words):
    with pytest.raises(ConfigError) as info:
        load_experiment(PAPER, [override])
    message = str(info.value)
    assert "\n" not in message and message.startswith(key) and words in message, message
