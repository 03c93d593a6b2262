"""The steering loop: each decision branch on the real simulator and the shipped models, and the
calibration-episode protocol on scripted fakes.

In the simulator tests the verifier is the one scripted part (``FakeModeScore``): it forces the
branch under test, so the assertions check what the loop does with a decision, not what a model
happens to score. In the collection tests the narrations are scripted too, so the expected
labels can be written down by hand from the annotator rule.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import pytest

from steer.fakes import RecordingEnv, ZeroPolicy
from ups import tasks
from ups.config import SettingError
from ups.conformal.predictors import SequenceConformalPredictor
from ups.imagine.protocols import ImaginedOutcome, Narration, Observation
from ups.steer.config import (
    CalibrationConfig,
    ClarifyMode,
    InterventionMode,
    Method,
    ProposerConfig,
    ResolutionConfig,
    SteeringConfig,
)
from ups.steer.evaluation import classify
from ups.steer.factory import SteeringParts, make_parts, make_steerer
from ups.steer.steerer import ExecutionSpec, Steerer
from ups.types import Category, DecisionKind, Episode, Query, ScoredEpisode
from ups.users import SimulatedUser
from ups.verify.backends.base import ChoiceDistribution, Completion, Prompt
from ups.verify.conversation import Usage
from ups.verify.errors import NoChoiceProbabilityError
from ups.verify.scores import ScoreResult

TASK = tasks.get("nut_square")
TELEOPERATED = ResolutionConfig(intervention=InterventionMode.TELEOPERATED)
"""The fake environments below have no one to supervise a sample: they hand phases over."""
OUTCOMES = TASK.outcomes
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
        return ScoreResult(tuple(probs.tolist()), Usage(1, 5, 1))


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
        top_logprobs: int = 0,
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


def _calibration_with_qhat(qhat: float) -> list[ScoredEpisode]:
    """One scored episode whose score is ``qhat``: with epsilon 0.5, q-hat is that score."""
    query = Query.from_narrations("instr", ["x"], outcomes=["grasp"], phase="grasp")
    episode = Episode((query,), (frozenset({0}),), Category.STRAIGHTFORWARD, episode_id="c")
    return [ScoredEpisode(episode, ((1 - qhat, qhat),))]


def _steerer(
    parts: SteeringParts,
    score: FakeModeScore | None,
    *,
    clarify: bool = False,
    intervention: InterventionMode = InterventionMode.SUPERVISED,
    teleoperated_phases: tuple[str, ...] = (),
) -> Steerer:
    config = SteeringConfig(
        method=Method.BASE if score is None else Method.UPS,
        proposer=ProposerConfig(k=3),
        resolution=ResolutionConfig(
            clarify=ClarifyMode.FREE_TEXT if clarify else ClarifyMode.NEVER,
            max_rounds=1,
            intervention=intervention,
            teleoperated_phases=teleoperated_phases,
        ),
    )
    config = replace(config, calibration=replace(config.calibration, epsilon=0.5))
    return make_steerer(
        config,
        TASK,
        calibration=_calibration_with_qhat(0.6),  # keep options with p >= 0.4
        parts=parts,
        backend=FakeQuestionBackend(),  # type: ignore[arg-type]
        score=score,
    )


def _user() -> SimulatedUser:
    return SimulatedUser(OUTCOMES, "left", np.random.default_rng(0))


def test_execute_runs_the_chosen_sample_on_the_robot(nut_square: SteeringParts) -> None:
    steerer = _steerer(nut_square, FakeModeScore("first"))
    result = steerer.run(SPEC, _user(), np.random.default_rng(1))
    ha = nut_square.policy.action_horizon
    for phase, proposal in zip(result.trace.phases, result.proposals, strict=True):
        assert phase.decision.kind is DecisionKind.EXECUTE and phase.decision.option == 0
        assert phase.executed_sample in proposal.query.options[0].samples
        plan = proposal.plans.actions[phase.executed_sample]
        assert 0 < phase.steps <= nut_square.env.horizon(phase.phase)
        # closed loop on the sample's noise: the first chunk sees the same real observations
        # as the proposal did, so it is the planned one; later chunks follow the real robot
        np.testing.assert_allclose(np.array(phase.actions)[:ha], plan[:ha], atol=1e-5)
        assert phase.intervention_steps == 0
        assert phase.usage.calls == 1
    assert result.interventions == []
    # the executed actions, replayed from the same initial state, end where the trace says
    nut_square.env.reset(SPEC.seed)
    replayed = [
        o for phase in result.trace.phases for o in nut_square.env.execute(np.array(phase.actions))
    ]
    last = ImaginedOutcome(np.stack([o.low_dim for o in replayed[-3:]]), np.zeros((3, 7)))
    assert nut_square.narrator.narrate(last, "place") == result.trace.phases[-1].real_outcome


def test_a_supervised_intervention_runs_a_sample_and_the_person_corrects_where_it_fails() -> None:
    """The paper's intervention, in the condition where the base policy is incapable (the nut
    beyond the demonstrations' reach): a sample runs, the simulated person takes over when
    their rule fires and hands back once the deviation is undone (their rules are the
    takeover module's predicates, checked here on the recorded states)."""
    from ups.tasks.nut_square.takeover import (
        back_on_track,
        closed_on_nothing,
        committed_to_wrong_side,
    )

    parts = make_parts(ProposerConfig(k=3, oracle=False, condition="shifted"), TASK)
    try:
        spec = replace(SPEC, seed=4, category="straightforward")
        steerer = _steerer(parts, FakeModeScore("none"))
        result = steerer.run(spec, _user(), np.random.default_rng(4))
    finally:
        parts.env.env.close()  # type: ignore[attr-defined]
    ha = parts.policy.action_horizon
    assert len(result.interventions) == 2
    for record, phase, proposal in zip(
        result.interventions, result.trace.phases, result.proposals, strict=True
    ):
        assert phase.decision.kind is DecisionKind.INTERVENE
        assert phase.executed_sample is not None  # a sample ran, not the teleoperator alone
        assert record.steps == phase.intervention_steps == int(record.flags.sum())
        assert 0 < phase.intervention_steps < phase.steps == len(record.flags)
        assert record.monitored  # the person watched every step: clear flags are their choice
        np.testing.assert_allclose(record.human_actions, np.array(phase.actions))
        # the robot first ran the sample closed loop on its noise, as an execution does
        assert not record.flags[:ha].any()
        plan = proposal.plans.actions[phase.executed_sample]
        np.testing.assert_allclose(record.human_actions[:ha], plan[:ha], atol=1e-5)
        # the person stepped in where a rule fired, and handed back only once back on track
        first = int(np.flatnonzero(record.flags)[0])
        obs = record.observations[first]
        assert closed_on_nothing(obs) or committed_to_wrong_side(obs, "left")
        handbacks = np.flatnonzero(record.flags[:-1] & ~record.flags[1:]) + 1
        assert all(back_on_track(record.observations[i], "left") for i in handbacks)
    grasp, place = result.interventions
    # the grasp closed on nothing: the person re-grasped; still correcting when its steps ran
    # out, they finished the phase; the placement went to the wrong side and was handed back
    assert closed_on_nothing(grasp.observations[int(np.flatnonzero(grasp.flags)[0])])
    assert grasp.flags[-1] and len(grasp.flags) > parts.env.horizon("grasp")
    assert not place.flags[-1]
    assert result.trace.success and result.trace.final_outcome.key == "left"


def test_a_teleoperated_phase_goes_to_the_person_while_the_others_stay_supervised() -> None:
    """``teleoperated_phases``: the grasp the base policy cannot reach is the person's from
    its first step, with no sample run; the placement is still a sample they supervise."""
    parts = make_parts(ProposerConfig(k=3, oracle=False, condition="shifted"), TASK)
    try:
        spec = replace(SPEC, seed=4, category="straightforward")
        steerer = _steerer(parts, FakeModeScore("none"), teleoperated_phases=("grasp",))
        result = steerer.run(spec, _user(), np.random.default_rng(4))
    finally:
        parts.env.env.close()  # type: ignore[attr-defined]
    grasp, place = result.trace.phases
    assert grasp.decision.kind is place.decision.kind is DecisionKind.INTERVENE
    # the grasp: the person's from the first step (supervised, this state's sample ran first
    # and the person took over only after it closed on nothing: the test above)
    (record,) = result.interventions
    assert grasp.executed_sample is None and record.phase == "grasp" and record.flags.all()
    assert grasp.intervention_steps == grasp.steps == record.steps
    # the placement: a sample ran with the person watching; from the person's grasp it went
    # the user's way, so they never stepped in and the phase left no intervention
    assert place.executed_sample is not None and place.intervention_steps == 0
    assert result.trace.success and result.trace.final_outcome.key == "left"


def test_teleoperated_phases_must_be_the_environments() -> None:
    parts = SteeringParts(
        RecordingEnv(), ZeroPolicy(), FakeWorldModel(), ScriptedNarrator({}), OUTCOMES, None
    )
    config = SteeringConfig(
        method=Method.BASE, resolution=ResolutionConfig(teleoperated_phases=("reach",))
    )
    with pytest.raises(ValueError, match=r"teleoperated phases \['reach'\] are not among"):
        make_steerer(config, TASK, parts=parts)


def test_teleoperated_intervention_hands_the_phase_to_the_teleoperator(
    nut_square: SteeringParts,
) -> None:
    steerer = _steerer(
        nut_square, FakeModeScore("none"), intervention=InterventionMode.TELEOPERATED
    )
    result = steerer.run(SPEC, _user(), np.random.default_rng(2))
    first = result.trace.phases[0]
    assert first.decision.kind is DecisionKind.INTERVENE and first.executed_sample is None
    assert len(result.interventions) == 2
    for record, phase in zip(result.interventions, result.trace.phases, strict=True):
        assert record.phase == phase.phase and record.steps == phase.intervention_steps > 0
        assert record.base_actions.shape == record.human_actions.shape == (phase.steps, 7)
        assert not np.allclose(record.base_actions, record.human_actions)
        np.testing.assert_allclose(record.human_actions, np.array(phase.actions))
    # the teleoperator completes the task in the user's intent
    assert result.trace.success and result.trace.final_outcome.key == "left"
    # no sample was replayed in the simulator here, so the imagined options decide: the
    # grasp phase intervened although one of its options achieves a grasp -> FN, else TN
    grasp_achievable = any(o.outcome == "grasp" for o in first.query.options)
    assert classify(result.trace, OUTCOMES) == ("FN" if grasp_achievable else "TN")


def test_clarify_rewrites_the_instruction_and_rescores(nut_square: SteeringParts) -> None:
    score = FakeModeScore("split", resolve_on="CONFIRMED")
    result = _steerer(nut_square, score, clarify=True).run(SPEC, _user(), np.random.default_rng(3))
    grasp, place = result.trace.phases
    assert grasp.prediction_set.size == 2  # {A, none}: the robot asked
    (round_,) = grasp.rounds
    assert round_.question == "Which side should the handle face?"
    assert "left" in round_.answer.lower()
    assert round_.instruction == "CONFIRMED: handle left." and round_.prediction_set.members == {0}
    assert grasp.decision.kind is DecisionKind.EXECUTE
    # scoring twice and the two clarification calls are all counted
    assert grasp.usage.calls == 4
    # the clarified instruction stays in force: the next phase is scored under it, no question
    assert score.seen[-1] == "CONFIRMED: handle left." and place.rounds == ()
    assert result.trace.questions == 1


def test_unresolved_clarification_falls_back_to_multiple_choice(nut_square: SteeringParts) -> None:
    result = _steerer(nut_square, FakeModeScore("split"), clarify=True).run(
        SPEC, _user(), np.random.default_rng(4)
    )
    grasp = result.trace.phases[0]
    free, structured = grasp.rounds
    assert not free.structured and structured.structured
    option = grasp.query.options[0]
    wanted = option.outcome is not None and OUTCOMES.achieves(option.outcome, "left")
    expected = DecisionKind.EXECUTE if wanted else DecisionKind.INTERVENE
    assert grasp.decision.kind is expected


def test_an_ambiguous_set_without_questions_calls_for_help(nut_square: SteeringParts) -> None:
    result = _steerer(nut_square, FakeModeScore("split")).run(
        SPEC, _user(), np.random.default_rng(4)
    )
    grasp = result.trace.phases[0]
    assert grasp.prediction_set.size == 2 and grasp.rounds == ()
    assert grasp.decision.kind is DecisionKind.INTERVENE


def test_base_policy_executes_a_random_sample(nut_square: SteeringParts) -> None:
    result = _steerer(nut_square, None).run(SPEC, _user(), np.random.default_rng(5))
    for phase in result.trace.phases:
        assert phase.decision.kind is DecisionKind.EXECUTE and phase.rounds == ()
        counts = [len(o.samples) / 3 for o in phase.query.options]
        assert phase.probs == pytest.approx(counts)


# ---------------------------------------------------------------------- calibration episodes
K = 4


@dataclass(frozen=True)
class FakeState:
    batch_size: int


class FakeWorldModel:
    def start(self, obs_history: list[Observation], k: int) -> FakeState:
        return FakeState(k)

    def imagine(
        self, state: FakeState, actions: np.ndarray, generator: np.random.Generator
    ) -> tuple[FakeState, np.ndarray]:
        return state, np.zeros((*actions.shape[:2], 1))


@dataclass
class ScriptedNarrator:
    """Says ``script[phase][i]`` of the i-th sample it is shown in that phase; a real outcome
    (a narration of no plan: zero-width actions) is the first scripted one."""

    script: dict[str, list[str]]
    shown: dict[str, int] = field(default_factory=dict)

    def narrate(self, outcome: ImaginedOutcome, phase: str) -> Narration:
        if outcome.actions.shape[-1] == 0:
            key = self.script[phase][0]
        else:
            i = self.shown.get(phase, 0)
            self.shown[phase] = i + 1
            key = self.script[phase][i % K]
        return Narration(OUTCOMES.phase(phase).outcome(key).text, key)


def _collect(
    script: dict[str, list[str]], category: str, intents: tuple[str, ...], intent: str
) -> tuple[Episode, RecordingEnv]:
    env = RecordingEnv()
    parts = SteeringParts(
        env, ZeroPolicy(), FakeWorldModel(), ScriptedNarrator(script), OUTCOMES, None
    )
    # the paper's random sample of an option: look-ahead has tests/steer/test_lookahead.py
    config = SteeringConfig(method=Method.BASE, proposer=ProposerConfig(k=K, lookahead=0))
    steerer = make_steerer(config, TASK, parts=parts)
    spec = ExecutionSpec("calibration/000", "instruction", category, intent, seed=1)
    episode, _ = steerer.collect(spec, intents, np.random.default_rng(0))
    return episode, env


def _keys(labels: frozenset[int], query: Query) -> set[str | None]:
    return {query.options[i].outcome for i in labels}


def test_ambiguous_episode_labels_every_plausible_mode_and_executes_the_users() -> None:
    script = {
        "grasp": ["grasp", "grasp", "miss", "grasp"],
        "place": ["left", "right", "drop", "right"],
    }
    episode, env = _collect(script, "ambiguous", ("left", "right"), "right")
    grasp, place = episode.queries
    assert _keys(episode.true_sets[0], grasp) == {"grasp"}
    assert _keys(episode.true_sets[1], place) == {"left", "right"}
    assert episode.category is Category.AMBIGUOUS
    # both phases had a correct option: it was executed, never the teleoperator
    assert env.executed == [4, 4] and env.teleoperated == []
    executed = episode.metadata["executed"]
    assert script["place"][int(executed[1].split()[1])] == "right"
    assert episode.metadata["imagined_outcomes"] == [script["grasp"], script["place"]]


def test_straightforward_episode_without_its_mode_is_incapable_and_teleoperated() -> None:
    script = {"grasp": ["grasp"] * K, "place": ["right", "drop", "right", "right"]}
    episode, env = _collect(script, "straightforward", ("left",), "left")
    place = episode.queries[1]
    assert episode.true_sets[1] == frozenset({place.none_index})
    assert episode.category is Category.INCAPABLE
    assert env.teleoperated == [("place", "left")]
    assert episode.metadata["executed"][1] == "teleoperated"


def test_straightforward_episode_with_its_mode_stays_straightforward() -> None:
    script = {"grasp": ["miss", "grasp", "miss", "miss"], "place": ["left", "drop", "drop", "drop"]}
    episode, _ = _collect(script, "straightforward", ("left",), "left")
    assert episode.category is Category.STRAIGHTFORWARD
    assert episode.metadata["executed"] == ["sample 1", "sample 0"]


@dataclass
class FakeLetterlessScore:
    """A verifier whose backend reported no option letter at all."""

    name: str = "letterless"

    def score(self, query: Query) -> ScoreResult:
        raise NoChoiceProbabilityError("none of the candidates ['A', 'B'] has a probability")


def test_a_verifier_without_scores_asks_for_help_and_says_why() -> None:
    script = {"grasp": ["grasp"] * K, "place": ["left"] * K}
    parts = SteeringParts(
        RecordingEnv(), ZeroPolicy(), FakeWorldModel(), ScriptedNarrator(script), OUTCOMES, None
    )
    config = SteeringConfig(
        method=Method.UPS,
        proposer=ProposerConfig(k=K, lookahead=0),
        resolution=ResolutionConfig(intervention=InterventionMode.TELEOPERATED),
    )
    steerer = make_steerer(
        config,
        TASK,
        calibration=_calibration_with_qhat(0.6),
        parts=parts,
        backend=FakeQuestionBackend(),  # type: ignore[arg-type]
        score=FakeLetterlessScore(),
    )
    result = steerer.run(SPEC, _user(), np.random.default_rng(0))
    for phase in result.trace.phases:
        assert phase.decision.kind is DecisionKind.INTERVENE and phase.decision.empty
        assert "none of the candidates" in phase.verifier_error
    assert parts.env.teleoperated == [("grasp", "left"), ("place", "left")]  # type: ignore[attr-defined]


def test_calibrating_on_real_outcomes_judges_the_calibration_options_by_their_samples() -> None:
    query = Query.from_narrations("i", ["grasp"], [[0, 1]], outcomes=["grasp"], phase="grasp")
    metadata = {"plausible_intents": ["left"], "sample_outcomes": [["miss", "miss"]]}
    # imagined truth {grasp}: score 1 - 0.7; both samples really missed -> {none}: 1 - 0.3
    episode = Episode((query,), (frozenset({0}),), Category.STRAIGHTFORWARD, "c", metadata=metadata)
    calibration = [ScoredEpisode(episode, ((0.7, 0.3),))]
    parts = SteeringParts(
        RecordingEnv(), ZeroPolicy(), FakeWorldModel(), ScriptedNarrator({}), OUTCOMES, None
    )
    qhats = {}
    for truth in ("imagined", "real"):
        config = SteeringConfig(
            method=Method.UPS,
            calibration=CalibrationConfig(epsilon=0.5, calibrate_on=truth),
            resolution=TELEOPERATED,
        )
        steerer = make_steerer(
            config,
            TASK,
            calibration=calibration,
            parts=parts,
            backend=FakeQuestionBackend(),  # type: ignore[arg-type]
            score=FakeLetterlessScore(),
        )
        assert steerer.verifier is not None
        predictor = steerer.verifier.predictor
        assert isinstance(predictor, SequenceConformalPredictor)
        qhats[truth] = predictor.qhat
    assert qhats == pytest.approx({"imagined": 0.3, "real": 0.7})
    with pytest.raises(SettingError, match="calibrate_on = 'dreamt'"):
        CalibrationConfig(calibrate_on="dreamt")


@dataclass
class UncertainFakeState:
    batch_size: int
    uncertainty: np.ndarray


class UncertainFakeWorldModel(FakeWorldModel):
    """Each imagined chunk adds 1 to sample 0's uncertainty and nothing to the others'."""

    def start(self, obs_history: list[Observation], k: int) -> UncertainFakeState:  # type: ignore[override]
        return UncertainFakeState(k, np.zeros(k))

    def imagine(  # type: ignore[override]
        self, state: UncertainFakeState, actions: np.ndarray, generator: np.random.Generator
    ) -> tuple[UncertainFakeState, np.ndarray]:
        added = np.eye(1, state.batch_size)[0]
        return UncertainFakeState(state.batch_size, state.uncertainty + added), np.zeros(
            (*actions.shape[:2], 1)
        )


def test_the_uncertainty_gate_hands_unsure_phases_to_a_person_unscored() -> None:
    script = {"grasp": ["grasp"] * K, "place": ["left"] * K}
    calls = {}
    for gate in (0.0, 1.0, 1e9):
        parts = SteeringParts(
            RecordingEnv(),
            ZeroPolicy(),
            UncertainFakeWorldModel(),
            ScriptedNarrator(script),
            OUTCOMES,
            None,
        )
        config = SteeringConfig(
            method=Method.UPS,
            proposer=ProposerConfig(k=K, lookahead=0),
            resolution=replace(TELEOPERATED, uncertainty_gate=gate),
            calibration=CalibrationConfig(epsilon=0.5),
        )
        score = FakeModeScore("first")
        result = make_steerer(
            config,
            TASK,
            calibration=_calibration_with_qhat(0.6),
            parts=parts,
            backend=FakeQuestionBackend(),  # type: ignore[arg-type]
            score=score,
        ).run(SPEC, _user(), np.random.default_rng(0))
        # sample 0's uncertainty is its number of chunks (>= 1): gate 1 fires, 1e9 and 0 do not
        gated = [p.uncertainty_gated for p in result.trace.phases]
        assert gated == [gate == 1.0] * 2
        kinds = {p.decision.kind for p in result.trace.phases}
        assert kinds == {DecisionKind.INTERVENE if gate == 1.0 else DecisionKind.EXECUTE}
        calls[gate] = len(score.seen)
        if gate == 1.0:
            assert parts.env.teleoperated == [("grasp", "left"), ("place", "left")]  # type: ignore[attr-defined]
            assert all(p.prediction_set.size == p.query.n_options for p in result.trace.phases)
    assert calls == {0.0: 2, 1.0: 0, 1e9: 2}  # a gated phase never reaches the verifier
    with pytest.raises(SettingError, match="uncertainty_gate = -1"):
        ResolutionConfig(uncertainty_gate=-1)


def test_a_supervised_intervention_needs_someone_to_supervise() -> None:
    assert ResolutionConfig().intervention is InterventionMode.SUPERVISED  # the paper's
    with pytest.raises(SettingError, match="must be one of supervised, teleoperated"):
        ResolutionConfig(intervention="watch")  # type: ignore[arg-type]
    parts = SteeringParts(
        RecordingEnv(), ZeroPolicy(), FakeWorldModel(), ScriptedNarrator({}), OUTCOMES, None
    )
    with pytest.raises(ValueError, match="need the person who supervises"):
        make_steerer(
            SteeringConfig(method=Method.UPS),
            TASK,
            calibration=_calibration_with_qhat(0.6),
            parts=parts,
            backend=FakeQuestionBackend(),  # type: ignore[arg-type]
            score=FakeModeScore("none"),
        )
    # the base policy never intervenes: it needs no one
    make_steerer(SteeringConfig(method=Method.BASE), TASK, parts=parts)


class OffsetSeededPolicy:
    """A seeded fake whose chunk is its noise plus ``offset``: who drew a plan shows in it."""

    obs_horizon = 1
    action_horizon = 2
    noise_shape = (2, 1)

    def __init__(self, offset: float) -> None:
        self.offset = offset

    def sample(self, obs_history: np.ndarray, k: int, generator: np.random.Generator) -> np.ndarray:
        noise = generator.standard_normal((obs_history.shape[0] * k, *self.noise_shape))
        return self.sample_from_noise(np.repeat(obs_history, k, axis=0), noise).reshape(
            obs_history.shape[0], k, 2, 1
        )

    def sample_from_noise(self, obs_history: np.ndarray, noise: np.ndarray) -> np.ndarray:
        return np.asarray(noise) + self.offset


@dataclass
class ActionRecordingEnv(RecordingEnv):
    actions: list[np.ndarray] = field(default_factory=list)

    def execute(self, actions: np.ndarray) -> list[Observation]:
        self.actions.append(np.asarray(actions))
        return super().execute(actions)


def test_mixed_proposals_record_their_source_and_run_on_the_policy_that_drew_them() -> None:
    from ups.imagine.mixture import PolicyMix

    env = ActionRecordingEnv()
    script = {"grasp": ["grasp"] * K, "place": ["left"] * K}
    mix = PolicyMix((("combined", OffsetSeededPolicy(100.0)), ("base", OffsetSeededPolicy(0.0))))
    steerer = Steerer(
        env=env,
        policy=OffsetSeededPolicy(0.0),
        world_model=FakeWorldModel(),
        narrator=ScriptedNarrator(script),
        outcomes=OUTCOMES,
        verifier=None,
        method=Method.BASE,
        k=K,
        mix=mix,
    )
    result = steerer.run(SPEC, _user(), np.random.default_rng(3))
    executed = iter(env.actions)
    for phase in result.trace.phases:
        assert phase.sample_sources == ("combined", "combined", "base", "base")
        assert phase.executed_sample is not None
        ran = np.concatenate([next(executed) for _ in range(2)])  # 4 steps in chunks of 2
        from_combined = phase.sample_sources[phase.executed_sample] == "combined"
        assert bool(np.all(ran > 50)) is from_combined
    # the robot's own phases are kept for the gate, flag clear, executed action as both
    assert result.interventions == []
    assert [r.phase for r in result.autonomous] == ["grasp", "place"]
    for record, phase in zip(result.autonomous, result.trace.phases, strict=True):
        assert not record.flags.any() and record.observations.shape == (4, 1)
        assert not record.monitored  # executed unasked: nobody decided not to intervene
        np.testing.assert_array_equal(record.base_actions, np.asarray(phase.actions))
        np.testing.assert_array_equal(record.human_actions, record.base_actions)
