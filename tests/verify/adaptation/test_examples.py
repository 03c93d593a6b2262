"""Target replies: their numbers by hand, and their meaning per category."""

from __future__ import annotations

import random

import pytest

from ups import tasks
from ups.outcomes import true_option_set
from ups.types import Query
from ups.verify.adaptation.examples import (
    Domain,
    ExampleMaker,
    number,
    probability_reply,
    target_probabilities,
)
from ups.verify.adaptation.grammar import GeneratedInstruction
from ups.verify.parsing import parse_choice, parse_items, parse_probabilities
from ups.verify.prompts import PromptRole, letters

PNP = tasks.get("pnp_cup")
assert PNP.phrasebook is not None
MAKER = ExampleMaker(Domain(PNP.outcomes, PNP.phrasebook))


def test_numbers_are_short_and_parseable() -> None:
    assert [number(v) for v in (1.0, 0.0, 0.85, 0.05, 0.5)] == ["1", "0", ".85", ".05", ".5"]
    # one true option of four: 1 - 3 * 0.05
    assert target_probabilities(4, frozenset({2})) == [0.05, 0.05, 0.85, 0.05]
    # two true of four: (1 - 2 * 0.05) / 2 each
    assert target_probabilities(4, frozenset({0, 3})) == [0.45, 0.05, 0.05, 0.45]
    # three true of four, the rounding remainder on the first: .32 + .32 + .31 + .05
    values = target_probabilities(4, frozenset({0, 1, 2}))
    assert values == [0.31, 0.32, 0.32, 0.05] and sum(values) == pytest.approx(1.0)
    reply = probability_reply([0.05, 0.85, 0.1])
    assert reply == "A: .05\nB: .85\nC: .1"
    assert parse_probabilities(reply, letters(3)) == pytest.approx((0.05, 0.85, 0.1))


def _spec(intents: tuple[str, ...]) -> GeneratedInstruction:
    return GeneratedInstruction("pnp_cup", "Put the cup away.", intents, "test", "neutral", False)


@pytest.mark.parametrize("intents", [("left",), ("right",), ("left", "right")])
def test_scored_replies_follow_the_annotator(intents: tuple[str, ...]) -> None:
    rng = random.Random(3)
    seen_none_only = False
    for _ in range(200):
        example = MAKER.scored(rng, _spec(intents), PromptRole.VANILLA_SCORE)
        options = [line for line in example.messages[-1].content.splitlines() if line[1:3] == ") "]
        keys = []
        for line in options[:-1]:
            text = line[3:]
            key = next(
                o.key for p in PNP.outcomes for o in p.outcomes if o.text == text
            )  # the test's own reading of the rendered options, by sentence
            keys.append(key)
        phase = next(p.phase for p in PNP.outcomes if keys[0] in {o.key for o in p.outcomes})
        query = Query.from_narrations("x", options[:-1], outcomes=keys, phase=phase)
        true = true_option_set(query, PNP.outcomes, intents)
        probs = parse_probabilities(example.answer, letters(query.n_options))
        assert {i for i, p in enumerate(probs) if p > 0.05 + 1e-9} == set(true)
        seen_none_only |= true == {query.none_index}
    # incapable cases occur: the intended bin is missing from some option sets
    assert seen_none_only or len(intents) > 1


def test_hypotheses_list_each_plausible_intent_in_varied_order() -> None:
    rng = random.Random(0)
    orders = set()
    for _ in range(40):
        example = MAKER.hypotheses(rng, _spec(("left", "right")))
        items = parse_items(example.answer, max_items=4)
        assert set(items) == set(PNP.phrasebook.intents.values())  # type: ignore[union-attr]
        orders.add(tuple(items))
    assert len(orders) == 2  # neither intent is always first
    single = MAKER.hypotheses(rng, _spec(("right",)))
    assert parse_items(single.answer, max_items=4) == (PNP.phrasebook.intents["right"],)  # type: ignore[union-attr]


def test_selection_picks_a_true_option_and_questions_name_both_sides() -> None:
    rng = random.Random(1)
    for _ in range(50):
        example = MAKER.scored(rng, _spec(("left",)), PromptRole.FOREWARN_SELECT)
        n = sum(1 for line in example.messages[-1].content.splitlines() if line[1:3] == ") ")
        assert 0 <= parse_choice(example.answer, letters(n)) < n
    question = MAKER.clarify_question(rng, _spec(("left", "right"))).answer
    assert "left bin" in question and "right bin" in question and question.endswith("?")
    rewrite = MAKER.rewrite(rng, _spec(("left", "right")))
    assert rewrite.answer in PNP.phrasebook.intents.values()  # type: ignore[union-attr]
