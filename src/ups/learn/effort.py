"""Human effort: the share of a trajectory's steps that needed a human (paper, Section V-B).

Per trajectory, intervention steps / trajectory length, averaged over trajectories. A
clarification question in a phase the robot then executed itself counts as one step of human
effort (the user had to answer); questions in a phase that was handed to the human anyway add
nothing, the intervention already counts every step of it. The trajectory's length is the
steps executed, by the robot or the human.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ups.steer.interventions import InterventionRecord
from ups.steer.trace import ExecutionTrace


@dataclass(frozen=True)
class Effort:
    """One trajectory's human effort."""

    steps: int
    intervention_steps: int
    questions: int = 0
    """Clarification questions asked in phases the robot executed itself."""

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"a trajectory has at least one step, got {self.steps}")
        if not 0 <= self.intervention_steps <= self.steps or self.questions < 0:
            raise ValueError(
                f"intervention steps {self.intervention_steps} / questions {self.questions} "
                f"do not fit a trajectory of {self.steps} steps"
            )

    @property
    def rate(self) -> float:
        return (self.intervention_steps + self.questions) / self.steps


def trace_effort(trace: ExecutionTrace) -> Effort:
    """Effort of a steered execution, from its trace."""
    return Effort(
        steps=sum(p.steps for p in trace.phases),
        intervention_steps=sum(p.intervention_steps for p in trace.phases),
        questions=sum(len(p.rounds) for p in trace.phases if p.intervention_steps == 0),
    )


def record_effort(record: InterventionRecord) -> Effort:
    """Effort of a trajectory recorded step by step (the DAgger baselines)."""
    return Effort(steps=len(record.flags), intervention_steps=int(record.flags.sum()))


def effort_rate(efforts: Sequence[Effort]) -> float:
    """The mean per-trajectory rate (NaN for no trajectories)."""
    return float(np.mean([e.rate for e in efforts])) if efforts else float("nan")
