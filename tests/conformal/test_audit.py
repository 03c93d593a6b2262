"""The coverage audit on exchangeable synthetic data: the theorem's bounds must hold, and a
miscalibrated predictor must be caught."""

from __future__ import annotations

import numpy as np
import pytest

from ups.conformal import (
    APSPredictor,
    EpisodeBatch,
    SequenceConformalPredictor,
    coverage_audit,
)
from ups.conformal.batch import FloatArray

from .conftest import SyntheticFactory

GRID = [(n, eps) for n in (20, 80, 300) for eps in (0.05, 0.15, 0.3)]


@pytest.mark.parametrize("rule", ["ups", "knowno"])
@pytest.mark.parametrize(("n", "epsilon"), GRID)
def test_cp_coverage_within_theorem_bounds(
    make_synthetic: SyntheticFactory, n: int, epsilon: float, rule: str
) -> None:
    rng = np.random.default_rng(1000 * n + int(100 * epsilon))
    pool = make_synthetic(n + 400, rng)
    audit = coverage_audit(
        pool,
        lambda: SequenceConformalPredictor(epsilon, rule),
        n,
        rng,
        n_splits=1000,  # type: ignore[arg-type]
    )
    assert audit.within_bounds(z=4.0), audit.to_dict()
    # the mean is k/(n+1) exactly in expectation over splits of any fixed pool
    assert abs(audit.mean - audit.expected_mean) < 4 * audit.standard_error + 1e-12
    # its spread matches the Beta-binomial law of split conformal within sampling error
    assert 0.75 * audit.expected_std < audit.std < 1.25 * audit.expected_std


@pytest.mark.parametrize("randomized", [False, True])
@pytest.mark.parametrize(("n", "epsilon"), [(40, 0.1), (150, 0.2)])
def test_aps_coverage_within_theorem_bounds(
    make_synthetic: SyntheticFactory, n: int, epsilon: float, randomized: bool
) -> None:
    rng = np.random.default_rng(n)
    pool = make_synthetic(n + 400, rng)

    def make() -> APSPredictor:
        seed = int(rng.integers(1 << 30))
        return APSPredictor(epsilon, randomized=randomized, rng=np.random.default_rng(seed))

    audit = coverage_audit(pool, make, n, rng, n_splits=1000)
    if randomized:
        # randomisation breaks the ties, so coverage is exact: both bounds hold
        assert audit.within_bounds(z=4.0), audit.to_dict()
    else:
        # without it many episodes tie at a score of 1 (the true option ranked last), and the
        # theorem only promises validity: coverage at least 1 - eps, possibly much more
        assert audit.mean >= audit.lower_bound - 4 * audit.standard_error, audit.to_dict()
        assert audit.mean > audit.upper_bound


class FakeOffByThreePredictor(SequenceConformalPredictor):
    """A deliberately broken calibration: three order statistics too low."""

    def fit_batch(self, batch: EpisodeBatch) -> FakeOffByThreePredictor:
        scores: FloatArray = np.sort(self.calibration_scores(batch))
        k = int(np.ceil((scores.size + 1) * (1 - self.epsilon)))
        self.calibration_scores_ = scores
        self.qhat_ = float(scores[k - 4])
        return self


def test_audit_catches_an_undercovering_predictor(make_synthetic: SyntheticFactory) -> None:
    rng = np.random.default_rng(5)
    pool = make_synthetic(480, rng)
    audit = coverage_audit(pool, lambda: FakeOffByThreePredictor(0.15), 80, rng, n_splits=1000)
    assert not audit.within_bounds(z=4.0)
    assert audit.mean < audit.lower_bound


def test_bounds_by_hand(make_synthetic: SyntheticFactory) -> None:
    rng = np.random.default_rng(0)
    audit = coverage_audit(
        make_synthetic(60, rng), lambda: SequenceConformalPredictor(0.2), 39, rng, n_splits=5
    )
    assert audit.n_test == 21
    assert audit.lower_bound == pytest.approx(0.8)
    assert audit.upper_bound == pytest.approx(0.8 + 1 / 40)
    assert audit.expected_mean == pytest.approx(32 / 40)  # k = ceil(40 * 0.8) = 32


def test_impossible_split_is_rejected(make_synthetic: SyntheticFactory) -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="cannot split"):
        coverage_audit(make_synthetic(10, rng), lambda: SequenceConformalPredictor(0.2), 10, rng)
