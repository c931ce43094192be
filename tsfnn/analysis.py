"""Linear analysis of the closed loops on eq. (4): eigenvalues under stiffness faults, frequency responses.

Every linear controller is written as one continuous-time state space from what it may measure to the force,

    dxk/dt = A_k xk + B_k m,   u = C_k xk + D_k m,   m = [z_s, dz_s, z_u, dz_u, ddz_s]   (m, m/s, m, m/s, m/s^2; N)

(:class:`LinearController`): a static state feedback has no xk (LQR: D_k = [-K, 0]; skyhook: -c_sky on dz_s;
passive: zero), the H-infinity controller reads sd = z_s - z_u and ab = ddz_s. :data:`LINEAR` maps a
``[controller] type`` to the function that gives it (another linear controller adds itself there). The loop runs the
controllers at the control period (1 kHz); the analysis is continuous time, and the measured responses below check
that the sampled loop follows it.

With the plant of eq. (4) (coefficients multiplied by ``factors``: a fault that lasts), the body acceleration
ddz_s = A[1] x + B[1] u + E[1] w is itself a measurement; for a controller with D_k[4] != 0 the algebraic loop
u = ... + D_k[4] (A[1] x + B[1] u + E[1] w) is solved: u = g (C_k xk + (D_k[:4] + D_k[4] A[1]) x + D_k[4] E[1] w),
g = 1 / (1 - D_k[4] B[1]). The closed loop (:func:`closed_loop`) has the state [x; xk], the road input
w = [z_r, dz_r] and the outputs

    z = [ddz_s (m/s^2), z_s - z_u (suspension travel, m), z_u - z_r (tire deflection, m)].

Frequency responses over road displacement (:func:`frequency_response`): with z_r = Z e^{j w t}, dz_r = j w Z, so
H(j w) = C (j w I - A)^-1 (B_r + j w B_dr) + D_r + j w D_dr; |H| of body acceleration in (m/s^2)/m, of travel and
tire deflection in m/m. Measured ones (:func:`measured_response`) are Welch's H1 = P_{z_r y} / P_{z_r z_r}
(``scipy.signal.csd``/``welch``) from a trajectory on an ISO 8608 road, with the coherence beside them.

For a batch (``tsfnn report``): :func:`frequency_curves` takes the runs of a batch on ISO 8608 roads, cuts each into
its intervals of constant coefficients (before and after a fault: :func:`constant_intervals`), measures each
interval long enough, and adds the analytic curve of every linear controller among them for each plant state found
(:func:`plant_state`: the coefficients over the nominal ones, and the ``[mismatch]`` masses); :func:`frequency_figure`
draws them, :func:`frequency_table` gives their RMS gains over :data:`BANDS_HZ`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.linalg
import scipy.signal

from .linear_model import plant_matrices

__all__ = [
    "LinearController",
    "LINEAR",
    "OUTPUTS",
    "linear_controller",
    "closed_loop",
    "eigenvalues",
    "damping_ratios",
    "stability_table",
    "frequency_response",
    "measured_response",
    "frequency_figure",
    "BANDS_HZ",
    "band_gain",
    "constant_intervals",
    "plant_state",
    "frequency_curves",
    "frequency_table",
    "per_corner_closed_loop",
    "PlantPole",
    "per_corner_poles",
    "per_corner_instability",
]

#: Closed-loop outputs, with units: name -> unit of |output / z_r|.
OUTPUTS = {"ddz_s": "(m/s^2)/m", "travel": "m/m", "tire_deflection": "m/m"}


@dataclass(frozen=True)
class LinearController:
    """dxk/dt = A xk + B m, u = C xk + D m, m = [z_s, dz_s, z_u, dz_u, ddz_s]; u in N."""

    A: np.ndarray  # (nk, nk)
    B: np.ndarray  # (nk, 5)
    C: np.ndarray  # (1, nk)
    D: np.ndarray  # (1, 5)

    @classmethod
    def static(cls, gain) -> "LinearController":
        """u = gain @ m, no state; ``gain`` (5,) or (4,) (then ddz_s is not read)."""
        g = np.zeros(5)
        gain = np.asarray(gain, dtype=float).ravel()
        g[: gain.size] = gain
        return cls(A=np.zeros((0, 0)), B=np.zeros((0, 5)), C=np.zeros((1, 0)), D=g[None, :])

    @property
    def order(self) -> int:
        return self.A.shape[0]


def _passive(config, plant, control_period) -> LinearController:
    return LinearController.static(np.zeros(4))


def _skyhook(config, plant, control_period) -> LinearController:
    return LinearController.static([0.0, -config.c_sky, 0.0, 0.0])


def _lqr(config, plant, control_period) -> LinearController:
    from .controllers import lqr

    return LinearController.static(-lqr.design(config, plant).K)


def _hinf(config, plant, control_period) -> LinearController:
    from .controllers import hinf

    law = hinf.design(config, plant).controller  # y = [sd, ab] -> N
    S = np.array([[1.0, 0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 1.0]])  # (2, 5): y = S m
    A, B, C, D = (np.asarray(v, dtype=float) for v in (law.A, law.B, law.C, law.D))
    return LinearController(A=A, B=B @ S, C=C, D=D @ S)


def _mpc(config, plant, control_period) -> LinearController:
    """The MPC with no constraint active and no road: its unconstrained first move u = -K x. The road preview is a
    feedforward of z_r(t + tau): it leaves the eigenvalues alone but changes the road responses, so the analytic
    responses of ``mpc`` are those without preview (the measured ones have it)."""
    from .controllers import mpc

    return LinearController.static(-mpc.design(config, plant, control_period).K)


#: ``[controller] type`` -> f(config, plant, control_period) -> LinearController.
LINEAR: dict[str, Callable[..., LinearController]] = {
    "passive": _passive,
    "skyhook": _skyhook,
    "lqr": _lqr,
    "hinf": _hinf,
    "mpc": _mpc,
}


def linear_controller(config, plant, control_period: float = 0.001) -> LinearController:
    """The linear form of the controller ``config`` describes, designed on the nominal ``plant`` (a PlantConfig)."""
    try:
        make = LINEAR[config.TYPE]
    except KeyError:
        raise ValueError(f"controller {config.TYPE!r} is not linear; linear ones: {', '.join(LINEAR)}") from None
    return make(config, plant, control_period)


def closed_loop(plant, lin: LinearController, factors: dict[str, float] | None = None):
    """(A (n, n), B (n, 2), C (3, n), D (3, 2)) of the closed loop, state [x; xk], input [z_r, dz_r], outputs
    [ddz_s, z_s - z_u, z_u - z_r], on eq. (4) with the coefficients multiplied by ``factors``."""
    A, b, E = plant_matrices(plant, factors)
    nk = lin.order
    Dx, Da = lin.D[0, :4], lin.D[0, 4]
    g = 1.0 / (1.0 - Da * b[1])
    # u = Ku_x x + Ku_k xk + Ku_w w
    Ku_x = g * (Dx + Da * A[1])  # (4,)
    Ku_k = g * lin.C[0]  # (nk,)
    Ku_w = g * Da * E[1]  # (2,)
    # m = [x; ddz_s] = Mx x + Mk xk + Mw w
    Mx = np.vstack([np.eye(4), A[1] + b[1] * Ku_x])  # (5, 4)
    Mk = np.vstack([np.zeros((4, nk)), b[1] * Ku_k[None, :]])  # (5, nk)
    Mw = np.vstack([np.zeros((4, 2)), E[1] + b[1] * Ku_w])  # (5, 2)
    Acl = np.block([[A + np.outer(b, Ku_x), np.outer(b, Ku_k)], [lin.B @ Mx, lin.A + lin.B @ Mk]])
    Bcl = np.vstack([E + np.outer(b, Ku_w), lin.B @ Mw])
    C = np.zeros((3, 4 + nk))
    D = np.zeros((3, 2))
    C[0, :4], C[0, 4:], D[0] = Mx[4], Mk[4], Mw[4]  # ddz_s
    C[1, :4] = [1.0, 0.0, -1.0, 0.0]  # travel
    C[2, :4] = [0.0, 0.0, 1.0, 0.0]  # tire deflection z_u - z_r
    D[2, 0] = -1.0
    return Acl, Bcl, C, D


def eigenvalues(plant, lin: LinearController, factors: dict[str, float] | None = None) -> np.ndarray:
    """Closed-loop eigenvalues (1/s), sorted by real part, largest (least stable) first."""
    ev = np.linalg.eigvals(closed_loop(plant, lin, factors)[0])
    return ev[np.argsort(-ev.real)]


def per_corner_closed_loop(car, lins) -> np.ndarray:
    """The continuous closed loop (its state matrix) of one linear quarter-car controller per corner of a half or
    full car, as :class:`tsfnn.controllers.base.PerCorner` runs them: corner c's ``lins[c]`` measures its corner,
    m_c = [z_s_c, dz_s_c, z_u_c, dz_u_c, ddz_s_c] (the chassis point above the wheel, J_s; the wheel), and drives its
    actuator, on ``car``'s linear model with the coefficients in force (:meth:`tsfnn.vehicles.FullCar.linear_model`).
    The state is [x; xk_0; xk_1; ...].

    ddz_s_c = J_s_c (A_v x + B_v u) is itself a measurement (A_v, B_v the acceleration rows): the algebraic loop
    u = G x + H xk + Da (J_s A_v x + J_s B_v u), Da = diag(D_k[4]) per corner, is solved for u.
    """
    A, B, _ = car.linear_model()
    n, n_c = car.n_dof, len(car.corner_names)
    if len(lins) != n_c:
        raise ValueError(f"one linear controller per corner: {n_c} corners, {len(lins)} controllers")
    J_s, J_u = car.J_s, np.eye(n)[len(car.chassis_names) :]  # (n_c, n) each: the chassis point, the wheel
    Av, Bv = A[n:], B[n:]  # accelerations ddq = Av x + Bv u
    orders = [lin.order for lin in lins]
    nk = sum(orders)
    # m_c = Mx_c x + Ma_c ddz_s_c, ddz_s_c = J_s_c (Av x + Bv u)
    G = np.zeros((n_c, 2 * n))  # u = G x + H xk + diag(Da) J_s (Av x + Bv u)
    H = np.zeros((n_c, nk))
    Da = np.array([lin.D[0, 4] for lin in lins])
    Mx = []
    o = 0
    for c, lin in enumerate(lins):
        m = np.zeros((4, 2 * n))
        m[0, :n], m[1, n:], m[2, :n], m[3, n:] = J_s[c], J_s[c], J_u[c], J_u[c]
        Mx.append(m)
        G[c] = lin.D[0, :4] @ m
        H[c, o : o + orders[c]] = lin.C[0]
        o += orders[c]
    loop = np.eye(n_c) - Da[:, None] * (J_s @ Bv)
    Ku_x = np.linalg.solve(loop, G + Da[:, None] * (J_s @ Av))  # u = Ku_x x + Ku_k xk
    Ku_k = np.linalg.solve(loop, H)
    acc_x, acc_k = J_s @ (Av + Bv @ Ku_x), J_s @ Bv @ Ku_k  # ddz_s_c over x and xk
    Acl = np.zeros((2 * n + nk, 2 * n + nk))
    Acl[: 2 * n, : 2 * n] = A + B @ Ku_x
    Acl[: 2 * n, 2 * n :] = B @ Ku_k
    o = 2 * n
    for c, lin in enumerate(lins):
        rows = slice(o, o + orders[c])
        Bk = lin.B  # (nk_c, 5): [m_c (4), ddz_s_c]
        Acl[rows, : 2 * n] = Bk[:, :4] @ Mx[c] + np.outer(Bk[:, 4], acc_x[c])
        Acl[rows, 2 * n :] = np.outer(Bk[:, 4], acc_k[c])
        Acl[rows, rows] += lin.A
        o += orders[c]
    return Acl


def _mode_name(car, vector: np.ndarray) -> str:
    """What moves most in a closed-loop mode: heave, pitch, roll or a wheel (the plant's part of its eigenvector,
    positions and rates together)."""
    n = car.n_dof
    part = np.abs(vector[:n]) + np.abs(vector[n : 2 * n])
    name = car.state_names[int(np.argmax(part))]
    return {"z": "heave", "theta": "pitch", "phi": "roll"}.get(name, f"wheel {name.removeprefix('z_u_')}")


@dataclass(frozen=True)
class PlantPole:
    """The least stable closed-loop pole of a per-corner design on one plant state of a run (:func:`per_corner_poles`).

    ``plant``: which, "on the nominal full_car" or "after the fault at t = 10.05 s" (the vehicle as that fault and
    the ones before it leave it); ``t_s``: the fault's time (s), None for the nominal vehicle; ``max_real_1ps``: the
    largest real part of the closed loop's eigenvalues (1/s); ``mode``: what its mode moves most (heave, pitch, roll
    or a wheel)."""

    plant: str
    t_s: float | None
    max_real_1ps: float
    mode: str

    @property
    def unstable(self) -> bool:
        """Whether the pole's real part is positive."""
        return self.max_real_1ps > 0

    def __str__(self) -> str:
        """The warning's words: "+1.51 1/s (roll) on the nominal full_car"."""
        return f"{self.max_real_1ps:+.3g} 1/s ({self.mode}) {self.plant}"


