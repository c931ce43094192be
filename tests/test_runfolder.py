"""A run folder a user can trust: one run per folder, whole or nothing, re-runnable, self-describing."""

import json
import re
import tomllib
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from tsfnn import __version__, runfolder
from tsfnn.cli import main
from tsfnn.config import (
    ConfigError,
    config_hash,
    dumps_toml,
    experiment_from_mapping,
    load_experiment,
    to_mapping,
    unreached_events,
)
from tsfnn.sim import COLUMNS
from tsfnn.tablemeta import TRAJECTORY_UNITS, read_table_metadata

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "experiments" / "paper.toml"
QUICK = ["--no-record", "--no-figures", "--quiet"]


def run(capsys, *args):
    """``tsfnn run`` in this process: (exit code, stderr lines)."""
    code = main(["run", *map(str, args)])
    return code, capsys.readouterr().err.strip().splitlines()


def paper(out, *sets, extra=QUICK):
    args = [PAPER, "--out", out]
    for s in sets:
        args += ["--set", s]
    return [*args, *extra]


# --------------------------------------------------------------------------------------------- 1. one run a folder


def test_a_used_run_folder_is_refused_and_overwrite_replaces_it_whole(tmp_path, capsys):
    out = tmp_path / "paper2"
    code, _ = run(capsys, *paper(out, "sim.duration=0.2", extra=["--no-record", "--quiet"]))
    assert code == 0
    (out / "recording.rrd").write_bytes(b"RRF2 an earlier recording")
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert Path("figures/identification.png") in before  # the T-S FNN's figure

    code, err = run(capsys, *paper(out, "sim.duration=0.2", "controller.type=passive", extra=["--no-record"]))
    assert code == 2 and len(err) == 1 and "--overwrite" in err[0], err
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before  # nothing touched

    code, err = run(capsys, *paper(out, "sim.duration=0.2", "controller.type=passive", extra=[*QUICK, "--overwrite"]))
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == [
        "config.resolved.toml",
        "metrics.json",
        "run.json",
        "trajectory.parquet",
    ]
    assert tomllib.loads((out / "config.resolved.toml").read_text())["controller"]["type"] == "passive"
    assert [p.name for p in tmp_path.iterdir()] == ["paper2"]  # no staging or old folder left beside it


def test_overwrite_replaces_only_a_run_folder_and_an_empty_folder_is_fine(tmp_path, capsys):
    other = tmp_path / "notes"
    other.mkdir()
    (other / "thesis.tex").write_text("mine")
    code, err = run(capsys, *paper(other, "sim.duration=0.1", extra=[*QUICK, "--overwrite"]))
    assert code == 2 and len(err) == 1 and "not a run folder" in err[0]
    assert [p.name for p in other.iterdir()] == ["thesis.tex"]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run(capsys, *paper(empty, "sim.duration=0.1"))[0] == 0
    assert (empty / "run.json").is_file()


def test_a_run_folder_and_a_batch_folder_never_share_a_folder(tmp_path, capsys):
    """A batch into a run folder is refused (a later --overwrite of the run would delete the batch), and a run
    folder that holds a batch's results is not overwritten."""
    from tsfnn.batch import load_sweep, run_batch

    out = tmp_path / "run"
    assert run(capsys, *paper(out, "sim.duration=0.1", "controller.type=passive"))[0] == 0
    (tmp_path / "sweep.toml").write_text(f'base = "{PAPER.as_posix()}"\n[set]\n"sim.duration" = 0.1\n')
    before = sorted(p.name for p in out.iterdir())
    with pytest.raises(ConfigError, match=r"is a run folder \(it holds run.json\)") as err:
        run_batch(load_sweep(tmp_path / "sweep.toml"), out, progress=False)
    assert err.value.key == "--out" and sorted(p.name for p in out.iterdir()) == before
    (out / "cases").mkdir()  # as a batch of an earlier tsfnn would have left it
    (out / "sweep.resolved.toml").write_text("")
    code, lines = run(capsys, *paper(out, "sim.duration=0.1", extra=[*QUICK, "--overwrite"]))
    assert code == 2 and len(lines) == 1 and "holds a batch's results" in lines[0], lines
    assert (out / "cases").is_dir() and (out / "run.json").is_file()


