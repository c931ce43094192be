"""Start-up: a short ``tsfnn run`` against ``python -c "import mujoco, numpy"``, whole processes.

    python benchmarks/startup.py [--repeats 5] [--duration 0.5] [--set controller.type=passive ...]

Runs, alternately and ``--repeats`` times each, the bare process ``python -c "import mujoco, numpy"`` and ``tsfnn run
experiments/paper.toml --set sim.duration=0.5 --no-record --no-figures --quiet`` into a fresh temporary folder (the
T-S FNN of the paper unless ``--set`` says otherwise), on the T-S FNN's numpy path (``TSFNN_NUMBA=0``: what the
README's main command installs) and, when numba is installed, with ``TSFNN_NUMBA`` unset (the default: numba only for
runs of at least ``NUMBA_MIN_PERIODS`` control periods, so this run stays on numpy) and with numba forced
(``TSFNN_NUMBA=1``: the start-up a long run pays), and prints the best wall time of each and their ratio to the bare
process (target: within 2.5x), with the load average beside it (the
machine is shared; only the ratio of the same run means anything). One untimed run of each first, so the numba
cache is built and the files are in the page cache. ``--imports`` adds the ten slowest imports of one run of each
(``python -X importtime``).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BARE = [sys.executable, "-c", "import mujoco, numpy"]


def tsfnn_run(out: Path, duration: float, sets: list[str]) -> list[str]:
    cmd = [sys.executable, "-m", "tsfnn.cli", "run", str(ROOT / "experiments" / "paper.toml"), "--out", str(out)]
    for s in [f"sim.duration={duration}", *sets]:
        cmd += ["--set", s]
    return cmd + ["--no-record", "--no-figures", "--quiet"]


def wall(cmd: list[str], env: dict[str, str] | None = None) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    return time.perf_counter() - t0


def slowest_imports(cmd: list[str], n: int = 10, env: dict[str, str] | None = None) -> list[tuple[float, str]]:
    err = subprocess.run(
        [cmd[0], "-X", "importtime", *cmd[1:]], cwd=ROOT, capture_output=True, text=True, env=env
    ).stderr
    rows = []
    for line in err.splitlines():
        if line.startswith("import time:") and "|" in line:
            _, cumulative, name = line.split("|")
            if cumulative.strip().isdigit() and not name.startswith("  "):  # top-level imports only
                rows.append((int(cumulative) / 1e6, name.strip()))
    return sorted(rows, reverse=True)[:n]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5, help="timed runs of each process (best of)")
    ap.add_argument("--duration", type=float, default=0.5, help="simulated time of the tsfnn run, s")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="an override for the tsfnn run")
    ap.add_argument("--imports", action="store_true", help="also list the slowest top-level imports")
    args = ap.parse_args()
    # The T-S FNN's paths: numpy (the README's main command installs no numba); with the speed extra the default
    # (numba only from NUMBA_MIN_PERIODS control periods on: a 0.5 s run stays on numpy) and numba forced, whose
    # start-up is what a run from NUMBA_MIN_PERIODS on pays.
    env = {k: v for k, v in os.environ.items() if k != "TSFNN_NUMBA"}
    variants = {"numpy path (TSFNN_NUMBA=0)": {**env, "TSFNN_NUMBA": "0"}}
    if importlib.util.find_spec("numba") is not None:
        variants["speed extra, default"] = env
        variants["numba forced (TSFNN_NUMBA=1)"] = {**env, "TSFNN_NUMBA": "1"}
    with tempfile.TemporaryDirectory() as tmp:
        runs = iter(range(10**6))

        def cmd() -> list[str]:
            return tsfnn_run(Path(tmp) / f"run{next(runs)}", args.duration, args.sets)

        for env in variants.values():
            wall(cmd(), env)  # warm: numba cache, page cache
        bare, ours = [], {name: [] for name in variants}
        for _ in range(args.repeats):
            bare.append(wall(BARE))
            for name, env in variants.items():
                ours[name].append(wall(cmd(), env))
        print(f"load average {os.getloadavg()[0]:.1f} (2 cores shared); best of {args.repeats}")
        print(f"python -c 'import mujoco, numpy'               {min(bare):6.2f} s")
        for name, times in ours.items():
            print(f"tsfnn run {args.duration:g} s, {name:30s} {min(times):6.2f} s  {min(times) / min(bare):.2f}x")
        print("target 2.5x")
        if args.imports:
            for name, env in variants.items():
                print(f"slowest top-level imports of the tsfnn run, {name} (cumulative s):")
                for seconds, mod in slowest_imports(cmd(), env=env):
                    print(f"  {seconds:6.2f}  {mod}")


if __name__ == "__main__":
    main()
