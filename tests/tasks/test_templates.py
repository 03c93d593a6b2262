"""Outcome templates: every task's phases and the intents each outcome achieves."""

from __future__ import annotations

import pytest

from ups.tasks.templates import ANY_INTENT, phase_templates, task_phases


def test_phases_per_task() -> None:
    assert [p.phase for p in task_phases("nut_square")] == ["grasp", "place"]
    assert [p.phase for p in task_phases("pnp_cup")] == ["grasp", "place"]
    assert [p.phase for p in task_phases("insert_block")] == ["grasp", "carry", "insert"]


def test_outcomes_and_intents() -> None:
    place = phase_templates("nut_square", "place")
    left = place.outcome("left")
    assert left.text == "The robot places the nut on the peg with its handle facing left."
    assert left.achieves_intent("left") and not left.achieves_intent("right")
    assert place.outcome("drop").is_failure
    grasp = phase_templates("nut_square", "grasp").outcome("grasp")
    assert grasp.achieves == ANY_INTENT and grasp.achieves_intent("right")
    assert place.outcome_of_text(left.text) == left
    assert place.outcome_of_text("The robot waves.") is None


def test_sentences_are_unique_within_a_phase() -> None:
    for task in ("nut_square", "pnp_cup", "insert_block"):
        for templates in task_phases(task):
            texts = [o.text for o in templates.outcomes]
            assert len(set(texts)) == len(texts)


def test_unknown_names_are_reported() -> None:
    with pytest.raises(KeyError, match="phases"):
        phase_templates("nut_square", "insert")
    with pytest.raises(KeyError, match="known"):
        phase_templates("nut_square", "place").outcome("up")
