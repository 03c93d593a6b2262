"""Human effort of trajectories recorded step by step (the DAgger baselines).

The rule is the steering loop's (:func:`ups.steer.evaluation.effort_rate`): intervention steps
over the trajectory's length, averaged over trajectories, so that the effort of UPS (from its
traces) and of the baselines (from their records) are the same number.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ups.steer.evaluation import effort_rate
from ups.steer.interventions import InterventionRecord


def record_effort(record: InterventionRecord) -> float:
    """The effort rate of one trajectory: its flagged steps over its steps."""
    return effort_rate(record.steps, 0, len(record.flags))


def mean_effort(rates: Sequence[float]) -> float:
    """The mean per-trajectory rate (NaN for no trajectories)."""
    return float(np.mean(rates)) if len(rates) else float("nan")
