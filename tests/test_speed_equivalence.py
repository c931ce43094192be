"""The fast T-S FNN grid paths (numba kernel, numpy with deferred updates) against the plain reference path.

The reference (``implementation = "reference"``) is eq. (9) and (12) written out rule by rule. The fast paths
reorder sums (Kronecker form, deferred rank-1 updates flushed as one BLAS-3 product; the numba kernel's symmetric
mode rounds entry (b, a) of each update as entry (a, b)), so they agree to rounding:
1e-12 is the bound set for the paper run. ``backend`` "numpy" forces the fallback that runs where numba
is not installed; "numba" is skipped there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tsfnn.config import PlantConfig, load_experiment
from tsfnn.controllers.fuzzy_neural import controller as tsfnn_mod
from tsfnn.linear_model import A_HAT_SIGNALS
from tsfnn.sim import simulate

PAPER = Path(__file__).resolve().parents[1] / "experiments" / "paper.toml"
BACKENDS = ["numpy", pytest.param("numba", marks=pytest.mark.skipif(not tsfnn_mod.NUMBA.available, reason="no numba"))]


@pytest.fixture
def backend(request, monkeypatch):
    monkeypatch.setattr(tsfnn_mod.NUMBA, "enabled", request.param == "numba")
    return request.param


def _pair(**options):
    fast = tsfnn_mod.TSFNNController(tsfnn_mod.Config(**options), PlantConfig(), 0.001)
    ref = tsfnn_mod.TSFNNController(tsfnn_mod.Config(implementation="reference", **options), PlantConfig(), 0.001)
    return fast, ref


@pytest.mark.parametrize("backend", BACKENDS, indirect=True)
@pytest.mark.parametrize(
    "options",
    [
        # the ranges hold the random inputs: far beyond them the literal eq. (9) of the reference underflows to
        # 0/0 (tsfnn.controllers.fuzzy_neural.fuzzy.RuleBase.firing_reference)
        {"eta": 500.0, "k": 1.0, "gamma": 1.0, "ranges": [[-0.1, 0.1], [-1, 1], [-0.1, 0.1], [-2, 2], [-3000, 3000]]},
        {
            "eta": 500.0,
            "k": [1.0, 0.5, 0.0, 2.0],
            "gamma": [1.0, 0.0, 0.5, 2.0],
            "update_with_gamma": True,
            "membership": "triangular",
            "ranges": [[-0.05, 0.05], [-0.5, 0.5], [-0.05, 0.05], [-1, 1], [-3000, 3000]],
            "reference": [0.005, 0.0, -0.002, 0.0],
            "t1": 0.3,
            "b_sign": "paper",
        },
        # Gaussian with r != 0 and the Gamma law: the numba kernel's 16-column deferred mode (not the symmetric one)
        {
            "eta": 500.0,
            "k": 1.0,
            "gamma": 1.0,
            "update_with_gamma": True,
            "reference": [0.005, 0.0, -0.002, 0.0],
            "ranges": [[-0.1, 0.1], [-1, 1], [-0.1, 0.1], [-2, 2], [-3000, 3000]],
        },
        {"eta": 0.0},
    ],
    ids=["gaussian", "triangular-gamma-law-sign-law", "gaussian-r-gamma-law", "no-adaptation"],
)
def test_controller_steps_equal_reference(backend, options):
    """Random states and forces over 80 calls (two flushes of K = 32 deferred updates in the numba kernel, five of
    16 in the numpy path, and a partial batch)."""
    fast, ref = _pair(**options)
    assert fast.backend == backend
    rng = np.random.default_rng(3)
    xs = rng.normal(size=(80, 4)) * [0.03, 0.3, 0.03, 0.6]
    us = rng.uniform(-3000, 3000, size=80)
    for x, u_prev in zip(xs, us):
        u_f, u_r = fast.compute(0.0, x, u_prev), ref.compute(0.0, x, u_prev)
        assert abs(u_f - u_r) <= 1e-12 * max(1.0, abs(u_r))
        np.testing.assert_allclose(fast.signals(), ref.signals(), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(fast.A, ref.A, rtol=0, atol=1e-13 * max(1.0, np.abs(ref.A).max()))
    if options["eta"]:
        assert np.abs(ref.A).max() > 1e-6  # the adaptation moved the model


@pytest.mark.parametrize("backend", BACKENDS, indirect=True)
def test_writes_to_A_are_seen(backend):
    """``A`` is the live model: after deferred updates, a write through it is what the next call uses."""
    fast, ref = _pair(eta=100.0)
    x = np.full(4, 0.02)
    for _ in range(5):
        fast.compute(0.0, x, 10.0)
    A = np.random.default_rng(1).normal(size=fast.A.shape)
    fast.A[...] = A
    ref.A[...] = A
    assert fast.compute(0.0, x, 10.0) == pytest.approx(ref.compute(0.0, x, 10.0), rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(fast.A, ref.A, rtol=1e-12, atol=1e-15)
    fast.reset()
    assert np.all(fast.A == 0)


@pytest.mark.skipif(not tsfnn_mod.NUMBA.available, reason="no numba")
def test_symmetric_mode_switches_and_resets(monkeypatch):
    """The numba kernel's symmetric mode (r = 0, the law with e): 10 stored columns. Reading ``A`` mid-run expands
    them into the live A and switches to the 16-column mode; the run goes on equal to the reference; ``reset``
    returns to the symmetric mode."""
    monkeypatch.setattr(tsfnn_mod.NUMBA, "enabled", True)
    opts = {"eta": 500.0, "k": 1.0, "gamma": 1.0, "ranges": [[-0.1, 0.1], [-1, 1], [-0.1, 0.1], [-2, 2], [-3000, 3000]]}
    fast, ref = _pair(**opts)
    assert fast._pend is not None and fast._pend[2] == 1.0  # symmetric
    rng = np.random.default_rng(5)
    xs = rng.normal(size=(100, 4)) * [0.03, 0.3, 0.03, 0.6]
    us = rng.uniform(-3000, 3000, size=100)

    def run(lo, hi):
        for x, u_prev in zip(xs[lo:hi], us[lo:hi]):
            u_f, u_r = fast.compute(0.0, x, u_prev), ref.compute(0.0, x, u_prev)
            assert abs(u_f - u_r) <= 1e-12 * max(1.0, abs(u_r))
            np.testing.assert_allclose(fast.signals(), ref.signals(), rtol=1e-12, atol=1e-15)

    run(0, 45)  # one flush and 13 pending
    A = fast.A.reshape(-1, 4, 4)
    np.testing.assert_allclose(A, ref.A.reshape(-1, 4, 4), rtol=0, atol=1e-13 * np.abs(ref.A).max())
    np.testing.assert_array_equal(A, A.transpose(0, 2, 1))
    assert fast._pend[2] == 0.0  # 16 columns from now on
    run(45, 100)
    np.testing.assert_allclose(fast.A, ref.A, rtol=0, atol=1e-13 * np.abs(ref.A).max())
    fast.reset()
    ref.reset()
    assert fast._pend[2] == 1.0 and np.all(fast.A == 0)
    assert fast._pend[2] == 0.0  # reading A switched again; reset once more to run symmetric
    fast.reset()
    run(0, 40)


@pytest.fixture(scope="module")
def paper_reference():
    return simulate(load_experiment(PAPER, ['controller.implementation="reference"']))


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS, indirect=True)
def test_paper_run_equals_reference_within_1e_12(backend, paper_reference):
    """The whole 20 s paper scenario (faults, road, saturation): u, the state and the signals within 1e-12."""
    fast = simulate(load_experiment(PAPER))
    ref = paper_reference
    assert fast.divergence is None and ref.divergence is None and len(fast) == len(ref) == 40000
    assert np.abs(fast["u_cmd"] - ref["u_cmd"]).max() <= 1e-12 * max(1.0, np.abs(ref["u_cmd"]).max())
    assert np.abs(fast.state - ref.state).max() <= 1e-12
    A_f = np.column_stack([fast.signals[s] for s in A_HAT_SIGNALS])
    A_r = np.column_stack([ref.signals[s] for s in A_HAT_SIGNALS])
    assert np.abs(A_f - A_r).max() <= 1e-12 * max(1.0, np.abs(A_r).max())
    for name in fast.signals:
        np.testing.assert_allclose(fast.signals[name], ref.signals[name], rtol=1e-12, atol=1e-12, err_msg=name)
