"""Calibration data from a real environment, collected as the paper does (Section IV-B).

For each (initial state, instruction) pair and each phase: propose K plans with the interleaved
loop, narrate them, group, add "none", and let a simulated annotator label the true options
with the narration-level benchmark's rule (per plausible intent, its achieving options, else
"none"). Then the *correct* option is executed to reach the next phase — the one achieving the
user's actual intent — and when no option is correct the teleoperator completes the phase. The
result is an :class:`~ups.types.Episode` with the same shape as the narration-level ones, so the
same scoring, calibration and metrics apply.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ups.steer.steerer import ExecutionSpec, PhaseProposal, Steerer
from ups.tasks.annotator import correct_option, true_option_set
from ups.types import Category, Episode, Query


def collect_labelled_episode(
    steerer: Steerer,
    spec: ExecutionSpec,
    plausible_intents: Sequence[str],
    rng: np.random.Generator,
    *,
    episode_id: str | None = None,
) -> tuple[Episode, list[PhaseProposal]]:
    """One labelled episode from the real environment of ``steerer`` (its verifier is unused)."""
    env = steerer.env
    history = [env.reset(spec.seed)] * steerer.policy.obs_horizon
    queries: list[Query] = []
    true_sets: list[frozenset[int]] = []
    proposals: list[PhaseProposal] = []
    executed: list[str] = []
    for phase in env.phases:
        proposal = steerer.propose(phase, spec.instruction, history, rng)
        query = proposal.query
        queries.append(query)
        true_sets.append(true_option_set(query, env.task, plausible_intents))
        proposals.append(proposal)
        option = correct_option(query, env.task, spec.user_intent)
        if option is None:
            teleop = env.teleoperate(phase, spec.user_intent)
            real = [*teleop.observations[1:], teleop.final]
            executed.append("teleoperated")
        else:
            sample = int(rng.choice(query.options[option].samples))
            real = proposal.execute(env, steerer.policy, history, sample).observations
            executed.append(f"sample {sample}")
        history = [*history, *real][-steerer.policy.obs_horizon :]
    category = Category(spec.category)
    if category is Category.STRAIGHTFORWARD and any(
        labels == {q.none_index} for q, labels in zip(queries, true_sets, strict=True)
    ):
        category = Category.INCAPABLE
    metadata = {
        "seed": spec.seed,
        "user_intent": spec.user_intent,
        "instruction_category": spec.category,
        "plausible_intents": list(plausible_intents),
        "executed": executed,
        "narrations": [list(p.narrations) for p in proposals],
        "sample_outcomes": [
            None if p.sample_outcomes is None else list(p.sample_outcomes) for p in proposals
        ],
        **spec.metadata,
    }
    episode = Episode(
        tuple(queries),
        tuple(true_sets),
        category,
        episode_id=episode_id or spec.execution_id,
        task=env.task,
        metadata=metadata,
    )
    return episode, proposals
