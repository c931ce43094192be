"""The plant interface every vehicle implements, and the vehicle facts a reader of a run needs without a MuJoCo model.

The quarter car is the vehicle of one corner, named ``""`` (its trajectory columns carry no corner suffix); the half
car has the corners ``f, r`` and the full car ``fl, fr, rl, rr`` (:data:`tsfnn.config.CORNERS`, which the
configuration checks a fault's corner against). :class:`Plant` is what the loop (:mod:`tsfnn.sim`), the per-corner
controllers (:class:`tsfnn.controllers.base.PerCorner`) and the Gymnasium environment use of a plant;
:class:`tsfnn.plant.QuarterCar`, :class:`tsfnn.vehicles.HalfCar` and :class:`tsfnn.vehicles.FullCar` implement it,
and :class:`MujocoPlant` holds what they share.

Each vehicle fact has one owner here, which every other module asks:

=====================================  ====================================================================
fact                                   owner
=====================================  ====================================================================
which vehicle a run is                 :func:`vehicle_type` (``config.vehicle.type``, else the columns)
the corners and their column suffix    :data:`CORNERS` (:mod:`tsfnn.config`'s), :func:`corner_column`
static loads (suspension, tire)        :func:`static_loads_N` (the plants' rest lengths, eq. (2), metrics)
F_z of eq. (2)                         :func:`tire_load_N`
the colour of each corner              :data:`CORNER_COLOURS` (figures and recordings)
the road track under each corner       :data:`CORNER_TRACK` (the loop's roads, the recordings' profiles)
where each corner is                   :func:`corner_positions` (the plants' lever arms, the recordings)
the wheel radius                       :func:`wheel_radius_m`, read from the vehicle's MJCF file
                                       (:func:`tire_radius_m` from a compiled model)
=====================================  ====================================================================

The static loads: the suspension of corner c carries the sprung mass's share F_a_c and its tire F_a_c + m_us_c g.
The quarter car's suspension carries m_s g and its tire (m_s + m_us) g (eq. (2) with the total mass of Table 1). A
half or full car's chassis is in force and moment balance about its centre of gravity (on the centre line): the
front axle carries m_s g b / (a + b), the rear m_s g a / (a + b), each split equally between left and right; the half
car is the left half of the car (half the sprung mass on one wheel per axle), so either way a front wheel's
suspension carries (m_s / 2) g b / (a + b).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from .config import CORNERS, VEHICLE_TYPES

__all__ = [
    "Plant",
    "MujocoPlant",
    "VEHICLE_TYPES",
    "CORNERS",
    "CORNER_COLOURS",
    "CORNER_TRACK",
    "MODEL_FILES",
    "vehicle_type",
    "corner_column",
    "corner_positions",
    "static_loads_N",
    "static_tire_loads_N",
    "tire_load_N",
    "wheel_radius_m",
    "tire_radius_m",
    "apply_fault_set",
]

_MODEL_DIR = Path(__file__).resolve().parent.parent / "models"
#: The MJCF file of each vehicle (the plants' default model).
MODEL_FILES = {kind: _MODEL_DIR / f"{kind}.xml" for kind in VEHICLE_TYPES}
#: The wheel's visual cylinder in each model file (the corner name follows the underscore on a vehicle).
_TIRE_GEOM = {"quarter_car": "wheel_tire", "half_car": "tire_{}", "full_car": "tire_{}"}

#: The road track under each corner: fl, rl on the left track, fr, rr on the right one; the half car and the
#: quarter car drive on the left track.
CORNER_TRACK = {"": "left", "f": "left", "r": "left", "fl": "left", "rl": "left", "fr": "right", "rr": "right"}

#: One colour per corner in every view (figures and recordings): tab10, matplotlib's default cycle, as 8-bit RGB.
CORNER_COLOURS = {
    "": (31, 119, 180),
    "f": (31, 119, 180),
    "r": (255, 127, 14),
    "fl": (31, 119, 180),
    "fr": (255, 127, 14),
    "rl": (44, 160, 44),
    "rr": (148, 103, 189),
}


def vehicle_type(config, columns=None) -> str:
    """ "quarter_car", "half_car" or "full_car": ``config.vehicle.type`` where the configuration has one, else what
    ``columns`` (a trajectory's column names) hold (``z_s_fl``: a full car), else the quarter car."""
    kind = getattr(getattr(config, "vehicle", None), "type", None)
    if kind:
        return str(kind)
    if columns is not None:
        return "full_car" if "z_s_fl" in columns else "half_car" if "z_s_f" in columns else "quarter_car"
    return "quarter_car"


def corner_column(name: str, corner: str) -> str:
    """The trajectory column of quantity ``name`` at ``corner``: ``z_s_fl``; the quarter car's corner ``""`` adds no
    suffix (``z_s``)."""
    return f"{name}_{corner}" if corner else name


def corner_positions(vehicle, kind: str | None = None) -> dict[str, tuple[float, float]]:
    """(x, y) of each corner of a half or full car from its centre of gravity (m; x forward, y left): the front
    axle at a, the rear at -b, the left wheels at + track / 2 and the right ones at - track / 2 of their axle; the
    half car's wheels on the centre line (y = 0). ``vehicle``: a ``[vehicle]`` (or an experiment); ``kind``:
    default its type."""
    v = _vehicle_section(vehicle)
    kind = kind or str(v.type)
    out = {}
    for c in CORNERS[kind]:
        front = c.startswith("f")
        track = float(v.track_front if front else v.track_rear)
        side = 0.0 if kind == "half_car" else (0.5 if c.endswith("l") else -0.5)
        out[c] = (float(v.a) if front else -float(v.b), side * track)
    return out


def static_loads_N(config, kind: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(suspension, tire): each corner's static preloads (N), (n_corners,) each in corner order (module docstring).

    ``config`` is an experiment (its ``[vehicle]``, and for the quarter car the plant driven: ``truth_plant``, i.e.
    ``[plant]`` with the ``[mismatch]`` masses, or ``plant``), a :class:`tsfnn.config.VehicleConfig` or a
    :class:`tsfnn.config.PlantConfig` itself. ``kind``: the vehicle type (default the configuration's); a full
    car's ``[vehicle]`` read as a ``"half_car"`` gives the half car's loads.
    """
    v = _vehicle_section(config)
    kind = kind or str(getattr(v, "type", None) or "quarter_car")
    if kind == "quarter_car":
        p = getattr(config, "truth_plant", None) or getattr(config, "plant", None) or config
        return np.array([p.m_s * p.g]), np.array([p.static_tire_load_N])
    names = CORNERS[kind]
    half = kind == "half_car"
    m_body = v.m_s / 2 if half else v.m_s  # the half car is the left half of the car
    axle = {True: m_body * v.g * v.b / (v.a + v.b), False: m_body * v.g * v.a / (v.a + v.b)}  # front, rear
    per_axle_side = 1 if half else 2
    suspension = np.array([axle[c.startswith("f")] / per_axle_side for c in names])
    m_us = np.array([v.corner_value("m_us", c) for c in names])
    return suspension, suspension + m_us * v.g


def static_tire_loads_N(config, kind: str | None = None) -> dict[str, float]:
    """Each corner's static tire load (N) by corner name (``""`` for the quarter car): the static share of eq. (2)
    (:func:`static_loads_N`, whose arguments these are)."""
    v = _vehicle_section(config)
    kind = kind or str(getattr(v, "type", None) or "quarter_car")
    return dict(zip(CORNERS[kind], static_loads_N(config, kind)[1].tolist()))


def _vehicle_section(config):
    """The ``[vehicle]`` of an experiment, or ``config`` itself when it is one (it has the per-axle masses)."""
    return config if hasattr(config, "m_us_front") else getattr(config, "vehicle", None)


def tire_load_N(static_N: float, K_t, C_t, z_u, z_r, dz_u, dz_r) -> np.ndarray:
    """F_z = static - K_t (z_u - z_r) - C_t (dz_u - dz_r), eq. (2) (N), row by row with the coefficients in force at
    each row; in chunks, so that no temporary is the length of the run."""
    out = np.empty(z_u.size)
    for i in range(0, z_u.size, 8192):
        j = slice(i, i + 8192)
        out[j] = static_N - K_t[j] * (z_u[j] - z_r[j]) - C_t[j] * (dz_u[j] - dz_r[j])
    return out


@functools.cache
def wheel_radius_m(kind: str, model_path: str | None = None) -> float:
    """The wheel radius (m) of a vehicle type: its tire cylinder's in the MJCF file (every wheel of a model is the
    same; the first corner's is read)."""
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(model_path or MODEL_FILES[kind]))
    return tire_radius_m(m, kind)


def tire_radius_m(model, kind: str) -> float:
    """The wheel radius (m) of a compiled model of ``kind``: its first tire cylinder's size."""
    import mujoco

    name = _TIRE_GEOM[kind].format(CORNERS[kind][0])
    g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
    if g < 0:
        raise ValueError(f"the {kind} model has no geom {name!r} (its wheel)")
    return float(model.geom_size[g, 0])


def apply_fault_set(plant, faults) -> None:
    """Apply ``faults`` (``[[faults]]`` entries, :class:`tsfnn.config.FaultConfig`) to ``plant`` in order, each at
    its corners (the run's fault application, :func:`tsfnn.config.fault_sets`)."""
    for fault in faults:
        plant.apply_fault(fault.factors, fault.corners(plant.corner_names))


@runtime_checkable
class Plant(Protocol):
    """A vehicle in MuJoCo, as the loop, the per-corner controllers and the environment use it.

    Channels (names, in order): ``state_names`` of x (SI, deviations from the static equilibrium), ``input_names``
    (one per actuator, the order of a controller's forces; > 0 pushes the chassis up and the wheel down),
    ``road_names`` (z_r, dz_r of each wheel), ``corner_names`` (``("",)`` for the quarter car),
    ``chassis_names`` (the chassis' own coordinates; none for the quarter car, whose chassis is its corner's),
    ``acceleration_names`` (the trajectory columns of the acceleration sensors, the first proper: + g at rest).

    The loop's addresses: ``road_adr`` (qpos, qvel: an index, or a slice of one per wheel), ``state_adr`` (x in
    qpos ++ qvel), ``acceleration_sel`` (sensordata: an index, or a list), ``force_sensor_adr``,
    ``tire_sensor_adr``, ``bump_sensor_adr`` (-1 where the plant has none; a vehicle's are one per corner, and
    -1 at a corner whose axle has no bump stops); ``contact_tire``, ``bump_stops``.
    """

    TYPE: str
    model: object
    data: object
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    road_names: tuple[str, ...]
    corner_names: tuple[str, ...]
    chassis_names: tuple[str, ...]
    acceleration_names: tuple[str, ...]
    road_adr: tuple
    state_adr: tuple[int, ...]
    acceleration_sel: object
    force_sensor_adr: int
    tire_sensor_adr: int
    bump_sensor_adr: int
    contact_tire: bool
    bump_stops: bool
    gravity_mps2: float
    static_suspension_loads_N: np.ndarray
    static_tire_loads_N: np.ndarray
    wheel_radius_m: float

    def reset(self, x0=None) -> None:
        """Static equilibrium plus the deviation ``x0`` (``state_names``); the roads at rest at 0."""

    def set_state(self, x) -> None: ...

    def state(self) -> np.ndarray:
        """x in ``state_names`` order, a new array."""

    def set_road(self, z_r, dz_r) -> None:
        """The road under each wheel (corner order): heights (m) and rates (m/s)."""

    def step(self) -> None: ...

    def coefficient_vector(self) -> np.ndarray:
        """[K_a, C_a, K_t, C_t] of each corner in corner order (4 n_corners), a new array."""

    def apply_fault(self, factors: dict[str, float], corners=None) -> None:
        """Multiply the coefficients of ``corners`` (default every corner) by ``factors``."""

    def linear_model(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, E) of dx/dt = A x + B u + E w with the coefficients in force."""

    def corner_states(self, x) -> np.ndarray:
        """Each corner's [z_s_c, dz_s_c, z_u_c, dz_u_c] from one state x, (n_corners, 4)."""

    def corner_state_columns(self, x: np.ndarray) -> list[tuple[np.ndarray, ...]]:
        """Each corner's (z_s_c, dz_s_c, z_u_c, dz_u_c) columns from logged states x (n, len(state_names))."""

    def corner_plants(self) -> tuple:
        """Each corner's nominal quarter car (:class:`tsfnn.config.PlantConfig`)."""

    def warnings(self) -> dict[str, int]:
        """MuJoCo warnings raised so far, by name (empty when none)."""


class MujocoPlant:
    """What every plant shares: stepping its MuJoCo model and reporting MuJoCo's warnings."""

    model: object
    data: object

    def step(self) -> None:
        import mujoco

        mujoco.mj_step(self.model, self.data)

    def warnings(self) -> dict[str, int]:
        """MuJoCo warnings raised so far, by name (empty when none)."""
        import mujoco

        out = {}
        for name in dir(mujoco.mjtWarning):
            if not name.startswith("mjWARN_"):
                continue
            n = int(self.data.warning[int(getattr(mujoco.mjtWarning, name))].number)
            if n:
                out[name] = n
        return out
