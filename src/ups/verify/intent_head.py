"""The intent head: ``P(theta | L)`` read from the model's states of the instruction and of each
listed intent, for the Bayesian chain's intent-probability prompt.

Why it exists: asked to rate the intents it has just listed, SmolLM2-135M (adapted or not)
answers near one half whatever the instruction says, and neither the probabilities of its own
hypothesis lists nor a linear read-out at each intent's line end (the item head's reading)
does much better: on generated dev instructions they put 0.47-0.61 on the intended intent of
a straightforward instruction. Yet the states of the instruction's own tokens, in the lower
half of the network, do tell the sides apart. The head reads them there.

It is a learned map, not a rule, and names no intent: each listed intent ``i`` scores
``s_i = (U^T m) . (V^T l_i)`` (``m`` the instruction's mean state, ``l_i`` the state where
intent ``i``'s line ends, both normalised; ``U``, ``V`` of low rank), and a gate
``a = sigmoid(w . m + b)`` says how much the instruction leaves the listed intents open:

    P(theta_i | L) = (1 - a) softmax(s)_i + a / n

so an instruction that commits to none of them spreads its mass evenly, whatever the number of
intents, without the match scores having to cancel out.

A fit is one draw: with other seeds (held-out share, initialisation), or the same seed on
features that differ only by another CPU's float rounding, the fitted parameters move by up to
0.3 and a fit's lean to one side moves from task to task. :class:`IntentHeadEnsemble` averages
several fits' probabilities, so that a reading only some fits are sure of is not sure.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ups.config import SettingError, at_least, open_unit
from ups.verify.grouped_softmax import group_normalisers

INTENT_HEAD_FILE = "intent_head.safetensors"
"""The head's file, in a training run and beside the shipped adapter."""

Array = npt.NDArray[np.float32]
_TENSORS = (
    "instruction_mean",
    "instruction_scale",
    "line_mean",
    "line_scale",
    "instruction_projection",
    "line_projection",
    "open_weight",
    "open_bias",
)


@dataclass(frozen=True)
class IntentFeatures:
    """The states one intent-probability prompt gives the head: the instruction's tokens'
    mean (``[hidden]``) and each listed intent's line end (``[intents, hidden]``)."""

    instruction: Array
    lines: Array

    def __post_init__(self) -> None:
        if self.instruction.ndim != 1 or self.lines.ndim != 2:
            raise ValueError(
                f"intent features need a vector and a matrix, got shapes "
                f"{self.instruction.shape} and {self.lines.shape}"
            )
        if self.lines.shape[1] != self.instruction.shape[0] or len(self.lines) < 1:
            raise ValueError(
                f"{self.lines.shape} line states do not fit an instruction state of "
                f"{self.instruction.shape}"
            )


@dataclass(frozen=True)
class IntentHead:
    """The fitted head (see the module docstring); ``blocks`` decoder blocks below it."""

    blocks: int
    instruction_mean: Array
    instruction_scale: Array
    line_mean: Array
    line_scale: Array
    instruction_projection: Array
    """``U``: ``[hidden, rank]``."""
    line_projection: Array
    """``V``: ``[hidden, rank]``."""
    open_weight: Array
    open_bias: Array
    """Shape ``[1]``."""

    def __post_init__(self) -> None:
        if self.blocks < 1:
            raise ValueError(f"the intent head reads after at least one block, not {self.blocks}")
        width = self.instruction_mean.shape
        vectors = (self.instruction_scale, self.line_mean, self.line_scale, self.open_weight)
        projections = (self.instruction_projection, self.line_projection)
        if (
            len(width) != 1
            or any(v.shape != width for v in vectors)
            or any(p.ndim != 2 or p.shape[0] != width[0] for p in projections)
            or self.instruction_projection.shape != self.line_projection.shape
            or self.open_bias.shape != (1,)
        ):
            raise ValueError("the intent head's tensors disagree in shape")

    @property
    def width(self) -> int:
        return int(self.instruction_mean.shape[0])

    def probabilities(self, features: IntentFeatures) -> npt.NDArray[np.float64]:
        """``P(theta_i | L)`` of each listed intent."""
        if features.instruction.shape[0] != self.width:
            raise ValueError(
                f"features of width {features.instruction.shape[0]} do not fit a head of "
                f"width {self.width}"
            )
        instruction = features.instruction.astype(np.float64)
        m = (instruction - self.instruction_mean) / self.instruction_scale
        lines = (features.lines.astype(np.float64) - self.line_mean) / self.line_scale
        scores = (lines @ self.line_projection) @ (m @ self.instruction_projection)
        matched = np.exp(scores - scores.max())
        matched /= matched.sum()
        gate = float(m @ self.open_weight + self.open_bias[0])
        open_share = 1.0 / (1.0 + math.exp(-gate)) if gate > -700 else 0.0
        result: npt.NDArray[np.float64] = (1.0 - open_share) * matched + open_share / len(lines)
        return result

    def save(self, path: Path) -> Path:
        return _save_heads(path, {"": self}, self.blocks)

    @classmethod
    def load(cls, path: Path) -> IntentHead:
        from safetensors import safe_open

        with safe_open(str(path), framework="numpy") as handle:
            metadata = handle.metadata() or {}
            if "blocks" not in metadata or set(handle.keys()) != set(_TENSORS):
                raise ValueError(f"{path} is not an intent head: use a file saved by IntentHead")
            tensors = {name: handle.get_tensor(name) for name in _TENSORS}
        return cls(int(json.loads(metadata["blocks"])), **tensors)


