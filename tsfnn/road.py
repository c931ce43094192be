"""Road profiles under the wheel as functions of time: ``t -> (z_r, dz_r/dt)``, vectorised.

Every profile is a pure function of its :class:`RoadConfig` (random ones draw from their own ``seed``), sampled
once per run at the physics step times. Heights are in m, times in s, distances in m, speeds in m/s; ``dz_r`` is
the exact time derivative of ``z_r`` wherever ``z_r`` is differentiable.

====================  ====================================================================================
``type``              profile (s = speed (t - t0) is the distance in m from the feature's beginning)
====================  ====================================================================================
``flat``              z_r = 0
``sine``              z_r = amplitude sin(2 pi frequency (t - t0)) (a temporal sine, Hz)
``step``              z_r = height (dz_r = 0: an ideal step has no finite rate)
``bump``              raised cosine: z_r = height/2 (1 - cos(2 pi s / length)) for s in [0, length]
``pothole``           the bump's negative (``height`` is the depth, given positive)
``iso8608``           random road of ISO 8608 class ``road_class`` (A..H) driven at ``speed``, seeded phases
``sequence``          the sum of ``segments``, each a road table of its own (a rock, then a pothole, ...)
====================  ====================================================================================

Where a feature begins and ends, by time or by distance (one of each pair, never both):

- beginning ``t0``: ``start`` (s) or ``position`` (m along the road from where the wheel is at t = 0; then
  t0 = position / speed). Default: start = 0.
- extent: ``bump`` and ``pothole`` have the shape's ``length`` (m, default 0.3); ``sine``, ``step`` and
  ``iso8608`` run until ``end`` (s) or for ``length`` m of road (t1 = t0 + length / speed); default: forever.
  A ``step`` with an extent is a plateau: up at t0, back down at t1.

A ``sequence`` sums its segments; a segment that sets no ``speed`` takes its sequence's (one car, one speed),
so that ``position`` means the same distance in every segment. The sequence itself takes only ``type``,
``speed`` and ``segments``.

ISO 8608 (displacement PSD, one-sided, m^3 = m^2 / (cycles/m)):

    Gd(n) = Gd(n0) (n / n0)^-w,   n0 = 0.1 cycles/m,  w = 2,  n in [0.011, 2.83] cycles/m,

with the geometric-mean Gd(n0) of classes A..H = 16, 64, 256, ..., 262144 x 1e-6 m^3 (:data:`ISO8608_GD0`).
The profile is a sum of ``n_harmonics`` sines at the centres n_k of equal bins of width dn over the band,

    z(s) = sum_k a_k sin(2 pi n_k s + phi_k),   a_k = sqrt(2 Gd(n_k) dn),   phi_k ~ U[0, 2 pi) from ``seed``,

so that sum_k a_k^2 / 2 = sum_k Gd(n_k) dn (the variance). Equal bins make it periodic with period 1 / dn
(709 m at the default 2000 harmonics: 35 s at 20 m/s); raise ``n_harmonics`` for longer stretches, it costs little.
A raised-cosine fade of ``taper`` m at each end of the stretch keeps z_r continuous where the stretch begins and
ends (z(0) is not 0 for random phases; an abrupt start would be a step of about the class's RMS height).

Two tracks. A half or full car drives on two wheel tracks: :meth:`Road.sample_track` gives the profile under the
``"left"`` or the ``"right"`` one at any times ``t`` (negative ones too: a rear wheel at t - (a + b) / speed < 0
is on the road behind the start, where every feature is 0); :meth:`Road.sample` is the left track, which the
quarter car drives on. A ``sine``, ``step``, ``bump`` or ``pothole`` lies under ``track = "left"``, ``"right"`` or
``"both"`` (default; its events name the track when it is not both). An ``iso8608`` road's right track
(``right_track``) is

- ``"identical"``: the left track itself (bit for bit);
- ``"independent"``: the same amplitudes a_k with phases of its own (coherence 0);
- ``"coherent"`` (default): the same amplitudes a_k with phases phi_k + theta_k, theta_k ~ N(0, sigma_k^2) drawn
  from the same ``seed`` after the left track's phases, sigma_k^2 = -2 ln gamma(n_k), so that
  E[exp(i theta_k)] = gamma(n_k): the cross-spectrum of the two tracks is gamma(n) Gd(n) and their (magnitude
  squared) coherence gamma(n)^2, while each track keeps the class PSD exactly.

gamma is the coherence of the isotropic road (Dodds and Robson, "The description of road surface roughness",
J. Sound Vib. 31(2), 1973, 175-183; Kamash and Robson, "The application of isotropy in road surface modelling",
J. Sound Vib. 57(1), 1978, 89-100): the surface is a homogeneous isotropic Gaussian field, so the profile PSD of
one track fixes the cross-spectrum of any two. For ISO 8608's waviness w = 2, Gd(n) = c n^-2 is the profile of the
two-dimensional spectrum S(kappa) = c / (2 kappa^3) (kappa the wavenumber magnitude, cycles/m), and the tracks a
distance B apart (``track_width``, m) have

    G_LR(n) = int S(sqrt(n^2 + m^2)) cos(2 pi m B) dm = Gd(n) x K1(x),   x = 2 pi n B,

(K1 the modified Bessel function of the second kind; the integral is 2 a K1(a n) / n with a = 2 pi B), so
gamma(n) = x K1(x) (:func:`isotropic_coherence`): 1 at long wavelengths, 0.62 at n = 0.1 cycles/m and 3e-4 at
1 cycle/m for B = 1.51 m. The model has no parameter besides B (w = 2 is ISO 8608's), which is why it is taken:
the fitted models (Ammon and Bormann's fits measured roads best in "Model of coherence function of road unevenness
in parallel tracks for vehicle simulation", on 3492 records) need parameters fitted per surface type.
``track_width`` unset takes the vehicle's ``track_front`` (``make_road(config, track_width=...)``), else
:data:`DEFAULT_TRACK_WIDTH`.

Sampling: on a uniform time grid (the simulation's) the harmonic sum is a chirp-z transform, evaluated in blocks
by FFT in O((N + K) log(N + K)); dz_r/dt = speed dz/ds comes from a second transform with the coefficients
2 pi n_k a_k, so it is the exact derivative of the same sum. Any other ``t`` falls back to a direct sum in chunks
of bounded memory. Both paths agree to about 1e-9 of the profile's height.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .configtools import ConfigError, from_mapping, require

__all__ = [
    "RoadConfig",
    "Road",
    "make_road",
    "road_config_from_mapping",
    "ISO8608_GD0",
    "ISO8608_N0",
    "ISO8608_BAND",
    "iso8608_psd",
    "isotropic_coherence",
    "TRACKS",
    "DEFAULT_TRACK_WIDTH",
]

#: ISO 8608 geometric-mean displacement PSD Gd(n0) at n0 = 0.1 cycles/m, m^3, classes A..H.
ISO8608_GD0 = {c: 16e-6 * 4**i for i, c in enumerate("ABCDEFGH")}
#: Reference spatial frequency, cycles/m.
ISO8608_N0 = 0.1
#: Spatial-frequency band of the synthesised profile, cycles/m.
ISO8608_BAND = (0.011, 2.83)
_WAVINESS = 2.0
#: The two wheel tracks of :meth:`Road.sample_track`.
TRACKS = ("left", "right")
#: m, the distance between the tracks when neither the road nor the vehicle gives one ([vehicle]'s sedan).
DEFAULT_TRACK_WIDTH = 1.51
_DEFAULT_BUMP_LENGTH = 0.3  # m
_EXTENDED = ("sine", "step", "iso8608")  # types that run from t0 until an end
_BLOCK = 1 << 15  # output samples per chirp-z block: bounds memory and the transform's rounding
_DIRECT_CHUNK = 1 << 21  # (samples x harmonics) elements per block of the direct sum, 16 MB of float64


def iso8608_psd(n: np.ndarray, road_class: str) -> np.ndarray:
    """Gd(n) of ISO 8608 class ``road_class``, m^3, for spatial frequencies ``n`` in cycles/m."""
    return ISO8608_GD0[road_class] * (np.asarray(n, dtype=float) / ISO8608_N0) ** -_WAVINESS


def isotropic_coherence(n: np.ndarray, track_width: float) -> np.ndarray:
    """gamma(n) = x K1(x), x = 2 pi n B: the coherence (not squared) of two tracks ``track_width`` = B m apart on an
    isotropic road of waviness 2, at spatial frequencies ``n`` (cycles/m). See the module docstring."""
    from scipy.special import k1

    x = 2 * math.pi * np.asarray(n, dtype=float) * track_width
    with np.errstate(invalid="ignore", over="ignore"):
        g = x * k1(x)  # falls from 1 (x -> 0) to 0
    return np.where(x > 1e-150, np.clip(g, 0.0, 1.0), 1.0)  # 1 - x K1(x) ~ x^2 ln(1/x) / 2 is below rounding there


@dataclass(frozen=True, eq=False)
class RoadConfig:
    """``[road]`` (and each item of ``segments``). See the module docstring for what each key means per type.

    Only the keys of its type (:meth:`resolved_keys`) describe a road: the resolved config writes only those, and
    two road configs are equal (and hash alike) when those are, whatever a key of another type holds.
    """

    type: Literal["flat", "sine", "step", "bump", "pothole", "iso8608", "sequence"] = "flat"
    amplitude: float = 0.01  # m, sine
    frequency: float = 2.0  # Hz, sine
    start: float = 0.0  # s, when the feature reaches the wheel (or give position)
    position: float | None = None  # m along the road, instead of start: t0 = position / speed
    end: float | None = None  # s, when sine, step and iso8608 stop (or give length); None: never
    length: float | None = None  # m: bump/pothole shape (default 0.3); sine/step/iso8608 extent (default forever)
    height: float = 0.03  # m, step, bump, pothole (depth)
    speed: float = 20.0  # m/s, vehicle speed; a segment without one takes its sequence's
    road_class: Literal["A", "B", "C", "D", "E", "F", "G", "H"] = "C"  # iso8608
    seed: int = 0  # iso8608 phases
    n_harmonics: int = 2000  # iso8608: harmonics over the band (period of the profile n_harmonics / 2.819 m)
    taper: float = 5.0  # m, iso8608: raised-cosine fade in and out at the ends of the stretch (0: abrupt)
    segments: tuple["RoadConfig", ...] = ()  # sequence
    track: Literal["left", "right", "both"] = "both"  # sine, step, bump, pothole: the wheel track(s) it lies under
    right_track: Literal["coherent", "independent", "identical"] = "coherent"  # iso8608: the right track's relation
    track_width: float | None = None  # m, iso8608 coherent: between the tracks; None: the vehicle's track_front

    def __post_init__(self) -> None:
        # The bump's default length is written into the config, so the resolved config shows it.
        if self.type in ("bump", "pothole") and self.length is None:
            object.__setattr__(self, "length", _DEFAULT_BUMP_LENGTH)

    def validate(self) -> None:
        require(self.speed > 0, "speed", f"must be > 0, got {self.speed!r}")
        require(self.start >= 0, "start", f"must be >= 0, got {self.start!r}")
        if self.position is not None:
            require(self.position >= 0, "position", f"must be >= 0, got {self.position!r}")
            require(self.start == 0.0, "position", f"give start (s) or position (m), not both; start = {self.start!r}")
        if self.length is not None:
            # (a subnormal length made a bump's wavenumber 2 pi / length infinite, and its leading edge 0 x inf)
            require(self.length >= 1e-6, "length", f"must be >= 1e-6 m, got {self.length!r}")
        if self.end is not None:
            require(self.type in _EXTENDED, "end", f"only {', '.join(_EXTENDED)} have an end; type is {self.type!r}")
            require(self.length is None, "end", f"give end (s) or length (m), not both; length = {self.length!r}")
            require(self.end > self.t0, "end", f"must be > the start time {self.t0!r} s, got {self.end!r}")
        # A 10 m feature is no road (and a 1e300 m one would make MuJoCo reset the state at every step, silently)
        require(abs(self.amplitude) <= 10.0, "amplitude", f"must be within +-10 m, got {self.amplitude!r}")
        require(abs(self.height) <= 10.0, "height", f"must be within +-10 m, got {self.height!r}")
        require(self.frequency > 0, "frequency", f"must be > 0, got {self.frequency!r}")
        require(
            0 <= self.seed < 2**63,
            "seed",
            f"must be an integer from 0 to 2**63 - 1 (stored as int64), got {self.seed!r}",
        )
        require(self.n_harmonics >= 1, "n_harmonics", f"must be >= 1, got {self.n_harmonics!r}")
        require(self.n_harmonics <= 1_000_000, "n_harmonics", f"must be <= 1e6, got {self.n_harmonics!r}")
        require(self.taper >= 0, "taper", f"must be >= 0, got {self.taper!r}")
        if self.track_width is not None:
            require(
                0.01 <= self.track_width <= 10.0, "track_width", f"must be from 0.01 to 10 m, got {self.track_width!r}"
            )
        if self.type in ("bump", "pothole"):
            require(
                self.height >= 0, "height", f"is the {self.type}'s height or depth, must be >= 0, got {self.height!r}"
            )
        if self.type == "iso8608" and math.isfinite(self.t1):
            span = self.speed * (self.t1 - self.t0)  # m
            key = "end" if self.end is not None else "length"
            require(
                span >= 2 * self.taper,
                key,
                f"the stretch ({span:g} m) must be at least twice the taper ({2 * self.taper:g} m)",
            )
        if self.type == "sequence":
            require(len(self.segments) > 0, "segments", "a sequence needs at least one segment")
            for key in ("position", "end", "length"):
                require(getattr(self, key) is None, key, "a sequence takes only type, speed and segments")
            require(self.start == 0.0, "start", "a sequence takes only type, speed and segments")
        else:
            require(len(self.segments) == 0, "segments", f"only a sequence has segments, type is {self.type!r}")

    def resolved_keys(self) -> tuple[str, ...]:
        """The keys that mean something for this type (the resolved config writes only these)."""
        return ("type",) + _KEYS[self.type]

    def _identity(self) -> tuple:
        return tuple((k, getattr(self, k)) for k in self.resolved_keys())

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, RoadConfig):
            return NotImplemented
        return self._identity() == other._identity()

    def __hash__(self) -> int:
        return hash(self._identity())

    def events(self, ends: bool = True) -> list[tuple[float, str]]:
        """(time s, label) of each feature's beginning and, with ``ends``, of each extended feature's end."""
        if self.type == "sequence":
            return sorted(e for seg in self.segments for e in seg.events(ends))
        if self.type == "flat":
            return []
        where = f" ({self.track} track)" if self.track != "both" else ""
        if self.type in ("bump", "pothole"):
            return [(self.t0, f"{self.type} {self.height * 100:g} cm x {self.length:g} m{where}")]
        if self.type == "step":
            label = f"step {self.height * 100:g} cm{where}"
        elif self.type == "iso8608":
            label = f"ISO 8608 class {self.road_class} at {self.speed:g} m/s"
        else:
            label = f"sine {self.amplitude * 100:g} cm {self.frequency:g} Hz{where}"
        out = [(self.t0, label)]
        if ends and math.isfinite(self.t1):
            out.append((self.t1, f"end of {label}"))
        return out

    @property
    def t0(self) -> float:
        """When the feature begins at the wheel, s."""
        return self.position / self.speed if self.position is not None else self.start

    @property
    def t1(self) -> float:
        """When an extended feature (sine, step, iso8608) ends, s; a bump or pothole's trailing edge; inf: never."""
        if self.end is not None:
            return self.end
        if self.length is not None:
            return self.t0 + self.length / self.speed
        return math.inf


