"""The paper's figures, from a finished :class:`tsfnn.sim.Trajectory`, as PNG files.

=====================================================  =======================================================
file                                                   content (the paper's figure)
=====================================================  =======================================================
``fig4_body_displacement.png``                         z_s and r_1 (Fig. 4), inset zoomed around 10 s
``fig5_wheel_displacement.png``                        z_u and r_3 (Fig. 5), inset zoomed around 10 s
``fig6a_normal_force.png``                             F_z of eq. (2) (Fig. 6(a)), inset zoomed around 18 s
``fig7a_control_force.png``                            u applied, u_cmd before saturation, +-u_max (Fig. 7(a))
``identification.png``                                 ||sum_i w_i A_i - A||_F against eq. (4) (T-S FNN runs only)
``fig6b_normal_force_backstepping.png``                F_z under the backstepping baseline (Fig. 6(b))
``fig6c_normal_force_backstepping_zoom.png``           the same after 10 s (Fig. 6(c))
``fig7b_control_force_backstepping.png``               u under the backstepping baseline (Fig. 7(b))
``comparison.png``                                     z_s, z_u, F_z, u for every controller, side by side
=====================================================  =======================================================

A half or full car (``[vehicle] type``) gets the same four file names with a panel per corner (the full car 2 x 2,
front above rear, left beside right; the half car front above rear), each panel titled by its corner and, when its
coefficients change, "faulted at T s"; ``body_motion.png`` holds heave z, pitch theta and roll phi. Every title
names the vehicle, the controller and the faults with their corners. Fig. 6(a)'s reference is the corner's static
load (:func:`tsfnn.vehicle_interface.static_tire_loads_N`: (m_s / 2) g b / (a + b) + m_us g at a front wheel of
either car, a in place of b at the rear). The comparison of vehicles is ``comparison.png`` alone (rows heave,
pitch, roll, travel, tire load and force, every corner overlaid); Figs. 6(b)-7(b) are the quarter car's.

Events of the run (faults, road features) are dotted vertical lines numbered at the top of each plot and listed
under it. Zoom windows follow the paper (9.5-12 s around the fault, 17-19 s for "around 18 s"); a run that does
not reach them zooms on the corresponding part of what it has (the middle, the end), so a short run gets a
non-empty inset. Matplotlib is used through :class:`matplotlib.figure.Figure` and the Agg canvas directly: no
pyplot, no global backend, no display. Every PNG is written atomically.

Speed (``python benchmarks/figures.py``, 40,000-row runs, CPU s, best of 3, load average 2.7 -> 2.2): a figure is
laid out once and drawn once (``Figure.savefig`` with a layout engine draws twice), and a line with more than 4 rows
a pixel column is drawn as its M4 envelope on its axes' columns (:func:`envelope`: every column's first, last,
lowest and highest row, so each peak stays exactly): the full car's figures draw 48,214 points instead of 1,176,260
and take 8.3 s instead of 9.6 s; the quarter car's paper run 3.1 s instead of 3.4 s (27,013 points instead of
474,069); the full car 2.65x the quarter car (2.85x before). Of the 1.3 s, the envelopes are 0.3 s (8.06 s against
8.35 s without them, best of 4, load 2.6) and the one draw the rest: the points never were what costs (the same
figures with two points a line take as long, and so does the vehicles' ``comparison.png`` of 8 controllers, 48 axes,
4,800,288 points drawn as 112,583). A CPU profile (perf, cpu-clock samples) of the full car's figures puts 66 % in
the Python interpreter and 10 % in numpy's small-array calls, i.e. Matplotlib's work per artist for 35 axes (16
panels, their 16 insets, the body's 3) and about 600 ticks, of which the constrained layout is about 30 % (the same
figures without a layout engine: 5.2 s against 7.5 s); text shaping (ft2font) 5 %, PNG compression 3 %, Agg's
rasterising 1.5 %. Leaving the insets, legends, spines and event numbers out of the layout saves at most 13 % and
moves panels where an inset's tick labels reach past its axes: not done. On this shared machine CPU times scatter by
20 % and more (a rerun at load 3.0 -> 2.6 gave the full car 13.6 s against 12.4 s for the plain writer, 14.1 s
against 16.1 s wall); the count of Python function calls (cProfile) does not: the full car's figures 5,823,494
against 7,062,518, the quarter car's 1,926,364 against 2,336,629 (18 % fewer either way).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib import image as mpl_image
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .config import CORNER_WORDS, CORNERS
from .io import atomic_path
from .linear_model import A_HAT_SIGNALS, identification_error, state_matrix
from .vehicle_interface import CORNER_COLOURS, static_tire_loads_N, vehicle_type

__all__ = [
    "write_run_figures",
    "write_comparison_figures",
    "vehicle_figures",
    "zoom_window",
    "envelope",
]

_DPI = 110
_RED = "#d62728"  # the paper's actual trajectories are red
_BLUE = "#1f77b4"  # and the references blue
_CONTROLLER_COLOURS = {
    "tsfnn": "#d62728",
    "passive": "#7f7f7f",
    "skyhook": "#2ca02c",
    "lqr": "#1f77b4",
    "backstepping": "#9467bd",
    "constant": "#8c564b",
}


# --------------------------------------------------------------------------------------------- helpers


def zoom_window(
    t: np.ndarray, centre: float, before: float, after: float, fallback: float
) -> tuple[float, float] | None:
    """Zoom interval (s) around ``centre`` spanning [centre - before, centre + after], fitted into the run.

    When the run does not reach ``centre`` the window moves to the fraction ``fallback`` (0..1) of the run; when
    the run is shorter than twice the window, the window shrinks to half the run. None when fewer than 3 samples
    would be inside (nothing to zoom on).
    """
    if len(t) < 3:
        return None
    t0, t1 = float(t[0]), float(t[-1])
    span = t1 - t0
    if span <= 0:
        return None
    if not (t0 < centre < t1):
        centre = t0 + fallback * span
    width = before + after
    if width > 0.5 * span:
        scale = 0.5 * span / width
        before, after = before * scale, after * scale
    lo, hi = centre - before, centre + after
    if lo < t0:
        lo, hi = t0, t0 + (hi - lo)
    if hi > t1:
        lo, hi = max(t0, t1 - (hi - lo)), t1
    if np.count_nonzero((t >= lo) & (t <= hi)) < 3:
        return None
    return lo, hi


def _limits(y: np.ndarray, min_span: float) -> tuple[float, float]:
    """y-limits around finite ``y`` with a 10% margin and at least ``min_span``."""
    y = y[np.isfinite(y)]
    if y.size == 0:
        return -min_span / 2, min_span / 2
    lo, hi = float(np.min(y)), float(np.max(y))
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    half = max(half * 1.1, 0.5 * min_span)
    return mid - half, mid + half


def _new_figure(width: float = 9.0, height: float = 5.2) -> Figure:
    fig = Figure(figsize=(width, height), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def envelope(column: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The rows of a line that its drawing needs: the M4 aggregation (Jugel et al., "M4: A Visualization-Oriented
    Time Series Data Aggregation", VLDB 2014). ``column`` is each row's pixel column (integers, in the order of the
    rows, non-decreasing); each column keeps its first, last, lowest and highest row. Drawn in order, these rows
    cover in every column the same span as all the rows (the segments between columns are the line's own), so the
    line's peaks are kept exactly. Returns the indices of the rows kept, ascending."""
    column, y = np.asarray(column), np.asarray(y)
    n = y.size
    starts = np.flatnonzero(np.diff(column, prepend=column[:1] - 1))
    counts = np.diff(np.append(starts, n))
    bucket = np.repeat(np.arange(starts.size), counts)

    def first(mask):  # the first row of each column where mask holds (every column has one)
        rows = np.flatnonzero(mask)
        return rows[np.unique(bucket[rows], return_index=True)[1]]

    lowest = first(y == np.repeat(np.minimum.reduceat(y, starts), counts))
    highest = first(y == np.repeat(np.maximum.reduceat(y, starts), counts))
    return np.unique(np.concatenate([starts, starts + counts - 1, lowest, highest]))


