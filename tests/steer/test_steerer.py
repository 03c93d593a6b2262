"""Each decision branch of the steering loop, on the real simulator and the shipped models.

The verifier is the one scripted part (``FakeModeScore``): it forces the branch under test, so
the assertions check what the loop does with a decision, not what a model happens to score.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pytest

from ups.conformal import SequenceConformalPredictor
from ups.imagine.protocols import ImaginedOutcome
from ups.steer.clarifiers import FreeTextClarifier
from ups.steer.evaluation import classify
from ups.steer.steerer import ExecutionSpec, Steerer, SteeringConfig, Verifier
from ups.steer.users import SimulatedUser
from ups.tasks.annotator import outcome_achieves
from ups.types import DecisionKind, Query
from ups.verify.backends.base import ChoiceDistribution, Completion, Prompt
from ups.verify.scores import ScoreResult

from .conftest import NutSquareParts

SPEC = ExecutionSpec("test-1", "Please place the nut on the peg.", "ambiguous", "left", seed=7)


@dataclass
class FakeModeScore:
    """Scripted verifier: ``first`` puts all mass on option A, ``none`` on "none of the above",
    ``split`` half on each; once the instruction contains ``resolve_on`` it answers ``first``."""

    mode: str
    resolve_on: str | None = None
    name: str = "fake"
    seen: list[str] = field(default_factory=list)

    def score(self, query: Query) -> ScoreResult:
        self.seen.append(query.instruction)
        probs = np.zeros(query.n_options)
        mode = self.mode
        if self.resolve_on is not None and self.resolve_on in query.instruction:
            mode = "first"
        if mode in ("first", "split"):
            probs[0] += 1.0 if mode == "first" else 0.5
        if mode in ("none", "split"):
            probs[-1] += 1.0 if mode == "none" else 0.5
        return ScoreResult(tuple(probs.tolist()), calls=1, prompt_tokens=5, completion_tokens=1)


@dataclass
class FakeQuestionBackend:
    """Writes the clarification question and the rewritten instruction of a free-text round."""

    name: str = "fake:clarify"
    model: str = "clarify"
    prompts: list[str] = field(default_factory=list)

    def complete(
        self,
        prompt: Prompt,
        *,
        temperature: float = 0.0,
        max_tokens: int = 256,
        stop: Sequence[str] = (),
        seed: int | None = None,
    ) -> Completion:
        text = prompt if isinstance(prompt, str) else prompt[-1].content
        self.prompts.append(text)
        reply = (
            "Which side should the handle face?"
            if len(self.prompts) % 2
            else "CONFIRMED: handle left."
        )
        return Completion(reply, 10, 5, "stop")

    def choice_distribution(self, prompt: Prompt, candidates: Sequence[str]) -> ChoiceDistribution:
        raise AssertionError("not used")


def _steerer(
    parts: NutSquareParts, score: FakeModeScore | None, *, clarify: bool = False
) -> Steerer:
    predictor = SequenceConformalPredictor(0.5).fit_scores([0.6])  # keep options with p >= 0.4
    verifier = (
        None
        if score is None
        else Verifier(
            score,
            predictor,
            FreeTextClarifier(FakeQuestionBackend()) if clarify else None,  # type: ignore[arg-type]
        )
    )
    return Steerer(
        env=parts.env,
        policy=parts.policy,
        world_model=parts.world_model,
        narrator=parts.narrator,
        verifier=verifier,
        method="test",
        config=SteeringConfig(k=3, max_rounds=1),
    )


def _user() -> SimulatedUser:
    return SimulatedUser("nut_square", "left", np.random.default_rng(0))


def test_execute_runs_the_chosen_sample_on_the_robot(nut_square: NutSquareParts) -> None:
    steerer = _steerer(nut_square, FakeModeScore("first"))
    result = steerer.run(SPEC, _user(), np.random.default_rng(1))
    ha = nut_square.policy.action_horizon
    for phase, proposal in zip(result.trace.phases, result.proposals, strict=True):
        assert phase.decision.kind is DecisionKind.EXECUTE and phase.decision.option == 0
        assert phase.executed_sample in proposal.query.options[0].samples
        plan = proposal.actions[phase.executed_sample]
        assert 0 < phase.steps <= nut_square.env.horizon(phase.phase)
        # closed loop on the sample's noise: the first chunk sees the same real observations
        # as the proposal did, so it is the planned one; later chunks follow the real robot
        np.testing.assert_allclose(np.array(phase.actions)[:ha], plan[:ha], atol=1e-5)
        assert phase.intervention_steps == 0
    assert result.interventions == []
    # the executed actions, replayed from the same initial state, end where the trace says
    nut_square.env.reset(SPEC.seed)
    replayed = [
        o for phase in result.trace.phases for o in nut_square.env.execute(np.array(phase.actions))
    ]
    last = ImaginedOutcome(np.stack([o.low_dim for o in replayed[-3:]]), np.zeros((3, 7)))
    assert nut_square.narrator.narrate(last, "place") == result.trace.phases[-1].real_outcome


def test_intervene_hands_the_phase_to_the_teleoperator(nut_square: NutSquareParts) -> None:
    result = _steerer(nut_square, FakeModeScore("none")).run(
        SPEC, _user(), np.random.default_rng(2)
    )
    first = result.trace.phases[0]
    assert first.decision.kind is DecisionKind.INTERVENE and first.executed_sample is None
    assert len(result.interventions) == 2
    for record, phase in zip(result.interventions, result.trace.phases, strict=True):
        assert record.phase == phase.phase and record.steps == phase.intervention_steps > 0
        assert record.base_actions.shape == record.human_actions.shape == (phase.steps, 7)
        assert not np.allclose(record.base_actions, record.human_actions)
        np.testing.assert_allclose(record.human_actions, np.array(phase.actions))
    # the teleoperator completes the task in the user's intent
    assert result.trace.success and "facing left" in result.trace.final_outcome
    assert classify(result.trace) in ("TN", "FN")


def test_clarify_rewrites_the_instruction_and_rescores(nut_square: NutSquareParts) -> None:
    score = FakeModeScore("split", resolve_on="CONFIRMED")
    result = _steerer(nut_square, score, clarify=True).run(SPEC, _user(), np.random.default_rng(3))
    grasp, place = result.trace.phases
    assert grasp.prediction_set.size == 2  # {A, none}: the robot asked
    (round_,) = grasp.rounds
    assert round_.question == "Which side should the handle face?"
    assert "left" in round_.answer.lower() or "facing left" in round_.answer
    assert round_.instruction == "CONFIRMED: handle left." and round_.prediction_set.members == {0}
    assert grasp.decision.kind is DecisionKind.EXECUTE
    # the clarified instruction stays in force: the next phase is scored under it, no question
    assert score.seen[-1] == "CONFIRMED: handle left." and place.rounds == ()
    assert result.trace.questions == 1


def test_unresolved_clarification_falls_back_to_multiple_choice(nut_square: NutSquareParts) -> None:
    result = _steerer(nut_square, FakeModeScore("split"), clarify=True).run(
        SPEC, _user(), np.random.default_rng(4)
    )
    grasp = result.trace.phases[0]
    free, structured = grasp.rounds
    assert not free.structured and structured.structured
    option = grasp.query.options[0]
    wanted = outcome_achieves("nut_square", "grasp", option.text, "left")
    expected = DecisionKind.EXECUTE if wanted else DecisionKind.INTERVENE
    assert grasp.decision.kind is expected


def test_base_policy_executes_a_random_sample(nut_square: NutSquareParts) -> None:
    result = _steerer(nut_square, None).run(SPEC, _user(), np.random.default_rng(5))
    for phase in result.trace.phases:
        assert phase.decision.kind is DecisionKind.EXECUTE and phase.rounds == ()
        counts = [len(o.samples) / 3 for o in phase.query.options]
        assert phase.probs == pytest.approx(counts)
