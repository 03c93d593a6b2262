"""Look-ahead: the sample of an option chosen by what its imagined future leaves possible.

The fakes make each sample's future readable by hand: a sample keeps its own position for
ever, and the narrator says where it is, so which future each sample has, and so which one a
judge must prefer, is written down before the code runs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial

import numpy as np
import pytest

from steer.fakes import RecordingEnv, ZeroPolicy
from ups import tasks
from ups.config import SettingError
from ups.imagine.interleave import continue_samples, propose
from ups.imagine.mixture import PolicyMix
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
from ups.steer.factory import SteeringParts, make_steerer
from ups.steer.lookahead import LookAhead, LookAheadValue, annotator_judge, look_ahead
from ups.steer.steerer import ExecutionSpec, Steerer
from ups.types import Category, Episode, Query, ScoredEpisode
from ups.users import SimulatedUser
from ups.verify.conversation import Usage
from ups.verify.errors import NoChoiceProbabilityError
from ups.verify.scores import ScoreResult

OUTCOMES = tasks.get("nut_square").outcomes


@dataclass(frozen=True)
class Positions:
    position: np.ndarray

    @property
    def batch_size(self) -> int:
        return int(self.position.shape[0])

    def select(self, samples: Sequence[int]) -> Positions:
        return Positions(self.position[list(samples)])


class StandingWorld:
    """Sample k starts at position k and stays there."""

    def start(self, obs_history: list[Observation], k: int) -> Positions:
        return Positions(np.arange(k, dtype=float))

    def imagine(
        self, state: Positions, actions: np.ndarray, generator: np.random.Generator
    ) -> tuple[Positions, np.ndarray]:
        return state, np.repeat(state.position[:, None, None], actions.shape[1], axis=1)


class SideNarrator:
    """Grasps always succeed; a placement ends left at an even position, right at an odd one
    below 4, and is a drop from 4 on."""

    def narrate(self, outcome: ImaginedOutcome, phase: str) -> Narration:
        if phase == "grasp":
            key = "grasp"
        else:
            position = int(outcome.observations[-1, 0])
            key = "drop" if position >= 4 else ("left" if position % 2 == 0 else "right")
        return Narration(OUTCOMES.phase(phase).outcome(key).text, key)


def by_outcome(probs: dict[str, float]) -> object:
    """A judge giving each option the probability of its outcome (``"none"``: the rest)."""

    def judge(query: Query, usage: Usage) -> list[float]:
        usage.add(Usage(calls=1))
        values = [probs.get(o.outcome or "", 0.0) for o in query.options[:-1]]
        return [*values, 1.0 - sum(values)]

    return judge


def _look(judge: object, samples: Sequence[int], continuations: int = 2) -> LookAhead:
    rng = np.random.default_rng(0)
    history = [Observation(np.zeros(1))]
    grasps = propose(ZeroPolicy(), StandingWorld(), history, k=6, horizon=4, generator=rng)
    return look_ahead(
        partial(continue_samples, ZeroPolicy(), StandingWorld(), grasps),
        SideNarrator(),
        samples,
        phase="place",
        horizon=4,
        instruction="put the handle on the right",
        continuations=continuations,
        judge=judge,  # type: ignore[arg-type]
        rng=rng,
    )


def test_the_sample_whose_futures_the_judge_likes_best_runs() -> None:
    chosen = _look(by_outcome({"left": 0.2, "right": 0.7, "drop": 0.05}), [0, 1, 2, 3, 4, 5])
    # positions 0..5 -> left, right, left, right, drop, drop (both futures of each alike)
    sides = ("left", "right", "left", "right", "drop", "drop")
    assert chosen.outcomes == tuple((side, side) for side in sides)
    assert chosen.values == pytest.approx((0.2, 0.7, 0.2, 0.7, 0.05, 0.05))
    assert chosen.chosen in (1, 3)  # the two right-handed samples tie; either may run
    assert chosen.phase == "place" and chosen.usage.calls == 1 and chosen.error == ""
    assert LookAhead.from_dict(chosen.to_dict()) == chosen


def test_only_the_options_samples_are_candidates_and_ties_are_drawn_among_the_best() -> None:
    judge = by_outcome({"left": 0.5, "right": 0.5})
    assert _look(judge, [0, 1, 4]).chosen in (0, 1)
    chosen = _look(judge, [4, 5])  # both drops: all equal, and still one of them
    assert chosen.values == pytest.approx((0.0, 0.0)) and chosen.chosen in (4, 5)


@dataclass
class ScriptedPlacements:
    """Narrates placements in the order they are shown, from a script."""

    script: list[str]

    def narrate(self, outcome: ImaginedOutcome, phase: str) -> Narration:
        key = self.script.pop(0) if phase == "place" else "grasp"
        return Narration(OUTCOMES.phase(phase).outcome(key).text, key)


@pytest.mark.parametrize(
    ("value", "worth", "chosen"),
    [(LookAheadValue.REACH, (0.9, 0.6), 0), (LookAheadValue.MEAN, (0.45, 0.6), 1)],
)
def test_reaching_both_sides_beats_one_side_twice_only_by_reach(
    value: LookAheadValue, worth: tuple[float, float], chosen: int
) -> None:
    rng = np.random.default_rng(0)
    grasps = propose(ZeroPolicy(), StandingWorld(), [Observation(np.zeros(1))], 2, 4, rng)
    looked = look_ahead(
        partial(continue_samples, ZeroPolicy(), StandingWorld(), grasps),
        ScriptedPlacements(["left", "right", "right", "right"]),  # sample 0, 0, 1, 1
        [0, 1],
        phase="place",
        horizon=4,
        instruction="place the nut",
        continuations=2,
        judge=by_outcome({"left": 0.3, "right": 0.6}),  # type: ignore[arg-type]
        rng=rng,
        value=value,
    )
    assert looked.outcomes == (("left", "right"), ("right", "right"))
    assert looked.values == pytest.approx(worth) and looked.chosen == chosen


def test_the_annotator_prefers_a_future_achieving_the_users_intent() -> None:
    chosen = _look(annotator_judge(OUTCOMES, "place", "left"), [1, 4, 2])
    assert chosen.values == (0.0, 0.0, 1.0) and chosen.chosen == 2


def test_a_judge_without_probabilities_leaves_the_choice_to_chance_and_says_why() -> None:
    def judge(query: Query, usage: Usage) -> list[float]:
        raise NoChoiceProbabilityError("no letter had a probability")

    chosen = _look(judge, [0, 1])
    assert chosen.values == () and chosen.chosen in (0, 1)
    assert "no letter" in chosen.error


def test_at_least_one_future_per_sample() -> None:
    with pytest.raises(ValueError, match="continuations must be at least 1"):
        _look(by_outcome({}), [0, 1], continuations=0)


# ---------------------------------------------------------------------- in the steering loop
@dataclass
class FirstOptionScore:
    """A scripted verifier: all mass on option A, whatever it is."""

    name: str = "first"

    def score(self, query: Query) -> ScoreResult:
        probs = [0.0] * query.n_options
        probs[0] = 1.0
        return ScoreResult(tuple(probs), Usage(1, 5, 1))


def _steerer(method: Method, lookahead: int) -> Steerer:
    parts = SteeringParts(
        RecordingEnv(), ZeroPolicy(), StandingWorld(), SideNarrator(), OUTCOMES, None
    )
    config = SteeringConfig(
        method=method,
        proposer=ProposerConfig(k=4, lookahead=lookahead),
        resolution=ResolutionConfig(
            clarify=ClarifyMode.NEVER, intervention=InterventionMode.TELEOPERATED
        ),
        calibration=CalibrationConfig(epsilon=0.5),
    )
    query = Query.from_narrations("instr", ["x"], outcomes=["grasp"], phase="grasp")
    episode = Episode((query,), (frozenset({0}),), Category.STRAIGHTFORWARD, episode_id="c")
    return make_steerer(
        config,
        tasks.get("nut_square"),
        calibration=[ScoredEpisode(episode, ((0.4, 0.6),))],
        parts=parts,
        score=FirstOptionScore() if method is Method.UPS else None,
    )


def test_the_calibration_annotator_executes_the_grasp_that_leaves_the_users_side_open() -> None:
    spec = ExecutionSpec("calibration/000", "handle right", "straightforward", "right", seed=1)
    for seed in range(5):
        episode, _ = _steerer(Method.BASE, 2).collect(spec, ("right",), np.random.default_rng(seed))
        # grasp samples 1 and 3 stay at odd positions, where the placement goes right
        assert episode.metadata["executed"][0] in ("sample 1", "sample 3")


def test_ups_runs_the_sample_of_its_option_whose_future_the_verifier_prefers() -> None:
    spec = ExecutionSpec("test/000", "handle right", "straightforward", "right", seed=1)
    user = SimulatedUser(OUTCOMES, "right", np.random.default_rng(0))
    trace = _steerer(Method.UPS, 2).run(spec, user, np.random.default_rng(3)).trace
    grasp, place = trace.phases
    chosen = grasp.lookahead
    assert chosen is not None and grasp.executed_sample == chosen.chosen
    # the verifier put everything on one outcome: exactly the samples whose futures have it
    # are worth 1, and the executed one is among them
    liked = chosen.outcomes[chosen.samples.index(chosen.chosen)]
    assert chosen.values == tuple(float(o == liked) for o in chosen.outcomes)
    assert place.lookahead is None  # nothing after the last phase to look into
    off = _steerer(Method.UPS, 0).run(spec, user, np.random.default_rng(3)).trace
    assert off.phases[0].lookahead is None


def test_after_learning_the_annotator_looks_ahead_through_both_halves_of_the_mix() -> None:
    """With a mix each half is imagined in its own batch (StandingWorld starts both halves at
    positions 0, 1), so samples 1 and 3 are the ones left at an odd position, where the
    placement goes right, and each is imagined on from its own half's state."""
    steerer = _steerer(Method.BASE, 2)
    steerer.mix = PolicyMix((("combined", ZeroPolicy()), ("base", ZeroPolicy())))
    spec = ExecutionSpec("calibration/000", "handle right", "straightforward", "right", seed=1)
    for seed in range(5):
        episode, proposals = steerer.collect(spec, ("right",), np.random.default_rng(seed))
        assert proposals[0].plans.sources == ("combined", "combined", "base", "base")
        assert episode.metadata["executed"][0] in ("sample 1", "sample 3")