_WHERE = ("start", "position", "speed")
_EXTENT = ("end", "length")
#: The keys each type uses besides ``type`` (see the module docstring).
_KEYS = {
    "flat": (),
    "sine": ("amplitude", "frequency") + _WHERE + _EXTENT + ("track",),
    "step": ("height",) + _WHERE + _EXTENT + ("track",),
    "bump": ("height",) + _WHERE + ("length", "track"),
    "pothole": ("height",) + _WHERE + ("length", "track"),
    "iso8608": ("road_class", "seed", "n_harmonics", "taper") + _WHERE + _EXTENT + ("right_track", "track_width"),
    "sequence": ("speed", "segments"),
}


def road_config_from_mapping(data: dict, prefix: str = "road", *, inherited_speed: float | None = None) -> RoadConfig:
    """Build a RoadConfig (segments recursively) naming ``prefix.key`` in every error.

    A segment that sets no ``speed`` takes its sequence's (``inherited_speed``).
    """
    if not isinstance(data, dict):
        raise ConfigError(prefix, f"must be a table, got {data!r}")
    data = dict(data)
    given = [k for k in data if k != "type"]
    if inherited_speed is not None and "speed" not in data:
        data["speed"] = inherited_speed
    segments = data.pop("segments", None)
    if segments is not None:
        if not isinstance(segments, (list, tuple)):
            raise ConfigError(f"{prefix}.segments", f"must be an array of tables, got {segments!r}")
        speed = data.get("speed", RoadConfig.speed)
        if isinstance(speed, bool) or not isinstance(speed, (int, float)):
            speed = None  # the sequence's own check names the key
        data["segments"] = tuple(
            road_config_from_mapping(s, f"{prefix}.segments.{i}", inherited_speed=speed) for i, s in enumerate(segments)
        )
    road = from_mapping(RoadConfig, data, prefix)
    # A key the type does not use would be dropped without a word (a seed on a bump road: replicates that are all
    # the same; an amplitude without a type: a flat road), so it is an error, as a parameter a controller lacks.
    used = road.resolved_keys()
    for key in given:
        if key not in used:
            reason = f"is not used by a {road.type!r} road (its keys: {', '.join(used)}); set {prefix}.type"
            raise ConfigError(f"{prefix}.{key}", reason)
    return road


