"""Reading a reported probability from the model's distribution over its digits, not its text.

A greedy reply ``A: .05`` says only which digit was most likely at each position: a model that
is 60 % sure the first digit is ``0`` and 40 % sure it is ``9`` writes the same ``.05`` as one
that is certain. Conformal prediction then sees many options at exactly the value every false
option gets (the adapted verifier's floor) and has to take them all in, since ties must enter
together for the guarantee. The expectation of the number under the model's next-token
distribution keeps that 40 %.

For a decimal ``0.d...`` written as single-digit tokens (SmolLM2, Llama, Qwen tokenizers), the
tenths digit carries nearly all of the value: its alternatives ``d'`` (among the reported top
tokens) stand for ``d'/10 + r`` with ``r`` the rest of the written number when ``d' = d`` and the
middle of the interval (0.05) otherwise. Digits below the reported top tokens count as zero
probability. Numbers in any other form (``1``, ``75%``, JSON, multi-digit tokens) are not
graded: then the text is all there is, and :func:`expected_probabilities` returns ``None``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from ups.verify.backends.base import Completion, GeneratedToken
from ups.verify.parsing import value_spans

DIGITS = frozenset("0123456789")
UNSEEN_REST = 0.05
"""What an alternative tenths digit ``d`` stands for beyond ``d/10``: the interval's middle."""


def _token_at(tokens: Sequence[GeneratedToken], starts: Sequence[int], position: int) -> int:
    """Index of the token whose text starts exactly at ``position``, or -1."""
    for index, start in enumerate(starts):
        if start == position:
            return index
        if start > position:
            break
    return -1


def expected_number(
    number: str, start: int, tokens: Sequence[GeneratedToken], starts: Sequence[int]
) -> float | None:
    """The expectation of the decimal ``number`` (written at character ``start`` of the reply
    spelled by ``tokens``, whose texts start at ``starts``) under the model's distribution of
    its tenths digit; ``None`` when it is not a ``0.d...`` number with that digit one token."""
    dot = number.find(".")
    if dot < 0 or dot + 1 >= len(number) or number[:dot].strip("0"):
        return None
    index = _token_at(tokens, starts, start + dot + 1)
    if index < 0 or tokens[index].text not in DIGITS:
        return None
    token = tokens[index]
    written = int(token.text)
    rest = float(number) - written / 10.0
    weights: dict[int, float] = {written: math.exp(token.logprob)}
    for text, logprob in token.top:
        if text in DIGITS:
            weights[int(text)] = math.exp(logprob)
    total = math.fsum(weights.values())
    if total <= 0.0:
        return None
    value = math.fsum(
        w * (d / 10.0 + (rest if d == written else UNSEEN_REST)) for d, w in weights.items()
    )
    return value / total


def expected_probabilities(
    completion: Completion, labels: Sequence[str]
) -> tuple[float, ...] | None:
    """Per label, the expected value of the probability the reply writes for it, normalised
    to sum to 1; ``None`` unless every label's number can be read from the tokens."""
    tokens = completion.tokens
    if not tokens:
        return None
    starts: list[int] = []
    spelled = 0
    for token in tokens:
        starts.append(spelled)
        spelled += len(token.text)
    if not "".join(t.text for t in tokens).startswith(completion.text):
        return None  # the token texts do not spell the reply: no offsets to trust
    spans = value_spans(completion.text)
    values = []
    for label in labels:
        if label not in spans:
            return None
        begin, end = spans[label]
        value = expected_number(completion.text[begin:end], begin, tokens, starts)
        if value is None:
            return None
        values.append(value)
    total = math.fsum(values)
    if total <= 0.0:
        return None
    return tuple(v / total for v in values)
