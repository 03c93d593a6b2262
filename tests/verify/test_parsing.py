"""Reply parsing: recognised formats, strict rejections, and fuzzing with malformed replies.

The fuzz tests check two properties over thousands of generated replies: parsing either
returns a valid distribution or raises the documented ReplyParseError (nothing else), and a
returned probability is always a number that appears in the reply, scaled by at most the
renormalisation tolerance (nothing is fabricated). A reference implementation of the rules for
the plain ``A: 0.5`` format checks the accept/reject decision itself.
"""

from __future__ import annotations

import json
import math
import re
from fractions import Fraction

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ups.verify.errors import ReplyParseError
from ups.verify.parsing import (
    DEFAULT_TOLERANCE,
    parse_choice,
    parse_items,
    parse_probabilities,
    parse_text,
)

ABC = ("A", "B", "C")
FUZZ = settings(max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.mark.parametrize(
    ("reply", "expected"),
    [
        ("A: 0.6\nB: 0.3\nC: 0.1", (0.6, 0.3, 0.1)),
        ("A) 60%\nB) 30%\nC) 10%", (0.6, 0.3, 0.1)),
        ("Option A - 3/5, option B - 1/5, option C - 1/5", (0.6, 0.2, 0.2)),
        ("P(A) = 0.5, P(B) = 0.25, P(C) = 0.25", (0.5, 0.25, 0.25)),
        ('Sure! {"A": 0.7, "B": 0.2, "C": 0.1} Hope this helps.', (0.7, 0.2, 0.1)),
        ('{"probabilities": {"option A": "50%", "B": 0.5, "C": 0}}', (0.5, 0.5, 0.0)),
        ("[0.2, 0.3, 0.5]", (0.2, 0.3, 0.5)),
        (
            "A) The robot places the cup in the left bin: 0.8\nB) In the right bin: 0.2\nC) 0",
            (0.8, 0.2, 0.0),
        ),
        ("**A**: 0.9\n**B**: 0.1", (0.9, 0.1, 0.0)),  # C left out, the rest sums to 1
        ("Let me think. A: probability of 0.4. B: 0.4 and C: 0.2.", (0.4, 0.4, 0.2)),
        ("A: 0.5\nB: 0.5\nC: 0.0\nA: 0.5", (0.5, 0.5, 0.0)),  # repeated, consistently
    ],
)
def test_recognised_formats(reply: str, expected: tuple[float, ...]) -> None:
    assert parse_probabilities(reply, ABC) == pytest.approx(expected, abs=1e-12)


def test_renormalises_within_tolerance_and_says_so(caplog: pytest.LogCaptureFixture) -> None:
    probs = parse_probabilities("A: 0.33\nB: 0.33\nC: 0.33", ABC)
    assert probs == pytest.approx((1 / 3, 1 / 3, 1 / 3))
    assert "renormalising" in caplog.text


@pytest.mark.parametrize(
    ("reply", "reason"),
    [
        ("", "empty"),
        ("I am not sure.", "no probabilities"),
        ("A: 1.2\nB: 0\nC: 0", "outside [0, 1]"),
        ("A: -0.2\nB: 0.6\nC: 0.6", "outside [0, 1]"),
        ("A: nan\nB: 0.5\nC: 0.5", "not a number"),
        ("A: inf\nB: 0\nC: 0", "not a number"),
        ("A: 0\nB: 0\nC: 0", "all probabilities are zero"),
        ("A: 0.5\nB: 0.2\nC: 0.1", "sum to 0.8"),
        ("A: 0.5", "no probability for B, C"),
        ("A: 0.5\nB: 0.3\nC: 0.1\nD: 0.1", "only options are A-C"),
        ("A: 0.6\nB: 0.4\nA: 0.2", "two different probabilities"),
        ("[0.5, 0.5]", "2 probabilities for 3 options"),
        ('{"A": "lots", "B": 0.5, "C": 0.5}', "not a number"),
        ("A: 60\nB: 40\nC: 0", "outside [0, 1]"),  # bare percentages are not guessed
        ("A: 1/0\nB: 1\nC: 0", "divides by zero"),
    ],
)
def test_rejections_say_why(reply: str, reason: str) -> None:
    with pytest.raises(ReplyParseError, match=re.escape(reason)):
        parse_probabilities(reply, ABC)


# --- fuzzing --------------------------------------------------------------------------------

_NUMBER = re.compile(r"(\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?(?:\s*/\s*(\d+(?:\.\d*)?|\.\d+))?")


def numbers_in(text: str) -> list[float]:
    """Every value a number in ``text`` could stand for: as written, as a percentage, and as a
    fraction with the number that follows a slash."""
    values = []
    for match in _NUMBER.finditer(text):
        whole = match.group(0)
        try:
            if "/" in whole:
                num, den = (float(p) for p in whole.split("/"))
                if den:
                    values += [num / den, num / den / 100]
            base = float(re.split(r"\s*/", whole)[0])
        except (ValueError, OverflowError):
            continue
        values += [base, base / 100]
    return values


def assert_valid_and_traceable(probs: tuple[float, ...], reply: str, n: int) -> None:
    assert len(probs) == n
    assert all(0.0 <= p <= 1.0 for p in probs)
    assert math.isclose(math.fsum(probs), 1.0, abs_tol=1e-9)
    candidates = numbers_in(reply)
    for p in probs:
        if p == 0.0:
            continue
        # p = x / s for a number x of the reply and a sum s within the tolerance of 1
        assert any(
            x > 0 and (1 - DEFAULT_TOLERANCE) - 1e-9 <= x / p <= (1 + DEFAULT_TOLERANCE) + 1e-9
            for x in candidates
        ), f"{p} does not come from any number of {reply!r}"


LABELISH = st.sampled_from([*"ABCDEFZ", "Option B", "P(A) =", "**C**", "(A)", "B)"])
SEPARATORS = st.sampled_from([": ", ") ", " - ", " = ", " ", ":", " is "])
VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32).map(lambda v: f"{v:g}"),
    st.integers(-5, 150).map(str),
    st.integers(0, 100).map(lambda v: f"{v}%"),
    st.tuples(st.integers(0, 9), st.integers(0, 9)).map(lambda t: f"{t[0]}/{t[1]}"),
    st.sampled_from(["0.5", "0.25", ".5", "1.", "1e-3", "nan", "inf", "-0.1", "lots"]),
)
PROSE = st.text(alphabet=st.characters(codec="utf-8", exclude_categories=["Cs"]), max_size=30)
FRAGMENT = st.one_of(st.tuples(LABELISH, SEPARATORS, VALUES).map("".join), PROSE)
REPLIES = st.lists(FRAGMENT, max_size=8).flatmap(
    lambda parts: st.sampled_from(["\n", " ", ", ", "; "]).map(lambda sep: sep.join(parts))
)


