"""The steering loop: one task execution, phase by phase (the paper's Fig. 2 and Section IV).

Per phase, in named steps:

- :meth:`Steerer.propose`: K plans from the interleaved policy / world-model loop, each imagined
  outcome narrated, identical narrations grouped, "none of the above" added;
- :meth:`Steerer.resolve`: :meth:`~Steerer.score` the options, build the prediction set and
  decide; when the set holds several options, :meth:`~Steerer.clarify`: ask the user, rewrite
  the instruction from the answer and re-score, for a bounded number of rounds, then fall back
  to a multiple-choice question;
- :meth:`Steerer.act`: :meth:`~Steerer.execute` the plan of one sample of the chosen option on
  the robot (closed loop on its own noise for a seeded policy, see :mod:`ups.steer.execution`),
  or intervene: by default (the paper's) :meth:`~Steerer.supervise`, one sample drawn at random
  runs while a person watches, taking over where it goes wrong and handing back once that is
  undone (:mod:`ups.steer.supervision`); or :meth:`~Steerer.teleoperate`, the person completes
  the whole phase. The base policy is shadowed while the person acts, which yields the data the
  residual policy learns from.

A clarified instruction stays in force for the following phases: the user has said what they
want. Without a verifier the loop is the paper's "Base Policy": it executes a random sample.

Collecting a calibration episode (:meth:`Steerer.collect`) runs the very same phases with the
annotator in the verifier's place: it labels the true options and executes the correct one
(or, when there is none, has the teleoperator complete the phase, so the next phase starts from
a state its labels can be judged in).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum
from functools import partial
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.conformal.predictors import SetPredictor
from ups.imagine.interleave import Proposals, continue_samples, propose, realise
from ups.imagine.mixture import (
    MixedState,
    PolicyMix,
    continue_mixed,
    propose_mixed,
    realise_mixed,
)
from ups.imagine.options import query_from_narrations
from ups.imagine.protocols import (
    ImaginedOutcome,
    Narration,
    Narrator,
    Observation,
    Policy,
    SelectableState,
    WorldModel,
    WorldState,
)
from ups.outcomes import TaskOutcomes, correct_option, true_option_set
from ups.steer.clarifiers import Clarifier, StructuredClarifier
from ups.steer.config import InterventionMode, Method
from ups.steer.environment import SteeringEnv
from ups.steer.execution import ExecutedPlan, execute_plan
from ups.steer.interventions import InterventionRecord, shadow_base_actions
from ups.steer.lookahead import (
    DEFAULT_CONTINUATIONS,
    Continuation,
    Judge,
    LookAhead,
    LookAheadValue,
    annotator_judge,
    look_ahead,
)
from ups.steer.supervision import Human, HumanGate, run_supervised
from ups.steer.trace import ClarificationRound, ExecutionTrace, PhaseTrace
from ups.types import Category, Decision, DecisionKind, Episode, PredictionSet, Query
from ups.users import User
from ups.verify.conversation import Usage
from ups.verify.errors import VerifyError
from ups.verify.scores import ScoreFunction


class EventKind(StrEnum):
    """What a live display is told about, in the order it happens within a phase."""

    PROPOSAL = "proposal"
    SCORES = "scores"
    QUESTION = "question"
    DECISION = "decision"
    OUTCOME = "outcome"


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
    plans: Proposals
    """The plans as the proposer imagined them: actions, imagined observations, each sample's
    noise (executing a sample replays it), which policy of a mix drew it, the world model's
    uncertainty and its final state (look-ahead goes on from it)."""
    narrations: tuple[Narration, ...]
    sample_outcomes: tuple[str, ...] | None
    """Outcome key of each plan's real outcome, when an oracle (simulator) replayed them."""


@dataclass(frozen=True)
class SteeringEvent:
    kind: EventKind
    phase: str
    data: Mapping[str, Any]


