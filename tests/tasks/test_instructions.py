"""The paper's instruction tables and the calibration / test splits drawn from them."""

from __future__ import annotations

from collections import Counter

import pytest

from ups.tasks.instructions import load_instructions, split_instructions, task_instructions
from ups.types import Category


def test_the_240_instructions_of_the_paper() -> None:
    counts = Counter((i.task, i.category.value) for i in load_instructions())
    assert counts == {
        ("nut_square", "straightforward"): 60,
        ("nut_square", "ambiguous"): 60,
        ("pnp_cup", "straightforward"): 40,
        ("pnp_cup", "ambiguous"): 40,
        ("insert_block", "straightforward"): 20,
        ("insert_block", "ambiguous"): 20,
    }
    first = task_instructions("nut_square")[0]
    assert first.text == "Please place the nut on the peg with the handle facing left."
    assert first.plausible_intents == ("left",)
    assert all(
        set(i.plausible_intents) == {"left", "right"}
        for i in task_instructions("pnp_cup", Category.AMBIGUOUS)
    )


def test_nut_square_split_is_disjoint_40_20() -> None:
    split = split_instructions("nut_square", seed=0)
    for category in (Category.STRAIGHTFORWARD, Category.AMBIGUOUS):
        calibration = [i for i in split["calibration"] if i.category == category]
        test = [i for i in split["test"] if i.category == category]
        assert (len(calibration), len(test)) == (40, 20)
        assert not {i.index for i in calibration} & {i.index for i in test}
        assert len({i.index for i in calibration}) == 40


def test_insert_block_reuses_each_instruction_evenly() -> None:
    split = split_instructions("insert_block", seed=3)
    uses = Counter(i.index for i in split["calibration"])
    assert len(split["calibration"]) == 80
    assert set(uses.values()) == {2}  # 20 instructions per category, 40 draws each
    assert Counter(i.index for i in split["test"]).most_common(1)[0][1] == 1


def test_splits_are_reproducible_and_seed_dependent() -> None:
    a, b = split_instructions("pnp_cup", 1), split_instructions("pnp_cup", 1)
    assert a == b
    assert a != split_instructions("pnp_cup", 2)


def test_unknown_task_is_named() -> None:
    with pytest.raises(KeyError, match="known tasks"):
        task_instructions("stack_blocks")
