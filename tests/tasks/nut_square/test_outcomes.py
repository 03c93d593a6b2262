from __future__ import annotations

import numpy as np
import pytest

from ups.tasks.nut_square.expert import Q7_LIMIT, Q7_MARGIN, plan_yaws
from ups.tasks.nut_square.layout import join_obs
from ups.tasks.nut_square.outcomes import (
    NUT_REST_Z,
    first_grasp_boundary,
    grasp_phase_done,
    grasp_succeeded,
    place_outcome,
)

PEG = np.array([0.23, 0.10, 0.85])


def scene(
    nut: tuple[float, float, float], yaw_deg: float, eef: tuple[float, float, float]
) -> np.ndarray:
    """An observation vector built by hand from a nut pose and a gripper position."""
    yaw = np.radians(yaw_deg)
    nut_pos, eef_pos = np.array(nut), np.array(eef)
    handle = nut_pos + 0.054 * np.array([np.cos(yaw), np.sin(yaw), 0.0])
    return join_obs(
        {
            "eef_pos": eef_pos,
            "eef_rot6": np.array([0.0, 1.0, 0.0, 1.0, 0.0, 0.0]),
            "gripper_qpos": np.array([0.015, -0.015]),
            "nut_pos": nut_pos,
            "nut_yaw": np.array([np.sin(yaw), np.cos(yaw)]),
            "nut_up": np.array([0.0, 0.0, 1.0]),
            "nut_to_eef": nut_pos - eef_pos,
            "handle_to_eef": handle - eef_pos,
            "nut_to_peg": nut_pos - PEG,
        }
    )


SEATED = (0.232, 0.098, NUT_REST_Z)


@pytest.mark.parametrize(
    ("yaw", "expected"), [(90, "right"), (-90, "left"), (30, "right"), (-150, "left")]
)
def test_a_seated_released_nut_is_classified_by_its_handle_side(yaw: float, expected: str) -> None:
    assert place_outcome(scene(SEATED, yaw, eef=(0.2, 0.1, 1.0))) == expected


def test_not_seated_or_not_released_is_a_failure() -> None:
    beside = (0.23, 0.18, NUT_REST_Z)  # 8 cm from the peg axis, on the table
    assert place_outcome(scene(beside, 90, eef=(0.2, 0.1, 1.0))) == "failure"
    # carried 15 cm above the peg's axis
    assert place_outcome(scene((0.23, 0.10, 1.0), 90, eef=(0.2, 0.1, 1.1))) == "failure"
    # seated but the fingers still at the handle: judged only after release
    held = scene(SEATED, 90, eef=(0.232, 0.158, NUT_REST_Z))
    assert place_outcome(held) == "failure"
    assert place_outcome(held, require_release=False) == "right"


def test_grasp_needs_the_handle_in_the_fingers_and_the_nut_off_the_table() -> None:
    nut = np.array([0.0, 0.1, NUT_REST_Z + 0.06])
    handle_tip = tuple(nut + np.array([0.06, 0.0, 0.0]))
    lifted = scene(tuple(nut), 0, eef=handle_tip)
    assert grasp_succeeded(lifted) and grasp_phase_done(lifted)
    low = scene((0.0, 0.1, NUT_REST_Z + 0.04), 0, eef=(0.06, 0.1, NUT_REST_Z + 0.04))
    assert grasp_succeeded(low) and not grasp_phase_done(low)
    on_table = scene((0.0, 0.1, NUT_REST_Z), 0, eef=(0.06, 0.1, NUT_REST_Z))
    assert not grasp_succeeded(on_table)
    away = scene(tuple(nut), 0, eef=(0.0, 0.1, 1.1))
    assert not grasp_succeeded(away)
    sequence = np.stack([on_table, low, lifted, lifted])
    assert first_grasp_boundary(sequence) == 2
    assert first_grasp_boundary(sequence[:2]) is None


def test_yaw_plan_keeps_the_wrist_inside_its_limits() -> None:
    limit = Q7_LIMIT - Q7_MARGIN
    # Fingers across a handle pointing along +x is a gripper yaw of +-90 deg. From q7 = 0.8 at
    # gripper yaw +90 deg: grasp without turning, then turn the nut -90 deg (q7 -> 2.37).
    plan = plan_yaws(0.0, np.pi / 2, 0.8, -np.pi / 2)
    assert plan.grasp == pytest.approx(np.pi / 2)
    assert plan.place_offset == pytest.approx(-np.pi / 2)
    # From q7 = -2.0 the short way ends at q7 = -3.57: grasp with the other finger order
    # (q7 -> 1.14) and turn +90 deg (q7 -> -0.43) instead.
    plan = plan_yaws(0.0, np.pi / 2, -2.0, np.pi / 2)
    assert plan.grasp == pytest.approx(-np.pi / 2)
    assert plan.place_offset == pytest.approx(np.pi / 2)
    q7_grasp = -2.0 - (plan.grasp - np.pi / 2)
    assert abs(q7_grasp) <= limit and abs(q7_grasp - plan.place_offset) <= limit
