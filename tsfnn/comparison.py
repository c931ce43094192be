"""One rerun recording in which several runs are seen together: the cars side by side, their signals overlaid.

rerun's viewer shows one recording at a time, so a comparison cannot be several recordings: it is one recording
(one application id, one recording id) in which each case has its own entity subtree::

    /cases/<case_id>/world/...        the run recording's 3D scene (tsfnn.recording), the car offset across the lane
    /cases/<case_id>/signals/<col>    every trajectory column, full rate (or at most --max-rate HZ)
    /cases/<case_id>/internals/...    the controller's internals, when the case has them
    /cases/<case_id>/events, markers/, reference/, run/config   as in the run recording
    /cases/<case_id>/label            TextDocument: the case's label, its case id and where it came from
    /cases/<case_id>/world/chassis/label   Points3D above the chassis with the label (the 3D view's name tag)
    /events                           TextLog: every event once (faults WARN, road features INFO, divergences ERROR)
    /markers/<plot>/{fault,road}      the events once on each figure plot, at the reference level of the plot

Each case's subtree is written by :func:`tsfnn.recording.log_run`, the step that writes a run recording, under the
prefix ``/cases/<case_id>``; only the series names (led by the label) and colours (one per case) differ.

The label of a case says in words what differs between the cases compared (:func:`tsfnn.case_labels.case_labels`):
"skyhook, ISO C, seed 3". Its colour (:func:`case_colours`) is the same in every view of the comparison and in the
report's side-by-side figures.
"""

from __future__ import annotations

import colorsys
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .case_labels import case_labels, config_hash
from .config import ConfigError
from .configtools import read_toml
from .io import atomic_path, read_json, read_or_refuse

__all__ = [
    "CaseRun",
    "COMPARISON_FILE",
    "batch_cases",
    "folder_config",
    "run_folder_cases",
    "write_comparison",
    "write_batch_comparison",
    "build_comparison_blueprint",
    "case_colours",
    "downsample",
    "LANE_SPACING_M",
]

#: The comparison recording of a batch folder, written by ``tsfnn report DIR``.
COMPARISON_FILE = "comparison.rrd"
#: Distance between neighbouring cars across the lane (y) in the 3D view, m (the road strip is 0.5 m wide).
LANE_SPACING_M = 1.0
#: The same for half and full cars: wider than the widest car (1.5 m track) with a lane's gap, m.
VEHICLE_LANE_SPACING_M = 3.0


def _lane_spacing(cases) -> float:
    from .vehicle_interface import vehicle_type

    return VEHICLE_LANE_SPACING_M if any(vehicle_type(c.config) != "quarter_car" for c in cases) else LANE_SPACING_M


def _corners_compared(cases) -> tuple[str, ...]:
    """The corners of the first half or full car among the cases; () when they are all quarter cars."""
    from .recording import corner_names

    return next((corner_names(c.config) for c in cases if corner_names(c.config)), ())


@dataclass
class CaseRun:
    """One run to compare: its id, label, resolved configuration and trajectory (signals, events included)."""

    case_id: str
    label: str
    config: Any  # tsfnn.config.ExperimentConfig
    traj: Any  # tsfnn.sim.Trajectory
    color: tuple[int, int, int] = (127, 127, 127)
    source: str = ""  # where it was read from (a run folder, a batch case), for the label entity
    status: str = "ok"


@dataclass(frozen=True)
class _StoredDivergence:
    """A divergence read back from disk: the time and the message the run wrote (the state is in the message)."""

    time_s: float
    text: str

    def message(self) -> str:
        return self.text


def case_colours(n: int) -> list[tuple[int, int, int]]:
    """``n`` distinct colours (RGB 0-255): tab10 (:data:`tsfnn.recording.PALETTE`) up to ten, else evenly spaced
    hues."""
    from .recording import PALETTE

    if n <= len(PALETTE):
        return list(PALETTE[:n])
    return [
        tuple(int(round(255 * c)) for c in colorsys.hsv_to_rgb(i / n, 0.75, 0.85 if i % 2 else 0.65)) for i in range(n)
    ]


