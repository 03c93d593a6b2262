"""The simulator world model with its samples split over two workers imagines exactly what one
simulator does: the same interleaved proposals, sample for sample, over several chunks."""

from __future__ import annotations

import numpy as np
import pytest

from ups.imagine.interleave import propose
from ups.imagine.protocols import WorldModel
from ups.tasks.nut_square.env import NutSquareEnv
from ups.tasks.nut_square.shipped import shipped_policy
from ups.tasks.nut_square.simulator import SimulatorWorldModel
from ups.tasks.nut_square.split_simulator import SplitSimulatorWorldModel

K = 3
"""Odd, so the two workers get unequal shares (2 and 1 samples)."""
HORIZON = 20
"""Several action chunks: the policy replans on each chunk's imagined outcome."""


def test_split_imagination_equals_one_simulator(env: NutSquareEnv) -> None:
    policy = shipped_policy()
    observation, _ = env.reset(seed=21)
    history = [observation, observation]
    plain = SimulatorWorldModel()
    expected = propose(policy, plain, history, K, HORIZON, np.random.default_rng(4))
    plain.env.close()
    with SplitSimulatorWorldModel(workers=2) as split:
        assert isinstance(split, WorldModel)
        got = propose(policy, split, history, K, HORIZON, np.random.default_rng(4))
        with pytest.raises(ValueError, match="actions must have shape"):
            split.imagine(split.start(history, K), got.actions[:2], np.random.default_rng(0))
    assert np.array_equal(got.observations, expected.observations)
    assert np.array_equal(got.actions, expected.actions)
    # the samples are different plans, so a mix-up between workers' shares would show
    assert not np.array_equal(got.observations[0], got.observations[2])
