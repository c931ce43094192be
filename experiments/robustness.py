"""The robustness tables and the frequency-response figure of docs/robustness.md.

    python3 experiments/robustness.py [--duration 40] [--figure docs/img/robustness_freq.png] > tables.md
    python3 experiments/robustness.py --mismatch-table runs/mismatch      # (b) from experiments/sweep_mismatch.toml
    python3 experiments/robustness.py --seeds-table runs/compare_seeds    # docs/paper.md's comparison
    python3 experiments/robustness.py --vehicle                           # H-infinity on the half and full car
    python3 experiments/robustness.py --per-corner-faults                 # per-corner loops, nominal and faulted

(a) every linear controller's closed-loop eigenvalues on eq. (4) with K_a and K_t multiplied by 1 ... 100
(``tsfnn.analysis.stability_table``): the smallest damping ratio, or the largest real part when unstable;
(b) the same with the truth's body mass multiplied (``[mismatch] m_s_factor``; the designs nominal), and from a
batch folder of ``experiments/sweep_mismatch.toml`` the measured table (``--mismatch-table``);
(c) frequency responses over road displacement, 0.1-30 Hz: analytic for each linear controller, measured (Welch H1,
``tsfnn.analysis.frequency_curves``) from an ISO 8608 class C run at 20 m/s for every controller, on the nominal
plant and with K_a and K_t x50 from t = 0 (the paper's fault, lasting). The runs start from the paper's x0 and the
first 5 s are left out of the estimate. A measured curve is drawn only for a run that stays linear: not diverged
and saturated (|u| = u_max) in less than 1 % of its rows; the table says which were left out and why.

``--vehicle``: H-infinity on the default half and full car (``[vehicle]``), per corner (each corner's quarter-car
design, as tsfnn.controllers.base.PerCorner runs it: tsfnn.analysis.per_corner_closed_loop) and on the whole vehicle
(``design = "vehicle"``), each law closed on the vehicle's linear model with its coefficients in force (the car's
``apply_fault``): the largest real part of the closed loop's eigenvalues, and the largest factor on K_a and K_t
(front-left corner alone, then every corner) up to which it stays stable (the first loss of stability on a grid of
2001 factors from 1 to 100, steps of 0.23 %).

``--per-corner-faults``: every linear controller (``tsfnn.analysis.LINEAR``) per corner on the half and full car
scenarios with a fault (:data:`FAULT_SCENARIOS`): the largest real part of the closed loop on the nominal vehicle and
on the vehicle the fault leaves, and the mode it moves (``tsfnn.analysis.per_corner_poles``, what ``tsfnn run``
warns of).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tsfnn import analysis, markdown  # noqa: E402
from tsfnn.config import ConfigError, MismatchConfig, load_experiment  # noqa: E402
from tsfnn.controllers import CONTROLLER_TYPES, controller_config_from_mapping  # noqa: E402
from tsfnn.sim import simulate  # noqa: E402

PAPER = ROOT / "experiments" / "paper.toml"
FACTORS = (1, 1.05, 1.1, 1.2, 1.5, 2, 5, 10, 20, 50, 100)
MASS_FACTORS = (0.5, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.5, 2.0)
#: Linear variants shown beside the defaults: label -> [controller] table.
VARIANTS = {"hinf beta=0.3": {"type": "hinf", "beta": 0.3}, "hinf beta=0.5": {"type": "hinf", "beta": 0.5}}


def _linear_controllers(plant) -> dict[str, object]:
    out = {}
    tables = {name: {"type": name} for name in CONTROLLER_TYPES if name in analysis.LINEAR}
    tables.update(VARIANTS)
    for label, table in tables.items():
        cfg = controller_config_from_mapping(table)
        out[label] = analysis.linear_controller(cfg, plant)
    return out


def _cell(row) -> str:
    if row["stable"]:
        return f"{row['min_damping']:.3f}"
    return f"**unstable** (+{row['max_real_1ps']:.2g})"


def eigen_table(plant, lins) -> str:
    body = [
        [label, lin.order, *(_cell(r) for r in analysis.stability_table(plant, lin, FACTORS))]
        for label, lin in lins.items()
    ]
    return "\n".join(markdown.table(["controller", "order", *(f"x{f:g}" for f in FACTORS)], body))


def _mass_cell(plant, lin, f: float) -> str:
    truth = MismatchConfig(m_s_factor=f).truth(plant)
    ev = np.linalg.eigvals(analysis.closed_loop(truth, lin)[0])
    if np.all(ev.real < 0):
        return f"{np.min(analysis.damping_ratios(ev)):.3f}"
    return f"**unstable** (+{ev.real.max():.2g})"


def mass_table(plant, lins) -> str:
    """Closed-loop smallest damping with the truth's m_s multiplied, each controller designed on ``plant``."""
    body = [[label, *(_mass_cell(plant, lin, f) for f in MASS_FACTORS)] for label, lin in lins.items()]
    return "\n".join(markdown.table(["controller", *(f"m_s x{f:g}" for f in MASS_FACTORS)], body))


