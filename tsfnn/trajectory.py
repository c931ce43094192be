"""What a run returns: the :class:`Trajectory` (columnar arrays, one row per physics step) and, when it stopped
early, its :class:`Divergence` (when, the state, why, and a hint from :mod:`tsfnn.diagnostics`).

Plain data, no MuJoCo: the loop (:mod:`tsfnn.sim`) builds them; metrics, figures, recordings and run folders read
them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .config import CORNERS, STATE_NAMES
from .vehicle_interface import vehicle_type

__all__ = [
    "Trajectory",
    "Divergence",
    "COLUMNS",
    "MEASURED_COLUMNS",
    "BUMP_COLUMN",
    "STATE_COLUMNS",
    "CORNER_COLUMNS",
    "vehicle_columns",
    "measured_columns",
    "unit_of",
]

#: Trajectory columns in the run-folder contract's order, all SI: s, m, m/s, m/s^2, N, N/m, N s/m.
COLUMNS = ("t", "z_s", "dz_s", "z_u", "dz_u", "z_r", "dz_r", "ddz_s", "u_cmd", "u", "F_z", "K_a", "C_a", "K_t", "C_t")
#: The state x = [z_s, dz_s, z_u, dz_u] (m, m/s, m, m/s) among the columns.
STATE_COLUMNS = ("z_s", "dz_s", "z_u", "dz_u")
#: Extra columns after :data:`COLUMNS` when ``[sensors]`` is on: the state the controller saw (m, m/s, m, m/s).
MEASURED_COLUMNS = ("z_s_meas", "dz_s_meas", "z_u_meas", "dz_u_meas")
#: Extra column when ``[suspension] travel_limit`` is set: the bump stop force (N, > 0 pushes the chassis up).
BUMP_COLUMN = "F_bump"

#: The half and full car's columns of each corner c, suffixed ``_c`` (z_s_c is the chassis point above wheel c).
CORNER_COLUMNS = ("z_s", "dz_s", "z_u", "dz_u", "z_r", "dz_r", "u_cmd", "u", "F_z", "K_a", "C_a", "K_t", "C_t")
_CHASSIS = {
    "half_car": ("z", "dz", "theta", "dtheta", "ddz", "ddtheta"),
    "full_car": ("z", "dz", "theta", "dtheta", "phi", "dphi", "ddz", "ddtheta", "ddphi"),
}
_UNITS = {
    "t": "s",
    "z": "m", "dz": "m/s", "ddz": "m/s^2", "theta": "rad", "dtheta": "rad/s", "ddtheta": "rad/s^2",
    "phi": "rad", "dphi": "rad/s", "ddphi": "rad/s^2",
    "z_s": "m", "dz_s": "m/s", "z_u": "m", "dz_u": "m/s", "z_r": "m", "dz_r": "m/s", "ddz_s": "m/s^2",
    "u_cmd": "N", "u": "N", "F_z": "N", "F_bump": "N",
    "K_a": "N/m", "C_a": "N s/m", "K_t": "N/m", "C_t": "N s/m",
}  # fmt: skip


def unit_of(column: str) -> str:
    """The SI unit of a trajectory column or state name (quarter car, half car, full car; ``*_meas`` too)."""
    if column in _UNITS:
        return _UNITS[column]
    base = column.removesuffix("_meas")
    if base != column:
        return unit_of(base)
    head, _, corner = column.rpartition("_")
    if head and corner in CORNERS["full_car"] + CORNERS["half_car"]:
        return unit_of(head)
    raise KeyError(column)


def measured_columns(kind: str) -> tuple[str, ...]:
    """The columns ``[sensors]`` adds: the state the controller saw, one per state of the vehicle (its unit):
    :data:`MEASURED_COLUMNS` for the quarter car, ``<state>_meas`` for each of a half or full car's states
    (``z_meas``, ``theta_meas``, ``z_u_fl_meas``, ..., ``dz_u_rr_meas``)."""
    if kind == "quarter_car":
        return MEASURED_COLUMNS
    return tuple(f"{s}_meas" for s in STATE_NAMES[kind])


def vehicle_columns(kind: str) -> tuple[tuple[str, ...], dict[str, str]]:
    """The trajectory columns of a vehicle type in order, and the unit of each (SI). The quarter car's are
    :data:`COLUMNS`; the half and full car's: t, the chassis (heave, pitch, roll and their rates, then the
    accelerations: ddz is the centre of gravity's, gravity removed), then :data:`CORNER_COLUMNS` per corner."""
    if kind == "quarter_car":
        names = COLUMNS
    else:
        corners = CORNERS[kind]
        names = ("t",) + _CHASSIS[kind] + tuple(f"{name}_{k}" for k in corners for name in CORNER_COLUMNS)
    return names, {c: unit_of(c) for c in names}


@dataclass
class Divergence:
    """Why and when a run stopped early: time (s), the state then (the plant's ``state_names``, SI units: for the
    quarter car z_s, dz_s, z_u, dz_u in m, m/s), the reason, and a hint of what to change
    (``tsfnn.diagnostics.diagnose`` writes it; empty until then)."""

    time_s: float
    state: tuple[float, ...]
    reason: str
    hint: str = ""
    state_names: tuple[str, ...] = STATE_COLUMNS

    def message(self) -> str:
        state = ", ".join(f"{n} = {v:.4g} {unit_of(n)}" for n, v in zip(self.state_names, self.state))
        return f"simulation diverged at t = {self.time_s:.6g} s: {self.reason}; state {state}" + (
            f"; hint: {self.hint}" if self.hint else ""
        )


@dataclass
class Trajectory:
    """Columnar result of a run: one row per physics step, arrays of equal length.

    ``columns`` holds the :data:`COLUMNS` first, then :data:`MEASURED_COLUMNS` with sensors and ``F_bump`` with bump
    stops (``column_names`` in order); ``signals`` the controller's internals (held between control steps);
    ``events`` (time s, label) of the faults and road features; ``divergence`` is None for a run that completed;
    ``wall_time_s`` the time spent simulating (s; one-time compilation excluded); ``warnings`` MuJoCo's warning
    counts by name; ``config`` what ran.
    """

    columns: dict[str, np.ndarray]
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    events: list[tuple[float, str]] = field(default_factory=list)
    divergence: Divergence | None = None
    wall_time_s: float = 0.0
    warnings: dict[str, int] = field(default_factory=dict)
    config: Any = None  # the ExperimentConfig that ran (a controller object given to the run named by its class)

    def __getitem__(self, name: str) -> np.ndarray:
        if name in self.columns:
            return self.columns[name]
        return self.signals[name]

    def __len__(self) -> int:
        return len(self.columns["t"])

    @property
    def column_names(self) -> tuple[str, ...]:
        """The contract's :data:`COLUMNS`, then any extra columns of a non-ideal plant, in order."""
        return tuple(self.columns)

    @property
    def state(self) -> np.ndarray:
        """(n, 4) states [z_s, dz_s, z_u, dz_u] of the quarter car."""
        return np.column_stack([self.columns[c] for c in STATE_COLUMNS])

    @property
    def vehicle_type(self) -> str:
        """Which vehicle ran: ``config.vehicle.type``, else what the columns hold
        (:func:`tsfnn.vehicle_interface.vehicle_type`)."""
        return vehicle_type(self.config, self.columns)