def _unique(names: list[str], fallback: list[str]) -> list[str]:
    """``names``, with ``(fallback)`` appended to those that occur more than once."""
    return [n if names.count(n) == 1 else f"{n} ({fb})" for n, fb in zip(names, fallback)]


# --------------------------------------------------------------------------------------------- reading cases


def _columns(path: Path) -> dict[str, np.ndarray]:
    import pyarrow.parquet as pq

    table = read_or_refuse(pq.read_table, path, "not a readable Parquet file")
    return {name: table.column(name).to_numpy() for name in table.column_names}


def _trajectory(folder: Path, config, events, status: str, error: str | None):
    from .sim import Trajectory

    columns = _columns(folder / "trajectory.parquet")
    signals = {}
    if (folder / "signals.parquet").is_file():
        signals = {k: v for k, v in _columns(folder / "signals.parquet").items() if k != "t"}
    t = columns.get("t", np.zeros(0))
    divergence = None
    if status == "diverged":
        divergence = _StoredDivergence(float(t[-1]) if len(t) else 0.0, error or "simulation diverged")
    return Trajectory(columns=columns, signals=signals, events=list(events), divergence=divergence)


def _config_events(config) -> list[tuple[float, str]]:
    from .road import make_road
    from .sim import fault_label

    return sorted(make_road(config.road).events() + [(f.time, fault_label(f.factors)) for f in config.faults])


def folder_config(mapping: dict, prov: Any, base_dirs: tuple[Path, ...], trust: bool, folder: Path | None = None):
    """The experiment of a run or batch folder's file (``config.resolved.toml``, a case file's ``config``).

    Without ``trust`` nothing it names is imported: a controller from outside tsfnn is kept as data (its type and
    parameters as written), since the folder may come from someone else and importing a module runs it. With
    ``trust`` the module is imported as a re-run would (from ``sys.path``, else ``base_dirs``, else the folder of
    the recorded ``provenance.controller_module``, a relative one read from ``folder``, the folder of the file that
    holds ``prov``) and the parameters are validated by it.
    """
    from .config import experiment_from_mapping

    if trust and isinstance(prov, dict):
        mapping = {**mapping, "provenance": prov}
    return experiment_from_mapping(mapping, base_dirs=base_dirs, trust=trust, folder=folder)


def batch_cases(out_dir: str | Path, *, trust: bool = False) -> tuple[list[CaseRun], list[str]]:
    """The cases of a batch folder that kept their trajectory (``cases/<id>/trajectory.parquet``), labelled and
    coloured, in the order of the results table; and a note for each finished case left out (nothing kept).

    Read as data: no module the case files name is imported unless ``trust`` (:func:`folder_config`)."""
    out_dir = Path(out_dir)
    cases_dir = out_dir / "cases"
    records = []
    for f in sorted(cases_dir.glob("*.json")):
        record = read_json(f, "unreadable case record")
        if not (
            isinstance(record, dict)
            and isinstance(record.get("case_id"), str)
            and isinstance(record.get("config"), dict)
        ):
            raise ConfigError(str(f), "not a case record (a table with case_id and config)")
        records.append(record)
    try:
        from .batch import read_results

        ids = read_results(out_dir).column("case_id").to_pylist()
    except ConfigError:
        pass
    else:  # the batch's cases in its table's order (a resume with another sweep leaves the old one's case files)
        order = {cid: i for i, cid in enumerate(ids)}
        records = sorted((r for r in records if r["case_id"] in order), key=lambda r: order[r["case_id"]])
    kept, notes = [], []
    for r in records:
        folder = cases_dir / r["case_id"]
        if (folder / "trajectory.parquet").is_file():
            kept.append(r)
        else:
            why = r.get("error") if r.get("status") != "ok" else "no trajectory kept"
            notes.append(
                f"`{r['case_id']}` ({r.get('name') or r['config'].get('controller', {}).get('type', '?')}):"
                f" left out, {r.get('status', '?')}: {why}"
            )
    names = case_labels([r["config"] for r in kept]) or [
        r.get("name") or r["config"].get("controller", {}).get("type", "?") for r in kept
    ]
    names = _unique(names, [r["case_id"][:8] for r in kept])
    colours = case_colours(len(kept))
    out = []
    for r, label, colour in zip(kept, names, colours):
        config = folder_config(r["config"], r.get("provenance"), (), trust, folder=cases_dir)
        traj = _trajectory(
            cases_dir / r["case_id"], config, _config_events(config), r.get("status", "ok"), r.get("error")
        )
        out.append(CaseRun(r["case_id"], label, config, traj, colour, f"cases/{r['case_id']}", r.get("status", "ok")))
    return out, notes