#: The comparison columns of docs/paper.md: metric -> (header, scale to the unit of the header, format).
COLUMNS = {
    "ddzs_wk_rms_mps2": ("Wk RMS (m/s^2)", 1.0),
    "zs_rms_m": ("z_s RMS (mm)", 1e3),
    "travel_rms_m": ("travel RMS (mm)", 1e3),
    "tire_load_dyn_ratio": ("tire load ratio (1)", 1.0),
    "fz_neg_time_s": ("F_z < 0 (s)", 1.0),
    "u_peak_N": ("peak abs(u) (N)", 1.0),
    "u_saturated_ratio": ("saturated (%)", 100.0),
}


def _g(v: float) -> str:
    return "0" if v == 0 else (f"{v:.0f}" if abs(v) >= 999.5 else f"{v:.3g}")


def _spread(values: list[float]) -> str:
    """mean (min-max), or the value alone when there is one or all are equal."""
    lo, hi = min(values), max(values)
    mean = sum(values) / len(values)
    return _g(mean) if lo == hi else f"{_g(mean)} ({_g(lo)}-{_g(hi)})"


def _rows(out_dir, columns, of) -> list[dict]:
    from tsfnn.batch import read_rows

    return read_rows(out_dir, columns, of)


def _plant_of(row) -> str:
    faults = row.get("faults") or "[]"
    return "nominal" if faults.replace(" ", "") in ("[]", "") else "x50 fault at 10.05 s"


def _where(name: str, faults) -> tuple[str, str]:
    scenario, _, controller = name.partition("_")
    if scenario == "paper":
        return "paper (rock, x50 fault, pothole)", controller
    return f"ISO C 20 m/s, {_plant_of({'faults': faults})}", controller


def seeds_table(out_dir) -> str:
    """The comparison of docs/paper.md from a batch of experiments/compare_seeds.toml: a row per scenario and
    controller, each metric the mean (min-max) over the seeds whose case finished ok; "k of n seeds" when not all
    of the n planned (``sweep.resolved.toml``) did."""
    import tomllib

    planned: dict[tuple[str, str], int] = {}
    resolved = Path(out_dir) / "sweep.resolved.toml"
    for case in tomllib.loads(resolved.read_text()).get("case", []) if resolved.is_file() else []:
        key = _where(case["name"], case.get("overrides", {}).get("faults"))
        planned[key] = planned.get(key, 0) + 1
    groups: dict[tuple[str, str], list[dict]] = {}
    rows = _rows(out_dir, ("name", "ddzs_wk_rms_mps2"), "experiments/compare_seeds.toml")
    odd = sorted({r["name"] for r in rows if not str(r["name"]).startswith(("paper_", "iso_"))})
    if odd:  # compare_seeds names its cases <scenario>_<controller>
        raise ConfigError(str(out_dir), f"not a batch of experiments/compare_seeds.toml: cases named {odd[:3]}")
    for r in rows:
        groups.setdefault(_where(r["name"], r.get("faults")), []).append(r)
    body = []
    order = {"paper": 0, "ISO C 20 m/s, nominal": 1}
    keys = sorted(dict.fromkeys([*planned, *groups]), key=lambda k: order.get(k[0].split(" (")[0], 2))  # stable
    for where, controller in keys:
        group = groups.get((where, controller), [])
        ok = [r for r in group if r["status"] == "ok"]
        n = planned.get((where, controller), len(group))
        if n > 1:
            where = f"{where}, {n} seeds" if len(ok) == n else f"{where}, {len(ok)} of {n} seeds"
        cells = []
        for m, (_, scale) in COLUMNS.items():
            vals = [r[m] * scale for r in ok if r.get(m) is not None]
            cells.append(_spread(vals) if vals else "")
        body.append([where, controller, *cells])
    return "\n".join(markdown.table(["scenario", "controller", *(h for h, _ in COLUMNS.values())], body))


