"""Controllers from outside tsfnn: import paths, entry points, their parameters, their errors."""

import importlib.metadata
import json
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from tsfnn.config import ConfigError, experiment_from_mapping, load_experiment
from tsfnn.controllers import CONTROLLER_TYPES, ENTRY_POINT_GROUP, build_controller, controller_config_from_mapping
from tsfnn.sim import simulate

ROOT = Path(__file__).resolve().parents[1]
GROUNDHOOK = ROOT / "examples" / "groundhook"
X0 = [0.02, 0.02, 0.02, 0.02]  # the paper's initial state (m, m/s, m, m/s)

SKYHOOK_COPY = '''
from dataclasses import dataclass

class Skyhook:
    """The built-in skyhook's law, written as a user would."""

    @dataclass(frozen=True)
    class Config:
        c_sky: float = 10000.0

    def __init__(self, params, plant, control_period):
        self.c_sky = params.c_sky

    def compute(self, t, x, u_prev):
        return -self.c_sky * float(x[1])
'''


def tsfnn(*args, cwd=ROOT, env=None):
    return subprocess.run(
        [sys.executable, "-m", "tsfnn.cli", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=300,
    )


def _experiment(folder: Path, controller: str, duration: float = 0.5, module: str | None = None, name="m") -> Path:
    """An experiment file in ``folder`` (with the module ``name``.py beside it when ``module`` is given)."""
    folder.mkdir(parents=True, exist_ok=True)
    if module is not None:
        (folder / f"{name}.py").write_text(textwrap.dedent(module))
    path = folder / "exp.toml"
    path.write_text(f"[sim]\nduration = {duration}\ninitial_state = {X0}\n\n[controller]\n{controller}\n")
    return path


def test_the_built_ins_are_the_entry_points_of_the_installed_package():
    eps = {ep.name: ep.value for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}
    assert {name: eps.get(name) for name in CONTROLLER_TYPES} == {
        name: "tsfnn.controllers.fuzzy_neural.controller" if name == "tsfnn" else f"tsfnn.controllers.{name}"
        for name in CONTROLLER_TYPES
    }
    for name in CONTROLLER_TYPES:
        if name != "fmu":  # an FMU needs its file (tests/test_fmu.py)
            assert controller_config_from_mapping({"type": name}).TYPE == name


def test_an_import_path_class_gives_the_built_in_trajectory_bit_for_bit(tmp_path):
    path = _experiment(tmp_path, 'type = "skyhook_copy:Skyhook"\nc_sky = 2500.0', 1.0, SKYHOOK_COPY, "skyhook_copy")
    mine = simulate(load_experiment(path))
    builtin = simulate(load_experiment(path, ["controller.type=skyhook", "controller.c_sky=2500.0"]))
    assert mine.divergence is None and np.max(np.abs(mine["u"])) > 10.0  # it acted
    for c in builtin.columns:
        assert np.array_equal(mine[c], builtin[c]), c


def test_the_module_is_found_beside_the_experiment_and_on_sys_path(tmp_path, monkeypatch):
    beside = load_experiment(
        _experiment(
            tmp_path / "a",
            'type = "gh_beside:Groundhook"',
            module=(GROUNDHOOK / "groundhook.py").read_text(),
            name="gh_beside",
        )
    )
    assert beside.controller.TYPE == "gh_beside:Groundhook" and beside.controller.c_ground == 3000.0
    pkg = tmp_path / "site" / "mypkg"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "laws.py").write_text(SKYHOOK_COPY)
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    cfg = load_experiment(_experiment(tmp_path / "b", 'type = "mypkg.laws:Skyhook"\nc_sky = 1.0'))
    assert cfg.controller.c_sky == 1.0
    ctrl = build_controller(cfg.controller, cfg.plant, cfg.sim.control_period)
    assert ctrl.compute(0.0, np.array([0.0, 2.0, 0.0, 0.0]), 0.0) == -2.0


def test_params_without_config_are_a_read_only_mapping(tmp_path):
    module = """
    class Gain:
        def __init__(self, params, plant, control_period):
            self.params, self.plant, self.period = params, plant, control_period

        def compute(self, t, x, u_prev):
            return -self.params["gain"] * float(x[1])
    """
    cfg = load_experiment(
        _experiment(tmp_path, 'type = "gain_mod:Gain"\ngain = 50.0\nshape = [1, 2]', module=module, name="gain_mod")
    )
    ctrl = build_controller(cfg.controller, cfg.plant, cfg.sim.control_period)
    assert dict(ctrl.params) == {"gain": 50.0, "shape": (1, 2)}
    assert ctrl.plant.m_s == 400.0 and ctrl.period == 0.001  # the nominal plant, the control period (s)
    with pytest.raises(TypeError):
        ctrl.params["gain"] = 1.0


