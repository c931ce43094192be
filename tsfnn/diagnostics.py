"""Why a run diverged: a one-line hint for the divergence message (docs/reliability.md).

The quarter car is linear between faults, so the first suspect is the integrator: the stiffest mode of eq. (4)
with the coefficients in force at the divergence (faults applied, bump stops engaged) has the frequency
omega = max |eig(A)| (rad/s), and a fixed-step integrator is stable only while omega dt stays below its limit on
the imaginary axis. Measured on this model (tire spring fault from x3000 to x20000 at dt = 0.5 ms, 0.5 s from a
1 um wheel offset, tests/test_reliability.py): RK4 stays bounded up to omega dt = 2.57 and diverges at 2.96 (the
theory: 2 sqrt 2 = 2.83); Euler, implicit and implicitfast stay bounded at 1.81 and diverge at 2.09 (theory: 2).
MuJoCo's implicit integrators are implicit in the *velocity* derivatives (dampers) only, so a stiff spring limits
them just as it limits semi-implicit Euler; they are not unconditionally stable here.

When omega dt is inside the limit the integrator is not the cause. If the passive car of the same experiment passes
the limit too (``tsfnn.sim`` simulates it up to half a second past the divergence), or the run is the passive car,
the plant itself did it and the hint says so: ``sim.divergence_limit`` is a sanity bound, and the motion may be real.
Otherwise the hint points at the loop: the T-S FNN's
compensator gain k/gamma against the control period (the sampled-data limit (k/gamma) T ~ 2 of
docs/tsfnn_gains.md), saturation at ``plant.u_max``, or the state limit ``sim.divergence_limit`` itself (a large but
real motion: a stiff fault from an initial offset, a large road input).

A half or full car's hint is the same test on the stiffest mode of its linear model in force at the divergence
(:func:`vehicle_hint`, from the plant), with the bump stops engaged at every corner that has them
(:func:`vehicle_stiffest_mode`).

Bump stops (``[suspension] travel_limit``) are judged engaged: a stop in contact is a spring bump_stiffness and a
damper bump_damping in parallel with the suspension's, the stiffest the plant gets, and the divergence it causes is
the one the free plant's modes would miss. Engaging every stop at once is the worst case: a stiffer spring only
raises the undamped frequencies (M^-1 K grows by a positive semi-definite term).

``diagnose(traj, config)`` also catches the one divergence ``simulate`` cannot see: a road input beyond MuJoCo's
limit (1e10) makes MuJoCo reset the state to the equilibrium at every step (``mjWARN_BADQVEL``/``BADQPOS``), and
the run would otherwise finish "ok" with a trajectory of resets.
"""

from __future__ import annotations

import math

import numpy as np

from .config import axle_of
from .linear_model import state_matrix
from .plant import COEFFICIENTS
from .trajectory import Divergence, Trajectory
from .vehicles import vehicle_matrices

__all__ = [
    "STABILITY_LIMITS",
    "coefficients_at",
    "stiffest_mode",
    "stability_hint",
    "vehicle_stiffest_mode",
    "vehicle_hint",
    "diagnose",
]

#: omega dt beyond which each ``sim.integrator`` diverges on an undamped spring (imaginary axis).
STABILITY_LIMITS = {"RK4": 2.0 * math.sqrt(2.0), "Euler": 2.0, "implicit": 2.0, "implicitfast": 2.0}

#: MuJoCo's mjMAXVAL: a qpos or qvel beyond it (or not finite) resets the simulation.
MUJOCO_MAX_VALUE = 1e10

_RESET_WARNINGS = ("mjWARN_BADQPOS", "mjWARN_BADQVEL")


