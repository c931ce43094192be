"""rerun recordings of a run: the quarter car moving over the road beside the plots of the paper's Figs. 4-7.

A recording is a side channel: :func:`write_recording` reads a finished :class:`tsfnn.sim.Trajectory` and never
changes what was simulated. One ``rr.RecordingStream`` per run, saved atomically to one ``.rrd`` file with an
embedded default blueprint, and closed with ``disconnect()``.

Entity tree (timeline ``time``, a duration in s; every length in m, force in N):

==============================  =====================================================================================
entity                          content
==============================  =====================================================================================
``/world/road``                 Transform3D, z = rest height + z_r (display rate); child geoms from the MJCF (static)
``/world/wheel``                Transform3D, z = rest height + z_u; child ``wheel_tire`` (Cylinders3D, static)
``/world/chassis``              Transform3D, z = rest height + z_s; child ``chassis_box`` (Boxes3D, static);
                                ``/world/chassis/actuator_force`` Arrows3D of u, ``force_scale`` m/N, at the mount
``/world/suspension_spring``    a unit coil (LineStrips3D) stretched by a Transform3D between ``wheel_hub`` and
                                ``chassis_mount``; colour, width and label follow K_a (red and thick when faulted)
``/world/tire_spring``          the same between ``road_contact`` and ``wheel_hub``, following K_t
``/world/road_profile``         LineStrips3D: z_r ahead of (and behind) the wheel, x = speed (t' - t)
``/world/tire_touch``           the rolling tire only: Points3D where the wheel touches the road (below)
``/signals/<column>``           Scalars of every trajectory column but ``t`` (which is the timeline), full rate
``/reference/r_1``, ``r_3``     the references of Figs. 4-5 (0 m)
``/internals/<name>``           the controller's ``signals`` (held values, logged where they change), plus
                                ``identification_error`` and ``A_hat_norm`` when the run has ``A_hat_ij``;
                                the 16 ``A_hat_ij`` go together as ``/internals/A_hat`` (16 named series)
``/events``                     TextLog: faults (WARN), road features (INFO), a divergence (ERROR)
``/markers/<plot>/{fault,road}``  SeriesPoints at the event times on each figure plot
``/run/config``                 TextDocument: the resolved experiment (static)
==============================  =====================================================================================

A half or full car (``[vehicle] type``) is drawn from the [vehicle] dimensions instead: ``/world/chassis`` (posed
by heave, pitch and roll), per corner ``/world/<c>/{road,wheel,suspension_spring,tire_spring,actuator_force}``,
``/world/road_profile/{left,right}``, every column under ``/signals/``, the travel under ``/derived/travel_<c>``
(the "vehicles" section below; docs/recording.md).

With the rolling tire (``[tire] model = "rolling"``) z_r is the locus of the wheel's centre (tsfnn.rolling_tire),
not the road: the profile lines and the road strip (pads) are drawn from the road itself (tsfnn.road.make_road),
the wheels with ``[tire] radius`` (the chassis raised by as much as the wheel's centre), the tire springs from z_r
to the hub, and ``tire_touch`` marks where each wheel rests on the road (:func:`_log_frames`). With the other
tires z_r is the road, and the drawing uses it.

The 3D frames go at ``display_rate_hz`` (100 Hz by default); the continuous signals at every physics step. Signals
that are held between updates (``u``, ``u_cmd``, the controller internals: zero-order hold over the control period;
the coefficients: piecewise constant, changed only by a fault) are logged at the instants they are updated and
drawn with step interpolation, which loses nothing and keeps the file small.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from .io import atomic_path
from .vehicle_interface import CORNER_COLOURS, CORNER_TRACK, CORNERS, corner_positions, vehicle_type, wheel_radius_m

__all__ = [
    "write_recording",
    "log_run",
    "Scope",
    "describe",
    "view",
    "build_blueprint",
    "build_vehicle_blueprint",
    "corner_names",
    "recording_path",
    "NoDisplayError",
    "SIGNALS",
    "TIMELINE",
    "DISPLAY_RATE_HZ",
]

#: The timeline every entity is logged on (a duration, s).
TIMELINE = "time"
#: Default rate of the 3D frames, Hz.
DISPLAY_RATE_HZ = 100.0
#: The geom group of the MJCF's visual geoms (class "visual"); collision geoms (group 3) are not drawn.
VISUAL_GROUP = 2
#: Road speed when the road configuration has none that applies (m/s).
DEFAULT_ROAD_SPEED = 20.0

# Paper colours: actual trajectories red, references blue (Figs. 4-5).
_RED = (214, 39, 40)
_BLUE = (31, 90, 220)
_GREY = (127, 127, 127)


@dataclass(frozen=True)
class SignalInfo:
    """How one series is drawn: display name (with unit), colour, and whether it is held (step interpolation)."""

    label: str
    unit: str
    color: tuple[int, int, int]
    held: bool = False

    @property
    def name(self) -> str:
        return f"{self.label} ({self.unit})" if self.unit else self.label


#: The trajectory columns (the run-folder contract) as series. ``t`` is the timeline, not a series.
SIGNALS: dict[str, SignalInfo] = {
    "z_s": SignalInfo("z_s body displacement", "m", _RED),
    "dz_s": SignalInfo("dz_s body velocity", "m/s", (255, 127, 14)),
    "z_u": SignalInfo("z_u wheel displacement", "m", _RED),
    "dz_u": SignalInfo("dz_u wheel velocity", "m/s", (148, 103, 189)),
    "z_r": SignalInfo("z_r road height", "m", _GREY),
    "dz_r": SignalInfo("dz_r road rate", "m/s", (90, 90, 90)),
    "ddz_s": SignalInfo("ddz_s body acceleration", "m/s^2", (140, 86, 75)),
    "u_cmd": SignalInfo("u_cmd commanded force", "N", (160, 160, 160), held=True),
    "u": SignalInfo("u applied force", "N", _RED, held=True),
    "F_z": SignalInfo("F_z normal force, eq. (2)", "N", _RED),
    "K_a": SignalInfo("K_a suspension stiffness", "N/m", (31, 119, 180), held=True),
    "C_a": SignalInfo("C_a suspension damping", "N s/m", (174, 199, 232), held=True),
    "K_t": SignalInfo("K_t tire stiffness", "N/m", (44, 160, 44), held=True),
    "C_t": SignalInfo("C_t tire damping", "N s/m", (152, 223, 138), held=True),
}

#: Controller internals we know the meaning of (controllers.fuzzy_neural); any other signal gets a generic entry.
_INTERNALS: dict[str, SignalInfo] = {
    "e_norm": SignalInfo("||e|| tracking error norm", "mixed m, m/s", _RED, held=True),
    **{
        f"e_delta_{j}": SignalInfo(f"e_Delta_{j}", "", c, held=True)
        for j, c in zip(range(1, 5), [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40)])
    },
    **{
        f"u_s_{j}": SignalInfo(f"u_s_{j} sliding term", "N", c, held=True)
        for j, c in zip(range(1, 5), [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40)])
    },
    "u_ls": SignalInfo("u_ls least-squares term", "N", (148, 103, 189), held=True),
    "w_max": SignalInfo("max normalised firing strength", "1", (23, 190, 207), held=True),
    "identification_error": SignalInfo("||A_hat - A||_F identification error", "1/s, mixed", _RED, held=True),
    "A_hat_norm": SignalInfo("||A_hat||_F identified model", "1/s, mixed", _BLUE, held=True),
}

PALETTE = [  # tab10, matplotlib's default cycle: the colours of internals and of compared cases
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
]


class NoDisplayError(RuntimeError):
    """The viewer cannot open here (no display); the message says how to view the file elsewhere."""


def recording_path(path: str | Path) -> Path:
    """The .rrd file that ``path`` names: the file itself, or a run folder's ``recording.rrd``.

    Raises FileNotFoundError (one-line message) when there is no such file.
    """
    p = Path(path)
    if p.is_dir():
        p = p / "recording.rrd"
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such recording (give a run folder with recording.rrd, or an .rrd file)")
    return p


# --------------------------------------------------------------------------------------------- scene helpers


def _road_speed(road: Any) -> float:
    """The speed (m/s) at which the road passes under the wheel: the road's ``speed``, else 20 m/s.

    A sequence uses its first spatial segment's (bump, pothole, ISO 8608; segments inherit the sequence's speed
    unless they set their own), else its own.
    """
    if road is None:
        return DEFAULT_ROAD_SPEED
    for seg in getattr(road, "segments", ()) or ():
        if getattr(seg, "type", None) in ("bump", "pothole", "iso8608") and getattr(seg, "speed", None):
            return float(seg.speed)
    speed = getattr(road, "speed", None)
    return float(speed) if speed else DEFAULT_ROAD_SPEED


def _rgb(model: mujoco.MjModel, g: int) -> tuple[int, int, int]:
    mat = int(model.geom_matid[g])
    rgba = model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[g]
    return tuple(int(round(255 * float(c))) for c in rgba[:3])


def _xyzw(wxyz: np.ndarray) -> list[float]:
    """MuJoCo quaternions are (w, x, y, z); rerun's are (x, y, z, w)."""
    w, x, y, z = (float(v) for v in wxyz)
    return [x, y, z, w]


