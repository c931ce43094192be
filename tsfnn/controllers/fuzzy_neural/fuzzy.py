"""Fuzzy sets, rule bases and normalised firing strengths of the T-S fuzzy-neural model, eqs. (7)-(10).

The antecedent of rule i (eq. 10) reads the five inputs z = [x_xi1, x_xi2, x_xi3, x_xi4, u] (the state deviations
from the critical point, m and m/s, and the force, N):

    R^(i): if x_xi1 is F_1^i and ... x_xi4 is F_4^i and u is F_5^i then dx/dt = A_i x_xi + B u        (10)

and the normalised firing strength of rule i is eq. (9):

    w_i = prod_j mu_{F_j^i}(z_j) / sum_l prod_j mu_{F_j^l}(z_j),   i = 1..h,   sum_i w_i = 1              (9)

Fuzzy sets (the paper names the terms and the range [-10000, 10000], not the shapes; readings of docs/design.md):

- five terms per input, ``TERMS`` = NB NS Z PS PB, with centres c_t evenly spaced over the input's range
  [lo, hi], both ends included: c_t = lo + t s, s = (hi - lo) / 4, t = 0..4;
- ``gaussian`` (default): mu_t(z) = exp(-(z - c_t)^2 / (2 sigma^2)) with sigma = s / 2, so neighbouring sets
  cross at exp(-1/2) = 0.61. Beyond the range the nearest end term dominates after normalisation, as a shoulder;
- ``triangular``: mu_t(z) = max(0, 1 - |z - c_t| / s), with NB = 1 below c_0 and PB = 1 above c_4 (shoulders), a
  partition of unity: sum_t mu_t(z) = 1 for every z.

Rule bases:

- ``grid`` (default): every combination of terms, h = 5^5 = 3125. Rule i has term t_j on input j with
  i = sum_j t_j 5^(4-j) (input 1 most significant, ``itertools.product`` order). Because the denominator of eq. (9)
  factorises, sum_l prod_j mu_j,t_lj = prod_j sum_t mu_j,t, the normalised firing vector is the Kronecker product
  of the per-input normalised memberships: w = mu_1 (x) mu_2 (x) ... (x) mu_5, mu_j,t = mu_t(z_j) / sum_t mu_t(z_j).
- ``diagonal``: h = 5, rule t has all five inputs on term t.

:meth:`RuleBase.firing` uses that structure (and log-space Gaussians, so no input underflows to 0/0);
:meth:`RuleBase.firing_reference` is eq. (9) written out, a product over the inputs of every rule, for tests.
"""

from __future__ import annotations

import itertools
from typing import Sequence

import numpy as np

__all__ = [
    "TERMS",
    "N_TERMS",
    "INPUT_NAMES",
    "N_INPUTS",
    "DEFAULT_RANGE",
    "MEMBERSHIPS",
    "RULE_BASES",
    "term_centres",
    "Partition",
    "RuleBase",
    "kron_firing",
]

#: Linguistic terms of every input, in centre order (negative big .. positive big).
TERMS = ("NB", "NS", "Z", "PS", "PB")
N_TERMS = len(TERMS)
#: The antecedent inputs of eq. (10): x_xi = (1 - t1) x (m, m/s, m, m/s) and the previous applied force u (N).
INPUT_NAMES = ("x_xi1", "x_xi2", "x_xi3", "x_xi4", "u")
N_INPUTS = len(INPUT_NAMES)
#: The paper's range of the fuzzy sets (Section 3), taken for every input including u.
DEFAULT_RANGE = (-10000.0, 10000.0)
MEMBERSHIPS = ("gaussian", "triangular")
RULE_BASES = ("grid", "diagonal")


def term_centres(lo: float, hi: float, n_terms: int = N_TERMS) -> np.ndarray:
    """Evenly spaced centres c_t = lo + t (hi - lo) / (n_terms - 1), t = 0..n_terms-1, (n_terms,)."""
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise ValueError(f"a range must be finite with lo < hi, got [{lo}, {hi}]")
    return np.linspace(lo, hi, n_terms)


def _as_ranges(ranges: Sequence[Sequence[float]] | Sequence[float] | None, n_inputs: int) -> np.ndarray:
    """One [lo, hi] pair for every input, or ``n_inputs`` pairs, as (n_inputs, 2)."""
    if ranges is None:
        ranges = DEFAULT_RANGE
    r = np.asarray(ranges, dtype=float)
    if r.shape == (2,):
        r = np.tile(r, (n_inputs, 1))
    if r.shape != (n_inputs, 2):
        raise ValueError(f"ranges must be one [lo, hi] pair or {n_inputs} pairs, got shape {r.shape}")
    if not (np.all(np.isfinite(r)) and np.all(r[:, 0] < r[:, 1])):
        raise ValueError(f"every range must be finite with lo < hi, got {r.tolist()}")
    return r


