"""Effort-rate arithmetic against hand-computed traces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ups.learn.effort import Effort, effort_rate, record_effort
from ups.steer.interventions import InterventionRecord


def test_intervention_steps_over_length_averaged_over_trajectories() -> None:
    # 20 of 100 steps; 0 of 50 with 2 questions; 0 of 80 with nothing
    efforts = [Effort(100, 20), Effort(50, 0, questions=2), Effort(80, 0)]
    assert [e.rate for e in efforts] == [0.2, 0.04, 0.0]
    assert effort_rate(efforts) == pytest.approx((0.2 + 0.04 + 0.0) / 3)
    assert math.isnan(effort_rate([]))


def test_a_step_by_step_record_counts_its_flags() -> None:
    flags = np.array([False, False, True, True, True, False, False, False])
    record = InterventionRecord(
        "x", "episode", np.zeros((8, 1)), np.zeros((8, 1)), np.zeros((8, 1)), flags
    )
    assert record_effort(record) == Effort(8, 3)
    assert record_effort(record).rate == 3 / 8


def test_impossible_counts_are_refused() -> None:
    with pytest.raises(ValueError, match="do not fit"):
        Effort(10, 11)
    with pytest.raises(ValueError, match="at least one step"):
        Effort(0, 0)
