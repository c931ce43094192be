"""Speed of the closed loop against a bare MuJoCo stepping loop on the same model.

    python benchmarks/closed_loop.py [--quick] [--cases 6] [--no-reference]

Prints steps per second of
  * the bare loop: write the road joint (qpos, qvel) and ``mj_step``, nothing else (same model, RK4, 0.5 ms);
  * the same bare loop with MuJoCo's stage timers off (``tsfnn.mujoco_library.stage_timers_off``: as a run steps);
  * the same bare loop compiled (numba, ``mj_step`` called from C: the physics alone, for reference);
  * ``tsfnn.sim.simulate`` with each controller (whole run: road sampling, logging, F_z, everything), the T-S FNN
    grid both in its compiled loop (the default with numba, ``tsfnn._numba.closed_loop``) and in the Python loop;
and their ratio (closed-loop time / bare time, each row measured alternately with its own bare loops so that both
see the same machine load), for the paper scenario, for the ``grid``
(3125 rules) and ``diagonal`` (5 rules) rule bases, and for 5, 20 and 80 s runs (the cost should grow linearly).
Then the batch measure: N paper cases in one process after a warm-up (total / N against the bare loop), and the
same through ``tsfnn.batch.run_batch`` on 1 and 2 workers (pool start, result files and all, as a user sees it);
the memory of a run (tracemalloc peak against the trajectory's own bytes, for 5, 20 and 80 s, and the peak RSS
over repeated 80 s runs); the fast controller against ``implementation = "reference"`` over the 20 s paper run.
Each time is the best of a few repeats; the load average is printed beside them (2 cores, shared machine).
"""

from __future__ import annotations

import argparse
import gc
import os
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from tsfnn.config import load_experiment  # noqa: E402
from tsfnn.plant import QuarterCar  # noqa: E402
from tsfnn.road import make_road  # noqa: E402
from tsfnn.sim import simulate  # noqa: E402

PAPER = Path(__file__).resolve().parents[1] / "experiments" / "paper.toml"


def bare_loop_s(config) -> float:
    """Wall time of the bare loop for the config's duration (s)."""
    plant = QuarterCar(config.plant, config.sim)
    n = config.sim.n_steps
    z_r, dz_r = make_road(config.road).sample(np.arange(n) * config.sim.dt)
    plant.reset(config.sim.initial_state)
    model, data = plant.model, plant.data
    qpos, qvel, ir, irv = data.qpos, data.qvel, plant.qpos_adr["road"], plant.dof_adr["road"]
    step = mujoco.mj_step
    t0 = time.perf_counter()
    for k in range(n):
        qpos[ir] = z_r[k]
        qvel[irv] = dz_r[k]
        step(model, data)
    return time.perf_counter() - t0


def bare_compiled_s(config) -> float | None:
    """Wall time of the bare loop compiled with numba (mj_step called from C), or None where it cannot run."""
    from tsfnn.controllers.fuzzy_neural.controller import NUMBA

    if not NUMBA.available:
        return None
    from tsfnn import _numba

    if _numba.loop_unavailable():  # (binds mj_step for the ExternalFunction below)
        return None
    global _BARE_C
    if _BARE_C is None:
        import numba

        mj_step = numba.types.ExternalFunction("mj_step", numba.types.void(numba.types.uint64, numba.types.uint64))

        def loop(ma, da, qpos, qvel, ir, irv, z_r, dz_r):
            for k in range(z_r.size):
                qpos[ir] = z_r[k]
                qvel[irv] = dz_r[k]
                mj_step(ma, da)

        _BARE_C = numba.njit(loop)
    plant = QuarterCar(config.plant, config.sim)
    n = config.sim.n_steps
    z_r, dz_r = make_road(config.road).sample(np.arange(n) * config.sim.dt)
    plant.reset(config.sim.initial_state)
    ir, irv = plant.qpos_adr["road"], plant.dof_adr["road"]
    args = (plant.model._address, plant.data._address, plant.data.qpos, plant.data.qvel, ir, irv)
    _BARE_C(*args, z_r[:2], dz_r[:2])  # compile
    plant.reset(config.sim.initial_state)
    t0 = time.perf_counter()
    _BARE_C(*args, z_r, dz_r)
    return time.perf_counter() - t0


_BARE_C = None


def best(fn, repeats: int) -> float:
    return min(fn() for _ in range(repeats))