BAD = {
    "missing module": ('type = "no_such_module:X"', None, "controller.type", "no module named 'no_such_module'"),
    "module raises on import": (
        'type = "m:X"',
        "raise RuntimeError('boom at import')",
        "controller.type",
        "importing 'm' raised RuntimeError: boom at import",
    ),
    "module imports a missing package": (
        'type = "m:X"',
        "import not_installed_dep",
        "controller.type",
        "raised ModuleNotFoundError",
    ),
    "missing class": (
        'type = "m:Groundhok"',
        "class Groundhook:\n    def compute(self, t, x, u): return 0.0",
        "controller.type",
        "has no 'Groundhok' (did you mean 'Groundhook'?)",
    ),
    "class without compute": ('type = "m:X"', "class X:\n    pass", "controller.type", "has no compute(t, x, u_prev)"),
    "not a class": ('type = "m:X"', "X = 3", "controller.type", "not a class"),
    "unknown short name": ('type = "skyhok"', None, "controller.type", "did you mean 'skyhook'?"),
    "unknown parameter": (
        'type = "m:X"\nc_skyy = 1.0',
        SKYHOOK_COPY.replace("Skyhook", "X"),
        "controller.c_skyy",
        "unknown key (did you mean 'c_sky'?)",
    ),
    "parameter of the wrong type": (
        'type = "m:X"\nc_sky = "a"',
        SKYHOOK_COPY.replace("Skyhook", "X"),
        "controller.c_sky",
        "must be a number",
    ),
    "validate through require": (
        'type = "m:Groundhook"\nc_ground = -1.0',
        (GROUNDHOOK / "groundhook.py").read_text(),
        "controller.c_ground",
        "must be >= 0 N s/m",
    ),
    "a Python keyword as a parameter of a class without Config": (
        'type = "m:X"\nlambda = 2.0',
        "class X:\n    def __init__(self, p, plant, T): pass\n    def compute(self, t, x, u): return 0.0",
        "controller.lambda",
        "not a Python keyword: m:X has no nested Config dataclass, so each key is an attribute of its params",
    ),
    "a non-finite parameter of a class without Config": (
        'type = "m:X"\ngains = [1.0, nan]',
        "class X:\n    def __init__(self, p, plant, T): pass\n    def compute(self, t, x, u): return 0.0",
        "controller.gains",
        "must be finite, got [1.0, nan]",
    ),
    "a class of a script (what a run of a controller object records)": (
        'type = "__main__:Sky"',
        None,
        "controller.type",
        "a class defined in a script cannot be imported again; put it in a module",
    ),
    "constructor raises": (
        'type = "m:X"',
        "class X:\n    def __init__(self, p, plant, T): raise ValueError('no')\n"
        "    def compute(self, t, x, u): return 0.0",
        "controller.type",
        "the constructor raised ValueError: no",
    ),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_controllers_are_one_line_exit_2_and_nothing_written(tmp_path, case):
    controller, module, key, reason = BAD[case]
    path = _experiment(tmp_path / "exp", controller, module=module)
    out = tmp_path / "out"
    r = tsfnn("run", path, "--out", out, "--no-record", "--no-figures", "--quiet")
    assert r.returncode == 2, r.stderr
    line = r.stderr.strip()
    assert len(line.splitlines()) == 1 and "Traceback" not in line, line
    assert line.startswith(f"tsfnn: error: {key}: ") and reason in line, line
    assert not out.exists()


RAISES_AT_T = """
class X:
    def __init__(self, params, plant, control_period):
        pass

    def compute(self, t, x, u_prev):
        if t >= 0.25:
            raise ZeroDivisionError("the law's denominator vanished")
        return 100.0
"""


def test_a_compute_that_raises_stops_the_run_like_a_divergence_exit_3_rows_kept(tmp_path):
    path = _experiment(tmp_path / "exp", 'type = "m:X"', module=RAISES_AT_T)
    out = tmp_path / "out"
    r = tsfnn("run", path, "--out", out, "--no-record", "--no-figures", "--quiet")
    assert r.returncode == 3, r.stderr
    line = r.stderr.strip()
    assert len(line.splitlines()) == 1 and "Traceback" not in line, line
    assert "t = 0.25 s" in line and "ZeroDivisionError: the law's denominator vanished" in line, line
    assert "m.py:8 in compute" in line, line
    assert pq.read_table(out / "trajectory.parquet").num_rows == 500  # 0.25 s at 0.5 ms
    assert json.loads((out / "run.json").read_text())["status"] == "diverged"


def test_the_run_folder_names_the_type_its_params_and_the_source(tmp_path):
    path = _experiment(
        tmp_path / "exp",
        'type = "groundhook:Groundhook"\nc_ground = 2000.0',
        0.3,
        (GROUNDHOOK / "groundhook.py").read_text(),
        "groundhook",
    )
    out = tmp_path / "out"
    r = tsfnn("run", path, "--out", out, "--no-record", "--quiet")
    assert r.returncode == 0, r.stderr
    resolved = tomllib.loads((out / "config.resolved.toml").read_text())
    assert resolved["controller"] == {"type": "groundhook:Groundhook", "c_ground": 2000.0}
    prov = resolved["provenance"]
    source = tmp_path / "exp" / "groundhook.py"
    assert prov["controller_module"] == str(source.resolve())
    import hashlib

    assert prov["controller_sha256"] == hashlib.sha256(source.read_bytes()).hexdigest()
    signals = pq.read_table(out / "signals.parquet")
    assert signals.column_names == ["t", "wheel_velocity_mps"]
    traj = pq.read_table(out / "trajectory.parquet")
    assert np.array_equal(signals.column("wheel_velocity_mps").to_numpy()[::2], traj.column("dz_u").to_numpy()[::2])
    # the resolved configuration (less its provenance) runs again to the same trajectory
    rerun = {k: v for k, v in resolved.items() if k != "provenance"}
    again = simulate(experiment_from_mapping(rerun, base_dirs=(tmp_path / "exp",)))
    assert np.array_equal(again["u"], traj.column("u").to_numpy())


def test_a_copied_run_folder_re_runs_from_another_folder_through_its_provenance(tmp_path):
    # The module is neither on sys.path nor beside the copy: only the provenance's controller_module names it.
    path = _experiment(tmp_path / "exp", 'type = "skycopy:Skyhook"\nc_sky = 8000.0', 0.3, SKYHOOK_COPY, "skycopy")
    r = tsfnn("run", path, "--out", tmp_path / "first", "--no-record", "--no-figures", "--quiet")
    assert r.returncode == 0, r.stderr
    import shutil

    shutil.copytree(tmp_path / "first", tmp_path / "moved" / "copy")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    r = tsfnn(
        "run",
        "../moved/copy/config.resolved.toml",
        "--out",
        "again",
        "--no-record",
        "--no-figures",
        "--quiet",
        cwd=elsewhere,
    )
    assert r.returncode == 0, r.stderr
    first = pq.read_table(tmp_path / "first" / "trajectory.parquet")
    again = pq.read_table(elsewhere / "again" / "trajectory.parquet")
    assert first.column_names == again.column_names
    for c in first.column_names:
        assert first.column(c).to_numpy().tobytes() == again.column(c).to_numpy().tobytes(), c
    assert np.any(first.column("u").to_numpy() != 0.0)
    # without the provenance the same config does not find the module: the provenance is what found it
    resolved = tomllib.loads((tmp_path / "moved" / "copy" / "config.resolved.toml").read_text())
    del resolved["provenance"]
    with pytest.raises(ConfigError, match="no module named 'skycopy'"):
        experiment_from_mapping(resolved, base_dirs=(tmp_path / "moved" / "copy",))


def test_a_figure_title_names_the_type(tmp_path, monkeypatch):
    from tsfnn import figures

    titles = []
    monkeypatch.setattr(figures, "_save", lambda fig, path: titles.append(fig.axes[0].get_title()) or path)
    cfg = load_experiment(_experiment(tmp_path, 'type = "skyhook_copy:Skyhook"', 0.1, SKYHOOK_COPY, "skyhook_copy"))
    figures.write_run_figures(simulate(cfg), cfg, tmp_path / "figures")
    assert any(title.endswith("(skyhook_copy:Skyhook)") for title in titles), titles


def test_a_controller_object_given_to_simulate_is_named_by_its_class(tmp_path):
    sys.path.insert(0, str(tmp_path))
    (tmp_path / "objmod.py").write_text(SKYHOOK_COPY)
    try:
        import objmod

        from tsfnn.config import PlantConfig

        cfg = experiment_from_mapping({"sim": {"duration": 0.2, "initial_state": X0}})
        obj = objmod.Skyhook(type("P", (), {"c_sky": 100.0})(), PlantConfig(), 0.001)
        traj = simulate(cfg, controller=obj)
        assert traj.config.controller.TYPE == "objmod:Skyhook" and cfg.controller.TYPE == "tsfnn"
    finally:
        sys.path.remove(str(tmp_path))


def test_a_config_with_an_import_path_controller_pickles_by_its_type_and_params(tmp_path):
    import pickle

    cfg = load_experiment(
        _experiment(tmp_path, 'type = "skyhook_copy:Skyhook"\nc_sky = 7.0', module=SKYHOOK_COPY, name="skyhook_copy")
    )
    back = pickle.loads(pickle.dumps(cfg))
    assert back == cfg and back.controller.c_sky == 7.0


def test_constructor_errors_are_config_errors_naming_the_type():
    with pytest.raises(ConfigError, match=r"^controller\.type: 'tsfnn\.api:nope'"):
        controller_config_from_mapping({"type": "tsfnn.api:nope"})


def _batch_folder(tmp_path: Path) -> Path:
    """A sweep beside its modules: groundhook, a compute that raises at 0.25 s, and the passive car."""
    folder = tmp_path / "study"
    _experiment(folder, 'type = "gh:Groundhook"', 0.4, (GROUNDHOOK / "groundhook.py").read_text(), "gh")
    (folder / "raiser.py").write_text(RAISES_AT_T)
    (folder / "sweep.toml").write_text(
        'base = "exp.toml"\n\n[[cases]]\nname = "groundhook"\n'
        '[cases.grid]\n"controller.c_ground" = [1000.0, 3000.0]\n\n'
        '[[cases]]\nname = "raiser"\n"controller.type" = "raiser:X"\n\n'
        '[[cases]]\nname = "passive"\n"controller.type" = "passive"\n'
    )
    return folder / "sweep.toml"


def _check_batch(out: Path, result) -> None:
    assert result.done == 4 and result.failed == 1, result
    table = pq.read_table(out / "results.parquet").to_pylist()
    by_type = {}
    for row in table:
        by_type.setdefault(row["controller.type"], []).append(row)
    assert sorted(by_type) == ["gh:Groundhook", "passive", "raiser:X"]
    assert [r["status"] for r in by_type["gh:Groundhook"]] == ["ok", "ok"]
    (raised,) = by_type["raiser:X"]
    assert raised["status"] == "diverged" and "ZeroDivisionError" in raised["error"] and "t = 0.25 s" in raised["error"]
    cases = [json.loads(p.read_text()) for p in (out / "cases").glob("*.json")]
    gh = [c for c in cases if c["config"]["controller"]["type"] == "gh:Groundhook"]
    assert len(gh) == 2 and all(c["provenance"]["controller_module"].endswith("gh.py") for c in gh)
    assert {c["config"]["controller"]["c_ground"] for c in gh} == {1000.0, 3000.0}


def test_a_batch_of_import_path_controllers_on_the_local_pool(tmp_path):
    from tsfnn.batch import load_sweep, run_batch

    sweep = load_sweep(_batch_folder(tmp_path))
    out = tmp_path / "out"
    _check_batch(out, run_batch(sweep, out, workers=2, mp_start_method="spawn", progress=False))


@pytest.mark.ray
def test_a_batch_of_import_path_controllers_on_ray_ships_the_module(tmp_path):
    pytest.importorskip("ray")
    from tsfnn.batch import load_sweep, run_batch

    sweep = load_sweep(_batch_folder(tmp_path))
    out = tmp_path / "out"
    _check_batch(out, run_batch(sweep, out, engine="ray", workers=2, progress=False))


def test_a_constructor_that_raises_fails_the_sweep_before_it_runs(tmp_path):
    module = (
        "class X:\n    def __init__(self, p, plant, T): raise ValueError('bad gain')\n"
        "    def compute(self, t, x, u): pass"
    )
    _experiment(tmp_path, 'type = "m:X"', module=module)
    (tmp_path / "sweep.toml").write_text('base = "exp.toml"\n')
    out = tmp_path / "out"
    r = tsfnn("batch", tmp_path / "sweep.toml", "--out", out, "--quiet")
    assert r.returncode == 2 and r.stderr.strip().endswith("the constructor raised ValueError: bad gain"), r.stderr
    assert not out.exists()


def test_the_recording_has_the_controllers_internals(tmp_path):
    import rerun.chunk as rerun_chunk

    import tsfnn

    cfg = load_experiment(
        _experiment(tmp_path, 'type = "gh_rec:Groundhook"', 0.2, (GROUNDHOOK / "groundhook.py").read_text(), "gh_rec")
    )
    path = tsfnn.record(tsfnn.simulate(cfg), tmp_path / "gh.rrd")
    entities = {chunk.entity_path for chunk in rerun_chunk.RrdReader(path).stream().to_chunks()}
    assert "/internals/wheel_velocity_mps" in entities, sorted(entities)


def test_an_installed_package_registers_a_short_name_under_the_entry_point_group(tmp_path):
    site = tmp_path / "site"
    (site / "gh_plugin").mkdir(parents=True)
    (site / "gh_plugin" / "__init__.py").write_text((GROUNDHOOK / "groundhook.py").read_text())
    dist = site / "gh_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: gh-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\ngroundhook = gh_plugin:Groundhook\n")
    path = _experiment(tmp_path / "exp", 'type = "groundhook"\nc_ground = 1500.0', 0.1)
    out = tmp_path / "out"
    env = {"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"}
    r = tsfnn("run", path, "--out", out, "--no-record", "--no-figures", "--quiet", env=env)
    assert r.returncode == 0, r.stderr
    resolved = tomllib.loads((out / "config.resolved.toml").read_text())
    assert resolved["controller"] == {"type": "groundhook", "c_ground": 1500.0}
    assert resolved["provenance"]["controller_module"] == str((site / "gh_plugin" / "__init__.py").resolve())
    r = tsfnn("run", path, "--out", tmp_path / "none", "--set", "controller.type=groundhok", env=env)
    assert r.returncode == 2 and "did you mean 'groundhook'?" in r.stderr, r.stderr


