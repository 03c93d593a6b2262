"""The task registry: the one place that maps a task's name to everything about it.

Adding a task is one folder under ``ups/tasks/`` whose ``__init__`` defines ``TASK`` (a
:class:`~ups.tasks.base.Task`) and one entry in :data:`REGISTRY`. Nothing else in the library
names a task: benchmarks and commands ask the registry. Task folders are imported on first use,
so listing tasks loads no simulator.
"""

from __future__ import annotations

import importlib
from functools import cache

from ups.tasks.base import Task
from ups.verify.adaptation.examples import Domain

REGISTRY: dict[str, str] = {
    "nut_square": "ups.tasks.nut_square",
    "pnp_cup": "ups.tasks.pnp_cup",
    "insert_block": "ups.tasks.insert_block",
}
"""Task name -> the package that defines its ``TASK``. The first simulated one is the default
of the simulated benchmark and the demo."""


def names() -> tuple[str, ...]:
    return tuple(REGISTRY)


@cache
def get(name: str) -> Task:
    """The task registered as ``name``."""
    try:
        module = REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown task '{name}' (known tasks: {', '.join(REGISTRY)})") from None
    task = importlib.import_module(module).TASK
    if not isinstance(task, Task) or task.name != name:
        raise TypeError(f"{module}.TASK must be the Task named '{name}'")
    return task


def simulated_names() -> tuple[str, ...]:
    """The tasks with a simulator, in registry order."""
    return tuple(name for name in REGISTRY if get(name).simulation is not None)


def default_simulated() -> str:
    """The task the simulated benchmark and the demo run when none is named."""
    return simulated_names()[0]


def verification_domains() -> list[Domain]:
    """Every registered task that says how its users speak, as the verifier's training sees it."""
    return [
        Domain(task.outcomes, task.phrasebook)
        for task in map(get, REGISTRY)
        if task.phrasebook is not None
    ]


def evaluation_instructions() -> list[str]:
    """Every instruction of every task's table: the evaluation, never trained on."""
    return [i.text for name in REGISTRY for i in get(name).instructions]
