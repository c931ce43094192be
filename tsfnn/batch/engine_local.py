"""The local engine: cases on a process pool (forkserver or spawn), restarted when a worker process dies."""

from __future__ import annotations

import os

from .worker import _MAX_ATTEMPTS, PRELOAD, _init_worker, run_case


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


def _run_local(todo, workers: int, start_method: str, keep_of, timeout_s, sink) -> int:
    """Run ``todo`` on a ProcessPoolExecutor of ``workers`` processes; returns the number of cases lost.

    ``keep_of``: case id -> what the case keeps; ``timeout_s``: each case's limit (None: none); ``sink``: receives
    ``on_record(case, record)``, ``tick()`` and ``message(text)`` (the batch folder). Raises KeyboardInterrupt after
    cleanup.
    """
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    from ..controllers import search_dirs

    ctx = mp.get_context(start_method)
    if start_method == "forkserver":
        # The forkserver is single-threaded and imports these before any MuJoCo model exists, so forking it is
        # safe; it is started once per driver process (the preload only counts before its first use).
        ctx.set_forkserver_preload(list(PRELOAD))
    attempts: dict[str, int] = {}
    queue = list(todo)
    lost = 0
    with _SingleThreadedBlas():
        while queue:
            pool = ProcessPoolExecutor(
                max_workers=min(workers, len(queue)),
                mp_context=ctx,
                initializer=_init_worker,
                initargs=(os.getpid(), search_dirs()),
            )
            try:
                futures = {pool.submit(run_case, c.case_id, c.mapping, keep_of[c.case_id], timeout_s): c for c in queue}
                queue = []
                pending = set(futures)
                while pending:
                    finished, pending = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        case = futures[fut]
                        try:
                            record = fut.result()
                        except BrokenProcessPool:
                            attempts[case.case_id] = attempts.get(case.case_id, 0) + 1
                            if attempts[case.case_id] < _MAX_ATTEMPTS:
                                queue.append(case)
                            else:  # not recorded as finished: a later --resume tries it again
                                lost += 1
                                sink.message(
                                    f"tsfnn: case {case.case_id} lost: the worker process died "
                                    f"{_MAX_ATTEMPTS} times while it was running or queued"
                                )
                        else:
                            sink.on_record(case, record)
                    sink.tick()
                if queue:
                    sink.message(f"tsfnn: a worker process died; starting {len(queue)} unfinished cases again")
                pool.shutdown(wait=True)
            except BaseException:
                _kill_pool(pool)
                raise
    return lost


def _kill_pool(pool) -> None:
    """Cancel what is queued and stop the running cases now (a running case cannot be cancelled otherwise)."""
    terminate = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if terminate is not None:
        pool.shutdown(wait=False, cancel_futures=True)
        terminate()
        return
    # Python < 3.14: the pool's private worker table, read before shutdown() empties it (else the workers run on
    # through their queued cases, and the interpreter's exit waits for them)
    processes = dict(getattr(pool, "_processes", None) or {})
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes.values():
        if p.is_alive():
            p.terminate()
    for p in processes.values():
        p.join(timeout=5)
