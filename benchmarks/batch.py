"""Batch throughput: cases per second on 1 and 2 workers for the paper scenario, and the 2-worker speed-up.

    python benchmarks/batch.py [--cases 16] [--engine local|ray]
    python benchmarks/batch.py --whole-process [--cases 24] [--rounds 2] [--controller tsfnn] [--pack K]

The cases are the paper scenario (experiments/paper.toml, the T-S FNN controller, 20 s) with ``sim.seed`` 0..N-1,
so they cost the same and differ in id (``sim.seed`` does not change the paper scenario's physics). Each
measurement runs a whole batch into a fresh folder, pool start-up and
result writing included, as a user sees it; the forkserver is started (and its imports paid) once by a warm-up
batch first, the way a long batch pays it once. Target: speed-up >= 1.8 on 2 workers.

``--whole-process``: the user's view of a short batch, start-up included. ``tsfnn batch`` of N paper
cases on one worker as a process of its own (Python start, imports, the forkserver and its warm-up, the result
files) against a process of the bare loop doing the same steps (``import mujoco, numpy``, the model, N x the run's
``mj_step`` calls with the road joint written before each, nothing else). The two alternate, ``--rounds`` times
each; the ratio is best over best. Targets: the cases in packs (the default), <= 0.7x for the T-S FNN and <= 0.35x
for passive, skyhook or LQR (``--controller``); each case alone (``--pack 1``), within 1.6x.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tsfnn.batch import load_sweep, run_batch  # noqa: E402


def _sweep_file(folder: Path, seeds: range, tag: str, controller: str = "tsfnn") -> Path:
    # Seeds of their own per batch: distinct case ids (nothing is skipped), the same cost.
    path = folder / f"bench_{tag}.toml"
    path.write_text(
        f'base = "{(ROOT / "experiments" / "paper.toml").as_posix()}"\n'
        f"seeds = {list(seeds)}\n"
        f'seed_keys = ["sim.seed"]\n'
        f'[[cases]]\n"controller.type" = "{controller}"\n'
    )
    return path


def _sweep(folder: Path, seeds: range, tag: str):
    return load_sweep(_sweep_file(folder, seeds, tag))


#: The bare process: the same model, the same number of steps, nothing else (argv: model file, cases, steps).
_BARE_PROCESS = """
import sys
import mujoco, numpy as np
model = mujoco.MjModel.from_xml_path(sys.argv[1])
cases, n = int(sys.argv[2]), int(sys.argv[3])
road = model.joint("road_z")
ir, irv = model.jnt_qposadr[road.id], model.jnt_dofadr[road.id]
t = np.arange(n) * model.opt.timestep
z_r, dz_r = 0.01 * np.sin(2 * np.pi * t), 0.02 * np.pi * np.cos(2 * np.pi * t)
for _ in range(cases):
    data = mujoco.MjData(model)
    qpos, qvel, step = data.qpos, data.qvel, mujoco.mj_step
    for k in range(n):
        qpos[ir] = z_r[k]
        qvel[irv] = dz_r[k]
        step(model, data)
