"""tsfnn.controllers.fuzzy_neural.fuzzy: memberships, rule bases and the normalised firing strengths of eq. (9)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tsfnn.controllers.fuzzy_neural.fuzzy import (
    DEFAULT_RANGE,
    N_INPUTS,
    N_TERMS,
    TERMS,
    Partition,
    RuleBase,
    kron_firing,
    term_centres,
)

finite = st.floats(min_value=-1e7, max_value=1e7, allow_nan=False, allow_infinity=False)
inputs = st.lists(finite, min_size=N_INPUTS, max_size=N_INPUTS).map(np.array)
SMALL_RANGES = [(-0.1, 0.1), (-1.0, 1.0), (-0.05, 0.05), (-2.0, 2.0), (-3000.0, 3000.0)]


def test_terms_and_centres():
    assert TERMS == ("NB", "NS", "Z", "PS", "PB")
    np.testing.assert_array_equal(term_centres(-10000, 10000), [-10000, -5000, 0, 5000, 10000])
    p = Partition()
    assert p.ranges.shape == (N_INPUTS, 2) and np.all(p.ranges == DEFAULT_RANGE)
    np.testing.assert_allclose(p.sigma, 2500.0)  # sigma = spacing / 2


def test_gaussian_shape():
    p = Partition([-2.0, 2.0], "gaussian", n_inputs=1)  # centres -2 -1 0 1 2, sigma 0.5
    np.testing.assert_allclose(p.memberships([0.0])[0, 2], 1.0)
    np.testing.assert_allclose(p.memberships([0.5])[0, 2:4], [math.exp(-0.5)] * 2)  # neighbours cross at e^-1/2
    np.testing.assert_allclose(p.memberships([0.3])[0], np.exp(-0.5 * ((0.3 - np.arange(-2, 3)) / 0.5) ** 2))


def test_triangular_shape_and_shoulders():
    p = Partition([-2.0, 2.0], "triangular", n_inputs=1)
    np.testing.assert_allclose(p.memberships([0.25])[0], [0, 0, 0.75, 0.25, 0])
    np.testing.assert_allclose(p.memberships([-7.0])[0], [1, 0, 0, 0, 0])  # NB shoulder
    np.testing.assert_allclose(p.memberships([9.0])[0], [0, 0, 0, 0, 1])  # PB shoulder


@settings(max_examples=200, deadline=None)
@given(z=inputs, membership=st.sampled_from(["gaussian", "triangular"]), small=st.booleans())
def test_normalised_memberships_sum_to_one(z, membership, small):
    p = Partition(SMALL_RANGES if small else None, membership)
    mu = p.normalised(z)
    assert mu.shape == (N_INPUTS, N_TERMS)
    assert np.all(np.isfinite(mu)) and np.all(mu >= 0)
    np.testing.assert_allclose(mu.sum(axis=1), 1.0, rtol=0, atol=1e-14)
    if membership == "triangular":  # a partition of unity before normalisation too
        np.testing.assert_allclose(p.memberships(z).sum(axis=1), 1.0, rtol=0, atol=1e-14)


@settings(max_examples=100, deadline=None)
@given(
    z=inputs,
    kind=st.sampled_from(["grid", "diagonal"]),
    membership=st.sampled_from(["gaussian", "triangular"]),
    small=st.booleans(),
)
def test_firing_strengths_sum_to_one(z, kind, membership, small):
    rb = RuleBase(kind, Partition(SMALL_RANGES if small else None, membership))
    w = rb.firing(z)
    assert w.shape == (rb.n_rules,) and np.all(np.isfinite(w)) and np.all(w >= 0)
    assert abs(w.sum() - 1.0) < 1e-12


def _explicit_eq9(partition: Partition, z: np.ndarray) -> np.ndarray:
    """Eq. (9) with plain loops, independent of tsfnn.controllers.fuzzy_neural.fuzzy's rule tables: rules in
    itertools.product order."""
    mu = partition.memberships(z)
    strengths = []
    for rule in itertools.product(range(N_TERMS), repeat=N_INPUTS):
        s = 1.0
        for j, t in enumerate(rule):
            s *= mu[j, t]
        strengths.append(s)
    strengths = np.array(strengths)
    return strengths / strengths.sum()


@pytest.mark.parametrize("membership", ["gaussian", "triangular"])
def test_kronecker_grid_equals_explicit_product_over_all_rules(membership):
    rng = np.random.default_rng(3)
    p = Partition(SMALL_RANGES, membership)
    rb = RuleBase("grid", p)
    assert rb.n_rules == 5**5 == 3125
    for _ in range(5):
        z = rng.uniform(p.ranges[:, 0], p.ranges[:, 1]) * 1.2
        oracle = _explicit_eq9(p, z)
        np.testing.assert_allclose(rb.firing(z), oracle, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(rb.firing_reference(z), oracle, rtol=1e-12, atol=1e-15)
        # and it is the Kronecker product of the per-input normalised memberships
        mu = p.normalised(z)
        np.testing.assert_allclose(
            kron_firing(mu), np.kron(np.kron(np.kron(np.kron(mu[0], mu[1]), mu[2]), mu[3]), mu[4]), rtol=1e-14, atol=0
        )


def test_grid_rule_order_and_labels():
    rb = RuleBase("grid")
    assert rb.rule_label(0) == "x_xi1 is NB and x_xi2 is NB and x_xi3 is NB and x_xi4 is NB and u is NB"
    assert rb.rule_label(1) == "x_xi1 is NB and x_xi2 is NB and x_xi3 is NB and x_xi4 is NB and u is NS"
    assert rb.rule_label(1562) == "x_xi1 is Z and x_xi2 is Z and x_xi3 is Z and x_xi4 is Z and u is Z"
    # the strongest rule at a point on the centres (-5000, 10000, 0, 5000, -10000) is NS PB Z PS NB
    w = rb.firing(np.array([-5000.0, 10000.0, 0.0, 5000.0, -10000.0]))
    assert rb.rule_label(int(np.argmax(w))) == "x_xi1 is NS and x_xi2 is PB and x_xi3 is Z and x_xi4 is PS and u is NB"


def test_diagonal_rules():
    rb = RuleBase("diagonal")
    assert rb.n_rules == 5
    np.testing.assert_array_equal(rb.terms, np.repeat(np.arange(5)[:, None], 5, axis=1))
    z = np.array([100.0, -2000.0, 0.0, 4000.0, 2500.0])
    np.testing.assert_allclose(rb.firing(z), rb.firing_reference(z), rtol=1e-12)


def test_far_outside_the_range_is_the_end_term_not_nan():
    p = Partition([-1.0, 1.0], "gaussian")
    z = np.array([1e6, -1e6, 0.0, 1e6, 0.26])
    with np.errstate(over="raise", invalid="raise", divide="raise"):  # underflow to 0 is fine
        mu = p.normalised(z)
    np.testing.assert_allclose(mu[0], [0, 0, 0, 0, 1], atol=1e-300)
    np.testing.assert_allclose(mu[1], [1, 0, 0, 0, 0], atol=1e-300)
    w = RuleBase("grid", p).firing(z)
    assert np.all(np.isfinite(w)) and abs(w.sum() - 1) < 1e-12
    wd = RuleBase("diagonal", p).firing(z)
    assert np.all(np.isfinite(wd)) and abs(wd.sum() - 1) < 1e-12


def test_diagonal_triangular_all_zero_is_uniform():
    rb = RuleBase("diagonal", Partition([-1.0, 1.0], "triangular"))
    z = np.array([-1.0, 1.0, 0.0, 0.0, 0.0])  # x_xi1 on NB only, x_xi2 on PB only: every diagonal rule fires 0
    np.testing.assert_allclose(rb.firing(z), 0.2)
    np.testing.assert_allclose(rb.firing_reference(z), 0.2)


def test_invalid_arguments():
    with pytest.raises(ValueError):
        Partition([1.0, -1.0])
    with pytest.raises(ValueError):
        Partition([[0.0, 1.0]] * 4)
    with pytest.raises(ValueError):
        Partition(membership="trapezoid")
    with pytest.raises(ValueError):
        RuleBase("full")


@pytest.mark.parametrize("kind", ["grid", "diagonal"])
@pytest.mark.parametrize("membership", ["gaussian", "triangular"])
def test_update_from_the_input_buffer_equals_firing(kind, membership):
    rb = RuleBase(kind, Partition(SMALL_RANGES, membership))
    rng = np.random.default_rng(9)
    for _ in range(5):
        z = rng.uniform(rb.partition.ranges[:, 0], rb.partition.ranges[:, 1]) * 1.3
        rb.partition.z[:] = z
        w = rb.update()
        assert w is rb.w
        np.testing.assert_array_equal(w, rb.firing(z))