def _log_geoms(
    rec: Scope, model: mujoco.MjModel, body: int, entity: str, radii: dict[str, float] | None = None
) -> list[str]:
    """Log the visual geoms (group 2: boxes, cylinders) of ``body`` under ``entity``, static, in the body's frame;
    ``radii`` (m) replaces the model's radius of the cylinders it names (the rolling tire's wheel)."""
    import rerun as rr

    logged = []
    for g in range(model.ngeom):
        if int(model.geom_bodyid[g]) != body or int(model.geom_group[g]) != VISUAL_GROUP:
            continue
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom_{g}"
        size, pos, quat, color = model.geom_size[g], model.geom_pos[g], _xyzw(model.geom_quat[g]), _rgb(model, g)
        kind = int(model.geom_type[g])
        if kind == mujoco.mjtGeom.mjGEOM_BOX:
            arch = rr.Boxes3D(
                half_sizes=[size[:3]], centers=[pos], quaternions=[quat], colors=[color], fill_mode="solid"
            )
        elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
            # MuJoCo's cylinder size is (radius, half-length) along the geom's z, as rerun's cylinder axis.
            arch = rr.Cylinders3D(
                lengths=[2 * size[1]],
                radii=[(radii or {}).get(name, size[0])],
                centers=[pos],
                quaternions=[quat],
                colors=[color],
                fill_mode="solid",
            )
        else:  # the model has no other visual shapes; a new one would need its own branch
            continue
        rec.log(f"{entity}/{name}", arch, static=True)
        logged.append(name)
    return logged


def _unit_coil(turns: int, radius: float, per_turn: int = 16, lead: float = 0.08) -> np.ndarray:
    """A helix from z = 0 to z = 1 (straight leads of ``lead`` at both ends), (n, 3); x, y in m."""
    n = turns * per_turn + 1
    phase = np.linspace(0.0, 2 * math.pi * turns, n)
    z = lead + (1 - 2 * lead) * np.linspace(0.0, 1.0, n)
    coil = np.column_stack([radius * np.sin(phase), radius * np.cos(phase), z])
    return np.vstack([[0.0, 0.0, 0.0], [0.0, radius, lead], coil, [0.0, radius, 1 - lead], [0.0, 0.0, 1.0]])


def _spring_look(ratio: float) -> tuple[tuple[int, int, int], float]:
    """Colour and line width (UI points) for a spring at ``ratio`` = stiffness / nominal.

    Nominal is steel blue and thin; x50 (the paper's broken spring) is red and thick, on a log scale between.
    """
    s = min(1.0, max(0.0, math.log10(max(ratio, 1e-12)) / math.log10(50.0))) if ratio > 1 else 0.0
    if ratio < 1:  # a weakened spring: towards orange
        s2 = min(1.0, -math.log10(max(ratio, 1e-12)))
        c0, c1 = np.array([70, 130, 180]), np.array([255, 160, 0])
        return tuple(int(v) for v in c0 + s2 * (c1 - c0)), 1.5
    c0, c1 = np.array([70, 130, 180]), np.array([230, 20, 20])
    return tuple(int(v) for v in c0 + s * (c1 - c0)), 1.5 + 2.0 * s


def _change_rows(x: np.ndarray) -> np.ndarray:
    """Row indices where ``x`` takes a new value (always row 0)."""
    if len(x) == 0:
        return np.zeros(0, dtype=int)
    return np.concatenate([[0], np.flatnonzero(x[1:] != x[:-1]) + 1])


def _held_rows(x: np.ndarray) -> np.ndarray:
    """Rows to log a held (piecewise-constant) signal at: each change and the last row. With step interpolation
    (StepAfter) the plot is exactly the signal."""
    rows = _change_rows(x)
    n = len(x)
    if n and rows[-1] != n - 1:
        rows = np.append(rows, n - 1)
    return rows


# --------------------------------------------------------------------------------------------- blueprint


_FIG_PLOTS = (
    # (plot key, view name, entities)
    ("z_s", "Fig. 4: z_s body displacement (m), r_1 = 0", ["/signals/z_s", "/reference/r_1"]),
    ("z_u", "Fig. 5: z_u wheel displacement (m), r_3 = 0", ["/signals/z_u", "/reference/r_3"]),
    ("F_z", "Fig. 6: F_z normal force (N)", ["/signals/F_z"]),
    ("u", "Fig. 7: u control force (N)", ["/signals/u", "/signals/u_cmd"]),
)

_INTERNAL_PLOTS = (
    ("||e|| tracking error", ["/internals/e_norm"]),
    ("e_Delta", [f"/internals/e_delta_{j}" for j in range(1, 5)]),
    ("u_s, u_ls (N)", [f"/internals/u_s_{j}" for j in range(1, 5)] + ["/internals/u_ls"]),
    ("identified model: ||A_hat - A||_F, ||A_hat||_F", ["/internals/identification_error", "/internals/A_hat_norm"]),
    ("strongest firing strength w_max", ["/internals/w_max"]),
    ("A_hat entries (row-major A_hat_ij)", ["/internals/A_hat"]),
)

_OTHER_PLOTS = (
    ("road z_r (m), dz_r (m/s)", ["/signals/z_r", "/signals/dz_r"]),
    ("velocities dz_s, dz_u (m/s)", ["/signals/dz_s", "/signals/dz_u"]),
    ("body acceleration ddz_s (m/s^2)", ["/signals/ddz_s"]),
    ("stiffness K_a, K_t (N/m)", ["/signals/K_a", "/signals/K_t"]),
    ("damping C_a, C_t (N s/m)", ["/signals/C_a", "/signals/C_t"]),
)


def build_blueprint(extra_internals: tuple[str, ...] = (), *, eye: tuple[float, float, float] = (1.1, -2.0, 0.8)):
    """The default layout: the 3D scene and the event log beside Figs. 4-7; internals and other signals in tabs.

    ``extra_internals`` are internal signal names that no fixed internals plot covers (they get a plot of their own).
    """
    import rerun.blueprint as rrb

    figs = [
        rrb.TimeSeriesView(
            name=name, origin="/", contents=entities + [f"/markers/{key}/**"], plot_legend=rrb.PlotLegend("RightTop")
        )
        for key, name, entities in _FIG_PLOTS
    ]
    scene = rrb.Spatial3DView(
        name="quarter car",
        origin="/world",
        eye_controls=rrb.EyeControls3D(position=list(eye), look_target=[0.0, 0.0, 0.35], eye_up=[0.0, 0.0, 1.0]),
        line_grid=rrb.LineGrid3D(visible=False),
        background=(222, 226, 232),  # light, so that the black tire shows
    )
    left = rrb.Vertical(scene, rrb.TextLogView(name="events", origin="/events"), row_shares=[4, 1])
    run_tab = rrb.Horizontal(left, rrb.Vertical(*figs), column_shares=[1, 1], name="run (Figs. 4-7)")
    internals = [rrb.TimeSeriesView(name=name, origin="/", contents=ents) for name, ents in _INTERNAL_PLOTS]
    if extra_internals:
        internals.append(
            rrb.TimeSeriesView(
                name="other internals", origin="/", contents=[f"/internals/{n}" for n in extra_internals]
            )
        )
    internals_tab = rrb.Grid(*internals, grid_columns=2, name="controller internals")
    other_tab = rrb.Grid(
        *[rrb.TimeSeriesView(name=n, origin="/", contents=e) for n, e in _OTHER_PLOTS],
        grid_columns=2,
        name="other signals",
    )
    return rrb.Blueprint(
        rrb.Tabs(run_tab, internals_tab, other_tab, active_tab=0),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="expanded", timeline=TIMELINE),
    )


