"""A batch survives its cases and a folder survives its writers: worker deaths charged to the case that died,
any exception of a controller's code as that case's row, case_timeout_s against a compute that never returns,
errors on stderr under --quiet, --overwrite recoverable at every instant, one process per folder."""

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from tsfnn.batch import load_sweep, run_batch
from tsfnn.batch.run import BatchResult
from tsfnn.config import ConfigError, experiment_from_mapping

ROOT = Path(__file__).resolve().parents[1]

#: A controller that misbehaves at t >= at_s as ``how`` says; every start of its compute is logged in
#: ``folder``/runs.log ("tag pid"), so that a test can count how often each case ran.
CRASH = """
import ctypes, os, time
from dataclasses import dataclass

class Crash:
    @dataclass(frozen=True)
    class Config:
        how: str = "none"
        tag: str = "a"
        at_s: float = 0.1
        folder: str = "."
        on_reset: str = "none"

    def __init__(self, params, plant, control_period):
        self.p = params
        self.started = False

    def reset(self):
        if self.p.on_reset == "systemexit":
            raise SystemExit(3)

    def compute(self, t, x, u_prev):
        p = self.p
        if not self.started:
            self.started = True
            with open(os.path.join(p.folder, "runs.log"), "a") as f:
                f.write(f"{p.tag} {os.getpid()}\\n")
        if t >= p.at_s:
            if p.how == "exit":
                os._exit(7)
            if p.how == "segv":
                ctypes.string_at(0)  # a read of address 0 in native code
            if p.how == "systemexit":
                raise SystemExit(0)
            if p.how == "keyboardinterrupt":
                raise KeyboardInterrupt("from compute")
            if p.how == "generatorexit":
                raise GeneratorExit("from compute")
            if p.how in ("hang", "wait"):  # wait: until the test says go (hang: never)
                open(os.path.join(p.folder, f"pid-{p.tag}-{os.getpid()}"), "w").close()
                while p.how == "hang" or not os.path.exists(os.path.join(p.folder, "go")):
                    time.sleep(0.02)
                self.p = type(p)(**{**p.__dict__, "how": "none"})
        return -1000.0 * float(x[1])
"""


def _sweep(tmp_path: Path, cases: list[tuple[str, str]], duration_s: float = 0.3, extra: str = "") -> Path:
    """A sweep of the Crash controller: one case per (tag, how); its module and log beside it."""
    (tmp_path / "crash.py").write_text(CRASH)
    (tmp_path / "base.toml").write_text(
        f'[sim]\nduration = {duration_s}\n[controller]\ntype = "crash:Crash"\nfolder = "{tmp_path}"\n'
    )
    body = 'base = "base.toml"\n' + extra + "\n"
    for tag, how in cases:
        body += f'[[cases]]\nname = "{tag}"\n"controller.tag" = "{tag}"\n"controller.how" = "{how}"\n'
    path = tmp_path / "sweep.toml"
    path.write_text(body)
    return path


def _runs(tmp_path: Path) -> dict[str, int]:
    """How many times each case's compute started (tag -> count)."""
    log = tmp_path / "runs.log"
    counts: dict[str, int] = {}
    for line in log.read_text().splitlines() if log.exists() else ():
        tag = line.split()[0]
        counts[tag] = counts.get(tag, 0) + 1
    return counts


def _rows(out: Path) -> dict[str, dict]:
    return {r["name"]: r for r in pq.read_table(out / "results.parquet").to_pylist()}