def per_corner_poles(config) -> list[PlantPole]:
    """The least stable pole of the half or full car's controller, each corner's quarter-car design
    (``controller.design = "corner"``, a type of :data:`LINEAR`), closed on the nominal vehicle's linear model, then
    on the vehicle as each set of the run's faults leaves it (the faults that take effect at one row, applied as the
    run applies them: :func:`tsfnn.config.fault_sets`, :func:`tsfnn.vehicle_interface.apply_fault_set`; the laws
    stay the nominal designs, as in the run). Empty when not such a controller (a quarter car, a whole-vehicle
    design, a nonlinear law). A law stable on every corner's quarter car may not be on the car: the body's roll and
    pitch inertia at a corner are not the corner's share of the sprung mass each design assumes; and a fault changes
    the plant under it."""
    from .vehicle_interface import apply_fault_set, vehicle_type

    if vehicle_type(config) == "quarter_car" or getattr(config.controller, "design", "corner") != "corner":
        return []
    make = LINEAR.get(config.controller.TYPE)
    if make is None:
        return []
    from .config import fault_sets
    from .vehicles import design_plant

    car = design_plant(config)
    lins = [make(config.controller, p, config.sim.control_period) for p in car.corner_plants()]

    def pole(plant: str, t_s: float | None) -> PlantPole:
        w, v = np.linalg.eig(per_corner_closed_loop(car, lins))
        i = int(np.argmax(w.real))
        return PlantPole(plant, t_s, float(w[i].real), _mode_name(car, v[:, i]))

    out = [pole(f"on the nominal {car.TYPE}", None)]
    for _, faults in fault_sets(config):
        apply_fault_set(car, faults)
        t_s = faults[0].time
        out.append(pole(f"after the fault{'s' if len(faults) > 1 else ''} at t = {t_s:g} s", t_s))
    return out


