"""Prediction-set rules: hand-computed sets and the invariants they must keep."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ups.conformal import aps_set, prediction_set, simple_set

distributions = st.integers(2, 8).flatmap(
    lambda k: st.lists(st.floats(0.001, 1.0), min_size=k, max_size=k).map(
        lambda w: (np.asarray(w) / np.sum(w)).tolist()
    )
)


def test_conformal_set_by_hand() -> None:
    probs = [0.6, 0.25, 0.1, 0.05]
    assert prediction_set(probs, 0.5) == {0}
    assert prediction_set(probs, 0.75) == {0, 1}
    assert prediction_set(probs, 0.0) == frozenset()
    assert prediction_set(probs, math.inf) == {0, 1, 2, 3}


def test_conformal_set_includes_the_boundary() -> None:
    # 1 - 0.4 <= 0.6 must hold although 1 - 0.4 is computed in floating point
    assert prediction_set([0.4, 0.6], 1 - 0.4) == {0, 1}


def test_simple_set_by_hand() -> None:
    probs = [0.1, 0.6, 0.3]
    assert simple_set(probs, 0.15) == {1, 2}  # 0.6 < 0.85, 0.9 >= 0.85
    assert simple_set(probs, 0.4) == {1}  # 0.6 reaches 0.6
    assert simple_set([0.85, 0.15], 0.15) == {0}  # reaching 1 - eps exactly stops
    assert simple_set([0.5, 0.5], 0.01) == {0, 1}


def test_aps_set_by_hand() -> None:
    probs = [0.2, 0.5, 0.3]  # cumulative by rank: 0.5 (1), 0.8 (2), 1.0 (0)
    assert aps_set(probs, 0.8) == {1, 2}
    assert aps_set(probs, 0.79) == {1}
    assert aps_set(probs, 0.4) == frozenset()  # non-randomised APS may be empty


@given(distributions, st.floats(0, 1), st.floats(0, 1))
def test_conformal_sets_are_nested_in_qhat(probs: list[float], a: float, b: float) -> None:
    low, high = sorted((a, b))
    assert prediction_set(probs, low) <= prediction_set(probs, high)


@given(distributions, st.floats(0, 1), st.floats(0, 1))
def test_aps_sets_are_nested_in_qhat(probs: list[float], a: float, b: float) -> None:
    low, high = sorted((a, b))
    assert aps_set(probs, low) <= aps_set(probs, high)
    rng_low, rng_high = np.random.default_rng(3), np.random.default_rng(3)
    assert aps_set(probs, low, rng_low) <= aps_set(probs, high, rng_high)


@given(distributions, st.floats(0.01, 0.99), st.floats(0.01, 0.99))
def test_simple_sets_grow_as_epsilon_shrinks(probs: list[float], a: float, b: float) -> None:
    small, large = sorted((a, b))
    assert simple_set(probs, large) <= simple_set(probs, small)


@given(distributions)
def test_aps_sets_are_prefixes_of_the_ranking(probs: list[float]) -> None:
    rng = np.random.default_rng(0)
    for qhat in np.linspace(0, 1, 11):
        members = aps_set(probs, float(qhat), rng)
        if members:
            weakest = min(probs[i] for i in members)
            assert all(probs[i] <= weakest for i in range(len(probs)) if i not in members)


@given(st.integers(2, 10), st.data())
def test_confident_verifier_true_option_always_covered(k: int, data: st.DataObject) -> None:
    """A verifier that puts all its mass on the true option keeps it at any threshold >= 0."""
    true = data.draw(st.integers(0, k - 1))
    probs = np.zeros(k)
    probs[true] = 1.0
    qhat = data.draw(st.floats(0.0, 1.0))
    assert true in prediction_set(probs, qhat)
    assert true in simple_set(probs, data.draw(st.floats(0.01, 0.99)))


def test_non_finite_probabilities_are_rejected() -> None:
    with pytest.raises(ValueError, match="finite"):
        prediction_set([0.5, float("nan")], 0.5)
