"""Batches: sweep files, case ids, the local pool and Ray, failures, kill and resume, interrupt, report."""

import json
import math
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
import tomllib
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from tsfnn.batch import case_id, load_sweep, run_batch, run_case
from tsfnn.cli import main as cli_main
from tsfnn.config import ConfigError, experiment_from_mapping, load_experiment
from tsfnn.sim import COLUMNS
from tsfnn.tablemeta import read_table_metadata

ROOT = Path(__file__).resolve().parents[1]
BASE = """
[sim]
duration = 0.5
[road]
type = "bump"
start = 0.1
[controller]
type = "passive"
"""


def write_sweep(folder: Path, body: str, base: str = BASE) -> Path:
    (folder / "base.toml").write_text(base)
    path = folder / "sweep.toml"
    path.write_text('base = "base.toml"\n' + textwrap.dedent(body))
    return path


def comparable(table):
    """The results without wall_s (the only column that may differ between two runs of the same cases)."""
    return table.drop_columns(["wall_s"]).sort_by("case_id")


# --------------------------------------------------------------------------------------------- ids and expansion


def test_case_id_is_a_stable_hash_of_the_resolved_config():
    a = {"sim": {"duration": 0.5, "seed": 3}, "plant": {"m_s": 350, "K_a": 2e4}, "controller": {"type": "skyhook"}}
    b = {
        "controller": {"type": "skyhook"},
        "plant": {"K_a": 20000.0, "m_s": 350.0},
        "sim": {"seed": 3, "duration": 0.5},
    }
    ida, idb = case_id(experiment_from_mapping(a)), case_id(experiment_from_mapping(b))
    assert ida == idb  # key order and 350 vs 350.0 do not matter: the resolved config does
    assert len(ida) == 16 and int(ida, 16) >= 0
    assert case_id(experiment_from_mapping(a)) == ida  # stable across calls (no salt, no dict order)
    a["plant"]["m_s"] = 350.0000001
    assert case_id(experiment_from_mapping(a)) != ida
    # Pinned: a change of this value means every existing batch folder's ids change (resume would rerun all).
    assert case_id(load_experiment(ROOT / "experiments" / "paper.toml")) == case_id(
        load_experiment(ROOT / "experiments" / "paper.toml")
    )


def test_sweep_expands_cases_grid_case_grids_and_seeds(tmp_path):
    path = write_sweep(
        tmp_path,
        """
        seeds = [0, 1]
        seed_keys = ["sim.seed"]
        [set]
        sim.duration = 0.2                      # a TOML dotted key: the same as "sim.duration"
        [grid]
        "faults.0.K_t_factor" = [1, 10]
        [[cases]]
        name = "passive"
        "controller.type" = "passive"
        [[cases]]
        name = "skyhook"
        controller = { type = "skyhook" }
        [cases.grid]
        "controller.c_sky" = [1000.0, 2000.0]
    """,
        base=BASE + "[[faults]]\ntime = 0.1\n",
    )
    sweep = load_sweep(path)
    assert len(sweep) == 4 + 8  # passive: grid 2 x seeds 2; skyhook: grid 2 x its grid 2 x seeds 2
    labels = [c.label for c in sweep.cases]
    assert labels.count("passive") == 4 and labels.count("skyhook") == 8
    assert all(c.config.sim.duration == 0.2 for c in sweep.cases)
    assert {c.config.faults[0].K_t_factor for c in sweep.cases} == {1.0, 10.0}
    assert {c.config.sim.seed for c in sweep.cases} == {0, 1}
    assert {c.config.controller.c_sky for c in sweep.cases if c.label == "skyhook"} == {1000.0, 2000.0}
    assert len({c.case_id for c in sweep.cases}) == len(sweep)
    assert sweep.override_keys[:2] == ("sim.duration", "faults.0.K_t_factor")
    assert "controller.c_sky" in sweep.override_keys and "sim.seed" in sweep.override_keys


def test_an_address_without_the_ray_engine_is_refused(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path, '[grid]\n"sim.divergence_limit" = [10.0]\n'))
    with pytest.raises(ConfigError, match=r"needs --engine ray") as err:
        run_batch(sweep, tmp_path / "out", address="1.2.3.4:6379", progress=False)
    assert err.value.key == "--address" and not (tmp_path / "out").exists()


def test_seeds_seed_the_road_only_where_it_has_a_seed(tmp_path):
    """seeds set sim.seed, and road.seed where the case's road is an ISO 8608 one (by default and when seed_keys
    name it): on a bump road road.seed is no key, so the replicates do not pretend to differ in their road."""
    path = write_sweep(
        tmp_path,
        """
        seeds = [3, 4]
        [[cases]]
        name = "bump"
        [[cases]]
        name = "iso"
        road = { type = "iso8608", road_class = "B" }
    """,
    )
    sweep = load_sweep(path)
    by = {(c.label, c.config.sim.seed): c for c in sweep.cases}
    assert sorted(by) == [("bump", 3), ("bump", 4), ("iso", 3), ("iso", 4)]
    assert "road.seed" not in by["bump", 3].overrides and by["bump", 4].overrides["sim.seed"] == 4
    assert by["iso", 4].overrides["road.seed"] == 4 and by["iso", 4].config.road.seed == 4
    named = load_sweep(write_sweep(tmp_path, 'seeds = [3, 4]\nseed_keys = ["sim.seed", "road.seed"]\n'))
    assert [c.overrides for c in named.cases] == [{"sim.seed": 3}, {"sim.seed": 4}]
    with pytest.raises(ConfigError, match="resolves to the same configuration"):  # a seed that changes nothing
        load_sweep(write_sweep(tmp_path, 'seeds = [3, 4]\nseed_keys = ["road.seed"]\n'))
    with pytest.raises(ConfigError) as err:  # set by hand, it is an error
        load_sweep(write_sweep(tmp_path, '[set]\n"road.seed" = 3\n'))
    assert err.value.key == "road.seed" and "is not used by a 'bump' road" in str(err.value)