def interleaved(config, repeats: int, fastloop: bool = True) -> tuple[float, float]:
    """(best bare loop, best closed loop) in seconds, measured alternately so that both see the same machine load.
    ``fastloop`` False runs the closed loop in the Python loop even where the compiled loop could run it."""
    from tsfnn import sim

    bare, closed = [], []
    offer = sim._CompiledChunks.__dict__["for_simulation"]
    try:
        for _ in range(repeats):
            bare.append(bare_loop_s(config))
            if not fastloop:
                sim._CompiledChunks.for_simulation = classmethod(lambda cls, s: None)
            closed.append(closed_loop_s(config))
            sim._CompiledChunks.for_simulation = offer
    finally:
        sim._CompiledChunks.for_simulation = offer
    return min(bare), min(closed)


def closed_loop_s(config) -> float:
    t0 = time.perf_counter()
    traj = simulate(config)
    wall = time.perf_counter() - t0
    if traj.divergence is not None:
        print(f"  note: {traj.divergence.message()}", file=sys.stderr)
    return wall


def _load() -> str:
    return "load average " + " ".join(f"{v:.2f}" for v in os.getloadavg())


def _traj_bytes(traj) -> int:
    return sum(v.nbytes for v in traj.columns.values()) + sum(v.nbytes for v in traj.signals.values())


def _row(label: str, n: int, bare: float, wall: float, extra: str = "") -> None:
    print(f"{label:48s} {n / wall:10.0f} {wall:8.3f} {wall / bare:6.2f}" + extra)


def _table(base, repeats: int, durations) -> float:
    print(f"{'case':48s} {'steps/s':>10s} {'wall s':>8s} {'ratio':>6s}")
    n = base.sim.n_steps
    bare_loop_s(base)  # warm-up
    bare = best(lambda: bare_loop_s(base), repeats)
    _row("bare mj_step loop (20 s)", n, bare, bare)
    from tsfnn.mujoco_library import stage_timers_off

    bares, untimed = [], []
    for _ in range(repeats):  # alternated with the bare loop as the bindings run it (their clock timing each stage)
        bares.append(bare_loop_s(base))
        with stage_timers_off():
            untimed.append(bare_loop_s(base))
    _row("bare loop, MuJoCo's stage timers off (20 s)", n, min(bares), min(untimed), "   (as a run steps)")
    if bare_compiled_s(base) is not None:  # (compiles it)
        bares, compiled = [], []
        for _ in range(repeats):  # alternated with the Python bare loop, as the rows below
            bares.append(bare_loop_s(base))
            compiled.append(bare_compiled_s(base))
        _row("bare loop compiled (numba, mj_step from C; 20 s)", n, min(bares), min(compiled), "   (the physics alone)")
    for label in ("passive", "skyhook", "lqr", "backstepping"):
        cfg = load_experiment(PAPER, [f"controller.type={label}"])
        bare_d, wall = interleaved(cfg, repeats)
        _row(label + " (20 s)", n, bare_d, wall)
    from tsfnn.controllers.fuzzy_neural.controller import NUMBA

    for rules, label in (("grid", "tsfnn grid (3125 rules)"), ("diagonal", "tsfnn diagonal (5 rules)")):
        loops = [(True, "")]
        if rules == "grid" and NUMBA.enabled:
            loops = [(True, ", compiled loop"), (False, ", Python loop")]
        for fast, how in loops:
            for duration in durations:
                cfg = load_experiment(PAPER, [f"sim.duration={duration}", f'controller.rules="{rules}"'])
                bare_d, wall = interleaved(cfg, repeats, fastloop=fast)
                nd = cfg.sim.n_steps
                _row(
                    f"{label}{how}, {duration:g} s",
                    nd,
                    bare_d,
                    wall,
                    f"   (bare {nd / bare_d:.0f} steps/s; {1e6 * wall / nd:.2f} us/step)",
                )
    print(f"  [{_load()}]")
    return bare


def _in_process_batch(base, cases: int, repeats: int) -> None:
    """N paper cases one after the other in this process (after the warm-up of the table above)."""
    bares, totals = [], []
    for _ in range(repeats):
        bares.append(bare_loop_s(base))
        t0 = time.perf_counter()
        for _ in range(cases):
            simulate(base)
        totals.append(time.perf_counter() - t0)
    bare = min(bares)
    per = min(totals) / cases
    print(
        f"in one process, {cases} paper cases: {per:.3f} s per case, bare loop {bare:.3f} s: ratio {per / bare:.2f}"
        f"   [{_load()}]"
    )


