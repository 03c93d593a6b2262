"""Closed-loop and interleaved episodes on a one-dimensional toy environment.

The toy world is a point on a line: an action adds its first coordinate to the position, the
episode ends ("left") once the position passes 20. The fake world model is deliberately wrong
(it imagines each action doubled), so a policy that plans on imagination and a policy that acts
on real observations behave differently, and the expected actions can be computed by hand.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from ups.imagine.protocols import Observation
from ups.policies.action_noise import ActionNoise
from ups.policies.runner import (
    NoisedRunner,
    run_episode,
    run_interleaved_episode,
    summarise,
)

GOAL = 20.0


class FakeLineEnv:
    def __init__(self, max_steps: int = 50) -> None:
        self.position = 0.0
        self.steps = 0
        self.max_steps = max_steps

    def _obs(self) -> Observation:
        return Observation(np.array([self.position]), sim_state=np.array([self.position]))

    def _info(self) -> dict[str, Any]:
        return {"outcome": "left" if self.position > GOAL else "failure", "grasped": False}

    def reset(self, *, seed: int | None = None, options: Any = None) -> tuple[Observation, Any]:
        self.position = float(seed or 0) % 3
        self.steps = 0
        return self._obs(), self._info()

    def step(self, action: np.ndarray) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        self.position += float(action[0])
        self.steps += 1
        info = self._info()
        terminated = info["outcome"] != "failure"
        return self._obs(), float(terminated), terminated, self.steps >= self.max_steps, info


class FakeChunkPolicy:
    """Chunk of three actions, each (1 + last observed position / 10); records its inputs."""

    obs_horizon = 2
    action_horizon = 3

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []

    def sample(self, obs_history: np.ndarray, k: int, generator: np.random.Generator) -> np.ndarray:
        self.seen.append(np.array(obs_history))
        step = 1.0 + obs_history[:, -1, 0] / 10.0
        chunk = np.repeat(step[:, None], self.action_horizon, axis=1)
        return np.repeat(chunk[:, None, :, None], k, axis=1)


@dataclass(frozen=True)
class FakeLineState:
    position: np.ndarray

    @property
    def batch_size(self) -> int:
        return int(self.position.shape[0])


class DoublingWorldModel:
    """Imagines every action twice as large as it really is."""

    def start(self, obs_history: list[Observation], k: int) -> FakeLineState:
        return FakeLineState(np.full(k, obs_history[-1].low_dim[0]))

    def imagine(
        self, state: FakeLineState, actions: np.ndarray, generator: np.random.Generator
    ) -> tuple[FakeLineState, np.ndarray]:
        path = state.position[:, None] + np.cumsum(2.0 * actions[:, :, 0], axis=1)
        return FakeLineState(path[:, -1]), path[:, :, None]


def test_closed_loop_episode_acts_on_real_observations() -> None:
    policy = FakeChunkPolicy()
    episode = run_episode(FakeLineEnv(), policy, seed=0, generator=np.random.default_rng(0))
    # By hand: from 0 the chunks step by 1.0, 1.3, 1.69, ... until the position passes 20.
    position, expected = 0.0, []
    while position <= GOAL:
        step = 1.0 + position / 10.0
        for _ in range(3):
            expected.append(step)
            position += step
            if position > GOAL:
                break
    np.testing.assert_allclose(episode.actions[:-1, 0], expected)
    assert episode.outcome == "left" and episode.steps == len(expected)
    # the first history repeats the reset observation (the padding used in training)
    np.testing.assert_array_equal(policy.seen[0][0, :, 0], [0.0, 0.0])
    # one more observation than actions: the final row carries the outcome
    assert episode.observations[-1, 0] > GOAL and not np.any(episode.actions[-1])


def test_interleaved_episode_executes_plans_made_on_imagined_observations() -> None:
    policy = FakeChunkPolicy()
    episode = run_interleaved_episode(
        FakeLineEnv(), policy, DoublingWorldModel(), 0, np.random.default_rng(0), horizons=[5, 4]
    )
    # Phase 1 (5 steps) from 0: chunk of 1.0 imagined as 2.0 each -> imagined position 6, so the
    # second chunk steps 1.6 (cut to 2 actions). Real position after phase 1: 3 + 3.2 = 6.2.
    # Phase 2 (4 steps) plans from the real 6.2: 1.62 x3, imagined 6.2 + 9.72 = 15.92, then
    # 2.592 x1. The episode ends after 9 steps at 6.2 + 4.86 + 2.592 = 13.652: not at the goal.
    np.testing.assert_allclose(
        episode.actions[:-1, 0], [1.0, 1.0, 1.0, 1.6, 1.6, 1.62, 1.62, 1.62, 2.592]
    )
    np.testing.assert_allclose(episode.observations[-1, 0], 13.652)
    assert episode.info["phase_starts"] == [0, 5] and episode.outcome == "failure"
    # the policy saw the imagined 6.0 inside phase 1 and the real 6.2 at the start of phase 2
    assert [float(h[0, -1, 0]) for h in policy.seen] == pytest.approx([0.0, 6.0, 6.2, 15.92])


def test_interleaved_episode_stops_at_the_end_of_the_episode() -> None:
    episode = run_interleaved_episode(
        FakeLineEnv(max_steps=4),
        FakeChunkPolicy(),
        DoublingWorldModel(),
        0,
        np.random.default_rng(0),
        horizons=[5, 4],
    )
    assert episode.steps == 4 and episode.info["phase_starts"] == [0]
    with pytest.raises(ValueError, match="horizons"):
        run_interleaved_episode(
            FakeLineEnv(), FakeChunkPolicy(), DoublingWorldModel(), 0, np.random.default_rng(0), []
        )


def test_rates_of_no_episode_are_an_error_not_a_success() -> None:
    # zero episodes once reported "success: 100.0%"
    empty = summarise([])
    with pytest.raises(ValueError, match="no episodes were run"):
        empty.success_rate  # noqa: B018
    summary = summarise([{"outcome": "left"}, {"outcome": "failure"}, {"outcome": "left"}])
    assert summary.success_rate == pytest.approx(2 / 3)
    assert summary.share_of_successes("left") == 1.0 and summary.rate("right") == 0.0
    assert np.isnan(summarise([{"outcome": "failure"}]).share_of_successes("left"))


class FakeAdjustedPolicy(FakeChunkPolicy):
    """FakeChunkPolicy's plan, each action taken as ``plan + position / 10`` at the position
    in front of it (a step-adjusted policy)."""

    def adjust(self, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return actions + observations[:, :1] / 10.0


def test_a_step_adjusted_policy_is_adjusted_at_each_real_observation() -> None:
    episode = run_episode(FakeLineEnv(), FakeAdjustedPolicy(), 0, np.random.default_rng(0))
    # plan (1, 1, 1) from 0: 1 -> x = 1; 1 + 0.1 -> x = 2.1; 1 + 0.21 -> x = 3.31; the next
    # chunk plans 1.331 from 3.31 and takes 1.331 + 0.331
    np.testing.assert_allclose(episode.actions[:4, 0], [1.0, 1.1, 1.21, 1.662])


def test_noised_actions_are_the_plan_plus_the_generators_draws_in_order() -> None:
    # FakeChunkPolicy draws nothing from the generator, so the noise is the generator's
    # normal draws in step order; the episode is replayed by hand with a twin generator.
    noise = ActionNoise(0.5, low=-10.0, high=10.0)
    episode = run_episode(FakeLineEnv(), FakeChunkPolicy(), 0, np.random.default_rng(7), noise)
    twin = np.random.default_rng(7)
    position, expected = 0.0, []
    while position <= GOAL:
        step = 1.0 + position / 10.0
        for _ in range(3):
            expected.append(step + twin.normal(0.0, 0.5))
            position += expected[-1]
            if position > GOAL:
                break
    # the recorded action is the perturbed one, the one that moved the world
    np.testing.assert_allclose(episode.actions[:-1, 0], expected)
    np.testing.assert_allclose(episode.observations[-1, 0], sum(expected))


def test_noised_actions_stay_within_the_bounds_and_no_noise_is_the_plain_episode() -> None:
    clipped = run_episode(
        FakeLineEnv(max_steps=30), FakeChunkPolicy(), 0, np.random.default_rng(1), ActionNoise(5.0)
    )
    assert clipped.actions.min() >= -1.0 and clipped.actions.max() <= 1.0
    assert {-1.0, 1.0} <= set(clipped.actions[:-1, 0].tolist())  # std 5: both bounds are hit
    plain = run_episode(FakeLineEnv(), FakeChunkPolicy(), 0, np.random.default_rng(1))
    silent = NoisedRunner(FakeChunkPolicy(), ActionNoise(0.0, low=-10.0, high=10.0))(
        FakeLineEnv(), 0, np.random.default_rng(1)
    )
    np.testing.assert_array_equal(silent.actions, plain.actions)
