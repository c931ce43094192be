"""Speed of the 20 s paper scenario with any controller type against the bare MuJoCo loop of the same run.

    python benchmarks/controllers.py [TYPE ...] [--repeats 3] [--set section.key=value ...]

For each controller type (default: every registered one but ``constant``): one warm-up run (a design that is cached
per process, such as the H-infinity synthesis, is paid there and reported as ``first run``), then ``--repeats``
rounds of [bare loop, simulate()] alternated so that both see the same machine load; the best of each is kept and
their ratio printed (simulate() / bare). ``simulate()`` is the whole run as ``tsfnn run`` does it minus the files:
road sampling, controller, logging, F_z. The bare loop (benchmarks/closed_loop.py's ``bare_loop_s``) writes the road
joint and calls ``mj_step``, nothing else, on the same model. The load average is printed beside the figures (2
cores, shared machine). ``--set`` overrides apply to every type (e.g. ``--set controller.beta=0.3`` only where the
type has that key: use one type per call then). ``fmu`` is the skyhook law of examples/fmu/ built as an FMI 2.0
FMU into a temporary folder (needs fmpy and a C compiler; left out of the default list without a compiler): its
run against ``skyhook``'s is the cost of fmpy's setReal, doStep and getReal per control period.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from closed_loop import bare_loop_s  # noqa: E402

from tsfnn.config import load_experiment  # noqa: E402
from tsfnn.controllers import CONTROLLER_TYPES  # noqa: E402
from tsfnn.sim import simulate  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "experiments" / "paper.toml"


def _fmu_table() -> str:
    """The [controller] table of examples/fmu/'s skyhook FMU, built into a temporary folder (removed at exit)."""
    import atexit

    spec = importlib.util.spec_from_file_location("fmu_example_build", ROOT / "examples" / "fmu" / "build.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    folder = tempfile.mkdtemp(prefix="tsfnn-bench-fmu-")
    atexit.register(shutil.rmtree, folder, True)
    path = example.build_fmu(Path(folder) / "skyhook.fmu", example.HERE / "skyhook.c", example.VARIABLES)
    return f'controller={{type="fmu", path="{path}", inputs={{dz_s="dz_s"}}, output="force"}}'


def _config(type_name: str, sets: list[str]):
    if type_name == "fmu":
        overrides = [_fmu_table()]
    else:
        overrides = [] if type_name == "tsfnn" else [f'controller={{type="{type_name}"}}']
    return load_experiment(PAPER, overrides + sets)


def _default_types() -> list[str]:
    can_build = shutil.which("cc") is not None and importlib.util.find_spec("fmpy") is not None
    return [t for t in CONTROLLER_TYPES if t != "constant" and (t != "fmu" or can_build)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("types", nargs="*", default=_default_types())
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    print(f"paper scenario, 20 s, dt 0.5 ms, control 1 ms; best of {args.repeats}; load {os.getloadavg()}")
    print(f"{'controller':<14} {'first run s':>11} {'bare s':>8} {'run s':>8} {'run / bare':>10}  diverged")
    for name in args.types:
        cfg = _config(name, args.sets)
        t0 = time.perf_counter()
        traj = simulate(cfg)
        first = time.perf_counter() - t0
        bare, run = [], []
        for _ in range(args.repeats):
            bare.append(bare_loop_s(cfg))
            t0 = time.perf_counter()
            simulate(cfg)
            run.append(time.perf_counter() - t0)
        b, r = min(bare), min(run)
        div = "" if traj.divergence is None else f"at {traj.divergence.time_s:.3g} s"
        print(f"{name:<14} {first:>11.2f} {b:>8.3f} {r:>8.3f} {r / b:>10.2f}  {div}", flush=True)
    print(f"load after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
