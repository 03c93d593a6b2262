"""The people a steering robot talks to: a console user, and a simulated one for benchmarks.

A :class:`User` answers free-text clarification questions and picks from structured lists. The
:class:`SimulatedUser` holds a hidden true intent (e.g. ``"left"``) and behaves as a cooperative
user with that intent would: it answers questions with a sentence about it (phrased in several
ways, chosen with a seeded generator) and, from a list of narrated outcomes, picks one that
achieves it, recognising narrations through the task's outcome templates.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from ups.tasks.templates import ANY_INTENT, Outcome, task_phases


@runtime_checkable
class User(Protocol):
    def answer(self, question: str) -> str:
        """A free-text answer to a clarification question."""
        ...

    def choose(self, question: str, choices: Sequence[str]) -> int | None:
        """The index of the chosen item of ``choices``, or ``None`` for "none of these"."""
        ...


class ConsoleUser:
    """A person at the terminal. ``read``/``write`` default to ``input``/``print``."""

    def __init__(
        self,
        read: Callable[[str], str] = input,
        write: Callable[[str], None] = print,
    ) -> None:
        self._read = read
        self._write = write

    def answer(self, question: str) -> str:
        self._write(question)
        while True:
            reply = self._read("> ").strip()
            if reply:
                return reply
            self._write("Please type an answer.")

    def choose(self, question: str, choices: Sequence[str]) -> int | None:
        self._write(question)
        for number, choice in enumerate(choices, start=1):
            self._write(f"  {number}. {choice}")
        self._write("  0. None of these")
        while True:
            reply = self._read(f"Choose 0-{len(choices)}: ").strip()
            if reply.isdigit() and 0 <= int(reply) <= len(choices):
                return int(reply) - 1 if int(reply) else None
            self._write(f"Please type a number between 0 and {len(choices)}.")


PHRASINGS: tuple[str, ...] = (
    "I want the {intent} one.",
    "{Intent}, please.",
    "I meant {intent}.",
    "Definitely {intent}.",
    "I'd like this outcome: {outcome}",
    "What I have in mind is this: {outcome}",
)
"""How a simulated user states its intent; ``{outcome}`` is the outcome sentence it wants."""


class SimulatedUser:
    """A user of ``task`` whose hidden intent is ``intent``; ``rng`` picks the phrasing."""

    def __init__(
        self,
        task: str,
        intent: str,
        rng: np.random.Generator,
        *,
        phrasings: Sequence[str] = PHRASINGS,
    ) -> None:
        phases = task_phases(task)
        outcomes = [outcome for phase in phases for outcome in phase.outcomes]
        intents = sorted({i for o in outcomes for i in o.achieves} - ANY_INTENT)
        if intent not in intents:
            raise ValueError(
                f"'{intent}' is not an intent of task '{task}' (its intents: {', '.join(intents)})"
            )
        if not phrasings:
            raise ValueError("a simulated user needs at least one phrasing")
        self.task = task
        self.intent = intent
        self._rng = rng
        self._phrasings = tuple(phrasings)
        self._phases = phases
        self._wanted = next(o for o in reversed(outcomes) if intent in o.achieves)
        self.transcript: list[tuple[str, str]] = []
        """Every (question, reply) so far, for benchmark logs."""

    def answer(self, question: str) -> str:
        template = self._phrasings[int(self._rng.integers(len(self._phrasings)))]
        reply = template.format(
            intent=self.intent, Intent=self.intent.capitalize(), outcome=self._wanted.text
        )
        self.transcript.append((question, reply))
        return reply

    def _outcome(self, text: str) -> Outcome | None:
        """The outcome a narration describes, whichever phase it belongs to."""
        for phase in self._phases:
            outcome = phase.outcome_of_text(text)
            if outcome is not None:
                return outcome
        return None

    def choose(self, question: str, choices: Sequence[str]) -> int | None:
        """The first choice whose narration achieves the intent; ``None`` if none does."""
        picked = None
        for index, text in enumerate(choices):
            outcome = self._outcome(text)
            if outcome is not None and outcome.achieves_intent(self.intent):
                picked = index
                break
        self.transcript.append((question, "none of these" if picked is None else choices[picked]))
        return picked
