"""``tsfnn report DIR``: the results of a batch folder as a Markdown report with plots.

Writes ``DIR/report.md`` and ``DIR/report/*.png`` (each file atomically):

- a summary table: one row per controller line and combination of the swept keys, the number of finished and
  failed cases, and every metric as the mean over the finished cases of that row (``mean ± std`` when seeds or
  repeats give several); ``undefined`` where no finished case of the row defines the metric (a settling time of a
  car that never settles), ``(k of n)`` after a mean over only some of them;
- the same metrics relative to the passive car at the same swept values, when the batch has a passive line;
- the failed cases (diverged or error) with their error;
- ``DIR/comparison.rrd`` (:mod:`tsfnn.comparison`) when two or more cases kept their trajectories: one rerun
  recording with every kept case side by side, linked from the report with the kept cases listed by label;
- ``report/vs_<key>.png`` for each swept key: every metric against the key's values, a line per controller (a
  mean with a standard-deviation bar over the other swept keys and seeds); with no swept key but the controller
  (a seed sweep), ``report/by_controller.png``: every metric per controller, the mean and the spread over seeds.
  One legend per figure; a key with text values (a road class) is a category axis whose points are not joined; a
  metric undefined for a line is a cross at the foot of its panel, never a point or a bar at 0. Per-corner metrics
  of a half or full car (any name ending in ``_<corner>`` for every corner: :func:`corner_metrics`) go instead into
  ``report/per_corner*.png``, one per combination of the swept keys (at most :data:`MAX_COMPARISONS`): a panel
  per metric, the corners along x, a point per line.

A metric with one and the same value in every finished case (``duration_s``) tells nothing apart: it is listed once
at the top and left out of the tables and plots. The side-by-side figures of kept trajectories name the seeds of
the cases they show.

The line of a case is its ``name`` when the sweep names its ``[[cases]]``, else its ``controller.type``. A swept key
is an overridden key that takes more than one value within one line (so ``controller.c_sky``, set only in the
skyhook case, is no axis); the seed keys are replicates, averaged over, never an axis.
"""

from __future__ import annotations

import json
import math
import shutil
from collections import defaultdict
from pathlib import Path
from typing import Any

from . import markdown
from .config import CORNERS, ConfigError
from .configtools import read_toml
from .io import atomic_path, atomic_write_text, loads_json, read_json

__all__ = ["write_report", "summarise"]


def _meta(table, key: str, default):
    meta = table.schema.metadata or {}
    raw = meta.get(key.encode())
    return loads_json(raw.decode(errors="replace"), f"results.parquet metadata {key}") if raw else default


def _sort_key(v: Any):
    return (0, v, "") if isinstance(v, (int, float)) and not isinstance(v, bool) else (1, 0, str(v))


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _mean_std(values: list[float]) -> tuple[float, float]:
    n = len(values)
    if n == 0:
        return math.nan, math.nan
    mean = sum(values) / n
    std = math.sqrt(sum((x - mean) ** 2 for x in values) / (n - 1)) if n > 1 else 0.0
    return mean, std


def summarise(out_dir: str | Path) -> dict[str, Any]:
    """The parts of the report as data: rows, label key, swept keys, metric keys, groups (for tests and tools)."""
    from .batch import read_results

    table = read_results(out_dir)
    rows = table.to_pylist()
    override_keys = _meta(table, "tsfnn.override_keys", [])
    metric_keys = _meta(table, "tsfnn.metric_keys", None)
    seed_keys = set(_meta(table, "tsfnn.seed_keys", []))
    if metric_keys is None:  # a table without our metadata: every float column that is not ours
        fixed = {"case_id", "status", "error", "wall_s", "name", "controller.type", *override_keys}
        metric_keys = [f.name for f in table.schema if f.name not in fixed and str(f.type) == "double"]
    label_key = "name" if any(r.get("name") for r in rows) else "controller.type"
    for r in rows:
        r["_label"] = r.get(label_key) or r.get("controller.type") or "?"

    # A table-valued key (``road``) holds its resolved table, which includes any seed inside it (``road.seed``):
    # compare and show it without the seed, so that the seeds of one road are replicates, not rows of their own.
    inner = {k: [s_[len(k) + 1 :] for s_ in seed_keys if s_.startswith(k + ".")] for k in override_keys}
    for r in rows:
        for k, paths in inner.items():
            if paths and isinstance(r.get(k), str):
                r[k] = _without(r[k], paths)
    by_label: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        by_label[r["_label"]].append(r)
    swept = []
    for key in override_keys:
        if key in seed_keys or key in ("controller.type", "name"):
            continue
        if any(len({_hashable(r.get(key)) for r in rs}) > 1 for rs in by_label.values()):
            if not any(_one_to_one(rows, key, k) for k in swept):  # a [zip] partner adds no axis
                swept.append(key)

    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["_label"], *(_hashable(r.get(k)) for k in swept))].append(r)
    return {
        "rows": rows,
        "label_key": label_key,
        "labels": sorted(by_label, key=str),
        "swept": swept,
        "seed_keys": sorted(seed_keys),
        "metric_keys": list(metric_keys),
        "groups": dict(sorted(groups.items(), key=lambda kv: tuple(_sort_key(v) for v in kv[0]))),
    }


