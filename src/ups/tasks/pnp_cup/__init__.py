"""The paper's hardware PnP Cup task, narration-only: put the cup in the left ("clean") or the
right ("dirty") bin. It has no simulator here; the narration-level benchmark runs it from its
instruction table and outcome sentences."""

from __future__ import annotations

from importlib import resources

from ups.outcomes import ANY_INTENT, Outcome, PhaseOutcomes, TaskOutcomes
from ups.tasks.base import IncapabilityTarget, Task
from ups.tasks.instructions import INSTRUCTIONS_FILE, SplitSpec, load_instructions
from ups.tasks.pnp_cup.phrasing import PnpCupPhrasebook

NAME = "pnp_cup"

OUTCOMES = TaskOutcomes(
    (
        PhaseOutcomes(
            "grasp",
            (
                Outcome("grasp", "The robot grasps the cup and lifts it.", ANY_INTENT),
                Outcome("miss", "The robot fails to grasp the cup.", frozenset()),
            ),
        ),
        PhaseOutcomes(
            "place",
            (
                Outcome("left", "The robot places the cup in the left bin.", frozenset({"left"})),
                Outcome(
                    "right", "The robot places the cup in the right bin.", frozenset({"right"})
                ),
                Outcome("drop", "The robot drops the cup beside the bins.", frozenset()),
            ),
        ),
    )
)

TASK = Task(
    name=NAME,
    title="PnP Cup (hardware task of the paper, narration only)",
    outcomes=OUTCOMES,
    instructions=load_instructions(NAME, resources.files(__name__) / INSTRUCTIONS_FILE),
    # 40 instructions per category: too few for disjoint splits of 40 + 20, so they are reused.
    splits=SplitSpec(n_calibration=40, n_test=20, disjoint=False),
    # The paper's hardware calibration split: 2/40 grasping and 10/40 placing failures.
    incapability={
        "grasp": IncapabilityTarget(rate=2 / 40, success_weight=0.85),
        "place": IncapabilityTarget(rate=10 / 40, success_weight=0.45),
    },
    phrasebook=PnpCupPhrasebook(),
)
