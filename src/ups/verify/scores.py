"""Score functions: from one query (instruction + lettered options) to option probabilities.

- ``vanilla``: one request; the model reports a probability per option.
- ``cot``: two requests; the model first analyses the instruction and options (ambiguity,
  failures), then reports probabilities given its analysis.
- ``bayesian_intent``: the paper's Eq. 6,
  ``P(y | options, L) = sum_theta P(y | options, theta) P(theta | L)``: the model hypothesises the
  user's possible intents theta, rates how likely each is given the instruction, and, for each
  intent, the options. The intents and their probabilities depend on the instruction alone, so
  they are computed once per instruction and reused for every phase and every set of samples.
  Where the backend can enumerate its replies (local models), ``P(theta | L)`` is by default
  read from the model's own probabilities of its hypothesis lists rather than asked for
  (``ScoreSettings.intent_reading``): one greedy list commits to one reading of an ambiguous
  request, and a second prompt asked to rate two listed intents answers near one half whatever
  the instruction says, where the branches of the list keep what the model weighed.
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
from ups.verify.backends.base import (
    MAX_TOP_LOGPROBS,
    Backend,
    IntentReader,
    ItemReader,
    ReplyBrancher,
    ReplyBranches,
)
from ups.verify.backends.spec import open_backend
from ups.verify.cache import CacheMode, cached
from ups.verify.conversation import Answer, Usage, ask
from ups.verify.errors import NoChoiceProbabilityError, NotSupportedError, ReplyParseError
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
INTENT_READINGS = ("head", "branches", "reply")
DEFAULT_INTENT_READING = "head"
INTENT_READING_HELP = (
    "how the Bayesian chain reads P(intent | instruction): head (the intents of the branches, "
    "weighed by the backend's intent head, read from its states of the instruction and of each "
    "intent: local:ups-verifier) | branches (the model's own probabilities of its hypothesis "
    "lists, the greedy one and its likeliest deviations, where the backend can enumerate them: "
    "local models) | reply (the paper's second prompt, which asks for a probability per "
    "hypothesised intent); head falls back to branches, branches to reply"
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
    intent_reading: str = DEFAULT_INTENT_READING
    """``head``: the intents of the model's hypothesis lists (as ``branches`` finds them), and
    ``P(theta | L)`` of the intent-probability prompt read by the backend's intent head
    (:class:`~ups.verify.backends.base.IntentReader`) where it has one, else as ``branches``;
    ``branches``: ``P(theta | L)`` is the mass the model gives each intent over its
    hypothesis lists (:class:`~ups.verify.backends.base.ReplyBrancher`; each list spreads its
    probability evenly over its intents), else as ``reply``; ``reply``: the paper's
    intent-probability prompt after one greedy list."""
    branch_probability: float = 0.05
    """A token at least this likely, where greedy decoding chose another, starts a branch."""
    max_branches: int = 4

    def __post_init__(self) -> None:
        if self.value_reading not in VALUE_READINGS:
            raise ValueError(
                f"unknown value reading '{self.value_reading}': use {' or '.join(VALUE_READINGS)}"
            )
        if self.intent_reading not in INTENT_READINGS:
            raise ValueError(
                f"unknown intent reading '{self.intent_reading}': use "
                f"{' or '.join(INTENT_READINGS)}"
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


def _hypotheses_budget(max_intents: int) -> int:
    """Enough tokens for a numbered list of ``max_intents`` one-sentence intents."""
    return 40 * max_intents + 20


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


def _intent_values(instruction: str, intents: Sequence[str]) -> dict[str, str]:
    """The intent-probability prompt's placeholders: the intents lettered A, B, ..."""
    labels = letters(len(intents))
    return {
        "instruction": instruction,
        "intents": lettered(intents),
        "letters": letter_list(labels),
        "format": probability_format(labels),
    }


