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


def _sweep(
    tmp_path: Path, cases: list[tuple[str, str]], duration_s: float = 0.3, extra: str = "", package: bool = False
) -> Path:
    """A sweep of the Crash controller: one case per (tag, how); its module (or with ``package`` the package
    crashpkg, with a secret beside its code) and log beside it."""
    module = "crash"
    if package:
        module = "crashpkg"
        (tmp_path / module).mkdir()
        (tmp_path / module / "__init__.py").write_text(CRASH)
        (tmp_path / module / ".env").write_text("TOKEN=secret\n")
    else:
        (tmp_path / "crash.py").write_text(CRASH)
    (tmp_path / "base.toml").write_text(
        f'[sim]\nduration = {duration_s}\n[controller]\ntype = "{module}:Crash"\nfolder = "{tmp_path}"\n'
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


@pytest.fixture
def spawn():
    """subprocess.Popen, and each process still running at the test's end stopped (SIGTERM: a batch tidies up)."""
    procs = []

    def start(*args, **kw):
        procs.append(subprocess.Popen(*args, **kw))
        return procs[-1]

    yield start
    for p in procs:
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


# ------------------------------------------------------------------------------------- worker deaths, local pool
# Each case alone (pack=1): how a death is charged to one case. A pack's deaths (its cases again alone, only the
# culprit charged) are tested in tests/test_pack.py.


@pytest.mark.parametrize(
    ("how", "said"), [("exit", "exited with code 7"), ("segv", "killed by SIGSEGV (signal 11)")], ids=["exit", "segv"]
)
def test_a_worker_that_dies_costs_an_attempt_to_its_own_case_only(tmp_path, how, said):
    cases = [("bad1", how), ("good1", "none"), ("bad2", how), ("good2", "none"), ("good3", "none"), ("good4", "none")]
    sweep = load_sweep(_sweep(tmp_path, cases))
    out = tmp_path / "out"
    result = run_batch(sweep, out, workers=2, progress=False, pack=1)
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
        result = run_batch(sweep, out, workers=2, progress=False, pack=1)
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
    result = run_batch(sweep, out, workers=2, progress=False, pack=1)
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


def test_an_interrupt_ends_a_running_case_now(tmp_path, spawn):
    """Ctrl-C's cleanup ends the worker that runs a case (here one that never returns) rather than waiting."""
    path = _sweep(tmp_path, [("hang", "hang"), ("next", "none")])
    env = dict(os.environ, PYTHONPATH=str(ROOT), TSFNN_NUMBA="0")
    proc = spawn(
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


def test_only_a_real_ctrl_c_is_exit_130_for_tsfnn_run(tmp_path, spawn):
    (tmp_path / "crash.py").write_text(CRASH)
    exp = tmp_path / "exp.toml"
    exp.write_text(f'[sim]\nduration = 0.3\n[controller]\ntype = "crash:Crash"\nhow = "hang"\nfolder = "{tmp_path}"\n')
    env = dict(os.environ, PYTHONPATH=str(ROOT), TSFNN_NUMBA="0")
    proc = spawn(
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


# ---------------------------------------------------------------------------------- --overwrite at every instant

_WRITER = """
import os, shutil, signal, sys
from tsfnn import runfolder
from tsfnn.config import experiment_from_mapping
from tsfnn.sim import simulate

out, step = sys.argv[1], sys.argv[2]
def die():
    os.kill(os.getpid(), signal.SIGKILL)
if step == "writing":  # the new run's files written in its hidden folder, nothing renamed yet
    write = runfolder._write_files
    runfolder._write_files = lambda *a, **k: (write(*a, **k), die())
if step == "between":  # the earlier run moved aside, the new one not yet in place
    rename = os.rename
    os.rename = lambda a, b: (rename(a, b), ".old-" in str(b) and die())
if step == "removing":  # the new run in place, the earlier one about to be removed
    rmtree = shutil.rmtree
    shutil.rmtree = lambda p, *a, **k: die() if ".old-" in str(p) else rmtree(p, *a, **k)
config = experiment_from_mapping({"sim": {"duration": 0.2}, "controller": {"type": "skyhook"}})
runfolder.write_run(simulate(config), config, out, record=False, figures=False, overwrite=True)
"""


def _first_run(out: Path) -> dict[str, bytes]:
    from tsfnn.runfolder import write_run
    from tsfnn.sim import simulate

    config = experiment_from_mapping({"sim": {"duration": 0.2}, "controller": {"type": "passive"}})
    write_run(simulate(config), config, out, record=False, figures=False)
    return _files(out)


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _controller_of(folder: Path) -> str:
    import tomllib

    return tomllib.loads((folder / "config.resolved.toml").read_text())["controller"]["type"]


@pytest.mark.parametrize("step", ["writing", "between", "removing"])
def test_an_overwrite_killed_at_any_step_leaves_a_whole_run_in_the_folder(tmp_path, step, capsys):
    from tsfnn.runfolder import check_run_folder

    out = tmp_path / "run"
    before = _first_run(out)
    env = dict(os.environ, PYTHONPATH=str(ROOT), TSFNN_NUMBA="0")
    writer = subprocess.run([sys.executable, "-c", _WRITER, str(out), step], env=env, capture_output=True, timeout=120)
    assert writer.returncode == -signal.SIGKILL, writer.stderr.decode()
    # what it left beside the folder (and its lock file, which a killed holder cannot remove; a lock file is free)
    hidden = sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".") and p.name != ".run.lock")
    assert hidden and all(name.startswith((".run.new-", ".run.old-")) for name in hidden)
    if step == "between":
        assert not out.exists()  # the earlier run is only in .run.old-PID-*
    # the next run into the folder, without --overwrite: the earlier run (or the new one, once it was in place) is
    # the folder's, whole, and it refuses to replace it
    with pytest.raises(ConfigError, match="holds an earlier run"):
        check_run_folder(out)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith((".run.new-", ".run.old-"))]
    if step == "removing":
        assert _controller_of(out) == "skyhook" and set(_files(out)) == set(before)
    else:
        assert _files(out) == before
    assert ("restored" in capsys.readouterr().err) == (step == "between")


