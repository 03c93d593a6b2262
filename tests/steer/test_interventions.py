"""Intervention records and the shadowed base actions the residual policy learns against."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ups.imagine.protocols import Observation
from ups.steer.interventions import InterventionRecord, shadow_base_actions


class FakeWindowPolicy:
    """Deterministic stand-in: action j of a chunk is ``[last obs value, first obs value, j]``,
    so each action says which window it was planned from."""

    obs_horizon = 2
    action_horizon = 3

    def __init__(self) -> None:
        self.calls = 0

    def sample(self, obs_history: np.ndarray, k: int, generator: np.random.Generator) -> np.ndarray:
        self.calls += 1
        batch = obs_history.shape[0]
        chunk = np.zeros((batch, k, self.action_horizon, 3))
        chunk[..., 0] = obs_history[:, -1, 0][:, None, None]
        chunk[..., 1] = obs_history[:, 0, 0][:, None, None]
        chunk[..., 2] = np.arange(self.action_horizon)
        return chunk


def _obs(value: float) -> Observation:
    return Observation(np.array([value]))


def test_base_actions_replan_every_action_horizon_from_real_observations() -> None:
    policy = FakeWindowPolicy()
    history = [_obs(0.0), _obs(1.0)]
    observed = [_obs(float(v)) for v in range(2, 9)]  # 7 steps under human control
    actions = shadow_base_actions(policy, history, observed, np.random.default_rng(0))
    # chunks start at steps 0, 3, 6 of the intervention, i.e. at observations 2, 5, 8,
    # each conditioned on (previous observation, that observation)
    expected = [
        [2, 1, 0],
        [2, 1, 1],
        [2, 1, 2],
        [5, 4, 0],
        [5, 4, 1],
        [5, 4, 2],
        [8, 7, 0],
    ]
    np.testing.assert_array_equal(actions, np.array(expected, dtype=float))
    assert policy.calls == 1  # one batched call for all chunks


class AdjustedWindowPolicy(FakeWindowPolicy):
    """FakeWindowPolicy's plan, each action's last entry replaced by the observation in front
    of it (a step-adjusted policy)."""

    def adjust(self, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return np.concatenate([actions[:, :2], observations[:, :1]], axis=1)


def test_a_step_adjusted_policy_is_shadowed_as_it_would_act_at_each_observation() -> None:
    observed = [_obs(v) for v in (2.0, 3.0, 4.0, 5.0)]
    actions = shadow_base_actions(
        AdjustedWindowPolicy(), [_obs(1.0)], observed, np.random.default_rng(0)
    )
    # planned from windows (1, 2) and (4, 5), each action adjusted at its own observation
    np.testing.assert_array_equal(actions, [[2, 1, 2], [2, 1, 3], [2, 1, 4], [5, 4, 5]])


def test_first_window_is_padded_with_the_earliest_observation() -> None:
    actions = shadow_base_actions(FakeWindowPolicy(), [], [_obs(4.0)], np.random.default_rng(0))
    np.testing.assert_array_equal(actions, [[4.0, 4.0, 0.0]])


def test_records_round_trip_and_count_flagged_steps(tmp_path: Path) -> None:
    record = InterventionRecord(
        execution_id="test/001",
        phase="place",
        observations=np.arange(12.0).reshape(4, 3),
        base_actions=np.ones((4, 2)),
        human_actions=np.zeros((4, 2)),
        flags=np.array([True, True, False, True]),
    )
    loaded = InterventionRecord.load(record.save(tmp_path / "r.npz"))
    assert (loaded.execution_id, loaded.phase, loaded.steps) == ("test/001", "place", 3)
    for name in ("observations", "base_actions", "human_actions", "flags"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(record, name))
    assert loaded.monitored
    unasked = replace(record, flags=np.zeros(4, bool), monitored=False)
    assert not InterventionRecord.load(unasked.save(tmp_path / "u.npz")).monitored
    # a record written before the field existed was learned from as monitored
    with np.load(tmp_path / "u.npz") as data:
        np.savez(tmp_path / "old.npz", **{k: data[k] for k in data.files if k != "monitored"})
    assert InterventionRecord.load(tmp_path / "old.npz").monitored


def test_arrays_of_different_lengths_are_refused() -> None:
    with pytest.raises(ValueError, match="disagree on length 4"):
        InterventionRecord(
            "x", "grasp", np.zeros((4, 3)), np.zeros((3, 2)), np.zeros((4, 2)), np.ones(4, bool)
        )
