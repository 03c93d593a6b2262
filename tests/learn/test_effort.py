"""Effort-rate arithmetic against hand-computed traces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ups.learn.effort import mean_effort, record_effort
from ups.steer.evaluation import effort_rate
from ups.steer.interventions import InterventionRecord


def test_intervention_steps_over_length_and_a_question_alone_counts_one_step() -> None:
    assert effort_rate(20, 0, 100) == 0.2
    assert effort_rate(0, 2, 50) == 1 / 50  # questions, no intervention: one step
    assert effort_rate(30, 3, 100) == 0.3  # the intervention already counts every step
    assert effort_rate(0, 0, 80) == 0.0
    assert mean_effort([0.2, 0.02, 0.0]) == pytest.approx(0.22 / 3)
    assert math.isnan(mean_effort([]))


def test_a_step_by_step_record_counts_its_flags() -> None:
    flags = np.array([False, False, True, True, True, False, False, False])
    record = InterventionRecord(
        "x", "trajectory", np.zeros((8, 1)), np.zeros((8, 1)), np.zeros((8, 1)), flags
    )
    assert record_effort(record) == 3 / 8


def test_impossible_counts_are_refused() -> None:
    with pytest.raises(ValueError, match="do not fit"):
        effort_rate(11, 0, 10)
    with pytest.raises(ValueError, match="no effort rate"):
        effort_rate(0, 0, 0)
