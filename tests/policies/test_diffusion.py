from __future__ import annotations

import hashlib
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from ups.imagine.protocols import Policy
from ups.policies.dataset import ChunkWindows
from ups.policies.diffusion import WEIGHTS_FILE, DiffusionPolicy, DiffusionPolicyConfig
from ups.policies.normalizer import MinMaxNormalizer
from ups.policies.train_diffusion import CHECKPOINT_FILE, train_diffusion_policy

ToyTask = Any  # the fixture's class lives in conftest.py


def _untrained(toy: ToyTask, kind: str) -> DiffusionPolicy:
    data = toy.trajectories
    return DiffusionPolicy.create(
        toy.policy_config(kind),
        MinMaxNormalizer.fit(np.concatenate([t.observations for t in data])),
        MinMaxNormalizer.fit(np.concatenate([t.actions for t in data])),
        seed=0,
    )


@pytest.mark.parametrize("kind", ["mlp", "unet"])
def test_batched_sampling_shape_and_reproducibility(toy: ToyTask, kind: str) -> None:
    policy = _untrained(toy, kind)
    assert isinstance(policy, Policy)
    history = np.random.default_rng(1).normal(size=(3, 2, toy.obs_dim))
    first = policy.sample(history, 5, np.random.default_rng(42))
    again = policy.sample(history, 5, np.random.default_rng(42))
    other = policy.sample(history, 5, np.random.default_rng(43))
    assert first.shape == (3, 5, 4, toy.action_dim)
    np.testing.assert_array_equal(first, again)
    assert not np.allclose(first, other)
    assert not np.allclose(first[0, 0], first[0, 1])  # K distinct draws, not copies


def test_batched_call_equals_one_call_per_history(toy: ToyTask) -> None:
    """Row b of a batch is sampled from its own slice of the noise, in order."""
    policy = _untrained(toy, "mlp")
    history = np.random.default_rng(1).normal(size=(2, 2, toy.obs_dim))
    batched = policy.sample(history, 3, np.random.default_rng(5))
    # the batched call drew all noise at once; replay its slices history by history
    all_noise = np.random.default_rng(5).standard_normal((6, 8, toy.action_dim))
    for row in range(2):
        replay = _FixedNoise(all_noise[row * 3 : (row + 1) * 3])
        single = policy.sample(history[row : row + 1], 3, replay)  # type: ignore[arg-type]
        np.testing.assert_allclose(single[0], batched[row], atol=1e-5)


class _FixedNoise:
    """Stands in for a numpy generator and returns a prescribed noise array."""

    def __init__(self, noise: np.ndarray) -> None:
        self.noise = noise

    def standard_normal(self, shape: tuple[int, ...]) -> np.ndarray:
        assert shape == self.noise.shape
        return self.noise


def test_executed_actions_are_the_chunk_from_the_current_step(toy: ToyTask) -> None:
    policy = _untrained(toy, "mlp")
    history = np.zeros((1, 2, toy.obs_dim))
    chunks = policy.sample_chunks(history, 2, np.random.default_rng(0))
    executed = policy.sample(history, 2, np.random.default_rng(0))
    np.testing.assert_array_equal(executed, chunks[:, :, 1:5])


def test_bad_history_shape_is_explained(toy: ToyTask) -> None:
    with pytest.raises(ValueError, match=r"\(B, 2, 3\)"):
        _untrained(toy, "mlp").sample(np.zeros((2, toy.obs_dim)), 1, np.random.default_rng(0))


def test_config_rejects_executed_actions_beyond_the_chunk() -> None:
    with pytest.raises(ValueError, match="prediction_horizon"):
        DiffusionPolicyConfig(
            obs_dim=1, action_dim=1, obs_horizon=2, prediction_horizon=8, action_horizon=8
        )


def _loss(policy: DiffusionPolicy, toy: ToyTask) -> float:
    windows = ChunkWindows.from_trajectories(toy.trajectories, 2, 8)
    with torch.no_grad():
        return float(
            policy.loss(
                torch.from_numpy(windows.observations),
                torch.from_numpy(windows.actions),
                torch.Generator().manual_seed(0),
            )
        )


def test_training_reduces_loss_and_keeps_both_modes(toy: ToyTask, tmp_path: Path) -> None:
    config = toy.policy_config("mlp")
    policy, result = train_diffusion_policy(
        toy.trajectories, config, toy.train_config(3000), tmp_path
    )
    assert result.steps == 3000
    assert _loss(policy, toy) < 0.5 * _loss(_untrained(toy, "mlp"), toy)
    history = toy.trajectories[0].observations[None, :2]
    samples = policy.sample(history, 40, np.random.default_rng(0))[0]
    x_velocity = samples[:, :, 0].mean(axis=1)
    near_left = np.abs(x_velocity + toy.speed) < 0.1
    near_right = np.abs(x_velocity - toy.speed) < 0.1
    assert near_left.mean() + near_right.mean() > 0.85
    assert 0.2 < near_left.mean() < 0.8
    # the conditional part: the second coordinate follows the observation (0.5 * obs[1])
    np.testing.assert_allclose(samples[:, 0, 1], 0.5 * history[0, 1, 1], atol=0.1)


def _hash(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_training_is_bit_for_bit_reproducible_and_resumable(toy: ToyTask, tmp_path: Path) -> None:
    config, full = toy.policy_config("unet"), toy.train_config(20)
    train_diffusion_policy(toy.trajectories, config, full, tmp_path / "a")
    train_diffusion_policy(toy.trajectories, config, full, tmp_path / "b")
    reference = _hash(tmp_path / "a" / WEIGHTS_FILE)
    assert _hash(tmp_path / "b" / WEIGHTS_FILE) == reference
    # an interrupted run: stop at step 10 (a checkpoint), then resume to step 20
    interrupted = tmp_path / "c"
    train_diffusion_policy(toy.trajectories, config, replace(full, steps=10), interrupted)
    assert (interrupted / CHECKPOINT_FILE).exists()
    _, resumed = train_diffusion_policy(toy.trajectories, config, full, interrupted)
    assert resumed.resumed_from == 10
    assert _hash(interrupted / WEIGHTS_FILE) == reference
    train_diffusion_policy(toy.trajectories, config, replace(full, seed=1), tmp_path / "d")
    assert _hash(tmp_path / "d" / WEIGHTS_FILE) != reference


def test_save_load_round_trip(toy: ToyTask, tmp_path: Path) -> None:
    policy, _ = train_diffusion_policy(
        toy.trajectories, toy.policy_config("unet"), toy.train_config(5), tmp_path
    )
    loaded = DiffusionPolicy.load(tmp_path)
    assert loaded.config == policy.config
    history = toy.trajectories[1].observations[None, :2]
    np.testing.assert_array_equal(
        loaded.sample(history, 3, np.random.default_rng(7)),
        policy.sample(history, 3, np.random.default_rng(7)),
    )
    with pytest.raises(FileNotFoundError, match="train-policy"):
        DiffusionPolicy.load(tmp_path / "missing")
