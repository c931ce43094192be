"""What a pack saves: the cost of one physics step per car, K quarter cars in one model against one car alone.

    python benchmarks/pack.py [--cases 1 4 16 64] [--steps 4000] [--repeats 3]
    python benchmarks/pack.py --loop [--controllers passive skyhook lqr tsfnn backstepping] [--cases 1 16 64]
        [--set tire.model=contact ...]
    TSFNN_NUMBA=1 python benchmarks/pack.py --kernels [--cases 1 16 24] [--steps 4000]

For each K: K paper quarter cars (models/quarter_car.xml, Table 1) packed by ``tsfnn.pack.pack_models``, stepped
``--steps`` times with each car's road joint written before each step (one numpy write for all K), against the same
number of steps of one car alone (its road written the same way) measured in the same round, best of
``--repeats``. Prints us a step per car and the ratio to the single car (below 1: the pack is cheaper per car).

``--loop``: the closed loop itself, K paper cases (``experiments/paper.toml``, ``--steps`` rows) of each controller
in one ``tsfnn.pack.SimulationPack`` (the compiled loop with its case axis: road, state, controller, logs), against
the bare loop of one car alone in the same round; prints us a row per case and the ratio (the model and the pack
built before the clock starts). ``--set KEY=VALUE`` overrides the cases' experiment (a non-ideal plant:
``tire.model=contact``, ``actuator.time_constant=0.01``); the bare loop is then the plant's own model (with its
contacts and actuator states) stepped alone.

``--kernels``: the T-S FNN's compiled control period alone (``kernel_step`` of the paper's 3125-rule grid, its
updates of eq. (21) on), K controllers' kernels called in turn from compiled code ``--steps`` times each, on states
that change every call, against the bare loop of one car in the same round: what a pack cannot share. Also the
period's pass over the stored model (``_contract50``: 625 x 50 multiply-adds over 250 kB) against numpy's BLAS
``dgemv`` of the same product.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from tsfnn.config import PlantConfig, SimConfig  # noqa: E402
from tsfnn.pack import pack_models  # noqa: E402
from tsfnn.plant import MODEL_PATH, QuarterCar  # noqa: E402


def _loop_s(model, road_q: np.ndarray, road_v: np.ndarray, z: np.ndarray) -> float:
    data = mujoco.MjData(model)
    t0 = time.perf_counter()
    for zk in z:
        data.qpos[road_q] = zk
        data.qvel[road_v] = 0.0
        mujoco.mj_step(model, data)
    return time.perf_counter() - t0


def _loop_table(args) -> None:
    from tsfnn import markdown
    from tsfnn.config import load_experiment
    from tsfnn.pack import SimulationPack
    from tsfnn.sim import Simulation

    z = 0.01 * np.sin(np.arange(args.steps) * 0.01)
    duration = args.steps * SimConfig().dt
    rows = []
    for name in args.controllers:
        config = load_experiment(
            ROOT / "experiments" / "paper.toml", [f"controller.type={name}", f"sim.duration={duration}", *args.set]
        )
        car = Simulation(config).plant if args.set else QuarterCar(PlantConfig(), SimConfig())
        one_q, one_v = np.array([car.qpos_adr["road"]]), np.array([car.dof_adr["road"]])
        Simulation(config).run()  # imports, kernels loaded
        for k in args.cases:
            packed, alone = [], []
            for _ in range(args.repeats):
                pack = SimulationPack([Simulation(config) for _ in range(k)])
                t0 = time.perf_counter()
                pack.run()
                packed.append(time.perf_counter() - t0)
                pack.close()
                alone.append(_loop_s(car.model, one_q, one_v, z))
            p_us, a_us = min(packed) / args.steps / k * 1e6, min(alone) / args.steps * 1e6
            rows.append([name, k, f"{p_us:.2f}", f"{a_us:.2f}", f"{p_us / a_us:.2f}"])
    head = ["controller", "cases in the pack", "us a row per case", "bare loop, one car (us a step)", "ratio"]
    print("\n".join(markdown.table(head, rows, align="lrrrr")))


def _kernel_table(args) -> None:
    import numba
    from numba.typed import List

    from tsfnn.config import load_experiment
    from tsfnn.controllers.fuzzy_neural.kernel import _contract50, kernel_step
    from tsfnn.sim import Simulation

    @numba.njit
    def periods(kerns, xs, n):
        u = 0.0
        for i in range(n):
            for j in range(len(kerns)):
                u = kernel_step(kerns[j], 0.0, xs[(i + j) % xs.shape[0]], u * 1e-3)
        return u

    @numba.njit
    def contract(mu, T, n):
        s = 0.0
        for _ in range(n):
            s += _contract50(mu, T)[0]
        return s

    config = load_experiment(ROOT / "experiments" / "paper.toml", ["sim.duration=1.0"])
    xs = 0.01 * np.random.default_rng(0).standard_normal((997, 4))  # m, m/s: the states the kernels see in turn
    car = QuarterCar(PlantConfig(), SimConfig())
    one_q, one_v = np.array([car.qpos_adr["road"]]), np.array([car.dof_adr["road"]])
    z = 0.01 * np.sin(np.arange(args.steps) * 0.01)
    per = round(config.sim.control_period / config.sim.dt)  # rows a control period
    rows = []
    for k in args.cases:
        kerns = List([Simulation(config).controller.compiled_kernel() for _ in range(k)])
        periods(kerns, xs, 10)
        best, bare = [], []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            periods(kerns, xs, args.steps)
            best.append(time.perf_counter() - t0)
            bare.append(_loop_s(car.model, one_q, one_v, z))
        k_us, b_us = min(best) / args.steps / k * 1e6, min(bare) / args.steps * 1e6
        rows.append(f"| {k} | {k_us:.2f} | {b_us:.2f} | {k_us / per / b_us:.2f} |")
    print("| kernels | us a control period per kernel | bare loop, one car (us a step) | a row's share / a step |")
    print("|---:|---:|---:|---:|")
    print("\n".join(rows))
    rng = np.random.default_rng(1)
    mu, T, w = rng.random((5, 5)), rng.standard_normal((625, 50)), rng.random(625)
    contract(mu, T, 10)
    n = 20 * args.steps
    t_c, t_b = [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        contract(mu, T, n)
        t_c.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        for _ in range(n // 20):
            np.dot(T.T, w)
        t_b.append((time.perf_counter() - t0) * 20)
    c_us, b_us = min(t_c) / n * 1e6, min(t_b) / n * 1e6
    print(f"the pass over the stored model: {c_us:.2f} us (compiled), numpy's dgemv of the same product {b_us:.2f} us")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, nargs="+", default=None)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--loop", action="store_true", help="the closed loop of K cases in a SimulationPack")
    ap.add_argument("--controllers", nargs="+", default=["passive", "skyhook", "lqr", "tsfnn", "backstepping"])
    ap.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", help="--loop: override the experiment")
    ap.add_argument("--kernels", action="store_true", help="the T-S FNN's kernel alone, K kernels in turn")
    args = ap.parse_args(argv)
    if args.kernels:
        args.cases = args.cases or [1, 4, 16, 24]
        print(f"load average {os.getloadavg()[0]:.2f}; {args.steps} control periods each, best of {args.repeats}")
        _kernel_table(args)
        print(f"load average {os.getloadavg()[0]:.2f}")
        return 0
    if args.loop:
        args.cases = args.cases or [1, 16, 64]
        print(f"load average {os.getloadavg()[0]:.2f}; {args.steps} rows of 0.5 ms (RK4), best of {args.repeats}")
        _loop_table(args)
        print(f"load average {os.getloadavg()[0]:.2f}")
        return 0
    args.cases = args.cases or [1, 4, 16, 64]
    z = 0.01 * np.sin(np.arange(args.steps) * 0.01)  # m, a road under every car
    car = QuarterCar(PlantConfig(), SimConfig())
    one_q, one_v = np.array([car.qpos_adr["road"]]), np.array([car.dof_adr["road"]])
    print(f"load average {os.getloadavg()[0]:.2f}; {args.steps} RK4 steps of 0.5 ms, best of {args.repeats}")
    print(f"{'cars':>5} {'us a step (pack)':>17} {'us a step per car':>18} {'one car alone':>14} {'ratio':>6}")
    for k in args.cases:
        pack = pack_models(MODEL_PATH, [QuarterCar(PlantConfig(), SimConfig()).model for _ in range(k)])
        q = np.array([pack.qpos[i]["road_z"] for i in range(k)])
        v = np.array([pack.dof[i]["road_z"] for i in range(k)])
        packed, alone = [], []
        for _ in range(args.repeats):
            packed.append(_loop_s(pack.model, q, v, z))
            alone.append(_loop_s(car.model, one_q, one_v, z))
        p_us, a_us = min(packed) / args.steps * 1e6, min(alone) / args.steps * 1e6
        print(f"{k:>5} {p_us:>17.2f} {p_us / k:>18.2f} {a_us:>14.2f} {p_us / k / a_us:>6.2f}")
    print(f"load average {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