def test_module_root_is_the_folder_the_type_imports_from():
    from tsfnn.controllers import module_root

    assert module_root("gh:Groundhook", "/a/b/gh.py") == Path("/a/b")
    assert module_root("pkg.laws:Skyhook", "/a/b/pkg/laws.py") == Path("/a/b")
    assert module_root("pkg:Skyhook", "/a/b/pkg/__init__.py") == Path("/a/b")


def test_a_re_run_says_when_the_controller_module_changed_since(tmp_path):
    """config.resolved.toml records the module's sha256; re-running it after the module was edited warns (naming the
    type and the file) and runs the code as it is now; an unchanged module re-runs silently."""
    path = _experiment(tmp_path / "exp", 'type = "skyedit:Skyhook"\nc_sky = 8000.0', 0.05, SKYHOOK_COPY, "skyedit")
    r = tsfnn("run", path, "--out", tmp_path / "first", "--no-record", "--no-figures", "--quiet")
    assert r.returncode == 0, r.stderr
    resolved = tmp_path / "first" / "config.resolved.toml"
    r = tsfnn("run", resolved, "--out", tmp_path / "same", "--no-record", "--no-figures", "--quiet")
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr
    module = tmp_path / "exp" / "skyedit.py"
    module.write_text(module.read_text() + "\n# edited\n")
    r = tsfnn("run", resolved, "--out", tmp_path / "edited", "--no-record", "--no-figures", "--quiet")
    assert r.returncode == 0, r.stderr
    line = r.stderr.strip()
    assert line.startswith("tsfnn: warning: controller.type = skyedit:Skyhook: ") and str(module) in line, line
    assert "\n" not in line


