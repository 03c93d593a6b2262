"""A two-mode toy task: from any state, the demonstrations move either left or right.

It is the smallest dataset on which a policy can be checked to keep both modes, which is the
property steering relies on.
"""

from __future__ import annotations

import numpy as np
import pytest

from ups.policies.dataset import Trajectory
from ups.policies.denoisers import DenoiserConfig
from ups.policies.diffusion import DiffusionPolicyConfig
from ups.policies.training import TrainConfig


def toy_trajectories(count: int, length: int = 20, seed: int = 0) -> list[Trajectory]:
    """Observations are i.i.d. noise, so nothing in a history reveals the trajectory's mode;
    the second action coordinate follows the observation, so conditioning still matters."""
    rng = np.random.default_rng(seed)
    trajectories = []
    for index in range(count):
        direction = -1.0 if index % 2 == 0 else 1.0
        observations = rng.uniform(-1, 1, size=(length, ToyTask.obs_dim))
        actions = np.stack(
            [np.full(length, direction * ToyTask.speed), 0.5 * observations[:, 1]], axis=1
        )
        trajectories.append(
            Trajectory(
                name=f"demo_{index}",
                observations=observations.astype(np.float32),
                actions=actions.astype(np.float32),
            )
        )
    return trajectories


class ToyTask:
    """What the tests need of the toy task (conftest modules cannot be imported directly)."""

    obs_dim = 3
    action_dim = 2
    speed = 0.5

    def __init__(self) -> None:
        self.trajectories = toy_trajectories(8)

    @staticmethod
    def policy_config(kind: str = "mlp") -> DiffusionPolicyConfig:
        return _policy_config(kind)

    @staticmethod
    def train_config(steps: int, seed: int = 0) -> TrainConfig:
        return _train_config(steps, seed)


def _policy_config(kind: str) -> DiffusionPolicyConfig:
    return DiffusionPolicyConfig(
        obs_dim=ToyTask.obs_dim,
        action_dim=ToyTask.action_dim,
        obs_horizon=2,
        prediction_horizon=8,
        action_horizon=4,
        train_diffusion_steps=50,
        inference_steps=8,
        denoiser=DenoiserConfig(
            kind=kind,  # type: ignore[arg-type]
            step_embed_dim=16,
            unet_channels=(16, 32),
            unet_groups=4,
            mlp_hidden=(128, 128),
        ),
    )


def _train_config(steps: int, seed: int) -> TrainConfig:
    return TrainConfig(
        steps=steps,
        batch_size=64,
        learning_rate=1e-3,
        warmup_steps=10,
        seed=seed,
        checkpoint_every=max(steps // 2, 1),
        log_every=max(steps // 4, 1),
    )


@pytest.fixture(scope="session")
def toy() -> ToyTask:
    return ToyTask()
