"""Imagined and real outcomes per half of a mixed proposer, counted on hand-built traces."""

from __future__ import annotations

from dataclasses import replace

from ups.bench.halves import render_halves, tally_halves
from ups.imagine.protocols import Narration
from ups.steer.trace import ExecutionTrace, PhaseTrace
from ups.types import Decision, DecisionKind, PredictionSet, Query

SOURCES = ("combined", "combined", "base", "base")


def _place(groups: dict[str, list[int]], kind: DecisionKind, real: str | None) -> PhaseTrace:
    """A place phase of four samples narrated into ``groups`` (outcome -> samples); executed
    phases ran sample 0 (a combined one)."""
    query = Query.from_narrations(
        "put it down",
        [f"the robot {key}s it" for key in groups],
        list(groups.values()),
        outcomes=list(groups),
        phase="place",
    )
    chosen = frozenset({0}) if kind is DecisionKind.EXECUTE else frozenset({query.none_index})
    return PhaseTrace(
        phase="place",
        query=query,
        probs=tuple([1 / query.n_options] * query.n_options),
        prediction_set=PredictionSet(chosen, query.n_options),
        decision=Decision(
            kind, option=0 if kind is DecisionKind.EXECUTE else None, candidates=chosen
        ),
        executed_sample=0,
        real_outcome=None if real is None else Narration(f"it {real}s", real),
        sample_sources=SOURCES,
    )


def _trace(phase: PhaseTrace) -> ExecutionTrace:
    return ExecutionTrace(
        execution_id="t",
        task="toy",
        method="ups",
        instruction="put it down",
        category="straightforward",
        user_intent="place",
        phases=(phase,),
        success=True,
        final_outcome=Narration("it places", "place"),
    )


def test_samples_are_counted_by_the_policy_that_drew_them() -> None:
    executed = _trace(_place({"place": [0, 2], "drop": [1, 3]}, DecisionKind.EXECUTE, "drop"))
    handed_over = _trace(_place({"drop": [0, 1], "place": [2, 3]}, DecisionKind.INTERVENE, "place"))
    tallies = tally_halves([executed, handed_over])
    assert tallies is not None
    # combined: samples 0, 1 of each trace -> place 1, drop 3; base: samples 2, 3 -> place 3, drop 1
    assert tallies["imagined"] == {
        "place": {"combined": {"drop": 3, "place": 1}, "base": {"drop": 1, "place": 3}}
    }
    # only the phase the robot executed on its own counts, under the half that drew its sample
    assert tallies["executed"] == {"place": {"combined": {"drop": 1}}}
    rows = render_halves(tallies["imagined"], tallies["executed"])
    assert rows[2:] == [
        "| place | combined | 4 | drop 75%, place 25% | drop 1 |",
        "| place | base | 4 | drop 25%, place 75% | none |",
    ]


def test_traces_of_an_unmixed_proposer_give_nothing() -> None:
    phase = _place({"place": [0, 1, 2, 3]}, DecisionKind.EXECUTE, "place")
    unmixed = _trace(replace(phase, sample_sources=None))
    assert tally_halves([unmixed]) is None
