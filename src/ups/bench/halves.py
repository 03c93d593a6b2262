"""What each half of a mixed proposer imagined, and what its executed samples really did.

After learning, UPS proposes K/2 samples from the combined policy and K/2 from the base policy,
and one world model imagines both. The learned half can only help if the world model judges it
as fairly as the base half, and a world model trained on the base policy's data alone need not:
the correction moves the robot through states that data never showed. Counting every sample's
imagined outcome by the policy that drew it, beside the real outcome of the samples the robot
executed on its own, shows such a bias from the traces alone, with no oracle replay.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

from ups.steer.trace import ExecutionTrace

Tally = dict[str, dict[str, dict[str, int]]]
"""phase -> source -> outcome key -> count."""


def tally_halves(traces: Iterable[ExecutionTrace]) -> dict[str, Tally] | None:
    """``{"imagined": ..., "executed": ...}`` for traces of a mixed proposer, None for others."""
    traces = list(traces)
    imagined = _tally(_imagined(traces))
    if not imagined:
        return None
    return {"imagined": imagined, "executed": _tally(_executed(traces))}


def _imagined(traces: list[ExecutionTrace]) -> Iterator[tuple[str, str, str]]:
    """(phase, source, outcome) of every sample, as the world model imagined it: the option it
    was narrated into (an unlabelled narration counts as ``"?"``)."""
    for trace in traces:
        for phase in trace.phases:
            if phase.sample_sources is None:
                continue
            for option in phase.query.options:
                for sample in option.samples:
                    yield phase.phase, phase.sample_sources[sample], option.outcome or "?"


def _executed(traces: list[ExecutionTrace]) -> Iterator[tuple[str, str, str]]:
    """(phase, source, real outcome) of every sample executed without a person."""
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
            yield phase.phase, source, phase.real_outcome.key or "?"


def _tally(rows: Iterator[tuple[str, str, str]]) -> Tally:
    tally: Tally = {}
    for phase, source, key in rows:
        outcomes = tally.setdefault(phase, {}).setdefault(source, {})
        outcomes[key] = outcomes.get(key, 0) + 1
    return {
        phase: {source: dict(sorted(o.items())) for source, o in by_source.items()}
        for phase, by_source in tally.items()
    }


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
