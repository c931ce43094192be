"""The run folder contract: what ``tsfnn run`` writes. A run folder holds exactly one run, whole or not at all.

    DIR/trajectory.parquet     one row per physics step, exactly the columns of tsfnn.sim.COLUMNS (SI units)
    DIR/metrics.json           flat object of named metrics, units in the names
    DIR/config.resolved.toml   the whole configuration after defaults and overrides, plus [provenance]
    DIR/recording.rrd          the rerun recording (unless --no-record)
    DIR/figures/*.png          the paper's figures for this run

Extensions (other tools may ignore them): ``DIR/signals.parquet`` (t and the controller's internals, when it has
any) and ``DIR/run.json`` (status "ok" | "diverged", the divergence message, wall time, MuJoCo warnings).

The Parquet files carry the unit of each column and the run's label (the folder's name), controller type and config
hash in their metadata (:mod:`tsfnn.tablemeta`).

:func:`write_run` writes every file into a new hidden folder beside ``DIR`` and renames it onto ``DIR`` only when
all are written: an error or a kill midway leaves ``DIR`` as it was. ``DIR`` must be absent or empty
(:func:`check_run_folder`), or, with ``overwrite``, hold an earlier run: that one is kept until the new one is
complete, then replaced whole (no file of it stays beside the new files). The replacement is two renames (``DIR``
to ``.DIR.old-PID-*``, the new folder to ``DIR``), then the removal of the old folder; a process killed between the
renames leaves the earlier run whole in ``.DIR.old-PID-*``, and the next write (or check) of ``DIR`` puts it back
(:func:`recover_stages`). A folder is written by one process at a time (:mod:`tsfnn.folder_lock`).
"""

from __future__ import annotations

import contextlib
import glob
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from .config import ConfigError, ExperimentConfig, config_hash, dumps_toml, to_mapping
from .controllers import signal_units
from .folder_lock import folder_lock
from .io import DiskFullError, atomic_path, atomic_write_text, json_safe
from .metrics import compute_metrics
from .provenance import git_commit, provenance, shareable
from .sim import COLUMNS, Trajectory
from .tablemeta import TRAJECTORY_UNITS, annotate, float64_column
from .trajectory import unit_of, vehicle_columns

__all__ = ["write_run", "check_run_folder", "RUN_FILES", "provenance", "git_commit", "trajectory_table", "json_safe"]


def resolved_toml(config: ExperimentConfig, experiment_dir: Path | None = None, folder: Path | None = None) -> str:
    """``config.resolved.toml``: the configuration and its ``[provenance]``, whose controller file is relative to
    ``experiment_dir`` where it and the run folder ``folder`` lie under it (:func:`tsfnn.provenance.shareable`)."""
    data = to_mapping(config)
    data["provenance"] = provenance(config)
    if folder is not None:
        data["provenance"] = shareable(data["provenance"], experiment_dir, folder)
    return dumps_toml(
        data, header="# tsfnn: the resolved experiment (defaults + file + --set). Units: see docs/experiments.md."
    )


#: The files by which a folder is known to hold a tsfnn run (any one of them).
RUN_FILES = ("run.json", "config.resolved.toml", "trajectory.parquet", "metrics.json")


def run_identity(config: ExperimentConfig, label: str | None) -> dict[str, str | None]:
    """The metadata of a run's Parquet files: its label, controller type and config hash."""
    controller = getattr(config.controller, "TYPE", type(config.controller).__name__)
    return {"label": label, "controller": controller, "config_hash": config_hash(config)}


def trajectory_table(traj: Trajectory, config: ExperimentConfig | None = None, label: str | None = None) -> pa.Table:
    """The contract's COLUMNS first, then the extra columns of a non-ideal plant (``*_meas``, ``F_bump``).

    Each column carries its unit; with ``config`` the table carries the run's identity (:func:`run_identity`).
    """
    identity = run_identity(config, label) if config is not None else {}
    if traj.vehicle_type != "quarter_car":  # a half or full car: its own columns (tsfnn.trajectory.vehicle_columns)
        names, units = vehicle_columns(traj.vehicle_type)
        names += tuple(c for c in traj.column_names if c not in units)  # its non-ideal plant's, in their order
        units = {**units, **{c: unit_of(c) for c in names if c not in units}}
        table = pa.Table.from_arrays([float64_column(traj.columns[c]) for c in names], names=list(names))
        return annotate(table, units, **identity)
    names = COLUMNS + tuple(c for c in traj.column_names if c not in COLUMNS)
    table = pa.Table.from_arrays([float64_column(traj.columns[c]) for c in names], names=list(names))
    return annotate(table, TRAJECTORY_UNITS, **identity)