@FUZZ
@given(reply=st.one_of(REPLIES, st.text(max_size=200)), n=st.integers(1, 5))
def test_fuzz_never_crashes_never_fabricates(reply: str, n: int) -> None:
    labels = tuple("ABCDE"[:n])
    try:
        probs = parse_probabilities(reply, labels)
    except ReplyParseError:
        return
    assert_valid_and_traceable(probs, reply, n)


JSONISH = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.floats(allow_nan=False, allow_infinity=False),
        st.integers(-3, 200),
        st.text(max_size=6),
    ),
    lambda inner: st.one_of(
        st.lists(inner, max_size=5),
        st.dictionaries(
            st.sampled_from(["A", "B", "C", "D", "option a", "x", "probs"]), inner, max_size=5
        ),
    ),
    max_leaves=12,
)


@FUZZ
@given(value=JSONISH, prefix=PROSE)
def test_fuzz_json_replies(value: object, prefix: str) -> None:
    reply = prefix + json.dumps(value)
    try:
        probs = parse_probabilities(reply, ABC)
    except ReplyParseError:
        return
    assert_valid_and_traceable(probs, reply, 3)


def reference_decision(
    pairs: list[tuple[str, Fraction | float]], labels: tuple[str, ...]
) -> tuple[float, ...] | None:
    """The documented rules, written out plainly, for replies of ``L: value`` lines."""
    values: dict[str, float] = {}
    for label, value in pairs:
        value = float(value)
        if label not in labels or not math.isfinite(value) or not 0 <= value <= 1:
            return None
        if label in values and abs(values[label] - value) > 1e-9:
            return None
        values[label] = value
    total = math.fsum(values.values())
    if total == 0 or abs(total - 1) > DEFAULT_TOLERANCE:
        return None
    return tuple(values.get(label, 0.0) / total for label in labels)


@FUZZ
@given(
    pairs=st.lists(
        st.tuples(
            st.sampled_from("ABCD"),
            st.one_of(
                st.integers(0, 10).map(lambda k: Fraction(k, 10)),
                st.sampled_from([Fraction(1, 3), Fraction(2, 3), -0.5, 1.5, math.nan]),
            ),
        ),
        max_size=6,
    )
)
def test_fuzz_accept_reject_matches_reference(pairs: list[tuple[str, Fraction | float]]) -> None:
    reply = "\n".join(
        f"{label}: {float(value):.12g}"
        if not isinstance(value, Fraction) or value.denominator in (1, 10)
        else f"{label}: {value.numerator}/{value.denominator}"
        for label, value in pairs
    )
    expected = reference_decision(pairs, ABC)
    if expected is None:
        with pytest.raises(ReplyParseError):
            parse_probabilities(reply, ABC)
    else:
        assert parse_probabilities(reply, ABC) == pytest.approx(expected, abs=1e-9)


