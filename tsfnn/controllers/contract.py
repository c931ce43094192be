"""The controller contract, checked where it is used: what ``compute`` and ``signals()`` return, what a controller
declares, what an agent's action is. One place for the checks; the loop (tsfnn.sim), PerCorner and the
Gymnasium environment call them.

- ``compute``'s return: a finite real number (N): a float, an int, a numpy real scalar, a 0-d or one-element real
  array; on a plant with several actuators an array of that many. A str, None, a bool, a complex number, an array
  of another size, infinity are refused by :func:`force` with one line naming ``controller.type``, the method,
  what it returned and where the method is written (its file and first line); the loop stops there as at a
  divergence (exit 3, the rows so far kept). NaN passes here and is the loop's own "the controller returned NaN".
- ``signals()``: exactly ``len(signal_names)`` finite real numbers (:func:`signal_values`), else the same kind of
  line.
- ``signals()`` without ``signal_names``, or ``signal_names`` without ``signals()``: refused when the controller is
  built (:func:`tsfnn.controllers.base.check_declared`, a ConfigError: exit 2).
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

__all__ = ["ContractError", "force", "signal_values", "action"]


class ContractError(ValueError):
    """A controller returned what the contract refuses. ``hint``: where the method is written (file:line)."""

    def __init__(self, message: str, hint: str | None = None):
        super().__init__(message)
        self.hint = hint


def _where(controller: Any, method: str) -> str | None:
    """``file:line in method``: where ``controller``'s method is defined (the first line of its code object)."""
    fn = getattr(controller, method, None)
    fn = getattr(fn, "__func__", fn)
    code = getattr(fn, "__code__", None)
    if code is None:
        return None
    return f"{code.co_filename}:{code.co_firstlineno} in {method}"


def _shown(value: Any) -> str:
    text = repr(value)
    text = " ".join(text.split())
    return f"{type(value).__name__} {text[:80] + '...' if len(text) > 80 else text}"


def _refuse(controller: Any, type_name: str | None, method: str, value: Any, want: str) -> ContractError:
    where = _where(controller, method)
    named = f"controller.type {type_name!r}: " if type_name else ""
    at = f" ({where})" if where else ""
    return ContractError(f"{named}{method}{at} returned {_shown(value)}; it must return {want}", hint=where)


def _real(value: Any) -> bool:
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, float, np.integer, np.floating))


def force(value: Any, n_act: int, controller: Any, type_name: str | None) -> float | np.ndarray:
    """``compute``'s return ``value`` as the loop uses it: a float (``n_act`` = 1) or a float array (``n_act``,).

    Raises :class:`ContractError` for anything else (module docstring); NaN is passed on.
    """
    if n_act == 1:
        if type(value) is float:  # the common case first: a plain float, finite or NaN
            if value - value == 0.0 or value != value:
                return value
        elif _real(value):
            v = float(value)
            if not math.isinf(v):
                return v
        elif isinstance(value, np.ndarray) and value.size == 1 and value.dtype.kind in "fiu":
            v = float(value.reshape(()))
            if not math.isinf(v):
                return v
        raise _refuse(controller, type_name, "compute", value, "one finite real number (N)")
    if isinstance(value, (list, tuple, np.ndarray)):
        arr = np.asarray(value)
        if arr.shape == (n_act,) and arr.dtype.kind in "fiu" and not np.isinf(arr).any():
            return arr.astype(float, copy=False)
    raise _refuse(controller, type_name, "compute", value, f"{n_act} finite real numbers (N), one per actuator")


def signal_values(signals: Callable[[], Any], n: int, controller: Any, type_name: str | None) -> np.ndarray:
    """``signals()``, checked to be ``n`` finite real numbers (a float array of shape (n,))."""
    value = signals()
    if isinstance(value, (list, tuple, np.ndarray)):
        try:
            arr = np.asarray(value)
        except ValueError:  # ragged
            arr = None
        if arr is not None and arr.shape == (n,) and arr.dtype.kind in "fiu" and np.isfinite(arr).all():
            return arr.astype(float, copy=False)
    raise _refuse(controller, type_name, "signals", value, f"{n} finite real numbers (len(signal_names) = {n})")


def action(value: Any, shape: tuple[int, ...]) -> np.ndarray:
    """An agent's action as a float array of ``shape``: finite real numbers (ValueError naming what it got)."""
    try:
        arr = np.asarray(value)
    except ValueError:
        arr = None
    if arr is not None and arr.dtype.kind in "fiu" and arr.size == math.prod(shape) and np.isfinite(arr).all():
        return arr.reshape(shape).astype(float, copy=False)
    raise ContractError(f"step(action): action must be {math.prod(shape)} finite real number(s), got {_shown(value)}")
