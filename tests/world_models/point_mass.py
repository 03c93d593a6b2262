"""A point mass under velocity commands: dynamics simple enough to check a world model on."""

from __future__ import annotations

import numpy as np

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
