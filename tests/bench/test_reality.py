"""Coverage against real outcomes, on hand-built episodes whose sets and truths are computed by
hand: one calibration episode at eps = 0.5 makes q-hat that episode's own score."""

from __future__ import annotations

import math

import pytest

from ups import tasks
from ups.bench.reality import GATED, IMAGINED, REAL, evaluate_reality
from ups.types import Category, Episode, Query, ScoredEpisode

OUTCOMES = tasks.get("nut_square").outcomes
# options: 0 "left" (samples 0, 1), 1 "drop" (sample 2), 2 none
QUERY = Query.from_narrations(
    "put it left", ["left", "drop"], [[0, 1], [2]], outcomes=["left", "drop"], phase="place"
)


def _scored(
    name: str, probs: tuple[float, float, float], real: list[str] | None, uncertainty: float
) -> ScoredEpisode:
    metadata = {
        "plausible_intents": ["left"],
        "sample_outcomes": [real],
        "sample_uncertainty": [[uncertainty, uncertainty / 2, 0.0]],
    }
    episode = Episode(
        (QUERY,), (frozenset({0}),), Category.STRAIGHTFORWARD, episode_id=name, metadata=metadata
    )
    return ScoredEpisode(episode, (probs,))


# imagined truth {0}: score 1 - 0.6 = 0.4; really every sample dropped -> truth {none}: 0.9
CALIBRATION = [_scored("c", (0.6, 0.3, 0.1), ["drop", "drop", "drop"], 0.3)]
TEST = [
    # one of the two "left" samples really goes left -> still true; plain set {0} covers it
    _scored("t1", (0.7, 0.2, 0.1), ["left", "drop", "drop"], 0.1),
    # the "left" samples really drop and the imagined drop goes left -> truth {1}
    _scored("t2", (0.8, 0.15, 0.05), ["drop", "drop", "left"], 0.5),
]


def test_three_predictors_against_real_outcomes_by_hand() -> None:
    result = evaluate_reality(CALIBRATION, TEST, OUTCOMES, epsilon=0.5)
    assert result.qhat[IMAGINED] == pytest.approx(0.4)
    assert result.qhat[REAL] == pytest.approx(0.9)
    # ungated, the calibration episode is not covered against reality (0 < 0.5); gating at its
    # own uncertainty (0.3) covers it
    assert result.threshold == pytest.approx(0.3)
    plain, real, gated = (result.metrics[name]["all"] for name in (IMAGINED, REAL, GATED))
    # plain sets {0} and {0}: t2's real truth {1} is missed, though its imagined one is covered
    assert (plain["coverage_real"], plain["coverage_imagined"], plain["asks"]) == (0.5, 1.0, 0.0)
    # real q-hat 0.9 keeps p >= 0.1: {0, 1, 2} and {0, 1}; both cover, both ask
    assert (real["coverage_real"], real["asks"], real["gated"]) == (1.0, 1.0, 0.0)
    # t2's uncertainty 0.5 >= 0.3 hands it to a person; t1 executes as before
    assert (gated["coverage_real"], gated["asks"], gated["gated"]) == (1.0, 0.5, 0.5)
    assert result.metrics[IMAGINED]["straightforward"]["n"] == 2
    assert result.to_dict()["gate_threshold"] == pytest.approx(0.3)


def test_a_predictor_covering_reality_ungated_never_gates() -> None:
    calibration = [_scored("c", (0.6, 0.3, 0.1), ["left", "left", "drop"], 0.3)]
    result = evaluate_reality(calibration, TEST, OUTCOMES, epsilon=0.5)
    assert math.isinf(result.threshold) and result.to_dict()["gate_threshold"] is None
    assert result.metrics[GATED] == result.metrics[IMAGINED]


def test_episodes_without_real_outcomes_are_refused() -> None:
    blind = [_scored("c", (0.6, 0.3, 0.1), None, 0.3)]
    with pytest.raises(ValueError, match="calibration episodes carry no real outcomes"):
        evaluate_reality(blind, TEST, OUTCOMES, epsilon=0.5)
