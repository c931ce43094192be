"""The run of a batch: check the arguments, skip what a resume finds done, write the batch folder as cases finish,
show progress, stop cleanly on Ctrl-C or SIGTERM."""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import ConfigError, dumps_toml, read_toml
from ..folder_lock import folder_lock
from ..interrupts import deferred, signals_as_interrupts
from ..io import atomic_path, atomic_write_text, json_safe, read_json
from ..pack import DEFAULT_PACK, PACK_MIN_ROWS
from ..progress import Progress
from ..provenance import provenance, shareable, sweep_paths
from .engine_local import _run_local, packed_tasks
from .engine_ray import _check_ray_installed, _run_ray, ray_session
from .results import _column_value, _row, _write_results
from .sweep import Case, Sweep, _as_read, _check_timeout

_ENGINES = ("local", "ray")

_KEEP = (None, "trajectories", "recordings")


@dataclass
class BatchResult:
    """What ``run_batch`` did. ``done`` cases finished in this call (``failed`` of them diverged or raised);
    ``skipped`` had finished before (``resume``); ``lost`` did not finish (interrupted, or a worker died)."""

    total: int
    done: int
    failed: int
    skipped: int
    lost: int
    interrupted: bool
    results_path: Path
    elapsed_s: float

    @property
    def exit_code(self) -> int:
        """The CLI's: 130 interrupted; 1 some cases did not finish (run again with resume), whatever the others
        did; 4 every case finished and some failed; 0 every case finished and none failed."""
        if self.interrupted:
            return 130
        if self.lost or self.done + self.skipped < self.total:
            return 1
        return 4 if self.failed else 0


def _resolved_sweep_toml(
    sweep: Sweep,
    engine: str,
    workers: int | None,
    address: str | None,
    keep,
    case_timeout_s: float | None = None,
    out_dir: Path | None = None,
    pack: int = 1,
) -> str:
    # file and base relative to the sweep's folder, dir that folder from the batch folder, when under it
    where = sweep_paths(sweep.path, sweep.base, out_dir)
    data: dict[str, Any] = {
        "sweep": {
            "name": sweep.name,
            "description": sweep.description,
            **where,
            "n_cases": len(sweep.cases),
            "override_keys": list(sweep.override_keys),
            "seed_keys": list(sweep.seed_keys),
        },
        "as_read": _as_read(sweep.raw),
        # case_timeout_s: the limit in force (--case-timeout, else the file's); absent: no limit
        "run": {
            "engine": engine,
            "workers": workers,
            "address": address,
            "keep": keep,
            "case_timeout_s": case_timeout_s,
            "pack": pack,  # cases stepped in one MuJoCo model, at most (tsfnn.pack): the rows do not depend on it
        },
        "provenance": shareable(provenance(started=True), None, out_dir or Path()),  # TSFNN_HOST
    }
    data["case"] = [
        {"id": c.case_id, "name": c.name, "overrides": {k: _column_value(v) for k, v in c.overrides.items()}}
        for c in sweep.cases
    ]
    for c in data["case"]:
        if c["name"] is None:
            del c["name"]
    return dumps_toml(
        data,
        header="# tsfnn batch: the sweep as read, its cases (id and overrides) and provenance.\n"
        "# Each case's whole resolved config is in cases/<id>.json.",
    )


def _remove_stale_temporaries(out_dir: Path) -> None:
    """A batch killed during an atomic write leaves its hidden ``.name.xxxx.tmp`` beside the file; drop them."""
    for folder in (out_dir, out_dir / "cases", *((out_dir / "cases").glob("*/"))):
        for tmp in folder.glob(".*.tmp"):
            tmp.unlink(missing_ok=True)