#: The metrics of the summary table, when the metrics module has them (others: in "All metrics"): the quarter car's
#: comfort, travel and tire load first; a half or full car's (:data:`VEHICLE_HEADLINE`) the seat's, pitch and roll.
HEADLINE = (
    "ddzs_wk_rms_mps2",
    "travel_peak_m",
    "tire_load_dyn_ratio",
    "zs_rms_m",
    "fz_dev_peak_N",
    "fz_neg_time_s",
    "u_peak_N",
)
VEHICLE_HEADLINE = ("seat_av_mps2", "ddtheta_we_rms_radps2", "ddphi_we_rms_radps2", "ddz_wk_rms_mps2")


def headline_metrics(metrics: list[str]) -> list[str]:
    """The summary's metrics among ``metrics``: a vehicle's when it has seat_av_mps2, else the quarter car's."""
    names = VEHICLE_HEADLINE if "seat_av_mps2" in metrics else HEADLINE
    return [m for m in names if m in metrics] or metrics[:6]


def _ok(group: list[dict]) -> list[dict]:
    return [r for r in group if r["status"] == "ok"]


def _values(ok: list[dict], m: str) -> list[float]:
    return [r[m] for r in ok if r.get(m) is not None and math.isfinite(r[m])]


def _cell(ok: list[dict], m: str) -> str:
    vals = _values(ok, m)
    if not vals:
        return UNDEFINED if ok else "–"
    mean, std = _mean_std(vals)
    text = f"{mean:.4g} ± {std:.2g}" if len(vals) > 1 else f"{mean:.4g}"
    return text + (f" ({len(vals)} of {len(ok)})" if len(vals) < len(ok) else "")


#: The cell of a metric that no finished case of its row defines (never 0: a car that never settles has no time).
UNDEFINED = "undefined"
UNDEFINED_NOTE = (
    "`undefined`: no finished case of that row defines the metric (a settling time when the body never settles"
    " within the run or there is no fault, a vehicle's metric after its first fault when no fault happens within the"
    " run, a window past the run's end); `(k of n)`: the mean over the k of the n"
    " finished cases that define it."
)


def constant_metrics(ok: list[dict], metrics: list[str]) -> dict[str, float]:
    """The metrics with one and the same value in every finished case (``duration_s`` of a sweep of one duration):
    they tell nothing apart, so the plots and tables leave them out and the report lists them once."""
    out = {}
    for m in metrics:
        vals = [r.get(m) for r in ok]
        if len(vals) > 1 and vals[0] is not None and all(v == vals[0] for v in vals):
            out[m] = vals[0]
    return out


def passive_label(s: dict[str, Any]) -> str | None:
    """The line of the passive car (named ``passive``, or the only line whose cases are all controller.type passive)."""
    if "passive" in s["labels"]:
        return "passive"
    lines = [
        label
        for label in s["labels"]
        if all(r.get("controller.type") == "passive" for r in s["rows"] if r["_label"] == label)
    ]
    return lines[0] if len(lines) == 1 else None


def relative_rows(s: dict[str, Any], metrics: list[str]) -> list[list]:
    """Rows (line, swept values..., mean metric / passive's mean metric of the same swept values) for every line
    but passive's; a ratio is ``–`` where either mean is undefined or passive's is 0."""
    ref = passive_label(s)
    if ref is None:
        return []
    passive = {key[1:]: _ok(group) for key, group in s["groups"].items() if key[0] == ref}
    out = []
    for key, group in s["groups"].items():
        if key[0] == ref or key[1:] not in passive:
            continue
        cells = []
        for m in metrics:
            mine, theirs = _values(_ok(group), m), _values(passive[key[1:]], m)
            base = _mean_std(theirs)[0] if theirs else math.nan
            cells.append(f"{_mean_std(mine)[0] / base:.3g}" if mine and base and math.isfinite(base) else "–")
        out.append([*key, *cells])
    return out


