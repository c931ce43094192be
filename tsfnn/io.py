"""Atomic file output (a file is either absent or whole, even when the process is killed mid-write, and a full disk
is one :class:`DiskFullError` naming the file), values made fit for JSON, and reading a file that may be broken
(or nested deeper than any file of tsfnn's: :func:`tsfnn.configtools.check_nesting`) as one line naming it."""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator

from .configtools import ConfigError, check_nesting, nesting_error

__all__ = [
    "atomic_path",
    "atomic_write_text",
    "atomic_write_bytes",
    "json_safe",
    "read_or_refuse",
    "DiskFullError",
    "is_disk_full",
    "loads_json",
    "read_json",
    "check_path_name",
    "HIDDEN_NAME_EXTRA_BYTES",
]

#: How much longer than a name the hidden names that tsfnn writes beside it can be: ``.NAME.new-PID-XXXXXXXX`` (a
#: run folder being written, a PID of up to 7 digits) and ``.NAME.XXXXXXXX.tmp`` (:func:`atomic_path`), bytes.
HIDDEN_NAME_EXTRA_BYTES = 22


class DiskFullError(OSError):
    """Writing ``path`` found no space left (ENOSPC, or the quota: EDQUOT); what was being written was removed."""

    def __init__(self, path: str | Path):
        super().__init__(errno.ENOSPC, "no space left on device", str(path))
        self.path = Path(path)


def is_disk_full(err: BaseException) -> bool:
    """An OSError of a full disk or quota, also as pyarrow raises it (errno only in its message)."""
    if not isinstance(err, OSError):
        return False
    if err.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    text = str(err)
    return "No space left on device" in text or "Disk quota exceeded" in text


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is fsynced and renamed onto ``path``.

    On an exception the temporary file is removed and ``path`` is left as it was; a full disk is then a
    :class:`DiskFullError` naming ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; the output should be an ordinary file
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp_path, path)
    except BaseException as err:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        if is_disk_full(err) and not isinstance(err, DiskFullError):
            raise DiskFullError(path) from err
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def json_safe(value: Any) -> Any:
    """``value`` fit for strict JSON: NaN and infinities become None (null), numpy scalars Python numbers, through
    dicts, lists and tuples (as lists). A Parquet cell takes it the same way (None is a null)."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if type(value).__module__ == "numpy" and hasattr(value, "item"):  # without importing numpy
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def read_or_refuse(reader: Callable[[Path], Any], path: Path, what: str) -> Any:
    """``reader(path)``; a file that cannot be read so (missing, truncated, not JSON or Parquet) is a ConfigError
    naming it: ``<path>: <what> (<the reader's error>)``, one line (exit 2)."""
    import pyarrow as pa

    try:
        return reader(path)
    except (OSError, ValueError, pa.ArrowException) as err:  # JSONDecodeError and ArrowInvalid are ValueErrors
        raise ConfigError(str(path), f"{what} ({' '.join(str(err).split())[:200]})") from None


def loads_json(text: str, where: str) -> Any:
    """``json.loads(text)`` nested at most :data:`tsfnn.configtools.MAX_NESTING` deep; anything else a ConfigError
    naming ``where``."""
    try:
        value = json.loads(text)
    except RecursionError:
        raise nesting_error(where) from None
    except ValueError as err:
        raise ConfigError(where, f"not JSON ({' '.join(str(err).split())[:200]})") from None
    return check_nesting(value, where)


def read_json(path: Path, what: str = "not a readable JSON file") -> Any:
    """A JSON file of a folder (a case file, run.json): :func:`loads_json`, a file that cannot be read one line."""
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(str(path), f"{what} ({err.__class__.__name__}: {err})") from None
    return loads_json(text, str(path))


def check_path_name(path: str | Path, key: str) -> Path:
    """``path`` when the file system can hold it and what tsfnn writes beside it, else a ConfigError on ``key``
    before any work: a name that is not UTF-8 (Parquet and rerun take only UTF-8 paths), or one whose hidden
    neighbour (:data:`HIDDEN_NAME_EXTRA_BYTES` longer) would be longer than the file system's longest name."""
    path = Path(path)
    raw = os.fsencode(path)
    try:
        raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(key, f"{raw!r} is not UTF-8, which Parquet and rerun need; rename it") from None
    existing = next((p for p in (path.parent, *path.parent.parents) if p.is_dir()), Path("."))
    try:
        name_max = os.pathconf(existing, "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255
    name = len(os.fsencode(path.name))
    if name + HIDDEN_NAME_EXTRA_BYTES > name_max:
        raise ConfigError(
            key,
            f"its name is {name} bytes; at most {name_max - HIDDEN_NAME_EXTRA_BYTES} here (the file system takes "
            f"{name_max}, and tsfnn writes a hidden .NAME.new-... beside it while writing)",
        )
    return path