def paired_table(out_dir, metric: str = "ddzs_wk_rms_mps2") -> str:
    """Per road seed, each controller's ``metric`` over the passive car's on the same seed and plant (ISO rows of
    compare_seeds): the mean ratio with its 95 % BCa interval, (min-max), and on how many seeds it is below
    passive's (:func:`tsfnn.claims.paired_ratio`, the statistic of `tsfnn check`)."""
    from tsfnn.claims import paired_ratio, ratio_cell

    rows = []
    for r in _rows(out_dir, ("name", "ddzs_wk_rms_mps2"), "experiments/compare_seeds.toml"):
        if r.get("road.seed") is not None:
            where, controller = _where(r["name"], r.get("faults"))
            rows.append({**r, "_where": where, "_controller": controller})
    body = []
    for where, controller in dict.fromkeys((r["_where"], r["_controller"]) for r in rows):
        if controller == "passive":
            continue
        v = paired_ratio(
            rows,
            metric,
            subject={"_controller": controller},
            against={"_controller": "passive"},
            where={"_where": where},
            pair_on=("road.seed",),
        )
        if v is None:
            continue
        below = round(v.share * len(v.used))
        spread = f"{ratio_cell(v)} ({_g(v.min_ratio)}-{_g(v.max_ratio)})"
        body.append([where, controller, spread, f"{below} of {len(v.used)} seeds"])
    head = ["scenario", "controller", f"{metric} over passive's, same seed [95 % CI] (min-max)", "below passive on"]
    return "\n".join(markdown.table(head, body))


def mismatch_table(out_dir) -> str:
    """From a batch of experiments/sweep_mismatch.toml: Wk RMS (m/s^2) and the dynamic tire load ratio per controller
    and body-mass factor (the mean over the seeds that finished), and in brackets over the passive car's at the same
    factor (a heavier body rides smoother under any controller: the ratio is what the controller adds)."""
    key = "mismatch.m_s_factor"
    by: dict[str, dict[float, list[dict]]] = {}
    for r in _rows(out_dir, ("label", key), "experiments/sweep_mismatch.toml"):
        by.setdefault(r["label"], {}).setdefault(float(r[key]), []).append(r)
    factors = sorted({f for d in by.values() for f in d})

    def mean(group, metric):
        ok = [r[metric] for r in group if r["status"] == "ok" and r.get(metric) is not None]
        return sum(ok) / len(ok) if ok else None

    out = []
    for metric, title in (("ddzs_wk_rms_mps2", "Wk RMS (m/s^2)"), ("tire_load_dyn_ratio", "tire load ratio (1)")):
        out.append(f"{title} (over passive at the same m_s):\n")
        body = []
        for label, d in by.items():
            cells = []
            for f in factors:
                group, ref = d.get(f, []), mean(by.get("passive", {}).get(f, []), metric)
                m = mean(group, metric)
                if m is None:
                    cells.append("failed" if group else "")
                    continue
                cell = _g(m) + (f" ({m / ref:.3f})" if ref and label != "passive" else "")
                n_ok = sum(r["status"] == "ok" for r in group)
                cells.append(cell if n_ok == len(group) else f"{cell}, {n_ok} of {len(group)}")
            body.append([label, *cells])
        out += markdown.table(["controller", *(f"m_s x{f:g}" for f in factors)], body)
        out.append("")
    return "\n".join(out)


