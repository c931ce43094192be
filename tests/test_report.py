"""Reports that cannot mislead: undefined metrics as marked gaps, constants left out, categories as
categories, one legend, the seed named, a table relative to passive."""

import json
from collections import defaultdict

import matplotlib
import pyarrow.parquet as pq
import pytest

from tsfnn import report
from tsfnn.config import experiment_from_mapping, to_mapping
from tsfnn.runfolder import trajectory_table
from tsfnn.sim import simulate

X0 = [0.02, 0.02, 0.02, 0.02]  # the paper's initial state (m, m/s, m, m/s)

matplotlib.use("Agg")


def summary(rows, swept=(), seed_keys=(), metric_keys=("zs_rms_m", "zs_settle_1mm_s", "duration_s")):
    """What report.summarise returns, for rows given by hand."""
    for i, r in enumerate(rows):
        r.setdefault("status", "ok")
        r.setdefault("wall_s", 1.0)
        r.setdefault("case_id", f"case{i}")
        r["_label"] = r["name"]
    groups = defaultdict(list)
    for r in rows:
        groups[(r["_label"], *(r.get(k) for k in swept))].append(r)
    return {
        "rows": rows,
        "label_key": "name",
        "labels": sorted({r["_label"] for r in rows}),
        "swept": list(swept),
        "seed_keys": list(seed_keys),
        "metric_keys": list(metric_keys),
        "groups": dict(sorted(groups.items())),
    }


def panel(fig, title):
    return next(ax for ax in fig.axes if ax.get_title() == title)


def test_an_undefined_metric_is_a_marked_gap_not_a_bar_at_zero():
    rows = [
        {"name": "passive", "zs_rms_m": 0.02, "zs_settle_1mm_s": 3.1},
        {"name": "tsfnn", "zs_rms_m": 0.03},  # never settled: the key is left out, as in metrics.json
    ]
    [(name, _, fig)] = report.metric_figures(summary(rows))
    assert name == "by_controller"
    ax = panel(fig, "zs_settle_1mm_s")
    assert len(ax.patches) == 1  # passive's bar only
    crosses = [line for line in ax.lines if line.get_marker() == "x"]
    assert len(crosses) == 1 and list(crosses[0].get_xdata()) == [1]  # at tsfnn's place
    assert "undefined" in fig._suptitle.get_text()


def test_the_table_cell_of_an_undefined_metric_says_so():
    assert report._cell([{"zs_rms_m": 1.0}], "zs_settle_1mm_s") == "undefined"
    assert report._cell([{"m": 1.0}, {"m": 3.0}, {}], "m") == "2 ± 1.4 (2 of 3)"


def test_constant_metrics_are_found_and_left_out_of_the_plots(tmp_path, monkeypatch):
    rows = [{"name": n, "zs_rms_m": v, "duration_s": 20.0} for n, v in (("passive", 0.02), ("tsfnn", 0.03))]
    assert report.constant_metrics(rows, ["zs_rms_m", "duration_s"]) == {"duration_s": 20.0}
    s = summary(rows, metric_keys=("zs_rms_m", "duration_s"))
    monkeypatch.setattr(report, "summarise", lambda out_dir: s)
    text = report.write_report(tmp_path).read_text()
    assert "`duration_s` = 20" in text and "### duration_s" not in text and "### zs_rms_m" in text


def test_a_category_axis_one_legend_and_a_table_relative_to_passive():
    rows = [
        {"name": name, "road.road_class": c, "zs_rms_m": base * k, "zs_settle_1mm_s": 1.0}
        for name, k in (("passive", 1.0), ("skyhook", 0.5), ("lqr", 0.25))
        for c, base in (("A", 0.01), ("B", 0.02), ("C", 0.04))
    ]
    rows[0]["zs_settle_1mm_s"] = 2.0  # not constant
    s = summary(rows, swept=("road.road_class",))
    [(name, _, fig)] = report.metric_figures(s)
    assert name == "vs_road.road_class"
    assert len(fig.legends) == 1 and all(ax.get_legend() is None for ax in fig.axes)
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["lqr", "passive", "skyhook"]
    ax = panel(fig, "zs_rms_m")
    assert [t.get_text() for t in ax.get_xticklabels()] == ["A", "B", "C"]
    assert all(line.get_linestyle() == "None" for line in ax.lines)  # points, not a line through the classes
    relative = {(r[0], r[1]): r[2] for r in report.relative_rows(s, ["zs_rms_m"])}
    assert relative == {(n, c): v for n, v in (("lqr", "0.25"), ("skyhook", "0.5")) for c in "ABC"}


def test_the_side_by_side_figures_name_the_seed_they_show(tmp_path):
    rows = {}
    for name in ("passive", "skyhook"):
        cfg = experiment_from_mapping({"sim": {"duration": 0.05, "initial_state": X0}, "controller": {"type": name}})
        case = f"case_{name}"
        (tmp_path / "cases" / case).mkdir(parents=True)
        pq.write_table(trajectory_table(simulate(cfg), cfg), tmp_path / "cases" / case / "trajectory.parquet")
        (tmp_path / "cases" / f"{case}.json").write_text(json.dumps({"config": to_mapping(cfg)}))
        rows[name] = [{"case_id": case, "status": "ok", "road.seed": 7, "sim.seed": 2}]
    [(title, paths)] = report._comparisons(tmp_path, {(): rows}, [], ["road.seed", "sim.seed"])
    assert "road.seed = 7, sim.seed = 2" in title
    assert any(p.name == "comparison.png" for p in paths)


