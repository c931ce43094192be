"""Experiment configuration: the sections of an experiment file as frozen dataclasses, and their composition.

An experiment file has the sections ``[sim]``, ``[plant]``, ``[road]``, ``[[faults]]`` and ``[controller]`` (see
``experiments/paper.toml``). Every section is a frozen dataclass whose defaults are the paper's values. Each module
owns the dataclass of its concept (the road's in :mod:`tsfnn.road`, each controller's in its own file); the generic
machinery (coercion, ``from_mapping``/``to_mapping``, TOML, ``--set`` overrides) is :mod:`tsfnn.configtools`, whose
public names this module re-exports; this module owns the composition.

Every check raises :class:`ConfigError` whose message names the dotted key and the reason, e.g.
``plant.m_s: must be > 0, got -1.0``. The command line prints that one line and exits with code 2.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from . import configtools
from .configtools import (
    ConfigError,
    coerce,
    config_hash,
    dumps_toml,
    from_mapping,
    parse_overrides,
    read_toml,
    require,
    require_positive,
    to_mapping,
    toml_value,
    unknown_key,
)

__all__ = [
    "ConfigError",
    "SimConfig",
    "PlantConfig",
    "FaultConfig",
    "ActuatorConfig",
    "SensorConfig",
    "TireConfig",
    "SuspensionConfig",
    "MismatchConfig",
    "MetricsConfig",
    "VehicleConfig",
    "VEHICLE_TYPES",
    "CORNERS",
    "AXLES",
    "axle_of",
    "ExperimentConfig",
    "from_mapping",
    "load_experiment",
    "parse_overrides",
    "apply_overrides",
    "experiment_from_mapping",
    "config_hash",
    "unreached_events",
    "fault_sets",
    "to_mapping",
    "dumps_toml",
    "require",
    "read_toml",
    "toml_value",
]


# --------------------------------------------------------------------------------------------- sections


@dataclass(frozen=True)
class SimConfig:
    """``[sim]``: time base and initial state."""

    duration: float = 20.0  # s
    dt: float = 0.0005  # physics step, s
    control_period: float = 0.001  # s, an integer multiple of dt
    integrator: Literal["RK4", "Euler", "implicitfast", "implicit"] = "RK4"
    # the quarter car's [z_s m, dz_s m/s, z_u m, dz_u m/s]; a vehicle's state_names (tsfnn.vehicles), e.g. 14 numbers;
    # unset: at rest, zeros as many as the vehicle's state (ExperimentConfig fills them in). The paper's x0 =
    # [0.02, 0.02, 0.02, 0.02] is stated by experiments/paper.toml.
    initial_state: tuple[float, ...] | None = None
    seed: int = 0
    divergence_limit: float = 10.0  # m or m/s: |state| beyond this stops the run as diverged

    def validate(self) -> None:
        require_positive(self, "duration", "dt", "control_period", "divergence_limit")
        ratio = self.control_period / self.dt
        require(
            math.isfinite(ratio) and abs(ratio - round(ratio)) < 1e-9 * max(1.0, ratio) and round(ratio) >= 1,
            "control_period",
            f"must be an integer multiple of sim.dt = {self.dt!r}, got {self.control_period!r}",
        )
        require(self.duration >= self.dt, "duration", f"must be at least sim.dt = {self.dt!r}, got {self.duration!r}")
        require(self.duration / self.dt <= 2e8, "duration", f"gives {self.duration / self.dt:.3g} steps; at most 2e8")
        require(
            0 <= self.seed < 2**63,
            "seed",
            f"must be an integer from 0 to 2**63 - 1 (stored as int64), got {self.seed!r}",
        )

    @property
    def n_steps(self) -> int:
        """Number of physics steps (rows of the trajectory)."""
        return int(round(self.duration / self.dt))

    @property
    def control_every(self) -> int:
        """Physics steps per control period."""
        return int(round(self.control_period / self.dt))

    def first_row(self, time_s: float) -> int:
        """The first row at or after ``time_s``: where a fault at that time takes effect and a road feature that
        begins then is first sampled. Something whose first row is ``n_steps`` or later never happens in the run."""
        rows = time_s / self.dt - 1e-9
        return int(math.ceil(rows)) if rows < 2.0**62 else 2**62  # a time no run reaches, not an OverflowError


@dataclass(frozen=True)
class PlantConfig:
    """``[plant]``: Table 1 of the paper, SI units.

    Table 1 prints C_a and C_t in N/m; they are dampers, so N s/m is read.
    """

    m_s: float = 400.0  # kg, car body (sprung mass)
    m_us: float = 40.0  # kg, wheel (unsprung mass)
    K_a: float = 19960.0  # N/m, suspension spring
    C_a: float = 1050.0  # N s/m, suspension damper
    K_t: float = 175500.0  # N/m, tire spring
    C_t: float = 1500.0  # N s/m, tire damper
    u_max: float = 3000.0  # N, actuator force limit (the paper's text)
    g: float = 9.81  # m/s^2

    def validate(self) -> None:
        require_positive(self, "m_s", "m_us", "K_a", "K_t", "u_max", "g")
        for name in ("C_a", "C_t"):
            value = getattr(self, name)
            require(value >= 0, name, f"must be >= 0, got {value!r}")

    @property
    def static_tire_load_N(self) -> float:
        """(m_s + m_us) g: eq. (2) with the total mass of Table 1 (eq. (3)'s m_us - m_s is negative)."""
        return (self.m_s + self.m_us) * self.g


#: The vehicles the bench simulates (``[vehicle] type``) and the names of their corners (trajectory column suffixes).
VEHICLE_TYPES = ("quarter_car", "half_car", "full_car")
CORNERS = {"quarter_car": ("",), "half_car": ("f", "r"), "full_car": ("fl", "fr", "rl", "rr")}
#: Each corner in words (figure titles, recording labels).
CORNER_WORDS = {
    "f": "front",
    "r": "rear",
    "fl": "front left",
    "fr": "front right",
    "rl": "rear left",
    "rr": "rear right",
}


@dataclass(frozen=True)
class FaultConfig:
    """One ``[[faults]]`` entry: at ``time`` the coefficients are multiplied by the factors (1 = unchanged), at the
    corners named by ``corner`` (a vehicle's corner, a list of them, or ``"all"``; the quarter car has one)."""

    time: float = 10.05  # s
    K_a_factor: float = 1.0
    C_a_factor: float = 1.0
    K_t_factor: float = 1.0
    C_t_factor: float = 1.0
    corner: str | tuple[str, ...] = "all"

    def __post_init__(self) -> None:
        if self.corner == ("all",):  # ["all"] means "all"
            object.__setattr__(self, "corner", "all")

    def validate(self) -> None:
        require(self.time >= 0, "time", f"must be >= 0, got {self.time!r}")
        require_positive(self, "K_a_factor", "K_t_factor")
        for name in ("C_a_factor", "C_t_factor"):
            value = getattr(self, name)
            require(value >= 0, name, f"must be >= 0, got {value!r}")
        names = {c for t in VEHICLE_TYPES for c in CORNERS[t] if c}
        corners = (self.corner,) if isinstance(self.corner, str) else self.corner
        require(len(corners) > 0, "corner", 'must name at least one corner, or be "all"')
        # a corner named twice would get the factors twice (x2500 for a x50 fault)
        require(len(set(corners)) == len(corners), "corner", f"names a corner twice: {self.corner!r}")
        for c in corners:
            require(
                c in names or (c == "all" and corners == ("all",)),
                "corner",
                f'must be "all" or corners among {", ".join(sorted(names))}, got {self.corner!r}',
            )

    def resolved_keys(self) -> tuple[str, ...]:
        """Every key; ``corner`` only when it names corners (a quarter car's fault reads as before)."""
        keys = tuple(f.name for f in dataclasses.fields(self))
        return keys if self.corner != "all" else keys[:-1]

    def corners(self, vehicle_corners: tuple[str, ...]) -> tuple[str, ...]:
        """The corners it breaks among ``vehicle_corners`` (all of them for ``"all"``)."""
        if self.corner == "all":
            return tuple(vehicle_corners)
        return (self.corner,) if isinstance(self.corner, str) else tuple(self.corner)

    @property
    def factors(self) -> dict[str, float]:
        return {"K_a": self.K_a_factor, "C_a": self.C_a_factor, "K_t": self.K_t_factor, "C_t": self.C_t_factor}


# Non-ideal plant (docs/fidelity.md). Every default is the ideal plant of the paper: the scenario is unchanged, bit
# for bit, unless a section asks. The checks against sim.dt are in ExperimentConfig.validate.


#: The axles of the per-axle overrides ``<key>_front`` and ``<key>_rear`` of ``[actuator]`` and ``[suspension]``.
AXLES = ("front", "rear")


def axle_of(corner: str) -> str:
    """The axle of a half or full car's ``corner``: ``"front"`` for f, fl, fr, ``"rear"`` for r, rl, rr."""
    return "front" if corner.startswith("f") else "rear"


class _AxleOverrides:
    """Per-axle overrides of a non-ideal section on the half and full car: each key in ``AXLE_KEYS`` has the
    optional fields ``<key>_front`` and ``<key>_rear`` (None: the section's own value at that axle). The quarter
    car (one corner) refuses them by name (:meth:`ExperimentConfig.validate`).

    An override only replaces a value, so None in an override never means "none" where the key's own None does
    (``rate_limit``, ``travel_limit``: unlimited): an axle is unlimited when neither the section's key nor its own
    override is set. To limit one axle alone, set its override and leave the section's key out."""

    AXLE_KEYS: tuple[str, ...] = ()

    def axle_value(self, key: str, axle: str) -> Any:
        """``key``'s value at ``axle`` (``"front"``, ``"rear"``): its override if set, else the section's."""
        value = getattr(self, f"{key}_{axle}")
        return getattr(self, key) if value is None else value

    def at_axle(self, axle: str):
        """The section's plain values at ``axle``: the same section with every override resolved and unset."""
        plain = {k: self.axle_value(k, axle) for k in self.AXLE_KEYS}
        plain.update({f"{k}_{a}": None for k in self.AXLE_KEYS for a in AXLES})
        return dataclasses.replace(self, **plain)

    def at_corner(self, corner: str):
        """The section's plain values at ``corner`` (a vehicle's f, r, fl, fr, rl, rr: :func:`axle_of`); the
        quarter car's ``""`` is the section as written."""
        return self.at_axle(axle_of(corner)) if corner else self

    def overrides(self) -> tuple[str, ...]:
        """The names of the overrides that are set."""
        return tuple(f"{k}_{a}" for k in self.AXLE_KEYS for a in AXLES if getattr(self, f"{k}_{a}") is not None)

    def values_of(self, key: str) -> tuple[tuple[str, Any], ...]:
        """(name, value) of ``key`` and of each of its overrides that is set: what a check of ``key`` checks."""
        return ((key, getattr(self, key)),) + tuple(
            (f"{key}_{a}", getattr(self, f"{key}_{a}")) for a in AXLES if getattr(self, f"{key}_{a}") is not None
        )

    def resolved_keys(self) -> tuple[str, ...]:
        """The section's own keys, and the overrides only when set (a resolved config without them reads as
        before)."""
        own = tuple(f.name for f in dataclasses.fields(self) if not f.name.endswith(("_front", "_rear")))
        return own + self.overrides()


@dataclass(frozen=True)
class ActuatorConfig(_AxleOverrides):
    """``[actuator]``: the force does not appear the instant it is asked for.

    command -> saturation +-u_max -> rate limit (per physics step) -> dead time -> first-order lag -> force; on a
    half or full car the same at every corner's actuator, each its own, unless an axle's ``<key>_front`` /
    ``<key>_rear`` says otherwise (:class:`_AxleOverrides`: a rear axle without a rate limit while the front has
    one is ``rate_limit_front`` alone).
    """

    time_constant: float = 0.0  # s, first-order lag tau (MuJoCo dyntype="filter"); 0 = none. Hydraulic: ~1/60 s
    rate_limit: float | None = None  # N/s, |du/dt| of the force command; none = unlimited
    delay: float = 0.0  # s, dead time (MuJoCo actuator delay); 0 = none
    # the half and full car's axles; none = the value above
    time_constant_front: float | None = None  # s
    time_constant_rear: float | None = None  # s
    rate_limit_front: float | None = None  # N/s
    rate_limit_rear: float | None = None  # N/s
    delay_front: float | None = None  # s
    delay_rear: float | None = None  # s

    AXLE_KEYS = ("time_constant", "rate_limit", "delay")

    def validate(self) -> None:
        for name, value in self.values_of("time_constant"):
            require(value >= 0, name, f"must be >= 0, got {value!r}")
        for name, value in self.values_of("delay"):
            require(value >= 0, name, f"must be >= 0, got {value!r}")
        for name, value in self.values_of("rate_limit"):
            if value is not None:
                require(value > 0, name, f"must be > 0 (or left out for none), got {value!r}")

    @property
    def ideal(self) -> bool:
        """No lag, rate limit or dead time at any corner."""
        return all(
            a.time_constant == 0 and a.rate_limit is None and a.delay == 0 for a in (self.at_axle(x) for x in AXLES)
        )


@dataclass(frozen=True)
class SensorConfig:
    """``[sensors]``: the controller sees a measured state, not the true one.

    Each sample: y = quantize(x + noise), noise ~ N(0, noise_std^2) per state from a Generator seeded by sim.seed.
    Arrays are per state of the vehicle, in its state order and units: the quarter car's [z_s, dz_s, z_u, dz_u] (m,
    m/s, m, m/s); the half car's 8 and the full car's 14 (``STATE_NAMES``: [z, theta(, phi), z_u_c ...] and their
    rates in m, rad, m and m/s, rad/s, m/s), where the default (four zeros) is zero for every state. The measured
    path is on when ``enabled`` or any strength is non-zero (``enabled = true`` at zero strength is the identity,
    for tests).
    """

    enabled: bool = False
    noise_std: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)  # per state, its unit (standard deviation)
    quantization: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)  # per state, its unit (resolution); 0 = none
    delay: float = 0.0  # s, latency from sampling to the controller
    sample_period: float = 0.0  # s, a multiple of sim.dt; 0 = sampled at every control step

    def validate(self) -> None:
        for name in ("noise_std", "quantization"):
            for i, v in enumerate(getattr(self, name)):
                require(v >= 0, f"{name}.{i}", f"must be >= 0, got {v!r}")
        for i, v in enumerate(self.quantization):  # x / q must not overflow (a subnormal q made the state inf)
            require(v == 0 or v >= 1e-12, f"quantization.{i}", f"must be 0 (none) or a resolution >= 1e-12, got {v!r}")
        require(self.delay >= 0, "delay", f"must be >= 0, got {self.delay!r}")
        require(self.sample_period >= 0, "sample_period", f"must be >= 0, got {self.sample_period!r}")

    @property
    def active(self) -> bool:
        return self.enabled or any(self.noise_std) or any(self.quantization) or self.delay > 0 or self.sample_period > 0