def per_corner_instability(config) -> list[PlantPole]:
    """The plant states of :func:`per_corner_poles` on which the per-corner design is unstable (a pole with a
    positive real part); empty when it is stable on every one, or is not such a controller."""
    return [p for p in per_corner_poles(config) if p.unstable]


def damping_ratios(ev: np.ndarray) -> np.ndarray:
    """zeta = -Re(lambda) / |lambda| (1 for a real stable pole; negative when unstable)."""
    ev = np.asarray(ev)
    mag = np.abs(ev)
    return np.where(mag > 0, -ev.real / np.where(mag > 0, mag, 1.0), 1.0)


def stability_table(plant, lin: LinearController, stiffness_factors=(1, 2, 5, 10, 20, 50, 100)) -> list[dict]:
    """One row per factor f (K_a and K_t both x f): stable, the largest real part (1/s), the smallest damping ratio
    and the eigenvalue that has it."""
    rows = []
    for f in stiffness_factors:
        ev = eigenvalues(plant, lin, {"K_a": float(f), "K_t": float(f)})
        zeta = damping_ratios(ev)
        i = int(np.argmin(zeta))
        rows.append(
            {
                "factor": float(f),
                "stable": bool(np.all(ev.real < 0)),
                "max_real_1ps": float(ev.real.max()),
                "min_damping": float(zeta[i]),
                "least_damped_eig_1ps": complex(ev[i]),
            }
        )
    return rows