def _tsfnn(*args, cwd=ROOT, timeout=120, **kw):
    env = dict(os.environ, PYTHONPATH=str(ROOT), TSFNN_NUMBA="0")
    return subprocess.run(
        [sys.executable, "-m", "tsfnn.cli", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=timeout,
        **kw,
    )


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


# ------------------------------------------------------------------------------------- worker deaths, local pool


@pytest.mark.parametrize(
    ("how", "said"), [("exit", "exited with code 7"), ("segv", "killed by SIGSEGV (signal 11)")], ids=["exit", "segv"]
)
def test_a_worker_that_dies_costs_an_attempt_to_its_own_case_only(tmp_path, how, said):
    cases = [("bad1", how), ("good1", "none"), ("bad2", how), ("good2", "none"), ("good3", "none"), ("good4", "none")]
    sweep = load_sweep(_sweep(tmp_path, cases))
    out = tmp_path / "out"
    result = run_batch(sweep, out, workers=2, progress=False)
    rows = _rows(out)
    assert set(rows) == {tag for tag, _ in cases}  # every case a row: none lost
    for tag in ("good1", "good2", "good3", "good4"):
        assert rows[tag]["status"] == "ok", rows[tag]["error"]
    for tag in ("bad1", "bad2"):
        assert rows[tag]["status"] == "error"
        assert rows[tag]["error"] == f"the worker process died 3 times while running this case (the last time {said})"
    # the good cases ran once each (none charged for a neighbour's death, none repeated); the bad ones 3 times
    assert _runs(tmp_path) == {"good1": 1, "good2": 1, "good3": 1, "good4": 1, "bad1": 3, "bad2": 3}
    assert (result.total, result.done, result.failed, result.exit_code) == (6, 6, 2, 4)


def _kill_when_waiting(folder: Path, kills: dict[str, int], stop: threading.Event) -> list[int]:
    """SIGKILL the process of each waiting case (pid files ``pid-TAG-PID``) ``kills[tag]`` times, from outside as
    the OOM killer does; then say go. Returns the pids killed."""
    done: list[int] = []
    seen: set[str] = set()
    left = dict(kills)
    while not stop.is_set():
        for p in folder.glob("pid-*"):
            if p.name in seen:
                continue
            seen.add(p.name)
            _, tag, pid = p.name.split("-")
            if left.get(tag, 0) > 0:
                left[tag] -= 1
                os.kill(int(pid), signal.SIGKILL)
                done.append(int(pid))
        if not any(left.values()):
            (folder / "go").touch()
            return done
        time.sleep(0.01)
    return done


def test_a_worker_killed_from_outside_costs_only_its_case(tmp_path):
    cases = [("doomed", "wait"), ("good1", "none"), ("lucky", "wait"), ("good2", "none"), ("good3", "none")]
    sweep = load_sweep(_sweep(tmp_path, cases))
    out = tmp_path / "out"
    stop = threading.Event()
    killed: list[int] = []
    kills = {"doomed": 3, "lucky": 1}
    killer = threading.Thread(target=lambda: killed.extend(_kill_when_waiting(tmp_path, kills, stop)))
    killer.start()
    try:
        result = run_batch(sweep, out, workers=2, progress=False)
    finally:
        stop.set()
        killer.join()
    assert len(killed) == 4
    rows = _rows(out)
    assert rows["doomed"]["status"] == "error"
    assert rows["doomed"]["error"].endswith("(the last time killed by SIGKILL (signal 9))")
    assert rows["lucky"]["status"] == "ok"  # killed once, finished on its second attempt
    assert all(rows[t]["status"] == "ok" for t in ("good1", "good2", "good3"))
    assert _runs(tmp_path) == {"doomed": 3, "lucky": 2, "good1": 1, "good2": 1, "good3": 1}
    assert result.exit_code == 4


def test_case_timeout_ends_a_compute_that_never_returns(tmp_path):
    cases = [("hang", "hang"), ("good1", "none"), ("good2", "none")]
    sweep = load_sweep(_sweep(tmp_path, cases, extra="case_timeout_s = 0.5"))
    out = tmp_path / "out"
    t0 = time.monotonic()
    result = run_batch(sweep, out, workers=2, progress=False)
    elapsed = time.monotonic() - t0
    rows = _rows(out)
    assert rows["hang"]["status"] == "error" and rows["hang"]["error"].startswith("timed out: case_timeout_s = 0.5 s")
    # ended at the limit plus the grace its own check gets (2 s), not at the end of a hang that never ends
    assert 2.5 <= rows["hang"]["wall_s"] < 10.0 and elapsed < 30.0
    assert rows["good1"]["status"] == rows["good2"]["status"] == "ok"
    assert _runs(tmp_path) == {"hang": 1, "good1": 1, "good2": 1}
    (pid_file,) = tmp_path.glob("pid-hang-*")
    assert not _alive(int(pid_file.name.split("-")[2]))  # its process was ended
    assert result.exit_code == 4


def test_an_interrupt_ends_a_running_case_now(tmp_path):
    """Ctrl-C's cleanup ends the worker that runs a case (here one that never returns) rather than waiting."""
    path = _sweep(tmp_path, [("hang", "hang"), ("next", "none")])
    env = dict(os.environ, PYTHONPATH=str(ROOT), TSFNN_NUMBA="0")
    proc = subprocess.Popen(
        [sys.executable, "-m", "tsfnn.cli", "batch", str(path), "--out", str(tmp_path / "out"), "--workers", "1"],
        env=env,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    t0 = time.monotonic()
    while not list(tmp_path.glob("pid-hang-*")):
        assert proc.poll() is None and time.monotonic() - t0 < 60
        time.sleep(0.02)
    (pid_file,) = tmp_path.glob("pid-hang-*")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 130, err
    assert not _alive(int(pid_file.name.split("-")[2]))
    assert _runs(tmp_path) == {"hang": 1}  # the queued case did not start after the interrupt


# ----------------------------------------------------------------------------------- exceptions of user code


def test_every_exception_of_a_compute_is_its_cases_row_and_the_batch_goes_on(tmp_path):
    cases = [
        ("systemexit", "systemexit"),
        ("keyboardinterrupt", "keyboardinterrupt"),
        ("generatorexit", "generatorexit"),
        ("good", "none"),
    ]
    sweep = load_sweep(_sweep(tmp_path, cases))
    out = tmp_path / "out"
    result = run_batch(sweep, out, workers=2, progress=False)
    rows = _rows(out)
    for tag, name in (("systemexit", "SystemExit"), ("keyboardinterrupt", "KeyboardInterrupt")):
        assert rows[tag]["status"] == "diverged", rows[tag]["error"]
        assert f"the controller raised {name}" in rows[tag]["error"]
    assert "the controller raised GeneratorExit: from compute" in rows["generatorexit"]["error"]
    assert rows["good"]["status"] == "ok"
    assert (result.done, result.interrupted, result.exit_code) == (4, False, 4)


def test_a_reset_that_raises_system_exit_is_its_cases_error_row(tmp_path):
    path = _sweep(tmp_path, [("good", "none")])
    path.write_text(
        path.read_text() + '[[cases]]\nname = "bad"\n"controller.tag" = "bad"\n"controller.on_reset" = "systemexit"\n'
    )
    out = tmp_path / "out"
    result = run_batch(load_sweep(path), out, workers=1, progress=False)
    rows = _rows(out)
    assert rows["bad"]["status"] == "error" and rows["bad"]["error"] == "SystemExit: 3"
    assert rows["good"]["status"] == "ok" and result.exit_code == 4


def test_a_constructor_that_raises_system_exit_is_a_config_error(tmp_path):
    (tmp_path / "ctor.py").write_text(
        "class C:\n    def __init__(self, params, plant, T):\n        raise SystemExit(0)\n\n"
        "    def compute(self, t, x, u_prev):\n        return 0.0\n"
    )
    sys.path.insert(0, str(tmp_path))
    try:
        config = experiment_from_mapping({"controller": {"type": "ctor:C"}})
        from tsfnn.controllers import build_controller

        with pytest.raises(ConfigError, match="the constructor raised SystemExit"):
            build_controller(config.controller, config.plant, config.sim.control_period)
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("ctor", None)


@pytest.mark.parametrize("how", ["systemexit", "keyboardinterrupt"])
def test_tsfnn_run_names_a_compute_s_base_exception_exit_3_and_keeps_the_rows(tmp_path, how):
    (tmp_path / "crash.py").write_text(CRASH)
    exp = tmp_path / "exp.toml"
    exp.write_text(f'[sim]\nduration = 0.3\n[controller]\ntype = "crash:Crash"\nhow = "{how}"\nfolder = "{tmp_path}"\n')
    r = _tsfnn("run", exp, "--out", tmp_path / "run", "--no-record", "--no-figures", "--quiet")
    name = {"systemexit": "SystemExit", "keyboardinterrupt": "KeyboardInterrupt"}[how]
    assert r.returncode == 3, r.stderr
    assert f"the controller raised {name}" in r.stderr and "Traceback" not in r.stderr
    assert pq.read_table(tmp_path / "run" / "trajectory.parquet").num_rows == 200  # t < 0.1 s at dt = 0.5 ms


def test_tsfnn_run_names_a_reset_s_system_exit_exit_3(tmp_path):
    (tmp_path / "crash.py").write_text(CRASH)
    exp = tmp_path / "exp.toml"
    exp.write_text('[sim]\nduration = 0.3\n[controller]\ntype = "crash:Crash"\non_reset = "systemexit"\n')
    r = _tsfnn("run", exp, "--out", tmp_path / "run", "--no-record", "--no-figures", "--quiet")
    assert r.returncode == 3, r.stderr
    assert "the controller raised SystemExit: 3 before the first step" in r.stderr


def test_only_a_real_ctrl_c_is_exit_130_for_tsfnn_run(tmp_path):
    (tmp_path / "crash.py").write_text(CRASH)
    exp = tmp_path / "exp.toml"
    exp.write_text(f'[sim]\nduration = 0.3\n[controller]\ntype = "crash:Crash"\nhow = "hang"\nfolder = "{tmp_path}"\n')
    env = dict(os.environ, PYTHONPATH=str(ROOT), TSFNN_NUMBA="0")
    proc = subprocess.Popen(
        [sys.executable, "-m", "tsfnn.cli", "run", str(exp), "--out", str(tmp_path / "run"), "--quiet"],
        env=env,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    t0 = time.monotonic()
    while not list(tmp_path.glob("pid-*")):
        assert proc.poll() is None and time.monotonic() - t0 < 60
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)  # lands inside the controller's compute
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 130, err
    assert not (tmp_path / "run").exists()


def test_a_batch_that_did_not_finish_never_exits_0():
    half = BatchResult(
        total=8,
        done=4,
        failed=0,
        skipped=0,
        lost=0,
        interrupted=False,
        results_path=Path(),
        elapsed_s=0.0,
    )
    assert half.exit_code == 1
    some_failed_some_lost = BatchResult(8, 6, 2, 0, 2, False, Path(), 0.0)
    assert some_failed_some_lost.exit_code == 1  # "did not finish" wins over "some failed"
    assert BatchResult(8, 5, 2, 3, 0, False, Path(), 0.0).exit_code == 4
    assert BatchResult(8, 5, 0, 3, 0, False, Path(), 0.0).exit_code == 0


# -------------------------------------------------------------------------------------------- --quiet


def test_quiet_silences_progress_but_not_errors_or_warnings(tmp_path):
    path = _sweep(tmp_path, [("bad", "exit"), ("good", "none")])
    r = _tsfnn("batch", path, "--out", tmp_path / "out", "--workers", "1", "--quiet")
    assert r.returncode == 4, r.stderr
    lines = r.stderr.splitlines()
    assert sum("its worker process died (exited with code 7); starting it again" in line for line in lines) == 2
    assert any("died 3 times (exited with code 7); recorded as an error" in line for line in lines)
    assert not any("batch" in line and "cases" in line and "%" in line for line in lines)  # no progress bar


# --------------------------------------------------------------------------------------- helpers for the above


def test_how_it_died_names_the_signal_or_the_exit_code():
    from tsfnn.batch.worker import how_it_died

    assert how_it_died(-9) == "killed by SIGKILL (signal 9)"
    assert how_it_died(-11) == "killed by SIGSEGV (signal 11)"
    assert how_it_died(3) == "exited with code 3"
    assert textwrap.dedent(how_it_died(None)) == "ended without an exit code"
