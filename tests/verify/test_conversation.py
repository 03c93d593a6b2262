"""Asking with corrective follow-ups: bounded retries, the reason sent back, a clear failure."""

from __future__ import annotations

from typing import Any

import pytest

from ups.verify.conversation import Usage, ask
from ups.verify.errors import ReplyParseError, VerifierReplyError
from ups.verify.prompts import PromptRole, render


def parse_number(reply: str) -> int:
    if not reply.strip().isdigit():
        raise ReplyParseError("it is not a whole number")
    return int(reply)


PROMPT = render(PromptRole.FOREWARN_SELECT, instruction="x", options="A) y", letters="A")


def test_corrects_then_succeeds(scripted: Any) -> None:
    backend = scripted(["maybe", "42"])
    usage = Usage()
    answer = ask(backend, PROMPT, parse_number, usage=usage, max_tokens=5)
    assert (answer.value, answer.reply, answer.corrections) == (42, "42", 1)
    assert usage.calls == 2
    assert usage.prompt_tokens == 2 * backend.prompt_tokens
    assert usage.completion_tokens == 2 * backend.completion_tokens
    follow_up = backend.requests[1]
    assert follow_up[: len(PROMPT.messages)] == PROMPT.messages
    assert follow_up[-2].role == "assistant" and follow_up[-2].content == "maybe"
    assert "it is not a whole number" in follow_up[-1].content
    assert PROMPT.format_reminder is not None
    assert PROMPT.format_reminder in follow_up[-1].content


def test_gives_up_after_the_bound_naming_role_model_and_reply(scripted: Any) -> None:
    backend = scripted(["no", "still no", "never"])
    usage = Usage()
    with pytest.raises(VerifierReplyError) as raised:
        ask(backend, PROMPT, parse_number, usage=usage, max_tokens=5, max_corrections=2)
    error = raised.value
    assert (error.role, error.model, error.reply, error.attempts) == (
        "forewarn_select",
        "fake:scripted",
        "never",
        3,
    )
    assert "forewarn_select" in str(error) and "'never'" in str(error)
    assert usage.calls == 3
    assert not backend.script  # exactly three requests were made


def test_zero_corrections_means_one_attempt(scripted: Any) -> None:
    backend = scripted(["no", "7"])
    with pytest.raises(VerifierReplyError):
        ask(backend, PROMPT, parse_number, usage=Usage(), max_tokens=5, max_corrections=0)
    assert backend.script == ["7"]