# --------------------------------------------------------------------------------------------- the recording


class Scope:
    """Where and how one run is logged into a recording stream.

    Every entity path is put under ``prefix`` ("" in a run's own recording, ``/cases/<case_id>`` in a comparison),
    so that the subtree of a case in a comparison is exactly what its run recording holds. With a ``label``, every
    series name starts with it; with a ``color``, every series of the run is drawn in it (the event markers and the
    16 A_hat entries keep their own colours).
    """

    def __init__(self, rec, prefix: str = "", label: str | None = None, color: tuple[int, int, int] | None = None):
        self.rec, self.prefix, self.label, self.color = rec, prefix.rstrip("/"), label, color

    def log(self, entity: str, *args, **kwargs) -> None:
        self.rec.log(self.prefix + entity, *args, **kwargs)

    def send_columns(self, entity: str, **kwargs) -> None:
        self.rec.send_columns(self.prefix + entity, **kwargs)

    def name(self, name: str) -> str:
        return f"{self.label}: {name}" if self.label else name

    def style(self, info: SignalInfo) -> SignalInfo:
        """With a label, the series is named by it and its symbol only (``skyhook: z_s``), so that a legend of many
        cases stays short; the unit stays."""
        label = self.name(info.label.split(" ")[0]) if self.label else info.label
        return SignalInfo(label, info.unit, self.color or info.color, info.held)


def write_recording(
    traj,
    config,
    path: str | Path,
    *,
    application_id: str = "tsfnn",
    display_rate_hz: float = DISPLAY_RATE_HZ,
    force_scale: float | None = None,
    recording_id: str | None = None,
    name: str | None = None,
    properties: dict[str, str] | None = None,
) -> Path:
    """Write the rerun recording of one run to ``path`` (atomically) and return ``path``.

    Args:
        traj: the :class:`tsfnn.sim.Trajectory` of the run (a diverged run is recorded up to where it stopped).
        config: its resolved :class:`tsfnn.config.ExperimentConfig` (plant, sim, road for the speed).
        path: the ``.rrd`` file to write; its folder is created.
        application_id: rerun's application id (the viewer keys the default blueprint by it).
        display_rate_hz: rate of the 3D frames (transforms, springs, arrow, road profile); signals are at full rate.
        force_scale: arrow length per newton (m/N); default 0.3 m at the force limit u_max.
        recording_id: rerun's recording id; default a fresh UUID.
        name: the recording's name (shown by the viewer); default :func:`tsfnn.case_labels.run_label` of ``config``.
        properties: more recording properties (``/__properties/tsfnn``), beside ``label`` (the name) and
            ``config_hash`` (:func:`tsfnn.case_labels.config_hash`: the run's case id in a batch), which are always
            there.
    """
    import rerun as rr

    from .case_labels import config_hash, run_label

    if display_rate_hz <= 0:
        raise ValueError(f"display_rate_hz: must be > 0, got {display_rate_hz!r}")
    path = Path(path)
    name = name or run_label(config)
    if vehicle_type(config) == "quarter_car":
        blueprint = build_blueprint(_extra_internals(traj.signals))
    else:
        blueprint = build_vehicle_blueprint(corner_names(config), tuple(traj.signals))
    rec = rr.RecordingStream(application_id, recording_id=recording_id, send_properties=True)
    try:
        with atomic_path(path) as tmp:
            rec.save(tmp, default_blueprint=blueprint)
            describe(rec, name, {"config_hash": config_hash(config), **(properties or {})})
            log_run(Scope(rec), traj, config, display_rate_hz=display_rate_hz, force_scale=force_scale)
            _close(rec, tmp)
    finally:
        rec.disconnect()
    return path


def describe(rec, name: str, properties: dict[str, str]) -> None:
    """The recording's name and its properties (``label`` = the name, and ``properties``), so that a file copied
    away still says what it is. The viewer shows the name; the properties are the static entity
    ``/__properties/tsfnn``."""
    import rerun as rr

    rec.send_recording_name(name)
    rec.send_property("tsfnn", rr.AnyValues(label=name, **{k: str(v) for k, v in properties.items()}))


def _close(rec, tmp: Path) -> None:
    rec.flush()
    rec.disconnect()
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 would make the run folder's file private


def log_run(
    rec: Scope, traj, config, *, display_rate_hz: float = DISPLAY_RATE_HZ, force_scale: float | None = None
) -> None:
    """Log one run (scene, 3D frames, signals, internals, events) into ``rec``: what a run recording holds, under
    the scope's prefix. The one step both :func:`write_recording` and :mod:`tsfnn.comparison` take."""
    from .plant import QuarterCar

    if vehicle_type(config) != "quarter_car":
        _log_vehicle_run(rec, traj, config, display_rate_hz=display_rate_hz, force_scale=force_scale)
        return
    cols = traj.columns
    t = np.asarray(cols["t"], dtype=float)
    n = len(t)
    car = QuarterCar(config.plant, config.sim)
    model = car.model
    _log_static(rec, model, car, config, traj)
    frames = _frame_rows(n, _row_spacing_s(t, float(config.sim.dt)), display_rate_hz)
    if n:
        _log_frames(rec, model, car, config, cols, t, frames, force_scale)
    _log_signals(rec, traj, config)
    _log_events(rec, traj)


def _log_frames(rec, model, car, config, cols, t, frames, force_scale) -> None:
    """The 3D frames at the display rate: body transforms, springs, force arrow, road profile (and, with the
    rolling tire, the point where the wheel rests on the road)."""
    import rerun as rr

    rest = {b: float(model.body_pos[i][2]) for b, i in car.body_id.items()}  # rest heights of the bodies, m
    site = {}
    for name in ("road_contact", "wheel_hub", "chassis_mount"):
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)
        site[name] = (int(model.site_bodyid[sid]), np.array(model.site_pos[sid], dtype=float))
    body_name = {i: b for b, i in car.body_id.items()}
    # What the bodies' sites (the springs' ends) follow, at the frames: the trajectory's displacements.
    disp = {"road": cols["z_r"][frames], "wheel": cols["z_u"][frames], "chassis": cols["z_s"][frames]}
    drawn = dict(disp)  # where the bodies are drawn: the same, but with the rolling tire
    radius = _rolling_radius_m(config)
    speed = _road_speed(getattr(config, "road", None))
    surface = None
    if radius is not None:
        # The rolling tire's z_r is the locus of the wheel's centre over the road (tsfnn.rolling_tire), not the
        # road: the road strip is drawn at the road's own height under the contact centre and the profile line
        # from the road itself (surface), the wheel with the rolling wheel's radius R, its centre at R + z_u (R
        # is its rest height, as the model's radius is the other tires'). The tire spring still runs from z_r
        # to the hub: z_r is the spring's other end in the model (the contact tire driven by the locus). Where
        # the wheel rests on the road ahead of or behind the contact centre (a crest under its front, the far
        # edge of a pit it bridges), that end is above the road under the centre, and the spring's foot floats
        # above the strip; /world/tire_touch marks the point where the wheel touches the road.
        # The wheel's centre moves to R and the chassis with it, by the same R - 0.30 m (the model's radius): the
        # suspension keeps the model's length between the hub and the mount, whatever the radius.
        rest["chassis"] += radius - rest["wheel"]
        rest["wheel"] = radius
        speed = float(config.road.speed)  # the speed the locus takes the road at (tsfnn.sim builds RollingRoad so)
        from .road import make_road

        surface = _surface_sampler(make_road(config.road).sample, t, float(config.sim.dt), speed, _STRIP_REACH_M)
        drawn["road"] = surface(t[frames])
    tf = rr.TimeColumn(TIMELINE, duration=t[frames])
    # Bodies: world-frame translation = rest height + displacement (the joints are vertical slides).
    for body in ("road", "wheel", "chassis"):
        z = rest[body] + drawn[body]
        xyz = np.column_stack([np.zeros_like(z), np.zeros_like(z), z])
        rec.send_columns(f"/world/{body}", indexes=[tf], columns=rr.Transform3D.columns(translation=xyz))

    def site_z(name: str) -> np.ndarray:
        b, p = site[name]
        return rest[body_name[b]] + disp[body_name[b]] + p[2]

    # Drawn in front of the tire (towards the default eye at -y) so that the tire does not hide them; the
    # suspension beside the tire's axis so that the two coils do not read as one.
    _log_spring(
        rec,
        "suspension_spring",
        site_z("wheel_hub"),
        site_z("chassis_mount"),
        (0.2, -0.2),
        tf,
        t,
        cols["K_a"],
        "K_a",
        config.plant.K_a,
    )
    _log_spring(
        rec,
        "tire_spring",
        site_z("road_contact"),
        site_z("wheel_hub"),
        (0.0, -0.2),
        tf,
        t,
        cols["K_t"],
        "K_t",
        config.plant.K_t,
    )
    scale = force_scale if force_scale is not None else 0.3 / config.plant.u_max
    mount = site["chassis_mount"][1]
    u = cols["u"][frames]
    rec.log(
        "/world/chassis/actuator_force",
        rr.Arrows3D.from_fields(origins=[mount + [-0.25, -0.2, 0.0]], colors=[(140, 50, 200)], radii=[0.015]),
        static=True,
    )
    vec = np.column_stack([np.zeros_like(u), np.zeros_like(u), scale * u])
    rec.send_columns("/world/chassis/actuator_force", indexes=[tf], columns=rr.Arrows3D.columns(vectors=vec))
    _log_road_profile(rec, model, t, cols["z_r"], frames, speed, tf, surface)
    if surface is not None:
        xi, z_touch = _touch_points(surface, t[frames], radius, speed)
        y = -(_strip_half_width(model) + 0.01)  # on the profile line
        xyz = np.column_stack([xi, np.full_like(xi, y), z_touch + 0.002])
        rec.log("/world/tire_touch", rr.Points3D.from_fields(colors=[(230, 90, 20)], radii=[0.012]), static=True)
        rec.send_columns("/world/tire_touch", indexes=[tf], columns=rr.Points3D.columns(positions=xyz))


