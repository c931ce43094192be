"""The local engine: cases on worker processes of its own (forkserver or spawn), one case at a time each, so that a
process that dies or hangs costs only the case it was running."""

from __future__ import annotations

import contextlib
import os
import time
from collections import deque

from .worker import _MAX_ATTEMPTS, PRELOAD, died_record, how_it_died, serve, timed_out_record, timeout_grace_s


class _SingleThreadedBlas:
    """Workers inherit one BLAS thread each: N workers on N cores, and the same sums as a Ray worker (Ray sets
    OMP_NUM_THREADS=1), so a result does not depend on the engine."""

    VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

    def __enter__(self):
        self.old = {k: os.environ.get(k) for k in self.VARS}
        for k in self.VARS:
            os.environ.setdefault(k, "1")
        return self

    def __exit__(self, *exc):
        for k, v in self.old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class _Worker:
    """One worker process (:func:`tsfnn.batch.worker.serve`), the pipe to it, and what it is doing.

    ``cases``: the cases of the task it was given that it has not recorded yet, in order; ``running``: the one it
    said it started (the first of them); ``pack``: the cases of the pack it said it is stepping (empty when it runs
    a case alone); ``deadline``: when its simulation passes the case's time limit plus grace, or the pack's (the sum
    of its cases'), cleared once the simulation has ended.
    """

    def __init__(self, ctx, initargs):
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=serve, args=(child, *initargs), daemon=True, name="tsfnn-worker")
        self.process.start()
        child.close()
        self.cases: deque = deque()
        self.running: str | None = None
        self.started_at = 0.0
        self.deadline: float | None = None
        self.timeout_s: float | None = None
        self.pack: list[str] = []

    def give(self, task: list, keep_of, timeout_s) -> None:
        self.cases.extend(task)
        self.timeout_s = timeout_s
        self.conn.send(tuple((c.case_id, c.mapping, keep_of[c.case_id], timeout_s) for c in task))

    def read(self) -> tuple[list, bool]:
        """What the process has sent so far: the (case, record) pairs of the cases it finished, and whether its
        pipe is closed (the process is gone)."""
        done = []
        try:
            while self.conn.poll():
                msg = self.conn.recv()
                if msg[0] in ("started", "pack"):
                    self.started_at = time.monotonic()
                    self.running, self.pack = (msg[1], []) if msg[0] == "started" else (None, list(msg[1]))
                    if self.timeout_s is not None:
                        limit = self.timeout_s * max(1, len(self.pack))
                        self.deadline = self.started_at + limit + timeout_grace_s(limit)
                elif msg[0] == "simulated":
                    self.deadline = None
                else:  # ("record", case_id, record)
                    case = next(c for c in self.cases if c.case_id == msg[1])
                    self.cases.remove(case)
                    self.running = None
                    if msg[1] in self.pack:
                        self.pack.remove(msg[1])
                    if not self.pack:
                        self.deadline = None
                    done.append((case, msg[2]))
        except (EOFError, OSError):
            return done, True
        return done, False

    def dead(self) -> tuple[list, bool]:
        """:meth:`read`, and whether the process is gone (read again once it is: what it sent before it died)."""
        done, closed = self.read()
        if closed or self.process.exitcode is not None:
            more, _ = self.read()
            return done + more, True
        return done, False

    def overdue(self) -> bool:
        return self.deadline is not None and time.monotonic() > self.deadline

    def end(self, how: str = "ask", timeout_s: float = 5.0) -> None:
        """Stop the process: "ask" (no more tasks: it returns), "reap" (it is dying: its exit code, as it was),
        "terminate" (SIGTERM) or "kill" (SIGKILL)."""
        p = self.process
        if how == "ask":
            with contextlib.suppress(OSError):
                self.conn.send(None)
        elif how != "reap" and p.is_alive():
            p.kill() if how == "kill" else p.terminate()
        p.join(timeout_s)
        if p.is_alive():
            p.kill()
            p.join(timeout_s)
        self.conn.close()


