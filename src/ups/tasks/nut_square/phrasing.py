"""How users ask for the square-nut task: the phrasebook the verifier's training data is
generated from (:mod:`ups.verify.adaptation.grammar`).

"left" / "right" is where the handle points in the camera image. A clock face lies on the image
(9 o'clock left, 3 o'clock right); a rotation is a quarter turn of the handle from 12 o'clock
(counter-clockwise ends left, clockwise right), a convention of ours since the nut's starting
yaw varies.
"""

from __future__ import annotations

import random
from collections.abc import Mapping

from ups.verify.adaptation.grammar import (
    NAUTICAL,
    OTHER,
    compass,
    handedness,
    pick,
    rotation,
)

VERBS = ("put", "place", "set", "fit", "slide", "lower", "seat", "mount", "position", "get")
OBJECTS = (
    "the nut",
    "the square nut",
    "the metal nut",
    "the square ring",
    "that nut",
    "the nut with the handle",
    "the square piece",
)
DESTINATIONS = (
    "on the peg",
    "onto the peg",
    "over the peg",
    "onto the square peg",
    "on the post",
    "onto the pole",
    "down on the peg",
    "around the peg",
)
CLOCK = {"left": ("9", "nine", "8", "eight", "10", "ten"), "right": ("3", "three", "2", "two", "4")}


class NutSquarePhrasebook:
    task = "nut_square"
    straightforward_families: Mapping[str, float] = {
        "direction": 1.0,
        "clock": 1.5,
        "rotation": 1.5,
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
        "left": "Place the nut on the peg with its handle facing left.",
        "right": "Place the nut on the peg with its handle facing right.",
    }
    choices: Mapping[str, str] = {
        "left": "the handle facing left",
        "right": "the handle facing right",
    }

    def request(self, rng: random.Random, family: str, side: str | None) -> str:
        goal = self._goal(rng, family, side)
        verb = f"{pick(rng, VERBS)} {pick(rng, OBJECTS)} {pick(rng, DESTINATIONS)}"
        if not goal:
            return verb
        if family != "bare" and rng.random() < 0.15:
            return f"{goal}: {verb}"
        comma = family == "indifferent" or rng.random() < 0.4
        return f"{verb}, {goal}" if comma else f"{verb} {goal}"

    def _goal(self, rng: random.Random, family: str, side: str | None) -> str:
        if side is None:
            return _ambiguous_goal(rng, family)
        other = OTHER[side]
        if family == "direction":
            return pick(
                rng,
                (
                    f"with the handle facing {side}",
                    f"so the handle points {side}",
                    f"with its handle to the {side}",
                    f"handle pointing {side}",
                    f"so that the handle ends up on the {side} side",
                    f"with the handle turned {side}",
                    f"handle to the {side}",
                    f"and make the handle stick out to the {side}",
                    f"{side}-facing handle",
                ),
            )
        if family == "clock":
            hour = pick(rng, CLOCK[side])
            return pick(
                rng,
                (
                    f"with the handle at {hour} o'clock",
                    f"so the handle points to {hour} o'clock",
                    f"handle toward the {hour} o'clock position",
                    f"with its handle pointing at {hour} o'clock",
                    f"so the handle sits at the {hour} o'clock mark",
                ),
            )
        if family == "rotation":
            turn = rotation(rng, side)
            return pick(
                rng,
                (
                    f"after rotating it a quarter turn {turn}",
                    f"turned {turn} first",
                    f"with a {turn} twist",
                    f"rotating the handle {turn}",
                    f"after giving it a {turn} turn",
                    f"handle rotated {turn}",
                ),
            )
        if family == "compass":
            heading = compass(rng, side) if rng.random() < 0.7 else NAUTICAL[side]
            return pick(
                rng,
                (
                    f"with the handle pointing {heading}",
                    f"handle facing {heading}",
                    f"so the handle faces {heading}",
                    f"with the handle toward {heading}",
                ),
            )
        if family == "hand":
            if rng.random() < 0.4:
                return pick(
                    rng,
                    (
                        f"with the handle toward my {side} hand",
                        f"handle on my {side}-hand side",
                        f"so I can grab the handle with my {side} hand",
                        f"with the handle by my {side} hand",
                    ),
                )
            person, reference = handedness(rng, side)
            return pick(
                rng,
                (
                    f"with the handle toward {reference}, {person}",
                    f"so the handle is on the side of {reference} ({person})",
                    f"{person}, so point the handle toward {reference}",
                ),
            )
        if family == "spatial":
            return pick(
                rng,
                (
                    f"with the handle away from the {other} side",
                    f"so the handle doesn't point {other}",
                    f"with the handle pointing toward the {side} edge of the table",
                    f"with the handle on the opposite side from the {other}",
                    f"but the handle must not face {other}",
                    f"handle anywhere but {other}",
                    f"with the handle closest to the {side} edge",
                    f"not with the handle {other}",
                ),
            )
        raise ValueError(f"nut_square has no straightforward family '{family}'")


def _ambiguous_goal(rng: random.Random, family: str) -> str:
    if family == "bare":
        return ""
    if family == "indifferent":
        return pick(
            rng,
            (
                "either way round is fine",
                "the handle can point either way",
                "I don't mind which way the handle faces",
                "handle direction doesn't matter",
                "whichever way the handle ends up",
                "left or right, your call",
                "any orientation of the handle works",
                "the handle side is up to you",
            ),
        )
    if family == "underspecified":
        return pick(
            rng,
            (
                "after turning it a bit",
                "with the handle pointing to one side",
                "with the handle toward my dominant hand",
                "the way it should be",
                "with the handle sideways",
                "rotating it as needed",
                "handle pointing the usual way",
                "the right way round",
            ),
        )
    raise ValueError(f"nut_square has no ambiguous family '{family}'")
