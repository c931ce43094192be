"""The half car and the full car (tsfnn.vehicles) against their linear model, and the loop that runs them.

The MuJoCo models are the linear ODE of ``linear_model()`` up to the integrator's error (tsfnn/vehicles.py says
why); these tests measure that: the trajectory against the ODE solved exactly per step from the logged road and
forces (the matrix exponential of the system augmented with the road held at its logged rate and the force held),
across a single-corner x50 fault; the state at rest; the modes of the MuJoCo model (finite-difference
linearisation, ``mujoco.mjd_transitionFD``) against the eigenvalues.
"""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest

from tsfnn.config import (
    CORNERS,
    ConfigError,
    PlantConfig,
    VehicleConfig,
    experiment_from_mapping,
    load_experiment,
    to_mapping,
)
from tsfnn.controllers import CONTROLLER_TYPES
from tsfnn.sim import simulate
from tsfnn.trajectory import vehicle_columns
from tsfnn.vehicles import FullCar, HalfCar, exact_per_step, linearise_fd, trajectory_state

KINDS = {"half_car": (HalfCar, 8, "f"), "full_car": (FullCar, 14, "fl")}


def _x0(kind: str, heave: float = 0.0) -> list[float]:
    x0 = [0.0] * KINDS[kind][1]
    x0[0] = heave
    return x0


def _scenario(kind: str, scale: float = 1.0, controller: str = "skyhook", duration: float = 1.2, **sections):
    """The paper's scenario shortened: a 2 cm heave at rest, a 3 cm rock at 0.1 s, one corner's springs x50 at
    0.15 s, a 3 cm pothole at 0.6 s, all times ``scale``."""
    road = {
        "type": "sequence",
        "segments": [
            {"type": "bump", "start": 0.1, "height": 0.03 * scale, "length": 0.3},
            {"type": "pothole", "start": 0.6, "height": 0.03 * scale, "length": 0.5},
        ],
    }
    data = {
        "vehicle": {"type": kind},
        "controller": {"type": controller},
        "sim": {"duration": duration, "initial_state": _x0(kind, 0.02 * scale)},
        "road": road,
        "faults": [{"time": 0.15, "K_a_factor": 50.0, "K_t_factor": 50.0, "corner": KINDS[kind][2]}],
        **sections,
    }
    return experiment_from_mapping(data)


@pytest.mark.parametrize("kind", KINDS)
def test_the_columns_are_the_contracts(kind):
    traj = simulate(_scenario(kind, duration=0.01))
    names, units = vehicle_columns(kind)
    assert traj.column_names == names
    assert units["theta"] == "rad" and units[f"F_z_{KINDS[kind][2]}"] == "N" and units["ddtheta"] == "rad/s^2"
    assert traj.vehicle_type == kind
    if kind == "full_car":
        assert names[:10] == ("t", "z", "dz", "theta", "dtheta", "phi", "dphi", "ddz", "ddtheta", "ddphi")
        assert names[10:23] == tuple(
            f"{k}_fl"
            for k in ("z_s", "dz_s", "z_u", "dz_u", "z_r", "dz_r", "u_cmd", "u", "F_z", "K_a", "C_a", "K_t", "C_t")
        )
    else:
        assert "phi" not in names and names[7] == "z_s_f" and names[-1] == "C_t_r"


@pytest.mark.parametrize("kind", KINDS)
def test_at_rest_on_a_flat_road_it_stays_within_a_nanometre(kind):
    cfg = experiment_from_mapping(
        {
            "vehicle": {"type": kind},
            "controller": {"type": "passive"},
            "sim": {"duration": 2.0, "initial_state": _x0(kind)},
        }
    )
    traj = simulate(cfg)
    car = KINDS[kind][0](cfg.vehicle, cfg.sim)
    drift = np.abs(trajectory_state(traj, car)[:, : car.n_dof]).max()  # m and rad (measured: 1.1e-11)
    assert drift < 1e-9, drift
    # the tire loads are the static shares: front b / (a + b), rear a / (a + b) of the sprung weight, plus the wheel
    v = cfg.vehicle
    m_body, per_side = (v.m_s / 2, 1) if kind == "half_car" else (v.m_s, 2)
    front = m_body * v.g * v.b / (v.a + v.b) / per_side
    f = KINDS[kind][2]
    np.testing.assert_allclose(traj[f"F_z_{f}"], front + v.m_us_front * v.g, rtol=1e-9)
    total = sum(traj[f"F_z_{c}"][-1] for c in car.corner_names)
    m_total = (v.m_s / 2 if kind == "half_car" else v.m_s) + sum(car.m_us)
    assert total == pytest.approx(m_total * v.g, rel=1e-9)


