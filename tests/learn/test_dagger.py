"""The DAgger collection loop and its two triggers, against hand-computed traces and values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ups.imagine.protocols import Observation
from ups.learn.dagger import (
    EnsembleGate,
    calibrate_threshold,
    chunk_start_histories,
    collect_trajectory,
    ensemble_disagreement,
)
from ups.steer.supervision import HumanGate


class FakeLineEnv:
    """A point on a line: the action's first entry moves it; done once it reaches ``goal``."""

    def __init__(self, goal: float) -> None:
        self.goal = goal
        self.x = 0.0

    def reset(self, seed: int) -> Observation:
        self.x = 0.0
        return Observation(np.array([self.x]))

    def step(self, action: np.ndarray) -> tuple[Observation, bool]:
        self.x += float(action[0])
        return Observation(np.array([self.x])), self.x >= self.goal

    def achieved(self, intent: str) -> bool:
        return intent == "reach" and self.x >= self.goal


class FakeChunkPolicy:
    """Chunks of 3 actions ``[1, last observed x, index in chunk]``: each base action says
    which window it was planned from and how far into its chunk it is."""

    obs_horizon = 2
    action_horizon = 3

    def sample(self, obs_history: np.ndarray, k: int, generator: np.random.Generator) -> np.ndarray:
        chunk = np.zeros((obs_history.shape[0], k, self.action_horizon, 3))
        chunk[..., 0] = 1.0
        chunk[..., 1] = obs_history[:, -1, 0][:, None, None]
        chunk[..., 2] = np.arange(self.action_horizon)
        return chunk


class FakeExpert:
    HUMAN_ACTION = np.array([2.0, -1.0, -1.0])

    def __init__(self) -> None:
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def act(self, observation: Observation) -> np.ndarray:
        return self.HUMAN_ACTION.copy()