def coefficients_at(config, time_s: float) -> dict[str, float]:
    """K_a, C_a, K_t, C_t (N/m, N s/m) in force at ``time_s``: the nominal plant times every fault applied by then.

    A fault acts from the first physics step at or after its time (tsfnn.sim), so the step of ``time_s`` decides.
    """
    p, dt = config.plant, config.sim.dt
    coef = {"K_a": p.K_a, "C_a": p.C_a, "K_t": p.K_t, "C_t": p.C_t}
    k = int(round(time_s / dt))
    for f in config.faults:
        if int(math.ceil(f.time / dt - 1e-9)) <= k:
            for name, factor in f.factors.items():
                coef[name] *= factor
    return coef


# The bump stop's damping is taken into the linear model with its stiffness (in parallel with C_a). It barely moves
# an underdamped mode's |eig| (a one-degree-of-freedom mode's |lambda| is its natural frequency whatever its
# damping; on the quarter car the default 1000 N s/m moves a 5e7 N/m stop's omega by 4e-5), but a damping that
# overdamps a mode gives a fast real eigenvalue near c / m_eff, and omega dt past the limit there diverges an
# explicit step just the same (the real-axis limits: RK4 2.79, Euler 2). MuJoCo's implicit integrators do not spare
# it: the stop is a constraint force, outside the passive damping (qDeriv) they take implicitly. Leaving it out
# could only miss a divergence.


def stiffest_mode(config, time_s: float) -> tuple[float, dict[str, float]]:
    """(omega rad/s, coefficients) of the stiffest mode at ``time_s``; bump stops counted as engaged when set."""
    coef = coefficients_at(config, time_s)
    K_a, C_a = coef["K_a"], coef["C_a"]
    if config.suspension.travel_limit is not None:  # the worst case: the stop engaged, in parallel with K_a, C_a
        K_a, C_a = K_a + config.suspension.bump_stiffness, C_a + config.suspension.bump_damping  # damping: see above
    truth = config.truth_plant  # the masses driven ([mismatch])
    A = state_matrix(truth.m_s, truth.m_us, K_a, C_a, coef["K_t"], coef["C_t"])
    with np.errstate(all="ignore"):
        eig = np.linalg.eigvals(A) if np.all(np.isfinite(A)) else np.array([np.inf])
    return float(np.max(np.abs(eig))), coef


def _plant_hint(config, passive_at) -> str | None:
    """The hint when the plant itself diverges: a passive car, or ``passive_at()`` (the time, s, at which the
    passive car of the same experiment passes the limit too, else None; called only here, it may simulate)."""
    bound = config.sim.divergence_limit
    limit = f"sim.divergence_limit = {bound:g} is a sanity bound: raise it if so large a motion is real"
    if getattr(config.controller, "TYPE", "") == "passive":
        return f"the passive car (no force) passed the limit: the plant itself did it, not a controller; {limit}"
    t = passive_at() if passive_at is not None else None
    if t is not None:
        return (
            f"the passive car of this experiment passes the limit too (at t = {t:.6g} s): the plant did it, not the "
            f"controller; {limit}"
        )
    return None


def _controller_hint(config, passive_at=None) -> str:
    plant_hint = _plant_hint(config, passive_at)
    if plant_hint is not None:
        return plant_hint
    c, T = config.controller, config.sim.control_period
    if getattr(c, "TYPE", "") == "tsfnn":
        k = np.broadcast_to(np.asarray(c.k, float), (4,))
        gamma = np.broadcast_to(np.asarray(c.gamma, float), (4,))
        if np.any((gamma == 0) & (k > 0)):
            return (
                f"controller.gamma = 0 with k > 0 is the sign law of eq. (19): chattering of size k at "
                f"sim.control_period = {T:g} s; try gamma > 0"
            )
        ratio = float(np.max(np.where(gamma > 0, k / np.where(gamma > 0, gamma, 1.0), 0.0)))
        if ratio * T > 1.0:
            return (
                f"controller k/gamma = {ratio:.4g} 1/s at sim.control_period = {T:g} s gives (k/gamma) T = "
                f"{ratio * T:.3g}, near or past the sampled-data limit ~2 (docs/tsfnn_gains.md): lower k/gamma"
            )
    return (
        f"check the controller's gains at sim.control_period = {T:g} s, saturation at plant.u_max = "
        f"{config.plant.u_max:g} N, and sim.divergence_limit = {config.sim.divergence_limit:g} (raise it if so "
        f"large a motion is real)"
    )