class BayesianIntentScore(_LLMScore):
    name = "bayesian_intent"

    def __init__(self, backend: Backend, settings: ScoreSettings | None = None) -> None:
        super().__init__(backend, settings)
        self._beliefs: dict[str, IntentBelief] = {}
        self._branches_read = self.settings.intent_reading in ("head", "branches")
        """Whether to ask the backend for its reply branches; cleared once it cannot."""
        self._intents_read = self.settings.intent_reading == "head"
        """Whether to ask the backend's intent head; cleared once the backend has none."""

    def intents(self, instruction: str) -> tuple[IntentBelief, bool]:
        """The belief over intents for ``instruction``, and whether it was already known."""
        known = self._beliefs.get(instruction)
        if known is not None:
            return known, True
        most = self.settings.max_intents
        usage = Usage()
        prompt = render(
            PromptRole.INTENT_HYPOTHESES, instruction=instruction, max_intents=str(most)
        )
        belief = self._branched_belief(instruction, prompt, usage) if self._branches_read else None
        if belief is not None and len(belief.intents) > 1:
            read = self._read_intents(instruction, belief.intents, usage)
            if read is not None:
                belief = IntentBelief(instruction, belief.intents, read, usage)
        if belief is None:
            belief = self._replied_belief(instruction, prompt, usage)
        self._beliefs[instruction] = belief
        return belief, False

    def _read_intents(
        self, instruction: str, intents: Sequence[str], usage: Usage
    ) -> tuple[float, ...] | None:
        """The intent head's ``P(theta | L)`` on the intent-probability prompt, or None when
        it is not asked for or the backend has none."""
        if not self._intents_read:
            return None
        labels = letters(len(intents))
        prompt = render(PromptRole.INTENT_PROBABILITIES, **_intent_values(instruction, intents))
        try:
            if not (isinstance(self.backend, IntentReader) and self.backend.reads_intents):
                raise NotSupportedError(f"{self.backend.name} cannot read listed intents")
            distribution = self.backend.intent_distribution(prompt.messages, instruction, labels)
        except NotSupportedError as error:
            logger.info("%s; reading the model's replies instead", error)
            self._intents_read = False
            return None
        usage.record(distribution)
        return distribution.probabilities()

    def _branched_belief(
        self, instruction: str, prompt: RenderedPrompt, usage: Usage
    ) -> IntentBelief | None:
        """``P(theta | L)`` from the model's probabilities of its hypothesis lists, or None
        when the backend cannot enumerate them or no branch is a list (the reply path, with
        its corrective follow-ups, then decides)."""
        s = self.settings
        try:
            if not (isinstance(self.backend, ReplyBrancher) and self.backend.branches_replies):
                raise NotSupportedError(f"{self.backend.name} cannot enumerate its replies")
            branches = self.backend.reply_branches(
                prompt.messages,
                max_tokens=_hypotheses_budget(s.max_intents),
                min_probability=s.branch_probability,
                max_branches=s.max_branches,
            )
        except NotSupportedError as error:
            logger.info("%s; asking for intent probabilities instead", error)
            self._branches_read = False
            return None
        usage.record(branches)
        intents, probs = intent_marginals(branches, s.max_intents)
        if not intents:
            return None
        return IntentBelief(instruction, intents, probs, usage)

    def _replied_belief(
        self, instruction: str, prompt: RenderedPrompt, usage: Usage
    ) -> IntentBelief:
        """The paper's reading: one hypothesis list, then a probability for each intent."""
        most = self.settings.max_intents
        intents = self._ask(
            prompt,
            lambda reply: parse_items(reply, max_items=most),
            usage,
            max_tokens=_hypotheses_budget(most),
        ).value
        read = self._read_intents(instruction, intents, usage) if len(intents) > 1 else None
        if len(intents) == 1:
            # One hypothesis carries all the mass: asking for it would be a wasted request.
            belief = IntentBelief(instruction, intents, (1.0,), usage)
        elif read is not None:
            belief = IntentBelief(instruction, intents, read, usage)
        else:
            labels = letters(len(intents))
            reported = self._probabilities(
                PromptRole.INTENT_PROBABILITIES,
                labels,
                usage,
                **_intent_values(instruction, intents),
            )
            belief = IntentBelief(instruction, intents, reported.probs, usage, reported.text_probs)
        return belief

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


def intent_marginals(
    branches: ReplyBranches, max_intents: int
) -> tuple[tuple[str, ...], tuple[float, ...]]:
    """Each intent's share of the probability of the hypothesis lists that name it.

    A list spreads its (renormalised) probability evenly over its distinct intents, so a
    model that lists both sides of an ambiguous request gives each one half, and one that
    commits to a side in 60% of its mass and to the other in 40% gives 0.6 / 0.4. Intents are
    matched up to case; replies that are not a list are left out. Empty when none is.
    """
    names: dict[str, str] = {}
    mass: dict[str, float] = {}
    parsed: list[tuple[tuple[str, ...], float]] = []
    for text, logprob in zip(branches.texts, branches.logprobs, strict=True):
        try:
            parsed.append((parse_items(text, max_items=max_intents), logprob))
        except ReplyParseError:
            continue
    if not parsed:
        return (), ()
    top = max(logprob for _, logprob in parsed)
    for items, logprob in parsed:
        weight = math.exp(logprob - top) / len(items)
        for item in items:
            key = item.casefold()
            names.setdefault(key, item)
            mass[key] = mass.get(key, 0.0) + weight
    total = math.fsum(mass.values())
    return tuple(names.values()), tuple(mass[key] / total for key in names)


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