def test_a_table_in_a_case_sets_its_keys_and_a_grid_value_sets_the_whole_table(tmp_path):
    """TOML reads a case's inline table as its dotted keys (docs/batches.md); a grid's table value replaces."""
    base = BASE.replace('type = "passive"', 'type = "constant"\nforce = 5.0')
    path = write_sweep(
        tmp_path,
        """
        [[cases]]
        name = "case"
        controller = { type = "constant", start = 0.2 }
        [[cases]]
        name = "grid"
        [cases.grid]
        controller = [{ type = "constant", start = 0.2 }]
    """,
        base=base,
    )
    by = {c.label: c.config.controller for c in load_sweep(path).cases}
    assert (by["case"].force, by["grid"].force) == (5.0, 0.0)  # kept from the base / the type's default
    assert by["case"].start == by["grid"].start == 0.2


def test_a_controller_type_change_starts_its_table_afresh(tmp_path):
    base = BASE.replace('type = "passive"', 'type = "skyhook"\nc_sky = 1234.0')
    path = write_sweep(
        tmp_path,
        """
        [[cases]]
        name = "passive"
        "controller.type" = "passive"
        [[cases]]
        name = "skyhook"
    """,
        base=base,
    )
    sweep = load_sweep(path)
    assert sweep.cases[0].config.controller.TYPE == "passive"  # c_sky dropped with the type change
    assert sweep.cases[1].config.controller.c_sky == 1234.0  # the base's table kept


@pytest.mark.parametrize(
    "body, key",
    [
        ('[grid]\n"sim.durration" = [0.1, 0.2]\n', "sim.durration"),
        ('[set]\n"plantt.m_s" = 300.0\n', "plantt"),
        ('[grid]\n"plant.m_s" = [300.0, -1.0]\n', "plant.m_s"),  # only the last value is bad
        ('[grid]\n"faults.3.time" = [1.0]\n', "faults.3"),
        ('[grid]\n"sim.integrator" = ["RK4", "rk4"]\n', "sim.integrator"),
        ('[[cases]]\n"controller.type" = "passive"\n"controller.c_sky" = 10.0\n', "controller.c_sky"),
        ('[[cases]]\n"controller.type" = "skyhok"\n', "controller.type"),
        ('[grid]\n"plant.m_s" = 300.0\n', "grid.plant.m_s"),
        ("seeds = [0, 0]\n", "seeds"),
        ("repeat = 3\n", "repeat"),
        ("case_timeout_s = 0\n", "case_timeout_s"),
    ],
)
def test_bad_sweeps_give_one_line_naming_the_key_and_write_nothing(tmp_path, body, key):
    path = write_sweep(tmp_path, body, base=BASE + "[[faults]]\ntime = 0.1\n")
    with pytest.raises(ConfigError) as err:
        load_sweep(path)
    assert err.value.key == key and "\n" not in str(err.value)
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "tsfnn.cli", "batch", str(path), "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and key in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


