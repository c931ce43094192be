"""The multi-seed tables of docs/fidelity.md from the two batch folders of the fidelity study.

    tsfnn batch experiments/fidelity.toml --out runs/fidelity               # seed 0, every case (96)
    tsfnn batch experiments/fidelity_seeds.toml --out runs/fidelity_seeds   # seeds 1-39 of the seeded cases (2340)
    python3 experiments/fidelity_tables.py runs/fidelity runs/fidelity_seeds > tables.md

A cell is the mean over the seeds and, in brackets, the smallest and largest value over the seeds (min-max). The
paper road is deterministic without sensor noise: those cells are one run (exact for every seed) and have no
bracket. Paired comparisons are per seed: the same road draw and the same noise for every controller and plant.
`tsfnn report` gives mean ± std per line but neither the min-max nor the per-seed pairs, hence this script.
Needs only pyarrow and numpy.
"""

from __future__ import annotations

import re
import sys
from collections import defaultdict

import numpy as np

from tsfnn import markdown
from tsfnn.batch import decode_cell, read_rows
from tsfnn.cli import run_main

PLANTS = ["ideal", "lag", "rate", "delay", "sensors", "contact", "bumps", "all"]
PLANT_LABEL = {
    "ideal": "ideal",
    "lag": "lag 1/60 s",
    "rate": "rate 1e5 N/s",
    "delay": "dead time 5 ms",
    "sensors": "sensors",
    "contact": "contact tire",
    "bumps": "bump stops 5 cm",
    "all": "all",
}
CTRLS = ["tsfnn10", "tsfnn0", "passive", "skyhook", "lqr", "backstepping"]
CTRL_LABEL = {
    "tsfnn10": "T-S FNN k=10",
    "tsfnn0": "T-S FNN k=0",
    "passive": "passive",
    "skyhook": "skyhook",
    "lqr": "LQR",
    "backstepping": "backstepping",
}
ROADS = ["paper", "iso"]
ROAD_LABEL = {"paper": "paper road (rock, pothole, fault)", "iso": "ISO 8608 class C at 20 m/s (fault at 10.05 s)"}
# metric column, header, scale to the unit shown, significant digits
METRICS = [
    ("ddzs_wk_rms_mps2", "ISO 2631-1 weighted body acceleration a_w, RMS (m/s^2)", 1.0),
    ("zs_rms_m", "body displacement z_s, RMS (mm)", 1e3),
    ("zs_peak_m", "body displacement z_s, peak abs (mm)", 1e3),
    ("travel_peak_m", "suspension travel z_s - z_u, peak abs (mm)", 1e3),
    ("tire_load_dyn_ratio", "dynamic tire load, RMS(F_z - static) / static (-)", 1.0),
    ("fz_neg_time_s", "time with F_z <= 0 (s)", 1.0),
    ("u_peak_N", "applied force u, peak abs (N)", 1.0),
    ("u_saturated_ratio", "time at the 3000 N limit (fraction of the run)", 1.0),
    ("zs_settle_1mm_s", "z_s settling within 1 mm after the fault (s; never: not within the run)", 1.0),
]


def ctrl_key(row) -> str:
    t = row["controller.type"]
    if t != "tsfnn":
        return t
    m = re.search(r"\bk = ([-+0-9.eE]+)", row.get("controller") or "")
    k = float(m.group(1)) if m else 10.0
    return "tsfnn0" if k == 0.0 else ("tsfnn10" if k == 10.0 else f"tsfnn_k{k:g}")


def load(dirs):
    """(plant, road, ctrl) -> {seed: row}."""
    data: dict = defaultdict(dict)
    n, wall, bad = 0, 0.0, []
    for d in dirs:
        rows = read_rows(d, ("name", "road", "controller.type"), "experiments/fidelity.toml or fidelity_seeds.toml")
        for r in rows:
            n += 1
            wall += r["wall_s"] or 0.0
            if r["status"] != "ok":
                bad.append((r["name"], r["controller.type"], r["status"], r["error"]))
                continue
            road = decode_cell(r["road"])["type"]
            road = "paper" if road == "sequence" else ("iso" if road == "iso8608" else road)
            seed = r.get("sim.seed")
            seed = 0 if seed is None else int(seed)
            key = (r["name"], road, ctrl_key(r))
            if seed in data[key]:
                raise SystemExit(f"two runs of {key} seed {seed}")
            data[key][seed] = r
    return data, n, wall, bad


