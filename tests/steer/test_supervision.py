"""The supervised-execution loop against traces worked out by hand on a point moving on a line.

The fake policy's actions say where they came from: entry 0 is the move (the sample's noise
value, or 1 for a freshly drawn chunk), entry 1 the position the chunk was planned from,
entry 2 the step's index inside its chunk. So every row of a trace shows whether the robot
followed the given sample, when it re-planned and from which state.
"""

from __future__ import annotations

import numpy as np
import pytest

from ups.imagine.protocols import Observation
from ups.steer.supervision import HumanGate, run_supervised

HUMAN = [2.0, -1.0, -1.0]


class LineEnv:
    """A point on a line moved by the action's first entry; done once it reaches ``goal``."""

    def __init__(self, goal: float = 100.0) -> None:
        self.goal = goal
        self.x = 0.0

    def step(self, action: np.ndarray) -> tuple[Observation, bool]:
        self.x += float(action[0])
        return Observation(np.array([self.x])), self.x >= self.goal


class FakeSeededPolicy:
    """Chunks of 2 actions; from noise ``n``: ``[n, x, i]``, drawn fresh: ``[1, x, i]``."""

    obs_horizon = 1
    action_horizon = 2
    noise_shape = (1,)

    def _chunk(self, window: np.ndarray, move: np.ndarray) -> np.ndarray:
        chunk = np.zeros((window.shape[0], self.action_horizon, 3))
        chunk[..., 0] = move[:, None]
        chunk[..., 1] = window[:, -1, 0][:, None]
        chunk[..., 2] = np.arange(self.action_horizon)
        return chunk

    def sample_from_noise(self, window: np.ndarray, noise: np.ndarray) -> np.ndarray:
        return self._chunk(window, noise[:, 0])

    def sample(self, window: np.ndarray, k: int, generator: np.random.Generator) -> np.ndarray:
        chunk = self._chunk(window, np.ones(window.shape[0]))
        return np.repeat(chunk[:, None], k, axis=1)


class PlainPolicy(FakeSeededPolicy):
    """The same policy without the noise interface (its plans can only be replayed open loop)."""

    sample_from_noise = None  # type: ignore[assignment]


class BandMonitor:
    """Deviation while the point is in ``[low, high)``; resolved once it reaches ``back``."""

    def __init__(self, low: float = 0.9, high: float = 2.0, back: float = 3.0) -> None:
        self.low, self.high, self.back = low, high, back
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def deviates(self, observation: Observation) -> bool:
        return bool(self.low <= observation.low_dim[0] < self.high)

    def resolved(self, observation: Observation) -> bool:
        return bool(observation.low_dim[0] >= self.back)


class FakeExpert:
    def __init__(self) -> None:
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def act(self, observation: Observation) -> np.ndarray:
        return np.array(HUMAN)


START = [Observation(np.array([0.0]))]
NOISES = np.full((3, 1), 0.5)


def _run(
    steps: int,
    *,
    monitor: BandMonitor | None = None,
    policy: FakeSeededPolicy | None = None,
    noises: np.ndarray | None = NOISES,
    plan: np.ndarray | None = None,
    env: LineEnv | None = None,
):  # type: ignore[no-untyped-def]
    expert = FakeExpert()
    run = run_supervised(
        env or LineEnv(),
        policy or FakeSeededPolicy(),
        HumanGate(monitor or BandMonitor()),
        expert,
        START,
        steps=steps,
        generator=np.random.default_rng(0),
        noises=noises,
        plan=plan,
    )
    return run, expert


def test_the_robot_follows_its_sample_until_the_person_steps_in_then_replans() -> None:
    run, expert = _run(6)
    # x: 0 -> .5 -> 1 (deviates: taken over) -> 3 (resolved: handed back) -> 4 -> 5 -> 6
    np.testing.assert_array_equal(run.flags, [False, False, True, False, False, False])
    np.testing.assert_allclose(
        run.base_actions,
        [
            [0.5, 0.0, 0],  # the sample's chunk 0, from its noise
            [0.5, 0.0, 1],
            [1.0, 1.0, 0],  # taken over: a fresh chunk shadowed from the takeover state
            [1.0, 3.0, 0],  # handed back: re-planned from the state the person left
            [1.0, 3.0, 1],
            [1.0, 5.0, 0],  # the sample is not resumed: fresh chunks from here on
        ],
    )
    executed = run.base_actions.copy()
    executed[2] = HUMAN
    np.testing.assert_allclose(run.executed, executed)
    assert [o.low_dim[0] for o in run.observations] == [0.0, 0.5, 1.0, 3.0, 4.0, 5.0]
    assert [o.low_dim[0] for o in run.after] == [0.5, 1.0, 3.0, 4.0, 5.0, 6.0]
    assert run.takeovers == 1 and expert.resets == 1 and not run.done


def test_a_sample_that_needs_no_correction_runs_as_planned() -> None:
    run, expert = _run(6, monitor=BandMonitor(low=50.0, high=60.0))
    assert not run.flags.any() and run.takeovers == 0 and expert.resets == 0
    # three chunks of the sample's noise, each planned from where the point then was
    np.testing.assert_allclose(
        run.executed[:, :2], [[0.5, 0], [0.5, 0], [0.5, 1], [0.5, 1], [0.5, 2], [0.5, 2]]
    )


def test_without_noise_the_plan_is_replayed_open_loop_until_a_takeover() -> None:
    plan = np.array([[0.5, 9.0, 9.0]] * 6)
    run, _ = _run(5, policy=PlainPolicy(), noises=None, plan=plan)
    np.testing.assert_allclose(run.base_actions[:2], plan[:2])
    np.testing.assert_array_equal(run.flags, [False, False, True, False, False])
    np.testing.assert_allclose(run.base_actions[3], [1.0, 3.0, 0])


def test_noises_for_a_policy_without_the_noise_interface_are_refused() -> None:
    with pytest.raises(ValueError, match="cannot sample from noise"):
        _run(3, policy=PlainPolicy())


def test_the_run_stops_when_the_task_is_over() -> None:
    run, _ = _run(10, env=LineEnv(goal=4.0))
    # 0 -> .5 -> 1 -> 3 (person) -> 4: done
    assert run.done and len(run.flags) == 4 and run.after[-1].low_dim[0] == 4.0


def test_a_bad_budget_is_refused() -> None:
    with pytest.raises(ValueError, match="steps must be positive"):
        _run(0)


class PositionAdjustedPolicy(FakeSeededPolicy):
    """FakeSeededPolicy's plan, each action's second entry replaced by the ``x`` in front of
    it (a step-adjusted policy)."""

    def adjust(self, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
        adjusted = np.array(actions)
        adjusted[:, 1] = observations[:, 0]
        return adjusted


def test_a_step_adjusted_policy_is_adjusted_at_each_real_observation() -> None:
    run, _ = _run(6, monitor=BandMonitor(low=50.0, high=60.0), policy=PositionAdjustedPolicy())
    # every step sees the x it is taken at, not the x its chunk was planned from (0, 0, 1, ...)
    np.testing.assert_allclose(run.executed[:, 1], [0.0, 0.5, 1.0, 1.5, 2.0, 2.5])
    np.testing.assert_allclose(run.base_actions, run.executed)
