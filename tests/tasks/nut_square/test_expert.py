from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from ups.imagine.protocols import Observation
from ups.tasks.nut_square.env import NutSquareEnv
from ups.tasks.nut_square.expert import ScriptedExpert, complete_phase
from ups.tasks.nut_square.layout import obs_field
from ups.tasks.nut_square.outcomes import (
    MODES,
    Mode,
    first_grasp_boundary,
    grasp_phase_done,
    nut_yaw,
    place_outcome,
)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("seed", [0, 1])
def test_expert_places_the_nut_in_its_mode(
    expert_rollouts: dict[tuple[Mode, int], Any], mode: Mode, seed: int
) -> None:
    rollout = expert_rollouts[(mode, seed)]
    final = rollout.observations[-1].low_dim
    assert place_outcome(final) == mode
    assert rollout.final_info["outcome"] == mode and rollout.final_info["robosuite_success"]
    # The handle points within 30 deg of the mode's side (+-90 deg).
    target = np.pi / 2 if mode == "right" else -np.pi / 2
    assert abs(np.angle(np.exp(1j * (nut_yaw(final) - target)))) < np.radians(30)
    # The stages run in order, and the grasp phase ends where the boundary criterion says.
    boundary = first_grasp_boundary(rollout.low_dim)
    assert boundary is not None
    assert rollout.stages.index("carry") == boundary
    assert rollout.stages[-1] == "done" and "release" in rollout.stages


def test_expert_needs_the_simulator_state() -> None:
    with pytest.raises(ValueError, match="sim_state"):
        ScriptedExpert("left").act(Observation(low_dim=np.zeros(28)))
    with pytest.raises(ValueError, match="mode"):
        ScriptedExpert("up")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="rng"):
        ScriptedExpert("left", action_noise=0.1)


def test_noisy_expert_is_reproducible_from_its_generator(env: NutSquareEnv) -> None:
    def actions(seed: int) -> np.ndarray:
        obs, _ = env.reset(seed=3)
        expert = ScriptedExpert("left", action_noise=0.1, rng=np.random.default_rng(seed))
        out = []
        for _ in range(5):
            action = expert.act(obs)
            out.append(action)
            obs, *_ = env.step(action)
        return np.array(out)

    np.testing.assert_array_equal(actions(1), actions(1))
    assert not np.array_equal(actions(1), actions(2))


def test_teleoperator_takes_over_a_nut_carried_for_the_other_mode(env: NutSquareEnv) -> None:
    obs, _ = env.reset(seed=0)
    left = ScriptedExpert("left")
    for _ in range(90):  # carrying, already turned for "left"
        obs, *_ = env.step(left.act(obs))
    assert left.phase == "place"
    run = complete_phase(env, "right")
    assert run.phase == "place" and run.completed
    assert place_outcome(run.observations[-1].low_dim) == "right"
    assert len(run.observations) == len(run.actions) + 1


def test_teleoperator_regrasps_a_dropped_nut(env: NutSquareEnv) -> None:
    env.reset(seed=1)
    grasp = complete_phase(env, "right")
    assert grasp.phase == "grasp" and grasp.completed
    assert grasp_phase_done(grasp.observations[-1].low_dim)
    for _ in range(15):  # open the fingers while moving away: the nut falls
        obs, *_ = env.step(np.array([0.5, -0.3, 0.3, 0.0, 0.0, 0.0, -1.0]))
    assert obs_field(obs.low_dim, "nut_pos")[2] < 0.86
    regrasp = complete_phase(env, "right")
    assert regrasp.phase == "grasp" and regrasp.completed
    assert grasp_phase_done(regrasp.observations[-1].low_dim)


def test_a_takeover_while_the_nut_is_lowered_the_right_way_keeps_lowering(
    env: NutSquareEnv,
) -> None:
    """Taking over mid-lowering must not lift the nut back to carry height (a supervisor
    handing back and taking over again would then loop forever)."""
    obs, _ = env.reset(seed=0)
    expert = ScriptedExpert("left")
    for _ in range(400):
        obs, *_ = env.step(expert.act(obs))
        if expert.stage == "lower" and expert._counter > 10:
            break
    assert expert.stage == "lower"
    height = obs_field(obs.low_dim, "nut_pos")[2]
    fresh = ScriptedExpert("left")
    for _ in range(5):
        obs, *_ = env.step(fresh.act(obs))
    assert fresh.stage == "lower"
    assert obs_field(obs.low_dim, "nut_pos")[2] <= height + 0.002
    # a fresh expert of the other mode sees a wrong handle and carries it up to turn it
    other = ScriptedExpert("right")
    other.act(obs)
    assert other.stage == "carry"