def _check_args(sweep, out_dir: Path, engine, workers, keep, resume, address=None) -> None:
    if engine not in _ENGINES:
        raise ConfigError("--engine", f"must be one of {', '.join(_ENGINES)}, got {engine!r}")
    if address is not None and engine != "ray":  # else the sweep would run here while meant for a cluster
        raise ConfigError("--address", f"is a Ray cluster's address: it needs --engine ray, got --engine {engine}")
    if keep not in _KEEP:
        raise ConfigError("--keep", f"must be trajectories or recordings, got {keep!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ConfigError("--workers", f"must be an integer >= 1, got {workers!r}")
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError("--out", f"{out_dir} exists and is not a folder")
    if (out_dir / "run.json").is_file():  # a `tsfnn run --overwrite` of it would delete the batch
        raise ConfigError("--out", f"{out_dir} is a run folder (it holds run.json); choose another folder")
    if not resume and any((out_dir / "cases").glob("*.json")):
        raise ConfigError(
            "--out", f"{out_dir} already holds batch results; pass --resume to continue, or choose another folder"
        )
    if keep == "recordings":
        try:
            from .. import recording  # noqa: F401
        except ImportError as err:
            raise ConfigError("--keep", f"recordings need tsfnn.recording, which does not import: {err}") from None
    if engine == "ray":
        _check_ray_installed()


def run_batch(
    sweep: Sweep,
    out_dir: str | Path,
    *,
    engine: str = "local",
    workers: int | None = None,
    address: str | None = None,
    resume: bool = False,
    keep: str | None = None,
    case_timeout_s: float | None = None,
    progress: bool = True,
    mp_start_method: str = "forkserver",
    accept_changed_module: bool = False,
    pack: int | None = None,
) -> BatchResult:
    """Run every case of ``sweep`` and write the batch folder ``out_dir`` (see :mod:`tsfnn.batch`).

    Parameters
    ----------
    sweep : Sweep
        What :func:`load_sweep` returned: every case resolved and validated.
    out_dir : str or Path
        The batch folder: ``results.parquet``, ``cases/``, ``sweep.resolved.toml``.
    engine : {"local", "ray"}
        "local": a process pool of ``workers`` processes (default ``os.cpu_count()``). "ray":
        ``ray.init(address=address)``, or a local Ray of ``workers`` CPUs when ``address`` is None; with an address,
        ``workers`` caps the cases in flight.
    workers : int, optional
        Processes (local) or CPUs (a local Ray).
    address : str, optional
        An existing Ray cluster's address (``"auto"``, ``"ray://head:10001"``).
    resume : bool
        Skip the cases that ``out_dir/cases/<id>.json`` shows finished with status "ok" or "diverged" (a case is
        deterministic: a diverged case diverges again); cases with status "error" (an exception: a bug or a missing
        package, since every config was validated; or a case past ``case_timeout_s``, which may have been raised
        since) run again. Without it, a folder holding results is an error. A resume continues the folder's own
        sweep: a sweep whose cases are not the folder's (``sweep.resolved.toml``) is refused, and so is a controller
        module from outside tsfnn whose file changed (its sha256) since a finished case ran, unless
        ``accept_changed_module``.
    keep : {None, "trajectories", "recordings"}
        What every case keeps: ``cases/<id>/trajectory.parquet`` (and ``recording.rrd``); None takes each case's
        ``keep`` from the sweep file (its ``[[cases]]`` table's, else the sweep's).
    case_timeout_s : float, optional
        Seconds of wall time each case's simulation may take (a finite number > 0); None takes the sweep file's
        ``case_timeout_s`` (None there too: no limit). A case past it stops and is a row with status "error"
        (``timed out: ...``); the batch goes on, and a resume runs it again.
    progress : bool
        A progress bar on stderr (:class:`tsfnn.progress.Progress`).
    mp_start_method : {"forkserver", "spawn"}
        Of the local pool. Never "fork": MuJoCo and fork do not mix.
    accept_changed_module : bool
        Resume although a controller module changed since finished cases ran; the report then names the cases of
        each version of the module.
    pack : int, optional
        Cases stepped in one MuJoCo model (:mod:`tsfnn.pack`), at most: the cases that can share one (the same
        vehicle, plant structure, time step, control period, duration and controller type) go in as few packs of
        up to ``pack`` as they can, of even sizes, a whole number a worker, smaller when that would leave a worker
        idle (:func:`~tsfnn.batch.engine_local.packed_tasks`); the rest run alone. 1: every case alone. None (the
        default): packs of up to :data:`tsfnn.pack.DEFAULT_PACK` that step at least
        :data:`tsfnn.pack.PACK_MIN_ROWS` case-rows (shorter ones run alone: a pack's set-up would cost more than
        it saves). Every case's row is its ``tsfnn run``'s either way.

    Returns
    -------
    BatchResult
        The counts (total, done, skipped, failed, lost), ``interrupted`` and ``exit_code`` (the command line's).

    Raises
    ------
    ConfigError
        For bad arguments, before anything is written; a Ray cluster that cannot be reached at ``address``
        included (Ray is joined or started before the first write).

    Notes
    -----
    Ctrl-C (or SIGTERM) stops cleanly: no new case starts, running ones are cancelled, what finished is kept, and
    the result has ``interrupted = True``.
    """
    t0 = time.perf_counter()
    plan = _plan(sweep, Path(out_dir), engine, workers, address, resume, keep, case_timeout_s, mp_start_method, pack)
    with folder_lock(plan.out_dir):  # one process per batch folder, from the resume's read to the last row
        # Everything up to the Ray connection only reads: a bad --address must leave the folder as it was.
        if resume:
            _check_same_sweep(sweep, plan.out_dir)
        finished = _finished_rows(plan) if resume else {}
        if finished and not accept_changed_module:
            _check_modules_unchanged(sweep, plan.cases_dir, finished)
        todo = [c for c in sweep.cases if c.case_id not in finished]
        # Connected (or started) before the first write; ConfigError naming --address when it cannot be reached.
        if engine == "ray" and todo:
            from ..controllers import shipped_modules

            session = ray_session(workers, address, shipped_modules(c.config.controller for c in todo))
        else:
            session = contextlib.nullcontext()
        with session as ray:
            bar = Progress("batch", len(sweep.cases), unit="cases", enabled=progress, initial=len(finished))
            folder = _BatchFolder(plan, finished, bar)
            folder.open()
            lost, interrupted = folder.run(todo, ray)
    return BatchResult(
        total=len(sweep.cases),
        done=folder.done,
        failed=folder.failed,
        skipped=len(finished),
        lost=lost,
        interrupted=interrupted,
        results_path=plan.results_path,
        elapsed_s=time.perf_counter() - t0,
    )


@dataclass(frozen=True)
class _Plan:
    """A batch's checked arguments: what runs where, what each case keeps, its time limit."""

    sweep: Sweep
    out_dir: Path
    engine: str
    workers: int | None
    address: str | None
    resume: bool
    keep: str | None  # the most any case keeps: "recordings" > "trajectories" > None
    keep_of: dict[str, str | None]  # case id -> what that case keeps
    case_timeout_s: float | None
    mp_start_method: str
    pack: int | None = None  # cases stepped in one MuJoCo model, at most (None: DEFAULT_PACK, long packs only)

    @property
    def cases_dir(self) -> Path:
        return self.out_dir / "cases"

    @property
    def results_path(self) -> Path:
        return self.out_dir / "results.parquet"


def _plan(sweep, out_dir, engine, workers, address, resume, keep, case_timeout_s, mp_start_method, pack=None) -> _Plan:
    """The checked arguments of run_batch (ConfigError naming the argument otherwise); nothing is written."""
    if pack is not None and (not isinstance(pack, int) or isinstance(pack, bool) or pack < 1):
        raise ConfigError("--pack", f"must be a whole number of cases >= 1, got {pack!r}")
    keep_of = {c.case_id: keep if keep is not None else c.keep for c in sweep.cases}  # --keep overrides the file
    kept = set(keep_of.values())
    most = "recordings" if "recordings" in kept else ("trajectories" if "trajectories" in kept else None)
    _check_args(sweep, out_dir, engine, workers, most, resume, address)
    # --case-timeout overrides the file's case_timeout_s
    timeout = _check_timeout(case_timeout_s, "--case-timeout") if case_timeout_s is not None else sweep.case_timeout_s
    if mp_start_method not in ("forkserver", "spawn"):
        raise ConfigError("mp_start_method", f"must be 'forkserver' or 'spawn', got {mp_start_method!r}")
    return _Plan(sweep, out_dir, engine, workers, address, resume, most, keep_of, timeout, mp_start_method, pack)


def _check_same_sweep(sweep: Sweep, out_dir: Path) -> None:
    """A resume continues the folder's sweep (its ``sweep.resolved.toml``): the same name, and every case the folder
    holds still in it (the sweep may have grown: a resume runs the new cases). Else a ConfigError on ``--resume``:
    two sweeps' rows would mix in one table."""
    resolved = out_dir / "sweep.resolved.toml"
    if not resolved.is_file():
        return
    data = read_toml(resolved)
    theirs = {c.get("id") for c in data.get("case", []) if isinstance(c, dict)}
    ours = {c.case_id for c in sweep.cases}
    name = (data.get("sweep") or {}).get("name")
    gone = theirs - ours
    if name != sweep.name or gone:
        why = f"this sweep is {sweep.name!r}" if name != sweep.name else f"{len(gone)} of its cases are not in this one"
        raise ConfigError(
            "--resume",
            f"{out_dir} holds the batch of sweep {name!r} ({len(theirs)} cases) and {why}: resume it with its own "
            "sweep (it may add cases), or choose another --out",
        )


def _check_modules_unchanged(sweep: Sweep, cases_dir: Path, finished: dict[str, dict[str, Any]]) -> None:
    """A ConfigError on ``--resume`` when a controller module from outside tsfnn (or an FMU file) that finished
    cases ran with has changed since (its sha256 in their case files against the file's now)."""
    from ..controllers import controller_source

    now: dict[str, str | None] = {}
    by_id = {c.case_id: c for c in sweep.cases}
    for case_id in finished:
        try:
            prov = read_json(cases_dir / f"{case_id}.json").get("provenance") or {}
        except (ConfigError, AttributeError):  # unreadable or not a case file: nothing to compare
            continue
        then, module = prov.get("controller_sha256"), prov.get("controller_module")
        if then is None or module is None:
            continue
        if module not in now:
            source = controller_source(by_id[case_id].config.controller) or {}
            now[module] = source.get("controller_sha256")
        if now[module] is not None and now[module] != then:
            raise ConfigError(
                "--resume",
                f"{module} changed since case {case_id} ran (sha256 {then[:12]} then, {now[module][:12]} now); "
                "its finished cases would mix two versions: pass --accept-changed-module to resume anyway, or run "
                "into another --out",
            )


def _finished_rows(plan: _Plan) -> dict[str, dict[str, Any]]:
    """The rows of the cases a resume skips, by case id: those whose case file says "ok" or "diverged"."""
    ids = {c.case_id for c in plan.sweep.cases}
    rows: dict[str, dict[str, Any]] = {}
    for f in plan.cases_dir.glob("*.json"):
        if f.stem in ids:
            try:
                row = json.loads(f.read_text())["row"]
            except (json.JSONDecodeError, KeyError):  # cannot happen with atomic writes; run it again
                continue
            # "ok" and "diverged" are results of the physics and would repeat; an "error" is an exception (a bug,
            # a missing package: the configs were all validated) or a case_timeout_s reached (the limit may be
            # higher now), so a resume gives it another go.
            if row.get("status") != "error":
                rows[f.stem] = {sys.intern(k): v for k, v in row.items()}  # one string of each column name
    return rows


#: The results table is rewritten whole (atomically: it is a whole table at every instant), at a cost that grows
#: with its rows. A rewrite comes at least ``_REWRITE_MIN_S`` after the last one ended, and at least
#: ``_REWRITE_SPACING`` times as long as the last one took: rewriting then takes about 1 / (1 +
#: ``_REWRITE_SPACING``) of the batch's time however many cases it has (a little more while the table grows fast:
#: each rewrite has the rows of the last and those since), O(n) overall, where a rewrite every second would be
#: O(n^2) in the cases (each rewrite O(n), n of them). A row is at most max(``_REWRITE_MIN_S``,
#: ``_REWRITE_SPACING`` x the last rewrite's time) behind in the table (10,000 rows: about 5 s on a machine at
#: rest); its case file is written as the case ends.
_REWRITE_MIN_S = 1.0
_REWRITE_SPACING = 50.0


class _BatchFolder:
    """The batch folder while its cases run: each finished case's artefacts and case file, the results table
    (rewritten as :data:`_REWRITE_MIN_S` and :data:`_REWRITE_SPACING` say, and at the end), the progress bar, the
    version warnings.

    The engines call ``on_record(case, record)`` for each finished case, ``tick()`` about once a second and
    ``message(text)`` for a line of their own.
    """

    def __init__(self, plan: _Plan, finished: dict[str, dict[str, Any]], progress: Progress):
        self.plan, self.sweep, self.progress = plan, plan.sweep, progress
        self.rows = dict(finished)  # case id -> results row, of every case finished so far
        self.order = {c.case_id: i for i, c in enumerate(self.sweep.cases)}
        self.done = self.failed = 0
        self.last_flush = -math.inf
        self.last_flush_s = 0.0  # how long the last rewrite of the table took, s
        self.dirty = False  # a row not yet in the table
        self.driver_provenance = provenance()
        self.warned: set[str] = set()

    def open(self) -> None:
        """From here on the folder is written: the cases folder, sweep.resolved.toml, the table of what is done."""
        plan = self.plan
        plan.cases_dir.mkdir(parents=True, exist_ok=True)
        if plan.resume:
            _remove_stale_temporaries(plan.out_dir)
        atomic_write_text(
            plan.out_dir / "sweep.resolved.toml",
            _resolved_sweep_toml(
                self.sweep,
                plan.engine,
                plan.workers,
                plan.address,
                plan.keep,
                plan.case_timeout_s,
                plan.out_dir,
                DEFAULT_PACK if plan.pack is None else plan.pack,
            ),
        )
        self.flush()

    def run(self, todo: list[Case], ray) -> tuple[int, bool]:
        """Run ``todo`` on the plan's engine, in packs of up to ``plan.pack`` cases; returns (cases lost,
        interrupted). The table is whole at the end."""
        plan = self.plan
        interrupted = False
        n_workers = plan.workers or (os.cpu_count() or 1)
        size, min_rows = (DEFAULT_PACK, PACK_MIN_ROWS) if plan.pack is None else (plan.pack, 0)
        tasks = packed_tasks(todo, size, min_rows, n_workers)
        try:
            with signals_as_interrupts(sigterm=True):  # SIGTERM (a scheduler, ``kill``) stops it as Ctrl-C does
                if tasks and plan.engine == "local":
                    workers = min(plan.workers or os.cpu_count() or 1, len(tasks))
                    _run_local(tasks, workers, plan.mp_start_method, plan.keep_of, plan.case_timeout_s, self)
                elif tasks:
                    _run_ray(ray, tasks, plan.workers, plan.keep_of, plan.case_timeout_s, self)
        except KeyboardInterrupt:  # the cases' code runs in other processes: this is a signal to this one
            interrupted = True
        finally:
            self.flush()
        # what did not finish, whatever the reason: the exit code says so (never 0 for a half-finished batch)
        lost = len(self.sweep.cases) - len(self.rows)
        self.progress.close()
        if interrupted:
            self.message(
                f"tsfnn: interrupted; {len(self.rows)} of {len(self.sweep.cases)} cases kept in {plan.results_path}"
            )
        elif lost:
            self.message(f"tsfnn: {lost} of {len(self.sweep.cases)} cases did not finish; run again with --resume")
        return lost, interrupted

    def flush(self) -> None:
        """Rewrite the results table from every row so far (in the sweep's order)."""
        t0 = time.perf_counter()
        ordered = sorted(self.rows.values(), key=lambda r: self.order[r["case_id"]])
        _write_results(self.plan.results_path, ordered, self.sweep.override_keys, self.sweep.seed_keys)
        self.last_flush = time.perf_counter()
        self.last_flush_s = self.last_flush - t0
        self.dirty = False

    def on_record(self, case: Case, record: dict[str, Any]) -> None:
        """A finished case: its artefacts, then its case file (the record of truth, written last), then its row."""
        cases_dir = self.plan.cases_dir
        for fname, blob in (record.pop("files", None) or {}).items():
            with atomic_path(cases_dir / case.case_id / fname) as tmp:
                tmp.write_bytes(blob)
        doc = _case_document(case, record, self.sweep, cases_dir)
        # The case file is the record of truth; written last, so its presence means everything of the case is there.
        # A Ctrl-C between it and its row would leave a case file the table lacks: it waits for the row (a pack's
        # records arrive in a burst, so the window is not small).
        with deferred():
            atomic_write_text(cases_dir / f"{case.case_id}.json", json.dumps(doc, indent=1, allow_nan=False) + "\n")
            self.add_row(doc["row"])
        if record.get("provenance"):  # none when its worker died: nothing to compare
            self._warn_on_version_mismatch(record["provenance"])

    def add_row(self, row: dict[str, Any]) -> None:
        """A finished case's results row (its case file written): counted, and in the table at a tick to come."""
        self.rows[row["case_id"]] = row
        self.done += 1
        if row["status"] != "ok":
            self.failed += 1
        self.dirty = True
        self.tick()

    def tick(self) -> None:
        # A row waits for a tick (the engines tick about once a second), not for the next case to finish (which may
        # take hours); the table is rewritten no sooner than the spacing that keeps its cost O(n) overall.
        wait_s = max(_REWRITE_MIN_S, _REWRITE_SPACING * self.last_flush_s)
        if self.dirty and time.perf_counter() - self.last_flush >= wait_s:
            self.flush()
        skipped = len(self.rows) - self.done
        self.progress.note(f"{self.failed} failed" + (f", {skipped} skipped" if skipped else ""))
        self.progress.update(len(self.rows))

    def message(self, text: str) -> None:
        """A line on stderr, also without a progress bar: --quiet silences progress, never errors or warnings."""
        if self.progress.enabled:
            self.progress.message(text)
        else:
            print(text, file=sys.stderr, flush=True)

    def _warn_on_version_mismatch(self, prov: dict[str, Any]) -> None:
        for k in ("tsfnn", "git_commit", "mujoco", "numpy"):
            if prov.get(k) != self.driver_provenance.get(k) and k not in self.warned:
                self.warned.add(k)
                self.message(
                    f"tsfnn: warning: a worker has {k} {prov.get(k)!r}, this process {self.driver_provenance.get(k)!r}"
                )


def _case_document(case: Case, record: dict[str, Any], sweep: Sweep, cases_dir: Path) -> dict[str, Any]:
    """The case file ``cases/<id>.json``: the record, the case's overrides and resolved config, its results row;
    the controller's file in its provenance relative to the sweep's folder where it and ``cases_dir`` lie under it
    (:func:`tsfnn.provenance.shareable`)."""
    row = _row(case, record, sweep.override_keys)
    return {
        "case_id": case.case_id,
        "name": case.name,
        "status": record["status"],
        "error": record.get("error"),
        "traceback": record.get("traceback"),
        "wall_s": record.get("wall_s"),
        "overrides": json_safe(case.overrides),
        "seed_keys": list(sweep.seed_keys),
        "metrics": json_safe(record.get("metrics") or {}),
        "row": json_safe(row),
        "config": case.mapping,
        "provenance": shareable(record.get("provenance"), (sweep.path or sweep.base).parent, cases_dir),
    }
