"""Scripted parts of a steering loop shared by its tests: they make what a loop does with its
decisions readable by hand."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ups.imagine.protocols import Observation
from ups.steer.environment import TeleoperatedPhase


class ZeroPolicy:
    """Zero actions, in chunks of 2 steps, conditioned on the last observation."""

    obs_horizon = 1
    action_horizon = 2

    def sample(self, obs_history: np.ndarray, k: int, generator: np.random.Generator) -> np.ndarray:
        return np.zeros((obs_history.shape[0], k, 2, 1))


@dataclass
class RecordingEnv:
    """Every executed plan and teleoperated phase leaves the robot where it was; what was done
    is recorded."""

    task: str = "nut_square"
    phases: tuple[str, ...] = ("grasp", "place")
    executed: list[int] = field(default_factory=list)
    teleoperated: list[tuple[str, str]] = field(default_factory=list)

    def horizon(self, phase: str) -> int:
        return 4

    def reset(self, seed: int) -> Observation:
        return Observation(np.zeros(1))

    def execute(self, actions: np.ndarray) -> list[Observation]:
        self.executed.append(len(actions))
        return [Observation(np.zeros(1)) for _ in actions]

    def teleoperate(self, phase: str, intent: str) -> TeleoperatedPhase:
        self.teleoperated.append((phase, intent))
        return TeleoperatedPhase(
            np.zeros((3, 1)), [Observation(np.zeros(1))] * 3, Observation(np.zeros(1)), True
        )

    def finish(self) -> list[Observation]:
        return []

    def achieved(self, intent: str) -> bool:
        return False

    def render(self, size: int) -> np.ndarray:
        return np.zeros((size, size, 3), dtype=np.uint8)