def packed_tasks(cases, pack: int, min_rows: int = 0, workers: int = 1) -> list[list]:
    """The tasks of ``cases``: packs of up to ``pack`` cases that can share one MuJoCo model
    (:func:`tsfnn.pack.pack_key`: the same vehicle, plant structure, time step, control period, duration and
    controller type; with a contact tire at most :func:`tsfnn.pack.pack_capacity`), in the order of their first
    case; every case of a pack that would step fewer than ``min_rows`` case-rows in all is a task of its own (its
    set-up would cost more than it saves: :data:`tsfnn.pack.PACK_MIN_ROWS`).

    The cases of one model are split into as few packs as ``pack`` allows, rounded up to a whole number of packs a
    worker (``workers``), and of even sizes (differing by one at most): 24 cases on 2 workers are two packs of 12,
    40 are four of 10 (not 16, 16 and 8, which leave one worker 8 cases idle at the end)."""
    from ..pack import pack_capacity, pack_key

    if pack <= 1:
        return [[c] for c in cases]
    pack = min(pack, max(1, -(-len(cases) // workers)))  # no worker left idle
    groups: dict[tuple, list] = {}
    for c in cases:
        groups.setdefault(pack_key(c.config), []).append(c)
    out: list[list] = []
    for group in groups.values():
        capacity = pack_capacity(group[0].config)  # the contact tire: MuJoCo's contact bits
        size = pack if capacity is None else min(pack, capacity)
        n = -(-len(group) // size)
        if n > 1 and n % workers:
            n = min(len(group), -(-n // workers) * workers)
        for task in (group[i * len(group) // n : (i + 1) * len(group) // n] for i in range(n)):
            rows = sum(c.config.sim.n_steps for c in task)
            out.extend([task] if len(task) == 1 or rows >= min_rows else [[c] for c in task])
    return out


def _run_local(todo, workers: int, start_method: str, keep_of, timeout_s, sink) -> int:
    """Run the tasks ``todo`` (lists of cases: :func:`packed_tasks`) on ``workers`` worker processes; returns the
    number of cases lost (none: every case ends as a row, also the one whose worker died or never returned).

    Each worker process runs one task at a time and says what it runs (:func:`tsfnn.batch.worker.serve`), so a
    process that dies (any signal, ``os._exit``, a segfault in native code, the OOM killer) running a case alone
    costs an attempt to that case and to no other; that case starts again on a new process, and after
    ``_MAX_ATTEMPTS`` deaths it is an "error" row saying how its process died. A process that dies stepping a pack
    charges no case: the pack's cases run again alone. A case past ``timeout_s`` (plus
    :func:`~tsfnn.batch.worker.timeout_grace_s`) whose simulation does not stop by itself has its process ended and
    replaced: it is a "timed out" row (a pack past the sum of its cases' limits: its cases run again alone).

    ``keep_of``: case id -> what the case keeps; ``timeout_s``: each case's limit (None: none); ``sink``: receives
    ``on_record(case, record)``, ``tick()`` and ``message(text)`` (the batch folder). Raises KeyboardInterrupt after
    stopping every worker.
    """
    import multiprocessing as mp

    from ..controllers import search_dirs

    ctx = mp.get_context(start_method)
    if start_method == "forkserver":
        # The forkserver is single-threaded and imports these before any MuJoCo model exists, so forking it is
        # safe; it is started once per driver process (the preload only counts before its first use).
        ctx.set_forkserver_preload(list(PRELOAD))
    initargs = (os.getpid(), search_dirs())
    attempts: dict[str, int] = {}
    queue = deque(todo)
    pool: list[_Worker] = []
    with _SingleThreadedBlas():
        try:
            while queue or any(w.cases for w in pool):
                for w in pool:
                    if not w.cases and queue:
                        w.give(queue.popleft(), keep_of, timeout_s)
                while queue and len(pool) < workers:
                    pool.append(_Worker(ctx, initargs))
                    pool[-1].give(queue.popleft(), keep_of, timeout_s)
                deadlines = [w.deadline for w in pool if w.deadline is not None]
                wait_s = min([1.0, *(d - time.monotonic() for d in deadlines)])
                mp.connection.wait([w.conn for w in pool] + [w.process.sentinel for w in pool], max(wait_s, 0.0))
                for w in list(pool):
                    done, dead = w.dead()
                    for case, record in done:
                        sink.on_record(case, record)
                    if dead:
                        pool.remove(w)
                        w.end("reap")
                        queue.extendleft(reversed(_charge_death(w, attempts, sink)))
                    elif w.overdue():
                        pool.remove(w)
                        w.end("kill")
                        if w.pack:  # the pack's time: its cases again alone, each with its own limit
                            sink.message(f"tsfnn: a pack of {len(w.pack)} cases passed its time; running them alone")
                            queue.extendleft(reversed([[c] for c in w.cases]))
                            continue
                        case = w.cases.popleft()
                        sink.on_record(case, timed_out_record(case.case_id, timeout_s, time.monotonic() - w.started_at))
                        queue.extendleft(reversed([[c] for c in w.cases]))  # the rest of its task had not started
                sink.tick()
        except BaseException:
            for w in pool:
                w.end("terminate")
            raise
        for w in pool:
            w.end("ask")
    return 0


def _charge_death(w: _Worker, attempts: dict[str, int], sink) -> list:
    """Worker ``w`` died: the tasks to start again. Stepping a pack, it charges no case: each case of the pack not
    yet recorded runs again alone (a pack of one), so that only the culprit is charged. Else it charges an attempt
    to the case it was running (the first of its unfinished ones: a process that dies before it says it started
    one dies of that one's set-up): that case again while it has attempts left, then the others of its task, which
    had not started and are not charged, each alone."""
    if not w.cases:  # died idle (killed from outside between cases): nothing to charge
        return []
    if w.pack:
        sink.message(
            f"tsfnn: a worker process died stepping a pack of {len(w.pack)} cases "
            f"({how_it_died(w.process.exitcode)}); running them alone"
        )
        return [[c] for c in w.cases]
    return [[c] for c in charge(w.cases[0], how_it_died(w.process.exitcode), attempts, sink) + list(w.cases)[1:]]


def charge(case, how: str, attempts: dict[str, int], sink) -> list:
    """One death of the process running ``case`` (``how`` it died): ``[case]`` to start it again while it has
    attempts left, else ``[]`` after recording it as an "error" row saying how its process died."""
    n = attempts[case.case_id] = attempts.get(case.case_id, 0) + 1
    if n < _MAX_ATTEMPTS:
        sink.message(
            f"tsfnn: case {case.case_id}: its worker process died ({how}); starting it again "
            f"(attempt {n + 1} of {_MAX_ATTEMPTS})"
        )
        return [case]
    sink.message(f"tsfnn: case {case.case_id}: its worker process died {n} times ({how}); recorded as an error")
    sink.on_record(case, died_record(case.case_id, how, n))
    return []
