"""The ideal loop compiled whole (tsfnn._numba.closed_loop) against the Python loop (tsfnn.sim).

The compiled loop makes the same calls in the same order on the same memory, so every test asks for equality bit
for bit (``tobytes``), not closeness: columns, signals, the identified model afterwards, the divergence and its
message. Skipped where numba is not installed (the Python loop then is the only loop).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from tsfnn import sim as sim_mod
from tsfnn.config import PlantConfig, experiment_from_mapping
from tsfnn.controllers import build_controller
from tsfnn.controllers import hinf as hinf_mod
from tsfnn.controllers.fuzzy_neural import controller as tsfnn_mod

pytest.importorskip("numba")
from tsfnn import _numba  # noqa: E402
from tsfnn.controllers import linear_kernel  # noqa: E402
from tsfnn.controllers.fuzzy_neural import kernel as grid_kernel  # noqa: E402

X0 = [0.02, 0.02, 0.02, 0.02]  # the paper's initial state (m, m/s, m, m/s)

PAPER = Path(__file__).resolve().parents[1] / "experiments" / "paper.toml"

pytestmark = pytest.mark.skipif(
    bool(_numba.loop_unavailable()), reason=f"no compiled loop: {_numba.loop_unavailable()}"
)


@pytest.fixture
def spy(monkeypatch):
    """The controller types of the runs that went through the compiled loop (the runs of the test's own controller:
    a divergence's hint may run the passive car too, compiled as well)."""
    calls = []
    real = sim_mod._CompiledChunks.for_simulation.__func__

    def counted(cls, sim):
        impl = real(cls, sim)
        if impl is not None and sim.ran.controller.TYPE != "passive":
            calls.append(sim.ran.controller.TYPE)
        return impl

    monkeypatch.setattr(sim_mod._CompiledChunks, "for_simulation", classmethod(counted))
    return calls


def _both(cfg, monkeypatch, controller_factory=None, progress=None):
    """(compiled, python) trajectories and controllers of one config."""
    out = []
    built = sim_mod._CompiledChunks.__dict__["for_simulation"]  # the spy's, when there is one
    for enabled in (True, False):
        # off: the Python loop around the same compiled kernel
        monkeypatch.setattr(
            sim_mod._CompiledChunks, "for_simulation", built if enabled else classmethod(lambda cls, sim: None)
        )
        if controller_factory is not None:
            ctrl = controller_factory()
        else:
            ctrl = build_controller(cfg.controller, cfg.plant, cfg.sim.control_period)
        out.append((sim_mod.simulate(cfg, controller=ctrl, progress=progress), ctrl))
    return out


def _assert_identical(a, b):
    assert len(a) == len(b)
    assert list(a.columns) == list(b.columns) and list(a.signals) == list(b.signals)
    for c in a.columns:
        assert a.columns[c].tobytes() == b.columns[c].tobytes(), c
    for s in a.signals:
        assert a.signals[s].tobytes() == b.signals[s].tobytes(), s
    assert a.events == b.events
    assert (a.divergence is None) == (b.divergence is None)
    if a.divergence is not None:
        assert a.divergence.message() == b.divergence.message()


def _cfg(**sections):
    base = {
        "controller": {"type": "tsfnn"},
        "sim": {"duration": 1.0, "initial_state": X0},
        "road": {"type": "bump", "height": 0.05},
    }
    base.update(sections)
    return experiment_from_mapping(base)


def test_paper_scenario_with_its_fault_is_bit_identical(monkeypatch, spy):
    """The paper's road and controller over 10.5 s: the x50 fault at 10 s falls inside; A afterwards too."""
    cfg = experiment_from_mapping(
        {
            "controller": {"type": "tsfnn"},
            "sim": {"duration": 10.5, "initial_state": X0},
            "faults": [{"time": 10.0, "K_a_factor": 50.0, "K_t_factor": 50.0}],
        }
    )
    (a, ca), (b, cb) = _both(cfg, monkeypatch)
    assert len(spy) == 1, "the paper configuration must take the compiled loop"
    assert a.divergence is None and len(a) == 21000
    _assert_identical(a, b)
    assert a["K_a"][-1] == 50.0 * a["K_a"][0]
    assert ca.A.tobytes() == cb.A.tobytes()
    assert np.abs(ca.A).max() > 0.0  # it did adapt


def test_faults_at_the_first_row_and_several_at_one_row(monkeypatch, spy):
    cfg = _cfg(
        faults=[
            {"time": 0.0, "C_a_factor": 2.0},
            {"time": 0.3, "K_a_factor": 3.0},
            {"time": 0.3, "K_t_factor": 4.0},
            {"time": 0.6, "K_a_factor": 0.5},
        ]
    )
    (a, _), (b, _) = _both(cfg, monkeypatch)
    assert len(spy) == 1
    _assert_identical(a, b)
    assert a["C_a"][0] == 2.0 * cfg.plant.C_a and a["K_t"][-1] == 4.0 * cfg.plant.K_t


def test_progress_is_reported_and_changes_nothing(monkeypatch, spy):
    cfg = _cfg()
    seen = []
    (a, _), (b, _) = _both(cfg, monkeypatch, progress=seen.append)
    fast = seen[: seen.index(1.0) + 1]  # the compiled loop's reports (it runs first)
    assert fast == sorted(fast) and fast[-1] == 1.0 and len(fast) >= 50
    _assert_identical(a, b)
    (c, _), _ = _both(cfg, monkeypatch)
    _assert_identical(a, c)


@pytest.mark.parametrize(
    "sections, reason",
    [
        # semi-implicit Euler with a x20000 tire spring is unstable at 0.5 ms: the state leaves the limit
        (
            {
                "sim": {"duration": 0.5, "integrator": "Euler", "initial_state": X0},
                "faults": [{"time": 0.1, "K_t_factor": 20000.0}],
            },
            "exceeds sim.divergence_limit",
        ),
        # a x1e15 tire: MuJoCo's acceleration check fires (and MuJoCo resets the state) before the limit
        (
            {
                "sim": {"duration": 0.5, "divergence_limit": 1e300, "initial_state": X0},
                "faults": [{"time": 0.1, "K_t_factor": 1e15}],
            },
            "mjWARN_BADQACC",
        ),
    ],
    ids=["state-limit", "bad-qacc"],
)
def test_divergence_stops_both_loops_at_the_same_row(monkeypatch, spy, sections, reason):
    (a, _), (b, _) = _both(_cfg(**sections), monkeypatch)
    assert len(spy) == 1
    assert a.divergence is not None and reason in a.divergence.message()
    assert 0.1 <= a.divergence.time_s < 0.11
    _assert_identical(a, b)


def test_nan_command_stops_both_loops(monkeypatch, spy):
    """A NaN in the kernel's parameters (B^+) makes u NaN at the first control step."""
    cfg = _cfg()

    def poisoned():
        c = build_controller(cfg.controller, cfg.plant, cfg.sim.control_period)
        c.compiled_kernel().p[grid_kernel.P_BP : grid_kernel.P_BP + 4] = np.nan
        return c

    (a, _), (b, _) = _both(cfg, monkeypatch, controller_factory=poisoned)
    assert len(spy) == 1
    assert a.divergence is not None and "the controller returned NaN" in a.divergence.message()
    assert a.divergence.time_s == 0.0 and len(a) == 0
    _assert_identical(a, b)


@pytest.mark.parametrize(
    "sections",
    [
        {
            "controller": {"type": "tsfnn", "implementation": "reference"},
            "sim": {"duration": 0.01, "initial_state": X0},
        },
        {"controller": {"type": "tsfnn", "membership": "triangular"}},
        {"controller": {"type": "tsfnn", "rules": "diagonal"}},
    ],
    ids=["reference", "triangular", "diagonal"],
)
def test_other_paths_keep_the_python_loop(monkeypatch, spy, sections):
    cfg = _cfg(**sections)
    traj = sim_mod.simulate(cfg)
    assert spy == [] and traj.divergence is None


SENSORS = {  # noise on every state, quantization on two, a delay, sampled every 1.5 ms (3 rows; the control period 2)
    "noise_std": [1e-4, 1e-3, 1e-4, 1e-3],
    "quantization": [2e-4, 0.0, 1e-4, 0.0],
    "delay": 0.002,
    "sample_period": 0.0015,
}


@pytest.mark.parametrize(
    "actuator, sensors",
    [
        ({"rate_limit": 2e4}, None),
        ({"rate_limit": 2e4, "time_constant": 0.005, "delay": 0.002}, None),
        (None, SENSORS),
        ({"rate_limit": 2e4}, SENSORS),
    ],
    ids=["rate limit", "rate limit, lag and dead time", "sensors", "rate limit and sensors"],
)
def test_a_rate_limited_or_measured_run_is_compiled_and_bit_identical(monkeypatch, spy, actuator, sensors):
    """The rate limit slewed (tsfnn.sim's 3'') and the measured path (3': each sample from the state, its noise and
    quantization, the sample seen after the delay) in the compiled loop, each row as the Python loop has it; the
    T-S FNN adapts on what it sees and on its own saturated command, the plant is driven by the slewed one."""
    cfg = _cfg(**({"actuator": actuator} if actuator else {}), **({"sensors": sensors} if sensors else {}))
    (a, ca), (b, cb) = _both(cfg, monkeypatch)
    assert len(spy) == 1, "a rate limit and [sensors] must take the compiled loop"
    _assert_identical(a, b)
    assert ca.A.tobytes() == cb.A.tobytes()
    if actuator is not None:
        slew = actuator["rate_limit"] * cfg.sim.dt  # N per physics step
        if len(actuator) == 1:  # the force applied is the slewed ctrl: at its rate where the command runs away
            du = np.abs(np.diff(np.concatenate([[0.0], a["u"]])))
            assert du.max() <= slew * (1 + 1e-9) and np.count_nonzero(du >= slew * (1 - 1e-9)) > 10
        assert not np.array_equal(a["u"], a["u_cmd"])
    if sensors is not None:
        z_s = a["z_s_meas"]
        assert not np.array_equal(z_s, a["z_s"]) and np.all(np.abs(np.round(z_s / 2e-4) * 2e-4 - z_s) < 1e-15)


def test_the_controller_offers_the_loop_only_for_the_compiled_kernel(monkeypatch):
    c = tsfnn_mod.TSFNNController(tsfnn_mod.Config(), PlantConfig(), 0.001)
    kern = c.compiled_kernel()
    assert isinstance(kern, grid_kernel.Kernel) and kern.sig is c._sig and kern.Theta is c._Theta
    triangular = tsfnn_mod.TSFNNController(tsfnn_mod.Config(membership="triangular"), PlantConfig(), 0.001)
    assert triangular.backend == "numba" and triangular.compiled_kernel() is None  # memberships in Python
    monkeypatch.setattr(tsfnn_mod.NUMBA, "enabled", False)
    assert tsfnn_mod.TSFNNController(tsfnn_mod.Config(), PlantConfig(), 0.001).compiled_kernel() is None


def test_the_environment_switch_turns_numba_off():
    import os
    import subprocess
    import sys

    code = (
        "import sys; from tsfnn.config import PlantConfig; from tsfnn.controllers.fuzzy_neural import controller as m; "
        "c = m.TSFNNController(m.Config(), PlantConfig(), 0.001); "
        "print(m.NUMBA.available, m.NUMBA.enabled, c.backend, c.compiled_kernel(), 'numba' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        env={**os.environ, "TSFNN_NUMBA": "0"},
        capture_output=True,
        text=True,
        check=True,
        cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
    ).stdout
    assert out.strip() == "True False numpy None False"


# --------------------------------------------------------------------------------------------- the linear law (hinf)

needs_robust = pytest.mark.skipif(
    not all(importlib.util.find_spec(m) for m in ("control", "slycot")), reason="hinf needs the robust extra"
)

ISO_C = {"type": "iso8608", "road_class": "C", "speed": 20.0, "seed": 3}


@pytest.mark.parametrize(
    "sections, diverges",
    [
        ({"sim": {"duration": 1.0, "initial_state": X0}}, False),
        (
            {
                "sim": {"duration": 2.0, "initial_state": X0},
                "faults": [{"time": 1.0, "K_a_factor": 50.0, "K_t_factor": 50.0}],
            },
            False,
        ),
        (
            {
                "sim": {"duration": 0.5, "integrator": "Euler", "initial_state": X0},
                "faults": [{"time": 0.1, "K_t_factor": 20000.0}],
            },
            True,
        ),
    ],
    ids=["healthy", "x50-fault", "state-limit"],
)
@needs_robust
def test_hinf_runs_the_compiled_loop_bit_for_bit_the_python_loop(monkeypatch, spy, sections, diverges):
    """On ISO 8608 class C, healthy, with the paper's x50 fault, and diverging (the x20000 tire under Euler): every
    row identical, the same divergence, and the same controller state afterwards."""
    cfg = experiment_from_mapping({"controller": {"type": "hinf"}, "road": ISO_C, **sections})
    (a, ca), (b, cb) = _both(cfg, monkeypatch)
    assert len(spy) == 1, "hinf must take the compiled loop"
    assert np.abs(a["u"][:200]).max() > 10.0  # the law acts
    assert (a.divergence is not None) == diverges
    _assert_identical(a, b)
    assert ca.xk.tobytes() == cb.xk.tobytes() and np.abs(ca.xk).max() > 0.0


@needs_robust
def test_the_compiled_linear_step_is_the_numpy_law_to_rounding(monkeypatch):
    """Step by step against HinfController.compute_numpy (the reference: numpy's BLAS product), then whole runs."""
    plant = PlantConfig()
    fast = hinf_mod.build(hinf_mod.Config(), plant, 0.001)
    assert fast.backend == "numba" and isinstance(fast.compiled_kernel(), linear_kernel.Linear)
    monkeypatch.setattr(hinf_mod.NUMBA, "enabled", False)
    ref = hinf_mod.build(hinf_mod.Config(), plant, 0.001)
    assert ref.backend == "numpy" and ref.compiled_kernel() is None
    rng = np.random.default_rng(7)
    for k in range(200):
        x = rng.normal(scale=0.01, size=4)
        u_fast, u_ref = fast.compute(k * 0.001, x, 0.0), ref.compute(k * 0.001, x, 0.0)
        assert u_fast == pytest.approx(u_ref, rel=1e-12, abs=1e-9)
        assert fast.signals().tobytes() == ref.signals().tobytes()  # y is computed as the reference does
        np.testing.assert_allclose(fast.xk, ref.xk, rtol=1e-12, atol=1e-15)
    assert abs(u_ref) > 1.0
    fast.reset()
    ref.reset()
    assert not fast.xk.any() and not fast.signals().any()
    assert fast.compute(0.0, x, 0.0) == pytest.approx(ref.compute(0.0, x, 0.0), rel=1e-12)  # no x_prev after reset

    cfg = experiment_from_mapping(
        {"controller": {"type": "hinf"}, "road": ISO_C, "sim": {"duration": 2.0, "initial_state": X0}}
    )
    a = sim_mod.simulate(cfg, controller=ref)
    monkeypatch.setattr(hinf_mod.NUMBA, "enabled", True)
    b = sim_mod.simulate(cfg)
    for name in ("z_s", "dz_s", "z_u", "u", "ddz_s"):
        np.testing.assert_allclose(b[name], a[name], rtol=1e-9, atol=1e-12 * np.abs(a[name]).max())
    assert np.abs(a["u"]).max() > 100.0


@needs_robust
def test_a_fresh_process_loads_every_kind_of_the_loop_from_the_disk_cache():
    """After this process has compiled the loop for each kind (the T-S FNN's kernel, the linear law, the
    environment's held force) and so written numba's disk cache, a new process runs them all without compiling
    anything: every first call of the loop, the linear step and the environment's reward terms a cache hit."""
    import subprocess
    import sys

    gymnasium = pytest.importorskip("gymnasium")
    import tsfnn.envs  # noqa: F401

    root = Path(__file__).resolve().parents[1]
    paper = str(root / "experiments" / "paper.toml")
    code = (
        "import gymnasium, tsfnn.envs\n"
        "from tsfnn.config import experiment_from_mapping; from tsfnn.sim import Simulation; from tsfnn import _numba\n"
        "from tsfnn.controllers import linear_kernel\n"
        "for t in ('tsfnn', 'hinf'):\n"
        "    s = Simulation(experiment_from_mapping({'controller': {'type': t}, 'sim': {'duration': 0.01}}))\n"
        "    assert s.compiled, t\n"
        f"env = gymnasium.make('tsfnn/Suspension-v0', experiment={paper!r}, overrides={{'sim.duration': 0.01}})\n"
        "env.reset(); env.step(env.action_space.sample()); assert env.unwrapped._sim.compiled\n"
        "st = [f.stats for f in (_numba._closed_loop, linear_kernel.linear_step, _numba.reward_terms)]\n"
        "print(len(st[0].cache_hits), *(len(s.cache_misses) for s in st))\n"
    )
    for t in ("tsfnn", "hinf"):  # compiled here first, if the cache was cold
        assert sim_mod.Simulation(_cfg(controller={"type": t})).compiled
    env = gymnasium.make("tsfnn/Suspension-v0", experiment=paper, overrides={"sim.duration": 0.01})
    env.reset()
    assert env.unwrapped._sim.compiled
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=root)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["3", "0", "0", "0"], out.stdout
    assert "compiling" not in out.stderr


