"""The square-nut steering environment's teleoperator on states the robot left it: a missed
grasp must still end in the intended placement."""

from __future__ import annotations

import numpy as np
import pytest

from ups.tasks.nut_square import expert
from ups.tasks.nut_square.env import NutSquareEnv
from ups.tasks.nut_square.outcomes import MODE_YAW, nut_held, nut_yaw
from ups.tasks.nut_square.steering import NutSquareSteeringEnv


def miss_the_grasp(env: NutSquareEnv, monkeypatch: pytest.MonkeyPatch) -> None:
    """Seed 17 (handle already to the right), grasped for "right" past the handle's end and
    lifted with a twist of the wrist: the fingers close on nothing, the nut stays on the table
    (a state like the one the shipped policy left in the demo's incapable execution)."""
    obs, _ = env.reset(seed=17)
    with monkeypatch.context() as patch:
        patch.setattr(expert, "GRASP_ALONG_HANDLE", 0.12)
        patch.setattr(expert, "GRASP_Z", 0.840)
        wrong = expert.ScriptedExpert("right")
        for _ in range(200):
            obs, *_ = env.step(wrong.act(obs))
            if wrong.stage == "lift":
                break
    for _ in range(12):
        obs, *_ = env.step(np.array([-0.08, 0.18, 0.39, 0.0, 0.0, 0.34, 1.0]))
    assert not nut_held(obs.low_dim)


def test_the_teleoperator_places_a_nut_the_grasp_missed_with_a_half_turn(
    env: NutSquareEnv, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Taking over the place phase re-grasps the nut with joint 7 near the middle of its range,
    and "left" needs a half turn: the short way (counter-clockwise) ran joint 7 into its limit
    and the teleoperator dropped the nut beside the peg once its step budget ran out."""
    miss_the_grasp(env, monkeypatch)
    steering = NutSquareSteeringEnv(env)
    turn = expert._wrap(MODE_YAW["left"] - float(nut_yaw(env.low_dim())))
    assert abs(turn) > 0.9 * np.pi
    teleop = steering.teleoperate("place", "left")
    steering.finish()
    assert teleop.completed
    assert steering.achieved("left")
