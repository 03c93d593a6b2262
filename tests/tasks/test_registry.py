"""The task registry: every task's phases, outcomes and instructions, and what a task needs."""

from __future__ import annotations

from collections import Counter

import pytest

from ups import tasks
from ups.outcomes import ANY_INTENT
from ups.types import Category


def test_registered_tasks_and_their_phases() -> None:
    assert tasks.names() == ("nut_square", "pnp_cup", "insert_block")
    assert tasks.get("nut_square").phases == ("grasp", "place")
    assert tasks.get("pnp_cup").phases == ("grasp", "place")
    assert tasks.get("insert_block").phases == ("grasp", "carry", "insert")
    # only the square-nut task has a simulator here
    assert tasks.simulated_names() == ("nut_square",) and tasks.default_simulated() == "nut_square"
    with pytest.raises(ValueError, match="no simulator"):
        tasks.get("pnp_cup").simulated()
    with pytest.raises(KeyError, match="known tasks: nut_square, pnp_cup, insert_block"):
        tasks.get("stack_blocks")


def test_outcomes_and_intents() -> None:
    place = tasks.get("nut_square").outcomes.phase("place")
    left = place.outcome("left")
    assert left.text == "The robot places the nut on the peg with its handle facing left."
    assert left.achieves_intent("left") and not left.achieves_intent("right")
    assert place.outcome("drop").is_failure
    grasp = tasks.get("nut_square").outcomes.phase("grasp").outcome("grasp")
    assert grasp.achieves == ANY_INTENT and grasp.achieves_intent("right")
    for name in tasks.names():
        assert tasks.get(name).outcomes.intents == ("left", "right")
    with pytest.raises(KeyError, match="known"):
        place.outcome("up")


def test_the_240_instructions_of_the_paper() -> None:
    counts = Counter(
        (i.task, i.category.value) for name in tasks.names() for i in tasks.get(name).instructions
    )
    assert counts == {
        ("nut_square", "straightforward"): 60,
        ("nut_square", "ambiguous"): 60,
        ("pnp_cup", "straightforward"): 40,
        ("pnp_cup", "ambiguous"): 40,
        ("insert_block", "straightforward"): 20,
        ("insert_block", "ambiguous"): 20,
    }
    first = tasks.get("nut_square").instructions[0]
    assert first.text == "Please place the nut on the peg with the handle facing left."
    assert first.plausible_intents == ("left",)
    assert all(
        set(i.plausible_intents) == {"left", "right"}
        for i in (i for i in tasks.get("pnp_cup").instructions if i.category is Category.AMBIGUOUS)
    )


def test_registering_a_task_costs_no_simulator() -> None:
    import subprocess
    import sys

    code = (
        "import sys; from ups import tasks; [tasks.get(n) for n in tasks.names()]; "
        "print(sorted(m for m in ('mujoco', 'robosuite', 'torch') if m in sys.modules))"
    )
    loaded = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.strip()
    assert loaded == "[]"