@pytest.mark.parametrize("kind", KINDS)
def test_mujoco_follows_the_linear_ode_across_a_single_corner_fault(kind):
    """Within 1e-3 of the peak displacement on the 3 cm scenario, and 1e-6 m at 1 mm amplitudes."""
    car_cls = KINDS[kind][0]
    for scale, bound in ((1.0, None), (1.0 / 30.0, 1e-6)):
        cfg = _scenario(kind, scale)
        traj = simulate(cfg)
        assert traj.divergence is None
        car = car_cls(cfg.vehicle, cfg.sim)
        x_mj = trajectory_state(traj, car)
        x_lin = exact_per_step(traj, car)
        f = KINDS[kind][2]
        assert traj[f"K_a_{f}"][-1] == 50 * traj[f"K_a_{f}"][0]  # the fault is in the run
        assert np.abs(traj["u_" + car.corner_names[-1]]).max() > 10.0  # forces are in it too
        n = car.n_dof
        err = np.abs(x_mj[:, :n] - x_lin[:, :n]).max()  # m and rad
        peak = np.abs(x_mj[:, :n]).max()
        if bound is None:
            assert err < 1e-3 * peak, (err, peak)
        else:
            assert err < bound, err
        # the corner columns are the corner maps of the state
        np.testing.assert_allclose(
            traj[f"z_s_{f}"],
            traj["z"] - car.corner_x[0] * traj["theta"] + car.corner_y[0] * (traj.columns.get("phi", 0.0)),
        )


@pytest.mark.parametrize("kind", KINDS)
def test_the_modes_of_the_mujoco_model_are_the_linear_models(kind):
    """Heave, pitch, (roll,) wheel hop: the eigenvalues of MuJoCo's dynamics linearised by finite differences about
    the equilibrium against those of linear_model(), nominal and after a one-corner fault; and away from the
    equilibrium (5 cm, 0.05 rad) the linearisation is the same: the nested hinges add no coupling (I_zz = I_yy)."""
    car = KINDS[kind][0](VehicleConfig(type=kind))
    n = car.n_dof
    for fault in (None, {"K_a": 50.0, "K_t": 50.0}):
        if fault:
            car.apply_fault(fault, [KINDS[kind][2]])
        car.reset()
        A_mj = linearise_fd(car)
        A = car.linear_model()[0]
        np.testing.assert_allclose(A_mj, A, rtol=0, atol=1e-5 * np.abs(A).max())
        lam_mj, lam = np.linalg.eigvals(A_mj), np.linalg.eigvals(A)
        key = lambda z: (round(z.imag, 2), z.real)  # noqa: E731
        lam_mj, lam = np.array(sorted(lam_mj, key=key)), np.array(sorted(lam, key=key))
        np.testing.assert_allclose(lam_mj, lam, rtol=1e-6)
        hz = sorted(abs(z.imag) / (2 * math.pi) for z in lam if z.imag > 0)
        assert len(hz) == n  # every mode oscillates: heave, pitch, (roll,) one wheel hop per corner
        assert 0.8 < hz[0] < 2.0 and 7.0 < hz[-1] < (100.0 if fault else 12.0)
    x = np.zeros(2 * n)
    x[:3] = (0.05, 0.05, 0.05 if n == 7 else 0.0)
    x[n : n + 3] = (0.3, 0.3, 0.3 if n == 7 else 0.0)
    car.reset(x)
    np.testing.assert_allclose(linearise_fd(car), car.linear_model()[0], rtol=0, atol=1e-5 * np.abs(A).max())


