"""Linear analysis against theory: the passive transmissibility, the closed-loop matrices, a simulation's decay, the
measured (Welch) responses."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from tsfnn import analysis
from tsfnn.config import PlantConfig, experiment_from_mapping
from tsfnn.controllers import lqr, skyhook
from tsfnn.sim import simulate

X0 = [0.02, 0.02, 0.02, 0.02]  # the paper's initial state (m, m/s, m, m/s)

PLANT = PlantConfig()
PASSIVE = analysis.LinearController.static(np.zeros(4))
ISO_C = {"type": "iso8608", "road_class": "C", "speed": 20.0, "seed": 0}


def _two_mass(p, f_hz, extra_body_mass=0.0):
    """The quarter car's two force balances in the frequency domain, solved for Z_s, Z_u per unit Z_r."""
    out = []
    for f in np.atleast_1d(f_hz):
        s = 2j * np.pi * f
        ka, kt = p.K_a + s * p.C_a, p.K_t + s * p.C_t
        M = np.array(
            [[(p.m_s + extra_body_mass) * s**2 + ka, -ka], [-ka - extra_body_mass * s**2, p.m_us * s**2 + ka + kt]]
        )
        zs, zu = np.linalg.solve(M, [0.0, kt])
        out.append((s**2 * zs, zs - zu, zu - 1.0))
    return np.array(out).T


def test_passive_responses_equal_the_two_mass_transmissibility():
    f = np.logspace(-1, np.log10(30.0), 40)
    H = analysis.frequency_response(PLANT, PASSIVE, f)
    acc, travel, tire = _two_mass(PLANT, f)
    np.testing.assert_allclose(H["ddz_s"], acc, rtol=1e-9)
    np.testing.assert_allclose(H["travel"], travel, rtol=1e-9)
    np.testing.assert_allclose(H["tire_deflection"], tire, rtol=1e-9)
    # Low frequency: the car follows the road (|ddz_s / z_r| -> w^2, travel and tire deflection -> 0).
    assert abs(H["ddz_s"][0]) == pytest.approx((2 * np.pi * f[0]) ** 2, rel=0.01)


def test_acceleration_feedback_solves_the_algebraic_loop_as_added_mass():
    """u = -k ddz_s pushes the body with -k ddz_s and the wheel with +k ddz_s: the body behaves k kg heavier."""
    k = 150.0
    lin = analysis.LinearController.static([0.0, 0.0, 0.0, 0.0, -k])
    f = np.array([0.5, 1.5, 8.0, 20.0])
    H = analysis.frequency_response(PLANT, lin, f)
    acc, travel, _ = _two_mass(PLANT, f, extra_body_mass=k)
    np.testing.assert_allclose(H["ddz_s"], acc, rtol=1e-9)
    np.testing.assert_allclose(H["travel"], travel, rtol=1e-9)


def test_lqr_closed_loop_is_the_designs_a_minus_bk_and_faults_multiply_the_springs():
    d = lqr.design(lqr.Config(), PLANT)
    lin = analysis.linear_controller(lqr.Config(), PLANT)
    np.testing.assert_allclose(analysis.closed_loop(PLANT, lin)[0], d.closed_loop, rtol=1e-12)
    A50 = analysis.closed_loop(PLANT, lin, {"K_a": 50.0, "K_t": 50.0})[0]
    assert A50[3, 2] - d.closed_loop[3, 2] == pytest.approx(-49 * (PLANT.K_a + PLANT.K_t) / PLANT.m_us)


def test_stability_table_damping_of_a_known_pair():
    rows = analysis.stability_table(PLANT, analysis.linear_controller(skyhook.Config(), PLANT), (1, 50))
    for row in rows:
        lam = row["least_damped_eig_1ps"]
        assert row["stable"] and row["min_damping"] == pytest.approx(-lam.real / abs(lam))
    assert rows[1]["min_damping"] < rows[0]["min_damping"]


@pytest.mark.parametrize("controller", ["lqr", "skyhook"])
def test_the_mujoco_loop_follows_the_closed_loop_matrix_exponential(controller):
    x0 = np.array([0.02, 0.0, 0.01, 0.0])
    cfg = experiment_from_mapping(
        {"controller": {"type": controller}, "sim": {"duration": 2.0, "initial_state": list(x0)}}
    )
    traj = simulate(cfg)
    lin = analysis.linear_controller(cfg.controller, PLANT)
    A = analysis.closed_loop(PLANT, lin)[0]
    t = traj.columns["t"][::100]
    pred = np.array([scipy.linalg.expm(A * tk) @ x0 for tk in t])
    got = traj.state[::100]
    # The 1 kHz zero-order hold of the force is the only difference from the continuous loop.
    assert np.max(np.abs(got[:, 0] - pred[:, 0])) < 0.02 * np.max(np.abs(x0))


