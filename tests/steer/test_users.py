"""Users: the simulated user's phrasing and choices, and the console user's input handling."""

from __future__ import annotations

import numpy as np
import pytest

from ups.steer.users import PHRASINGS, ConsoleUser, SimulatedUser, User
from ups.tasks.templates import phase_templates
from ups.types import NONE_OF_THE_ABOVE

PLACE = phase_templates("insert_block", "insert")
GRASP = phase_templates("insert_block", "grasp")


def test_simulated_answers_state_the_intent_in_several_seeded_phrasings() -> None:
    def answers(seed: int) -> list[str]:
        user = SimulatedUser("insert_block", "right", np.random.default_rng(seed))
        return [user.answer("Which hole?") for _ in range(40)]

    first = answers(5)
    assert first == answers(5)
    assert first != answers(6)
    assert len(set(first)) == len(PHRASINGS)
    wanted = PLACE.outcome("right").text
    assert all("right" in a.lower() for a in first)
    assert f"I'd like this outcome: {wanted}" in first
    assert all("left" not in a for a in first)


def test_simulated_choices_follow_the_narration_templates() -> None:
    user = SimulatedUser("insert_block", "left", np.random.default_rng(0))
    choices = [PLACE.outcome("miss").text, PLACE.outcome("right").text, PLACE.outcome("left").text]
    assert user.choose("Which one?", choices) == 2
    assert user.choose("Which one?", [*choices[:2], NONE_OF_THE_ABOVE]) is None
    # a successful grasp serves every intent
    assert user.choose("Which one?", [GRASP.outcome("miss").text, GRASP.outcome("grasp").text]) == 1
    assert user.choose("Which one?", ["Some sentence of no template."]) is None
    assert user.transcript[0] == ("Which one?", PLACE.outcome("left").text)
    assert user.transcript[1] == ("Which one?", "none of these")


def test_simulated_user_validates_its_intent() -> None:
    with pytest.raises(ValueError, match="its intents: left, right"):
        SimulatedUser("pnp_cup", "middle", np.random.default_rng(0))
    with pytest.raises(KeyError, match="unknown task"):
        SimulatedUser("juggling", "left", np.random.default_rng(0))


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
    assert user.choose("Which outcome?", ["left", "right"]) == 1
    assert terminal.shown.count("Please type a number between 0 and 2.") == 2
    assert "  0. None of these" in terminal.shown
    assert user.choose("Which outcome?", ["left", "right"]) is None
    assert isinstance(SimulatedUser("pnp_cup", "left", np.random.default_rng(0)), User)
