"""The figures: the right files, not empty, for short runs too; identification only with the A-hat signals."""

from __future__ import annotations

import numpy as np
import pytest

from tsfnn.config import experiment_from_mapping
from tsfnn.figures import write_comparison_figures, write_run_figures, zoom_window
from tsfnn.linear_model import A_HAT_SIGNALS
from tsfnn.sim import simulate

RUN_FILES = {
    "fig4_body_displacement.png",
    "fig5_wheel_displacement.png",
    "fig6a_normal_force.png",
    "fig7a_control_force.png",
}
MIN_BYTES = 15_000  # a labelled plot with data; an empty axes is about 8 kB at this size


def _scenario(controller: str, duration: float, t_event: float):
    road = {
        "type": "sequence",
        "segments": [
            {"type": "bump", "start": t_event, "height": 0.03, "length": 0.3, "speed": 20.0},
            {"type": "pothole", "start": t_event + 0.5, "height": 0.03, "length": 0.5, "speed": 20.0},
        ],
    }
    cfg = experiment_from_mapping(
        {
            "controller": {"type": controller},
            "sim": {"duration": duration, "initial_state": [0.02, 0.02, 0.02, 0.02]},
            "road": road,
            "faults": [{"time": t_event + 0.05, "K_a_factor": 50.0, "K_t_factor": 50.0}],
        }
    )
    return cfg, simulate(cfg)


@pytest.fixture(scope="module")
def short_runs():
    """2 s runs with the road features and the fault at 1 s: shorter than every paper zoom window."""
    out = {}
    for name in ("passive", "backstepping", "lqr"):
        cfg, traj = _scenario(name, 2.0, 1.0)
        out[name] = traj
    return cfg, out


