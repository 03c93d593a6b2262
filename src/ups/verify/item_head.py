"""The item head: which lettered line of a prompt a model takes for the answer, read from its
hidden states where that line ends.

Why it exists: SmolLM2-135M knows, at the last token of each option's line, whether that option
achieves the goal stated above it: a linear read-out of the frozen model's residual stream there
picks the intended option of every deciding-phase prompt, also on a task it was not fitted on.
What it cannot do is carry that knowledge to the line of its reply that writes the option's
letter: LoRA adapters on its top 4 or 8 layers, trained on exactly those prompts for up to 400
steps, stay at chance (1/3) on them. The head reads the judgement where the model forms it: a
linear score of each listed item's line-end state, a softmax over the items.

It applies to prompts whose list of options comes after everything the judgement depends on
(the vanilla score and the option-given-intent prompt, :data:`ITEM_ROLES`); a prompt that states
more after the list (chain of thought's analysis) is beyond what the line ends have seen.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.config import SettingError, at_least
from ups.verify.grouped_softmax import group_normalisers
from ups.verify.prompts import PromptRole

ITEM_HEAD_FILE = "item_head.safetensors"
"""The head's file, in a training run and beside the shipped adapter."""

ITEM_ROLES = (PromptRole.VANILLA_SCORE, PromptRole.INTENT_OPTION_SCORE)
"""The prompts the head reads: each lists its options after everything the choice depends on.
The intent-probability prompt does too, but on generated dev instructions (seed 777) a head
fitted on it as well put 0.37-0.44 on the less likely intent of an ambiguous instruction where
the reply's digits put 0.47-0.49 (0.5 is right), so its intents are read from the reply."""

Array = npt.NDArray[np.float32]
_ITEM_LINE = re.compile(r"(?m)^([A-Z])\) [^\n]*")


def item_line_ends(text: str, labels: Sequence[str]) -> list[int]:
    """The offset in ``text`` of the last character of each item line ``A) ...``, ``B) ...``.

    The items are the first run of consecutive lines lettered exactly ``labels`` in order, so a
    letter mentioned elsewhere in the text is not taken for an item.
    """
    lines = list(_ITEM_LINE.finditer(text))
    for start in range(len(lines) - len(labels) + 1):
        run = lines[start : start + len(labels)]
        if [m.group(1) for m in run] == list(labels):
            return [m.end() - 1 for m in run]
    raise ValueError(f"the prompt does not list the items {', '.join(labels)} as 'A) ...' lines")


@dataclass(frozen=True)
class ItemHead:
    """``logit_i = ((h_i - mean) / scale) . weight`` for the state ``h_i`` after ``blocks``
    decoder blocks at the end of item ``i``'s line."""

    blocks: int
    mean: Array
    scale: Array
    weight: Array

    def __post_init__(self) -> None:
        shapes = {self.mean.shape, self.scale.shape, self.weight.shape}
        if len(shapes) != 1 or self.weight.ndim != 1:
            raise ValueError(f"the item head's vectors disagree in shape: {sorted(shapes)}")
        if self.blocks < 1:
            raise ValueError(f"the item head reads after at least one block, not {self.blocks}")

    def logits(self, features: npt.NDArray[Any]) -> Array:
        """One logit per row of ``features`` (``[items, hidden]``)."""
        if features.ndim != 2 or features.shape[1] != self.weight.shape[0]:
            raise ValueError(
                f"features of shape {features.shape} do not fit a head of width "
                f"{self.weight.shape[0]}"
            )
        normalised = (features.astype(np.float32) - self.mean) / self.scale
        return np.asarray(normalised @ self.weight, dtype=np.float32)

    def log_probabilities(self, features: npt.NDArray[Any]) -> Array:
        logits = self.logits(features).astype(np.float64)
        shifted = logits - logits.max()
        return np.asarray(shifted - np.log(np.exp(shifted).sum()), dtype=np.float32)

    def save(self, path: Path) -> Path:
        from safetensors.numpy import save_file

        path.parent.mkdir(parents=True, exist_ok=True)
        tensors = {"mean": self.mean, "scale": self.scale, "weight": self.weight}
        save_file(tensors, str(path), metadata={"blocks": json.dumps(self.blocks)})
        return path

    @classmethod
    def load(cls, path: Path) -> ItemHead:
        from safetensors import safe_open

        with safe_open(str(path), framework="numpy") as handle:
            metadata = handle.metadata() or {}
            if "blocks" not in metadata:
                raise ValueError(f"{path} is not an item head: it records no 'blocks'")
            tensors = {name: handle.get_tensor(name) for name in ("mean", "scale", "weight")}
        return cls(int(json.loads(metadata["blocks"])), **tensors)


