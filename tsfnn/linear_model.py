"""The analytic plant of eq. (4) as matrices, for tests, LQR design and the identification error.

    dx/dt = A x + B u + E w,   x = [z_s, dz_s, z_u, dz_u]  (m, m/s, m, m/s),  u in N,  w = [z_r, dz_r] (m, m/s)

with x the deviation from static equilibrium (gravity balanced by the spring preloads).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "plant_matrices",
    "state_matrix",
    "input_matrix",
    "road_matrix",
    "B_SIGNS",
    "A_HAT_SIGNALS",
    "identification_error",
]

#: The sign of B's last entry. Eq. (4) gives -1/m_us (the actuator pushes the wheel down); eq. (6) and the rule
#: consequents of eq. (7) print +1/m_us. "physical" is the default reading; "paper" reproduces the print.
B_SIGNS = {"physical": -1.0, "paper": 1.0}


def state_matrix(m_s: float, m_us: float, K_a: float, C_a: float, K_t: float, C_t: float) -> np.ndarray:
    """A of eq. (4), (4, 4)."""
    return np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-K_a / m_s, -C_a / m_s, K_a / m_s, C_a / m_s],
            [0.0, 0.0, 0.0, 1.0],
            [K_a / m_us, C_a / m_us, -(K_a + K_t) / m_us, -(C_a + C_t) / m_us],
        ]
    )


def input_matrix(m_s: float, m_us: float, b_sign: str = "physical") -> np.ndarray:
    """B of eq. (4), (4,). ``b_sign="paper"`` gives eq. (6)'s printed +1/m_us."""
    return np.array([0.0, 1.0 / m_s, 0.0, B_SIGNS[b_sign] / m_us])


def road_matrix(m_us: float, K_t: float, C_t: float) -> np.ndarray:
    """E of eq. (4) for the road input w = [z_r, dz_r], (4, 2)."""
    return np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [K_t / m_us, C_t / m_us]])


def plant_matrices(plant, factors: dict[str, float] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, E) of eq. (4) for a PlantConfig, with the coefficients multiplied by ``factors`` (a fault)."""
    f = {"K_a": 1.0, "C_a": 1.0, "K_t": 1.0, "C_t": 1.0, **(factors or {})}
    K_a, C_a, K_t, C_t = plant.K_a * f["K_a"], plant.C_a * f["C_a"], plant.K_t * f["K_t"], plant.C_t * f["C_t"]
    return (
        state_matrix(plant.m_s, plant.m_us, K_a, C_a, K_t, C_t),
        input_matrix(plant.m_s, plant.m_us),
        road_matrix(plant.m_us, K_t, C_t),
    )


#: Names of the controller signals that carry the identified model sum_i w_i A_i, row-major (controllers.fuzzy_neural).
A_HAT_SIGNALS = tuple(f"A_hat_{i}{j}" for i in range(4) for j in range(4))


def identification_error(traj, plant) -> np.ndarray:
    """||sum_i w_i A_i - A||_F over time (1/s units mixed; Frobenius norm of the entries), (n,).

    A is eq. (4)'s state matrix with the coefficients in force at each row (so the fault is seen); the identified
    model comes from the controller's ``A_hat_ij`` signals. Raises KeyError when the run has no such signals.

    The sum of the 16 squared differences is taken entry by entry on (n,) arrays: no (n, 4, 4) stack is built
    (about 10x faster on a 40 000-row run: 1 ms instead of 10; the same values to rounding, see tests/test_metrics.py).
    """
    c = traj.columns
    sig = {name: np.asarray(traj.signals[name], dtype=float) for name in A_HAT_SIGNALS}
    K_a_s, C_a_s = c["K_a"] / plant.m_s, c["C_a"] / plant.m_s
    # A's entries that vary (rows 1 and 3 of eq. (4)); every other entry is the constant 0, or 1 at (0,1) and (2,3).
    model = {
        "A_hat_10": -K_a_s,
        "A_hat_11": -C_a_s,
        "A_hat_12": K_a_s,
        "A_hat_13": C_a_s,
        "A_hat_30": c["K_a"] / plant.m_us,
        "A_hat_31": c["C_a"] / plant.m_us,
        "A_hat_32": -(c["K_a"] + c["K_t"]) / plant.m_us,
        "A_hat_33": -(c["C_a"] + c["C_t"]) / plant.m_us,
    }
    ones = ("A_hat_01", "A_hat_23")
    total = np.zeros(np.shape(c["t"]))
    d = np.empty_like(total)
    for name in A_HAT_SIGNALS:
        if name in model:
            np.subtract(sig[name], model[name], out=d)
        elif name in ones:
            np.subtract(sig[name], 1.0, out=d)
        else:
            d[...] = sig[name]
        d *= d
        total += d
    return np.sqrt(total, out=total)
