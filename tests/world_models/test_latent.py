"""The latent world model on a toy point mass: position integrates the action."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from ups.imagine.protocols import Observation, WorldModel
from ups.policies.dataset import Trajectory
from ups.policies.training import TrainConfig
from ups.world_models.latent import WEIGHTS_FILE, LatentWorldModel, LatentWorldModelConfig
from ups.world_models.latent_training import train_latent_world_model
from ups.world_models.training import SequenceWindows
from world_models.point_mass import point_mass, ten_step_errors

CONFIG = LatentWorldModelConfig(
    obs_dim=4, action_dim=2, embed_dim=32, deter_dim=64, stoch_dim=8, hidden_dim=64
)


def _train(out: Path, steps: int, seed: int = 0) -> LatentWorldModel:
    config = TrainConfig(
        steps=steps,
        batch_size=16,
        learning_rate=3e-3,
        warmup_steps=10,
        seed=seed,
        checkpoint_every=steps,
        log_every=max(steps // 5, 1),
    )
    model, _ = train_latent_world_model(point_mass(24, 30, seed=0), CONFIG, config, 12, out)
    return model


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> LatentWorldModel:
    return _train(tmp_path_factory.mktemp("world_model"), 800)


def test_sequence_windows_cover_and_pad_trajectories() -> None:
    short = Trajectory("a", np.arange(3, dtype=np.float32)[:, None], np.zeros((3, 1), np.float32))
    long = Trajectory(
        "b", 10 + np.arange(5, dtype=np.float32)[:, None], np.zeros((5, 1), np.float32)
    )
    windows = SequenceWindows.from_trajectories([short, long], 4)
    assert len(windows) == 1 + 2
    obs, _ = windows.gather(np.arange(3))
    np.testing.assert_array_equal(obs[..., 0], [[0, 1, 2, 2], [10, 11, 12, 13], [11, 12, 13, 14]])


def test_front_padding_repeats_the_first_step_like_a_fresh_history() -> None:
    short = Trajectory("a", np.arange(3, dtype=np.float32)[:, None], np.ones((3, 1), np.float32))
    long = Trajectory(
        "b", 10 + np.arange(4, dtype=np.float32)[:, None], np.ones((4, 1), np.float32)
    )
    windows = SequenceWindows.from_trajectories([short, long], 4, front_padding=1)
    # short: 1 + 3 = 4 steps -> one window; long: 1 + 4 = 5 steps -> two windows
    assert len(windows) == 3
    obs, _ = windows.gather(np.arange(3))
    np.testing.assert_array_equal(obs[..., 0], [[0, 0, 1, 2], [10, 10, 11, 12], [10, 11, 12, 13]])


@pytest.mark.slow  # shares a trained latent model: about 50 seconds on one core
def test_imagination_shapes_and_reproducibility(trained: LatentWorldModel) -> None:
    assert isinstance(trained, WorldModel)
    history = [
        Observation(np.array([0.1, 0.2, 0.0, 0.0])),
        Observation(np.array([0.1, 0.2, 0.0, 0.0])),
    ]
    state = trained.start(history, 5)
    assert state.batch_size == 5
    actions = np.random.default_rng(0).uniform(-1, 1, size=(5, 7, 2))
    after, imagined = trained.imagine(state, actions, np.random.default_rng(1))
    assert imagined.shape == (5, 7, 4) and after.batch_size == 5
    _, again = trained.imagine(state, actions, np.random.default_rng(1))
    np.testing.assert_array_equal(imagined, again)
    with pytest.raises(ValueError, match=r"\(5, H, 2\)"):
        trained.imagine(state, actions[:3], np.random.default_rng(1))


@pytest.mark.slow  # shares a trained latent model: about 50 seconds on one core
def test_posterior_reconstructs_far_better_than_chance(trained: LatentWorldModel) -> None:
    held_out = point_mass(4, 30, seed=99)
    errors, chance = [], []
    train_mean = np.concatenate([t.observations for t in point_mass(24, 30, 0)]).mean(axis=0)
    for trajectory in held_out:
        for t in range(2, 30, 4):
            state = trained.filter(
                trajectory.observations[None, :t], trajectory.actions[None, : t - 1]
            )
            decoded = trained.network.decode(state.deter, state.stoch).detach().numpy()
            estimate = trained.obs_normalizer.unnormalize(decoded)[0]
            errors.append(np.sum((estimate - trajectory.observations[t - 1]) ** 2))
            chance.append(np.sum((train_mean - trajectory.observations[t - 1]) ** 2))
    assert np.mean(errors) < 0.1 * np.mean(chance)


@pytest.mark.slow  # shares a trained latent model: about 50 seconds on one core
def test_imagined_motion_follows_the_actions(trained: LatentWorldModel) -> None:
    """Open loop over 10 steps, the imagined position beats assuming the mass stands still."""
    model_error, still_error = ten_step_errors(trained)
    assert model_error < 0.5 * still_error


def test_training_is_reproducible_and_save_load_round_trips(tmp_path: Path) -> None:
    first = _train(tmp_path / "a", 6)
    _train(tmp_path / "b", 6)
    digest = [hashlib.sha256((tmp_path / d / WEIGHTS_FILE).read_bytes()).hexdigest() for d in "ab"]
    assert digest[0] == digest[1]
    loaded = LatentWorldModel.load(tmp_path / "a")
    assert loaded.config == first.config
    history = [Observation(np.zeros(4))] * 2
    actions = np.ones((2, 3, 2))
    np.testing.assert_array_equal(
        loaded.imagine(loaded.start(history, 2), actions, np.random.default_rng(3))[1],
        first.imagine(first.start(history, 2), actions, np.random.default_rng(3))[1],
    )
