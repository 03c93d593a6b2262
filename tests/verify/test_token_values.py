"""Reading reported probabilities from the digit distribution: hand-computed expectations."""

from __future__ import annotations

import math

import pytest

from ups.verify.backends.base import Completion, GeneratedToken
from ups.verify.token_values import expected_number, expected_probabilities


def token(text: str, alternatives: dict[str, float] | None = None) -> GeneratedToken:
    """A generated token; ``alternatives`` are probabilities (the token's own included)."""
    if alternatives is None:
        return GeneratedToken(text, 0.0, ((text, 0.0),))
    top = tuple((t, math.log(p)) for t, p in alternatives.items())
    return GeneratedToken(text, math.log(alternatives[text]), top)


def reply(*tokens: GeneratedToken) -> Completion:
    return Completion("".join(t.text for t in tokens), 10, len(tokens), "stop", tokens=tokens)


# "A: .85\nB: .05" as SmolLM2 tokenizes it: A | : | " ." | 8 | 5 | \n | B | : | " ." | 0 | 5
GRADED = reply(
    token("A"),
    token(":"),
    token(" ."),
    token("8", {"8": 0.6, "9": 0.3, "0": 0.1}),
    token("5"),
    token("\n"),
    token("B"),
    token(":"),
    token(" ."),
    token("0", {"0": 0.9, "8": 0.1, "B": 0.0001}),
    token("5"),
)


def test_expectation_over_the_tenths_digit() -> None:
    # A: .6 (.8 + .05) + .3 (.9 + .05) + .1 (0 + .05) = .51 + .285 + .005 = .80
    # B: (.9 (0 + .05) + .1 (.8 + .05)) / (.9 + .1) = (.045 + .085) / 1.0 = .13 (B is no digit)
    probs = expected_probabilities(GRADED, ["A", "B"])
    assert probs == pytest.approx((0.80 / 0.93, 0.13 / 0.93))


def test_the_written_digit_keeps_the_rest_of_its_number() -> None:
    tokens = [token(" ."), token("3", {"3": 0.5, "4": 0.5}), token("2")]
    # .5 (.3 + .02) + .5 (.4 + .05) = .16 + .225
    assert expected_number(".32", 1, tokens, [0, 2, 3]) == pytest.approx(0.385)
    # a leading zero is the same number
    tokens = [token(" 0"), token("."), token("3", {"3": 0.5, "4": 0.5}), token("2")]
    assert expected_number("0.32", 1, tokens, [0, 2, 3, 4]) == pytest.approx(0.385)


def test_a_certain_model_reads_as_its_text() -> None:
    certain = reply(token("A"), token(": ."), token("7"), token("\n"), token("B: ."), token("3"))
    assert expected_probabilities(certain, ["A", "B"]) == pytest.approx((0.7, 0.3))


@pytest.mark.parametrize(
    "completion",
    [
        # integers: no tenths digit to weigh
        reply(token("A: "), token("1"), token("\n"), token("B: "), token("0")),
        # the digits are one token
        reply(token("A: ."), token("85"), token("\n"), token("B: ."), token("15")),
        # percentages
        reply(token("A: "), token("8"), token("5%"), token("\n"), token("B: 15%")),
        # no tokens reported
        Completion("A: .85\nB: .15", 10, 5, "stop"),
        # tokens that do not spell the reply
        Completion("A: .85\nB: .15", 10, 5, "stop", tokens=(token("A: .9"),)),
    ],
)
def test_other_forms_are_left_to_the_text(completion: Completion) -> None:
    assert expected_probabilities(completion, ["A", "B"]) is None


def test_a_label_without_its_number_is_left_to_the_text() -> None:
    assert expected_probabilities(GRADED, ["A", "B", "C"]) is None