@dataclass(frozen=True)
class TireConfig:
    """``[tire]``: ``tendon`` is eq. (1)'s bilateral spring-damper; ``contact`` a unilateral MuJoCo contact with
    the same K_t and C_t while in contact, so the wheel can leave the road (F_z = 0, never negative); ``rolling``
    the contact tire on the locus of a wheel of ``radius`` rolling over the profile (:mod:`tsfnn.rolling_tire`)
    instead of the profile under the contact centre. On the half and full car the model is every corner's, each wheel
    rolling over its own track."""

    model: Literal["tendon", "contact", "rolling"] = "tendon"
    radius: float = 0.30  # m, the rolling tire's wheel (the models' wheel); only model = "rolling" has one

    def validate(self) -> None:
        require(0 < self.radius <= 1.0, "radius", f"must be a wheel radius from above 0 to 1 m, got {self.radius!r}")
        if self.model != "rolling":
            require(self.radius == 0.30, "radius", f'only model = "rolling" has a radius; model is {self.model!r}')

    def resolved_keys(self) -> tuple[str, ...]:
        """The keys that mean something for this model (the resolved config writes only these)."""
        return ("model", "radius") if self.model == "rolling" else ("model",)


@dataclass(frozen=True)
class SuspensionConfig(_AxleOverrides):
    """``[suspension]``: bump stops at |z_s - z_u| = travel_limit from static equilibrium (a MuJoCo tendon limit), at
    every corner of a half or full car, unless an axle's ``<key>_front`` / ``<key>_rear`` says otherwise
    (:class:`_AxleOverrides`: stops at the front axle alone are ``travel_limit_front`` alone)."""

    travel_limit: float | None = None  # m; none = unlimited travel
    bump_stiffness: float = 200000.0  # N/m, about 10 K_a: a stiff rubber jounce/rebound stop
    bump_damping: float = 1000.0  # N s/m
    # the half and full car's axles; none = the value above
    travel_limit_front: float | None = None  # m
    travel_limit_rear: float | None = None  # m
    bump_stiffness_front: float | None = None  # N/m
    bump_stiffness_rear: float | None = None  # N/m
    bump_damping_front: float | None = None  # N s/m
    bump_damping_rear: float | None = None  # N s/m

    AXLE_KEYS = ("travel_limit", "bump_stiffness", "bump_damping")

    def validate(self) -> None:
        for name, value in self.values_of("travel_limit"):
            if value is not None:
                require(value > 0, name, f"must be > 0 (or left out for none), got {value!r}")
        for name, value in self.values_of("bump_stiffness"):
            require(value > 0, name, f"must be > 0, got {value!r}")
        for name, value in self.values_of("bump_damping"):
            require(value >= 0, name, f"must be >= 0, got {value!r}")

    @property
    def limited(self) -> bool:
        """Bump stops at some corner."""
        return any(self.at_axle(a).travel_limit is not None for a in AXLES)