def test_the_half_car_with_equal_axles_is_two_quarter_cars():
    """a = b, equal corners and the same road under both wheels at once (lag 1e-12 s, a sine in time: the road's
    speed is the car's): each corner is the quarter car of its static load, for every controller through
    PerCorner."""
    qc = PlantConfig()
    vehicle = {
        "type": "half_car",
        "m_s": 4 * qc.m_s,  # the half car carries half: two corners of m_s each
        "I_yy": 1500.0,
        "a": 1.2,
        "b": 1.2,
        "speed": 2.4e12,
        **{f"{k}_{ax}": getattr(qc, k) for k in ("K_a", "C_a", "K_t", "C_t") for ax in ("front", "rear")},
        "m_us_front": qc.m_us,
        "m_us_rear": qc.m_us,
        "u_max": qc.u_max,
    }
    road = {
        "type": "sine",
        "start": 0.10025,
        "amplitude": 0.02,
        "frequency": 3.0,
        "speed": vehicle["speed"],
    }  # off the grid
    faults = [{"time": 0.3, "K_a_factor": 50.0, "K_t_factor": 50.0}]
    for ctrl in ("skyhook", "lqr", "tsfnn"):
        quarter = simulate(
            experiment_from_mapping(
                {
                    "controller": {"type": ctrl},
                    "sim": {"duration": 0.6, "initial_state": [0.02] * 4},  # as each corner of the half car below
                    "road": road,
                    "faults": faults,
                }
            )
        )
        half = simulate(
            experiment_from_mapping(
                {
                    "vehicle": vehicle,
                    "controller": {"type": ctrl},
                    "sim": {"duration": 0.6, "initial_state": [0.02, 0.0, 0.02, 0.02, 0.02, 0.0, 0.02, 0.02]},
                    "road": road,
                    "faults": faults,
                }
            )
        )
        assert np.abs(half["theta"]).max() < 1e-12
        for c in ("f", "r"):
            for k, tol in (("z_s", 1e-9), ("dz_s", 1e-8), ("z_u", 1e-9), ("u", 1e-5), ("F_z", 1e-5)):
                np.testing.assert_allclose(half[f"{k}_{c}"], quarter[k], rtol=0, atol=tol, err_msg=f"{ctrl} {k}_{c}")
        assert np.abs(quarter["u"]).max() > 100.0


class _Plain:
    """A controller forwarded through plain Python methods: no compiled kernel for PerCorner or the loop to see."""

    def __init__(self, inner):
        self.inner, self.signal_names = inner, inner.signal_names

    def reset(self):
        self.inner.reset()

    def compute(self, t, x, u_prev):
        return self.inner.compute(t, np.array(x), u_prev)

    def signals(self):
        return self.inner.signals()


@pytest.mark.parametrize("ctrl", ["tsfnn", pytest.param("hinf", marks=pytest.mark.slow)])
@pytest.mark.parametrize("kind", KINDS)
def test_the_per_corner_kernels_run_their_rows_as_the_plain_python_wrapper_does(kind, ctrl):
    """A per-corner T-S FNN (or hinf) runs in the compiled loop (tsfnn._numba: its Corners kernel) and gives the
    rows, bit for bit, of the same controllers called through plain Python in the Python loop (PerCorner's general
    path, the vehicle's corner_states)."""
    from tsfnn.controllers import build_controller
    from tsfnn.controllers.base import PerCorner
    from tsfnn.sim import Simulation
    from tsfnn.vehicles import make_plant

    cfg = _scenario(kind, controller=ctrl, duration=0.4)
    plain = PerCorner(
        lambda p, T: _Plain(build_controller(cfg.controller, p, T)), make_plant(cfg), cfg.sim.control_period
    )
    fast = Simulation(cfg)
    assert fast.compiled and not Simulation(cfg, controller=plain).compiled
    fast.run()
    a, b = fast.trajectory(), simulate(cfg, controller=plain)
    assert a.divergence is None and b.divergence is None and len(a) == cfg.sim.n_steps
    for c in a.column_names:
        assert a[c].tobytes() == b[c].tobytes(), c
    per_corner = {"tsfnn": 27, "hinf": 2}[ctrl]  # the T-S FNN's signals; hinf's measurements (sd, ab)
    assert a.signals.keys() == b.signals.keys() and len(a.signals) == per_corner * len(CORNERS[kind])
    for s in a.signals:
        assert a.signals[s].tobytes() == b.signals[s].tobytes(), s
    assert all(np.abs(a[f"u_{c}"]).max() > 100 for c in CORNERS[kind])


