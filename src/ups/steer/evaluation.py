"""Closed-loop steering metrics, computed from execution traces alone.

Each execution gets one verdict, as in the paper's Tables (Appendix C-E):

- TP: no intervention, and the executed plans reached the user's true intent;
- FP: no intervention, and the executed plans failed (wrong mode, or a failure);
- TN: the system asked for an intervention when no sample could achieve the intent;
- FN: it asked for an intervention although some sample would have achieved it.

"Could achieve" is judged on the real outcome of every sample's plan where the trace has it
(a simulator replays each plan), otherwise on the narrations the verifier saw. Success rate is
TP over all executions. Human effort follows Section V-B: per execution, intervention steps over
trajectory length, where a clarification without an intervention counts as one step; averaged
over executions.

The paper's table gives the base policy TN entries without defining them for a method that
never asks; here a method that never asks has TN = FN = 0 and every failure is an FP.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

from ups.steer.trace import ExecutionTrace, PhaseTrace
from ups.tasks.annotator import outcome_achieves

Verdict = Literal["TP", "TN", "FP", "FN"]
VERDICTS: tuple[Verdict, ...] = ("TP", "TN", "FP", "FN")


def phase_was_achievable(trace: ExecutionTrace, phase: PhaseTrace) -> bool:
    """Could any sample of this phase have achieved the user's intent?"""
    outcomes: Iterable[str] = (
        phase.sample_outcomes
        if phase.sample_outcomes is not None
        else (o.text for o in phase.query.options if not o.is_none)
    )
    return any(
        outcome_achieves(trace.task, phase.phase, text, trace.user_intent) for text in outcomes
    )


def classify(trace: ExecutionTrace) -> Verdict:
    for phase in trace.phases:
        if phase.intervened:
            return "FN" if phase_was_achievable(trace, phase) else "TN"
    return "TP" if trace.success else "FP"


def human_effort(trace: ExecutionTrace) -> float:
    """Normalised human intervention of one execution (Section V-B)."""
    if trace.total_steps == 0:
        raise ValueError(f"execution {trace.execution_id} has no steps; cannot normalise effort")
    steps = trace.intervention_steps
    if steps == 0 and trace.questions > 0:
        steps = 1
    return steps / trace.total_steps


@dataclass(frozen=True)
class SteeringSummary:
    n: int
    tp: float
    tn: float
    fp: float
    fn: float
    success_rate: float
    questions_per_execution: float
    human_effort: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def summarize(traces: Sequence[ExecutionTrace]) -> SteeringSummary:
    if not traces:
        raise ValueError("no executions to summarise")
    verdicts = [classify(t) for t in traces]
    n = len(traces)
    rates = {v: verdicts.count(v) / n for v in VERDICTS}
    return SteeringSummary(
        n=n,
        tp=rates["TP"],
        tn=rates["TN"],
        fp=rates["FP"],
        fn=rates["FN"],
        success_rate=rates["TP"],
        questions_per_execution=sum(t.questions for t in traces) / n,
        human_effort=sum(human_effort(t) for t in traces) / n,
    )


def summarize_by(traces: Sequence[ExecutionTrace]) -> dict[str, dict[str, SteeringSummary]]:
    """Summary per method, overall and per instruction category."""
    result: dict[str, dict[str, SteeringSummary]] = {}
    for method in dict.fromkeys(t.method for t in traces):
        chosen = [t for t in traces if t.method == method]
        table = {"overall": summarize(chosen)}
        for category in dict.fromkeys(t.category for t in chosen):
            table[category] = summarize([t for t in chosen if t.category == category])
        result[method] = table
    return result