def _vehicle_loop(car, law) -> np.ndarray:
    """The continuous closed loop of a whole-vehicle ``law`` (y = [sd_c..., ab_c...] -> fs_c in N) on ``car``'s
    linear model with the coefficients in force: the state [x, law's state]."""
    A, B, _ = car.linear_model()
    n, n_c = car.n_dof, len(car.corner_names)
    zero = np.zeros_like(car.J_a)
    Cy = np.vstack([np.hstack([car.J_a, zero]), car.J_s @ A[n:]])  # sd_c, ab_c = J_s ddq
    Dy = np.vstack([np.zeros((n_c, n_c)), car.J_s @ B[n:]])
    assert not np.any(law.D)  # strictly proper (ActNom)
    return np.block([[A, B @ law.C], [law.B @ Cy, law.A + law.B @ Dy @ law.C]])


def _max_real(car, loop, factors: dict[str, float], corners) -> float:
    """The largest real part (1/s) of ``loop(car)``'s eigenvalues with the ``corners``' coefficients the nominal ones
    multiplied by ``factors`` (the car's own fault, from its nominal coefficients)."""
    from tsfnn.plant import COEFFICIENTS

    for i, c in enumerate(car.corner_names):
        car.set_coefficients(c, **{k: float(car.nominal[k][i]) for k in COEFFICIENTS})
    car.apply_fault(factors, corners)
    return float(np.linalg.eigvals(loop(car)).real.max())


def vehicle_table() -> str:
    from tsfnn.config import VehicleConfig
    from tsfnn.controllers import hinf
    from tsfnn.vehicles import FullCar, HalfCar

    grid = np.geomspace(1.0, 100.0, 2001)[1:]
    head = ["vehicle", "H-infinity", "order of K", "closed-loop norm", "max Re, nominal (1/s)", "stable up to: fl x"]
    body = []
    for cls in (HalfCar, FullCar):
        car = cls(VehicleConfig(type=cls.TYPE))
        cfg = controller_config_from_mapping({"type": "hinf"})
        whole = hinf.design_vehicle(cfg, hinf.VehicleModel.of(car))
        quarter = [hinf.design(cfg, p) for p in car.corner_plants()]
        lins = [analysis.linear_controller(cfg, p) for p in car.corner_plants()]  # each corner's, as PerCorner runs
        rows = (
            (
                "per corner",
                lambda car: analysis.per_corner_closed_loop(car, lins),
                " / ".join(dict.fromkeys(f"{q.gamma_K:.3f}" for q in quarter)),
                sum(q.order for q in quarter),
            ),  # fmt: skip
            ("whole vehicle", lambda car: _vehicle_loop(car, whole.controller), f"{whole.gamma_K:.3f}", whole.order),
        )
        for label, loop, gamma, order in rows:
            cells = [f"{_max_real(car, loop, {}, ()):+.3g}"]
            for corners in (car.corner_names[:1], car.corner_names):
                last = 1.0
                for f in grid:
                    if _max_real(car, loop, {"K_a": f, "K_t": f}, corners) >= 0:
                        break
                    last = f
                cells.append("unstable at x1" if cells[0][0] == "+" else f"{last:.3g}")
            body.append([cls.TYPE, label, order, gamma, *cells])
    return "\n".join(markdown.table([*head, "all x"], body))


#: The half and full car scenarios with a fault: column label -> (experiment file, ``--set`` overrides).
FAULT_SCENARIOS = {
    "fl x50 (full_car.toml)": ("full_car.toml", []),
    "all x50 (sweep_full_car.toml)": ("full_car.toml", ['faults.0.corner="all"']),
    "f x50 (half_car.toml)": ("half_car.toml", []),
}