@pytest.mark.parametrize("swept", [(), ("plant.m_s",)])
def test_plots_of_a_run_where_every_case_lacks_a_metric_still_draw(swept):
    rows = [{"name": n, "plant.m_s": m, "zs_rms_m": m / 1e4} for n in ("a", "b") for m in (300.0, 400.0)]
    figures = report.metric_figures(summary(rows, swept=swept))
    assert len(figures) == 1 and [ax.get_title() for ax in figures[0][2].axes if ax.get_visible()] == ["zs_rms_m"]


def test_per_corner_metrics_get_a_figure_of_their_own():
    """Metrics named ``<name>_<corner>`` for every corner of a full car (whatever the names): one panel per name,
    the corners along x, a point per line at the mean of its cases; the other metrics plotted as before."""
    corners = ("fl", "fr", "rl", "rr")
    rows = []
    for i, (name, k) in enumerate((("passive", 1.0), ("passive", 3.0), ("lqr", 0.5))):
        r = {"name": name, "seat_av_mps2": 0.1 * k}
        for j, c in enumerate(corners):
            r[f"travel_peak_m_{c}"] = k * (j + 1)
            if name == "passive":
                r[f"liftoff_time_s_{c}"] = 0.01 * j
        rows.append(r)
    metrics = ["seat_av_mps2"] + [f"{m}_{c}" for m in ("travel_peak_m", "liftoff_time_s") for c in corners]
    assert set(report.corner_metrics(metrics)) == {"travel_peak_m", "liftoff_time_s"}
    assert report.corner_metrics(["travel_peak_m_fl", "travel_peak_m_fr"]) == {}  # no name has every corner
    # A vehicle's batch (some name has every corner): a name with a corner left out (a constant) is still per corner.
    assert report.corner_metrics(metrics[:-1] + ["u_peak_N_fl"])["liftoff_time_s"] == (
        ("fl", "liftoff_time_s_fl"),
        ("fr", "liftoff_time_s_fr"),
        ("rl", "liftoff_time_s_rl"),
    )
    assert report.corner_metrics(metrics[:-1] + ["u_peak_N_fl"])["u_peak_N"] == (("fl", "u_peak_N_fl"),)
    figures = {name: fig for name, _, fig in report.metric_figures(summary(rows, metric_keys=metrics))}
    assert set(figures) == {"by_controller", "per_corner"}
    assert [ax.get_title() for ax in figures["by_controller"].axes if ax.get_visible()] == ["seat_av_mps2"]
    ax = panel(figures["per_corner"], "travel_peak_m_<corner>")
    assert [t.get_text() for t in ax.get_xticklabels()] == list(corners)
    points = sorted(
        (round(float(line.get_xdata()[0])), float(line.get_ydata()[0])) for line in ax.lines if line.get_marker() == "o"
    )
    # passive (mean of k = 1 and 3: 2 (j + 1)) and lqr (0.5 (j + 1)) at each corner j
    assert points == sorted([(j, 2.0 * (j + 1)) for j in range(4)] + [(j, 0.5 * (j + 1)) for j in range(4)])
    lift = panel(figures["per_corner"], "liftoff_time_s_<corner>")
    assert len([line for line in lift.lines if line.get_marker() == "x"]) == 4  # lqr never defines it


def test_per_corner_figures_one_per_swept_value():
    """Swept over the faulted corner: a per-corner figure for each value, each from that value's cases only."""
    rows = []
    for corner in ("fl", "rr"):
        for name in ("passive", "lqr"):
            r = {"name": name, "faults.0.corner": corner, "seat_av_mps2": 0.1}
            for c in ("fl", "fr", "rl", "rr"):
                r[f"fz_dev_peak_N_{c}"] = 1000.0 if c == corner else 10.0
            rows.append(r)
    metrics = ["seat_av_mps2"] + [f"fz_dev_peak_N_{c}" for c in ("fl", "fr", "rl", "rr")]
    s = summary(rows, swept=("faults.0.corner",), metric_keys=metrics)
    figures = {name: fig for name, _, fig in report.metric_figures(s)}
    assert {"per_corner_faults.0.corner-fl", "per_corner_faults.0.corner-rr", "vs_faults.0.corner"} == set(figures)
    for corner, at in (("fl", 0), ("rr", 3)):
        ax = panel(figures[f"per_corner_faults.0.corner-{corner}"], "fz_dev_peak_N_<corner>")
        peaks = {round(float(line.get_xdata()[0])) for line in ax.lines if line.get_ydata()[0] == 1000.0}
        assert peaks == {at}  # the faulted corner's load, from this value's cases only


def test_after_fault_metrics_of_a_vehicle_are_per_corner_with_their_unit():
    """A faulted full car's metrics (the linear model, exact per step): the after-fault windows group by corner in
    the report, under their name without the corner, and keep their unit in results.parquet."""
    from vehicle_stub import linear_vehicle_run

    from tsfnn.batch.results import metric_unit
    from tsfnn.metrics import compute_metrics

    cfg, traj = linear_vehicle_run("full_car", duration=1.5, fault_corner="fl", fault_time=1.0)
    names = list(compute_metrics(traj, cfg))
    groups = report.corner_metrics(names)
    for head, unit in (("travel_after_fault_peak_m", "m"), ("fz_dev_after_fault_rms_N", "N")):
        assert groups[head] == tuple((c, f"{head}_{c}") for c in ("fl", "fr", "rl", "rr"))
        assert metric_unit(f"{head}_fl") == unit
