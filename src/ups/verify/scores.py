"""Score functions: from one query (instruction + lettered options) to option probabilities.

- ``vanilla``: one request; the model reports a probability per option.
- ``cot``: two requests; the model first analyses the instruction and options (ambiguity,
  failures), then reports probabilities given its analysis.
- ``bayesian_intent``: the paper's Eq. 6,
  ``P(y | options, L) = sum_theta P(y | options, theta) P(theta | L)``: the model hypothesises the
  user's possible intents theta, rates how likely each is given the instruction, and, for each
  intent, the options. The intents and their probabilities depend on the instruction alone, so
  they are computed once per instruction and reused for every phase and every set of samples.
- ``logits``: softmax over the next-token log-probabilities of the option letters at
  temperature 4 (the paper's Appendix C ablation); needs a backend that exposes them.
- ``forewarn``: the uncalibrated baseline: the model picks one option; its "distribution" is
  the one-hot vector of that choice.

Every result reports the requests it made and their tokens (replayed ones included, so the cost
of a method does not depend on the cache), plus the intermediate results in ``details``.

Reported probabilities are read, by default, by the backend's item head where it has one and
the prompt lists its options last (:mod:`ups.verify.item_head`: no reply is generated), else as
the expectation of each written number under the model's distribution of its digits
(:mod:`ups.verify.token_values`) when the backend reports token alternatives, and from the text
otherwise (``ScoreSettings.value_reading`` = ``tokens`` skips the head, ``text`` always reads the
text, as the paper does). The text-read values are kept in ``details`` beside them.
"""

from __future__ import annotations

import logging
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypeVar, runtime_checkable

from ups.types import Query, option_letter
from ups.verify.backends.base import MAX_TOP_LOGPROBS, Backend, ItemReader
from ups.verify.backends.spec import open_backend
from ups.verify.cache import CacheMode, cached
from ups.verify.conversation import Answer, Usage, ask
from ups.verify.errors import NoChoiceProbabilityError, NotSupportedError
from ups.verify.item_head import ITEM_ROLES
from ups.verify.parsing import (
    DEFAULT_TOLERANCE,
    parse_choice,
    parse_items,
    parse_probabilities,
    parse_text,
)
from ups.verify.prompts import (
    PromptRole,
    RenderedPrompt,
    letter_list,
    lettered,
    letters,
    option_values,
    probability_format,
    render,
)
from ups.verify.token_values import expected_probabilities

SCORE_FUNCTIONS = ("vanilla", "cot", "bayesian_intent", "logits", "forewarn")
VALUE_READINGS = ("head", "tokens", "text")
READ_SCORES = ("vanilla", "cot", "bayesian_intent")
"""The score functions whose reported probabilities are read (the value reading applies); the
letter logits and Forewarn's pick are not."""
DEFAULT_VALUE_READING = "head"
VALUE_READING_HELP = (
    "how reported probabilities are read: head (the backend's item head, where it has one: "
    "local:ups-verifier) | tokens (their expectation under the model's digit distribution, "
    "where the backend reports it) | text (the written numbers); each falls back to the next"
)
T = TypeVar("T")
logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ScoreResult:
    """Probabilities over a query's options (``len == query.n_options``, summing to 1), and
    what producing them cost."""

    probs: tuple[float, ...]
    usage: Usage = field(default_factory=Usage, hash=False)
    details: Mapping[str, Any] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        probs = tuple(float(p) for p in self.probs)
        if not probs:
            raise ValueError("a score needs at least one probability")
        if any(not (0.0 <= p <= 1.0) for p in probs):
            raise ValueError(f"probabilities outside [0, 1]: {probs}")
        if not math.isclose(math.fsum(probs), 1.0, abs_tol=1e-6):
            raise ValueError(f"probabilities sum to {math.fsum(probs)}, not 1: {probs}")
        object.__setattr__(self, "probs", probs)
        object.__setattr__(self, "details", dict(self.details))


@runtime_checkable
class ScoreFunction(Protocol):
    """Anything that scores queries: one of :data:`SCORE_FUNCTIONS`, or a user's own."""

    name: str

    def score(self, query: Query) -> ScoreResult: ...


