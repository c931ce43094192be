"""How a batch's cost grows with its number of cases: time per case, the driver's peak memory, the results table.

    python benchmarks/batch_growth.py [--cases 100 10000] [--workers 2]

Each batch is N passive quarter-car cases of 1 s (experiments/paper.toml with ``controller.type = "passive"``,
``sim.duration = 1.0`` and ``repeats = N``: the seeds make the case ids differ, not the cost) run through
``run_batch`` in a fresh process of its own, after a 2-case warm-up batch in that process (the forkserver and its
imports paid once, as a long batch pays them). Per N it prints the time per case (``run_batch`` alone; the
sweep's load and validation beside it), the driver's peak RSS (``ru_maxrss`` of the process) and of its worker
processes (of the children, the largest one), the driver's CPU time per case, how many times the results table was
written, its time and the rows written in all. The last line: the time per case of the largest N over the
smallest's (target: within 1.15; a size given twice, as in ``--cases 100 10000 100``, counts by the mean of its
runs, which brackets the long one's load).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _sweep_file(folder: Path, n: int, tag: str) -> Path:
    path = folder / f"growth_{tag}.toml"
    path.write_text(
        f'base = "{(ROOT / "experiments" / "paper.toml").as_posix()}"\n'
        f'name = "growth_{tag}"\n'
        f"repeats = {n}\n"
        f'seed_keys = ["sim.seed"]\n'
        "[set]\n"
        '"controller.type" = "passive"\n'
        '"sim.duration" = 1.0\n'
    )
    return path


def _one(n: int, workers: int) -> dict:
    """One batch of ``n`` cases in this process; its figures as a dict (printed as JSON by ``--one``)."""
    import tsfnn.batch.run as results
    from tsfnn.batch import load_sweep, run_batch

    writes = {"n": 0, "s": 0.0, "rows": 0}
    real = results._write_results

    def counted(path, rows, *args, **kwargs):
        t0 = time.perf_counter()
        real(path, rows, *args, **kwargs)
        writes["s"] += time.perf_counter() - t0
        writes["n"] += 1
        writes["rows"] += len(rows)

    with tempfile.TemporaryDirectory(prefix="tsfnn-growth-") as tmp:
        tmp = Path(tmp)
        run_batch(load_sweep(_sweep_file(tmp, 2, "warm")), tmp / "warm", workers=workers, progress=False)
        t0 = time.perf_counter()
        sweep = load_sweep(_sweep_file(tmp, n, str(n)))
        load_s = time.perf_counter() - t0
        results._write_results = counted  # the batch folder writes the table through this name
        t0, cpu0 = time.perf_counter(), sum(resource.getrusage(resource.RUSAGE_SELF)[:2])
        result = run_batch(sweep, tmp / "out", workers=workers, progress=False)
        run_s = time.perf_counter() - t0
        results._write_results = real
        assert result.done == n and result.failed == 0, result
    return {
        "n": n,
        "load_s": load_s,
        "run_s": run_s,
        "per_case_ms": 1e3 * run_s / n,
        "driver_rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,  # Linux: kB
        "driver_cpu_s": sum(resource.getrusage(resource.RUSAGE_SELF)[:2]) - cpu0,
        "worker_rss_MB": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024,
        "table_writes": writes["n"],
        "table_write_s": writes["s"],
        "table_rows_written": writes["rows"],
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", type=int, nargs="+", default=[100, 10_000], help="batch sizes (default 100 10000)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)  # one batch, JSON on stdout
    args = p.parse_args()
    if args.one is not None:
        print(json.dumps(_one(args.one, args.workers)))
        return 0
    from tsfnn.pack import DEFAULT_PACK

    print(
        f"passive quarter car, 1 s a case, {args.workers} workers, packs of {DEFAULT_PACK} (the default), "
        f"{os.cpu_count()} cores; "
        f"load average {os.getloadavg()[0]:.2f} before"
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
    figures = []
    for n in args.cases:
        cmd = [sys.executable, __file__, "--one", str(n), "--workers", str(args.workers)]
        out = subprocess.run(cmd, check=True, env=env, capture_output=True, text=True).stdout
        f = json.loads(out.strip().splitlines()[-1])
        figures.append(f)
        print(
            f"{n:>6} cases: {f['per_case_ms']:.2f} ms a case ({f['run_s']:.1f} s; sweep loaded in "
            f"{f['load_s']:.2f} s), driver peak RSS {f['driver_rss_MB']:.0f} MB, largest worker "
            f"{f['worker_rss_MB']:.0f} MB; results table written {f['table_writes']} times, "
            f"{f['table_write_s']:.2f} s ({100 * f['table_write_s'] / f['run_s']:.1f} % of the run), "
            f"{f['table_rows_written']} rows in all ({f['table_rows_written'] / n:.1f} per case); the driver's CPU "
            f"{1e3 * f['driver_cpu_s'] / n:.2f} ms a case",
            flush=True,
        )
    lo, hi = min(args.cases), max(args.cases)
    if lo != hi:  # a size given twice (100 10000 100: before and after) counts by the mean of its runs
        small = [f["per_case_ms"] for f in figures if f["n"] == lo]
        large = [f["per_case_ms"] for f in figures if f["n"] == hi]
        ratio = (sum(large) / len(large)) / (sum(small) / len(small))
        print(
            f"time per case at {hi} / at {lo}: {ratio:.3f} (target <= 1.15: "
            f"{'met' if ratio <= 1.15 else 'NOT met'}); load average {os.getloadavg()[0]:.2f} after"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
