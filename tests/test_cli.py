"""The command line and the run-folder contract."""

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from tsfnn.sim import COLUMNS

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "experiments" / "paper.toml"


def tsfnn(*args, cwd=ROOT):
    return subprocess.run(
        [sys.executable, "-m", "tsfnn.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=600
    )


def test_run_writes_the_run_folder(tmp_path):
    out = tmp_path / "run"
    r = tsfnn(
        "run",
        str(PAPER),
        "--out",
        str(out),
        "--set",
        "sim.duration=1.0",
        "--set",
        "controller.type=passive",
        "--no-record",
        "--no-figures",
        "--quiet",
    )
    assert r.returncode == 0, r.stderr
    table = pq.read_table(out / "trajectory.parquet")
    assert table.column_names == list(COLUMNS)
    assert table.num_rows == 2000
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("zs_rms_m", "zs_peak_m", "zu_rms_m", "ddzs_rms_mps2", "travel_peak_m", "fz_dev_peak_N", "u_peak_N"):
        assert np.isfinite(metrics[key]), key
    resolved = tomllib.loads((out / "config.resolved.toml").read_text())
    assert resolved["sim"]["duration"] == 1.0
    assert resolved["controller"]["type"] == "passive"
    assert resolved["provenance"]["mujoco"] and resolved["provenance"]["seed"] == 0
    assert not (out / "recording.rrd").exists() and not (out / "figures").exists()


def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path):
    out = tmp_path / "never"
    for args in (["--set", "plant.m_s=-1"], ["--set", "sim.dtt=1"], ["--set", "faults.0.K_a_factor=abc"]):
        r = tsfnn("run", str(PAPER), "--out", str(out), *args)
        assert r.returncode == 2, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
    r = tsfnn("run", str(tmp_path / "missing.toml"), "--out", str(out))
    assert r.returncode == 2 and "file not found" in r.stderr
    r = tsfnn("run", str(PAPER), "--oot", str(out))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_a_design_that_fails_for_extreme_parameters_is_one_line_exit_2(tmp_path):
    """Valid values whose numerical design fails (LQR's weights overflow; H-infinity's eigenvalues do not converge)."""
    out = tmp_path / "never"
    for sets, words in (
        (["controller.type=lqr", "controller.a_max=1e-200"], "controller: 'lqr': the design failed"),
        (["controller.type=hinf", "controller.road_weight=1e-300"], "controller: 'hinf': the design failed"),
    ):
        r = tsfnn("run", str(PAPER), "--out", str(out), "--quiet", *(a for k in sets for a in ("--set", k)))
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and words in lines[0], r.stderr
    assert not out.exists()


def test_divergence_exits_3_names_the_time_and_keeps_the_rows(tmp_path):
    out = tmp_path / "div"
    r = tsfnn(
        "run",
        str(PAPER),
        "--out",
        str(out),
        "--set",
        "controller.type=passive",
        "--set",
        'sim.integrator="Euler"',
        "--set",
        "faults.0.K_t_factor=20000",
        "--set",
        "sim.duration=11",
        "--no-record",
        "--no-figures",
        "--quiet",
    )
    assert r.returncode == 3, r.stderr
    assert "diverged at t = 10.0" in r.stderr and "z_s =" in r.stderr
    table = pq.read_table(out / "trajectory.parquet")
    assert 20100 <= table.num_rows < 22000
    assert json.loads((out / "run.json").read_text())["status"] == "diverged"


def test_mujocos_own_warning_output_stays_out_of_the_users_folder_and_output(tmp_path):
    """MuJoCo would print its warning on stdout and append it to MUJOCO_LOG.TXT in the working directory; tsfnn
    reports it itself (the divergence's message, run.json), for a run and for a batch's cases."""
    bad = tmp_path / "bad.toml"
    bad.write_text(
        '[sim]\nduration = 0.5\ndivergence_limit = 1e300\n[controller]\ntype = "passive"\n'
        "[[faults]]\ntime = 0.1\nK_t_factor = 1e15\n"  # MuJoCo's acceleration check fires: mjWARN_BADQACC
    )
    r = tsfnn("run", str(bad), "--out", str(tmp_path / "run"), "--no-record", "--no-figures", "--quiet", cwd=tmp_path)
    assert r.returncode == 3 and "mjWARN_BADQACC" in r.stderr, r.stderr
    assert "WARNING" not in r.stdout + r.stderr, r.stdout + r.stderr
    assert json.loads((tmp_path / "run" / "run.json").read_text())["mujoco_warnings"] == {"mjWARN_BADQACC": 1}
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(f'base = "{bad.as_posix()}"\nseeds = [0, 1]\nseed_keys = ["sim.seed"]\n')
    r = tsfnn("batch", str(sweep), "--out", str(tmp_path / "batch"), "--workers", "1", "--quiet", cwd=tmp_path)
    assert r.returncode == 4 and "WARNING" not in r.stdout + r.stderr, r.stdout + r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml", "batch", "run", "sweep.toml"]