def test_the_old_run_stays_whole_until_the_new_one_is(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    assert run(capsys, *paper(out, "sim.duration=0.1"))[0] == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(runfolder, "atomic_write_text", broken)  # metrics.json fails after trajectory.parquet
    with pytest.raises(OSError, match="disk full"):
        main(["run", *map(str, paper(out, "sim.duration=0.2", extra=[*QUICK, "--overwrite"]))])
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


KILLED_WRITER = """
import sys, time
from tsfnn import runfolder
from tsfnn.config import load_experiment
from tsfnn.sim import simulate

def stuck(traj, config, out, **kw):
    (out / "trajectory.parquet").write_bytes(b"half")
    print("staged", flush=True)
    time.sleep(60)

runfolder._write_files = stuck
cfg = load_experiment(sys.argv[1], ["sim.duration=0.05"])
runfolder.write_run(simulate(cfg), cfg, sys.argv[2], record=False, figures=False, overwrite=True)
"""


def test_a_killed_writer_leaves_nothing_that_the_next_run_keeps(tmp_path, capsys):
    """SIGKILL while the run folder is staged: the hidden stage stays (nothing can clean up after a SIGKILL), and
    the next write into the same folder removes it (its process is gone); a live writer's stage is left alone."""
    import os
    import signal
    import subprocess
    import sys

    out = tmp_path / "run"
    assert run(capsys, *paper(out, "sim.duration=0.1"))[0] == 0  # an earlier run: the writer replaces it
    proc = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(PAPER), str(out)], stdout=subprocess.PIPE)
    assert proc.stdout.readline().strip() == b"staged"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    stale = [p.name for p in tmp_path.iterdir() if p.name.startswith(".run.new-")]
    assert len(stale) == 1 and stale[0].startswith(f".run.new-{proc.pid}-")
    live = tmp_path / f".run.new-{os.getppid()}-elsewhere"  # another process's (still running) stage: kept
    live.mkdir()
    assert run(capsys, *paper(out, "sim.duration=0.1", extra=[*QUICK, "--overwrite"]))[0] == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["run", live.name])
    assert (out / "run.json").is_file()


# --------------------------------------------------------------------------------------------- 2. no traceback


def test_a_slow_physics_rate_runs_and_computes_every_metric(tmp_path, capsys):
    # Was: ValueError: the bilinear Wk needs fs_hz > 200 Hz, and trajectory.parquet without metrics.json.
    out = tmp_path / "slow"
    sets = ("sim.dt=0.01", "sim.control_period=0.01", "sim.integrator=Euler", "controller.type=passive")
    code, err = run(capsys, *paper(out, *sets, "sim.duration=2"))
    assert code == 0, err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["ddzs_wk_rms_mps2"] > 0
    assert json.loads((out / "run.json").read_text())["status"] == "ok"


def test_a_failure_while_writing_leaves_no_folder(tmp_path, capsys, monkeypatch):
    def broken(traj, config, **kwargs):
        raise RuntimeError("a bug in a metric")

    monkeypatch.setattr(runfolder, "compute_metrics", broken)
    out = tmp_path / "half"
    with pytest.raises(RuntimeError):
        main(["run", *map(str, paper(out, "sim.duration=0.1"))])
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------------------------- 3. re-runnable


def test_the_resolved_config_runs_again_to_the_same_trajectory(tmp_path, capsys):
    first, second = tmp_path / "first", tmp_path / "second"
    sets = ("sim.duration=0.5", "faults.0.time=0.2", "road.segments.0.start=0.1", "sensors.noise_std=[1e-4,0,0,0]")
    assert run(capsys, *paper(first, *sets))[0] == 0
    code, err = run(capsys, first / "config.resolved.toml", "--out", second, *QUICK)
    assert code == 0, err
    a, b = pq.read_table(first / "trajectory.parquet"), pq.read_table(second / "trajectory.parquet")
    assert a.column_names == b.column_names
    for name in a.column_names:
        assert np.array_equal(a[name].to_numpy(), b[name].to_numpy()), name  # bit for bit (NaN-free columns)
    assert (first / "metrics.json").read_text() == (second / "metrics.json").read_text()