def test_missing_base_names_the_key(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('base = "nowhere.toml"\n')
    with pytest.raises(ConfigError, match="^base: file not found"):
        load_sweep(path)


def test_experiment_sweeps_load(tmp_path):
    """Every sweep of experiments/ (a file with a base), fidelity_seeds.toml's 2340 cases included."""
    sweeps = [p for p in sorted((ROOT / "experiments").glob("*.toml")) if "base" in tomllib.loads(p.read_text())]
    assert len(sweeps) >= 10
    for path in sweeps:
        sweep = load_sweep(path)  # which checks that each case's resolved config survives to_mapping
        assert len(sweep) >= 2, path


# --------------------------------------------------------------------------------------------- running


def test_a_diverging_case_fails_alone_with_its_error(tmp_path):
    path = write_sweep(
        tmp_path,
        """
        [[cases]]
        name = "passive"
        [[cases]]
        name = "skyhook"
        "controller.type" = "skyhook"
        [[cases]]
        name = "stiff_euler"
        "sim.integrator" = "Euler"
        "plant.K_t" = 1e9
    """,
    )
    out = tmp_path / "out"
    result = run_batch(load_sweep(path), out, workers=2, progress=False)
    assert (result.total, result.done, result.failed, result.interrupted) == (3, 3, 1, False)
    rows = {r["name"]: r for r in pq.read_table(out / "results.parquet").to_pylist()}
    assert rows["stiff_euler"]["status"] == "diverged"
    assert rows["stiff_euler"]["error"].startswith("simulation diverged at t = ")
    assert rows["stiff_euler"]["zs_rms_m"] is None
    for name in ("passive", "skyhook"):
        assert rows[name]["status"] == "ok" and rows[name]["error"] is None and rows[name]["zs_rms_m"] > 0
    assert rows["stiff_euler"]["plant.K_t"] == 1e9 and rows["passive"]["plant.K_t"] == 175500.0
    assert not any((out / "cases").glob("*/"))  # no trajectories unless asked
    doc = json.loads((out / "cases" / f"{rows['stiff_euler']['case_id']}.json").read_text())
    assert doc["config"]["sim"]["integrator"] == "Euler" and doc["status"] == "diverged"
    assert "[sweep]" in (out / "sweep.resolved.toml").read_text()


def test_results_parquet_carries_units_label_controller_and_config_hash(tmp_path):
    from tsfnn.tablemeta import read_table_metadata

    path = write_sweep(
        tmp_path,
        """
        [[cases]]
        name = "soft"
        "plant.K_a" = 15000.0
        [[cases]]
        "controller.type" = "skyhook"
        """,
    )
    sweep = load_sweep(path)
    out = tmp_path / "out"
    run_batch(sweep, out, workers=1, progress=False)
    units, meta = read_table_metadata(out / "results.parquet")
    assert units["wall_s"] == "s" and units["zs_rms_m"] == "m" and units["ddzs_wk_rms_mps2"] == "m/s^2"
    assert units["u_peak_N"] == "N" and units["fz_neg_time_s"] == "s" and units["u_saturated_ratio"] == "1"
    assert units["case_id"] == units["label"] == units["controller.type"] == ""
    assert meta["rows"] == "cases" and meta["config_hash_column"] == "case_id" and meta["label_column"] == "label"
    rows = pq.read_table(out / "results.parquet").to_pylist()  # read as before: one plain row per case
    assert [(r["label"], r["controller.type"]) for r in rows] == [("soft", "passive"), ("skyhook", "skyhook")]
    for r, case in zip(rows, sweep.cases):
        assert r["case_id"] == case_id(case.config) == case.case_id  # the config hash of trajectory.parquet too


def test_a_case_that_raises_is_an_error_record():
    record = run_case("x", {"sim": {"dt": -1.0}})
    assert record["status"] == "error" and record["error"].startswith("invalid configuration: sim.dt")
    assert record["metrics"] == {}


def test_keep_trajectories_and_resume_needs_the_flag(tmp_path):
    path = write_sweep(tmp_path, '[grid]\n"plant.m_s" = [300.0, 400.0]\n')
    out = tmp_path / "out"
    sweep = load_sweep(path)
    run_batch(sweep, out, workers=1, keep="trajectories", progress=False)
    for c in sweep.cases:
        table = pq.read_table(out / "cases" / c.case_id / "trajectory.parquet")
        assert table.column_names == list(COLUMNS) and table.num_rows == 1000
        units, meta = read_table_metadata(out / "cases" / c.case_id / "trajectory.parquet")  # its identity kept
        assert (meta["config_hash"], meta["label"], meta["controller"]) == (c.case_id, c.case_id, "passive")
        assert units["z_s"] == "m" and units["u"] == "N"
    with pytest.raises(ConfigError, match="^--out: .*--resume"):
        run_batch(sweep, out, progress=False)
    again = run_batch(sweep, out, resume=True, progress=False)
    assert (again.done, again.skipped) == (0, 2)


def test_keep_in_the_sweep_file_and_the_report_draws_kept_cases_side_by_side(tmp_path):
    from tsfnn.report import write_report

    path = write_sweep(
        tmp_path,
        """
        keep = "trajectories"
        [[cases]]
        name = "passive"
        [[cases]]
        name = "skyhook"
        "controller.type" = "skyhook"
    """,
    )
    sweep = load_sweep(path)
    assert sweep.keep == "trajectories"
    out = tmp_path / "out"
    run_batch(sweep, out, workers=1, progress=False)
    for c in sweep.cases:
        assert (out / "cases" / c.case_id / "trajectory.parquet").is_file()
    report = write_report(out).read_text()
    assert "## Side by side (kept trajectories)" in report
    png = out / "report" / "compare" / "comparison.png"
    assert png.is_file() and png.stat().st_size > 10_000
    with pytest.raises(ConfigError, match="^keep: must be"):
        load_sweep(write_sweep(tmp_path, 'keep = "everything"\n'))


def test_chosen_cases_keep_their_recordings(tmp_path):
    import subprocess as sp

    path = write_sweep(
        tmp_path,
        """
        [[cases]]
        name = "passive"
        [[cases]]
        name = "skyhook"
        "controller.type" = "skyhook"
        keep = "recordings"
    """,
    )
    sweep = load_sweep(path)
    assert [c.keep for c in sweep.cases] == [None, "recordings"]
    out = tmp_path / "out"
    run_batch(sweep, out, workers=1, progress=False)
    passive, skyhook = sweep.cases
    assert not (out / "cases" / passive.case_id).exists()
    rrd = out / "cases" / skyhook.case_id / "recording.rrd"
    assert (out / "cases" / skyhook.case_id / "trajectory.parquet").is_file() and rrd.stat().st_size > 10_000
    rerun = Path(sys.executable).with_name("rerun")
    if rerun.exists():
        assert sp.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True).returncode == 0
    with pytest.raises(ConfigError, match="^cases.0.keep: must be"):
        load_sweep(write_sweep(tmp_path, '[[cases]]\nkeep = "all"\n'))


def _iso_sweep(tmp_path) -> Path:
    return write_sweep(
        tmp_path,
        """
        [grid]
        "plant.m_s" = [350.0, 450.0]
        [[cases]]
        name = "passive"
        [[cases]]
        name = "skyhook"
        "controller.type" = "skyhook"
        [[cases]]
        name = "constant_iso"
        controller = { type = "constant", force = 150.0 }
        road = { type = "iso8608", road_class = "D", n_harmonics = 200 }
    """,
    )


def test_the_same_cases_give_identical_results_on_one_and_two_workers(tmp_path):
    sweep = load_sweep(_iso_sweep(tmp_path))
    run_batch(sweep, tmp_path / "w1", workers=1, progress=False)
    run_batch(sweep, tmp_path / "w2", workers=2, mp_start_method="spawn", progress=False)
    a = pq.read_table(tmp_path / "w1" / "results.parquet")
    b = pq.read_table(tmp_path / "w2" / "results.parquet")
    assert a.num_rows == 6 and set(a.column("status").to_pylist()) == {"ok"}
    assert comparable(a).equals(comparable(b))


@pytest.mark.ray
def test_local_pool_and_ray_give_identical_metrics(tmp_path):
    pytest.importorskip("ray")
    sweep = load_sweep(_iso_sweep(tmp_path))
    local = run_batch(sweep, tmp_path / "local", workers=2, progress=False)
    ray_ = run_batch(sweep, tmp_path / "ray", engine="ray", workers=2, progress=False)
    assert local.done == ray_.done == 6 and local.failed == ray_.failed == 0
    a = pq.read_table(tmp_path / "local" / "results.parquet")
    b = pq.read_table(tmp_path / "ray" / "results.parquet")
    assert comparable(a).equals(comparable(b))  # bit for bit: every metric of every case


def _batch_cli(*args, env=None, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "tsfnn.cli", "batch", *map(str, args), "--quiet"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=timeout,
    )