def check_run_folder(path: str | Path, overwrite: bool = False) -> Path:
    """Refuse (ConfigError on ``--out``) a folder :func:`write_run` must not write: checked before any work.

    Absent or empty: fine. Holding a run (any of :data:`RUN_FILES`): only with ``overwrite``. Anything else (a
    file, a batch folder, a folder of other files): never, ``overwrite`` replaces a run folder, nothing else.
    An earlier run that a killed ``--overwrite`` left beside a missing folder is put back first
    (:func:`recover_stages`), so it counts as the earlier run it is. Call it holding the folder's lock
    (:func:`tsfnn.folder_lock.folder_lock`), as :func:`write_run` does.
    """
    out = Path(path)
    recover_stages(out.absolute())
    if not out.is_dir():
        return out
    entries = sorted(p.name for p in out.iterdir())
    if not entries:
        return out
    if not any(name in entries for name in RUN_FILES):
        raise ConfigError("--out", f"{path} is a folder of other files, not a run folder; give a new or empty folder")
    if "sweep.resolved.toml" in entries or "cases" in entries:  # --overwrite would delete the batch's results
        raise ConfigError("--out", f"{path} holds a batch's results beside a run; give a new or empty folder")
    if not overwrite:
        raise ConfigError("--out", f"{path} holds an earlier run; give a new folder, or --overwrite to replace it")
    return out


def signals_table(traj: Trajectory, config: ExperimentConfig | None = None, label: str | None = None):
    """``t`` and the controller's internals (``signals.parquet``), or None when the controller has none."""
    if not traj.signals:
        return None
    cols = {"t": float64_column(traj.columns["t"])}
    cols.update({k: float64_column(v) for k, v in traj.signals.items()})
    # A controller's internals have the units its config declares (an FMU's model description), else "" (unknown)
    # rather than a guess.
    declared = signal_units(config.controller) if config is not None else {}
    units = {"t": "s", **{k: declared.get(k, "") for k in traj.signals}}
    identity = run_identity(config, label) if config is not None else {}
    return annotate(pa.Table.from_arrays(list(cols.values()), names=list(cols)), units, **identity)


def write_run(
    traj: Trajectory,
    config: ExperimentConfig,
    out_dir: str | Path,
    *,
    record: bool = True,
    figures: bool = True,
    overwrite: bool = False,
    experiment: str | Path | None = None,
) -> dict[str, float]:
    """Write the run folder for a finished (or diverged) run; returns the metrics.

    ``experiment``: the file ``config`` was read from; a controller file under its folder is then recorded relative
    to that folder when the run folder lies under it too (:func:`tsfnn.provenance.shareable`), else absolute.

    Everything is written into a hidden folder beside ``out_dir`` first, which then replaces ``out_dir`` (an empty
    folder, or with ``overwrite`` an earlier run) by renames: the old run stays whole until the new one is.
    """
    out = Path(out_dir).absolute()
    with folder_lock(out):
        out = check_run_folder(out, overwrite)
        out.parent.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.new-{os.getpid()}-", dir=out.parent))
        try:
            os.chmod(stage, 0o777 & ~_umask())  # mkdtemp makes 0700; the run folder should be an ordinary folder
            experiment_dir = Path(experiment).absolute().parent if experiment is not None else None
            metrics = _write_files(
                traj, config, stage, label=out.name, record=record, figures=figures, where=(experiment_dir, out)
            )
            _replace_folder(stage, out)
        except BaseException as err:
            shutil.rmtree(stage, ignore_errors=True)
            if isinstance(err, DiskFullError) and err.path.is_relative_to(stage):  # the file's name in the run folder
                raise DiskFullError(out / err.path.relative_to(stage)) from err
            raise
    return metrics


