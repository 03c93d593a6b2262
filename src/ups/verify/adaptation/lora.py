"""Low-rank adapters on the linear layers of a causal language model, and their file format.

A LoRA layer adds ``(alpha / rank) * B @ A`` to a frozen weight ``W``; only ``A`` and ``B``
train. The adapter file is a safetensors file with ``<module>.lora_A`` ``[rank, in]`` and
``<module>.lora_B`` ``[out, rank]`` per adapted module and ``rank`` / ``alpha`` in its
metadata: the format :meth:`ups.verify.backends.local.LocalModel.load` merges at load time, so
inference needs neither this module nor the training stack.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import torch
from torch import nn

ATTENTION = ("q_proj", "k_proj", "v_proj", "o_proj")
MLP = ("gate_proj", "up_proj", "down_proj")


class LoRALinear(nn.Module):
    """``base(x) + scale * x A^T B^T``, with ``base`` frozen; ``B`` starts at zero, so the
    adapted model starts as the base model."""

    def __init__(
        self, base: nn.Linear, rank: int, alpha: float, generator: torch.Generator
    ) -> None:
        super().__init__()
        self.base = base
        self.scale = alpha / rank
        bound = 1.0 / math.sqrt(base.in_features)
        a = (torch.rand(rank, base.in_features, generator=generator) * 2 - 1) * bound
        self.lora_A = nn.Parameter(a)
        self.lora_B = nn.Parameter(torch.zeros(base.out_features, rank))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        delta = (x.float() @ self.lora_A.T) @ self.lora_B.T
        output: torch.Tensor = self.base(x) + (self.scale * delta).to(x.dtype)
        return output


def add_adapters(
    model: nn.Module,
    layers: Iterable[int],
    targets: Iterable[str],
    rank: int,
    alpha: float,
    seed: int,
) -> dict[str, LoRALinear]:
    """Replace ``targets`` of the given decoder layers by LoRA layers; returns them by name.

    Module names follow the base model's (``model.layers.26.self_attn.q_proj``), which is what
    the adapter file records.
    """
    generator = torch.Generator().manual_seed(seed)
    wanted = set(targets)
    adapted: dict[str, LoRALinear] = {}
    decoder: Any = model.model
    for index in layers:
        layer = decoder.layers[index]
        for parent_name in ("self_attn", "mlp"):
            parent = getattr(layer, parent_name)
            for child_name, child in list(parent.named_children()):
                if child_name in wanted and isinstance(child, nn.Linear):
                    lora = LoRALinear(child, rank, alpha, generator)
                    setattr(parent, child_name, lora)
                    adapted[f"model.layers.{index}.{parent_name}.{child_name}"] = lora
    missing = wanted - {name.rsplit(".", 1)[1] for name in adapted}
    if missing:
        raise ValueError(f"the model has no linear modules {sorted(missing)} in those layers")
    return adapted


def adapter_state(adapted: dict[str, LoRALinear]) -> dict[str, torch.Tensor]:
    state = {}
    for name, module in adapted.items():
        state[f"{name}.lora_A"] = module.lora_A.detach().float().contiguous()
        state[f"{name}.lora_B"] = module.lora_B.detach().float().contiguous()
    return state


def save_adapter(adapted: dict[str, LoRALinear], path: Path, rank: int, alpha: float) -> Path:
    """Write the adapter file: identical weights give identical bytes (its sha256 names it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(
        safetensors_bytes(adapter_state(adapted), {"rank": str(rank), "alpha": str(alpha)})
    )
    return path


def safetensors_bytes(tensors: dict[str, torch.Tensor], metadata: dict[str, str]) -> bytes:
    """float32 tensors in the safetensors format, every key in sorted order.

    The ``safetensors`` package writes its metadata map in hash order, which changes from one
    process to the next, so the same adapter would get another sha256 on every save.
    """
    header: dict[str, Any] = {"__metadata__": dict(sorted(metadata.items()))}
    chunks, offset = [], 0
    for name in sorted(tensors):
        tensor = tensors[name].detach().to(torch.float32).contiguous()
        data = tensor.numpy().tobytes()
        header[name] = {
            "dtype": "F32",
            "shape": list(tensor.shape),
            "data_offsets": [offset, offset + len(data)],
        }
        chunks.append(data)
        offset += len(data)
    text = json.dumps(header, separators=(",", ":"), sort_keys=True).encode()
    text += b" " * (-len(text) % 8)  # the data starts 8-byte aligned
    return struct.pack("<Q", len(text)) + text + b"".join(chunks)
