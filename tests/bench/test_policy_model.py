"""The outcome model: closed-form absence probabilities and the paper's incapability rates."""

from __future__ import annotations

import numpy as np
import pytest

from ups import tasks
from ups.bench.policy_model import (
    PhaseModel,
    concentration_for_absence,
    default_policy_model,
    prob_outcome_absent,
)


def test_absence_probability_closed_form() -> None:
    # c = 2, w = 0.5: theta ~ Beta(1, 1) is uniform, and E[(1 - theta)^k] = 1 / (k + 1)
    assert prob_outcome_absent(0.5, 2.0, 10) == pytest.approx(1 / 11)
    # c -> infinity: theta -> w, so absence -> (1 - w)^k
    assert prob_outcome_absent(0.3, 1e7, 5) == pytest.approx(0.7**5, rel=1e-4)


def test_absence_probability_matches_monte_carlo() -> None:
    rng = np.random.default_rng(0)
    model = PhaseModel({"left": 0.45, "right": 0.45, "drop": 0.1}, concentration=1.7)
    draws = [model.sample(10, rng) for _ in range(20000)]
    absent = np.mean(["left" not in keys for keys in draws])
    assert absent == pytest.approx(prob_outcome_absent(0.45, 1.7, 10), abs=0.01)


def test_solved_concentration_hits_the_target_rate() -> None:
    c = concentration_for_absence(0.45, 9 / 40, 10)
    assert prob_outcome_absent(0.45, c, 10) == pytest.approx(9 / 40, rel=1e-6)
    with pytest.raises(ValueError, match="cannot be reached"):
        concentration_for_absence(0.45, 0.9, 10)


def test_default_models_reproduce_the_paper_rates() -> None:
    for name in tasks.names():
        task = tasks.get(name)
        model = default_policy_model(task)
        for phase, target in task.incapability.items():
            phase_model = model.phases[phase]
            weight = phase_model.weights[next(iter(phase_model.weights))]
            assert weight == pytest.approx(target.success_weight)
            rate = prob_outcome_absent(weight, phase_model.concentration, 10)
            assert rate == pytest.approx(target.rate, rel=1e-6)
