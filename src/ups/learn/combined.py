"""The base policy with the learned correction: what the robot runs after learning.

Each action the base policy plans is passed to the gate with the observation of the step it
is taken at; where the gate fires, the residual's correction is added, elsewhere the base
action is kept (the paper's Section IV-C). The records it learned from pair every step's
observation with that step's base action (the base chunk drawn at the chunk's start, the
person acting on what they saw), so the correction is applied the same way: as a
:class:`~ups.imagine.protocols.StepAdjustedPolicy`, whose executors adjust each action with
the latest observation. Corrected at the chunk's start instead, with an observation up to
three steps old, a residual learned from teleoperated records reached the grasp point less
precisely, and on the simulated task the robot succeeded in 11 of 30 shifted development
states against 21 (README, "Corrections step by step"). The combined policy keeps the base
policy's noise interface: a sample chosen by the verifier is executed closed loop on its own
noise, and the same noise through the same observations gives the same corrected actions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.imagine.protocols import SeededPolicy
from ups.learn.models import GatingClassifier, ResidualPolicy


@dataclass(frozen=True)
class CombinedPolicy:
    """``a_t = b_t + gate(o_t, b_t) * residual(o_t, b_t)`` for the base plan's action ``b_t``
    and the observation ``o_t`` it is taken at."""

    base: SeededPolicy
    residual: ResidualPolicy
    gate: GatingClassifier

    def __post_init__(self) -> None:
        for model in (self.residual, self.gate):
            if model.action_normalizer.dim != self.base.noise_shape[-1]:
                raise ValueError(
                    f"the {model.KIND} was trained for {model.action_normalizer.dim}-D actions "
                    f"but the base policy acts in {self.base.noise_shape[-1]} dimensions"
                )

    @property
    def obs_horizon(self) -> int:
        return self.base.obs_horizon

    @property
    def action_horizon(self) -> int:
        return self.base.action_horizon

    @property
    def noise_shape(self) -> tuple[int, ...]:
        return self.base.noise_shape

    def adjust(
        self,
        observations: npt.NDArray[np.floating[Any]],
        actions: npt.NDArray[np.floating[Any]],
    ) -> npt.NDArray[np.float32]:
        """Corrected ``actions`` ``(B, A)`` for the observations ``(B, D)`` they are taken at."""
        obs = np.asarray(observations, dtype=np.float32)
        planned = np.asarray(actions, dtype=np.float32)
        fired = self.gate.fires(obs, planned)
        corrected = planned.copy()
        if fired.any():
            corrected[fired] += self.residual.predict(obs[fired], planned[fired])
        return corrected

    def sample(
        self, obs_history: npt.NDArray[np.floating[Any]], k: int, generator: np.random.Generator
    ) -> npt.NDArray[np.floating[Any]]:
        """The base policy's plans, which :meth:`adjust` corrects step by step."""
        return self.base.sample(obs_history, k, generator)

    def sample_from_noise(
        self, obs_history: npt.NDArray[np.floating[Any]], noise: npt.NDArray[np.floating[Any]]
    ) -> npt.NDArray[np.floating[Any]]:
        return self.base.sample_from_noise(obs_history, noise)
