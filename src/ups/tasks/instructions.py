"""Instruction tables and their calibration / test splits.

A task ships its instruction table (the paper's Appendix tables) as ``instructions.json`` in its
folder. Each instruction carries its category and the intents it plausibly means: a
straightforward instruction has one ("left"), an ambiguous one has several ("left" or "right").
Splits follow the paper's protocol: per category, ``n_calibration`` calibration and ``n_test``
test pairs. A task with enough instructions draws disjoint splits; the others reuse their
instructions with new initial states and samples, as the paper describes for its hardware tasks.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib.resources.abc import Traversable
from typing import Literal

import numpy as np

from ups.config import at_least
from ups.types import Category

Split = Literal["calibration", "test"]
SPLITS: tuple[Split, ...] = ("calibration", "test")
INSTRUCTIONS_FILE = "instructions.json"


@dataclass(frozen=True)
class Instruction:
    task: str
    category: Category
    """``straightforward`` or ``ambiguous``; ``incapable`` is decided later by the samples."""
    text: str
    intent_label: str
    """The paper's label, e.g. "c.c.w. (left)" or "left or right"."""
    plausible_intents: tuple[str, ...]
    index: int
    """Position in the task's instruction table (stable identifier)."""


@dataclass(frozen=True)
class SplitSpec:
    """How many (initial state, instruction) pairs each split draws per category."""

    n_calibration: int
    n_test: int
    disjoint: bool
    """True: test instructions are never seen in calibration (needs enough instructions)."""

    def __post_init__(self) -> None:
        at_least("n_calibration", self.n_calibration, 1)
        at_least("n_test", self.n_test, 1)


def load_instructions(task: str, table: Traversable) -> tuple[Instruction, ...]:
    """The instruction table of ``task`` from its JSON file, in table order."""
    entries = json.loads(table.read_text(encoding="utf-8"))
    return tuple(
        Instruction(
            task=task,
            category=Category(entry["category"]),
            text=entry["instruction"],
            intent_label=entry["intent_label"],
            plausible_intents=tuple(entry["plausible_intents"]),
            index=index,
        )
        for index, entry in enumerate(entries)
    )


def _draw(pool: list[Instruction], n: int, rng: np.random.Generator) -> list[Instruction]:
    """n instructions, each used as evenly as possible: whole shuffled passes, then a partial."""
    drawn: list[Instruction] = []
    while len(drawn) < n:
        order = rng.permutation(len(pool))
        drawn.extend(pool[i] for i in order[: n - len(drawn)])
    return drawn


def split_instructions(
    instructions: tuple[Instruction, ...], spec: SplitSpec, seed: int
) -> dict[Split, list[Instruction]]:
    """The calibration and test instructions, straightforward first, then ambiguous.

    The same seed always gives the same split.
    """
    rng = np.random.default_rng(seed)
    result: dict[Split, list[Instruction]] = {"calibration": [], "test": []}
    for category in (Category.STRAIGHTFORWARD, Category.AMBIGUOUS):
        pool = [i for i in instructions if i.category == category]
        if spec.disjoint:
            needed = spec.n_calibration + spec.n_test
            if needed > len(pool):
                raise ValueError(
                    f"there are {len(pool)} {category.value} instructions, fewer than the "
                    f"{needed} a disjoint split needs"
                )
            order = rng.permutation(len(pool))
            result["calibration"].extend(pool[i] for i in order[: spec.n_calibration])
            result["test"].extend(pool[i] for i in order[spec.n_calibration : needed])
        else:
            result["calibration"].extend(_draw(pool, spec.n_calibration, rng))
            result["test"].extend(_draw(pool, spec.n_test, rng))
    return result
