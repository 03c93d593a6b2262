"""Uncertainty against real outcomes: the AUROC and the coverage of split options."""

from __future__ import annotations

import numpy as np
import pytest

from ups.world_models.uncertainty import UncertainCase, auroc, summarise


def test_auroc_matches_hand_counted_pairs() -> None:
    # positives 0.35, 0.8 against negatives 0.1, 0.4: 3 of 4 pairs ordered right
    assert auroc([0.1, 0.4, 0.35, 0.8], [False, False, True, True]) == pytest.approx(0.75)
    # a tie counts half: (1 > 0) + 0.5 (1 == 1) over 2 pairs
    assert auroc([1.0, 1.0, 0.0], [True, False, False]) == pytest.approx(0.75)
    assert np.isnan(auroc([0.3, 0.2], [True, True]))


def test_splitting_covers_a_real_outcome_that_any_member_imagined() -> None:
    cases = [
        UncertainCase("place", "left", "left", ("left", "left"), 0.1),
        UncertainCase("place", "right", "drop", ("drop", "right"), 0.9),
        UncertainCase("place", "right", "drop", ("drop", "drop"), 0.5),
        UncertainCase("grasp", "grasp", "grasp", ("grasp", "miss"), 0.2),
    ]
    place, grasp = summarise(cases)
    assert (place.phase, place.cases, grasp.cases) == ("place", 3, 1)
    assert place.error_rate == pytest.approx(2 / 3)
    assert place.coverage == pytest.approx(1 / 3)
    assert place.coverage_split == pytest.approx(2 / 3)
    assert place.options_per_plan == pytest.approx(4 / 3)
    # spread ranks both wrong cases (0.9, 0.5) above the right one (0.1)
    assert place.spread_auroc == pytest.approx(1.0)
    # split flags one wrong case (1) and not the other (0) against the right one (0): 0.75
    assert place.split_auroc == pytest.approx(0.75)
    assert np.isnan(grasp.spread_auroc)
