"""Folders someone sent and inputs at the edge: report, compare and view read a folder as data and import nothing it
names without --trust; inputs that pass validation end in one line, never a traceback; the report escapes what
users write; a shared folder's provenance and tracebacks say no more than they need."""

from __future__ import annotations

import json
import shutil
import stat
import sys
import tomllib
import uuid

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
