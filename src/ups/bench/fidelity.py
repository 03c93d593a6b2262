"""Narration fidelity in closed loop: does the imagined outcome read like the real one?

The verifier only ever sees narrations of *imagined* futures; the guarantee assumes they are
faithful. Where a simulator replayed each sample's plan, the real outcome's key can be compared
with the key of the option the verifier was shown, sample by sample, per phase (the same
aggregation as ``ups task ... fidelity``, :mod:`ups.world_models.fidelity`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from ups.steer.trace import ExecutionTrace
from ups.types import Episode
from ups.world_models.fidelity import NarrationAgreement, agreement_by_phase


def episode_fidelity(episodes: Sequence[Episode]) -> dict[str, NarrationAgreement]:
    """From labelled episodes whose metadata holds imagined and replayed outcome keys."""

    def pairs() -> Iterable[tuple[str, str, str]]:
        for episode in episodes:
            imagined = episode.metadata.get("imagined_outcomes") or []
            real = episode.metadata.get("sample_outcomes") or []
            for query, shown, replayed in zip(episode.queries, imagined, real, strict=False):
                if replayed is None:
                    continue
                for said, happened in zip(shown, replayed, strict=True):
                    yield query.phase or "?", happened, said

    return agreement_by_phase(pairs())


def trace_fidelity(traces: Sequence[ExecutionTrace]) -> dict[str, NarrationAgreement]:
    """From steering traces: each sample's option against its replayed outcome."""

    def pairs() -> Iterable[tuple[str, str, str]]:
        for trace in traces:
            for phase in trace.phases:
                if phase.sample_outcomes is None:
                    continue
                shown = {s: o.outcome for o in phase.query.options for s in o.samples}
                for sample, real in enumerate(phase.sample_outcomes):
                    yield phase.phase, real, shown[sample] or "?"

    return agreement_by_phase(pairs())