def test_provenance_is_ignored_on_input():
    data = tomllib.loads(dumps_toml({**to_mapping(load_experiment(PAPER)), "provenance": {"tsfnn": "0.0.0"}}))
    assert experiment_from_mapping(data) == load_experiment(PAPER)


@pytest.mark.parametrize(
    "road, keys",
    [
        ({"type": "flat"}, {"type"}),
        ({"type": "bump", "start": 1.0}, {"type", "height", "start", "speed", "length", "track"}),
        ({"type": "sine", "end": 3.0}, {"type", "amplitude", "frequency", "start", "speed", "end", "track"}),
        (
            {"type": "iso8608"},
            {"type", "road_class", "seed", "n_harmonics", "taper", "start", "speed", "right_track"},
        ),
    ],
)
def test_resolved_road_tables_hold_only_the_keys_their_type_uses(road, keys):
    resolved = tomllib.loads(dumps_toml(to_mapping(experiment_from_mapping({"road": road}))))["road"]
    assert set(resolved) == keys
    seq = to_mapping(load_experiment(PAPER))["road"]
    assert set(seq) == {"type", "speed", "segments"} and "amplitude" not in seq["segments"][0]


def test_toml_output_is_valid_for_any_key():
    # The hand-written writer wrote the bare key é (invalid TOML).
    data = {"case": {"é": 1.5, "a b": [1, 2], "ok": {"x": float("inf")}}, "none": None}
    assert tomllib.loads(dumps_toml(data, header="# h")) == {
        "case": {"é": 1.5, "a b": [1, 2], "ok": {"x": float("inf")}}
    }


# --------------------------------------------------------------------------------------------- 4. what is measured


def test_a_duration_that_cuts_off_events_warns_in_one_line_and_lists_none_past_the_end(tmp_path, capsys):
    out = tmp_path / "short"
    code, err = run(capsys, *paper(out, "sim.duration=5", "controller.type=passive"))
    assert code == 0
    warnings = [line for line in err if "warning" in line]
    assert len(warnings) == 1, err
    for what in ("bump", "pothole", "faults.0"):
        assert what in warnings[0]
    assert json.loads((out / "run.json").read_text())["events"] == []
    assert unreached_events(load_experiment(PAPER)) == []


@pytest.mark.parametrize("time_s, applied", [(0.0095, True), (0.0098, False)])
def test_a_fault_after_the_last_row_is_neither_listed_nor_applied_and_warned_of(time_s, applied):
    """0.01 s at 0.5 ms: the last row is at 0.0095 s. A fault at 0.0098 s would act from row 20, which is not run."""
    from tsfnn.sim import simulate

    cfg = load_experiment(PAPER, ["sim.duration=0.01", "controller.type=passive", f"faults.0.time={time_s}"])
    traj = simulate(cfg)
    assert (traj["K_a"][-1] == 50 * cfg.plant.K_a) == applied
    assert any(label.startswith("fault") for _, label in traj.events) == applied
    assert ("faults.0 at 0.0098 s" in unreached_events(cfg)) != applied  # beside the road features at 10 s


@pytest.mark.parametrize("sweep", ["sweep_iso.toml", "compare_iso.toml", "sweep_seeds.toml"])
def test_the_iso_sweeps_start_at_rest(sweep):
    from tsfnn.batch import load_sweep

    cases = load_sweep(ROOT / "experiments" / sweep).cases
    assert cases and all(c.config.sim.initial_state == (0.0, 0.0, 0.0, 0.0) for c in cases)


# --------------------------------------------------------------------------------------------- 6. self-describing


