"""Benchmark: the comparison recording of the five controllers on the paper scenario (time, size). Not a test.

    python benchmarks/comparison.py [--repeat 3] [--max-rate HZ] [--out DIR]

Simulates experiments/paper.toml under tsfnn, backstepping, passive, skyhook and LQR once, writes the five run
folders (trajectory.parquet, signals.parquet, config.resolved.toml) and then times, in one warm process (one
warm-up first), what ``tsfnn compare RUN_DIR... --out FILE.rrd`` does: read the folders
(``run_folder_cases``) and write the comparison (``write_comparison``). Each repeat is alternated with the bare
MuJoCo loop of the same 20 s scenario (``benchmarks/closed_loop.bare_loop_s``), so the figure that travels between
machines and loads is the ratio to it. Targets: the file under 60 MB, written in under 10 s. Exit code 1
when one is missed. The load (``uptime``) is printed beside the figures.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from closed_loop import bare_loop_s  # noqa: E402

from tsfnn.comparison import run_folder_cases, write_comparison  # noqa: E402
from tsfnn.config import load_experiment  # noqa: E402
from tsfnn.runfolder import write_run  # noqa: E402
from tsfnn.sim import simulate  # noqa: E402

CONTROLLERS = ("tsfnn", "backstepping", "passive", "skyhook", "lqr")
MAX_MB = 60.0
MAX_S = 10.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--max-rate", type=float, default=None, metavar="HZ", help="as tsfnn compare --max-rate")
    ap.add_argument("--out", type=Path, default=None, help="folder to keep the runs and the .rrd in")
    args = ap.parse_args(argv)

    scratch = None if args.out else tempfile.TemporaryDirectory(prefix="tsfnn-bench-")
    out = args.out or Path(scratch.name)
    folders = []
    for controller in CONTROLLERS:
        config = load_experiment(ROOT / "experiments" / "paper.toml", [f'controller.type="{controller}"'])
        folder = out / controller
        write_run(simulate(config), config, folder, record=False, figures=False)
        folders.append(folder)
    path = out / "comparison.rrd"
    write_comparison(run_folder_cases(folders[:2]), path, max_rate_hz=args.max_rate)  # warm-up: imports

    t_cmp, t_bare = [], []
    for _ in range(args.repeat):
        t_bare.append(bare_loop_s(config))
        t0 = time.perf_counter()
        cases = run_folder_cases(folders)
        write_comparison(cases, path, max_rate_hz=args.max_rate)
        t_cmp.append(time.perf_counter() - t0)
    cmp_s, bare_s = statistics.median(t_cmp), statistics.median(t_bare)
    size = path.stat().st_size
    load = os.getloadavg()
    print(
        f"scenario: paper, {config.sim.duration:g} s, {len(CONTROLLERS)} controllers ({', '.join(CONTROLLERS)}), "
        f"max rate {args.max_rate or 'every row'}; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} "
        f"on {os.cpu_count()} cores"
    )
    print(f"read + write_comparison: {cmp_s:.2f} s (median of {args.repeat}: {', '.join(f'{x:.2f}' for x in t_cmp)})")
    print(f"bare MuJoCo loop, 20 s:  {bare_s:.2f} s (median of {args.repeat}: {', '.join(f'{x:.2f}' for x in t_bare)})")
    print(f"ratio comparison / bare loop: {cmp_s / bare_s:.2f} (target: under {MAX_S:g} s)")
    print(f"file size: {size / 1e6:.1f} MB (target <= {MAX_MB:g} MB)  {path}")
    ok = cmp_s <= MAX_S and size / 1e6 <= MAX_MB
    print("PASS" if ok else "MISS")
    if scratch is not None:
        scratch.cleanup()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
