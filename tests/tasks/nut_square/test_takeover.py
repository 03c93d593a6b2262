"""The square-nut task's simulated HG-DAgger human, on hand-built states and in the simulator."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ups.imagine.protocols import Observation
from ups.learn.dagger import collect_trajectory
from ups.policies.dataset import append_trajectory
from ups.steer.supervision import HumanGate
from ups.tasks.nut_square.env import NutSquareEnv
from ups.tasks.nut_square.layout import OBS_DIM, OBS_LAYOUT, join_obs
from ups.tasks.nut_square.pipeline import (
    SHIPPED,
    TINY_POLICY,
    TaskRoot,
    load_policy_ensemble,
    train_policy_ensemble,
)
from ups.tasks.nut_square.shipped import shipped_policy
from ups.tasks.nut_square.takeover import (
    DaggerEnv,
    TakeoverMonitor,
    calibrated_gate,
    finger_gap,
    human_expert,
)

PEG = np.array([0.23, 0.1, 0.85])
"""Where the hand-built states put the peg body's centre (its top is at 0.95 m)."""
OPEN, ON_HANDLE, SHUT = (0.04, -0.04), (0.015, -0.015), (0.004, -0.004)
"""Finger joints: open, closed on the handle (gap 3 cm), closed on nothing (0.8 cm)."""


def state(
    *,
    nut: tuple[float, float, float],
    yaw_deg: float,
    grip_to_handle: tuple[float, float, float],
    fingers: tuple[float, float] = ON_HANDLE,
) -> Observation:
    """An observation with the nut at ``nut``, its handle at ``yaw_deg`` and the grip site
    ``grip_to_handle`` away from the handle site (5.4 cm from the nut centre along the yaw)."""
    yaw = np.radians(yaw_deg)
    nut_pos = np.array(nut)
    handle = nut_pos + 0.054 * np.array([np.cos(yaw), np.sin(yaw), 0.0])
    eef = handle - np.array(grip_to_handle)
    low_dim = join_obs(
        {
            "eef_pos": eef,
            "eef_rot6": np.array([1.0, 0.0, 0.0, 0.0, -1.0, 0.0]),
            "gripper_qpos": np.array(fingers),
            "nut_pos": nut_pos,
            "nut_yaw": np.array([np.sin(yaw), np.cos(yaw)]),
            "nut_up": np.array([0.0, 0.0, 1.0]),
            "nut_to_eef": nut_pos - eef,
            "handle_to_eef": handle - eef,
            "nut_to_peg": nut_pos - PEG,
        }
    )
    return Observation(low_dim)


HELD = (0.005, 0.0, 0.0)
AWAY = (0.0, 0.0, -0.15)
ON_TABLE = (0.0, -0.1, 0.83)
ABOVE_PEG = (0.235, 0.1, 1.0)
"""The nut centred over the peg at carry height."""


def test_the_gap_helper_reads_the_finger_joints() -> None:
    opened = state(nut=ON_TABLE, yaw_deg=0, grip_to_handle=AWAY, fingers=OPEN)
    assert finger_gap(opened.low_dim) == pytest.approx(0.08)


def test_fingers_shut_away_from_the_handle_is_a_failed_grasp() -> None:
    monitor = TakeoverMonitor("left")
    assert monitor.deviates(state(nut=ON_TABLE, yaw_deg=30, grip_to_handle=AWAY, fingers=SHUT))
    assert monitor.reason == "closed on nothing"
    # closing on the handle, or open fingers above the table, is what a grasp looks like
    assert not monitor.deviates(state(nut=ON_TABLE, yaw_deg=30, grip_to_handle=HELD, fingers=SHUT))
    assert not monitor.deviates(state(nut=ON_TABLE, yaw_deg=30, grip_to_handle=AWAY, fingers=OPEN))


