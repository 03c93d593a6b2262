"""The network behind the residual policy and the gate (the paper's Appendix D).

Two encoders, one for the observation and one for the base policy's action, feed a predictor
MLP. The paper encodes images with a ResNet; our observations are low-dimensional states, so
the observation encoder is a small MLP. The base policy cannot lend it an encoder here (the
diffusion policy conditions its denoiser on the normalised observation directly), so what it
lends instead is its normalisers (see :mod:`ups.learn.models`).

Dropout draws its masks from an explicit generator (the training loop's), never from torch's
global one, so that training is a function of its seed and resumes bit for bit.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import torch
from torch import nn

from ups.config import at_least


@dataclass(frozen=True)
class CorrectionNetworkConfig:
    """The paper's sizes: base-action encoder 128, predictor 2 x 256, dropout 0.2."""

    obs_encoder: tuple[int, ...] = field(
        default=(256, 256), metadata={"help": "hidden widths of the observation encoder"}
    )
    action_encoder: int = field(default=128, metadata={"help": "width of the base-action encoder"})
    predictor: tuple[int, ...] = field(
        default=(256, 256), metadata={"help": "hidden widths of the predictor"}
    )
    dropout: float = field(default=0.2, metadata={"help": "dropout of the predictor's layers"})

    def __post_init__(self) -> None:
        at_least("action_encoder", self.action_encoder, 1)
        for width in (*self.obs_encoder, *self.predictor):
            at_least("layer width", width, 1)
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for inputs, outputs in itertools.pairwise(sizes):
        layers += [nn.Linear(inputs, outputs), nn.ReLU()]
    return nn.Sequential(*layers)


class CorrectionNetwork(nn.Module):
    """(normalised observation, normalised base action) -> ``out_dim`` raw outputs."""

    def __init__(
        self, obs_dim: int, action_dim: int, out_dim: int, config: CorrectionNetworkConfig
    ) -> None:
        super().__init__()
        self.dropout = config.dropout
        self.obs_encoder = _mlp([obs_dim, *config.obs_encoder])
        self.action_encoder = _mlp([action_dim, config.action_encoder])
        widths = [config.obs_encoder[-1] if config.obs_encoder else obs_dim]
        widths[0] += config.action_encoder
        self.hidden = nn.ModuleList(
            nn.Linear(a, b) for a, b in itertools.pairwise([*widths, *config.predictor])
        )
        self.head = nn.Linear(config.predictor[-1] if config.predictor else widths[0], out_dim)

    def forward(
        self, obs: torch.Tensor, action: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """With ``generator`` (training), dropout is applied with masks drawn from it."""
        x = torch.cat([self.obs_encoder(obs), self.action_encoder(action)], dim=-1)
        for layer in self.hidden:
            x = torch.relu(layer(x))
            if generator is not None and self.dropout > 0.0:
                keep = torch.rand(x.shape, generator=generator) >= self.dropout
                x = x * keep / (1.0 - self.dropout)
        output: torch.Tensor = self.head(x)
        return output
