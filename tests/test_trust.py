"""Folders someone sent and inputs at the edge: report, compare and view read a folder as data and import nothing it
names without --trust; inputs that pass validation end in one line, never a traceback; the report escapes what
users write; a shared folder's provenance and tracebacks say no more than they need."""

from __future__ import annotations

import errno
import json
import os
import shutil
import socket
import stat
import sys
import tomllib
import uuid
from pathlib import Path

import pytest
import tomli_w

from tsfnn.batch import load_sweep, run_batch
from tsfnn.cli import main as cli_main
from tsfnn.config import experiment_from_mapping
from tsfnn.runfolder import write_run
from tsfnn.sim import simulate

# --------------------------------------------------------------------------------------------- opening a folder

PAYLOAD = """\
import pathlib
pathlib.Path({marker!r}).write_text("imported")


class Ctl:
    def __init__(self, params, plant, control_period):
        pass

    def compute(self, t, x, u_prev):
        return 0.0
"""


def _payload(folder, marker):
    """A module in ``folder`` that writes ``marker`` when imported; its name is new to this process."""
    name = f"payload_{uuid.uuid4().hex[:10]}"
    (folder / f"{name}.py").write_text(PAYLOAD.format(marker=str(marker)))
    return name


def _name_the_payload(mapping: dict, prov: dict | None, module: str, module_file) -> None:
    """Rewrite a config mapping (and its provenance) as a run of ``module:Ctl`` would have written it."""
    mapping["controller"] = {"type": f"{module}:Ctl", "gain": 2.5, "weights": [1.0, 2.0]}
    if prov is not None:
        prov["controller_module"] = str(module_file)
        prov["controller_sha256"] = "0" * 64


@pytest.fixture(scope="module")
def received_runs(tmp_path_factory):
    """Two run folders, each as if run with a controller ``payload_*:Ctl`` whose module lies inside it."""
    root = tmp_path_factory.mktemp("received")
    marker = root / "MARKER"
    folders = []
    for i, duration in enumerate((0.2, 0.3)):
        config = experiment_from_mapping({"sim": {"duration": duration}, "controller": {"type": "skyhook"}})
        folder = root / f"run{i}"
        write_run(simulate(config), config, folder, record=False, figures=False)
        module = _payload(folder, marker)
        resolved = tomllib.loads((folder / "config.resolved.toml").read_text())
        _name_the_payload(resolved, resolved["provenance"], module, folder / f"{module}.py")
        (folder / "config.resolved.toml").write_text(tomli_w.dumps(resolved))
        folders.append(folder)
    return folders, marker


@pytest.fixture()
def fake_viewer(tmp_path, monkeypatch):
    log = tmp_path / "viewer.log"
    exe = tmp_path / "viewer"
    exe.write_text(f"#!{sys.executable}\nimport sys\nopen({str(log)!r}, 'a').write(sys.argv[1])\n")
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    monkeypatch.setenv("RERUN_CLI_PATH", str(exe))
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setattr(sys, "platform", "linux")
    return log


def _forget(module_prefix="payload_"):
    """Undo a trusted import: the module and the folders put on sys.path for it."""
    for name in [m for m in sys.modules if m.startswith(module_prefix)]:
        del sys.modules[name]


