"""The shared vocabulary: invariants enforced at construction, JSON round trips, decisions."""

from __future__ import annotations

import json

import pytest

from ups.types import (
    NONE_OF_THE_ABOVE,
    Category,
    Decision,
    DecisionKind,
    Episode,
    Option,
    PredictionSet,
    Query,
    ScoredEpisode,
    option_letter,
    to_json,
)


def _query() -> Query:
    return Query.from_narrations(
        "Put the nut on the peg.",
        ["The nut faces left.", "The nut faces right."],
        samples=[(0, 2, 5), (1, 3)],
        outcomes=["left", "right"],
        phase="place",
    )


def test_query_from_narrations_appends_none() -> None:
    query = _query()
    assert query.n_options == 3
    assert query.none_index == 2
    assert query.options[-1].text == NONE_OF_THE_ABOVE and query.options[-1].is_none
    assert query.options[0].samples == (0, 2, 5)
    assert [o.outcome for o in query.options] == ["left", "right", None]
    assert [o.letter for o in query.options] == ["A", "B", "C"]


def test_query_invariants() -> None:
    left = Option(0, "left")
    none = Option(1, NONE_OF_THE_ABOVE, is_none=True)
    with pytest.raises(ValueError, match="last option"):
        Query("instr", (left,))
    with pytest.raises(ValueError, match="indexed"):
        Query("instr", (Option(1, "left"), Option(0, "none", is_none=True)))
    with pytest.raises(ValueError, match="only the last"):
        Query("instr", (Option(0, "x", is_none=True), Option(1, "y", is_none=True)))
    with pytest.raises(ValueError, match="instruction"):
        Query("  ", (left, none))
    with pytest.raises(ValueError, match="carries no samples and no outcome"):
        Option(0, "none", is_none=True, samples=(1,))
    with pytest.raises(ValueError, match="at most 26"):
        option_letter(26)


def test_episode_validates_true_sets() -> None:
    query = _query()
    with pytest.raises(ValueError, match="empty true set"):
        Episode((query,), (frozenset(),), Category.STRAIGHTFORWARD)
    with pytest.raises(ValueError, match="outside"):
        Episode((query,), (frozenset({3}),), Category.STRAIGHTFORWARD)
    with pytest.raises(ValueError, match="true sets"):
        Episode((query,), (frozenset({0}), frozenset({1})), Category.STRAIGHTFORWARD)


def test_scored_episode_validates_probabilities() -> None:
    episode = Episode((_query(),), (frozenset({0, 1}),), "ambiguous")  # type: ignore[arg-type]
    assert episode.category is Category.AMBIGUOUS
    with pytest.raises(ValueError, match="3 options but 2"):
        ScoredEpisode(episode, ((0.5, 0.5),))
    with pytest.raises(ValueError, match="outside"):
        ScoredEpisode(episode, ((0.5, 0.7, -0.2),))


def test_json_round_trips() -> None:
    episode = Episode(
        (_query(), _query().with_instruction("Handle left, please.")),
        (frozenset({0, 1}), frozenset({0})),
        Category.AMBIGUOUS,
        episode_id="nut_square/cal/3",
        task="nut_square",
        metadata={"intent": "left"},
    )
    scored = ScoredEpisode(
        episode, ((0.4, 0.4, 0.2), (0.7, 0.2, 0.1)), scorer="noise", usage={"calls": 2}
    )
    for value in (
        episode,
        scored,
        PredictionSet(frozenset({0, 2}), 3),
        Decision.from_set(PredictionSet(frozenset({1}), 3)),
    ):
        restored = type(value).from_dict(json.loads(to_json(value)))  # type: ignore[attr-defined]
        assert restored == value


@pytest.mark.parametrize(
    ("members", "kind", "option", "empty"),
    [
        ({1}, DecisionKind.EXECUTE, 1, False),
        ({0, 1}, DecisionKind.CLARIFY, None, False),
        ({0, 2}, DecisionKind.CLARIFY, None, False),  # an option and "none": ask
        ({2}, DecisionKind.INTERVENE, None, False),
        (set(), DecisionKind.INTERVENE, None, True),
    ],
)
def test_decision_rule(
    members: set[int], kind: DecisionKind, option: int | None, empty: bool
) -> None:
    decision = Decision.from_set(PredictionSet(frozenset(members), 3))
    assert (decision.kind, decision.option, decision.empty) == (kind, option, empty)


def test_prediction_set_properties() -> None:
    prediction = PredictionSet(frozenset({0, 2}), 3)
    assert prediction.contains_none and not prediction.only_none
    assert prediction.covers({0}) and not prediction.covers({0, 1})
    with pytest.raises(ValueError, match="outside"):
        PredictionSet(frozenset({3}), 3)