@dataclass(frozen=True)
class ItemHeadConfig:
    head_blocks: int = field(
        default=21,
        metadata={
            "help": "decoder blocks below the read-out (chosen on generated data: fitted on "
            "seed 0, compared on seed 5, before any evaluation prompt was read)"
        },
    )
    head_examples: int = field(
        default=1200, metadata={"help": "examples of the item-listing prompts fitted on"}
    )
    head_steps: int = field(default=400, metadata={"help": "full-batch optimiser steps"})
    head_learning_rate: float = field(default=1e-2, metadata={"help": "AdamW learning rate"})
    head_weight_decay: float = field(default=1e-2, metadata={"help": "AdamW weight decay"})

    def __post_init__(self) -> None:
        at_least("head_blocks", self.head_blocks, 1)
        at_least("head_examples", self.head_examples, 2)
        at_least("head_steps", self.head_steps, 1)
        for name in ("head_learning_rate", "head_weight_decay"):
            if not getattr(self, name) >= 0:
                raise SettingError(name, getattr(self, name), "must not be negative")


def fit_item_head(
    features: Sequence[npt.NDArray[Any]],
    targets: Sequence[Sequence[float]],
    config: ItemHeadConfig,
) -> tuple[ItemHead, float]:
    """Fit the head by full-batch AdamW on the cross-entropy between each prompt's softmax over
    its items and its target distribution (the reply's probabilities); deterministic.

    Returns the head and its final training loss.
    """
    import torch

    if not features or len(features) != len(targets):
        raise ValueError(f"{len(features)} feature sets for {len(targets)} targets")
    stacked = np.concatenate([np.asarray(f, dtype=np.float32) for f in features])
    mean = stacked.mean(axis=0)
    scale = stacked.std(axis=0) + 1e-5
    shares = []
    for f, t in zip(features, targets, strict=True):
        target = np.asarray(t, dtype=np.float64)
        if target.shape != (len(f),) or not target.sum() > 0:
            raise ValueError(f"a target of {target.shape} does not fit {len(f)} items")
        shares.append(target / target.sum())
    x = torch.from_numpy((stacked - mean) / scale)
    share = torch.from_numpy(np.concatenate(shares).astype(np.float32))
    prompt = torch.repeat_interleave(torch.tensor([len(f) for f in features]))
    n_prompts = len(features)
    weight = torch.zeros(stacked.shape[1], requires_grad=True)
    optimiser = torch.optim.AdamW(
        [weight], lr=config.head_learning_rate, weight_decay=config.head_weight_decay
    )
    loss = torch.tensor(0.0)
    for _ in range(config.head_steps):
        optimiser.zero_grad()
        logits = x @ weight
        top, summed = group_normalisers(logits, prompt, n_prompts)
        log_normaliser = torch.log(summed) + top
        loss = -(share * (logits - log_normaliser[prompt])).sum() / n_prompts
        loss.backward()  # type: ignore[no-untyped-call]
        optimiser.step()
    head = ItemHead(
        config.head_blocks, mean, scale.astype(np.float32), weight.detach().numpy().copy()
    )
    return head, float(loss.detach())
