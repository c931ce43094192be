"""The controller contract (tsfnn.controllers.contract): what compute and signals() may return, what a controller
declares, an agent's actions; in the run, per corner and in the environment."""

import json
import textwrap
import uuid
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from tsfnn.cli import main as cli
from tsfnn.config import ConfigError, experiment_from_mapping
from tsfnn.controllers.contract import ContractError, action, force, signal_values
from tsfnn.sim import simulate

LAW = """
import numpy as np


class Law:
    signal_names = {names}

    def __init__(self, params, plant, control_period):
        self.n = 0

    def compute(self, t, x, u_prev):
        self.n += 1
        if t < 0.05:
            return 10.0
        return {value}
{signals}"""

SIGNALS = """
    def signals(self):
        return {value}
"""


def _experiment(folder: Path, value: str = "10.0", names: str = "()", signals: str | None = None) -> Path:
    """exp.toml and its module ``folder.name``.py (a name of its own: a module is imported once per process)."""
    folder.mkdir(parents=True, exist_ok=True)
    body = SIGNALS.format(value=signals) if signals is not None else ""
    (folder / f"{folder.name}.py").write_text(LAW.format(names=names, value=value, signals=body))
    path = folder / "exp.toml"
    path.write_text(f'[sim]\nduration = 0.2\n\n[controller]\ntype = "{folder.name}:Law"\n')
    return path


def _folder(tmp_path) -> Path:
    return tmp_path / f"law_{uuid.uuid4().hex[:12]}"


def _run(tmp_path, capsys, **law):
    folder = _folder(tmp_path)
    path = _experiment(folder, **law)
    out = tmp_path / "out"
    code = cli(["run", str(path), "--out", str(out), "--no-record", "--no-figures", "--quiet"])
    return code, capsys.readouterr().err.strip(), out, folder


BAD_RETURNS = {  # what compute returns from t = 0.05 s: words of the line
    "a string": ('"10"', "returned str '10'"),
    "None": ("None", "returned NoneType None"),
    "a bool": ("True", "returned bool True"),
    "an array of two": ("np.array([1.0, 2.0])", "returned ndarray array([1., 2.])"),
    "infinity": ('float("inf")', "returned float inf"),
    "a complex number": ("1.0 + 2.0j", "returned complex (1+2j)"),
    "a list": ("[5.0]", "returned list [5.0]"),
}


@pytest.mark.parametrize("case", list(BAD_RETURNS))
def test_a_bad_compute_return_is_one_line_naming_type_method_value_file_and_line_exit_3(tmp_path, capsys, case):
    value, words = BAD_RETURNS[case]
    code, line, out, folder = _run(tmp_path, capsys, value=value)
    assert code == 3, line
    assert len(line.splitlines()) == 1 and "Traceback" not in line, line
    assert f"controller.type '{folder.name}:Law': compute" in line and words in line, line
    assert f"{folder / folder.name}.py:11 in compute" in line, line  # the def line of the user's compute
    assert "at t = 0.05 s" in line, line
    assert pq.read_table(out / "trajectory.parquet").num_rows == 100  # the rows before: 0.05 s at 0.5 ms
    assert json.loads((out / "run.json").read_text())["status"] == "diverged"


@pytest.mark.parametrize("value", ["np.float64(-25.0)", "np.array(-25.0)", "np.float32(-25.0)", "-25", "np.int64(-25)"])
def test_numpy_scalars_0_d_arrays_and_ints_are_forces(tmp_path, value):
    path = _experiment(_folder(tmp_path), value=value)
    from tsfnn.api import load_experiment

    traj = simulate(load_experiment(path))
    assert traj.divergence is None and traj["u_cmd"][-1] == -25.0


BAD_SIGNALS = {  # signals() with signal_names ("a", "b"): words of the line
    "a dict": ('{"a": 1.0, "b": 2.0}', "signals", "returned dict {'a': 1.0, 'b': 2.0}"),
    "one value for two names": ("[1.0]", "signals", "returned list [1.0]; it must return 2 finite real numbers"),
    "a NaN": ('[1.0, float("nan")]', "signals", "returned list [1.0, nan]"),
    "strings": ('["1", "2"]', "signals", "returned list ['1', '2']"),
}


@pytest.mark.parametrize("case", list(BAD_SIGNALS))
def test_a_bad_signals_return_is_the_same_kind_of_line_never_a_traceback(tmp_path, capsys, case):
    value, method, words = BAD_SIGNALS[case]
    code, line, out, folder = _run(tmp_path, capsys, names='("a", "b")', signals=value)
    assert code == 3, line
    assert len(line.splitlines()) == 1 and "Traceback" not in line, line
    assert f"controller.type '{folder.name}:Law': {method}" in line and words in line, line
    assert f"{folder / folder.name}.py:" in line and "in signals" in line, line
    assert "at t = 0 s" in line, line  # the first control period: no row simulated
    assert json.loads((out / "run.json").read_text())["status"] == "diverged"


