"""The full car's 81-case sweep on one worker: in packs (the default) against each case alone (``--pack 1``).

    python benchmarks/sweep_full_car.py [--duration 4] [--workers 1]

``experiments/sweep_full_car.toml`` (9 controllers x 3 road seeds x 3 fault plants on the full car) with
``sim.duration`` set to ``--duration`` seconds (default 4: the two batches take a few minutes; 20 is the sweep's
own), run by ``run_batch`` into fresh folders, the pool's start-up and the files included, packed and alone in
turn; prints each one's wall time, the time per case of each controller (the case files' ``wall_s``: a pack's time
shared among its cases) and the ratio. The rows of the two batches are the same (checked here too). Target: packed
at least 2.5x faster than alone.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tsfnn import markdown  # noqa: E402
from tsfnn.batch import load_sweep, run_batch  # noqa: E402


def _sweep(folder: Path, duration_s: float) -> Path:
    text = (ROOT / "experiments" / "sweep_full_car.toml").read_text()
    text = text.replace('base = "full_car.toml"', f'base = "{(ROOT / "experiments" / "full_car.toml").as_posix()}"')
    text = text.replace("[set]\n", f'[set]\n"sim.duration" = {duration_s}\n', 1)
    path = folder / "sweep_full_car.toml"
    path.write_text(text)
    return path


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=4.0, help="sim.duration of every case (s)")
    p.add_argument("--workers", type=int, default=1)
    args = p.parse_args()
    import pyarrow.parquet as pq

    print(
        f"full car sweep, sim.duration = {args.duration:g} s, {args.workers} worker(s); load {os.getloadavg()[0]:.2f}"
    )
    with tempfile.TemporaryDirectory(prefix="tsfnn-bench-") as tmp:
        tmp = Path(tmp)
        sweep = load_sweep(_sweep(tmp, args.duration), progress=False)
        walls, tables = {}, {}
        for label, pack in (("packed", None), ("alone", 1)):
            out = tmp / label
            t0 = time.perf_counter()
            kw = {} if pack is None else {"pack": pack}
            result = run_batch(sweep, out, workers=args.workers, progress=False, **kw)
            walls[label] = time.perf_counter() - t0
            assert result.lost == 0, result
            tables[label] = {r["case_id"]: r for r in pq.read_table(out / "results.parquet").to_pylist()}
        same = all(
            {k: v for k, v in tables["packed"][c].items() if k != "wall_s"}
            == {k: v for k, v in tables["alone"][c].items() if k != "wall_s"}
            for c in tables["alone"]
        )
        per = {}
        for label, rows in tables.items():
            for r in rows.values():
                per.setdefault(r["name"], {}).setdefault(label, []).append(r["wall_s"])
        body = [
            [name, f"{sum(d['packed']) / len(d['packed']):.3f}", f"{sum(d['alone']) / len(d['alone']):.3f}",
             f"{sum(d['alone']) / sum(d['packed']):.2f}x"]
            for name, d in per.items()
        ]  # fmt: skip
        print("\n".join(markdown.table(["controller", "s a case, packed", "s a case, alone", "alone / packed"], body)))
        ratio = walls["alone"] / walls["packed"]
        print(
            f"packed {walls['packed']:.1f} s, alone {walls['alone']:.1f} s: {ratio:.2f}x faster "
            f"(target >= 2.5x: {'met' if ratio >= 2.5 else 'NOT met'}); rows the same: {same}; "
            f"load {os.getloadavg()[0]:.2f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
