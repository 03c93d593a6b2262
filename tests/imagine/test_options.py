"""Grouping narrated proposals into the options of a query."""

from __future__ import annotations

import numpy as np

from ups.imagine.options import group_narrations, query_from_narrations

A, B, C = "The nut faces left.", "The nut faces right.", "The nut falls."


def test_grouping_keeps_sample_indices() -> None:
    texts, samples = group_narrations([A, B, A, C, A], np.random.default_rng(0))
    assert sorted(texts) == sorted([A, B, C])
    by_text = dict(zip(texts, samples, strict=True))
    assert by_text[A] == (0, 2, 4) and by_text[B] == (1,) and by_text[C] == (3,)


def test_option_order_is_random_but_seeded() -> None:
    orders = {tuple(group_narrations([A, B, C], np.random.default_rng(s))[0]) for s in range(30)}
    assert len(orders) > 1
    first = group_narrations([A, B, C], np.random.default_rng(4))
    assert first == group_narrations([A, B, C], np.random.default_rng(4))


def test_query_appends_none_and_keeps_samples() -> None:
    query = query_from_narrations("put it on", [B, B, A], np.random.default_rng(1), phase="place")
    assert query.n_options == 3 and query.options[-1].is_none and query.phase == "place"
    assert sorted(o.samples for o in query.options[:-1]) == [(0, 1), (2,)]
