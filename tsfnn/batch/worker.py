"""One case in a worker process: simulate it from its resolved mapping and return its record (never raising for a
failing case), with the worker's provenance; the worker's set-up (Ctrl-C, orphan watch, warm-up); the loop of a
worker process that runs the cases its parent sends (:func:`serve`) and the words for how one died
(:func:`how_it_died`)."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path
from typing import Any, Callable

from ..config import ConfigError, experiment_from_mapping
from ..interrupts import from_signal
from ..provenance import provenance, user_traceback

#: How many times a case is started in all when its worker process dies while running it (an OOM kill, a
#: segfault in native code, ``os._exit``): after the last, the case is an "error" row saying how the worker died.
_MAX_ATTEMPTS = 3


def _init_worker(driver_pid: int | None = None, search_dirs: tuple[str, ...] = ()) -> None:
    # Ctrl-C goes to the whole process group; the parent decides what to stop, so workers ignore it (no tracebacks
    # from every worker, and a case is never half-recorded as an error).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from ..controllers import add_search_dir

    for folder in search_dirs:  # where the driver found import-path controllers' modules (beside the sweep)
        add_search_dir(folder)
    if driver_pid is not None:
        # A pool worker holds both ends of its task queue and, under the forkserver, the forkserver's liveness
        # pipe: when the batch process is killed (SIGKILL, OOM) nothing tells the worker, which would wait forever
        # and keep the forkserver alive too (measured: both outlive a SIGKILLed batch). So it watches.
        threading.Thread(target=_exit_with, args=(driver_pid,), daemon=True, name="tsfnn-orphan-watch").start()


def _exit_with(pid: int) -> None:
    while True:
        time.sleep(1.0)
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            os._exit(1)
        except PermissionError:  # alive, owned by another user (cannot happen for our own parent)
            pass


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


class _CaseTimeout(Exception):
    """Raised from simulate's progress callback when a case passes its wall-time limit (caught by run_case)."""


def _timeout_watch(t0: float, limit: float, duration: float) -> Callable[[float], None]:
    """simulate's progress callback that raises _CaseTimeout once ``limit`` s of wall time since ``t0`` are gone.

    simulate calls it about every 1 % of the run (Python and compiled loops alike), so a case stops within about
    1 % of its run past the limit. Not at the final call (fraction 1): the simulation is whole by then.
    """

    def check(fraction: float) -> None:
        if fraction < 1.0 and time.perf_counter() - t0 > limit:
            raise _CaseTimeout(
                f"timed out: case_timeout_s = {limit:g} s of wall time reached at "
                f"t = {fraction * duration:.6g} s of {duration:g} s"
            )

    return check