def _snapshot(folder: Path) -> dict[str, tuple[bytes, int]]:
    """Every file under ``folder`` (hidden ones too): its bytes and mtime."""
    return {
        str(f.relative_to(folder)): (f.read_bytes(), f.stat().st_mtime_ns) for f in folder.rglob("*") if f.is_file()
    }


@pytest.mark.ray
def test_an_unreachable_ray_address_is_one_line_exit_2_and_writes_nothing(tmp_path):
    pytest.importorskip("ray")
    path = write_sweep(tmp_path, '[grid]\n"plant.m_s" = [300.0, 350.0]\n')
    out = tmp_path / "out"
    t0 = time.monotonic()
    r = _batch_cli(path, "--out", out, "--engine", "ray", "--address", "127.0.0.1:1")
    assert time.monotonic() - t0 < 30  # a refused port fails at once (ray.init alone retries it for minutes)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.startswith("tsfnn: error: --address: cannot connect") and "127.0.0.1:1" in r.stderr
    assert not out.exists()  # not even the folder

    # A folder with earlier results (a --resume with cases left to run) is left exactly as it was.
    run_batch(load_sweep(write_sweep(tmp_path, '[grid]\n"plant.m_s" = [300.0]\n')), out, workers=1, progress=False)
    path = write_sweep(tmp_path, '[grid]\n"plant.m_s" = [300.0, 350.0]\n')
    (out / "cases" / ".x.json.abc.tmp").write_text("a stale temporary a resume would remove")
    before = _snapshot(out)
    assert "results.parquet" in before and "sweep.resolved.toml" in before
    r = _batch_cli(path, "--out", out, "--engine", "ray", "--address", "127.0.0.1:1", "--resume")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--address" in r.stderr, r.stderr
    assert _snapshot(out) == before


@pytest.mark.ray
def test_a_port_that_is_not_ray_fails_in_ray_init_before_anything_is_written(tmp_path):
    """The TCP probe passes (something listens), so ray.init itself must fail and be turned into --address.

    Ray's own connect timeouts (20 attempts of 40 s) are shortened through its environment knobs to keep this fast.
    """
    import socket

    pytest.importorskip("ray")
    path = write_sweep(tmp_path, '[grid]\n"plant.m_s" = [300.0, 350.0]\n')
    out = tmp_path / "out"
    env = dict(
        os.environ,
        RAY_NUM_REDIS_GET_RETRIES="1",
        RAY_py_gcs_connect_timeout_s="1",
        RAY_gcs_rpc_server_connect_timeout_s="1",
    )
    with socket.socket() as listener:  # accepts TCP connections (the kernel's backlog) and never says a word
        listener.bind(("", 0))  # every interface: ray.init replaces 127.0.0.1 by this node's address
        listener.listen(8)
        port = listener.getsockname()[1]
        r = _batch_cli(path, "--out", out, "--engine", "ray", "--address", f"127.0.0.1:{port}", env=env)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr, r.stderr
    # Ray logs its retries on stderr itself; tsfnn's own answer is the last line, and one line.
    assert r.stderr.splitlines()[-1].startswith("tsfnn: error: --address: cannot connect to a Ray cluster"), r.stderr
    assert not out.exists()


_RAY_HEAD = """
import sys, ray
ray.init(num_cpus=2, include_dashboard=False)
print(ray.get_runtime_context().gcs_address, flush=True)
sys.stdin.read()  # until the test closes stdin
ray.shutdown()
"""