def fmt(v: float, sig: int = 3) -> str:
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "–"
    if np.isinf(v):
        return "never"
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 10**sig:
        return f"{v:.0f}"
    s = f"{v:#.{sig}g}"  # trailing zeros kept: 2.60, not 2.6
    return s[:-1] if s.endswith(".") else s


def values(data, key, metric, scale=1.0):
    rows = data.get(key, {})
    # a settling time is null (NaN) when z_s never settles within the run: shown as "never"
    missing = np.inf if metric.startswith("zs_settle") else np.nan
    return np.array([rows[s][metric] * scale if rows[s][metric] is not None else missing for s in sorted(rows)])


def cell(v: np.ndarray, sig=3) -> str:
    if len(v) == 0:
        return "–"
    if len(v) == 1:
        return fmt(float(v[0]), sig)
    lo, hi = float(np.min(v)), float(np.max(v))
    mean = float(np.mean(v)) if np.all(np.isfinite(v)) else (np.inf if np.all(np.isinf(v)) else np.nan)
    if np.any(np.isinf(v)) and not np.all(np.isinf(v)):
        return f"{fmt(lo, sig)}-never ({int(np.sum(np.isinf(v)))} never)"
    if lo == hi:
        return fmt(lo, sig)
    return f"{fmt(mean, sig)} ({fmt(lo, sig)}-{fmt(hi, sig)})"


def metric_tables(data, out):
    for road in ROADS:
        for metric, header, scale in METRICS:
            if (metric == "zs_settle_1mm_s" and road == "iso") or (metric == "zs_peak_m" and road == "paper"):
                continue  # ISO C never settles to 1 mm; on the paper road the peak is x0 = 20 mm at t = 0
            out.append(f"\n{ROAD_LABEL[road]}: {header}\n")
            body = []
            for p in PLANTS:
                cells = [cell(values(data, (p, road, c), metric, scale)) for c in CTRLS]
                n = len(data.get((p, road, CTRLS[0]), {}))
                body.append([f"{PLANT_LABEL[p]}{'' if n > 1 else ' (1 run)'}", *cells])
            out += markdown.table(["plant", *(CTRL_LABEL[c] for c in CTRLS)], body)


def paired(data, a, b, metric):
    """Per-seed ratio a/b (same plant, road, seed)."""
    ra, rb = data.get(a, {}), data.get(b, {})
    seeds = sorted(set(ra) & set(rb))
    return np.array([ra[s][metric] / rb[s][metric] for s in seeds])


def ratio_cell(r: np.ndarray) -> str:
    if len(r) == 0:
        return "–"
    n_below = int(np.sum(r < 1.0))
    rng = f" ({r.min():.3f}-{r.max():.3f})" if len(r) > 1 else ""
    return f"{np.mean(r):.3f}{rng}, < 1 on {n_below}/{len(r)}"


