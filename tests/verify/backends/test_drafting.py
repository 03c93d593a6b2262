"""Draft lookup on hand-made token sequences: which ending is matched, where, and what is copied."""

from __future__ import annotations

import pytest

from ups.verify.backends.drafting import DraftSettings, draft_continuation

SHORT = DraftSettings(longest_match=3, shortest_match=2, max_tokens=3)


def test_what_followed_the_latest_occurrence_of_the_ending_is_copied() -> None:
    # "7 8" occurs at 0 (followed by 1 2 3) and at 5 (followed by 4 5 6); the latest wins
    sequence = [7, 8, 1, 2, 3, 7, 8, 4, 5, 6, 9, 7, 8]
    assert draft_continuation(sequence, limit=10, settings=SHORT) == [4, 5, 6]


def test_the_longest_matching_ending_wins_over_a_later_shorter_one() -> None:
    # "5 7 8" occurs once, early; "7 8" alone occurs later, followed by 0
    sequence = [5, 7, 8, 1, 2, 3, 7, 8, 0, 4, 5, 7, 8]
    assert draft_continuation(sequence, limit=10, settings=SHORT) == [1, 2, 3]


def test_other_sources_are_searched_before_the_sequence_itself() -> None:
    sequence = [3, 4, 9, 9, 3, 4]
    assert draft_continuation(sequence, limit=10, settings=SHORT) == [9, 9, 3]
    assert draft_continuation(sequence, [[1, 3, 4, 6]], limit=10, settings=SHORT) == [6]


def test_the_draft_is_cut_to_the_limit_and_to_the_settings() -> None:
    sequence = [1, 2, 3, 4, 5, 6, 7, 1, 2]
    assert draft_continuation(sequence, limit=2, settings=SHORT) == [3, 4]
    assert draft_continuation(sequence, limit=10, settings=SHORT) == [3, 4, 5]
    assert draft_continuation(sequence, limit=0, settings=SHORT) == []


def test_endings_shorter_than_the_shortest_match_draft_nothing() -> None:
    sequence = [1, 2, 3, 4, 2]  # only the single token 2 recurs
    assert draft_continuation(sequence, limit=5, settings=SHORT) == []
    single = DraftSettings(longest_match=3, shortest_match=1, max_tokens=3)
    assert draft_continuation(sequence, limit=5, settings=single) == [3, 4, 2]


def test_the_sequence_never_matches_its_own_ending() -> None:
    assert draft_continuation([4, 5, 6], limit=5, settings=SHORT) == []
    # a periodic sequence continues its period from an overlapping occurrence
    assert draft_continuation([1, 1, 1], limit=5, settings=SHORT) == [1]


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"longest_match": 2, "shortest_match": 3}, "shortest_match <= longest_match"),
        ({"shortest_match": 0}, "1 <= shortest_match"),
        ({"max_tokens": 0}, "at least one token"),
    ],
)
def test_bad_settings_are_refused(settings: dict[str, int], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        DraftSettings(**settings)