@dataclass(frozen=True)
class ExecutionResult:
    trace: ExecutionTrace
    interventions: list[InterventionRecord]
    proposals: list[PhaseProposal]
    phase_ends: list[npt.NDArray[np.floating[Any]]] = field(default_factory=list)
    """The real observation at the end of each phase: what the imagined outcomes of that
    phase are to be compared with."""
    autonomous: list[InterventionRecord] = field(default_factory=list)
    """The phases the robot executed itself, as records with the flag clear (the executed
    action as both base and human action): the negatives a gate learns from."""


@dataclass(frozen=True)
class Scored:
    """One scoring of a query: probabilities, the set they give and its decision."""

    probs: tuple[float, ...]
    prediction: PredictionSet
    decision: Decision
    error: str = ""
    """Why the verifier produced no scores, if it did not."""


@dataclass(frozen=True)
class Resolution:
    """How a phase's query was resolved: first scores, questions, and the final decision."""

    query: Query
    """The query as finally scored (its instruction rewritten by clarification, if any)."""
    initial: Scored
    final: Scored
    decision: Decision
    """The final decision: a set that stayed ambiguous becomes an intervention."""
    rounds: tuple[ClarificationRound, ...] = ()
    usage: Usage = field(default_factory=Usage)
    gated: bool = False
    """The world model was too uncertain for the verifier to be consulted."""


@dataclass(frozen=True)
class Acted:
    """What the robot (or the human) did in a phase."""

    observations: list[Observation]
    """The real observation after each executed action."""
    actions: npt.NDArray[np.floating[Any]]
    executed_sample: int | None
    """The sample whose plan ran (also under supervision), or None when the human did the
    whole phase."""
    human_steps: int
    """Steps the human was in control."""
    intervention: InterventionRecord | None = None
    """The record of the phase: intervened (flags set) or executed by the robot (clear)."""
    outcome: Narration | None = None
    """The narration of the real end of the phase."""
    lookahead: LookAhead | None = None
    """How the executed sample was chosen by its imagined future, when look-ahead chose it."""


@dataclass
class _Run:
    """The state one execution carries from phase to phase."""

    spec: ExecutionSpec
    history: list[Observation]
    instruction: str
    proposals: list[PhaseProposal] = field(default_factory=list)
    resolutions: list[Resolution] = field(default_factory=list)
    acts: list[Acted] = field(default_factory=list)
    phase_ends: list[npt.NDArray[np.floating[Any]]] = field(default_factory=list)


@dataclass(frozen=True)
class _Segment:
    """A stretch of one phase, a row per step, with who was in control and what the policy did
    or would have done."""

    before: Sequence[Observation]
    """The real observation each action was taken from."""
    after: Sequence[Observation]
    """The real observation after each action."""
    base_actions: npt.NDArray[np.floating[Any]] | None
    """The policy's actions, executed or shadowed; None when nobody shadowed it."""
    executed: npt.NDArray[np.floating[Any]]
    flags: npt.NDArray[np.bool_]
    """Whether the human acted at each step."""

    def before_array(self) -> npt.NDArray[np.floating[Any]]:
        return np.stack([o.low_dim for o in self.before])

    def base(self) -> npt.NDArray[np.floating[Any]]:
        assert self.base_actions is not None, "the policy was not shadowed"
        return self.base_actions