def paired_rows(s: dict[str, Any], metrics: list[str], confidence: float = 0.95) -> tuple[str | None, list[list]]:
    """(baseline line, rows): for every other line and combination of the swept keys, each metric's paired mean
    ratio to the baseline's (passive's, else the first line's) over the cases equal on the seed keys, with its
    interval and the share of pairs below the baseline (:func:`tsfnn.claims.judge`, the statistic of `tsfnn
    check`). A cell is ``–`` where the rows do not pair one to one or a baseline value is 0 (a passive force)."""
    from .claims import paired_ratio, ratio_cell

    seed_keys = tuple(s["seed_keys"])
    ref = passive_label(s) or (s["labels"][0] if s["labels"] else None)
    if not seed_keys or ref is None:
        return ref, []
    base = {key[1:]: group for key, group in s["groups"].items() if key[0] == ref}
    out = []
    for key, group in s["groups"].items():
        if key[0] == ref or key[1:] not in base:
            continue
        cells = []
        for m in metrics:
            rows = [*group, *base[key[1:]]]
            v = paired_ratio(rows, m, subject={"_label": key[0]}, against={"_label": ref}, pair_on=seed_keys)
            cells.append("–" if v is None else f"{ratio_cell(v)}, {v.share:.0%} of {len(v.used)}")
        out.append([*key, *cells])
    return ref, out


def _md_table(header: list, body: list[list]) -> list[str]:
    """A results table: dotted column names (override keys) as code, numbers by :func:`_fmt`."""
    return markdown.table([markdown.code(h) if "." in str(h) else h for h in header], body, fmt=_fmt)


def _one_to_one(rows: list[dict], a: str, b: str) -> bool:
    pairs = {(_hashable(r.get(a)), _hashable(r.get(b))) for r in rows}
    return len(pairs) == len({p[0] for p in pairs}) == len({p[1] for p in pairs})


def _without(text: str, paths: list[str]) -> str:
    """A table cell (inline TOML, or JSON when the table held a null) with the dotted ``paths`` removed, as
    canonical JSON; the text unchanged when it is not a table."""
    value = _table_of(text)
    if value is None:
        return text
    for path in paths:
        node = value
        *parents, last = path.split(".")
        for part in parents:
            node = node.get(part) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.pop(last, None)
    return json.dumps(value, sort_keys=True, separators=(", ", ": "))


def _table_of(text: Any) -> dict | None:
    from .batch import decode_cell

    value = decode_cell(text)
    return value if isinstance(value, dict) else None


def _short_labels(values: list) -> list[str]:
    """Tick labels: for whole tables (``controller = {...}``) their ``type`` and the entries that differ from the
    other tables of that type (``tsfnn, k=0.0``), else the values; at most 32 characters each."""
    tables = [_table_of(v) for v in values]
    if len(values) > 1 and all(t is not None for t in tables):
        labels = []
        for t in tables:
            peers = [u for u in tables if u.get("type") == t.get("type")]
            keys = sorted({k for u in peers for k in u if k != "type"})
            differ = [k for k in keys if len({json.dumps(u.get(k), sort_keys=True) for u in peers}) > 1]
            parts = ([str(t["type"])] if "type" in t else []) + [
                f"{k}={_compact(t[k])}" for k in differ if t.get(k) is not None
            ]
            labels.append(", ".join(parts))
    else:
        labels = [str(v) for v in values]
    return [lab if len(lab) <= 32 else lab[:31] + "…" for lab in labels]


def _compact(v: Any) -> str:
    if isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
        return "[" + "+".join(str(x.get("type", "?")) for x in v) + "]"  # a sequence's segments by their types
    return v if isinstance(v, str) else json.dumps(v)


