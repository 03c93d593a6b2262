"""The people a steering robot talks to: a console user, and a simulated one for benchmarks.

A :class:`User` answers free-text clarification questions and picks from structured lists of
options. The :class:`SimulatedUser` holds a hidden true intent (e.g. ``"left"``) and behaves as a
cooperative user with that intent would: it answers questions with a sentence about it (phrased
in several ways, chosen with a seeded generator) and, from a list of options, picks one whose
outcome achieves it, recognising outcomes by their keys in the task's outcome table.

The protocol sits below both the verifier (which writes the questions) and the steering loop
(which asks them), so that neither has to import the other to talk to a person.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from ups.outcomes import TaskOutcomes
from ups.types import Option


@runtime_checkable
class User(Protocol):
    def answer(self, question: str) -> str:
        """A free-text answer to a clarification question."""
        ...

    def choose(self, question: str, options: Sequence[Option]) -> int | None:
        """The position in ``options`` of the chosen one, or ``None`` for "none of these"."""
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

    def choose(self, question: str, options: Sequence[Option]) -> int | None:
        self._write(question)
        for number, option in enumerate(options, start=1):
            self._write(f"  {number}. {option.text}")
        self._write("  0. None of these")
        while True:
            reply = self._read(f"Choose 0-{len(options)}: ").strip()
            if reply.isdigit() and 0 <= int(reply) <= len(options):
                return int(reply) - 1 if int(reply) else None
            self._write(f"Please type a number between 0 and {len(options)}.")


PHRASINGS: tuple[str, ...] = (
    "I want the {intent} one.",
    "{Intent}, please.",
    "I meant {intent}.",
    "Definitely {intent}.",
    "I'd like this outcome: {outcome}",
    "What I have in mind is this: {outcome}",
)
"""How a simulated user states its intent; ``{outcome}`` is the outcome sentence it wants."""

NONE_OF_THESE = "none of these"


class SimulatedUser:
    """A user whose hidden intent is ``intent`` among ``outcomes``; ``rng`` picks the phrasing."""

    def __init__(
        self,
        outcomes: TaskOutcomes,
        intent: str,
        rng: np.random.Generator,
        *,
        phrasings: Sequence[str] = PHRASINGS,
    ) -> None:
        if not phrasings:
            raise ValueError("a simulated user needs at least one phrasing")
        self.intent = outcomes.check_intent(intent)
        self._outcomes = outcomes
        self._rng = rng
        self._phrasings = tuple(phrasings)
        self._wanted = outcomes.final_outcome(intent)
        self.transcript: list[tuple[str, str]] = []
        """Every (question, reply) so far, for benchmark logs."""

    def answer(self, question: str) -> str:
        template = self._phrasings[int(self._rng.integers(len(self._phrasings)))]
        reply = template.format(
            intent=self.intent, Intent=self.intent.capitalize(), outcome=self._wanted.text
        )
        self.transcript.append((question, reply))
        return reply

    def choose(self, question: str, options: Sequence[Option]) -> int | None:
        """The first option whose outcome achieves the intent; ``None`` if none does (or the
        options carry no outcome keys: a user does not guess)."""
        picked = next(
            (
                i
                for i, option in enumerate(options)
                if option.outcome is not None
                and self._outcomes.achieves(option.outcome, self.intent)
            ),
            None,
        )
        reply = NONE_OF_THESE if picked is None else options[picked].text
        self.transcript.append((question, reply))
        return picked