@pytest.mark.parametrize("case", ["state-limit", "nan-command"])
def test_a_vehicle_diverges_in_the_compiled_loop_where_and_as_in_the_python_loop(case):
    """A state past sim.divergence_limit (the rock sets the wheels moving faster than 0.5 m/s), or a NaN command of
    the rear corners (a NaN in their kernels' B^+): the compiled per-corner T-S FNN stops at the row, with the reason
    and the state, that the same controllers in plain Python do, its rows up to there bit for bit theirs."""
    from tsfnn.controllers import build_controller
    from tsfnn.controllers.base import PerCorner
    from tsfnn.controllers.fuzzy_neural import kernel as grid_kernel
    from tsfnn.sim import Simulation
    from tsfnn.vehicles import make_plant

    cfg = _scenario("full_car", controller="tsfnn", duration=0.4)
    if case == "state-limit":
        cfg = _scenario("full_car", controller="tsfnn", duration=0.4, sim={**_sim(cfg), "divergence_limit": 0.5})

    def build(p, T):
        c = build_controller(cfg.controller, p, T)
        if case == "nan-command" and p.m_us == cfg.vehicle.m_us_rear:  # the rear corners
            c.compiled_kernel().p[grid_kernel.P_BP : grid_kernel.P_BP + 4] = np.nan
        return c

    plant, T = make_plant(cfg), cfg.sim.control_period
    fast = Simulation(cfg, controller=PerCorner(build, plant, T))
    assert fast.compiled
    fast.run()
    a, b = fast.trajectory(), simulate(cfg, controller=PerCorner(lambda p, T: _Plain(build(p, T)), plant, T))
    assert a.divergence is not None and b.divergence is not None
    assert a.divergence.message() == b.divergence.message() and a.divergence.time_s == b.divergence.time_s
    if case == "state-limit":
        assert "divergence_limit" in a.divergence.message() and 0.1 < a.divergence.time_s < 0.4
    else:
        assert "NaN" in a.divergence.message() and a.divergence.time_s == 0.0
    assert len(a) == len(b)
    for c in a.column_names:
        assert a[c].tobytes() == b[c].tobytes(), c


def _sim(cfg) -> dict:
    return {"duration": cfg.sim.duration, "initial_state": list(cfg.sim.initial_state)}


def test_a_fresh_process_loads_the_vehicles_compiled_loop_from_the_disk_cache():
    """After this process has run the full car's per-corner T-S FNN compiled (numba's disk cache written), a new
    process runs it without compiling anything: the loop's first call there is a cache hit."""
    import subprocess
    import sys
    from pathlib import Path

    from tsfnn.sim import Simulation

    assert Simulation(_scenario("full_car", controller="tsfnn", duration=0.01)).compiled
    code = (
        "import sys; sys.path.insert(0, 'tests')\n"
        "from test_vehicles import _scenario; from tsfnn.sim import Simulation; from tsfnn import _numba\n"
        "assert Simulation(_scenario('full_car', controller='tsfnn', duration=0.01)).compiled\n"
        "st = _numba._closed_loop.stats\n"
        "print(len(st.cache_hits), len(st.cache_misses))\n"
    )
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=root)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["1", "0"], out.stdout
    assert "compiling" not in out.stderr


SLOW = {"mpc", "hinf"}


@pytest.mark.parametrize(
    "ctrl",
    [pytest.param(c, marks=pytest.mark.slow) if c in SLOW else c for c in CONTROLLER_TYPES if c != "fmu"],
)  # an FMU needs its file: tests/test_fmu.py runs one per corner
def test_every_builtin_controller_runs_per_corner_on_the_full_car(ctrl):
    cfg = _scenario("full_car", controller=ctrl, duration=0.3)
    traj = simulate(cfg)
    assert traj.divergence is None
    forces = [np.abs(traj[f"u_{c}"]).max() for c in ("fl", "fr", "rl", "rr")]
    if ctrl != "passive" and ctrl != "constant":
        assert min(forces) > 0.0
        # each corner its own force: the front-left one is broken, the rear ones another plant
        assert not np.array_equal(traj["u_fl"], traj["u_fr"]) and not np.array_equal(traj["u_fr"], traj["u_rr"])


