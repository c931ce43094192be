"""The rolling tire: a wheel of finite radius over the road profile, instead of a point at the contact centre.

A rigid circle of radius R rolling over a profile z(s) (s the distance along the road, m) carries its centre at
the height of the *locus* (the envelope of the circle's positions, the geometric limit of a tire's enveloping):

    z_env(x) = max over |xi| <= R of  z(x + xi) + sqrt(R^2 - xi^2) - R,

measured like z_r, from the height the hub has over a flat road. A bump narrower than the wheel lifts it less
than its height, an edge is met before the contact centre reaches it, and a pothole narrower than 2 R is bridged:
the wheel rests on both edges and drops only R - sqrt(R^2 - (w/2)^2) into a pit of width w. The rate follows from
the envelope theorem: where the maximum is at one xi*, d z_env / dx = z'(x + xi*), so dz_env / dt is the road's own
rate dz_r at the touching point (what the tire damper sees).

``[tire] model = "rolling"`` is the contact tire (unilateral, K_t and C_t, :mod:`tsfnn.plant`) driven by z_env
instead of z_r: :class:`RollingRoad` gives the envelope wherever a road is sampled (the loop, the road preview, the
two tracks of a vehicle). The profile along the road is the road sampled in time at the car's speed v
(s = v t), so every road type works, the temporal sine included.

Why the envelope and not a MuJoCo height field under a sphere: both give the same hub motion (the height-field model
of :func:`surface_model` is kept as the physics check of the envelope, within 1 mm in the tests), but the height
field's collision costs 20 to 130 times a bare quarter-car step (measured: 176-385 us a step with 5 mm cells, 1030 us
with 2 mm cells, against 8 to 31 us; RK4 collides four times a step), while the envelope is computed once per run
(68 ms for the 20 s paper road, docs/fidelity.md).
The rigid circle is the geometric limit: a real tire also deforms around an obstacle and smooths it further
(effective-road-plane models such as Schmeitz's tandem cams), which this model does not claim.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from .config import PlantConfig, SimConfig
from .plant import MODEL_PATH

__all__ = [
    "DEFAULT_RADIUS_M",
    "MAX_SPACING_M",
    "envelope",
    "envelope_reference",
    "RollingRoad",
    "surface_model",
    "surface_hub_heights",
]

#: The models' wheel radius (models/quarter_car.xml): the default ``[tire] radius``, m.
DEFAULT_RADIUS_M = 0.30
#: The profile is sampled at most this far apart (m) for the envelope: the discrete maximum of a smooth crest is
#: then within (h / 2)^2 / (2 R), about 10 um at R = 0.3 m, of the continuous one.
MAX_SPACING_M = 0.005


def _grid(t: np.ndarray, speed_mps: float, radius_m: float, spacing_m: float) -> tuple[int, float, int]:
    """(refinement m, fine time step s, offsets J): the fine grid t_0 + i dt / m holds every t_k at i = k m."""
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"times must be a non-empty 1-D array, got shape {t.shape}")
    if t.size == 1:
        dt = spacing_m / speed_mps
    else:
        steps = np.diff(t)
        dt = float(steps[0])
        if not (dt > 0 and np.allclose(steps, dt, rtol=1e-9, atol=1e-12)):
            raise ValueError("the rolling tire's envelope needs uniformly spaced, increasing times")
    m = max(1, math.ceil(speed_mps * dt / spacing_m - 1e-9))
    fine_dt = dt / m
    return m, fine_dt, int(math.floor(radius_m / (speed_mps * fine_dt) + 1e-9))


def envelope(
    sample, t, radius_m: float, speed_mps: float, spacing_m: float = MAX_SPACING_M
) -> tuple[np.ndarray, np.ndarray]:
    """The rolling circle's locus z_env and its rate at the uniformly spaced times ``t`` (s).

    Parameters
    ----------
    sample : callable
        ``sample(times) -> (z_r, dz_r)``, the road under the contact centre (m, m/s), vectorised.
    t : array_like
        Increasing, uniformly spaced times, s.
    radius_m : float
        The wheel's radius R, m; below the profile's spacing the envelope is the profile itself, bit for bit.
    speed_mps : float
        The car's speed v, m/s: the profile along the road is ``z(s) = z_r(s / v)``.
    spacing_m : float
        The largest spacing of the profile's samples, m (the time step is divided until v dt / m is within it).
        At a discontinuity (a step's edge) the envelope's error is up to the slope of the circle there times the
        spacing; on a smooth profile it is second order.

    Returns
    -------
    z_env, dz_env : numpy.ndarray
        m and m/s, the shape of ``t``.
    """
    t = np.asarray(t, dtype=float)
    m, fine_dt, J = _grid(t, speed_mps, radius_m, spacing_m)
    if J == 0:
        return sample(t)
    fine_t = t[0] + fine_dt * np.arange(-J, (t.size - 1) * m + J + 1)  # the profile, once
    z, dz = sample(fine_t)
    xi = speed_mps * fine_dt * np.arange(-J, J + 1)  # m, from the contact centre
    lift = np.sqrt(np.maximum(radius_m * radius_m - xi * xi, 0.0)) - radius_m  # m, <= 0
    centre = J + m * np.arange(t.size)  # index of each t_k on the fine grid
    best = np.full(t.size, -np.inf)
    at = np.zeros(t.size, dtype=np.intp)
    for j in range(2 * J + 1):  # one pass per offset: O(len(t) (2 J + 1)), no (len(t), 2 J + 1) array
        candidate = z[centre + (j - J)] + lift[j]
        higher = candidate > best  # the first maximum wins a tie, as the reference does
        best[higher] = candidate[higher]
        at[higher] = j
    return best, dz[centre + at - J]


def envelope_reference(
    sample, t, radius_m: float, speed_mps: float, spacing_m: float = MAX_SPACING_M
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`envelope` written plainly, one time at a time (the test's reference)."""
    t = np.asarray(t, dtype=float)
    m, fine_dt, J = _grid(t, speed_mps, radius_m, spacing_m)
    z_env, dz_env = np.empty(t.size), np.empty(t.size)
    for k in range(t.size):
        offsets = np.arange(-J, J + 1)
        z, dz = sample(t[0] + fine_dt * (m * k + offsets))  # tk and the profile around it, on the fine grid
        xi = speed_mps * fine_dt * offsets  # m
        heights = [z[i] + (math.sqrt(max(radius_m * radius_m - xi[i] * xi[i], 0.0)) - radius_m) for i in range(xi.size)]
        i = int(np.argmax(heights))
        z_env[k], dz_env[k] = heights[i], dz[i]
    return z_env, dz_env


class RollingRoad:
    """A road seen through a rolling wheel: ``sample`` and ``sample_track`` give the envelope (:func:`envelope`),
    ``events`` and ``config`` are the road's own."""

    def __init__(self, road, radius_m: float, speed_mps: float):
        self.road, self.radius_m, self.speed_mps = road, float(radius_m), float(speed_mps)
        self.config = road.config

    def sample(self, t):
        return envelope(self.road.sample, t, self.radius_m, self.speed_mps)

    def sample_track(self, t, track: str):
        return envelope(lambda tt: self.road.sample_track(tt, track), t, self.radius_m, self.speed_mps)

    def events(self):
        return self.road.events()


def surface_model(
    plant: PlantConfig,
    sim: SimConfig,
    profile_s_m: np.ndarray,
    profile_z_m: np.ndarray,
    radius_m: float = DEFAULT_RADIUS_M,
    *,
    ring_mass_kg: float = 1.0,
    impedance: float = 0.999,
) -> mujoco.MjModel:
    """The physics check of the envelope: the quarter car over a MuJoCo height field of the profile.

    The road is a height field (two identical rows, so the surface is constant across the track) on a body that
    slides along x, written ``-v t`` each step so that the profile moves under the wheel. A sphere of ``radius_m``
    (the wheel's section in the plane of travel) on a gravity-compensated ring body of ``ring_mass_kg`` touches it
    through a near-rigid frictionless contact (time constant 2 dt, ``impedance`` d; the height field yields several
    contacts at once, which a near-rigid contact makes harmless), and the tire's K_t and C_t act between the ring
    and the wheel as an affine actuator ``F = (m_s + m_us) g - K_t L - C_t dL/dt`` on the tendon ``L = z_u - z_ring``
    (sensor ``tire_force``: the force on the wheel). Joints: ``road_x``, ``wheel_z``, ``chassis_z``, ``ring_z``.
    The contact's static penetration is cancelled by its margin, so qpos = 0 is the static equilibrium.
    """
    s = np.asarray(profile_s_m, dtype=float)
    z = np.asarray(profile_z_m, dtype=float)
    cell = float(s[1] - s[0])
    z_lo, z_hi = float(z.min()), float(z.max())
    span = max(z_hi - z_lo, 1e-3)
    spec = mujoco.MjSpec.from_file(str(MODEL_PATH))
    spec.option.timestep = sim.dt
    spec.option.gravity = [0.0, 0.0, -plant.g]
    spec.body("wheel").mass = plant.m_us
    spec.body("chassis").mass = plant.m_s
    spec.delete(spec.geom("road_surface"))
    spec.delete(spec.sensor("tire_load"))
    spec.delete(spec.tendon("tire"))
    hf = spec.add_hfield(name="road_profile", nrow=2, ncol=z.size)
    half_length = 0.5 * cell * (z.size - 1)
    hf.size = [half_length, 0.25, span, 0.1]
    row = (z - z_lo) / span
    hf.userdata = np.concatenate([row, row]).tolist()
    track = spec.worldbody.add_body(name="road_track", gravcomp=1, mass=1e9, inertia=[1e9] * 3, explicitinertial=True)
    track.add_joint(name="road_x", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0])
    track.add_geom(
        name="road_profile",
        type=mujoco.mjtGeom.mjGEOM_HFIELD,
        hfieldname="road_profile",
        pos=[s[0] + half_length, 0, z_lo],
        contype=0,
        conaffinity=0,
    )
    ring = spec.worldbody.add_body(
        name="tire_ring", pos=[0, 0, radius_m], mass=ring_mass_kg, inertia=[0.01] * 3, explicitinertial=True
    )
    ring.gravcomp = 1
    ring.add_joint(name="ring_z", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1])
    ring.add_geom(
        name="ring_contact", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius_m, 0, 0], contype=0, conaffinity=0
    )
    pair = spec.add_pair(name="rolling_tire", geomname1="road_profile", geomname2="ring_contact", condim=1)
    pair.solref = [2 * sim.dt, 1.0]
    pair.solimp = [impedance, impedance, 0.001, 0.5, 2.0]
    tendon = spec.add_tendon(name="tire")
    tendon.wrap_joint("wheel_z", 1.0)
    tendon.wrap_joint("ring_z", -1.0)
    spring = spec.add_actuator(name="tire_spring", trntype=mujoco.mjtTrn.mjTRN_TENDON, target="tire")
    spring.gainprm[0] = 0.0
    spring.biastype = mujoco.mjtBias.mjBIAS_AFFINE
    spring.biasprm[:3] = [plant.static_tire_load_N, -plant.K_t, -plant.C_t]
    spring.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    spring.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
    spec.add_sensor(
        name="tire_force",
        type=mujoco.mjtSensor.mjSENS_ACTUATORFRC,
        objtype=mujoco.mjtObj.mjOBJ_ACTUATOR,
        objname="tire_spring",
    )
    model = spec.compile()
    # The contact's static penetration, measured with the car at rest on the flat start, goes into its margin.
    data = mujoco.MjData(model)
    ring_q = model.joint("ring_z").qposadr[0]
    for _ in range(2):
        mujoco.mj_resetData(model, data)
        for _ in range(int(round(0.5 / sim.dt))):
            mujoco.mj_step(model, data)
        model.pair_margin[0] -= data.qpos[ring_q]
    return model


def surface_hub_heights(model: mujoco.MjModel, speed_mps: float, t: np.ndarray) -> np.ndarray:
    """Drive :func:`surface_model`'s road under the wheel at ``speed_mps`` (its joint written ``-v t`` before each
    step) and return the hub's height z_u (m) at the times ``t`` (s, the model's steps from 0)."""
    data = mujoco.MjData(model)
    x, wheel = model.joint("road_x"), model.joint("wheel_z").qposadr[0]
    z_u = np.empty(len(t))
    for k, tk in enumerate(t):
        data.qpos[x.qposadr[0]], data.qvel[x.dofadr[0]] = -speed_mps * tk, -speed_mps
        z_u[k] = data.qpos[wheel]
        mujoco.mj_step(model, data)
    return z_u
