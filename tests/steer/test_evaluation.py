"""Closed-loop verdicts and effort on hand-built traces with known confusion matrices."""

from __future__ import annotations

import json

import pytest

from ups import tasks
from ups.imagine.protocols import Narration
from ups.steer.evaluation import classify, human_effort, summarize, summarize_by
from ups.steer.trace import ClarificationRound, ExecutionTrace, PhaseTrace
from ups.types import Decision, DecisionKind, PredictionSet, Query

OUTCOMES = tasks.get("nut_square").outcomes
G_OK, G_MISS = "grasp", "miss"
LEFT, RIGHT, DROP = "left", "right", "drop"


def _narration(phase: str, key: str) -> Narration:
    return Narration(OUTCOMES.phase(phase).outcome(key).text, key)


def _phase(
    name: str,
    options: list[str],
    kind: DecisionKind,
    *,
    outcomes: list[str] | None = None,
    steps: int = 50,
    human: int = 0,
    questions: int = 0,
    real: str | None = None,
) -> PhaseTrace:
    """A phase whose options narrate the outcome ``keys``; an executed phase really ended as
    its first option unless ``real`` says otherwise."""
    texts = [_narration(name, key).text for key in options]
    query = Query.from_narrations("instr", texts, outcomes=options, phase=name)
    n = query.n_options
    if kind is DecisionKind.EXECUTE:
        decision = Decision(kind, option=0, candidates=frozenset({0}))
    elif kind is DecisionKind.INTERVENE:
        decision = Decision(kind, candidates=frozenset({n - 1}))
    else:
        decision = Decision(kind, candidates=frozenset({0, 1}))
    rounds = tuple(
        ClarificationRound(
            "Left or right?",
            "Left, please.",
            "handle left",
            (0.9, 0.1),
            PredictionSet(frozenset({0}), 2),
        )
        for _ in range(questions)
    )
    return PhaseTrace(
        phase=name,
        query=query,
        probs=tuple([1 / n] * n),
        prediction_set=PredictionSet(decision.candidates, n),
        decision=decision,
        rounds=rounds,
        executed_sample=0 if kind is DecisionKind.EXECUTE else None,
        steps=steps,
        intervention_steps=human,
        real_outcome=_narration(name, real or options[0]),
        sample_outcomes=None if outcomes is None else tuple(outcomes),
    )


def _trace(
    method: str, category: str, intent: str, phases: list[PhaseTrace], success: bool
) -> ExecutionTrace:
    return ExecutionTrace(
        execution_id=f"{method}-{len(phases)}-{success}",
        task="nut_square",
        method=method,
        instruction="instr",
        category=category,
        user_intent=intent,
        phases=tuple(phases),
        success=success,
        final_outcome=_narration("place", LEFT if success else DROP),
    )


def verdict(trace: ExecutionTrace) -> str:
    return classify(trace, OUTCOMES)


def test_verdicts_by_hand() -> None:
    grasp_ok = _phase("grasp", [G_OK], DecisionKind.EXECUTE)
    # executed and reached the intent
    assert (
        verdict(
            _trace(
                "ups",
                "straightforward",
                "left",
                [grasp_ok, _phase("place", [LEFT], DecisionKind.EXECUTE)],
                True,
            )
        )
        == "TP"
    )
    # executed the wrong mode
    assert (
        verdict(
            _trace(
                "ups",
                "ambiguous",
                "left",
                [grasp_ok, _phase("place", [RIGHT, LEFT], DecisionKind.EXECUTE)],
                False,
            )
        )
        == "FP"
    )
    # asked for help when every sample really placed it right: correct
    needed = _phase("place", [RIGHT], DecisionKind.INTERVENE, outcomes=[RIGHT] * 10, human=40)
    assert verdict(_trace("ups", "straightforward", "left", [grasp_ok, needed], True)) == "TN"
    # asked although one sample would really have placed it left: unnecessary
    unneeded = _phase(
        "place", [RIGHT], DecisionKind.INTERVENE, outcomes=[RIGHT] * 9 + [LEFT], human=40
    )
    assert verdict(_trace("ups", "straightforward", "left", [grasp_ok, unneeded], True)) == "FN"
    # without replayed outcomes the narrations decide
    by_narration = _phase("place", [DROP, LEFT], DecisionKind.INTERVENE, human=30)
    assert verdict(_trace("ups", "straightforward", "left", [grasp_ok, by_narration], True)) == "FN"
    # the first intervention decides, even in the grasp phase
    missed = _phase("grasp", [G_MISS], DecisionKind.INTERVENE, outcomes=[G_MISS] * 10, human=20)
    assert (
        verdict(
            _trace(
                "ups",
                "ambiguous",
                "right",
                [missed, _phase("place", [RIGHT], DecisionKind.EXECUTE)],
                True,
            )
        )
        == "TN"
    )