def _hashable(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v


def write_report(out_dir: str | Path, *, max_rate_hz: float | None = None, trust: bool = False) -> Path:
    """Write ``DIR/report.md``, the plots under ``DIR/report/`` and ``DIR/comparison.rrd`` (at most
    ``max_rate_hz`` rows per second of each case; None: every row); returns the path of ``report.md``.

    The folder is read as data: no module its case files name is imported unless ``trust``
    (:func:`tsfnn.comparison.folder_config`)."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise ConfigError("DIR", f"{out_dir} is not a folder")
    s = summarise(out_dir)
    from .comparison import batch_cases, write_batch_comparison

    # every kept file read before anything is written (a broken one: one line)
    kept_cases = batch_cases(out_dir, trust=trust)
    # the report's folder is this function's output alone: an earlier report's plots of keys no longer swept go
    shutil.rmtree(out_dir / "report", ignore_errors=True)
    rows, swept, metrics = s["rows"], s["swept"], s["metric_keys"]
    info = {}
    resolved = out_dir / "sweep.resolved.toml"
    if resolved.is_file():
        info = read_toml(resolved).get("sweep", {})

    n_ok = sum(r["status"] == "ok" for r in rows)
    n_div = sum(r["status"] == "diverged" for r in rows)
    n_err = sum(r["status"] == "error" for r in rows)
    total = info.get("n_cases", len(rows))
    wall = sum(r["wall_s"] or 0.0 for r in rows)
    # the sweep's name and description are what a user wrote: text, never Markdown or HTML of the page
    lines = [f"# Batch report: {markdown.escape(info.get('name', out_dir.name))}", ""]
    if info.get("description"):
        lines += [markdown.escape(info["description"]), ""]
    lines += [
        f"- base experiment: {markdown.code(info.get('base', '?'))}",
        f"- cases: {len(rows)} finished of {total}: {n_ok} ok, {n_div} diverged, {n_err} error"
        + (f" ({total - len(rows)} not run yet: `tsfnn batch ... --resume`)" if total > len(rows) else ""),
        f"- simulation time: {wall:.1f} s of worker time in all",
        f"- lines: by {markdown.code(s['label_key'])}; swept keys: {', '.join(map(markdown.code, swept)) or 'none'}"
        + (f"; replicates over {', '.join(map(markdown.code, s['seed_keys']))}" if s["seed_keys"] else ""),
        "- metrics: the mean over the finished (status ok) cases of each row, `mean ± std` over replicates;"
        " units are in the metric names (see the metric table of docs/experiments.md)",
        "",
        "## Summary",
        "",
    ]
    constants = constant_metrics([r for r in rows if r["status"] == "ok"], metrics)
    metrics = [m for m in metrics if m not in constants]
    if constants:
        lines[-3:-3] = [
            "- the same in every finished case (left out below): "
            + ", ".join(f"{markdown.code(m)} = {markdown.escape(_fmt(v))}" for m, v in constants.items()),
        ]
    headline = headline_metrics(metrics)
    header = [s["label_key"], *swept, "ok", "failed", *headline]
    lines += _md_table(
        header,
        [
            [*key, len(_ok(group)), len(group) - len(_ok(group)), *(_cell(_ok(group), m) for m in headline)]
            for key, group in s["groups"].items()
        ],
    )
    lines += ["", UNDEFINED_NOTE]
    relative = relative_rows(s, headline)
    if relative:
        lines += [
            "",
            f"## Relative to passive ({markdown.code(passive_label(s))})",
            "",
            "Each line's mean divided by the passive car's mean at the same swept values (below 1: less than"
            " passive; for a force, passive's is 0 and the ratio `–`).",
            "",
        ]
        lines += _md_table([s["label_key"], *swept, *headline], relative)
    ref, paired = paired_rows(s, headline)
    if paired:
        lines += [
            "",
            f"## Paired with {markdown.code(ref)} on the same seed",
            "",
            f"Each line's cases paired with {markdown.code(ref)}'s that share the seed keys"
            f" ({', '.join(map(markdown.code, s['seed_keys']))}) at the same swept values: the mean of the per-pair"
            " ratios, its 95 % BCa bootstrap interval, and the share of pairs below the baseline (the statistic of"
            " `tsfnn check`, docs/claims.md; `–` where the cases do not pair or the baseline's value is 0).",
            "",
        ]
        lines += _md_table([s["label_key"], *swept, *headline], paired)
    # Every metric as its own table: a row per combination of the swept keys, a column per line.
    lines += [
        "",
        "## All metrics",
        "",
        "One table per metric: a row per value of the swept keys, a column per line.",
        "",
    ]
    combos: dict[tuple, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for key, group in s["groups"].items():
        combos[key[1:]][key[0]] = group
    for m in metrics:
        lines += [f"### {m}", ""]
        lines += _md_table(
            [*swept, *s["labels"]] if swept else s["labels"],
            [
                [*combo, *(_cell(_ok(by.get(label, [])), m) for label in s["labels"])]
                for combo, by in sorted(combos.items(), key=lambda kv: tuple(_sort_key(v) for v in kv[0]))
            ],
        )
        lines.append("")

    lines += _module_versions(out_dir, rows)
    failed = [r for r in rows if r["status"] != "ok"]
    lines += ["", "## Failed cases", ""]
    if failed:
        keys = [*swept, *s["seed_keys"]]
        lines += markdown.table(
            ["case_id", "line", *(markdown.code(k) for k in keys), "status", "error"],
            [
                [
                    markdown.code(r["case_id"]),
                    r["_label"],
                    *(_fmt(r.get(k)) for k in keys),
                    r["status"],
                    r.get("error") or "",
                ]
                for r in failed
            ],
        )
    else:
        lines.append("None.")

    # A per-corner metric that is constant at some corners keeps them in its per-corner panel (all corners side by
    # side); the body figures leave the constants out.
    in_corners = {m for group in corner_metrics(s["metric_keys"]).values() for _, m in group}
    plotted = [m for m in s["metric_keys"] if m in metrics or m in in_corners]
    figures = _plots(out_dir / "report", {**s, "metric_keys": plotted})
    lines += ["", "## Plots", ""]
    for title, path in figures:
        shown = markdown.escape(title)
        lines += [f"### {shown}", "", f"![{shown}]({path.relative_to(out_dir).as_posix()})", ""]
    if not figures:
        lines.append("No finished case to plot.")
    rrd, kept, notes = write_batch_comparison(out_dir, max_rate_hz=max_rate_hz, read=kept_cases)
    compared = _comparisons(out_dir, combos, swept, s["seed_keys"], {c.case_id: c.color for c in kept}, trust)
    if compared:
        lines += ["", "## Side by side (kept trajectories)", ""]
        for title, paths in compared:
            lines += [f"### {title}", ""]
            lines += [f"![{p.stem}]({p.relative_to(out_dir).as_posix()})" for p in paths]
            lines.append("")
    line_labels = {r["case_id"]: r["_label"] for r in rows}
    lines += _kept_section(out_dir, rrd, kept, notes, max_rate_hz, line_labels)
    lines += _frequency_section(out_dir, s["groups"], trust)
    report = out_dir / "report.md"
    atomic_write_text(report, "\n".join(lines).rstrip() + "\n")
    return report


def _plots(folder: Path, s: dict[str, Any]) -> list[tuple[str, Path]]:
    import matplotlib.pyplot as plt

    figures = metric_figures(s)
    if figures:
        folder.mkdir(parents=True, exist_ok=True)
    out = []
    for name, title, fig in figures:
        path = folder / f"{name}.png"
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=90, format="png")
        plt.close(fig)
        out.append((title, path))
    return out


#: Where a metric is undefined for a line's cases, a cross at the foot of the panel (never a bar or a point at 0).
_GAP_MARK = dict(marker="x", ms=6, mew=1.5, ls="none", clip_on=False)
_GAP_NOTE = "x at the foot of a panel: the metric is undefined for those cases (e.g. never settled), not 0"


def metric_figures(s: dict[str, Any]) -> list[tuple[str, str, Any]]:
    """(file stem, title, matplotlib figure) of each plot of the report; ``s`` as :func:`summarise` returns it.

    One panel per metric defined for some finished case (constant metrics are left out by :func:`write_report`);
    one colour per line and one legend per figure; a swept key with text values (a road class) is a category axis,
    its points not joined; a metric undefined for a line at a value is a cross at the foot of the panel.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    ok = [r for r in s["rows"] if r["status"] == "ok"]
    metrics = [m for m in s["metric_keys"] if any(r.get(m) is not None for r in ok)]
    if not ok or not metrics:
        return []
    per_corner = corner_metrics(metrics)
    in_corners = {m for group in per_corner.values() for _, m in group}
    metrics = [m for m in metrics if m not in in_corners]  # the vehicle's corners get a figure of their own
    labels = s["labels"]
    colour = {label: f"C{i % 10}" for i, label in enumerate(labels)}
    ncols = min(4, len(metrics))
    nrows = math.ceil(len(metrics) / ncols)
    out = []

    def figure():
        fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.0 * nrows + 0.8), squeeze=False)
        for ax in axes.flat[len(metrics) :]:
            ax.set_visible(False)
        return fig, axes.flat

    def finish(fig, name: str, title: str, suptitle: str, gaps: bool):
        handles = [Line2D([], [], color=colour[label], marker="o", ms=4, label=str(label)) for label in labels]
        if gaps:
            handles.append(Line2D([], [], color="0.3", **{**_GAP_MARK, "clip_on": True}, label="undefined"))
        fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 8), fontsize=8, frameon=False)
        fig.suptitle(suptitle + (f"\n{_GAP_NOTE}" if gaps else ""), fontsize=10)
        top = 1 - (0.9 if gaps else 0.5) / fig.get_figheight()
        fig.tight_layout(rect=(0, 0.5 / fig.get_figheight(), 1, top))  # room for the legend and the suptitle
        out.append((name, title, fig))

    if per_corner:
        combos = sorted(
            {tuple(_hashable(r.get(k)) for k in s["swept"]) for r in ok}, key=lambda c: [_sort_key(v) for v in c]
        )
        for combo in combos[:MAX_COMPARISONS]:  # one figure per combination of the swept keys (a faulted corner, say)
            cases = [r for r in ok if tuple(_hashable(r.get(k)) for k in s["swept"]) == combo]
            out.append(_corner_figure(s, cases, per_corner, colour, combo))
    if not metrics:
        return out
    for key in s["swept"]:
        values = sorted({_hashable(r.get(key)) for r in ok if r.get(key) is not None}, key=_sort_key)
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        pos = {v: (v if numeric else i) for i, v in enumerate(values)}
        fig, axes = figure()
        others = [k for k in s["swept"] if k != key]
        gaps = False
        for ax, m in zip(axes, metrics):
            for j, label in enumerate(labels):
                pts, missing = defaultdict(list), set()
                for r in ok:
                    if r["_label"] == label and r.get(key) is not None:
                        if r.get(m) is not None:
                            pts[_hashable(r[key])].append(r[m])
                        else:
                            missing.add(_hashable(r[key]))
                missing -= set(pts)  # undefined for every case of the line at that value
                # Categories side by side, so that the lines' points do not hide each other.
                shift = 0.0 if numeric else 0.12 * (j - (len(labels) - 1) / 2)
                if pts:
                    xs = sorted(pts, key=_sort_key)
                    stats = [_mean_std(pts[x]) for x in xs]
                    ax.errorbar(
                        [pos[x] + shift for x in xs],
                        [a for a, _ in stats],
                        yerr=[b for _, b in stats],
                        marker="o",
                        ms=3,
                        capsize=2,
                        color=colour[label],
                        ls="-" if numeric else "none",
                    )
                if missing:
                    gaps = True
                    xs = sorted(missing, key=_sort_key)
                    ax.plot([pos[x] + shift for x in xs], [0.0] * len(xs), color=colour[label],
                            transform=ax.get_xaxis_transform(), **_GAP_MARK)  # fmt: skip
            ax.set_title(m, fontsize=9)
            ax.set_xlabel(key, fontsize=8)
            ax.tick_params(labelsize=7)
            if numeric and len(values) > 2 and values[0] > 0 and values[-1] / values[0] >= 100:
                ax.set_xscale("log")
            if not numeric:
                ax.set_xticks(range(len(values)), _short_labels(values), fontsize=7)
                ax.set_xlim(-0.5, len(values) - 0.5)
        note = f" (mean and std over {', '.join(others + s['seed_keys'])})" if others or s["seed_keys"] else ""
        finish(fig, f"vs_{_safe(key)}", f"Metrics against {key}", f"metrics against {key}{note}", gaps)

    if not s["swept"]:
        fig, axes = figure()
        gaps = False
        for ax, m in zip(axes, metrics):
            for i, label in enumerate(labels):
                cases = [r for r in ok if r["_label"] == label]
                vals = [r[m] for r in cases if r.get(m) is not None]
                if vals:
                    mean, std = _mean_std(vals)
                    ax.bar(i, mean, yerr=std, capsize=3, color=colour[label])
                elif cases:
                    gaps = True
                    ax.plot([i], [0.0], color=colour[label], transform=ax.get_xaxis_transform(), **_GAP_MARK)
            ax.set_xticks(range(len(labels)), [str(x) for x in labels], rotation=30, fontsize=7)
            ax.set_xlim(-0.6, len(labels) - 0.4)
            ax.set_title(m, fontsize=9)
            ax.tick_params(labelsize=7)
        finish(fig, "by_controller", "Metrics per controller", "metrics per line (mean and std over the cases)", gaps)
    return out


