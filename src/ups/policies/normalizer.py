"""Per-dimension min-max scaling of observations and actions to [-1, 1].

Diffusion models are trained on data in the range of their noise schedule, and the DDPM
sampler clips its estimate of the clean sample to [-1, 1]; scaling every dimension to that
range (as diffusion_policy does) makes the clip meaningful and keeps a 5 cm position and a
gripper command on the same footing. Dimensions that never vary in the data (a fixed peg
position) are only centred: dividing by a zero range would turn measurement noise into huge
inputs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

CONSTANT_RANGE = 1e-4
"""Ranges below this are treated as a constant dimension (centred, not scaled)."""


@dataclass(frozen=True)
class MinMaxNormalizer:
    """Affine map ``x -> (x - offset) * scale`` fitted so the data span [-1, 1]."""

    scale: npt.NDArray[np.float32]
    offset: npt.NDArray[np.float32]

    @classmethod
    def fit(cls, data: npt.NDArray[np.floating[Any]]) -> MinMaxNormalizer:
        """Fit to ``data`` of shape ``(N, D)`` (any leading axes are flattened)."""
        flat = _checked(data)
        low, high = flat.min(axis=0), flat.max(axis=0)
        span = high - low
        constant = span < CONSTANT_RANGE
        scale = np.where(constant, 1.0, 2.0 / np.where(constant, 1.0, span))
        offset = (high + low) / 2.0
        return cls(scale=scale.astype(np.float32), offset=offset.astype(np.float32))

    @classmethod
    def fit_about_zero(cls, data: npt.NDArray[np.floating[Any]]) -> MinMaxNormalizer:
        """Fit a scaling that keeps zero at zero: each dimension's largest magnitude maps to 1.

        For signed quantities whose zero means something (a correction: none), so that a
        tanh output of 0 is exactly that, whatever the signs the data happen to have.
        """
        flat = _checked(data)
        reach = np.abs(flat).max(axis=0)
        constant = reach < CONSTANT_RANGE
        scale = np.where(constant, 1.0, 1.0 / np.where(constant, 1.0, reach))
        return cls(scale=scale.astype(np.float32), offset=np.zeros_like(scale, dtype=np.float32))

    @property
    def dim(self) -> int:
        return int(self.scale.shape[0])

    def normalize(self, x: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.float32]:
        self._check(x)
        scaled: npt.NDArray[np.float32] = (
            np.asarray(x, dtype=np.float32) - self.offset
        ) * self.scale
        return scaled.astype(np.float32)

    def unnormalize(self, y: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.float32]:
        self._check(y)
        restored: npt.NDArray[np.float32] = (
            np.asarray(y, dtype=np.float32) / self.scale + self.offset
        )
        return restored.astype(np.float32)

    def normalize_torch(self, x: torch.Tensor) -> torch.Tensor:
        return (x - torch.from_numpy(self.offset)) * torch.from_numpy(self.scale)

    def unnormalize_torch(self, y: torch.Tensor) -> torch.Tensor:
        return y / torch.from_numpy(self.scale) + torch.from_numpy(self.offset)

    def tensors(self, prefix: str) -> dict[str, torch.Tensor]:
        """The parameters as named tensors, for saving next to the model weights."""
        return {
            f"{prefix}.scale": torch.from_numpy(self.scale.copy()),
            f"{prefix}.offset": torch.from_numpy(self.offset.copy()),
        }

    @classmethod
    def from_tensors(cls, tensors: dict[str, torch.Tensor], prefix: str) -> MinMaxNormalizer:
        try:
            scale, offset = tensors[f"{prefix}.scale"], tensors[f"{prefix}.offset"]
        except KeyError as missing:
            raise KeyError(f"the weights file has no normalizer '{prefix}' ({missing})") from None
        return cls(scale=scale.numpy().astype(np.float32), offset=offset.numpy().astype(np.float32))

    def _check(self, x: npt.NDArray[np.floating[Any]]) -> None:
        if np.shape(x)[-1] != self.dim:
            raise ValueError(
                f"expected vectors of size {self.dim} in the last axis, got shape {np.shape(x)}"
            )


def _checked(data: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.float64]:
    """``data`` as ``(N, D)`` float64 (any leading axes flattened), or why it cannot be fitted."""
    flat = np.asarray(data, dtype=np.float64).reshape(-1, np.shape(data)[-1])
    if flat.shape[0] == 0:
        raise ValueError("cannot fit a normalizer to an empty dataset")
    if not np.all(np.isfinite(flat)):
        raise ValueError("cannot fit a normalizer to data with NaN or infinite values")
    return flat