def run_case(
    case_id: str,
    mapping: dict[str, Any],
    keep: str | None = None,
    case_timeout_s: float | None = None,
    on_event: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Simulate one case from its resolved mapping; return its record (never raises for a failing case).

    The record: ``case_id``, ``status``, ``error``, ``traceback``, ``wall_s``, ``metrics``, ``provenance`` and
    ``files`` (name -> bytes of the kept artefacts; the parent writes them, so that a remote Ray worker needs no
    access to the batch folder).

    ``case_timeout_s``: a limit on the case's wall time, checked during the simulation (about every 1 % of the
    run); past it the simulation stops and the record has status "error", the error ``timed out: ...`` (the limit
    and the simulated time reached) and no traceback. The metrics after the simulation are not limited.

    ``on_event``: called with "started" when the case starts (after the worker's warm-up) and "simulated" when its
    simulation has ended, so that the parent can time the simulation alone (:func:`serve`).

    Any exception of the case's code is its record, ``SystemExit``, ``KeyboardInterrupt`` and ``GeneratorExit``
    included: only a signal to this process (:func:`tsfnn.interrupts.from_signal`) goes on up.
    """
    _warm_up()
    event = on_event or (lambda name: None)
    t0 = time.perf_counter()
    event("started")
    record = _new_record(case_id)
    files: dict[str, bytes] = {}
    config = None
    try:
        from ..metrics import compute_metrics
        from ..plant import quiet_mujoco_log
        from ..sim import simulate

        quiet_mujoco_log()  # this process runs tsfnn's cases: no MUJOCO_LOG.TXT in its working directory
        config = experiment_from_mapping(mapping)
        watch = None if case_timeout_s is None else _timeout_watch(t0, case_timeout_s, config.sim.duration)
        traj = simulate(config, progress=watch)  # a divergence comes with its hint (diagnostics.diagnose)
        event("simulated")
        _score(record, files, traj, config, keep, case_id, compute_metrics)
    except _CaseTimeout as err:  # the user's limit, not a bug: no traceback
        record["error"] = _one_line(str(err))
    except ConfigError as err:
        record["error"] = _one_line(f"invalid configuration: {err}")
    except BaseException as err:  # noqa: BLE001 - a case that raises is a row with its error; the batch goes on
        _raised_into(record, err)
    record["wall_s"] = time.perf_counter() - t0
    record["provenance"] = provenance(config)  # this worker's: the batch warns when it differs from its own
    record["files"] = files
    return record


def _new_record(case_id: str) -> dict[str, Any]:
    """A case's record before it has run: an error until its run says otherwise."""
    return {"case_id": case_id, "status": "error", "error": None, "traceback": None, "metrics": {}}


def _raised_into(record: dict[str, Any], err: BaseException) -> None:
    """An exception of the case's code into its record (its type, message and the user's frames); a signal to this
    process (:func:`tsfnn.interrupts.from_signal`) is raised again."""
    if from_signal(err):
        raise err
    record["error"] = _one_line(f"{type(err).__name__}: {err}")
    record["traceback"] = user_traceback(err)


def _score(record, files, traj, config, keep, case_id: str, compute_metrics) -> None:
    """A simulated case's status, error or metrics, and its kept files, into its record."""
    if traj.divergence is None:
        record["status"] = "ok"
        record["metrics"] = {k: float(v) for k, v in compute_metrics(traj, config).items()}
    else:
        record["status"] = "diverged"
        record["error"] = _one_line(traj.divergence.message())
    if keep in ("trajectories", "recordings"):
        files.update(_artefacts(traj, config, keep, case_id))


def run_pack(task, on_event: Callable[..., None] | None = None) -> list[tuple[str, dict[str, Any]]]:
    """The cases of ``task`` (``(case_id, mapping, keep, case_timeout_s)`` each) stepped in one MuJoCo model
    (:class:`tsfnn.pack.SimulationPack`); returns ``(case_id, record)`` of each, in order, as :func:`run_case`'s.

    ``on_event("pack", case_ids)`` is called when the pack starts stepping (the parent then knows that a death from
    here is the pack's: it runs the cases again alone, so that only the culprit is charged). What cannot share the
    pack runs alone, here, through :func:`run_case` (its own events): a case whose config or controller cannot be
    built, all of them when the cases cannot share one model. The pack's wall-time limit is the sum of its cases'
    ``case_timeout_s``; past it, or after MuJoCo reset the pack's model, each case runs again alone.
    """
    _warm_up()
    from ..metrics import compute_metrics
    from ..plant import quiet_mujoco_log
    from ..sim import Simulation

    quiet_mujoco_log()

    def alone(cases):
        for case_id, mapping, keep, timeout_s in cases:
            ev = (lambda name, case_id=case_id: on_event(name, case_id)) if on_event else None
            records[case_id] = run_case(case_id, mapping, keep, timeout_s, on_event=ev)

    records: dict[str, dict[str, Any]] = {}
    built = []  # (case, its simulation, built but not stepped)
    t0 = time.perf_counter()
    for case in task:
        try:
            built.append((case, Simulation(experiment_from_mapping(case[1]))))
        except BaseException as err:  # noqa: BLE001 - it runs alone, where its error is its row
            if from_signal(err):
                raise
            alone([case])
    if built and _stepped(built, on_event or (lambda *a: None)):
        wall_s = (time.perf_counter() - t0) / len(built)  # the pack's, shared
        for (case_id, _, keep, _), sim in built:
            record, files = _new_record(case_id), {}
            try:
                traj = sim.trajectory()
                _score(record, files, traj, traj.config, keep, case_id, compute_metrics)
            except BaseException as err:  # noqa: BLE001 - as run_case's
                _raised_into(record, err)
            records[case_id] = {**record, "wall_s": wall_s, "provenance": provenance(sim.config), "files": files}
    else:
        alone([case for case, _ in built])
    return [(c[0], records[c[0]]) for c in task]


def _stepped(built, event) -> bool:
    """Step the simulations of ``built`` ((case, simulation) pairs) in one pack; whether they were (not when they
    cannot share a model, when the pack passed its cases' summed time limit or MuJoCo reset it). Closes them."""
    from ..pack import SimulationPack
    from ..sim import PackReset

    sims = [sim for _, sim in built]
    try:
        try:
            pack = SimulationPack(sims)
        except ValueError:
            return False
        limits = [case[3] for case, _ in built]
        watch = (
            None if None in limits else _timeout_watch(time.perf_counter(), sum(limits), sims[0].config.sim.duration)
        )
        event("pack", [case[0] for case, _ in built])
        try:
            pack.run(watch)
        except (PackReset, _CaseTimeout):
            return False
        finally:
            pack.close()  # its Python controllers' calls forgotten (the process serves more tasks)
        return True
    finally:
        for sim in sims:
            sim.close()


def serve(conn, driver_pid: int | None = None, search_dirs: tuple[str, ...] = ()) -> None:
    """A worker process's life: run the tasks that arrive on ``conn`` until it closes (or sends None).

    A task is a tuple of cases ``(case_id, mapping, keep, case_timeout_s)``: one case, or a pack of several
    (:func:`run_pack`). For a case run alone, the process sends ``("started", case_id)`` when it starts,
    ``("simulated", case_id)`` when its simulation has ended, and ``("record", case_id, record)``; for a pack,
    ``("pack", case_ids)`` when it starts stepping, then a record for each. So the parent knows at every instant
    what this process is running: when it dies running a case alone, that case alone is charged, and the cases of
    its task that had not started are simply sent again; when it dies stepping a pack, none is charged and each case
    of the pack not yet recorded runs again alone.
    """
    _init_worker(driver_pid, search_dirs)
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if task is None:
            return
        if len(task) > 1:  # a pack: its records are sent as they are ready, in order
            for case_id, record in run_pack(task, on_event=lambda name, ids: conn.send((name, ids))):
                conn.send(("record", case_id, record))
            continue
        for case_id, mapping, keep, timeout_s in task:

            def event(name: str, case_id=case_id) -> None:
                conn.send((name, case_id))

            record = run_case(case_id, mapping, keep, timeout_s, on_event=event)
            conn.send(("record", case_id, record))


def died_record(case_id: str, how: str, attempts: int) -> dict[str, Any]:
    """The record of a case whose worker process died ``attempts`` times while running it (the last time: ``how``)."""
    times = "once" if attempts == 1 else f"{attempts} times"
    return {
        "case_id": case_id,
        "status": "error",
        "error": f"the worker process died {times} while running this case (the last time {how})",
        "traceback": None,
        "metrics": {},
        "wall_s": None,
        "provenance": None,  # the worker's is unknown: it is gone
        "files": {},
    }


def timed_out_record(case_id: str, limit_s: float, wall_s: float) -> dict[str, Any]:
    """The record of a case whose simulation passed ``case_timeout_s`` without returning to the timeout check (a
    ``compute`` or a native call that never ends): its worker process was ended."""
    return {
        "case_id": case_id,
        "status": "error",
        "error": f"timed out: case_timeout_s = {limit_s:g} s of wall time reached and the case did not stop "
        f"(its worker process was ended after {wall_s:.3g} s)",
        "traceback": None,
        "metrics": {},
        "wall_s": wall_s,
        "provenance": None,
        "files": {},
    }


def timeout_grace_s(limit_s: float) -> float:
    """How long past ``case_timeout_s`` a parent waits for the case's own check (about every 1 % of the run)
    before it ends the worker process: the check gives the better message (the simulated time reached)."""
    return max(2.0, 0.1 * limit_s)


def how_it_died(exitcode: int | None) -> str:
    """A process's end in words from its exit code (negative: the signal): "killed by SIGKILL (signal 9)"."""
    if exitcode is None:
        return "ended without an exit code"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = "an unknown signal"
        return f"killed by {name} (signal {-exitcode})"
    return f"exited with code {exitcode}"


_WARM = False

PRELOAD = (
    "tsfnn.sim",
    "tsfnn.metrics",
    "tsfnn.runfolder",
    "tsfnn.linear_model",
    "pyarrow.parquet",
    "tsfnn.batch.forkserver_preload",
)  # the last runs _warm_up() in the forkserver: its workers are forked warm
"""The modules the forkserver imports before it forks the workers, so that a worker starts in milliseconds, not
seconds. Not scipy.signal: only ISO 8608 roads use it (the chirp-z transform), and two workers importing it on their
first such case take the same wall time as the forkserver importing it once, while every other batch is spared it."""


def _warm_up() -> None:
    """Once per worker process (or once in the forkserver, whose forked workers inherit it): 10 ms runs of the
    passive car and of the T-S FNN through simulate and compute_metrics, so that imports done on first use and the
    numba kernels' load from their cache (about 0.4 s) are not paid by each worker's first case. Not a pack: its
    set-up (up to 0.1 s a kind, 0.25 s more for a Python controller's: :data:`tsfnn.pack.PACK_MIN_ROWS`) is paid
    by the worker that runs one, so that a batch of cases alone does not pay it."""
    global _WARM
    if _WARM:
        return
    _WARM = True
    try:
        from ..controllers.fuzzy_neural.controller import NUMBA
        from ..metrics import compute_metrics
        from ..sim import simulate

        # the T-S FNN on numba even for this short run (NUMBA.forced): the cases long enough to use it find it loaded
        forced, NUMBA.forced = NUMBA.forced, NUMBA.enabled
        try:
            for controller in ({"type": "passive"}, {"type": "tsfnn"}):
                config = experiment_from_mapping({"sim": {"duration": 0.01}, "controller": controller})
                compute_metrics(simulate(config), config)
        finally:
            NUMBA.forced = forced
        provenance()  # its versions and git commit, once for every worker forked from here
    except Exception:  # noqa: BLE001 - only a warm-up; the case itself reports any real problem
        pass


def _artefacts(traj, config, keep: str, case_id: str) -> dict[str, bytes]:
    """The kept files of a case; its Parquet files carry the run's identity (label: the case id), as a run's do."""
    import tempfile

    import pyarrow.parquet as pq

    from ..runfolder import signals_table, trajectory_table

    out = {}
    with tempfile.TemporaryDirectory(prefix="tsfnn-case-") as tmp:
        p = Path(tmp) / "trajectory.parquet"
        pq.write_table(trajectory_table(traj, config, case_id), p)
        out["trajectory.parquet"] = p.read_bytes()
        signals = signals_table(
            traj, config, case_id
        )  # the controller's internals: the comparison recording's internals/
        if signals is not None:
            p = Path(tmp) / "signals.parquet"
            pq.write_table(signals, p)
            out["signals.parquet"] = p.read_bytes()
        if keep == "recordings":
            from ..recording import write_recording

            r = Path(tmp) / "recording.rrd"
            write_recording(traj, config, r)
            out["recording.rrd"] = r.read_bytes()
    return out
