"""Clarification: the structured list (no model), and the free-text question and rewrite."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from ups import tasks
from ups.types import PredictionSet, Query
from ups.users import SimulatedUser
from ups.verify.clarify import (
    STRUCTURED_PROMPT,
    clarify_free_text,
    clarify_structured,
    structured_question,
)

PNP_CUP = tasks.get("pnp_cup").outcomes
PLACE = PNP_CUP.phase("place")
QUERY = Query.from_narrations(
    "put the cup away",
    [PLACE.outcome(key).text for key in ("left", "right", "drop")],
    outcomes=["left", "right", "drop"],
)
AMBIGUOUS = PredictionSet(frozenset({0, 1, 3}), QUERY.n_options)


def test_structured_question_lists_the_real_options_of_the_set() -> None:
    question = structured_question(QUERY, AMBIGUOUS)
    assert question.prompt == STRUCTURED_PROMPT
    assert question.choices == QUERY.options[:2]
    with pytest.raises(ValueError, match="no real option"):
        structured_question(QUERY, PredictionSet(frozenset({3}), QUERY.n_options))
    with pytest.raises(ValueError, match="prediction set over 3 options"):
        structured_question(QUERY, PredictionSet(frozenset({0}), 3))


@pytest.mark.parametrize(("intent", "option"), [("left", 0), ("right", 1)])
def test_structured_round_with_a_simulated_user(intent: str, option: int) -> None:
    user = SimulatedUser(PNP_CUP, intent, np.random.default_rng(0))
    result = clarify_structured(QUERY, AMBIGUOUS, user)
    assert result.structured and result.choice == option and not result.none_chosen
    assert result.usage.calls == 0


def test_structured_none_of_these() -> None:
    only_drop = PredictionSet(frozenset({2, 3}), QUERY.n_options)
    result = clarify_structured(
        QUERY, only_drop, SimulatedUser(PNP_CUP, "left", np.random.default_rng(0))
    )
    assert result.choice is None and result.none_chosen


def test_free_text_round(scripted: Any) -> None:
    backend = scripted(
        [
            'Question: "Should the cup go in the left bin or the right bin?"',
            "Put the cup in the left bin.",
        ]
    )
    user = SimulatedUser(PNP_CUP, "left", np.random.default_rng(3))
    result = clarify_free_text(backend, QUERY, AMBIGUOUS, user)
    assert result.question == "Should the cup go in the left bin or the right bin?"
    assert result.answer == user.transcript[-1][1] and "left" in result.answer
    assert result.instruction == "Put the cup in the left bin."
    assert result.usage.calls == 2 and not result.structured
    asked, rewrite = (backend.user_text(r) for r in backend.requests)
    assert PLACE.outcome("left").text in asked and PLACE.outcome("drop").text not in asked
    assert '"put the cup away"' in rewrite and result.question in rewrite
    assert result.answer in rewrite