@dataclass(frozen=True)
class VehicleConfig:
    """``[vehicle]``: which vehicle runs, and the half car's and full car's parameters (SI units).

    ``type = "quarter_car"`` (the default) is the paper's quarter car of ``[plant]``, unchanged; no other key of this
    section means anything for it. ``"full_car"`` is the 7-degree-of-freedom car (heave, pitch, roll, four wheels;
    :mod:`tsfnn.vehicles`), ``"half_car"`` its pitch-plane reduction: the left half of the same car, with half the
    sprung mass and half the pitch inertia on one front and one rear wheel of the per-axle values (``I_xx``, the
    tracks and ``seat_y`` mean nothing there).

    The defaults are a 7-DOF mid-size sedan: m_s 1460 kg, I_xx 460, I_yy 2460 kg m^2, a 1.011 m, b 1.803 m, track
    1.51 m, m_us 40 / 35.5 kg, K_a 19960 / 17500 N/m, C_a 1290 / 1690 N s/m, K_t 175500 N/m. The set is the one
    commonly reproduced from Ikenaga, Lewis, Campos and Davis, "Active suspension control of ground vehicle based on
    a full-vehicle model" (American Control Conference, 2000); it was not checked against that paper's table here.
    Its front corner is the paper's Table 1 corner (m_us 40 kg, K_a 19960 N/m, K_t 175500 N/m); the tire damping,
    which the set does not give, and u_max are Table 1's (1500 N s/m, 3000 N per actuator). The seat (the driver's,
    left-hand drive) is a chosen point, 0.25 m ahead of and 0.375 m left of the centre of gravity.
    """

    type: Literal["quarter_car", "half_car", "full_car"] = "quarter_car"
    m_s: float = 1460.0  # kg, sprung mass (the whole body)
    I_xx: float = 460.0  # kg m^2, roll inertia about the centre of gravity
    I_yy: float = 2460.0  # kg m^2, pitch inertia about the centre of gravity
    a: float = 1.011  # m, centre of gravity to the front axle
    b: float = 1.803  # m, centre of gravity to the rear axle
    track_front: float = 1.51  # m
    track_rear: float = 1.51  # m
    m_us_front: float = 40.0  # kg, per wheel
    m_us_rear: float = 35.5  # kg
    K_a_front: float = 19960.0  # N/m, per corner
    K_a_rear: float = 17500.0  # N/m
    C_a_front: float = 1290.0  # N s/m
    C_a_rear: float = 1690.0  # N s/m
    K_t_front: float = 175500.0  # N/m
    K_t_rear: float = 175500.0  # N/m
    C_t_front: float = 1500.0  # N s/m
    C_t_rear: float = 1500.0  # N s/m
    u_max: float = 3000.0  # N, per actuator
    g: float = 9.81  # m/s^2
    seat_x: float = 0.25  # m, the driver's seat ahead of the centre of gravity
    seat_y: float = 0.375  # m, left of the centre of gravity
    speed: float = 20.0  # m/s: the rear wheels see the front wheels' track (a + b) / speed later

    #: keys that mean nothing for the half car (no roll, one track)
    _NOT_HALF = ("I_xx", "track_front", "track_rear", "seat_y")

    def corner_value(self, key: str, corner: str) -> float:
        """The configured ``key`` (``"K_a"``, ``"m_us"``, ...) of ``corner``'s axle: ``<key>_front`` for f, fl, fr."""
        return getattr(self, f"{key}_{axle_of(corner)}")

    def validate(self) -> None:
        require_positive(self, "m_s", "I_xx", "I_yy", "a", "b", "track_front", "track_rear", "m_us_front", "m_us_rear")
        require_positive(self, "K_a_front", "K_a_rear", "K_t_front", "K_t_rear", "u_max", "g", "speed")
        for name in ("C_a_front", "C_a_rear", "C_t_front", "C_t_rear"):
            value = getattr(self, name)
            require(value >= 0, name, f"must be >= 0, got {value!r}")
        default = VehicleConfig(type=self.type)
        for name in self.unused_keys():
            require(
                getattr(self, name) == getattr(default, name),
                name,
                f"means nothing for the {self.type} (leave it out)"
                + (": its parameters are [plant]" if self.type == "quarter_car" else ""),
            )

    def unused_keys(self) -> tuple[str, ...]:
        """The keys that mean nothing for this type."""
        keys = tuple(f.name for f in dataclasses.fields(self) if f.name != "type")
        if self.type == "quarter_car":
            return keys
        return self._NOT_HALF if self.type == "half_car" else ()

    def resolved_keys(self) -> tuple[str, ...]:
        skip = set(self.unused_keys())
        return tuple(f.name for f in dataclasses.fields(self) if f.name not in skip)

    @property
    def corners(self) -> tuple[str, ...]:
        """The corner names of this vehicle (``("",)`` for the quarter car)."""
        return CORNERS[self.type]

    @property
    def rear_lag_s(self) -> float:
        """(a + b) / speed: how much later the rear wheels pass over what the front wheels pass over (s)."""
        return (self.a + self.b) / self.speed