def test_a_negative_number_of_futures_is_refused_by_name() -> None:
    with pytest.raises(SettingError, match="lookahead = -1: must be at least 0"):
        ProposerConfig(lookahead=-1)


@dataclass(frozen=True)
class Unselectable:
    batch_size: int


class ForgetfulWorld(StandingWorld):
    """A world model whose state cannot pick samples out."""

    def start(self, obs_history: list[Observation], k: int) -> Unselectable:  # type: ignore[override]
        return Unselectable(k)

    def imagine(  # type: ignore[override]
        self, state: Unselectable, actions: np.ndarray, generator: np.random.Generator
    ) -> tuple[Unselectable, np.ndarray]:
        return state, np.zeros((*actions.shape[:2], 1))


def test_a_world_model_that_cannot_select_samples_gets_a_random_sample_and_a_warning() -> None:
    steerer = _steerer(Method.BASE, 2)
    steerer.world_model = ForgetfulWorld()
    spec = ExecutionSpec("calibration/000", "handle left", "straightforward", "left", seed=1)
    with pytest.warns(UserWarning, match=r"state \(Unselectable\) cannot select samples"):
        episode, _ = steerer.collect(spec, ("left",), np.random.default_rng(0))
    assert episode.metadata["executed"][0].startswith("sample ")
