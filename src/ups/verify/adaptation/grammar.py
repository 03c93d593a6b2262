"""A grammar of user instructions: what the adapted verifier learns to read.

An instruction is generated from (task, intent, phrasing family): the task's phrasebook writes
the request itself (a verb phrase and a goal clause that names the side through one family, or
no side for an ambiguous request), then a register wrapper (polite / neutral / terse) and
sometimes typos are applied. Every task uses the two intents ``left`` and ``right``.

Conventions shared by every task (our own reading of the tasks, not of the paper's tables): the
user watches from the camera, so "my left" is image left; a clock face lies on the image with 12
away from the viewer (9 o'clock is left, 3 o'clock right); on a compass north is away from the
viewer (west left, east right; nautical port left, starboard right); a "dominant hand" without
a handedness leaves the side open, with one ("I'm left-handed") it names a side.

The grammar generates training data only: nothing in the scoring path reads it.
"""

from __future__ import annotations

import random
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol, TypeVar

from ups.types import Category

SIDES: tuple[str, str] = ("left", "right")
OTHER: Mapping[str, str] = {"left": "right", "right": "left"}
T = TypeVar("T")

CCW = ("counter-clockwise", "counterclockwise", "anticlockwise", "anti-clockwise", "CCW")
CW = ("clockwise", "clock-wise", "CW", "the way clock hands turn")
WEST = ("west", "westward", "due west", "to the west", "the west side")
EAST = ("east", "eastward", "due east", "to the east", "the east side")
NAUTICAL = {"left": "port", "right": "starboard"}


def pick(rng: random.Random, choices: Sequence[T]) -> T:
    return choices[rng.randrange(len(choices))]


def weighted(rng: random.Random, weights: Mapping[str, float]) -> str:
    names = list(weights)
    return rng.choices(names, [weights[n] for n in names])[0]


def compass(rng: random.Random, side: str) -> str:
    return pick(rng, WEST if side == "left" else EAST)


def rotation(rng: random.Random, side: str) -> str:
    """A quarter turn of the handle from 12 o'clock: counter-clockwise ends left."""
    return pick(rng, CCW if side == "left" else CW)


def handedness(rng: random.Random, side: str) -> tuple[str, str]:
    """A statement of the user's handedness and a reference to one of their hands, which
    together name ``side``: ("I'm left-handed", "my dominant hand") names left."""
    hand = pick(rng, ("dominant", "writing", "stronger", "off", "weaker", "other"))
    owner = side if hand in ("dominant", "writing", "stronger") else OTHER[side]
    person = pick(
        rng,
        (
            f"I'm {owner}-handed",
            f"I am {owner}-handed",
            f"I write with my {owner} hand",
            "I'm a lefty" if owner == "left" else "I'm a righty",
            f"as a {owner}-hander",
        ),
    )
    reference = {
        "dominant": "my dominant hand",
        "writing": "the hand I write with",
        "stronger": "my stronger hand",
        "off": "my off hand",
        "weaker": "my weaker hand",
        "other": "my non-dominant hand",
    }[hand]
    return person, reference


class Phrasebook(Protocol):
    """How the instructions of one task are phrased (each task provides one)."""

    @property
    def task(self) -> str: ...

    @property
    def straightforward_families(self) -> Mapping[str, float]:
        """Phrasing families that name a side, with their share of the data."""
        ...

    @property
    def ambiguous_families(self) -> Mapping[str, float]:
        """Families that leave the side open (no cue, "either is fine", a cue that does not
        settle it), with their share of the ambiguous data."""
        ...

    @property
    def intents(self) -> Mapping[str, str]:
        """The canonical wording of each intent, as an instruction: what the adapted model
        lists as hypotheses, is asked about in the intent-conditioned prompt, and writes when
        it rewrites a clarified instruction."""
        ...

    @property
    def choices(self) -> Mapping[str, str]:
        """How a clarifying question names each intent ("the left bin")."""
        ...

    def request(self, rng: random.Random, family: str, side: str | None) -> str:
        """The request of one family, naming ``side`` (``None`` for an ambiguous family)."""
        ...


