"""Coverage audit: does a calibrated predictor deliver the theorem's coverage on this data?

Repeatedly split a pool of scored episodes into calibration and test parts, calibrate on one,
measure coverage on the other. For exchangeable episodes with continuous scores, the split
conformal theorem pins the expected test coverage between ``1 - eps`` and
``1 - eps + 1/(n+1)``; more precisely it equals k/(n+1), k = ceil((n+1)(1-eps)), and this holds
even conditionally on the pool (a random split places the test episode at a uniformly random
rank among the n+1). The audit reports the mean and spread over splits against those numbers,
so a violation points at an implementation bug or at non-exchangeable data.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from rich.progress import track

from ups.conformal.batch import EpisodeBatch, FloatArray
from ups.conformal.metrics import evaluate_batch
from ups.conformal.predictors import CalibratedPredictor
from ups.conformal.quantile import quantile_rank
from ups.types import ScoredEpisode


@dataclass(frozen=True)
class CoverageAudit:
    predictor: str
    rule: str
    epsilon: float
    n_calibration: int
    n_test: int
    coverages: FloatArray
    """Test coverage of each split."""

    @property
    def n_splits(self) -> int:
        return int(self.coverages.size)

    @property
    def mean(self) -> float:
        return float(self.coverages.mean())

    @property
    def std(self) -> float:
        return float(self.coverages.std(ddof=1)) if self.n_splits > 1 else 0.0

    @property
    def standard_error(self) -> float:
        """Monte-Carlo error of :attr:`mean` (splits are independent given the pool)."""
        return self.std / math.sqrt(self.n_splits)

    @property
    def lower_bound(self) -> float:
        return 1.0 - self.epsilon

    @property
    def upper_bound(self) -> float:
        """Upper bound of expected coverage; it only holds when scores have no ties."""
        return 1.0 - self.epsilon + 1.0 / (self.n_calibration + 1)

    @property
    def expected_mean(self) -> float:
        k = quantile_rank(self.n_calibration, self.epsilon)
        return 1.0 if k > self.n_calibration else k / (self.n_calibration + 1)

    @property
    def expected_std(self) -> float:
        """Spread of test coverage over fresh calibration sets: coverage given the calibration
        set is Beta(k, n+1-k), and the test set adds binomial noise around it."""
        n = self.n_calibration
        k = quantile_rank(n, self.epsilon)
        if k > n:
            return 0.0
        a, b = float(k), float(n + 1 - k)
        var_conditional = a * b / ((a + b) ** 2 * (a + b + 1))
        mean_bernoulli_var = a * b / ((a + b) * (a + b + 1))
        return math.sqrt(var_conditional + mean_bernoulli_var / self.n_test)

    def within_bounds(self, z: float = 4.0) -> bool:
        """Whether the mean lies within the theorem's bounds up to ``z`` Monte-Carlo errors."""
        slack = z * self.standard_error
        return self.lower_bound - slack <= self.mean <= self.upper_bound + slack

    def to_dict(self) -> dict[str, Any]:
        return {
            "predictor": self.predictor,
            "rule": self.rule,
            "epsilon": self.epsilon,
            "n_calibration": self.n_calibration,
            "n_test": self.n_test,
            "n_splits": self.n_splits,
            "mean": self.mean,
            "std": self.std,
            "q05": float(np.quantile(self.coverages, 0.05)),
            "q95": float(np.quantile(self.coverages, 0.95)),
            "lower_bound": self.lower_bound,
            "upper_bound": self.upper_bound,
            "expected_mean": self.expected_mean,
            "expected_std": self.expected_std,
            "within_bounds": self.within_bounds(),
        }


def coverage_audit(
    episodes: EpisodeBatch | Sequence[ScoredEpisode],
    make_predictor: Callable[[], CalibratedPredictor],
    n_calibration: int,
    rng: np.random.Generator,
    *,
    n_splits: int = 1000,
    n_test: int | None = None,
    progress: bool = False,
) -> CoverageAudit:
    """Audit ``make_predictor()``'s coverage over ``n_splits`` random calibration/test splits.

    Coverage is the predictor's own guarantee: all true options of every query for the "ups"
    rule, at least one per query for "knowno".
    """
    batch = episodes if isinstance(episodes, EpisodeBatch) else EpisodeBatch.from_episodes(episodes)
    pool = batch.n_episodes
    test_size = pool - n_calibration if n_test is None else n_test
    if n_calibration < 1 or test_size < 1 or n_calibration + test_size > pool:
        raise ValueError(
            f"cannot split {pool} episodes into {n_calibration} calibration and {test_size} "
            "test episodes: lower n_calibration or provide more episodes"
        )
    if n_splits < 1:
        raise ValueError(f"n_splits must be positive, got {n_splits}")
    probe = make_predictor()
    coverages = np.empty(n_splits)
    splits = range(n_splits)
    for s in track(splits, description="coverage audit") if progress else splits:
        order = rng.permutation(pool)
        predictor = make_predictor().fit_batch(batch.subset(order[:n_calibration]))
        test = batch.subset(order[n_calibration : n_calibration + test_size])
        outcomes = evaluate_batch(predictor, test)
        covered = outcomes.covered_all if probe.rule == "ups" else outcomes.covered_any
        coverages[s] = np.all(covered, axis=-1).mean()
    return CoverageAudit(
        predictor=probe.name,
        rule=probe.rule,
        epsilon=probe.epsilon,
        n_calibration=n_calibration,
        n_test=test_size,
        coverages=coverages,
    )
