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
    """The paper's sizes (Appendix D): a 2 x 512 observation MLP, a linear base-action encoder
    of 128, dropout 0.2; the residual's action predictor has 2 hidden layers of 256, the gate
    is one linear layer on the joint features."""

    obs_encoder: tuple[int, ...] = field(
        default=(512, 512), metadata={"help": "hidden widths of the observation encoder"}
    )
    action_encoder: int = field(
        default=128, metadata={"help": "output width of the (linear) base-action encoder"}
    )
    predictor: tuple[int, ...] = field(
        default=(256, 256), metadata={"help": "hidden widths of the residual's action predictor"}
    )
    gate_predictor: tuple[int, ...] = field(
        default=(), metadata={"help": "hidden widths of the gate's head (none: linear)"}
    )
    dropout: float = field(default=0.2, metadata={"help": "dropout on the joint features"})

    def __post_init__(self) -> None:
        at_least("action_encoder", self.action_encoder, 1)
        for width in (*self.obs_encoder, *self.predictor, *self.gate_predictor):
            at_least("layer width", width, 1)
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for inputs, outputs in itertools.pairwise(sizes):
        layers += [nn.Linear(inputs, outputs), nn.ReLU()]
    return nn.Sequential(*layers)


class CorrectionNetwork(nn.Module):
    """(normalised observation, normalised base action) -> ``out_dim`` raw outputs, through
    ``head`` hidden layers.

    The output layer starts at zero, so an untrained residual corrects nothing (its
    corrections are scaled about zero) and an untrained gate says 0.5, which does not exceed
    its default threshold: a model that early stopping keeps at its initial weights, because no
    step did better on held-out interventions, leaves the base policy as it is.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        out_dim: int,
        config: CorrectionNetworkConfig,
        head: tuple[int, ...],
    ) -> None:
        super().__init__()
        self.dropout = config.dropout
        self.obs_encoder = _mlp([obs_dim, *config.obs_encoder])
        self.action_encoder = nn.Linear(action_dim, config.action_encoder)
        joint = (config.obs_encoder[-1] if config.obs_encoder else obs_dim) + config.action_encoder
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise([joint, *head]))
        self.head = nn.Linear(head[-1] if head else joint, out_dim)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def forward(
        self, obs: torch.Tensor, action: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """With ``generator`` (training), dropout is applied with masks drawn from it."""
        x = self._drop(
            torch.cat([self.obs_encoder(obs), self.action_encoder(action)], -1), generator
        )
        for layer in self.hidden:
            x = self._drop(torch.relu(layer(x)), generator)
        output: torch.Tensor = self.head(x)
        return output

    def _drop(self, x: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        if generator is None or self.dropout == 0.0:
            return x
        keep = torch.rand(x.shape, generator=generator) >= self.dropout
        return x * keep / (1.0 - self.dropout)