@dataclass(frozen=True)
class MismatchConfig:
    """``[mismatch]``: the car on the road is not the car the controllers were designed on.

    The truth plant (the MuJoCo model) has the masses of ``[plant]`` multiplied by the factors; every controller is
    designed on ``[plant]`` as written (the nominal model); the linear reference of eq. (4) that the analysis and
    the metrics use (the identification error, the divergence's hint, tsfnn.analysis) is the truth's, the car
    driven. A mismatch lasts the whole run (a fault changes the plant at a time; this one never was what the design
    assumed): e.g. ``m_s_factor = 1.3`` is a 30 % payload. The static equilibrium, the spring preloads and the
    static tire load (m_s + m_us) g of eq. (2) are the truth's: the states are deviations from the equilibrium of
    the car that is driven."""

    m_s_factor: float = 1.0  # 1, truth m_s / [plant] m_s (a vehicle's: / [vehicle] m_s)
    m_us_factor: float = 1.0  # 1, truth m_us / [plant] m_us (a vehicle's: every wheel's)
    I_xx_factor: float = 1.0  # 1, truth I_xx / [vehicle] I_xx (the full car's roll inertia)
    I_yy_factor: float = 1.0  # 1, truth I_yy / [vehicle] I_yy (the half and full car's pitch inertia)

    def validate(self) -> None:
        # (non-finite numbers are refused when read)
        require_positive(self, "m_s_factor", "m_us_factor", "I_xx_factor", "I_yy_factor")

    def resolved_keys(self) -> tuple[str, ...]:
        """The mass factors; the inertia factors only when set (a quarter car's resolved config reads as before)."""
        return ("m_s_factor", "m_us_factor") + tuple(
            k for k in ("I_xx_factor", "I_yy_factor") if getattr(self, k) != 1.0
        )

    @property
    def active(self) -> bool:
        return any(getattr(self, f.name) != 1.0 for f in dataclasses.fields(self))

    def truth_vehicle(self, vehicle: VehicleConfig) -> VehicleConfig:
        """``vehicle`` with its sprung mass, every wheel's mass and the inertias multiplied (``vehicle`` itself when
        there is no mismatch)."""
        if not self.active:
            return vehicle
        return dataclasses.replace(
            vehicle,
            m_s=vehicle.m_s * self.m_s_factor,
            m_us_front=vehicle.m_us_front * self.m_us_factor,
            m_us_rear=vehicle.m_us_rear * self.m_us_factor,
            I_xx=vehicle.I_xx * self.I_xx_factor,
            I_yy=vehicle.I_yy * self.I_yy_factor,
        )

    def truth(self, plant: PlantConfig) -> PlantConfig:
        """``plant`` with its masses multiplied (``plant`` itself when there is no mismatch)."""
        if not self.active:
            return plant
        return dataclasses.replace(plant, m_s=plant.m_s * self.m_s_factor, m_us=plant.m_us * self.m_us_factor)


