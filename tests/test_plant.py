"""The MuJoCo plant against eq. (4): matrix exponential, an ODE solution with a road, eq. (2), equilibrium."""

import warnings

import mujoco
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from tsfnn.config import PlantConfig, SimConfig, experiment_from_mapping
from tsfnn.linear_model import plant_matrices
from tsfnn.plant import MODEL_PATH, QuarterCar
from tsfnn.road import RoadConfig, make_road
from tsfnn.sim import COLUMNS, simulate

X0 = np.array([0.02, 0.02, 0.02, 0.02])


def passive(**sections):
    data = {"controller": {"type": "passive"}, "road": {"type": "flat"}}
    data.update(sections)
    return experiment_from_mapping(data)


def test_passive_response_equals_matrix_exponential_across_a_fault():
    # K_a and K_t x50 at 0.5 s; over 1.5 s the MuJoCo response is expm of eq. (4), piecewise.
    cfg = passive(
        sim={"duration": 1.5, "initial_state": list(X0)}, faults=[{"time": 0.5, "K_a_factor": 50.0, "K_t_factor": 50.0}]
    )
    traj = simulate(cfg)
    A0, _, _ = plant_matrices(cfg.plant)
    A1, _, _ = plant_matrices(cfg.plant, {"K_a": 50.0, "K_t": 50.0})
    t = traj["t"]
    x_fault = expm(A0 * 0.5) @ X0
    expected = np.array([expm(A0 * tk) @ X0 if tk < 0.5 - 1e-12 else expm(A1 * (tk - 0.5)) @ x_fault for tk in t])
    err = np.abs(traj.state - expected)
    assert err[:, [0, 2]].max() < 1e-6  # m
    assert err[:, [1, 3]].max() < 1e-4  # m/s
    # the fault is visible in the data
    assert np.all(traj["K_a"][t < 0.5] == cfg.plant.K_a)
    assert np.all(traj["K_a"][t >= 0.5] == 50 * cfg.plant.K_a)
    assert np.all(traj["K_t"][t >= 0.5] == 50 * cfg.plant.K_t)
    assert np.all(traj["C_a"] == cfg.plant.C_a)


def test_sine_road_response_equals_ode_solution_of_eq4():
    cfg = passive(
        sim={"duration": 2.0, "initial_state": [0.0, 0.0, 0.0, 0.0]},
        road={"type": "sine", "amplitude": 0.01, "frequency": 2.0},
    )
    traj = simulate(cfg)
    A, B, E = plant_matrices(cfg.plant)
    road = make_road(RoadConfig(type="sine", amplitude=0.01, frequency=2.0))

    def f(t, x):
        z, dz = road.sample(np.array([t]))
        return A @ x + E @ np.array([z[0], dz[0]])

    sol = solve_ivp(f, (0, traj["t"][-1]), np.zeros(4), t_eval=traj["t"], rtol=1e-11, atol=1e-13, method="DOP853")
    err = np.abs(traj.state - sol.y.T)
    assert err[:, [0, 2]].max() < 1e-5
    assert np.abs(traj["z_s"]).max() > 1e-3  # the road really moved the car


def test_force_input_matches_B_of_eq4():
    cfg = experiment_from_mapping(
        {
            "controller": {"type": "constant", "force": 1000.0},
            "road": {"type": "flat"},
            "sim": {"duration": 0.5, "initial_state": [0, 0, 0, 0]},
        }
    )
    traj = simulate(cfg)
    A, B, _ = plant_matrices(cfg.plant)
    # constant input: x(t) = A^-1 (expm(A t) - I) B u
    expected = np.array([np.linalg.solve(A, (expm(A * t) - np.eye(4)) @ B * 1000.0) for t in traj["t"]])
    assert np.abs(traj.state - expected)[:, [0, 2]].max() < 1e-7
    assert traj["z_s"][-1] > 0 > traj["z_u"][-1] or traj["z_s"][-1] > traj["z_u"][-1]  # pushes body up, wheel down


def test_normal_force_obeys_eq2_with_the_current_coefficients():
    cfg = passive(
        sim={"duration": 1.0, "initial_state": list(X0)},
        road={"type": "sine"},
        faults=[{"time": 0.5, "K_t_factor": 50.0, "C_t_factor": 2.0}],
    )
    traj = simulate(cfg)
    p = cfg.plant
    K_t = np.where(traj["t"] >= 0.5, 50 * p.K_t, p.K_t)
    C_t = np.where(traj["t"] >= 0.5, 2 * p.C_t, p.C_t)
    expected = (p.m_s + p.m_us) * p.g - K_t * (traj["z_u"] - traj["z_r"]) - C_t * (traj["dz_u"] - traj["dz_r"])
    np.testing.assert_allclose(traj["F_z"], expected, rtol=0, atol=1e-9)


def test_body_acceleration_is_the_state_derivative():
    cfg = passive(sim={"duration": 0.3, "initial_state": list(X0)}, road={"type": "sine"})
    traj = simulate(cfg)
    A, B, E = plant_matrices(cfg.plant)
    xdot = traj.state @ A.T + np.column_stack([traj["z_r"], traj["dz_r"]]) @ E.T
    np.testing.assert_allclose(traj["ddz_s"], xdot[:, 1], atol=1e-6)