def test_a_failed_rename_back_leaves_the_earlier_run_to_be_restored(tmp_path, monkeypatch, capsys):
    """The second rename and the rename back both fail (a full or failing disk): the earlier run stays whole in its
    hidden folder, and the next check of the folder puts it back."""
    from tsfnn.runfolder import check_run_folder, write_run
    from tsfnn.sim import simulate

    out = tmp_path / "run"
    before = _first_run(out)
    real, calls = os.rename, []

    def rename(a, b):
        calls.append((a, b))
        if len(calls) > 1:
            raise OSError("simulated failure")
        real(a, b)

    monkeypatch.setattr(os, "rename", rename)
    config = experiment_from_mapping({"sim": {"duration": 0.2}, "controller": {"type": "skyhook"}})
    with pytest.raises(OSError, match="simulated failure"):
        write_run(simulate(config), config, out, record=False, figures=False, overwrite=True)
    monkeypatch.setattr(os, "rename", real)
    assert not out.exists() and len(list(tmp_path.glob(".run.old-*"))) == 1
    with pytest.raises(ConfigError, match="holds an earlier run"):
        check_run_folder(out)
    assert _files(out) == before
    assert f"tsfnn: restored {out.absolute()} from .run.old-" in capsys.readouterr().err


def test_an_old_run_beside_a_folder_that_is_not_a_run_is_kept_with_a_notice(tmp_path, capsys):
    from tsfnn.runfolder import check_run_folder

    out = tmp_path / "run"
    before = _first_run(out)
    old = tmp_path / ".run.old-999999999-x"  # a pid that no process has
    os.rename(out, old)
    out.mkdir()
    check_run_folder(out)  # empty: fine to write
    assert _files(old) == before
    assert f"tsfnn: kept {old}" in capsys.readouterr().err


# ------------------------------------------------------------------------------------- one process per folder

_HOLDER = """
import sys, time
from tsfnn.folder_lock import folder_lock
with folder_lock(sys.argv[1]):
    print("held", flush=True)
    time.sleep(60)
"""


