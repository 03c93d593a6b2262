"""Noise-prediction networks: (noisy action chunk, diffusion step, observation) -> noise.

Two shapes of the same function, chosen by config. The conditional 1-D U-Net is diffusion_policy's
architecture: temporal convolutions over the chunk keep neighbouring actions coherent, and the
observation enters every residual block through FiLM (a per-channel scale and shift). The MLP
flattens the chunk; it is several times cheaper on a CPU and is enough for short low-dim chunks.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Literal

import torch
from torch import nn


@dataclass(frozen=True)
class DenoiserConfig:
    kind: Literal["unet", "mlp"] = "unet"
    step_embed_dim: int = 64
    unet_channels: tuple[int, ...] = (64, 128, 256)
    unet_kernel_size: int = 5
    unet_groups: int = 8
    mlp_hidden: tuple[int, ...] = field(default_factory=lambda: (512, 512, 512))


class SinusoidalStepEmbedding(nn.Module):
    """Transformer-style sinusoidal features of the (integer) diffusion step."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        if dim % 2:
            raise ValueError(f"the step embedding size must be even, got {dim}")
        self.dim = dim

    def forward(self, steps: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        frequencies = torch.exp(
            torch.arange(half, dtype=torch.float32) * (-math.log(10000.0) / (half - 1))
        )
        angles = steps.float()[:, None] * frequencies[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


def _step_encoder(dim: int) -> nn.Sequential:
    return nn.Sequential(
        SinusoidalStepEmbedding(dim), nn.Linear(dim, dim * 4), nn.Mish(), nn.Linear(dim * 4, dim)
    )


class _ConvNormAct(nn.Sequential):
    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, groups: int) -> None:
        super().__init__(
            nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(groups, out_channels),
            nn.Mish(),
        )


class _FiLMResidualBlock(nn.Module):
    """Two convolutions; the condition scales and shifts the features between them."""

    def __init__(
        self, in_channels: int, out_channels: int, cond_dim: int, kernel_size: int, groups: int
    ) -> None:
        super().__init__()
        self.first = _ConvNormAct(in_channels, out_channels, kernel_size, groups)
        self.second = _ConvNormAct(out_channels, out_channels, kernel_size, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, out_channels * 2))
        self.skip = (
            nn.Conv1d(in_channels, out_channels, 1)
            if in_channels != out_channels
            else nn.Identity()
        )

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.first(x)
        scale, shift = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        h = self.second(h * scale + shift)
        out: torch.Tensor = h + self.skip(x)
        return out


class _Level(nn.Module):
    """One resolution of the U-Net: two FiLM blocks, then a change of resolution."""

    def __init__(
        self, c_in: int, c_out: int, film_dim: int, k: int, g: int, resample: nn.Module
    ) -> None:
        super().__init__()
        self.first = _FiLMResidualBlock(c_in, c_out, film_dim, k, g)
        self.second = _FiLMResidualBlock(c_out, c_out, film_dim, k, g)
        self.resample = resample

    def features(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.second(self.first(x, film), film)
        return out


class ConditionalUnet1D(nn.Module):
    """U-Net over the time axis of the chunk, FiLM-conditioned on step and observation."""

    def __init__(self, action_dim: int, cond_dim: int, config: DenoiserConfig) -> None:
        super().__init__()
        channels = config.unet_channels
        k, g = config.unet_kernel_size, config.unet_groups
        self.step_encoder = _step_encoder(config.step_embed_dim)
        film_dim = config.step_embed_dim + cond_dim
        widths = [action_dim, *channels]
        self.down = nn.ModuleList(
            _Level(
                c_in,
                c_out,
                film_dim,
                k,
                g,
                nn.Conv1d(c_out, c_out, 3, stride=2, padding=1)
                if level < len(channels) - 1
                else nn.Identity(),
            )
            for level, (c_in, c_out) in enumerate(itertools.pairwise(widths))
        )
        self.middle = nn.ModuleList(
            [_FiLMResidualBlock(channels[-1], channels[-1], film_dim, k, g) for _ in range(2)]
        )
        # Each upward level undoes one downsampling, so the chunk comes back at full length.
        self.up = nn.ModuleList(
            _Level(c_in * 2, c_out, film_dim, k, g, nn.ConvTranspose1d(c_out, c_out, 4, 2, 1))
            for c_out, c_in in zip(reversed(channels[:-1]), reversed(channels[1:]), strict=True)
        )
        self.head = nn.Sequential(
            _ConvNormAct(channels[0], channels[0], k, g), nn.Conv1d(channels[0], action_dim, 1)
        )
        self.downsamplings = len(channels) - 1

    def forward(self, chunk: torch.Tensor, steps: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """``chunk`` (B, Hp, A), ``steps`` (B,), ``cond`` (B, C) -> prediction (B, Hp, A)."""
        if chunk.shape[1] % (2**self.downsamplings):
            raise ValueError(
                f"the U-Net halves the chunk {self.downsamplings} times: the prediction horizon "
                f"must be a multiple of {2**self.downsamplings}, got {chunk.shape[1]}"
            )
        film = torch.cat([self.step_encoder(steps), cond], dim=-1)
        x = chunk.transpose(1, 2)
        skips = []
        for level in self.down:
            assert isinstance(level, _Level)
            x = level.features(x, film)
            skips.append(x)
            x = level.resample(x)
        for block in self.middle:
            x = block(x, film)
        for level in self.up:
            assert isinstance(level, _Level)
            x = level.resample(level.features(torch.cat([x, skips.pop()], dim=1), film))
        out: torch.Tensor = self.head(x).transpose(1, 2)
        return out


class ConditionalMLP(nn.Module):
    """Residual MLP on the flattened chunk, with step and observation concatenated."""

    def __init__(
        self, action_dim: int, horizon: int, cond_dim: int, config: DenoiserConfig
    ) -> None:
        super().__init__()
        if len(set(config.mlp_hidden)) != 1:
            raise ValueError(f"residual MLP layers must share one width, got {config.mlp_hidden}")
        self.step_encoder = _step_encoder(config.step_embed_dim)
        width = config.mlp_hidden[0]
        in_dim = action_dim * horizon + config.step_embed_dim + cond_dim
        self.inp = nn.Linear(in_dim, width)
        self.blocks = nn.ModuleList(
            nn.Sequential(nn.LayerNorm(width), nn.Mish(), nn.Linear(width, width))
            for _ in config.mlp_hidden[1:]
        )
        self.out = nn.Sequential(
            nn.LayerNorm(width), nn.Mish(), nn.Linear(width, action_dim * horizon)
        )

    def forward(self, chunk: torch.Tensor, steps: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        batch, horizon, action_dim = chunk.shape
        x = self.inp(torch.cat([chunk.reshape(batch, -1), self.step_encoder(steps), cond], dim=-1))
        for block in self.blocks:
            x = x + block(x)
        out: torch.Tensor = self.out(x).reshape(batch, horizon, action_dim)
        return out


def build_denoiser(
    config: DenoiserConfig, action_dim: int, horizon: int, cond_dim: int
) -> nn.Module:
    if config.kind == "unet":
        return ConditionalUnet1D(action_dim, cond_dim, config)
    if config.kind == "mlp":
        return ConditionalMLP(action_dim, horizon, cond_dim, config)
    raise ValueError(f"unknown denoiser kind '{config.kind}' (use 'unet' or 'mlp')")