def test_a_failed_executed_plan_is_a_false_positive_even_if_help_comes_later() -> None:
    # the executed grasp missed (really), then the place phase asked for help: the robot had
    # already failed on its own, so this is FP, not TN (nor FN)
    failed_grasp = _phase("grasp", [G_OK], DecisionKind.EXECUTE, real=G_MISS)
    asked = _phase("place", [DROP], DecisionKind.INTERVENE, outcomes=[DROP] * 10, human=40)
    assert verdict(_trace("ups", "straightforward", "left", [failed_grasp, asked], True)) == "FP"
    could_have = _phase("place", [LEFT], DecisionKind.INTERVENE, outcomes=[LEFT] * 10, human=40)
    assert (
        verdict(_trace("ups", "straightforward", "left", [failed_grasp, could_have], True)) == "FP"
    )
    # a robot that recovers on its own after a missed grasp, without help, still succeeded
    recovered = _phase("place", [LEFT], DecisionKind.EXECUTE)
    assert (
        verdict(_trace("ups", "straightforward", "left", [failed_grasp, recovered], True)) == "TP"
    )
    # and executing the wrong mode in the last phase stays FP
    wrong = _phase("place", [RIGHT], DecisionKind.EXECUTE)
    grasp_ok = _phase("grasp", [G_OK], DecisionKind.EXECUTE)
    assert verdict(_trace("ups", "ambiguous", "left", [grasp_ok, wrong], False)) == "FP"


def test_effort_counts_a_question_as_one_step() -> None:
    asked = _phase("place", [LEFT, RIGHT], DecisionKind.EXECUTE, steps=80, questions=2)
    trace = _trace(
        "ups",
        "ambiguous",
        "left",
        [_phase("grasp", [G_OK], DecisionKind.EXECUTE, steps=70), asked],
        True,
    )
    assert human_effort(trace) == pytest.approx(1 / 150)
    helped = _phase("place", [RIGHT], DecisionKind.INTERVENE, steps=90, human=60, questions=1)
    trace = _trace(
        "ups",
        "ambiguous",
        "left",
        [_phase("grasp", [G_OK], DecisionKind.EXECUTE, steps=60), helped],
        True,
    )
    assert human_effort(trace) == pytest.approx(60 / 150)


def test_confusion_matrix_summary_by_hand() -> None:
    grasp = _phase("grasp", [G_OK], DecisionKind.EXECUTE, steps=50)
    traces = [
        _trace(
            "ups",
            "straightforward",
            "left",
            [grasp, _phase("place", [LEFT], DecisionKind.EXECUTE)],
            True,
        ),  # TP
        _trace(
            "ups",
            "straightforward",
            "left",
            [grasp, _phase("place", [LEFT], DecisionKind.EXECUTE)],
            True,
        ),  # TP
        _trace(
            "ups",
            "straightforward",
            "left",
            [grasp, _phase("place", [DROP], DecisionKind.EXECUTE)],
            False,
        ),  # FP
        _trace(
            "ups",
            "ambiguous",
            "right",
            [
                grasp,
                _phase("place", [LEFT], DecisionKind.INTERVENE, outcomes=[LEFT] * 10, human=25),
            ],
            True,
        ),  # TN
        _trace(
            "base",
            "ambiguous",
            "right",
            [grasp, _phase("place", [LEFT], DecisionKind.EXECUTE)],
            False,
        ),  # FP
    ]
    table = summarize_by(traces, OUTCOMES)
    ups = table["ups"]["overall"]
    assert (ups.n, ups.tp, ups.tn, ups.fp, ups.fn) == (4, 0.5, 0.25, 0.25, 0.0)
    assert ups.success_rate == 0.5
    assert ups.human_effort == pytest.approx((0 + 0 + 0 + 25 / 100) / 4)
    assert table["ups"]["straightforward"].tp == pytest.approx(2 / 3)
    assert table["ups"]["ambiguous"].tn == 1.0
    assert table["base"]["overall"].fp == 1.0
    assert summarize(traces, OUTCOMES).n == 5


def test_traces_round_trip_through_json() -> None:
    trace = _trace(
        "ups",
        "ambiguous",
        "left",
        [
            _phase("grasp", [G_OK], DecisionKind.EXECUTE, questions=1),
            _phase(
                "place", [LEFT, RIGHT], DecisionKind.INTERVENE, outcomes=[LEFT, RIGHT], human=12
            ),
        ],
        True,
    )
    assert ExecutionTrace.from_dict(json.loads(json.dumps(trace.to_dict()))) == trace
