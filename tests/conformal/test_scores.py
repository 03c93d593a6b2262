"""Non-conformity scores: hand-computed values and agreement of scalar and batch forms."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ups.conformal import (
    EpisodeBatch,
    aps_episode_scores_batch,
    aps_scores,
    episode_score,
    episode_scores_batch,
    query_score,
)


def test_query_score_rules_by_hand() -> None:
    probs = [0.5, 0.3, 0.2]
    assert query_score(probs, {0}) == pytest.approx(0.5)
    # "ups": every true option must be covered -> the least probable true option decides
    assert query_score(probs, {0, 1}, rule="ups") == pytest.approx(0.7)
    # "knowno": one true option suffices -> the most probable decides
    assert query_score(probs, {0, 1}, rule="knowno") == pytest.approx(0.5)


def test_episode_score_is_the_worst_query() -> None:
    probs = [[0.9, 0.1], [0.4, 0.35, 0.25]]
    true_sets = [{0}, {0, 1}]
    # query scores: 0.1 and 1 - 0.35 = 0.65
    assert episode_score(probs, true_sets) == pytest.approx(0.65)
    assert episode_score(probs, true_sets, rule="knowno") == pytest.approx(0.6)


def test_bad_inputs_are_rejected() -> None:
    with pytest.raises(ValueError, match="unknown coverage rule"):
        query_score([0.5, 0.5], {0}, rule="maximal")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="at least one option"):
        query_score([0.5, 0.5], set())
    with pytest.raises(ValueError, match="outside"):
        query_score([0.5, 0.5], {2})
    with pytest.raises(ValueError, match="true sets"):
        episode_score([[0.5, 0.5]], [{0}, {1}])


def test_aps_scores_by_hand() -> None:
    probs = np.array([0.2, 0.5, 0.3])  # ranking: 1 (0.5), 2 (0.3), 0 (0.2)
    # non-randomised: cumulative mass up to and including the option
    np.testing.assert_allclose(aps_scores(probs), [1.0, 0.5, 0.8])


def test_aps_randomised_scores_by_hand() -> None:
    probs = np.array([0.2, 0.5, 0.3])
    u = np.random.default_rng(7).uniform(size=(1,))[0]
    scores = aps_scores(probs, rng=np.random.default_rng(7))
    np.testing.assert_allclose(scores, [0.8 + u * 0.2, u * 0.5, 0.5 + u * 0.3])


def test_aps_ties_break_by_index() -> None:
    np.testing.assert_allclose(aps_scores(np.array([0.25, 0.25, 0.5])), [0.75, 1.0, 0.5])


@st.composite
def random_batches(draw: st.DrawFn) -> tuple[list[list[np.ndarray]], list[list[set[int]]]]:
    n = draw(st.integers(1, 6))
    probs: list[list[np.ndarray]] = []
    true_sets: list[list[set[int]]] = []
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    for _ in range(n):
        m = draw(st.integers(1, 3))
        episode_probs, episode_sets = [], []
        for _ in range(m):
            k = draw(st.integers(1, 6))
            episode_probs.append(rng.dirichlet(np.ones(k)))
            size = draw(st.integers(1, k))
            episode_sets.append(set(rng.choice(k, size=size, replace=False).tolist()))
        probs.append(episode_probs)
        true_sets.append(episode_sets)
    return probs, true_sets


def _pack(probs: list[list[np.ndarray]], true_sets: list[list[set[int]]]) -> EpisodeBatch:
    n, m = len(probs), max(len(e) for e in probs)
    k = max(len(q) for e in probs for q in e)
    p = np.zeros((n, m, k))
    t = np.zeros((n, m, k), dtype=bool)
    o = np.zeros((n, m, k), dtype=bool)
    q = np.zeros((n, m), dtype=bool)
    for i, (episode_probs, episode_sets) in enumerate(zip(probs, true_sets, strict=True)):
        for j, (pq, tq) in enumerate(zip(episode_probs, episode_sets, strict=True)):
            p[i, j, : len(pq)] = pq
            o[i, j, : len(pq)] = True
            t[i, j, sorted(tq)] = True
            q[i, j] = True
    return EpisodeBatch.from_arrays(p, t, o, q)


@given(random_batches(), st.sampled_from(["ups", "knowno"]))
def test_batch_scores_equal_scalar_reference(data, rule) -> None:  # type: ignore[no-untyped-def]
    probs, true_sets = data
    batch = _pack(probs, true_sets)
    expected = [episode_score(p, t, rule) for p, t in zip(probs, true_sets, strict=True)]
    np.testing.assert_allclose(episode_scores_batch(batch, rule), expected)


@given(random_batches(), st.sampled_from(["ups", "knowno"]))
def test_aps_batch_scores_equal_per_query_reference(data, rule) -> None:  # type: ignore[no-untyped-def]
    probs, true_sets = data
    batch = _pack(probs, true_sets)
    combine = max if rule == "ups" else min
    expected = [
        max(combine(aps_scores(pq)[y] for y in tq) for pq, tq in zip(ep, et, strict=True))
        for ep, et in zip(probs, true_sets, strict=True)
    ]
    np.testing.assert_allclose(aps_episode_scores_batch(batch, rule), expected)
