"""From K narrated proposals to the options of one verifier query.

Identical narrations are grouped into one option (the verifier chooses among outcomes, not among
samples), the groups are shown in random order so that option letters carry no hint of how
often an outcome was sampled or which came first, and "none of the above" is appended.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ups.imagine.protocols import Narration
from ups.types import Query


def group_narrations(
    narrations: Sequence[Narration], rng: np.random.Generator
) -> tuple[list[Narration], list[tuple[int, ...]]]:
    """Distinct narrations (shuffled) with the indices of the samples that produced each."""
    groups: dict[str, list[int]] = {}
    first: dict[str, Narration] = {}
    for sample, narration in enumerate(narrations):
        known = first.setdefault(narration.text, narration)
        if known.key != narration.key:
            raise ValueError(
                f"the sentence '{narration.text}' was narrated with two outcome keys "
                f"('{known.key}' and '{narration.key}'): one sentence must name one outcome"
            )
        groups.setdefault(narration.text, []).append(sample)
    texts = list(groups)
    order = rng.permutation(len(texts))
    return [first[texts[i]] for i in order], [tuple(groups[texts[i]]) for i in order]


def query_from_narrations(
    instruction: str,
    narrations: Sequence[Narration],
    rng: np.random.Generator,
    *,
    phase: str | None = None,
    observation: str | None = None,
) -> Query:
    """The verifier query of one phase: grouped narrations plus "none of the above"."""
    distinct, samples = group_narrations(narrations, rng)
    return Query.from_narrations(
        instruction,
        [n.text for n in distinct],
        samples,
        outcomes=[n.key for n in distinct],
        phase=phase,
        observation=observation,
    )