def test_a_nut_that_falls_after_a_lift_is_dropped_but_not_before() -> None:
    fallen = state(nut=ON_TABLE, yaw_deg=30, grip_to_handle=AWAY, fingers=OPEN)
    monitor = TakeoverMonitor("right")
    assert not monitor.deviates(fallen)  # never lifted: the robot has not grasped yet
    assert not monitor.deviates(state(nut=(0.0, -0.1, 0.9), yaw_deg=30, grip_to_handle=HELD))
    assert monitor.deviates(fallen)
    assert monitor.reason == "dropped"
    monitor.reset()
    assert not monitor.deviates(fallen)


@pytest.mark.parametrize(
    ("nut", "yaw_deg", "fires"),
    [
        ((0.235, 0.1, 0.96), -90, True),  # lowering onto the peg, handle left
        ((0.235, 0.1, 0.96), -30, True),  # lowering, handle still on the left
        ((0.235, 0.1, 0.96), 90, False),  # lowering the intended way
        (ABOVE_PEG, -80, True),  # at carry height, already turned to the left
        (ABOVE_PEG, -45, False),  # at carry height, may still be turning
        (ABOVE_PEG, 150, False),  # on the right side
        ((0.3, 0.1, 0.96), -90, False),  # 7 cm off the peg: not committed yet
        ((0.235, 0.1, 0.84), -90, True),  # seated on the peg, the wrong way
    ],
)
def test_wrong_side_fires_once_the_robot_commits_to_it(
    nut: tuple[float, float, float], yaw_deg: float, fires: bool
) -> None:
    monitor = TakeoverMonitor("right")
    assert monitor.deviates(state(nut=nut, yaw_deg=yaw_deg, grip_to_handle=HELD)) is fires
    if fires:
        assert monitor.reason == "wrong side"


@pytest.mark.parametrize(
    ("nut", "yaw_deg", "grip", "back"),
    [
        (ABOVE_PEG, 70, HELD, True),  # held, lifted, within 30 deg of +90
        (ABOVE_PEG, 50, HELD, False),  # 40 deg off
        (ABOVE_PEG, 90, AWAY, False),  # not in the fingers
        ((0.0, -0.1, 0.86), 90, HELD, False),  # only 3 cm up: the lift is not done
    ],
)
def test_control_goes_back_once_the_nut_is_held_the_intended_way(
    nut: tuple[float, float, float], yaw_deg: float, grip: tuple[float, float, float], back: bool
) -> None:
    observation = state(nut=nut, yaw_deg=yaw_deg, grip_to_handle=grip)
    monitor = TakeoverMonitor("right")
    assert monitor.resolved(observation) is back
    if back:  # a state handed back never triggers a takeover at once
        assert not monitor.deviates(observation)


def test_unknown_intents_are_refused() -> None:
    with pytest.raises(ValueError, match="intents"):
        TakeoverMonitor("up")  # type: ignore[arg-type]


class FakeClosingPolicy:
    """A broken base policy: it shuts the gripper where it stands."""

    obs_horizon = 2
    action_horizon = 4

    def sample(self, obs_history: np.ndarray, k: int, generator: np.random.Generator) -> np.ndarray:
        chunk = np.zeros((obs_history.shape[0], k, self.action_horizon, 7))
        chunk[..., 6] = 1.0
        return chunk


def test_in_the_simulator_the_human_takes_over_a_grasp_closed_on_nothing(
    env: NutSquareEnv,
) -> None:
    monitor = TakeoverMonitor("left")
    record, summary = collect_trajectory(
        DaggerEnv(env),
        FakeClosingPolicy(),
        HumanGate(monitor),
        human_expert("left"),
        seed=5,
        intent="left",
        generator=np.random.default_rng(0),
        max_steps=30,
    )
    gaps = np.array([finger_gap(o) for o in record.observations])
    first = int(np.argmax(record.flags))
    # the robot shuts the fingers until they are closed on nothing, then the human has control
    assert record.flags.any() and not record.flags[:first].any() and record.flags[first:].all()
    assert gaps[first] < 0.02 <= gaps[first - 1] and monitor.reason == "closed on nothing"
    # the robot executed its own actions; the human opens the gripper to approach the handle
    # (and closes it once there), while the shadowed base policy keeps closing it
    np.testing.assert_array_equal(record.human_actions[:first], record.base_actions[:first])
    assert np.all(record.human_actions[first : first + 10, 6] == -1.0)
    assert np.all(record.base_actions[:, 6] == 1.0)
    assert summary.interventions == 1 and summary.intervention_steps == 30 - first
    assert gaps[first + 10] > 0.06  # the fingers opened again under the human
    assert not summary.success


