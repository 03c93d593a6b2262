"""Narration fidelity in closed loop: does the imagined outcome read like the real one?

The verifier only ever sees narrations of *imagined* futures; the guarantee assumes they are
faithful. Where a simulator replayed each sample's plan, the narration of the real outcome can
be compared with the narration the verifier was shown, sample by sample, per phase.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from ups.steer.trace import ExecutionTrace
from ups.types import Episode


@dataclass
class PhaseFidelity:
    compared: int = 0
    agreed: int = 0
    confusion: dict[str, int] = field(default_factory=dict)
    """``"imagined -> real"`` sentence pairs and how often each occurred."""

    @property
    def agreement(self) -> float:
        return self.agreed / self.compared if self.compared else float("nan")

    def add(self, imagined: str, real: str) -> None:
        self.compared += 1
        self.agreed += int(imagined == real)
        key = f"{imagined} -> {real}"
        self.confusion[key] = self.confusion.get(key, 0) + 1

    def to_dict(self) -> dict[str, Any]:
        return {
            "compared": self.compared,
            "agreement": self.agreement,
            "confusion": dict(sorted(self.confusion.items())),
        }


def _accumulate(pairs: Iterable[tuple[str, str, str]]) -> dict[str, PhaseFidelity]:
    result: dict[str, PhaseFidelity] = {}
    for phase, imagined, real in pairs:
        result.setdefault(phase, PhaseFidelity()).add(imagined, real)
    return result


def episode_fidelity(episodes: Sequence[Episode]) -> dict[str, PhaseFidelity]:
    """From labelled episodes whose metadata holds imagined and replayed narrations."""

    def pairs() -> Iterable[tuple[str, str, str]]:
        for episode in episodes:
            imagined = episode.metadata.get("narrations") or []
            real = episode.metadata.get("sample_outcomes") or []
            for query, shown, replayed in zip(episode.queries, imagined, real, strict=False):
                if replayed is None:
                    continue
                for a, b in zip(shown, replayed, strict=True):
                    yield query.phase or "?", a, b

    return _accumulate(pairs())


def trace_fidelity(traces: Sequence[ExecutionTrace]) -> dict[str, PhaseFidelity]:
    """From steering traces: each sample's option text against its replayed outcome."""

    def pairs() -> Iterable[tuple[str, str, str]]:
        for trace in traces:
            for phase in trace.phases:
                if phase.sample_outcomes is None:
                    continue
                shown = {s: o.text for o in phase.query.options for s in o.samples}
                for sample, real in enumerate(phase.sample_outcomes):
                    yield phase.phase, shown[sample], real

    return _accumulate(pairs())
