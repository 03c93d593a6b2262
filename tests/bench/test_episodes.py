"""Episode generation: grouping, the annotator's labelling rule, categories, reproducibility."""

from __future__ import annotations

import numpy as np

from ups import tasks
from ups.bench.episodes import generate_episode, generate_split
from ups.bench.policy_model import PhaseModel, PolicyModel, default_policy_model
from ups.types import Category

NUT_SQUARE = tasks.get("nut_square")
PLACE = NUT_SQUARE.outcomes.phase("place")
LEFT, RIGHT, DROP = (PLACE.outcome(k).text for k in ("left", "right", "drop"))


def _forced_policy(place: dict[str, float]) -> PolicyModel:
    return PolicyModel(
        NUT_SQUARE.outcomes,
        {
            "grasp": PhaseModel({"grasp": 1.0, "miss": 1e-9}, 1e9),
            "place": PhaseModel(place, 1e9),
        },
    )


def test_straightforward_without_its_mode_is_incapable() -> None:
    left_instruction = next(
        i for i in NUT_SQUARE.instructions if i.category is Category.STRAIGHTFORWARD
    )
    policy = _forced_policy({"left": 1e-9, "right": 1.0, "drop": 1e-9})
    episode = generate_episode(
        left_instruction, NUT_SQUARE.outcomes, policy, np.random.default_rng(0), k=10
    )
    assert episode.category is Category.INCAPABLE
    assert episode.true_sets[1] == {episode.queries[1].none_index}
    grasp = episode.queries[0]
    assert grasp.n_options == 2 and grasp.options[0].samples == tuple(range(10))


def test_ambiguous_with_both_modes() -> None:
    ambiguous = next(i for i in NUT_SQUARE.instructions if i.category is Category.AMBIGUOUS)
    policy = _forced_policy({"left": 0.5, "right": 0.5, "drop": 1e-9})
    episode = generate_episode(
        ambiguous, NUT_SQUARE.outcomes, policy, np.random.default_rng(1), k=10
    )
    place = episode.queries[1]
    texts = {place.options[i].text for i in episode.true_sets[1]}
    assert episode.category is Category.AMBIGUOUS
    assert texts == {LEFT, RIGHT}
    assert {place.options[i].outcome for i in episode.true_sets[1]} == {"left", "right"}
    assert episode.metadata["user_intent"] in {"left", "right"}


def test_splits_are_reproducible() -> None:
    pnp_cup, insert_block = tasks.get("pnp_cup"), tasks.get("insert_block")
    policy = default_policy_model(pnp_cup)
    a = generate_split(pnp_cup, "calibration", policy, seed=4)
    b = generate_split(pnp_cup, "calibration", policy, seed=4)
    assert a == b and len(a) == 80
    assert a != generate_split(pnp_cup, "calibration", policy, seed=5)
    assert all(len(e.queries) == 2 for e in a)
    three = generate_split(insert_block, "test", default_policy_model(insert_block), seed=0)
    assert len(three) == 40 and all(e.n_queries == 3 for e in three)
