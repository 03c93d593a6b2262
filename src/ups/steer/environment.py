"""What the steering loop needs from a task's real environment (a simulator or a robot).

The loop itself is task-agnostic: it proposes, narrates, scores and decides. Only a few things
depend on the task and the robot, and they are this protocol: start an execution, run a plan
(or one action, while a person watches), let a human (or a simulated teleoperator) complete a
phase, judge the final state, and show it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from ups.imagine.protocols import Observation


@dataclass(frozen=True)
class TeleoperatedPhase:
    """A phase completed by the human: what they did and what the robot saw."""

    actions: npt.NDArray[np.floating[Any]]
    """Human actions, shape ``(T, A)``."""
    observations: list[Observation]
    """The observation before each action (``T`` entries, oldest first)."""
    final: Observation
    """The observation after the last action."""
    completed: bool


class SteeringEnv(Protocol):
    """A task's real environment, as the steering loop drives it."""

    @property
    def task(self) -> str:
        """Name of the task the environment runs (recorded in every trace)."""
        ...

    @property
    def phases(self) -> tuple[str, ...]:
        """The phases, one verifier call each, in order."""
        ...

    def horizon(self, phase: str) -> int:
        """Steps T of the plans proposed for ``phase``."""
        ...

    def reset(self, seed: int) -> Observation:
        """Start an execution from the initial state of ``seed``."""
        ...

    def execute(self, actions: npt.NDArray[np.floating[Any]]) -> list[Observation]:
        """Run a plan ``(T, A)``; the observations after each executed action.

        May stop early when the task is already finished (fewer observations than actions).
        """
        ...

    def step(self, action: npt.NDArray[np.floating[Any]]) -> tuple[Observation, bool]:
        """Run one action (a person watching may take over after any of them): the
        observation after it, and whether the task is now finished."""
        ...

    def teleoperate(self, phase: str, intent: str) -> TeleoperatedPhase:
        """Hand control to the human, who completes ``phase`` as ``intent`` requires."""
        ...

    def finish(self) -> list[Observation]:
        """The task's closing steps after the last phase (e.g. release and retreat)."""
        ...

    def achieved(self, intent: str) -> bool:
        """Whether the current real state fulfils ``intent``."""
        ...

    def render(self, size: int) -> npt.NDArray[np.uint8]:
        """A picture of the current real state, ``(size, size, 3)`` uint8 (for reports)."""
        ...