@dataclass(frozen=True)
class IntentHeadEnsemble:
    """Several fits of the head on the same prompts; ``P(theta | L)`` is their mean."""

    members: tuple[IntentHead, ...]

    def __post_init__(self) -> None:
        if len(self.members) < 2:
            raise ValueError(f"an ensemble needs at least two heads, got {len(self.members)}")
        if len({(m.blocks, m.width) for m in self.members}) != 1:
            raise ValueError("the heads of an ensemble must read the same block and width")

    @property
    def blocks(self) -> int:
        return self.members[0].blocks

    def probabilities(self, features: IntentFeatures) -> npt.NDArray[np.float64]:
        """The members' mean ``P(theta_i | L)`` of each listed intent."""
        mean: npt.NDArray[np.float64] = np.mean(
            [m.probabilities(features) for m in self.members], axis=0
        )
        return mean

    def save(self, path: Path) -> Path:
        members = {f"{index}.": member for index, member in enumerate(self.members)}
        return _save_heads(path, members, self.blocks)


def _save_heads(path: Path, heads: dict[str, IntentHead], blocks: int) -> Path:
    """Write each head's tensors under its prefix's names (``""`` for a lone head) with one
    metadata entry: safetensors writes several in no fixed order, and a file's bytes (its sha256
    in the manifest) must not depend on the run; an ensemble's member count is in the names."""
    from safetensors.numpy import save_file

    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {
        f"{prefix}{name}": np.ascontiguousarray(getattr(head, name))
        for prefix, head in heads.items()
        for name in _TENSORS
    }
    save_file(tensors, str(path), metadata={"blocks": json.dumps(blocks)})
    return path


IntentReader = IntentHead | IntentHeadEnsemble
"""What reads ``P(theta | L)`` from a prompt's states: one fit or the mean of several."""


def load_intent_reader(path: Path) -> IntentReader:
    """The head or ensemble a file holds (the shipped file was one head until ensembles)."""
    from safetensors import safe_open

    with safe_open(str(path), framework="numpy") as handle:
        metadata = handle.metadata() or {}
        keys = set(handle.keys())
        if not any("." in key for key in keys):
            return IntentHead.load(path)
        count = len(keys) // len(_TENSORS)
        expected = {f"{index}.{name}" for index in range(count) for name in _TENSORS}
        if "blocks" not in metadata or keys != expected:
            raise ValueError(f"{path} is not an intent head ensemble: use a file saved by one")
        blocks = int(json.loads(metadata["blocks"]))
        members = tuple(
            IntentHead(blocks, **{name: handle.get_tensor(f"{index}.{name}") for name in _TENSORS})
            for index in range(count)
        )
    return IntentHeadEnsemble(members)


@dataclass(frozen=True)
class IntentHeadConfig:
    intent_blocks: int = field(
        default=14,
        metadata={
            "help": "decoder blocks below the intent head (chosen on generated data: fitted "
            "on seed 0, compared on the dev split, seed 777; 14 read the side of 91% of its "
            "straightforward instructions, 6 85%, with the worst task and side at 83% / 72%)"
        },
    )
    intent_examples: int = field(
        default=8000,
        metadata={
            "help": "intent-probability prompts fitted on, one per generated instruction: the "
            "adapter's pool, continued by its generator beyond --instructions (8000 put 0.86 "
            "on the intended side of dev instructions, 2400 0.77; 24000 did no better)"
        },
    )
    intent_rank: int = field(default=4, metadata={"help": "rank of the match score"})
    intent_steps: int = field(
        default=1500, metadata={"help": "full-batch optimiser steps, at most"}
    )
    intent_learning_rate: float = field(default=1e-2, metadata={"help": "AdamW learning rate"})
    intent_weight_decay: float = field(default=0.1, metadata={"help": "AdamW weight decay"})
    intent_validation: float = field(
        default=0.2,
        metadata={"help": "share of the prompts held out to stop on (the best validation loss)"},
    )
    intent_fits: int = field(
        default=3,
        metadata={
            "help": "fits of the head, with fit seeds seed, seed + 1, ...; more than one ships "
            "their mean (three ruled out the named side of 0.6% of straightforward dev "
            "instructions, one 2.9%)"
        },
    )

    def __post_init__(self) -> None:
        at_least("intent_blocks", self.intent_blocks, 1)
        at_least("intent_examples", self.intent_examples, 5)
        at_least("intent_rank", self.intent_rank, 1)
        at_least("intent_steps", self.intent_steps, 1)
        at_least("intent_fits", self.intent_fits, 1)
        open_unit("intent_validation", self.intent_validation)
        for name in ("intent_learning_rate", "intent_weight_decay"):
            if not getattr(self, name) >= 0:
                raise SettingError(name, getattr(self, name), "must not be negative")