def per_corner_fault_table() -> str:
    """Per linear controller, the largest real part (1/s) of its per-corner loop on each vehicle nominal and after
    each scenario's fault (K_a and K_t x50 at 10.05 s), the mode beside it; unstable in bold."""
    columns: dict[str, dict[str, str]] = {}  # header -> controller -> cell
    for label, (name, sets) in FAULT_SCENARIOS.items():
        for ctrl in analysis.LINEAR:
            config = load_experiment(ROOT / "experiments" / name, [*sets, f'controller={{type="{ctrl}"}}'])
            nominal, faulted = analysis.per_corner_poles(config)
            vehicle = config.vehicle.type.replace("_", " ")
            for header, p in ((f"{vehicle}, nominal", nominal), (f"{vehicle}, after {label}", faulted)):
                cell = f"{p.max_real_1ps:+.3g} ({p.mode})"
                columns.setdefault(header, {})[ctrl] = f"**{cell}**" if p.unstable else cell
    body = [[ctrl, *(col[ctrl] for col in columns.values())] for ctrl in analysis.LINEAR]
    return "\n".join(markdown.table(["per corner, max Re (1/s)", *columns], body))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=40.0, help="s, each ISO run")
    ap.add_argument("--figure", default=str(ROOT / "docs" / "img" / "robustness_freq.png"))
    ap.add_argument("--mismatch-table", metavar="DIR", help="print (b)'s table from a sweep_mismatch batch folder")
    ap.add_argument(
        "--seeds-table", metavar="DIR", help="print docs/paper.md's table from a compare_seeds batch folder"
    )
    ap.add_argument("--vehicle", action="store_true", help="print H-infinity's table on the half and full car")
    ap.add_argument(
        "--per-corner-faults",
        action="store_true",
        help="print the per-corner linear loops' largest real parts, nominal and after each scenario's fault",
    )
    args = ap.parse_args(argv)
    if args.per_corner_faults:
        print(per_corner_fault_table())
        return 0
    if args.vehicle:
        print(vehicle_table())
        return 0
    if args.mismatch_table:
        print(mismatch_table(args.mismatch_table))
        return 0
    if args.seeds_table:
        print(seeds_table(args.seeds_table))
        print()
        print(paired_table(args.seeds_table))
        return 0

    base = load_experiment(PAPER)
    plant = base.plant
    lins = _linear_controllers(plant)
    print("## (a) Closed-loop eigenvalues with K_a and K_t multiplied (smallest damping ratio; unstable: largest")
    print("real part, 1/s)\n")
    print(eigen_table(plant, lins))
    print("\n## (b) The same with the truth's body mass multiplied (every controller designed on 400 kg)\n")
    print(mass_table(plant, lins))

    print("\n## (c) Frequency responses over road displacement: RMS gain over each band\n")
    print(
        "Analytic (eq. (4), continuous controller, designed on the nominal plant and closed on the plant in force) and"
    )
    print(
        f"measured (Welch H1 from ISO 8608 C at 20 m/s, {args.duration:g} s, the first 5 s left out); |ddz_s / z_r| in"
    )
    print("(m/s^2)/m, travel in m/m (tsfnn.analysis.frequency_curves, frequency_table).\n")
    cases = []
    for faults in ("faults=[]", "faults=[{time=0.0, K_a_factor=50.0, K_t_factor=50.0}]"):
        for name in CONTROLLER_TYPES:
            if name in ("constant", "fmu"):  # an FMU needs its file
                continue
            sets = [
                f"sim.duration={args.duration}",
                'road={type="iso8608", speed=20.0, road_class="C", seed=0}',
                faults,
            ]
            if name != "tsfnn":  # the T-S FNN keeps the paper's eta, lambda and Q
                sets.append(f'controller={{type="{name}"}}')
            cfg = load_experiment(PAPER, sets)
            traj = simulate(cfg)
            if traj.divergence is not None:
                print(f"- {name}, {faults}: left out, {traj.divergence.reason}")
                continue
            cases.append((name, cfg, traj))
    curves, notes = analysis.frequency_curves(cases, settle_s=5.0)
    print("\n".join(analysis.frequency_table(curves)))
    if notes:
        print("\nLeft out:\n")
        print("\n".join(f"- {n}" for n in notes))
    analysis.frequency_figure(
        curves, args.figure, title="Road to body acceleration, suspension travel, tire deflection (ISO 8608 C, 20 m/s)"
    )
    print(f"\nFigure: {Path(args.figure).relative_to(ROOT) if Path(args.figure).is_relative_to(ROOT) else args.figure}")
    return 0


if __name__ == "__main__":
    from tsfnn.cli import run_main

    sys.exit(run_main(main, "robustness"))
