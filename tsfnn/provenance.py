"""Where a result comes from: the versions that made it, the machine, the commit and, given its configuration, what
of that configuration identifies the run beyond its values. One builder for the run folder's ``[provenance]``, a
batch's ``sweep.resolved.toml`` and every case file (built in the worker that ran the case).
"""

from __future__ import annotations

import functools
import os
import platform
import socket
import subprocess
import sys
import sysconfig
import time
import traceback
from pathlib import Path
from typing import Any

__all__ = ["provenance", "git_commit", "import_name", "user_traceback", "shareable", "recorded_module", "sweep_paths"]


def git_commit() -> str | None:
    """The commit of the tsfnn checkout this code runs from; None when it is not a git checkout (an install)."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True, text=True, timeout=5
        )
        return out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


@functools.lru_cache(maxsize=1)
def _environment() -> tuple[tuple[str, str], ...]:
    # Once per process: git is a subprocess (about 10 ms), and a batch worker builds this for every case.
    import mujoco
    import numpy as np

    from . import __version__

    out = {
        "tsfnn": __version__,
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "host": socket.gethostname(),
    }
    commit = git_commit()
    if commit:
        out["git_commit"] = commit
    return tuple(out.items())


def provenance(config=None, *, started: bool = False) -> dict[str, Any]:
    """Versions and origin of a result: enough to reproduce it.

    Always: ``tsfnn``, ``mujoco``, ``numpy``, ``python``, ``host`` (the machine's name, ``socket.gethostname``; a
    folder written records ``TSFNN_HOST`` instead when it is set: :func:`shareable`) and, in a git checkout,
    ``git_commit``. With ``config`` (an ExperimentConfig): its ``seed`` (``sim.seed``); what identifies a run
    beyond the configuration's values (the file of a controller module from outside tsfnn, ``controller_module``,
    absolute here, and its ``controller_sha256``) belongs here too. ``started``: also the local time now, ISO 8601
    (a batch's start).
    """
    out: dict[str, Any] = dict(_environment())
    if config is not None:
        from .controllers import controller_source

        out["seed"] = config.sim.seed
        out.update(controller_source(config.controller) or {})  # a controller from outside tsfnn: file and sha256
    if started:
        out["started"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    return out


def _relative(path: Path, root: Path) -> str:
    """``path`` relative to ``root``, POSIX, climbing with ``..`` where needed (``.`` when they are one)."""
    return os.path.relpath(path, root).replace(os.sep, "/")


#: The environment variable whose value, when set, is the ``host`` a written folder records (:func:`shareable`).
HOST_VARIABLE = "TSFNN_HOST"


def shareable(prov: dict[str, Any] | None, experiment_dir: str | Path | None, folder: str | Path) -> dict | None:
    """``prov`` as a folder that may be sent keeps it: ``controller_module`` relative to the experiment's folder.

    When the controller's file (``controller_module``) and ``folder`` (the folder of the file that holds ``prov``:
    a run folder, a batch's ``cases/``) both lie under ``experiment_dir`` (the folder of the experiment or sweep
    file), ``controller_module`` becomes the file's path relative to ``experiment_dir`` (``ctl.py``,
    ``lib/law.py``) and the key ``experiment_dir`` is added: that folder relative to ``folder`` (``..``,
    ``../..``), so that the file is ``folder / experiment_dir / controller_module`` wherever the tree is moved
    (:func:`recorded_module`); neither names anything above the experiment's folder. Otherwise ``prov`` is as it
    was (the file's absolute path). ``controller_sha256`` says in either case which source it was.

    ``host`` is the machine's name unless the environment variable ``TSFNN_HOST`` is set (not empty): then its
    value (``TSFNN_HOST=lab``), here in the process that writes the folder, whichever machine ran the case.
    """
    if not isinstance(prov, dict):
        return prov
    if os.environ.get(HOST_VARIABLE) and "host" in prov:
        prov = {**prov, "host": os.environ[HOST_VARIABLE]}
    module = prov.get("controller_module")
    if not isinstance(module, str) or experiment_dir is None or not Path(module).is_absolute():
        return prov
    top = Path(experiment_dir).resolve()
    file, here = Path(module).resolve(), Path(folder).resolve()
    if not (file.is_relative_to(top) and here.is_relative_to(top)):
        return prov
    return {**prov, "controller_module": _relative(file, top), "experiment_dir": _relative(top, here)}


def sweep_paths(path: Path | None, base: Path, out_dir: Path | None) -> dict[str, str | None]:
    """The ``file`` (the sweep file) and ``base`` (its base experiment) of ``sweep.resolved.toml``'s ``[sweep]``.

    When the batch folder ``out_dir`` lies under the sweep file's folder: ``file`` is the sweep file's name,
    ``base`` the base experiment relative to that folder (as the sweep file writes it; absolute when it lies
    outside), and ``dir`` that folder relative to the batch folder (``..``). Otherwise both absolute, no ``dir``.
    """
    if path is None:
        return {"file": None, "base": str(base)}
    top = Path(path).resolve().parent
    if out_dir is None or not Path(out_dir).resolve().is_relative_to(top):
        return {"file": str(Path(path).resolve()), "base": str(base)}
    base = Path(base).resolve()
    return {
        "file": Path(path).name,
        "base": _relative(base, top) if base.is_relative_to(top) else str(base),
        "dir": _relative(top, Path(out_dir).resolve()),
    }


def recorded_module(prov: Any, folder: str | Path | None) -> str | None:
    """The controller's file that ``prov`` (a ``[provenance]`` read from a file in ``folder``) records: its
    ``controller_module``, made absolute from ``folder / experiment_dir`` when it is relative (:func:`shareable`);
    None when there is none, or a relative one and no ``folder``."""
    module = prov.get("controller_module") if isinstance(prov, dict) else None
    if not isinstance(module, str) or not module:
        return None
    if Path(module).is_absolute():
        return module
    top = prov.get("experiment_dir")
    if folder is None or not isinstance(top, str):
        return None
    return str((Path(folder) / top / module).resolve())


def import_name(filename: str) -> str:
    """A source file named as it is imported: relative to the deepest ``sys.path`` folder it lies in (``ctl.py``,
    ``pkg/law.py``, ``numpy/linalg/linalg.py``), else its bare name; what a shared folder says of where code lies,
    without install paths or user names."""
    file = Path(filename).resolve()
    roots = (Path(p).resolve() for p in sys.path if p)
    inside = [r for r in roots if r in file.parents]
    return file.relative_to(max(inside, key=lambda r: len(r.parts))).as_posix() if inside else file.name


def _library_folders() -> set[Path]:
    """tsfnn's package, the standard library's and the installed packages' folders."""
    out = {Path(__file__).resolve().parent}
    out |= {Path(p).resolve() for k in ("stdlib", "platstdlib", "purelib", "platlib") if (p := sysconfig.get_path(k))}
    return out


def user_traceback(err: BaseException) -> str:
    """The traceback of ``err`` as a case's record keeps it, for a folder that may be shared: only the frames of the
    user's code (not tsfnn's, an installed library's, ``site-packages`` or ``dist-packages``, or the standard
    library's, its frozen modules such as ``<frozen importlib._bootstrap>`` included; where there is none, the frame
    that raised), each file by :func:`import_name` (relative to the experiment's folder, which is on ``sys.path``,
    where it lies under it), so no install path or user name is in it; its first line says how many frames were
    left out. The exception's message is kept as raised."""
    frames = traceback.extract_tb(err.__traceback__)
    libraries = _library_folders()

    def users(frame) -> bool:
        if frame.filename.startswith("<frozen "):  # the standard library's frozen modules (importlib, runpy, ...)
            return False
        file = Path(frame.filename).resolve()
        installed = "site-packages" in file.parts or "dist-packages" in file.parts
        return not installed and not any(d == file or d in file.parents for d in libraries)

    kept = [f for f in frames if users(f)] or frames[-1:]
    for f in kept:
        f.filename = import_name(f.filename)
    left = len(frames) - len(kept)
    head = "Traceback (most recent call last"
    head += f"; {left} frame{'s' if left != 1 else ''} of tsfnn and libraries left out):\n" if left else "):\n"
    return head + "".join(traceback.format_list(kept)) + "".join(traceback.format_exception_only(type(err), err))