#: The corners of the half and the full car: the suffixes of their per-corner metrics (``travel_rms_m_fl``).
CORNER_SETS = (CORNERS["full_car"], CORNERS["half_car"])


def corner_metrics(metrics: list[str]) -> dict[str, tuple[tuple[str, str], ...]]:
    """The per-corner metrics among ``metrics`` by their name without the corner: ``{"travel_rms_m": (("fl",
    "travel_rms_m_fl"), ...)}``, read from the names themselves, whatever the metrics are. The batch is of a
    vehicle when some name has every corner of it (``<name>_fl`` ... ``<name>_rr``); then every name ending in one
    of its corners is per corner, with the corners it has (a metric left out as constant leaves a gap)."""
    names = set(metrics)
    for corners in CORNER_SETS:
        heads = {m.rpartition("_")[0] for m in metrics if m.rpartition("_")[2] in corners and m.rpartition("_")[0]}
        if any(all(f"{h}_{c}" in names for c in corners) for h in heads):
            order = [m.rpartition("_")[0] for m in metrics if m.rpartition("_")[0] in heads]
            return {h: tuple((c, f"{h}_{c}") for c in corners if f"{h}_{c}" in names) for h in dict.fromkeys(order)}
    return {}


def _corner_figure(s: dict[str, Any], ok: list[dict], per_corner: dict, colour: dict, combo: tuple = ()):
    """A panel per per-corner metric for the finished cases ``ok`` of one combination ``combo`` of the swept keys:
    the corners along x, a line per line of the batch, each point the mean (and standard deviation over seeds) over
    the line's cases; a cross at the foot where no case defines it."""
    import matplotlib.pyplot as plt

    labels = s["labels"]
    ncols = min(4, len(per_corner))
    nrows = math.ceil(len(per_corner) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.0 * nrows + 0.9), squeeze=False)
    for ax in axes.flat[len(per_corner) :]:
        ax.set_visible(False)
    gaps = False
    for ax, (head, group) in zip(axes.flat, per_corner.items()):
        corners = [c for c, _ in group]
        for j, label in enumerate(labels):
            cases = [r for r in ok if r["_label"] == label]
            shift = 0.12 * (j - (len(labels) - 1) / 2)
            for i, (_, m) in enumerate(group):
                vals = [r[m] for r in cases if r.get(m) is not None]
                if vals:
                    mean, std = _mean_std(vals)
                    ax.errorbar([i + shift], [mean], yerr=[std], marker="o", ms=3, capsize=2, color=colour[label])
                elif cases:
                    gaps = True
                    ax.plot([i + shift], [0.0], color=colour[label], transform=ax.get_xaxis_transform(), **_GAP_MARK)
        ax.set_xticks(range(len(corners)), corners, fontsize=8)
        ax.set_xlim(-0.5, len(corners) - 0.5)
        ax.set_title(f"{head}_<corner>", fontsize=9)
        ax.tick_params(labelsize=7)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=colour[label], marker="o", ms=4, ls="none", label=str(label)) for label in labels]
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 8), fontsize=8, frameon=False)
    where = ", ".join(f"{k} = {_fmt(v)}" for k, v in zip(s["swept"], combo))
    title = "per-corner metrics" + (f" at {where}" if where else "") + ", a point per line and corner"
    title += f": the mean and std over {', '.join(s['seed_keys'])}" if s["seed_keys"] else ""
    fig.suptitle(title + (f"\n{_GAP_NOTE}" if gaps else ""), fontsize=10)
    fig.tight_layout(rect=(0, 0.5 / fig.get_figheight(), 1, 1 - (0.9 if gaps else 0.5) / fig.get_figheight()))
    name = "per_corner" + "".join(f"_{_safe(k)}-{_safe(str(v))}" for k, v in zip(s["swept"], combo))
    return name, "Metrics per corner" + (f" at {where}" if where else ""), fig


