"""Reliability: random valid configs run or report divergence, never crash; random invalid values get the clean
one-line error; outputs are atomic. docs/reliability.md lists what is tried here."""

import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tsfnn.config import ConfigError, experiment_from_mapping, load_experiment
from tsfnn.io import atomic_path, atomic_write_text
from tsfnn.sim import COLUMNS, simulate

ROOT = Path(__file__).resolve().parents[1]

positive = st.floats(min_value=1e-2, max_value=1e6, allow_nan=False)
factor = st.floats(min_value=0.01, max_value=200.0)
controllers = st.sampled_from(["passive", "constant"])

valid_experiment = st.fixed_dictionaries(
    {
        "sim": st.fixed_dictionaries(
            {
                "duration": st.floats(min_value=0.01, max_value=0.2),
                "integrator": st.sampled_from(["RK4", "Euler", "implicitfast", "implicit"]),
                "initial_state": st.lists(st.floats(min_value=-0.1, max_value=0.1), min_size=4, max_size=4),
            }
        ),
        "plant": st.fixed_dictionaries(
            {
                "m_s": st.floats(min_value=50.0, max_value=2000.0),
                "m_us": st.floats(min_value=5.0, max_value=200.0),
                "K_a": st.floats(min_value=1e3, max_value=1e6),
                "C_a": st.floats(min_value=0.0, max_value=1e4),
                "K_t": st.floats(min_value=1e4, max_value=1e7),
                "C_t": st.floats(min_value=0.0, max_value=1e4),
            }
        ),
        "road": st.one_of(
            st.just({"type": "flat"}),
            st.fixed_dictionaries(
                {"type": st.just("sine"), "amplitude": st.floats(0.0, 0.1), "frequency": st.floats(0.1, 30.0)}
            ),
            st.fixed_dictionaries(
                {
                    "type": st.just("bump"),
                    "start": st.floats(0.0, 0.1),
                    "height": st.floats(0.0, 0.2),
                    "length": st.floats(0.05, 2.0),
                    "speed": st.floats(1.0, 40.0),
                }
            ),
        ),
        "faults": st.lists(
            st.fixed_dictionaries(
                {
                    "time": st.floats(0.0, 0.2),
                    "K_a_factor": factor,
                    "K_t_factor": factor,
                    "C_a_factor": st.floats(0.0, 10.0),
                }
            ),
            max_size=2,
        ).map(lambda fs: sorted(fs, key=lambda f: f["time"])),
        "controller": st.one_of(
            st.just({"type": "passive"}),
            st.fixed_dictionaries({"type": st.just("constant"), "force": st.floats(-1e5, 1e5)}),
        ),
    }
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(valid_experiment)
def test_random_valid_configs_complete_with_finite_outputs_or_report_divergence(data):
    cfg = experiment_from_mapping(data)
    traj = simulate(cfg)
    assert set(COLUMNS) <= set(traj.columns)
    for c in COLUMNS:
        assert np.all(np.isfinite(traj.columns[c])), c
    if traj.divergence is None:
        assert len(traj) == cfg.sim.n_steps
    else:
        assert len(traj) < cfg.sim.n_steps
        assert "diverged at t =" in traj.divergence.message()
    assert np.all(np.abs(traj["u"]) <= cfg.plant.u_max)


bad_values = st.sampled_from(
    [
        ("plant", "m_s", -1.0),
        ("plant", "m_us", 0.0),
        ("plant", "K_t", "stiff"),
        ("plant", "C_a", -5.0),
        ("plant", "u_max", float("nan")),
        ("plant", "g", [9.81]),
        ("sim", "dt", 0.0),
        ("sim", "duration", -2.0),
        ("sim", "control_period", 0.00075),
        ("sim", "integrator", "rk4"),
        ("sim", "seed", -1),
        ("sim", "seed", 1.5),
        ("sim", "initial_state", [0.0, 0.0, 0.0]),
        ("sim", "initial_state", "zero"),
        ("road", "type", "cobbles"),
        ("road", "frequency", -1.0),
        ("road", "speed", 0.0),
        ("road", "road_class", "Z"),
        ("road", "length", True),
        ("plant", "mass", 400.0),
        ("sim", "step", 0.001),
    ]
)


@settings(max_examples=60, deadline=None)
@given(bad_values)
def test_random_invalid_values_always_get_the_clean_error(bad):
    section, key, value = bad
    data = {"controller": {"type": "passive"}, section: {key: value}}
    with pytest.raises(ConfigError) as info:
        experiment_from_mapping(data)
    message = str(info.value)
    assert message.startswith(f"{section}.{key}"), message
    assert "\n" not in message and len(message) < 400


@settings(max_examples=30, deadline=None)
@given(st.text(min_size=1, max_size=20).filter(lambda s: s.strip() and "." not in s and "=" not in s))
def test_unknown_keys_are_named(key):
    if key in ("m_s", "m_us", "K_a", "C_a", "K_t", "C_t", "u_max", "g"):
        return
    with pytest.raises(ConfigError) as info:
        experiment_from_mapping({"controller": {"type": "passive"}, "plant": {key: 1.0}})
    assert info.value.key == f"plant.{key}"


def test_atomic_write_leaves_the_old_file_when_the_writer_fails(tmp_path):
    target = tmp_path / "metrics.json"
    atomic_write_text(target, "old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


def test_a_run_killed_mid_write_leaves_no_half_written_file(tmp_path):
    # SIGKILL a writer in the middle of atomic_path: the target is either absent or whole.
    target = tmp_path / "trajectory.bin"
    code = (
        "import os, sys, time\n"
        "from tsfnn.io import atomic_path\n"
        f"with atomic_path({str(target)!r}) as tmp:\n"
        "    f = open(tmp, 'wb'); f.write(b'x' * 1000); f.flush()\n"
        "    print('writing', flush=True); time.sleep(30)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, cwd=ROOT, text=True)
    assert proc.stdout.readline().strip() == "writing"
    proc.kill()
    proc.wait()
    assert not target.exists()


def test_same_config_same_metrics_bit_for_bit():
    from tsfnn.metrics import compute_metrics

    cfg = experiment_from_mapping(
        {"controller": {"type": "passive"}, "road": {"type": "sine"}, "sim": {"duration": 0.5, "initial_state": X0}}
    )
    a, b = compute_metrics(simulate(cfg), cfg), compute_metrics(simulate(cfg), cfg)
    assert a.keys() == b.keys()
    for k in a:
        assert (math.isnan(a[k]) and math.isnan(b[k])) or a[k] == b[k], k


def test_out_that_is_a_file_is_a_clean_error(tmp_path):
    target = tmp_path / "file"
    target.write_text("keep me")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "tsfnn.cli",
            "run",
            str(ROOT / "experiments" / "paper.toml"),
            "--out",
            str(target),
            "--set",
            "controller.type=passive",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert r.returncode == 2 and "--out" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert target.read_text() == "keep me"


# ============================================================================================ extended
# Every test below is named in a row of docs/reliability.md.

import json
import signal
import time
import tomllib

import pyarrow.parquet as pq

from tsfnn.cli import main as cli_main
from tsfnn.diagnostics import diagnose, stability_hint

X0 = [0.02, 0.02, 0.02, 0.02]  # the paper's initial state (m, m/s, m, m/s)

PAPER = ROOT / "experiments" / "paper.toml"

# --------------------------------------------------------------------------------------------- random valid configs

_dt = st.sampled_from([0.0005, 0.001])
_state = st.lists(st.floats(-0.05, 0.05), min_size=4, max_size=4)
_small4 = st.lists(st.floats(0.0, 1e-3), min_size=4, max_size=4)
_resolution4 = st.lists(st.one_of(st.just(0.0), st.floats(1e-12, 1e-3)), min_size=4, max_size=4)

_feature = st.one_of(
    st.fixed_dictionaries(
        {
            "type": st.just("iso8608"),
            "road_class": st.sampled_from(list("ABCDEFGH")),
            "seed": st.integers(0, 2**31),
            "n_harmonics": st.integers(1, 200),
            "taper": st.floats(0.0, 1.0),
            "speed": st.floats(1.0, 40.0),
        }
    ),
    st.just({"type": "flat"}),
    st.fixed_dictionaries(
        {"type": st.just("sine"), "amplitude": st.floats(-0.1, 0.1), "frequency": st.floats(0.1, 30.0)}
    ),
    st.fixed_dictionaries({"type": st.just("step"), "start": st.floats(0.0, 0.1), "height": st.floats(-0.1, 0.1)}),
    st.fixed_dictionaries(
        {
            "type": st.sampled_from(["bump", "pothole"]),
            "start": st.floats(0.0, 0.1),
            "height": st.floats(0.0, 0.2),
            "length": st.floats(0.05, 2.0),
            "speed": st.floats(1.0, 40.0),
        }
    ),
)
_road = st.one_of(  # hypothesis favours the first options: the rarer, costlier ones go first
    st.lists(_feature, min_size=1, max_size=3).map(lambda segs: {"type": "sequence", "segments": segs}),
    _feature,
)
_vec_or_scalar = lambda lo, hi: st.one_of(st.floats(lo, hi), st.lists(st.floats(lo, hi), min_size=4, max_size=4))  # noqa: E731
_controller = st.one_of(
    st.fixed_dictionaries(
        {
            "type": st.just("tsfnn"),
            "rules": st.sampled_from(["diagonal", "diagonal", "grid"]),
            "membership": st.sampled_from(["gaussian", "triangular"]),
            "lambda": _vec_or_scalar(0.01, 100.0),
            "Q": st.floats(0.01, 1e3),
            "k": _vec_or_scalar(0.0, 1e3),
            "gamma": st.one_of(st.just(0.0), _vec_or_scalar(1e-12, 1e3)),  # 0: the sign law; else >= 1e-12
            "t1": st.floats(0.01, 0.99),
            "eta": st.floats(0.0, 1.0),
            "b_sign": st.sampled_from(["physical", "paper"]),
            "update_with_gamma": st.booleans(),
            "reference": _small4,
            "ranges": st.sampled_from([[-10000.0, 10000.0], [-1.0, 1.0]]),
        }
    ),
    st.just({"type": "passive"}),
    st.fixed_dictionaries({"type": st.just("constant"), "force": st.floats(-1e4, 1e4), "start": st.floats(0.0, 0.1)}),
    st.fixed_dictionaries({"type": st.just("skyhook"), "c_sky": st.floats(0.0, 1e5)}),
    st.fixed_dictionaries(
        {
            "type": st.just("lqr"),
            "a_max": st.floats(0.01, 100.0),
            "travel_max": st.floats(1e-3, 1.0),
            "tire_max": st.floats(1e-3, 1.0),
            "force_max": st.floats(10.0, 1e5),
            "r_extra": st.floats(0.0, 1e-3),
        }
    ),
    st.fixed_dictionaries(
        {
            "type": st.just("backstepping"),
            "eps_min": st.floats(0.1, 10.0),
            "travel_ref": st.floats(1e-3, 1.0),
            "c1": st.floats(0.1, 100.0),
            "c2": st.floats(0.1, 100.0),
        }
    ),
)


@st.composite
def _experiment(draw):
    dt = draw(_dt)
    data = {
        "sim": {
            "dt": dt,
            "control_period": dt * draw(st.integers(1, 4)),
            "duration": draw(st.floats(0.05, 0.2)),
            "integrator": draw(st.sampled_from(["RK4", "Euler", "implicitfast", "implicit"])),
            "initial_state": draw(_state),
            "seed": draw(st.integers(0, 2**32)),
        },
        "plant": {
            "m_s": draw(st.floats(50.0, 2000.0)),
            "m_us": draw(st.floats(5.0, 200.0)),
            "K_a": draw(st.floats(1e3, 1e6)),
            "C_a": draw(st.floats(0.0, 1e4)),
            "K_t": draw(st.floats(1e4, 1e7)),
            "C_t": draw(st.floats(0.0, 1e4)),
            "u_max": draw(st.floats(1.0, 1e4)),
        },
        "road": draw(_road),
        "faults": sorted(
            draw(
                st.lists(
                    st.fixed_dictionaries(
                        {
                            "time": st.floats(0.0, 0.2),
                            "K_a_factor": factor,
                            "K_t_factor": factor,
                            "C_a_factor": st.floats(0.0, 10.0),
                            "C_t_factor": st.floats(0.0, 10.0),
                        }
                    ),
                    max_size=2,
                )
            ),
            key=lambda f: f["time"],
        ),
        "controller": draw(_controller),
    }
    if data["controller"]["type"] == "backstepping":
        data["controller"]["eps_max"] = data["controller"]["eps_min"] * draw(st.floats(1.0, 10.0))
    if draw(st.booleans()):
        data["actuator"] = {
            "time_constant": draw(st.sampled_from([0.0, dt, 0.01])),
            "delay": draw(st.sampled_from([0.0, dt, 0.003])),
        }
        if draw(st.booleans()):
            data["actuator"]["rate_limit"] = draw(st.floats(1.0, 1e7))
    if draw(st.booleans()):
        data["sensors"] = {
            "enabled": draw(st.booleans()),
            "noise_std": draw(_small4),
            "quantization": draw(_resolution4),
            "delay": draw(st.sampled_from([0.0, 0.002])),
            "sample_period": dt * draw(st.integers(0, 3)),
        }
    if draw(st.booleans()):
        data["tire"] = {"model": draw(st.sampled_from(["tendon", "contact"]))}
    if draw(st.booleans()):
        data["suspension"] = {
            "travel_limit": draw(st.floats(0.005, 0.3)),
            "bump_stiffness": draw(st.floats(1e3, 1e6)),
            "bump_damping": draw(st.floats(0.0, 1e4)),
        }
    return data


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_experiment())
def test_random_valid_configs_of_every_section_run_or_report_divergence_with_a_hint(data):
    cfg = experiment_from_mapping(data)
    traj = diagnose(simulate(cfg), cfg)
    for c in COLUMNS:
        assert np.all(np.isfinite(traj.columns[c])), c
    assert np.all(np.abs(traj["u"]) <= cfg.plant.u_max * (1 + 1e-9))
    if traj.divergence is None:
        assert len(traj) == cfg.sim.n_steps
    else:
        msg = traj.divergence.message()
        assert len(traj) <= cfg.sim.n_steps and "diverged at t =" in msg and "; hint: " in msg and "\n" not in msg


# --------------------------------------------------------------------------------------------- random invalid values

_CONTROLLER_BAD = [
    ("tsfnn", "lambda", 0.0),
    ("tsfnn", "lambda", [1.0, 2.0]),
    ("tsfnn", "lambda", "fast"),
    ("tsfnn", "Q", -1.0),
    ("tsfnn", "Q", [[1, 2, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
    ("tsfnn", "k", -1.0),
    ("tsfnn", "k", [1, 2, 3]),
    ("tsfnn", "gamma", -0.1),
    ("tsfnn", "gamma", float("inf")),
    ("tsfnn", "gamma", 1e-300),
    ("tsfnn", "t1", 1.0),
    ("tsfnn", "t1", 0.0),
    ("tsfnn", "rules", "full"),
    ("tsfnn", "membership", "gauss"),
    ("tsfnn", "ranges", [1, 1]),
    ("tsfnn", "ranges", [[1, 2]]),
    ("tsfnn", "b_sign", "negative"),
    ("tsfnn", "reference", [0.0, 0.0]),
    ("tsfnn", "reference", [0, 0, 0, float("nan")]),
    ("tsfnn", "eta", -1.0),
    ("tsfnn", "update_with_gamma", 1),
    ("tsfnn", "implementation", "slow"),
    ("tsfnn", "lamda", 1.0),
    ("lqr", "a_max", 0.0),
    ("lqr", "travel_max", -1.0),
    ("lqr", "tire_max", 0.0),
    ("lqr", "force_max", 0.0),
    ("lqr", "r_extra", -1.0),
    ("lqr", "q", 1.0),
    ("skyhook", "c_sky", -1.0),
    ("skyhook", "c_sky", "x"),
    ("skyhook", "csky", 1.0),
    ("backstepping", "eps_min", 0.0),
    ("backstepping", "travel_ref", 0.0),
    ("backstepping", "c1", -1.0),
    ("backstepping", "c2", 0.0),
    ("backstepping", "c3", 1.0),
    ("constant", "force", float("nan")),
    ("constant", "start", -1.0),
    ("passive", "gain", 1.0),
]
_SECTION_BAD = [
    ("sim", "dt", -1e-3),
    ("sim", "divergence_limit", 0.0),
    ("sim", "divergence_limit", float("inf")),
    ("sim", "integrator", "rk4"),
    ("plant", "u_max", 0.0),
    ("plant", "m_s", float("-inf")),
    ("road", "amplitude", 11.0),
    ("road", "height", -20.0),
    ("road", "position", -1.0),
    ("road", "seed", -1),
    ("road", "n_harmonics", 0),
    ("road", "n_harmonics", 1.5),
    ("road", "taper", -1.0),
    ("road", "start", "soon"),
    ("actuator", "time_constant", -1.0),
    ("actuator", "rate_limit", 0.0),
    ("actuator", "delay", -1.0),
    ("actuator", "dealy", 0.1),
    ("sensors", "noise_std", -1.0),
    ("sensors", "noise_std", [-1.0, 0, 0, 0]),
    ("sensors", "quantization", [0.0, 0.0, 0.0]),
    ("sensors", "quantization", [0.0, 0.0, 0.0, 2e-313]),
    ("sensors", "delay", -1.0),
    ("sensors", "sample_period", -1.0),
    ("sensors", "enabled", "yes"),
    ("tire", "model", "contacts"),
    ("tire", "model", 1),
    ("suspension", "travel_limit", 0.0),
    ("suspension", "bump_stiffness", 0.0),
    ("suspension", "bump_damping", -1.0),
    ("suspension", "travel", 0.1),
]


@settings(max_examples=80, deadline=None)
@given(st.sampled_from(_CONTROLLER_BAD))
def test_random_invalid_controller_parameters_of_every_type_get_the_clean_error(bad):
    ctype, key, value = bad
    with pytest.raises(ConfigError) as info:
        experiment_from_mapping({"controller": {"type": ctype, key: value}})
    msg = str(info.value)
    assert msg.startswith(f"controller.{key}") and "\n" not in msg and len(msg) < 400, msg
    if key in ("lamda", "csky"):
        assert "did you mean" in msg


@settings(max_examples=80, deadline=None)
@given(st.sampled_from(_SECTION_BAD))
def test_random_invalid_values_of_road_and_fidelity_sections_get_the_clean_error(bad):
    section, key, value = bad
    data = {"controller": {"type": "passive"}, section: {key: value}}
    if section == "road":
        data["road"]["type"] = (
            "iso8608" if key in ("seed", "n_harmonics", "taper") else ("sine" if key == "amplitude" else "bump")
        )
    with pytest.raises(ConfigError) as info:
        experiment_from_mapping(data)
    msg = str(info.value)
    assert msg.startswith(f"{section}.{key}") and "\n" not in msg and len(msg) < 400, msg


@settings(max_examples=40, deadline=None)
@given(
    st.sampled_from(
        [
            ({"type": "bmp"}, "type"),
            ({"type": "bump", "hieght": 1.0}, "hieght"),
            ({"type": "sine", "amplitude": 20.0}, "amplitude"),
            ({"type": "iso8608", "road_class": "Q"}, "road_class"),
            ({"type": "pothole", "length": 0.0}, "length"),
            ({"type": "step", "end": -1.0}, "end"),
        ]
    ),
    st.integers(0, 2),
)
def test_random_invalid_sequence_segments_name_the_segment(bad, index):
    segment, key = bad
    segs = [{"type": "flat"} for _ in range(3)]
    segs[index] = segment
    with pytest.raises(ConfigError) as info:
        experiment_from_mapping({"controller": {"type": "passive"}, "road": {"type": "sequence", "segments": segs}})
    assert str(info.value).startswith(f"road.segments.{index}.{key}"), str(info.value)


# --------------------------------------------------------------------------------------------- the command line

_CLI_BAD_SET = {
    "bad TOML value": (["--set", "sim.dt=[1,"], "sim.dt: value '[1,' is not a TOML value"),
    "no equals sign": (["--set", "sim.dt"], "an override must look like section.key=value"),
    "empty key part": (["--set", "sim..dt=1"], "an override must look like section.key=value"),
    "unknown section": (["--set", "simm.dt=1"], "simm: unknown section (did you mean 'sim'?)"),
    "unknown key": (["--set", "plant.mass=1"], "plant.mass: unknown key"),
    "case typo": (["--set", "sim.integrator=euler"], "(did you mean 'Euler'?)"),
    "class case": (["--set", 'road={type="iso8608",road_class="c"}'], "(did you mean 'C'?)"),
    "list index": (["--set", "faults.5.time=1"], "faults.5: no list item '5'"),
    "value not table": (["--set", "plant.m_s.x=1"], "plant.m_s: is a value, not a table"),
    "tsfnn lambda": (["--set", "controller.lambda=-1"], "controller.lambda: Lambda = -diag(lambda) must be Hurwitz"),
    "lqr key on tsfnn": (["--set", "controller.a_max=1"], "controller.a_max: unknown key"),
    "skyhook c_sky": (
        ["--set", "controller.type=skyhook", "--set", "controller.c_sky=-1"],
        "controller.c_sky: must be >= 0",
    ),
    "backstepping eps": (
        ["--set", "controller.type=backstepping", "--set", "controller.eps_min=30"],
        "controller.eps_max: must be >= eps_min",
    ),
    "road type typo": (["--set", 'road.type="bmup"'], "road.type: must be one of"),
    "sequence segment": (
        ["--set", 'road={type="sequence",segments=[{type="bump",hieght=1}]}'],
        "road.segments.0.hieght: unknown key (did you mean 'height'?)",
    ),
    "actuator delay": (["--set", "actuator.delay=100"], "actuator.delay: must be at most sim.duration"),
    "actuator lag": (["--set", "actuator.time_constant=1e-9"], "actuator.time_constant: must be 0 or >= sim.dt"),
    "sensor period": (
        ["--set", "sensors.sample_period=0.00077"],
        "sensors.sample_period: must be 0 or an integer multiple",
    ),
    "fault order": (["--set", "faults=[{time=0.02},{time=0.01}]"], "faults: must be in time order"),
    "too many steps": (["--set", "sim.dt=1e-300"], "sim.duration: gives 1e+298 steps; at most 2e8"),
}


def _cli(argv, capsys):
    code = cli_main(argv)
    err = capsys.readouterr().err
    return code, err


@pytest.mark.parametrize("name", list(_CLI_BAD_SET))
def test_cli_bad_set_is_one_line_exit_2_nothing_written(name, tmp_path, capsys):
    extra, expected = _CLI_BAD_SET[name]
    out = tmp_path / "out"
    code, err = _cli(["run", str(PAPER), "--out", str(out), "--quiet", "--set", "sim.duration=0.01", *extra], capsys)
    assert code == 2, err
    assert err.startswith("tsfnn: error: ") and len(err.strip().splitlines()) == 1 and expected in err, err
    assert not out.exists()


def test_cli_bad_paths_are_one_line_exit_2(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    (tmp_path / "adir.toml").mkdir()
    (tmp_path / "empty").mkdir()
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text("[sim\nduration = 1\n")
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00")
    S = ["--quiet", "--set", "sim.duration=0.01", "--set", "controller.type=passive"]
    cases = [
        (["run", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o"), *S], "file not found"),
        (["run", str(tmp_path / "adir.toml"), "--out", str(tmp_path / "o"), *S], "is a folder, not a file"),
        (["run", str(binary), "--out", str(tmp_path / "o"), *S], "cannot read: not UTF-8 text"),
        (["run", str(afile / "x.toml"), "--out", str(tmp_path / "o"), *S], "cannot read: Not a directory"),
        (["run", str(bad_toml), "--out", str(tmp_path / "o"), *S], "invalid TOML"),
        (["run", str(PAPER), "--out", str(afile), *S], "--out: " + str(afile) + " exists and is not a folder"),
        (["run", str(PAPER), "--out", str(afile / "sub"), *S], "is a file"),
        (["run", str(PAPER), "--out", "", *S], "--out: must name a folder"),
        (["batch", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")], "file not found"),
        (
            ["batch", str(PAPER.parent / "sweep_seeds.toml"), "--out", str(tmp_path / "o"), "--workers", "0"],
            "--workers: must be >= 1",
        ),
        (["report", str(tmp_path / "empty")], "not a batch folder"),
        (["report", str(tmp_path / "nope")], "is not a folder"),
        (["view", str(tmp_path / "nope.rrd")], "path: no recording at"),
        (["view", str(tmp_path / "empty")], "path: no recording at"),
        (["view", str(afile)], "is not a rerun recording"),
    ]
    for argv, expected in cases:
        code, err = _cli(argv, capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1 and expected in err, (argv, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir.toml", "afile", "bad.toml", "bin.toml", "empty"]
    assert list((tmp_path / "empty").iterdir()) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_cli_out_in_a_read_only_folder_is_exit_2(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        code, err = _cli(["run", str(PAPER), "--out", str(ro / "run"), "--quiet", "--set", "sim.duration=0.01"], capsys)
        assert code == 2 and "--out" in err and "read-only" in err, err
    finally:
        ro.chmod(0o700)


def test_cli_out_that_cannot_be_created_is_exit_2_before_simulating(capsys):
    # /proc refuses new folders even to root: the check tries, it does not trust permission bits
    if not Path("/proc").is_dir():
        pytest.skip("needs /proc")
    code, err = _cli(["run", str(PAPER), "--out", "/proc/tsfnn-out", "--quiet", "--set", "sim.duration=0.01"], capsys)
    assert code == 2 and err.startswith("tsfnn: error: --out: /proc/tsfnn-out cannot be written"), err


def test_cli_view_without_a_display_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    rrd = tmp_path / "x.rrd"
    rrd.write_bytes(b"RRF2" + b"\0" * 12)
    code, err = _cli(["view", str(rrd)], capsys)
    assert code == 1 and len(err.strip().splitlines()) == 1 and "no display here" in err, err


_SWEEP_BAD = {
    "grid not a list": ('[grid]\n"sim.seed" = 3\n', "grid.sim.seed: must be a non-empty array of values"),
    "grid empty": ('[grid]\n"sim.seed" = []\n', "grid.sim.seed: must be a non-empty array of values"),
    "grid bad key": ('[grid]\n"sim.sed" = [1, 2]\n', "sim.sed: unknown key (did you mean 'seed'?)"),
    "grid bad value": (
        '[grid]\n"plant.m_s" = [400, -1]\n',
        "plant.m_s: must be > 0, got -1.0 [in case with plant.m_s = -1]",
    ),
    "grid too big": (
        "[grid]\n"
        + "".join(f'"plant.C_a" = [{", ".join(str(i) for i in range(100))}]\n'[:0] for _ in range(0))
        + '"sim.seed" = ['
        + ", ".join(map(str, range(400)))
        + ']\n"road.seed" = ['
        + ", ".join(map(str, range(400)))
        + "]\n",
        "grid: gives 1.6e+05 combinations; a sweep has at most 100000 cases",
    ),
    "zip lengths": (
        '[zip]\n"plant.m_s" = [400, 300]\n"plant.m_us" = [40]\n',
        "zip.plant.m_us: has 1 values but plant.m_s has 2",
    ),
    "seeds repeated": ("seeds = [1, 1]\n", "seeds: has repeated values"),
    "seeds negative": ("seeds = [-1]\n", "seeds.0: must be an integer from 0 to 2**63 - 1"),
    "seed beyond int64": ("seeds = [0, 100000000000000000000]\n", "seeds.1: must be an integer from 0 to 2**63 - 1"),
    "sim.seed beyond int64": (
        '[set]\n"sim.seed" = 1e30\n',
        "sim.seed: must be an integer from 0 to 2**63 - 1 (stored as int64)",
    ),
    "repeats huge": ("repeats = 100000000000\n", "repeats: must be an integer from 1 to 100000"),
    "seed_keys typo": ('seeds = [0]\nseed_keys = ["sim.sed"]\n', "sim.sed: unknown key (did you mean 'seed'?)"),
    "top-level typo": ("gird = {}\n", "gird: unknown sweep key (did you mean 'grid'?)"),
    "case key of another controller": (
        '[[cases]]\nname = "a"\n"controller.c_sky" = 1\n',
        "controller.c_sky: unknown key",
    ),
    "two cases the same": ('[[cases]]\nname = "a"\n[[cases]]\nname = "b"\n', "resolves to the same configuration"),
    "case grid not a list": (
        '[[cases]]\nname = "x"\n[cases.grid]\n"controller.k" = 5\n',
        "cases.0.grid.controller.k: must be a non-empty array",
    ),
    "keep": ('keep = "all"\n', 'keep: must be "trajectories" or "recordings"'),
}


@pytest.mark.parametrize("name", list(_SWEEP_BAD))
def test_cli_bad_sweep_is_one_line_exit_2_nothing_written(name, tmp_path, capsys):
    body, expected = _SWEEP_BAD[name]
    (tmp_path / "base.toml").write_text('[sim]\nduration = 0.01\n[controller]\ntype = "passive"\n')
    sweep = tmp_path / "sweep.toml"
    sweep.write_text('base = "base.toml"\n' + body)
    t0 = time.perf_counter()
    code, err = _cli(["batch", str(sweep), "--out", str(tmp_path / "out"), "--quiet"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and expected in err, err
    assert not (tmp_path / "out").exists()
    assert time.perf_counter() - t0 < 10.0  # a typo costs seconds, not a night


def test_no_traceback_for_bad_input_from_a_real_shell(tmp_path):
    # The in-process tests above cannot see what the interpreter prints; one subprocess per kind of input can.
    afile = tmp_path / "afile"
    afile.write_text("x")
    for argv in (
        ["run", str(PAPER), "--out", str(afile / "sub"), "--set", "controller.k=[1,2,3]"],
        ["run", str(PAPER), "--out", str(afile / "sub"), "--set", "sim.duration=0.01"],
        ["view", str(afile)],
    ):
        r = subprocess.run([sys.executable, "-m", "tsfnn.cli", *argv], capture_output=True, text=True, cwd=ROOT)
        assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


# --------------------------------------------------------------------------------------------- divergence hint


def test_divergence_hint_names_omega_dt_against_the_integrator_limit():
    for integrator, limit in (("Euler", "2"), ("implicit", "2"), ("RK4", "2.83")):
        cfg = experiment_from_mapping(
            {
                "controller": {"type": "passive"},
                "sim": {"duration": 0.05, "dt": 0.0005, "integrator": integrator, "initial_state": X0},
                "faults": [{"time": 0.0, "K_t_factor": 20000.0}],
            }
        )
        traj = diagnose(simulate(cfg), cfg)
        assert traj.divergence is not None and traj.divergence.hint
        msg = traj.divergence.message()
        # omega = sqrt(K_t x20000 / m_us) ~ 9368 rad/s; omega*dt = 4.68
        assert "; hint: stiffest mode omega = 9368 rad/s" in msg and f"omega*dt = 4.68 > {limit}" in msg, msg
        assert f"the stability limit of {integrator}" in msg and "make sim.dt smaller than" in msg


def test_divergence_hint_uses_the_coefficients_in_force_at_that_time():
    cfg = experiment_from_mapping(
        {
            "controller": {"type": "passive"},
            "sim": {"integrator": "Euler", "initial_state": X0},
            "faults": [{"time": 1.0, "K_t_factor": 20000.0}],
        }
    )
    assert "is inside Euler's limit" in stability_hint(cfg, 0.5)  # before the fault
    assert "omega*dt = 4.68 > 2" in stability_hint(cfg, 1.0)


def test_divergence_hint_points_at_the_controller_when_the_integrator_is_stable():
    cfg = experiment_from_mapping({"controller": {"type": "tsfnn", "rules": "diagonal", "k": 1000.0, "gamma": 0.1}})
    hint = stability_hint(cfg, 0.01)
    assert "is inside RK4's limit" in hint and "k/gamma = 1e+04" in hint and "sampled-data limit" in hint, hint
    cfg = experiment_from_mapping({"controller": {"type": "tsfnn", "rules": "diagonal", "k": 10.0, "gamma": 0.0}})
    assert "sign law" in stability_hint(cfg, 0.01)
    cfg = experiment_from_mapping({"controller": {"type": "skyhook"}})
    assert "sim.divergence_limit = 10" in stability_hint(cfg, 0.01) and "plant.u_max" in stability_hint(cfg, 0.01)


def test_a_divergence_the_passive_car_shares_says_the_plant_did_it():
    # The paper scenario from rest with a 3 cm state limit: the wheel passes it over the rock whatever the controller
    # (z_u reaches 3.5 cm), so the hint names the plant, not the gains; a controller that destabilises the car does
    # not.
    over = load_experiment(PAPER, ["sim.divergence_limit=0.03", "sim.duration=10.5", "sim.initial_state=[0,0,0,0]"])
    passive = simulate(
        load_experiment(
            PAPER,
            [
                "sim.divergence_limit=0.03",
                "sim.duration=10.5",
                "sim.initial_state=[0,0,0,0]",
                'controller={type="passive"}',
            ],
        )
    )
    assert passive.divergence is not None and "the passive car (no force) passed the limit" in passive.divergence.hint
    assert "the plant itself did it" in passive.divergence.hint and "sanity bound" in passive.divergence.hint
    sky = simulate(
        load_experiment(
            PAPER,
            [
                "sim.divergence_limit=0.03",
                "sim.duration=10.5",
                "sim.initial_state=[0,0,0,0]",
                'controller={type="skyhook"}',
            ],
        )
    )
    assert sky.divergence is not None, "skyhook keeps the wheel within 3 cm: pick a smaller limit"
    t = f"{passive.divergence.time_s:.6g}"
    assert f"the passive car of this experiment passes the limit too (at t = {t} s)" in sky.divergence.hint

    class Unstable:  # positive feedback on the body's speed: the controller's own divergence
        def compute(self, t, x, u_prev):
            return 3.0e5 * x[1]

    own = simulate(
        dataclasses.replace(over, sim=dataclasses.replace(over.sim, divergence_limit=1.0)), controller=Unstable()
    )
    assert own.divergence is not None and own.divergence.time_s < 10.0  # before the rock
    assert "passive car" not in own.divergence.hint and "check the controller's gains" in own.divergence.hint


def test_the_full_cars_rear_corner_fault_runs_and_its_divergence_at_the_default_limit_names_the_plant():
    # The x50 tire on a rear corner drives that wheel at 14.5 m/s over the rock (passive too): past the default
    # limit of 10, inside the 50 of experiments/full_car.toml.
    path = ROOT / "experiments" / "full_car.toml"
    sets = ["faults.0.corner=rl", "sim.duration=10.4", 'controller={type="skyhook"}']
    assert simulate(load_experiment(path, sets)).divergence is None
    stopped = simulate(load_experiment(path, [*sets, "sim.divergence_limit=10"])).divergence
    assert stopped is not None and "the passive car of this experiment passes the limit too" in stopped.hint


def test_a_road_beyond_mujocos_limit_is_a_divergence_not_a_silent_reset(tmp_path, capsys):
    # dz_r = 2 pi f A = 6e12 m/s: MuJoCo resets the state to qpos0 at every step and the run would end "ok"
    code, err = _cli(
        [
            "run",
            str(PAPER),
            "--out",
            str(tmp_path / "o"),
            "--quiet",
            "--no-record",
            "--no-figures",
            "--set",
            "controller.type=passive",
            "--set",
            "sim.duration=0.01",
            "--set",
            'road={type="sine",amplitude=1.0,frequency=1e12}',
        ],
        capsys,
    )
    assert code == 3 and "MuJoCo reset the simulation (mjWARN_BADQVEL" in err and "hint: check the [road]" in err, err
    assert json.loads((tmp_path / "o" / "run.json").read_text())["status"] == "diverged"


def test_a_diverging_batch_case_stores_the_hint():
    from tsfnn.batch import run_case

    record = run_case(
        "x",
        {
            "controller": {"type": "passive"},
            "sim": {"duration": 0.05, "integrator": "Euler", "initial_state": X0},
            "faults": [{"time": 0.0, "K_t_factor": 20000.0}],
        },
    )
    assert record["status"] == "diverged" and "hint: stiffest mode omega" in record["error"], record["error"]


# --------------------------------------------------------------------------------------------- atomic outputs


def _assert_whole(folder: Path) -> list[str]:
    """Every visible file in ``folder`` (recursively) is whole; returns their names."""
    names = []
    for p in sorted(folder.rglob("*")):
        if p.is_dir() or p.name.startswith("."):
            continue  # .name.xxxx.tmp: an atomic write in progress, never mistaken for the file
        names.append(p.name)
        if p.suffix == ".parquet":
            pq.read_table(p)
        elif p.suffix == ".json":
            json.loads(p.read_text())
        elif p.suffix == ".toml":
            tomllib.loads(p.read_text())
        elif p.suffix == ".png":
            data = p.read_bytes()
            assert data.startswith(b"\x89PNG") and data.rstrip(b"\0").endswith(b"IEND\xaeB`\x82"), p
        elif p.suffix == ".rrd":
            from rerun.chunk import RrdReader  # noqa: F401  (a readable header; rerun rrd verify is the full check)

            assert p.read_bytes()[:4] == b"RRF2", p
    return names


def test_a_tsfnn_run_killed_with_sigkill_leaves_absent_or_whole_files(tmp_path):
    # Kill a long run at moments spread over its simulation and its writing; whatever is there must be whole.
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    argv = [
        sys.executable,
        "-m",
        "tsfnn.cli",
        "run",
        str(PAPER),
        "--quiet",
        "--set",
        "controller.type=passive",
        "--set",
        "sim.duration=20.0",
    ]
    seen = set()
    for i, mode in enumerate(["simulating", "first file", "metrics", "figures", "recording"]):
        out = tmp_path / f"run{i}"
        proc = subprocess.Popen(
            [*argv, "--out", str(out)], cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        t0 = time.monotonic()
        target = {
            "simulating": None,
            "first file": "trajectory.parquet",
            "metrics": "metrics.json",
            "figures": "figures",
            "recording": "recording.rrd",
        }[mode]
        # The run is written into a hidden folder beside out (.run<i>.new-*), renamed onto out when whole.
        while proc.poll() is None and time.monotonic() - t0 < 60:
            if target is None and time.monotonic() - t0 > 2.0:
                break
            folders = [out, *tmp_path.glob(f".{out.name}.new-*")]
            if target is not None and any(
                p.name.startswith(target) or p.name.startswith("." + target)
                for f in folders
                if f.is_dir()
                for p in f.iterdir()
            ):
                break
            time.sleep(0.002)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        for staging in tmp_path.glob(f".{out.name}.new-*"):  # killed while writing: files absent or whole
            seen.update(_assert_whole(staging))
        if out.exists():  # the run folder itself is a whole run, or absent
            assert (out / "run.json").exists()
            seen.update(_assert_whole(out))
    assert "trajectory.parquet" in seen  # the kills did land while writing


def test_every_writer_uses_atomic_path():
    # The audit, kept true: no module writes an output file except through tsfnn.io.
    for mod in ("runfolder", "figures", "recording", "batch", "report"):
        package = ROOT / "tsfnn" / mod  # tsfnn/batch/ is a package: its modules together
        files = sorted(package.glob("*.py")) if package.is_dir() else [package.with_suffix(".py")]
        src = "\n".join(f.read_text() for f in files)
        assert "atomic_" in src, mod
        for forbidden in ("savefig(path", 'open(path, "w', ".write_text(", ".write_bytes("):
            for line in src.splitlines():
                if forbidden in line and "tmp" not in line and "atomic" not in line:
                    raise AssertionError(f"{mod}: non-atomic write: {line.strip()}")


# --------------------------------------------------------------------------------------------- determinism


def _noise_iso_sweep(folder: Path) -> Path:
    (folder / "base.toml").write_text(
        '[sim]\nduration = 0.3\ninitial_state = [0.02, 0.02, 0.02, 0.02]\n[controller]\ntype = "skyhook"\n'
        '[road]\ntype = "iso8608"\nroad_class = "D"\nn_harmonics = 200\n'
        "[sensors]\nnoise_std = [1e-4, 1e-3, 1e-4, 1e-3]\nquantization = [1e-5, 0.0, 1e-5, 0.0]\n"
    )
    path = folder / "sweep.toml"
    path.write_text(
        'base = "base.toml"\nseeds = [0, 1, 2]\nkeep = "trajectories"\n[grid]\n"controller.c_sky" = [1000.0, 5000.0]\n'
    )
    return path


def _trajectories(out: Path) -> dict[str, dict]:
    return {p.parent.name: pq.read_table(p).to_pydict() for p in sorted((out / "cases").glob("*/trajectory.parquet"))}


def test_sensor_noise_and_iso_road_are_bit_identical_on_one_and_two_workers(tmp_path):
    from tsfnn.batch import load_sweep, run_batch

    sweep = load_sweep(_noise_iso_sweep(tmp_path))
    run_batch(sweep, tmp_path / "w1", workers=1, progress=False)
    run_batch(sweep, tmp_path / "w2", workers=2, progress=False)
    a, b = (
        pq.read_table(tmp_path / w / "results.parquet").drop_columns(["wall_s"]).sort_by("case_id")
        for w in ("w1", "w2")
    )
    assert a.num_rows == 6 and set(a.column("status").to_pylist()) == {"ok"}
    assert a.equals(b)
    ta, tb = _trajectories(tmp_path / "w1"), _trajectories(tmp_path / "w2")
    assert len(ta) == 6 and ta == tb  # every column of every row, bit for bit
    # and different seeds really give different noise (the comparison above is not vacuous)
    assert len({tuple(t["z_s_meas"][:50]) for t in ta.values()}) == 6


def test_same_config_same_trajectory_bit_for_bit_with_every_non_ideal_section():
    cfg = experiment_from_mapping(
        {
            "controller": {"type": "tsfnn", "rules": "diagonal"},
            "sim": {"duration": 0.2, "seed": 7, "initial_state": X0},
            "road": {"type": "iso8608", "n_harmonics": 100, "seed": 3},
            "actuator": {"time_constant": 0.01, "rate_limit": 1e5, "delay": 0.002},
            "sensors": {"noise_std": [1e-4, 1e-3, 1e-4, 1e-3], "delay": 0.001},
            "tire": {"model": "contact"},
            "suspension": {"travel_limit": 0.05},
        }
    )
    a, b = simulate(cfg), simulate(cfg)
    assert a.column_names == b.column_names
    for c in a.column_names:
        assert a.columns[c].tobytes() == b.columns[c].tobytes(), c
    for c in a.signals:
        assert a.signals[c].tobytes() == b.signals[c].tobytes(), c


@pytest.mark.ray
def test_sensor_noise_and_iso_road_are_bit_identical_on_ray_and_the_local_pool(tmp_path):
    pytest.importorskip("ray")
    from tsfnn.batch import load_sweep, run_batch

    sweep = load_sweep(_noise_iso_sweep(tmp_path))
    run_batch(sweep, tmp_path / "local", workers=1, progress=False)
    run_batch(sweep, tmp_path / "ray", engine="ray", workers=3, progress=False)
    a, b = (
        pq.read_table(tmp_path / w / "results.parquet").drop_columns(["wall_s"]).sort_by("case_id")
        for w in ("local", "ray")
    )
    assert a.num_rows == 6 and a.equals(b)
    ta, tb = _trajectories(tmp_path / "local"), _trajectories(tmp_path / "ray")
    assert len(ta) == 6 and ta == tb


def test_a_signal_inside_a_deferred_block_is_raised_when_it_ends():
    # the batch writes a case file and keeps its row inside one: a Ctrl-C between the two would lose the row
    import os
    import signal

    from tsfnn.interrupts import Interrupted, deferred, signals_as_interrupts

    done = []
    with signals_as_interrupts(), pytest.raises(Interrupted):
        with deferred():
            os.kill(os.getpid(), signal.SIGINT)
            done.append("file")
            done.append("row")  # both happen before the interrupt
    assert done == ["file", "row"]
