"""K/2 mixing: exactly half of the samples from each policy, replayed by their own."""

from __future__ import annotations

import numpy as np
import pytest

from imagine.test_interleave import FakePolicy, FakeSeededPolicy, FakeWorldModel
from ups.imagine.interleave import propose
from ups.imagine.mixture import PolicyMix, propose_mixed, realise_mixed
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