def recover_stages(out: Path) -> list[str]:
    """Tidy the hidden folders beside ``out`` that a killed writer left, the earlier run first; returns the notices
    (also printed on stderr, one line each). Only folders of a process that no longer runs on this machine (or of
    this very process: the caller holds the folder's lock, so no write of its own is under way).

    ``.NAME.old-PID-*`` holds the earlier run an ``--overwrite`` was replacing. With ``out`` missing (killed between
    the two renames) it is renamed back to ``out``. With ``out`` holding a whole run (its ``run.json``: the new run
    was in place, the kill came while the old one was being removed) it is removed, as the overwrite asked.
    Otherwise it is kept, with a notice. ``.NAME.new-PID-*`` is a new run that was never put in place: removed.
    A process that is killed (SIGKILL, power loss) cannot tidy after itself; the next write does.
    """
    notices: list[str] = []
    stale = {}
    for kind in ("old", "new"):
        prefix = f".{out.name}.{kind}-"
        stale[kind] = sorted(
            p
            for p in out.parent.glob(glob.escape(prefix) + "*")
            if p.is_dir() and _stale(p.name[len(prefix) :].partition("-")[0])
        )
    whole = (out / "run.json").is_file()  # before anything is put back
    for old in stale["old"]:
        if not out.exists():
            os.rename(old, out)
            notices.append(f"tsfnn: restored {out} from {old.name}, where an --overwrite stopped midway left it")
        elif whole:
            shutil.rmtree(old, ignore_errors=True)
        else:
            notices.append(
                f"tsfnn: kept {old}: the earlier run of {out} that an --overwrite stopped midway was replacing; "
                "move it back or remove it"
            )
    for new in stale["new"]:
        shutil.rmtree(new, ignore_errors=True)
    for line in notices:
        print(line, file=sys.stderr)
    return notices


def _stale(pid: str) -> bool:
    return pid.isdigit() and (int(pid) == os.getpid() or not _alive(int(pid)))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _replace_folder(new: Path, out: Path) -> None:
    """Rename ``new`` onto ``out``; an existing ``out`` is moved aside first and removed once ``new`` is in place."""
    if not out.exists():
        os.rename(new, out)
        return
    if not any(out.iterdir()):
        out.rmdir()
        os.rename(new, out)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-{os.getpid()}-", dir=out.parent))
    old.rmdir()  # a free name beside out, on the same file system
    os.rename(out, old)
    try:
        os.rename(new, out)
    except BaseException:
        with contextlib.suppress(OSError):
            os.rename(old, out)  # put the earlier run back
        raise
    shutil.rmtree(old, ignore_errors=True)


def _write_files(
    traj: Trajectory,
    config: ExperimentConfig,
    out: Path,
    *,
    label: str,
    record: bool,
    figures: bool,
    where: tuple[Path | None, Path | None] = (None, None),
) -> dict[str, float]:
    with atomic_path(out / "trajectory.parquet") as tmp:
        pq.write_table(trajectory_table(traj, config, label), tmp)
    signals = signals_table(traj, config, label)
    if signals is not None:
        with atomic_path(out / "signals.parquet") as tmp:
            pq.write_table(signals, tmp)
    metrics = compute_metrics(traj, config)
    atomic_write_text(out / "metrics.json", json.dumps(json_safe(metrics), indent=2, allow_nan=False) + "\n")
    atomic_write_text(
        out / "config.resolved.toml", resolved_toml(config, *where)
    )  # where: the experiment's folder, the run's
    status = {
        "status": "ok" if traj.divergence is None else "diverged",
        "message": None if traj.divergence is None else traj.divergence.message(),
        "rows": len(traj),
        "wall_time_s": traj.wall_time_s,
        "mujoco_warnings": traj.warnings,
        "events": [{"time_s": t, "label": name} for t, name in traj.events],
    }
    if figures:
        from .figures import write_run_figures

        write_run_figures(traj, config, out / "figures")
    if record:
        from .recording import write_recording

        write_recording(traj, config, out / "recording.rrd")
    atomic_write_text(out / "run.json", json.dumps(status, indent=2) + "\n")
    return metrics