def _row_spacing_s(t: np.ndarray, dt: float) -> float:
    """The time between the trajectory's rows (s): ``dt`` (sim.dt) at full rate, more for a downsampled one
    (:func:`tsfnn.comparison.downsample` keeps every k-th row from the first, and the last), whose frames are
    then every row rather than every ``1/(rate dt)``-th."""
    return float(t[1] - t[0]) if len(t) > 1 else dt


def _frame_rows(n: int, dt: float, rate: float) -> np.ndarray:
    """Rows of the 3D frames: every ``1/(rate dt)`` rows from 0, and the last row (``dt``: the rows' spacing,
    :func:`_row_spacing_s`)."""
    if n == 0:
        return np.zeros(0, dtype=int)
    step = max(1, int(round(1.0 / (rate * dt))))
    rows = np.arange(0, n, step)
    return rows if rows[-1] == n - 1 else np.append(rows, n - 1)


def _extra_internals(signals: dict[str, np.ndarray]) -> tuple[str, ...]:
    from .linear_model import A_HAT_SIGNALS

    known = set(_INTERNALS) | set(A_HAT_SIGNALS)
    return tuple(s for s in signals if s not in known)


def _log_static(rec, model, car, config, traj) -> None:
    import rerun as rr

    rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    radius = _rolling_radius_m(config)
    radii = None if radius is None else {"wheel_tire": radius}  # the rolling wheel's size, not the model file's
    for body, i in car.body_id.items():
        _log_geoms(rec, model, i, f"/world/{body}", radii)
    _log_run_texts(rec, config, traj)


def _log_run_texts(rec, config, traj) -> None:
    """``/run/config`` (the resolved experiment as TOML) and ``/run/divergence`` of a diverged run."""
    import rerun as rr

    try:
        from .config import dumps_toml, to_mapping

        text = dumps_toml(to_mapping(config))
    except Exception as err:  # a config that cannot be printed must not cost the recording
        text = f"(config not printable: {err})"
    rec.log("/run/config", rr.TextDocument(f"```toml\n{text}\n```", media_type="text/markdown"), static=True)
    if traj.divergence is not None:
        rec.log("/run/divergence", rr.TextDocument(traj.divergence.message()), static=True)


def _log_spring(rec, name, z_bottom, z_top, xy, tf, t, stiffness, label, nominal) -> None:
    """A coil at (x, y) = ``xy`` between two heights: a unit helix stretched along z per frame (one transform per
    frame instead of a hundred points); its colour, width and label follow the stiffness, logged where it changes."""
    import rerun as rr

    ent = f"/world/{name}"
    offset = np.array([xy[0], xy[1], 0.0])
    length = np.asarray(z_top - z_bottom, dtype=float)
    xyz = np.column_stack([np.full_like(length, offset[0]), np.full_like(length, offset[1]), z_bottom])
    scale = np.column_stack([np.ones_like(length), np.ones_like(length), length])
    rec.send_columns(ent, indexes=[tf], columns=rr.Transform3D.columns(translation=xyz, scale=scale))
    coil = _unit_coil(turns=7 if name.startswith("suspension") else 4, radius=0.05)
    rows = _change_rows(stiffness)
    colors, radii, labels = [], [], []
    for r in rows:
        c, w = _spring_look(float(stiffness[r]) / nominal)
        colors.append(c)
        radii.append(-w)  # negative: UI points, unaffected by the transform's scale along z
        labels.append(
            f"{label} = {stiffness[r]:.4g} N/m"
            + (f" (x{stiffness[r] / nominal:.3g})" if stiffness[r] != nominal else "")
        )
    strips = [coil] * len(rows)
    rec.send_columns(
        ent,
        indexes=[rr.TimeColumn(TIMELINE, duration=t[rows])],
        columns=rr.LineStrips3D.columns(
            strips=strips, colors=colors, radii=radii, labels=labels, show_labels=[False] * len(rows)
        ),
    )


def _strip_half_width(model) -> float:
    g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "road_strip")
    return float(model.geom_size[g][1]) if g >= 0 else 0.25


def _log_road_profile(rec, model, t, z_r, frames, speed, tf, surface=None) -> None:
    """z_r ahead of the wheel: point x shows z_r(t + x / speed); x over the road strip's length, 2 cm apart.
    ``surface``: the road's own height at any time (:func:`_surface_sampler`), drawn instead of z_r over the whole
    strip (the rolling tire, whose z_r is the wheel's locus)."""
    import rerun as rr

    g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "road_strip")
    half, half_y = (float(model.geom_size[g][0]), float(model.geom_size[g][1])) if g >= 0 else (2.0, 0.25)
    x = np.arange(-half, half + 1e-9, 0.02)  # (m,)
    tq = t[frames][:, None] + x[None, :] / speed  # (frames, m) time at which each point is under the wheel
    # z_r is known only over the run; the road itself everywhere
    known = (tq >= t[0]) & (tq <= t[-1]) if surface is None else np.ones(tq.shape, dtype=bool)
    lengths = known.sum(axis=1)
    pts = np.zeros(tq.shape + (3,), dtype=np.float32)  # (frames, m, 3)
    pts[..., 0] = x
    # Along the strip's front edge (towards the default eye) and just above its top, so that neither a rock nor
    # a pothole (below the flat strip's top) is hidden by the strip.
    pts[..., 1] = -(half_y + 0.01)
    pts[..., 2] = (np.interp(tq, t, z_r) if surface is None else surface(tq)) + 0.002
    pts = pts[known]
    rec.log("/world/road_profile", rr.LineStrips3D.from_fields(colors=[(250, 220, 60)], radii=[-2.0]), static=True)
    rec.send_columns(
        "/world/road_profile",
        indexes=[tf],
        columns=[_strips_column(pts, lengths)],
    )


#: How far from the contact centre (m) the quarter car's drawing asks for the road: the road strip's half length
#: (models/quarter_car.xml) and more.
_STRIP_REACH_M = 2.5


def _rolling_radius_m(config) -> float | None:
    """The rolling tire's wheel radius ``[tire] radius`` (m); None with the other tires, whose z_r is the road."""
    tire = getattr(config, "tire", None)
    return float(tire.radius) if getattr(tire, "model", None) == "rolling" else None