@dataclass(frozen=True)
class GeneratedInstruction:
    task: str
    text: str
    intents: tuple[str, ...]
    """The plausible intents: one for a straightforward instruction, both for an ambiguous."""
    family: str
    register: str
    typo: bool

    @property
    def category(self) -> Category:
        return Category.STRAIGHTFORWARD if len(self.intents) == 1 else Category.AMBIGUOUS


POLITE_OPENINGS = (
    "could you please ",
    "would you kindly ",
    "please ",
    "can you ",
    "would you ",
    "i'd appreciate it if you could ",
    "hey robot, could you ",
    "when you get a chance, ",
    "if you don't mind, ",
    "be a dear and ",
)
POLITE_CLOSINGS = (
    ", please.",
    ", thanks!",
    ". Thank you.",
    ", thank you so much.",
    ", if you can.",
)
NEUTRAL_OPENINGS = (
    "",
    "",
    "",
    "now ",
    "next, ",
    "ok, ",
    "robot, ",
    "go ahead and ",
    "i want you to ",
)
_TERSE_DROPS = re.compile(r"\b(the|a|an|please|so that|so|with its|with)\b ")
_KEYS = "qwertyuiopasdfghjklzxcvbnm"


def with_register(rng: random.Random, text: str) -> tuple[str, str]:
    """``text`` in a polite (35%), terse (20%) or neutral register."""
    draw = rng.random()
    if draw < 0.35:
        opening = pick(rng, POLITE_OPENINGS)
        asks = opening.startswith(("could", "would", "can", "hey"))
        closing = "?" if asks and rng.random() < 0.6 else pick(rng, POLITE_CLOSINGS)
        return opening + text + closing, "polite"
    if draw < 0.55:
        terse = re.sub(r"\s+", " ", _TERSE_DROPS.sub("", text)).strip(" ,")
        return terse + pick(rng, ("", ".", "!", " now")), "terse"
    return pick(rng, NEUTRAL_OPENINGS) + text + pick(rng, (".", ".", "", "!")), "neutral"


def with_typos(rng: random.Random, text: str) -> str:
    """One or two typing slips: swapped, dropped, doubled or wrong letters inside words."""
    words = text.split(" ")
    for _ in range(pick(rng, (1, 1, 2))):
        position = rng.randrange(len(words))
        word = words[position]
        if len(word) < 4 or not word.isalpha():
            continue
        i = rng.randrange(1, len(word) - 2)
        slip = rng.random()
        if slip < 0.3:
            word = word[:i] + word[i + 1] + word[i] + word[i + 2 :]
        elif slip < 0.55:
            word = word[:i] + word[i + 1 :]
        elif slip < 0.8:
            word = word[:i] + word[i] + word[i:]
        else:
            word = word[:i] + pick(rng, _KEYS) + word[i + 1 :]
        words[position] = word
    return " ".join(words)


def compose(
    rng: random.Random, book: Phrasebook, family: str, side: str | None
) -> GeneratedInstruction:
    """One instruction of ``family`` naming ``side`` (or none), with register and slips."""
    text, register = with_register(rng, book.request(rng, family, side))
    typo = rng.random() < 0.15
    if typo:
        text = with_typos(rng, text)
    if rng.random() < 0.85:
        text = text[:1].upper() + text[1:]
    intents = SIDES if side is None else (side,)
    return GeneratedInstruction(book.task, text, intents, family, register, typo)


def generate(
    rng: random.Random, books: Sequence[Phrasebook], n: int, *, p_ambiguous: float = 0.4
) -> list[GeneratedInstruction]:
    """``n`` instructions, tasks drawn uniformly, families by their weights."""
    result = []
    for _ in range(n):
        book = pick(rng, books)
        if rng.random() < p_ambiguous:
            result.append(compose(rng, book, weighted(rng, book.ambiguous_families), None))
        else:
            family = weighted(rng, book.straightforward_families)
            result.append(compose(rng, book, family, pick(rng, SIDES)))
    return result
