"""Recalibration: a new proposal distribution gives a new q-hat (hand-computed)."""

from __future__ import annotations

import pytest

from ups.learn.recalibration import Recalibration
from ups.types import Category, Episode, Query, ScoredEpisode


def _episode(p_true: float) -> ScoredEpisode:
    query = Query.from_narrations("place it", ["left", "right"])
    episode = Episode((query,), (frozenset({0}),), Category.STRAIGHTFORWARD)
    rest = (1.0 - p_true) / 2
    return ScoredEpisode(episode, ((p_true, rest, rest),))


def test_q_hat_is_recomputed_on_the_new_calibration_set() -> None:
    # before: the true option gets 0.9, 0.8, ..., 0.1 -> scores 0.1 .. 0.9 (n = 9)
    before = tuple(_episode(p / 10) for p in range(1, 10))
    # after learning the proposals are better: the true option gets 0.95 .. 0.55
    after = tuple(_episode(0.95 - 0.05 * i) for i in range(9))
    recalibration = Recalibration(0.2, "ups", before, after)
    # k = ceil((9 + 1) x 0.8) = 8: the 8th smallest score
    assert recalibration.q_hat_before == pytest.approx(0.8)
    assert recalibration.q_hat_after == pytest.approx(0.4)
    assert recalibration.current.qhat == pytest.approx(0.4)
    summary = recalibration.to_dict()
    assert (summary["n_before"], summary["n_after"]) == (9, 9)


def test_both_calibration_sets_are_needed() -> None:
    with pytest.raises(ValueError, match="before and after"):
        Recalibration(0.2, "ups", (_episode(0.5),), ())