def test_a_folder_written_by_another_process_is_refused_with_its_holder(tmp_path, spawn):
    import socket

    path = _sweep(tmp_path, [("good", "none")])
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    holder = spawn([sys.executable, "-c", _HOLDER, str(out)], env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "held\n"
        who = f"pid {holder.pid} on {socket.gethostname()}"
        r = _tsfnn("batch", path, "--out", out, "--resume")
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert f"--out: {out} is being written by another tsfnn ({who})" in r.stderr
        exp = tmp_path / "base.toml"
        r = _tsfnn("run", exp, "--out", out, "--no-record", "--no-figures")
        assert r.returncode == 2 and who in r.stderr, r.stderr
        assert not out.exists()
    finally:
        holder.kill()  # the kernel lets go of a killed holder's lock
        holder.wait()
    assert run_batch(load_sweep(path), out, progress=False).exit_code == 0


def test_a_second_resume_of_a_running_batch_is_refused_and_each_case_runs_once(tmp_path, spawn):
    path = _sweep(tmp_path, [("slow", "wait"), ("good", "none")])
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT), TSFNN_NUMBA="0")
    first = spawn(
        [sys.executable, "-m", "tsfnn.cli", "batch", str(path), "--out", str(out), "--workers", "2", "--quiet"],
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )
    t0 = time.monotonic()
    while not list(tmp_path.glob("pid-slow-*")):
        assert first.poll() is None and time.monotonic() - t0 < 60
        time.sleep(0.02)
    second = _tsfnn("batch", path, "--out", out, "--resume", "--quiet")
    assert second.returncode == 2 and "is being written by another tsfnn" in second.stderr, second.stderr
    (tmp_path / "go").touch()
    _, err = first.communicate(timeout=60)
    assert first.returncode == 0, err
    assert _runs(tmp_path) == {"slow": 1, "good": 1}
    assert not (tmp_path / ".out.lock").exists()  # let go and removed at the end


# ------------------------------------------------------------------------------------------------------- Ray


def _processes_naming(text: str) -> list[int]:
    """The processes whose command line contains ``text`` (Linux /proc)."""
    pids = []
    for p in Path("/proc").iterdir():
        try:
            if p.name.isdigit() and text.encode() in (p / "cmdline").read_bytes():
                pids.append(int(p.name))
        except OSError:
            pass
    return pids