@dataclass(frozen=True)
class IntentHeadFit:
    head: IntentHead
    training_loss: float
    validation_loss: float
    """The lowest, at which the head was kept."""
    best_step: int


CHECK_EVERY = 10
"""Optimiser steps between two validation checks."""


def fit_intent_head(
    features: Sequence[IntentFeatures],
    targets: Sequence[Sequence[float]],
    config: IntentHeadConfig,
    *,
    seed: int = 0,
) -> IntentHeadFit:
    """Fit by full-batch AdamW on the cross-entropy between each prompt's intent distribution
    and its target, keeping the parameters of the lowest loss on a held-out share of the
    prompts (the match scores fit the training prompts far better than new ones, so without
    the stop they grow overconfident); deterministic given ``seed``.

    Prompts may list different numbers of intents; each is a softmax over its own."""
    import torch

    if len(features) < 5 or len(features) != len(targets):
        raise ValueError(f"{len(features)} feature sets for {len(targets)} targets (at least 5)")
    shares = []
    for f, t in zip(features, targets, strict=True):
        target = np.asarray(t, dtype=np.float64)
        if target.shape != (len(f.lines),) or not target.sum() > 0 or (target < 0).any():
            raise ValueError(
                f"a target of shape {target.shape} does not fit {len(f.lines)} intents"
            )
        shares.append(target / target.sum())
    order = np.random.default_rng(seed).permutation(len(features))
    n_held = max(1, round(config.intent_validation * len(features)))
    held, fitted = order[:n_held], order[n_held:]
    instructions = np.stack([f.instruction for f in features]).astype(np.float32)
    lines = np.concatenate([f.lines for f in features]).astype(np.float32)
    counts = np.array([len(f.lines) for f in features])
    owner = np.repeat(np.arange(len(features)), counts)
    line_fitted = np.isin(owner, fitted)
    i_mean, i_scale = instructions[fitted].mean(0), instructions[fitted].std(0) + 1e-4
    l_mean, l_scale = lines[line_fitted].mean(0), lines[line_fitted].std(0) + 1e-4
    m = torch.from_numpy((instructions - i_mean) / i_scale)
    x = torch.from_numpy((lines - l_mean) / l_scale)
    share = torch.from_numpy(np.concatenate(shares).astype(np.float32))
    owners = torch.from_numpy(owner)
    size = torch.from_numpy(counts.astype(np.float32))
    generator = torch.Generator().manual_seed(seed)
    width, rank = instructions.shape[1], config.intent_rank
    u = (0.01 * torch.randn(width, rank, generator=generator)).requires_grad_()
    v = (0.01 * torch.randn(width, rank, generator=generator)).requires_grad_()
    w = torch.zeros(width, requires_grad=True)
    b = torch.zeros(1, requires_grad=True)
    parameters = [u, v, w, b]
    optimiser = torch.optim.AdamW(
        parameters, lr=config.intent_learning_rate, weight_decay=config.intent_weight_decay
    )
    n = len(features)

    def losses() -> torch.Tensor:
        """Each prompt's cross-entropy against its target."""
        scores = ((x @ v) * (m @ u)[owners]).sum(-1)
        top, summed = group_normalisers(scores, owners, n)
        matched = torch.exp(scores - top[owners]) / summed[owners]
        gate = torch.sigmoid(m @ w + b)[owners]
        probability = (1 - gate) * matched + gate / size[owners]
        per_line = -share * torch.log(probability.clamp_min(1e-12))
        return torch.zeros(n).index_add(0, owners, per_line)

    held_index, fitted_index = torch.from_numpy(held), torch.from_numpy(fitted)
    best = (math.inf, [p.detach().clone() for p in parameters], 0, math.inf)
    for step in range(1, config.intent_steps + 1):
        optimiser.zero_grad()
        loss = losses()[fitted_index].mean()
        loss.backward()  # type: ignore[no-untyped-call]
        optimiser.step()
        if step % CHECK_EVERY == 0 or step == config.intent_steps:
            with torch.no_grad():
                all_losses = losses()
                validation = float(all_losses[held_index].mean())
                if validation < best[0]:
                    training = float(all_losses[fitted_index].mean())
                    best = (validation, [p.detach().clone() for p in parameters], step, training)
    validation, kept, best_step, training = best
    head = IntentHead(
        config.intent_blocks,
        i_mean,
        i_scale.astype(np.float32),
        l_mean,
        l_scale.astype(np.float32),
        *(p.numpy().astype(np.float32) for p in kept),
    )
    return IntentHeadFit(head, training, validation, best_step)
