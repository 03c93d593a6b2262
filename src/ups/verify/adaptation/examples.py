"""Training examples for every verifier prompt, from generated instructions.

Each example is the exact chat a backend receives for one prompt role (rendered from the
project's own templates, :func:`ups.verify.prompts.render`) and the reply the adapted model
should give. Replies are derived, never hand-labelled: the true options follow the annotator's
rule (:func:`ups.outcomes.true_option_set`: for each plausible intent its achieving options, or
"none of the above") applied to the options' outcome keys, so that

- a straightforward instruction puts the mass on its intended option;
- an ambiguous one spreads it over the plausible ones;
- an incapable case (the intended outcome is not among the options) puts it on "none".

Probability replies use the shortest form the parser reads (``A: .85``): the true options share
``1 - 0.05 * (number of false options)``, each false option gets ``.05``. Options are shown in
random order and number, as the proposer shows them.
"""

from __future__ import annotations

import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ups.outcomes import Outcome, TaskOutcomes, true_option_set
from ups.types import Query
from ups.users import PHRASINGS
from ups.verify.adaptation.grammar import SIDES, GeneratedInstruction, Phrasebook, pick
from ups.verify.backends.base import Message
from ups.verify.prompts import (
    PromptRole,
    letter_list,
    lettered,
    letters,
    option_values,
    probability_format,
    render,
)

FALSE_MASS = 0.05
"""Probability each false option gets in a target reply."""


@dataclass(frozen=True)
class Domain:
    """One task as the verifier sees it: its outcome table and how its users speak."""

    outcomes: TaskOutcomes
    phrasebook: Phrasebook

    @property
    def task(self) -> str:
        return self.phrasebook.task


@dataclass(frozen=True)
class Example:
    role: PromptRole
    messages: tuple[Message, ...]
    answer: str
    task: str
    family: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "role": self.role.value,
            "messages": [m.to_dict() for m in self.messages],
            "answer": self.answer,
            "task": self.task,
            "family": self.family,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Example:
        return cls(
            PromptRole(data["role"]),
            tuple(Message.from_dict(m) for m in data["messages"]),
            str(data["answer"]),
            str(data["task"]),
            str(data["family"]),
        )


def number(value: float) -> str:
    """``0.85`` -> ``.85``, ``1.0`` -> ``1``, ``0.0`` -> ``0``: short and parseable."""
    if abs(value - 1.0) < 1e-9:
        return "1"
    if abs(value) < 1e-9:
        return "0"
    return f"{value:.2f}".lstrip("0").rstrip("0")


def target_probabilities(n_options: int, true: frozenset[int]) -> list[float]:
    """The reply's probabilities: the true options share what the false ones leave."""
    n_false = n_options - len(true)
    share = round((1.0 - FALSE_MASS * n_false) / len(true), 2)
    values = [share if i in true else FALSE_MASS for i in range(n_options)]
    first = min(true)  # rounding leftovers go to the first true option, so the sum is 1
    values[first] = round(1.0 - sum(v for i, v in enumerate(values) if i != first), 2)
    return values


def probability_reply(values: Sequence[float]) -> str:
    labels = letters(len(values))
    return "\n".join(f"{label}: {number(v)}" for label, v in zip(labels, values, strict=True))


def option_query(
    rng: random.Random, domain: Domain, instruction: str, phase: str | None = None
) -> Query:
    """A query as the proposer would build it: the distinct outcomes of K = 10 samples drawn
    from a random mix (some outcomes often absent), in random order, and "none"."""
    table = domain.outcomes.phase(phase) if phase else pick(rng, domain.outcomes.phases)
    concentration = pick(rng, (0.3, 1.0, 3.0))
    weights = [rng.gammavariate(concentration, 1.0) + 1e-9 for _ in table.outcomes]
    drawn = rng.choices(range(len(table.outcomes)), weights=weights, k=10)
    shown: list[Outcome] = [table.outcomes[i] for i in dict.fromkeys(drawn)]
    rng.shuffle(shown)
    return table.query(instruction, shown)


def _messages(role: PromptRole, **values: str) -> tuple[Message, ...]:
    return render(role, **values).messages