class Partition:
    """The fuzzy sets F_j^t of every input j (``N_TERMS`` terms each), eq. (8)'s mu_{F_j}(z_j).

    Args:
        ranges: one [lo, hi] pair for all inputs, or one per input (units of the input).
        membership: ``"gaussian"`` or ``"triangular"`` (see the module docstring).
        n_inputs: number of antecedent inputs (5 in the paper).
    """

    def __init__(self, ranges=None, membership: str = "gaussian", n_inputs: int = N_INPUTS):
        if membership not in MEMBERSHIPS:
            raise ValueError(f"membership must be one of {MEMBERSHIPS}, got {membership!r}")
        self.membership = membership
        self.n_inputs = n_inputs
        self.ranges = _as_ranges(ranges, n_inputs)  # (n_inputs, 2)
        self.centres = np.stack([term_centres(lo, hi) for lo, hi in self.ranges])  # (n_inputs, N_TERMS)
        self.spacing = (self.ranges[:, 1] - self.ranges[:, 0]) / (N_TERMS - 1)  # (n_inputs,) s
        self.sigma = self.spacing / 2.0  # (n_inputs,) Gaussian width
        # Buffers for the per-call fast path (no allocation per control step).
        self._inv = (1.0 / (self.sigma if membership == "gaussian" else self.spacing))[:, None]  # (n_inputs, 1)
        self._inv_half = self._inv * np.sqrt(0.5)
        self._d = np.empty((n_inputs, N_TERMS))
        self._col = np.empty((n_inputs, 1))
        self._col1 = self._col.reshape(n_inputs)
        #: Input buffer of :meth:`normalised_into` (the per-control-step path): write z here, then call it.
        self.z = np.zeros(n_inputs)
        self._z_col = self.z.reshape(n_inputs, 1)

    def memberships(self, z: np.ndarray) -> np.ndarray:
        """mu_t(z_j) for every input j and term t, (n_inputs, N_TERMS); the raw values, not normalised."""
        z = np.asarray(z, dtype=float).reshape(self.n_inputs, 1)
        d = (z - self.centres) * self._inv  # (n_inputs, N_TERMS), distance in widths
        if self.membership == "gaussian":
            return np.exp(-0.5 * d * d)
        mu = np.clip(1.0 - np.abs(d), 0.0, None)
        mu[:, 0] = np.where(z[:, 0] <= self.centres[:, 0], 1.0, mu[:, 0])  # NB shoulder
        mu[:, -1] = np.where(z[:, 0] >= self.centres[:, -1], 1.0, mu[:, -1])  # PB shoulder
        return mu

    def log_memberships(self, z: np.ndarray) -> np.ndarray:
        """log mu_t(z_j), (n_inputs, N_TERMS); -inf where a triangular set is 0."""
        if self.membership == "gaussian":
            z = np.asarray(z, dtype=float).reshape(self.n_inputs, 1)
            d = (z - self.centres) * self._inv
            return -0.5 * d * d
        with np.errstate(divide="ignore"):
            return np.log(self.memberships(z))

    def normalised_into(self, out: np.ndarray) -> np.ndarray:
        """:meth:`normalised` of the inputs in ``self.z``, written into ``out`` (n_inputs, N_TERMS): the fast path.

        Bare ufunc calls on precomputed views (a control step calls this every period), same arithmetic.
        """
        if self.membership != "gaussian":
            out[...] = self.memberships(self.z)
        else:
            np.subtract(self._z_col, self.centres, out=out)
            np.multiply(out, self._inv_half, out=out)
            np.multiply(out, out, out=out)
            np.minimum.reduce(out, 1, None, self._col1)
            np.subtract(self._col, out, out=out)
            np.exp(out, out=out)
        np.add.reduce(out, 1, None, self._col1)
        np.divide(out, self._col, out=out)
        return out

    def normalised(self, z: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Per-input normalised memberships mu_j,t / sum_t mu_j,t, (n_inputs, N_TERMS); every row sums to 1.

        Gaussians are normalised in log space (the row maximum is subtracted before exp), so an input far beyond
        its range gives its nearest end term weight 1 instead of 0/0.
        """
        d = self._d if out is None else out
        if self.membership == "gaussian":
            # d = (z - c) / (sqrt(2) sigma), so mu = exp(-d^2); the row minimum of d^2 is subtracted first.
            np.subtract(np.asarray(z, dtype=float).reshape(self.n_inputs, 1), self.centres, out=d)
            d *= self._inv_half
            d *= d
            np.min(d, axis=1, keepdims=True, out=self._col)
            np.subtract(self._col, d, out=d)
            np.exp(d, out=d)
        else:
            d[...] = self.memberships(z)  # a partition of unity with shoulders: no row is all zero
        np.sum(d, axis=1, keepdims=True, out=self._col)
        d /= self._col
        return d if out is not None else d.copy()


def kron_firing(mu: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """w = mu_1 (x) mu_2 (x) ... (x) mu_n, the Kronecker product of the rows of ``mu`` (n_inputs, n_terms).

    With normalised rows this is the grid's eq. (9) (see the module docstring), (n_terms ** n_inputs,). Built from
    the last input backwards so that every product's inner loop runs over the long, contiguous axis.
    """
    n_in, n_t = mu.shape
    acc = mu[n_in - 1]
    for j in range(n_in - 2, 0, -1):
        acc = np.multiply.outer(mu[j], acc).reshape(-1)  # (n_t ** (n_in - j),)
    if out is None:
        out = np.empty(n_t**n_in)
    np.multiply(mu[0][:, None], acc[None, :], out=out.reshape(n_t, -1))
    return out


class RuleBase:
    """The rules R^(i) of eq. (10) over a :class:`Partition` and their normalised firing strengths w, eq. (9).

    Args:
        kind: ``"grid"`` (h = 5^n_inputs, every combination of terms) or ``"diagonal"`` (h = 5, input j on term t
            for every j in rule t).
        partition: the fuzzy sets of the inputs.

    ``terms`` is (h, n_inputs): ``terms[i, j]`` is the index into ``TERMS`` of rule i's set on input j.
    """

    def __init__(self, kind: str = "grid", partition: Partition | None = None):
        if kind not in RULE_BASES:
            raise ValueError(f"rules must be one of {RULE_BASES}, got {kind!r}")
        self.kind = kind
        self.partition = partition if partition is not None else Partition()
        n_in = self.partition.n_inputs
        if kind == "grid":
            self.terms = np.array(list(itertools.product(range(N_TERMS), repeat=n_in)), dtype=np.intp)
        else:
            self.terms = np.repeat(np.arange(N_TERMS, dtype=np.intp)[:, None], n_in, axis=1)
        self.n_rules = len(self.terms)
        self._mu = np.empty((n_in, N_TERMS))
        self._logw = np.empty(N_TERMS)
        #: Output of :meth:`update`: the normalised firing strengths w at ``partition.z``, (h,).
        self.w = np.zeros(self.n_rules)
        if kind == "grid":
            # Kronecker product built from the last input backwards into fixed buffers, with fixed views:
            # stage j holds mu_j (x) ... (x) mu_n, (N_TERMS ** (n_in - j),).
            sizes = [N_TERMS ** (n_in - j) for j in range(n_in)]
            bufs = [np.empty(n) for n in sizes[1:-1]] + [self._mu[n_in - 1]]
            stages = [self.w] + bufs  # stages[j] = kron of inputs j..n-1 (stage 0 is w itself)
            self._kron_steps = [
                (self._mu[j][:, None], stages[j + 1][None, :], stages[j].reshape(N_TERMS, -1))
                for j in range(n_in - 2, -1, -1)
            ]

    def rule_label(self, i: int) -> str:
        """``"x_xi1 is Z and ... and u is PB"`` for rule i (0-based)."""
        names = (
            INPUT_NAMES
            if self.partition.n_inputs == N_INPUTS
            else [f"z{j + 1}" for j in range(self.partition.n_inputs)]
        )
        return " and ".join(f"{n} is {TERMS[t]}" for n, t in zip(names, self.terms[i]))

    def update(self) -> np.ndarray:
        """:meth:`firing` at the inputs in ``partition.z``, into ``self.w``; returns ``self.w``. The fast path."""
        if self.kind == "grid":
            self.partition.normalised_into(self._mu)
            mult = np.multiply
            for a, b, out in self._kron_steps:
                mult(a, b, out=out)
            return self.w
        return self.firing(self.partition.z, out=self.w)

    def firing(self, z: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Normalised firing strengths w of eq. (9) at the inputs z (n_inputs,), (h,), sum 1. The fast path.

        ``grid``: the Kronecker product of the per-input normalised memberships. ``diagonal``: log-space product
        over the inputs, then a softmax over the 5 rules. If every diagonal rule fires with strength 0 (possible
        only with triangular sets, e.g. x_xi1 on NB and x_xi2 on PB) eq. (9) is 0/0; w is then uniform, 1/h.
        """
        if out is None:
            out = np.empty(self.n_rules)
        if self.kind == "grid":
            return kron_firing(self.partition.normalised(z, out=self._mu), out=out)
        logw = np.sum(self.partition.log_memberships(z), axis=0, out=self._logw)  # (5,) log prod_j mu_j,t
        top = logw.max()
        if not np.isfinite(top):
            out[:] = 1.0 / self.n_rules
            return out
        np.exp(logw - top, out=out)
        out /= out.sum()
        return out

    def firing_reference(self, z: np.ndarray) -> np.ndarray:
        """Eq. (9) written out: for every rule the product over the inputs of its raw memberships, over their sum.

        Slow and plain: the test oracle for :meth:`firing`. Same uniform fallback when the sum is 0. With Gaussian
        sets every rule's raw strength underflows to 0 once the inputs lie far beyond their ranges (exp(-d^2 / 2)
        is 0 in float64 for d > 38.6 sigma, and a rule multiplies five of them); there this literal eq. (9) falls
        back to uniform while :meth:`firing` gives the nearest end terms, so the two agree only within ranges
        widened by several spacings.
        """
        mu = self.partition.memberships(z)  # (n_inputs, N_TERMS)
        inputs = np.arange(self.partition.n_inputs)
        strength = np.prod(mu[inputs, self.terms], axis=1)  # (h,): row i is prod_j mu_{F_j^i}(z_j)
        total = strength.sum()
        if total == 0.0:
            return np.full(self.n_rules, 1.0 / self.n_rules)
        return strength / total