def test_good_signals_are_logged(tmp_path):
    from tsfnn.api import load_experiment

    path = _experiment(_folder(tmp_path), names='("a", "b")', signals="(self.n, 2 * self.n)")
    traj = simulate(load_experiment(path))
    assert traj.divergence is None
    assert traj.signals["a"][0] == 1 and traj.signals["b"][-1] == 2 * traj.signals["a"][-1] == 2 * 200


@pytest.mark.parametrize(
    "names, signals, words",
    [
        ("()", "[1.0]", "has signals() but no signal_names to name them"),
        ('("a",)', None, "has signal_names ('a',) but no signals()"),
    ],
)
def test_signals_and_signal_names_come_together_or_the_build_refuses(tmp_path, capsys, names, signals, words):
    code, line, out, folder = _run(tmp_path, capsys, names=names, signals=signals)
    assert code == 2, line
    assert line == f"tsfnn: error: controller.type: '{folder.name}:Law': Law {words}", line
    assert not out.exists()


def test_a_protocol_subclass_without_signals_declares_none():
    from tsfnn.controllers.base import Controller

    class Quiet(Controller):
        def compute(self, t, x, u_prev):
            return 0.0

    class Named(Controller):
        signal_names = ("a",)

        def compute(self, t, x, u_prev):
            return 0.0

    config = experiment_from_mapping({"sim": {"duration": 0.01}})
    assert simulate(config, controller=Quiet()).divergence is None
    with pytest.raises(ConfigError, match="has signal_names \\('a',\\) but no signals"):
        simulate(config, controller=Named())


PER_CORNER = """
import numpy as np


class Law:
    def __init__(self, params, plant, control_period):
        self.rear = plant.m_s < 300.0  # the half car's corners carry different body masses

    def compute(self, t, x, u_prev):
        return "10" if t >= 0.02 else 1.0
"""


def test_a_corner_s_bad_return_names_the_corner_s_method(tmp_path, capsys):
    exp = _folder(tmp_path)
    exp.mkdir()
    (exp / f"{exp.name}.py").write_text(PER_CORNER)
    path = exp / "exp.toml"
    path.write_text(
        '[sim]\nduration = 0.1\ninitial_state = [0.01, 0, 0, 0, 0, 0, 0, 0]\n\n[vehicle]\ntype = "half_car"\n\n'
        f'[controller]\ntype = "{exp.name}:Law"\n'
    )
    out = tmp_path / "out"
    assert cli(["run", str(path), "--out", str(out), "--no-record", "--no-figures", "--quiet"]) == 3
    line = capsys.readouterr().err.strip()
    assert len(line.splitlines()) == 1 and "Traceback" not in line, line
    assert f"controller.type '{exp.name}:Law': compute" in line and "returned str '10'" in line, line
    assert f"{exp / exp.name}.py:9 in compute" in line, line
    assert "t = 0.02 s" in line, line


def test_the_checks_themselves():
    class C:
        def compute(self, t, x, u_prev):
            return None

    c = C()
    assert force(1.5, 1, c, "x") == 1.5 and np.isnan(force(float("nan"), 1, c, "x"))  # NaN: the loop's own message
    assert force(np.array([2.0]), 1, c, "x") == 2.0
    np.testing.assert_array_equal(force([1, 2], 2, c, "x"), [1.0, 2.0])
    for bad, n in ((np.array([1.0, 2.0, 3.0]), 2), (np.array([True, False]), 2), ("12", 2), (np.inf, 1)):
        with pytest.raises(ContractError) as err:
            force(bad, n, c, "x")
        assert err.value.hint.endswith("in compute") and __file__ in err.value.hint
    assert signal_values(lambda: (1.0, 2), 2, c, "x").tolist() == [1.0, 2.0]
    with pytest.raises(ContractError, match="ragged|returned list"):
        signal_values(lambda: [1.0, [2.0, 3.0]], 2, c, "x")


@pytest.mark.parametrize("bad", ["1", None, [float("nan")], [0.1, 0.2], True])
def test_the_environment_refuses_an_action_that_is_not_one_finite_number(bad):
    gym = pytest.importorskip("gymnasium")
    import tsfnn.envs  # noqa: F401 - registers the environment

    root = Path(__file__).resolve().parents[1]
    env = gym.make("tsfnn/Suspension-v0", experiment=str(root / "experiments" / "paper.toml"))
    env.reset(seed=0)
    with pytest.raises(ContractError, match="action must be 1 finite real number"):
        env.unwrapped.step(bad)
    obs, *_ = env.unwrapped.step(np.array([0.5], dtype=np.float32))  # a good one still steps
    assert np.all(np.isfinite(obs))
    assert action(np.float32(0.25), (1,)).tolist() == [0.25]
    env.close()


def test_the_law_file_line_numbers_match_the_template():
    text = LAW.format(names="()", value="1.0", signals="")
    assert textwrap.dedent(text).splitlines()[10].strip().startswith("def compute")
