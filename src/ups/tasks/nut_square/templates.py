"""The outcome sentences of the square-nut task, phase by phase, and the intents they achieve.

The narrator (:mod:`ups.tasks.nut_square.narrator`) speaks exactly these sentences about the
simulator's (or a world model's) observations, and the narration-level benchmark draws them
from its outcome model, so episodes from either source look alike to the verifier. ``left`` /
``right``: the direction the nut's handle points, as seen from the agentview camera, once the
nut sits on the peg (:mod:`ups.tasks.nut_square.outcomes`).
"""

from __future__ import annotations

from ups.outcomes import ANY_INTENT, Outcome, PhaseOutcomes, TaskOutcomes

NAME = "nut_square"

OUTCOMES = TaskOutcomes(
    (
        PhaseOutcomes(
            "grasp",
            (
                Outcome(
                    "grasp", "The robot grasps the nut by its handle and lifts it.", ANY_INTENT
                ),
                Outcome("miss", "The robot fails to grasp the nut.", frozenset()),
            ),
        ),
        PhaseOutcomes(
            "place",
            (
                Outcome(
                    "left",
                    "The robot places the nut on the peg with its handle facing left.",
                    frozenset({"left"}),
                ),
                Outcome(
                    "right",
                    "The robot places the nut on the peg with its handle facing right.",
                    frozenset({"right"}),
                ),
                Outcome("drop", "The robot drops the nut next to the peg.", frozenset()),
            ),
        ),
    )
)
PHASES: tuple[str, ...] = OUTCOMES.names