class FakeMonitor:
    """Deviation while 2 <= x < 6, resolved from x >= 6; logs which question it was asked."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, float]] = []
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def deviates(self, observation: Observation) -> bool:
        x = float(observation.low_dim[0])
        self.calls.append(("deviates", x))
        return 2.0 <= x < 6.0

    def resolved(self, observation: Observation) -> bool:
        x = float(observation.low_dim[0])
        self.calls.append(("resolved", x))
        return x >= 6.0


def test_collection_loop_flags_executes_and_shadows_as_traced_by_hand() -> None:
    env, monitor, expert = FakeLineEnv(goal=10.0), FakeMonitor(), FakeExpert()
    record, summary = collect_trajectory(
        env,
        FakeChunkPolicy(),
        HumanGate(monitor),
        expert,
        seed=7,
        intent="reach",
        generator=np.random.default_rng(0),
        max_steps=50,
    )
    # x: 0 -> 1 -> 2 (deviates: the human takes over mid-chunk; the shadow re-plans from x=2)
    # -> 4 -> 6 (resolved: the robot re-plans from x=6, not finishing the shadowed chunk)
    # -> 7 -> 8 -> 9 (chunk used up: re-plan from x=9) -> 10 (done).
    np.testing.assert_array_equal(record.observations[:, 0], [0, 1, 2, 4, 6, 7, 8, 9])
    np.testing.assert_array_equal(record.flags, [0, 0, 1, 1, 0, 0, 0, 0])
    base = [[1, 0, 0], [1, 0, 1], [1, 2, 0], [1, 2, 1], [1, 6, 0], [1, 6, 1], [1, 6, 2], [1, 9, 0]]
    np.testing.assert_array_equal(record.base_actions, base)
    executed = [*base[:2], [2, -1, -1], [2, -1, -1], *base[4:]]
    np.testing.assert_array_equal(record.human_actions, executed)
    assert monitor.calls == [
        ("deviates", 0.0),
        ("deviates", 1.0),
        ("deviates", 2.0),
        ("resolved", 4.0),
        ("resolved", 6.0),
        ("deviates", 7.0),
        ("deviates", 8.0),
        ("deviates", 9.0),
    ]
    assert (monitor.resets, expert.resets) == (1, 1)
    assert (summary.seed, summary.steps, summary.intervention_steps) == (7, 8, 2)
    assert summary.interventions == 1 and summary.success
    assert record.execution_id == "seed-7"


def test_the_loop_stops_at_its_time_limit() -> None:
    record, summary = collect_trajectory(
        FakeLineEnv(goal=1e9),
        FakeChunkPolicy(),
        HumanGate(FakeMonitor()),
        FakeExpert(),
        seed=0,
        intent="reach",
        generator=np.random.default_rng(0),
        max_steps=5,
    )
    assert summary.steps == len(record.flags) == 5 and not summary.success


class FakeMember:
    """Plans ``noise + weight * x`` (x: the latest observation's first entry), for the first
    ``action_horizon`` rows of the noise. Members differ by ``weight`` only, so with shared
    noise their spread is ``|x|`` times the spread of the weights, whatever the noise."""

    obs_horizon = 2
    action_horizon = 2
    noise_shape = (4, 3)

    def __init__(self, weight: float) -> None:
        self.weight = weight

    def sample_from_noise(self, obs_history: np.ndarray, noise: np.ndarray) -> np.ndarray:
        x = obs_history[:, -1, 0][:, None, None]
        return noise[:, : self.action_horizon] + self.weight * x


def _histories(values: list[float]) -> np.ndarray:
    return np.array([[[v], [v]] for v in values])


def test_disagreement_is_the_mean_across_entries_of_the_std_across_members() -> None:
    members = [FakeMember(w) for w in (1.0, 2.0, 3.0)]
    noise = np.random.default_rng(3).standard_normal((2, 4, 3))
    # std of (x, 2x, 3x) (ddof 0) = |x| * sqrt(2/3), the same for every entry of the chunk
    value = ensemble_disagreement(members, _histories([1.0, -3.0]), noise)
    np.testing.assert_allclose(value, [math.sqrt(2 / 3), 3 * math.sqrt(2 / 3)])


def test_disagreement_needs_two_members() -> None:
    with pytest.raises(ValueError, match="at least 2"):
        ensemble_disagreement([FakeMember(1.0)], _histories([1.0]), np.zeros((1, 4, 3)))


def _unit_spread_members() -> list[FakeMember]:
    """Weights -s, 0, s with s = sqrt(3/2): their std is exactly 1, so disagreement = |x|."""
    s = math.sqrt(1.5)
    return [FakeMember(w) for w in (-s, 0.0, s)]


@pytest.mark.parametrize(
    ("alpha", "expected"),
    [
        (0.1, 18.0),  # k = ceil(20 * 0.90) = 18: the 18th smallest of 1..19
        (0.05, 19.0),  # k = ceil(20 * 0.95) = 19
        (0.04, math.inf),  # k = ceil(20 * 0.96) = 20 > 19 windows: cannot certify
    ],
)
def test_threshold_is_the_conformal_quantile_of_demo_disagreements(
    alpha: float, expected: float
) -> None:
    values = [float(v) for v in np.random.default_rng(1).permutation(np.arange(1, 20))]
    threshold, scores = calibrate_threshold(
        _unit_spread_members(),
        _histories(values),
        np.random.default_rng(0),
        alpha=alpha,
        batch_size=4,
    )
    np.testing.assert_allclose(scores, values)
    assert threshold == pytest.approx(expected)


def test_chunk_start_histories_pad_with_the_first_observation() -> None:
    trajectory = np.arange(6.0)[:, None]  # observations 0..5
    windows = chunk_start_histories([trajectory, np.array([[10.0]])], obs_horizon=2, every=4)
    np.testing.assert_array_equal(windows[..., 0], [[0, 0], [3, 4], [10, 10]])


def test_ensemble_gate_checks_once_per_chunk_and_holds_its_decision() -> None:
    gate = EnsembleGate(_unit_spread_members(), threshold=2.5, check_every=2)
    gate.reset(np.random.default_rng(0))
    xs = [1.0, 9.0, 3.0, 1.0, 1.0, 4.0]
    decisions = []
    history: list[Observation] = []
    for x in xs:
        history.append(Observation(np.array([x])))
        decisions.append(gate.human_in_control(history, human=bool(decisions and decisions[-1])))
    # checks at steps 0, 2, 4 see x = 1, 3, 1: only the middle one exceeds 2.5
    assert decisions == [False, False, True, True, False, False]
    assert gate.last_disagreement == pytest.approx(1.0)
