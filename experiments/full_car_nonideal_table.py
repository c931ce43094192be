"""The full car's non-ideal tables of docs/fidelity.md from a batch folder of experiments/full_car_nonideal.toml.

    nice -n 15 tsfnn batch experiments/full_car_nonideal.toml --out runs/full_car_nonideal --workers 1
    python3 experiments/full_car_nonideal_table.py runs/full_car_nonideal

One table per metric, a row per controller and a column per plant (ideal, each non-ideality alone at every corner,
all together); a cell is the case's metric (one run: the paper scenario draws nothing and only the sensor noise
has a seed, sim.seed = 0), blank when the case did not finish ok (its error is listed under the table). The run's
length is printed above the tables (sim.duration of the cases). Needs only pyarrow and numpy.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tsfnn import markdown  # noqa: E402
from tsfnn.batch import read_rows  # noqa: E402
from tsfnn.cli import run_main  # noqa: E402

PLANTS = {
    "ideal": "ideal",
    "lag": "lag 1/60 s",
    "delay": "dead time 5 ms",
    "sensors": "sensors",
    "contact": "contact tire",
    "rolling": "rolling tire",
    "bumps": "bump stops 5 cm",
    "all": "all",
}
CONTROLLERS = {
    "passive": "passive",
    "skyhook": "skyhook",
    "lqr": "LQR per corner",
    "lqr_vehicle": "LQR whole vehicle",
    "backstepping": "backstepping",
    "hinf": "H-inf per corner",
    "hinf_vehicle": "H-inf whole vehicle",
    "mpc": "MPC",
    "tsfnn": "T-S FNN",
}
#: metric -> (what, scale to the unit shown); the liftoff time is summed over the four corners
METRICS = {
    "seat_av_mps2": ("seat vibration total value a_v (m/s^2; ISO 2631-1 Wk heave, We pitch and roll)", 1.0),
    "fz_dev_peak_N_fl": ("front-left tire load deviation, peak abs (N; the broken corner)", 1.0),
    "travel_peak_m_fl": ("front-left suspension travel, peak abs (mm)", 1e3),
    "liftoff_time_s": ("time a wheel is off the road, summed over the four corners (ms)", 1e3),
}
CORNERS = ("fl", "fr", "rl", "rr")


def controller_key(row) -> str:
    name = row["controller.type"]
    return f"{name}_vehicle" if 'design = "vehicle"' in (row.get("controller") or "") else name


def _g(v: float) -> str:
    return "0" if v == 0 else (f"{v:.0f}" if abs(v) >= 999.5 else f"{v:.3g}")


def value(row, metric: str) -> float | None:
    if metric == "liftoff_time_s":
        parts = [row.get(f"liftoff_time_s_{c}") for c in CORNERS]
        return None if any(p is None for p in parts) else sum(parts)
    return row.get(metric)


def tables(out_dir) -> str:
    rows = read_rows(out_dir, ("name", "controller.type", "seat_av_mps2"), "experiments/full_car_nonideal.toml")
    cells = {(r["name"], controller_key(r)): r for r in rows}
    durations = sorted({r["sim.duration"] for r in rows if r.get("sim.duration") is not None})
    out = [f"Runs of {', '.join(f'{d:g}' for d in durations) or '20'} s, {len(rows)} cases.", ""]
    failed = [r for r in rows if r["status"] != "ok"]
    for metric, (what, scale) in METRICS.items():
        body = []
        for key, label in CONTROLLERS.items():
            line = [label]
            for plant in PLANTS:
                r = cells.get((plant, key))
                v = value(r, metric) if r is not None and r["status"] == "ok" else None
                line.append("" if v is None else _g(v * scale))
            body.append(line)
        out += [f"{what}:", "", *markdown.table(["controller", *PLANTS.values()], body), ""]
    for r in failed:
        out.append(f"- {r['name']}, {controller_key(r)}: {r['status']}: {r.get('error')}")
    return "\n".join(out).rstrip() + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir", help="the batch folder of experiments/full_car_nonideal.toml")
    print(tables(ap.parse_args(argv).out_dir), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main, "full_car_nonideal_table"))