def _draw_envelopes(fig: Figure) -> None:
    """Replace the data of each line of ``fig`` that has more than 4 rows a pixel column by its :func:`envelope`
    on the columns of its axes (after the layout: the positions are final). A line whose x goes back or whose
    data is not finite everywhere (a NaN gap must stay where it is) is drawn whole. Called at saving, once
    everything that reads the lines' data (limits, the emptiest corner) has read all of it."""
    renderer = fig.canvas.get_renderer()
    axes = list(fig.axes)
    while axes:
        ax = axes.pop()
        axes.extend(ax.child_axes)
        locator = ax.get_axes_locator()
        if locator is not None:  # an inset: placed on its parent, which the layout has just moved (as draw does)
            ax.apply_aspect(locator(ax, renderer))
        for line in ax.get_lines():
            x, y = np.asarray(line.get_xdata(orig=True)), np.asarray(line.get_ydata(orig=True))
            if x.ndim != 1 or x.size != y.size or x.size < 8 or not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
                continue
            px = ax.get_xaxis_transform().transform(np.column_stack([x, np.zeros_like(x)]))[:, 0]
            column = np.floor(px).astype(np.int64)
            if np.any(np.diff(column) < 0) or x.size <= 4 * (column[-1] - column[0] + 1):
                continue
            keep = envelope(column, y)
            line.set_data(x[keep], y[keep])


def _save(fig: Figure, path: Path) -> Path:
    """Lay ``fig`` out (its constrained layout, once), draw it once on its Agg canvas and write the PNG.

    ``Figure.savefig`` with a layout engine draws the figure twice (a layout pass, then the drawing); the canvas's
    buffer written with ``matplotlib.image.imsave``, as ``FigureCanvasAgg.print_png`` does, is the same file from
    one draw. Between the layout and the drawing, long lines are cut to their envelopes on the pixel columns of
    their axes (:func:`_draw_envelopes`)."""
    engine = fig.get_layout_engine()
    if engine is not None and fig.axes:  # as Figure.draw runs it
        engine.execute(fig)
    fig.set_layout_engine("none")
    _draw_envelopes(fig)
    fig.canvas.draw()
    with atomic_path(path) as tmp:
        mpl_image.imsave(tmp, fig.canvas.buffer_rgba(), format="png", origin="upper", dpi=fig.dpi)
    return path


def _events_in(events: Sequence[tuple[float, str]], t: np.ndarray) -> list[tuple[float, str]]:
    if len(t) == 0:
        return []
    return [(float(te), label) for te, label in events if t[0] <= te <= t[-1]]


