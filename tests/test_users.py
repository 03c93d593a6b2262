"""Users: the simulated user's phrasing and choices, and the console user's input handling."""

from __future__ import annotations

import numpy as np
import pytest

from ups import tasks
from ups.types import NONE_OF_THE_ABOVE, Option
from ups.users import PHRASINGS, ConsoleUser, SimulatedUser, User

INSERT_BLOCK = tasks.get("insert_block").outcomes
PLACE = INSERT_BLOCK.phase("insert")
GRASP = INSERT_BLOCK.phase("grasp")


def _options(phase_keys: list[str], phase: str = "insert") -> list[Option]:
    table = INSERT_BLOCK.phase(phase)
    return [Option(i, table.outcome(k).text, outcome=k) for i, k in enumerate(phase_keys)]


def test_simulated_answers_state_the_intent_in_several_seeded_phrasings() -> None:
    def answers(seed: int) -> list[str]:
        user = SimulatedUser(INSERT_BLOCK, "right", np.random.default_rng(seed))
        return [user.answer("Which hole?") for _ in range(40)]

    first = answers(5)
    assert first == answers(5)
    assert first != answers(6)
    assert len(set(first)) == len(PHRASINGS)
    wanted = PLACE.outcome("right").text
    assert all("right" in a.lower() for a in first)
    assert f"I'd like this outcome: {wanted}" in first
    assert all("left" not in a for a in first)


def test_simulated_choices_follow_the_outcome_keys() -> None:
    user = SimulatedUser(INSERT_BLOCK, "left", np.random.default_rng(0))
    choices = _options(["miss", "right", "left"])
    assert user.choose("Which one?", choices) == 2
    none = Option(2, NONE_OF_THE_ABOVE, is_none=True)
    assert user.choose("Which one?", [*choices[:2], none]) is None
    # a successful grasp serves every intent
    assert user.choose("Which one?", _options(["miss", "grasp"], "grasp")) == 1
    # the user goes by the outcome, not the words: a sentence of no known outcome is not wanted,
    # even when it mentions the intent
    assert user.choose("Which one?", [Option(0, "The robot goes left.")]) is None
    assert user.transcript[0] == ("Which one?", PLACE.outcome("left").text)
    assert user.transcript[1] == ("Which one?", "none of these")


def test_simulated_user_validates_its_intent() -> None:
    with pytest.raises(ValueError, match="its intents: left, right"):
        SimulatedUser(tasks.get("pnp_cup").outcomes, "middle", np.random.default_rng(0))


class FakeTerminal:
    def __init__(self, typed: list[str]) -> None:
        self.typed = typed
        self.shown: list[str] = []

    def read(self, prompt: str) -> str:
        self.shown.append(prompt)
        return self.typed.pop(0)


def test_console_user_reprompts_until_it_gets_a_usable_answer() -> None:
    terminal = FakeTerminal(["", "  the left one  ", "7", "x", "2", "0"])
    user: User = ConsoleUser(read=terminal.read, write=terminal.shown.append)
    assert user.answer("Which bin?") == "the left one"
    assert "Please type an answer." in terminal.shown
    assert user.choose("Which outcome?", _options(["left", "right"])) == 1
    assert terminal.shown.count("Please type a number between 0 and 2.") == 2
    assert "  0. None of these" in terminal.shown
    assert f"  1. {PLACE.outcome('left').text}" in terminal.shown
    assert user.choose("Which outcome?", _options(["left", "right"])) is None
    assert isinstance(SimulatedUser(INSERT_BLOCK, "left", np.random.default_rng(0)), User)
