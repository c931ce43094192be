"""Speed of the half or full car's 20 s scenario against the bare MuJoCo loop of the same model (target:
3x for the full car, passive and per-corner T-S FNN).

    python benchmarks/vehicle.py [--vehicle full_car|half_car] [--repeats 3] [--set section.key=value ...] [TYPE ...]

For each controller type (default passive and tsfnn, the paper's T-S FNN on each corner: four 3125-rule
controllers on the full car): one warm-up run, then ``--repeats`` rounds of [bare loop, simulate()] alternated so
that both see the same machine load; the best of each is kept and their ratio printed (simulate() / bare), in CPU
time (``time.process_time``: the machine is shared) and wall time. The bare loop writes the road joints of every
wheel (the rows the run writes) and calls ``mj_step``, nothing else, on the same model. The load average is printed.
``--set`` overrides apply to every type (e.g. ``--set tire.model=rolling``: the bare loop then steps the contact
tire's model, so the ratio is the rolling tire's cost over the physics it needs).

Measured on branch vehicle (004accf and on main ec41b10 + 2 commits; one BLAS thread; a shared 2-core machine,
load average 2.7-3.7), CPU-time ratio, best of 3, the range of two sessions: full car per-corner T-S FNN
2.44-2.53x (four 3125-rule kernels and mj_step in the compiled loop, tsfnn._numba's Corners kind; it was 4.23x in
the Python loop), passive 2.12-2.16x, skyhook 1.71-2.29x (the Python loop); half car per-corner T-S FNN
1.89-2.44x, passive 2.15-2.30x. The 3x target is met by all of them. Where the per-corner
T-S FNN's time goes now: the four kernels, about as much as the physics (their four 250 KB models are streamed
through the cache every control period), and mj_step itself, slower in the run than in the bare loop (the kernels
evict its data); no Python per row. On this machine mj_step's own cost differs by up to 2x from one process to the
next (1.6-3.8 s of mj_step in the same 20 s passive run, load about 3), which is why the bare loop is measured in
the same process beside each run, alternately, and the best kept.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import mujoco

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tsfnn.config import load_experiment  # noqa: E402
from tsfnn.sim import Simulation, simulate  # noqa: E402
from tsfnn.vehicles import make_plant  # noqa: E402

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def bare_loop_s(config) -> tuple[float, float]:
    """(CPU s, wall s) of the bare loop: the run's road under every wheel written, ``mj_step``, for every row."""
    sim = Simulation(config)  # the road per wheel, as the run samples it
    z_r, dz_r = sim.z_r, sim.dz_r
    plant = make_plant(config)
    plant.reset(config.sim.initial_state)
    model, data = plant.model, plant.data
    qpos, qvel = data.qpos, data.qvel
    rq, rv = plant.road_adr
    step = mujoco.mj_step
    c0, w0 = time.process_time(), time.perf_counter()
    for k in range(config.sim.n_steps):
        qpos[rq] = z_r[k]
        qvel[rv] = dz_r[k]
        step(model, data)
    return time.process_time() - c0, time.perf_counter() - w0


def run_s(config) -> tuple[float, float]:
    c0, w0 = time.process_time(), time.perf_counter()
    simulate(config)
    return time.process_time() - c0, time.perf_counter() - w0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("types", nargs="*", default=["passive", "tsfnn"])
    ap.add_argument("--vehicle", choices=("full_car", "half_car"), default="full_car")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    path = EXPERIMENTS / f"{args.vehicle}.toml"
    sets = " ".join(args.sets)
    print(f"{path.name} {sets}, 20 s, dt 0.5 ms, control 1 ms; best of {args.repeats}; load {os.getloadavg()}")
    print(f"{'controller':<12} {'bare cpu s':>10} {'run cpu s':>10} {'cpu ratio':>9} {'wall ratio':>10}")
    for name in args.types:
        cfg = load_experiment(path, ([] if name == "tsfnn" else [f'controller={{type="{name}"}}']) + args.sets)
        simulate(cfg)  # warm-up: caches, any one-time compilation
        bare, run = [], []
        for _ in range(args.repeats):
            bare.append(bare_loop_s(cfg))
            run.append(run_s(cfg))
        b_cpu, r_cpu = min(b[0] for b in bare), min(r[0] for r in run)
        b_wall, r_wall = min(b[1] for b in bare), min(r[1] for r in run)
        print(f"{name:<12} {b_cpu:>10.3f} {r_cpu:>10.3f} {r_cpu / b_cpu:>9.2f} {r_wall / b_wall:>10.2f}", flush=True)
    print(f"load after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
