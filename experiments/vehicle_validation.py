"""The validation table of the half car and the full car (docs/vehicles.md; tests/test_vehicles.py asserts the
same bounds).

    python experiments/vehicle_validation.py

For each vehicle: the MuJoCo trajectory against the linear ODE solved exactly per step (tsfnn.vehicles.exact_per_step)
on the paper's scenario shortened (a 2 cm heave, a 3 cm rock at 0.1 s, the front(-left) K_a and K_t x50 at 0.15 s,
a 3 cm pothole at 0.6 s; skyhook on each corner; 1.2 s), the same at 1 mm amplitudes, the drift at rest on a flat
road over 20 s, and the modes of linear_model() (Hz), which MuJoCo's finite-difference linearisation equals.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tsfnn import markdown  # noqa: E402
from tsfnn.config import experiment_from_mapping  # noqa: E402
from tsfnn.sim import simulate  # noqa: E402
from tsfnn.vehicles import FullCar, HalfCar, exact_per_step, linearise_fd, trajectory_state  # noqa: E402

KINDS = {"half_car": (HalfCar, 8, "f"), "full_car": (FullCar, 14, "fl")}


def scenario(kind: str, scale: float, duration: float = 1.2, controller: str = "skyhook"):
    n, corner = KINDS[kind][1:]
    x0 = [0.0] * n
    x0[0] = 0.02 * scale
    return experiment_from_mapping(
        {
            "vehicle": {"type": kind},
            "controller": {"type": controller},
            "sim": {"duration": duration, "initial_state": x0},
            "road": {
                "type": "sequence",
                "segments": [
                    {"type": "bump", "start": 0.1, "height": 0.03 * scale, "length": 0.3},
                    {"type": "pothole", "start": 0.6, "height": 0.03 * scale, "length": 0.5},
                ],
            },
            "faults": [{"time": 0.15, "K_a_factor": 50.0, "K_t_factor": 50.0, "corner": corner}],
        }
    )


def main() -> int:
    rows: dict[str, list[str]] = {}
    for kind, (cls, n_state, _) in KINDS.items():
        for scale, name in ((1.0, "3 cm scenario: max error / peak"), (1 / 30, "1 mm amplitudes: max error (m)")):
            cfg = scenario(kind, scale)
            traj = simulate(cfg)
            car = cls(cfg.vehicle, cfg.sim)
            n = car.n_dof
            err = np.abs(trajectory_state(traj, car)[:, :n] - exact_per_step(traj, car)[:, :n]).max()
            peak = np.abs(trajectory_state(traj, car)[:, :n]).max()
            rows.setdefault(name, []).append(f"{err / peak:.2g}" if scale == 1.0 else f"{err:.2g}")
        rest = experiment_from_mapping(
            {
                "vehicle": {"type": kind},
                "controller": {"type": "passive"},
                "sim": {"duration": 20.0, "initial_state": [0.0] * n_state},
            }
        )
        traj = simulate(rest)
        car = cls(rest.vehicle, rest.sim)
        rows.setdefault("at rest on a flat road, 20 s (m)", []).append(
            f"{np.abs(trajectory_state(traj, car)[:, : car.n_dof]).max():.2g}"
        )
        A = car.linear_model()[0]
        rows.setdefault("finite-difference linearisation vs linear_model() (relative)", []).append(
            f"{np.abs(linearise_fd(car) - A).max() / np.abs(A).max():.2g}"
        )
        hz = sorted(abs(z.imag) / (2 * math.pi) for z in np.linalg.eigvals(A) if z.imag > 0)
        rows.setdefault("modes (Hz): body", []).append(", ".join(f"{f:.2f}" for f in hz if f < 5))
        rows.setdefault("modes (Hz): wheel hop", []).append(", ".join(f"{f:.2f}" for f in hz if f >= 5))
    print("\n".join(markdown.table(["", "half car", "full car"], [[name, *values] for name, values in rows.items()])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
