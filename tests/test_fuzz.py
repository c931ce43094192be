"""No traceback for any input: hypothesis over the numeric keys of [sim] and [road], in run and batch.

Every value either is refused before anything runs (exit 2, one line naming a key) or runs: exit 0 with every file
of the run folder, or exit 3 (diverged, the rows kept). In a batch the same values make a sweep that is refused, or
cases whose records are ok or diverged, never an exception. Values that pass validation but ask for more than
20000 physics steps are only validated (simulating them is slow, not different).
"""

import json
import math
import textwrap
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from tsfnn.cli import main
from tsfnn.config import ConfigError, load_experiment
from tsfnn.configtools import toml_value

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "experiments" / "paper.toml"
BASE = ["sim.duration=0.05", 'controller.type="passive"']  # 100 steps of the cheapest controller
MAX_STEPS = 20_000

SIM_KEYS = [
    "sim.duration",
    "sim.dt",
    "sim.control_period",
    "sim.divergence_limit",
    "sim.seed",
    *(f"sim.initial_state.{i}" for i in range(4)),
]
ROAD_KEYS = [
    "amplitude", "frequency", "start", "position", "end", "length", "height", "speed", "seed", "n_harmonics", "taper",
]  # fmt: skip
ROAD_TYPES = ["flat", "sine", "step", "bump", "pothole", "iso8608"]

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e3, max_value=1e3),
    st.sampled_from([0.0, -0.0, 1e-300, 5e-324, 1e300, 0.0005, 0.001, 0.01, 0.1, 1.0, 2.0, 10.0, 20.0]),
    st.integers(min_value=-(2**64), max_value=2**64),
    st.sampled_from([0, 1, 2**63 - 1, 2**63, -1, 10**6, 10**7]),
)
values = st.one_of(numbers, st.booleans(), st.text(max_size=4), st.lists(st.floats(), max_size=3))
overrides = st.one_of(
    st.tuples(st.sampled_from(SIM_KEYS), values).map(lambda kv: [kv]),
    st.tuples(st.sampled_from(ROAD_TYPES), st.sampled_from(ROAD_KEYS), values).map(
        lambda t: [("road.type", t[0]), (f"road.{t[1]}", t[2])]
    ),
)


def as_sets(pairs) -> list[str]:
    return [f"{k}={toml_value(v)}" for k, v in pairs]


def cheap(sets: list[str]) -> bool:
    """Valid and at most MAX_STEPS physics steps (the test checks refused inputs through the CLI below)."""
    try:
        config = load_experiment(PAPER, [*BASE, *sets])
    except ConfigError:
        return True
    return config.sim.n_steps <= MAX_STEPS


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(pairs=overrides)
def test_run_never_raises_for_any_value(pairs, tmp_path_factory, capsys):
    sets = as_sets(pairs)
    assume(cheap(sets))
    out = tmp_path_factory.mktemp("fuzz") / "run"
    args = ["run", str(PAPER), "--out", str(out), "--no-record", "--no-figures", "--quiet"]
    for s in [*BASE, *sets]:
        args += ["--set", s]
    code = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert code in (0, 2, 3), err
    if code == 2:
        assert len(err) == 1 and err[0].startswith("tsfnn: error: "), err
        assert not out.exists()
    else:
        assert {"trajectory.parquet", "metrics.json", "config.resolved.toml", "run.json"} <= {
            p.name for p in out.iterdir()
        }
        metrics = json.loads((out / "metrics.json").read_text())
        assert all(v is None or math.isfinite(v) for v in metrics.values())


@pytest.mark.slow
@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(pairs=overrides)
def test_batch_never_raises_for_any_value(pairs, tmp_path_factory):
    from tsfnn.batch import load_sweep, run_case

    sets = as_sets(pairs)
    assume(cheap(sets))
    folder = tmp_path_factory.mktemp("sweep")
    entries = [s.split("=", 1) for s in [*BASE, *sets]]
    lines = "\n".join(f"{json.dumps(key)} = {value}" for key, value in entries)
    (folder / "sweep.toml").write_text(
        textwrap.dedent(f"""
        base = "{PAPER.as_posix()}"
        name = "fuzz"
        [set]
        """)
        + lines
        + "\n"
    )
    try:
        sweep = load_sweep(folder / "sweep.toml")
    except ConfigError as err:  # refused before anything runs: exit 2 in tsfnn batch
        assert "\n" not in str(err)
        return
    for case in sweep.cases:
        record = run_case(case.case_id, case.mapping)
        assert record["status"] in ("ok", "diverged"), record["error"]
        assert record["traceback"] is None
