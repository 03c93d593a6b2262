"""The split-conformal quantile against hand-computed order statistics and puncc."""

from __future__ import annotations

import math

import numpy as np
import pytest
from deel.puncc.api.utils import quantile as puncc_quantile
from hypothesis import assume, given
from hypothesis import strategies as st

from ups.conformal import conformal_quantile, quantile_rank

finite_scores = st.lists(
    st.floats(min_value=0.0, max_value=1.0, allow_nan=False), min_size=1, max_size=60
)
epsilons = st.floats(min_value=0.01, max_value=0.99)


def test_rank_is_exact_for_decimal_epsilons() -> None:
    # (99 + 1) * (1 - 0.15) is 85 exactly; floating point must not turn it into 86.
    assert quantile_rank(99, 0.15) == 85
    assert quantile_rank(79, 0.15) == 68
    assert quantile_rank(80, 0.15) == 69  # 81 * 0.85 = 68.85 -> 69
    assert quantile_rank(9, 0.1) == 9
    assert quantile_rank(19, 0.05) == 19


def test_kth_smallest_by_hand() -> None:
    scores = [0.9, 0.1, 0.5, 0.3, 0.7, 0.2, 0.8, 0.4, 0.6]  # n = 9
    # eps = 0.2: k = ceil(10 * 0.8) = 8 -> 8th smallest of 0.1..0.9 is 0.8
    assert conformal_quantile(scores, 0.2) == pytest.approx(0.8)
    # eps = 0.5: k = ceil(10 * 0.5) = 5 -> 0.5
    assert conformal_quantile(scores, 0.5) == pytest.approx(0.5)
    # eps = 0.05: k = ceil(9.5) = 10 > 9 -> no finite threshold certifies 95%
    assert conformal_quantile(scores, 0.05) == math.inf


def test_ties_are_order_statistics() -> None:
    assert conformal_quantile([0.4, 0.4, 0.4, 0.1], 0.5) == pytest.approx(0.4)  # k = 3


@pytest.mark.parametrize("epsilon", [0.0, 1.0, -0.1, 1.5])
def test_epsilon_outside_unit_interval_is_rejected(epsilon: float) -> None:
    with pytest.raises(ValueError, match="strictly between 0 and 1"):
        conformal_quantile([0.1, 0.2], epsilon)


def test_empty_and_non_finite_scores_are_rejected() -> None:
    with pytest.raises(ValueError, match="at least one"):
        conformal_quantile([], 0.1)
    with pytest.raises(ValueError, match="finite"):
        conformal_quantile([0.1, float("nan")], 0.1)
    with pytest.raises(ValueError, match="finite"):
        conformal_quantile([0.1, float("inf")], 0.1)


@given(finite_scores, epsilons)
def test_matches_sorting_by_hand(scores: list[float], epsilon: float) -> None:
    n = len(scores)
    k = quantile_rank(n, epsilon)
    expected = math.inf if k > n else sorted(scores)[k - 1]
    assert conformal_quantile(scores, epsilon) == expected


@given(finite_scores, epsilons)
def test_matches_puncc_reference(scores: list[float], epsilon: float) -> None:
    """puncc calibrates by appending +inf and taking the inverted-CDF (1-eps) quantile over
    n+1 values (Tibshirani's lemma): the same order statistic, computed another way."""
    # puncc's float (1 - eps) may differ from the exact decimal rank only when (n+1)(1-eps)
    # is within round-off of an integer; skip those knife-edge draws.
    exact = (len(scores) + 1) * (1 - epsilon)
    assume(abs(exact - round(exact)) >= 1e-9)
    reference = float(puncc_quantile(np.append(np.asarray(scores), np.inf), 1 - epsilon))
    assert conformal_quantile(scores, epsilon) == reference


@given(finite_scores, epsilons, epsilons)
def test_qhat_is_monotone_in_epsilon(scores: list[float], a: float, b: float) -> None:
    small, large = sorted((a, b))
    assert conformal_quantile(scores, large) <= conformal_quantile(scores, small)