def test_hinf_eigenvalues_predict_the_growth_of_the_faulted_loop():
    """The comfort H-infinity design has a real unstable pole once K_a and K_t double: the MuJoCo run (1 kHz, the
    discrete law) grows at that rate."""
    pytest.importorskip("slycot")
    from tsfnn.controllers import hinf

    cfg = experiment_from_mapping(
        {
            "controller": {"type": "hinf"},
            "sim": {"duration": 8.0, "initial_state": [0.01, 0.0, 0.0, 0.0]},
            "faults": [{"time": 0.0, "K_a_factor": 2.0, "K_t_factor": 2.0}],
        }
    )
    lin = analysis.linear_controller(cfg.controller, PLANT)
    ev = analysis.eigenvalues(PLANT, lin, {"K_a": 2.0, "K_t": 2.0})
    assert ev[0].real > 0 and abs(ev[0].imag) < 1e-9 and ev[1].real < 0
    assert hinf.Config().beta == cfg.controller.beta
    traj = simulate(cfg)
    c = traj.columns
    t, zs = c["t"], np.abs(c["z_s"])
    late = (t > 4.0) & (np.abs(c["u"]) < PLANT.u_max)
    rate = np.polyfit(t[late], np.log(zs[late]), 1)[0]
    assert rate == pytest.approx(ev[0].real, rel=0.1)


def test_measured_welch_responses_match_the_analytic_ones_on_an_iso_road():
    cfg = experiment_from_mapping(
        {"controller": {"type": "lqr"}, "road": ISO_C, "sim": {"duration": 20.0, "initial_state": X0}}
    )
    traj = simulate(cfg)
    f, H, coh = analysis.measured_response(traj, t_start=2.0)
    lin = analysis.linear_controller(cfg.controller, PLANT)
    band = (f >= 1.0) & (f <= 20.0)
    ref = analysis.frequency_response(PLANT, lin, f[band])
    for name in analysis.OUTPUTS:
        good = coh[name][band] > 0.99
        assert good.mean() > 0.9
        err = np.abs(np.abs(H[name][band][good]) / np.abs(ref[name][good]) - 1.0)
        assert np.median(err) < 0.03 and err.max() < 0.15, name


def test_frequency_figure_is_written(tmp_path):
    f = np.logspace(-1, 1.5, 50)
    H = analysis.frequency_response(PLANT, PASSIVE, f)
    path = tmp_path / "fr.png"
    analysis.frequency_figure(
        [
            {"label": "passive (analytic)", "column": "nominal", "f_hz": f, "H": H, "style": "analytic"},
            {"label": "passive (measured)", "column": "x50", "f_hz": f, "H": H, "style": "measured"},
        ],
        path,
    )
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_frequency_figures_legend_is_inside_the_figure():
    # A report's labels (controller and plant state) on one column of axes: the legend lies wholly inside the
    # figure, below the axes (it was cut off at both edges).
    import matplotlib.pyplot as plt

    f = np.logspace(-1, 1.5, 50)
    H = analysis.frequency_response(PLANT, PASSIVE, f)
    curves = [
        {"label": f"{name}, ISO C, seed 0 ({style})", "column": "nominal", "f_hz": f, "H": H, "style": style}
        for name in ("passive", "skyhook", "lqr", "backstepping", "hinf")
        for style in ("analytic", "measured")
    ]
    fig = analysis._frequency_fig(curves, (0.1, 30.0), "Road to body acceleration")
    renderer = fig.canvas.get_renderer()
    legend = fig.legends[0].get_window_extent(renderer)
    assert len(fig.legends) == 1
    assert 0 <= legend.x0 and legend.x1 <= fig.bbox.width and 0 <= legend.y0
    assert all(ax.get_tightbbox(renderer).y0 >= legend.y1 - 1.0 for ax in fig.axes)
    plt.close(fig)


def test_mpc_is_analysed_by_its_unconstrained_gain():
    pytest.importorskip("osqp")
    from tsfnn.controllers import mpc

    cfg = mpc.Config()
    lin = analysis.linear_controller(cfg, PLANT, 0.001)
    np.testing.assert_allclose(lin.D[0, :4], -mpc.design(cfg, PLANT, 0.001).K)
    assert lin.order == 0 and lin.D[0, 4] == 0.0


# --------------------------------------------------------------------------------------------- per corner on a vehicle


def _vehicle_config(kind: str, controller: str, faults=(), **extra):
    from tsfnn.config import experiment_from_mapping

    n = {"half_car": 8, "full_car": 14}[kind]
    return experiment_from_mapping(
        {
            "vehicle": {"type": kind},
            "controller": {"type": controller, **extra},
            "sim": {"initial_state": [0.0] * n},
            "faults": list(faults),
        }
    )