def stability_hint(config, time_s: float, passive_at=None) -> str:
    """One line: omega dt of the stiffest mode at ``time_s`` against the integrator's limit, else the plant itself
    (a passive car, or ``passive_at()`` says the passive car diverges too) or the loop's suspects."""
    omega, coef = stiffest_mode(config, time_s)
    dt, integ = config.sim.dt, config.sim.integrator
    limit = STABILITY_LIMITS[integ]
    wdt = omega * dt
    stops = config.suspension.travel_limit is not None
    engaged = " with the bump stops engaged" if stops else ""
    bump = f" + suspension.bump_stiffness = {config.suspension.bump_stiffness:.4g} N/m" if stops else ""
    where = (
        f"stiffest mode omega = {omega:.4g} rad/s{engaged} (K_a = {coef['K_a']:.4g} N/m{bump}, K_t = "
        f"{coef['K_t']:.4g} N/m in force at t = {time_s:.6g} s)"
    )
    if not math.isfinite(wdt) or wdt > limit:
        return (
            f"{where}: omega*dt = {wdt:.3g} > {limit:.3g}, the stability limit of {integ}; make sim.dt smaller "
            f"than {limit / omega:.3g} s" + (" or use RK4" if integ != "RK4" and wdt < STABILITY_LIMITS["RK4"] else "")
        )
    return (
        f"{where}: omega*dt = {wdt:.3g} is inside {integ}'s limit {limit:.3g}, so not the integrator; "
        + _controller_hint(config, passive_at)
    )


def _reset_divergence(traj: Trajectory, config) -> Divergence | None:
    """The divergence hidden by MuJoCo's reset (see the module docstring), or None."""
    found = [w for w in _RESET_WARNINGS if traj.warnings.get(w)]
    if not found:
        return None
    z_r, dz_r = traj.columns["z_r"], traj.columns["dz_r"]
    with np.errstate(all="ignore"):
        bad = ~(np.abs(z_r) < MUJOCO_MAX_VALUE) | ~(np.abs(dz_r) < MUJOCO_MAX_VALUE)
    i = int(np.argmax(bad)) if bad.any() else 0
    t = float(traj.columns["t"][i]) if len(traj) else 0.0
    state = tuple(float(traj.columns[c][i]) for c in ("z_s", "dz_s", "z_u", "dz_u")) if len(traj) else (math.nan,) * 4
    what = (
        f"the road input z_r = {z_r[i]:.4g} m, dz_r = {dz_r[i]:.4g} m/s is beyond MuJoCo's limit {MUJOCO_MAX_VALUE:g}"
        if bad.any()
        else "a value beyond MuJoCo's limit 1e10 or not finite"
    )
    return Divergence(
        t,
        state,
        f"MuJoCo reset the simulation ({', '.join(found)}): {what}",
        hint="check the [road] section (amplitude, height, length, speed)" if bad.any() else stability_hint(config, t),
    )


def vehicle_stiffest_mode(plant, config) -> tuple[float, tuple[str, ...]]:
    """(omega rad/s, the corners whose bump stops are engaged) of a half or full car's stiffest mode: max |eig(A)|
    of the plant's linear model in force (faults applied) with, at each corner that has stops (its axle's
    ``[suspension]`` values), bump_stiffness added to K_a and bump_damping to C_a (the module docstring; the
    damping as in :func:`stiffest_mode`)."""
    stop_corners = tuple(c for c, on in zip(plant.corner_names, plant.corner_stops) if on)

    def engaged(c: str, key: str) -> float:  # the coefficient in force at corner c, its stop's added where it has one
        added = {"K_a": "bump_stiffness", "C_a": "bump_damping"}.get(key) if c in stop_corners else None
        value = plant.coefficients[c][key]
        return value + getattr(config.suspension.at_corner(c), added) if added else value

    coef = [np.array([engaged(c, k) for c in plant.corner_names]) for k in COEFFICIENTS]
    A, _, _ = vehicle_matrices(plant.mass_diag, plant.J_a, plant.J_u, *coef)  # as plant.linear_model() builds it
    with np.errstate(all="ignore"):
        eig = np.linalg.eigvals(A) if np.all(np.isfinite(A)) else np.array([np.inf])
    return float(np.max(np.abs(eig))), stop_corners


