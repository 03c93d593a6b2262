"""The backend vocabulary: messages, choice distributions, stop handling, token merging."""

from __future__ import annotations

import math

import pytest

from ups.verify.backends.base import (
    ChoiceDistribution,
    Message,
    check_candidates,
    check_sampling,
    combine_token_logprobs,
    prompt_from_json,
    prompt_to_json,
    truncate_at_stop,
)
from ups.verify.errors import NoChoiceProbabilityError


def test_message_roles_are_checked_and_round_trip() -> None:
    with pytest.raises(ValueError, match="role"):
        Message("robot", "hi")  # type: ignore[arg-type]
    chat = (Message("system", "s"), Message("user", "u"), Message("assistant", "a"))
    assert prompt_from_json(prompt_to_json(chat)) == chat
    assert prompt_from_json(prompt_to_json("raw")) == "raw"


def test_probabilities_at_a_temperature() -> None:
    dist = ChoiceDistribution(("A", "B"), (math.log(0.8), math.log(0.2)), prompt_tokens=3)
    assert dist.probabilities() == pytest.approx((0.8, 0.2))
    # T = 2: sqrt(.8) / (sqrt(.8) + sqrt(.2)) = 0.894427 / 1.341641 = 2/3
    assert dist.probabilities(2.0) == pytest.approx((2 / 3, 1 / 3))
    with pytest.raises(ValueError, match="temperature"):
        dist.probabilities(0.0)


def test_unreported_candidates_carry_no_mass() -> None:
    dist = ChoiceDistribution(("A", "B", "C"), (-1.0, None, -math.inf), prompt_tokens=1)
    assert dist.missing == ("B",)
    assert dist.probabilities(4.0) == (1.0, 0.0, 0.0)
    empty = ChoiceDistribution(("A",), (None,), prompt_tokens=1)
    with pytest.raises(NoChoiceProbabilityError, match="none of the candidates"):
        empty.probabilities()


def test_choice_distribution_validation() -> None:
    with pytest.raises(ValueError, match="2 candidates but 1"):
        ChoiceDistribution(("A", "B"), (-1.0,), prompt_tokens=1)
    with pytest.raises(ValueError, match="positive"):
        ChoiceDistribution(("A",), (0.5,), prompt_tokens=1)
    with pytest.raises(ValueError, match="not a number"):
        ChoiceDistribution(("A",), (math.nan,), prompt_tokens=1)


def test_token_variants_are_merged() -> None:
    reported = [(" A", math.log(0.3)), ("A", math.log(0.1)), ("B", math.log(0.2)), ("x", -0.1)]
    merged = combine_token_logprobs(["A", "B", "C"], reported)
    assert merged[0] == pytest.approx(math.log(0.4))
    assert merged[1] == pytest.approx(math.log(0.2))
    assert merged[2] is None


def test_stop_sequences_cut_at_the_earliest() -> None:
    assert truncate_at_stop("A: 0.5\nB: 0.5\nD: 1", ["\nD", "\nB"]) == ("A: 0.5", True)
    assert truncate_at_stop("no stop here", ["\nD"]) == ("no stop here", False)


def test_argument_checks() -> None:
    assert check_sampling(0.0, 5, ["\n"]) == ("\n",)
    for bad in [(-1.0, 5, ()), (math.inf, 5, ()), (0.0, 0, ()), (0.0, 5, ("",))]:
        with pytest.raises(ValueError):
            check_sampling(*bad)
    for candidates in [[], ["A", "A"], [" A"], [""]]:
        with pytest.raises(ValueError):
            check_candidates(candidates)