#: K_a and K_t x50 at 10.05 s: at the front (the half car's f, the full car's fl and fr) or at every corner
X50 = {"time": 10.05, "K_a_factor": 50.0, "K_t_factor": 50.0}


def _sampled_per_corner_hinf_loop(config) -> np.ndarray:
    """The same loop built apart, in discrete time as the bench runs it: the vehicle's linear model by zero-order
    hold at the control period T, each corner's discrete law (HinfController's Ad, Bd, Cd, Dd) reading sd_c and
    ab_c = (dz_s_c(k) - dz_s_c(k-1)) / T (the previous rate a state of its own). State [x, dz_s_c(k-1)..., xk...]."""
    from tsfnn.sim import Simulation

    sim = Simulation(config)
    car, T = sim.plant, config.sim.control_period
    A, B, _ = car.linear_model()
    nx, n, n_ch = A.shape[0], car.n_dof, len(car.chassis_names)
    ctrls = sim.controller.controllers
    nc = len(ctrls)
    M = scipy.linalg.expm(np.block([[A, B], [np.zeros((nc, nx + nc))]]) * T)
    Ad, Bd = M[:nx, :nx], M[:nx, nx:]
    orders = [c.Ad.shape[0] for c in ctrls]
    N = nx + nc + sum(orders)
    Phi, U = np.zeros((N, N)), np.zeros((nc, N))
    o = nx + nc
    for c, law in enumerate(ctrls):
        sd, v = np.zeros(nx), np.zeros(nx)
        sd[:n_ch], sd[n_ch + c], v[n : n + n_ch] = car.corner_levers[c], -1.0, car.corner_levers[c]
        Y = np.zeros((2, N))
        Y[0, :nx], Y[1, :nx], Y[1, nx + c] = sd, v / T, -1.0 / T
        X = np.zeros((orders[c], N))
        X[:, o : o + orders[c]] = np.eye(orders[c])
        U[c] = law.Cd[0] @ X + law.Dd[0] @ Y
        Phi[o : o + orders[c]] = law.Ad @ X + law.Bd @ Y
        Phi[nx + c, :nx] = v
        o += orders[c]
    Phi[:nx, :nx] = Ad
    Phi[:nx] += Bd @ U
    sim.close()
    return Phi


def test_the_per_corner_hinf_is_unstable_in_roll_on_the_full_car():
    # Designed on each corner's quarter car it is stable there, and unstable on the full car: a real pole at
    # +1.51 1/s that moves the roll. The sampled loop, built apart (zero-order hold, the discrete law, the
    # finite-difference acceleration), has the same pole: log(lambda) / T within 1 %.
    from tsfnn.analysis import per_corner_instability

    config = _vehicle_config("full_car", "hinf")
    (unstable,) = per_corner_instability(config)
    assert unstable.plant == "on the nominal full_car" and unstable.t_s is None
    pole = unstable.max_real_1ps
    assert unstable.mode == "roll" and pole == pytest.approx(1.51, abs=0.01)
    ev = np.linalg.eigvals(_sampled_per_corner_hinf_loop(config))
    sampled = np.log(ev[np.argmax(np.abs(ev))].astype(complex)) / config.sim.control_period
    assert abs(sampled.imag) < 1e-9 and sampled.real == pytest.approx(pole, rel=0.01)


@pytest.mark.parametrize(
    "kind,controller,extra",
    [
        ("half_car", "hinf", {}),  # no roll: stable
        ("full_car", "hinf", {"design": "vehicle"}),  # designed on the whole vehicle: not a per-corner loop
        ("full_car", "lqr", {}),
        ("full_car", "skyhook", {}),
        ("full_car", "backstepping", {}),  # not linear: not analysed
    ],
)
def test_stable_or_not_per_corner_loops_have_no_instability(kind, controller, extra):
    from tsfnn.analysis import per_corner_instability

    assert per_corner_instability(_vehicle_config(kind, controller, **extra)) == []


def _stiff_vehicle_pole(config, axles) -> float:
    """The largest real part of the nominal per-corner designs closed on a vehicle built with K_a and K_t x50 at
    ``axles`` in its ``[vehicle]`` (no fault): the plant a fault leaves, written down directly."""
    import dataclasses

    from tsfnn.vehicles import FullCar, HalfCar, design_plant

    v = config.vehicle
    stiff = dataclasses.replace(
        v, **{f"{k}_{axle}": 50.0 * getattr(v, f"{k}_{axle}") for k in ("K_a", "K_t") for axle in axles}
    )
    car = {"half_car": HalfCar, "full_car": FullCar}[v.type](stiff, config.sim)
    make = analysis.LINEAR[config.controller.TYPE]
    lins = [make(config.controller, p, config.sim.control_period) for p in design_plant(config).corner_plants()]
    return float(np.linalg.eigvals(analysis.per_corner_closed_loop(car, lins)).real.max())


