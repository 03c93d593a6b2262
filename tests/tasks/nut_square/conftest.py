"""Shared simulator and expert rollouts: building an environment takes about 2 s and an expert
episode about 1.5 s, so the tests of this package share them."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest

from ups.imagine.protocols import Observation
from ups.tasks.nut_square.env import NutSquareEnv
from ups.tasks.nut_square.expert import ScriptedExpert
from ups.tasks.nut_square.outcomes import MODES, Mode

ROLLOUT_SEEDS = (0, 1)


@dataclass(frozen=True)
class Rollout:
    mode: Mode
    seed: int
    observations: list[Observation]
    """Before each action, then the final one."""
    actions: np.ndarray
    stages: list[str]
    final_info: dict[str, object]

    @property
    def low_dim(self) -> np.ndarray:
        return np.array([o.low_dim for o in self.observations])


def run_expert(env: NutSquareEnv, mode: Mode, seed: int, max_steps: int = 400) -> Rollout:
    observation, info = env.reset(seed=seed)
    expert = ScriptedExpert(mode)
    observations, actions, stages = [observation], [], []
    for _ in range(max_steps):
        action = expert.act(observation)
        stages.append(str(expert.stage))
        observation, _, _, _, info = env.step(action)
        observations.append(observation)
        actions.append(action)
        if expert.phase == "done":
            break
    return Rollout(mode, seed, observations, np.array(actions), stages, info)


@pytest.fixture(scope="session")
def env() -> Iterator[NutSquareEnv]:
    environment = NutSquareEnv()
    yield environment
    environment.close()


@pytest.fixture(scope="session")
def expert_rollouts(env: NutSquareEnv) -> dict[tuple[Mode, int], Rollout]:
    return {(mode, seed): run_expert(env, mode, seed) for mode in MODES for seed in ROLLOUT_SEEDS}
