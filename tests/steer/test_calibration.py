"""Labelled calibration episodes: true sets, the executed option, the incapable category.

The environment, policy, world model and narrator are fakes with scripted narrations, so the
expected labels can be written down by hand from the annotator rule.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ups.imagine.protocols import ImaginedOutcome, Observation
from ups.steer.calibration import collect_labelled_episode
from ups.steer.environment import TeleoperatedPhase
from ups.steer.steerer import ExecutionSpec, Steerer, SteeringConfig
from ups.tasks.templates import task_phases
from ups.types import Category

TEXT = {o.key: o.text for t in task_phases("nut_square") for o in t.outcomes}
K = 4


class FakePolicy:
    obs_horizon = 1
    action_horizon = 2

    def sample(self, obs_history: np.ndarray, k: int, generator: np.random.Generator) -> np.ndarray:
        return np.zeros((obs_history.shape[0], k, 2, 1))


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
    """Says ``script[phase][i]`` of the i-th sample it is shown in that phase."""

    script: dict[str, list[str]]
    shown: dict[str, int] = field(default_factory=dict)

    def narrate(self, outcome: ImaginedOutcome, phase: str) -> str:
        i = self.shown.get(phase, 0)
        self.shown[phase] = i + 1
        return TEXT[self.script[phase][i % K]]


@dataclass
class RecordingEnv:
    task: str = "nut_square"
    phases: tuple[str, ...] = ("grasp", "place")
    executed: list[int] = field(default_factory=list)
    teleoperated: list[tuple[str, str]] = field(default_factory=list)

    def horizon(self, phase: str) -> int:
        return 4

    def reset(self, seed: int) -> Observation:
        return Observation(np.zeros(1))

    def execute(self, actions: np.ndarray) -> list[Observation]:
        self.executed.append(len(actions))
        return [Observation(np.zeros(1)) for _ in actions]

    def teleoperate(self, phase: str, intent: str) -> TeleoperatedPhase:
        self.teleoperated.append((phase, intent))
        return TeleoperatedPhase(
            np.zeros((3, 1)), [Observation(np.zeros(1))] * 3, Observation(np.zeros(1)), True
        )

    def finish(self) -> list[Observation]:
        return []

    def achieved(self, intent: str) -> bool:
        return False


def _collect(script: dict[str, list[str]], category: str, intents: tuple[str, ...], intent: str):  # type: ignore[no-untyped-def]
    env = RecordingEnv()
    steerer = Steerer(
        env=env,  # type: ignore[arg-type]
        policy=FakePolicy(),
        world_model=FakeWorldModel(),
        narrator=ScriptedNarrator(script),
        verifier=None,
        method="annotator",
        config=SteeringConfig(k=K),
    )
    spec = ExecutionSpec("calibration/000", "instruction", category, intent, seed=1)
    episode, _ = collect_labelled_episode(steerer, spec, intents, np.random.default_rng(0))
    return episode, env


def _texts(labels: frozenset[int], query) -> set[str]:  # type: ignore[no-untyped-def]
    return {query.options[i].text for i in labels}


def test_ambiguous_episode_labels_every_plausible_mode_and_executes_the_users() -> None:
    script = {
        "grasp": ["grasp", "grasp", "miss", "grasp"],
        "place": ["left", "right", "drop", "right"],
    }
    episode, env = _collect(script, "ambiguous", ("left", "right"), "right")
    grasp, place = episode.queries
    assert _texts(episode.true_sets[0], grasp) == {TEXT["grasp"]}
    assert _texts(episode.true_sets[1], place) == {TEXT["left"], TEXT["right"]}
    assert episode.category is Category.AMBIGUOUS
    # both phases had a correct option: it was executed, never the teleoperator
    assert env.executed == [4, 4] and env.teleoperated == []
    executed = episode.metadata["executed"]
    assert script["place"][int(executed[1].split()[1])] == "right"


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