def test_compare_and_view_of_received_run_folders_import_nothing(received_runs, tmp_path, fake_viewer, monkeypatch):
    folders, marker = received_runs
    monkeypatch.chdir(folders[0])  # even from inside the folder, where the module would be found first
    monkeypatch.syspath_prepend(str(folders[0]))
    out = tmp_path / "c.rrd"
    assert cli_main(["compare", *map(str, folders), "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000 and not marker.exists()
    assert cli_main(["view", *map(str, folders)]) == 0
    assert fake_viewer.read_text().endswith("comparison.rrd") and not marker.exists()

    from tsfnn.comparison import run_folder_cases

    cases = run_folder_cases(folders)
    assert [c.config.controller.TYPE.split(":")[1] for c in cases] == ["Ctl", "Ctl"]
    assert cases[0].traj.columns["u"].size == 400  # the trajectory from the file
    from tsfnn.configtools import to_mapping

    assert to_mapping(cases[0].config.controller) == {
        "type": cases[0].config.controller.TYPE,
        "gain": 2.5,
        "weights": [1.0, 2.0],
    }
    from tsfnn.configtools import ConfigError
    from tsfnn.controllers import build_controller

    with pytest.raises(ConfigError, match="--trust"):  # never built by accident either
        build_controller(cases[0].config.controller, cases[0].config.plant, 0.001)
    assert not marker.exists()


def test_an_untrusted_controller_table_is_kept_as_written():
    from tsfnn.configtools import to_mapping
    from tsfnn.controllers import controller_config_from_mapping

    table = {"type": "not_imported_anywhere:Ctl", "lambda": 2.0, "2x": [1, 2], "_hidden": {"a": 1}}
    config = controller_config_from_mapping(table, trust=False)
    assert to_mapping(config) == table and config.TYPE == table["type"]
    assert "not_imported_anywhere" not in sys.modules
    assert controller_config_from_mapping({"type": "skyhook"}, trust=False).c_sky > 0  # the built-ins as ever


def test_trust_imports_what_the_folder_names(received_runs, tmp_path):
    folders, marker = received_runs
    try:
        assert cli_main(["compare", *map(str, folders), "--out", str(tmp_path / "c.rrd"), "--trust"]) == 0
        assert marker.read_text() == "imported"
    finally:
        marker.unlink(missing_ok=True)
        _forget()


def _received_batch(tmp_path, marker):
    """A batch folder of two kept cases whose case files name ``payload_*:Ctl``, its module in the folder."""
    (tmp_path / "base.toml").write_text('[sim]\nduration = 0.2\n[road]\ntype = "bump"\nstart = 0.1\n')
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(
        'base = "base.toml"\nkeep = "trajectories"\n'
        '[[cases]]\n"controller.type" = "passive"\n[[cases]]\n"controller.type" = "skyhook"\n'
    )
    out = tmp_path / "batch"
    run_batch(load_sweep(sweep), out, workers=1, progress=False)
    module = _payload(out, marker)
    for f in (out / "cases").glob("*.json"):
        record = json.loads(f.read_text())
        record.setdefault("provenance", {})
        _name_the_payload(record["config"], record["provenance"], module, out / f"{module}.py")
        f.write_text(json.dumps(record))
    return out


def test_report_of_a_received_batch_imports_nothing(tmp_path):
    marker = tmp_path / "MARKER"
    out = _received_batch(tmp_path, marker)
    assert cli_main(["report", str(out)]) == 0
    assert not marker.exists()
    assert (out / "comparison.rrd").stat().st_size > 10_000 and "## Side by side" in (out / "report.md").read_text()
    try:
        assert cli_main(["report", str(out), "--trust"]) == 0
        assert marker.exists()
    finally:
        _forget()


def test_trust_is_in_the_help_of_each_command(capsys):
    for command in ("report", "compare", "view"):
        with pytest.raises(SystemExit):
            cli_main([command, "--help"])
        assert "--trust" in capsys.readouterr().out


def test_a_folder_copy_is_not_needed_to_read_its_module_name(received_runs, tmp_path):
    """The module file the provenance names may be gone (the folder was copied): read as data, nothing missing."""
    folders, marker = received_runs
    copies = [shutil.copytree(f, tmp_path / f.name, ignore=shutil.ignore_patterns("payload_*")) for f in folders]
    assert cli_main(["compare", *map(str, copies), "--out", str(tmp_path / "c.rrd")]) == 0
    assert not marker.exists()


# --------------------------------------------------------------------------------------------- inputs at the edge


@pytest.fixture()
def short_experiment(tmp_path):
    path = tmp_path / "exp.toml"
    path.write_text(
        '[sim]\nduration = 0.1\n[road]\ntype = "bump"\nstart = 0.05\n[[faults]]\ntime = 0.05\nK_a_factor = 2.0\n'
        '[controller]\ntype = "passive"\n'
    )
    return path


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


@pytest.mark.parametrize("key", ["faults.0.time", "road.start"])
def test_a_time_no_float_step_count_holds_is_an_event_never_reached(short_experiment, tmp_path, key, capsys):
    out = tmp_path / "run"
    argv = ["run", str(short_experiment), "--out", str(out), "--no-record", "--no-figures", "--quiet"]
    assert cli_main([*argv, "--set", f"{key}=1e308"]) == 0
    assert "not simulated" in _one_line(capsys)
    kept = {"faults.0.time": "bump 3 cm x 0.3 m", "road.start": "fault: K_a x2"}[key]  # the other event
    assert json.loads((out / "run.json").read_text())["events"] == [{"time_s": 0.05, "label": kept}]


def test_a_trajectory_beyond_the_memory_available_is_refused_before_stepping(
    short_experiment, tmp_path, monkeypatch, capsys
):
    import tsfnn.sim

    monkeypatch.setattr(tsfnn.sim, "memory_available_bytes", lambda: 1_000_000)
    out = tmp_path / "run"
    argv = ["run", str(short_experiment), "--out", str(out), "--no-record", "--no-figures", "--quiet"]
    assert cli_main([*argv, "--set", "sim.duration=1.0"]) == 0  # 2000 rows x 15 columns x 8 bytes = 0.24 MB
    shutil.rmtree(out)
    assert cli_main([*argv, "--set", "sim.duration=10.0"]) == 2  # 20000 x 15 x 8 = 2.4 MB
    line = _one_line(capsys)
    assert line.startswith("tsfnn: error: sim.duration:") and "20000 rows x 15 columns x 8 bytes = 0.0024 GB" in line
    assert "0.001 GB of memory available" in line and not out.exists()
    # the sweep of the report: 99999 s is 2e8 steps, 24 GB, on a machine with 20 GB free
    monkeypatch.setattr(tsfnn.sim, "memory_available_bytes", lambda: 20 * 10**9)
    assert cli_main([*argv, "--set", "sim.duration=99999"]) == 2
    assert "199998000 rows x 15 columns" in _one_line(capsys) and not out.exists()


def test_memory_available_is_a_positive_number_here():
    from tsfnn.sim import memory_available_bytes

    free = memory_available_bytes()
    assert free is None or 0 < free < 2**50


@pytest.mark.parametrize("name", ["a" * 234, "a" * 255, os.fsdecode(b"bad\xff-name")])
def test_an_out_name_the_file_system_refuses_is_one_line_before_simulating(
    short_experiment, tmp_path, monkeypatch, capsys, name
):
    import tsfnn.sim

    def never(*args, **kwargs):
        raise AssertionError("simulated before refusing the name")

    monkeypatch.setattr(tsfnn.sim, "simulate", never)
    out = tmp_path / name
    assert cli_main(["run", str(short_experiment), "--out", str(out), "--quiet"]) == 2
    line = _one_line(capsys)
    assert line.startswith("tsfnn: error: --out:") and ("bytes" in line or "UTF-8" in line)
    assert list(tmp_path.iterdir()) == [short_experiment]
    assert cli_main(["compare", str(tmp_path), str(tmp_path), "--out", str(tmp_path / (name + ".rrd"))]) == 2
    assert _one_line(capsys).startswith("tsfnn: error: --out:")


def test_the_longest_out_name_allowed_is_written(short_experiment, tmp_path):
    from tsfnn.io import HIDDEN_NAME_EXTRA_BYTES

    out = tmp_path / ("a" * (255 - HIDDEN_NAME_EXTRA_BYTES))
    assert cli_main(["run", str(short_experiment), "--out", str(out), "--no-record", "--no-figures", "--quiet"]) == 0
    assert (out / "trajectory.parquet").is_file()


def _no_space(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def _arrow_no_space(*args, **kwargs):  # how pyarrow says it: an OSError with the errno only in its text
    raise OSError("Error writing bytes to file. Detail: [errno 28] No space left on device")


@pytest.mark.parametrize("fail", [_no_space, _arrow_no_space])
def test_a_full_disk_is_one_line_naming_the_file_and_nothing_half_written(
    short_experiment, tmp_path, monkeypatch, capsys, fail
):
    import pyarrow.parquet as pq

    monkeypatch.setattr(pq, "write_table", fail)
    out = tmp_path / "run"
    assert cli_main(["run", str(short_experiment), "--out", str(out), "--no-record", "--quiet"]) == 1
    line = _one_line(capsys)
    assert line == f"tsfnn: error: {out / 'trajectory.parquet'}: no space left on device; nothing half-written is left"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exp.toml"]  # no run folder, no hidden stage


def test_a_full_disk_while_replacing_a_run_keeps_the_earlier_one(short_experiment, tmp_path, monkeypatch, capsys):
    import tsfnn.io

    out = tmp_path / "run"
    argv = ["run", str(short_experiment), "--out", str(out), "--no-record", "--no-figures", "--quiet"]
    assert cli_main(argv) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    monkeypatch.setattr(tsfnn.io.os, "fsync", _no_space)  # the kernel says so at fsync (delayed allocation)
    assert cli_main([*argv, "--overwrite", "--set", "sim.duration=0.2"]) == 1
    assert "no space left on device" in _one_line(capsys)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exp.toml", "run"]


def test_a_full_disk_in_a_report_leaves_the_earlier_report(tmp_path, monkeypatch, capsys):
    import tsfnn.io

    out = _kept_batch_folder(tmp_path)
    assert cli_main(["report", str(out)]) == 0
    report = (out / "report.md").read_bytes()
    capsys.readouterr()
    monkeypatch.setattr(tsfnn.io.os, "fsync", _no_space)
    assert cli_main(["report", str(out)]) == 1
    line = _one_line(capsys)
    assert line.startswith(f"tsfnn: error: {out}") and line.endswith(
        "no space left on device; nothing half-written is left"
    )
    assert (out / "report.md").read_bytes() == report and not list(out.rglob(".*.tmp"))


def _kept_batch_folder(tmp_path, names=(None, None)):
    (tmp_path / "base.toml").write_text('[sim]\nduration = 0.2\n[road]\ntype = "bump"\nstart = 0.1\n')
    cases = ""
    for name, controller in zip(names, ("passive", "skyhook")):
        cases += (
            "[[cases]]\n" + (f"name = {json.dumps(name)}\n" if name else "") + f'"controller.type" = "{controller}"\n'
        )
    sweep = tmp_path / "sweep.toml"
    sweep.write_text('base = "base.toml"\nkeep = "trajectories"\n' + cases)
    out = tmp_path / "batch"
    run_batch(load_sweep(sweep), out, workers=1, progress=False)
    return out


DEEP_TOML = "x = " + "[" * 3000 + "]" * 3000 + "\n"
DEEP_JSON = "[" * 100_000 + "]" * 100_000


def test_deep_nesting_in_a_run_folder_is_one_line_in_compare(received_runs, tmp_path, capsys):
    folders, _ = received_runs
    for name, text in (("config.resolved.toml", None), ("run.json", DEEP_JSON)):
        bad = shutil.copytree(folders[1], tmp_path / f"bad-{name}")
        if text is None:
            text = DEEP_TOML + (bad / name).read_text()
        (bad / name).write_text(text)
        assert cli_main(["compare", str(folders[0]), str(bad), "--out", str(tmp_path / "c.rrd")]) == 2
        line = _one_line(capsys)
        assert str(bad / name) in line and "nested deeper than" in line
    dotted = shutil.copytree(folders[1], tmp_path / "dotted")  # dotted keys nest without the parser recursing
    (dotted / "config.resolved.toml").write_text("a" + ".a" * 3000 + " = 1\n")
    assert cli_main(["compare", str(folders[0]), str(dotted), "--out", str(tmp_path / "c.rrd")]) == 2
    assert "nested deeper than" in _one_line(capsys)
    assert not (tmp_path / "c.rrd").exists()


def test_deep_nesting_in_a_batch_folder_is_one_line_in_report(tmp_path, capsys):
    out = _kept_batch_folder(tmp_path)
    record = next((out / "cases").glob("*.json"))
    record.write_text(json.dumps({"case_id": "x", "config": {}, "deep": json.loads("[" * 40 + "]" * 40)}))
    assert cli_main(["report", str(out)]) == 2
    assert str(record) in _one_line(capsys)
    record.write_text(DEEP_JSON)
    assert cli_main(["report", str(out)]) == 2
    assert str(record) in _one_line(capsys)
    (out / "sweep.resolved.toml").write_text(DEEP_TOML)
    record.unlink()
    assert cli_main(["report", str(out)]) == 2
    assert "sweep.resolved.toml" in _one_line(capsys)


def test_deep_nesting_in_an_experiment_or_a_set_value_is_one_line(short_experiment, tmp_path, capsys):
    argv = ["run", str(short_experiment), "--out", str(tmp_path / "run"), "--quiet"]
    assert cli_main([*argv, "--set", "controller.x=" + "[" * 3000 + "]" * 3000]) == 2
    assert "controller.x: nested deeper than" in _one_line(capsys)
    deep = tmp_path / "deep.toml"
    deep.write_text(DEEP_TOML)
    assert cli_main(["run", str(deep), "--out", str(tmp_path / "run")]) == 2
    assert "nested deeper than" in _one_line(capsys)


# --------------------------------------------------------------------------------------------- what users write


def _cells(line: str) -> list[str]:
    """The cells of a Markdown table line, split at the ``|`` that are not escaped."""
    import re

    return re.split(r"(?<!\\)\|", line.strip())[1:-1]


def test_the_report_escapes_names_descriptions_and_errors(tmp_path):
    (tmp_path / "base.toml").write_text('[sim]\nduration = 0.2\n[road]\ntype = "bump"\nstart = 0.1\n')
    (tmp_path / "boom.py").write_text(
        "class Boom:\n"
        "    def __init__(self, params, plant, control_period):\n        pass\n"
        "    def compute(self, t, x, u_prev):\n"
        "        raise ValueError('bad | value\\n<b>bold</b>')\n"
    )
    names = ["two\n# injected heading", "a | b", "<img src=x onerror=alert(1)>"]
    cases = "".join(
        f'[[cases]]\nname = {json.dumps(n)}\n"controller.type" = {json.dumps(c)}\n'
        for n, c in zip(names, ("passive", "skyhook", "boom:Boom"))
    )
    (tmp_path / "sweep.toml").write_text(
        'base = "base.toml"\nkeep = "trajectories"\nname = "<i>sweep</i>"\n'
        'description = "<script>alert(1)</script>\\n## not a heading"\n' + cases
    )
    out = tmp_path / "batch"
    run_batch(load_sweep(tmp_path / "sweep.toml"), out, workers=1, progress=False)
    assert cli_main(["report", str(out)]) == 0
    text = (out / "report.md").read_text()
    for raw in ("<script", "<img", "<b>", "<i>"):
        assert raw not in text, raw
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in text and "# Batch report: &lt;i&gt;sweep&lt;/i&gt;" in text
    assert not any(line.startswith(("# injected", "## not a heading")) for line in text.splitlines())
    lines = text.splitlines()
    tables = 0
    for i, line in enumerate(lines):  # every row of every table has as many cells as its header
        if line.startswith("|") and i + 1 < len(lines) and lines[i + 1].startswith("|---"):
            tables += 1
            width = len(_cells(line))
            j = i + 2
            while j < len(lines) and lines[j].startswith("|"):
                assert len(_cells(lines[j])) == width, lines[j]
                j += 1
    assert tables >= 4
    failed = text.split("## Failed cases")[1].split("\n## ")[0]
    assert "a \\| b" in text and "bad \\| value &lt;b&gt;bold&lt;/b&gt;" in failed


# --------------------------------------------------------------------------------------------- big sweeps


def test_a_big_sweep_resolves_each_class_s_annotations_once_and_shows_a_progress_bar(tmp_path, capsys, monkeypatch):
    """Validating a case builds only what differs from the cases before it: the string annotations of each config
    class are resolved once (they were half the time of a case), and a sweep of 1000 cases or more says how far
    it is. The seconds themselves are benchmarks/sweep_validation.py's."""
    import typing

    from tsfnn import configtools
    from tsfnn.batch.sweep import PROGRESS_MIN_CASES

    (tmp_path / "base.toml").write_text('[sim]\nduration = 0.5\n[road]\ntype = "iso8608"\n')
    (tmp_path / "sweep.toml").write_text(f'base = "base.toml"\nrepeats = {PROGRESS_MIN_CASES}\n')
    calls = []
    real = typing.get_type_hints
    monkeypatch.setattr(typing, "get_type_hints", lambda cls, *a, **k: calls.append(cls) or real(cls, *a, **k))
    configtools._fields_of.cache_clear()
    sweep = load_sweep(tmp_path / "sweep.toml", progress=True)
    assert len(sweep.cases) == PROGRESS_MIN_CASES
    assert len(calls) == len(set(calls)) < 40  # once per class, not once per class per case
    err = capsys.readouterr().err
    assert err.startswith("validating |") and f"{PROGRESS_MIN_CASES}/{PROGRESS_MIN_CASES} cases" in err
    assert load_sweep(tmp_path / "sweep.toml").cases == sweep.cases and not capsys.readouterr().err  # no bar


def test_cases_built_from_shared_sections_are_the_cases_built_alone(tmp_path):
    """The sections the cases of a sweep share are built once and shared; each case must still be exactly what
    validating it alone gives, and the base experiment is left as it was (the overrides copy what they change)."""
    from tsfnn.config import apply_overrides, to_mapping
    from tsfnn.configtools import config_hash

    (tmp_path / "base.toml").write_text(
        '[sim]\nduration = 0.5\n[road]\ntype = "bump"\nstart = 0.1\n[[faults]]\ntime = 0.2\nK_a_factor = 0.5\n'
    )
    (tmp_path / "sweep.toml").write_text(
        'base = "base.toml"\nseeds = [1, 2]\nseed_keys = ["sim.seed"]\n'
        '[grid]\n"road.start" = [0.1, 0.15]\n"faults.0.time" = [0.2, 0.3]\n'
        '[[cases]]\n"controller.type" = "skyhook"\n[[cases]]\n"controller.type" = "passive"\n'
        '[[cases]]\nname = "iso"\n"road.type" = "iso8608"\n"road.seed" = 4\n'
    )
    sweep = load_sweep(tmp_path / "sweep.toml")
    assert len(sweep.cases) == 3 * 4 * 2
    base = to_mapping(experiment_from_mapping(tomllib.loads((tmp_path / "base.toml").read_text())))
    before = json.dumps(base, sort_keys=True)
    for case in sweep.cases:
        alone = experiment_from_mapping(apply_overrides(base, list(case.overrides.items())))
        assert case.config == alone and case.mapping == to_mapping(alone) and case.case_id == config_hash(alone)
        shared = experiment_from_mapping(apply_overrides(base, list(case.overrides.items()), share=True))
        assert shared == alone
    assert json.dumps(base, sort_keys=True) == before


# --------------------------------------------------------------------------------------------- what a folder says


def test_a_case_s_traceback_keeps_the_user_s_frames_named_as_imported(tmp_path):
    """What a case file (a folder one may send) says of a controller that raised: the traceback of a ``reset`` that
    raised holds the controller's frames alone, and the hint of a ``compute`` that raised names where; each file
    named relative to the folder it is imported from: no install path, no tsfnn or library frame, no user name."""
    (tmp_path / "base.toml").write_text('[sim]\nduration = 0.2\n[controller]\ntype = "deep:Deep"\n')
    (tmp_path / "deep.py").write_text(
        "def helper(x):\n"
        "    raise ValueError(f'bad state {x}')\n"
        "\n"
        "class Deep:\n"
        "    def __init__(self, params, plant, control_period):\n"
        "        self.where = params.get('where', 'compute')\n"
        "    def reset(self):\n"
        "        if self.where == 'reset':\n"
        "            helper(0)\n"
        "    def compute(self, t, x, u_prev):\n"
        "        return helper(1)\n"
    )
    (tmp_path / "sweep.toml").write_text(
        'base = "base.toml"\n[[cases]]\nname = "reset"\n"controller.where" = "reset"\n'
        '[[cases]]\nname = "compute"\n"controller.where" = "compute"\n'
    )
    out = tmp_path / "batch"
    assert run_batch(load_sweep(tmp_path / "sweep.toml"), out, workers=1, progress=False).exit_code == 4
    cases = {c["name"]: c for c in (json.loads(p.read_text()) for p in (out / "cases").glob("*.json"))}
    tb = cases["reset"]["traceback"]
    assert tb.startswith("Traceback (most recent call last; ") and " of tsfnn and libraries left out):\n" in tb
    assert 'File "deep.py", line 9, in reset' in tb and 'File "deep.py", line 2, in helper' in tb
    assert tb.count('File "') == 2 and tb.rstrip().endswith("ValueError: bad state 0")
    assert cases["compute"]["error"].endswith("hint: raised at deep.py:2 in helper")
    for text in (tb, cases["compute"]["error"]):
        assert str(tmp_path) not in text and "site-packages" not in text and "tsfnn/" not in text


def test_a_traceback_without_user_frames_keeps_where_it_was_raised():
    from tsfnn.batch.worker import user_traceback

    try:
        json.loads("{")
    except ValueError as err:
        tb = user_traceback(err.with_traceback(err.__traceback__.tb_next))  # the frames of json alone
    assert tb.count('File "') == 1 and 'File "json/decoder.py"' in tb and tb.rstrip().endswith("(char 1)")


def test_frozen_import_machinery_frames_are_left_out_of_a_case_s_traceback(tmp_path):
    """A reset that imports a module of the experiment's folder which raises: the traceback holds the user's two
    files alone, each relative to the experiment's folder (``<pkg>/sky.py``, ``<pkg>/broken.py``), none of the
    frozen ``importlib._bootstrap`` frames between them, no path of the machine."""
    pkg = f"laws_{uuid.uuid4().hex[:8]}"
    (tmp_path / pkg).mkdir()
    (tmp_path / pkg / "__init__.py").write_text("")
    (tmp_path / pkg / "broken.py").write_text("raise RuntimeError('broken at import')\n")
    (tmp_path / pkg / "sky.py").write_text(
        "import importlib\n"
        "\n"
        "class Ctl:\n"
        "    def __init__(self, params, plant, control_period):\n"
        "        pass\n"
        "    def reset(self):\n"
        f"        importlib.import_module('{pkg}.broken')\n"
        "    def compute(self, t, x, u_prev):\n"
        "        return 0.0\n"
    )
    (tmp_path / "base.toml").write_text(f'[sim]\nduration = 0.05\n[controller]\ntype = "{pkg}.sky:Ctl"\n')
    (tmp_path / "sweep.toml").write_text('base = "base.toml"\n[[cases]]\nname = "raises"\n')
    out = tmp_path / "batch"
    assert run_batch(load_sweep(tmp_path / "sweep.toml"), out, workers=1, progress=False).exit_code == 4
    (case,) = (json.loads(p.read_text()) for p in (out / "cases").glob("*.json"))
    tb = case["traceback"]
    assert "<frozen" not in tb and tb.count('File "') == 2, tb
    assert f'File "{pkg}/sky.py", line 7, in reset' in tb and f'File "{pkg}/broken.py", line 1, in <module>' in tb
    assert str(tmp_path) not in tb and tb.rstrip().endswith("RuntimeError: broken at import")


# --------------------------------------------------------------------------------------------- paths of a folder

LAW = """\
class Ctl:
    def __init__(self, params, plant, control_period):
        self.gain = float(params.get("gain", 1000.0))

    def compute(self, t, x, u_prev):
        return -self.gain * x[1]
"""


def _tsfnn(*args, cwd, env=None):
    """The command line in a process of its own: no module a test imported is in it."""
    import subprocess

    base = {k: v for k, v in os.environ.items() if k != "TSFNN_HOST"}
    env = {**base, "PYTHONPATH": str(Path(__file__).resolve().parents[1]), **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", "tsfnn.cli", *map(str, args)], capture_output=True, text=True, cwd=cwd, env=env
    )


def _study(folder):
    """An experiment folder: exp.toml naming the controller ``<pkg>.law:Ctl`` of its package ``<pkg>/``."""
    pkg = f"laws_{uuid.uuid4().hex[:8]}"
    (folder / pkg).mkdir(parents=True)
    (folder / pkg / "__init__.py").write_text("")
    (folder / pkg / "law.py").write_text(LAW)
    (folder / "exp.toml").write_text(f'[sim]\nduration = 0.05\n[controller]\ntype = "{pkg}.law:Ctl"\n')
    return pkg


def test_shareable_makes_a_controller_file_under_the_experiment_relative_and_back(monkeypatch):
    from tsfnn.provenance import recorded_module, shareable

    monkeypatch.delenv("TSFNN_HOST", raising=False)
    prov = {"host": "h", "controller_module": "/p/study/pkg/law.py", "controller_sha256": "ab"}
    shared = shareable(prov, "/p/study", "/p/study/runs/a")
    assert shared == {**prov, "controller_module": "pkg/law.py", "experiment_dir": "../.."}
    assert recorded_module(shared, "/q/moved/study/runs/a") == "/q/moved/study/pkg/law.py"
    assert recorded_module(shared, None) is None  # relative, and no folder to read it from
    assert shareable(prov, "/p/study", "/p/study") == {**prov, "controller_module": "pkg/law.py", "experiment_dir": "."}
    # a module or a folder outside the experiment's folder: the absolute path, as it was
    assert shareable(prov, "/p/other", "/p/other/runs/a") == prov
    assert shareable(prov, "/p/study", "/tmp/out") == prov
    assert recorded_module(prov, "/anywhere") == "/p/study/pkg/law.py"
    assert shareable({"host": "h"}, "/p/study", "/p/study/out") == {"host": "h"} and shareable(None, "/p", "/p") is None
    monkeypatch.setenv("TSFNN_HOST", "lab")  # the name a written folder records instead of the machine's
    assert shareable(prov, "/p/other", "/p/other/a") == {**prov, "host": "lab"}
    assert shareable({"tsfnn": "1"}, None, "/p") == {"tsfnn": "1"}  # no host recorded: none added
    monkeypatch.setenv("TSFNN_HOST", "")
    assert shareable(prov, "/p/other", "/p/other/a") == prov


def test_a_moved_study_s_run_folders_re_run_and_compare_with_trust(tmp_path):
    """Run folders under the experiment's folder record its controller file relative to it; the whole folder moved
    elsewhere (the old path gone), a run re-runs to the same trajectory and ``compare --trust`` imports the module
    from where it now is; the files name no path of the machine."""
    import pyarrow.parquet as pq

    study, elsewhere = tmp_path / "study", tmp_path / "elsewhere"
    pkg = _study(study)
    elsewhere.mkdir()
    for name, gain in (("a", 1000.0), ("b", 2000.0)):
        r = _tsfnn(
            "run", study / "exp.toml", "--out", study / "runs" / name, "--set", f"controller.gain={gain}",
            "--no-record", "--no-figures", "--quiet", cwd=elsewhere,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
    text = (study / "runs" / "a" / "config.resolved.toml").read_text()
    prov = tomllib.loads(text)["provenance"]
    assert prov["controller_module"] == f"{pkg}/law.py" and prov["experiment_dir"] == "../.."
    assert str(tmp_path) not in text and prov["host"] == socket.gethostname()  # no TSFNN_HOST: the machine's name
    moved = tmp_path / "moved" / "study"
    shutil.move(study, moved)
    runs = moved / "runs"
    r = _tsfnn("run", runs / "a" / "config.resolved.toml", "--out", tmp_path / "again", "--no-record",
               "--no-figures", "--quiet", cwd=elsewhere)  # fmt: skip
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr
    u = [pq.read_table(d / "trajectory.parquet").column("u").to_numpy() for d in (runs / "a", tmp_path / "again")]
    assert (u[0] == u[1]).all() and abs(u[0]).max() > 0
    r = _tsfnn("compare", runs / "a", runs / "b", "--trust", "--out", tmp_path / "c.rrd", cwd=elsewhere)
    assert r.returncode == 0 and (tmp_path / "c.rrd").is_file(), r.stderr


def test_a_moved_study_s_batch_reports_with_trust_and_resumes_checking_its_module(tmp_path):
    """A batch folder under the sweep's folder: its case files record the controller file relative to that folder,
    sweep.resolved.toml the sweep and its base experiment, each the host TSFNN_HOST names; moved elsewhere (the old
    path gone), ``report --trust`` imports the module from where it now is, ``--resume`` finds nothing changed, and
    after an edit of the module refuses naming the file as recorded, no path of the machine."""
    study, elsewhere = tmp_path / "study", tmp_path / "elsewhere"
    pkg = _study(study)
    elsewhere.mkdir()
    (study / "sweep.toml").write_text(
        'base = "exp.toml"\nkeep = "trajectories"\n[grid]\n"controller.gain" = [1e3, 2e3]\n'
    )
    batch = ("batch", study / "sweep.toml", "--out", study / "out", "--workers", "1", "--quiet")
    r = _tsfnn(*batch, cwd=elsewhere, env={"TSFNN_HOST": "lab"})
    assert r.returncode == 0, r.stderr
    for f in (study / "out" / "cases").glob("*.json"):
        text = f.read_text()
        prov = json.loads(text)["provenance"]
        assert prov["controller_module"] == f"{pkg}/law.py" and prov["experiment_dir"] == "../..", prov
        assert str(tmp_path) not in text and prov["host"] == "lab"
    resolved = tomllib.loads((study / "out" / "sweep.resolved.toml").read_text())
    assert {k: resolved["sweep"][k] for k in ("file", "base", "dir")} == {
        "file": "sweep.toml",
        "base": "exp.toml",
        "dir": "..",
    }
    assert str(tmp_path) not in (study / "out" / "sweep.resolved.toml").read_text()
    assert resolved["provenance"]["host"] == "lab"
    moved = tmp_path / "moved" / "study"
    shutil.move(study, moved)
    r = _tsfnn("report", moved / "out", "--trust", cwd=elsewhere)
    assert r.returncode == 0, r.stderr
    assert "- base experiment: `exp.toml`" in (moved / "out" / "report.md").read_text()
    resume = ("batch", moved / "sweep.toml", "--out", moved / "out", "--resume", "--workers", "1", "--quiet")
    r = _tsfnn(*resume, cwd=elsewhere)
    assert r.returncode == 0 and not r.stderr.strip(), r.stderr
    law = moved / pkg / "law.py"
    law.write_text(law.read_text() + "# edited\n")
    r = _tsfnn(*resume, cwd=elsewhere)
    assert r.returncode == 2 and f"--resume: {pkg}/law.py changed since case" in r.stderr, r.stderr
    assert str(tmp_path) not in r.stderr
