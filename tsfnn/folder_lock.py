"""One process at a time per run or batch folder: a lock held while the folder is written.

Two processes writing one folder would undo each other (a second ``--resume`` removing the first's temporary
files, two ``--overwrite`` swapping the same folder, every case run twice), so the second is refused with one
line naming the holder (a :class:`~tsfnn.config.ConfigError` on ``--out``: exit 2).

The lock is ``fcntl.flock`` on the file ``.NAME.lock`` beside the folder ``NAME``, not in it: a run folder is
replaced whole by a rename (:mod:`tsfnn.runfolder`), which would carry a lock file inside it away, and a batch
whose Ray cluster cannot be reached must leave no trace. The kernel drops the lock when its process ends, however
it ends, so a killed writer never leaves a folder locked; the file, which says who holds the lock
(``pid 1234 on host``), is removed when the lock is let go (a killed holder leaves it; it locks nothing, and the
next holder removes it). Where ``fcntl`` does not exist (Windows) nothing is
locked.
"""

from __future__ import annotations

import contextlib
import os
import socket
from pathlib import Path
from typing import Iterator

from .configtools import ConfigError

__all__ = ["folder_lock", "lock_path"]

#: The locks this process holds: lock file -> how many times entered (a writer inside a writer, as ``tsfnn run``
#: around :func:`tsfnn.runfolder.write_run`, enters again without locking twice).
_HELD: dict[str, int] = {}


def lock_path(folder: str | Path) -> Path:
    """The lock file of ``folder``: ``.NAME.lock`` beside it."""
    folder = Path(folder).absolute()
    return folder.parent / f".{folder.name}.lock"


@contextlib.contextmanager
def folder_lock(folder: str | Path, key: str = "--out") -> Iterator[None]:
    """Hold ``folder``'s lock while the block runs; a ConfigError on ``key`` when another process holds it.

    The parent folder is created if needed (the folder is about to be written there).
    """
    try:
        import fcntl
    except ImportError:  # not a POSIX system: no locking
        yield
        return
    path = lock_path(folder)
    name = str(path)
    if _HELD.get(name):
        _HELD[name] += 1
        try:
            yield
        finally:
            _HELD[name] -= 1
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # held: say by whom
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "a process that has not said who it is"
            os.close(fd)
            raise ConfigError(
                key, f"{Path(folder)} is being written by another tsfnn ({holder}); wait until it ends"
            ) from None
        try:  # the file this lock is on may have been removed by its last holder since it was opened: lock anew
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
        _HELD[name] = 1
        yield
    finally:
        _HELD.pop(name, None)
        with contextlib.suppress(OSError):
            os.unlink(path)  # while still locked: a process that opened it meanwhile sees it gone and locks anew
        os.close(fd)
