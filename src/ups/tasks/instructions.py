"""The paper's 240 task instructions and their calibration / test splits.

The instructions (Appendix Tables for nut_square, pnp_cup and insert_block) ship as package data.
Each carries its category and the intents it plausibly means: a straightforward instruction has
one ("left"), an ambiguous one has several ("left" or "right"). Splits follow the paper's
protocol: 80 calibration pairs (40 + 40) and 40 test pairs (20 + 20) per task. Only nut_square has
enough instructions for disjoint splits; the hardware tasks reuse their instruction sets with new
initial states and samples, as the paper describes.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Literal

import numpy as np

from ups.types import Category

Split = Literal["calibration", "test"]
SPLITS: tuple[Split, ...] = ("calibration", "test")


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


PAPER_SPLITS: dict[str, SplitSpec] = {
    "nut_square": SplitSpec(n_calibration=40, n_test=20, disjoint=True),
    "pnp_cup": SplitSpec(n_calibration=40, n_test=20, disjoint=False),
    "insert_block": SplitSpec(n_calibration=40, n_test=20, disjoint=False),
}

TASKS: tuple[str, ...] = tuple(PAPER_SPLITS)


@cache
def load_instructions() -> tuple[Instruction, ...]:
    """All instructions of the paper, in table order."""
    raw = json.loads(
        resources.files("ups.tasks").joinpath("data/paper_instructions.json").read_text()
    )
    counters: dict[str, int] = {}
    result = []
    for entry in raw:
        task = entry["task"]
        index = counters.get(task, 0)
        counters[task] = index + 1
        result.append(
            Instruction(
                task=task,
                category=Category(entry["category"]),
                text=entry["instruction"],
                intent_label=entry["intent_label"],
                plausible_intents=tuple(entry["plausible_intents"]),
                index=index,
            )
        )
    return tuple(result)


def task_instructions(task: str, category: Category | None = None) -> tuple[Instruction, ...]:
    if task not in PAPER_SPLITS:
        raise KeyError(f"unknown task '{task}' (known tasks: {', '.join(TASKS)})")
    return tuple(
        i
        for i in load_instructions()
        if i.task == task and (category is None or i.category == category)
    )


def _draw(pool: list[Instruction], n: int, rng: np.random.Generator) -> list[Instruction]:
    """n instructions, each used as evenly as possible: whole shuffled passes, then a partial."""
    drawn: list[Instruction] = []
    while len(drawn) < n:
        order = rng.permutation(len(pool))
        drawn.extend(pool[i] for i in order[: n - len(drawn)])
    return drawn


def split_instructions(
    task: str, seed: int, spec: SplitSpec | None = None
) -> dict[Split, list[Instruction]]:
    """The calibration and test instructions of ``task``, straightforward first, then ambiguous.

    The same seed always gives the same split.
    """
    split = spec or PAPER_SPLITS[task]
    rng = np.random.default_rng(seed)
    result: dict[Split, list[Instruction]] = {"calibration": [], "test": []}
    for category in (Category.STRAIGHTFORWARD, Category.AMBIGUOUS):
        pool = list(task_instructions(task, category))
        if split.disjoint:
            needed = split.n_calibration + split.n_test
            if needed > len(pool):
                raise ValueError(
                    f"{task} has {len(pool)} {category.value} instructions, fewer than the "
                    f"{needed} a disjoint split needs"
                )
            order = rng.permutation(len(pool))
            result["calibration"].extend(pool[i] for i in order[: split.n_calibration])
            result["test"].extend(pool[i] for i in order[split.n_calibration : needed])
        else:
            result["calibration"].extend(_draw(pool, split.n_calibration, rng))
            result["test"].extend(_draw(pool, split.n_test, rng))
    return result
