"""The full-car table of docs/vehicles.md from a batch folder of experiments/sweep_full_car.toml.

    python3 experiments/full_car_table.py runs/sweep_full_car

A row per plant (healthy; the front-left springs x50 at 10.05 s; every corner's x50) and controller, each metric the
mean (min-max) over the road seeds whose case finished ok ("k of n seeds" when not all did), and the last column
the seat's vibration total value over the passive car's on the same seed and plant (the mean ratio with its 95 %
BCa interval, min-max: :func:`tsfnn.claims.paired_ratio`, the statistic of `tsfnn check`). The front-left
corner's travel peak is given over the whole run and over the rows from the run's first fault on
(``travel_after_fault_peak_m_fl``, left out of a run without a fault: blank on the healthy rows). The tire load
deviation's peak after the fault (``fz_dev_after_fault_peak_N_fl``) is not a column: in every faulted case of the
sweep it is the whole run's peak (the x50 tire), to the last digit.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tsfnn import markdown  # noqa: E402
from tsfnn.batch import read_rows  # noqa: E402
from tsfnn.claims import paired_ratio, ratio_cell  # noqa: E402
from tsfnn.cli import run_main  # noqa: E402

#: metric -> (column head, scale)
COLUMNS = {
    "seat_av_mps2": ("seat a_v (m/s^2)", 1.0),
    "seat_ddz_wk_rms_mps2": ("seat Wk RMS (m/s^2)", 1.0),
    "ddtheta_we_rms_radps2": ("pitch We RMS (rad/s^2)", 1.0),
    "ddphi_we_rms_radps2": ("roll We RMS (rad/s^2)", 1.0),
    "travel_peak_m_fl": ("fl travel peak (mm)", 1e3),
    "travel_after_fault_peak_m_fl": ("fl travel peak after the fault (mm)", 1e3),
    "fz_dev_peak_N_fl": ("fl tire load dev. peak (N)", 1.0),
    "liftoff_time_s_fl": ("fl lift-off (ms)", 1e3),
}
PLANTS = ("healthy", "fl x50 at 10.05 s", "all corners x50 at 10.05 s")


def _g(v: float) -> str:
    return "0" if v == 0 else (f"{v:.0f}" if abs(v) >= 999.5 else f"{v:.3g}")


def _spread(values: list[float]) -> str:
    """mean (min-max), or the value alone when there is one or all are equal."""
    lo, hi, mean = min(values), max(values), sum(values) / len(values)
    return _g(mean) if lo == hi else f"{_g(mean)} ({_g(lo)}-{_g(hi)})"


def plant_of(faults) -> str:
    """The plant of a case by its faults (the sweep's three)."""
    text = (faults or "[]").replace(" ", "")
    if text in ("[]", ""):
        return PLANTS[0]
    return PLANTS[1] if '"fl"' in text or "'fl'" in text else PLANTS[2]


def table(out_dir) -> str:
    resolved = Path(out_dir) / "sweep.resolved.toml"
    planned: dict[tuple[str, str], int] = {}
    for case in tomllib.loads(resolved.read_text()).get("case", []) if resolved.is_file() else []:
        key = (plant_of(case.get("overrides", {}).get("faults")), case["name"])
        planned[key] = planned.get(key, 0) + 1
    rows = read_rows(out_dir, ("name", "seat_av_mps2"), "experiments/sweep_full_car.toml")
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((plant_of(r.get("faults")), r["name"]), []).append(r)
    passive = {plant: groups.get((plant, "passive"), []) for plant in PLANTS}
    head = ["plant", "controller", *(h for h, _ in COLUMNS.values()), "seat a_v / passive"]
    body = []
    controllers = list(dict.fromkeys(name for _, name in [*planned, *groups]))
    for plant in PLANTS:
        for name in controllers:
            group = groups.get((plant, name), [])
            ok = [r for r in group if r["status"] == "ok"]
            n = planned.get((plant, name), len(group))
            if n == 0:
                continue
            label = plant if len(ok) == n else f"{plant}, {len(ok)} of {n} seeds"
            cells = []
            for m, (_, scale) in COLUMNS.items():
                vals = [r[m] * scale for r in ok if r.get(m) is not None]
                cells.append(_spread(vals) if vals else "")
            if name == "passive":
                cells.append("1")
            else:
                v = paired_ratio(
                    [*group, *passive.get(plant, [])],
                    "seat_av_mps2",
                    subject={"name": name},
                    against={"name": "passive"},
                    pair_on=("road.seed",),
                )
                cells.append("" if v is None else f"{ratio_cell(v)} ({_g(v.min_ratio)}-{_g(v.max_ratio)})")
            body.append([label, name, *cells])
    return "\n".join(markdown.table(head, body))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir", help="the batch folder of experiments/sweep_full_car.toml")
    print(table(ap.parse_args(argv).out_dir))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main, "full_car_table"))