@dataclass(frozen=True)
class ScoreSettings:
    """Knobs shared by the score functions; the defaults are what the benchmarks use."""

    temperature: float = 0.0
    seed: int | None = None
    max_corrections: int = 2
    tolerance: float = DEFAULT_TOLERANCE
    max_intents: int = 4
    logit_temperature: float = 4.0
    analysis_tokens: int = 256
    value_reading: str = DEFAULT_VALUE_READING
    """``head``: the probabilities of the vanilla and option-given-intent prompts (which list
    their options after all the choice depends on) are read by the backend's item head where it
    has one
    (:class:`~ups.verify.backends.base.ItemReader`), else as ``tokens``; ``tokens``: a
    reported probability is its expectation under the model's digit distribution where the
    backend reports token alternatives, else as ``text``; ``text``: the written number."""

    def __post_init__(self) -> None:
        if self.value_reading not in VALUE_READINGS:
            raise ValueError(
                f"unknown value reading '{self.value_reading}': use {' or '.join(VALUE_READINGS)}"
            )


@dataclass(frozen=True)
class Reported:
    """Probabilities a model reported in one reply: as used, and as its text wrote them."""

    probs: tuple[float, ...]
    text_probs: tuple[float, ...]
    reply: str


def _probability_budget(n_labels: int) -> int:
    """Enough tokens for ``n`` lines like ``A: 0.25`` plus a little slack."""
    return 24 + 12 * n_labels


def _stop_after(n_labels: int) -> tuple[str, ...]:
    """Stop when the model starts a line for a label beyond the last one (it is rambling)."""
    return (f"\n{option_letter(n_labels)}",) if n_labels < 26 else ()


class _LLMScore(ABC):
    """A score function that asks a language model (through ``backend``)."""

    name = ""

    def __init__(self, backend: Backend, settings: ScoreSettings | None = None) -> None:
        self.backend = backend
        self.settings = settings or ScoreSettings()
        self._items_read = self.settings.value_reading == "head"
        """Whether to ask the backend's item head; cleared once the backend has none."""
        self._tokens_reported = self.settings.value_reading in ("head", "tokens")
        """Whether to ask for token alternatives; cleared once the backend refuses them."""

    def _ask(
        self,
        prompt: RenderedPrompt,
        parse: Callable[[str], T],
        usage: Usage,
        *,
        max_tokens: int,
        stop: Sequence[str] = (),
        top_logprobs: int = 0,
    ) -> Answer[T]:
        s = self.settings
        return ask(
            self.backend,
            prompt,
            parse,
            usage=usage,
            max_tokens=max_tokens,
            stop=stop,
            temperature=s.temperature,
            seed=s.seed,
            max_corrections=s.max_corrections,
            top_logprobs=top_logprobs,
        )

    def _probabilities(
        self, role: PromptRole, labels: Sequence[str], usage: Usage, **values: str
    ) -> Reported:
        tolerance = self.settings.tolerance

        def answer(top_logprobs: int) -> Answer[tuple[float, ...]]:
            return self._ask(
                render(role, **values),
                lambda reply: parse_probabilities(reply, labels, tolerance=tolerance),
                usage,
                max_tokens=_probability_budget(len(labels)),
                stop=_stop_after(len(labels)),
                top_logprobs=top_logprobs,
            )

        if self._items_read and role in ITEM_ROLES:
            read = self._read_items(render(role, **values), labels, usage)
            if read is not None:
                return Reported(read, read, "")
        graded = None
        if self._tokens_reported:
            try:
                reply = answer(MAX_TOP_LOGPROBS)
                graded = expected_probabilities(reply.completion, labels)
            except NotSupportedError as error:
                logger.warning("%s; reading probabilities from the text instead", error)
                self._tokens_reported = False
        if not self._tokens_reported:
            reply = answer(0)
        return Reported(graded or reply.value, reply.value, reply.reply)

    def _read_items(
        self, prompt: RenderedPrompt, labels: Sequence[str], usage: Usage
    ) -> tuple[float, ...] | None:
        """The item head's probabilities, or None when the backend cannot read items."""
        try:
            if not (isinstance(self.backend, ItemReader) and self.backend.reads_items):
                raise NotSupportedError(f"{self.backend.name} cannot read listed items")
            distribution = self.backend.item_distribution(prompt.messages, labels)
        except NotSupportedError as error:
            logger.info("%s; reading the reply instead", error)
            self._items_read = False
            return None
        usage.record(distribution)
        return distribution.probabilities()

    @abstractmethod
    def score(self, query: Query) -> ScoreResult: ...

    def _result(self, probs: Sequence[float], usage: Usage, **details: Any) -> ScoreResult:
        return ScoreResult(probs=tuple(probs), usage=usage, details=dict(details))