#: At most this many combinations of the swept keys get side-by-side figures (each is a few PNGs).
MAX_COMPARISONS = 12


def _module_versions(out_dir: Path, rows: list[dict]) -> list[str]:
    """A section naming the cases of each version (sha256) of a controller module from outside tsfnn (or an FMU)
    when the batch's cases ran with more than one (a ``--resume --accept-changed-module``); else nothing."""
    versions: dict[str, dict[str, list[str]]] = {}  # module -> sha256 -> case ids
    for r in rows:
        try:
            prov = read_json(out_dir / "cases" / f"{r['case_id']}.json").get("provenance") or {}
        except (ConfigError, AttributeError):
            continue
        module, sha = prov.get("controller_module"), prov.get("controller_sha256")
        if module and sha:
            versions.setdefault(module, {}).setdefault(sha, []).append(r["case_id"])
    lines = []
    for module, shas in sorted(versions.items()):
        if len(shas) > 1:
            if not lines:
                lines = ["", "## Controller versions", ""]
            lines += [f"The cases ran with {len(shas)} versions of {markdown.code(module)} (its sha256):", ""]
            body = [[markdown.code(sha[:12]), len(ids), ", ".join(sorted(ids))] for sha, ids in shas.items()]
            lines += markdown.table(["sha256", "cases", "case ids"], body)
            lines.append("")
    return lines


