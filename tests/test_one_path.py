"""The quarter car is the one-corner vehicle: one plant interface, one trajectory assembly, one owner per vehicle fact.

The quarter car's trajectory and metrics come through the path the half and full car take; here they are held
against a plain computation from the loop's raw logs (the state, the accelerometer, the forces), the road sampled
directly and eq. (2) with the coefficients of the fault schedule written out by hand: bit for bit.
"""

import math

import numpy as np
import pytest

from tsfnn.config import CORNERS, TireConfig, experiment_from_mapping
from tsfnn.metrics import compute_metrics
from tsfnn.plant import MODEL_PATH, QuarterCar
from tsfnn.road import make_road
from tsfnn.rolling_tire import DEFAULT_RADIUS_M
from tsfnn.sim import COLUMNS, Simulation
from tsfnn.vehicle_interface import (
    CORNER_COLOURS,
    CORNER_TRACK,
    MujocoPlant,
    Plant,
    corner_column,
    corner_positions,
    static_loads_N,
    static_tire_loads_N,
    vehicle_type,
    wheel_radius_m,
)
from tsfnn.vehicles import FullCar, HalfCar, make_plant


def quarter_config(**extra):
    return experiment_from_mapping(
        {
            "sim": {"duration": 0.6},
            "controller": {"type": "skyhook"},
            "road": {"type": "bump", "start": 0.1, "height": 0.03, "length": 0.3, "speed": 20.0},
            "faults": [{"time": 0.3, "K_a_factor": 50.0, "K_t_factor": 50.0}],
            "mismatch": {"m_s_factor": 1.3, "m_us_factor": 0.9},  # the car driven is not [plant]
            **extra,
        }
    )


def vehicle_config(kind: str):
    n = {"half_car": 8, "full_car": 14}[kind]
    return experiment_from_mapping(
        {
            "vehicle": {"type": kind},
            "sim": {"duration": 0.3, "initial_state": [0.01] + [0.0] * (n - 1)},
            "controller": {"type": "skyhook"},
            "road": {"type": "bump", "start": 0.05, "height": 0.02},
            "faults": [{"time": 0.2, "K_t_factor": 50.0, "corner": CORNERS[kind][0]}],
        }
    )


@pytest.mark.parametrize("kind", ["quarter_car", "half_car", "full_car"])
def test_every_vehicle_is_a_plant_with_the_one_warnings_and_step(kind):
    cfg = quarter_config() if kind == "quarter_car" else vehicle_config(kind)
    plant = make_plant(cfg)
    assert isinstance(plant, Plant) and isinstance(plant, MujocoPlant)
    assert type(plant).warnings is MujocoPlant.warnings and type(plant).step is MujocoPlant.step
    assert plant.TYPE == kind == vehicle_type(cfg)
    assert plant.corner_names == CORNERS[kind]
    assert plant.warnings() == {}
    s, t = static_loads_N(cfg)
    np.testing.assert_array_equal(plant.static_suspension_loads_N, s)
    np.testing.assert_array_equal(plant.static_tire_loads_N, t)
    assert plant.wheel_radius_m == wheel_radius_m(kind) == 0.30  # m, every model file's tire cylinder


def test_quarter_car_trajectory_is_the_plain_computation_bit_for_bit():
    cfg = quarter_config()
    sim = Simulation(cfg)
    sim.run()
    traj = sim.trajectory()
    logs, truth = sim.logs, cfg.truth_plant
    n = sim.n_rows
    assert tuple(traj.columns) == COLUMNS and len(traj) == n
    c = traj.columns
    t = np.arange(n) * cfg.sim.dt
    z_r, dz_r = make_road(cfg.road).sample(t)  # the road a quarter car drives on, sampled directly
    np.testing.assert_array_equal(c["t"], t)
    for i, name in enumerate(("z_s", "dz_s", "z_u", "dz_u")):
        np.testing.assert_array_equal(c[name], logs.x[:, i])
    np.testing.assert_array_equal(c["z_r"], z_r)
    np.testing.assert_array_equal(c["dz_r"], dz_r)
    np.testing.assert_array_equal(c["ddz_s"], logs.acc - truth.g)  # the accelerometer's proper acceleration
    np.testing.assert_array_equal(c["u"], logs.u)
    np.testing.assert_array_equal(c["u_cmd"], logs.u_cmd)
    # The fault schedule by hand: Table 1's coefficients, x50 from the first row at or after 0.3 s.
    k = int(math.ceil(0.3 / cfg.sim.dt - 1e-9))
    after = np.arange(n) >= k
    K_t = np.where(after, cfg.plant.K_t * 50.0, cfg.plant.K_t)
    C_t = np.full(n, cfg.plant.C_t)
    np.testing.assert_array_equal(c["K_t"], K_t)
    np.testing.assert_array_equal(c["K_a"], np.where(after, cfg.plant.K_a * 50.0, cfg.plant.K_a))
    # eq. (2) with the driven car's total mass (the mismatch's), not [plant]'s
    static = (truth.m_s + truth.m_us) * truth.g
    assert static != cfg.plant.static_tire_load_N
    np.testing.assert_array_equal(c["F_z"], static - K_t * (c["z_u"] - z_r) - C_t * (c["dz_u"] - dz_r))
    assert static_tire_loads_N(cfg) == {"": static}
    m = compute_metrics(traj, cfg)
    travel = c["z_s"] - c["z_u"]
    assert m["travel_rms_m"] == float(np.sqrt(np.mean(travel**2)))
    assert m["fz_dev_peak_N"] == float(np.max(np.abs(c["F_z"] - static)))
    assert m["tire_load_dyn_ratio"] == float(np.std(c["F_z"]) / static)


