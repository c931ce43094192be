"""Time to write a run's figures (``figures/`` of ``tsfnn run``): the full car's against the quarter car's paper run.

    python benchmarks/figures.py [--repeats 3] [--controller passive]

Simulates experiments/paper.toml (the quarter car) and experiments/full_car.toml (the full car, its controller
replaced by ``--controller``: the figures do not depend on which), 40,000 rows each, once. Then ``--repeats``
rounds of [quarter car, full car] x [the package's writer, the plain one], alternated so that all see the same
machine load; the best of each is kept. The package's writer is ``tsfnn.figures.write_run_figures`` as it is (one
draw a figure, long lines drawn as their envelopes); the plain one is the same figures saved with
``Figure.savefig`` on every row (the writer before: the layout pass and the draw, 40,000 points a line). Prints
CPU s (``time.process_time``: the machine is shared) and wall s of each, the full car over the quarter car, the
plain over the package's, the points drawn, and the load average before and after.

Measured: tsfnn/figures.py's docstring (the numbers, and where the rest of the time goes).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tsfnn import figures  # noqa: E402
from tsfnn.config import load_experiment  # noqa: E402
from tsfnn.io import atomic_path  # noqa: E402
from tsfnn.sim import simulate  # noqa: E402

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def plain_save(fig, path: Path) -> Path:
    """The reference: ``Figure.savefig`` with every row of every line (its layout pass, then its draw)."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=fig.dpi)
    return path


def points(fig) -> int:
    axes, n = list(fig.axes), 0
    while axes:
        ax = axes.pop()
        axes.extend(ax.child_axes)
        n += sum(len(line.get_xdata()) for line in ax.get_lines())
    return n


def write_s(traj, config, save) -> tuple[float, float, int]:
    """(CPU s, wall s, points drawn) of writing the run's figures with ``save`` as the writer's ``_save``."""
    drawn = [0]

    def counted(fig, path):
        out = save(fig, path)
        drawn[0] += points(fig)
        return out

    package_save = figures._save
    figures._save = counted
    try:
        with tempfile.TemporaryDirectory() as tmp:
            c0, w0 = time.process_time(), time.perf_counter()
            figures.write_run_figures(traj, config, tmp)
            return time.process_time() - c0, time.perf_counter() - w0, drawn[0]
    finally:
        figures._save = package_save


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--controller", default="passive", help="the full car's controller type (default passive)")
    args = ap.parse_args(argv)
    print(f"load average before: {os.getloadavg()[0]:.2f}", flush=True)
    runs = {
        "quarter car (paper.toml)": load_experiment(EXPERIMENTS / "paper.toml"),
        "full car (full_car.toml)": load_experiment(
            EXPERIMENTS / "full_car.toml", [f'controller.type="{args.controller}"']
        ),
    }
    trajs = {name: simulate(cfg) for name, cfg in runs.items()}
    package_save = figures._save
    writers = {"package": package_save, "plain savefig": plain_save}
    best: dict[tuple[str, str], tuple[float, float, int]] = {}
    for name, cfg in runs.items():  # warm-up: fonts, the first figure
        write_s(trajs[name], cfg, package_save)
    for _ in range(args.repeats):
        for name, cfg in runs.items():
            for writer, save in writers.items():
                cpu, wall, n = write_s(trajs[name], cfg, save)
                old = best.get((name, writer), (float("inf"), float("inf"), n))
                best[(name, writer)] = (min(old[0], cpu), min(old[1], wall), n)
    for (name, writer), (cpu, wall, n) in best.items():
        rows = len(trajs[name])
        print(f"{name:26s} {writer:14s} {cpu:6.2f} CPU s {wall:6.2f} wall s  {n:>9,d} points ({rows:,d} rows)")
    q, f = runs
    for writer in writers:
        cpu = best[(f, writer)][0] / best[(q, writer)][0]
        wall = best[(f, writer)][1] / best[(q, writer)][1]
        print(f"full car / quarter car, {writer}: {cpu:.2f}x CPU, {wall:.2f}x wall")
    for name in runs:
        cpu = best[(name, "plain savefig")][0] / best[(name, "package")][0]
        wall = best[(name, "plain savefig")][1] / best[(name, "package")][1]
        print(f"{name}: plain savefig / package {cpu:.2f}x CPU, {wall:.2f}x wall")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
