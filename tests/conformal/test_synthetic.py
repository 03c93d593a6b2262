"""The synthetic generator draws what it promises."""

from __future__ import annotations

import numpy as np

from ups.conformal.synthetic import synthetic_batch


def test_shapes_label_counts_and_weights() -> None:
    batch = synthetic_batch(20000, np.random.default_rng(0), m=2, k=5, max_true=2)
    assert batch.probs.shape == (20000, 2, 5)
    np.testing.assert_allclose(batch.probs.sum(-1), 1.0)
    counts = batch.true_mask.sum(-1)
    assert set(np.unique(counts)) == {1, 2}
    assert abs(np.mean(counts == 2) - 0.5) < 0.02
    # single labels are drawn with weight p + 0.1: the expected p of the label is E[p(p+.1)]/E[p+.1]
    single = counts == 1
    chosen_p = (batch.probs * batch.true_mask).sum(-1)[single]
    p = batch.probs[single]
    expected = ((p * (p + 0.1)).sum(-1) / (p + 0.1).sum(-1)).mean()
    assert abs(chosen_p.mean() - expected) < 0.01