def frequency_response(plant, lin: LinearController, f_hz, factors: dict[str, float] | None = None) -> dict:
    """name -> complex (nf,) of each output of :data:`OUTPUTS` over road displacement z_r at f_hz (Hz)."""
    A, B, C, D = closed_loop(plant, lin, factors)
    f_hz = np.asarray(f_hz, dtype=float)
    out = np.empty((3, f_hz.size), dtype=complex)
    eye = np.eye(A.shape[0])
    for i, f in enumerate(f_hz):
        s = 2j * np.pi * f
        bw = B[:, 0] + s * B[:, 1]  # (n,)
        out[:, i] = C @ scipy.linalg.solve(s * eye - A, bw) + D[:, 0] + s * D[:, 1]
    return dict(zip(OUTPUTS, out))


def measured_response(
    traj, nperseg: int | None = None, t_start: float = 0.0, t_end: float | None = None
) -> tuple[np.ndarray, dict, dict]:
    """(f (Hz), name -> H1 complex, name -> coherence) of each output of :data:`OUTPUTS` over z_r, by Welch.

    The trajectory's rows from ``t_start`` (s) on, before ``t_end`` (s; None: to the end); ``nperseg`` defaults to
    the samples of 8 s (0.125 Hz bins), Hann window, half overlap.
    """
    c = traj.columns
    t = np.asarray(c["t"])
    keep = t >= t_start
    if t_end is not None:
        keep &= t < t_end
    fs = 1.0 / float(t[1] - t[0])
    z_r = np.asarray(c["z_r"])[keep]
    outputs = {
        "ddz_s": np.asarray(c["ddz_s"])[keep],
        "travel": (np.asarray(c["z_s"]) - np.asarray(c["z_u"]))[keep],
        "tire_deflection": (np.asarray(c["z_u"]) - np.asarray(c["z_r"]))[keep],
    }
    nperseg = nperseg or min(z_r.size, int(round(8.0 * fs)))
    f, p_rr = scipy.signal.welch(z_r, fs=fs, nperseg=nperseg)
    H, coh = {}, {}
    for name, y in outputs.items():
        _, p_ry = scipy.signal.csd(z_r, y, fs=fs, nperseg=nperseg)
        _, coh[name] = scipy.signal.coherence(z_r, y, fs=fs, nperseg=nperseg)
        H[name] = p_ry / p_rr
    return f, H, coh


