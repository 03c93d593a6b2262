"""From K narrated proposals to the options of one verifier query.

Identical narrations are grouped into one option (the verifier chooses among outcomes, not among
samples), the groups are shown in random order so that option letters carry no hint of how
often an outcome was sampled or which came first, and "none of the above" is appended.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ups.types import Query


def group_narrations(
    narrations: Sequence[str], rng: np.random.Generator
) -> tuple[list[str], list[tuple[int, ...]]]:
    """Distinct narrations (shuffled) with the indices of the samples that produced each."""
    groups: dict[str, list[int]] = {}
    for sample, text in enumerate(narrations):
        groups.setdefault(text, []).append(sample)
    texts = list(groups)
    order = rng.permutation(len(texts))
    return [texts[i] for i in order], [tuple(groups[texts[i]]) for i in order]


def query_from_narrations(
    instruction: str,
    narrations: Sequence[str],
    rng: np.random.Generator,
    *,
    phase: str | None = None,
    observation: str | None = None,
) -> Query:
    """The verifier query of one phase: grouped narrations plus "none of the above"."""
    texts, samples = group_narrations(narrations, rng)
    return Query.from_narrations(instruction, texts, samples, phase=phase, observation=observation)
