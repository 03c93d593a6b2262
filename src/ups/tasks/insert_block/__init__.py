"""The paper's hardware Insert Block task (M = 3 phases), narration-only: insert the purple
block into the top-left or the top-right hole. It has no simulator here; the narration-level
benchmark runs it from its instruction table and outcome sentences."""

from __future__ import annotations

from importlib import resources

from ups.outcomes import ANY_INTENT, Outcome, PhaseOutcomes, TaskOutcomes
from ups.tasks.base import IncapabilityTarget, Task
from ups.tasks.insert_block.phrasing import InsertBlockPhrasebook
from ups.tasks.instructions import INSTRUCTIONS_FILE, SplitSpec, load_instructions

NAME = "insert_block"

OUTCOMES = TaskOutcomes(
    (
        PhaseOutcomes(
            "grasp",
            (
                Outcome("grasp", "The robot grasps the purple block and lifts it.", ANY_INTENT),
                Outcome("miss", "The robot fails to grasp the purple block.", frozenset()),
            ),
        ),
        PhaseOutcomes(
            "carry",
            (
                Outcome(
                    "carry", "The robot carries the block upright above the tabletop.", ANY_INTENT
                ),
                Outcome("tip", "The robot tips the block over onto the tabletop.", frozenset()),
            ),
        ),
        PhaseOutcomes(
            "insert",
            (
                Outcome(
                    "left", "The robot inserts the block into the left hole.", frozenset({"left"})
                ),
                Outcome(
                    "right",
                    "The robot inserts the block into the right hole.",
                    frozenset({"right"}),
                ),
                Outcome(
                    "miss", "The robot misses the hole and the block falls beside it.", frozenset()
                ),
            ),
        ),
    )
)

TASK = Task(
    name=NAME,
    title="Insert Block (hardware task of the paper, narration only)",
    outcomes=OUTCOMES,
    instructions=load_instructions(NAME, resources.files(__name__) / INSTRUCTIONS_FILE),
    # 20 instructions per category, reused across the 40 + 20 pairs of each split.
    splits=SplitSpec(n_calibration=40, n_test=20, disjoint=False),
    # The paper's hardware calibration split: 2/40 grasping and 10/40 insertion failures; the
    # block is almost never tipped while carried.
    incapability={
        "grasp": IncapabilityTarget(rate=2 / 40, success_weight=0.85),
        "carry": IncapabilityTarget(rate=0.005, success_weight=0.9),
        "insert": IncapabilityTarget(rate=10 / 40, success_weight=0.4),
    },
    phrasebook=InsertBlockPhrasebook(),
)
