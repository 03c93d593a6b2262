"""Reading what a language model replied: probabilities, a chosen letter, a list, a sentence.

Lenient about form, strict about meaning. Probabilities are recognised as ``A: 0.6``,
``A) 60%``, ``Option A - 3/5``, ``P(A) = 0.6``, ``A) <option text>: 0.6``, or JSON (an object
keyed by letters, possibly nested one level, or a list), inside arbitrary prose. But a reply is
rejected (:class:`ReplyParseError`, whose reason is sent back to the model in a corrective
follow-up) when a value is outside [0, 1], not a number, given twice with different values,
given for an option that does not exist, when all values are zero, or when the values do not sum
to 1 within a tolerance. Only within that tolerance are they renormalised (with a logged
warning); options left out are taken as zero only if the others already sum to 1. Nothing is
ever filled in that the reply did not say.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Sequence
from typing import Any

from ups.verify.errors import ReplyParseError

logger = logging.getLogger(__name__)

DEFAULT_TOLERANCE = 0.1
"""How far from 1 the reported probabilities may sum before the reply is rejected."""

_NUM = r"[-+\u2212]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?(?:\s*/\s*(?:\d+(?:\.\d*)?|\.\d+))?"
_VALUE = rf"(?P<num>{_NUM}|(?i:nan|-?inf(?:inity)?))(?P<pct>\s*(?:%|(?i:percent)\b))?"
_WORDS = r"(?:(?i:probability|prob|p|score|likelihood|chance|confidence)\s*(?:of|=|:|is)?\s*)?"
_PREFIX = r"(?:(?i:option|choice|answer|intent)\s*)?"
_INLINE = re.compile(
    rf"(?<![A-Za-z0-9_])(?:P\s*\(\s*(?P<plabel>[A-Z])\s*\)|{_PREFIX}[\(\[]?\**(?P<label>[A-Z])\**"
    rf"[\)\]]?\**)(?![A-Za-z0-9_])\s*[:=\-\u2013\u2014]?\s*{_WORDS}{_VALUE}"
)
_LINE = re.compile(
    rf"^\s*(?:[-*\u2022]\s*)?\**{_PREFIX}[\(\[]?(?P<label>[A-Z])\**[\)\]\.:]\**\s+.*?"
    rf"[:=\-\u2013\u2014(]\s*{_VALUE}\s*\)?\**\s*\.?\s*$"
)
_LABEL_KEY = re.compile(r"^\W*(?:(?:option|choice|intent)\s*)?\W*([A-Za-z])\W*$", re.IGNORECASE)


def _number(text: str, percent: bool) -> float:
    text = text.replace("\u2212", "-").strip()
    if "/" in text:
        numerator, denominator = (float(part) for part in text.split("/"))
        if denominator == 0:
            raise ReplyParseError(f"the fraction {text} divides by zero")
        value = numerator / denominator
    else:
        value = float(text)
    return value / 100.0 if percent else value


def _format(value: float) -> str:
    return f"{value:.6g}"


# --- probabilities --------------------------------------------------------------------------


def _json_candidates(reply: str) -> list[Any]:
    """Every JSON object or array embedded in the reply, in order."""
    decoder = json.JSONDecoder()
    found = []
    for match in re.finditer(r"[\{\[]", reply):
        try:
            value, _ = decoder.raw_decode(reply, match.start())
        except json.JSONDecodeError:
            continue
        found.append(value)
    return found


def _json_value(label: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise ReplyParseError(f"the value given for {label} is not a number: {value!r}")
    if isinstance(value, str):
        match = re.fullmatch(rf"\s*{_VALUE}\s*", value)
        if match is None:
            raise ReplyParseError(f"the value given for {label} is not a number: {value!r}")
        return _number(match["num"], bool(match["pct"]))
    return float(value)


def _json_pairs(
    value: Any, labels: Sequence[str], depth: int = 0
) -> list[tuple[str, float]] | None:
    """Label/value pairs of a JSON object keyed by letters (possibly one level down), or of a
    list of numbers in option order (which must then have one number per option)."""
    if isinstance(value, dict) and value:
        keys = [_LABEL_KEY.match(str(k)) for k in value]
        if all(keys):
            return [
                (m.group(1).upper(), _json_value(m.group(1).upper(), v))
                for m, v in zip(keys, value.values(), strict=True)
                if m is not None
            ]
        if depth == 0:
            for inner in value.values():
                if isinstance(inner, dict | list):
                    pairs = _json_pairs(inner, labels, depth + 1)
                    if pairs is not None:
                        return pairs
        return None
    if (
        isinstance(value, list)
        and value
        and all(isinstance(v, int | float | str) and not isinstance(v, bool) for v in value)
    ):
        try:
            numbers = [_json_value(f"item {i + 1}", v) for i, v in enumerate(value)]
        except ReplyParseError:
            return None
        if len(numbers) != len(labels):
            raise ReplyParseError(
                f"its list has {len(numbers)} probabilities for {len(labels)} options"
            )
        return list(zip(labels, numbers, strict=True))
    return None


def _text_matches(reply: str) -> list[tuple[str, re.Match[str], int]]:
    """Every ``label: value`` match of the text forms, with the offset of its line."""
    found: list[tuple[str, re.Match[str], int]] = []
    offset = 0
    for line in reply.splitlines(keepends=True):
        body = (line.splitlines() or [""])[0]  # the line without its ending, whichever it is
        inline = list(_INLINE.finditer(body))
        if inline:
            found += [(m["label"] or m["plabel"], m, offset) for m in inline]
        else:
            whole = _LINE.match(body)
            if whole is not None:
                found.append((whole["label"], whole, offset))
        offset += len(line)
    return found


def _text_pairs(reply: str) -> list[tuple[str, float]]:
    return [(label, _number(m["num"], bool(m["pct"]))) for label, m, _ in _text_matches(reply)]


def value_spans(reply: str) -> dict[str, tuple[int, int]]:
    """Where in ``reply`` the text form ``A: .85`` writes each label's number (character
    offsets of the number, without a percent sign), for the labels written exactly once in
    that form as a plain decimal. Readers of the tokens behind a number use it."""
    spans: dict[str, list[tuple[int, int]]] = {}
    for label, match, offset in _text_matches(reply):
        if not match["pct"] and re.fullmatch(r"\d*\.?\d+|\d+\.", match["num"]):
            start, end = match.span("num")
            spans.setdefault(label, []).append((offset + start, offset + end))
        else:
            spans.setdefault(label, []).append((-1, -1))
    return {
        label: found[0] for label, found in spans.items() if len(found) == 1 and found[0][0] >= 0
    }


def _from_pairs(
    pairs: Sequence[tuple[str, float]], labels: Sequence[str], tolerance: float
) -> tuple[float, ...]:
    index = {label: i for i, label in enumerate(labels)}
    span = f"{labels[0]}-{labels[-1]}" if len(labels) > 1 else labels[0]
    values: dict[str, float] = {}
    for label, value in pairs:
        if label not in index:
            raise ReplyParseError(
                f"it gives a probability for {label}, but the only options are {span}"
            )
        if not math.isfinite(value):
            raise ReplyParseError(f"the probability of {label} is not a number ({value})")
        if not 0.0 <= value <= 1.0:
            raise ReplyParseError(f"the probability of {label} is {_format(value)}, outside [0, 1]")
        if label in values and not math.isclose(values[label], value, abs_tol=1e-9):
            raise ReplyParseError(
                f"it gives {label} two different probabilities "
                f"({_format(values[label])} and {_format(value)})"
            )
        values[label] = value
    return _normalised([values.get(label) for label in labels], labels, tolerance)


def _normalised(
    values: Sequence[float | None], labels: Sequence[str], tolerance: float
) -> tuple[float, ...]:
    total = math.fsum(v for v in values if v is not None)
    missing = [label for label, v in zip(labels, values, strict=True) if v is None]
    if total == 0.0:
        raise ReplyParseError("all probabilities are zero")
    if missing and abs(total - 1.0) > tolerance:
        raise ReplyParseError(
            f"it gives no probability for {', '.join(missing)} and the others sum to "
            f"{_format(total)}, not 1"
        )
    if abs(total - 1.0) > tolerance:
        raise ReplyParseError(f"the probabilities sum to {_format(total)}, not 1")
    if missing:
        logger.warning("reply leaves out %s; taking them as 0", ", ".join(missing))
    if abs(total - 1.0) > 1e-6:
        logger.warning("probabilities sum to %.6f; renormalising to 1", total)
    return tuple((v or 0.0) / total for v in values)


def parse_probabilities(
    reply: str, labels: Sequence[str], *, tolerance: float = DEFAULT_TOLERANCE
) -> tuple[float, ...]:
    """One probability per label (``A``, ``B``, ...), read from a free-form reply."""
    if not labels:
        raise ValueError("parse_probabilities needs at least one label")
    if not reply.strip():
        raise ReplyParseError("the reply is empty")
    for candidate in _json_candidates(reply):
        pairs = _json_pairs(candidate, labels)
        if pairs is not None:
            return _from_pairs(pairs, labels, tolerance)
    pairs = _text_pairs(reply)
    if not pairs:
        raise ReplyParseError("it contains no probabilities in the form 'A: 0.5'")
    return _from_pairs(pairs, labels, tolerance)


# --- a chosen letter ------------------------------------------------------------------------

_ALONE = re.compile(r"^[\s`'\"*_(\[]*([A-Z])[\s`'\"*_)\].:]*$")
_LEADING = re.compile(r"^[\s`'\"*_(\[]*([A-Z])\**[)\].:](?:\s|$)")
_EXPLICIT = re.compile(
    r"(?i:\b(?:answer|option|choice|select|choose|pick)(?:ed|s)?\b)\s*(?:(?i:is)\s*)?[:=]?\s*"
    r"[`'\"*_(\[]*([A-Z])(?![A-Za-z0-9])"
)


def parse_choice(reply: str, labels: Sequence[str]) -> int:
    """Index of the single option letter a reply picks."""
    text = reply.strip()
    if not text:
        raise ReplyParseError("the reply is empty")
    first_line = text.splitlines()[0]
    letter = None
    for pattern in (_ALONE, _LEADING):
        match = pattern.match(first_line)
        if match is not None:
            letter = match.group(1)
            break
    if letter is None:
        named = {m.group(1) for m in _EXPLICIT.finditer(text)}
        if len(named) > 1:
            raise ReplyParseError(f"it names several options ({', '.join(sorted(named))})")
        if not named:
            raise ReplyParseError("it does not start with an option letter")
        (letter,) = named
    if letter not in labels:
        raise ReplyParseError(f"{letter} is not one of the options {', '.join(labels)}")
    return list(labels).index(letter)


# --- a list of items (intents) --------------------------------------------------------------

_ITEM = re.compile(
    r"^\s*(?:[-*\u2022]|\d+\s*[.):]|\(?[A-Za-z][.)]|(?i:intent|goal)\s*\d+\s*[:.)\-])\s*(.+?)\s*$"
)
_JSON_ITEM_KEYS = ("intent", "goal", "description", "text")


def _clean_item(text: str) -> str:
    return re.sub(r"\s+", " ", text.replace("**", "").strip().strip("\"'`")).strip()


def _json_items(reply: str) -> list[str] | None:
    for candidate in _json_candidates(reply):
        if isinstance(candidate, dict) and len(candidate) == 1:
            (candidate,) = candidate.values()
        if not isinstance(candidate, list) or not candidate:
            continue
        items = []
        for entry in candidate:
            if isinstance(entry, str):
                items.append(entry)
            elif isinstance(entry, dict):
                texts = [entry[k] for k in _JSON_ITEM_KEYS if isinstance(entry.get(k), str)]
                text = texts[0] if texts else None
                if text is None:
                    break
                items.append(text)
            else:
                break
        else:
            return items
    return None


def parse_items(reply: str, *, max_items: int, max_chars: int = 200) -> tuple[str, ...]:
    """Distinct items of a numbered or bulleted list (or a JSON list), at most ``max_items``."""
    if not reply.strip():
        raise ReplyParseError("the reply is empty")
    raw = _json_items(reply)
    if raw is None:
        raw = [m.group(1) for m in map(_ITEM.match, reply.splitlines()) if m is not None]
    if not raw:
        lines = [line for line in reply.splitlines() if line.strip()]
        if len(lines) != 1:
            raise ReplyParseError("it is not a numbered list")
        raw = lines
    items: list[str] = []
    seen: set[str] = set()
    for text in map(_clean_item, raw):
        if not text or text.casefold() in seen:
            continue
        if len(text) > max_chars:
            raise ReplyParseError(f"item {len(items) + 1} is longer than {max_chars} characters")
        seen.add(text.casefold())
        items.append(text)
    if not items:
        raise ReplyParseError("its list is empty")
    if len(items) > max_items:
        logger.warning("reply lists %d items; keeping the first %d", len(items), max_items)
    return tuple(items[:max_items])


# --- one sentence (a question, an instruction, an analysis) ---------------------------------

_LEAD_LABEL = re.compile(
    r"^(?i:(?:clarification\s+|clarifying\s+|new\s+|rewritten\s+|updated\s+)?"
    r"(?:question|instruction|analysis))\s*:\s*"
)


def parse_text(reply: str, *, max_chars: int, first_paragraph: bool = True) -> str:
    """The reply's text without wrapping quotes or a leading ``Question:``-style label."""
    text = reply.strip()
    if first_paragraph:
        text = re.split(r"\n\s*\n", text, maxsplit=1)[0]
    text = _LEAD_LABEL.sub("", text.strip()).strip().strip("\"'`*").strip()
    text = re.sub(r"[ \t]+", " ", text)
    if not text:
        raise ReplyParseError("the reply is empty")
    if len(text) > max_chars:
        raise ReplyParseError(f"it is longer than {max_chars} characters")
    return text