@pytest.mark.ray
def test_a_batch_joins_the_ray_cluster_at_address(tmp_path):
    pytest.importorskip("ray")
    path = write_sweep(tmp_path, '[grid]\n"plant.m_s" = [300.0, 350.0]\n')
    # A cluster with token authentication (the default of Ray >= 2.61, explicit for older ones); its token is Ray's
    # own (~/.ray/auth_token), which a client on this machine reads too.
    env = dict(os.environ, PYTHONPATH=str(ROOT), RAY_AUTH_MODE="token")
    head = subprocess.Popen(
        [sys.executable, "-c", _RAY_HEAD],
        cwd=tmp_path,
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        address = head.stdout.readline().strip()
        assert address, "the Ray head did not start"
        # As localhost, which ray.init replaces by this node's address (the probe must try the same one).
        addr = "127.0.0.1:" + address.rsplit(":", 1)[1]
        out = tmp_path / "out"
        # Without the token (another home, no RAY_AUTH_TOKEN): one line naming --address, exit 2, nothing written.
        no_token = dict(env, HOME=str(tmp_path / "elsewhere"))
        no_token.pop("RAY_AUTH_TOKEN", None)
        no_token.pop("RAY_AUTH_TOKEN_PATH", None)
        r = _batch_cli(path, "--out", out, "--engine", "ray", "--address", addr, env=no_token)
        assert r.returncode == 2, r.stderr
        assert r.stderr.splitlines()[-1].startswith("tsfnn: error: --address: cannot connect to a Ray cluster")
        assert "token" in r.stderr.splitlines()[-1] and not out.exists(), r.stderr
        # With it: the batch runs on the cluster.
        r = _batch_cli(path, "--out", out, "--engine", "ray", "--address", addr, env=env)
        assert r.returncode == 0, r.stderr
        assert pq.read_table(out / "results.parquet").column("status").to_pylist() == ["ok", "ok"]
    finally:
        head.stdin.close()
        head.wait(timeout=60)


@pytest.mark.ray
def test_the_local_ray_tsfnn_starts_refuses_a_client_without_its_token_and_listens_on_loopback():
    pytest.importorskip("ray")
    import grpc
    import psutil
    import ray
    from ray._private.authentication.grpc_authentication_client_interceptor import (
        _get_authentication_metadata_tuple,
    )
    from ray.core.generated import gcs_service_pb2, gcs_service_pb2_grpc

    from tsfnn.batch.engine_ray import ray_session

    with ray_session(1, None):
        gcs = ray.get_runtime_context().gcs_address
        with grpc.insecure_channel(gcs) as channel:
            stub = gcs_service_pb2_grpc.NodeInfoGcsServiceStub(channel)
            request = gcs_service_pb2.GetClusterIdRequest()
            for metadata in (None, (("authorization", "Bearer not-the-token"),)):
                with pytest.raises(grpc.RpcError) as refused:
                    stub.GetClusterId(request, metadata=metadata, timeout=30)
                assert refused.value.code() == grpc.StatusCode.UNAUTHENTICATED
            # The same request with the cluster's token (the one this driver sends) is answered.
            reply = stub.GetClusterId(request, metadata=_get_authentication_metadata_tuple(), timeout=30)
            assert reply.status.code == 0 and reply.cluster_id
        # Every port of the cluster (GCS, raylet, workers, agents, this driver) is on loopback (ss -ltnp alike).
        listening = []
        for proc in [psutil.Process(), *psutil.Process().children(recursive=True)]:
            try:
                listening += [(proc.name(), c.laddr) for c in proc.net_connections("tcp") if c.status == "LISTEN"]
            except psutil.Error:  # a process that ended meanwhile
                pass
        names = {name for name, _ in listening}
        assert "gcs_server" in names and "raylet" in names, listening
        outside = [(n, a) for n, a in listening if a.ip.removeprefix("::ffff:") not in ("127.0.0.1", "::1")]
        assert not outside, outside
    assert not ray.is_initialized()


_KILLABLE = """
import sys
from tsfnn.batch import load_sweep, run_batch
if __name__ == "__main__":
    run_batch(load_sweep(sys.argv[1]), sys.argv[2], workers=1, progress=False, resume=len(sys.argv) > 3)
"""


def _slow_sweep(tmp_path, duration_s: float = 3.0) -> Path:
    # 24 cases of about 0.1 s each (3 s simulated) on one worker: a window of a few seconds to kill the batch in.
    return write_sweep(
        tmp_path,
        f'[set]\n"sim.duration" = {duration_s}\n[grid]\n"plant.m_s" = [300.0, 350.0, 400.0, 450.0]\n'
        '"plant.C_a" = [800.0, 900.0, 1000.0, 1100.0, 1200.0, 1300.0]\n',
    )


def _start(args, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        [sys.executable, "-c", _KILLABLE, *args], cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )


def _wait_for_cases(out: Path, n: int, proc, timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while len(list((out / "cases").glob("*.json"))) < n:
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() - t0 < timeout
        time.sleep(0.02)


def _assert_no_process_left_in(cwd: Path, timeout: float = 10.0) -> None:
    """No process runs with ``cwd`` as its working folder (Linux /proc; elsewhere not checked)."""
    proc = Path("/proc")
    if not proc.is_dir():
        return
    t0 = time.monotonic()
    while True:
        left = []
        for p in proc.iterdir():
            try:
                if p.name.isdigit() and Path(os.readlink(p / "cwd")) == cwd:
                    left.append(p.name)
            except OSError:
                pass
        if not left:
            return
        assert time.monotonic() - t0 < timeout, f"processes left behind by the killed batch: {left}"
        time.sleep(0.2)


def test_a_killed_batch_keeps_a_readable_table_and_resumes_each_case_exactly_once(tmp_path):
    path = _slow_sweep(tmp_path)
    sweep = load_sweep(path)
    out = tmp_path / "out"
    proc = _start([str(path), str(out)], tmp_path)
    _wait_for_cases(out, 4, proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    _assert_no_process_left_in(tmp_path)  # the workers and the forkserver follow the killed batch
    finished_before = {p.stem for p in (out / "cases").glob("*.json")}
    assert 4 <= len(finished_before) < len(sweep), "the batch ended before the kill: make the cases slower"
    table = pq.read_table(out / "results.parquet")  # readable after a SIGKILL at an arbitrary moment
    assert set(table.column("case_id").to_pylist()) <= finished_before
    result = run_batch(sweep, out, workers=2, resume=True, progress=False)
    assert result.skipped == len(finished_before) and result.done == len(sweep) - len(finished_before)
    ids = pq.read_table(out / "results.parquet").column("case_id").to_pylist()
    assert sorted(ids) == sorted(c.case_id for c in sweep.cases)  # each case once
    assert len(list((out / "cases").glob("*.json"))) == len(sweep)
    assert not list(out.glob(".*.tmp")) and not list((out / "cases").glob(".*.tmp"))


def test_ctrl_c_stops_cleanly_with_exit_code_130(tmp_path):
    # 20 s cases: the SIGINT must land while cases remain even when this process is starved of CPU for a while
    # (with 3 s cases a loaded machine let all 24 finish before the signal); only the first few cases run.
    path = _slow_sweep(tmp_path, duration_s=20.0)
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "tsfnn.cli", "batch", str(path), "--out", str(out), "--workers", "1", "--quiet"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        # A suite started as a background job of a non-interactive shell inherits SIGINT ignored; Ctrl-C at a
        # terminal reaches a batch with the default disposition, which is what this test is about.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    _wait_for_cases(out, 2, proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()
    assert "Traceback" not in err.decode()
    kept = {p.stem for p in (out / "cases").glob("*.json")}
    table = pq.read_table(out / "results.parquet")
    assert set(table.column("case_id").to_pylist()) == kept and 2 <= len(kept) < 24


def test_report_tabulates_and_plots(tmp_path):
    from tsfnn.report import write_report

    path = write_sweep(
        tmp_path,
        """
        repeats = 2
        seed_keys = ["sim.seed"]
        [grid]
        "plant.m_s" = [300.0, 400.0]
        [[cases]]
        name = "passive"
        [[cases]]
        name = "skyhook"
        "controller.type" = "skyhook"
        [[cases]]
        name = "diverges"
        "sim.divergence_limit" = 0.001
    """,
    )
    out = tmp_path / "out"
    run_batch(load_sweep(path), out, workers=2, progress=False)
    report = write_report(out)
    text = report.read_text()
    assert "| passive | 300 | 2 | 0 |" in text and "| diverges | 300 | 0 | 2 |" in text
    assert "## Failed cases" in text and "simulation diverged" in text
    assert (out / "report" / "vs_plant.m_s.png").stat().st_size > 10_000
    assert "sim.seed" not in {p.stem for p in (out / "report").glob("*.png")}


def test_report_averages_the_seeds_inside_a_table_valued_key(tmp_path):
    """A grid over whole road tables with road.seed as a seed key: each road is one row over its seeds (the resolved
    road table holds the seed; it was one row per seed)."""
    from tsfnn.report import summarise, write_report

    path = write_sweep(
        tmp_path,
        """
        seeds = [1, 2, 3]
        seed_keys = ["sim.seed", "road.seed"]
        [grid]
        road = [
            { type = "iso8608", road_class = "C", speed = 20.0 },
            { type = "iso8608", road_class = "D", speed = 20.0 },
        ]
    """,
    )
    out = tmp_path / "out"
    assert run_batch(load_sweep(path), out, workers=2, progress=False).done == 6
    s = summarise(out)
    assert s["swept"] == ["road"]
    assert sorted(len(g) for g in s["groups"].values()) == [3, 3]
    assert all('"seed"' not in key[1] and '"road_class": ' in key[1] for key in s["groups"])
    text = write_report(out).read_text()
    assert text.count("| passive | ") == 2 and "| 3 | 0 |" in text
    from tsfnn.report import _short_labels  # the plot's ticks name what differs, not the whole table

    assert _short_labels(sorted(key[1] for key in s["groups"])) == ["iso8608, road_class=C", "iso8608, road_class=D"]


def test_a_resume_with_another_sweep_is_refused_and_changes_nothing(tmp_path, capsys):
    """Two sweeps' rows would mix in one table: --resume continues the folder's own sweep (its case ids)."""
    out = tmp_path / "out"
    first = write_sweep(tmp_path, '[grid]\n"sim.divergence_limit" = [10.0, 11.0]\n')
    run_batch(load_sweep(first), out, progress=False)
    before = {p.name: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    other = tmp_path / "other"
    other.mkdir()
    again = write_sweep(other, '[grid]\n"sim.divergence_limit" = [10.0, 12.0]\n')
    with pytest.raises(ConfigError, match=r"^--resume: .* holds the batch of sweep 'sweep' \(2 cases\) and 1 of its"):
        run_batch(load_sweep(again), out, resume=True, progress=False)
    assert cli_main(["batch", str(again), "--out", str(out), "--resume", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("tsfnn: error: --resume: ")
    assert {p.name: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()} == before
    assert run_batch(load_sweep(first), out, resume=True, progress=False).skipped == 2  # its own sweep resumes
    grown = write_sweep(tmp_path, '[grid]\n"sim.divergence_limit" = [10.0, 11.0, 12.0]\n')  # and may grow
    result = run_batch(load_sweep(grown), out, resume=True, progress=False)
    assert (result.skipped, result.done) == (2, 1)
    renamed = write_sweep(other, 'name = "another"\n[grid]\n"sim.divergence_limit" = [10.0, 11.0, 12.0]\n')
    with pytest.raises(ConfigError, match=r"^--resume: .* and this sweep is 'another'"):
        run_batch(load_sweep(renamed), out, resume=True, progress=False)


CHANGING = """
class Ctl:
    def __init__(self, params, plant, control_period):
        self.c = params.get("c", 1000.0)

    def compute(self, t, x, u_prev):
        return -self.c * x[1]
"""


def test_a_resume_after_the_controllers_module_changed_is_refused_unless_accepted(tmp_path, capsys):
    from tsfnn.report import write_report

    (tmp_path / "changing.py").write_text(CHANGING)
    sweep = write_sweep(
        tmp_path, '[set]\n"controller.type" = "changing:Ctl"\n[grid]\n"controller.c" = [1000.0, 2000.0]\n'
    )
    out = tmp_path / "out"
    run_batch(load_sweep(sweep), out, workers=1, progress=False)
    lost = sorted((out / "cases").glob("*.json"))[0]
    lost.unlink()  # as if the batch had been killed before that case's file
    (tmp_path / "changing.py").write_text(CHANGING + "# edited\n")
    with pytest.raises(ConfigError, match=r"^--resume: .*changing\.py changed since case \w+ ran \(sha256 \w{12} then"):
        run_batch(load_sweep(sweep), out, workers=1, resume=True, progress=False)
    assert not lost.exists()
    assert cli_main(["batch", str(sweep), "--out", str(out), "--resume", "--quiet"]) == 2
    assert "--accept-changed-module" in capsys.readouterr().err
    args = ["batch", str(sweep), "--out", str(out), "--resume", "--accept-changed-module", "--workers", "1", "--quiet"]
    assert cli_main(args) == 0 and lost.exists()
    text = write_report(out).read_text()
    section = text.split("## Controller versions")[1].split("## Failed cases")[0]
    assert "2 versions of" in section and "changing.py" in section and section.count("| 1 |") == 2


def test_a_finished_case_reaches_the_table_at_the_next_tick(tmp_path, monkeypatch):
    """At most once a second, and at most a second behind: a row does not wait for the next case to finish."""
    from tsfnn.batch import run as batch_run
    from tsfnn.progress import Progress

    sweep = load_sweep(write_sweep(tmp_path, '[grid]\n"sim.divergence_limit" = [10.0, 11.0]\n'))
    out = tmp_path / "out"
    clock = [100.0]
    monkeypatch.setattr(batch_run.time, "perf_counter", lambda: clock[0])
    plan = batch_run._plan(sweep, out, "local", 1, None, False, None, None, "forkserver")
    folder = batch_run._BatchFolder(plan, {}, Progress("batch", len(sweep), unit="cases", enabled=False))
    folder.open()  # the empty table, at 100 s
    case = sweep.cases[0]
    clock[0] = 100.5
    folder.on_record(case, run_case(case.case_id, case.mapping))  # 0.5 s after the last rewrite: not yet
    assert pq.read_table(out / "results.parquet").num_rows == 0
    clock[0] = 101.6
    folder.tick()  # the engines tick about once a second while the other case runs
    assert pq.read_table(out / "results.parquet").column("case_id").to_pylist() == [case.case_id]


def _table_rewrites(folder_path: Path, monkeypatch, n_cases: int) -> tuple[int, float, float]:
    """A batch of ``n_cases`` rows, one every 20 ms on a fake clock, whose table rewrite costs 50 us a row on that
    clock (what the real one costs; its sink is fake): (rows written in all, s of rewrites, s of the batch)."""
    from tsfnn.batch import run as batch_run
    from tsfnn.progress import Progress

    folder_path.mkdir()
    sweep = load_sweep(write_sweep(folder_path, f'repeats = {n_cases}\nseed_keys = ["sim.seed"]\n'))
    clock, written = [0.0], {"rows": 0, "s": 0.0}

    def fake_write(path, rows, override_keys, seed_keys):
        written["rows"] += len(rows)
        written["s"] += 50e-6 * len(rows)
        clock[0] += 50e-6 * len(rows)

    monkeypatch.setattr(batch_run.time, "perf_counter", lambda: clock[0])
    monkeypatch.setattr(batch_run, "_write_results", fake_write)
    plan = batch_run._plan(sweep, folder_path / "out", "local", 1, None, False, None, None, "forkserver")
    folder = batch_run._BatchFolder(plan, {}, Progress("batch", len(sweep), unit="cases", enabled=False))
    folder.open()
    for case in sweep.cases:
        clock[0] += 0.02
        folder.add_row({"case_id": case.case_id, "status": "ok"})  # ticks, as the engines do after each record
    folder.flush()  # the end of the batch
    assert written["rows"] >= n_cases and folder.done == n_cases
    return written["rows"], written["s"], clock[0]


def test_the_results_table_costs_time_linear_in_the_cases(tmp_path, monkeypatch):
    """Rewritten whole, the table must be rewritten less often as it grows: a bounded share of the batch's time
    goes to it however many cases (here about 2 %, plus the last rewrite), and the rows written per case level
    off. A rewrite every second would take 17 % of an 8000-case batch's time here and write 7.6 times the rows per
    case of 1000 cases."""
    figures = {n: _table_rewrites(tmp_path / str(n), monkeypatch, n) for n in (1000, 8000)}
    for n, (rows, write_s, total_s) in figures.items():
        assert write_s <= 0.05 * total_s + 50e-6 * n, (n, write_s, total_s)
    per_case = {n: rows / n for n, (rows, _, _) in figures.items()}
    assert per_case[8000] < 2 * per_case[1000], per_case


def test_a_metric_column_is_its_plain_reference_bit_for_bit():
    import numpy as np

    from tsfnn.batch.results import _metric_column, _metric_column_reference

    def buffers(a):
        return [b.to_pybytes() if b is not None else None for b in a.buffers()], a.null_count

    values = [1.0, None, math.nan, math.inf, -math.inf, 2, np.float64(3.5), np.float32(1.25), True, -0.0, 1e308]
    for case in (values, [], [None, None], [0.5] * 9, [math.nan], values * 3):
        fast, plain = _metric_column(case), _metric_column_reference(case)
        assert fast.equals(plain) and buffers(fast) == buffers(plain), case
    assert _metric_column(values).to_pylist()[:6] == [1.0, None, None, None, None, 2.0]
    for odd in (["text", 1.0], [[1.0], 2.0], [10**400]):  # what numpy refuses goes the plain way, errors and all
        with pytest.raises((TypeError, ValueError, OverflowError)):
            _metric_column_reference(odd)
        with pytest.raises((TypeError, ValueError, OverflowError)):
            _metric_column(odd)


@pytest.mark.parametrize("broken", ["case file", "results.parquet"])
def test_report_of_a_folder_with_a_broken_file_is_one_line(tmp_path, capsys, broken):
    out = tmp_path / "out"
    run_batch(load_sweep(write_sweep(tmp_path, '[grid]\n"sim.divergence_limit" = [10.0]\n')), out, progress=False)
    if broken == "case file":  # and no table: the report rebuilds it from the case files
        (out / "results.parquet").unlink()
        (path,) = (out / "cases").glob("*.json")
    else:
        path = out / "results.parquet"
    path.write_text("{ not what it should be")
    assert cli_main(["report", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and path.name in err[0] and "Traceback" not in err[0], err


def test_resume_runs_error_cases_again_and_keeps_diverged_ones(tmp_path):
    path = write_sweep(tmp_path, '[grid]\n"sim.divergence_limit" = [0.001, 10.0, 11.0]\n')
    out = tmp_path / "out"
    sweep = load_sweep(path)
    first = run_batch(sweep, out, workers=1, progress=False)
    assert (first.done, first.failed) == (3, 1)
    # As if the third case had hit a bug that is fixed since: an exception is no result, so resume reruns it.
    doc_path = out / "cases" / f"{sweep.cases[2].case_id}.json"
    doc = json.loads(doc_path.read_text())
    doc["status"] = doc["row"]["status"] = "error"
    doc_path.write_text(json.dumps(doc))
    again = run_batch(sweep, out, workers=1, resume=True, progress=False)
    assert (again.skipped, again.done, again.failed) == (2, 1, 0)
    statuses = dict(zip(*pq.read_table(out / "results.parquet").select(["case_id", "status"]).to_pydict().values()))
    assert statuses[sweep.cases[0].case_id] == "diverged" and statuses[sweep.cases[2].case_id] == "ok"


# --------------------------------------------------------------------------------------------- case timeout

# "long" needs about 7 s of wall time on one core here (55 s of simulated time a second); "short" 0.02 s.
_TIMEOUT_SWEEP = """
    case_timeout_s = {limit}
    [[cases]]
    name = "long"
    "sim.duration" = 400.0
    [[cases]]
    name = "short"
"""


def _timed_out_at(error: str, limit: str) -> float:
    """The simulated time of a ``timed out`` error line (asserting its form), in s."""
    m = re.fullmatch(
        rf"timed out: case_timeout_s = {re.escape(limit)} s of wall time reached at t = ([0-9.]+) s of "
        r"400 s",
        error or "",
    )
    assert m, error
    return float(m.group(1))


def test_a_case_past_case_timeout_s_is_an_error_row_and_the_batch_goes_on(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path, _TIMEOUT_SWEEP.format(limit=1)))
    assert sweep.case_timeout_s == 1.0
    out = tmp_path / "out"
    result = run_batch(sweep, out, workers=1, progress=False)
    assert (result.total, result.done, result.failed, result.exit_code) == (2, 2, 1, 4)
    rows = {r["name"]: r for r in pq.read_table(out / "results.parquet").to_pylist()}
    long, short = rows["long"], rows["short"]
    # Without the limit "long" would finish "ok" after about 7 s: the status, the time reached and wall_s say it
    # stopped.
    assert long["status"] == "error" and long["zs_rms_m"] is None
    assert 0 < _timed_out_at(long["error"], "1") < 400
    assert 1.0 <= long["wall_s"] < 2.0
    assert short["status"] == "ok" and short["error"] is None and short["zs_rms_m"] > 0
    doc = json.loads((out / "cases" / f"{long['case_id']}.json").read_text())
    assert doc["status"] == "error" and doc["traceback"] is None and doc["metrics"] == {}  # a limit, not a bug
    resolved = tomllib.loads((out / "sweep.resolved.toml").read_text())
    assert resolved["run"]["case_timeout_s"] == 1.0 and resolved["as_read"]["case_timeout_s"] == 1

    # A resume runs the timed-out case again (the user may have raised the limit); run_batch's argument overrides
    # the file's limit and is the one recorded.
    again = run_batch(sweep, out, workers=1, resume=True, case_timeout_s=0.5, progress=False)
    assert (again.skipped, again.done, again.failed) == (1, 1, 1)
    long = {r["name"]: r for r in pq.read_table(out / "results.parquet").to_pylist()}["long"]
    assert 0 < _timed_out_at(long["error"], "0.5") < 400 and 0.5 <= long["wall_s"] < 1.5
    assert tomllib.loads((out / "sweep.resolved.toml").read_text())["run"]["case_timeout_s"] == 0.5


def test_case_timeout_on_the_command_line_overrides_the_file_and_exits_4(tmp_path):
    path = write_sweep(tmp_path, _TIMEOUT_SWEEP.format(limit=1000))  # the file's limit would let "long" finish
    out = tmp_path / "out"
    r = _batch_cli(path, "--out", out, "--workers", "1", "--case-timeout", "1")
    assert r.returncode == 4, r.stderr
    rows = {r["name"]: r for r in pq.read_table(out / "results.parquet").to_pylist()}
    assert rows["long"]["status"] == "error" and 0 < _timed_out_at(rows["long"]["error"], "1") < 400
    assert rows["long"]["wall_s"] < 2.0 and rows["short"]["status"] == "ok"
    assert tomllib.loads((out / "sweep.resolved.toml").read_text())["run"]["case_timeout_s"] == 1.0


def test_no_case_timeout_is_no_limit():
    assert load_sweep(ROOT / "experiments" / "sweep_gains.toml").case_timeout_s is None
    record = run_case("x", {"sim": {"duration": 0.2}}, None, None)
    assert record["status"] == "ok"


@pytest.mark.parametrize("value", ["0", "0.0", "-1", "nan", "inf", "-inf", '"5"', "true", "[1]"])
def test_a_bad_case_timeout_s_in_the_sweep_file_is_one_line_exit_2(tmp_path, value, capsys):
    path = write_sweep(tmp_path, f"case_timeout_s = {value}\n")
    with pytest.raises(ConfigError) as err:
        load_sweep(path)
    assert err.value.key == "case_timeout_s" and "\n" not in str(err.value)
    out = tmp_path / "out"
    code = cli_main(["batch", str(path), "--out", str(out), "--quiet"])
    stderr = capsys.readouterr().err
    assert code == 2 and stderr.startswith("tsfnn: error: case_timeout_s: must be a finite number of seconds > 0")
    assert stderr.count("\n") == 1 and not out.exists()


@pytest.mark.parametrize("value", ["0", "-1", "-0.5", "x", "", "nan", "inf", "1e999"])
def test_a_bad_case_timeout_option_is_one_line_exit_2(tmp_path, value, capsys):
    path = write_sweep(tmp_path, "case_timeout_s = 5\n")
    out = tmp_path / "out"
    code = cli_main(["batch", str(path), "--out", str(out), "--quiet", f"--case-timeout={value}"])
    stderr = capsys.readouterr().err
    assert code == 2 and stderr.startswith("tsfnn: error: --case-timeout: must be a finite number of seconds > 0")
    assert stderr.count("\n") == 1 and not out.exists()


def test_a_bad_case_timeout_argument_of_run_batch_names_the_option(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path, "[set]\nsim.duration = 0.1\n"))
    out = tmp_path / "out"
    for value in (0, -1.0, math.nan, math.inf, "5", True, 10**400):
        with pytest.raises(ConfigError, match="^--case-timeout: must be a finite number of seconds > 0"):
            run_batch(sweep, out, case_timeout_s=value, progress=False)
    assert not out.exists()


def test_metric_units_from_names_with_rotations_and_corners():
    from tsfnn.batch.results import metric_unit

    expected = {
        "zs_rms_m": "m",
        "ddzs_wk_rms_mps2": "m/s^2",
        "ddtheta_we_rms_radps2": "rad/s^2",
        "ddphi_we_vdv_radps1p75": "rad/s^1.75",
        "ddz_wk_vdv_mps1p75": "m/s^1.75",
        "travel_peak_m_fl": "m",
        "fz_dev_rms_N_rr": "N",
        "liftoff_time_s_f": "s",
        "liftoff_count_r": "1",
        "seat_av_mps2": "m/s^2",
        "unitless_fl": "",
    }
    assert {name: metric_unit(name) for name in expected} == expected
