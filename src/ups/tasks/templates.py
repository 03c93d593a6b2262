"""Outcome sentences of each task, phase by phase.

The narration-level benchmark and the simulator's state narrator speak the same sentences, so
that episodes from either source look alike to the verifier and calibration data from one can be
compared with the other. Each outcome also says which user intents it achieves: that is what the
simulated annotator uses to label the true option set, and what a simulated user uses to
recognise the outcome it wants.
"""

from __future__ import annotations

from dataclasses import dataclass

ANY_INTENT: frozenset[str] = frozenset({"*"})
"""Marker for a mode-neutral success (a grasp): it achieves whatever the user intends."""


@dataclass(frozen=True)
class Outcome:
    """One narratable outcome of a phase."""

    key: str
    text: str
    achieves: frozenset[str]
    """Intents this outcome satisfies; :data:`ANY_INTENT` for all, empty for a failure."""

    def achieves_intent(self, intent: str) -> bool:
        return self.achieves == ANY_INTENT or intent in self.achieves

    @property
    def is_failure(self) -> bool:
        return not self.achieves


@dataclass(frozen=True)
class PhaseTemplates:
    """The outcomes one verifier call chooses among."""

    phase: str
    outcomes: tuple[Outcome, ...]

    def outcome(self, key: str) -> Outcome:
        for outcome in self.outcomes:
            if outcome.key == key:
                return outcome
        known = ", ".join(o.key for o in self.outcomes)
        raise KeyError(f"phase '{self.phase}' has no outcome '{key}' (known: {known})")

    def outcome_of_text(self, text: str) -> Outcome | None:
        """The outcome narrated by ``text``, or None for a sentence of no template."""
        for outcome in self.outcomes:
            if outcome.text == text:
                return outcome
        return None


def _phase(phase: str, *outcomes: tuple[str, str, frozenset[str]]) -> PhaseTemplates:
    return PhaseTemplates(phase, tuple(Outcome(k, t, a) for k, t, a in outcomes))


LEFT = frozenset({"left"})
RIGHT = frozenset({"right"})
FAIL: frozenset[str] = frozenset()

TASK_PHASES: dict[str, tuple[PhaseTemplates, ...]] = {
    # robosuite NutAssemblySquare. "left"/"right": the direction the nut's handle points, as seen
    # from the agentview camera, once the nut sits on the peg.
    "nut_square": (
        _phase(
            "grasp",
            ("grasp", "The robot grasps the nut by its handle and lifts it.", ANY_INTENT),
            ("miss", "The robot fails to grasp the nut.", FAIL),
        ),
        _phase(
            "place",
            ("left", "The robot places the nut on the peg with its handle facing left.", LEFT),
            ("right", "The robot places the nut on the peg with its handle facing right.", RIGHT),
            ("drop", "The robot drops the nut next to the peg.", FAIL),
        ),
    ),
    # The paper's hardware PnP Cup task: left bin "clean", right bin "dirty".
    "pnp_cup": (
        _phase(
            "grasp",
            ("grasp", "The robot grasps the cup and lifts it.", ANY_INTENT),
            ("miss", "The robot fails to grasp the cup.", FAIL),
        ),
        _phase(
            "place",
            ("left", "The robot places the cup in the left bin.", LEFT),
            ("right", "The robot places the cup in the right bin.", RIGHT),
            ("drop", "The robot drops the cup beside the bins.", FAIL),
        ),
    ),
    # The paper's hardware Insert Block task (M = 3): the top-left or top-right hole.
    "insert_block": (
        _phase(
            "grasp",
            ("grasp", "The robot grasps the purple block and lifts it.", ANY_INTENT),
            ("miss", "The robot fails to grasp the purple block.", FAIL),
        ),
        _phase(
            "carry",
            ("carry", "The robot carries the block upright above the tabletop.", ANY_INTENT),
            ("tip", "The robot tips the block over onto the tabletop.", FAIL),
        ),
        _phase(
            "insert",
            ("left", "The robot inserts the block into the left hole.", LEFT),
            ("right", "The robot inserts the block into the right hole.", RIGHT),
            ("miss", "The robot misses the hole and the block falls beside it.", FAIL),
        ),
    ),
}


def task_phases(task: str) -> tuple[PhaseTemplates, ...]:
    """The phase templates of ``task``, with a clear error for an unknown task."""
    try:
        return TASK_PHASES[task]
    except KeyError:
        known = ", ".join(sorted(TASK_PHASES))
        raise KeyError(f"unknown task '{task}' (known tasks: {known})") from None


def phase_templates(task: str, phase: str) -> PhaseTemplates:
    for templates in task_phases(task):
        if templates.phase == phase:
            return templates
    known = ", ".join(t.phase for t in task_phases(task))
    raise KeyError(f"task '{task}' has no phase '{phase}' (phases: {known})")
