"""What every language-model backend offers: text completion and next-token choice scoring.

A prompt is either plain text (sent as is, for completion-style models and servers) or a chat:
a sequence of :class:`Message`. Backends differ in what they can return: all generate text,
only some expose next-token log-probabilities; those that cannot raise
:class:`~ups.verify.errors.NotSupportedError` from :meth:`Backend.choice_distribution`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol, runtime_checkable

from ups.verify.errors import NoChoiceProbabilityError

Role = Literal["system", "user", "assistant"]
ROLES: tuple[Role, ...] = ("system", "user", "assistant")


@dataclass(frozen=True)
class Message:
    """One chat turn."""

    role: Role
    content: str

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise ValueError(f"message role must be one of {ROLES}, got {self.role!r}")

    def to_dict(self) -> dict[str, str]:
        return {"role": self.role, "content": self.content}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Message:
        role = str(data["role"])
        if role not in ROLES:
            raise ValueError(f"message role must be one of {ROLES}, got {role!r}")
        return cls(role, str(data["content"]))


Prompt = str | Sequence[Message]
"""Plain text for a raw completion, or a chat conversation."""


def prompt_to_json(prompt: Prompt) -> str | list[dict[str, str]]:
    """JSON form of a prompt (used by cache keys and the HTTP server)."""
    if isinstance(prompt, str):
        return prompt
    return [message.to_dict() for message in prompt]


def prompt_from_json(data: Any) -> Prompt:
    if isinstance(data, str):
        return data
    return tuple(Message.from_dict(item) for item in data)


MAX_TOP_LOGPROBS = 20
"""The most alternatives per generated token a caller may ask for (the OpenAI API's limit)."""


@dataclass(frozen=True)
class GeneratedToken:
    """One generated token, its log-probability, and the most likely alternatives at its
    position (the token itself among them), as OpenAI-compatible APIs report them."""

    text: str
    logprob: float
    top: tuple[tuple[str, float], ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {"text": self.text, "logprob": self.logprob, "top": [list(t) for t in self.top]}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> GeneratedToken:
        top = tuple((str(text), float(logprob)) for text, logprob in data.get("top", ()))
        return cls(str(data["text"]), float(data["logprob"]), top)


@dataclass(frozen=True)
class Completion:
    """A generated reply and what it cost.

    ``cached`` is true when the reply was replayed from the response cache rather than
    generated now; token counts are those of the original generation either way, so that the
    cost of a method does not depend on the state of the cache. ``tokens`` is filled only when
    the caller asked for ``top_logprobs`` and the backend reports them; their texts spell
    ``text`` (up to a stop sequence cut from its end).
    """

    text: str
    prompt_tokens: int
    completion_tokens: int
    finish_reason: str | None = None
    cached: bool = False
    tokens: tuple[GeneratedToken, ...] = ()


@dataclass(frozen=True)
class ChoiceDistribution:
    """Next-token log-probabilities of a few single-token candidates (e.g. option letters).

    ``logprobs[i]`` is the log-probability, under the model's full vocabulary, that the reply
    starts with candidate ``i`` (token variants such as ``"A"`` and ``" A"`` combined). It is
    ``None`` when the backend only reports its top tokens and the candidate was not among them:
    its probability is then below the smallest reported one, and is counted as zero.
    """

    candidates: tuple[str, ...]
    logprobs: tuple[float | None, ...]
    prompt_tokens: int
    completion_tokens: int = 0
    cached: bool = False

    def __post_init__(self) -> None:
        if len(self.candidates) != len(self.logprobs):
            raise ValueError(
                f"{len(self.candidates)} candidates but {len(self.logprobs)} log-probabilities"
            )
        for candidate, logprob in zip(self.candidates, self.logprobs, strict=True):
            if logprob is not None and not (math.isfinite(logprob) or logprob == -math.inf):
                raise ValueError(f"log-probability of {candidate!r} is not a number: {logprob}")
            if logprob is not None and logprob > 1e-6:
                raise ValueError(f"log-probability of {candidate!r} is positive: {logprob}")

    @property
    def missing(self) -> tuple[str, ...]:
        """Candidates the backend did not report (outside its top tokens)."""
        return tuple(c for c, lp in zip(self.candidates, self.logprobs, strict=True) if lp is None)

    def probabilities(self, temperature: float = 1.0) -> tuple[float, ...]:
        """Softmax over the candidates of ``logprob / temperature``.

        Log-probabilities equal logits up to one shared constant, so this is the softmax of the
        candidates' logits at ``temperature`` (the paper's Appendix C uses 4). Raises
        :class:`~ups.verify.errors.NoChoiceProbabilityError` (a verifier error, which benchmarks
        record as an unscorable episode and the steering loop answers by asking for help) when
        no candidate has a probability at all.
        """
        if not temperature > 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        known = [lp for lp in self.logprobs if lp is not None and lp != -math.inf]
        if not known:
            raise NoChoiceProbabilityError(
                f"none of the candidates {list(self.candidates)} has a non-zero probability "
                "among the tokens the backend reported"
            )
        top = max(known) / temperature
        weights = [
            0.0 if lp is None or lp == -math.inf else math.exp(lp / temperature - top)
            for lp in self.logprobs
        ]
        total = math.fsum(weights)
        return tuple(w / total for w in weights)


@runtime_checkable
class Backend(Protocol):
    """A language model behind one interface; see the module docstring."""

    @property
    def name(self) -> str:
        """The spec that opens this backend again (e.g. ``local:smollm2``); part of cache keys."""
        ...

    @property
    def model(self) -> str:
        """The model's own name, for messages and reports."""
        ...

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
        """Generate a reply; ``temperature == 0`` is greedy decoding.

        ``top_logprobs > 0`` asks for each generated token's ``top_logprobs`` most likely
        alternatives (:attr:`Completion.tokens`). A backend whose model does not report them
        returns none; one whose server refuses the request raises
        :class:`~ups.verify.errors.NotSupportedError`.
        """
        ...

    def choice_distribution(self, prompt: Prompt, candidates: Sequence[str]) -> ChoiceDistribution:
        """Log-probabilities that the reply starts with each candidate."""
        ...


@runtime_checkable
class ItemReader(Protocol):
    """A backend that can also read which item of a lettered list (``A) ...`` lines) in the
    prompt's last message the model takes for the answer, from its hidden states rather than
    from a reply (see :mod:`ups.verify.item_head`); an optional capability."""

    @property
    def reads_items(self) -> bool:
        """Whether :meth:`item_distribution` can answer (known without asking, so that a
        replay from a read-only cache takes the same path as the run that recorded it)."""
        ...

    def item_distribution(self, prompt: Prompt, candidates: Sequence[str]) -> ChoiceDistribution:
        """Log-probabilities that each listed item is the answer; raises
        :class:`~ups.verify.errors.NotSupportedError` when :attr:`reads_items` is false."""
        ...


@runtime_checkable
class IntentReader(Protocol):
    """A backend that can also read how likely each intent listed in a prompt (``A) ...``
    lines of its last message) is given the instruction the prompt quotes, from its hidden
    states rather than from a reply (see :mod:`ups.verify.intent_head`); optional."""

    @property
    def reads_intents(self) -> bool:
        """Whether :meth:`intent_distribution` can answer (known without asking, as
        :attr:`ItemReader.reads_items`)."""
        ...

    def intent_distribution(
        self, prompt: Prompt, instruction: str, candidates: Sequence[str]
    ) -> ChoiceDistribution:
        """Log-probabilities of each listed intent; raises
        :class:`~ups.verify.errors.NotSupportedError` when :attr:`reads_intents` is false."""
        ...


@dataclass(frozen=True)
class ReplyBranches:
    """The greedy reply to a prompt and the replies that branch from it at its least certain
    tokens, each with its log-probability under the model (end of turn included).

    A truncated enumeration of the model's distribution over whole replies: where one
    sampled reply commits to one reading (one intent of an ambiguous instruction, say), the
    branches show which others the model gave weight to, and how much.
    """

    texts: tuple[str, ...]
    logprobs: tuple[float, ...]
    prompt_tokens: int
    completion_tokens: int
    cached: bool = False

    def __post_init__(self) -> None:
        if not self.texts or len(self.texts) != len(self.logprobs):
            raise ValueError(
                f"{len(self.texts)} replies but {len(self.logprobs)} log-probabilities "
                "(at least one reply is needed)"
            )
        if len(set(self.texts)) != len(self.texts):
            raise ValueError("reply branches must be distinct texts")
        if any(not (math.isfinite(lp) and lp <= 1e-6) for lp in self.logprobs):
            raise ValueError(f"log-probabilities must be finite and <= 0, got {self.logprobs}")


@runtime_checkable
class ReplyBrancher(Protocol):
    """A backend that can enumerate its likeliest replies to a prompt with their
    probabilities (it needs the model's whole next-token distribution at every step, and
    forced continuations, which hosted APIs do not offer); an optional capability."""

    @property
    def branches_replies(self) -> bool:
        """Whether :meth:`reply_branches` can answer (known without asking, as
        :attr:`ItemReader.reads_items`)."""
        ...

    def reply_branches(
        self, prompt: Prompt, *, max_tokens: int, min_probability: float, max_branches: int
    ) -> ReplyBranches:
        """The greedy reply and up to ``max_branches`` others, each one token away from the
        greedy path at a step where that token had at least ``min_probability`` (then
        continued greedily); raises :class:`~ups.verify.errors.NotSupportedError` when
        :attr:`branches_replies` is false."""
        ...


def check_branching(max_tokens: int, min_probability: float, max_branches: int) -> None:
    """Validate :meth:`ReplyBrancher.reply_branches`' arguments, shared by every backend."""
    if max_tokens < 1:
        raise ValueError(f"max_tokens must be >= 1, got {max_tokens}")
    if not 0 < min_probability < 1:
        raise ValueError(f"min_probability must be in (0, 1), got {min_probability}")
    if max_branches < 0:
        raise ValueError(f"max_branches must be >= 0, got {max_branches}")


def check_sampling(
    temperature: float, max_tokens: int, stop: Sequence[str], top_logprobs: int = 0
) -> tuple[str, ...]:
    """Validate the sampling arguments every backend shares; returns ``stop`` as a tuple."""
    if not (temperature >= 0 and math.isfinite(temperature)):
        raise ValueError(f"temperature must be a finite number >= 0, got {temperature}")
    if max_tokens < 1:
        raise ValueError(f"max_tokens must be >= 1, got {max_tokens}")
    if not 0 <= top_logprobs <= MAX_TOP_LOGPROBS:
        raise ValueError(f"top_logprobs must be 0-{MAX_TOP_LOGPROBS}, got {top_logprobs}")
    stops = tuple(stop)
    if any(not s for s in stops):
        raise ValueError("stop sequences must be non-empty strings")
    return stops


def check_candidates(candidates: Sequence[str]) -> tuple[str, ...]:
    result = tuple(candidates)
    if not result:
        raise ValueError("choice_distribution needs at least one candidate")
    if any(not c.strip() or c != c.strip() for c in result):
        raise ValueError(f"candidates must be non-empty and unpadded, got {list(result)}")
    if len(set(result)) != len(result):
        raise ValueError(f"candidates must be distinct, got {list(result)}")
    return result


def truncate_at_stop(text: str, stop: Iterable[str]) -> tuple[str, bool]:
    """``text`` cut before the earliest stop sequence, and whether one was found."""
    cut = min((i for i in (text.find(s) for s in stop) if i >= 0), default=-1)
    if cut < 0:
        return text, False
    return text[:cut], True


def combine_token_logprobs(
    candidates: Sequence[str], token_logprobs: Iterable[tuple[str, float]]
) -> tuple[float | None, ...]:
    """Per candidate, log-sum-exp of the reported tokens that spell it (``"A"``, ``" A"``, ...).

    Used by the API backends on the top-k alternatives of the first generated token.
    """
    buckets: dict[str, list[float]] = {c: [] for c in candidates}
    for token, logprob in token_logprobs:
        stripped = token.strip()
        if stripped in buckets:
            buckets[stripped].append(float(logprob))
    return tuple(logsumexp(buckets[c]) if buckets[c] else None for c in candidates)


def logsumexp(values: Sequence[float]) -> float:
    top = max(values)
    if top == -math.inf:
        return -math.inf
    return top + math.log(math.fsum(math.exp(v - top) for v in values))