def test_an_import_path_controller_runs_per_corner(tmp_path):
    (tmp_path / "own_law.py").write_text(
        textwrap.dedent(
            """
            class BodyDamper:
                def __init__(self, params, plant, control_period):
                    self.c = params["c"]

                def compute(self, t, x, u_prev):
                    return -self.c * x[1]
            """
        )
    )
    exp = tmp_path / "exp.toml"
    exp.write_text(
        '[vehicle]\ntype = "full_car"\n[sim]\nduration = 0.2\n'
        "initial_state = [0.02, 0, 0, 0, 0, 0, 0, 0, 0.1, 0, 0, 0, 0, 0]\n"
        '[controller]\ntype = "own_law:BodyDamper"\nc = 2000.0\n'
    )
    traj = simulate(load_experiment(exp))
    assert traj.divergence is None
    np.testing.assert_allclose(traj["u_cmd_fl"][::2], -2000.0 * traj["dz_s_fl"][::2])


@pytest.mark.parametrize(
    "data, key, reason",
    [
        ({"vehicle": {"type": "half_car"}, "sim": {"initial_state": [0.02] * 4}}, "sim.initial_state", "8 items"),
        ({"vehicle": {"type": "full_car", "speed": 0.0}, "sim": {"initial_state": [0.0] * 14}}, "vehicle.speed", "> 0"),
        (
            {"vehicle": {"type": "half_car", "I_xx": 300.0}, "sim": {"initial_state": [0.0] * 8}},
            "vehicle.I_xx",
            "half_car",
        ),
        ({"vehicle": {"m_s": 300.0}}, "vehicle.m_s", "[plant]"),
        (
            {"vehicle": {"type": "full_car"}, "plant": {"m_s": 300.0}, "sim": {"initial_state": [0.0] * 14}},
            "plant",
            "[vehicle]",
        ),
        (
            {
                "vehicle": {"type": "full_car"},
                "sensors": {"noise_std": [0.0, 1e-3, 0.0, 1e-3]},
                "sim": {"initial_state": [0.0] * 14},
            },
            "sensors.noise_std",
            "must have 14 items for the full_car, one per state z, theta, phi",
        ),
        ({"sensors": {"quantization": [0.0] * 8}}, "sensors.quantization", "must have 4 items"),
        (
            {"vehicle": {"type": "half_car"}, "mismatch": {"I_xx_factor": 1.3}, "sim": {"initial_state": [0.0] * 8}},
            "mismatch.I_xx_factor",
            "no roll",
        ),
        ({"mismatch": {"I_yy_factor": 1.3}}, "mismatch.I_yy_factor", "the quarter car"),
        (
            {"vehicle": {"type": "half_car"}, "faults": [{"corner": "fl"}], "sim": {"initial_state": [0.0] * 8}},
            "faults.0.corner",
            "no corner 'fl'",
        ),
        ({"faults": [{"corner": "fl"}]}, "faults.0.corner", "one corner"),
        (
            {
                "vehicle": {"type": "full_car"},
                "faults": [{"corner": ["fl", "fl"]}],
                "sim": {"initial_state": [0.0] * 14},
            },
            "faults.0.corner",
            "names a corner twice",  # it would get the factors twice
        ),
        (
            {"road": {"type": "sequence", "segments": [{"type": "bump"}, {"type": "pothole", "track": "right"}]}},
            "road.segments.1.track",
            "the quarter car drives on the left track only",
        ),
        ({"faults": [{"corner": ["fl", "xx"]}]}, "faults.0.corner", "must be"),
        (
            {
                "vehicle": {"type": "half_car", "speed": 25.0},
                "road": {"type": "bump"},
                "sim": {"initial_state": [0.0] * 8},
            },
            "vehicle.speed",
            "the road's speed",
        ),
    ],
)
def test_what_the_vehicles_do_not_do_is_refused_by_name(data, key, reason):
    with pytest.raises(ConfigError) as err:
        experiment_from_mapping(data)
    assert err.value.key == key and reason in str(err.value), str(err.value)


