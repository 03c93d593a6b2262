"""Metrics on hand-built episodes whose sets and decisions are known in advance."""

from __future__ import annotations

import numpy as np
import pytest

from ups.conformal import (
    EpisodeBatch,
    SequenceConformalPredictor,
    compute_metrics,
    evaluate_batch,
    metrics_by_category,
)
from ups.types import DecisionKind


@pytest.fixture
def batch() -> EpisodeBatch:
    # 4 episodes x 2 queries x up to 3 options (the last real option is "none").
    probs = np.array(
        [
            [[0.9, 0.05, 0.05], [0.8, 0.1, 0.1]],  # sets {0}, {0}: execute, execute
            [[0.9, 0.1, 0.0], [0.45, 0.45, 0.1]],  # {0}, {0,1}: execute, clarify
            [[0.95, 0.05, 0.0], [0.1, 0.2, 0.7]],  # {0}, {2}=none: execute, intervene
            [[0.34, 0.33, 0.33], [0.9, 0.1, 0.0]],  # {} (empty), {0}
        ]
    )
    option_mask = np.ones_like(probs, dtype=bool)
    option_mask[1, 0, 2] = option_mask[2, 0, 2] = option_mask[3, 1, 2] = False  # 2-option queries
    true_mask = np.zeros_like(option_mask)
    true_mask[0, 0, 0] = true_mask[0, 1, 0] = True
    true_mask[1, 0, 0] = True
    true_mask[1, 1, [0, 1]] = True
    true_mask[2, 0, 0] = True
    true_mask[2, 1, 2] = True
    true_mask[3, 0, 0] = True
    true_mask[3, 1, 1] = True  # second query's true option (0.1) is not in {0}
    categories = ["straightforward", "ambiguous", "incapable", "straightforward"]
    return EpisodeBatch.from_arrays(probs, true_mask, option_mask, categories=categories)


def test_outcomes_and_metrics_by_hand(batch: EpisodeBatch) -> None:
    predictor = SequenceConformalPredictor(0.5).fit_scores([0.6])  # qhat = 0.6: keep p >= 0.4
    outcomes = evaluate_batch(predictor, batch)
    np.testing.assert_array_equal(outcomes.size, [[1, 1], [1, 2], [1, 1], [0, 1]])
    assert outcomes.decision_kind(1, 1) is DecisionKind.CLARIFY
    assert outcomes.decision_kind(2, 1) is DecisionKind.INTERVENE
    assert outcomes.decision_kind(3, 0) is DecisionKind.INTERVENE
    assert outcomes.prediction_set(1, 1, 3).members == {0, 1}
    overall = compute_metrics(outcomes)
    assert overall.n_episodes == 4 and overall.n_queries == 8
    assert overall.coverage == pytest.approx(3 / 4)  # episode 3 misses both queries
    assert overall.coverage_any == pytest.approx(3 / 4)
    assert overall.query_coverage == pytest.approx(6 / 8)
    assert overall.clarification_rate == pytest.approx(1 / 4)
    assert overall.query_clarification_rate == pytest.approx(1 / 8)
    assert overall.intervention_rate == pytest.approx(2 / 4)  # the {none} and the empty set
    assert overall.empty_set_rate == pytest.approx(1 / 4)
    assert overall.mean_set_size == pytest.approx(8 / 8)
    # the largest set of each episode: 1, 2, 1, 1 (episode 3's empty first set does not count)
    assert overall.episode_set_size == pytest.approx(5 / 4)


def test_metrics_per_category(batch: EpisodeBatch) -> None:
    outcomes = evaluate_batch(SequenceConformalPredictor(0.5).fit_scores([0.6]), batch)
    table = metrics_by_category(outcomes)
    assert list(table) == ["overall", "straightforward", "ambiguous", "incapable"]
    assert table["straightforward"].coverage == pytest.approx(0.5)
    assert table["ambiguous"].clarification_rate == 1.0
    assert table["incapable"].intervention_rate == 1.0
    assert table["incapable"].coverage == 1.0
    assert table["ambiguous"].episode_set_size == 2.0


def test_padded_queries_do_not_count() -> None:
    probs = np.array([[[0.9, 0.1], [0.0, 0.0]]])
    true_mask = np.array([[[True, False], [False, False]]])
    query_mask = np.array([[True, False]])
    batch = EpisodeBatch.from_arrays(probs, true_mask, query_mask=query_mask)
    metrics = compute_metrics(
        evaluate_batch(SequenceConformalPredictor(0.5).fit_scores([0.2]), batch)
    )
    assert metrics.n_queries == 1
    assert metrics.coverage == 1.0
    assert metrics.mean_set_size == 1.0
    assert metrics.episode_set_size == 1.0