def _start_ray_batch(spawn, tmp_path: Path, path: Path, temp: Path, *extra) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT), TSFNN_NUMBA="0", TMPDIR=str(temp))
    args = ["batch", str(path), "--out", str(tmp_path / "out"), "--engine", "ray", "--workers", "2", *extra]
    return spawn(
        [sys.executable, "-m", "tsfnn.cli", *args],
        env=env,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


@pytest.fixture
def short_tmp():
    """A temp folder of a short name: Ray's socket paths under it must fit the 107 bytes of a Unix socket's."""
    import shutil
    import tempfile

    folder = Path(tempfile.mkdtemp(prefix="tsfnn-t-", dir="/tmp"))
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


@pytest.mark.ray
@pytest.mark.slow
def test_on_ray_a_dead_case_process_costs_only_its_case_and_ray_leaves_nothing(tmp_path, short_tmp, spawn):
    pytest.importorskip("ray")
    path = _sweep(tmp_path, [("segv", "segv"), ("lucky", "wait"), ("good", "none")], package=True)
    proc = _start_ray_batch(spawn, tmp_path, path, short_tmp, "--quiet")
    t0 = time.monotonic()
    while not list(tmp_path.glob("pid-lucky-*")):
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() - t0 < 240
        time.sleep(0.05)
    (session,) = short_tmp.glob("tsfnn-ray-*")  # Ray's session folder, this user's alone while it exists
    assert session.stat().st_mode & 0o777 == 0o700
    (pid_file,) = tmp_path.glob("pid-lucky-*")
    os.kill(int(pid_file.name.split("-")[2]), signal.SIGKILL)  # from outside, as the OOM killer does
    while len(list(tmp_path.glob("pid-lucky-*"))) < 2:  # its second attempt
        assert proc.poll() is None and time.monotonic() - t0 < 240
        time.sleep(0.05)
    (tmp_path / "go").touch()
    _, err = proc.communicate(timeout=240)
    assert proc.returncode == 4, err
    assert "tsfnn: shipping to the Ray workers crashpkg/__init__.py (1 file, " in err
    assert "not shipped: crashpkg/.env" in err
    rows = _rows(tmp_path / "out")
    assert rows["segv"]["status"] == "error" and rows["segv"]["error"].endswith("killed by SIGSEGV (signal 11))")
    assert rows["lucky"]["status"] == "ok" and rows["good"]["status"] == "ok"
    assert _runs(tmp_path) == {"segv": 3, "lucky": 2, "good": 1}
    assert not list(short_tmp.iterdir())  # the session folder removed
    assert not _processes_naming(str(session))  # and its processes gone


@pytest.mark.ray
@pytest.mark.slow
def test_an_interrupted_ray_batch_removes_its_session_and_processes(tmp_path, short_tmp, spawn):
    pytest.importorskip("ray")
    path = _sweep(tmp_path, [("hang", "hang"), ("next", "none")])
    proc = _start_ray_batch(spawn, tmp_path, path, short_tmp)
    t0 = time.monotonic()
    while not list(tmp_path.glob("pid-hang-*")):
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() - t0 < 240
        time.sleep(0.05)
    (session,) = short_tmp.glob("tsfnn-ray-*")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert time.monotonic() - t0 < 300
    assert not list(short_tmp.iterdir())
    assert not _processes_naming(str(session))


def test_only_a_packages_python_files_are_shipped_to_ray(tmp_path, capsys):
    from tsfnn.batch.engine_ray import SHIP_MAX_BYTES, _python_files_of

    pkg = tmp_path / "mypkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / ".git").mkdir()
    (pkg / "__pycache__").mkdir()
    for name, text in {
        "__init__.py": "from .laws import Law\n",
        "laws.py": "class Law: pass\n",
        "sub/more.py": "X = 1\n",
        ".env": "TOKEN=secret\n",
        ".git/config": "[remote]\nurl = https://user:token@example.com\n",
        ".hidden.py": "SECRET = 1\n",
        "notes.txt": "private notes\n",
        "__pycache__/laws.cpython-311.pyc": "",
    }.items():
        (pkg / name).write_text(text)
    (pkg / "data.bin").write_bytes(b"\0" * 3_000_000)
    (pkg / "big.py").write_text("#" * (SHIP_MAX_BYTES + 1))
    (pkg / "link.py").symlink_to(tmp_path / "elsewhere.py")
    (tmp_path / "elsewhere.py").write_text("OUTSIDE = 1\n")
    module = tmp_path / "single.py"
    module.write_text("class C: pass\n")
    staging = tmp_path / "staging"
    staging.mkdir()
    out = _python_files_of([str(pkg), str(module)], staging)
    assert out == [str(staging / "mypkg"), str(module)]
    copied = sorted(str(p.relative_to(staging)) for p in staging.rglob("*") if p.is_file())
    assert copied == ["mypkg/__init__.py", "mypkg/laws.py", "mypkg/sub/more.py"]
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(
        "tsfnn: shipping to the Ray workers mypkg/__init__.py, mypkg/laws.py, mypkg/sub/more.py, single.py (4 files,"
    )
    for name in (
        "mypkg/.git/",
        "mypkg/.env",
        "mypkg/.hidden.py",
        "mypkg/notes.txt",
        "mypkg/data.bin",
        "mypkg/big.py",
        "mypkg/link.py",
    ):
        assert name in line.split("; not shipped: ")[1]


_LOOPBACK_HEAD = """
import sys, ray
ray.init(num_cpus=1, include_dashboard=False)  # multi-node support off (the environment): loopback only
print(ray.get_runtime_context().gcs_address, flush=True)
sys.stdin.read()  # until the test closes stdin
ray.shutdown()
"""


@pytest.mark.ray
@pytest.mark.slow
def test_a_cluster_on_loopback_only_can_be_joined(tmp_path):
    pytest.importorskip("ray")
    path = _sweep(tmp_path, [("good", "none")])
    env = dict(os.environ, PYTHONPATH=str(ROOT), RAY_AUTH_MODE="token", RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")
    head = subprocess.Popen(
        [sys.executable, "-c", _LOOPBACK_HEAD],
        cwd=tmp_path,
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=open(tmp_path / "head.err", "w"),
        text=True,
    )
    try:
        address = head.stdout.readline().strip()
        assert address.startswith("127.0.0.1:"), (tmp_path / "head.err").read_text()  # it listens on loopback
        r = _tsfnn("batch", path, "--out", tmp_path / "out", "--engine", "ray", "--address", address, timeout=300)
        assert r.returncode == 0, r.stderr
        assert _rows(tmp_path / "out")["good"]["status"] == "ok"
    finally:
        head.stdin.close()
        head.wait(timeout=60)