def test_a_per_corner_design_unstable_only_after_the_fault_is_found_there():
    # The half car's per-corner H-infinity is stable on the nominal half car and unstable once the front springs are
    # x50 (the half_car.toml scenario): the faulted plant's pole is that of a half car built with those springs.
    config = _vehicle_config("half_car", "hinf", faults=[{**X50, "corner": "f"}])
    nominal, faulted = analysis.per_corner_poles(config)
    assert nominal.plant == "on the nominal half_car" and nominal.max_real_1ps == pytest.approx(-0.474, abs=1e-3)
    assert faulted.plant == "after the fault at t = 10.05 s" and faulted.t_s == 10.05
    assert faulted.max_real_1ps == pytest.approx(_stiff_vehicle_pole(config, ["front"]), abs=1e-9)
    assert faulted.max_real_1ps == pytest.approx(0.731, abs=1e-3)
    assert analysis.per_corner_instability(config) == [faulted]
    # a fault past the end of the run is never applied: nothing to judge after it
    late = _vehicle_config("half_car", "hinf", faults=[{**X50, "corner": "f", "time": 20.0}])
    assert [p.plant for p in analysis.per_corner_poles(late)] == ["on the nominal half_car"]


def test_each_fault_set_is_judged_on_the_vehicle_it_leaves():
    # Two faults: every corner's springs x50 at 10.05 s, then x1 (no change) at 12 s; each judged on the vehicle
    # with every fault up to it applied, the full car's built directly with its springs x50 the reference.
    config = _vehicle_config(
        "full_car", "lqr", faults=[X50, {**X50, "time": 12.0, "K_a_factor": 1.0, "K_t_factor": 1.0}]
    )
    nominal, first, second = analysis.per_corner_poles(config)
    assert [first.plant, second.plant] == ["after the fault at t = 10.05 s", "after the fault at t = 12 s"]
    assert (
        first.max_real_1ps
        == second.max_real_1ps
        == pytest.approx(_stiff_vehicle_pole(config, ["front", "rear"]), abs=1e-9)
    )
    assert nominal.max_real_1ps < 0 and first.max_real_1ps != pytest.approx(nominal.max_real_1ps, abs=1e-3)


@pytest.mark.parametrize(
    "sets,poles",
    [
        ([], "+1.51 1/s (roll) on the nominal full_car"),  # the fault at 10.05 s is past the run's end: not judged
        (
            ["faults.0.time=0.0"],
            "+1.51 1/s (roll) on the nominal full_car, +1.78 1/s (roll) after the fault at t = 0 s",
        ),
    ],
)
def test_tsfnn_run_warns_of_a_per_corner_design_unstable_on_the_car(tmp_path, capsys, sets, poles):
    from tsfnn.cli import main

    args = [
        "run",
        str(Path(__file__).resolve().parents[1] / "experiments" / "full_car.toml"),
        "--out",
        str(tmp_path / "run"),
        "--no-record",
        "--no-figures",
    ]
    args += ["--quiet", "--set", 'controller={type="hinf"}', "--set", "sim.duration=0.01"]
    assert main(args + [a for s in sets for a in ("--set", s)]) == 0
    lines = [line for line in capsys.readouterr().err.splitlines() if "designed on each corner" in line]
    assert lines == [
        "tsfnn: warning: controller.type = hinf, designed on each corner's quarter car, is unstable on the full_car's "
        f'linear model: a closed-loop pole at {poles}; controller.design = "vehicle" designs it on the whole vehicle'
    ]


def test_a_vehicles_divergence_hint_names_the_unstable_per_corner_loop():
    from tsfnn.diagnostics import vehicle_hint
    from tsfnn.vehicles import make_plant

    config = _vehicle_config("full_car", "hinf")
    hint = vehicle_hint(make_plant(config), config, passive_at=lambda: None)  # the passive car stays inside
    assert hint.endswith(
        "so not the integrator; the controller, designed on each corner's quarter car, is unstable on the "
        "full_car's linear model: a closed-loop pole at +1.51 1/s (roll) on the nominal full_car"
    )
    config = _vehicle_config("half_car", "hinf", faults=[{**X50, "corner": "f"}])  # unstable after the fault only
    hint = vehicle_hint(make_plant(config), config, passive_at=lambda: None)
    assert hint.endswith("linear model: a closed-loop pole at +0.731 1/s (heave) after the fault at t = 10.05 s")
    config = _vehicle_config("full_car", "lqr")
    assert "check the controller's gains" in vehicle_hint(make_plant(config), config, passive_at=lambda: None)