def comparison_tables(data, out):
    metric = "ddzs_wk_rms_mps2"
    for road in ROADS:
        out.append(
            f"\n{ROAD_LABEL[road]}: a_w of the T-S FNN / a_w of passive, per seed: mean (min-max), and on how "
            "many seeds the T-S FNN is better (< 1); then the same for z_s RMS\n"
        )
        body = []
        for p in PLANTS:
            cells = [
                ratio_cell(paired(data, (p, road, t), (p, road, "passive"), m))
                for m in (metric, "zs_rms_m")
                for t in ("tsfnn10", "tsfnn0")
            ]
            body.append([PLANT_LABEL[p], *cells])
        head = ["plant", "a_w k=10 / passive", "a_w k=0 / passive", "z_s RMS k=10 / passive", "z_s RMS k=0 / passive"]
        out += markdown.table(head, body)

    for road in ROADS:
        out.append(
            f"\n{ROAD_LABEL[road]}: controllers ranked by a_w (1 = lowest) per seed: the order of the means, "
            "the seeds on which each controller is the best, and the seeds with exactly the order of the "
            "means\n"
        )
        body = []
        for p in PLANTS:
            keys = [(p, road, c) for c in CTRLS]
            seeds = sorted(set.intersection(*(set(data.get(k, {})) for k in keys)))
            if not seeds:
                continue
            A = np.array([[data[k][s][metric] for k in keys] for s in seeds])  # (seeds, ctrls)
            order = np.argsort(A.mean(axis=0))
            order_txt = " < ".join(CTRL_LABEL[CTRLS[i]] for i in order)
            best = np.argmin(A, axis=1)
            best_txt = ", ".join(
                f"{CTRL_LABEL[CTRLS[i]]} {int(np.sum(best == i))}" for i in range(len(CTRLS)) if np.any(best == i)
            )
            same = int(np.sum([np.array_equal(np.argsort(a), order) for a in A]))
            body.append([PLANT_LABEL[p], order_txt, f"{best_txt} (of {len(seeds)})", f"{same}/{len(seeds)}"])
        out += markdown.table(["plant", "order of the mean a_w", "best on (seeds)", "same order on"], body)


def effect_tables(data, out):
    """Each non-ideality against the ideal plant, per controller, paired per seed: a_w ratio."""
    metric = "ddzs_wk_rms_mps2"
    for road in ROADS:
        out.append(f"\n{ROAD_LABEL[road]}: a_w under the plant / a_w on the ideal plant, per seed: mean (min-max)\n")
        body = []
        for p in PLANTS[1:]:
            cells = []
            for c in CTRLS:
                ra, rb = data.get((p, road, c), {}), data.get(("ideal", road, c), {})
                if len(ra) == 1 or len(rb) == 1:  # a deterministic side pairs with every seed of the other
                    r = np.array([ra[s][metric] / rb[t][metric] for s in ra for t in rb])
                else:
                    r = paired(data, (p, road, c), ("ideal", road, c), metric)
                cells.append(
                    f"{np.mean(r):.3f}"
                    + (f" ({r.min():.3f}-{r.max():.3f})" if len(r) > 1 and r.max() - r.min() > 5e-4 else "")
                )
            body.append([PLANT_LABEL[p], *cells])
        out += markdown.table(["plant", *(CTRL_LABEL[c] for c in CTRLS)], body)


def pairwise_all(data, out):
    """ISO C, plants whose order changes from seed to seed: every pair, on how many seeds the row beats the column."""
    metric = "ddzs_wk_rms_mps2"
    for road in ("iso",):
        for p in ("rate", "contact", "all"):
            keys = [(p, road, c) for c in CTRLS]
            seeds = sorted(set.intersection(*(set(data.get(k, {})) for k in keys)))
            out.append(
                f"\n{ROAD_LABEL[road]}, plant {p!r}: seeds (of {len(seeds)}) on which the row has a lower "
                "a_w than the column\n"
            )
            body = []
            for a in keys:
                cells = []
                for b in keys:
                    cells.append("" if a == b else str(sum(data[a][s][metric] < data[b][s][metric] for s in seeds)))
                body.append([CTRL_LABEL[a[2]], *cells])
            out += markdown.table(["", *(CTRL_LABEL[c] for c in CTRLS)], body)


