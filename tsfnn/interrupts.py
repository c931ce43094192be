"""A real Ctrl-C (or SIGTERM) told apart from a ``KeyboardInterrupt`` that a controller's code raises.

A controller is user code: its ``compute`` may raise ``KeyboardInterrupt``, ``SystemExit`` or ``GeneratorExit`` as
well as any Exception, and each is that run's (or that case's) failure, not a reason to stop tsfnn. Only a signal
sent to the process stops it. While :func:`signals_as_interrupts` is in force, a signal raises
:class:`Interrupted`, so the exception itself says where it came from (:func:`from_signal`).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator

__all__ = ["Interrupted", "deferred", "from_signal", "signals_as_interrupts"]


class Interrupted(KeyboardInterrupt):
    """A signal to this process (SIGINT, or SIGTERM under :func:`signals_as_interrupts`)."""


#: [depth of :func:`deferred` blocks, the signal that arrived inside one or None]
_DEFER: list = [0, None]


def _raise(signum, frame):
    if _DEFER[0]:  # inside a deferred block: raised when it ends
        _DEFER[1] = signum
        return
    raise Interrupted(signal.Signals(signum).name)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """A signal that :func:`signals_as_interrupts` turns into :class:`Interrupted` is raised when this block ends, not
    inside it: for a few steps that must happen together (a case file written, then its row kept)."""
    _DEFER[0] += 1
    try:
        yield
    finally:
        _DEFER[0] -= 1
        if not _DEFER[0] and _DEFER[1] is not None:
            signum, _DEFER[1] = _DEFER[1], None
            raise Interrupted(signal.Signals(signum).name)


def from_signal(err: BaseException) -> bool:
    """Whether ``err`` is a signal to this process rather than an exception raised by user code.

    An :class:`Interrupted` is one. A plain ``KeyboardInterrupt`` while Python's own SIGINT handler is in place
    (a library caller's process, a notebook) counts as one too: there the two cannot be told apart, and a Ctrl-C
    must stop a run. Everything else (``SystemExit``, ``GeneratorExit``, a ``KeyboardInterrupt`` where SIGINT is
    ignored, as in a batch worker, or handled by :func:`signals_as_interrupts`) comes from the code that raised it.
    """
    if isinstance(err, Interrupted):
        return True
    return isinstance(err, KeyboardInterrupt) and signal.getsignal(signal.SIGINT) is signal.default_int_handler


@contextlib.contextmanager
def signals_as_interrupts(sigterm: bool = False) -> Iterator[None]:
    """SIGINT (and with ``sigterm`` SIGTERM: a scheduler, ``kill``) raises :class:`Interrupted` while in force.

    Only in the main thread (signal handlers can be set nowhere else), and SIGINT only where Python's default
    handler is in place (a caller's own handler, or an ignored SIGINT, is left as it is).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old: dict[int, object] = {}
    wanted = [signal.SIGINT] + ([signal.SIGTERM] if sigterm else [])
    try:
        for sig in wanted:
            current = signal.getsignal(sig)
            if sig == signal.SIGINT and current is not signal.default_int_handler:
                continue
            old[sig] = signal.signal(sig, _raise)
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
