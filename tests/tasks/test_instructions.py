"""Instruction tables and the calibration / test splits drawn from them."""

from __future__ import annotations

from collections import Counter

import pytest

from ups import tasks
from ups.config import SettingError
from ups.tasks.instructions import SplitSpec
from ups.types import Category


def test_nut_square_split_is_disjoint_40_20() -> None:
    split = tasks.get("nut_square").split(seed=0)
    for category in (Category.STRAIGHTFORWARD, Category.AMBIGUOUS):
        calibration = [i for i in split["calibration"] if i.category == category]
        test = [i for i in split["test"] if i.category == category]
        assert (len(calibration), len(test)) == (40, 20)
        assert not {i.index for i in calibration} & {i.index for i in test}
        assert len({i.index for i in calibration}) == 40


def test_insert_block_reuses_each_instruction_evenly() -> None:
    split = tasks.get("insert_block").split(seed=3)
    uses = Counter(i.index for i in split["calibration"])
    assert len(split["calibration"]) == 80
    assert set(uses.values()) == {2}  # 20 instructions per category, 40 draws each
    assert Counter(i.index for i in split["test"]).most_common(1)[0][1] == 1


def test_splits_are_reproducible_and_seed_dependent() -> None:
    pnp = tasks.get("pnp_cup")
    a, b = pnp.split(1), pnp.split(1)
    assert a == b
    assert a != pnp.split(2)


def test_split_sizes_are_checked() -> None:
    # a negative calibration size once silently gave 118 calibration and 0 test instructions
    with pytest.raises(SettingError, match="n_calibration = -1: must be at least 1"):
        SplitSpec(-1, 20, disjoint=True)
    with pytest.raises(SettingError, match="n_test = 0"):
        SplitSpec(40, 0, disjoint=True)
    with pytest.raises(ValueError, match="fewer than the 70 a disjoint split needs"):
        tasks.get("nut_square").split(0, SplitSpec(50, 20, disjoint=True))
