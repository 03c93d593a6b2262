"""Closed-loop steering metrics, computed from execution traces and the task's outcome table.

Each execution gets one verdict, as in the paper's Tables (Appendix C-E):

- TP: no intervention, and the executed plans reached the user's true intent;
- FP: an executed plan failed: the execution ended without reaching the intent and no help
  was asked for, or a phase's executed plan did not achieve what the user wanted (a failed
  grasp) and only a later phase asked for help;
- TN: the system asked for an intervention when no sample could achieve the intent;
- FN: it asked for an intervention although some sample would have achieved it.

Outcomes are judged by their keys in the task's outcome table. "Could achieve" is judged on the
real outcome of every sample's plan where the trace has it (a simulator replays each plan),
otherwise on the options the verifier saw. Success rate is TP over all executions. Human effort
follows Section V-B: per execution, intervention steps over trajectory length, where a
clarification without an intervention counts as one step; averaged over executions.

The paper's table gives the base policy TN entries without defining them for a method that
never asks; here a method that never asks has TN = FN = 0 and every failure is an FP.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

from ups.outcomes import TaskOutcomes
from ups.steer.trace import ExecutionTrace, PhaseTrace

Verdict = Literal["TP", "TN", "FP", "FN"]
VERDICTS: tuple[Verdict, ...] = ("TP", "TN", "FP", "FN")


def phase_was_achievable(trace: ExecutionTrace, phase: PhaseTrace, outcomes: TaskOutcomes) -> bool:
    """Could any sample of this phase have achieved the user's intent?"""
    keys: Iterable[str | None] = (
        phase.sample_outcomes
        if phase.sample_outcomes is not None
        else (o.outcome for o in phase.query.options if not o.is_none)
    )
    table = outcomes.phase(phase.phase)
    return any(key is not None and table.achieves(key, trace.user_intent) for key in keys)


def executed_plan_failed(trace: ExecutionTrace, phase: PhaseTrace, outcomes: TaskOutcomes) -> bool:
    """Did this phase execute a plan whose real outcome does not fulfil the user's intent?"""
    if phase.intervened or phase.real_outcome is None or phase.real_outcome.key is None:
        return False
    return not outcomes.phase(phase.phase).achieves(phase.real_outcome.key, trace.user_intent)


def classify(trace: ExecutionTrace, outcomes: TaskOutcomes) -> Verdict:
    for phase in trace.phases:
        if phase.intervened:
            return "FN" if phase_was_achievable(trace, phase, outcomes) else "TN"
        if executed_plan_failed(trace, phase, outcomes):
            # Asking for help later does not undo a failure the robot has already executed.
            return "TP" if trace.success and not trace.intervened else "FP"
    return "TP" if trace.success else "FP"


def effort_rate(intervention_steps: int, questions: int, steps: int) -> float:
    """Human effort of one trajectory (Section V-B): intervention steps over its length; a
    trajectory with questions but no intervention counts one step (answering is cheaper
    than teleoperating)."""
    if steps < 1:
        raise ValueError(f"a trajectory of {steps} steps has no effort rate")
    if not 0 <= intervention_steps <= steps or questions < 0:
        raise ValueError(
            f"{intervention_steps} intervention steps / {questions} questions do not fit a "
            f"trajectory of {steps} steps"
        )
    return (intervention_steps or min(questions, 1)) / steps


def human_effort(trace: ExecutionTrace) -> float:
    """Normalised human intervention of one execution (Section V-B)."""
    if trace.total_steps == 0:
        raise ValueError(f"execution {trace.execution_id} has no steps; cannot normalise effort")
    return effort_rate(trace.intervention_steps, trace.questions, trace.total_steps)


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


def summarize(traces: Sequence[ExecutionTrace], outcomes: TaskOutcomes) -> SteeringSummary:
    if not traces:
        raise ValueError("no executions to summarise")
    verdicts = [classify(t, outcomes) for t in traces]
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


def summarize_by(
    traces: Sequence[ExecutionTrace], outcomes: TaskOutcomes
) -> dict[str, dict[str, SteeringSummary]]:
    """Summary per method, overall and per instruction category."""
    result: dict[str, dict[str, SteeringSummary]] = {}
    for method in dict.fromkeys(t.method for t in traces):
        chosen = [t for t in traces if t.method == method]
        table = {"overall": summarize(chosen, outcomes)}
        for category in dict.fromkeys(t.category for t in chosen):
            table[category] = summarize([t for t in chosen if t.category == category], outcomes)
        result[method] = table
    return result