def test_trajectory_parquet_carries_units_label_controller_and_config_hash(tmp_path, capsys):
    out = tmp_path / "labelled"
    assert run(capsys, *paper(out, "sim.duration=0.1", "controller.type=skyhook"))[0] == 0
    units, meta = read_table_metadata(out / "trajectory.parquet")
    assert units == {c: TRAJECTORY_UNITS[c] for c in COLUMNS}
    assert units["ddz_s"] == "m/s^2" and units["C_t"] == "N s/m"
    config = load_experiment(out / "config.resolved.toml")
    assert meta == {
        "tsfnn": __version__,
        "label": "labelled",
        "controller": "skyhook",
        "config_hash": config_hash(config),
    }
    table = pq.read_table(out / "trajectory.parquet")  # read as before: the same columns and values
    assert table.column_names == list(COLUMNS) and table.num_rows == 200


def test_pandas_and_polars_read_the_annotated_files(tmp_path, capsys):
    out = tmp_path / "frames"
    assert run(capsys, *paper(out, "sim.duration=0.1"))[0] == 0
    for name in ("pandas", "polars"):
        lib = pytest.importorskip(name)
        for file in ("trajectory.parquet", "signals.parquet"):
            expected = pq.read_table(out / file)
            frame = lib.read_parquet(out / file)
            assert list(frame.columns) == expected.column_names
            for col in expected.column_names:
                assert np.array_equal(np.asarray(frame[col]), expected[col].to_numpy()), (name, file, col)
        assert list(lib.read_parquet(out / "trajectory.parquet").columns) == list(COLUMNS)


def test_version_help_texts_and_exit_codes(capsys):
    with pytest.raises(SystemExit) as ex:
        main(["--version"])
    assert ex.value.code == 0 and capsys.readouterr().out.strip() == f"tsfnn {__version__}"
    from tsfnn.cli import _parser

    parser = _parser()
    subparsers = next(a for a in parser._actions if a.dest == "command").choices
    for name, sub in [("tsfnn", parser), *subparsers.items()]:
        for action in sub._actions:
            assert action.help, f"{name} {action.option_strings or action.dest} has no help"
    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    for code in ("0 success", "2 invalid input", "3 the simulation diverged", "4 some cases", "130 interrupted"):
        assert code in text


def test_nothing_in_the_repository_links_outside_it():
    tracked = [p for p in ROOT.rglob("*") if p.suffix in {".md", ".py", ".toml"} and ".venv" not in p.parts]
    pattern = re.compile(r"\.\./shared|/work/shared|shared/paper|\bDESIGN\.md|\bSTYLE\.md")
    offenders = [str(p.relative_to(ROOT)) for p in tracked if pattern.search(p.read_text(errors="ignore"))]
    assert offenders == [str(Path(__file__).relative_to(ROOT))]  # this test's own pattern


def test_readme_states_the_first_run_compile_and_the_sign_of_u():
    text = " ".join((ROOT / "README.md").read_text().split())
    assert "u > 0 pushes the chassis up and the wheel down" in text
    assert re.search(r"first run .{0,200}compil", text, re.IGNORECASE)
    assert "docs/design.md" in text


@pytest.mark.parametrize(
    "values, kind",
    [
        (["a", None, "ünï", ""], "string"),
        ([1.5, None, -2.0], "float64"),
        ([1, 2, None], "float64"),
        ([None, None], "string"),
        ([1.5, None, 3], None),
        ([3, None, -4], None),
        ([True, False, None], None),
        (["x", None, "yz"], None),
        ([None, None], None),
    ],
)
def test_arrow_columns_from_buffers_equal_pa_array(values, kind):
    import pyarrow as pa

    from tsfnn.tablemeta import column

    typ = {"string": pa.string(), "float64": pa.float64(), None: None}[kind]
    expected = pa.array(values, type=typ)
    if expected.type == pa.null():
        expected = pa.array(values, type=pa.string())
    got = column(values, kind)
    got.validate(full=True)
    assert got.type == expected.type and got.equals(expected)


def test_arrow_column_of_mixed_types_is_left_to_the_caller():
    from tsfnn.tablemeta import column

    assert column([1, "a"]) is None and column([True, 1]) is None