class ExampleMaker:
    """Builds the examples of every prompt role for one domain."""

    def __init__(self, domain: Domain) -> None:
        self.domain = domain
        self.book = domain.phrasebook

    def _example(self, role: PromptRole, reply: str, family: str, **values: str) -> Example:
        """The example of ``role`` whose prompt is filled with ``values``."""
        return Example(role, _messages(role, **values), reply, self.domain.task, family)

    def hypotheses(self, rng: random.Random, spec: GeneratedInstruction) -> Example:
        intents = list(spec.intents)
        rng.shuffle(intents)  # no intent is always listed first
        answer = "\n".join(f"{i + 1}. {self.book.intents[s]}" for i, s in enumerate(intents))
        return self._example(
            PromptRole.INTENT_HYPOTHESES,
            answer,
            spec.family,
            instruction=spec.text,
            max_intents="4",
        )

    def intent_probabilities(self, rng: random.Random, spec: GeneratedInstruction) -> Example:
        order = list(SIDES)
        rng.shuffle(order)
        labels = letters(len(order))
        if len(spec.intents) == 1:
            values = [0.95 if s == spec.intents[0] else 0.05 for s in order]
        else:
            values = [0.5, 0.5]
        return self._example(
            PromptRole.INTENT_PROBABILITIES,
            probability_reply(values),
            spec.family,
            instruction=spec.text,
            intents=lettered([self.book.intents[s] for s in order]),
            letters=letter_list(labels),
            format=probability_format(labels),
        )

    def option_score(self, rng: random.Random, phase: str | None = None) -> Example:
        """The intent-conditioned prompt: no instruction, an intent and the options (of
        ``phase``, or of a random one)."""
        side = pick(rng, SIDES)
        query = option_query(rng, self.domain, "-", phase)
        values = option_values(query)
        del values["instruction"]
        true = true_option_set(query, self.domain.outcomes, [side])
        return self._example(
            PromptRole.INTENT_OPTION_SCORE,
            probability_reply(target_probabilities(query.n_options, true)),
            "intent",
            intent=self.book.intents[side],
            **values,
        )

    def scored(self, rng: random.Random, spec: GeneratedInstruction, role: PromptRole) -> Example:
        """Vanilla, CoT (both steps) and Forewarn's selection, on one random option set."""
        query = option_query(rng, self.domain, spec.text)
        true = true_option_set(query, self.domain.outcomes, spec.intents)
        values = option_values(query)
        if role is PromptRole.FOREWARN_SELECT:
            answer = letters(query.n_options)[pick(rng, sorted(true))]
            return self._example(role, answer, spec.family, **values)
        analysis = self.analysis(spec, query, true)
        if role is PromptRole.COT_ANALYSE:
            return self._example(role, analysis, spec.family, **values)
        reply = probability_reply(target_probabilities(query.n_options, true))
        if role is PromptRole.COT_SCORE:
            return self._example(role, reply, spec.family, analysis=analysis, **values)
        return self._example(PromptRole.VANILLA_SCORE, reply, spec.family, **values)

    def analysis(self, spec: GeneratedInstruction, query: Query, true: frozenset[int]) -> str:
        """A short chain of thought: is the instruction ambiguous, which options achieve it."""
        choices = self.book.choices
        if len(spec.intents) == 1:
            head = f"The instruction asks for {choices[spec.intents[0]]}; it is not ambiguous."
        else:
            head = (
                "The instruction does not say which side, so it is ambiguous: "
                f"{choices['left']} and {choices['right']} are both possible."
            )
        labels = letters(query.n_options)
        real = sorted(i for i in true if i != query.none_index)
        if not real:
            tail = f"No option achieves it, so the answer is {labels[-1]}, none of the above."
        elif len(real) == len(true) == 1:
            tail = f"Option {labels[real[0]]} achieves it; the other options do not."
        elif len(real) == len(true):
            tail = f"Options {' and '.join(labels[i] for i in real)} each achieve one meaning."
        else:
            tail = (
                f"Option {labels[real[0]]} achieves one meaning; the other is not among the "
                f"options, so {labels[-1]} is possible too."
            )
        return f"{head} {tail}"

    def _alternatives(self, rng: random.Random) -> tuple[list[Outcome], tuple[str, str]]:
        """The last phase's two intended outcomes in random order, sometimes with a failure."""
        last = self.domain.outcomes.phases[-1]
        sides = [o for o in last.outcomes if o.achieves in ({"left"}, {"right"})]
        rng.shuffle(sides)
        failures = [o for o in last.outcomes if o.is_failure] if rng.random() < 0.3 else []
        first, second = (next(iter(o.achieves)) for o in sides)
        return [*sides, *failures], (first, second)

    def clarify_question(self, rng: random.Random, spec: GeneratedInstruction) -> Example:
        shown, (first, second) = self._alternatives(rng)
        question = pick(
            rng,
            (
                "Do you want {a} or {b}?",
                "Should it be {a} or {b}?",
                "Which do you prefer: {a} or {b}?",
            ),
        ).format(a=self.book.choices[first], b=self.book.choices[second])
        return self._example(
            PromptRole.CLARIFY_QUESTION,
            question,
            spec.family,
            instruction=spec.text,
            options=lettered([o.text for o in shown]),
        )

    def rewrite(self, rng: random.Random, spec: GeneratedInstruction) -> Example:
        side = pick(rng, SIDES)
        question = self.clarify_question(rng, spec).answer
        wanted = self.domain.outcomes.final_outcome(side)
        answer = pick(rng, (*PHRASINGS, *USER_ANSWERS)).format(
            intent=side, Intent=side.capitalize(), outcome=wanted.text
        )
        return self._example(
            PromptRole.REWRITE_INSTRUCTION,
            self.book.intents[side],
            spec.family,
            instruction=spec.text,
            question=question,
            answer=answer,
        )


USER_ANSWERS = (
    "The {intent} side.",
    "{Intent}.",
    "Go with {intent}.",
    "{Intent} would be best.",
    "Oh, {intent}, sorry.",
    "{Intent} one, thanks.",
    "Make it {intent}.",
)
"""Answers a user might give besides the simulated user's own phrasings."""
