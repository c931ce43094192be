"""Speed of the vector environment: N sub-environments with zero actions, in steps per second (sub-environment steps).

    python benchmarks/gym_vector.py [--n 64] [--steps 200] [--repeats 3] [--no-async]

The three ways ``gymnasium.make_vec("tsfnn/Suspension-v0", num_envs=N, ...)`` steps N episodes of the paper's
experiment (``experiments/paper.toml``, 20 s: no episode ends inside the timed steps, so no reset is timed):

* ``vector_entry_point``: :class:`tsfnn.envs.vector.SuspensionVectorEnv`, the N episodes in one environment, their
  rows in one MuJoCo model (``tsfnn.pack.SimulationPack``, one ``mj_step`` for the N cars);
* ``sync``: Gymnasium's ``SyncVectorEnv`` over N single environments (``gymnasium.make``'s, one after the other);
* ``async``: Gymnasium's ``AsyncVectorEnv``, N single environments in N worker processes (on this 2-core machine
  the workers share two cores, so it measures the pipes and the scheduling more than the stepping).

Each is made, reset (seed 0) and stepped a few times untimed (each process loads its compiled kernels then), then
--steps vector steps are timed, --repeats times in turn (vector, sync, async, vector, ...: the same load for
each); a row gives the median in wall time and, for the two that run in this thread, in its CPU time
(``time.thread_time``, which other processes on a shared machine do not inflate), and the ratio to ``sync``. The
target: ``vector_entry_point`` >= 3x ``sync`` at N = 64.
"""

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import gymnasium  # noqa: E402

import tsfnn.envs  # noqa: E402, F401
from tsfnn import markdown  # noqa: E402

PAPER = ROOT / "experiments" / "paper.toml"


def timed_s(envs, actions, steps: int) -> tuple[float, float]:
    """(wall s, CPU s of this thread) of ``steps`` vector steps."""
    c0, t0 = time.thread_time(), time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = envs.step(actions)
    wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
    if terminated.any() or truncated.any():
        raise SystemExit("error: an episode ended inside the timed steps: give fewer --steps")
    return wall, cpu


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=64, help="sub-environments (64)")
    p.add_argument("--steps", type=int, default=200, help="vector steps timed per repeat (200)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--no-async", action="store_true", help="leave out AsyncVectorEnv (N worker processes)")
    args = p.parse_args()
    if args.n < 1 or args.steps < 1 or args.repeats < 1:
        print("error: --n, --steps and --repeats must be >= 1", file=sys.stderr)
        raise SystemExit(2)
    modes = ["vector_entry_point", "sync"] + ([] if args.no_async else ["async"])
    print(f"load average {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores); N = {args.n}, zero actions")
    envs = {}
    for mode in modes:
        envs[mode] = e = gymnasium.make_vec("tsfnn/Suspension-v0", args.n, vectorization_mode=mode, experiment=PAPER)
        e.reset(seed=0)
    actions = np.zeros((args.n, 1), np.float32)
    for e in envs.values():  # untimed: every process has its compiled kernels loaded
        timed_s(e, actions, 5)
    times = {mode: [] for mode in modes}
    for _ in range(args.repeats):
        for mode in modes:
            times[mode].append(timed_s(envs[mode], actions, args.steps))
    for e in envs.values():
        e.close()
    sub_steps = args.n * args.steps
    wall = {m: statistics.median(w for w, _ in times[m]) for m in modes}
    cpu = {m: statistics.median(c for _, c in times[m]) for m in modes}
    rows = []
    for m in modes:
        in_thread = m != "async"
        rows.append(
            [
                f"`{m}`",
                f"{sub_steps / wall[m]:,.0f}",
                f"{sub_steps / cpu[m]:,.0f}" if in_thread else "-",
                f"{wall['sync'] / wall[m]:.2f}x",
                f"{cpu['sync'] / cpu[m]:.2f}x" if in_thread else "-",
                f"{wall[m] / sub_steps * 1e6:.1f}",
            ]
        )
    head = ["vectorization_mode", "steps/s (wall)", "steps/s (CPU)", "/ sync (wall)", "/ sync (CPU)", "us a step"]
    print("\n".join(markdown.table(head, rows, align="lrrrrr")))
    ratio = cpu["sync"] / cpu["vector_entry_point"]
    print(
        f"vector_entry_point / SyncVectorEnv: {ratio:.2f}x in CPU time (target >= 3x at N = 64); "
        f"load average {os.getloadavg()[0]:.2f}"
    )


if __name__ == "__main__":
    main()
