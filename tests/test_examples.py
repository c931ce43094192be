"""The examples run as their READMEs say, and give the output they show."""

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

ROOT = Path(__file__).resolve().parents[1]
GROUNDHOOK = ROOT / "examples" / "groundhook"


def _cli(*args):
    r = subprocess.run(
        [sys.executable, "-m", "tsfnn.cli", *map(str, args)], capture_output=True, text=True, cwd=ROOT, timeout=600
    )
    assert r.returncode == 0, r.stderr
    return r


def summary(results: Path) -> str:
    """The expected-output table of examples/groundhook/README.md, from a batch's results.parquet."""
    rows = pq.read_table(results).to_pylist()
    lines = [
        "| controller | class | Wk RMS (m/s^2) | travel RMS (mm) | tire load ratio (1) | peak abs(u) (N) |",
        "|---|---|---|---|---|---|",
    ]
    for name in ("passive", "skyhook", "groundhook"):
        for cls in ("B", "C", "D"):
            sel = [r for r in rows if r["name"] == name and r["road.road_class"] == cls and r["status"] == "ok"]
            assert len(sel) == 2, (name, cls)

            def m(key, scale=1.0):
                return f"{np.mean([r[key] for r in sel]) * scale:.3g}"

            lines.append(
                f"| {name} | {cls} | {m('ddzs_wk_rms_mps2')} | {m('travel_rms_m', 1e3)} | "
                f"{m('tire_load_dyn_ratio')} | {m('u_peak_N')} |"
            )
    return "\n".join(lines)


def test_the_groundhook_sweep_gives_the_readme_table_and_its_report(tmp_path):
    out = tmp_path / "sweep"
    _cli("batch", GROUNDHOOK / "sweep.toml", "--out", out, "--workers", "2", "--quiet")
    _cli("report", out)
    readme = (GROUNDHOOK / "README.md").read_text()
    expected = re.search(r"<!-- expected:.*?-->\n(.*?)\n<!-- end expected -->", readme, re.S).group(1)
    assert summary(out / "results.parquet") == expected
    report = (out / "report.md").read_text()
    assert "groundhook" in report and "skyhook" in report and "passive" in report


def test_the_groundhook_experiment_runs_from_another_folder(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run(
        [sys.executable, "-m", "tsfnn.cli", "run", GROUNDHOOK / "groundhook.toml", "--out", out, "--no-record"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    assert (out / "figures" / "fig7a_control_force.png").is_file() and (out / "signals.parquet").is_file()


def test_the_table_scripts_refuse_a_folder_that_is_not_their_batch_in_one_line(tmp_path):
    """experiments/*_table(s).py and robustness.py's tables on a missing folder and on another sweep's batch."""
    from tsfnn.batch import load_sweep, run_batch

    (tmp_path / "s.toml").write_text(
        f'base = "{(ROOT / "experiments" / "paper.toml").as_posix()}"\n[set]\n"sim.duration" = 0.2\n'
        '[[cases]]\nname = "x"\n"controller.type" = "passive"\n'
    )
    other = tmp_path / "other"
    run_batch(load_sweep(tmp_path / "s.toml"), other, workers=1, progress=False)
    for script, *args in (
        ("full_car_table.py",),
        ("full_car_nonideal_table.py",),
        ("fidelity_tables.py",),
        ("robustness.py", "--seeds-table"),
        ("robustness.py", "--mismatch-table"),
    ):
        for folder, words in ((tmp_path / "nope", "not a batch folder"), (other, "not a batch of experiments/")):
            r = subprocess.run(
                [sys.executable, str(ROOT / "experiments" / script), *args, str(folder)],
                capture_output=True,
                text=True,
                cwd=tmp_path,
                timeout=120,
            )
            lines = r.stderr.strip().splitlines()
            assert r.returncode == 2 and len(lines) == 1 and words in lines[0], (script, args, r.stderr)


FMU = ROOT / "examples" / "fmu"


def fmu_summary(results: Path) -> str:
    """The expected-output table of examples/fmu/README.md, from a batch's results.parquet."""
    rows = pq.read_table(results).to_pylist()
    lines = [
        "| controller | class | c_sky (N s/m) | Wk RMS (m/s^2) | travel RMS (mm) | peak abs(u) (N) |",
        "|---|---|---|---|---|---|",
    ]
    for name, key in (("fmu", "controller.parameters.c_sky"), ("skyhook", "controller.c_sky")):
        for cls in ("B", "C"):
            for c in (4000.0, 8000.0):
                (r,) = [r for r in rows if r["name"] == name and r["road.road_class"] == cls and r[key] == c]
                assert r["status"] == "ok", r["error"]
                lines.append(
                    f"| {name} | {cls} | {c:g} | {r['ddzs_wk_rms_mps2']:.3g} | {r['travel_rms_m'] * 1e3:.3g} | "
                    f"{r['u_peak_N']:.3g} |"
                )
    return "\n".join(lines)


def test_the_fmu_example_builds_runs_and_its_sweep_gives_the_readme_table(tmp_path):
    """As examples/fmu/README.md says, in a copy of the folder: build the FMU, run the experiment, the sweep and
    its report; the FMU's metrics are the built-in skyhook's."""
    pytest.importorskip("fmpy")
    if shutil.which("cc") is None:
        pytest.skip("no C compiler 'cc' on PATH: the example builds its FMU from C")
    folder = tmp_path / "fmu"
    shutil.copytree(FMU, folder, ignore=shutil.ignore_patterns("*.fmu", "__pycache__"))
    r = subprocess.run([sys.executable, folder / "build.py"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and (folder / "skyhook.fmu").is_file(), r.stderr
    _cli("run", folder / "skyhook_fmu.toml", "--out", tmp_path / "run", "--no-record", "--no-figures", "--quiet")
    assert pq.read_table(tmp_path / "run" / "signals.parquet").column_names == ["t", "body_speed"]
    out = tmp_path / "sweep"
    _cli("batch", folder / "sweep.toml", "--out", out, "--workers", "2", "--quiet")
    _cli("report", out)
    rows = pq.read_table(out / "results.parquet").to_pylist()
    metrics = [k for k, v in rows[0].items() if k.endswith(("_m", "_N", "_mps2", "_ratio")) and v is not None]
    for r in (r for r in rows if r["name"] == "fmu"):
        (twin,) = [s for s in rows if s["name"] == "skyhook" and s["road.road_class"] == r["road.road_class"]
                   and s["controller.c_sky"] == r["controller.parameters.c_sky"]]  # fmt: skip
        for m in metrics:
            assert r[m] == pytest.approx(twin[m], rel=1e-9, abs=1e-12), m
    readme = (FMU / "README.md").read_text()
    expected = re.search(r"<!-- expected:.*?-->\n(.*?)\n<!-- end expected -->", readme, re.S).group(1)
    assert fmu_summary(out / "results.parquet") == expected
    # its claims, judged on this batch (tsfnn check --from): each holds on its 2 pairs
    _cli("check", folder / "claims.toml", "--out", tmp_path / "claims", "--from", out, "--quiet")
    verdicts = json.loads((tmp_path / "claims" / "verdicts.json").read_text())
    assert {c["id"]: (c["verdict"], c["pairs"]) for c in verdicts["claims"]} == {
        "fmu-is-skyhook-4000": ("holds", 2),
        "fmu-is-skyhook-8000": ("holds", 2),
        "double-gain-comfort": ("holds", 2),
    }
