"""[mismatch]: the truth plant's masses differ from [plant]; the controllers keep the nominal design."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg

from tsfnn import analysis
from tsfnn.config import ConfigError, MismatchConfig, PlantConfig, experiment_from_mapping
from tsfnn.controllers import lqr
from tsfnn.linear_model import state_matrix
from tsfnn.metrics import compute_metrics
from tsfnn.sim import Simulation, simulate

PLANT = PlantConfig()
PAYLOAD = {"m_s_factor": 1.3, "m_us_factor": 1.25}  # 520 kg body, 50 kg wheel


def test_truth_plant_multiplies_the_masses_only():
    truth = MismatchConfig(**PAYLOAD).truth(PLANT)
    assert (truth.m_s, truth.m_us) == pytest.approx((520.0, 50.0))
    assert dataclasses.replace(truth, m_s=PLANT.m_s, m_us=PLANT.m_us) == PLANT
    assert MismatchConfig().truth(PLANT) is PLANT  # no mismatch: the nominal plant itself


def test_mismatch_changes_the_truth_and_not_the_design():
    """The LQR's gain is the nominal design's; the MuJoCo plant is eq. (4) with the mismatched masses: the run follows
    expm of the nominal gain closed on the mismatched plant, and not the nominal closed loop."""
    x0 = np.array([0.02, 0.0, 0.01, 0.0])
    cfg = experiment_from_mapping(
        {
            "controller": {"type": "lqr"},
            "sim": {"duration": 2.0, "initial_state": list(x0)},
            "mismatch": PAYLOAD,
        }
    )
    truth = cfg.truth_plant
    sim = Simulation(cfg)
    K_nominal = lqr.design(cfg.controller, PLANT).K
    np.testing.assert_array_equal(sim.controller.K, K_nominal)
    assert np.max(np.abs(lqr.design(cfg.controller, truth).K - K_nominal)) > 0.01 * np.max(np.abs(K_nominal))
    A_truth = state_matrix(truth.m_s, truth.m_us, PLANT.K_a, PLANT.C_a, PLANT.K_t, PLANT.C_t)
    np.testing.assert_allclose(sim.plant.linear_model()[0], A_truth)
    masses = sim.plant.model.body_mass[[sim.plant.body_id["chassis"], sim.plant.body_id["wheel"]]]
    np.testing.assert_allclose(masses, [truth.m_s, truth.m_us])

    sim.run()
    traj = sim.trajectory()
    lin = analysis.linear_controller(cfg.controller, PLANT)  # designed on the nominal plant
    t = traj.columns["t"][::100]
    got = traj.state[::100, 0]

    def z_s(plant):
        A = analysis.closed_loop(plant, lin)[0]
        return np.array([(scipy.linalg.expm(A * tk) @ np.r_[x0, np.zeros(lin.order)])[0] for tk in t])

    scale = np.max(np.abs(x0))
    # The 1 kHz zero-order hold of the force is the only difference from the continuous loop: measured 0.11 % of
    # x0 against the mismatched loop, 5.8 % against the nominal one.
    assert np.max(np.abs(got - z_s(truth))) < 0.01 * scale
    assert np.max(np.abs(got - z_s(PLANT))) > 0.04 * scale


def test_the_static_equilibrium_is_the_truths():
    """From rest on a flat road the mismatched car stays at x = 0 and carries its own weight: F_z = (m_s + m_us) g
    of the truth, so the tire-load metrics see no deviation."""
    cfg = experiment_from_mapping(
        {
            "controller": {"type": "passive"},
            "road": {"type": "flat"},
            "faults": [],
            "sim": {"duration": 0.5, "initial_state": [0.0, 0.0, 0.0, 0.0]},
            "mismatch": PAYLOAD,
        }
    )
    traj = simulate(cfg)
    assert np.max(np.abs(traj.state)) < 1e-9
    static = (520.0 + 50.0) * PLANT.g
    np.testing.assert_allclose(traj.columns["F_z"], static, rtol=1e-9)  # nominal: 4316 N
    assert compute_metrics(traj, cfg)["fz_dev_peak_N"] < 1e-3


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("m_s_factor", 0.0, "mismatch.m_s_factor: must be > 0, got 0.0"),
        ("m_us_factor", -1.0, "mismatch.m_us_factor: must be > 0, got -1.0"),
        ("m_s_factor", float("inf"), "mismatch.m_s_factor: must be finite, got inf"),
    ],
)
def test_bad_factors_name_the_key(key, value, message):
    with pytest.raises(ConfigError) as err:
        experiment_from_mapping({"mismatch": {key: value}})
    assert str(err.value) == message


def test_unknown_mismatch_key_is_refused():
    with pytest.raises(ConfigError, match=r"^mismatch\.K_a_factor"):
        experiment_from_mapping({"mismatch": {"K_a_factor": 2.0}})