def _kept_section(
    out_dir: Path, rrd: Path | None, kept: list, notes: list[str], max_rate_hz, line_labels: dict[str, str]
) -> list[str]:
    """The comparison recording's link and how to open it, the kept cases by the label of their line in the tables
    and plots (``line_labels``, by case id) with their name in the recording, the cases left out."""
    if not kept and not notes:
        return []
    lines = ["", "## Kept cases and the comparison recording", ""]
    if rrd is not None:
        rate = f", at most {max_rate_hz:g} rows per second of each case" if max_rate_hz is not None else ""
        lines += [
            f"[`{rrd.name}`]({rrd.name}): one rerun recording of the {len(kept)} kept cases{rate}: the cars side by "
            "side over their roads and Figs. 4-7 with every case overlaid in its colour (the colours of the figures "
            f"above). Open it with `tsfnn view {out_dir}` or `rerun {rrd.as_posix()}` on a machine with a screen.",
            "",
        ]
    elif kept:
        lines += ["One case kept its trajectory: no comparison recording (it needs two).", ""]
    if kept:
        body = []
        for c in kept:
            files = [f"[{f.name}](cases/{c.case_id}/{f.name})" for f in sorted((out_dir / c.source).glob("*"))]
            colour = "#{:02x}{:02x}{:02x}".format(*c.color)
            label = line_labels.get(c.case_id, c.label)
            body.append(
                [
                    label,
                    markdown.code(colour),
                    markdown.code(c.case_id),
                    c.label,
                    c.status,
                    markdown.Raw(", ".join(files)),
                ]
            )
        lines += markdown.table(["label", "colour", "case_id", "in the recording", "status", "kept files"], body)
        lines.append("")
    if notes:
        lines += ["Left out of the comparison:", ""] + [f"- {markdown.escape(n)}" for n in notes] + [""]
    return lines