@pytest.mark.parametrize("kind", ["half_car", "full_car"])
def test_vehicle_corners_take_the_same_assembly(kind):
    """Each corner's columns are its corner state (the plant's corner_state_columns), its road and eq. (2) with its
    own static load: the assembly the quarter car's one corner takes, suffixed."""
    cfg = vehicle_config(kind)
    sim = Simulation(cfg)
    sim.run()
    traj, plant = sim.trajectory(), sim.plant
    c = traj.columns
    static = static_tire_loads_N(cfg)
    corner_cols = plant.corner_state_columns(sim.logs.x)
    for i, corner in enumerate(plant.corner_names):
        for name, col in zip(("z_s", "dz_s", "z_u", "dz_u"), corner_cols[i]):
            np.testing.assert_array_equal(c[corner_column(name, corner)], col)
        F_z = static[corner] - c[f"K_t_{corner}"] * (c[f"z_u_{corner}"] - c[f"z_r_{corner}"])
        F_z -= c[f"C_t_{corner}"] * (c[f"dz_u_{corner}"] - c[f"dz_r_{corner}"])
        np.testing.assert_array_equal(c[f"F_z_{corner}"], F_z)
        assert c[f"F_z_{corner}"][0] == pytest.approx(static[corner], rel=1e-9)  # at rest: the static share
    assert vehicle_type(None, c) == kind  # read from the columns alone
    pos = corner_positions(cfg)  # where the recordings draw the wheels: the plant's lever arms
    assert [pos[k] for k in plant.corner_names] == list(zip(plant.corner_x, plant.corner_y))
    assert pos[CORNERS[kind][0]] == (cfg.vehicle.a, 0.0 if kind == "half_car" else cfg.vehicle.track_front / 2)


def test_static_loads_are_the_lever_rule_and_the_half_car_is_the_left_half():
    v = vehicle_config("full_car").vehicle
    susp, tire = static_loads_N(v)
    assert susp.sum() == pytest.approx(v.m_s * v.g)
    x = np.array([v.a, v.a, -v.b, -v.b])
    assert susp @ x == pytest.approx(0.0, abs=1e-9)  # no moment about the centre of gravity
    np.testing.assert_allclose(tire - susp, [v.m_us_front * v.g] * 2 + [v.m_us_rear * v.g] * 2, rtol=1e-12)
    half = static_tire_loads_N(v, "half_car")
    full = static_tire_loads_N(v)
    assert half == {"f": full["fl"], "r": full["rl"]}
    assert list(full) == list(CORNERS["full_car"])


def test_corner_names_columns_tracks_and_colours():
    assert corner_column("z_s", "") == "z_s" and corner_column("F_z", "fl") == "F_z_fl"
    assert vehicle_type(None) == "quarter_car" and vehicle_type(None, {"z_s_f": 0}) == "half_car"
    every = {c for kind in CORNERS for c in CORNERS[kind]}
    assert set(CORNER_TRACK) == every == set(CORNER_COLOURS)
    assert {c for c, side in CORNER_TRACK.items() if side == "right"} == {"fr", "rr"}


def test_wheel_radius_is_read_from_the_model_file(tmp_path):
    # [tire] radius defaults to the models' wheel (a config needs no MuJoCo model): held to every model file here
    assert {wheel_radius_m(kind) for kind in CORNERS} == {TireConfig().radius} == {DEFAULT_RADIUS_M}
    text = MODEL_PATH.read_text()
    assert 'name="wheel_tire"' in text and 'size="0.30 0.10"' in text
    other = tmp_path / "quarter_car.xml"
    other.write_text(text.replace('size="0.30 0.10"', 'size="0.35 0.10"'))
    assert wheel_radius_m("quarter_car", str(other)) == 0.35
    cfg = quarter_config()
    assert QuarterCar(cfg.plant, cfg.sim, model_path=other).wheel_radius_m == 0.35
    for kind, cls in (("half_car", HalfCar), ("full_car", FullCar)):  # theirs the same way
        cfg = vehicle_config(kind)
        assert cls(cfg.vehicle, cfg.sim).wheel_radius_m == wheel_radius_m(kind)
