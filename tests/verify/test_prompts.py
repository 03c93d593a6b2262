"""Prompt templates: every role ships, renders without holes, and shows the options lettered."""

from __future__ import annotations

import re

import pytest

from ups.types import NONE_OF_THE_ABOVE, Query
from ups.verify.prompts import (
    PromptRole,
    correction,
    load_template,
    narration_prompt,
    option_values,
    parse_template,
    render,
)

QUERY = Query.from_narrations(
    "put the cup in a bin",
    ["The robot places the cup in the left bin.", "The robot places the cup in the right bin."],
)

VALUES = {
    **option_values(QUERY),
    "analysis": "It is ambiguous.",
    "intent": "the cup in the left bin",
    "intents": "A) left\nB) right",
    "max_intents": "4",
    "question": "Which bin?",
    "answer": "The left one.",
    "task": "put the cup in a bin",
    "sentences": "- The robot grasps the cup and lifts it.",
    "reason": "it is empty",
    "format": "A: <probability>",
}


@pytest.mark.parametrize("role", list(PromptRole))
def test_every_role_renders_completely(role: PromptRole) -> None:
    prompt = render(role, **VALUES)
    assert prompt.messages[-1].role == "user"
    for message in prompt.messages:
        assert message.content.strip()
        assert not re.search(r"\$[a-z_]+", message.content), "unfilled placeholder"


def test_options_are_lettered_with_none_last() -> None:
    text = render(PromptRole.VANILLA_SCORE, **option_values(QUERY)).messages[-1].content
    assert "A) The robot places the cup in the left bin." in text
    assert "B) The robot places the cup in the right bin." in text
    assert f"C) {NONE_OF_THE_ABOVE}" in text
    assert "A: <probability>\nB: <probability>\nC: <probability>" in text
    assert '"put the cup in a bin"' in text


def test_scoring_roles_have_a_format_reminder() -> None:
    for role in (
        PromptRole.VANILLA_SCORE,
        PromptRole.COT_SCORE,
        PromptRole.INTENT_PROBABILITIES,
        PromptRole.INTENT_OPTION_SCORE,
        PromptRole.FOREWARN_SELECT,
    ):
        assert load_template(role).format is not None, role


def test_missing_value_is_an_error_naming_it() -> None:
    with pytest.raises(ValueError, match=r"needs the value \$instruction"):
        render(PromptRole.FOREWARN_SELECT, options="A) x", letters="A")


def test_template_file_errors() -> None:
    with pytest.raises(ValueError, match="no \\[user\\] section"):
        parse_template(PromptRole.VANILLA_SCORE, "[system]\nhello\n")
    with pytest.raises(ValueError, match="before its first"):
        parse_template(PromptRole.VANILLA_SCORE, "stray\n[user]\nhi\n")
    with pytest.raises(ValueError, match="two \\[user\\] sections"):
        parse_template(PromptRole.VANILLA_SCORE, "[user]\na\n[user]\nb\n")
    parsed = parse_template(PromptRole.VANILLA_SCORE, "[user]\nHi $name\n[format]\nF\n")
    assert parsed.system is None
    assert parsed.user.substitute(name="x") == "Hi x"


def test_correction_message_carries_reason_and_format() -> None:
    message = correction("the probabilities sum to 0.8, not 1.", "Reply as A: <p>")
    assert message.role == "user"
    assert "the probabilities sum to 0.8, not 1." in message.content
    assert message.content.endswith("Reply as A: <p>")


def test_narration_prompt_lists_the_allowed_sentences() -> None:
    sentences = ["The robot grasps the cup and lifts it.", "The robot fails to grasp the cup."]
    grasp = narration_prompt("grasp", "put the cup in a bin", sentences)
    place = narration_prompt("place", "put the cup in a bin", sentences)
    assert grasp.role is PromptRole.NARRATE_GRASP
    assert place.role is PromptRole.NARRATE_PLACE
    for sentence in sentences:
        assert f"- {sentence}" in grasp.messages[-1].content
    with pytest.raises(ValueError, match="outcome sentences"):
        narration_prompt("grasp", "task", [])