FORMATS = [
    lambda label, p: f"{label}: {p}",
    lambda label, p: f"{label}) {p * 100:g}%",
    lambda label, p: f"Option {label} - {p}",
    lambda label, p: f"P({label}) = {p}",
    lambda label, p: f"**{label}**: {p}",
    lambda label, p: f"{label}) the robot does something: {p}",
]


@FUZZ
@given(
    data=st.data(),
    n=st.integers(1, 6),
    before=st.text(alphabet="abcdefghij klmnop,.!?\n", max_size=40),
    after=st.text(alphabet="abcdefghij klmnop,.!?\n", max_size=40),
)
def test_fuzz_well_formed_replies_round_trip(
    data: st.DataObject, n: int, before: str, after: str
) -> None:
    cuts = sorted(data.draw(st.lists(st.integers(0, 100), min_size=n - 1, max_size=n - 1)))
    shares = [b - a for a, b in zip([0, *cuts], [*cuts, 100], strict=True)]
    probs = [s / 100 for s in shares]
    labels = tuple("ABCDEF"[:n])
    if data.draw(st.booleans()):
        body = json.dumps(dict(zip(labels, probs, strict=True)))
    else:
        lines = [
            data.draw(st.sampled_from(FORMATS))(label, p)
            for label, p in zip(labels, probs, strict=True)
            if p > 0 or data.draw(st.booleans())  # zero-probability options may be left out
        ]
        body = "\n".join(lines)
    reply = f"{before}\n{body}\n{after}"
    assert parse_probabilities(reply, labels) == pytest.approx(probs, abs=1e-9)


# --- choices, lists, text -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("reply", "index"),
    [
        ("B", 1),
        ("(C)", 2),
        ("**A**", 0),
        ("B) The robot places the cup in the right bin.", 1),
        ("The answer is C.", 2),
        ("Answer: A", 0),
        ("B\nBecause the instruction says right.", 1),
    ],
)
def test_parse_choice(reply: str, index: int) -> None:
    assert parse_choice(reply, ABC) == index


@pytest.mark.parametrize(
    ("reply", "reason"),
    [
        ("", "empty"),
        ("A robot should place the cup.", "does not start with an option letter"),
        ("Option A or option B would both work.", "several options"),
        ("D", "not one of the options"),
    ],
)
def test_parse_choice_rejects(reply: str, reason: str) -> None:
    with pytest.raises(ReplyParseError, match=reason):
        parse_choice(reply, ABC)


@FUZZ
@given(reply=st.one_of(st.text(max_size=80), REPLIES))
def test_fuzz_parse_choice(reply: str) -> None:
    try:
        index = parse_choice(reply, ABC)
    except ReplyParseError:
        return
    assert ABC[index] in reply


def test_parse_items_formats() -> None:
    assert parse_items("Intents:\n1. Left bin\n2) **Right bin**\n3. left bin", max_items=4) == (
        "Left bin",
        "Right bin",
    )
    assert parse_items('[{"intent": "left"}, {"intent": "right"}]', max_items=4) == (
        "left",
        "right",
    )
    assert parse_items("- a\n- b\n- c", max_items=2) == ("a", "b")
    assert parse_items("The user wants the left bin.", max_items=3) == (
        "The user wants the left bin.",
    )
    with pytest.raises(ReplyParseError, match="not a numbered list"):
        parse_items("first line\nsecond line", max_items=3)
    with pytest.raises(ReplyParseError, match="longer than"):
        parse_items("1. " + "x" * 300, max_items=3)


@FUZZ
@given(reply=st.text(max_size=300), max_items=st.integers(1, 5))
def test_fuzz_parse_items(reply: str, max_items: int) -> None:
    try:
        items = parse_items(reply, max_items=max_items, max_chars=120)
    except ReplyParseError:
        return
    assert 1 <= len(items) <= max_items
    assert len({i.casefold() for i in items}) == len(items)
    assert all(0 < len(i) <= 120 for i in items)


def test_parse_text() -> None:
    assert parse_text('Question: "Which bin do you mean?"\n\nThanks!', max_chars=100) == (
        "Which bin do you mean?"
    )
    assert parse_text("line one\n\nline two", max_chars=100, first_paragraph=False) == (
        "line one\n\nline two"
    )
    with pytest.raises(ReplyParseError, match="empty"):
        parse_text('  ""  ', max_chars=10)
    with pytest.raises(ReplyParseError, match="longer than 10"):
        parse_text("x" * 11, max_chars=10)
