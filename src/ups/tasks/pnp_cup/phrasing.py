"""How users ask for the PnP Cup task: the phrasebook the verifier's training data is generated
from (:mod:`ups.verify.adaptation.grammar`). The left bin is the clean one (pink tag), the right
bin the dirty one (yellow tag), as in the paper's hardware setup."""

from __future__ import annotations

import random
from collections.abc import Mapping

from ups.verify.adaptation.grammar import NAUTICAL, OTHER, compass, handedness, pick

VERBS = ("put", "place", "move", "set", "stash", "transfer", "bring", "take", "store", "pop")
OBJECTS = ("the cup", "the green cup", "the mug", "this cup", "the little cup", "the green mug")
CONTAINERS = ("bin", "bin", "box", "basket", "container", "tub")
CLOCK = {"left": ("9", "nine", "8", "eight", "10"), "right": ("3", "three", "4", "four", "2")}
PROPERTY = {
    "left": (
        "in the clean {c}",
        "into the {c} for clean dishes",
        "in the {c} marked clean",
        "in the {c} with the pink tag",
        "into the pink-labelled {c}",
        "in the {c} for washed cups",
        "it's clean|in the matching {c}",
        "it has just been washed|into the {c} for clean things",
    ),
    "right": (
        "in the dirty {c}",
        "into the {c} for dirty dishes",
        "in the {c} marked dirty",
        "in the {c} with the yellow tag",
        "into the yellow-labelled {c}",
        "in the {c} for used cups",
        "it's dirty|in the matching {c}",
        "it still needs washing|into the {c} for dirty things",
    ),
}


class PnpCupPhrasebook:
    task = "pnp_cup"
    straightforward_families: Mapping[str, float] = {
        "direction": 1.0,
        "clock": 1.5,
        "compass": 1.0,
        "hand": 1.5,
        "spatial": 1.5,
        "property": 1.5,
    }
    ambiguous_families: Mapping[str, float] = {
        "bare": 1.0,
        "indifferent": 1.0,
        "underspecified": 1.0,
    }
    intents: Mapping[str, str] = {
        "left": "Put the cup in the left bin, the clean one.",
        "right": "Put the cup in the right bin, the dirty one.",
    }
    choices: Mapping[str, str] = {
        "left": "the left bin (the clean one)",
        "right": "the right bin (the dirty one)",
    }

    def request(self, rng: random.Random, family: str, side: str | None) -> str:
        container = pick(rng, CONTAINERS)
        goal = self._goal(rng, family, side, container)
        verb = f"{pick(rng, VERBS)} {pick(rng, OBJECTS)}"
        if "|" in goal:  # a remark about the cup, then where it goes
            remark, goal = goal.split("|")
            return (
                f"{remark}, so {verb} {goal}" if rng.random() < 0.5 else f"{verb} {goal}; {remark}"
            )
        return f"{verb}, {goal}" if rng.random() < 0.25 else f"{verb} {goal}"

    def _goal(self, rng: random.Random, family: str, side: str | None, c: str) -> str:
        if side is None:
            return _ambiguous_goal(rng, family, c)
        other = OTHER[side]
        if family == "direction":
            return pick(
                rng,
                (
                    f"in the {side} {c}",
                    f"into the {c} on the {side}",
                    f"in the {side}-hand {c}",
                    f"into the {side} one",
                    f"in the {c} to the {side}",
                    f"into the {c} on your {side}",
                    f"over to the {side} {c}",
                ),
            )
        if family == "clock":
            hour = pick(rng, CLOCK[side])
            return pick(
                rng,
                (
                    f"in the {c} at {hour} o'clock",
                    f"into the {c} at the {hour} o'clock position",
                    f"in the {hour} o'clock {c}",
                    f"to the {c} sitting at {hour} o'clock",
                ),
            )
        if family == "compass":
            if rng.random() < 0.3:
                return pick(
                    rng, (f"in the {NAUTICAL[side]} {c}", f"into the {NAUTICAL[side]}-side {c}")
                )
            heading = "west" if side == "left" else "east"
            return pick(
                rng,
                (
                    f"in the {heading} {c}",
                    f"into the {c} on the {heading} side",
                    f"in the {heading}ern {c}",
                    f"into the {c} {compass(rng, side)}",
                ),
            )
        if family == "hand":
            if rng.random() < 0.4:
                return pick(
                    rng,
                    (
                        f"in the {c} by my {side} hand",
                        f"into the {c} on my {side}-hand side",
                        f"in the {c} nearest my {side} hand",
                    ),
                )
            person, reference = handedness(rng, side)
            return pick(
                rng,
                (
                    f"in the {c} on the side of {reference}, {person}",
                    f"into the {c} closer to {reference} ({person})",
                ),
            )
        if family == "spatial":
            return pick(
                rng,
                (
                    f"in the {c} that isn't on the {other}",
                    f"but not in the {other} {c}",
                    f"into the {c} farther from the {other} edge",
                    f"in the {c} closest to the {side} edge of the table",
                    f"into the other {c}, not the {other} one",
                    f"in the {side}most {c}",
                    f"anywhere but the {other} {c}",
                ),
            )
        if family == "property":
            return pick(rng, PROPERTY[side]).format(c=c)
        raise ValueError(f"pnp_cup has no straightforward family '{family}'")


def _ambiguous_goal(rng: random.Random, family: str, c: str) -> str:
    plural = f"{c}es" if c == "box" else f"{c}s"
    if family == "bare":
        return pick(
            rng, (f"in a {c}", f"into one of the {plural}", f"in the {c}", f"away in a {c}")
        )
    if family == "indifferent":
        return pick(
            rng,
            (
                f"in either {c}",
                f"into whichever {c} you like",
                f"in any {c}, I don't mind which",
                "in one of the two, either works",
                "clean or dirty side, doesn't matter",
                f"in a {c}, your choice",
                f"left or right {c}, up to you",
            ),
        )
    if family == "underspecified":
        return pick(
            rng,
            (
                f"in the {c} where it belongs",
                f"in the correct {c}",
                f"in the {c} near my dominant hand",
                f"into the usual {c}",
                f"I'm not sure whether it's clean|in a {c}",
                f"in the appropriate {c}",
                f"into the {c} on the side",
            ),
        )
    raise ValueError(f"pnp_cup has no ambiguous family '{family}'")