def _check_png(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path
    assert len(data) > MIN_BYTES, (path, len(data))


def test_run_figures_short_run_without_identification(short_runs, tmp_path):
    cfg, trajs = short_runs
    paths = write_run_figures(trajs["backstepping"], cfg, tmp_path / "figures")
    assert {p.name for p in paths} == RUN_FILES  # no identification.png: backstepping has no A-hat signals
    assert sorted(p.name for p in (tmp_path / "figures").iterdir()) == sorted(RUN_FILES)  # no temporaries left
    for p in paths:
        _check_png(p)


def test_identification_figure_only_with_a_hat_signals(short_runs, tmp_path):
    cfg, trajs = short_runs
    traj = trajs["passive"]
    n = len(traj)
    # An identified model that is right until the fault, then stale: the figure must be drawn from these.
    A0 = np.array([[0, 1, 0, 0], [-49.9, -2.625, 49.9, 2.625], [0, 0, 0, 1], [499.0, 26.25, -4886.5, -63.75]])
    signals = dict(traj.signals)
    for k, name in enumerate(A_HAT_SIGNALS):
        signals[name] = np.full(n, A0.flat[k])
    traj_id = type(traj)(columns=traj.columns, signals=signals, events=traj.events)
    paths = write_run_figures(traj_id, cfg, tmp_path)
    assert {p.name for p in paths} == RUN_FILES | {"identification.png"}
    _check_png(tmp_path / "identification.png")
    # Some but not all of the signals: no figure (and no crash).
    partial = {k: v for k, v in signals.items() if k != A_HAT_SIGNALS[-1]}
    paths = write_run_figures(
        type(traj)(columns=traj.columns, signals=partial, events=traj.events), cfg, tmp_path / "p"
    )
    assert "identification.png" not in {p.name for p in paths}


def test_comparison_figures(short_runs, tmp_path):
    cfg, trajs = short_runs
    paths = write_comparison_figures(trajs, cfg, tmp_path)
    assert {p.name for p in paths} == {
        "fig6b_normal_force_backstepping.png",
        "fig6c_normal_force_backstepping_zoom.png",
        "fig7b_control_force_backstepping.png",
        "comparison.png",
    }
    for p in paths:
        _check_png(p)
    # Without backstepping only the side-by-side figure.
    paths = write_comparison_figures({"passive": trajs["passive"], "lqr": trajs["lqr"]}, cfg, tmp_path / "nb")
    assert [p.name for p in paths] == ["comparison.png"]


def test_empty_and_one_row_runs_do_not_crash(short_runs, tmp_path):
    cfg, trajs = short_runs
    traj = trajs["passive"]
    for rows in (0, 1, 2):
        cut = type(traj)(columns={k: v[:rows] for k, v in traj.columns.items()}, events=traj.events)
        paths = write_run_figures(cut, cfg, tmp_path / f"r{rows}")
        assert len(paths) == (0 if rows == 0 else 4)
        write_comparison_figures({"backstepping": cut}, cfg, tmp_path / f"c{rows}")


def test_zoom_window_adapts_to_the_run():
    t = np.arange(0, 20.0, 0.0005)
    assert zoom_window(t, 10.0, 0.5, 2.0, fallback=0.5) == pytest.approx((9.5, 12.0))
    assert zoom_window(t, 18.0, 1.0, 1.0, fallback=0.9) == pytest.approx((17.0, 19.0))
    short = np.arange(0, 2.0, 0.0005)  # ends before both centres
    for centre, before, after, fallback in ((10.0, 0.5, 2.0, 0.5), (18.0, 1.0, 1.0, 0.9)):
        lo, hi = zoom_window(short, centre, before, after, fallback)
        assert short[0] <= lo < hi <= short[-1]
        assert hi - lo <= 0.5 * (short[-1] - short[0]) + 1e-12
        assert np.count_nonzero((short >= lo) & (short <= hi)) >= 3
    assert zoom_window(short[:2], 10.0, 0.5, 2.0, 0.5) is None


# --------------------------------------------------------------------------------------------- half and full car

VEHICLE_FILES = {
    "fig4_body_displacement.png",
    "fig5_wheel_displacement.png",
    "fig6a_normal_force.png",
    "fig7a_control_force.png",
    "body_motion.png",
}


def _panel_titles(fig):
    return [ax.get_title() for ax in fig.axes if ax.get_title() and not ax.get_title().startswith("zoom")]


@pytest.mark.parametrize(("vehicle", "faulted"), [("full_car", "rl"), ("half_car", "f")])
def test_vehicle_figures_have_a_panel_per_corner(vehicle, faulted):
    from vehicle_stub import CORNERS, linear_vehicle_run

    from tsfnn.figures import vehicle_figures

    cfg, traj = linear_vehicle_run(vehicle, duration=1.5, fault_corner=faulted, fault_time=1.0)
    figures = dict(vehicle_figures(traj, cfg))
    assert set(figures) == VEHICLE_FILES
    corners = CORNERS[vehicle]
    for name, fig in figures.items():
        title = fig.get_suptitle()
        assert vehicle.replace("_", " ") in title and _controller(cfg) in title, (name, title)
        assert f"fault at {faulted}: K_a x50, K_t x50 at 1 s" in title, (name, title)
        if name == "body_motion.png":
            assert len([ax for ax in fig.axes if ax.lines]) == (3 if vehicle == "full_car" else 2)
            continue
        titles = _panel_titles(fig)
        assert len(titles) == len(corners), (name, titles)
        for c, t in zip(corners, titles):
            assert f"({c})" in t and (("faulted at 1 s" in t) == (c == faulted)), (name, t)
        # Each panel draws its own corner's column (not one corner four times).
        col = {"fig4": "z_s", "fig5": "z_u", "fig6": "F_z", "fig7": "u"}[name[:4]]
        panels = [ax for ax in fig.axes if ax.get_title() in titles]
        for c, ax in zip(corners, panels):
            drawn = [ln for ln in ax.lines if ln.get_label().startswith(f"{col}_{c}")]
            assert drawn and np.array_equal(drawn[0].get_ydata(), traj[f"{col}_{c}"]), (name, c)


def test_a_vehicle_fault_at_t_0_is_named_on_its_corners_panel():
    """Faulted from the first row: the coefficients never change in the data, they differ from the configured ones."""
    from vehicle_stub import CORNERS, linear_vehicle_run

    from tsfnn.figures import vehicle_figures

    cfg, traj = linear_vehicle_run("full_car", duration=0.5, fault_corner="fr", fault_time=0.0)
    assert traj["K_a_fr"][0] == 50 * cfg.vehicle.K_a_front
    titles = _panel_titles(dict(vehicle_figures(traj, cfg))["fig4_body_displacement.png"])
    assert [("faulted at 0 s" in t) for t in titles] == [c == "fr" for c in CORNERS["full_car"]], titles


def _controller(cfg):
    return getattr(cfg.controller, "TYPE", type(cfg.controller).__name__)


def test_half_car_figures_are_written(tmp_path):
    from vehicle_stub import linear_vehicle_run

    cfg, traj = linear_vehicle_run("half_car", duration=1.5, fault_corner="r", fault_time=1.0)
    paths = write_run_figures(traj, cfg, tmp_path / "figures")
    assert {p.name for p in paths} == VEHICLE_FILES
    assert sorted(p.name for p in (tmp_path / "figures").iterdir()) == sorted(VEHICLE_FILES)
    for p in paths:
        _check_png(p)
    other = linear_vehicle_run("half_car", duration=1.5, fault_corner="r", fault_time=1.0, c_sky=0.0)[1]
    paths = write_comparison_figures({"skyhook": traj, "passive": other}, cfg, tmp_path / "cmp")
    assert [p.name for p in paths] == ["comparison.png"]  # Figs. 6(b)-7(b) are the quarter car's only
    _check_png(paths[0])


def test_figures_of_a_real_half_car_run():
    pytest.importorskip("tsfnn.vehicles")  # the half and full car
    from tsfnn.figures import vehicle_figures
    from tsfnn.vehicle_interface import static_tire_loads_N

    cfg = experiment_from_mapping(
        {
            "vehicle": {"type": "half_car"},
            "sim": {"duration": 0.6, "initial_state": [0.0] * 8},
            "controller": {"type": "skyhook"},
            "road": {"type": "bump", "start": 0.1, "height": 0.03},
            "faults": [{"time": 0.3, "K_a_factor": 50.0, "corner": "f"}],
        }
    )
    traj = simulate(cfg)
    for c in ("f", "r"):  # at rest on a flat road: the tire carries its static share exactly
        assert traj[f"F_z_{c}"][0] == pytest.approx(static_tire_loads_N(cfg)[c], rel=1e-9)
    figures = dict(vehicle_figures(traj, cfg))
    assert set(figures) == VEHICLE_FILES
    title = figures["fig4_body_displacement.png"].get_suptitle()
    assert "half car, skyhook per corner, fault at f: K_a x50 at 0.3 s" in title
    assert [t for t in _panel_titles(figures["fig6a_normal_force.png"])] == ["front (f), faulted at 0.3 s", "rear (r)"]


def test_envelope_keeps_every_column_extreme_and_the_ends():
    from tsfnn.figures import envelope

    rng = np.random.default_rng(3)
    n = 40_001  # a 20 s run at 0.5 ms on 841 pixel columns
    t = np.arange(n) * 5e-4
    column = np.floor(t / t[-1] * 840.999).astype(int)
    y = np.sin(2 * np.pi * 1.7 * t) + 0.3 * rng.standard_normal(n)
    y[12_345] = 9.0  # a one-row spike: the envelope keeps it, a stride would drop it
    keep = envelope(column, y)
    assert np.all(np.diff(keep) > 0) and 841 * 2 < keep.size <= 841 * 4
    assert y[keep].max() == 9.0 and y[keep].min() == y.min()
    assert keep[0] == 0 and keep[-1] == n - 1
    kept = set(keep.tolist())
    for c in range(841):  # every column keeps its first, last, lowest and highest row
        rows = np.flatnonzero(column == c)
        assert {rows[0], rows[-1], rows[np.argmin(y[rows])], rows[np.argmax(y[rows])]} <= kept
    # Ties keep one row each, and a column of one row keeps it.
    assert envelope(np.array([0, 0, 0, 1, 2, 2]), np.array([1.0, 1.0, 1.0, 5.0, 2.0, 2.0])).tolist() == [0, 2, 3, 4, 5]


def test_envelope_draws_every_column_span_and_nothing_else():
    """A dense line (48 rows a pixel column) drawn from its envelope on the axes' pixel columns inks, in every
    column, the rows between the column's lowest and highest value, and nothing that the line drawn whole does
    not ink (within a pixel)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from scipy.ndimage import binary_dilation

    from tsfnn.figures import envelope

    rng = np.random.default_rng(5)
    t = np.arange(40_000) * 5e-4
    y = np.cumsum(rng.standard_normal(t.size)) * 1e-3 + 0.02 * np.sin(2 * np.pi * 11.0 * t)

    def ink(x, v):
        fig = Figure(figsize=(9.0, 5.2), dpi=110)
        FigureCanvasAgg(fig)
        ax = fig.add_axes((0.1, 0.1, 0.85, 0.85))
        ax.plot(x, v, color="k", lw=1.0)
        ax.set_xlim(t[0], t[-1])
        ax.set_ylim(y.min(), y.max())
        ax.set_axis_off()
        fig.canvas.draw()
        return ax, np.asarray(fig.canvas.buffer_rgba())[:, :, 0] < 128  # the dark pixels, row 0 at the top

    ax, whole = ink(t, y)
    px = ax.transData.transform(np.column_stack([t, y]))
    column = np.floor(px[:, 0]).astype(int)
    keep = envelope(column, y)
    assert keep.size < t.size / 10
    env = ink(t[keep], y[keep])[1]
    height = whole.shape[0]
    cols = np.unique(column)[1:-1]
    top, bottom = np.full(whole.shape[1], np.inf), np.full(whole.shape[1], -np.inf)
    np.minimum.at(top, column, height - px[:, 1])
    np.maximum.at(bottom, column, height - px[:, 1])
    rows = np.arange(height)[:, None]
    inked_top = np.where(env, rows, 10**6).min(axis=0)
    inked_bottom = np.where(env, rows, -1).max(axis=0)
    assert np.all(inked_top[cols] <= np.ceil(top[cols]) + 1) and np.all(
        inked_bottom[cols] >= np.floor(bottom[cols]) - 1
    )
    assert not np.any(env & ~binary_dilation(whole))


def test_saved_vehicle_figures_draw_envelopes_that_keep_each_line_peak(tmp_path):
    """A real full-car run longer than the figure is wide: each saved panel's lines hold fewer rows than the run,
    and the same peaks exactly."""
    from tsfnn.figures import _save, vehicle_figures

    cfg = experiment_from_mapping(
        {
            "vehicle": {"type": "full_car"},
            "sim": {"duration": 2.5, "dt": 0.0005, "initial_state": [0.02] + [0.0] * 13},
            "controller": {"type": "passive"},
            "road": {"type": "bump", "start": 1.0, "height": 0.03, "track": "left"},
            "faults": [{"time": 1.05, "K_a_factor": 50.0, "K_t_factor": 50.0, "corner": "fl"}],
        }
    )
    traj = simulate(cfg)
    n = len(traj)
    fig = dict(vehicle_figures(traj, cfg))["fig6a_normal_force.png"]
    panels = [ax for ax in fig.axes if ax.get_title()]
    assert len(panels) == 4
    lines = [line for ax in panels for a in (ax, *ax.child_axes) for line in a.lines if len(line.get_xdata()) > 2]
    assert len(lines) == 8  # F_z of each panel and of its inset (the window around 18 s: the run's end here)
    before = [line.get_ydata().copy() for line in lines]
    _save(fig, tmp_path / "fig6a.png")
    _check_png(tmp_path / "fig6a.png")
    for line, whole in zip(lines, before):
        drawn = line.get_ydata()
        assert drawn.size < whole.size / 2 and whole.size >= n / 3
        assert (drawn.max(), drawn.min(), drawn[0], drawn[-1]) == (whole.max(), whole.min(), whole[0], whole[-1])