@dataclass(frozen=True)
class MetricsConfig:
    """``[metrics]``: more windows of the windowed metrics than the paper's (F_z's deviation over 17-19 s, the
    chattering index over 10-20 s), each (start, end) in s; a window adds its metrics under its own names:
    ``fz_windows = [[18, 20]]`` gives ``fz_dev_18_20s_peak_N`` and ``fz_dev_18_20s_rms_N``, ``chatter_windows =
    [[12, 20]]`` gives ``u_tv_12_20s_Nps`` (:func:`tsfnn.metrics.compute_metrics`). What is simulated is the same."""

    fz_windows: tuple[tuple[float, float], ...] = ()  # s
    chatter_windows: tuple[tuple[float, float], ...] = ()  # s

    def validate(self) -> None:
        for name in ("fz_windows", "chatter_windows"):
            for i, (a, b) in enumerate(getattr(self, name)):
                require(0 <= a < b, f"{name}.{i}", f"must be [start, end] s with 0 <= start < end, got {[a, b]}")


def _road_type():
    from .road import RoadConfig

    return RoadConfig


def _default_road():
    return _road_type()()


def _default_controller():
    from .controllers import default_controller_config

    return default_controller_config()


#: The length of each vehicle's state vector (``sim.initial_state``): positions, then their rates.
STATE_LENGTH = {"quarter_car": 4, "half_car": 8, "full_car": 14}


def _state_names(kind: str) -> tuple[str, ...]:
    if kind == "quarter_car":
        return ("z_s", "dz_s", "z_u", "dz_u")
    q = ("z", "theta", "phi")[: 2 if kind == "half_car" else 3] + tuple(f"z_u_{c}" for c in CORNERS[kind])
    return q + tuple(f"d{s}" for s in q)


#: Each vehicle's state in order (the plant's ``state_names``; ``[sensors]`` arrays are per state in this order).
STATE_NAMES = {kind: _state_names(kind) for kind in STATE_LENGTH}