def _mark_events(ax, events: list[tuple[float, str]], numbers: bool = True) -> None:
    """Dotted lines at the events; their numbers at the top of the axes, pushed right so that they do not overlap."""
    if not events:
        return
    lo, hi = ax.get_xlim()
    fig = ax.get_figure()
    # Points per second along x, from the axes' share of the figure (good enough before the final layout).
    width_pt = fig.get_figwidth() * 72.0 * ax.get_position().width
    pt_per_s = width_pt / max(hi - lo, 1e-12)
    next_free = -np.inf  # points from the left of the axes
    for i, (te, label) in enumerate(events, start=1):
        fault = label.startswith("fault")
        colour = "#c0392b" if fault else "#555555"
        ax.axvline(te, color=colour, ls=":", lw=1.0, zorder=1)
        if numbers:
            at = (te - lo) * pt_per_s + 2.0
            shift = max(0.0, next_free - at)
            next_free = at + shift + 7.0 * len(str(i)) + 2.0
            ax.annotate(
                str(i),
                xy=(te, 1.0),
                xycoords=("data", "axes fraction"),
                xytext=(2.0 + shift, -10),
                textcoords="offset points",
                fontsize=8,
                color=colour,
            )


def _event_caption(fig: Figure, events: list[tuple[float, str]]) -> None:
    """List the numbered events under the axes (the layout leaves a strip for it)."""
    if events:
        text = "events: " + ";  ".join(f"{i}: {label} at {te:g} s" for i, (te, label) in enumerate(events, start=1))
        fig.get_layout_engine().set(rect=(0.0, 0.045, 1.0, 0.955))
        fig.text(0.01, 0.008, text, fontsize=7.5, color="#333333", ha="left", va="bottom", wrap=True)


def _driven(config):
    """The plant of the car driven: ``config.truth_plant`` ([plant] with a [mismatch]'s masses) when the
    configuration has one, else ``config.plant``; its static tire load and A are what the run's data follow."""
    return getattr(config, "truth_plant", None) or config.plant


def _controller_name(config) -> str:
    return getattr(config.controller, "TYPE", type(config.controller).__name__)


def _reference(traj, name: str) -> np.ndarray:
    """The controller's reference signal ``name`` (r_1, r_3) when it records one, else the paper's r = 0."""
    sig = traj.signals.get(name)
    return sig if sig is not None else np.zeros(len(traj))


_INSET_CORNERS = (
    (0.62, 0.56, 0.36, 0.38),
    (0.07, 0.56, 0.36, 0.38),
    (0.62, 0.06, 0.36, 0.38),
    (0.07, 0.06, 0.36, 0.38),
)


