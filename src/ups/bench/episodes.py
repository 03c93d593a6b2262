"""Narration-level episodes: the paper's tasks in text form, labelled by a simulated annotator.

An episode pairs an instruction with, per phase, K narrated policy samples. Identical narrations
are grouped into one option (in random order, so option letters carry no hint), "none of the
above" is appended, and the true set follows one rule: for every plausible intent of the
instruction, the options that achieve it, or "none" when no option achieves it. A
straightforward instruction whose intended mode no option achieves becomes ``incapable``.

As in the paper's calibration protocol, the correct option is executed between phases (or the
expert completes a phase no option achieves), so every phase starts from a successful previous
phase and the phases are drawn independently.
"""

from __future__ import annotations

import numpy as np

from ups.bench.policy_model import PolicyModel
from ups.imagine.options import query_from_narrations
from ups.imagine.protocols import Narration
from ups.outcomes import TaskOutcomes, true_option_set
from ups.tasks.base import Task
from ups.tasks.instructions import Instruction, Split
from ups.types import Category, Episode, Query


def generate_episode(
    instruction: Instruction,
    outcomes: TaskOutcomes,
    policy: PolicyModel,
    rng: np.random.Generator,
    *,
    k: int = 10,
    episode_id: str = "",
) -> Episode:
    """One labelled episode of ``instruction`` under the outcome model ``policy``."""
    queries: list[Query] = []
    true_sets: list[frozenset[int]] = []
    sampled: list[list[str]] = []
    for phase in outcomes:
        keys = policy.phases[phase.phase].sample(k, rng)
        narrations = [Narration(phase.outcome(key).text, key) for key in keys]
        query = query_from_narrations(instruction.text, narrations, rng, phase=phase.phase)
        queries.append(query)
        true_sets.append(true_option_set(query, outcomes, instruction.plausible_intents))
        sampled.append(keys)
    category = instruction.category
    if category is Category.STRAIGHTFORWARD and any(
        labels == {q.none_index} for q, labels in zip(queries, true_sets, strict=True)
    ):
        category = Category.INCAPABLE
    # The user's actual intent: what a simulated user would reveal when asked.
    user_intent = str(rng.choice(list(instruction.plausible_intents)))
    return Episode(
        tuple(queries),
        tuple(true_sets),
        category,
        episode_id=episode_id,
        task=instruction.task,
        metadata={
            "instruction_index": instruction.index,
            "instruction_category": instruction.category.value,
            "intent_label": instruction.intent_label,
            "plausible_intents": list(instruction.plausible_intents),
            "user_intent": user_intent,
            "sampled_outcomes": sampled,
        },
    )


def generate_split(
    task: Task, split: Split, policy: PolicyModel, seed: int, *, k: int = 10
) -> list[Episode]:
    """All episodes of one split; the same seed always gives the same episodes.

    The instruction split and each episode's samples come from independent streams of the seed,
    so changing K or the policy model does not change which instructions are drawn.
    """
    instructions = task.split(seed)[split]
    streams = np.random.SeedSequence([seed, 0 if split == "calibration" else 1]).spawn(
        len(instructions)
    )
    return [
        generate_episode(
            instruction,
            task.outcomes,
            policy,
            np.random.default_rng(stream),
            k=k,
            episode_id=f"{task.name}/{split}/{n:03d}",
        )
        for n, (instruction, stream) in enumerate(zip(instructions, streams, strict=True))
    ]
