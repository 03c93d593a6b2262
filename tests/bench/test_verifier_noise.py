"""The verifier noise model behaves as its parameters say."""

from __future__ import annotations

import numpy as np
import pytest

from ups.bench.verifier_noise import VerifierNoiseModel


def test_spec_parsing() -> None:
    model = VerifierNoiseModel.from_spec("noise-model:sharpness=6,collapse_rate=0.9,seed=3")
    assert (model.sharpness, model.collapse_rate, model.seed) == (6.0, 0.9, 3)
    assert VerifierNoiseModel.from_spec("noise-model") == VerifierNoiseModel()
    with pytest.raises(ValueError, match="bad noise-model parameter"):
        VerifierNoiseModel.from_spec("noise-model:temperature=2")
    with pytest.raises(ValueError, match="probability"):
        VerifierNoiseModel(collapse_rate=1.5)


def test_noiseless_model_splits_mass_over_true_options() -> None:
    model = VerifierNoiseModel(
        sharpness=50, noise=0, collapse_rate=0, none_aversion=0, error_rate=0
    )
    probs = model.probabilities(4, frozenset({0, 2}), np.random.default_rng(0))
    np.testing.assert_allclose(probs, [0.5, 0, 0.5, 0], atol=1e-12)


def test_collapse_and_none_aversion() -> None:
    rng = np.random.default_rng(0)
    collapsing = VerifierNoiseModel(
        sharpness=50, noise=0, collapse_rate=1, none_aversion=0, error_rate=0
    )
    probs = collapsing.probabilities(4, frozenset({0, 2}), rng)
    assert sorted(np.round(probs, 6).tolist()) == [0, 0, 0, 1]
    assert probs[0] + probs[2] == pytest.approx(1)
    averse = VerifierNoiseModel(
        sharpness=50, noise=0, collapse_rate=0, none_aversion=1, error_rate=0
    )
    probs = averse.probabilities(4, frozenset({3}), rng)  # only "none" is right...
    assert probs[3] == pytest.approx(0) and probs[:3].max() == pytest.approx(
        1
    )  # ...it backs a sample