def test_non_ideal_plant_extends_the_columns_after_the_contract(tmp_path):
    out = tmp_path / "meas"
    r = tsfnn(
        "run",
        str(PAPER),
        "--out",
        str(out),
        "--set",
        "sim.duration=0.2",
        "--set",
        "controller.type=skyhook",
        "--set",
        "sensors.noise_std=[0.001, 0.01, 0.001, 0.01]",
        "--no-record",
        "--no-figures",
        "--quiet",
    )
    assert r.returncode == 0, r.stderr
    names = pq.read_table(out / "trajectory.parquet").column_names
    assert names[: len(COLUMNS)] == list(COLUMNS)
    assert names[len(COLUMNS) :] == ["z_s_meas", "dz_s_meas", "z_u_meas", "dz_u_meas"]


def test_run_summary_names_a_vehicles_comfort_metrics(tmp_path, capsys):
    from tsfnn.cli import main as cli

    half = Path(__file__).resolve().parents[1] / "experiments" / "half_car.toml"
    args = ["run", str(half), "--out", str(tmp_path / "half"), "--set", "sim.duration=0.2", "--no-record"]
    assert cli([*args, "--no-figures"]) == 0
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert "seat_av_mps2 = " in line and "ddtheta_we_rms_radps2 = " in line and "zs_rms_m" not in line


def test_an_interrupted_run_says_nothing_was_written(tmp_path, capsys, monkeypatch):
    import tsfnn.sim
    from tsfnn.cli import main as cli
    from tsfnn.interrupts import Interrupted

    def interrupted(*args, **kwargs):
        raise Interrupted  # what a real Ctrl-C raises while tsfnn runs (a controller's KeyboardInterrupt is exit 3)

    monkeypatch.setattr(tsfnn.sim, "simulate", interrupted)
    out = tmp_path / "run"
    assert cli(["run", str(PAPER), "--out", str(out), "--quiet"]) == 130
    assert capsys.readouterr().err.strip().splitlines()[-1] == "tsfnn: interrupted; nothing written"
    assert not out.exists()


def test_a_file_given_to_the_wrong_command_is_named_with_the_command_that_reads_it(tmp_path, capsys):
    from tsfnn.cli import main as cli

    sweep = ROOT / "experiments" / "sweep_gains.toml"
    claims = ROOT / "experiments" / "paper_claims.toml"
    cases = [
        ("run", sweep, "base: unknown section", "it is a sweep file: run it with tsfnn batch"),
        ("run", claims, "unknown section", "it is a claims file: judge it with tsfnn check"),
        ("batch", PAPER, "unknown sweep key", "it is an experiment: run it with tsfnn run"),
        ("batch", claims, "unknown sweep key", "it is a claims file: judge it with tsfnn check"),
        ("check", PAPER, "unknown claims-file key", "it is an experiment: run it with tsfnn run"),
        ("check", sweep, "base: unknown claims-file key", "it is a sweep file: run it with tsfnn batch"),
    ]
    for command, path, error, hint in cases:
        out = tmp_path / command
        assert cli([command, str(path), "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and error in err[0] and err[0].endswith(hint), (command, path.name, err)
        assert not out.exists()
    # a file of the right kind with an unknown key gets no hint
    assert cli(["run", str(PAPER), "--out", str(tmp_path / "r"), "--set", "nosuch.key=1", "--quiet"]) == 2
    assert capsys.readouterr().err.strip().endswith("vehicle, metrics")


def test_a_batch_ends_with_one_line_saying_where_it_wrote_and_what_finished(tmp_path, capsys):
    from tsfnn.cli import main as cli

    sweep = tmp_path / "s.toml"
    sweep.write_text(
        f'base = "{PAPER.as_posix()}"\n[set]\n"sim.duration" = 0.05\n'
        '[grid]\n"controller.type" = ["passive", "skyhook"]\n'
    )
    out = tmp_path / "b"
    assert cli(["batch", str(sweep), "--out", str(out), "--workers", "1"]) == 0
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith(f"wrote {out}: 2 cases finished (0 failed) in ") and f"`tsfnn report {out}`" in last
    assert cli(["batch", str(sweep), "--out", str(tmp_path / "q"), "--workers", "1", "--quiet"]) == 0
    assert capsys.readouterr().err == ""
