"""The steering loop: one task execution, phase by phase (the paper's Fig. 2 and Section IV).

Per phase: propose K plans with the interleaved policy / world-model loop, narrate each imagined
outcome, group identical narrations and add "none of the above", score the options, build the
prediction set, and resolve it:

- execute: run the plan of one sample of the chosen option on the robot (closed loop on its
  own noise for a seeded policy, see :mod:`ups.steer.execution`);
- clarify: ask the user, rewrite the instruction from the answer, re-score the same options, for
  a bounded number of rounds, then fall back to a multiple-choice question;
- intervene: hand the phase to the human (a simulated teleoperator in simulation) while the base
  policy is shadowed, which yields the data the residual policy learns from.

A clarified instruction stays in force for the following phases: the user has said what they
want. Without a verifier the loop is the paper's "Base Policy": it executes a random sample.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ups.conformal.predictors import SetPredictor
from ups.imagine.interleave import propose, realise
from ups.imagine.options import query_from_narrations
from ups.imagine.protocols import ImaginedOutcome, Narrator, Observation, Policy, WorldModel
from ups.steer.clarifiers import Clarifier, StructuredClarifier
from ups.steer.environment import SteeringEnv
from ups.steer.execution import ExecutedPlan, execute_plan
from ups.steer.interventions import InterventionRecord, shadow_base_actions
from ups.steer.trace import ClarificationRound, ExecutionTrace, PhaseTrace
from ups.steer.users import User
from ups.types import Decision, DecisionKind, PredictionSet, Query
from ups.verify.errors import VerifyError
from ups.verify.scores import ScoreFunction


@dataclass(frozen=True)
class SteeringConfig:
    k: int = 10
    """Policy samples per phase."""
    max_rounds: int = 2
    """Free-text clarification rounds before the multiple-choice fallback."""


@dataclass(frozen=True)
class Verifier:
    """What turns options into a decision: a score function and a set predictor."""

    score: ScoreFunction
    predictor: SetPredictor
    clarifier: Clarifier | None = None
    """How to ask the user when the set holds several options (None: never ask)."""


@dataclass(frozen=True)
class ExecutionSpec:
    """One task execution to run: the scenario and the user behind it."""

    execution_id: str
    instruction: str
    category: str
    user_intent: str
    seed: int
    """Seed of the initial state."""
    metadata: Mapping[str, Any] = field(default_factory=dict, hash=False)


@dataclass(frozen=True)
class PhaseProposal:
    """The K imagined futures of one phase and what the verifier was shown of them."""

    phase: str
    query: Query
    actions: np.ndarray
    imagined: np.ndarray
    narrations: tuple[str, ...]
    sample_outcomes: tuple[str, ...] | None
    """Narrations of each plan's real outcome, when an oracle (simulator) replayed them."""
    noises: np.ndarray | None = None
    """Each sample's policy noise (seeded policies): executing a sample replays it."""

    def execute(
        self, env: SteeringEnv, policy: Policy, history: list[Observation], sample: int
    ) -> ExecutedPlan:
        """Run plan ``sample`` on the real ``env`` (closed loop when it has noise)."""
        noises = None if self.noises is None else self.noises[sample]
        return execute_plan(env, policy, history, self.actions[sample], noises)


@dataclass(frozen=True)
class SteeringEvent:
    """Something a live display may show: kinds are proposal, scores, question, decision,
    outcome."""

    kind: str
    phase: str
    data: Mapping[str, Any]


@dataclass(frozen=True)
class ExecutionResult:
    trace: ExecutionTrace
    interventions: list[InterventionRecord]
    proposals: list[PhaseProposal]


@dataclass
class _Scored:
    probs: tuple[float, ...]
    prediction: PredictionSet
    decision: Decision
    usage: dict[str, float]
    error: str = ""


