"""How well a residual and a gate fit held-out interventions.

The residual is compared with doing nothing (a zero correction, i.e. the base policy), the
only baseline that matters: a residual that does not beat it should not be deployed. The gate
is a detector of a rare class, so its accuracy says little; precision, recall and AUROC do.
"""

from __future__ import annotations

import numpy as np

from ups.learn.data import CorrectionData
from ups.learn.models import GatingClassifier, ResidualPolicy
from ups.world_models.uncertainty import auroc


def residual_metrics(residual: ResidualPolicy, data: CorrectionData) -> dict[str, float]:
    """Mean squared error of the corrections on the intervened steps of ``data``, in action
    units, against the zero correction; ``explained`` = 1 - mse / zero_mse."""
    steps = data.select(data.flags)
    if len(steps) == 0:
        return {"steps": 0.0}
    error = residual.predict(steps.observations, steps.base_actions) - steps.deltas
    mse = float(np.mean(error**2))
    zero = float(np.mean(steps.deltas.astype(np.float64) ** 2))
    return {
        "steps": float(len(steps)),
        "mse": mse,
        "zero_correction_mse": zero,
        "explained": 1.0 - mse / zero if zero > 0 else float("nan"),
    }


def gate_metrics(gate: GatingClassifier, data: CorrectionData) -> dict[str, float]:
    probs = gate.probability(data.observations, data.base_actions)
    fired = probs > gate.threshold
    flags = data.flags
    true_positive = float(np.sum(fired & flags))
    return {
        "steps": float(len(data)),
        "positive_rate": float(flags.mean()),
        "fire_rate": float(fired.mean()),
        "accuracy": float(np.mean(fired == flags)),
        "precision": true_positive / max(float(fired.sum()), 1.0),
        "recall": true_positive / max(float(flags.sum()), 1.0),
        "auroc": auroc(probs.tolist(), flags.tolist()),
    }
