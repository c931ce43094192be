"""Sweep the compensator gains k and boundary-layer widths gamma of the T-S FNN on the paper scenario.

    python benchmarks/gain_sweep.py [--quick] [--workers N] [--out docs/tsfnn_gains.md]

The paper does not give k and gamma (eq. 19, design step 2). This runs the paper scenario (Table 1 plant,
x0 = 0.02 each, 20 s, a 3 cm rock at 10 s and a 3 cm pothole at 10.5 s at 20 m/s, K_a and K_t x50 at 10.05 s;
eta = 0.001, lambda = 2, Q = 20 I, the 3125-rule grid) over a grid of (k, gamma) at a 1 ms control period, a
few cases at 0.5 ms and 2 ms, and the passive suspension as a baseline, and writes the table to markdown
(stdout, and ``--out``). One line of progress per case on stderr.

Metrics, per case (all from the trajectory; ||e|| mixes m and m/s, as the paper's e does):

- ``ie2_*``: integral of ||e||^2 dt over [0, 10) s (the initial condition, nominal plant) and [10, 20] s (rock,
  pothole, fault), (m^2 + (m/s)^2) s;
- ``t_1mm_s``: the time after which ||e|| stays below 1 mm (1e-3 in mixed units) before the rock at 10 s;
  ``inf`` if it never does;
- ``u_peak_N``: peak |u| applied (after saturation at +-3000 N), over the run;
- ``tv_Nps``: chattering index, the total variation of the applied u per second over [10, 20] s, N/s;
- ``sat_pct``: percentage of control periods at the +-3000 N limit;
- ``diverged``: the run stopped early (state beyond 10 m or m/s, NaN, or a MuJoCo warning);
- ``ZOH radius``: the spectral radius of the linearised sampled loop inside the boundary layer, nominal and
  faulted plant (:func:`linear_zoh_radius`); > 1 predicts the sampled-data instability.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tsfnn import markdown  # noqa: E402
from tsfnn.config import experiment_from_mapping  # noqa: E402
from tsfnn.sim import simulate  # noqa: E402

PAPER_ROAD = {
    "type": "sequence",
    "segments": [
        {"type": "bump", "start": 10.0, "height": 0.03, "length": 0.3, "speed": 20.0},
        {"type": "pothole", "start": 10.5, "height": 0.03, "length": 0.5, "speed": 20.0},
    ],
}
PAPER_FAULTS = [{"time": 10.05, "K_a_factor": 50.0, "K_t_factor": 50.0}]
PAPER_TSFNN = {"type": "tsfnn", "eta": 0.001, "lambda": 2.0, "Q": 20.0}

K_VALUES = (0.0, 0.1, 1.0, 10.0, 100.0, 1000.0)
GAMMA_VALUES = (0.0, 0.01, 0.1, 1.0, 10.0, 100.0)
QUICK_K = (0.0, 1.0, 100.0)
QUICK_GAMMA = (0.0, 0.1, 10.0)
#: (k, gamma) cases of the grid also run at the other control periods (s).
OTHER_PERIODS_S = (0.0005, 0.002)
OTHER_PERIOD_CASES = ((1.0, 0.01), (1.0, 0.1), (10.0, 0.1), (100.0, 1.0), (10.0, 1.0), (10.0, 10.0), (1.0, 0.0))
#: The linear region: gamma wide enough that the boundary layer holds the states away from the rock, and the
#: linear gain k/gamma stepped through the zero-order-hold stability limit (see ``linear_zoh_radius``).
BOUNDARY_GAMMA = 10.0
BOUNDARY_RATIOS = (100.0, 200.0, 300.0, 380.0, 420.0, 600.0, 760.0, 840.0, 1000.0)
BOUNDARY_PERIODS_S = (0.0005, 0.001, 0.002)


def linear_zoh_radius(k_over_gamma: float, control_period: float, faulted: bool = False) -> float:
    """Spectral radius of the sampled closed loop inside the boundary layer, A_hat = 0 (the adaptation is slow).

    Inside the layer u_s = (k/gamma) Gamma e, so with r = 0 eq. (17) is u = -B^+ (lambda I + (k/gamma) Gamma) x,
    with Gamma = 5 I for the paper's lambda = 2, Q = 20: u = -c B^+ x, c = 2 + 5 k/gamma (1/s). Discretised with a
    zero-order hold over the control period (the loop of tsfnn.sim). > 1: the sampled loop is unstable. Since
    B^+ B = 1 the fast closed-loop pole is about -c, so the limit is about c dt_c = 2.
    """
    from scipy.linalg import expm

    from tsfnn.config import PlantConfig
    from tsfnn.controllers.fuzzy_neural.controller import pseudo_inverse
    from tsfnn.linear_model import plant_matrices

    A, B, _ = plant_matrices(PlantConfig(), {"K_a": 50.0, "K_t": 50.0} if faulted else None)
    M = np.zeros((5, 5))
    M[:4, :4], M[:4, 4] = A, B
    Md = expm(M * control_period)
    c = 2.0 + 5.0 * k_over_gamma
    return float(np.max(np.abs(np.linalg.eigvals(Md[:4, :4] - c * np.outer(Md[:4, 4], pseudo_inverse(B))))))


def paper_case(controller: dict, control_period: float = 0.001, duration: float = 20.0) -> dict:
    """The paper scenario as an experiment mapping, with ``controller`` and the control period (s)."""
    return {
        "sim": {"duration": duration, "control_period": control_period, "initial_state": [0.02] * 4},
        "road": PAPER_ROAD,
        "faults": PAPER_FAULTS,
        "controller": controller,
    }


def metrics(traj, dt: float, control_period: float, u_max: float) -> dict:
    t = traj["t"]
    e = np.linalg.norm(traj.state, axis=1)  # ||e||, r = 0
    e2 = e * e
    before = t < 10.0
    after = t >= 10.0
    above = np.nonzero(e[before] >= 1e-3)[0]
    if len(above) == 0:
        t_1mm = 0.0
    elif above[-1] + 1 < int(before.sum()):
        t_1mm = float(t[above[-1] + 1])
    else:
        t_1mm = math.inf
    u = traj["u"]
    every = int(round(control_period / dt))
    u_c = u[::every]  # one sample per control period
    t_c = t[::every]
    sel = t_c >= 10.0
    span = max(float(t[-1] - 10.0), 1e-12) if after.any() else float("nan")
    return {
        "ie2_0_10": float(np.sum(e2[before]) * dt),
        "ie2_10_20": float(np.sum(e2[after]) * dt) if after.any() else float("nan"),
        "t_1mm_s": t_1mm,
        "u_peak_N": float(np.max(np.abs(u))) if len(u) else float("nan"),
        "tv_Nps": float(np.sum(np.abs(np.diff(u_c[sel]))) / span) if sel.sum() > 1 else float("nan"),
        "sat_pct": float(100.0 * np.mean(np.abs(u_c) >= u_max * (1 - 1e-12))) if len(u_c) else float("nan"),
        "diverged": traj.divergence is not None,
        "diverged_at_s": traj.divergence.time_s if traj.divergence is not None else None,
        "wall_s": traj.wall_time_s,
    }


def run_case(case: dict) -> dict:
    cfg = experiment_from_mapping(paper_case(case["controller"], case["control_period"]))
    traj = simulate(cfg)
    out = dict(case)
    out.update(metrics(traj, cfg.sim.dt, cfg.sim.control_period, cfg.plant.u_max))
    return out


def cases(quick: bool) -> list[dict]:
    ks, gs = (QUICK_K, QUICK_GAMMA) if quick else (K_VALUES, GAMMA_VALUES)
    out = [{"label": "passive", "k": None, "gamma": None, "control_period": 0.001, "controller": {"type": "passive"}}]
    for cp in (0.001,):
        for k in ks:
            for g in gs:
                if k == 0.0 and g != gs[-1]:
                    continue  # k = 0: gamma is irrelevant, one case
                out.append(
                    {
                        "label": "tsfnn",
                        "k": k,
                        "gamma": g,
                        "control_period": cp,
                        "controller": {**PAPER_TSFNN, "k": k, "gamma": g},
                    }
                )
    if not quick:
        for cp in OTHER_PERIODS_S:
            for k, g in OTHER_PERIOD_CASES:
                out.append(
                    {
                        "label": "tsfnn",
                        "k": k,
                        "gamma": g,
                        "control_period": cp,
                        "controller": {**PAPER_TSFNN, "k": k, "gamma": g},
                    }
                )
        for cp in BOUNDARY_PERIODS_S:
            for ratio in BOUNDARY_RATIOS:
                k = ratio * BOUNDARY_GAMMA
                out.append(
                    {
                        "label": "tsfnn",
                        "k": k,
                        "gamma": BOUNDARY_GAMMA,
                        "control_period": cp,
                        "controller": {**PAPER_TSFNN, "k": k, "gamma": BOUNDARY_GAMMA},
                    }
                )
    return out


def _fmt(v, digits=3) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "**yes**" if v else "no"
    if isinstance(v, float):
        if math.isinf(v):
            return "never"
        if math.isnan(v):
            return "-"
        return f"{v:.{digits}g}"
    return str(v)


def table(rows: list[dict]) -> str:
    head = (
        "control period (ms)",
        "k",
        "gamma",
        "k/gamma",
        "ZOH radius nominal / faulted",
        "ie2 0-10 s",
        "ie2 10-20 s",
        "t(norm e < 1 mm) (s)",
        "peak abs u (N)",
        "TV of u 10-20 s (N/s)",
        "at limit (%)",
        "diverged",
    )
    body = []
    for r in rows:
        if r["label"] == "passive":
            kk, gg, ratio = "passive", "", ""
        else:
            kk, gg = _fmt(r["k"]), _fmt(r["gamma"])
            if r["k"] == 0:
                ratio = "0"
            elif r["gamma"] == 0:
                ratio = "sign"
            else:
                ratio = _fmt(r["k"] / r["gamma"])
        if r["label"] == "passive" or r["k"] == 0 or r["gamma"] == 0:
            radius = ""
        else:
            radius = (
                f"{linear_zoh_radius(r['k'] / r['gamma'], r['control_period']):.4f} / "
                f"{linear_zoh_radius(r['k'] / r['gamma'], r['control_period'], faulted=True):.4f}"
            )
        div = _fmt(r["diverged"]) + (f" at {r['diverged_at_s']:.3g} s" if r["diverged"] else "")
        body.append(
            [
                _fmt(r["control_period"] * 1000),
                kk,
                gg,
                ratio,
                radius,
                _fmt(r["ie2_0_10"]),
                _fmt(r["ie2_10_20"]),
                _fmt(r["t_1mm_s"]),
                _fmt(r["u_peak_N"], 4),
                _fmt(r["tv_Nps"]),
                _fmt(r["sat_pct"], 2),
                div,
            ]
        )
    return "\n".join(markdown.table(head, body))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a 3x3 grid, 1 ms only")
    ap.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    ap.add_argument("--out", type=Path, default=None, help="also write the table to this markdown file")
    args = ap.parse_args(argv)
    todo = cases(args.quick)
    t0 = time.perf_counter()
    results = []
    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        futures = {pool.submit(run_case, c): i for i, c in enumerate(todo)}
        for n, fut in enumerate(as_completed(futures), 1):
            r = fut.result()
            results.append((futures[fut], r))
            print(
                f"[{n}/{len(todo)}] {time.perf_counter() - t0:6.1f} s  {r['label']} k={r['k']} gamma={r['gamma']} "
                f"dt_c={r['control_period'] * 1000:g} ms: ie2_10_20={r['ie2_10_20']:.4g} u_peak={r['u_peak_N']:.4g} N "
                f"tv={r['tv_Nps']:.4g} N/s diverged={r['diverged']} (wall {r['wall_s']:.1f} s)",
                file=sys.stderr,
                flush=True,
            )
    rows = [r for _, r in sorted(results, key=lambda p: p[0])]
    text = table(rows)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
