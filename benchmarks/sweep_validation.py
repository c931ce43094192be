"""Sweep validation: seconds to read, expand and validate a sweep of N cases (every case's resolved config built,
checked and hashed), as ``tsfnn batch`` does before anything runs.

    python benchmarks/sweep_validation.py [--cases 100000] [--kind repeats|grid]

``repeats``: the paper scenario (experiments/paper.toml) with ``repeats = N`` (the cases differ in their seeds);
``grid``: the same with a [grid] of N values of ``controller.c_sky`` on the skyhook controller (every case's controller
table differs). Prints the wall and CPU seconds and the milliseconds a case. Target: 100,000 cases in under 30 s.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tsfnn.batch import load_sweep  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=100_000)
    parser.add_argument("--kind", choices=("repeats", "grid"), default="repeats")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        sweep = Path(folder) / "sweep.toml"
        head = f'base = "{(ROOT / "experiments" / "paper.toml").as_posix()}"\n'
        if args.kind == "repeats":
            sweep.write_text(head + f"repeats = {args.cases}\n")
        else:
            ks = ", ".join(str(1000.0 + i) for i in range(args.cases))
            sweep.write_text(head + f'[set]\n"controller.type" = "skyhook"\n[grid]\n"controller.c_sky" = [{ks}]\n')
        wall, cpu = time.perf_counter(), time.process_time()
        n = len(load_sweep(sweep, progress=True).cases)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    print(f"{n} cases ({args.kind}): {wall:.1f} s wall, {cpu:.1f} s CPU, {1e3 * wall / n:.3f} ms a case (wall)")


if __name__ == "__main__":
    main()
