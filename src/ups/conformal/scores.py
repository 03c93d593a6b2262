"""Non-conformity scores: per query, per episode, and the APS variant.

Two rules decide what "covered" means when a query has several true options:

- ``"ups"`` (the paper's Eq. 3): every true option must be in the set, so a query scores
  ``1 - min_{y in true} p(y)``; this is what makes the robot ask about *all* plausible intents;
- ``"knowno"`` (KnowNo, Ren et al. 2023): one true option suffices, ``1 - max_{y in true} p(y)``.

An episode scores the maximum over its queries (sequence-level calibration, Appendix A Eq. 2):
bounding the worst query of a sequence bounds each of its queries, which is what lets the
guarantee survive the dependence of later queries on earlier decisions.

The scalar functions are the reference semantics; the ``*_batch`` functions compute the same
numbers on :class:`~ups.conformal.batch.EpisodeBatch` arrays.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Literal, get_args

import numpy as np

from ups.conformal.batch import BoolArray, EpisodeBatch, FloatArray

Rule = Literal["ups", "knowno"]
RULES: tuple[str, ...] = get_args(Rule)


def check_rule(rule: str) -> Rule:
    if rule not in RULES:
        raise ValueError(f"unknown coverage rule '{rule}': use one of {', '.join(RULES)}")
    return rule  # type: ignore[return-value]


def _true_probabilities(probs: Sequence[float], true_set: Iterable[int]) -> list[float]:
    labels = sorted(set(true_set))
    if not labels:
        raise ValueError("a true set needs at least one option (use {none} when none is correct)")
    if labels[0] < 0 or labels[-1] >= len(probs):
        raise ValueError(f"true labels {labels} outside the {len(probs)} options")
    return [float(probs[y]) for y in labels]


def query_score(probs: Sequence[float], true_set: Iterable[int], rule: Rule = "ups") -> float:
    """Non-conformity of one labelled query (higher: the verifier conforms less)."""
    true_probs = _true_probabilities(probs, true_set)
    if check_rule(rule) == "ups":
        return 1.0 - min(true_probs)
    return 1.0 - max(true_probs)


def episode_score(
    probs_per_query: Sequence[Sequence[float]],
    true_sets_per_query: Sequence[Iterable[int]],
    rule: Rule = "ups",
) -> float:
    """Sequence-level non-conformity: the worst query score of the episode."""
    if len(probs_per_query) != len(true_sets_per_query):
        raise ValueError(
            f"{len(probs_per_query)} probability vectors but {len(true_sets_per_query)} true sets"
        )
    if not probs_per_query:
        raise ValueError("an episode needs at least one query")
    return max(
        query_score(p, t, rule) for p, t in zip(probs_per_query, true_sets_per_query, strict=True)
    )


def query_scores_batch(batch: EpisodeBatch, rule: Rule = "ups") -> FloatArray:
    """Scores of every query, shape (N, M); padded queries score -inf (never the maximum)."""
    if check_rule(rule) == "ups":
        lowest = np.where(batch.true_mask, batch.probs, np.inf).min(axis=-1)
        scores = 1.0 - lowest
    else:
        highest = np.where(batch.true_mask, batch.probs, -np.inf).max(axis=-1)
        scores = 1.0 - highest
    return np.where(batch.query_mask, scores, -np.inf)


def episode_scores_batch(batch: EpisodeBatch, rule: Rule = "ups") -> FloatArray:
    """Sequence-level scores of every episode, shape (N,)."""
    scores: FloatArray = query_scores_batch(batch, rule).max(axis=-1)
    return scores


def aps_scores(
    probs: FloatArray,
    option_mask: BoolArray | None = None,
    rng: np.random.Generator | None = None,
) -> FloatArray:
    """Adaptive Prediction Sets scores (Romano et al. 2020) of every option.

    Options are ranked by decreasing probability (ties by index); an option's score is the mass
    ranked strictly before it plus ``u`` times its own probability. Without ``rng`` u = 1 (the
    cumulative mass up to and including the option); with ``rng`` u ~ Uniform(0, 1) is drawn
    once per query (the randomised last-label rule that makes APS coverage exact). Works on any
    shape ``(..., K)``; padded options (``option_mask`` false) score +inf.
    """
    p = np.asarray(probs, dtype=np.float64)
    valid = np.ones(p.shape, dtype=bool) if option_mask is None else np.asarray(option_mask)
    p = np.where(valid, p, 0.0)
    order = np.argsort(-p, axis=-1, kind="stable")
    sorted_p = np.take_along_axis(p, order, axis=-1)
    before_sorted = np.cumsum(sorted_p, axis=-1) - sorted_p
    before = np.empty_like(before_sorted)
    np.put_along_axis(before, order, before_sorted, axis=-1)
    if rng is None:
        u: FloatArray | float = 1.0
    else:
        u = rng.uniform(size=(*p.shape[:-1], 1))
    scores: FloatArray = np.where(valid, before + u * p, np.inf)
    return scores


def aps_episode_scores_batch(
    batch: EpisodeBatch, rule: Rule = "ups", rng: np.random.Generator | None = None
) -> FloatArray:
    """Sequence-level APS scores: per query the true options' APS scores are combined by the
    rule (max: all must be covered; min: one suffices), then the maximum over queries."""
    label_scores = aps_scores(batch.probs, batch.option_mask, rng)
    if check_rule(rule) == "ups":
        per_query = np.where(batch.true_mask, label_scores, -np.inf).max(axis=-1)
    else:
        per_query = np.where(batch.true_mask, label_scores, np.inf).min(axis=-1)
    per_query = np.where(batch.query_mask, per_query, -np.inf)
    scores: FloatArray = per_query.max(axis=-1)
    return scores
