"""A softmax within groups of a flat tensor, for heads fitted on prompts that list different
numbers of items: every item's score sits in one flat tensor, and each prompt normalises over
its own."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch


def group_normalisers(
    scores: torch.Tensor, groups: torch.Tensor, n: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per group (``groups[i]`` in ``0..n-1``): its largest score ``top`` and the sum of its
    exponentials shifted by it, ``summed``, so that none overflows. A score's softmax is then
    ``exp(score - top[g]) / summed[g]`` and its log ``score - (log(summed) + top)[g]``. The heads
    compose these themselves so that their fits keep the exact arithmetic, and so the bytes,
    they were shipped with."""
    import torch

    top = torch.zeros(n).scatter_reduce(0, groups, scores.detach(), "amax", include_self=False)
    summed = torch.zeros(n).index_add(0, groups, torch.exp(scores - top[groups]))
    return top, summed