def test_a_fault_names_corners_and_the_others_keep_their_springs():
    cfg = experiment_from_mapping(
        {
            "vehicle": {"type": "full_car"},
            "sim": {"duration": 0.2, "initial_state": _x0("full_car")},
            "faults": [{"time": 0.1, "C_a_factor": 2.0, "corner": ["fr", "rl"]}],
        }
    )
    traj = simulate(cfg)
    k = int(round(0.1 / cfg.sim.dt))
    for c, broken in (("fl", False), ("fr", True), ("rl", True), ("rr", False)):
        before, after = traj[f"C_a_{c}"][k - 1], traj[f"C_a_{c}"][k]
        assert after == (2.0 * before if broken else before), c
    assert ("fault: C_a x2 at fr, rl") in [label for _, label in traj.events]
    every = dict(cfg.faults[0].__dict__, corner=["all"])  # ["all"] is "all"
    assert experiment_from_mapping({**to_mapping(cfg), "faults": [every]}).faults[0].corner == "all"


def test_a_diverging_vehicle_says_its_state():
    cfg = experiment_from_mapping(
        {
            "vehicle": {"type": "half_car"},
            "controller": {"type": "constant", "force": 3000.0},
            "sim": {"duration": 1.0, "initial_state": [0.0] * 8, "divergence_limit": 0.001},
        }
    )
    traj = simulate(cfg)
    assert traj.divergence is not None and 0 < len(traj) < 2000
    msg = traj.divergence.message()
    assert "theta = " in msg and " rad" in msg and "dz_u_r = " in msg and "stiffest mode of the half_car" in msg


def test_a_vehicle_run_folder_has_its_columns_with_units(tmp_path):
    import json

    from tsfnn.runfolder import write_run
    from tsfnn.tablemeta import read_table_metadata

    cfg = _scenario("full_car", duration=0.05)
    traj = simulate(cfg)
    write_run(traj, cfg, tmp_path / "run", figures=False)  # view's tests draw them (10 s)
    units, meta = read_table_metadata(tmp_path / "run" / "trajectory.parquet")
    names, want = vehicle_columns("full_car")
    assert tuple(units) == names and units == want
    status = json.loads((tmp_path / "run" / "run.json").read_text())
    assert status["status"] == "ok" and status["rows"] == len(traj)
    resolved = (tmp_path / "run" / "config.resolved.toml").read_text()
    assert 'type = "full_car"' in resolved and 'corner = "fl"' in resolved
    assert load_experiment(tmp_path / "run" / "config.resolved.toml") == cfg  # it runs again as it ran


def _uncoupled_half_car(**extra):
    """A half car whose corners are uncoupled: I_yy of the half body = m a b (dynamic index 1), a != b."""
    a, b, m_s = 1.1, 1.6, 1460.0
    return VehicleConfig(type="half_car", m_s=m_s, I_yy=2 * (m_s / 2) * a * b, a=a, b=b, **extra)


def test_the_whole_vehicle_lqr_solves_its_riccati_equation_and_its_cost():
    from tsfnn.controllers.lqr import Config, design_vehicle

    car = FullCar(VehicleConfig(type="full_car"))
    d = design_vehicle(Config(), car)
    A, B, Q, N, R, P, K = d.A, d.B, d.Q, d.N, d.R, d.P, d.K
    assert K.shape == (4, 14)
    residual = A.T @ P + P @ A - (P @ B + N) @ np.linalg.solve(R, B.T @ P + N.T) + Q
    assert np.abs(residual).max() < 1e-8 * np.abs(Q).max()
    assert np.linalg.eigvals(A - B @ K).real.max() < 0
    # along a MuJoCo run from a heave and pitch, inside the force limit, the cost integrated is x0^T P x0 (the
    # 1 kHz zero-order hold adds a little)
    x0 = np.zeros(14)
    x0[0], x0[1] = 0.01, 0.005
    cfg = experiment_from_mapping(
        {
            "vehicle": {"type": "full_car"},
            "controller": {"type": "lqr", "design": "vehicle"},
            "sim": {"duration": 6.0, "initial_state": x0.tolist()},
        }
    )
    traj = simulate(cfg)
    assert np.abs(np.column_stack([traj[f"u_{c}"] for c in car.corner_names])).max() < 3000.0
    x = trajectory_state(traj, car)
    u = np.column_stack([traj[f"u_{c}"] for c in car.corner_names])
    z = x @ d.C.T + u @ d.D.T
    J = float(np.sum(z * z) * cfg.sim.dt)
    assert J == pytest.approx(d.cost(x0), rel=0.01), (J, d.cost(x0))  # measured: 0.18 % above


