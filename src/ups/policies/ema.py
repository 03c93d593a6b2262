"""Exponential moving average of a model's weights.

Diffusion policies are sampled from the averaged weights: the raw weights of a denoiser keep
jumping between noisy minibatch optima and give visibly jerkier action chunks. The decay warms
up as ``1 - (1 + step / inv_gamma) ** -power`` (the schedule of diffusion_policy), so early
averages are not dominated by the random initialisation, and is capped at ``max_decay``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class EmaConfig:
    power: float = 0.75
    inv_gamma: float = 1.0
    min_decay: float = 0.0
    max_decay: float = 0.9999


def ema_decay(config: EmaConfig, updates: int) -> float:
    """Decay applied at the update that follows ``updates`` earlier ones (0 copies the model)."""
    if updates <= 0:
        return 0.0
    value = 1.0 - (1.0 + updates / config.inv_gamma) ** -config.power
    return float(min(max(value, config.min_decay), config.max_decay))


class Ema:
    """Holds the averaged copy of ``model``; call :meth:`update` after each optimiser step."""

    def __init__(self, model: nn.Module, config: EmaConfig | None = None) -> None:
        self.config = config or EmaConfig()
        self.model = copy.deepcopy(model).eval()
        self.model.requires_grad_(False)
        self.updates = 0

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        decay = ema_decay(self.config, self.updates)
        for averaged, current in zip(self.model.parameters(), model.parameters(), strict=True):
            averaged.mul_(decay).add_(current.detach(), alpha=1.0 - decay)
        for averaged_buffer, current_buffer in zip(
            self.model.buffers(), model.buffers(), strict=True
        ):
            averaged_buffer.copy_(current_buffer)
        self.updates += 1

    def state_dict(self) -> dict[str, object]:
        return {"model": self.model.state_dict(), "updates": self.updates}

    def load_state_dict(self, state: dict[str, object]) -> None:
        model_state = state["model"]
        updates = state["updates"]
        if not isinstance(model_state, dict) or not isinstance(updates, int):
            raise ValueError("not an EMA checkpoint: expected 'model' weights and 'updates'")
        self.model.load_state_dict(model_state)
        self.updates = updates