def _stops_named(config, corners: tuple[str, ...]) -> str:
    """' with the bump stops engaged at fl, fr (suspension.bump_stiffness_front = 5e+07 N/m)': the stops counted,
    by corner and by the key that sets their stiffness."""
    susp, keys = config.suspension, {}
    for c in corners:
        axle = axle_of(c)
        key = f"bump_stiffness_{axle}" if getattr(susp, f"bump_stiffness_{axle}") is not None else "bump_stiffness"
        keys[key] = susp.axle_value("bump_stiffness", axle)
    named = ", ".join(f"suspension.{k} = {v:.4g} N/m" for k, v in keys.items())
    return f" with the bump stops engaged at {', '.join(corners)} ({named})"


def vehicle_hint(plant, config, passive_at=None) -> str:
    """One line for a half or full car's divergence: the stiffest mode of the plant's linear model in force (faults
    applied, bump stops engaged: :func:`vehicle_stiffest_mode`) against the integrator's limit, else the plant
    itself or the loop's suspects (as :func:`stability_hint`)."""
    omega, stop_corners = vehicle_stiffest_mode(plant, config)
    dt, integ = config.sim.dt, config.sim.integrator
    limit = STABILITY_LIMITS[integ]
    engaged = _stops_named(config, stop_corners) if stop_corners else ""
    where = f"stiffest mode of the {plant.TYPE} omega = {omega:.4g} rad/s{engaged}: omega*dt = {omega * dt:.3g}"
    if not math.isfinite(omega * dt) or omega * dt > limit:
        return f"{where} > {limit:.3g}, the stability limit of {integ}; make sim.dt smaller than {limit / omega:.3g} s"
    plant_hint = _plant_hint(config, passive_at)
    if plant_hint is not None:
        return f"{where} is inside {integ}'s limit {limit:.3g}, so not the integrator; {plant_hint}"
    from .analysis import per_corner_instability

    unstable = per_corner_instability(config)  # on the nominal vehicle, and after each fault
    if unstable:
        return (
            f"{where} is inside {integ}'s limit {limit:.3g}, so not the integrator; the controller, designed on each "
            f"corner's quarter car, is unstable on the {plant.TYPE}'s linear model: a closed-loop pole at "
            + ", ".join(map(str, unstable))
        )
    return (
        f"{where} is inside {integ}'s limit {limit:.3g}, so not the integrator; check the controller's gains at "
        f"sim.control_period = {config.sim.control_period:g} s and sim.divergence_limit = "
        f"{config.sim.divergence_limit:g}"
    )


def diagnose(traj: Trajectory, config, plant=None, passive_at=None) -> Trajectory:
    """Give ``traj.divergence`` its hint (and report a reset-hidden divergence); returns ``traj``, changed in place.

    ``plant``: the run's plant as it ended (:class:`tsfnn.vehicle_interface.Plant`); a half or full car's hint
    comes from its linear model in force (:func:`vehicle_hint`), so it is needed there. ``passive_at``: called
    (once, only when the integrator is not the cause) for the time the passive car of the experiment passes the
    limit too, or None (``tsfnn.sim`` simulates it)."""
    div = traj.divergence
    if len(getattr(plant, "corner_names", ("",))) > 1:
        if div is not None and not div.hint:
            div.hint = vehicle_hint(plant, config, passive_at)
        return traj
    if div is None:
        traj.divergence = _reset_divergence(traj, config)
    elif not div.hint:
        div.hint = stability_hint(config, div.time_s, passive_at)
    return traj
