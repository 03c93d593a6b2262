"""Fidelity on the square-nut task: phase windows of real trajectories and final-state errors,
aggregated by the generic fidelity measure, on hand-built observations."""

from __future__ import annotations

import numpy as np
import pytest

from ups.tasks.nut_square.fidelity import final_errors, phase_windows
from ups.tasks.nut_square.layout import join_obs
from ups.tasks.nut_square.narrator import NutSquareNarrator
from ups.world_models.fidelity import Comparison, score


def _obs(
    *, nut_z: float, yaw_deg: float, to_peg: tuple[float, float, float], held: bool
) -> np.ndarray:
    yaw = np.radians(yaw_deg)
    return join_obs(
        {
            "eef_pos": np.zeros(3),
            "eef_rot6": np.array([1.0, 0, 0, 0, 1, 0]),
            "gripper_qpos": np.zeros(2),
            "nut_pos": np.array([0.1, 0.2, nut_z]),
            "nut_yaw": np.array([np.sin(yaw), np.cos(yaw)]),
            "nut_up": np.array([0.0, 0.0, 1.0]),
            "nut_to_eef": np.zeros(3),
            "handle_to_eef": np.full(3, 0.005 if held else 0.2),
            "nut_to_peg": np.array(to_peg),
        }
    )


RESTING = _obs(nut_z=0.83, yaw_deg=0, to_peg=(0.3, 0.0, -0.02), held=False)
LIFTED = _obs(nut_z=0.95, yaw_deg=0, to_peg=(0.2, 0.0, 0.1), held=True)
LEFT = _obs(nut_z=0.83, yaw_deg=-90, to_peg=(0.0, 0.0, -0.02), held=False)
RIGHT = _obs(nut_z=0.83, yaw_deg=80, to_peg=(0.0, 0.0, -0.02), held=False)


def test_phase_windows_split_at_the_lift_and_cut_to_the_trajectory() -> None:
    observations = np.stack([RESTING] * 5 + [LIFTED] * 5 + [LEFT] * 10)
    windows = phase_windows(observations, {"grasp": 8, "place": 100})
    assert windows == {"grasp": (0, 8), "place": (5, 19)}
    assert phase_windows(np.stack([RESTING] * 4), {"grasp": 8, "place": 100}) == {"grasp": (0, 3)}


def test_score_counts_agreement_and_final_errors() -> None:
    actions = np.zeros((3, 7))
    same = Comparison("place", np.stack([LEFT] * 3), np.stack([LEFT] * 3), actions)
    flipped = Comparison("place", np.stack([RIGHT] * 3), np.stack([LEFT] * 3), actions)
    (result,) = score([same, flipped], NutSquareNarrator(), final_errors)
    assert result.cases == 2
    assert result.narration.agreement == pytest.approx(0.5)
    assert result.errors["nut_position_m"] == pytest.approx(0.0)
    assert result.errors["nut_yaw_deg"] == pytest.approx((0 + 170) / 2)
    assert result.narration.confusion == {"left -> left": 1, "left -> right": 1}