class FakeMember:
    """Plans ``weight * x`` (x: the latest observation's first entry) for every action entry;
    weights -s, 0, s with s = sqrt(3/2) have std 1, so the ensemble's disagreement is ``|x|``."""

    obs_horizon = 2
    action_horizon = 2
    noise_shape = (4, 7)

    def __init__(self, weight: float) -> None:
        self.weight = weight

    def sample_from_noise(self, obs_history: np.ndarray, noise: np.ndarray) -> np.ndarray:
        x = obs_history[:, -1, 0][:, None, None]
        return np.zeros((len(obs_history), self.action_horizon, 7)) + self.weight * x


@pytest.mark.parametrize(("alpha", "expected"), [(0.2, 30.0), (0.4, 10.0)])
def test_the_gate_is_calibrated_on_the_demos_chunk_starts(
    tmp_path: Path, alpha: float, expected: float
) -> None:
    path = tmp_path / "demos.hdf5"
    for values in ([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], [10.0, 20.0, 30.0]):
        observations = np.zeros((len(values), OBS_DIM))
        observations[:, 0] = values
        append_trajectory(path, OBS_LAYOUT, observations, np.zeros((len(values), 7)))
    s = math.sqrt(1.5)
    gate, scores = calibrated_gate([FakeMember(w) for w in (-s, 0.0, s)], path, alpha=alpha)
    # chunks start every 2 steps: x = 1, 3, 5 and 10, 30; k = ceil(6 (1 - alpha)) = 5 or 4
    np.testing.assert_allclose(scores, [1.0, 3.0, 5.0, 10.0, 30.0])
    assert gate.threshold == pytest.approx(expected) and gate.check_every == 2


def test_ensemble_members_differ_by_their_seed_only(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    root = TaskRoot(tmp_path)
    for _ in range(2):
        append_trajectory(root.demos, OBS_LAYOUT, rng.random((12, OBS_DIM)), rng.random((12, 7)))
    reports = train_policy_ensemble(root, (3, 4), TINY_POLICY, progress=False)
    assert [r.path for r in reports] == [
        tmp_path / "policy_ensemble/seed-3",
        tmp_path / "policy_ensemble/seed-4",
    ]
    members = load_policy_ensemble(root, base=SHIPPED, seeds=(3, 4))
    configs = [json.loads((r.path / "manifest.json").read_text())["seeds"] for r in reports]
    assert configs == [{"train": 3}, {"train": 4}]
    weights = [next(iter(m.denoiser.parameters())).detach().numpy() for m in members[1:]]
    assert not np.array_equal(*weights)
    assert len(members) == 3 and members[0].config == shipped_policy().config


def test_a_robot_that_stops_moving_is_taken_over_after_the_stall_window() -> None:
    from ups.tasks.nut_square.takeover import STALL_STEPS

    hovering = state(nut=ON_TABLE, yaw_deg=30, grip_to_handle=AWAY, fingers=OPEN)
    monitor = TakeoverMonitor("left")
    assert not any(monitor.deviates(hovering) for _ in range(STALL_STEPS - 1))
    assert monitor.deviates(hovering) and monitor.reason == "stalled"
    # a robot that keeps moving (1 mm per step toward the nut) is never stalled
    monitor.reset()
    moving = [
        state(nut=ON_TABLE, yaw_deg=30, grip_to_handle=(0.0, 0.0, -0.15 + 0.001 * i), fingers=OPEN)
        for i in range(2 * STALL_STEPS)
    ]
    assert not any(monitor.deviates(o) for o in moving)