def _emptiest_corner(ax, boxes=_INSET_CORNERS) -> tuple[float, float, float, float]:
    """The box (axes fractions) that covers the fewest plotted points of ``ax``: where an inset hides least."""
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    fx, fy = [], []
    for line in ax.get_lines():
        x = np.asarray(line.get_xdata(), dtype=float)
        y = np.asarray(line.get_ydata(), dtype=float)
        if x.size != y.size or x.size < 2:  # axhline/axvline carry 2 points in mixed coordinates: skip
            continue
        step = max(1, x.size // 4000)
        fx.append((x[::step] - x0) / (x1 - x0))
        fy.append((y[::step] - y0) / (y1 - y0))
    if not fx:
        return boxes[0]
    fx, fy = np.concatenate(fx), np.concatenate(fy)
    counts = [np.count_nonzero((fx >= bx) & (fx <= bx + bw) & (fy >= by) & (fy <= by + bh)) for bx, by, bw, bh in boxes]
    return boxes[int(np.argmin(counts))]  # ties: the first, upper right


_CORNER_NAMES = ("upper right", "upper left", "lower right", "lower left")  # the order of _INSET_CORNERS


def _legend(ax) -> None:
    """The legend in the emptiest corner that the inset (if any) does not take."""
    used = getattr(ax, "_tsfnn_inset_corner", None)
    boxes = [b for b in _INSET_CORNERS if b != used]
    best = _emptiest_corner(ax, tuple(boxes))
    ax.legend(loc=_CORNER_NAMES[_INSET_CORNERS.index(best)], fontsize=8, framealpha=0.85)


def _inset(ax, t, series, window, *, min_span: float, loc=None, events=()):
    """A zoomed copy of ``series`` [(y, kwargs), ...] over ``window`` as an inset of ``ax`` (in its emptiest corner)."""
    if window is None:
        return None
    lo, hi = window
    sel = (t >= lo) & (t <= hi)
    loc = loc if loc is not None else _emptiest_corner(ax)
    ax._tsfnn_inset_corner = loc
    ins = ax.inset_axes(list(loc))
    ys = []
    for y, kw in series:
        ins.plot(t[sel], y[sel], **kw)
        ys.append(y[sel])
    ins.set_xlim(lo, hi)
    ins.set_ylim(*_limits(np.concatenate(ys), min_span))
    ins.tick_params(labelsize=7)
    ins.ticklabel_format(axis="y", useOffset=False)
    ins.grid(True, alpha=0.3)
    for te, label in events:
        if lo <= te <= hi:
            ins.axvline(te, color="#c0392b" if label.startswith("fault") else "#555555", ls=":", lw=1.0)
    ins.set_title(f"zoom {lo:.4g}-{hi:.4g} s", fontsize=7.5)
    ax.indicate_inset_zoom(ins, edgecolor="#444444", alpha=0.6)
    return ins


def _time_axes(ax, t, ylabel: str) -> None:
    ax.set_xlabel("time t (s)")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if len(t) > 1:
        ax.set_xlim(float(t[0]), float(t[-1]))


def _divergence_note(ax, traj) -> None:
    if traj.divergence is not None:
        ax.text(
            0.01,
            0.02,
            f"diverged at t = {traj.divergence.time_s:.4g} s",
            transform=ax.transAxes,
            fontsize=8,
            color="#c0392b",
            va="bottom",
        )


def _force_plot(ax, traj, u_max: float, colour: str) -> None:
    """u applied, u_cmd light, the +-u_max lines; the view is clipped to 1.3 u_max when u_cmd goes beyond."""
    c = traj.columns
    t = c["t"]
    ax.plot(t, c["u_cmd"], color=colour, alpha=0.3, lw=0.8, label="u_cmd (before saturation)")
    ax.plot(t, c["u"], color=colour, lw=1.0, label="u (applied)")
    ax.axhline(u_max, color="k", ls="--", lw=0.8, label=f"+-u_max = +-{u_max:g} N")
    ax.axhline(-u_max, color="k", ls="--", lw=0.8)
    lo, hi = _limits(np.concatenate([c["u"], c["u_cmd"]]), 1.0)
    if hi > 1.3 * u_max or lo < -1.3 * u_max:
        ax.set_ylim(max(lo, -1.3 * u_max), min(hi, 1.3 * u_max))


def _force_inset(ax, traj, window, colour: str, events) -> None:
    c = traj.columns
    series = [(c["u_cmd"], dict(color=colour, alpha=0.3, lw=0.8)), (c["u"], dict(color=colour, lw=1.0))]
    ins = _inset(ax, c["t"], series, window, min_span=1.0, events=events)
    if ins is not None:
        lo, hi = ins.get_ylim()
        u_max = float(np.max(np.abs(c["u"]))) if len(c["u"]) else 1.0
        ins.set_ylim(max(lo, -1.3 * max(u_max, 1.0)), min(hi, 1.3 * max(u_max, 1.0)))


# --------------------------------------------------------------------------------------------- per run


def write_run_figures(traj, config, out_dir: str | Path) -> list[Path]:
    """Write Figs. 4, 5, 6(a), 7(a) (and ``identification.png`` for a T-S FNN run) into ``out_dir``.

    Returns the paths written. A run with no rows writes nothing.
    """
    out = Path(out_dir)
    c = traj.columns
    t = c["t"]
    if len(t) == 0:
        return []
    out.mkdir(parents=True, exist_ok=True)
    if vehicle_type(config, c) != "quarter_car":
        return [_save(fig, out / fname) for fname, fig in vehicle_figures(traj, config)]
    name = _controller_name(config)
    events = _events_in(traj.events, t)
    w10 = zoom_window(t, 10.0, 0.5, 2.0, fallback=0.5)
    w18 = zoom_window(t, 18.0, 1.0, 1.0, fallback=0.9)
    paths = []

    # Fig. 4: body displacement and its reference.
    for fname, col, ref, title, ylabel in (
        ("fig4_body_displacement.png", "z_s", "r_1", "Fig. 4. z_s, the displacement of the vehicle body", "z_s (m)"),
        ("fig5_wheel_displacement.png", "z_u", "r_3", "Fig. 5. z_u, the displacement of the vehicle wheel", "z_u (m)"),
    ):
        fig = _new_figure()
        ax = fig.add_subplot()
        y, r = c[col], _reference(traj, ref)
        ax.plot(t, y, color=_RED, lw=1.0, label=f"{col} = x_{1 if col == 'z_s' else 3} ({name})")
        ax.plot(t, r, color=_BLUE, lw=1.0, ls="--", label=f"{ref}, the reference")
        if col == "z_u":
            ax.plot(t, c["z_r"], color="#7f7f7f", lw=0.8, alpha=0.7, label="z_r, the road")
        _time_axes(ax, t, ylabel)
        ax.set_ylim(*_limits(np.concatenate([y, r]), 1e-3))
        ax.set_title(title)
        _mark_events(ax, events)
        series = [(y, dict(color=_RED, lw=1.0)), (r, dict(color=_BLUE, lw=1.0, ls="--"))]
        _inset(ax, t, series, w10, min_span=1e-4, events=events)
        _legend(ax)
        _divergence_note(ax, traj)
        _event_caption(fig, events)
        paths.append(_save(fig, out / fname))

    # Fig. 6(a): the normal force, eq. (2).
    static = _static_load(config)
    fig = _new_figure()
    ax = fig.add_subplot()
    ax.plot(t, c["F_z"], color=_RED, lw=0.9, label=f"F_z ({name})")
    ax.axhline(static, color=_BLUE, ls="--", lw=0.8, label=f"static load (m_s + m_us) g = {static:.5g} N")
    _time_axes(ax, t, "F_z (N)")
    ax.set_title("Fig. 6(a). Curves of normal force F_z")
    _mark_events(ax, events)
    _inset(ax, t, [(c["F_z"], dict(color=_RED, lw=1.0))], w18, min_span=1.0, events=events)
    _legend(ax)
    _divergence_note(ax, traj)
    _event_caption(fig, events)
    paths.append(_save(fig, out / "fig6a_normal_force.png"))

    # Fig. 7(a): the control input.
    fig = _new_figure()
    ax = fig.add_subplot()
    _force_plot(ax, traj, config.plant.u_max, _RED)
    _time_axes(ax, t, "force u (N)")
    ax.set_title(f"Fig. 7(a). The control input signal of the active suspension system ({name})")
    _mark_events(ax, events)
    _force_inset(ax, traj, w10, _RED, events)
    _legend(ax)
    _divergence_note(ax, traj)
    _event_caption(fig, events)
    paths.append(_save(fig, out / "fig7a_control_force.png"))

    if all(s in traj.signals for s in A_HAT_SIGNALS):
        paths.append(_identification_figure(traj, config, out / "identification.png", events))
    return paths


def _identification_figure(traj, config, path: Path, events) -> Path:
    c = traj.columns
    t = c["t"]
    p = _driven(config)
    err = identification_error(traj, p)
    # ||A||_F with the coefficients in force, for scale: the fault multiplies it by about 50.
    a_norm = np.array(
        [np.linalg.norm(state_matrix(p.m_s, p.m_us, ka, ca, kt, ct)) for ka, ca, kt, ct in _coefficient_runs(c)]
    )
    a_norm = np.repeat(a_norm, _run_lengths(c))
    fig = _new_figure(height=6.4)
    ax, ax_rel = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    ax.semilogy(t, a_norm, color=_BLUE, lw=2.2, alpha=0.45, label="||A||_F, eq. (4) with the current coefficients")
    ax.semilogy(t, np.maximum(err, 1e-12), color=_RED, lw=1.0, label="||sum_i w_i A_i - A||_F, identification error")
    ax.set_ylabel("Frobenius norm (1/s, 1/s^2 mixed)")
    ax.grid(True, alpha=0.3, which="both")
    ax.set_title("Identification: does the T-S fuzzy-neural model learn A of eq. (4)?")
    _legend(ax)
    rel = err / np.where(a_norm > 0, a_norm, np.nan)
    ax_rel.plot(t, rel, color=_RED, lw=1.0)
    ax_rel.axhline(1.0, color="k", ls="--", lw=0.8)
    ax_rel.set_ylim(0.0, max(1.1, float(np.nanmax(rel)) * 1.05) if np.any(np.isfinite(rel)) else 1.1)
    ax_rel.text(
        0.01, 0.04, "1 = nothing identified (A-hat = 0);  0 = A identified", transform=ax_rel.transAxes, fontsize=8
    )
    _time_axes(ax_rel, t, "relative error (-)")
    if len(t) > 1:
        ax.set_xlim(float(t[0]), float(t[-1]))
    _mark_events(ax, events)
    _mark_events(ax_rel, events, numbers=False)
    _divergence_note(ax, traj)
    _event_caption(fig, events)
    return _save(fig, path)


def _coefficient_runs(c) -> list[tuple[float, float, float, float]]:
    """The distinct consecutive (K_a, C_a, K_t, C_t) of a run (they change only at faults)."""
    coef = np.column_stack([c["K_a"], c["C_a"], c["K_t"], c["C_t"]])
    change = np.flatnonzero(np.any(np.diff(coef, axis=0) != 0, axis=1)) + 1
    starts = np.concatenate([[0], change])
    return [tuple(coef[s]) for s in starts]


def _run_lengths(c) -> np.ndarray:
    coef = np.column_stack([c["K_a"], c["C_a"], c["K_t"], c["C_t"]])
    change = np.flatnonzero(np.any(np.diff(coef, axis=0) != 0, axis=1)) + 1
    bounds = np.concatenate([[0], change, [len(coef)]])
    return np.diff(bounds)


# --------------------------------------------------------------------------------------------- comparison


def write_comparison_figures(
    trajs: dict, config, out_dir: str | Path, note: str = "", colours: dict | None = None
) -> list[Path]:
    """Figs. 6(b), 6(c), 7(b) for ``trajs["backstepping"]`` (when present) and ``comparison.png`` for all.

    ``trajs`` maps a controller name to its trajectory, all of the same scenario ``config`` (its plant gives u_max
    and the static load). ``note`` (which seed is shown, say) is added to the comparison's title. ``colours`` maps a
    name to its colour (the comparison recording's); default a colour per controller.
    """
    colours = {**_CONTROLLER_COLOURS, **(colours or {})}
    out = Path(out_dir)
    trajs = {k: v for k, v in trajs.items() if len(v) > 0}
    if not trajs:
        return []
    out.mkdir(parents=True, exist_ok=True)
    if vehicle_type(config, next(iter(trajs.values())).columns) != "quarter_car":  # 6(b)-7(b): the quarter car's
        return [_vehicle_comparison_figure(trajs, config, out / "comparison.png", colours, note)]
    paths = []
    static = _static_load(config)
    bs = trajs.get("backstepping")
    if bs is not None:
        c = bs.columns
        t = c["t"]
        events = _events_in(bs.events, t)
        colour = colours["backstepping"]

        fig = _new_figure()
        ax = fig.add_subplot()
        ax.plot(t, c["F_z"], color=colour, lw=0.9, label="F_z (backstepping)")
        ax.axhline(static, color=_BLUE, ls="--", lw=0.8, label=f"static load {static:.5g} N")
        _time_axes(ax, t, "F_z (N)")
        ax.set_title("Fig. 6(b). Curves of normal force F_z by using [1] (nonlinear backstepping)")
        _mark_events(ax, events)
        _legend(ax)
        _divergence_note(ax, bs)
        _event_caption(fig, events)
        paths.append(_save(fig, out / "fig6b_normal_force_backstepping.png"))

        # Fig. 6(c): after 10 s (the second half of a run that ends before).
        t_from = 10.0 if t[-1] > 10.0 + 1e-9 else float(t[0] + 0.5 * (t[-1] - t[0]))
        sel = t >= t_from
        if np.count_nonzero(sel) < 3:
            sel = np.ones_like(t, dtype=bool)
        fig = _new_figure()
        ax = fig.add_subplot()
        ax.plot(t[sel], c["F_z"][sel], color=colour, lw=0.9, label="F_z (backstepping)")
        ax.axhline(static, color=_BLUE, ls="--", lw=0.8, label=f"static load {static:.5g} N")
        _time_axes(ax, t[sel], "F_z (N)")
        ax.set_title(f"Fig. 6(c). Curves of normal force F_z by using [1], after {t[sel][0]:.4g} s")
        ev = _events_in(events, t[sel])
        _mark_events(ax, ev)
        # "From 18 s to 20 s, the value of the normal force F_z cannot stay fixed": show that part magnified.
        _inset(
            ax,
            t,
            [(c["F_z"], dict(color=colour, lw=1.0))],
            zoom_window(t[sel], 19.0, 1.0, 1.0, fallback=0.9),
            min_span=1.0,
            events=ev,
        )
        _legend(ax)
        _divergence_note(ax, bs)
        _event_caption(fig, ev)
        paths.append(_save(fig, out / "fig6c_normal_force_backstepping_zoom.png"))

        fig = _new_figure()
        ax = fig.add_subplot()
        _force_plot(ax, bs, config.plant.u_max, colour)
        _time_axes(ax, t, "force u (N)")
        ax.set_title("Fig. 7(b). The control input signal of the active suspension system by using [1]")
        _mark_events(ax, events)
        _force_inset(ax, bs, zoom_window(t, 10.0, 0.5, 2.0, fallback=0.5), colour, events)
        _legend(ax)
        _divergence_note(ax, bs)
        _event_caption(fig, events)
        paths.append(_save(fig, out / "fig7b_control_force_backstepping.png"))

    paths.append(_comparison_figure(trajs, config, out / "comparison.png", colours, note))
    return paths


def _comparison_figure(trajs: dict, config, path: Path, colours: dict, note: str = "") -> Path:
    """Rows z_s, z_u, F_z, u; one column per controller; each row on a shared y-axis."""
    names = list(trajs)
    rows = (("z_s", "z_s (m)"), ("z_u", "z_u (m)"), ("F_z", "F_z (N)"), ("u", "u (N)"))
    ncol = len(names)
    fig = _new_figure(width=max(6.0, 3.6 * ncol), height=9.0)
    axes = fig.subplots(len(rows), ncol, sharex="col", sharey="row", squeeze=False)
    u_max = config.plant.u_max
    first_events: list[tuple[float, str]] = []
    for j, name in enumerate(names):
        traj = trajs[name]
        c = traj.columns
        t = c["t"]
        events = _events_in(traj.events, t)
        if len(events) > len(first_events):
            first_events = events
        colour = colours.get(name, "#17becf")
        for i, (col, ylabel) in enumerate(rows):
            ax = axes[i][j]
            if col == "u":
                ax.plot(t, c["u_cmd"], color=colour, alpha=0.3, lw=0.6)
                ax.axhline(u_max, color="k", ls="--", lw=0.6)
                ax.axhline(-u_max, color="k", ls="--", lw=0.6)
            ax.plot(t, c[col], color=colour, lw=0.8)
            if col == "F_z":
                ax.axhline(_static_load(config), color=_BLUE, ls="--", lw=0.6)
            ax.grid(True, alpha=0.3)
            if len(t) > 1:
                ax.set_xlim(float(t[0]), float(t[-1]))
            _mark_events(ax, events, numbers=(i == 0))
            if j == 0:
                ax.set_ylabel(ylabel)
            if i == 0:
                ax.set_title(name + (" (diverged)" if traj.divergence is not None else ""))
            if i == len(rows) - 1:
                ax.set_xlabel("time t (s)")
    # The force row shows +-1.3 u_max at most: commands beyond are clipped in the view (u itself never is).
    lo, hi = axes[3][0].get_ylim()
    axes[3][0].set_ylim(max(lo, -1.3 * u_max), min(hi, 1.3 * u_max))
    title = "Controllers compared: body z_s, wheel z_u, normal force F_z, force u (u_cmd light, +-u_max dashed)"
    fig.suptitle(title + (f"\n{note}" if note else ""))
    _event_caption(fig, first_events)
    return _save(fig, path)


# --------------------------------------------------------------------------------------------- half and full car

#: Each vehicle's panel grid of its corners (config.CORNERS, in column order).
_CORNER_GRID = {"full_car": (2, 2), "half_car": (2, 1)}  # rows, columns: front above rear, left beside right
#: The corners' colours (tsfnn.vehicle_interface.CORNER_COLOURS, the recordings' too) as matplotlib's hex.
_CORNER_COLOURS = {c: "#{:02x}{:02x}{:02x}".format(*rgb) for c, rgb in CORNER_COLOURS.items()}


def _fault_words(config) -> str:
    """The faults of the configuration in words, with their corners: "fault at fl: K_a x50, K_t x50 at 10.05 s"."""
    parts = []
    for f in getattr(config, "faults", ()) or ():
        corner = getattr(f, "corner", "all")
        where = ", ".join(corner) if isinstance(corner, (list, tuple)) else str(corner)
        factors = ", ".join(f"{k} x{v:g}" for k, v in f.factors.items() if v != 1.0) or "no change"
        parts.append(f"fault at {'every corner' if where == 'all' else where}: {factors} at {f.time:g} s")
    return "; ".join(parts) or "no fault"


def _vehicle_controller_words(config) -> str:
    """ "lqr on the whole vehicle" (``design = "vehicle"``) or "skyhook per corner" (tsfnn.controllers.base.PerCorner,
    the default)."""
    whole = getattr(config.controller, "design", "corner") == "vehicle"
    return f"{_controller_name(config)} {'on the whole vehicle' if whole else 'per corner'}"


def _faulted_at(c, corner: str, vehicle) -> float | None:
    """When the corner's coefficients first differ from the configured ones (s), from the data (a fault at t = 0
    included): None when they never do."""
    keys = ("K_a", "C_a", "K_t", "C_t")
    coef = np.column_stack([c[f"{k}_{corner}"] for k in keys])
    nominal = np.array([vehicle.corner_value(k, corner) for k in keys])
    change = np.flatnonzero(np.any(coef != nominal, axis=1))
    return float(c["t"][change[0]]) if change.size else None


def _static_load(config, kind: str = "quarter_car", corner: str = "") -> float | None:
    """The static tire load of ``corner`` (N; :func:`tsfnn.vehicle_interface.static_tire_loads_N`): the quarter car's
    (m_s + m_us) g of the car driven, a half or full car's corner's share; None when the configuration has no
    [vehicle] dimensions."""
    try:
        return static_tire_loads_N(config, kind)[corner]
    except AttributeError:
        return None


def vehicle_figures(traj, config) -> list[tuple[str, Figure]]:
    """(file name, figure) of the half or full car's figures: Figs. 4, 5, 6(a), 7(a) with a panel per corner, and
    ``body_motion.png`` (heave, pitch, roll). Every title names the vehicle, the controller and the faults."""
    kind = vehicle_type(config, traj.columns)
    corners = CORNERS[kind]
    full = kind == "full_car"
    c = traj.columns
    t = c["t"]
    what = f"{kind.replace('_', ' ')}, {_vehicle_controller_words(config)}, {_fault_words(config)}"
    events = _events_in(traj.events, t)
    w10 = zoom_window(t, 10.0, 0.5, 2.0, fallback=0.5)
    w18 = zoom_window(t, 18.0, 1.0, 1.0, fallback=0.9)
    vehicle = getattr(config, "vehicle", None)
    u_max = float(getattr(vehicle, "u_max", 0.0)) or None
    out = []

    def panels(fname: str, title: str, draw) -> None:
        nrows, ncols = _CORNER_GRID[kind]
        fig = _new_figure(width=6.2 * ncols + 1.0, height=3.9 * nrows + 1.0)
        axes = fig.subplots(nrows, ncols, squeeze=False, sharex=True)
        for corner, ax in zip(corners, axes.flat):
            draw(ax, corner)
            _time_axes(ax, t, ax.get_ylabel())
            when = _faulted_at(c, corner, vehicle)
            ax.set_title(
                f"{CORNER_WORDS[corner]} ({corner})" + (f", faulted at {when:g} s" if when is not None else ""),
                color="#c0392b" if when is not None else "black",
                fontsize=10,
            )
            _mark_events(ax, events)
            _legend(ax)
            _divergence_note(ax, traj)
        fig.suptitle(f"{title}\n{what}", fontsize=11)
        _event_caption(fig, events)
        out.append((fname, fig))

    def body(ax, corner):
        y = c[f"z_s_{corner}"]
        ax.plot(t, y, color=_RED, lw=1.0, label=f"z_s_{corner}")
        ax.axhline(0.0, color=_BLUE, lw=1.0, ls="--", label="r_1 = 0, the reference")
        ax.set_ylim(*_limits(y, 1e-3))
        ax.set_ylabel(f"z_s_{corner} (m)")
        _inset(ax, t, [(y, dict(color=_RED, lw=1.0))], w10, min_span=1e-4, events=events)

    def wheel(ax, corner):
        y = c[f"z_u_{corner}"]
        ax.plot(t, c[f"z_r_{corner}"], color="#7f7f7f", lw=0.8, alpha=0.7, label=f"z_r_{corner}, the road")
        ax.plot(t, y, color=_RED, lw=1.0, label=f"z_u_{corner}")
        ax.axhline(0.0, color=_BLUE, lw=1.0, ls="--", label="r_3 = 0, the reference")
        ax.set_ylim(*_limits(np.concatenate([y, c[f"z_r_{corner}"]]), 1e-3))
        ax.set_ylabel(f"z_u_{corner} (m)")
        _inset(ax, t, [(y, dict(color=_RED, lw=1.0))], w10, min_span=1e-4, events=events)

    def load(ax, corner):
        y = c[f"F_z_{corner}"]
        ax.plot(t, y, color=_RED, lw=0.9, label=f"F_z_{corner}")
        static = _static_load(config, kind, corner)
        if static is not None:
            ax.axhline(static, color=_BLUE, ls="--", lw=0.8, label=f"static share {static:.5g} N")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel(f"F_z_{corner} (N)")
        _inset(ax, t, [(y, dict(color=_RED, lw=1.0))], w18, min_span=1.0, events=events)

    def force(ax, corner):
        ax.plot(t, c[f"u_cmd_{corner}"], color=_RED, alpha=0.3, lw=0.8, label="u_cmd (before saturation)")
        ax.plot(t, c[f"u_{corner}"], color=_RED, lw=1.0, label=f"u_{corner} (applied)")
        if u_max is not None:  # as Fig. 7(a) of the quarter car: the view clipped to 1.3 u_max when u_cmd goes beyond
            ax.axhline(u_max, color="k", ls="--", lw=0.8, label=f"+-u_max = +-{u_max:g} N")
            ax.axhline(-u_max, color="k", ls="--", lw=0.8)
            lo, hi = _limits(np.concatenate([c[f"u_{corner}"], c[f"u_cmd_{corner}"]]), 1.0)
            if hi > 1.3 * u_max or lo < -1.3 * u_max:
                ax.set_ylim(max(lo, -1.3 * u_max), min(hi, 1.3 * u_max))
        ax.set_ylabel(f"u_{corner} (N)")
        series = [
            (c[f"u_cmd_{corner}"], dict(color=_RED, alpha=0.3, lw=0.8)),
            (c[f"u_{corner}"], dict(color=_RED, lw=1.0)),
        ]
        ins = _inset(ax, t, series, w10, min_span=1.0, events=events)
        if ins is not None and u_max is not None:
            lo, hi = ins.get_ylim()
            ins.set_ylim(max(lo, -1.3 * u_max), min(hi, 1.3 * u_max))

    panels("fig4_body_displacement.png", "Fig. 4 per corner. z_s, the body above each wheel", body)
    panels("fig5_wheel_displacement.png", "Fig. 5 per corner. z_u, the displacement of each wheel", wheel)
    panels("fig6a_normal_force.png", "Fig. 6(a) per corner. Normal force F_z of each tire, eq. (2)", load)
    panels("fig7a_control_force.png", "Fig. 7(a) per corner. The control input of each actuator", force)

    rows = [("z", "heave z (m)"), ("theta", "pitch theta (rad)")] + ([("phi", "roll phi (rad)")] if full else [])
    fig = _new_figure(height=2.4 * len(rows) + 1.4)
    axes = fig.subplots(len(rows), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (col, label) in zip(axes, rows):
        ax.plot(t, c[col], color=_RED, lw=1.0, label=col)
        ax.axhline(0.0, color=_BLUE, lw=0.8, ls="--")
        _time_axes(ax, t, label)
        ax.set_ylim(*_limits(c[col], 1e-4))
        _mark_events(ax, events, numbers=ax is axes[0])
        _divergence_note(ax, traj)
        if ax is not axes[-1]:
            ax.set_xlabel("")
    fig.suptitle(f"Heave, pitch and roll of the body at its centre of gravity\n{what}", fontsize=11)
    _event_caption(fig, events)
    out.append(("body_motion.png", fig))
    return out


def _vehicle_comparison_figure(trajs: dict, config, path: Path, colours: dict, note: str = "") -> Path:
    """Rows heave, pitch, (roll), travel, tire load and force, every corner overlaid in its colour; a column per
    controller; each row on a shared y-axis."""
    names = list(trajs)
    kind = vehicle_type(config, next(iter(trajs.values())).columns)
    corners = CORNERS[kind]
    full = kind == "full_car"
    rows = [("z", "heave z (m)"), ("theta", "pitch theta (rad)")] + ([("phi", "roll phi (rad)")] if full else [])
    rows += [("travel", "travel z_s - z_u (m)"), ("F_z", "tire load F_z (N)"), ("u", "force u (N)")]
    fig = _new_figure(width=max(6.0, 3.8 * len(names)), height=2.0 * len(rows) + 1.6)
    axes = fig.subplots(len(rows), len(names), sharex="col", sharey="row", squeeze=False)
    first_events: list[tuple[float, str]] = []
    for j, name in enumerate(names):
        traj = trajs[name]
        c = traj.columns
        t = c["t"]
        events = _events_in(traj.events, t)
        if len(events) > len(first_events):
            first_events = events
        for i, (col, ylabel) in enumerate(rows):
            ax = axes[i][j]
            if col in ("z", "theta", "phi"):
                ax.plot(t, c[col], color=colours.get(name, "#17becf"), lw=0.8)
            else:
                for corner in corners:
                    y = c[f"z_s_{corner}"] - c[f"z_u_{corner}"] if col == "travel" else c[f"{col}_{corner}"]
                    ax.plot(t, y, color=_CORNER_COLOURS[corner], lw=0.7, label=corner)
            ax.grid(True, alpha=0.3)
            if len(t) > 1:
                ax.set_xlim(float(t[0]), float(t[-1]))
            _mark_events(ax, events, numbers=(i == 0))
            if j == 0:
                ax.set_ylabel(ylabel)
                if col == "travel":
                    ax.legend(fontsize=7, ncol=len(corners), loc="upper right")
            if i == 0:
                ax.set_title(
                    name + (" (diverged)" if traj.divergence is not None else ""), color=colours.get(name, "black")
                )
            if i == len(rows) - 1:
                ax.set_xlabel("time t (s)")
    title = f"Controllers compared on the {kind.replace('_', ' ')}, {_fault_words(config)}: every corner overlaid"
    fig.suptitle(title + (f"\n{note}" if note else ""), fontsize=10)
    _event_caption(fig, first_events)
    return _save(fig, path)