def frequency_figure(curves: list[dict], path, f_range_hz=(0.1, 30.0), title: str = "") -> None:
    """|H| of the three outputs over road displacement, one column per plant state.

    ``curves``: dicts with ``label``, ``column`` (e.g. "nominal", "K_a, K_t x50"), ``f_hz``, ``H`` (name -> complex)
    and ``style`` ("analytic": a line, "measured": dots). Written atomically as PNG, the legend whole inside it.
    """
    import matplotlib.pyplot as plt

    from .io import atomic_path

    fig = _frequency_fig(curves, f_range_hz, title)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def _frequency_fig(curves: list[dict], f_range_hz, title: str):
    """The figure of :func:`frequency_figure`: its legend below the axes in as many columns as fit the width."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = list(dict.fromkeys(c["column"] for c in curves))
    fig, axes = plt.subplots(3, len(columns), figsize=(5.5 * len(columns), 9), sharex=True, squeeze=False)
    colors: dict[str, str] = {}
    for cv in curves:
        j = columns.index(cv["column"])
        base = cv["label"].split(" (")[0]
        color = colors.setdefault(base, f"C{len(colors) % 10}")
        f = np.asarray(cv["f_hz"])
        band = (f >= f_range_hz[0]) & (f <= f_range_hz[1])
        for i, name in enumerate(OUTPUTS):
            ax = axes[i, j]
            mag = np.abs(np.asarray(cv["H"][name]))[band]
            if cv["style"] == "analytic":
                ax.loglog(f[band], mag, "-", color=color, lw=1.3, label=cv["label"])
            else:
                ax.loglog(f[band], mag, ".", color=color, ms=3, alpha=0.7, label=cv["label"])
    for j, col in enumerate(columns):
        axes[0, j].set_title(col)
        axes[-1, j].set_xlabel("frequency (Hz)")
        for i, (name, unit) in enumerate(OUTPUTS.items()):
            axes[i, j].set_ylabel(f"|{name} / z_r| {unit}")
            axes[i, j].grid(True, which="both", alpha=0.3)
            axes[i, j].set_xlim(*f_range_hz)
    handles = {}
    for ax in axes.ravel():
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    if title:
        fig.suptitle(title)
    renderer = fig.canvas.get_renderer()
    ncol = max(1, min(4, len(handles)))
    while True:  # the widest row of labels that fits the figure
        legend = fig.legend(
            list(handles.values()), list(handles), loc="lower center", ncol=ncol, fontsize=8, frameon=False
        )
        box = legend.get_window_extent(renderer)
        if box.width <= 0.98 * fig.bbox.width or ncol == 1:
            break
        legend.remove()
        ncol -= 1
    fig.tight_layout(rect=(0, (box.height + 4.0) / fig.bbox.height, 1, 1))  # the axes above the legend
    return fig


#: Bands of the RMS gain tables: name -> (f_lo, f_hi) Hz (body, comfort and wheel-hop ranges of the quarter car).
BANDS_HZ = {"body 0.5-2 Hz": (0.5, 2.0), "comfort 4-8 Hz": (4.0, 8.0), "wheel 8-16 Hz": (8.0, 16.0)}


def band_gain(f, H, band) -> float:
    """RMS of |H| over the frequencies of ``f`` (Hz) within ``band`` = (f_lo, f_hi)."""
    f = np.asarray(f)
    m = (f >= band[0]) & (f <= band[1])
    return float(np.sqrt(np.mean(np.abs(np.asarray(H)[m]) ** 2)))


def constant_intervals(traj) -> list[tuple[float, float, np.ndarray]]:
    """(t_start s, t_end s, [K_a, C_a, K_t, C_t]) of each run of rows with the same coefficients (a fault starts
    a new one); t_end is the time after the interval's last row."""
    c = traj.columns
    t = np.asarray(c["t"])
    if t.size == 0:
        return []
    coef = np.column_stack([np.asarray(c[k]) for k in ("K_a", "C_a", "K_t", "C_t")])
    change = np.flatnonzero(np.any(coef[1:] != coef[:-1], axis=1)) + 1
    starts = np.r_[0, change]
    ends = np.r_[change, t.size]
    dt = float(t[1] - t[0]) if t.size > 1 else 0.0
    return [(float(t[a]), float(t[b - 1]) + dt, coef[a]) for a, b in zip(starts, ends)]


