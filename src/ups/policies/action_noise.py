"""Noise on executed actions, for DART-style data (numpy only, so that the scripted expert and
the policy runner share it without the runner's torch imports)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class ActionNoise:
    """Gaussian noise on every executed action, clipped to the action bounds.

    DART-style data (Laskey et al., 2017): perturbed actions push the data into the states a
    policy drifts into when it errs, and show the recoveries from them, which clean runs seldom
    visit. The scripted expert's demos keep its clean action as the label; a policy's rollouts
    for a world model record the perturbed action, the one that moved the world. The default
    bounds are the normalised [-1, 1] that robosuite's controllers (and the policies trained on
    them) take.
    """

    std: float
    low: float = -1.0
    high: float = 1.0

    def __post_init__(self) -> None:
        if not self.std >= 0:
            raise ValueError(f"action noise is a standard deviation, got {self.std}")
        if not self.low < self.high:
            raise ValueError(f"action bounds must be low < high, got {self.low}, {self.high}")

    def perturb(
        self, action: npt.NDArray[np.floating[Any]], generator: np.random.Generator
    ) -> npt.NDArray[np.floating[Any]]:
        noise = generator.normal(0.0, self.std, size=action.shape)
        return np.clip(action + noise, self.low, self.high)