def _surface_sampler(sample, t: np.ndarray, dt: float, speed_mps: float, reach_m: float):
    """``surface(times) -> z`` (m): the road's own height at any time within ``reach_m / speed_mps`` of the run.

    ``sample`` (:meth:`tsfnn.road.Road.sample`, or a track's) is evaluated once, on a uniform grid from ``t[0]``
    (so that the run's rows are grid points) of step ``dt / m``, at most :data:`tsfnn.rolling_tire.MAX_SPACING_M`
    of road apart, over the run and ``reach_m`` of road either side; ``surface`` interpolates it linearly (exact at
    the grid points). One uniform sampling is what a random road evaluates fast (its chirp-z path); at scattered
    times it would sum every harmonic at every point.
    """
    from .rolling_tire import MAX_SPACING_M

    m = max(1, math.ceil(speed_mps * dt / MAX_SPACING_M - 1e-9))
    step = dt / m
    pad = math.ceil(reach_m / speed_mps / step) + 1
    count = math.ceil((float(t[-1]) - float(t[0])) / step - 1e-9)
    tt = float(t[0]) + step * np.arange(-pad, count + pad + 1)
    z = np.asarray(sample(tt)[0], dtype=float)
    return lambda times: np.interp(times, tt, z)


def _touch_points(surface, t: np.ndarray, radius_m: float, speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """Where the rolling wheel rests on the road at the times ``t``: (xi, z) in m, xi from the contact centre
    (forward +), z the road's height there.

    The point of the maximum of ``z(t + xi / v) + sqrt(R^2 - xi^2) - R`` over |xi| <= R, on offsets at most
    :data:`tsfnn.rolling_tire.MAX_SPACING_M` apart: the touching point of :func:`tsfnn.rolling_tire.envelope`, whose
    maximum is the trajectory's z_r (the contact centre itself, xi = 0, on a flat road).
    """
    from .rolling_tire import MAX_SPACING_M

    half = max(1, math.ceil(radius_m / MAX_SPACING_M))
    xi = radius_m * np.arange(-half, half + 1) / half  # (k,) m, xi = 0 in the middle
    lift = np.sqrt(np.maximum(radius_m * radius_m - xi * xi, 0.0)) - radius_m  # m, <= 0
    z = surface(np.asarray(t, dtype=float)[:, None] + xi[None, :] / speed_mps)  # (frames, k)
    best = np.argmax(z + lift, axis=1)  # the first maximum: the rear-most of equal ones
    rows = np.arange(len(best))
    return xi[best], z[rows, best]


def _strips_column(points: np.ndarray, lengths: np.ndarray):
    """One LineStrips3D strip per row, from the flat (sum(lengths), 3) points: built as one Arrow list array.

    rerun's own conversion of a list of ragged strips goes strip by strip (about 20 us each); this is one pass.
    """
    import pyarrow as pa
    import rerun as rr
    from rerun.components import LineStrip3DBatch
    from rerun.encodings import Vec3DBatch

    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)
    inner = Vec3DBatch(np.ascontiguousarray(points, dtype=np.float32)).as_arrow_array()
    strips = pa.ListArray.from_arrays(pa.array(offsets), inner, type=LineStrip3DBatch._ARROW_DATATYPE)
    return rr.ComponentColumn(rr.LineStrips3D.descriptor_strips(), LineStrip3DBatch(strips))


def _series(rec: Scope, entity: str, info: SignalInfo) -> None:
    import rerun as rr

    info = rec.style(info)
    rec.log(
        entity,
        rr.SeriesLines(
            colors=[info.color],
            names=[info.name],
            widths=[1.5],
            interpolation_mode="StepAfter" if info.held else "Linear",
        ),
        static=True,
    )


def _send_scalars(rec, entity: str, t: np.ndarray, values: np.ndarray) -> None:
    import rerun as rr

    rec.send_columns(
        entity,
        indexes=[rr.TimeColumn(TIMELINE, duration=t)],
        columns=rr.Scalars.columns(scalars=np.ascontiguousarray(values, dtype=np.float64)),
    )


def _log_signals(rec, traj, config, corners: tuple[str, ...] | None = None) -> None:
    """Every column under ``/signals/<column>``, the references of Figs. 4-5 (quarter car) and the internals.
    ``corners``: the vehicle's corners (None: the quarter car)."""

    from .linear_model import A_HAT_SIGNALS, identification_error

    cols = traj.columns
    t = cols["t"]
    n = len(t)
    for name, values in cols.items():
        if name == "t":
            continue
        info = SIGNALS.get(name, SignalInfo(name, "", _GREY)) if corners is None else _vehicle_info(name, corners)
        _series(rec, f"/signals/{name}", info)
        rows = _held_rows(values) if info.held else slice(None)
        _send_scalars(rec, f"/signals/{name}", t[rows], values[rows])
    if n and corners is None:
        for ref, color in (("r_1", _BLUE), ("r_3", _BLUE)):
            _series(rec, f"/reference/{ref}", SignalInfo(f"{ref} reference", "m", color))
            _send_scalars(rec, f"/reference/{ref}", t[[0, -1]], np.zeros(2))

    internals = dict(traj.signals)
    has_A_hat = all(s in internals for s in A_HAT_SIGNALS)
    if has_A_hat and n:
        try:
            internals["identification_error"] = identification_error(
                traj, getattr(config, "truth_plant", None) or config.plant
            )
        except (KeyError, ValueError):
            pass
        A_hat = np.column_stack([internals.pop(s) for s in A_HAT_SIGNALS])  # (n, 16), row-major A_hat_ij
        internals["A_hat_norm"] = np.linalg.norm(A_hat, axis=1)
        _log_A_hat(rec, "", A_hat, t)
    for c in corners or ():  # a per-corner T-S FNN: each corner's A_hat as one entity, and its norm
        names = [f"{s}_{c}" for s in A_HAT_SIGNALS]
        if n and all(s in internals for s in names):
            A_hat = np.column_stack([internals.pop(s) for s in names])  # (n, 16)
            internals[f"A_hat_norm_{c}"] = np.linalg.norm(A_hat, axis=1)
            _log_A_hat(rec, f"_{c}", A_hat, t)
    from .controllers import signal_units

    declared = signal_units(config.controller)  # an FMU's outputs have the units of its model description
    for i, (name, values) in enumerate(internals.items()):
        values = np.asarray(values, dtype=float)
        info = _INTERNALS.get(name) or SignalInfo(name, declared.get(name, ""), PALETTE[i % len(PALETTE)], held=True)
        if corners is not None:
            info = _corner_internal_info(name, corners) or info
        _series(rec, f"/internals/{name}", info)
        rows = _held_rows(values)
        _send_scalars(rec, f"/internals/{name}", t[rows], values[rows])


def _log_A_hat(rec, suffix: str, A_hat: np.ndarray, t: np.ndarray) -> None:
    """The 16 entries A_hat_ij (row-major, (n, 16)) as one entity ``/internals/A_hat<suffix>`` with 16 named series:
    one time column and row id per sample instead of 16."""
    import rerun as rr

    from .linear_model import A_HAT_SIGNALS

    ent = f"/internals/A_hat{suffix}"
    rows = np.unique(np.concatenate([_held_rows(A_hat[:, k]) for k in range(16)]))
    rec.log(
        ent,
        rr.SeriesLines(
            names=[rec.name(f"A_hat_{s[-2:]}{suffix}") for s in A_HAT_SIGNALS],
            colors=[PALETTE[k % len(PALETTE)] for k in range(16)],
            widths=[1.0] * 16,
            interpolation_mode="StepAfter",
        ),
        static=True,
    )
    rec.send_columns(
        ent,
        indexes=[rr.TimeColumn(TIMELINE, duration=t[rows])],
        columns=rr.Scalars.columns(scalars=np.ascontiguousarray(A_hat[rows])).partition([16] * len(rows)),
    )


