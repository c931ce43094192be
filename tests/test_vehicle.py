"""The vehicle interface of the plant (names, linear model, corner maps) and the per-corner controller wrapper."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from tsfnn.config import PlantConfig, SimConfig, experiment_from_mapping
from tsfnn.controllers import build_controller
from tsfnn.controllers.base import PerCorner
from tsfnn.linear_model import plant_matrices
from tsfnn.plant import QuarterCar
from tsfnn.sim import simulate

X0 = [0.02, 0.02, 0.02, 0.02]  # the paper's initial state (m, m/s, m, m/s)


def test_the_linear_model_names_its_channels_and_follows_a_fault():
    car = QuarterCar(PlantConfig(), SimConfig())
    A, B, E = car.linear_model()
    assert A.shape == (len(car.state_names),) * 2
    assert B.shape == (len(car.state_names), len(car.input_names)) and E.shape == (4, len(car.road_names))
    A0, B0, E0 = plant_matrices(PlantConfig())
    np.testing.assert_array_equal(A, A0)
    np.testing.assert_array_equal(B[:, 0], B0)
    np.testing.assert_array_equal(E, E0)
    car.apply_fault({"K_a": 50.0, "C_t": 2.0})
    A1, _, E1 = car.linear_model()
    A_want, _, E_want = plant_matrices(PlantConfig(), {"K_a": 50.0, "C_t": 2.0})
    np.testing.assert_array_equal(A1, A_want)
    np.testing.assert_array_equal(E1, E_want)


def test_the_linear_model_predicts_mujoco_after_a_fault():
    """From x0 under a x50 suspension spring, zero road and a constant force: x(t) = e^{At} x0 + A^-1 (e^{At} - I)
    B u, against MuJoCo's RK4 (error 4e-8 m at 0.5 ms, docs/design.md)."""
    car = QuarterCar(PlantConfig(), SimConfig())
    x0 = np.array([0.01, 0.0, -0.005, 0.1])
    car.reset(x0)
    car.apply_fault({"K_a": 50.0})
    A, B, _ = car.linear_model()
    u = np.array([500.0])
    car.data.ctrl[:] = u
    for _ in range(400):  # 0.2 s
        car.set_road(0.0, 0.0)
        car.step()
    t = 400 * 0.0005
    Phi = expm(A * t)
    want = Phi @ x0 + np.linalg.solve(A, (Phi - np.eye(4)) @ B @ u)
    np.testing.assert_allclose(car.state(), want, rtol=0, atol=1e-7)


def test_corner_maps_of_the_quarter_car():
    car = QuarterCar(PlantConfig(m_s=350.0), SimConfig())
    x = np.array([1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(car.corner_states(x), x[None, :])
    assert car.corner_names == ("",) and car.corner_plants() == (car.config,)
    assert car.corner_plants()[0].m_s == 350.0


@pytest.mark.parametrize("controller", [{"type": "skyhook"}, {"type": "lqr"}, {"type": "tsfnn"}])
def test_per_corner_on_the_quarter_car_is_the_controller_itself(controller):
    cfg = experiment_from_mapping(
        {
            "controller": controller,
            "sim": {"duration": 0.5, "initial_state": X0},
            "road": {"type": "bump", "start": 0.1, "height": 0.03},
            "faults": [{"time": 0.3, "K_a_factor": 50.0}],
        }
    )
    car = QuarterCar(cfg.plant, cfg.sim)
    wrapped = PerCorner(lambda p, T: build_controller(cfg.controller, p, T), car, cfg.sim.control_period)
    assert wrapped.signal_names == tuple(getattr(build_controller(cfg.controller, cfg.plant, 0.001), "signal_names"))
    a, b = simulate(cfg, controller=wrapped), simulate(cfg)
    assert a.divergence is None and b.divergence is None
    for c in b.column_names:
        assert a[c].tobytes() == b[c].tobytes(), c
    for s in b.signals:
        assert a.signals[s].tobytes() == b.signals[s].tobytes(), s
    if controller["type"] != "passive":
        assert np.abs(a["u"]).max() > 0


class _TwoCorners:
    """A stand-in vehicle of two corners (the interface only): x = the two corner states one after the other."""

    corner_names = ("f", "r")

    def corner_states(self, x):
        return np.asarray(x).reshape(2, 4)

    def corner_plants(self):
        return (PlantConfig(), PlantConfig(m_s=300.0))


class _BodyDamper:
    """u = -m_s dz_s of its own corner's plant, and that as its one signal."""

    signal_names = ("u_own",)

    def __init__(self, plant, control_period):
        self.m_s, self.u = plant.m_s, 0.0

    def compute(self, t, x, u_prev):
        self.u = -self.m_s * x[1]
        return self.u

    def signals(self):
        return np.array([self.u])


def test_per_corner_gives_one_force_per_actuator_from_each_corners_state_and_plant():
    wrapped = PerCorner(_BodyDamper, _TwoCorners(), 0.001)
    x = np.array([0.0, 0.1, 0.0, 0.0, 0.0, -0.2, 0.0, 0.0])
    u = wrapped.compute(0.0, x, np.zeros(2))
    np.testing.assert_array_equal(u, [-400.0 * 0.1, 300.0 * 0.2])
    assert wrapped.signal_names == ("u_own_f", "u_own_r")
    np.testing.assert_array_equal(wrapped.signals(), u)