@pytest.mark.parametrize("factors", [{}, {"K_a": 50.0, "K_t": 50.0}, {"K_a": 0.1, "C_a": 3.0}])
def test_qpos_zero_is_static_before_and_after_a_fault(factors):
    qc = QuarterCar(PlantConfig(), SimConfig())
    qc.reset()
    qc.apply_fault(factors)
    for _ in range(2000):
        qc.set_road(0.0, 0.0)
        qc.step()
    assert np.abs(qc.state()).max() < 1e-9


def test_fault_keeps_the_static_preload():
    qc = QuarterCar(PlantConfig(), SimConfig())
    m = qc.model
    before = m.tendon_stiffness * m.tendon_lengthspring[:, 0]
    qc.apply_fault({"K_a": 50.0, "K_t": 50.0})
    after = m.tendon_stiffness * m.tendon_lengthspring[:, 0]
    np.testing.assert_allclose(after, before, rtol=1e-12)
    np.testing.assert_allclose(m.tendon_lengthspring[:, 0], m.tendon_lengthspring[:, 1])
    assert m.tendon_stiffness[qc.tendon_id["suspension"]] == 50 * 19960.0


def test_every_model_element_is_named_and_stepping_warns_nothing():
    model = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    kinds = {
        mujoco.mjtObj.mjOBJ_BODY: model.nbody,
        mujoco.mjtObj.mjOBJ_JOINT: model.njnt,
        mujoco.mjtObj.mjOBJ_GEOM: model.ngeom,
        mujoco.mjtObj.mjOBJ_SITE: model.nsite,
        mujoco.mjtObj.mjOBJ_TENDON: model.ntendon,
        mujoco.mjtObj.mjOBJ_ACTUATOR: model.nu,
        mujoco.mjtObj.mjOBJ_SENSOR: model.nsensor,
    }
    for kind, count in kinds.items():
        for i in range(1 if kind == mujoco.mjtObj.mjOBJ_BODY else 0, count):  # body 0 is the world
            assert mujoco.mj_id2name(model, kind, i), f"unnamed {kind} {i}"
    for name in ("road", "wheel", "chassis"):
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name) >= 0
    assert model.actuator_ctrlrange[0].tolist() == [-3000.0, 3000.0]
    cfg = experiment_from_mapping(
        {
            "controller": {"type": "constant", "force": 5000.0},
            "road": {"type": "sine"},
            "sim": {"duration": 1.0, "initial_state": list(X0)},
            "faults": [{"time": 0.5, "K_a_factor": 50.0, "K_t_factor": 50.0}],
        }
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        traj = simulate(cfg)
    assert traj.warnings == {}
    assert traj.divergence is None
    assert np.abs(traj["u"]).max() == 3000.0 and traj["u_cmd"].max() == 5000.0  # saturation recorded


def test_keyframe_is_the_papers_initial_state():
    qc = QuarterCar(PlantConfig())
    mujoco.mj_resetDataKeyframe(
        qc.model, qc.data, mujoco.mj_name2id(qc.model, mujoco.mjtObj.mjOBJ_KEY, "paper_initial")
    )
    np.testing.assert_array_equal(qc.state(), X0)


def test_same_config_gives_a_bit_identical_trajectory():
    cfg = passive(
        sim={"duration": 0.5, "initial_state": list(X0)},
        road={"type": "sine"},
        faults=[{"time": 0.2, "K_a_factor": 50.0}],
    )
    a, b = simulate(cfg), simulate(cfg)
    for c in COLUMNS:
        assert a[c].tobytes() == b[c].tobytes(), c


def test_divergence_stops_the_run_and_keeps_what_was_simulated():
    # Semi-implicit Euler with a x20000 tire spring is unstable at 0.5 ms (omega dt = 4.7 > 2): it must stop, not crash.
    cfg = passive(
        sim={"duration": 2.0, "integrator": "Euler", "initial_state": list(X0)},
        faults=[{"time": 0.1, "K_t_factor": 20000.0}],
    )
    traj = simulate(cfg)
    assert traj.divergence is not None
    assert 0.1 <= traj.divergence.time_s < 2.0
    assert len(traj) == round(traj.divergence.time_s / cfg.sim.dt)
    assert "diverged at t =" in traj.divergence.message()
    # simulate() itself gives the hint (not only the CLI and the batch): Euler's limit omega dt = 2 is named
    assert "; hint: stiffest mode omega = " in traj.divergence.message()
    assert "the stability limit of Euler" in traj.divergence.message()
    assert np.all(np.isfinite(traj.state))


def test_control_period_holds_the_force():
    cfg = experiment_from_mapping(
        {
            "controller": {"type": "constant", "force": 100.0, "start": 0.0101},
            "sim": {"duration": 0.03, "control_period": 0.005, "initial_state": list(X0)},
            "road": {"type": "flat"},
        }
    )
    traj = simulate(cfg)
    # commands at 0, 5, 10, 15 ms...: the 10.1 ms start is seen at 15 ms
    u = traj["u"]
    t = traj["t"]
    assert np.all(u[t < 0.015 - 1e-12] == 0.0)
    assert np.all(u[t >= 0.015 - 1e-12] == 100.0)