"""


def _whole_process(cases: int, rounds: int, controller: str, pack: int | None) -> None:
    import subprocess

    from tsfnn.config import load_experiment

    paper = load_experiment(ROOT / "experiments" / "paper.toml")
    n = paper.sim.n_steps
    # The model as the paper scenario steps it: the same file, time step and integrator.
    assert (paper.sim.dt, paper.sim.integrator) == (0.0005, "RK4"), "the bare process assumes the model file's options"
    model = ROOT / "models" / "quarter_car.xml"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
    print(
        f"whole process, paper scenario ({paper.sim.duration:g} s, {n} steps per case), {cases} cases of "
        f"{controller}, 1 worker, --pack {pack or 'default'}, {rounds} alternating rounds; "
        f"load average {os.getloadavg()[0]:.2f} before"
    )
    batch_s, bare_s = [], []
    with tempfile.TemporaryDirectory(prefix="tsfnn-bench-") as tmp:
        tmp = Path(tmp)
        sweep = _sweep_file(tmp, range(cases), "whole", controller)
        packing = [] if pack is None else ["--pack", str(pack)]
        for i in range(rounds):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", _BARE_PROCESS, str(model), str(cases), str(n)], check=True, env=env)
            bare_s.append(time.perf_counter() - t0)
            out = tmp / f"out{i}"
            t0 = time.perf_counter()
            subprocess.run(
                [sys.executable, "-m", "tsfnn.cli", "batch", str(sweep), "--out", str(out), "--workers", "1"]
                + ["--quiet"]
                + packing,
                check=True,
                env=env,
            )
            batch_s.append(time.perf_counter() - t0)
            print(f"  round {i + 1}: bare process {bare_s[-1]:.2f} s, tsfnn batch {batch_s[-1]:.2f} s")
    ratio = min(batch_s) / min(bare_s)
    target = 0.7 if controller == "tsfnn" else 0.35  # with packs (1 case a model: 1.6)
    if pack == 1:
        target = 1.6
    print(
        f"tsfnn batch {min(batch_s):.2f} s / bare process {min(bare_s):.2f} s = {ratio:.2f} "
        f"(target <= {target}: {'met' if ratio <= target else 'NOT met'}); load average {os.getloadavg()[0]:.2f} after"
    )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", type=int, default=None, help="cases per batch (default 16; --whole-process 24)")
    p.add_argument("--engine", choices=("local", "ray"), default="local")
    p.add_argument("--whole-process", action="store_true", help="tsfnn batch as a process vs a bare-loop process")
    p.add_argument("--rounds", type=int, default=2, help="--whole-process: alternating rounds (best of each)")
    p.add_argument("--controller", default="tsfnn", help="--whole-process: the cases' controller.type")
    p.add_argument("--pack", type=int, default=None, help="--whole-process: tsfnn batch --pack K (default its own)")
    args = p.parse_args()
    if args.whole_process:
        _whole_process(args.cases or 24, args.rounds, args.controller, args.pack)
        return 0
    args.cases = args.cases or 16
    print(
        f"paper scenario, {args.cases} cases per batch, engine {args.engine}, {os.cpu_count()} cores, "
        f"load average {os.getloadavg()[0]:.2f} (other work on the machine skews the speed-up)"
    )
    with tempfile.TemporaryDirectory(prefix="tsfnn-bench-") as tmp:
        tmp = Path(tmp)
        if args.engine == "ray":  # one Ray for all batches (run_batch leaves a Ray it did not start running)
            import ray

            ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        run_batch(_sweep(tmp, range(1000, 1002), "warm"), tmp / "warm", engine=args.engine, workers=2, progress=False)
        rates = {}
        for workers in (1, 2):
            sweep = _sweep(tmp, range(workers * 100, workers * 100 + args.cases), f"w{workers}")
            t0 = time.perf_counter()
            result = run_batch(sweep, tmp / f"w{workers}", engine=args.engine, workers=workers, progress=False)
            elapsed = time.perf_counter() - t0
            assert result.done == args.cases and result.failed == 0, result
            rates[workers] = args.cases / elapsed
            import pyarrow.parquet as pq

            busy = sum(pq.read_table(result.results_path).column("wall_s").to_pylist())
            print(
                f"{workers} worker{'s' if workers > 1 else ' '}: {rates[workers]:.3f} cases/s "
                f"({elapsed:.1f} s for {args.cases} cases; workers busy {100 * busy / (workers * elapsed):.0f}% "
                f"of the time)"
            )
    speedup = rates[2] / rates[1]
    print(f"speed-up on 2 workers: {speedup:.2f} (target >= 1.8: {'met' if speedup >= 1.8 else 'NOT met'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
