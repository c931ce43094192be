"""Benchmark: what recording the 20 s paper run costs (wall time and file size). Not a test.

    python benchmarks/recording.py [--controller auto|tsfnn|passive] [--repeat 3] [--out DIR]
                                   [--vehicle half_car|full_car]

The paper scenario: the default configuration with the rock (10 s) and pothole (10.5 s) at 20 m/s and K_a, K_t
x50 at 10.05 s. ``auto`` uses the T-S FNN controller when the package has it, else the passive suspension.
``--vehicle`` runs the paper scenario lifted to that vehicle instead (``experiments/<vehicle>.toml``, with
``--controller`` when it is not auto); its file target is the quarter car's times the number of corners.

Measured in one warm process (mujoco and rerun imported, one warm-up run first), median of ``--repeat`` runs:
    t_sim   simulate(config)
    t_rec   write_recording(traj, config, path) of that run
overhead = t_rec / t_sim. The one-time cost of ``import rerun`` in a fresh interpreter is printed separately: a
``tsfnn run`` that records pays it once per process. Targets: overhead <= 30 %, file <= 20 MB.
Exit code 1 when a target is missed.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tsfnn.config import experiment_from_mapping  # noqa: E402
from tsfnn.recording import write_recording  # noqa: E402
from tsfnn.sim import simulate  # noqa: E402

PAPER = {
    "sim": {"initial_state": [0.02, 0.02, 0.02, 0.02]},  # the paper's x0 (m, m/s, m, m/s)
    "road": {
        "type": "sequence",
        "segments": [
            {"type": "bump", "start": 10.0, "height": 0.03, "length": 0.3, "speed": 20.0},
            {"type": "pothole", "start": 10.5, "height": 0.03, "length": 0.5, "speed": 20.0},
        ],
    },
    "faults": [{"time": 10.05, "K_a_factor": 50.0, "K_t_factor": 50.0}],
}

MAX_OVERHEAD = 0.30
MAX_MB = 20.0


def paper_config(controller: str):
    data = dict(PAPER)
    if controller == "auto":
        try:
            import tsfnn.controllers.fuzzy_neural.controller  # noqa: F401

            controller = "tsfnn"
        except ImportError:
            controller = "passive"
    if controller != "tsfnn":
        data["controller"] = {"type": controller}
    return experiment_from_mapping(data), controller


def vehicle_config(vehicle: str, controller: str):
    """``experiments/<vehicle>.toml``, its controller replaced unless ``controller`` is auto."""
    from tsfnn.config import load_experiment

    overrides = [] if controller == "auto" else [f"controller.type={controller}"]
    config = load_experiment(ROOT / "experiments" / f"{vehicle}.toml", overrides)
    return config, getattr(config.controller, "TYPE", controller)


def import_cost_s() -> float:
    code = "import time; t = time.perf_counter(); import rerun; print(time.perf_counter() - t)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--controller", default="auto", help="auto (T-S FNN when present, else passive), tsfnn, passive, ..."
    )
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--out", type=Path, default=None, help="folder to keep the .rrd in (default: a temporary one, removed)"
    )
    ap.add_argument("--vehicle", choices=("half_car", "full_car"), default=None, help="default: the quarter car")
    args = ap.parse_args(argv)

    if args.vehicle:
        config, controller = vehicle_config(args.vehicle, args.controller)
        max_mb = MAX_MB * {"half_car": 2, "full_car": 4}[args.vehicle]
    else:
        config, controller = paper_config(args.controller)
        max_mb = MAX_MB
    scratch = None if args.out else tempfile.TemporaryDirectory(prefix="tsfnn-bench-")
    out = args.out or Path(scratch.name)
    path = out / "recording.rrd"
    warm = dataclasses.replace(config, sim=dataclasses.replace(config.sim, duration=0.1))
    write_recording(simulate(warm), warm, out / "warmup.rrd")  # warm-up: imports, first-call costs
    (out / "warmup.rrd").unlink()

    t_sim, t_rec = [], []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        traj = simulate(config)
        t1 = time.perf_counter()
        write_recording(traj, config, path)
        t2 = time.perf_counter()
        t_sim.append(t1 - t0)
        t_rec.append(t2 - t1)
    sim_s, rec_s = statistics.median(t_sim), statistics.median(t_rec)
    overhead = rec_s / sim_s
    size = path.stat().st_size
    cold = import_cost_s()
    print(
        f"scenario: paper{f' on the {args.vehicle}' if args.vehicle else ''}, {config.sim.duration:g} s, "
        f"controller {controller}, {len(traj)} rows, {len(traj.columns)} columns, "
        f"{len(traj.signals)} controller signals"
    )
    print(f"simulate:        {sim_s:.3f} s (median of {args.repeat}: {', '.join(f'{x:.3f}' for x in t_sim)})")
    print(f"write_recording: {rec_s:.3f} s (median of {args.repeat}: {', '.join(f'{x:.3f}' for x in t_rec)})")
    print(f"recording overhead: {100 * overhead:.1f} % of the run's wall time (target <= {100 * MAX_OVERHEAD:.0f} %)")
    print(f"file size: {size / 1e6:.2f} MB ({size / 2**20:.2f} MiB) (target <= {max_mb:g} MB)  {path}")
    print(
        f"one-time `import rerun` in a fresh interpreter: {cold:.3f} s "
        f"({100 * cold / sim_s:.0f} % of this run if counted in a single cold run)"
    )
    ok = overhead <= MAX_OVERHEAD and size / 1e6 <= max_mb
    print("PASS" if ok else "MISS")
    if scratch is not None:
        scratch.cleanup()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
