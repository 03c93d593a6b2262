"""The simulated annotator: which options of a query achieve which intents.

One rule labels every dataset of the project, narration-level or simulated: for every plausible
intent of the instruction, the options whose outcome achieves it, or "none of the above" when no
option does. It reads outcomes through the task's sentence templates, so it applies to any
narrator that speaks them.
"""

from __future__ import annotations

from collections.abc import Sequence

from ups.tasks.templates import phase_templates
from ups.types import Query


def outcome_achieves(task: str, phase: str, narration: str, intent: str) -> bool:
    """Whether a narrated outcome of ``phase`` satisfies ``intent`` (unknown sentences don't)."""
    outcome = phase_templates(task, phase).outcome_of_text(narration)
    return outcome is not None and outcome.achieves_intent(intent)


def _phase(query: Query) -> str:
    if query.phase is None:
        raise ValueError("the annotator needs to know the phase of the query (Query.phase)")
    return query.phase


def true_option_set(query: Query, task: str, intents: Sequence[str]) -> frozenset[int]:
    """Per plausible intent its achieving options, else "none"; the union over intents."""
    phase = _phase(query)
    labels: set[int] = set()
    for intent in intents:
        achieving = {
            option.index
            for option in query.options[:-1]
            if outcome_achieves(task, phase, option.text, intent)
        }
        labels |= achieving or {query.none_index}
    return frozenset(labels)


def correct_option(query: Query, task: str, intent: str) -> int | None:
    """The first option whose outcome achieves ``intent``, if any."""
    phase = _phase(query)
    for option in query.options[:-1]:
        if outcome_achieves(task, phase, option.text, intent):
            return option.index
    return None
