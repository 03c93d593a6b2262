"""How users ask for the Insert Block task: the phrasebook the verifier's training data is
generated from (:mod:`ups.verify.adaptation.grammar`). The two target holes are the top-left
("left": north-west, 10-11 o'clock) and the top-right ("right": north-east, 1-2 o'clock)."""

from __future__ import annotations

import random
from collections.abc import Mapping

from ups.verify.adaptation.grammar import NAUTICAL, OTHER, handedness, pick

VERBS = ("insert", "put", "plug", "slot", "stick", "fit", "push", "place", "seat", "set")
OBJECTS = (
    "the block",
    "the purple block",
    "the table leg",
    "the purple leg",
    "the purple piece",
    "the leg",
    "this block",
)
HOLES = ("hole", "hole", "socket", "slot", "opening")
CLOCK = {"left": ("10", "ten", "11", "eleven"), "right": ("1", "one", "2", "two")}
CORNER = {
    "left": ("north-west", "northwest", "west", "NW"),
    "right": ("north-east", "northeast", "east", "NE"),
}


class InsertBlockPhrasebook:
    task = "insert_block"
    straightforward_families: Mapping[str, float] = {
        "direction": 1.0,
        "clock": 1.5,
        "compass": 1.0,
        "hand": 1.5,
        "spatial": 1.5,
    }
    ambiguous_families: Mapping[str, float] = {
        "bare": 1.0,
        "indifferent": 1.0,
        "underspecified": 1.0,
    }
    intents: Mapping[str, str] = {
        "left": "Insert the block into the left hole.",
        "right": "Insert the block into the right hole.",
    }
    choices: Mapping[str, str] = {"left": "the left hole", "right": "the right hole"}

    def request(self, rng: random.Random, family: str, side: str | None) -> str:
        verb = f"{pick(rng, VERBS)} {pick(rng, OBJECTS)}"
        return f"{verb} {self._goal(rng, family, side, pick(rng, HOLES))}"

    def _goal(self, rng: random.Random, family: str, side: str | None, h: str) -> str:
        if side is None:
            return _ambiguous_goal(rng, family, h)
        other = OTHER[side]
        if family == "direction":
            return pick(
                rng,
                (
                    f"into the {side} {h}",
                    f"in the top {side} {h}",
                    f"into the top-{side} {h}",
                    f"in the {h} on the {side}",
                    f"into the upper {side} {h}",
                    f"into the {side}-hand {h}",
                ),
            )
        if family == "clock":
            hour = pick(rng, CLOCK[side])
            return pick(
                rng,
                (
                    f"into the {h} at {hour} o'clock",
                    f"in the {hour} o'clock {h}",
                    f"into the {h} at the {hour} o'clock position",
                ),
            )
        if family == "compass":
            if rng.random() < 0.3:
                return f"in the {NAUTICAL[side]} {h}"
            corner = pick(rng, CORNER[side])
            return pick(rng, (f"into the {corner} {h}", f"in the {h} in the {corner} corner"))
        if family == "hand":
            if rng.random() < 0.4:
                return pick(
                    rng,
                    (
                        f"into the {h} on my {side}-hand side",
                        f"in the {h} by my {side} hand",
                        f"into the {h} nearest my {side} hand",
                    ),
                )
            person, reference = handedness(rng, side)
            return pick(
                rng,
                (
                    f"into the {h} on the side of {reference}, {person}",
                    f"in the {h} closer to {reference} ({person})",
                ),
            )
        if family == "spatial":
            return pick(
                rng,
                (
                    f"into the top {h} that isn't on the {other}",
                    f"but not the {other} {h}",
                    f"into the {h} farther from the {other} edge",
                    f"in the top {h} closest to the {side} edge",
                    f"into the other top {h}, not the {other} one",
                    f"in the {side}most top {h}",
                ),
            )
        raise ValueError(f"insert_block has no straightforward family '{family}'")


def _ambiguous_goal(rng: random.Random, family: str, h: str) -> str:
    if family == "bare":
        return pick(
            rng, (f"into a {h}", f"into one of the top {h}s", "in the base", f"into a top {h}")
        )
    if family == "indifferent":
        return pick(
            rng,
            (
                f"into either top {h}",
                f"in whichever top {h} you like",
                f"into any of the two top {h}s",
                f"left or right {h}, your pick",
                f"into a top {h}, I don't mind which",
            ),
        )
    if family == "underspecified":
        return pick(
            rng,
            (
                f"into the {h} where it belongs",
                f"into the correct {h}",
                f"in the {h} near my dominant hand",
                f"into the usual {h}",
                f"in the proper {h}",
                f"into the {h} on the side",
            ),
        )
    raise ValueError(f"insert_block has no ambiguous family '{family}'")
