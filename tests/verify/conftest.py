"""Shared fixtures of the verifier tests.

The local model is loaded once per test session (the converted safetensors copy lives in the
user cache directory, so only the very first run on a machine pays the ~20 s conversion); the
OpenAI-compatible server over it is started once too. ``FakeScriptedBackend`` replays scripted
replies so that score arithmetic can be checked against hand-computed values.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import pytest

from ups.verify.backends.base import (
    ChoiceDistribution,
    Completion,
    Message,
    Prompt,
    ReplyBranches,
)
from ups.verify.backends.local import LocalBackend, LocalModel
from ups.verify.server import OpenAICompatibleServer


@dataclass
class FakeScriptedBackend:
    """Replies from a script, in order; records every request it receives.

    A script entry is a reply (a string, or a whole :class:`Completion` to script token
    alternatives) or a function of the request messages returning one (so a test can assert on
    the prompt it answers). Running out of script fails the test. ``top_logprobs`` of each
    request is recorded in ``top_logprobs_asked``.
    """

    script: list[str | Completion | Callable[[Sequence[Message]], str | Completion]]
    logprobs: dict[str, float] = field(default_factory=dict)
    name: str = "fake:scripted"
    model: str = "scripted"
    requests: list[tuple[Message, ...]] = field(default_factory=list)
    top_logprobs_asked: list[int] = field(default_factory=list)
    prompt_tokens: int = 10
    completion_tokens: int = 3

    @staticmethod
    def user_text(messages: Sequence[Message]) -> str:
        """The last user message of a request."""
        return next(m.content for m in reversed(messages) if m.role == "user")

    @staticmethod
    def intent_of(messages: Sequence[Message]) -> str:
        """The intent an ``intent_option_score`` request is conditioned on."""
        match = re.search(r"The user's goal is: (.+)", FakeScriptedBackend.user_text(messages))
        assert match is not None, "not an intent-conditioned prompt"
        return match.group(1).strip()

    def complete(
        self,
        prompt: Prompt,
        *,
        temperature: float = 0.0,
        max_tokens: int = 256,
        stop: Sequence[str] = (),
        seed: int | None = None,
        top_logprobs: int = 0,
    ) -> Completion:
        assert not isinstance(prompt, str), "score functions send chat prompts"
        self.requests.append(tuple(prompt))
        self.top_logprobs_asked.append(top_logprobs)
        if not self.script:
            raise AssertionError(f"unscripted request: {prompt[-1].content[:200]!r}")
        entry = self.script.pop(0)
        reply = entry(prompt) if callable(entry) else entry
        if isinstance(reply, Completion):
            return reply
        return Completion(reply, self.prompt_tokens, self.completion_tokens, "stop")

    def choice_distribution(self, prompt: Prompt, candidates: Sequence[str]) -> ChoiceDistribution:
        assert not isinstance(prompt, str)
        self.requests.append(tuple(prompt))
        return ChoiceDistribution(
            tuple(candidates),
            tuple(self.logprobs.get(c) for c in candidates),
            prompt_tokens=self.prompt_tokens,
        )


@dataclass
class FakeItemReader(FakeScriptedBackend):
    """A scripted backend that also reads listed items: ``items(messages, labels)`` gives the
    log-probabilities (so a test can make them depend on the prompt); requests are recorded in
    ``item_requests``."""

    items: Callable[[Sequence[Message], Sequence[str]], Sequence[float]] | None = None
    item_requests: list[tuple[Message, ...]] = field(default_factory=list)
    reads_items: bool = True

    def item_distribution(self, prompt: Prompt, candidates: Sequence[str]) -> ChoiceDistribution:
        assert not isinstance(prompt, str) and self.items is not None
        self.item_requests.append(tuple(prompt))
        return ChoiceDistribution(
            tuple(candidates),
            tuple(self.items(prompt, candidates)),
            prompt_tokens=self.prompt_tokens,
        )


@dataclass
class FakeReplyBrancher(FakeItemReader):
    """A scripted item reader that also enumerates replies: ``branches(messages)`` gives the
    (text, log-probability) pairs; requests and their arguments are recorded in
    ``branch_requests``."""

    branches: Callable[[Sequence[Message]], Sequence[tuple[str, float]]] | None = None
    branch_requests: list[tuple[tuple[Message, ...], int, float, int]] = field(default_factory=list)
    branches_replies: bool = True

    def reply_branches(
        self, prompt: Prompt, *, max_tokens: int, min_probability: float, max_branches: int
    ) -> ReplyBranches:
        assert not isinstance(prompt, str) and self.branches is not None
        self.branch_requests.append((tuple(prompt), max_tokens, min_probability, max_branches))
        pairs = list(self.branches(prompt))
        return ReplyBranches(
            tuple(t for t, _ in pairs),
            tuple(lp for _, lp in pairs),
            prompt_tokens=self.prompt_tokens,
            completion_tokens=self.completion_tokens,
        )


@dataclass
class FakeIntentReader(FakeReplyBrancher):
    """A scripted reply brancher that also reads listed intents: ``intents(messages,
    instruction, labels)`` gives the log-probabilities; requests are recorded in
    ``intent_requests``."""

    intents: Callable[[Sequence[Message], str, Sequence[str]], Sequence[float]] | None = None
    intent_requests: list[tuple[tuple[Message, ...], str]] = field(default_factory=list)
    reads_intents: bool = True

    def intent_distribution(
        self, prompt: Prompt, instruction: str, candidates: Sequence[str]
    ) -> ChoiceDistribution:
        assert not isinstance(prompt, str) and self.intents is not None
        self.intent_requests.append((tuple(prompt), instruction))
        return ChoiceDistribution(
            tuple(candidates),
            tuple(self.intents(prompt, instruction, candidates)),
            prompt_tokens=self.prompt_tokens,
        )


@pytest.fixture
def scripted() -> type[FakeScriptedBackend]:
    return FakeScriptedBackend


@pytest.fixture
def item_reader() -> type[FakeItemReader]:
    return FakeItemReader


@pytest.fixture
def reply_brancher() -> type[FakeReplyBrancher]:
    return FakeReplyBrancher


@pytest.fixture
def intent_reader() -> type[FakeIntentReader]:
    return FakeIntentReader


@pytest.fixture(scope="session")
def local_model() -> LocalModel:
    return LocalBackend.open("smollm2").local_model


@pytest.fixture(scope="session")
def local_backend(local_model: LocalModel) -> LocalBackend:
    return LocalBackend(local_model)


@pytest.fixture(scope="session")
def llm_server(local_model: LocalModel) -> Iterator[OpenAICompatibleServer]:
    with OpenAICompatibleServer(local_model, port=0) as server:
        yield server
