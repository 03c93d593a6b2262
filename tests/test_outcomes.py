"""Outcome tables and the annotator's labelling rule, on hand-built queries."""

from __future__ import annotations

import pytest

from ups.outcomes import (
    ANY_INTENT,
    Outcome,
    PhaseOutcomes,
    TaskOutcomes,
    correct_option,
    realised_episode,
    realised_option_set,
    true_option_set,
)
from ups.types import Category, Episode, Query

NONE: frozenset[str] = frozenset()
OUTCOMES = TaskOutcomes(
    (
        PhaseOutcomes(
            "grasp",
            (Outcome("grasp", "It grasps.", ANY_INTENT), Outcome("miss", "It misses.", NONE)),
        ),
        PhaseOutcomes(
            "place",
            (
                Outcome("left", "It goes left.", frozenset({"left"})),
                Outcome("right", "It goes right.", frozenset({"right"})),
                Outcome("drop", "It drops.", NONE),
            ),
        ),
    )
)
TEXT = {o.key: o.text for p in OUTCOMES for o in p.outcomes}


def _query(*keys: str, phase: str = "place") -> Query:
    return Query.from_narrations("instr", [TEXT[k] for k in keys], outcomes=list(keys), phase=phase)


def test_labelling_rule_by_hand() -> None:
    query = _query("drop", "right", "left")  # options: 0 drop, 1 right, 2 left, 3 none
    assert true_option_set(query, OUTCOMES, ["left"]) == {2}
    assert true_option_set(query, OUTCOMES, ["left", "right"]) == {1, 2}
    only_right = _query("right", "drop")  # 0 right, 1 drop, 2 none
    assert true_option_set(only_right, OUTCOMES, ["left"]) == {2}
    # ambiguous with one mode missing: the user might want the missing one -> "none" too
    assert true_option_set(only_right, OUTCOMES, ["left", "right"]) == {0, 2}
    # a neutral success (a grasp) serves every intent
    assert true_option_set(_query("grasp", phase="grasp"), OUTCOMES, ["left", "right"]) == {0}


def test_a_phase_builds_the_query_of_the_outcomes_shown() -> None:
    place = OUTCOMES.phase("place")
    shown = (place.outcome("drop"), place.outcome("left"))
    assert place.query("instr", shown) == _query("drop", "left")
    every = place.query("instr")  # every outcome, in table order, then "none"
    assert [o.text for o in every.options] == [
        "It goes left.",
        "It goes right.",
        "It drops.",
        every.options[-1].text,
    ]
    assert every.options[-1].is_none and true_option_set(every, OUTCOMES, ["right"]) == {1}


def test_correct_option_and_achievement() -> None:
    query = _query("drop", "right", "left")
    assert correct_option(query, OUTCOMES, "left") == 2
    assert correct_option(_query("drop"), OUTCOMES, "left") is None
    assert OUTCOMES.achieves("right", "right") and not OUTCOMES.achieves("drop", "right")
    assert OUTCOMES.achieves("grasp", "left")
    with pytest.raises(KeyError, match="no phase has an outcome 'dance'"):
        OUTCOMES.achieves("dance", "left")


def test_labels_come_from_keys_never_from_sentences() -> None:
    # the sentence says "left", but the key is what the narrator reported: a drop
    misleading = Query.from_narrations("instr", ["It goes left."], outcomes=["drop"], phase="place")
    assert true_option_set(misleading, OUTCOMES, ["left"]) == {misleading.none_index}
    keyless = Query.from_narrations("instr", ["It goes left."], phase="place")
    with pytest.raises(ValueError, match="carries no outcome key"):
        true_option_set(keyless, OUTCOMES, ["left"])
    with pytest.raises(ValueError, match="phase"):
        true_option_set(
            Query.from_narrations("instr", ["x"], outcomes=["left"]), OUTCOMES, ["left"]
        )


def test_tables_are_checked_when_built() -> None:
    assert OUTCOMES.intents == ("left", "right")
    assert OUTCOMES.final_outcome("right").key == "right"
    with pytest.raises(ValueError, match="repeats an outcome"):
        PhaseOutcomes("p", (Outcome("a", "x", NONE), Outcome("a", "y", NONE)))
    # one key, one meaning across the task
    with pytest.raises(ValueError, match="achieves different intents"):
        TaskOutcomes(
            (
                PhaseOutcomes("a", (Outcome("ok", "x", ANY_INTENT),)),
                PhaseOutcomes("b", (Outcome("ok", "y", NONE),)),
            )
        )
    with pytest.raises(ValueError, match="its intents: left, right"):
        OUTCOMES.check_intent("up")
    with pytest.raises(KeyError, match="phases: grasp, place"):
        OUTCOMES.phase("insert")


def _sampled(*keys: str, phase: str = "place") -> Query:
    """A query of K samples imagined as ``keys``, grouped by outcome in order of appearance."""
    distinct = list(dict.fromkeys(keys))
    groups = [[i for i, k in enumerate(keys) if k == key] for key in distinct]
    return Query.from_narrations(
        "instr", [TEXT[k] for k in distinct], groups, outcomes=distinct, phase=phase
    )


def test_real_truth_asks_half_of_an_options_samples_to_really_achieve_the_intent() -> None:
    # imagined: samples 0, 2, 3 left; sample 1 right -> options 0 left, 1 right, 2 none
    query = _sampled("left", "right", "left", "left")
    assert [o.samples for o in query.options[:-1]] == [(0, 2, 3), (1,)]
    # two of the three "left" samples really go left: the option stays true for "left"
    assert realised_option_set(query, ["left", "right", "drop", "left"], OUTCOMES, ["left"]) == {0}
    # one of three: executing it fails more often than not, so only "none" is really true
    assert realised_option_set(query, ["left", "right", "drop", "drop"], OUTCOMES, ["left"]) == {2}
    # the imagined "right" sample really went left: true for "left", and "right" has none
    real = ["drop", "left", "drop", "drop"]
    assert realised_option_set(query, real, OUTCOMES, ["left", "right"]) == {1, 2}
    with pytest.raises(ValueError, match="one real outcome key per sample"):
        realised_option_set(query, ["left"], OUTCOMES, ["left"])
    with pytest.raises(ValueError, match="no samples"):
        realised_option_set(_query("left"), [], OUTCOMES, ["left"])


def test_a_realised_episode_keeps_its_queries_and_category() -> None:
    queries = (_sampled("grasp", "grasp", phase="grasp"), _sampled("left", "drop"))
    metadata = {"plausible_intents": ["left"], "sample_outcomes": [["miss", "miss"], None]}
    episode = Episode(
        queries,
        (frozenset({0}), frozenset({0})),
        Category.STRAIGHTFORWARD,
        episode_id="e",
        metadata=metadata,
    )
    with pytest.raises(ValueError, match="no real outcome"):
        realised_episode(episode, OUTCOMES)
    real = {**metadata, "sample_outcomes": [["miss", "miss"], ["drop", "left"]]}
    realised = realised_episode(
        Episode(queries, episode.true_sets, episode.category, "e", metadata=real), OUTCOMES
    )
    # the grasp really missed twice -> none; the imagined drop (sample 1) really went left
    assert realised.true_sets == (frozenset({1}), frozenset({1}))
    assert realised.queries == queries and realised.category is Category.STRAIGHTFORWARD
