"""Half- and full-car trajectories built by hand from the linear small-angle model (scipy), with the contract's
columns, for the recording and figure tests: a 3 cm bump under the left track, the rear wheels seeing it
(a + b) / speed later, a skyhook-like force per corner, and a x50 suspension and tire spring at one corner."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from scipy.linalg import expm

from tsfnn.config import ExperimentConfig, FaultConfig, SimConfig
from tsfnn.trajectory import Trajectory

CORNERS = {"half_car": ("f", "r"), "full_car": ("fl", "fr", "rl", "rr")}


@dataclasses.dataclass(frozen=True)
class StandInVehicle:
    """The contract's VehicleConfig fields (SI), until tsfnn.config has its own."""

    type: str = "full_car"
    m_s: float = 1460.0
    I_xx: float = 460.0
    I_yy: float = 2460.0
    a: float = 1.011
    b: float = 1.803
    track_front: float = 1.51
    track_rear: float = 1.51
    m_us_front: float = 40.0
    m_us_rear: float = 35.5
    K_a_front: float = 19960.0
    K_a_rear: float = 17500.0
    C_a_front: float = 1290.0
    C_a_rear: float = 1690.0
    K_t_front: float = 175500.0
    K_t_rear: float = 175500.0
    C_t_front: float = 0.0
    C_t_rear: float = 0.0
    u_max: float = 3000.0
    g: float = 9.81
    seat_x: float = 0.3
    seat_y: float = 0.35
    speed: float = 20.0


@dataclasses.dataclass(frozen=True)
class StandInFault(FaultConfig):
    corner: Any = "all"


@dataclasses.dataclass(frozen=True)
class StandInExperiment(ExperimentConfig):
    vehicle: Any = dataclasses.field(default_factory=StandInVehicle)


def vehicle_config(vehicle_type: str, *, duration: float, fault_corner: str, fault_time: float):
    """The experiment: tsfnn.config's VehicleConfig when it exists, else the stand-ins above."""
    try:
        from tsfnn.config import VehicleConfig
    except ImportError:
        VehicleConfig = None
    fault = dict(time=fault_time, K_a_factor=50.0, K_t_factor=50.0, corner=fault_corner)
    sim = SimConfig(duration=duration)
    if VehicleConfig is not None and "vehicle" in {f.name for f in dataclasses.fields(ExperimentConfig)}:
        return ExperimentConfig(sim=sim, vehicle=VehicleConfig(type=vehicle_type), faults=(FaultConfig(**fault),))
    return StandInExperiment(sim=sim, vehicle=StandInVehicle(type=vehicle_type), faults=(StandInFault(**fault),))


def _corner_geometry(v, corners):
    if len(corners) == 2:
        return {"f": (v.a, 0.0, "front"), "r": (-v.b, 0.0, "rear")}
    tf, tr = v.track_front / 2, v.track_rear / 2
    return {"fl": (v.a, tf, "front"), "fr": (v.a, -tf, "front"), "rl": (-v.b, tr, "rear"), "rr": (-v.b, -tr, "rear")}


def _bump(t, start=0.5, height=0.03, duration=0.015):
    """A raised-cosine bump (m) and its rate (m/s) at times t (s)."""
    s = np.clip((t - start) / duration, 0.0, 1.0)
    inside = (t > start) & (t < start + duration)
    return 0.5 * height * (1 - np.cos(2 * np.pi * s)), np.where(
        inside, height * np.pi / duration * np.sin(2 * np.pi * s), 0.0
    )


