"""Predictors: calibration against hand-computed q-hat, decisions, and the fit/predict contract."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ups.conformal import (
    APSPredictor,
    ForewarnPredictor,
    NotFittedError,
    SequenceConformalPredictor,
    SimpleSetPredictor,
    conformal_quantile,
    episode_score,
)
from ups.types import Category, DecisionKind, Episode, Query, ScoredEpisode


def _scored(probs: list[list[float]], true_sets: list[set[int]], category: str) -> ScoredEpisode:
    queries = tuple(
        Query.from_narrations("put the nut on the peg", [f"outcome {i}" for i in range(len(p) - 1)])
        for p in probs
    )
    episode = Episode(queries, tuple(frozenset(t) for t in true_sets), Category(category))
    return ScoredEpisode(episode, tuple(tuple(p) for p in probs))


@pytest.fixture
def calibration() -> list[ScoredEpisode]:
    return [
        _scored([[0.9, 0.05, 0.05], [0.7, 0.2, 0.1]], [{0}, {0}], "straightforward"),  # 0.3
        _scored([[0.8, 0.1, 0.1], [0.5, 0.4, 0.1]], [{0}, {0, 1}], "ambiguous"),  # 0.6
        _scored([[0.95, 0.05], [0.6, 0.3, 0.1]], [{0}, {2}], "incapable"),  # 0.9
        _scored([[0.85, 0.15], [0.5, 0.4, 0.1]], [{0}, {0}], "straightforward"),  # 0.5
    ]


def test_sequence_predictor_qhat_by_hand(calibration: list[ScoredEpisode]) -> None:
    # scores 0.3, 0.6, 0.9, 0.5; eps = 0.4 -> k = ceil(5 * 0.6) = 3 -> 0.6
    predictor = SequenceConformalPredictor(0.4).fit(calibration)
    assert predictor.qhat == pytest.approx(0.6)
    assert predictor.n_calibration == 4
    expected = [episode_score(s.probs, s.episode.true_sets) for s in calibration]
    np.testing.assert_allclose(np.sort(predictor.calibration_scores_), np.sort(expected))


def test_sequence_predictor_sets_and_decisions(calibration: list[ScoredEpisode]) -> None:
    predictor = SequenceConformalPredictor(0.4).fit(calibration)  # qhat 0.6: keep p >= 0.4
    assert predictor.predict_set([0.9, 0.05, 0.05]).members == {0}
    assert predictor.decide([0.9, 0.05, 0.05]).kind is DecisionKind.EXECUTE
    assert predictor.decide([0.5, 0.46, 0.04]).kind is DecisionKind.CLARIFY
    both = predictor.decide([0.5, 0.02, 0.48])  # {option, none} -> clarify
    assert both.kind is DecisionKind.CLARIFY and both.candidates == {0, 2}
    assert predictor.decide([0.1, 0.1, 0.8]).kind is DecisionKind.INTERVENE
    empty = predictor.decide([0.34, 0.33, 0.33])
    assert empty.kind is DecisionKind.INTERVENE and empty.empty


def test_too_few_calibration_episodes_keep_every_option(calibration: list[ScoredEpisode]) -> None:
    predictor = SequenceConformalPredictor(0.05).fit(calibration)  # k = 5 > 4
    assert predictor.qhat == math.inf
    assert predictor.predict_set([0.0, 0.0, 1.0]).members == {0, 1, 2}


def test_knowno_rule_calibrates_on_the_best_true_option(
    calibration: list[ScoredEpisode],
) -> None:
    scores = [episode_score(s.probs, s.episode.true_sets, "knowno") for s in calibration]
    predictor = SequenceConformalPredictor(0.4, rule="knowno").fit(calibration)
    assert predictor.qhat == conformal_quantile(scores, 0.4)
    # knowno scores 0.3, 0.5 (the better of 0.5 and 0.4), 0.9, 0.5 -> 3rd smallest is 0.5
    assert predictor.qhat == pytest.approx(0.5)


def test_unfitted_predictor_says_what_to_do() -> None:
    with pytest.raises(NotFittedError, match="call fit"):
        SequenceConformalPredictor(0.15).predict_set([0.5, 0.5])


def test_forewarn_takes_the_argmax_including_none() -> None:
    forewarn = ForewarnPredictor().fit([])  # uncalibrated: fit ignores its input
    assert forewarn.decide([0.2, 0.5, 0.3]).option == 1
    assert forewarn.decide([0.2, 0.3, 0.5]).kind is DecisionKind.INTERVENE
    assert forewarn.decide([0.4, 0.4, 0.2]).option == 0  # ties go to the first letter


def test_simple_set_predictor_needs_no_calibration() -> None:
    predictor = SimpleSetPredictor(0.15)
    assert predictor.predict_set([0.1, 0.6, 0.3]).members == {1, 2}


def test_randomised_aps_requires_a_generator() -> None:
    with pytest.raises(ValueError, match="Generator"):
        APSPredictor(0.1, randomized=True)


def test_aps_predictor_qhat_by_hand(calibration: list[ScoredEpisode]) -> None:
    # APS query score with u = 1: cumulative mass up to the (worst) true option.
    # ep1: q1 0.9, q2 0.7 -> 0.9 ; ep2: q1 0.8, q2 options 0 and 1 -> 0.9 ; ep3: q1 0.95,
    # q2 option 2 -> 1.0 ; ep4: q1 0.85, q2 0.5 -> 0.85. eps 0.4 -> k = 3 -> 0.9
    predictor = APSPredictor(0.4).fit(calibration)
    assert predictor.qhat == pytest.approx(0.9)
    assert predictor.predict_set([0.6, 0.3, 0.1]).members == {0, 1}