class Steerer:
    """Runs executions of one method (base policy, Forewarn or UPS) on one environment."""

    def __init__(
        self,
        *,
        env: SteeringEnv,
        policy: Policy,
        world_model: WorldModel,
        narrator: Narrator,
        verifier: Verifier | None,
        method: str,
        config: SteeringConfig | None = None,
        oracle: WorldModel | None = None,
        observer: Callable[[SteeringEvent], None] | None = None,
    ) -> None:
        self.env = env
        self.policy = policy
        self.world_model = world_model
        self.narrator = narrator
        self.verifier = verifier
        self.method = method
        self.config = config or SteeringConfig()
        self.oracle = oracle
        self._observer = observer

    def _emit(self, kind: str, phase: str, **data: Any) -> None:
        if self._observer is not None:
            self._observer(SteeringEvent(kind, phase, data))

    # ------------------------------------------------------------------ proposals
    def propose(
        self, phase: str, instruction: str, history: list[Observation], rng: np.random.Generator
    ) -> PhaseProposal:
        horizon = self.env.horizon(phase)
        proposals = propose(self.policy, self.world_model, history, self.config.k, horizon, rng)
        narrations = tuple(
            self.narrator.narrate(ImaginedOutcome(obs, act), phase)
            for obs, act in zip(proposals.observations, proposals.actions, strict=True)
        )
        query = query_from_narrations(instruction, narrations, rng, phase=phase)
        outcomes = None
        if self.oracle is not None:
            real = realise(self.policy, self.oracle, history, proposals, rng)
            outcomes = tuple(
                self.narrator.narrate(ImaginedOutcome(obs, act), phase)
                for obs, act in zip(real, proposals.actions, strict=True)
            )
        proposal = PhaseProposal(
            phase,
            query,
            proposals.actions,
            proposals.observations,
            narrations,
            outcomes,
            proposals.noises,
        )
        self._emit("proposal", phase, proposal=proposal)
        return proposal

    # ------------------------------------------------------------------ verification
    def _score(self, query: Query) -> _Scored:
        assert self.verifier is not None
        n = query.n_options
        try:
            result = self.verifier.score.score(query)
        except VerifyError as error:
            # No scores means no basis for acting alone: ask for help, and say why.
            nothing = PredictionSet(frozenset(), n)
            return _Scored((), nothing, Decision.from_set(nothing), {}, str(error))
        prediction = self.verifier.predictor.predict_set(result.probs)
        usage = {
            "calls": float(result.calls),
            "prompt_tokens": float(result.prompt_tokens),
            "completion_tokens": float(result.completion_tokens),
        }
        return _Scored(result.probs, prediction, Decision.from_set(prediction), usage)

    def _clarify(
        self, query: Query, scored: _Scored, user: User, phase: str
    ) -> tuple[Query, _Scored, list[ClarificationRound]]:
        """Ask until the set resolves, at most ``max_rounds`` free-text rounds, then once in
        multiple choice."""
        assert self.verifier is not None and self.verifier.clarifier is not None
        rounds: list[ClarificationRound] = []
        clarifiers: list[Clarifier] = [self.verifier.clarifier] * self.config.max_rounds
        clarifiers.append(StructuredClarifier())
        for clarifier in clarifiers:
            if scored.decision.kind is not DecisionKind.CLARIFY:
                break
            clarification = clarifier.clarify(query, scored.prediction, user)
            _add_usage(
                scored.usage,
                {
                    "calls": clarification.usage.calls,
                    "prompt_tokens": clarification.usage.prompt_tokens,
                    "completion_tokens": clarification.usage.completion_tokens,
                },
            )
            if clarification.structured:
                # The user's pick settles the set; "none of these" leaves only "none".
                choice = clarification.choice
                picked = query.none_index if choice is None else choice
                prediction = PredictionSet(frozenset({picked}), query.n_options)
                scored = _Scored(
                    scored.probs, prediction, Decision.from_set(prediction), scored.usage
                )
                answer = "none of these" if choice is None else query.options[choice].text
                instruction = query.instruction
            else:
                assert clarification.instruction is not None
                instruction = clarification.instruction
                query = query.with_instruction(instruction)
                rescored = self._score(query)
                _add_usage(scored.usage, rescored.usage)
                scored = _Scored(
                    rescored.probs or scored.probs,
                    rescored.prediction,
                    rescored.decision,
                    scored.usage,
                    rescored.error,
                )
                answer = clarification.answer or ""
            rounds.append(
                ClarificationRound(
                    question=clarification.question,
                    answer=answer,
                    instruction=instruction,
                    probs=scored.probs,
                    prediction_set=scored.prediction,
                    structured=clarification.structured,
                )
            )
            self._emit("question", phase, round=rounds[-1])
        return query, scored, rounds

    # ------------------------------------------------------------------ one execution
    def run(self, spec: ExecutionSpec, user: User, rng: np.random.Generator) -> ExecutionResult:
        first = self.env.reset(spec.seed)
        history = [first] * self.policy.obs_horizon
        instruction = spec.instruction
        phases: list[PhaseTrace] = []
        interventions: list[InterventionRecord] = []
        proposals: list[PhaseProposal] = []
        for phase in self.env.phases:
            proposal = self.propose(phase, instruction, history, rng)
            proposals.append(proposal)
            query = proposal.query
            if self.verifier is None:
                scored = self._sample_at_random(query, rng)
            else:
                scored = self._score(query)
                self._emit(
                    "scores",
                    phase,
                    query=query,
                    probs=scored.probs,
                    prediction=scored.prediction,
                    error=scored.error,
                )
            initial = scored
            rounds: list[ClarificationRound] = []
            if (
                scored.decision.kind is DecisionKind.CLARIFY
                and self.verifier is not None
                and self.verifier.clarifier is not None
            ):
                query, scored, rounds = self._clarify(query, scored, user, phase)
                instruction = query.instruction
            decision = scored.decision
            if decision.kind is DecisionKind.CLARIFY:
                # A method that cannot ask (or a user who keeps hedging): nothing to act on.
                decision = Decision(DecisionKind.INTERVENE, candidates=decision.candidates)
            self._emit("decision", phase, decision=decision, query=query)
            executed_sample = None
            human_steps = 0
            if decision.kind is DecisionKind.EXECUTE:
                assert decision.option is not None
                samples = query.options[decision.option].samples
                executed_sample = int(rng.choice(samples))
                plan = proposal.execute(self.env, self.policy, history, executed_sample)
                real, done = plan.observations, plan.actions
                steps = len(real)
            else:
                teleop = self.env.teleoperate(phase, spec.user_intent)
                base = shadow_base_actions(self.policy, history[:-1], teleop.observations, rng)
                interventions.append(
                    InterventionRecord(
                        execution_id=spec.execution_id,
                        phase=phase,
                        observations=np.stack([o.low_dim for o in teleop.observations]),
                        base_actions=base,
                        human_actions=teleop.actions,
                        flags=np.ones(len(teleop.actions), dtype=bool),
                    )
                )
                real = [*teleop.observations[1:], teleop.final]
                steps = human_steps = len(teleop.actions)
                done = teleop.actions
            history = [*history, *real][-self.policy.obs_horizon :]
            outcome = self._narrate_real(phase, real, history)
            self._emit("outcome", phase, outcome=outcome, executed_sample=executed_sample)
            phases.append(
                PhaseTrace(
                    phase=phase,
                    query=proposal.query,
                    probs=initial.probs,
                    prediction_set=initial.prediction,
                    decision=decision,
                    rounds=tuple(rounds),
                    executed_sample=executed_sample,
                    steps=steps,
                    actions=tuple(tuple(float(x) for x in a) for a in done),
                    intervention_steps=human_steps,
                    real_outcome=outcome,
                    sample_outcomes=proposal.sample_outcomes,
                    usage=scored.usage,
                    verifier_error=initial.error or scored.error,
                )
            )
        closing = self.env.finish()
        success = self.env.achieved(spec.user_intent)
        last = self.env.phases[-1]
        final = self._narrate_real(last, closing, [*history, *closing][-self.policy.obs_horizon :])
        trace = ExecutionTrace(
            execution_id=spec.execution_id,
            task=self.env.task,
            method=self.method,
            instruction=spec.instruction,
            category=spec.category,
            user_intent=spec.user_intent,
            phases=tuple(phases),
            success=success,
            final_outcome=final,
            metadata={"seed": spec.seed, **spec.metadata},
        )
        return ExecutionResult(trace, interventions, proposals)

    def _narrate_real(
        self, phase: str, observations: list[Observation], history: list[Observation]
    ) -> str:
        seen = observations or history[-1:]
        stacked = np.stack([o.low_dim for o in seen])
        return self.narrator.narrate(ImaginedOutcome(stacked, np.zeros((len(seen), 0))), phase)

    @staticmethod
    def _sample_at_random(query: Query, rng: np.random.Generator) -> _Scored:
        """The base policy: the option of a uniformly drawn sample (its own distribution)."""
        counts = np.array([len(o.samples) for o in query.options], dtype=np.float64)
        probs = tuple((counts / counts.sum()).tolist())
        option = int(rng.choice(query.n_options, p=counts / counts.sum()))
        prediction = PredictionSet(frozenset({option}), query.n_options)
        return _Scored(probs, prediction, Decision.from_set(prediction), {})


def _add_usage(total: dict[str, float], part: Mapping[str, float]) -> None:
    for key, amount in part.items():
        total[key] = total.get(key, 0.0) + float(amount)
