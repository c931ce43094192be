"""The MuJoCo C library that the Python bindings loaded, for the two things tsfnn needs from it that the bindings
do not give: ``mj_step`` called from compiled code (:mod:`tsfnn._numba`), and the stage timers switched off while
a run steps (:func:`stage_timers_off`).

Only the instance the bindings loaded is opened (``RTLD_NOLOAD`` fails when it is not loaded under this path), so
compiled code steps with the bindings' warning and error handlers in place and writes the globals they read.
"""

from __future__ import annotations

import ctypes
import glob
import os
from contextlib import contextmanager
from functools import lru_cache


@lru_cache(maxsize=1)
def library() -> ctypes.CDLL:
    """The loaded MuJoCo library. Raises OSError, saying why, where it is not found or not loaded."""
    import mujoco

    here = os.path.dirname(mujoco.__file__)
    found = [
        p for pat in ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll") for p in sorted(glob.glob(f"{here}/{pat}"))
    ]
    if not found:  # pragma: no cover - depends on the platform
        raise OSError("the MuJoCo library was not found next to the mujoco package")
    return ctypes.CDLL(found[0], mode=getattr(os, "RTLD_NOLOAD", 0) | getattr(os, "RTLD_LAZY", 1))


@contextmanager
def stage_timers_off():
    """A context in which MuJoCo's stage timers (``MjData.timer``: the time of every stage of every ``mj_step``) are
    off, restored after. The Python bindings switch them on by installing a clock as MuJoCo's ``mjcb_time``; its
    reads cost about half of a quarter car's bare step (measured: 8.1 us a step with them, 4.2 us without, the
    trajectory the same to the bit: they only time). tsfnn reads no timer, so a run steps without them
    (:func:`tsfnn.sim.stepping`). The callback is the process's: a thread that steps another model meanwhile and
    reads its timers finds them not counting. Where the library cannot be opened this does nothing."""
    try:
        callback = ctypes.c_void_p.in_dll(library(), "mjcb_time")
    except (OSError, ValueError):  # pragma: no cover - depends on the platform
        yield
        return
    saved = callback.value
    callback.value = None
    try:
        yield
    finally:
        callback.value = saved
