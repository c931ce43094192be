"""Build the Modelica Association's Reference FMUs' Feedthrough as FMI 2.0 and 3.0 co-simulation FMUs, for
tests/test_fmu.py's test of an FMU this project did not write.

    git clone https://github.com/modelica/Reference-FMUs
    python tests/data/fmu/build_reference_fmus.py Reference-FMUs OUT
    TSFNN_REFERENCE_FMUS=OUT python -m pytest tests/test_fmu.py -k reference

Compiles Feedthrough/model.c with the repository's own FMI sources (src/fmi<v>Functions.c, src/cosimulation.c) and
its model description (Feedthrough/FMI<v>.xml) with ``cc``, as its CMakeLists.txt does, without CMake; writes
OUT/2/Feedthrough.fmu and OUT/3/Feedthrough.fmu.
"""

import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from tsfnn.controllers.fmu_build import binary_folder  # noqa: E402

MODEL = "Feedthrough"


def build(src: Path, out: Path, version: int) -> Path:
    import fmpy

    with tempfile.TemporaryDirectory() as tmp:
        lib = Path(tmp) / "binaries" / binary_folder(version) / f"{MODEL}{fmpy.sharedLibraryExtension}"
        lib.parent.mkdir(parents=True)
        cmd = ["cc", "-shared", "-fPIC", "-O2", f"-DFMI_VERSION={version}", "-DDISABLE_PREFIX"]
        cmd += ["-I", str(src / "include"), "-I", str(src / MODEL), "-o", str(lib)]
        cmd += [str(src / MODEL / "model.c"), str(src / "src" / f"fmi{version}Functions.c")]
        cmd += [str(src / "src" / "cosimulation.c"), "-lm"]
        subprocess.run(cmd, check=True)
        fmu = out / str(version) / f"{MODEL}.fmu"
        fmu.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.write(src / MODEL / f"FMI{version}.xml", "modelDescription.xml")
            zf.write(lib, lib.relative_to(tmp).as_posix())
    return fmu


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    src, out = Path(argv[0]), Path(argv[1])
    for version in (2, 3):
        print(f"built {build(src, out, version)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
