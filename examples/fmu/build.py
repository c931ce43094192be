"""Build skyhook.fmu (beside this file) from skyhook.c: a co-simulation FMU, FMI 2.0 by default.

    python examples/fmu/build.py                 # examples/fmu/skyhook.fmu, FMI 2.0
    python examples/fmu/build.py --fmi-version 3 # the same law as an FMI 3.0 FMU

Needs the ``fmu`` extra (fmpy, whose FMI headers the law is compiled against) and a C compiler on PATH (``cc``:
gcc or clang; ``--compiler`` names another). A modelling tool's exported FMU (Simulink, Modelica, ...) needs none
of this: name its file in the experiment's ``[controller] path``.
"""

import argparse
from pathlib import Path

from tsfnn.controllers.fmu_build import Variable, build_fmu

HERE = Path(__file__).resolve().parent

VARIABLES = [  # value references 1, 2, ... in this order (0 is the time)
    Variable("dz_s", "input", 0.0, "m/s", "body vertical speed"),
    Variable("c_sky", "parameter", 8000.0, "N.s/m", "skyhook damping"),
    Variable("force", "output", 0.0, "N", "actuator force, u > 0 pushes the chassis up"),
    Variable("body_speed", "output", 0.0, "m/s", "the body speed the law saw"),
]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmi-version", type=int, choices=(2, 3), default=2)
    parser.add_argument("--out", type=Path, default=HERE / "skyhook.fmu")
    parser.add_argument("--compiler", default="cc")
    args = parser.parse_args(argv)
    path = build_fmu(args.out, HERE / "skyhook.c", VARIABLES, fmi_version=args.fmi_version, compiler=args.compiler)
    print(f"built {path} (FMI {args.fmi_version}.0 co-simulation)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