def run_folder_cases(folders: list[str | Path], *, trust: bool = False) -> list[CaseRun]:
    """Run folders (``tsfnn run`` output) as cases: labels from what differs between their resolved configurations,
    else the folder names. A folder that is not a run folder is a :class:`ConfigError` naming it. Read as data: no
    module a folder names is imported unless ``trust`` (:func:`folder_config`)."""

    items = []
    for d in folders:
        d = Path(d)
        if not (d / "trajectory.parquet").is_file() or not (d / "config.resolved.toml").is_file():
            raise ConfigError("RUN_DIR", f"{d} is not a run folder (no trajectory.parquet and config.resolved.toml)")
        mapping = read_toml(d / "config.resolved.toml")
        prov = mapping.pop("provenance", None)  # not a label
        status = {}
        if (d / "run.json").is_file():
            status = read_json(d / "run.json")
            if not isinstance(status, dict):
                raise ConfigError(str(d / "run.json"), "not a run's status (a table)")
        items.append((d, mapping, status, prov))
    if len({p.resolve() for p, *_ in items}) < len(items):
        raise ConfigError("RUN_DIR", "a run folder is given twice")
    dirs = [p.name or str(p) for p, *_ in items]
    names = _unique(case_labels([m for _, m, *_ in items]) or dirs, [str(p) for p, *_ in items])
    out = []
    for (d, mapping, status, prov), label, colour in zip(items, names, case_colours(len(items))):
        config = folder_config(mapping, prov, (d,), trust, folder=d)
        if "events" in status:
            events = [(float(e["time_s"]), e["label"]) for e in status["events"]]
        else:
            events = _config_events(config)
        traj = _trajectory(d, config, events, status.get("status", "ok"), status.get("message"))
        out.append(CaseRun(config_hash(config), label, config, traj, colour, str(d), status.get("status", "ok")))
    ids = [c.case_id for c in out]
    for c in out:  # two folders of one configuration: the same id, so the subtree is named by the folder too
        if ids.count(c.case_id) > 1:
            c.case_id = f"{c.case_id}-{Path(c.source).name}"
    return out


# --------------------------------------------------------------------------------------------- writing


def downsample(traj, dt: float, max_rate_hz: float | None):
    """The trajectory at most ``max_rate_hz`` rows per second: every ``ceil(1 / (max_rate_hz dt))``-th row from
    the first, and the last row. Held signals (u, the internals) are then sampled at those rows too. None: as is."""
    from .sim import Trajectory

    n = len(traj.columns["t"])
    if max_rate_hz is None or n == 0:
        return traj
    step = max(1, math.ceil(1.0 / (max_rate_hz * dt) - 1e-9))
    if step == 1:
        return traj
    rows = np.arange(0, n, step)
    if rows[-1] != n - 1:
        rows = np.append(rows, n - 1)
    return Trajectory(
        columns={k: v[rows] for k, v in traj.columns.items()},
        signals={k: np.asarray(v)[rows] for k, v in traj.signals.items()},
        events=list(traj.events),
        divergence=traj.divergence,
    )


def _eye(n: int, spacing: float = LANE_SPACING_M) -> tuple[list[float], list[float]]:
    """Camera position and target for ``n`` cars across the lane (y = 0, ``spacing``, ...): from the front left,
    far enough back to see them all."""
    mid = 0.5 * (n - 1) * spacing
    d = 1.2 + 0.6 * n * spacing + (3.0 if spacing > LANE_SPACING_M else 0.0)
    return [0.55 * d, mid - 0.85 * d, 0.35 + 0.35 * d], [0.0, mid, 0.35]


