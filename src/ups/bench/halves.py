"""What each half of a mixed proposer imagined, and what its executed samples really did.

After learning, UPS proposes K/2 samples from the combined policy and K/2 from the base policy,
and one world model imagines both. The learned half can only help if the world model judges it
as fairly as the base half, and a world model trained on the base policy's data alone need not:
the correction moves the robot through states that data never showed. Counting every sample's
imagined outcome by the policy that drew it, beside the real outcome of the samples the robot
executed on its own, shows such a bias from the traces alone, with no oracle replay.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Iterable

from ups.steer.trace import ExecutionTrace

Tally = dict[str, dict[str, dict[str, int]]]
"""phase -> source -> outcome key -> count."""


def imagined_by_source(traces: Iterable[ExecutionTrace]) -> Tally:
    """Per phase and source, how many samples the world model imagined with each outcome (the
    option each sample was narrated into; unlabelled narrations count as ``"?"``)."""
    counts: defaultdict[tuple[str, str], Counter[str]] = defaultdict(Counter)
    for trace in traces:
        for phase in trace.phases:
            if phase.sample_sources is None:
                continue
            for option in phase.query.options:
                for sample in option.samples:
                    source = phase.sample_sources[sample]
                    counts[phase.phase, source][option.outcome or "?"] += 1
    return _nest(counts)


def executed_by_source(traces: Iterable[ExecutionTrace]) -> Tally:
    """Per phase and source, the real outcomes of the samples executed without a person."""
    counts: defaultdict[tuple[str, str], Counter[str]] = defaultdict(Counter)
    for trace in traces:
        for phase in trace.phases:
            if (
                phase.sample_sources is None
                or phase.intervened
                or phase.executed_sample is None
                or phase.real_outcome is None
            ):
                continue
            source = phase.sample_sources[phase.executed_sample]
            counts[phase.phase, source][phase.real_outcome.key or "?"] += 1
    return _nest(counts)


def _nest(counts: dict[tuple[str, str], Counter[str]]) -> Tally:
    tally: Tally = {}
    for (phase, source), outcomes in counts.items():
        tally.setdefault(phase, {})[source] = dict(sorted(outcomes.items()))
    return tally


def render_halves(imagined: Tally, executed: Tally) -> list[str]:
    """Markdown rows ``| phase | source | samples | imagined | executed: real |``."""
    lines = [
        "| phase | drawn by | samples | imagined outcome | executed on its own: real outcome |",
        "|---|---|---|---|---|",
    ]
    for phase, by_source in imagined.items():
        for source, outcomes in by_source.items():
            total = sum(outcomes.values())
            shares = ", ".join(f"{k} {v / total:.0%}" for k, v in outcomes.items())
            real = executed.get(phase, {}).get(source, {})
            done = ", ".join(f"{k} {v}" for k, v in real.items()) or "none"
            lines.append(f"| {phase} | {source} | {total} | {shares} | {done} |")
    return lines