def linear_vehicle_run(vehicle_type="full_car", *, duration=2.0, fault_corner=None, fault_time=1.0, c_sky=1500.0):
    """(config, Trajectory) of the linear small-angle vehicle, exact per step (matrix exponential, road and force
    held over the step), the fault switching the faulted corner's K_a and K_t to x50 at ``fault_time``."""
    corners = CORNERS[vehicle_type]
    fault_corner = fault_corner or corners[0]
    config = vehicle_config(vehicle_type, duration=duration, fault_corner=fault_corner, fault_time=fault_time)
    v, dt = config.vehicle, config.sim.dt
    geo = _corner_geometry(v, corners)
    full = len(corners) == 4
    nb = 3 if full else 2  # body dofs: z, theta (, phi)
    nq = nb + len(corners)
    # The half car is the left half of the car (tsfnn.vehicles): m_s / 2 and I_yy / 2.
    m_body, I_yy = (v.m_s, v.I_yy) if full else (v.m_s / 2, v.I_yy / 2)
    M = np.diag([m_body, I_yy] + ([v.I_xx] if full else []) + [getattr(v, f"m_us_{geo[c][2]}") for c in corners])
    # z_s_c = J_c q: the chassis point above wheel c (z - x theta + y phi); the wheel's own row picks z_u_c.
    J = np.zeros((len(corners), nq))
    W = np.zeros((len(corners), nq))
    for i, c in enumerate(corners):
        x, y, _ = geo[c]
        J[i, :nb] = [1.0, -x] + ([y] if full else [])
        W[i, nb + i] = 1.0
    D = J - W  # travel

    def matrices(K_a, C_a, K_t, C_t):
        K = D.T @ np.diag(K_a) @ D + W.T @ np.diag(K_t) @ W
        C = D.T @ np.diag(C_a) @ D + W.T @ np.diag(C_t) @ W
        Mi = np.linalg.inv(M)
        A = np.block([[np.zeros((nq, nq)), np.eye(nq)], [-Mi @ K, -Mi @ C]])
        Bu = np.vstack([np.zeros((nq, len(corners))), Mi @ D.T])  # u_c pushes the chassis up and the wheel down
        Bw = np.vstack([np.zeros((nq, 2 * len(corners))), Mi @ W.T @ np.hstack([np.diag(K_t), np.diag(C_t)])])
        return A, np.hstack([Bu, Bw])

    def coef(name):
        return np.array([getattr(v, f"{name}_{geo[c][2]}") for c in corners], dtype=float)

    nominal = {k: coef(k) for k in ("K_a", "C_a", "K_t", "C_t")}
    n = int(round(duration / dt)) + 1
    t = np.arange(n) * dt
    lag = (v.a + v.b) / v.speed
    z_r, dz_r = np.zeros((n, len(corners))), np.zeros((n, len(corners)))
    for i, c in enumerate(corners):
        if c in ("f", "r", "fl", "rl"):  # the left track
            z_r[:, i], dz_r[:, i] = _bump(t - (lag if geo[c][2] == "rear" else 0.0))
    X = np.zeros((n, 2 * nq))
    X[0, 0] = 0.02  # a 2 cm heave, every wheel at rest
    U, Ucmd, Acc = np.zeros((n, len(corners))), np.zeros((n, len(corners))), np.zeros((n, nq))
    coefs = {k: np.tile(val, (n, 1)) for k, val in nominal.items()}
    fi = corners.index(fault_corner)
    for k in ("K_a", "K_t"):
        coefs[k][t >= fault_time - 1e-12, fi] *= 50.0
    cache = {}
    for k in range(n):
        key = (coefs["K_a"][k].tobytes(), coefs["K_t"][k].tobytes())
        if key not in cache:
            A, B = matrices(coefs["K_a"][k], coefs["C_a"][k], coefs["K_t"][k], coefs["C_t"][k])
            m = A.shape[0]
            aug = expm(np.block([[A, B], [np.zeros((B.shape[1], m + B.shape[1]))]]) * dt)
            cache[key] = (A, B, aug[:m, :m], aug[:m, m:])
        A, B, Phi, Gam = cache[key]
        dzs = J @ X[k, nq:]
        Ucmd[k] = -c_sky * dzs
        U[k] = np.clip(Ucmd[k], -v.u_max, v.u_max)
        inp = np.concatenate([U[k], z_r[k], dz_r[k]])
        Acc[k] = (A @ X[k] + B @ inp)[nq:]
        if k + 1 < n:
            X[k + 1] = Phi @ X[k] + Gam @ inp
    q, dq = X[:, :nq], X[:, nq:]
    cols = {"t": t, "z": q[:, 0], "dz": dq[:, 0], "theta": q[:, 1], "dtheta": dq[:, 1]}
    if full:
        cols.update(phi=q[:, 2], dphi=dq[:, 2])
    cols.update(ddz=Acc[:, 0], ddtheta=Acc[:, 1])
    if full:
        cols.update(ddphi=Acc[:, 2])
    for i, c in enumerate(corners):
        share = v.b if geo[c][2] == "front" else v.a
        static = (m_body * share / (v.a + v.b) / (2 if full else 1) + getattr(v, f"m_us_{geo[c][2]}")) * v.g
        zu, dzu = q[:, nb + i], dq[:, nb + i]
        cols.update(
            {
                f"z_s_{c}": q @ J[i],
                f"dz_s_{c}": dq @ J[i],
                f"z_u_{c}": zu,
                f"dz_u_{c}": dzu,
                f"z_r_{c}": z_r[:, i],
                f"dz_r_{c}": dz_r[:, i],
                f"u_cmd_{c}": Ucmd[:, i],
                f"u_{c}": U[:, i],
                f"F_z_{c}": static - coefs["K_t"][:, i] * (zu - z_r[:, i]) - coefs["C_t"][:, i] * (dzu - dz_r[:, i]),
                **{f"{k}_{c}": coefs[k][:, i].copy() for k in ("K_a", "C_a", "K_t", "C_t")},
            }
        )
    events = [(0.5, "bump (3 cm, left track)"), (fault_time, "fault: K_a x50, K_t x50")]
    return config, Trajectory(columns=cols, events=events, config=config)