def _scene(n: int, spacing: float = LANE_SPACING_M):
    """The 3D view of ``n`` cars side by side across the lane (:func:`_eye`), on a light background."""
    import rerun.blueprint as rrb

    eye, target = _eye(n, spacing)
    return rrb.Spatial3DView(
        name="the cars side by side",
        origin="/cases",
        eye_controls=rrb.EyeControls3D(position=eye, look_target=target, eye_up=[0.0, 0.0, 1.0]),
        line_grid=rrb.LineGrid3D(visible=False),
        background=(222, 226, 232),
    )


def build_comparison_blueprint(cases: list[CaseRun]):
    """The 3D view of the cars side by side over the event log, beside Figs. 4-7 with every case overlaid; a tab
    with the other signals overlaid. The references r_1 = r_3 = 0 are left out of Figs. 4-5 (each case has them in
    its subtree): in the case's colour they would read as one more curve of it, and the event markers sit on 0."""
    import rerun.blueprint as rrb

    from .recording import _FIG_PLOTS, TIMELINE

    corners = _corners_compared(cases)
    if corners:
        return _vehicle_comparison_blueprint(cases, corners)
    figs = [
        rrb.TimeSeriesView(
            name=name.replace(", r_1 = 0", "").replace(", r_3 = 0", "") + " (every case)",
            origin="/",
            contents=[f"/cases/{c.case_id}/signals/{key}" for c in cases] + [f"/markers/{key}/**"],
            plot_legend=rrb.PlotLegend("RightTop"),
        )
        for key, name, _ in _FIG_PLOTS
    ]
    scene = _scene(len(cases))
    left = rrb.Vertical(scene, rrb.TextLogView(name="events", origin="/events"), row_shares=[4, 1])
    # Figs. 4-7 two by two rather than stacked: taller plots, whose legends have room for every case.
    main = rrb.Horizontal(left, rrb.Grid(*figs, grid_columns=2), column_shares=[1, 1], name="compare (Figs. 4-7)")
    other = rrb.Grid(
        *[
            rrb.TimeSeriesView(
                name=f"{title} (every case)", origin="/", contents=[f"/cases/{c.case_id}/signals/{col}" for c in cases]
            )
            for col, title in (
                ("ddz_s", "body acceleration ddz_s (m/s^2)"),
                ("z_r", "road z_r (m)"),
                ("dz_s", "body velocity dz_s (m/s)"),
                ("K_a", "suspension stiffness K_a (N/m)"),
            )
        ],
        grid_columns=2,
        name="other signals",
    )
    return rrb.Blueprint(
        rrb.Tabs(main, other, active_tab=0),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="expanded", timeline=TIMELINE),
    )


def _vehicle_comparison_blueprint(cases: list[CaseRun], corners: tuple[str, ...]):
    """Half and full cars: the 3D view of the cars side by side over heave, pitch (roll) and the event log, beside a
    grid with a column per corner and the rows z_s_c, travel, F_z_c and u_c of every case overlaid. A quarter car
    among them is in the 3D view only."""
    import rerun.blueprint as rrb

    from .recording import TIMELINE

    ids = [c.case_id for c in cases]
    rows = (
        ("z_s", "body z_s (Fig. 4), m", "signals/z_s_{}"),
        ("travel", "travel z_s - z_u, m", "derived/travel_{}"),
        ("F_z", "tire load F_z (Fig. 6), N", "signals/F_z_{}"),
        ("u", "force u (Fig. 7), N", "signals/u_{}"),
    )
    grid = [
        rrb.TimeSeriesView(
            name=f"{c}: {title} (every case)",
            origin="/",
            contents=[f"/cases/{i}/{path.format(c)}" for i in ids] + [f"/markers/{key}_{c}/**"],
            plot_legend=rrb.PlotLegend("RightTop"),
        )
        for key, title, path in rows
        for c in corners
    ]
    scene = _scene(len(cases), _lane_spacing(cases))
    body = [("z", "heave z (m)"), ("theta", "pitch theta (rad)")] + (
        [("phi", "roll phi (rad)")] if len(corners) == 4 else []
    )
    motion = [
        rrb.TimeSeriesView(
            name=f"{title} (every case)", origin="/", contents=[f"/cases/{i}/signals/{col}" for i in ids]
        )
        for col, title in body
    ]
    left = rrb.Vertical(
        scene, *motion, rrb.TextLogView(name="events", origin="/events"), row_shares=[4] + [1.5] * len(motion) + [1]
    )
    main = rrb.Horizontal(
        left, rrb.Grid(*grid, grid_columns=len(corners)), column_shares=[2, 3], name="compare (Figs. 4-7 per corner)"
    )
    return rrb.Blueprint(
        rrb.Tabs(main, active_tab=0),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="expanded", timeline=TIMELINE),
    )