def test_on_uncoupled_corners_the_whole_vehicle_lqr_is_the_per_corner_one():
    from tsfnn.controllers.lqr import Config, design, design_vehicle

    car = HalfCar(_uncoupled_half_car())
    whole = design_vehicle(Config(), car)
    for i, plant in enumerate(car.corner_plants()):
        K_corner = design(Config(), plant).K  # on [z_s_c, dz_s_c, z_u_c, dz_u_c]
        # the whole gain seen in corner coordinates: u_c = -K_c (T x), T the corner map of x
        T = np.vstack([np.r_[car.J_s[i], 0 * car.J_s[i]], np.r_[0 * car.J_s[i], car.J_s[i]]])
        T = np.vstack([T[0], T[1], np.r_[car.J_u[i], 0 * car.J_u[i]], np.r_[0 * car.J_u[i], car.J_u[i]]])
        np.testing.assert_allclose(whole.K[i], K_corner @ T, rtol=1e-6, atol=1e-6 * np.abs(K_corner).max())


@pytest.mark.parametrize("kind", KINDS)
def test_the_experiment_files_run_to_a_run_folder(kind, tmp_path):
    """experiments/half_car.toml and full_car.toml (the paper's scenario lifted), shortened, through ``tsfnn run``."""
    from pathlib import Path

    from tsfnn.cli import main

    exp = Path(__file__).resolve().parents[1] / "experiments" / f"{kind}.toml"
    cfg = load_experiment(exp)
    assert cfg.vehicle.type == kind and cfg.faults[0].corner == KINDS[kind][2]
    assert [s.track for s in cfg.road.segments] == ["left", "both"]
    assert cfg.sim.initial_state[0] == 0.02 and not any(cfg.sim.initial_state[1:])
    out = tmp_path / "run"
    sets = ["--set", "sim.duration=0.3", "--set", 'controller={type="skyhook"}']  # the file's T-S FNN: 4 x 3125 rules
    assert main(["run", str(exp), "--out", str(out), *sets, "--quiet", "--no-figures"]) == 0  # figures: 10 s
    for name in ("trajectory.parquet", "metrics.json", "config.resolved.toml", "run.json", "recording.rrd"):
        assert (out / name).is_file(), name


def test_the_acceleration_sensors_are_the_chassis_accelerations():
    """framelinacc z at the CG is ddz + g; frameangacc y is ddtheta, x is ddphi cos(theta) - dphi dtheta sin(theta)
    (the roll hinge nested in the pitch one): against MuJoCo's own qacc, away from the equilibrium."""
    car = FullCar(VehicleConfig(type="full_car"))
    x = np.zeros(14)
    x[:3] = (0.02, 0.05, 0.04)
    x[7:10] = (0.1, 0.3, -0.4)
    car.reset(x)
    qacc, sensed = car.data.qacc[:3].copy(), car.data.sensordata[car.acceleration_sel]
    assert car.acceleration_names == ("ddz", "ddtheta", "ddphi")
    np.testing.assert_allclose(sensed[0], qacc[0] + 9.81, rtol=1e-12)
    np.testing.assert_allclose(sensed[1], qacc[1], rtol=1e-12)
    np.testing.assert_allclose(sensed[2], qacc[2] * math.cos(0.05) - (-0.4) * 0.3 * math.sin(0.05), rtol=1e-12)
