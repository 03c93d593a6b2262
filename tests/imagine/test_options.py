"""Grouping narrated proposals into the options of a query."""

from __future__ import annotations

import numpy as np
import pytest

from ups.imagine.options import group_narrations, query_from_narrations
from ups.imagine.protocols import Narration

A = Narration("The nut faces left.", "left")
B = Narration("The nut faces right.", "right")
C = Narration("The nut falls.", "drop")


def test_grouping_keeps_sample_indices() -> None:
    narrations, samples = group_narrations([A, B, A, C, A], np.random.default_rng(0))
    assert sorted(n.text for n in narrations) == sorted(n.text for n in (A, B, C))
    by_key = {n.key: group for n, group in zip(narrations, samples, strict=True)}
    assert by_key["left"] == (0, 2, 4) and by_key["right"] == (1,) and by_key["drop"] == (3,)


def test_option_order_is_random_but_seeded() -> None:
    orders = {tuple(group_narrations([A, B, C], np.random.default_rng(s))[0]) for s in range(30)}
    assert len(orders) > 1
    first = group_narrations([A, B, C], np.random.default_rng(4))
    assert first == group_narrations([A, B, C], np.random.default_rng(4))


def test_query_appends_none_and_keeps_samples_and_keys() -> None:
    query = query_from_narrations("put it on", [B, B, A], np.random.default_rng(1), phase="place")
    assert query.n_options == 3 and query.options[-1].is_none and query.phase == "place"
    assert sorted(o.samples for o in query.options[:-1]) == [(0, 1), (2,)]
    assert {o.outcome for o in query.options} == {"left", "right", None}
    for option in query.options[:-1]:
        assert option.text == (A if option.outcome == "left" else B).text


def test_one_sentence_names_one_outcome() -> None:
    with pytest.raises(ValueError, match="two outcome keys"):
        group_narrations([A, Narration(A.text, "drop")], np.random.default_rng(0))
