"""Packs (tsfnn.pack): K cars in one MuJoCo model, each case its own run bit for bit."""

import dataclasses

import mujoco
import numpy as np
import pytest

from tsfnn.config import PlantConfig, SimConfig, SuspensionConfig, TireConfig
from tsfnn.pack import pack_models
from tsfnn.plant import MODEL_PATH, QuarterCar
from tsfnn.road import make_road, road_config_from_mapping

ROAD = road_config_from_mapping(
    {
        "type": "sequence",
        "speed": 20.0,
        "segments": [
            {"type": "bump", "height": 0.03, "length": 0.3, "start": 0.5},
            {"type": "iso8608", "road_class": "C", "start": 1.0, "seed": 4},
        ],
    }
)


def test_each_case_of_a_pack_is_its_run_alone_bit_for_bit():
    # Four cars of other masses and springs, each under its own skyhook gain, faults at other steps (written into
    # the pack at run time as the single run writes them): every state of every step equal.
    base, sim = PlantConfig(), SimConfig()
    cars = [
        QuarterCar(dataclasses.replace(base, m_s=base.m_s * (1 + 0.1 * k), K_a=base.K_a * (1 + 0.2 * k)), sim)
        for k in range(4)
    ]
    gains = [0.0, 1500.0, 3000.0, 6000.0]  # N s/m
    faults = {1: 2000, 3: 3100}  # case -> the step at which K_a and K_t go x50
    pack = pack_models(MODEL_PATH, [c.model for c in cars])
    data = mujoco.MjData(pack.model)
    n = 4000
    t = np.arange(n) * sim.dt
    z_r, dz_r = make_road(ROAD).sample(t)
    x0 = (0.02, 0.02, 0.02, 0.02)
    for k in range(4):
        q, v = pack.qpos[k], pack.dof[k]
        data.qpos[q["chassis_z"]], data.qvel[v["chassis_z"]], data.qpos[q["wheel_z"]], data.qvel[v["wheel_z"]] = x0
    mujoco.mj_forward(pack.model, data)
    alone = []
    for k, car in enumerate(cars):
        car.reset(x0)
        states = np.empty((n, 4))
        for i in range(n):
            if faults.get(k) == i:
                car.set_coefficients(K_a=50 * car.coefficients["K_a"], K_t=50 * car.coefficients["K_t"])
            car.set_road(z_r[i], dz_r[i])
            car.data.ctrl[0] = -gains[k] * car.data.qvel[car._ia_v]
            car.step()
            states[i] = car.state()
        alone.append(states)
    for car in cars:  # the pack starts from the nominal springs, as the runs did
        car.set_coefficients(K_a=car.config.K_a, K_t=car.config.K_t)
    for k, car in enumerate(cars):
        pack.write(k, car.model)
    packed = np.empty((4, n, 4))
    for i in range(n):
        for k, car in enumerate(cars):
            if faults.get(k) == i:
                car.set_coefficients(K_a=50 * car.config.K_a, K_t=50 * car.config.K_t)
                pack.write(k, car.model)
            q, v = pack.qpos[k], pack.dof[k]
            data.qpos[q["road_z"]], data.qvel[v["road_z"]] = z_r[i], dz_r[i]
            data.ctrl[pack.ctrl[k]["active_force"]] = -gains[k] * data.qvel[v["chassis_z"]]
        mujoco.mj_step(pack.model, data)
        for k in range(4):
            q, v = pack.qpos[k], pack.dof[k]
            packed[k, i] = (data.qpos[q["chassis_z"]], data.qvel[v["chassis_z"]], data.qpos[q["wheel_z"]],
                            data.qvel[v["wheel_z"]])  # fmt: skip
    for k in range(4):
        np.testing.assert_array_equal(packed[k], alone[k], err_msg=f"case {k}")
    assert np.abs(alone[3][-1] - alone[0][-1]).max() > 1e-4  # the cases did differ


def test_a_pack_holds_one_structure_and_one_time_step():
    ideal = QuarterCar(PlantConfig()).model
    stops = QuarterCar(PlantConfig(), suspension=SuspensionConfig(travel_limit=0.05)).model  # one sensor more
    with pytest.raises(ValueError, match="case 1: its model's named elements differ"):
        pack_models(MODEL_PATH, [ideal, stops])
    contact = QuarterCar(PlantConfig(), tire=TireConfig(model="contact")).model  # the same names, contype 1
    with pytest.raises(ValueError, match=r"case 1: its model's \w+ differs"):
        pack_models(MODEL_PATH, [ideal, contact])
    with pytest.raises(ValueError, match=r"case 1: opt.timestep differs"):
        pack_models(MODEL_PATH, [QuarterCar(PlantConfig()).model, QuarterCar(PlantConfig(), SimConfig(dt=0.001)).model])