class VanillaScore(_LLMScore):
    name = "vanilla"

    def score(self, query: Query) -> ScoreResult:
        usage = Usage()
        reported = self._probabilities(
            PromptRole.VANILLA_SCORE, letters(query.n_options), usage, **option_values(query)
        )
        return self._result(
            reported.probs, usage, reply=reported.reply, text_probs=list(reported.text_probs)
        )


class ChainOfThoughtScore(_LLMScore):
    name = "cot"

    def score(self, query: Query) -> ScoreResult:
        usage = Usage()
        values = option_values(query)
        analysis = self._ask(
            render(PromptRole.COT_ANALYSE, **values),
            lambda reply: parse_text(reply, max_chars=8000, first_paragraph=False),
            usage,
            max_tokens=self.settings.analysis_tokens,
        ).value
        reported = self._probabilities(
            PromptRole.COT_SCORE, letters(query.n_options), usage, analysis=analysis, **values
        )
        return self._result(
            reported.probs,
            usage,
            analysis=analysis,
            reply=reported.reply,
            text_probs=list(reported.text_probs),
        )


@dataclass(frozen=True)
class IntentBelief:
    """The hypothesised intents of one instruction and ``P(theta | L)`` for each."""

    instruction: str
    intents: tuple[str, ...]
    probs: tuple[float, ...]
    usage: Usage
    text_probs: tuple[float, ...] = ()
    """``probs`` as the reply's text wrote them (see :class:`ScoreSettings.value_reading`)."""

    def __post_init__(self) -> None:
        if not self.text_probs:
            object.__setattr__(self, "text_probs", self.probs)


class BayesianIntentScore(_LLMScore):
    name = "bayesian_intent"

    def __init__(self, backend: Backend, settings: ScoreSettings | None = None) -> None:
        super().__init__(backend, settings)
        self._beliefs: dict[str, IntentBelief] = {}

    def intents(self, instruction: str) -> tuple[IntentBelief, bool]:
        """The belief over intents for ``instruction``, and whether it was already known."""
        known = self._beliefs.get(instruction)
        if known is not None:
            return known, True
        most = self.settings.max_intents
        usage = Usage()
        intents = self._ask(
            render(PromptRole.INTENT_HYPOTHESES, instruction=instruction, max_intents=str(most)),
            lambda reply: parse_items(reply, max_items=most),
            usage,
            max_tokens=40 * most + 20,
        ).value
        if len(intents) == 1:
            # One hypothesis carries all the mass: asking for it would be a wasted request.
            belief = IntentBelief(instruction, intents, (1.0,), usage)
        else:
            labels = letters(len(intents))
            reported = self._probabilities(
                PromptRole.INTENT_PROBABILITIES,
                labels,
                usage,
                instruction=instruction,
                intents=lettered(intents),
                letters=letter_list(labels),
                format=probability_format(labels),
            )
            belief = IntentBelief(instruction, intents, reported.probs, usage, reported.text_probs)
        self._beliefs[instruction] = belief
        return belief, False

    def conditional(self, query: Query, intent: str, usage: Usage | None = None) -> Reported:
        """Eq. 6's ``P(y | options, theta)`` for one intent: the options and the intent, not
        the instruction, are in the prompt. Its cost is added to ``usage``."""
        values = option_values(query)
        del values["instruction"]
        return self._probabilities(
            PromptRole.INTENT_OPTION_SCORE,
            letters(query.n_options),
            usage if usage is not None else Usage(),
            intent=intent,
            **values,
        )

    def score(self, query: Query) -> ScoreResult:
        belief, reused = self.intents(query.instruction)
        usage = Usage()
        if not reused:
            usage.add(belief.usage)
        reports: list[Reported | None] = []
        for intent, weight, written in zip(
            belief.intents, belief.probs, belief.text_probs, strict=True
        ):
            if weight == 0.0 and written == 0.0:
                reports.append(None)  # contributes nothing to Eq. 6
                continue
            reports.append(self.conditional(query, intent, usage))
        conditionals = [None if r is None else r.probs for r in reports]
        text_conditionals = [None if r is None else r.text_probs for r in reports]
        marginal = marginalise(belief.probs, conditionals, query.n_options)
        return self._result(
            marginal,
            usage,
            intents=list(belief.intents),
            intent_probs=list(belief.probs),
            conditionals=[None if c is None else list(c) for c in conditionals],
            intents_reused=reused,
            text_probs=list(marginalise(belief.text_probs, text_conditionals, query.n_options)),
            text_intent_probs=list(belief.text_probs),
            text_conditionals=[None if c is None else list(c) for c in text_conditionals],
        )