def c2_table(data, out):
    """Claim C2, per seed: does the T-S FNN have a lower a_w than each other controller (and than all of them)?"""
    metric = "ddzs_wk_rms_mps2"
    others = ["passive", "skyhook", "lqr", "backstepping"]
    out.append(
        "\nClaim C2 per seed: seeds on which the T-S FNN (k=10; k=0) has a lower a_w than the controller named, "
        "and than all four (deterministic paper-road rows: 1 run)\n"
    )
    body = []
    for road in ROADS:
        for p in PLANTS:
            keys = {c: (p, road, c) for c in ["tsfnn10", "tsfnn0"] + others}
            n_runs = {c: len(data.get(k, {})) for c, k in keys.items()}
            seeds = sorted(set.intersection(*(set(data.get(k, {})) for k in keys.values())))

            def a(c, sd):
                rows = data[keys[c]]
                return rows[sd][metric] if sd in rows else rows[0][metric]  # a passive car ignores the sensors

            if max(n_runs.values()) > 1:
                seeds = sorted(set.union(*(set(data.get(k, {})) for k in keys.values())))
            cells = []
            for o in others + ["all"]:
                cnt = []
                for t in ("tsfnn10", "tsfnn0"):
                    if o == "all":
                        cnt.append(sum(all(a(t, sd) < a(q, sd) for q in others) for sd in seeds))
                    else:
                        cnt.append(sum(a(t, sd) < a(o, sd) for sd in seeds))
                cells.append(f"{cnt[0]}; {cnt[1]}")
            road_txt = "paper" if road == "paper" else "ISO C"
            body.append([road_txt, PLANT_LABEL[p], len(seeds), *cells])
    out += markdown.table(["road", "plant", "seeds", *(f"< {CTRL_LABEL[o]}" for o in others), "< all four"], body)


def extras(data, out):
    """Numbers the readings of docs/fidelity.md cite that no table above shows."""
    out.append(
        "\nBump stops on ISO C: seeds on which the ideal plant's travel peak exceeds the 5 cm stop, and the "
        "largest change of a_w the stops make on any seed (|a_w bumps / a_w ideal - 1|)\n"
    )
    for c in CTRLS:
        tp = values(data, ("ideal", "iso", c), "travel_peak_m")
        r = values(data, ("bumps", "iso", c), "ddzs_wk_rms_mps2") / values(
            data, ("ideal", "iso", c), "ddzs_wk_rms_mps2"
        )
        out.append(
            f"- {CTRL_LABEL[c]}: travel > 5 cm on {int(np.sum(tp > 0.05))}/{len(tp)} seeds; "
            f"max |a_w change| {np.max(np.abs(r - 1)):.1e}"
        )
    out.append(
        "\nThe T-S FNN against passive under each actuator or sensor non-ideality alone (lag, rate, delay, "
        "sensors, bumps) and the ideal plant, both roads, every seed: the largest |a_w ratio - 1|\n"
    )
    for t in ("tsfnn10", "tsfnn0"):
        worst = 0.0
        for road in ROADS:
            for p in ("ideal", "lag", "rate", "delay", "sensors", "bumps"):
                ra, rb = data[(p, road, t)], data[(p, road, "passive")]
                for sd in ra:
                    worst = max(worst, abs(ra[sd]["ddzs_wk_rms_mps2"] / rb.get(sd, rb[0])["ddzs_wk_rms_mps2"] - 1))
        out.append(f"- {CTRL_LABEL[t]}: {worst:.4f}")


def main(argv):
    if len(argv) < 2:
        raise SystemExit(__doc__)
    data, n, wall, bad = load(argv[1:])
    seeds = sorted({s for v in data.values() for s in v})
    out = [
        f"{n} cases read from {', '.join(argv[1:])}; seeds {seeds[0]}-{seeds[-1]} ({len(seeds)}); "
        f"{len(bad)} not ok; sum of case wall times {wall:.0f} s"
    ]
    for b in bad:
        out.append(f"- not ok: {b}")
    metric_tables(data, out)
    comparison_tables(data, out)
    effect_tables(data, out)
    pairwise_all(data, out)
    c2_table(data, out)
    extras(data, out)
    print("\n".join(out))


if __name__ == "__main__":
    sys.exit(run_main(lambda: main(sys.argv) or 0, "fidelity_tables"))