def _log_events(rec, traj, plots: dict[str, np.ndarray] | None = None) -> None:
    """``/events`` and the markers on each figure plot: ``plots`` maps a plot key to the curve the markers sit on
    (default: the quarter car's Figs. 4-7)."""
    import rerun as rr

    cols = traj.columns
    t = cols["t"]
    events = list(traj.events)
    if traj.divergence is not None:
        events.append((traj.divergence.time_s, traj.divergence.message()))
    if not events:
        return
    times = np.array([e[0] for e in events], dtype=float)
    texts = [e[1] for e in events]
    levels = [
        "ERROR" if traj.divergence is not None and e is events[-1] else ("WARN" if e[1].startswith("fault") else "INFO")
        for e in events
    ]
    rec.send_columns(
        "/events",
        indexes=[rr.TimeColumn(TIMELINE, duration=times)],
        columns=rr.TextLog.columns(text=texts, level=levels),
    )
    if len(t) == 0:
        return
    # Markers on the figure plots: a point on the plotted curve at each event time.
    rows = np.clip(np.searchsorted(t, times), 0, len(t) - 1)
    is_fault = np.array([lv != "INFO" for lv in levels])
    if plots is None:
        plots = {key: cols[key] for key, _, _ in _FIG_PLOTS}
    for key, curve in plots.items():
        for kind, mask, color, marker in (
            ("fault", is_fault, (230, 20, 20), "Diamond"),
            ("road", ~is_fault, (60, 60, 60), "Up"),
        ):
            if not mask.any():
                continue
            ent = f"/markers/{key}/{kind}"
            label = "fault" if kind == "fault" else "road feature"
            rec.log(
                ent,
                rr.SeriesPoints(colors=[color], names=[rec.name(label)], markers=[marker], marker_sizes=[6.0]),
                static=True,
            )
            _send_scalars(rec, ent, times[mask], curve[rows[mask]])


# --------------------------------------------------------------------------------------------- vehicles
#
# The half and the full car (``[vehicle] type``): the scene is drawn from the [vehicle] dimensions (a, b, the
# tracks), not from a model file, so it needs nothing but the trajectory and the configuration. The chassis box is
# posed by the exact rotation R_y(theta) R_x(phi) (pitch about +y, then roll about the pitched +x: the order of a
# pitch hinge followed by a roll hinge), its centre at CG height + z; the springs and the force arrows end at the
# trajectory's z_s_c, the contract's small-angle corner heights z - x_c theta + y_c phi. The two differ at second
# order: x_c (1 - cos theta), under 0.1 mm at 0.01 rad and x_c = 1.8 m.

# The drawing (m): the wheel's half width (its radius is the model file's, tsfnn.vehicle_interface.wheel_radius_m,
# or the rolling tire's [tire] radius), the CG's height at rest (with the model file's wheel: the rolling tire's R
# raises it by R - that radius), the chassis box's half height and overhang beyond the axles; the springs and the
# force arrow stand 0.22 m from the wheel towards the default eye (-y).
_WHEEL_HALF_WIDTH_M = 0.10
CG_HEIGHT_M = 0.80
_BOX_HALF_HEIGHT_M = 0.12
_OVERHANG_M = 0.5
_SIDE_M = -0.22
_MOUNT_HEIGHT_M = CG_HEIGHT_M - _BOX_HALF_HEIGHT_M  # the suspension's top: the box's underside at rest


def corner_names(config) -> tuple[str, ...]:
    """The corners drawn one by one: ("fl", "fr", "rl", "rr"), ("f", "r"), or () for the quarter car (drawn from
    its model file, :func:`log_run`)."""
    kind = vehicle_type(config)
    return () if kind == "quarter_car" else CORNERS[kind]


def _vehicle_speed(config) -> float:
    speed = getattr(getattr(config, "vehicle", None), "speed", None)
    return float(speed) if speed else _road_speed(getattr(config, "road", None))


_CHASSIS_SIGNALS: dict[str, SignalInfo] = {
    "z": SignalInfo("z heave at the CG", "m", _RED),
    "dz": SignalInfo("dz heave velocity", "m/s", (255, 127, 14)),
    "theta": SignalInfo("theta pitch", "rad", PALETTE[2]),
    "dtheta": SignalInfo("dtheta pitch rate", "rad/s", PALETTE[2]),
    "phi": SignalInfo("phi roll", "rad", PALETTE[4]),
    "dphi": SignalInfo("dphi roll rate", "rad/s", PALETTE[4]),
    "ddz": SignalInfo("ddz heave acceleration at the CG", "m/s^2", (140, 86, 75)),
    "ddtheta": SignalInfo("ddtheta pitch acceleration", "rad/s^2", PALETTE[2]),
    "ddphi": SignalInfo("ddphi roll acceleration", "rad/s^2", PALETTE[4]),
}
# Per-corner quantities: the quarter car's meaning of the symbol, with the corner's name.
_CORNER_LABELS = {"z_s": "z_s body displacement above the wheel", "dz_s": "dz_s body velocity above the wheel"}


def _split_corner(name: str, corners: tuple[str, ...]) -> tuple[str, str] | None:
    """("z_s", "fl") for "z_s_fl"; None when the name ends in no corner."""
    for c in corners:
        if name.endswith("_" + c):
            return name[: -len(c) - 1], c
    return None


def _vehicle_info(name: str, corners: tuple[str, ...]) -> SignalInfo:
    """How a vehicle column is drawn: the chassis' own, or the quarter car's symbol at a corner in its colour."""
    if name in _CHASSIS_SIGNALS:
        return _CHASSIS_SIGNALS[name]
    split = _split_corner(name, corners)
    if split is None or split[0] not in SIGNALS:
        return SignalInfo(name, "", _GREY)
    base, c = split
    info = SIGNALS[base]
    words = _CORNER_LABELS.get(base, info.label).split(" ", 1)
    colour = CORNER_COLOURS[c] if base != "u_cmd" else (160, 160, 160)
    return SignalInfo(
        f"{name} {words[1] if len(words) > 1 else ''}, {c}".replace(" ,", ","), info.unit, colour, info.held
    )


def _corner_internal_info(name: str, corners: tuple[str, ...]) -> SignalInfo | None:
    """A per-corner controller's internal (``e_norm_fl``, tsfnn.controllers.base.PerCorner) as its quarter-car
    meaning at the corner."""
    split = _split_corner(name, corners)
    if split is None or split[0] not in _INTERNALS:
        return None
    info = _INTERNALS[split[0]]
    if split[0] == "A_hat_norm":
        info = SignalInfo(info.label, info.unit, CORNER_COLOURS[split[1]], held=True)
    sym, _, words = info.label.partition(" ")
    return SignalInfo(f"{sym}_{split[1]} {words}".rstrip(), info.unit, info.color, held=True)


def _vehicle_plots(cols, corners) -> dict[str, np.ndarray]:
    """The curves of the per-corner figure plots (the event markers sit on them): z_s_c, travel_c, F_z_c, u_c."""
    out = {}
    for c in corners:
        out[f"z_s_{c}"] = cols[f"z_s_{c}"]
        out[f"travel_{c}"] = cols[f"z_s_{c}"] - cols[f"z_u_{c}"]
        out[f"F_z_{c}"] = cols[f"F_z_{c}"]
        out[f"u_{c}"] = cols[f"u_{c}"]
    return out


def _log_vehicle_run(rec, traj, config, *, display_rate_hz: float, force_scale: float | None) -> None:
    """:func:`log_run` of a half or full car: the scene, the 3D frames, every column, the travel per corner
    (``/derived/travel_<c>``, z_s_c - z_u_c), the internals and the events."""
    import rerun as rr

    corners = corner_names(config)
    cols = traj.columns
    t = np.asarray(cols["t"], dtype=float)
    n = len(t)
    rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    _log_vehicle_static(rec, config, corners)
    _log_run_texts(rec, config, traj)
    if n:
        frames = _frame_rows(n, _row_spacing_s(t, float(config.sim.dt)), display_rate_hz)
        _log_vehicle_frames(rec, config, corners, cols, t, frames, force_scale)
    _log_signals(rec, traj, config, corners)
    plots = _vehicle_plots(cols, corners) if n else {}
    for c in corners:
        if n:
            ent = f"/derived/travel_{c}"
            _series(rec, ent, SignalInfo(f"travel_{c} suspension travel z_s - z_u, {c}", "m", CORNER_COLOURS[c]))
            _send_scalars(rec, ent, t, plots[f"travel_{c}"])
    _log_events(rec, traj, plots)


def _chassis_half_sizes(config) -> list[float]:
    v = config.vehicle
    half_width = 0.35 if vehicle_type(config) == "half_car" else max(v.track_front, v.track_rear) / 2 + 0.05
    return [(v.a + v.b) / 2 + _OVERHANG_M, half_width, _BOX_HALF_HEIGHT_M]