def test_report_and_compare_of_import_path_controllers_run_from_any_folder(tmp_path):
    """Their modules are found through the provenance's controller_module, as a re-run finds them."""
    study = tmp_path / "study"
    _experiment(study, 'type = "gh:Groundhook"', 0.3, (GROUNDHOOK / "groundhook.py").read_text(), "gh")
    (study / "sweep.toml").write_text(
        'base = "exp.toml"\nkeep = "trajectories"\n[[cases]]\nname = "groundhook"\n'
        '[[cases]]\nname = "passive"\n"controller.type" = "passive"\n'
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    r = tsfnn("batch", study / "sweep.toml", "--out", study / "out", "--quiet", cwd=elsewhere)
    assert r.returncode == 0, r.stderr
    r = tsfnn("report", study / "out", cwd=elsewhere)
    assert r.returncode == 0 and (study / "out" / "comparison.rrd").is_file(), r.stderr
    for name, sets in (("gh", []), ("passive", ["--set", "controller.type=passive"])):
        r = tsfnn("run", study / "exp.toml", "--out", study / name, "--quiet", "--no-figures", "--no-record", *sets)
        assert r.returncode == 0, r.stderr
    r = tsfnn("compare", study / "gh", study / "passive", "--out", tmp_path / "c.rrd", cwd=elsewhere)
    assert r.returncode == 0 and (tmp_path / "c.rrd").is_file(), r.stderr
