"""The generated training data: disjoint from the paper's instructions, deterministic, varied,
and every target reply in the format the project's parsers read."""

from __future__ import annotations

import re
from collections import Counter
from functools import cache

import pytest

from ups import tasks
from ups.verify.adaptation.dataset import DataConfig, TrainingData, training_data
from ups.verify.parsing import parse_choice, parse_items, parse_probabilities, parse_text
from ups.verify.prompts import PromptRole, letters

JACCARD_LIMIT = 0.8


@cache
def default_data() -> TrainingData:
    """The data ``ups train-verifier`` trains on by default."""
    return training_data(
        tasks.verification_domains(), tasks.evaluation_instructions(), DataConfig()
    )


def _normalised(text: str) -> str:
    return "".join(ch for ch in text.lower() if ch.isalnum())


def _tokens(text: str) -> set[str]:
    return set(re.findall(r"[a-z0-9']+", text.lower()))


def test_no_generated_instruction_is_a_paper_instruction_or_near_one() -> None:
    paper = tasks.evaluation_instructions()
    assert len(paper) == 240
    generated = [i.text for i in default_data().instructions]
    # computed here independently of the generator's guard
    assert not {_normalised(t) for t in generated} & {_normalised(t) for t in paper}
    paper_tokens = [_tokens(t) for t in paper]
    closest = max(
        len(_tokens(t) & p) / len(_tokens(t) | p) for t in generated for p in paper_tokens
    )
    print(f"max token-set Jaccard similarity to a paper instruction: {closest:.3f}")
    assert closest <= JACCARD_LIMIT
    assert closest == pytest.approx(default_data().closest)


def test_the_data_is_deterministic_given_the_seed() -> None:
    small = DataConfig(instructions=300, examples=200)
    domains, held_out = tasks.verification_domains(), tasks.evaluation_instructions()
    first = training_data(domains, held_out, small)
    assert first == training_data(domains, held_out, small)
    other = training_data(domains, held_out, DataConfig(seed=1, instructions=300, examples=200))
    assert other.examples != first.examples


def test_every_task_family_and_register_is_represented() -> None:
    data = default_data()
    families = Counter((i.task, i.family) for i in data.instructions)
    for name in tasks.names():
        book = tasks.get(name).phrasebook
        assert book is not None
        for family in (*book.straightforward_families, *book.ambiguous_families):
            assert families[(name, family)] > 50, (name, family)
    assert {i.register for i in data.instructions} == {"polite", "neutral", "terse"}
    assert 0.1 < sum(i.typo for i in data.instructions) / len(data.instructions) < 0.2
    assert len({len(i.intents) for i in data.instructions}) == 2


def test_every_target_reply_parses_as_its_prompt_expects() -> None:
    option_counts: Counter[int] = Counter()
    for example in default_data().examples:
        prompt = example.messages[-1].content
        n = sum(1 for line in prompt.splitlines() if re.match(r"^[A-Z]\) ", line))
        role = example.role
        if role in (
            PromptRole.VANILLA_SCORE,
            PromptRole.COT_SCORE,
            PromptRole.INTENT_OPTION_SCORE,
            PromptRole.INTENT_PROBABILITIES,
        ):
            probs = parse_probabilities(example.answer, letters(n))
            assert sum(probs) == pytest.approx(1.0)
            option_counts[n] += role is not PromptRole.INTENT_PROBABILITIES
        elif role is PromptRole.INTENT_HYPOTHESES:
            assert 1 <= len(parse_items(example.answer, max_items=4)) <= 2
        elif role is PromptRole.FOREWARN_SELECT:
            parse_choice(example.answer, letters(n))
        else:
            assert parse_text(example.answer, max_chars=400, first_paragraph=False)
    # the option sets vary in size as the proposer's do (2 to 4 options with "none")
    assert set(option_counts) >= {2, 3, 4}