@dataclass(frozen=True)
class ExperimentConfig:
    """A whole experiment: what :func:`tsfnn.sim.simulate` needs, nothing else."""

    sim: SimConfig = field(default_factory=SimConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    road: Any = field(default_factory=_default_road)  # tsfnn.road.RoadConfig
    faults: tuple[FaultConfig, ...] = ()
    controller: Any = field(default_factory=_default_controller)  # one of tsfnn.controllers' configs
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    tire: TireConfig = field(default_factory=TireConfig)
    suspension: SuspensionConfig = field(default_factory=SuspensionConfig)
    mismatch: MismatchConfig = field(default_factory=MismatchConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    metrics: MetricsConfig = field(default_factory=MetricsConfig)

    @property
    def truth_plant(self) -> PlantConfig:
        """The plant that is simulated: ``[plant]`` with the ``[mismatch]`` factors (what the controllers are
        designed on is ``plant``)."""
        return self.mismatch.truth(self.plant)

    @property
    def truth_vehicle(self) -> VehicleConfig:
        """The half or full car that is simulated: ``[vehicle]`` with the ``[mismatch]`` factors (what the
        controllers are designed on is ``vehicle``)."""
        return self.mismatch.truth_vehicle(self.vehicle)

    def resolved_keys(self) -> tuple[str, ...]:
        """Every section; ``[vehicle]`` only for a half or full car (a quarter car's resolved config is unchanged),
        ``[metrics]`` only when it adds a window (so that the case ids of every other config stay as they were)."""
        keys = tuple(f.name for f in dataclasses.fields(self))
        drop = {"vehicle"} if self.vehicle.type == "quarter_car" else set()
        if self.metrics == MetricsConfig():
            drop.add("metrics")
        return tuple(k for k in keys if k not in drop)

    def __post_init__(self) -> None:
        if self.sim.initial_state is None:  # at rest: as many zeros as the vehicle's state has
            at_rest = (0.0,) * STATE_LENGTH.get(self.vehicle.type, 4)
            object.__setattr__(self, "sim", dataclasses.replace(self.sim, initial_state=at_rest))

    def validate(self) -> None:
        """The checks across sections, so that a bad case is refused before anything is stepped (a sweep too)."""
        self._validate_vehicle()
        times = [f.time for f in self.faults]
        require(times == sorted(times), "faults", f"must be in time order, got times {times}")
        dt = self.sim.dt
        # RK4 on d(act)/dt = -act / tau is stable for dt / tau < 2.78; keep well inside, where it is also accurate.
        for name, tau in self.actuator.values_of("time_constant"):
            require(
                tau == 0 or tau >= dt,
                f"actuator.{name}",
                f"must be 0 or >= sim.dt = {dt!r} (RK4 on the lag), got {tau!r}",
            )
        sp = self.sensors.sample_period
        ratio = sp / dt
        require(
            sp == 0
            or (math.isfinite(ratio) and abs(ratio - round(ratio)) < 1e-9 * max(1.0, ratio) and round(ratio) >= 1),
            "sensors.sample_period",
            f"must be 0 or an integer multiple of sim.dt = {dt!r}, got {sp!r}",
        )
        for name, delay in self.actuator.values_of("delay"):
            require(
                delay <= self.sim.duration,
                f"actuator.{name}",
                f"must be at most sim.duration = {self.sim.duration!r}, got {delay!r}",
            )
        require(  # a longer one: the controller would see the t = 0 sample for the whole run
            self.sensors.delay <= self.sim.duration,
            "sensors.delay",
            f"must be at most sim.duration = {self.sim.duration!r}, got {self.sensors.delay!r}",
        )

    def _validate_vehicle(self) -> None:
        """What the half and full car do not do, refused by name; the state's length; the faults' corners."""
        kind = self.vehicle.type
        corners = CORNERS[kind]
        n_state = STATE_LENGTH[kind]
        what = {
            "quarter_car": "[z_s, dz_s, z_u, dz_u]",
            "half_car": "[z, theta, z_u_f, z_u_r] and their rates",
            "full_car": "[z, theta, phi, z_u_fl, z_u_fr, z_u_rl, z_u_rr] and their rates",
        }[kind]
        n = len(self.sim.initial_state)
        require(
            n == n_state,
            "sim.initial_state",
            f"must have {n_state} items for the {kind}, {what}, got {n}",
        )
        for i, f in enumerate(self.faults):
            for c in f.corners(corners):
                require(
                    c in corners,
                    f"faults.{i}.corner",
                    f"the {kind} has no corner {c!r}"
                    + (
                        f"; its corners: {', '.join(corners)}"
                        if kind != "quarter_car"
                        else '; the quarter car has one corner: leave it out, or "all"'
                    ),
                )
        if kind == "quarter_car":
            for section in ("actuator", "suspension"):
                for name in getattr(self, section).overrides():
                    require(
                        False,
                        f"{section}.{name}",
                        f"means nothing for the quarter car (one corner); use {name.rsplit('_', 1)[0]}",
                    )
            for name in ("noise_std", "quantization"):
                value = getattr(self.sensors, name)
                require(len(value) == 4, f"sensors.{name}", f"must have 4 items, got {len(value)}")
            for name in ("I_xx_factor", "I_yy_factor"):
                require(
                    getattr(self.mismatch, name) == 1.0,
                    f"mismatch.{name}",
                    "means nothing for the quarter car (it has no pitch or roll; leave it out)",
                )
            # it drives on the left track: a right-track feature would never reach it, yet be listed as an event
            stack = [("road", self.road)]
            while stack:
                prefix, road = stack.pop()
                stack.extend((f"{prefix}.segments.{i}", seg) for i, seg in enumerate(getattr(road, "segments", ())))
                require(
                    "track" not in road.resolved_keys() or road.track != "right",
                    f"{prefix}.track",
                    'the quarter car drives on the left track only: "right" never reaches it',
                )
                # the rolling tire's locus takes the whole road at road.speed (tsfnn.sim builds RollingRoad so)
                require(
                    self.tire.model != "rolling" or road.type == "sequence" or road.speed == self.road.speed,
                    f"{prefix}.speed",
                    f"must be road.speed = {self.road.speed!r} m/s with the rolling tire (its locus is taken at one "
                    f"speed), got {road.speed!r}",
                )
            return
        require(self.plant == PlantConfig(), "plant", f"means nothing for the {kind}: its parameters are [vehicle]")
        # One speed: the road's time axis (its features' speed) and the rear wheels' lag (a + b) / vehicle.speed.
        stack, speed = [self.road], self.vehicle.speed
        while stack:
            road = stack.pop()
            stack.extend(getattr(road, "segments", ()))
            if "speed" in road.resolved_keys() and road.type != "sequence":
                require(
                    road.speed == speed,
                    "vehicle.speed",
                    f"must be the road's speed ({road.speed!r} m/s: the rear wheels follow the front ones on the same "
                    f"road), got {speed!r}",
                )
        require(
            kind != "half_car" or self.mismatch.I_xx_factor == 1.0,
            "mismatch.I_xx_factor",
            "means nothing for the half_car (it has no roll; leave it out)",
        )
        for name in ("noise_std", "quantization"):
            value = getattr(self.sensors, name)
            require(
                len(value) == n_state or value == SensorConfig().noise_std,
                f"sensors.{name}",
                f"must have {n_state} items for the {kind}, one per state {', '.join(STATE_NAMES[kind])}, "
                f"got {len(value)}",
            )


# --------------------------------------------------------------------------------------------- machinery


#: The section of config.resolved.toml that records where a result came from; ignored on input.
PROVENANCE = "provenance"


def changed_controller_source(path: str | Path, config: ExperimentConfig) -> str | None:
    """Why the import-path controller that ``config`` (read from ``path``) will run is not the code its file's
    ``[provenance]`` recorded (``controller_sha256``: a run folder's config.resolved.toml), else None: the re-run
    then uses the module as it is now, and says so (a warning, not an error: editing one's controller and
    re-running is the normal way of working)."""
    from .controllers import controller_source

    prov = read_toml(Path(path)).get(PROVENANCE)
    recorded = prov.get("controller_sha256") if isinstance(prov, dict) else None
    now = controller_source(config.controller) if isinstance(recorded, str) else None
    if now is None or now["controller_sha256"] == recorded:
        return None
    return (
        f"{now['controller_module']} is not the source this config was run with (sha256 {recorded[:12]}... "
        f"recorded, {now['controller_sha256'][:12]}... now): the run uses it as it is now"
    )


def experiment_from_mapping(
    data: dict[str, Any],
    *,
    base_dirs: tuple[Path, ...] = (),
    trust: bool = True,
    memo: dict | None = None,
    folder: Path | None = None,
) -> ExperimentConfig:
    """Build and validate a whole experiment from a parsed TOML mapping.

    A ``[provenance]`` table (what :mod:`tsfnn.runfolder` writes into ``config.resolved.toml``: versions, commit,
    seed) says where a result came from, not what to simulate, so a run's resolved config runs again as it is, with
    whatever versions are installed now. One thing is read from it: the file of an import-path controller's module
    (``controller_module``), whose folder is searched after ``base_dirs``, so that a run folder re-runs from
    anywhere (copied elsewhere, run from another working directory) while that file is where it was. A relative
    ``controller_module`` (a folder under the experiment's folder: :func:`tsfnn.provenance.shareable`) is read from
    ``folder``, the folder of the file the mapping was read from; without ``folder`` it is not used.

    ``base_dirs``: the folders of the files it came from, where an import-path controller's module is looked for
    after ``sys.path`` (:mod:`tsfnn.controllers`).

    ``trust=False``: the mapping was read from a folder (report, compare, view), whose controller module is not
    imported; a controller from outside tsfnn is then kept as data (``controller_config_from_mapping``).

    ``memo``: a dict kept across calls (a sweep's cases) in which each section built is kept by its mapping, so that
    a section many experiments share is built and validated once; the sections are frozen, so sharing one is safe.
    """
    from .controllers import controller_config_from_mapping, module_root
    from .provenance import recorded_module
    from .road import road_config_from_mapping

    if not isinstance(data, dict):
        raise ConfigError("", "an experiment must be a table")
    data = dict(data)
    prov = data.pop(PROVENANCE, None)
    module_file = recorded_module(prov, folder)
    type_name = data["controller"].get("type") if isinstance(data.get("controller"), dict) else None
    if trust and isinstance(module_file, str) and isinstance(type_name, str) and ":" in type_name:
        base_dirs = (*base_dirs, module_root(type_name, module_file))
    known = [f.name for f in dataclasses.fields(ExperimentConfig)]
    for key in data:
        if key not in known:
            raise unknown_key(key, known, "section", wrong_file_hint(data, "experiment"))

    def build(name: str, value: Any) -> Any:
        if name == "road":
            return road_config_from_mapping(value, "road")
        if name == "controller":
            return controller_config_from_mapping(value, "controller", base_dirs=base_dirs, trust=trust)
        return coerce(value, _section_types()[name], name)

    kwargs: dict[str, Any] = {}
    for name in _SECTIONS:
        if name not in data:
            continue
        value = data[name]
        if memo is None:
            kwargs[name] = build(name, value)
            continue
        same = (name, id(value), trust, base_dirs)  # this very table again (apply_overrides(share=True))
        hit = memo.get(same)
        if hit is not None and hit[0] is value:
            kwargs[name] = hit[1]
            continue
        seen = _memo_key(name, value, base_dirs, trust)
        if seen is None:
            kwargs[name] = build(name, value)
            continue
        if seen not in memo:
            memo[seen] = build(name, value)
        kwargs[name] = memo[seen]
        memo[same] = (value, kwargs[name])  # the table held: its id cannot be reused meanwhile
    return from_mapping(ExperimentConfig, kwargs)


#: The sections of an experiment in the order they are built (and their errors found).
_SECTIONS = (
    "sim",
    "plant",
    "actuator",
    "sensors",
    "tire",
    "suspension",
    "mismatch",
    "vehicle",
    "metrics",
    "road",
    "faults",
    "controller",
)


def _section_types() -> dict[str, Any]:
    """The types of the sections :func:`tsfnn.configtools.coerce` reads (not the road's or the controller's)."""
    return {
        "sim": SimConfig,
        "plant": PlantConfig,
        "actuator": ActuatorConfig,
        "sensors": SensorConfig,
        "tire": TireConfig,
        "suspension": SuspensionConfig,
        "mismatch": MismatchConfig,
        "vehicle": VehicleConfig,
        "metrics": MetricsConfig,
        "faults": tuple[FaultConfig, ...],
    }


def _memo_key(name: str, value: Any, base_dirs: tuple[Path, ...], trust: bool) -> str | None:
    """The key of a section's mapping in :func:`experiment_from_mapping`'s ``memo``: its JSON (which tells 1 from
    1.0 and true from 1), with where a controller's module is looked for; None for a value JSON cannot hold."""
    try:
        text = json.dumps(value, sort_keys=True, allow_nan=True)
    except (TypeError, ValueError):
        return None
    return f"{name}\0{text}" + (f"\0{trust}\0{base_dirs!r}" if name == "controller" else "")


def unreached_events(config: ExperimentConfig) -> list[str]:
    """The road features and faults the configuration asks for that begin at or after the end of the run.

    They are never simulated (a ``--set sim.duration=5`` on the paper's scenario drops the rock, the pothole and the
    fault); the command line warns about them in one line, and the run lists no event past its end.
    """
    sim = config.sim
    out = [f"road {label} at {t:g} s" for t, label in config.road.events(ends=False) if sim.first_row(t) >= sim.n_steps]
    out += [f"faults.{i} at {f.time:g} s" for i, f in enumerate(config.faults) if sim.first_row(f.time) >= sim.n_steps]
    return out


def fault_sets(config: ExperimentConfig) -> list[tuple[int, tuple[FaultConfig, ...]]]:
    """The faults a run of ``config`` applies: ``(row, faults)`` for each row at which some take effect (the first
    row at or after their time, :meth:`SimConfig.first_row`), in row order; a fault at or after the last row never
    happens (:func:`unreached_events`)."""
    sets: dict[int, list[FaultConfig]] = {}
    for f in config.faults:  # in time order (ExperimentConfig.validate)
        k = config.sim.first_row(f.time)
        if k < config.sim.n_steps:
            sets.setdefault(k, []).append(f)
    return [(k, tuple(faults)) for k, faults in sets.items()]


def apply_overrides(data: dict[str, Any], overrides: list[tuple[str, Any]], *, share: bool = False) -> dict[str, Any]:
    """:func:`tsfnn.configtools.apply_overrides` with the experiment's default types: a controller table that names
    no type is the T-S FNN's, a road table the flat road's, so setting another type starts it afresh as well."""
    from .controllers import DEFAULT_TYPE
    from .road import RoadConfig

    defaults = {"controller": DEFAULT_TYPE, "road": RoadConfig.type, "road.segments.*": RoadConfig.type}
    return configtools.apply_overrides(data, overrides, defaults, share=share)


def wrong_file_hint(data: dict[str, Any], this: str) -> str:
    """What a file given to the wrong command is: ``"; it is a sweep file: run it with tsfnn batch"`` when every
    top-level key of ``data`` is a key of another kind of file than ``this`` (``"experiment"``, ``"sweep"`` or
    ``"claims"``: the files of ``tsfnn run``, ``tsfnn batch`` and ``tsfnn check``), else ``""``. Appended to the
    one line that names the first unknown key."""
    from .input_files import CLAIMS_KEYS, SWEEP_KEYS

    kinds = {
        "experiment": (
            {f.name for f in dataclasses.fields(ExperimentConfig)} | {PROVENANCE},
            "an experiment: run it with tsfnn run",
        ),
        "sweep": (set(SWEEP_KEYS), "a sweep file: run it with tsfnn batch"),
        "claims": (set(CLAIMS_KEYS), "a claims file: judge it with tsfnn check"),
    }
    keys = set(data)
    for kind, (allowed, what) in kinds.items():
        if kind != this and keys and keys <= allowed:
            return f"; it is {what}"
    return ""


def load_experiment(path: str | Path, overrides: list[str] | None = None) -> ExperimentConfig:
    """Read an experiment file, apply ``--set`` overrides, validate. Raises ConfigError."""
    data = read_toml(Path(path))
    data = apply_overrides(data, parse_overrides(overrides or []))
    folder = Path(path).parent
    return experiment_from_mapping(data, base_dirs=(folder, Path.cwd()), folder=folder)  # modules: beside it, here
