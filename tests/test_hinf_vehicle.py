"""The whole-vehicle H-infinity design (``[controller] type = "hinf"``, ``design = "vehicle"``) against theory: the
closed loop's norm, the lifted interconnection against the vehicle's linear model, the decoupled half car against its
two quarter cars, the sampled-data loop as it runs in MuJoCo, the keys."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from tsfnn.config import ConfigError, VehicleConfig, experiment_from_mapping, load_experiment
from tsfnn.controllers import controller_config_from_mapping, hinf
from tsfnn.sim import simulate
from tsfnn.vehicles import FullCar, HalfCar, trajectory_state

control = pytest.importorskip("control")
pytest.importorskip("slycot")

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def _uncoupled_half_car() -> HalfCar:
    """A half car whose corners are uncoupled: I_yy of the half body = m a b (dynamic index 1), a != b."""
    a, b, m_s = 1.1, 1.6, 1460.0
    return HalfCar(VehicleConfig(type="half_car", m_s=m_s, I_yy=2 * (m_s / 2) * a * b, a=a, b=b))


def _car(kind: str):
    return {"half_car": HalfCar, "full_car": FullCar}[kind](VehicleConfig(type=kind))


def _lft(P, K, nmeas: int, ncon: int):
    """T_{w -> e} of P closed by u = K y, written out here (P's D22 = 0): not the interconnection hinf uses."""
    n_w, n_e = P.ninputs - ncon, P.noutputs - nmeas
    A, B1, B2 = P.A, P.B[:, :n_w], P.B[:, n_w:]
    C1, C2 = P.C[:n_e], P.C[n_e:]
    D11, D12, D21, D22 = P.D[:n_e, :n_w], P.D[:n_e, n_w:], P.D[n_e:, :n_w], P.D[n_e:, n_w:]
    assert not np.any(D22)
    Ak, Bk, Ck, Dk = K.A, K.B, K.C, K.D
    Acl = np.block([[A + B2 @ Dk @ C2, B2 @ Ck], [Bk @ C2, Ak]])
    Bcl = np.vstack([B1 + B2 @ Dk @ D21, Bk @ D21])
    Ccl = np.hstack([C1 + D12 @ Dk @ C2, D12 @ Ck])
    return control.ss(Acl, Bcl, Ccl, D11 + D12 @ Dk @ D21)


@pytest.mark.parametrize(("kind", "beta"), [("half_car", 0.01), ("half_car", 0.5), ("full_car", 0.01)])
def test_every_whole_vehicle_synthesis_reaches_its_gamma(kind, beta):
    cfg = hinf.Config(beta=beta, design="vehicle")
    car = _car(kind)
    d = hinf.design_vehicle(cfg, hinf.VehicleModel.of(car))
    n_c = len(car.corner_names)
    n = car.n_dof
    assert (d.P.nstates, d.P.ninputs, d.P.noutputs) == (2 * n + 4 * n_c, 4 * n_c, 5 * n_c)
    assert d.order == d.P.nstates  # full order
    syn = d.synthesis
    cl = _lft(d.P, d.K, 2 * n_c, n_c)
    assert np.linalg.eigvals(cl.A).real.max() < 0
    norm = float(control.linfnorm(cl)[0])
    assert norm == pytest.approx(syn.gamma_achieved, rel=1e-6)
    # reaches the gamma it was designed for, and not below the optimum the bisection bracketed (gamma_rtol)
    assert norm <= syn.gamma_design * (1 + 1e-6)
    assert norm >= syn.gamma_min * (1 - cfg.gamma_rtol)
    # the largest singular value on a frequency grid stays below the norm and comes close to it
    w = np.logspace(-1, 3, 200)
    peak = max(np.linalg.svd(cl(1j * wi), compute_uv=False)[0] for wi in w)
    assert norm * 0.9 < peak <= norm * (1 + 1e-9)


def test_balanced_truncation_of_the_whole_vehicle_law_gives_the_order_asked_and_cannot_beat_the_optimum():
    car = _car("half_car")
    model = hinf.VehicleModel.of(car)
    full = hinf.design_vehicle(hinf.Config(design="vehicle"), model)
    cfg = hinf.Config(design="vehicle", order=10)
    d = hinf.design_vehicle(cfg, model)
    assert d.order == 10 and d.controller.nstates == 10 + 2  # K, then ActNom on each actuator
    cl = _lft(d.P, d.K, 4, 2)
    assert np.linalg.eigvals(cl.A).real.max() < 0
    assert d.gamma_K == pytest.approx(float(control.linfnorm(cl)[0]), rel=1e-6)
    assert d.gamma_K >= full.synthesis.gamma_min * (1 - cfg.gamma_rtol)  # measured: 0.606 against 0.567


def test_the_design_plant_is_the_vehicles_linear_model_with_the_road_displacement_as_input():
    """From each wheel's road z_r_c (d1_c = z_r_c / Wroad) and each actuator's command u_c (kN, through ActNom), the
    measured travel and body accelerations are the vehicle's linear model's, dz_r = s z_r, on the full car."""
    cfg = hinf.Config(design="vehicle")
    car = _car("full_car")
    model = hinf.VehicleModel.of(car)
    P = hinf.generalized_vehicle_plant(cfg, model)
    A, B, E, _ = (*car.linear_model(), None)
    n, n_c = car.n_dof, 4
    C_sd = np.hstack([car.J_a, np.zeros_like(car.J_a)])
    for w in (0.3, 6.0, 60.0, 400.0):
        s = 1j * w
        R = np.linalg.inv(s * np.eye(2 * n) - A)
        G = P(s)  # (5 n_c, 4 n_c)
        road = R @ (E[:, 0::2] + s * E[:, 1::2])  # x per z_r_c
        act = FORCE_N_PER_KN / (1 + s / cfg.actuator_bandwidth)
        force = R @ B * act  # x per u_c (kN)
        for X, col in ((road * cfg.road_weight, slice(0, n_c)), (force, slice(3 * n_c, 4 * n_c))):
            sd = C_sd @ X
            ab = car.J_s @ (s * X[n:])  # the acceleration of the chassis point above each corner: s dq
            np.testing.assert_allclose(G[3 * n_c : 4 * n_c, col], sd, rtol=1e-9, atol=1e-12 * np.abs(sd).max())
            np.testing.assert_allclose(G[4 * n_c :, col], ab, rtol=1e-9, atol=1e-12 * np.abs(ab).max())


FORCE_N_PER_KN = hinf.FORCE_UNIT_N


@pytest.mark.parametrize("beta", [0.01, 0.5])
def test_on_uncoupled_corners_the_whole_vehicle_problem_is_its_two_quarter_cars(beta):
    """I_yy = m a b: the chassis points above the axles move independently, so the lifted interconnection is the
    two corners' quarter-car interconnections side by side (permuted), and the whole-vehicle gamma the worse of the
    two quarter-car gammas (exact in theory with the body point above each corner as the comfort output; here
    within the bisection's bracket). beta = 0.01 and 0.5 make a different corner the worse one."""
    cfg = hinf.Config(beta=beta, design="vehicle")
    car = _uncoupled_half_car()
    whole = hinf.design_vehicle(cfg, hinf.VehicleModel.of(car))
    quarters = [hinf.design(cfg, p) for p in car.corner_plants()]
    # the interconnection: channel k of corner i of every group is input / output i + n_c k of the whole
    Pw = whole.P
    for w in (0.5, 8.0, 70.0):
        G = Pw(1j * w)
        for i, q in enumerate(quarters):
            Gq = q.P(1j * w)  # (5, 4)
            rows, cols = [i + 2 * k for k in range(5)], [i + 2 * k for k in range(4)]
            np.testing.assert_allclose(G[np.ix_(rows, cols)], Gq, rtol=1e-9, atol=1e-12 * np.abs(Gq).max())
            other = [1 - i + 2 * k for k in range(4)]
            assert np.abs(G[np.ix_(rows, other)]).max() < 1e-9 * np.abs(Gq).max()  # no coupling
    gammas = [q.synthesis.gamma_min for q in quarters]
    assert abs(gammas[0] - gammas[1]) > 0.02 * max(gammas)  # the two corners differ
    assert whole.synthesis.gamma_min == pytest.approx(max(gammas), rel=cfg.gamma_rtol)


def _sampled_loop(car, law, T: float):
    """The loop as the bench runs it, on the vehicle's linear model: the plant exact over the control period with
    the force held, y(k) = [J_a q(k), (J_s dq(k) - J_s dq(k - 1)) / T], the law's discrete state space. State
    [x (2 n), p = J_s dq(k - 1) (n_c), xk]; returns its transition matrix and the map to the forces u(k)."""
    A, B, _ = car.linear_model()
    n2, n_c = A.shape[0], B.shape[1]
    M = np.zeros((n2 + n_c, n2 + n_c))
    M[:n2, :n2], M[:n2, n2:] = A, B
    Phi = expm(M * T)
    F, G = Phi[:n2, :n2], Phi[:n2, n2:]
    zero = np.zeros_like(car.J_a)
    C_sd, C_v = np.hstack([car.J_a, zero]), np.hstack([zero, car.J_s])
    Cy = np.vstack([C_sd, C_v / T])  # y = Cy x + Dp p
    Dp = np.vstack([np.zeros((n_c, n_c)), -np.eye(n_c) / T])
    Ad, Bd, Cd, Dd = law.Ad, law.Bd, law.Cd, law.Dd
    nk = Ad.shape[0]
    Cu = np.hstack([Dd @ Cy, Dd @ Dp, Cd])  # u(k) from the state
    Tr = np.zeros((n2 + n_c + nk,) * 2)
    Tr[:n2] = np.hstack([F, np.zeros((n2, n_c + nk))]) + G @ Cu
    Tr[n2 : n2 + n_c, :n2] = C_v
    Tr[n2 + n_c :] = np.hstack([Bd @ Cy, Bd @ Dp, Ad])
    return Tr, Cu


@pytest.mark.parametrize("kind", ["half_car", "full_car"])
def test_the_loop_in_mujoco_is_the_stable_sampled_data_loop_on_the_linear_model(kind):
    """Continuous: the law closed on the vehicle's linear model is stable. Sampled as it runs (ZOH force over the
    control period, the accelerometer as the velocity difference): spectral radius < 1, and a MuJoCo run from a
    heave and a pitch on a flat road follows that recursion."""
    car = _car(kind)
    n, n_c = car.n_dof, len(car.corner_names)
    x0 = np.zeros(2 * n)
    x0[0], x0[1] = 0.004, 0.002
    cfg = experiment_from_mapping(
        {
            "vehicle": {"type": kind},
            "controller": {"type": "hinf", "design": "vehicle"},
            "sim": {"duration": 2.0, "initial_state": x0.tolist()},
        }
    )
    law = hinf.build_vehicle(cfg.controller, car, cfg.sim.control_period)
    assert law.Cd.shape[0] == n_c
    # continuous: plant x' = A x + B fs, y = [J_a q, J_s dq'], the law y -> fs (N)
    A, B, _ = car.linear_model()
    K = law.design.controller
    zero = np.zeros_like(car.J_a)
    Cy = np.vstack([np.hstack([car.J_a, zero]), car.J_s @ A[n:]])
    Dy = np.vstack([np.zeros((n_c, n_c)), car.J_s @ B[n:]])
    assert not np.any(K.D)  # strictly proper (ActNom), so y's feedthrough of fs closes no algebraic loop
    Acl = np.block([[A, B @ K.C], [K.B @ Cy, K.A + K.B @ Dy @ K.C]])
    assert np.linalg.eigvals(Acl).real.max() < 0
    T = cfg.sim.control_period
    Tr, Cu = _sampled_loop(car, law, T)
    assert np.abs(np.linalg.eigvals(Tr)).max() < 1.0
    traj = simulate(cfg)
    every = cfg.sim.control_every
    x = trajectory_state(traj, car)[::every]
    u = np.column_stack([traj[f"u_{c}"] for c in car.corner_names])[::every]
    assert np.abs(u).max() < 0.5 * car.config.u_max  # inside the limit: the linear loop is the loop
    z = np.concatenate([x0, np.hstack([zero, car.J_s]) @ x0, np.zeros(Tr.shape[0] - 2 * n - n_c)])  # ab(0) = 0
    pred_x, pred_u = [], []
    for _ in range(len(x)):
        pred_x.append(z[: 2 * n])
        pred_u.append(Cu @ z)
        z = Tr @ z
    scale = np.abs(x).max()
    assert np.abs(np.array(pred_x) - x).max() < 1e-6 * scale
    assert np.abs(np.array(pred_u) - u).max() < 1e-5 * np.abs(u).max()
    assert len(traj.signals) == 2 * n_c and f"sd_m_{car.corner_names[0]}" in traj.signals


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ({"type": "hinf", "design": "whole"}, "controller.design"),
        ({"type": "hinf", "design": "vehicle", "beta": -0.1}, "controller.beta"),
    ],
)
def test_config_errors_name_the_key(table, key):
    with pytest.raises(ConfigError) as err:
        controller_config_from_mapping(table)
    assert err.value.key == key
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("kind", "table", "key", "words"),
    [
        ("full_car", '{type="hinf",design="vehicles"}', "controller.design", "'vehicle'"),
        ("half_car", '{type="hinf",design="vehicle",order=3}', "controller.order", "does not stabilise"),
    ],
)
def test_bad_keys_through_tsfnn_run_are_one_line_and_exit_2(kind, table, key, words, tmp_path, capsys):
    from tsfnn.cli import main

    out = tmp_path / "run"
    code = main(["run", str(EXPERIMENTS / f"{kind}.toml"), "--out", str(out), "--set", f"controller={table}", "--quiet",
                 "--no-figures"])  # fmt: skip
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and key in err and words in err, err
    assert not out.exists()


def test_the_full_car_experiment_runs_with_it(tmp_path):
    """``tsfnn run experiments/full_car.toml`` with the whole-vehicle H-infinity, shortened; the resolved config
    keeps ``design`` and runs again as it ran."""
    from tsfnn.cli import main

    out = tmp_path / "run"
    sets = ["--set", "sim.duration=0.5", "--set", 'controller={type="hinf",design="vehicle"}']
    assert main(["run", str(EXPERIMENTS / "full_car.toml"), "--out", str(out), *sets, "--quiet", "--no-figures"]) == 0
    for name in ("trajectory.parquet", "metrics.json", "config.resolved.toml", "run.json"):
        assert (out / name).is_file(), name
    cfg = load_experiment(out / "config.resolved.toml")
    assert cfg.controller.TYPE == "hinf" and cfg.controller.design == "vehicle"
