"""The combined policy corrects exactly the actions the gate fires on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from learn.synthetic import ACTION_DIM, OBS_DIM, correction, intervened
from ups.learn.combined import CombinedPolicy
from ups.learn.training import Corrections


class FakeSeededPolicy:
    """Chunk of ``Ha`` copies of the noise's first rows: the plan is the noise."""

    obs_horizon = 2
    action_horizon = 3
    noise_shape = (3, ACTION_DIM)

    def sample(self, obs_history: np.ndarray, k: int, generator: np.random.Generator) -> np.ndarray:
        noise = generator.standard_normal((obs_history.shape[0] * k, *self.noise_shape))
        chunks = self.sample_from_noise(np.repeat(obs_history, k, axis=0), noise)
        return chunks.reshape(obs_history.shape[0], k, *self.noise_shape)

    def sample_from_noise(self, obs_history: np.ndarray, noise: np.ndarray) -> np.ndarray:
        return 0.3 * np.asarray(noise, dtype=np.float32)


@pytest.fixture
def corrections(trained: tuple[Corrections, Path]) -> Corrections:
    return trained[0]


def _histories(first: list[float]) -> np.ndarray:
    """Histories whose latest observation has first coordinate ``first[b]``."""
    history = np.zeros((len(first), 2, OBS_DIM), dtype=np.float32)
    history[:, -1, 0] = first
    history[:, -1, 1] = 0.6
    return history


def test_the_residual_is_added_only_where_the_gate_fires(corrections: Corrections) -> None:
    policy = CombinedPolicy(FakeSeededPolicy(), corrections.residual, corrections.gate)
    observations = _histories([-0.6, 0.7])[:, -1]  # the human takes over only for the second
    planned = np.random.default_rng(0).uniform(-1, 1, (2, ACTION_DIM)).astype(np.float32)
    taken = policy.adjust(observations, planned)
    np.testing.assert_array_equal(taken[0], planned[0])  # untouched, bit for bit
    np.testing.assert_allclose(taken[1], planned[1] + correction(observations[1:])[0], atol=0.1)
    assert intervened(observations).tolist() == [False, True]


def test_the_plans_are_the_base_policys_through_its_noise_interface(
    corrections: Corrections,
) -> None:
    base = FakeSeededPolicy()
    policy = CombinedPolicy(base, corrections.residual, corrections.gate)
    history = _histories([0.1, 0.8, -0.9])
    drawn = policy.sample(history, 1, np.random.default_rng(5))[:, 0]
    noise = np.random.default_rng(5).standard_normal((3, *policy.noise_shape))
    np.testing.assert_array_equal(drawn, policy.sample_from_noise(history, noise))
    np.testing.assert_array_equal(drawn, base.sample_from_noise(history, noise))
    assert (policy.obs_horizon, policy.action_horizon) == (2, 3)


def test_a_correction_for_other_actions_is_refused(corrections: Corrections) -> None:
    class WiderPolicy(FakeSeededPolicy):
        noise_shape = (3, ACTION_DIM + 1)

    with pytest.raises(ValueError, match="trained for 2-D actions"):
        CombinedPolicy(WiderPolicy(), corrections.residual, corrections.gate)