def _log_vehicle_static(rec, config, corners) -> None:
    import rerun as rr

    v = config.vehicle
    rec.log(
        "/world/chassis/chassis_box",
        rr.Boxes3D(
            half_sizes=[_chassis_half_sizes(config)],
            centers=[[(v.a - v.b) / 2, 0.0, 0.0]],
            colors=[(70, 100, 150, 120)],  # translucent, so that the springs behind it show
            fill_mode="solid",
        ),
        static=True,
    )
    axle = [math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4)]  # the cylinder's z axis turned onto y
    for c in corners:
        rec.log(
            f"/world/{c}/wheel/tire",
            rr.Cylinders3D(
                lengths=[2 * _WHEEL_HALF_WIDTH_M],
                radii=[_vehicle_wheel_radius_m(config)],
                quaternions=[axle],
                colors=[(25, 25, 25)],
                fill_mode="solid",
                labels=[c],
                show_labels=False,
            ),
            static=True,
        )
        rec.log(
            f"/world/{c}/road/road_pad",
            rr.Boxes3D(
                half_sizes=[[0.35, 0.16, 0.01]], centers=[[0.0, 0.0, -0.01]], colors=[(90, 90, 90)], fill_mode="solid"
            ),
            static=True,
        )


def _vehicle_wheel_radius_m(config) -> float:
    """The drawn wheel's radius (m): the rolling tire's ``[tire] radius``, else the model file's."""
    radius = _rolling_radius_m(config)
    return radius if radius is not None else wheel_radius_m(vehicle_type(config))


def _track_surfaces(config, corners, t) -> dict:
    """With the rolling tire, ``{track: surface(times) -> z}`` (m): each track's road itself (tsfnn.road.make_road
    as tsfnn.sim builds it, not the wheels' locus), at the times its front wheel passes over it, over the run and
    as far either side as the drawing reaches (:func:`_surface_sampler`); {} with the other tires."""
    if _rolling_radius_m(config) is None:
        return {}
    from .road import make_road

    v = config.vehicle
    road = make_road(config.road, v.track_front)
    reach = float(v.a) + float(v.b) + 2.5  # m: the profile from 1.5 m behind the rear axle, the touching points
    speed, dt = _vehicle_speed(config), float(config.sim.dt)
    tracks = sorted({CORNER_TRACK[c] for c in corners})
    return {
        track: _surface_sampler(lambda tt, track=track: road.sample_track(tt, track), t, dt, speed, reach)
        for track in tracks
    }


def _log_vehicle_frames(rec, config, corners, cols, t, frames, force_scale) -> None:
    """The 3D frames at the display rate: chassis pose, road pads, wheels, springs, force arrows, road profiles
    (and, with the rolling tire, the point where each wheel rests on the road, ``/world/<c>/tire_touch``).

    With the rolling tire the trajectory's z_r_c is the locus of the wheel's centre over its track
    (tsfnn.rolling_tire), not the road: the road pad is drawn at the road's own height under the contact centre
    and the track profiles from the road itself, the wheel with ``[tire] radius`` R, its centre at R + z_u_c (the
    chassis and the suspension's top raised with it by R less the model's radius). The tire spring still runs from
    z_r_c to the hub: z_r_c is the spring's other end in the model (the contact tire driven by the locus); where
    the wheel rests on the road ahead of or behind the contact centre, that end is above the pad, and the spring's
    foot floats above it.
    """
    import rerun as rr
    from scipy.spatial.transform import Rotation

    tf = rr.TimeColumn(TIMELINE, duration=t[frames])
    z = cols["z"][frames]
    theta = cols["theta"][frames]
    phi = cols["phi"][frames] if "phi" in cols else np.zeros_like(theta)
    quat = Rotation.from_euler("YX", np.column_stack([theta, phi])).as_quat()  # (frames, 4) x, y, z, w
    radius = _vehicle_wheel_radius_m(config)  # m
    # the rolling tire's wheel centre at R instead of the model's radius raises the chassis by the same: the
    # suspension between hub and mount keeps the drawing's length at rest, whatever the radius
    lift = radius - wheel_radius_m(vehicle_type(config))  # m
    xyz = np.column_stack([np.zeros_like(z), np.zeros_like(z), CG_HEIGHT_M + lift + z])
    rec.send_columns("/world/chassis", indexes=[tf], columns=rr.Transform3D.columns(translation=xyz, quaternion=quat))
    pos = corner_positions(config)
    scale = force_scale if force_scale is not None else 0.3 / float(config.vehicle.u_max)
    surfaces = _track_surfaces(config, corners, t)
    speed = _vehicle_speed(config)
    for c in corners:
        x, y = pos[c]
        zr, zu, zs = cols[f"z_r_{c}"][frames], cols[f"z_u_{c}"][frames], cols[f"z_s_{c}"][frames]
        one = np.ones_like(zr)
        pad = zr
        if surfaces:  # the rolling tire: the pad on the road under the contact centre, the touching point marked
            lag = config.vehicle.rear_lag_s if c.startswith("r") else 0.0
            track = surfaces[CORNER_TRACK[c]]
            pad = track(t[frames] - lag)
            xi, z_touch = _touch_points(lambda q, track=track, lag=lag: track(q - lag), t[frames], radius, speed)
            ent = f"/world/{c}/tire_touch"
            rec.log(ent, rr.Points3D.from_fields(colors=[(230, 90, 20)], radii=[0.012]), static=True)
            xyz = np.column_stack([x + xi, (y + _SIDE_M) * one, z_touch + 0.002])  # on the track's profile line
            rec.send_columns(ent, indexes=[tf], columns=rr.Points3D.columns(positions=xyz))
        for body, height in (("road", pad), ("wheel", radius + zu)):
            xyz = np.column_stack([x * one, y * one, height])
            rec.send_columns(f"/world/{c}/{body}", indexes=[tf], columns=rr.Transform3D.columns(translation=xyz))
        hub, mount = radius + zu, _MOUNT_HEIGHT_M + lift + zs
        k_a, k_t = cols[f"K_a_{c}"], cols[f"K_t_{c}"]
        # Nominal = the corner's configured value, so a fault at this corner (and only there, at t = 0 too) turns
        # its coil red.
        k_a0, k_t0 = config.vehicle.corner_value("K_a", c), config.vehicle.corner_value("K_t", c)
        _log_spring(rec, f"{c}/suspension_spring", hub, mount, (x + 0.1, y + _SIDE_M), tf, t, k_a, f"K_a_{c}", k_a0)
        _log_spring(rec, f"{c}/tire_spring", zr, hub, (x, y + _SIDE_M), tf, t, k_t, f"K_t_{c}", k_t0)
        u = cols[f"u_{c}"][frames]
        origins = np.column_stack([(x - 0.1) * one, (y + _SIDE_M) * one, mount])
        vec = np.column_stack([0 * one, 0 * one, scale * u])
        ent = f"/world/{c}/actuator_force"
        rec.log(ent, rr.Arrows3D.from_fields(colors=[(140, 50, 200)], radii=[0.015]), static=True)
        rec.send_columns(ent, indexes=[tf], columns=rr.Arrows3D.columns(origins=origins, vectors=vec))
    _log_track_profiles(rec, config, corners, cols, t, frames, tf, surfaces)


def _log_track_profiles(rec, config, corners, cols, t, frames, tf, surfaces=None) -> None:
    """The road of each track along the car, from behind the rear axle to ahead of the front one, 4 cm apart.

    The point at x (from the CG) is under the front axle (x = a) at t + (x - a) / speed. The front wheel's z_r
    gives the track at the times of the run; the rear wheel's (which sees it (a + b) / speed later) gives the part
    the front wheel passed before the run began. ``surfaces`` (:func:`_track_surfaces`, the rolling tire, whose
    z_r is the wheel's locus): each track's road itself, everywhere along the car.
    """
    import rerun as rr

    v = config.vehicle
    a, b = float(v.a), float(v.b)
    speed = _vehicle_speed(config)
    lag = v.rear_lag_s
    pos = corner_positions(config)
    x = np.arange(-b - 1.5, a + 1.5 + 1e-9, 0.04)  # (m,)
    tq = t[frames][:, None] + (x[None, :] - a) / speed  # (frames, m)
    for track in ("left", "right"):
        front = [c for c in corners if CORNER_TRACK[c] == track and pos[c][0] > 0]
        rear = [c for c in corners if CORNER_TRACK[c] == track and pos[c][0] < 0]
        if not front:
            continue
        before = t - lag < t[0]
        ts = np.concatenate([t[before] - lag, t]) if rear else t
        zs = (
            np.concatenate([cols[f"z_r_{rear[0]}"][before], cols[f"z_r_{front[0]}"]])
            if rear
            else cols[f"z_r_{front[0]}"]
        )
        if surfaces:
            known = np.ones(tq.shape, dtype=bool)
            z = surfaces[track](tq)
        else:
            known = (tq >= ts[0]) & (tq <= ts[-1])
            z = np.interp(tq, ts, zs)
        pts = np.zeros(tq.shape + (3,), dtype=np.float32)
        pts[..., 0] = x
        pts[..., 1] = pos[front[0]][1] + _SIDE_M
        pts[..., 2] = z + 0.002
        ent = f"/world/road_profile/{track}"
        rec.log(ent, rr.LineStrips3D.from_fields(colors=[(250, 220, 60)], radii=[-2.0]), static=True)
        rec.send_columns(ent, indexes=[tf], columns=[_strips_column(pts[known], known.sum(axis=1))])