def _comparisons(
    out_dir: Path,
    combos: dict,
    swept: list[str],
    seed_keys: list[str] = (),
    colours: dict[str, tuple[int, int, int]] | None = None,
    trust: bool = False,
) -> list[tuple[str, list[Path]]]:
    """Figs. 6(b), 6(c), 7(b) and ``comparison.png`` (``tsfnn.figures.write_comparison_figures``) for each
    combination of the swept keys whose lines kept their trajectories (``--keep trajectories``, or ``keep`` in the
    sweep file): the first finished case of each line, side by side, its seeds named in the title and the figure,
    each in its colour of the comparison recording (``colours``, by case id). Nothing when no trajectory was kept."""
    colours = colours or {}
    import pyarrow.parquet as pq

    from .comparison import folder_config
    from .figures import write_comparison_figures
    from .road import make_road
    from .sim import Trajectory, fault_label

    out = []
    for combo, by in sorted(combos.items(), key=lambda kv: tuple(_sort_key(v) for v in kv[0]))[:MAX_COMPARISONS]:
        trajs, config, seeds, line_colours = {}, None, {}, {}
        for label, group in sorted(by.items(), key=lambda kv: str(kv[0])):
            for r in _ok(group):
                path = out_dir / "cases" / r["case_id"] / "trajectory.parquet"
                record = out_dir / "cases" / f"{r['case_id']}.json"
                if path.is_file() and record.is_file():
                    cfg = folder_config(read_json(record)["config"], None, (), trust)
                    table = pq.read_table(path)
                    columns = {n: table.column(n).to_numpy() for n in table.column_names}
                    events = sorted(
                        make_road(cfg.road).events() + [(f.time, fault_label(f.factors)) for f in cfg.faults]
                    )
                    trajs[str(label)] = Trajectory(columns=columns, events=events)
                    seeds[str(label)] = ", ".join(f"{k} = {_fmt(r.get(k))}" for k in seed_keys)
                    if r["case_id"] in colours:
                        line_colours[str(label)] = "#{:02x}{:02x}{:02x}".format(*colours[r["case_id"]])
                    config = config or cfg
                    break
        if len(trajs) < 2:
            continue
        name = "compare" + "".join(f"_{_safe(k)}-{_safe(str(v))}" for k, v in zip(swept, combo))
        title = (
            ", ".join(f"{markdown.code(k)} = {markdown.escape(_fmt(v))}" for k, v in zip(swept, combo)) or "all lines"
        )
        shown = ""
        if seed_keys:  # one case of several seeds: say which
            same = len(set(seeds.values())) == 1
            shown = "shown: " + (
                next(iter(seeds.values())) if same else "; ".join(f"{k}: {v}" for k, v in seeds.items())
            )
            title += f" ({markdown.escape(shown)})"
        figures = write_comparison_figures(trajs, config, out_dir / "report" / name, note=shown, colours=line_colours)
        out.append((title, figures))
    return out


def _frequency_section(out_dir: Path, groups: dict, trust: bool = False) -> list[str]:
    """Frequency responses over road displacement of the kept runs on ISO 8608 roads (:mod:`tsfnn.analysis`): the
    first kept case of each row, measured (Welch) in each interval of constant coefficients, with the analytic curve
    of each linear controller; ``report/frequency_response.png`` and its band table. Nothing without such runs."""
    import pyarrow.parquet as pq

    from . import analysis
    from .comparison import folder_config
    from .sim import Trajectory

    cases = []
    for (label, *_), group in groups.items():
        for r in _ok(group):
            path, record = (
                out_dir / "cases" / r["case_id"] / "trajectory.parquet",
                out_dir / "cases" / f"{r['case_id']}.json",
            )
            if not (path.is_file() and record.is_file()):
                continue
            cfg = folder_config(read_json(record)["config"], None, (), trust)
            if cfg.road.type == "iso8608":
                table = pq.read_table(
                    path, columns=["t", "z_s", "z_u", "z_r", "ddz_s", "u", "K_a", "C_a", "K_t", "C_t"]
                )
                cases.append(
                    (str(label), cfg, Trajectory(columns={n: table.column(n).to_numpy() for n in table.column_names}))
                )
            break
    curves, notes = analysis.frequency_curves(cases)
    if not curves:
        return []
    png = out_dir / "report" / "frequency_response.png"
    analysis.frequency_figure(curves, png, title="Road to body acceleration, suspension travel, tire deflection")
    lines = [
        "",
        "## Frequency responses (runs on ISO 8608 roads)",
        "",
        "|ddz_s / z_r| ((m/s^2)/m), |(z_s - z_u) / z_r| and |(z_u - z_r) / z_r| (m/m), 0.1-30 Hz: measured (dots,"
        " Welch H1) in each interval of constant coefficients of the first kept case of each row, its first 2 s left"
        " out; analytic (lines) for each linear controller, designed on the nominal plant and closed on the plant in"
        " force (`tsfnn.analysis.frequency_curves`). A column per plant state.",
        "",
        f"![frequency responses]({png.relative_to(out_dir).as_posix()})",
        "",
        "RMS gain over bands:",
        "",
        *analysis.frequency_table(curves),
    ]
    if notes:
        lines += ["", "Left out:", ""] + [f"- {markdown.escape(n)}" for n in notes]
    return lines + [""]


def _safe(key: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "._-" else "_" for ch in key)
