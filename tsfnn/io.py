"""Atomic file output (a file is either absent or whole, even when the process is killed mid-write), values made
fit for JSON, and reading a file that may be broken as one line naming it."""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator

from .configtools import ConfigError

__all__ = ["atomic_path", "atomic_write_text", "atomic_write_bytes", "json_safe", "read_or_refuse"]


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is fsynced and renamed onto ``path``.

    On an exception the temporary file is removed and ``path`` is left as it was.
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
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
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
