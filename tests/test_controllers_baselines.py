"""The baselines: skyhook, LQR (against its Riccati prediction), backstepping (the body follows its filter)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from tsfnn.config import ConfigError, PlantConfig, experiment_from_mapping
from tsfnn.controllers import backstepping, build_controller, controller_config_from_mapping, lqr
from tsfnn.linear_model import plant_matrices
from tsfnn.metrics import compute_metrics
from tsfnn.sim import simulate

X0 = [0.02, 0.02, 0.02, 0.02]
ISO_C = {"type": "iso8608", "road_class": "C", "speed": 20.0, "seed": 0}
PAPER_ROAD = {
    "type": "sequence",
    "segments": [
        {"type": "bump", "start": 1.0, "height": 0.03, "length": 0.3, "speed": 20.0},
        {"type": "pothole", "start": 1.5, "height": 0.03, "length": 0.5, "speed": 20.0},
    ],
}


def _run(controller: dict, duration: float, **sections):
    data = {"controller": controller, "sim": {"duration": duration, "initial_state": sections.pop("x0", X0)}}
    data.update(sections)
    cfg = experiment_from_mapping(data)
    return cfg, simulate(cfg)


# --------------------------------------------------------------------------------------------- LQR


def test_lqr_riccati_solution_and_gain_match_the_cross_term_formulas():
    d = lqr.design(lqr.Config(), PlantConfig())
    A, B, Q, N, R, P = d.A, d.B, d.Q, d.N, d.R, d.P
    residual = A.T @ P + P @ A - (P @ B + N) @ np.linalg.solve(R, B.T @ P + N.T) + Q
    assert np.max(np.abs(residual)) < 1e-6 * np.max(np.abs(Q))
    np.testing.assert_allclose(d.K, np.linalg.solve(R, B.T @ P + N.T).ravel())
    # The cross term is there: body acceleration depends on u.
    p = PlantConfig()
    assert abs(N[1, 0]) > 0 and R[0, 0] > 1.0 / 3000.0**2
    np.testing.assert_allclose(R[0, 0], (1 / p.m_s) ** 2 + 1 / 3000.0**2, rtol=1e-12)
    # Dropping it (N = 0, R = 1/F^2) gives another gain: the test would notice if the code did.
    P0 = scipy.linalg.solve_continuous_are(A, B, Q, np.array([[1 / 3000.0**2]]))
    K0 = (B.T @ P0).ravel() * 3000.0**2
    assert np.max(np.abs(K0 - d.K)) > 0.05 * np.max(np.abs(d.K))


def test_lqr_closed_loop_is_hurwitz():
    d = lqr.design(lqr.Config(), PlantConfig())
    eig = np.linalg.eigvals(d.closed_loop)
    assert np.all(eig.real < -0.5), eig
    # And with the stored gain of the built controller.
    ctrl = build_controller(controller_config_from_mapping({"type": "lqr"}), PlantConfig(), 0.001)
    A, b, _ = plant_matrices(PlantConfig())
    assert np.all(np.linalg.eigvals(A - np.outer(b, ctrl.K)).real < 0)


def test_lqr_cost_in_simulation_equals_riccati_prediction():
    # Flat road, u_max far above the force needed, 5 s (slowest closed-loop pole -3.1 1/s: e^-15 of the cost left).
    cfg, traj = _run({"type": "lqr"}, 5.0, plant={"u_max": 1e6})
    ctrl = build_controller(cfg.controller, cfg.plant, cfg.sim.control_period)
    d = ctrl.design
    X, u = traj.state, traj.columns["u"]
    assert np.max(np.abs(u)) < 0.5 * 1e6 and np.all(u == traj.columns["u_cmd"])  # never saturated
    integrand = np.einsum("ni,ij,nj->n", X, d.Q, X) + 2.0 * (X @ d.N[:, 0]) * u + d.R[0, 0] * u**2
    measured = float(np.sum(integrand) * cfg.sim.dt)
    predicted = d.cost(X0)
    assert measured == pytest.approx(predicted, rel=0.01)
    # The same cost from the measured outputs z = C x + D u (the MuJoCo accelerometer for the acceleration).
    c = traj.columns
    z = np.column_stack([c["ddz_s"] / 1.0, (c["z_s"] - c["z_u"]) / 0.05, c["z_u"] / 0.0123, u / 3000.0])
    assert float(np.sum(z**2) * cfg.sim.dt) == pytest.approx(predicted, rel=0.01)


# --------------------------------------------------------------------------------------------- ride comfort


def test_skyhook_and_lqr_lower_iso_weighted_acceleration_below_passive_on_class_c():
    wk = {}
    for name in ("passive", "skyhook", "lqr"):
        cfg, traj = _run({"type": name}, 10.0, x0=[0.0, 0.0, 0.0, 0.0], road=ISO_C)
        assert traj.divergence is None
        wk[name] = compute_metrics(traj, cfg)["ddzs_wk_rms_mps2"]
    assert wk["passive"] > 0.3  # class C at 20 m/s is felt (about 0.65 m/s^2 over 20 s)
    assert wk["skyhook"] < 0.85 * wk["passive"], wk
    assert wk["lqr"] < 0.85 * wk["passive"], wk


def test_skyhook_is_minus_c_sky_times_body_velocity():
    ctrl = build_controller(controller_config_from_mapping({"type": "skyhook", "c_sky": 2500.0}), PlantConfig(), 0.001)
    assert ctrl.compute(0.0, np.array([0.3, -0.2, 0.1, 5.0]), 0.0) == pytest.approx(500.0)


# --------------------------------------------------------------------------------------------- backstepping


def test_backstepping_body_follows_its_filter_on_the_nominal_plant():
    # Nominal plant, no saturation, a rock and a pothole under the wheel: the error z1 = z_s - z_f decays as
    # the error system dz1 = -c1 z1 + z2, dz2 = -z1 - c2 z2 says, whatever the road does.
    cfg, traj = _run({"type": "backstepping"}, 3.0, plant={"u_max": 1e7}, road=PAPER_ROAD)
    assert traj.divergence is None
    t = traj.columns["t"]
    e1 = traj.signals["e_1"]
    z_f = traj.signals["z_f"]
    travel = traj.columns["z_s"] - traj.columns["z_u"]
    assert np.max(np.abs(travel[t > 1.0])) > 0.01  # the road did move the wheel by centimetres
    assert np.max(np.abs(e1)) < 1e-3
    # Through the road features the zero-order hold (u held 1 ms while the wheel is kicked) leaves a small error:
    # measured 8.6e-6 m against 2.3e-2 m of travel; a wrong cancellation would leave millimetres.
    assert np.max(np.abs(e1[(t > 0.9) & (t < 2.5)])) < 1e-3 * np.max(np.abs(travel))
    # After them what is left (2.8e-8 m) is the sampling residual, proportional to the filter's own slow motion.
    assert np.max(np.abs(e1[t > 2.8])) < 1e-7
    every = cfg.sim.control_every  # signals are held between control steps; compare at the control rows
    np.testing.assert_allclose(traj.columns["z_s"][::every], (z_f + e1)[::every], rtol=0, atol=1e-12)
    assert np.max(np.abs(traj.columns["u"])) < 1e7


def test_backstepping_error_system_matches_the_derivation():
    # One state off the body-filter manifold: (3) must make d(z1)/dt = z2 - c1 z1 and m_s d(z2)/dt = m_s(-z1 - c2 z2)
    # when the plant is the nominal eq. (4). Check with eq. (4) directly, by finite differences of z1, z2 along
    # the continuous closed loop (filter included).
    p = PlantConfig()
    cfg = backstepping.Config()
    ctrl = backstepping.build(cfg, p, 1e-3)
    A, b, _ = plant_matrices(p)
    x = np.array([0.01, -0.2, -0.015, 0.4])
    z_f = 0.004
    ctrl.z_f = z_f
    ctrl.dt = 0.0  # no filter advance inside compute: evaluate (3) at this (x, z_f)
    u = ctrl.compute(0.0, x, 0.0)

    def errors(x, z_f):
        y = x[0] - x[2]
        eps, _ = backstepping.bandwidth(y, cfg.eps_min, cfg.eps_max, cfg.travel_ref)
        f = -eps * (z_f - x[2])
        z1 = x[0] - z_f
        z2 = x[1] - (f - cfg.c1 * z1)
        return z1, z2, f

    z1, z2, f = errors(x, z_f)
    h = 1e-7
    x_next = x + h * (A @ x + b * u)
    z1n, z2n, _ = errors(x_next, z_f + h * f)
    assert (z1n - z1) / h == pytest.approx(z2 - cfg.c1 * z1, rel=1e-5, abs=1e-9)
    assert (z2n - z2) / h == pytest.approx(-z1 - cfg.c2 * z2, rel=1e-4, abs=1e-7)


def test_backstepping_bandwidth_derivative_by_finite_differences():
    for y in (-0.12, -0.05, -0.01, 0.0, 0.02, 0.05, 0.3):
        eps, deps = backstepping.bandwidth(y, 1.0, 20.0, 0.05)
        h = 1e-7
        num = (
            backstepping.bandwidth(y + h, 1.0, 20.0, 0.05)[0] - backstepping.bandwidth(y - h, 1.0, 20.0, 0.05)[0]
        ) / (2 * h)
        assert deps == pytest.approx(num, rel=1e-5, abs=1e-6)
        assert 1.0 <= eps <= 20.0
    assert backstepping.bandwidth(0.05, 1.0, 20.0, 0.05)[0] == pytest.approx(10.5)


def test_backstepping_on_the_paper_scenario_runs_saturated_without_diverging():
    faults = [{"time": 1.05, "K_a_factor": 50.0, "K_t_factor": 50.0}]
    cfg, traj = _run({"type": "backstepping"}, 2.5, road=PAPER_ROAD, faults=faults)
    assert traj.divergence is None
    assert np.max(np.abs(traj.columns["u"])) <= cfg.plant.u_max


# --------------------------------------------------------------------------------------------- config errors


@pytest.mark.parametrize(
    "table, key",
    [
        ({"type": "skyhook", "c_sky": -1.0}, "controller.c_sky"),
        ({"type": "skyhook", "csky": 1.0}, "controller.csky"),
        ({"type": "lqr", "a_max": 0.0}, "controller.a_max"),
        ({"type": "lqr", "travel_max": -0.1}, "controller.travel_max"),
        ({"type": "lqr", "tire_max": 0.0}, "controller.tire_max"),
        ({"type": "lqr", "force_max": "big"}, "controller.force_max"),
        ({"type": "lqr", "r_extra": -1.0}, "controller.r_extra"),
        ({"type": "backstepping", "c1": 0.0}, "controller.c1"),
        ({"type": "backstepping", "c2": -3.0}, "controller.c2"),
        ({"type": "backstepping", "eps_min": 0.0}, "controller.eps_min"),
        ({"type": "backstepping", "eps_min": 5.0, "eps_max": 2.0}, "controller.eps_max"),
        ({"type": "backstepping", "travel_ref": 0.0}, "controller.travel_ref"),
    ],
)
def test_config_errors_name_the_key(table, key):
    with pytest.raises(ConfigError) as err:
        controller_config_from_mapping(table)
    assert err.value.key == key
    assert str(err.value).startswith(f"{key}: ")