def write_comparison(
    cases: list[CaseRun],
    path: str | Path,
    *,
    max_rate_hz: float | None = None,
    name: str | None = None,
    application_id: str = "tsfnn",
) -> Path:
    """Write the comparison recording of ``cases`` to ``path`` (atomically) and return ``path``.

    ``max_rate_hz``: at most this many rows per second of each case (:func:`downsample`; the 3D frames at most
    this rate too); None keeps every row. ``name``: the recording's name (default: "comparison: " and the labels).
    """
    import rerun as rr

    from .recording import DISPLAY_RATE_HZ, Scope, _close, describe, log_run

    if max_rate_hz is not None and not (math.isfinite(max_rate_hz) and max_rate_hz > 0):
        raise ConfigError("--max-rate", f"must be a finite number of Hz > 0, got {max_rate_hz!r}")
    if not cases:
        raise ConfigError("cases", "nothing to compare")
    path = Path(path)
    name = name or "comparison: " + "; ".join(c.label for c in cases)
    properties = {
        "cases": json.dumps([{"case_id": c.case_id, "label": c.label, "source": c.source} for c in cases]),
        **({"max_rate_hz": f"{max_rate_hz:g}"} if max_rate_hz is not None else {}),
    }
    display = DISPLAY_RATE_HZ if max_rate_hz is None else min(DISPLAY_RATE_HZ, max_rate_hz)
    rec = rr.RecordingStream(application_id, send_properties=True)
    try:
        with atomic_path(path) as tmp:
            rec.save(tmp, default_blueprint=build_comparison_blueprint(cases))
            describe(rec, name, properties)
            rec.log("/cases", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
            spacing = _lane_spacing(cases)
            for i, case in enumerate(cases):
                prefix = f"/cases/{case.case_id}"
                # The car's lane: its whole scene moved across the road, as one static transform of its world.
                rec.log(f"{prefix}/world", rr.Transform3D(translation=[0.0, i * spacing, 0.0]), static=True)
                traj = downsample(case.traj, float(case.config.sim.dt), max_rate_hz)
                log_run(Scope(rec, prefix, case.label, case.color), traj, case.config, display_rate_hz=display)
                _log_label(rec, prefix, case)
            _log_events_once(rec, cases)
            _close(rec, tmp)
    finally:
        rec.disconnect()
    return path


def _log_label(rec, prefix: str, case: CaseRun) -> None:
    import rerun as rr

    from .plant import QuarterCar
    from .recording import _BOX_HALF_HEIGHT_M
    from .vehicle_interface import vehicle_type

    text = f"**{case.label}**\n\ncase id `{case.case_id}`, from `{case.source}`" + (
        f", status {case.status}" if case.status != "ok" else ""
    )
    rec.log(f"{prefix}/label", rr.TextDocument(text, media_type="text/markdown"), static=True)
    if vehicle_type(case.config) != "quarter_car":
        top = _BOX_HALF_HEIGHT_M  # the drawn chassis box, centred on the chassis frame
    else:
        model = QuarterCar(case.config.plant, case.config.sim).model
        top = 0.0
        for g in range(model.ngeom):  # above the chassis' highest visual geom, in the chassis frame
            if model.body(int(model.geom_bodyid[g])).name == "chassis":
                top = max(top, float(model.geom_pos[g][2] + model.geom_size[g][2]))
    rec.log(
        f"{prefix}/world/chassis/label",
        rr.Points3D([[0.0, 0.0, top + 0.12]], labels=[case.label], colors=[case.color], radii=[0.03], show_labels=True),
        static=True,
    )


def _reference_level(key: str, cases: list[CaseRun]) -> float:
    """Where the events are marked on a figure plot: its reference (0 m for Figs. 4-5 and the travel, the static
    tire load of the first case for Fig. 6, 0 N for Fig. 7); ``F_z_<c>``: the corner's static share."""
    from .vehicle_interface import static_tire_loads_N

    if key.startswith("F_z_"):
        case = next(c for c in cases if key[4:] in _corners_compared([c]))
        return static_tire_loads_N(case.config)[key[4:]]
    return static_tire_loads_N(cases[0].config, "quarter_car")[""] if key == "F_z" else 0.0


def _log_events_once(rec, cases: list[CaseRun]) -> None:
    """Every event once: an event of every case as it is, one of some cases followed by their labels."""
    import rerun as rr

    from .recording import _FIG_PLOTS, TIMELINE

    seen: dict[tuple[float, str], list[str]] = {}
    for c in cases:
        for te, text in c.traj.events:
            if len(c.traj.columns["t"]) and te <= c.traj.columns["t"][-1] + 1e-12:
                seen.setdefault((float(te), text), []).append(c.label)
    events = []
    for (te, text), who in sorted(seen.items()):
        level = "WARN" if text.startswith("fault") else "INFO"
        events.append((te, text if len(who) == len(cases) else f"{text} ({'; '.join(who)})", level))
    for c in cases:
        if c.traj.divergence is not None:
            events.append((c.traj.divergence.time_s, f"{c.label}: {c.traj.divergence.message()}", "ERROR"))
    if not events:
        return
    events.sort(key=lambda e: e[0])
    times = np.array([e[0] for e in events])
    rec.send_columns(
        "/events",
        indexes=[rr.TimeColumn(TIMELINE, duration=times)],
        columns=rr.TextLog.columns(text=[e[1] for e in events], level=[e[2] for e in events]),
    )
    is_fault = np.array([e[2] != "INFO" for e in events])
    corners = _corners_compared(cases)
    keys = [f"{q}_{c}" for q in ("z_s", "travel", "F_z", "u") for c in corners] or [k for k, _, _ in _FIG_PLOTS]
    for key in keys:
        for kind, mask, color, marker, label in (
            ("fault", is_fault, (230, 20, 20), "Diamond", "fault"),
            ("road", ~is_fault, (60, 60, 60), "Up", "road feature"),
        ):
            if not mask.any():
                continue
            ent = f"/markers/{key}/{kind}"
            rec.log(
                ent, rr.SeriesPoints(colors=[color], names=[label], markers=[marker], marker_sizes=[6.0]), static=True
            )
            rec.send_columns(
                ent,
                indexes=[rr.TimeColumn(TIMELINE, duration=times[mask])],
                columns=rr.Scalars.columns(scalars=np.full(int(mask.sum()), _reference_level(key, cases))),
            )


def write_batch_comparison(
    out_dir: str | Path, *, max_rate_hz: float | None = None, read=None, trust: bool = False
) -> tuple[Path | None, list[CaseRun], list[str]]:
    """``DIR/comparison.rrd`` of a batch folder when two or more cases kept their trajectories: (its path or None,
    the cases compared, the notes on cases left out). With fewer, an earlier comparison.rrd is removed (it would
    show cases that are no longer the batch's). ``read``: :func:`batch_cases`'s result, when the caller has it."""
    out_dir = Path(out_dir)
    cases, notes = read if read is not None else batch_cases(out_dir, trust=trust)
    if len(cases) < 2:
        (out_dir / COMPARISON_FILE).unlink(missing_ok=True)
        return None, cases, notes
    name = f"comparison of {out_dir.name}: " + "; ".join(c.label for c in cases)
    return write_comparison(cases, out_dir / COMPARISON_FILE, max_rate_hz=max_rate_hz, name=name), cases, notes
