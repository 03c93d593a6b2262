"""The base policy with the learned correction: what the robot runs after learning.

Each action of a base chunk is passed with the observation to the gate; where it fires, the
residual's correction is added, elsewhere the base action is kept (the paper's Section IV-C).
A chunk is drawn from one observation history and played out without new observations, so
every action of a chunk is paired with the latest observation of that history, the one it was
drawn from. The combined policy keeps the base policy's noise interface: a sample chosen by
the verifier is executed closed loop on its own noise, and the same noise through the same
observations gives the same corrected actions.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.imagine.protocols import SeededPolicy
from ups.learn.models import GatingClassifier, ResidualPolicy


@dataclass
class GateCounts:
    """How often the gate fired on the actions this policy produced (for reports)."""

    actions: int = 0
    corrected: int = 0

    @property
    def rate(self) -> float:
        return self.corrected / self.actions if self.actions else float("nan")


@dataclass
class CombinedPolicy:
    """``a = a_base + gate(o, a_base) * residual(o, a_base)``, chunk by chunk."""

    base: SeededPolicy
    residual: ResidualPolicy
    gate: GatingClassifier
    counts: GateCounts = field(default_factory=GateCounts)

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

    def correct(
        self,
        obs_history: npt.NDArray[np.floating[Any]],
        chunks: npt.NDArray[np.floating[Any]],
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]]:
        """Corrected ``chunks`` ``(B, ..., Ha, A)`` for histories ``(B, To, D)``, and where the
        gate fired ``(B, ..., Ha)``."""
        chunks = np.asarray(chunks, dtype=np.float32)
        latest = np.asarray(obs_history, dtype=np.float32)[:, -1]
        lead = chunks.shape[:-1]
        per_action = latest.reshape(lead[0], *([1] * (len(lead) - 1)), -1)
        obs = np.broadcast_to(per_action, (*lead, latest.shape[-1])).reshape(-1, latest.shape[-1])
        actions = chunks.reshape(-1, chunks.shape[-1])
        fired = self.gate.fires(obs, actions)
        corrected = actions.copy()
        if fired.any():
            corrected[fired] += self.residual.predict(obs[fired], actions[fired])
        self.counts.actions += int(fired.size)
        self.counts.corrected += int(fired.sum())
        return corrected.reshape(chunks.shape), fired.reshape(lead)

    def sample(
        self, obs_history: npt.NDArray[np.floating[Any]], k: int, generator: np.random.Generator
    ) -> npt.NDArray[np.float32]:
        return self.correct(obs_history, self.base.sample(obs_history, k, generator))[0]

    def sample_from_noise(
        self, obs_history: npt.NDArray[np.floating[Any]], noise: npt.NDArray[np.floating[Any]]
    ) -> npt.NDArray[np.float32]:
        return self.correct(obs_history, self.base.sample_from_noise(obs_history, noise))[0]
