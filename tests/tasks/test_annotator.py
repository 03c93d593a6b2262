"""The annotator's labelling rule on hand-built queries."""

from __future__ import annotations

import pytest

from ups.tasks.annotator import correct_option, outcome_achieves, true_option_set
from ups.tasks.templates import phase_templates
from ups.types import Query

PLACE = phase_templates("nut_square", "place")
LEFT, RIGHT, DROP = (PLACE.outcome(k).text for k in ("left", "right", "drop"))
GRASP = phase_templates("nut_square", "grasp").outcome("grasp").text


def _query(*texts: str, phase: str = "place") -> Query:
    return Query.from_narrations("instr", list(texts), phase=phase)


def test_labelling_rule_by_hand() -> None:
    query = _query(DROP, RIGHT, LEFT)  # options: 0 drop, 1 right, 2 left, 3 none
    assert true_option_set(query, "nut_square", ["left"]) == {2}
    assert true_option_set(query, "nut_square", ["left", "right"]) == {1, 2}
    only_right = _query(RIGHT, DROP)  # 0 right, 1 drop, 2 none
    assert true_option_set(only_right, "nut_square", ["left"]) == {2}
    # ambiguous with one mode missing: the user might want the missing one -> "none" too
    assert true_option_set(only_right, "nut_square", ["left", "right"]) == {0, 2}
    # a neutral success (a grasp) serves every intent
    assert true_option_set(_query(GRASP, phase="grasp"), "nut_square", ["left", "right"]) == {0}


def test_correct_option_and_achievement() -> None:
    query = _query(DROP, RIGHT, LEFT)
    assert correct_option(query, "nut_square", "left") == 2
    assert correct_option(_query(DROP), "nut_square", "left") is None
    assert outcome_achieves("nut_square", "place", RIGHT, "right")
    assert not outcome_achieves("nut_square", "place", "The robot dances.", "right")
    with pytest.raises(ValueError, match="phase"):
        true_option_set(Query.from_narrations("instr", [LEFT]), "nut_square", ["left"])