class Steerer:
    """Runs executions of one method (base policy, Forewarn or UPS) on one environment.

    Build one with :func:`ups.steer.factory.make_steerer`; the constructor takes the parts.
    """

    def __init__(
        self,
        *,
        env: SteeringEnv,
        policy: Policy,
        world_model: WorldModel[Any],
        narrator: Narrator,
        outcomes: TaskOutcomes,
        verifier: Verifier | None,
        method: Method,
        k: int = 10,
        max_rounds: int = 2,
        uncertainty_gate: float = 0.0,
        intervention: InterventionMode = InterventionMode.SUPERVISED,
        teleoperated_phases: Collection[str] = (),
        human: Callable[[str], Human] | None = None,
        oracle: WorldModel[Any] | None = None,
        observer: Callable[[SteeringEvent], None] | None = None,
        mix: PolicyMix | None = None,
        lookahead: int = DEFAULT_CONTINUATIONS,
        lookahead_value: LookAheadValue = LookAheadValue.MEAN,
    ) -> None:
        """``mix``: draw the proposals in shares from several policies (after learning, the
        combined and the base policy) instead of from ``policy`` alone; ``policy`` stays the
        base policy the human's interventions are shadowed with. ``uncertainty_gate``: a phase
        in which some sample's world-model uncertainty reaches it goes to a person unscored
        (0: never). ``intervention``: how a person intervenes when a method asks for it (the
        calibration annotator always has the phase teleoperated); supervised needs ``human``,
        the person who watches for a given user intent. ``teleoperated_phases``: phases the
        person always does themselves when asked. ``lookahead``: futures per sample imagined
        through the next phase to choose which sample of UPS's chosen option runs, and which
        one the calibration annotator executes (:mod:`ups.steer.lookahead`; 0: a sample drawn
        at random, the paper's), valued by ``lookahead_value``; with a ``mix``, each sample's
        futures are drawn by the mix's policies in turn; a world model whose state cannot
        select samples gets the random sample, with a warning."""
        supervised = InterventionMode(intervention) is InterventionMode.SUPERVISED
        if supervised and Method(method) is not Method.BASE and human is None:
            raise ValueError(
                "supervised interventions need the person who supervises (human=...), or "
                "intervention='teleoperated'"
            )
        unknown = sorted(set(teleoperated_phases) - set(env.phases))
        if unknown:
            raise ValueError(
                f"teleoperated phases {unknown} are not among the task's {list(env.phases)}"
            )
        if tuple(env.phases) != outcomes.names:
            raise ValueError(
                f"the environment's phases {list(env.phases)} are not the outcome table's "
                f"{list(outcomes.names)}"
            )
        if lookahead < 0:
            raise ValueError(f"lookahead must be 0 (off) or a number of futures, got {lookahead}")
        self.env = env
        self.policy = policy
        self.world_model = world_model
        self.narrator = narrator
        self.outcomes = outcomes
        self.verifier = verifier
        self.method = Method(method)
        self.k = k
        self.max_rounds = max_rounds
        self.uncertainty_gate = uncertainty_gate
        self.intervention = InterventionMode(intervention)
        self.teleoperated_phases = frozenset(teleoperated_phases)
        self.human = human
        self.oracle = oracle
        self.mix = mix
        self.lookahead = lookahead
        self.lookahead_value = LookAheadValue(lookahead_value)
        self._warned_unselectable = False
        self._observer = observer

    def _emit(self, kind: EventKind, phase: str, **data: Any) -> None:
        if self._observer is not None:
            self._observer(SteeringEvent(kind, phase, data))

    # ------------------------------------------------------------------ propose
    def propose(
        self, phase: str, instruction: str, history: list[Observation], rng: np.random.Generator
    ) -> PhaseProposal:
        horizon = self.env.horizon(phase)
        if self.mix is None:
            proposals = propose(self.policy, self.world_model, history, self.k, horizon, rng)
        else:
            proposals = propose_mixed(self.mix, self.world_model, history, self.k, horizon, rng)
        narrations = tuple(
            self.narrator.narrate(ImaginedOutcome(obs, act), phase)
            for obs, act in zip(proposals.observations, proposals.actions, strict=True)
        )
        query = query_from_narrations(instruction, narrations, rng, phase=phase)
        outcomes = None
        if self.oracle is not None:
            real = (
                realise(self.policy, self.oracle, history, proposals, rng)
                if self.mix is None
                else realise_mixed(self.mix, self.oracle, history, proposals, rng)
            )
            outcomes = tuple(
                _key(self.narrator.narrate(ImaginedOutcome(obs, act), phase))
                for obs, act in zip(real, proposals.actions, strict=True)
            )
        proposal = PhaseProposal(phase, query, proposals, narrations, outcomes)
        self._emit(EventKind.PROPOSAL, phase, proposal=proposal)
        return proposal

    # ------------------------------------------------------------------ resolve
    def score(self, query: Query, usage: Usage) -> Scored:
        """The verifier's scores, set and decision; no scores (a verifier error) means no
        basis for acting alone, so the robot asks for help and says why."""
        assert self.verifier is not None
        try:
            result = self.verifier.score.score(query)
        except VerifyError as error:
            nothing = PredictionSet(frozenset(), query.n_options)
            return Scored((), nothing, Decision.from_set(nothing), str(error))
        usage.add(result.usage)
        prediction = self.verifier.predictor.predict_set(result.probs)
        return Scored(result.probs, prediction, Decision.from_set(prediction))

    def gates(self, proposal: PhaseProposal) -> bool:
        """Whether the world model is too unsure of this phase's imagined outcomes for the
        verifier's judgement of them to mean anything (only for a method with a verifier)."""
        return (
            self.verifier is not None
            and self.uncertainty_gate > 0
            and proposal.plans.uncertainty is not None
            and float(proposal.plans.uncertainty.max()) >= self.uncertainty_gate
        )

    def resolve_proposal(
        self, proposal: PhaseProposal, user: User, rng: np.random.Generator
    ) -> Resolution:
        """:meth:`resolve`, unless the uncertainty gate hands the phase to a person: the
        prediction set is then every option, nothing having been ruled out."""
        query = proposal.query
        if not self.gates(proposal):
            return self.resolve(query, user, rng)
        everything = PredictionSet(frozenset(range(query.n_options)), query.n_options)
        decision = Decision(DecisionKind.INTERVENE, candidates=everything.members)
        unscored = Scored((), everything, decision)
        return Resolution(query, unscored, unscored, decision, gated=True)

    def resolve(self, query: Query, user: User, rng: np.random.Generator) -> Resolution:
        """Score the options and decide; clarify with the user while the set is ambiguous."""
        if self.verifier is None:
            drawn = _sample_at_random(query, rng)
            return Resolution(query, drawn, drawn, drawn.decision)
        usage = Usage()
        scored = self.score(query, usage)
        self._emit(
            EventKind.SCORES,
            query.phase or "",
            query=query,
            probs=scored.probs,
            prediction=scored.prediction,
            error=scored.error,
        )
        final, last = query, scored
        rounds: tuple[ClarificationRound, ...] = ()
        if scored.decision.kind is DecisionKind.CLARIFY and self.verifier.clarifier is not None:
            final, last, rounds = self.clarify(query, scored, user, usage)
        decision = last.decision
        if decision.kind is DecisionKind.CLARIFY:
            # A method that cannot ask (or a user who keeps hedging): nothing to act on.
            decision = Decision(DecisionKind.INTERVENE, candidates=decision.candidates)
        return Resolution(final, scored, last, decision, rounds, usage)

    def clarify(
        self, query: Query, scored: Scored, user: User, usage: Usage
    ) -> tuple[Query, Scored, tuple[ClarificationRound, ...]]:
        """Ask until the set resolves: at most ``max_rounds`` free-text rounds, then once in
        multiple choice."""
        assert self.verifier is not None and self.verifier.clarifier is not None
        rounds: list[ClarificationRound] = []
        clarifiers: list[Clarifier] = [self.verifier.clarifier] * self.max_rounds
        clarifiers.append(StructuredClarifier())
        for clarifier in clarifiers:
            if scored.decision.kind is not DecisionKind.CLARIFY:
                break
            clarification = clarifier.clarify(query, scored.prediction, user)
            usage.add(clarification.usage)
            if clarification.structured:
                # The user's pick settles the set; "none of these" leaves only "none".
                choice = clarification.choice
                picked = query.none_index if choice is None else choice
                prediction = PredictionSet(frozenset({picked}), query.n_options)
                scored = replace(
                    scored, prediction=prediction, decision=Decision.from_set(prediction)
                )
                answer = "none of these" if choice is None else query.options[choice].text
            else:
                assert clarification.instruction is not None
                query = query.with_instruction(clarification.instruction)
                rescored = self.score(query, usage)
                scored = replace(rescored, probs=rescored.probs or scored.probs)
                answer = clarification.answer or ""
            rounds.append(
                ClarificationRound(
                    question=clarification.question,
                    answer=answer,
                    instruction=query.instruction,
                    probs=scored.probs,
                    prediction_set=scored.prediction,
                    structured=clarification.structured,
                )
            )
            self._emit(EventKind.QUESTION, query.phase or "", round=rounds[-1])
        return query, scored, tuple(rounds)

    # ------------------------------------------------------------------ act
    def act(
        self,
        proposal: PhaseProposal,
        decision: Decision,
        run: _Run,
        rng: np.random.Generator,
        *,
        record: bool,
        intervention: InterventionMode,
        judge: Callable[[str], Judge] | None = None,
    ) -> Acted:
        """Carry out a decision: execute one sample of the chosen option, or intervene.

        ``judge``, given the next phase, scores that phase's options for look-ahead (None: the
        sample is drawn at random)."""
        self._emit(EventKind.DECISION, proposal.phase, decision=decision, query=proposal.query)
        if decision.kind is DecisionKind.EXECUTE:
            assert decision.option is not None
            members = proposal.query.options[decision.option].samples
            chosen = self._look_ahead(proposal, members, run, rng, judge)
            sample = int(rng.choice(members)) if chosen is None else chosen.chosen
            plan = self.execute(proposal, sample, run.history)
            before = [run.history[-1], *plan.observations[:-1]][: len(plan.actions)]
            robot = _Segment(
                before,
                plan.observations,
                plan.actions,
                plan.actions,
                np.zeros(len(plan.actions), dtype=bool),
            )
            acted = self._acted(
                proposal.phase, run, [robot], sample, record=record, monitored=False
            )
            return replace(acted, lookahead=chosen)
        supervised = intervention is InterventionMode.SUPERVISED
        if supervised and proposal.phase not in self.teleoperated_phases:
            return self.supervise(proposal, run, rng, record=record)
        return self.teleoperate(proposal.phase, run, rng, record=record)

    def _look_ahead(
        self,
        proposal: PhaseProposal,
        members: Sequence[int],
        run: _Run,
        rng: np.random.Generator,
        judge: Callable[[str], Judge] | None,
    ) -> LookAhead | None:
        """Look-ahead's choice among ``members``, or None where there is nothing to look into
        (off, the last phase) or to choose from (one sample)."""
        phases = list(self.env.phases)
        following = phases.index(proposal.phase) + 1
        if judge is None or not self.lookahead or following == len(phases) or len(members) < 2:
            return None
        continuation = self._continuation(proposal)
        if continuation is None:
            if not self._warned_unselectable:
                warnings.warn(
                    f"look-ahead is on, but the world model's state "
                    f"({_state_name(proposal.plans.final)}) cannot select samples: a random "
                    "sample of the chosen option runs, as in the paper (implement select() on "
                    "the state, or pass lookahead=0)",
                    stacklevel=2,
                )
                self._warned_unselectable = True
            return None
        phase = phases[following]
        return look_ahead(
            continuation,
            self.narrator,
            members,
            phase=phase,
            horizon=self.env.horizon(phase),
            instruction=run.instruction,
            continuations=self.lookahead,
            judge=judge(phase),
            rng=rng,
            value=self.lookahead_value,
        )

    def _continuation(self, proposal: PhaseProposal) -> Continuation | None:
        """How to imagine on from the end of ``proposal``'s samples (with the policy that will
        propose the next phase), or None when its world-model state cannot select them."""
        plans, final = proposal.plans, proposal.plans.final
        if self.mix is None:
            if not isinstance(final, SelectableState):
                return None
            return partial(continue_samples, self.policy, self.world_model, plans)
        if not isinstance(final, MixedState) or not final.selectable:
            return None
        return partial(continue_mixed, self.mix, self.world_model, plans)

    def _verifier_judge(self, phase: str) -> Judge:
        """The verifier's probabilities of a ``phase`` query (look-ahead for UPS)."""
        assert self.verifier is not None
        verifier = self.verifier

        def judge(query: Query, usage: Usage) -> Sequence[float]:
            result = verifier.score.score(query)
            usage.add(result.usage)
            return result.probs

        return judge

    def _policy_of(self, proposal: PhaseProposal, sample: int) -> Policy:
        """The policy that drew ``sample`` (one of the mix's after learning)."""
        if proposal.plans.sources is None:
            return self.policy
        assert self.mix is not None
        return self.mix.policy(proposal.plans.sources[sample])

    def execute(
        self, proposal: PhaseProposal, sample: int, history: list[Observation]
    ) -> ExecutedPlan:
        """Run plan ``sample`` on the real environment (closed loop when it has noise), with
        the policy that drew it."""
        noises = None if proposal.plans.noises is None else proposal.plans.noises[sample]
        policy = self._policy_of(proposal, sample)
        return execute_plan(self.env, policy, history, proposal.plans.actions[sample], noises)

    def supervise(
        self, proposal: PhaseProposal, run: _Run, rng: np.random.Generator, *, record: bool
    ) -> Acted:
        """The paper's intervention: a sample drawn uniformly at random runs (closed loop on
        its own noise, like an executed one) while a person watching for the user's intent
        takes over where it goes wrong and hands back once that is undone.

        When the phase's steps are spent and its real outcome does not achieve the intent
        (the robot ran out of time, or the person was still correcting), the person completes
        the phase as a teleoperated one does: they were asked because the robot could not.
        The record's flags mark the person's steps; its base actions are those of the policy
        that drew the sample, executed or shadowed.
        """
        assert self.human is not None
        intent = run.spec.user_intent
        sample = int(rng.integers(len(proposal.plans.actions)))
        person = self.human(intent)
        policy = self._policy_of(proposal, sample)
        steps = run_supervised(
            self.env,
            policy,
            HumanGate(person.monitor),
            person.expert,
            run.history,
            steps=len(proposal.plans.actions[sample]),
            generator=rng,
            noises=None if proposal.plans.noises is None else proposal.plans.noises[sample],
            plan=proposal.plans.actions[sample],
        )
        segments = [
            _Segment(
                steps.observations, steps.after, steps.base_actions, steps.executed, steps.flags
            )
        ]
        seen = [*run.history, *steps.after]
        outcome = self._narrate_real(proposal.phase, steps.after, seen)
        if not steps.done and not self.outcomes.phase(proposal.phase).achieves(
            _key(outcome), intent
        ):
            completion = self._hand_over(proposal.phase, intent, policy, seen, rng, shadow=record)
            if len(completion.executed):
                segments.append(completion)
        return self._acted(proposal.phase, run, segments, sample, record=record, monitored=True)

    def teleoperate(
        self, phase: str, run: _Run, rng: np.random.Generator, *, record: bool
    ) -> Acted:
        """The human completes the phase as the user intends; with ``record``, the base
        policy is shadowed and the intervention kept for residual learning."""
        human = self._hand_over(
            phase, run.spec.user_intent, self.policy, run.history, rng, shadow=record
        )
        return self._acted(phase, run, [human], None, record=record, monitored=True)

    def _hand_over(
        self,
        phase: str,
        intent: str,
        policy: Policy,
        history: list[Observation],
        rng: np.random.Generator,
        *,
        shadow: bool,
    ) -> _Segment:
        """The person completes ``phase`` from where the robot is; with ``shadow``, ``policy``
        (seeing ``history``, whose last entry is the current observation) is shadowed for the
        base actions."""
        teleop = self.env.teleoperate(phase, intent)
        base = (
            shadow_base_actions(policy, history[:-1], teleop.observations, rng) if shadow else None
        )
        after = [*teleop.observations[1:], teleop.final]
        flags = np.ones(len(teleop.actions), dtype=bool)
        return _Segment(teleop.observations, after, base, teleop.actions, flags)

    def _acted(
        self,
        phase: str,
        run: _Run,
        segments: Sequence[_Segment],
        sample: int | None,
        *,
        record: bool,
        monitored: bool,
    ) -> Acted:
        """What the phase's segments add up to, with its record when ``record`` (and any
        step was taken); ``monitored``: whether a person watched the phase."""
        after = [o for segment in segments for o in segment.after]
        executed = np.concatenate([segment.executed for segment in segments])
        flags = np.concatenate([segment.flags for segment in segments])
        intervention = None
        if record and len(executed):
            intervention = InterventionRecord(
                execution_id=run.spec.execution_id,
                phase=phase,
                observations=np.concatenate([segment.before_array() for segment in segments]),
                base_actions=np.concatenate([segment.base() for segment in segments]),
                human_actions=executed,
                flags=flags,
                monitored=monitored,
            )
        return Acted(after, executed, sample, int(flags.sum()), intervention)

    # ------------------------------------------------------------------ one execution
    def _phases(
        self,
        spec: ExecutionSpec,
        rng: np.random.Generator,
        resolve: Callable[[PhaseProposal], Resolution],
        *,
        record: bool,
        intervention: InterventionMode,
        judge: Callable[[str], Judge] | None = None,
    ) -> _Run:
        """Every phase of one execution: propose, resolve (by ``resolve``), act (choosing the
        executed sample by ``judge``'s look-ahead when it is given)."""
        first = self.env.reset(spec.seed)
        run = _Run(spec, [first] * self.policy.obs_horizon, spec.instruction)
        for phase in self.env.phases:
            proposal = self.propose(phase, run.instruction, run.history, rng)
            resolution = resolve(proposal)
            run.instruction = resolution.query.instruction
            acted = self.act(
                proposal,
                resolution.decision,
                run,
                rng,
                record=record,
                intervention=intervention,
                judge=judge,
            )
            run.history = [*run.history, *acted.observations][-self.policy.obs_horizon :]
            run.phase_ends.append(np.asarray(run.history[-1].low_dim))
            acted = replace(
                acted, outcome=self._narrate_real(phase, acted.observations, run.history)
            )
            self._emit(
                EventKind.OUTCOME,
                phase,
                outcome=acted.outcome,
                executed_sample=acted.executed_sample,
                human_steps=acted.human_steps,
            )
            run.proposals.append(proposal)
            run.resolutions.append(resolution)
            run.acts.append(acted)
        return run

    def run(self, spec: ExecutionSpec, user: User, rng: np.random.Generator) -> ExecutionResult:
        """One execution with this steerer's method, against ``user``."""
        run = self._phases(
            spec,
            rng,
            lambda proposal: self.resolve_proposal(proposal, user, rng),
            record=True,
            intervention=self.intervention,
            judge=self._verifier_judge if self.method is Method.UPS else None,
        )
        phases = [
            _phase_trace(p, r, a)
            for p, r, a in zip(run.proposals, run.resolutions, run.acts, strict=True)
        ]
        closing = self.env.finish()
        last = self.env.phases[-1]
        final = self._narrate_real(
            last, closing, [*run.history, *closing][-self.policy.obs_horizon :]
        )
        trace = ExecutionTrace(
            execution_id=spec.execution_id,
            task=self.env.task,
            method=self.method.value,
            instruction=spec.instruction,
            category=spec.category,
            user_intent=spec.user_intent,
            phases=tuple(phases),
            success=self.env.achieved(spec.user_intent),
            final_outcome=final,
            metadata={"seed": spec.seed, **spec.metadata},
        )
        records = [a.intervention for a in run.acts if a.intervention is not None]
        return ExecutionResult(
            trace,
            [r for r in records if r.flags.any()],
            run.proposals,
            run.phase_ends,
            [r for r in records if not r.flags.any()],
        )

    def collect(
        self, spec: ExecutionSpec, plausible_intents: Sequence[str], rng: np.random.Generator
    ) -> tuple[Episode, list[PhaseProposal]]:
        """One labelled calibration episode (the paper's Section IV-B protocol).

        The annotator takes the verifier's place: per phase it labels the true options (for
        each plausible intent its achieving options, else "none") and executes the correct
        one, the one achieving the user's actual intent; when no option is correct the
        teleoperator completes the phase. A straightforward episode with a phase whose only
        true option is "none" is ``incapable``.
        """
        true_sets: list[frozenset[int]] = []

        def annotate(proposal: PhaseProposal) -> Resolution:
            query = proposal.query
            true_sets.append(true_option_set(query, self.outcomes, plausible_intents))
            option = correct_option(query, self.outcomes, spec.user_intent)
            members = frozenset({query.none_index if option is None else option})
            labelled = PredictionSet(members, query.n_options)
            chosen = Scored((), labelled, Decision.from_set(labelled))
            return Resolution(query, chosen, chosen, chosen.decision)

        run = self._phases(
            spec,
            rng,
            annotate,
            record=False,
            intervention=InterventionMode.TELEOPERATED,
            judge=lambda phase: annotator_judge(self.outcomes, phase, spec.user_intent),
        )
        queries = [p.query for p in run.proposals]
        category = Category(spec.category)
        if category is Category.STRAIGHTFORWARD and any(
            labels == {q.none_index} for q, labels in zip(queries, true_sets, strict=True)
        ):
            category = Category.INCAPABLE
        metadata = {
            "seed": spec.seed,
            "user_intent": spec.user_intent,
            "instruction_category": spec.category,
            "plausible_intents": list(plausible_intents),
            "executed": [
                "teleoperated" if a.executed_sample is None else f"sample {a.executed_sample}"
                for a in run.acts
            ],
            "imagined_outcomes": [[_key(n) for n in p.narrations] for p in run.proposals],
            "sample_outcomes": [
                None if p.sample_outcomes is None else list(p.sample_outcomes)
                for p in run.proposals
            ],
            "sample_uncertainty": [
                None if p.plans.uncertainty is None else p.plans.uncertainty.tolist()
                for p in run.proposals
            ],
            **spec.metadata,
        }
        episode = Episode(
            tuple(queries),
            tuple(true_sets),
            category,
            episode_id=spec.execution_id,
            task=self.env.task,
            metadata=metadata,
        )
        return episode, run.proposals

    # ------------------------------------------------------------------ helpers
    def _narrate_real(
        self, phase: str, observations: list[Observation], history: list[Observation]
    ) -> Narration:
        seen = observations or history[-1:]
        stacked = np.stack([o.low_dim for o in seen])
        return self.narrator.narrate(ImaginedOutcome(stacked, np.zeros((len(seen), 0))), phase)


