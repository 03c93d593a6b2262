"""Untrained correction models leave the base policy alone (their output layer starts at zero)."""

from __future__ import annotations

import numpy as np

from learn.synthetic import ACTION_DIM, TINY, steps
from ups.learn.models import GatingClassifier, ResidualPolicy
from ups.policies.normalizer import MinMaxNormalizer


def test_an_untrained_residual_corrects_nothing_and_an_untrained_gate_never_fires() -> None:
    obs, base = steps(50, np.random.default_rng(3))
    obs_norm, action_norm = MinMaxNormalizer.fit(obs), MinMaxNormalizer.fit(base)
    # every correction in the data is positive: zero lies outside their range, yet maps to 0
    deltas = MinMaxNormalizer.fit_about_zero(np.full((4, ACTION_DIM), [0.2, 0.5]))
    residual = ResidualPolicy.build(
        TINY.network, obs_norm, action_norm, seed=0, delta_normalizer=deltas
    )
    gate = GatingClassifier.build(TINY.network, obs_norm, action_norm, seed=1, threshold=0.5)
    np.testing.assert_array_equal(residual.predict(obs, base), np.zeros((50, ACTION_DIM)))
    np.testing.assert_array_equal(gate.probability(obs, base), np.full(50, 0.5))
    assert not gate.fires(obs, base).any()