class Road:
    """A road profile on two tracks. ``road.sample_track(t, track)`` returns ``(z_r, dz_r)`` arrays (m, m/s) of the
    shape of ``t`` under the ``"left"`` or ``"right"`` track; ``road.sample(t)`` is the left one.

    ``track_width`` (m) is the distance between the tracks for an ``iso8608`` road whose config leaves
    ``track_width`` unset (the vehicle's ``track_front``); :data:`DEFAULT_TRACK_WIDTH` when neither gives one.
    """

    def __init__(self, config: RoadConfig, track_width: float | None = None):
        self.config = config
        self.track_width = next(w for w in (config.track_width, track_width, DEFAULT_TRACK_WIDTH) if w is not None)
        self._iso = _iso8608_harmonics(config) if config.type == "iso8608" else None
        self._iso_right = None  # drawn on the first right-track sample (a quarter car never asks)
        self._segments = [Road(s, track_width) for s in config.segments]

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The left track: ``sample_track(t, "left")``."""
        return self.sample_track(t, "left")

    def sample_track(self, t: np.ndarray, track: str) -> tuple[np.ndarray, np.ndarray]:
        if track not in TRACKS:
            raise ValueError(f"track must be 'left' or 'right', got {track!r}")
        t = np.asarray(t, dtype=float)
        if t.ndim != 1:
            z, dz = self.sample_track(t.ravel(), track)
            return z.reshape(t.shape), dz.reshape(t.shape)
        c = self.config
        z = np.zeros_like(t)
        dz = np.zeros_like(t)
        if c.type == "flat" or (c.type in ("sine", "step", "bump", "pothole") and c.track not in (track, "both")):
            return z, dz
        if c.type == "sequence":
            for seg in self._segments:
                zs, dzs = seg.sample_track(t, track)
                z += zs
                dz += dzs
            return z, dz
        t0 = c.t0
        if c.type in ("bump", "pothole"):
            sign = 1.0 if c.type == "bump" else -1.0
            length = c.length
            on = (t >= t0) & (t <= t0 + length / c.speed)
            s = c.speed * (t[on] - t0)  # m from the leading edge, in [0, length]
            k = 2 * math.pi / length
            z[on] = sign * 0.5 * c.height * (1 - np.cos(k * s))
            dz[on] = sign * 0.5 * c.height * k * c.speed * np.sin(k * s)
            return z, dz
        on = (t >= t0) & (t < c.t1)
        tau = t[on] - t0
        if c.type == "sine":
            w = 2 * math.pi * c.frequency
            z[on] = c.amplitude * np.sin(w * tau)
            dz[on] = c.amplitude * w * np.cos(w * tau)
        elif c.type == "step":
            z[on] = c.height
        elif c.type == "iso8608":
            s = c.speed * tau  # m
            p, dp = _harmonic_sum(self._harmonics(track), s)  # m, m/m
            span = c.speed * (c.t1 - t0)  # m, may be inf
            w, dw = _fade(s, span, c.taper)
            z[on] = w * p
            dz[on] = c.speed * (dw * p + w * dp)
        return z, dz

    def _harmonics(self, track: str):
        if track == "left" or self.config.right_track == "identical":
            return self._iso
        if self._iso_right is None:
            self._iso_right = _right_track_harmonics(self.config, self._iso, self.track_width)
        return self._iso_right

    def events(self) -> list[tuple[float, str]]:
        """(time s, label) of each road feature, for markers in figures and recordings."""
        return self.config.events()


def make_road(config: RoadConfig, track_width: float | None = None) -> Road:
    """The road of ``config``; ``track_width`` (m, the vehicle's track_front) where the config leaves it unset."""
    return Road(config, track_width)


# --------------------------------------------------------------------------------------------- ISO 8608


def _iso8608_harmonics(c: RoadConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Harmonic spatial frequencies n_k (cycles/m), amplitudes a_k (m) and phases phi_k (rad) of an ISO 8608 road.

    n_k are the centres of ``n_harmonics`` equal bins over the band; a_k = sqrt(2 Gd(n_k) dn).
    """
    n_lo, n_hi = ISO8608_BAND
    dn = (n_hi - n_lo) / c.n_harmonics
    n = n_lo + dn * (np.arange(c.n_harmonics) + 0.5)  # (K,)
    amp = np.sqrt(2 * iso8608_psd(n, c.road_class) * dn)  # (K,)
    phase = np.random.default_rng(c.seed).uniform(0, 2 * math.pi, c.n_harmonics)  # (K,)
    return n, amp, phase


def _right_track_harmonics(c: RoadConfig, left, track_width: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The right track's (n_k, a_k, phases): the left track's n_k and a_k, phases phi_k + theta_k.

    theta_k is drawn from the road's ``seed`` after the left phases (which stay what they are): uniform on
    [0, 2 pi) for ``independent``, N(0, sigma_k^2) with sigma_k^2 = -2 ln gamma(n_k) for ``coherent`` (then
    E[exp(i theta_k)] = gamma(n_k), the isotropic coherence).
    """
    n, amp, phase = left
    rng = np.random.default_rng(c.seed)
    rng.uniform(0, 2 * math.pi, c.n_harmonics)  # the left track's phases
    if c.right_track == "independent":
        theta = rng.uniform(0, 2 * math.pi, c.n_harmonics)  # (K,)
    else:
        gamma = np.maximum(isotropic_coherence(n, track_width), 1e-300)  # (K,)
        theta = np.sqrt(-2 * np.log(gamma)) * rng.standard_normal(c.n_harmonics)  # (K,)
    return n, amp, phase + theta


def _harmonic_sum(harmonics, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """p(s) = sum_k a_k sin(2 pi n_k s + phi_k) and dp/ds at positions ``s`` (m), both (N,).

    Uniform ``s`` (equal steps to 1e-9 m): chirp-z transform in blocks. With s_j = s_b + j h and n_k = n_1 + k dn,

        p_j = Im( e^{i 2 pi n_1 j h} sum_k b_k W^{jk} ),   b_k = a_k e^{i (phi_k + 2 pi n_k s_b)},  W = e^{i 2 pi dn h},

    and dp/ds_j the real part of the same with b_k 2 pi n_k. Otherwise a direct sum over (samples, harmonics) chunks.
    """
    n, amp, phase = harmonics
    N, K = s.size, n.size
    p = np.empty(N)
    dp = np.empty(N)
    if N == 0:
        return p, dp
    h = (s[-1] - s[0]) / (N - 1) if N > 1 else 0.0
    uniform = N >= 64 and K >= 2 and h > 0 and np.max(np.abs(s - (s[0] + h * np.arange(N)))) <= 1e-9
    if uniform:
        from scipy.signal import czt

        dn = n[1] - n[0]
        W = np.exp(2j * math.pi * dn * h)
        coef = np.vstack([amp, amp * 2 * math.pi * n])  # (2, K): for p and for dp/ds
        for lo in range(0, N, _BLOCK):
            m = min(_BLOCK, N - lo)
            s_b = s[0] + lo * h
            b = coef * np.exp(1j * (phase + 2 * math.pi * np.mod(n * s_b, 1.0)))  # (2, K)
            X = czt(b, m, W, 1.0, axis=-1)  # (2, m)
            carrier = np.exp(2j * math.pi * n[0] * h * np.arange(m))  # (m,)
            p[lo : lo + m] = np.imag(carrier * X[0])
            dp[lo : lo + m] = np.real(carrier * X[1])
        return p, dp
    rate = amp * 2 * math.pi * n  # (K,)
    rows = max(1, _DIRECT_CHUNK // K)
    for lo in range(0, N, rows):
        arg = 2 * math.pi * np.outer(s[lo : lo + rows], n) + phase  # (rows, K)
        p[lo : lo + rows] = np.sin(arg) @ amp
        dp[lo : lo + rows] = np.cos(arg) @ rate
    return p, dp


def _fade(s: np.ndarray, span: float, taper: float) -> tuple[np.ndarray, np.ndarray]:
    """Raised-cosine window over a stretch [0, span] m with fades of ``taper`` m at both ends, and its d/ds.

    w = (1 - cos(pi s / taper)) / 2 on the first ``taper`` m, 1 in the middle, mirrored at the end; w and dw/ds
    are continuous (dw/ds = 0 where the fades meet the middle), so z_r stays C1 inside the stretch.
    """
    w = np.ones_like(s)
    dw = np.zeros_like(s)
    k = math.pi / taper if taper > 0 else math.inf
    if not math.isfinite(k):  # no taper, or one so small (5e-324 m) that pi / taper overflows: abrupt ends
        return w, dw
    for x, sign in ((s, 1.0), (span - s, -1.0)):  # distance into the fade from its outer edge
        inside = x < taper
        if not np.any(inside):
            continue
        xi = x[inside]
        w[inside] *= 0.5 * (1 - np.cos(k * xi))
        dw[inside] = sign * 0.5 * k * np.sin(k * xi)
    # Where both fades overlap (a stretch shorter than 2 taper) the product rule would be needed; validate() forbids it.
    return w, dw
