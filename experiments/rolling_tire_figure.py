"""docs/img/rolling_tire.png: the rolling tire's validation and its effect on the paper's rock and pothole.

    python3 experiments/rolling_tire_figure.py [--out docs/img/rolling_tire.png]

Top: at 1 m/s with the tire x100 (quasi-static), the profile under the contact centre, the locus of the 0.30 m
wheel (tsfnn.rolling_tire.envelope_reference) and the hub of the MuJoCo height-field model (surface_model).
Bottom: the paper scenario at 20 m/s, passive car: F_z over the rock and the pothole with the contact tire and the
rolling tire. About 20 s.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tsfnn.config import PlantConfig, SimConfig, load_experiment  # noqa: E402
from tsfnn.road import make_road, road_config_from_mapping  # noqa: E402
from tsfnn.rolling_tire import DEFAULT_RADIUS_M as R  # noqa: E402
from tsfnn.rolling_tire import envelope_reference, surface_hub_heights, surface_model  # noqa: E402
from tsfnn.sim import simulate  # noqa: E402


def quasi_static(v=1.0, cell=0.005):
    road = make_road(
        road_config_from_mapping(
            {
                "type": "sequence",
                "speed": v,
                "segments": [
                    {"type": "bump", "height": 0.03, "length": 0.3, "position": 0.5},
                    {"type": "pothole", "height": 0.03, "length": 0.5, "position": 1.2},
                ],
            }
        )
    )
    plant, sim = dataclasses.replace(PlantConfig(), K_t=PlantConfig().K_t * 100), SimConfig()
    s = np.arange(-0.5, 2.5 + cell / 2, cell)
    model = surface_model(plant, sim, s, road.sample(s / v)[0], R, ring_mass_kg=4.0)
    t = np.arange(0.0, 1.9 / v, sim.dt)
    z_u = surface_hub_heights(model, v, t)
    locus, _ = envelope_reference(road.sample, t[::10], R, v, spacing_m=0.0005)
    return v * t, road.sample(t)[0], v * t[::10], locus, z_u


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "rolling_tire.png")
    args = ap.parse_args(argv)
    s, z, s_locus, locus, hub = quasi_static()
    runs = {
        model: simulate(
            load_experiment(ROOT / "experiments" / "paper.toml", ['controller={type="passive"}', f"tire.model={model}"])
        )
        for model in ("contact", "rolling")
    }
    fig, (a, b) = plt.subplots(2, 1, figsize=(9, 6.5), constrained_layout=True)
    a.plot(s, 1e3 * z, color="0.5", label="profile under the contact centre")
    a.plot(s_locus, 1e3 * locus, "k--", label=f"locus of the {R:.2f} m wheel (envelope)")
    a.plot(s, 1e3 * hub, color="C3", lw=1, label="hub, MuJoCo height field (1 m/s, K_t x100)")
    err = np.abs(hub[::10] - locus).max()
    a.set(xlabel="distance along the road, m", ylabel="height, mm", title=f"hub vs locus: max {1e3 * err:.2f} mm")
    a.legend(loc="lower left", fontsize=8)
    for model, traj in runs.items():
        c = traj.columns
        on = (c["t"] >= 9.95) & (c["t"] <= 10.25)
        b.plot(c["t"][on], 1e-3 * c["F_z"][on], label=f"{model} tire")
    b.set(xlabel="t, s", ylabel="F_z, kN", title="paper scenario, passive car, 20 m/s: the rock and the pothole")
    b.legend(fontsize=8)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out} (hub vs locus max {1e3 * err:.2f} mm)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
