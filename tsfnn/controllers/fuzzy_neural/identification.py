"""On-line identification of the plant's state matrix A from what a controller measures: the T-S FNN's
``update = "identification"`` (tsfnn.controllers.fuzzy_neural.controller).

What is identified: A of eq. (4) (4 x 4, all 16 entries, the kinematic rows included), in the model

    dx/dt = A x + B u + d,   x = [z_s, dz_s, z_u, dz_u] (m, m/s, m, m/s), u the applied force (N)

B is known (the paper's given vector [p_15 .. p_45] of eq. (7): [0, 1/m_s, 0, -1/m_us] from the nominal masses) and
not identified. The road term d = E [z_r, dz_r] of eq. (4) is not measured and not identified: it is the regression's
disturbance (while the wheel crosses a rock or a pothole the window's fit is wrong; it is right again one window
after). For eq. (4) the mean value theorem of eq. (6) gives alpha_ij = the constant entries of A for every critical
point, and F(xbar) = A xbar + E w; the regressor here is the whole state x = x_xi + xbar, so that A xbar is in the
model and the identified matrix is A itself (regressing on x_xi = (1 - t1) x would identify A / (1 - t1)).

How dx/dt is obtained: not differentiated. The loop calls the controller every control period dt_c with the state
x_k and the force u_{k-1} held over the last period (zero-order hold), so the series-parallel model's one-period
prediction is the regression (:func:`one_period_regression`):

    y_k   = (x_k - x_{k-1}) / dt_c - B u_{k-1}       the mean of dx/dt - B u over the period (exact: u is held)
    phi_k = (x_{k-1} + x_k) / 2                      the trapezoid for the mean of x over the period
    y_k   = A phi_k + eps_k                          eps_k: the model's prediction error (trapezoid and road)

For d = 0 and u = 0 the least-squares solution is exactly A_T = (2 / dt_c) (Phi - I)(Phi + I)^-1 with
Phi = expm(A dt_c), the bilinear (Tustin) transform of the sampled plant: A_T = A (1 + O((omega dt_c)^2 / 12)); at
the x50 wheel-hop mode (omega ~ 496 rad/s, dt_c = 1 ms) that is 2 % in that mode's entries
(tests/test_identification.py checks both against scipy's expm).

How it forgets: a sliding window. The estimate is the least-squares fit of the last N = window / dt_c periods only
(:class:`WindowLeastSquares`); data older than the window have no weight, so after a fault the estimate is the new
plant's as soon as the window holds only post-fault periods that determine A (one window after the fault or after
the last road feature, whichever is later). When the window's data do not determine A (at rest, or one mode
only), the estimate is held: the columns of the window's regressor matrix are scaled to unit norm (so the test is
free of units) and the fit is taken only when its condition number is at most ``max_condition``.
An exponentially weighted fit (recursive least squares with a forgetting factor) was tried first and rejected: the
largest samples are those of the pothole, where the road term corrupts the wheel row, and their weight decays
only exponentially while the clean wheel-hop data after them last some 0.1 s; the fit stayed 80 % off for seconds.
"""

from __future__ import annotations

import numpy as np

__all__ = ["one_period_regression", "WindowLeastSquares"]


def one_period_regression(
    x_prev: np.ndarray, x: np.ndarray, u_prev: float, B: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """(y, phi) of the one-period series-parallel model y = A phi + eps (see the module docstring), each (4,).

    x_prev, x: the states at the start and the end of the period (m, m/s, m, m/s); u_prev the force held over it (N);
    B (4,) the input vector; dt the period (s). y is in m/s and m/s^2, phi in m and m/s.
    """
    x_prev = np.asarray(x_prev, dtype=float)
    x = np.asarray(x, dtype=float)
    return (x - x_prev) / dt - np.asarray(B, dtype=float) * u_prev, 0.5 * (x_prev + x)


class WindowLeastSquares:
    """A = argmin sum over the last ``n`` samples of ||y_k - A phi_k||^2, or None when the window does not determine it.

    Args:
        n: window length in samples (>= 4: four unknowns per row).
        max_condition: the largest condition number of the column-scaled regressor matrix for which a fit is taken.

    ``update(y, phi)`` adds a sample (dropping the oldest once the window is full) and returns the fit, (4, 4), or
    None (window not yet full, a column all zero, or condition number above ``max_condition``). ``condition`` is that
    of the last fit tried (inf when a column was zero).
    """

    def __init__(self, n: int, max_condition: float):
        if int(n) != n or n < 4:
            raise ValueError(f"the window needs at least 4 samples, got {n!r}")
        if not max_condition >= 1.0:
            raise ValueError(f"max_condition must be >= 1, got {max_condition!r}")
        self.n = int(n)
        self.max_condition = float(max_condition)
        self._Y = np.zeros((self.n, 4))  # rows y_k
        self._F = np.zeros((self.n, 4))  # rows phi_k
        self.reset()

    def reset(self) -> None:
        self._Y[...] = 0.0
        self._F[...] = 0.0
        self._count = 0
        self.condition = np.inf

    def update(self, y: np.ndarray, phi: np.ndarray) -> np.ndarray | None:
        i = self._count % self.n
        self._Y[i] = y
        self._F[i] = phi
        self._count += 1
        if self._count < self.n:
            return None
        scale = np.sqrt(np.einsum("ij,ij->j", self._F, self._F))  # (4,) column norms
        if not np.all(scale > 0.0):
            self.condition = np.inf
            return None
        U, s, Vt = np.linalg.svd(self._F / scale, full_matrices=False)  # F D^-1 = U diag(s) Vt
        self.condition = float(s[0] / s[-1]) if s[-1] > 0.0 else np.inf
        if not self.condition <= self.max_condition:
            return None
        # F A^T = Y in the least-squares sense: A^T = D^-1 V diag(1/s) U^T Y
        At = (Vt.T / s) @ (U.T @ self._Y)
        return (At / scale[:, None]).T