def build_vehicle_blueprint(corners: tuple[str, ...], internals: tuple[str, ...] = (), *, eye=None):
    """The layout of a half or full car's recording.

    Tab **vehicle (Figs. 4-7 per corner)**: the 3D view over heave, pitch and roll and the event log, beside a grid
    with a column per corner and the rows body z_s_c (Fig. 4), travel z_s_c - z_u_c, tire load F_z_c (Fig. 6) and
    force u_c with u_cmd_c (Fig. 7), each with its event markers. Tab **body and wheels**: heave, pitch, roll, their
    accelerations, the wheels, the travel of every corner overlaid. Tab **controller internals**: a plot per corner
    (its ``*_<c>`` internals) and one for any other. Tab **other signals**: road, velocities, coefficients.
    """
    import rerun.blueprint as rrb

    full = len(corners) == 4
    rows = (
        ("z_s", "body z_s (Fig. 4), m", lambda c: [f"/signals/z_s_{c}"]),
        ("travel", "travel z_s - z_u, m", lambda c: [f"/derived/travel_{c}"]),
        ("F_z", "tire load F_z (Fig. 6), N", lambda c: [f"/signals/F_z_{c}"]),
        ("u", "force u (Fig. 7), N", lambda c: [f"/signals/u_{c}", f"/signals/u_cmd_{c}"]),
    )
    grid = [
        rrb.TimeSeriesView(
            name=f"{c}: {title}",
            origin="/",
            contents=ents(c) + [f"/markers/{key}_{c}/**"],
            plot_legend=rrb.PlotLegend(visible=False),
        )
        for key, title, ents in rows
        for c in corners
    ]
    if eye is None:
        eye = [2.2, -3.0, 1.3] if full else [2.0, -2.6, 1.1]
    scene = rrb.Spatial3DView(
        name="full car" if full else "half car",
        origin="/world",
        eye_controls=rrb.EyeControls3D(position=list(eye), look_target=[-0.4, 0.0, 0.45], eye_up=[0.0, 0.0, 1.0]),
        line_grid=rrb.LineGrid3D(visible=False),
        background=(222, 226, 232),
    )
    body = ["/signals/z", "/signals/theta"] + (["/signals/phi"] if full else [])
    left = rrb.Vertical(
        scene,
        rrb.TimeSeriesView(
            name="heave z (m), pitch theta" + (", roll phi" if full else "") + " (rad)", origin="/", contents=body
        ),
        rrb.TextLogView(name="events", origin="/events"),
        row_shares=[4, 2, 1],
    )
    run_tab = rrb.Horizontal(
        left, rrb.Grid(*grid, grid_columns=len(corners)), column_shares=[2, 3], name="vehicle (Figs. 4-7 per corner)"
    )
    every = lambda fmt: [fmt.format(c) for c in corners]  # noqa: E731
    body_tab = rrb.Grid(
        *[
            rrb.TimeSeriesView(name=name, origin="/", contents=ents)
            for name, ents in (
                ("heave z (m)", ["/signals/z"]),
                ("pitch theta" + (", roll phi" if full else "") + " (rad)", body[1:]),
                ("heave acceleration ddz (m/s^2)", ["/signals/ddz"]),
                (
                    "ddtheta" + (", ddphi" if full else "") + " (rad/s^2)",
                    ["/signals/ddtheta"] + (["/signals/ddphi"] if full else []),
                ),
                ("wheels z_u (m)", every("/signals/z_u_{}")),
                ("travel z_s - z_u, every corner (m)", every("/derived/travel_{}")),
            )
        ],
        grid_columns=2,
        name="body and wheels",
    )
    from .linear_model import A_HAT_SIGNALS

    plots = []
    for c in corners:
        mine = [n for n in internals if _split_corner(n, (c,)) is not None]
        a_hat = [f"{s}_{c}" for s in A_HAT_SIGNALS]
        if all(s in mine for s in a_hat):  # logged as /internals/A_hat_<c>, with A_hat_norm_<c>
            mine = [n for n in mine if n not in a_hat]
            plots.append(
                rrb.TimeSeriesView(
                    name=f"{c}: A_hat entries and ||A_hat||_F",
                    origin="/",
                    contents=[f"/internals/A_hat_{c}", f"/internals/A_hat_norm_{c}"],
                )
            )
        if mine:
            plots.append(
                rrb.TimeSeriesView(
                    name=f"{c}: controller internals", origin="/", contents=[f"/internals/{n}" for n in mine]
                )
            )
    rest = [n for n in internals if _split_corner(n, corners) is None]
    if rest:
        plots.append(
            rrb.TimeSeriesView(name="controller internals", origin="/", contents=[f"/internals/{n}" for n in rest])
        )
    other_tab = rrb.Grid(
        *[
            rrb.TimeSeriesView(name=name, origin="/", contents=ents)
            for name, ents in (
                ("road z_r under each wheel (m)", every("/signals/z_r_{}")),
                ("road rate dz_r (m/s)", every("/signals/dz_r_{}")),
                ("body velocity dz_s above each wheel (m/s)", every("/signals/dz_s_{}")),
                ("wheel velocity dz_u (m/s)", every("/signals/dz_u_{}")),
                ("stiffness K_a, K_t (N/m)", every("/signals/K_a_{}") + every("/signals/K_t_{}")),
                ("damping C_a, C_t (N s/m)", every("/signals/C_a_{}") + every("/signals/C_t_{}")),
            )
        ],
        grid_columns=2,
        name="other signals",
    )
    tabs = [run_tab, body_tab] + ([rrb.Grid(*plots, grid_columns=2, name="controller internals")] if plots else [])
    return rrb.Blueprint(
        rrb.Tabs(*tabs, other_tab, active_tab=0),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="expanded", timeline=TIMELINE),
    )


# --------------------------------------------------------------------------------------------- viewing


def _has_display() -> bool:
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True  # macOS and Windows always have a window server for a logged-in user


def _viewer_exe() -> str:
    """The viewer binary that rerun-sdk ships (what `python -m rerun_cli` runs), called directly so that the
    process we start is the viewer itself (a wrapper's child would outlive a terminate())."""
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        return override
    try:
        import rerun_cli

        here = Path(rerun_cli.__file__).parent
        for candidate in (here / "Rerun.app" / "Contents" / "MacOS" / "Rerun", here / "rerun.exe", here / "rerun"):
            if candidate.is_file():
                return str(candidate)
    except ImportError:
        pass
    exe = shutil.which("rerun")
    if exe is None:
        raise FileNotFoundError("the rerun viewer is not installed (pip install rerun-sdk==0.41.*)")
    return exe


def view(path: str | Path, *, block: bool = True) -> subprocess.Popen | None:
    """Open the rerun viewer on an ``.rrd`` file or a run folder's ``recording.rrd``.

    Raises FileNotFoundError when there is no recording there, and :class:`NoDisplayError` (whose message says how
    to view the file elsewhere) when no display is available. With ``block`` it waits for the viewer to close;
    otherwise it returns the viewer's process.
    """
    file = recording_path(path)
    if not _has_display():
        raise NoDisplayError(
            f"no display here (neither DISPLAY nor WAYLAND_DISPLAY is set), so the rerun viewer cannot open; "
            f"copy {file} to a machine with a screen and run `rerun {file.name}` there "
            f"(the viewer comes with `pip install rerun-sdk==0.41.*`)"
        )
    proc = subprocess.Popen([_viewer_exe(), str(file)])
    if block:
        proc.wait()
        return None
    return proc
