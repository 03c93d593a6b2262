"""A point mass under velocity commands: dynamics simple enough to check a world model on."""

from __future__ import annotations

from typing import Any

import numpy as np

from ups.imagine.protocols import Observation, WorldModel
from ups.policies.dataset import Trajectory

STEP = 0.1


def point_mass(count: int, length: int, seed: int) -> list[Trajectory]:
    """obs = (x, y, vx, vy); action = velocity command, held for a few steps at a time."""
    rng = np.random.default_rng(seed)
    trajectories = []
    for index in range(count):
        position = rng.uniform(-1, 1, size=2)
        commands = np.repeat(rng.uniform(-1, 1, size=(length // 5 + 1, 2)), 5, axis=0)[:length]
        observations, velocity = [], np.zeros(2)
        for command in commands:
            observations.append(np.concatenate([position, velocity]))
            velocity = command
            position = position + STEP * command
        trajectories.append(
            Trajectory(
                f"demo_{index}", np.asarray(observations, np.float32), commands.astype(np.float32)
            )
        )
    return trajectories


def ten_step_errors(world_model: WorldModel[Any]) -> tuple[float, float]:
    """Mean final position error of imagining 10 held-out steps open loop, and of assuming
    the mass stands still, over 8 fresh trajectories."""
    model_error, still_error = [], []
    for trajectory in point_mass(8, 30, seed=7):
        start, horizon = 5, 10
        history = [Observation(o) for o in trajectory.observations[start - 2 : start]]
        state = world_model.start(history, 1)
        actions = trajectory.actions[None, start - 1 : start - 1 + horizon]
        _, imagined = world_model.imagine(state, actions, np.random.default_rng(0))
        truth = trajectory.observations[start - 1 + horizon, :2]
        model_error.append(np.linalg.norm(imagined[0, -1, :2] - truth))
        still_error.append(np.linalg.norm(trajectory.observations[start - 1, :2] - truth))
    return float(np.mean(model_error)), float(np.mean(still_error))