def _phase_trace(proposal: PhaseProposal, resolution: Resolution, acted: Acted) -> PhaseTrace:
    assert acted.outcome is not None
    return PhaseTrace(
        phase=proposal.phase,
        query=proposal.query,
        probs=resolution.initial.probs,
        prediction_set=resolution.initial.prediction,
        decision=resolution.decision,
        rounds=resolution.rounds,
        executed_sample=acted.executed_sample,
        steps=len(acted.actions),
        actions=tuple(tuple(float(x) for x in a) for a in acted.actions),
        intervention_steps=acted.human_steps,
        real_outcome=acted.outcome,
        sample_outcomes=proposal.sample_outcomes,
        sample_sources=proposal.plans.sources,
        usage=resolution.usage,
        verifier_error=resolution.initial.error or resolution.final.error,
        uncertainty_gated=resolution.gated,
        lookahead=acted.lookahead,
    )


def _state_name(state: WorldState | None) -> str:
    """The type of a world-model state, or of the states of a mix's shares."""
    if isinstance(state, MixedState):
        return ", ".join(sorted({type(part).__name__ for _, part in state.parts}))
    return type(state).__name__


def _key(narration: Narration) -> str:
    if narration.key is None:
        raise ValueError(
            f"the narrator gave no outcome key for '{narration.text}': steering evaluates "
            "outcomes by key, so its narrator must report them"
        )
    return narration.key


def _sample_at_random(query: Query, rng: np.random.Generator) -> Scored:
    """The base policy: the option of a uniformly drawn sample (its own distribution)."""
    counts = np.array([len(o.samples) for o in query.options], dtype=np.float64)
    probs = tuple((counts / counts.sum()).tolist())
    option = int(rng.choice(query.n_options, p=counts / counts.sum()))
    prediction = PredictionSet(frozenset({option}), query.n_options)
    return Scored(probs, prediction, Decision.from_set(prediction))
