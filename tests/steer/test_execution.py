"""Executing a chosen sample on the robot: closed loop on its noise, or its actions open loop."""

from __future__ import annotations

import numpy as np
import pytest

from ups.imagine.protocols import Observation
from ups.steer.execution import execute_plan


class FakeSeededPolicy:
    """Chunk ``a_j = last obs + noise_j`` (see tests/imagine/test_interleave.py)."""

    obs_horizon = 2
    action_horizon = 2
    noise_shape = (2, 1)

    def sample(self, obs_history: np.ndarray, k: int, generator: np.random.Generator) -> np.ndarray:
        raise AssertionError("execution must replay the noise, not draw new samples")

    def sample_from_noise(self, obs_history: np.ndarray, noise: np.ndarray) -> np.ndarray:
        return obs_history[:, -1, :][:, None, :] + noise


class FakeRobot:
    """x_{t+1} = x_t + a_t, starting at ``start``; ends the task after ``limit`` steps."""

    def __init__(self, start: float, limit: int = 100) -> None:
        self.x, self.limit, self.executed = start, limit, []

    def execute(self, actions: np.ndarray) -> list[Observation]:
        seen = []
        for action in actions:
            if len(self.executed) == self.limit:
                break
            self.executed.append(float(action[0]))
            self.x += float(action[0])
            seen.append(Observation(np.array([self.x])))
        return seen


HISTORY = [Observation(np.array([0.0])), Observation(np.array([5.0]))]
NOISES = np.array([[[1.0], [2.0]], [[3.0], [4.0]]])  # two chunks of two steps


def test_closed_loop_chunks_condition_on_the_real_observations() -> None:
    robot = FakeRobot(start=5.0)
    plan = execute_plan(robot, FakeSeededPolicy(), HISTORY, np.zeros((3, 1)), NOISES)  # type: ignore[arg-type]
    # chunk 0 from x = 5: actions 6, 7 -> x = 11, 18; chunk 1 from 18, cut to 1 step: 21 -> 39
    assert robot.executed == [6.0, 7.0, 21.0]
    np.testing.assert_array_equal(plan.actions[:, 0], [6.0, 7.0, 21.0])
    assert [o.low_dim[0] for o in plan.observations] == [11.0, 18.0, 39.0]


def test_closed_loop_execution_stops_when_the_task_ends() -> None:
    robot = FakeRobot(start=5.0, limit=1)
    plan = execute_plan(robot, FakeSeededPolicy(), HISTORY, np.zeros((4, 1)), NOISES)  # type: ignore[arg-type]
    assert robot.executed == [6.0] and len(plan.observations) == 1 and plan.actions.shape == (1, 1)


def test_without_noise_the_actions_run_open_loop() -> None:
    robot = FakeRobot(start=5.0, limit=2)
    actions = np.array([[1.0], [2.0], [3.0]])
    plan = execute_plan(robot, FakeSeededPolicy(), HISTORY, actions, None)  # type: ignore[arg-type]
    assert robot.executed == [1.0, 2.0]
    np.testing.assert_array_equal(plan.actions, actions[:2])


def test_noise_for_a_policy_that_cannot_use_it_is_refused() -> None:
    class Unseeded:
        obs_horizon, action_horizon = 2, 2

        def sample(
            self, obs_history: np.ndarray, k: int, generator: np.random.Generator
        ) -> np.ndarray:
            return np.zeros((obs_history.shape[0], k, 2, 1))

    with pytest.raises(ValueError, match="cannot sample from noise"):
        execute_plan(FakeRobot(0.0), Unseeded(), HISTORY, np.zeros((2, 1)), NOISES)  # type: ignore[arg-type]


class FakeAdjustedPolicy(FakeSeededPolicy):
    """FakeSeededPolicy's plan, each action taken as ``plan - x`` at the real ``x`` in front
    of it (a step-adjusted policy)."""

    def adjust(self, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return actions - observations[:, :1]


class SteppingRobot(FakeRobot):
    def step(self, action: np.ndarray) -> tuple[Observation, bool]:
        (observation,) = self.execute(action[None])
        return observation, len(self.executed) == self.limit


def test_a_step_adjusted_plan_is_adjusted_at_each_real_observation() -> None:
    robot = SteppingRobot(start=5.0)
    plan = execute_plan(robot, FakeAdjustedPolicy(), HISTORY, np.zeros((3, 1)), NOISES)  # type: ignore[arg-type]
    # chunk 0 from x = 5 plans (6, 7): 6 - 5 = 1 -> x = 6; 7 - 6 = 1 -> x = 7; chunk 1 from 7
    # plans 10: 10 - 7 = 3 -> x = 10 (adjusted at the chunk's start it would be 1, 2, 3)
    assert robot.executed == [1.0, 1.0, 3.0]
    np.testing.assert_array_equal(plan.actions[:, 0], [1.0, 1.0, 3.0])
    assert [o.low_dim[0] for o in plan.observations] == [6.0, 7.0, 10.0]
    stopped = SteppingRobot(start=5.0, limit=1)
    policy = FakeAdjustedPolicy()
    short = execute_plan(stopped, policy, HISTORY, np.zeros((3, 1)), NOISES)  # type: ignore[arg-type]
    assert stopped.executed == [1.0] and short.actions.shape == (1, 1)
