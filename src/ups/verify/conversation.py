"""Asking a model for a structured reply, with bounded corrective follow-ups.

When a reply cannot be parsed, the model is told why (the parser's reason) and reminded of the
expected format, in the same conversation; after ``max_corrections`` such follow-ups the call
fails with :class:`~ups.verify.errors.VerifierReplyError`, which names the prompt role, the
model and the last reply. Every call is counted in a :class:`Usage`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any, Generic, TypeVar

from ups.verify.backends.base import (
    Backend,
    ChoiceDistribution,
    Completion,
    Message,
    ReplyBranches,
)
from ups.verify.errors import ReplyParseError, VerifierReplyError
from ups.verify.prompts import RenderedPrompt, correction

T = TypeVar("T")


@dataclass
class Usage:
    """What a computation cost: requests made (replayed ones included) and their tokens."""

    calls: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    cache_hits: int = 0

    def record(self, result: Completion | ChoiceDistribution | ReplyBranches) -> None:
        self.calls += 1
        self.prompt_tokens += result.prompt_tokens
        self.completion_tokens += result.completion_tokens
        self.cache_hits += int(result.cached)

    def add(self, other: Usage) -> None:
        self.calls += other.calls
        self.prompt_tokens += other.prompt_tokens
        self.completion_tokens += other.completion_tokens
        self.cache_hits += other.cache_hits

    def to_dict(self) -> dict[str, int]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Usage:
        return cls(**{f.name: int(data.get(f.name, 0)) for f in fields(cls)})


@dataclass(frozen=True)
class Answer(Generic[T]):
    """A parsed reply, the completion it came from, and how many corrections it took."""

    value: T
    completion: Completion
    corrections: int

    @property
    def reply(self) -> str:
        return self.completion.text


def ask(
    backend: Backend,
    prompt: RenderedPrompt,
    parse: Callable[[str], T],
    *,
    usage: Usage,
    max_tokens: int,
    stop: Sequence[str] = (),
    temperature: float = 0.0,
    seed: int | None = None,
    max_corrections: int = 2,
    top_logprobs: int = 0,
) -> Answer[T]:
    if max_corrections < 0:
        raise ValueError(f"max_corrections must be >= 0, got {max_corrections}")
    messages: list[Message] = list(prompt.messages)
    for attempt in range(max_corrections + 1):
        completion = backend.complete(
            messages,
            temperature=temperature,
            max_tokens=max_tokens,
            stop=stop,
            seed=seed,
            top_logprobs=top_logprobs,
        )
        usage.record(completion)
        try:
            return Answer(parse(completion.text), completion, attempt)
        except ReplyParseError as error:
            reason = error.reason
        messages += [
            Message("assistant", completion.text),
            correction(reason, prompt.format_reminder),
        ]
    raise VerifierReplyError(
        prompt.role.value, backend.name, completion.text, reason, max_corrections + 1
    )
