"""K/2 mixing: exactly half of the samples from each policy, replayed by their own."""

from __future__ import annotations

import numpy as np
import pytest

from imagine.test_interleave import (
    FakePolicy,
    FakeSeededPolicy,
    FakeWorldModel,
    SelectableFakeWorldModel,
)
from ups.imagine.interleave import propose
from ups.imagine.mixture import PolicyMix, continue_mixed, propose_mixed, realise_mixed
from ups.imagine.protocols import Observation


class OffsetPolicy(FakeSeededPolicy):
    """The fake seeded policy with its actions shifted by ``offset``."""

    def __init__(self, offset: float) -> None:
        self.offset = offset

    def sample_from_noise(self, obs_history: np.ndarray, noise: np.ndarray) -> np.ndarray:
        return super().sample_from_noise(obs_history, noise) + self.offset


HISTORY = [Observation(np.array([0.0])), Observation(np.array([1.0]))]


def _mix() -> PolicyMix:
    return PolicyMix((("combined", OffsetPolicy(100.0)), ("base", OffsetPolicy(0.0))))


def test_shares_are_equal_and_the_first_policies_take_the_remainder() -> None:
    mix = _mix()
    assert mix.shares(10) == (5, 5) and mix.shares(11) == (6, 5)
    assert mix.sources(4) == ("combined", "combined", "base", "base")
    with pytest.raises(ValueError, match="cannot give each"):
        mix.shares(1)


def test_half_of_the_proposals_come_from_each_policy() -> None:
    proposals = propose_mixed(_mix(), FakeWorldModel(), HISTORY, 10, 4, np.random.default_rng(0))
    assert proposals.sources == ("combined",) * 5 + ("base",) * 5
    assert proposals.noises is not None and proposals.noises.shape == (10, 2, 2, 1)
    # the combined policy's actions carry its offset of 100, the base policy's do not
    assert np.all(proposals.actions[:5] > 50) and np.all(np.abs(proposals.actions[5:]) < 50)
    # each half is what that policy alone proposes from the same generator state
    rng = np.random.default_rng(0)
    first = propose(OffsetPolicy(100.0), FakeWorldModel(), HISTORY, 5, 4, rng)
    np.testing.assert_array_equal(proposals.actions[:5], first.actions)


def test_replaying_uses_the_policy_that_drew_each_sample() -> None:
    mix = _mix()
    proposals = propose_mixed(mix, FakeWorldModel(), HISTORY, 4, 4, np.random.default_rng(1))
    replayed = realise_mixed(mix, FakeWorldModel(), HISTORY, proposals, np.random.default_rng(2))
    # the same world model and each sample's own policy and noise: the same futures
    np.testing.assert_allclose(replayed, proposals.observations)


def test_a_mix_of_policies_that_act_differently_is_refused() -> None:
    with pytest.raises(ValueError, match="share observation and action horizons"):
        PolicyMix((("a", FakePolicy()), ("b", FakeSeededPolicy())))
    with pytest.raises(ValueError, match="distinct names"):
        PolicyMix((("a", FakeSeededPolicy()), ("a", FakeSeededPolicy())))


def test_a_mix_is_imagined_on_from_each_samples_end_by_the_mixs_policies_in_turn() -> None:
    mix, world, rng = _mix(), SelectableFakeWorldModel(), np.random.default_rng(3)
    proposals = propose_mixed(mix, world, HISTORY, 4, 4, rng)
    samples = [3, 3, 0, 0, 1]
    futures = continue_mixed(mix, world, proposals, samples, 2, rng)
    # a sample's first future is the combined policy's, its second the base policy's
    assert futures.sources == ("combined", "base", "combined", "base", "combined")
    assert futures.noises is not None and futures.noises.shape == (5, 1, 2, 1)
    offsets = {"combined": 100.0, "base": 0.0}
    for i, (sample, source) in enumerate(zip(samples, futures.sources, strict=True)):
        # by hand: one chunk a_j = x0 + noise_j + offset from where the sample ended, x += a
        x0 = proposals.observations[sample, -1, 0]
        actions = x0 + futures.noises[i, 0, :, 0] + offsets[source]
        np.testing.assert_allclose(futures.actions[i, :, 0], actions)
        np.testing.assert_allclose(futures.observations[i, :, 0], x0 + np.cumsum(actions))
    # and the futures can be imagined on again, from where they ended
    again = continue_mixed(mix, world, futures, [4], 2, rng)
    assert again.noises is not None
    x0 = futures.observations[4, -1, 0]
    np.testing.assert_allclose(again.actions[0, :, 0], x0 + again.noises[0, 0, :, 0] + 100.0)


def test_imagining_on_needs_every_shares_state_able_to_select_and_samples_of_the_mix() -> None:
    mix, rng = _mix(), np.random.default_rng(0)
    plain = propose(OffsetPolicy(0.0), SelectableFakeWorldModel(), HISTORY, 4, 4, rng)
    with pytest.raises(ValueError, match="state of every share"):
        continue_mixed(mix, SelectableFakeWorldModel(), plain, [0], 2, rng)
    unselectable = propose_mixed(mix, FakeWorldModel(), HISTORY, 4, 4, rng)
    with pytest.raises(ValueError, match="state of every share"):
        continue_mixed(mix, FakeWorldModel(), unselectable, [0], 2, rng)
    proposals = propose_mixed(mix, SelectableFakeWorldModel(), HISTORY, 4, 4, rng)
    with pytest.raises(ValueError, match="indices among the 4 proposals"):
        continue_mixed(mix, SelectableFakeWorldModel(), proposals, [4], 2, rng)


class Float32Policy(OffsetPolicy):
    """The offset policy, acting in single precision."""

    def sample_from_noise(self, obs_history: np.ndarray, noise: np.ndarray) -> np.ndarray:
        return super().sample_from_noise(obs_history, noise).astype(np.float32)


def test_shares_of_different_precision_are_joined_without_rounding_either() -> None:
    mix = PolicyMix((("combined", Float32Policy(0.1)), ("base", OffsetPolicy(0.0))))
    proposals = propose_mixed(mix, FakeWorldModel(), HISTORY, 4, 4, np.random.default_rng(5))
    rng = np.random.default_rng(5)
    propose(Float32Policy(0.1), FakeWorldModel(), HISTORY, 2, 4, rng)  # the first share's draws
    base = propose(OffsetPolicy(0.0), FakeWorldModel(), HISTORY, 2, 4, rng)
    assert proposals.actions.dtype == np.float64
    np.testing.assert_array_equal(proposals.actions[2:], base.actions)  # exact, not float32