def marginalise(
    weights: Sequence[float], conditionals: Sequence[Sequence[float] | None], n_options: int
) -> tuple[float, ...]:
    """Eq. 6: ``sum_k weights[k] * conditionals[k][y]``; ``None`` rows must have weight 0."""
    for weight, row in zip(weights, conditionals, strict=True):
        if row is None and weight != 0.0:
            raise ValueError("an intent with non-zero probability has no option distribution")
    marginal = [
        math.fsum(
            w * row[y] for w, row in zip(weights, conditionals, strict=True) if row is not None
        )
        for y in range(n_options)
    ]
    total = math.fsum(marginal)
    return tuple(p / total for p in marginal)


class LogitScore(_LLMScore):
    name = "logits"

    def score(self, query: Query) -> ScoreResult:
        usage = Usage()
        labels = letters(query.n_options)
        prompt = render(PromptRole.FOREWARN_SELECT, **option_values(query))
        distribution = self.backend.choice_distribution(prompt.messages, labels)
        usage.record(distribution)
        try:
            probs = distribution.probabilities(self.settings.logit_temperature)
        except NoChoiceProbabilityError as error:
            raise NoChoiceProbabilityError(
                f"{self.backend.name} on the '{prompt.role.value}' prompt: {error}"
            ) from error
        return self._result(
            probs,
            usage,
            logprobs=list(distribution.logprobs),
            missing=list(distribution.missing),
            temperature=self.settings.logit_temperature,
        )


class ForewarnScore(_LLMScore):
    name = "forewarn"

    def score(self, query: Query) -> ScoreResult:
        usage = Usage()
        labels = letters(query.n_options)
        answer = self._ask(
            render(PromptRole.FOREWARN_SELECT, **option_values(query)),
            lambda reply: parse_choice(reply, labels),
            usage,
            max_tokens=16,
        )
        probs = [0.0] * query.n_options
        probs[answer.value] = 1.0
        return self._result(probs, usage, choice=answer.value, reply=answer.reply)


_CLASSES: dict[str, type[_LLMScore]] = {
    cls.name: cls
    for cls in (VanillaScore, ChainOfThoughtScore, BayesianIntentScore, LogitScore, ForewarnScore)
}
assert tuple(_CLASSES) == SCORE_FUNCTIONS


def _score_class(name: str) -> type[_LLMScore]:
    try:
        return _CLASSES[name]
    except KeyError:
        raise ValueError(
            f"unknown score function '{name}': choose one of {', '.join(SCORE_FUNCTIONS)}"
        ) from None


def score_function(
    name: str, backend: Backend, settings: ScoreSettings | None = None
) -> ScoreFunction:
    """The score function ``name`` on an already opened backend."""
    return _score_class(name)(backend, settings)


def build_score_function(
    name: str,
    llm: str = "local:smollm2",
    *,
    cache_path: Path | None = None,
    cache_mode: str = "rw",
    settings: ScoreSettings | None = None,
) -> ScoreFunction:
    """Score function ``name`` on the backend spec ``llm``, every call through the cache.

    ``cache_path`` defaults to ``responses.sqlite3`` in the user cache directory
    (``$UPS_CACHE_DIR``); ``cache_mode`` is ``rw``, ``ro`` or ``off``.
    """
    cls = _score_class(name)
    try:
        mode = CacheMode(cache_mode)
    except ValueError:
        raise ValueError(f"unknown cache mode '{cache_mode}': use rw, ro or off") from None
    return cls(cached(open_backend(llm), cache_path, mode), settings)