def plant_state(config, coef) -> tuple[tuple, str, dict[str, float]]:
    """(key, label, factors) of the plant in force: the coefficients ``coef`` = [K_a, C_a, K_t, C_t] over the
    nominal ``config.plant``'s, and the ``[mismatch]`` masses. Label "nominal" when nothing differs."""
    p = config.plant
    factors = {
        k: float(v) / getattr(p, k) if getattr(p, k) else 1.0 for k, v in zip(("K_a", "C_a", "K_t", "C_t"), coef)
    }
    factors = {k: round(v, 9) for k, v in factors.items()}
    mm = getattr(config, "mismatch", None)
    masses = (mm.m_s_factor, mm.m_us_factor) if mm is not None else (1.0, 1.0)
    parts = [f"{k} x{v:g}" for k, v in factors.items() if v != 1.0]
    parts += [f"{k} x{v:g}" for k, v in zip(("m_s", "m_us"), masses) if v != 1.0]
    key = (tuple(factors.values()), masses)
    return key, (", ".join(parts) or "nominal"), {k: v for k, v in factors.items() if v != 1.0}


def frequency_curves(
    cases, f_hz=None, *, settle_s: float = 2.0, min_s: float = 6.0, max_saturated: float = 0.01
) -> tuple[list[dict], list[str]]:
    """The curves of :func:`frequency_figure` from runs on ISO 8608 roads, and notes on what was left out.

    ``cases``: (label, config, trajectory) of finished runs. Each run's intervals of constant coefficients
    (:func:`constant_intervals`) lasting at least ``min_s`` after their first ``settle_s`` (the transient of the
    change) are measured (:func:`measured_response`, 8 s Welch segments, or half the interval when it is shorter
    than 16 s), the first run of each line for each plant state (:func:`plant_state`) only; an interval saturated
    (|u| at u_max) in ``max_saturated`` of its rows or more is not linear and is left out (noted). For each line
    whose controller is linear (:data:`LINEAR`) and each plant state measured, the analytic curve of its design on
    the nominal ``config.plant`` closed on the plant in force (the ``[mismatch]`` truth, the coefficients' factors),
    when that loop is stable (else noted). Curves are in the order plant state, then line.
    """
    from .config import MismatchConfig

    f_hz = np.logspace(-1, np.log10(30.0), 200) if f_hz is None else np.asarray(f_hz, dtype=float)
    measured: dict[tuple, dict] = {}  # (state key, label) -> curve
    states: dict[tuple, tuple[str, dict, object]] = {}  # state key -> (label, factors, config)
    lines: dict[str, object] = {}  # label -> config (the first case of the line)
    notes: list[str] = []
    for label, config, traj in cases:
        if getattr(config.road, "type", None) != "iso8608":
            continue
        lines.setdefault(label, config)
        c = traj.columns
        t, u = np.asarray(c["t"]), np.asarray(c["u"])
        for t0, t1, coef in constant_intervals(traj):
            key, state, factors = plant_state(config, coef)
            if t1 - (t0 + settle_s) < min_s or (key, label) in measured:
                continue
            states.setdefault(key, (state, factors, config))
            rows = (t >= t0) & (t < t1)
            sat = float(np.mean(np.abs(u[rows]) >= config.plant.u_max * (1 - 1e-9)))
            if sat >= max_saturated:
                notes.append(f"{label}, {state}: measured curve left out (saturated {100 * sat:.0f} % of its rows)")
                measured[(key, label)] = {}
                continue
            span = t1 - t0 - settle_s
            fs = 1.0 / float(t[1] - t[0])
            nperseg = int(round(min(8.0, span / 2.0 if span < 16.0 else 8.0) * fs))
            fm, Hm, _ = measured_response(traj, nperseg=nperseg, t_start=t0 + settle_s, t_end=t1)
            measured[(key, label)] = {
                "label": f"{label} (measured)",
                "column": state,
                "f_hz": fm,
                "H": Hm,
                "style": "measured",
            }
    curves = []
    for key, (state, factors, _) in states.items():
        for label, config in lines.items():
            if config.controller.TYPE in LINEAR:
                lin = linear_controller(config.controller, config.plant, config.sim.control_period)
                truth = MismatchConfig(m_s_factor=key[1][0], m_us_factor=key[1][1]).truth(config.plant)
                if np.all(eigenvalues(truth, lin, factors).real < 0):
                    H = frequency_response(truth, lin, f_hz, factors)
                    curves.append(
                        {"label": f"{label} (analytic)", "column": state, "f_hz": f_hz, "H": H, "style": "analytic"}
                    )
                else:
                    notes.append(f"{label}, {state}: the closed loop is unstable (no analytic frequency response)")
            curve = measured.get((key, label))
            if curve:
                curves.append(curve)
    return curves, notes


def frequency_table(curves: list[dict]) -> list[str]:
    """Markdown lines: the RMS gain of each curve over :data:`BANDS_HZ` (body acceleration, (m/s^2)/m) and the
    suspension travel's over the body band (m/m)."""
    from .markdown import table

    rows = []
    for cv in curves:
        label, _, source = cv["label"].rpartition(" (")
        gains = [band_gain(cv["f_hz"], cv["H"]["ddz_s"], b) for b in BANDS_HZ.values()]
        travel = band_gain(cv["f_hz"], cv["H"]["travel"], BANDS_HZ["body 0.5-2 Hz"])
        rows.append([str(cv["column"]), label, source.rstrip(")"), *gains, travel])
    header = ["plant", "line", "source", *(f"acc {b}" for b in BANDS_HZ), "travel 0.5-2 Hz"]
    return table(header, rows, fmt=lambda v: f"{v:.3g}")
