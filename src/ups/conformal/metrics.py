"""How good a set predictor is on labelled test episodes: the paper's Fig. 5-7 metrics.

Episode-level rates count an episode once if any of its queries triggers the event (a robot
that asks one question during a task has asked for clarification in that task); query-level
rates count every verifier call. Set size is reported both ways: ``mean_set_size`` over every
query, and ``episode_set_size``, the largest set of each episode averaged over episodes. The
paper's target (2 for an ambiguous instruction, 1 otherwise) is the episode's: an ambiguous
request is open at one deciding query, so a perfect verifier's per-query mean is below 2 by
construction (1.5 with two phases, 1.33 with three).

Coverage follows the paper's Theorem 1: an episode is covered when every true option of every
query is in its set; ``coverage_any`` is KnowNo's weaker event (at least one true option per
query).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.conformal.batch import BoolArray, EpisodeBatch
from ups.conformal.predictors import SetPredictor
from ups.types import Category, DecisionKind, PredictionSet

OVERALL = "overall"


@dataclass(frozen=True)
class SetOutcomes:
    """Per-query results of a predictor on a batch (arrays of shape (N, M) unless noted)."""

    set_mask: BoolArray
    """(N, M, K): membership of each option in its query's set."""
    size: npt.NDArray[np.int64]
    covered_all: BoolArray
    covered_any: BoolArray
    empty: BoolArray
    intervene: BoolArray
    clarify: BoolArray
    execute: BoolArray
    query_mask: BoolArray
    categories: npt.NDArray[np.str_]

    def prediction_set(self, episode: int, query: int, n_options: int) -> PredictionSet:
        members = np.flatnonzero(self.set_mask[episode, query, :n_options])
        return PredictionSet(frozenset(int(m) for m in members), n_options)

    def decision_kind(self, episode: int, query: int) -> DecisionKind:
        if self.execute[episode, query]:
            return DecisionKind.EXECUTE
        if self.clarify[episode, query]:
            return DecisionKind.CLARIFY
        return DecisionKind.INTERVENE


def evaluate_batch(predictor: SetPredictor, batch: EpisodeBatch) -> SetOutcomes:
    """Sets, coverage and decisions of a (fitted) predictor on every query of ``batch``."""
    sets = predictor.set_masks(batch.probs, batch.option_mask) & batch.option_mask
    real = batch.query_mask
    size = sets.sum(axis=-1)
    none_index = batch.option_mask.sum(axis=-1) - 1
    has_none = np.take_along_axis(sets, np.maximum(none_index, 0)[..., None], axis=-1)[..., 0]
    covered_all = ~np.any(batch.true_mask & ~sets, axis=-1)
    covered_any = np.any(batch.true_mask & sets, axis=-1)
    empty = (size == 0) & real
    only_none = (size == 1) & has_none & real
    return SetOutcomes(
        set_mask=sets,
        size=size,
        covered_all=covered_all | ~real,
        covered_any=covered_any | ~real,
        empty=empty,
        intervene=empty | only_none,
        clarify=(size > 1) & real,
        execute=(size == 1) & ~has_none & real,
        query_mask=real,
        categories=batch.categories,
    )


@dataclass(frozen=True)
class Metrics:
    n_episodes: int
    n_queries: int
    coverage: float
    coverage_any: float
    query_coverage: float
    clarification_rate: float
    query_clarification_rate: float
    intervention_rate: float
    empty_set_rate: float
    mean_set_size: float
    episode_set_size: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _rate(values: BoolArray | npt.NDArray[np.float64]) -> float:
    return float(values.mean()) if values.size else float("nan")


def compute_metrics(outcomes: SetOutcomes, episodes: npt.ArrayLike | None = None) -> Metrics:
    """Metrics over the selected episodes (a boolean mask or index array; all by default)."""
    select = (
        np.ones(outcomes.size.shape[0], dtype=bool) if episodes is None else np.asarray(episodes)
    )
    real = outcomes.query_mask[select]
    sizes = outcomes.size[select][real]

    def any_query(event: BoolArray) -> BoolArray:
        return np.asarray(np.any(event[select] & outcomes.query_mask[select], axis=-1))

    def all_queries(event: BoolArray) -> BoolArray:
        return np.asarray(np.all(event[select] | ~outcomes.query_mask[select], axis=-1))

    n_episodes = int(real.shape[0])
    return Metrics(
        n_episodes=n_episodes,
        n_queries=int(real.sum()),
        coverage=_rate(all_queries(outcomes.covered_all)),
        coverage_any=_rate(all_queries(outcomes.covered_any)),
        query_coverage=_rate(outcomes.covered_all[select][real]),
        clarification_rate=_rate(any_query(outcomes.clarify)),
        query_clarification_rate=_rate(outcomes.clarify[select][real]),
        intervention_rate=_rate(any_query(outcomes.intervene)),
        empty_set_rate=_rate(any_query(outcomes.empty)),
        mean_set_size=_rate(sizes.astype(np.float64)),
        episode_set_size=_rate(
            np.max(np.where(real, outcomes.size[select], 0), axis=-1).astype(np.float64)
        ),
    )


def metrics_by_category(outcomes: SetOutcomes) -> dict[str, Metrics]:
    """Overall metrics, then one entry per category present (in the paper's order)."""
    result = {OVERALL: compute_metrics(outcomes)}
    for category in Category:
        chosen = outcomes.categories == category.value
        if np.any(chosen):
            result[category.value] = compute_metrics(outcomes, chosen)
    return result
