"""Synthetic exchangeable episodes for the conformal tests.

Each episode draws its verifier probabilities from a Dirichlet and its true labels at random,
independently of every other episode, so episodes are i.i.d. and the scores are continuous (no
ties): exactly the conditions under which the split-conformal bounds are tight.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from ups.conformal import EpisodeBatch

SyntheticFactory = Callable[..., EpisodeBatch]


def synthetic_batch(
    n: int, rng: np.random.Generator, *, m: int = 2, k: int = 5, max_true: int = 2
) -> EpisodeBatch:
    probs = rng.dirichlet(np.full(k, 0.7), size=(n, m))
    true_mask = np.zeros((n, m, k), dtype=bool)
    sizes = rng.integers(1, max_true + 1, size=(n, m))
    for i in range(n):
        for j in range(m):
            # true labels lean towards probable options, like a verifier that is partly right
            weights = probs[i, j] + 0.1
            chosen = rng.choice(k, size=sizes[i, j], replace=False, p=weights / weights.sum())
            true_mask[i, j, chosen] = True
    categories = rng.choice(["straightforward", "ambiguous", "incapable"], size=n)
    return EpisodeBatch.from_arrays(probs, true_mask, categories=categories)


@pytest.fixture
def make_synthetic() -> SyntheticFactory:
    return synthetic_batch
