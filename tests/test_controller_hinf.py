"""The H-infinity controller: the MATLAB example's gammas, the design plant against eq. (4), the loop, the keys."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from tsfnn import analysis
from tsfnn.config import ConfigError, PlantConfig, experiment_from_mapping
from tsfnn.controllers import controller_config_from_mapping, hinf
from tsfnn.metrics import compute_metrics
from tsfnn.sim import simulate

X0 = [0.02, 0.02, 0.02, 0.02]  # the paper's initial state (m, m/s, m, m/s)

control = pytest.importorskip("control")
slycot = pytest.importorskip("slycot")

ISO_C = {"type": "iso8608", "road_class": "C", "speed": 20.0, "seed": 0}

#: "Robust Control of an Active Suspension" (MATLAB Robust Control Toolbox): hinfsyn's gamma per beta.
MATLAB_GAMMAS = {0.01: 0.94, 0.5: 0.67, 0.99: 0.89}


@pytest.mark.slow
@pytest.mark.parametrize("beta", sorted(MATLAB_GAMMAS))
def test_the_matlab_example_gammas_are_reproduced_within_5_percent(beta):
    P = hinf.generalized_plant(hinf.Config(beta=beta), hinf.matlab_example_plant())
    assert (P.nstates, P.ninputs, P.noutputs) == (8, 4, 5)  # qcar 4 + ActNom + Wact + Wab + Wsd; d1 d2 d3 u
    syn = hinf.synthesize(P, nmeas=2, ncon=1, gamma_margin=0.0)
    # The achieved closed-loop norm, by python-control's linfnorm on python-control's own interconnection.
    assert syn.gamma_achieved == pytest.approx(MATLAB_GAMMAS[beta], rel=0.05)
    assert syn.gamma_achieved <= syn.gamma_design * (1 + 1e-6)
    assert np.all(syn.closed_loop_poles.real < 0)


def test_sb10ad_accepts_a_gamma_its_controller_does_not_reach_so_every_synthesis_is_verified():
    """The reason for the linfnorm check (python-control issue #367): at beta = 0.5 sb10ad (job 4) returns a
    stabilising controller for gamma = 0.6, below the optimum 0.67, whose closed loop has norm above 0.6."""
    P = hinf.generalized_plant(hinf.Config(beta=0.5), hinf.matlab_example_plant())
    out = slycot.sb10ad(P.nstates, 4, 5, 1, 2, 0.6, P.A, P.B, P.C, P.D, job=4)
    K = control.ss(*out[1:5])
    cl = hinf._closed_loop(control, P, K, 2, 1)
    assert np.all(np.linalg.eigvals(cl.A).real < 0)
    assert control.linfnorm(cl)[0] > 0.66
    assert hinf._try(control, slycot, P, 2, 1, 0.6) is None  # the bisection rejects it


def test_the_design_plant_is_eq4_with_the_road_displacement_as_input():
    """With the tire damper, xi = x - E_1 z_r: the design plant's open-loop sd / d1 and ab / d1 (u = 0) equal the
    passive responses of eq. (4) to z_r with dz_r = j w z_r, times Wroad."""
    plant = PlantConfig()
    cfg = hinf.Config()
    P = hinf.generalized_plant(cfg, plant)
    f = np.array([0.3, 1.0, 3.0, 10.0, 30.0])
    H = control.frequency_response(P, 2 * np.pi * f).complex  # (5, 4, nf): outputs e1 e2 e3 y1 y2, inputs d1..u
    passive = analysis.frequency_response(plant, analysis.LinearController.static(np.zeros(4)), f)
    np.testing.assert_allclose(H[3, 0], cfg.road_weight * passive["travel"], rtol=1e-9)
    np.testing.assert_allclose(H[4, 0], cfg.road_weight * passive["ddz_s"], rtol=1e-9)
    # y1 = sd + Wd2 d2, y2 = ab + Wd3 d3: the noise enters the measurements only.
    np.testing.assert_allclose(H[3, 1], cfg.sd_noise, rtol=1e-12)
    np.testing.assert_allclose(H[4, 2], cfg.ab_noise, rtol=1e-12)


def test_table1_design_is_verified_and_its_order_is_the_generalized_plants():
    d = hinf.design(hinf.Config(), PlantConfig())
    assert d.order == d.P.nstates == 8
    assert d.controller.nstates == 9  # K and ActNom
    assert d.synthesis.gamma_achieved <= d.synthesis.gamma_design * (1 + 1e-6)
    assert d.synthesis.gamma_design == pytest.approx(1.01 * d.synthesis.gamma_min)


def test_balanced_truncation_gives_the_order_asked_and_cannot_beat_the_optimum():
    full = hinf.design(hinf.Config(), PlantConfig())
    red = hinf.design(hinf.Config(order=4), PlantConfig())
    assert red.order == 4 and red.controller.nstates == 5
    assert red.gamma_K >= full.synthesis.gamma_min
    with pytest.raises(ConfigError, match=r"^controller\.order: the controller reduced to order 1 does not stabilise"):
        hinf.design(hinf.Config(order=1), PlantConfig())


def test_the_discrete_law_reads_travel_and_the_mean_acceleration_of_the_last_period():
    ctrl = hinf.build(hinf.Config(), PlantConfig(), 0.001)
    x0 = np.array([0.01, 0.2, 0.004, -0.1])
    assert ctrl.compute(0.0, x0, 0.0) == pytest.approx(float(ctrl.Dd[0] @ [0.006, 0.0]))  # no acceleration yet
    np.testing.assert_allclose(ctrl.signals(), [0.006, 0.0])
    x1 = np.array([0.0102, 0.203, 0.0039, -0.1])
    ctrl.compute(0.001, x1, 0.0)
    np.testing.assert_allclose(ctrl.signals(), [0.0063, 3.0], rtol=1e-9)
    # The stacked product in two buffers is the state-space recursion as written (hinf.law_step), and the
    # signals are the y it read.
    rng = np.random.default_rng(1)
    ctrl.reset()
    xk, v_prev = np.zeros(ctrl.Ad.shape[0]), None
    for k in range(50):
        x = rng.normal(scale=0.01, size=4)
        y = np.array([x[0] - x[2], 0.0 if v_prev is None else (x[1] - v_prev) / 0.001])
        v_prev = x[1]
        xk, u = hinf.law_step(ctrl.Ad, ctrl.Bd, ctrl.Cd, ctrl.Dd, xk, y)
        assert ctrl.compute(k * 0.001, x, 0.0) == pytest.approx(u, rel=1e-12, abs=1e-9)
        np.testing.assert_array_equal(ctrl.signals(), y)
        np.testing.assert_allclose(ctrl.xk, xk, rtol=1e-12, atol=1e-15)
    assert abs(u) > 1.0  # the law is exercised, not sitting at zero
    # ZOH of the continuous law: Ad = expm(A T).
    import scipy.linalg

    np.testing.assert_allclose(ctrl.Ad, scipy.linalg.expm(ctrl.design.controller.A * 0.001), rtol=1e-9, atol=1e-12)
    ctrl.reset()
    assert not ctrl.xk.any()


@pytest.mark.slow
def test_hinf_lowers_the_iso_weighted_acceleration_below_passive_on_class_c():
    out = {}
    for name in ("passive", "hinf"):
        cfg = experiment_from_mapping(
            {"controller": {"type": name}, "road": ISO_C, "sim": {"duration": 20.0, "initial_state": X0}}
        )
        traj = simulate(cfg)
        assert traj.divergence is None
        out[name] = compute_metrics(traj, cfg)["ddzs_wk_rms_mps2"]
    assert out["hinf"] < 0.9 * out["passive"]


@pytest.mark.parametrize(
    "table, key",
    [
        ({"type": "hinf", "beta": 1.5}, "controller.beta"),
        ({"type": "hinf", "order": -1}, "controller.order"),
        ({"type": "hinf", "sd_noise": 0.0}, "controller.sd_noise"),
        ({"type": "hinf", "betta": 0.5}, "controller.betta"),
    ],
)
def test_config_errors_name_the_key(table, key):
    with pytest.raises(ConfigError) as err:
        controller_config_from_mapping(table)
    assert err.value.key == key
    assert "\n" not in str(err.value)


def test_without_the_extra_a_hinf_config_is_a_one_line_error_naming_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "slycot", None)  # import slycot raises ImportError
    with pytest.raises(ConfigError) as err:
        controller_config_from_mapping({"type": "hinf"})
    assert err.value.key == "controller.type"
    assert "pip install -e '.[robust]'" in str(err.value) and "\n" not in str(err.value)


class _AsWritten:
    """The H-infinity law of a HinfController step by step with hinf.law_step (the readable form)."""

    signal_names = ("sd_m", "ab_mps2")

    def __init__(self, ctrl):
        self.c, self.xk, self.v_prev, self.y = ctrl, np.zeros(ctrl.Ad.shape[0]), None, np.zeros(2)

    def compute(self, t, x, u_prev):
        c = self.c
        self.y = np.array([x[0] - x[2], 0.0 if self.v_prev is None else (x[1] - self.v_prev) / c.period])
        self.v_prev = x[1]
        self.xk, u = hinf.law_step(c.Ad, c.Bd, c.Cd, c.Dd, self.xk, self.y)
        return u

    def signals(self):
        return self.y.copy()


def test_the_loop_with_the_fast_law_is_the_loop_with_the_law_as_written():
    cfg = experiment_from_mapping(
        {
            "controller": {"type": "hinf"},
            "road": {"type": "iso8608", "road_class": "C", "speed": 20.0, "seed": 3},
            "sim": {"duration": 3.0, "initial_state": X0},
        }
    )
    fast = simulate(cfg)
    ref = simulate(cfg, controller=_AsWritten(hinf.build(cfg.controller, cfg.plant, cfg.sim.control_period)))
    assert np.max(np.abs(fast.columns["u"])) > 100.0
    for name in ("z_s", "z_u", "u", "ddz_s"):
        np.testing.assert_allclose(fast.columns[name], ref.columns[name], rtol=1e-9, atol=1e-12)
    for name in fast.signals:
        np.testing.assert_allclose(fast.signals[name], ref.signals[name], rtol=1e-9, atol=1e-12)
