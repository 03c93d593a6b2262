"""Exchangeable synthetic episodes: data on which the conformal theorem's answer is known.

Every episode draws its verifier probabilities from a Dirichlet and its true labels at random
(leaning towards probable options, like a verifier that is partly right), independently of every
other episode. Episodes are therefore i.i.d. and scores continuous (no ties): exactly the
conditions under which the split-conformal coverage is pinned between 1 - eps and
1 - eps + 1/(n+1). Used by the coverage audit's tests and by ``ups bench audit``.
"""

from __future__ import annotations

import numpy as np

from ups.conformal.batch import EpisodeBatch
from ups.types import Category

CATEGORY_NAMES = np.array([c.value for c in Category])


def synthetic_batch(
    n: int,
    rng: np.random.Generator,
    *,
    m: int = 2,
    k: int = 5,
    max_true: int = 2,
    concentration: float = 0.7,
) -> EpisodeBatch:
    if n < 1 or m < 1 or k < 1 or not 1 <= max_true <= k:
        raise ValueError(f"need n, m, k >= 1 and 1 <= max_true <= k, got {n, m, k, max_true}")
    probs = rng.dirichlet(np.full(k, concentration), size=(n, m))
    sizes = rng.integers(1, max_true + 1, size=(n, m))
    # Rank options by (probability + 0.1) times an exponential race: the smallest keys win, which
    # draws `size` labels without replacement with weights proportional to probability + 0.1.
    keys = rng.exponential(size=(n, m, k)) / (probs + 0.1)
    ranks = np.argsort(np.argsort(keys, axis=-1), axis=-1)
    true_mask = ranks < sizes[..., None]
    categories = CATEGORY_NAMES[rng.integers(len(CATEGORY_NAMES), size=n)]
    return EpisodeBatch.from_arrays(probs, true_mask, categories=categories)