def _batch(cases: int, base) -> None:
    """run_batch on 1 and 2 workers; the 1-worker time per case against the bare loop measured just before and
    just after it (the lower of the two)."""
    from batch import _sweep

    from tsfnn.batch import run_batch

    with tempfile.TemporaryDirectory(prefix="tsfnn-bench-") as tmp:
        tmp = Path(tmp)
        run_batch(_sweep(tmp, range(1000, 1002), "warm"), tmp / "warm", workers=2, progress=False)
        rates = {}
        for workers in (1, 2):
            sweep = _sweep(tmp, range(workers * 100, workers * 100 + cases), f"w{workers}")
            bare = bare_loop_s(base)
            t0 = time.perf_counter()
            result = run_batch(sweep, tmp / f"w{workers}", workers=workers, progress=False)
            elapsed = time.perf_counter() - t0
            bare = min(bare, bare_loop_s(base))
            assert result.done == cases and result.failed == 0, result
            rates[workers] = cases / elapsed
            per = elapsed / cases
            print(
                f"run_batch, {workers} worker{'s' if workers > 1 else ' '}: {rates[workers]:.2f} cases/s, "
                f"{per:.3f} s per case"
                + (
                    f" = {per / bare:.2f} x the bare loop ({bare:.3f} s)"
                    if workers == 1
                    else f" (speed-up {rates[2] / rates[1]:.2f})"
                )
                + f"   [{_load()}]"
            )


def _memory(durations) -> None:
    print("memory of one grid run (tracemalloc peak, numpy buffers included):")
    for duration in durations:
        cfg = load_experiment(PAPER, [f"sim.duration={duration}"])
        gc.collect()
        tracemalloc.start()
        traj = simulate(cfg)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        tb = _traj_bytes(traj)
        print(
            f"  {duration:4g} s: trajectory {tb / 1e6:7.2f} MB, peak {peak / 1e6:7.2f} MB, "
            f"peak / trajectory {peak / tb:.2f}, peak - trajectory {(peak - tb) / 1e6:6.2f} MB"
        )
        del traj
    # In a process of its own: ru_maxrss is the peak over the process's life, and this one's earlier rows (glibc
    # keeps freed large blocks in its heap) would set it.
    rss = subprocess.run(
        [sys.executable, "-c", _RSS_PROCESS, str(PAPER)],
        check=True,
        capture_output=True,
        text=True,
        cwd=PAPER.parents[1],
    ).stdout.split()
    print("  peak RSS of a fresh process after each of three 80 s runs: " + ", ".join(f"{r} MB" for r in rss))


_RSS_PROCESS = """
import gc, resource, sys
from tsfnn.config import load_experiment
from tsfnn.sim import simulate
cfg = load_experiment(sys.argv[1], ["sim.duration=80"])
for _ in range(3):
    traj = simulate(cfg)
    del traj
    gc.collect()
    print(f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f}")
"""


def _reference() -> None:
    fast = simulate(load_experiment(PAPER))
    ref = simulate(load_experiment(PAPER, ['controller.implementation="reference"']))
    du = np.abs(fast["u_cmd"] - ref["u_cmd"]).max()
    dx = np.abs(fast.state - ref.state).max()
    ds = max(np.abs(fast.signals[k] - ref.signals[k]).max() for k in fast.signals)
    print(
        f"fast vs reference, 20 s paper run: max |du_cmd| {du:.3g} N, max |dx| {dx:.3g}, max |d signal| {ds:.3g} "
        f"(reference {ref.wall_time_s:.1f} s, fast {fast.wall_time_s:.2f} s)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats, no 80 s run")
    ap.add_argument("--repeats", type=int, default=3, help="repeats per figure (the best is kept)")
    ap.add_argument("--cases", type=int, default=6, help="paper cases per batch measurement")
    ap.add_argument("--no-reference", action="store_true", help="skip the fast-vs-reference run (about 7 s)")
    args = ap.parse_args()
    repeats = 1 if args.quick else args.repeats
    durations = (5.0, 20.0) if args.quick else (5.0, 20.0, 80.0)

    from tsfnn.controllers.fuzzy_neural.controller import NUMBA

    backend = "numba kernel" if NUMBA.enabled else "numpy (numba not installed or TSFNN_NUMBA=0)"
    print(
        f"mujoco {mujoco.__version__}, numpy {np.__version__}, tsfnn grid path: {backend}; {os.cpu_count()} cores, "
        f"{_load()}"
    )
    print("paper scenario, RK4 at 0.5 ms, control at 1 ms")
    base = load_experiment(PAPER)
    closed_loop_s(base)  # warm-up: imports, numba's cache, the model compiler
    _table(base, repeats, durations)
    _in_process_batch(base, args.cases, repeats)
    _batch(args.cases, base)
    _memory(durations)
    if not args.no_reference:
        _reference()


if __name__ == "__main__":
    main()