def test_unset_switch_runs_numba_only_for_runs_long_enough(tmp_path):
    """TSFNN_NUMBA unset: a run shorter than NUMBA_MIN_PERIODS control periods never imports numba (its start-up would
    dominate it) and is the numpy path's run bit for bit; a longer one runs compiled; a controller built outside a
    run uses numba. Fresh processes: the choice must not depend on what a process loaded before."""
    import os
    import subprocess
    import sys

    code = (
        "import sys, numpy as np; from tsfnn.config import load_experiment; from tsfnn.sim import Simulation; "
        "from tsfnn.controllers.fuzzy_neural import controller as m; "
        "from tsfnn.numba_switch import NUMBA_MIN_PERIODS as n; "
        f" short = load_experiment({str(PAPER)!r}, overrides=['sim.duration=0.2']); "
        "s = Simulation(short); s.run(); np.save(sys.argv[1], s.trajectory()['u']); "
        "print(s.controller.backend, s.compiled, 'numba' in sys.modules); "
        "long = load_experiment("
        f"{str(PAPER)!r}, overrides=[f'sim.duration={{n * 0.001}}']); s = Simulation(long); "
        "print(s.controller.backend, s.compiled); "
        "print(m.TSFNNController(m.Config(), long.plant, 0.001).backend)"
    )
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {k: v for k, v in os.environ.items() if k != "TSFNN_NUMBA"}
    auto, forced = tmp_path / "auto.npy", tmp_path / "numpy.npy"
    out = subprocess.run(
        [sys.executable, "-c", code, str(auto)], env=env, capture_output=True, text=True, check=True, cwd=root
    ).stdout.split("\n")
    assert out[:3] == ["numpy False False", "numba True", "numba"]
    subprocess.run(
        [sys.executable, "-c", code, str(forced)],
        env={**env, "TSFNN_NUMBA": "0"},
        capture_output=True,
        check=True,
        cwd=root,
    )
    assert np.array_equal(np.load(auto), np.load(forced))
