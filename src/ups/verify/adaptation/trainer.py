"""Training the verifier's LoRA adapter on generated examples, on one CPU thread.

What makes it affordable here (measured, see the README): the base model is held in bfloat16
on CPUs with AMX (several times faster than float32 there; ``dtype="float32"`` on the others,
which emulate bfloat16 and run a training pass 5-13x slower in it), only the top
layers carry adapters, the frozen lower layers run without gradients once per example and their
output is kept for the later epochs, and logits are computed at the answer positions only. The
loss is the cross-entropy of the reply and its end-of-turn token, the prompt masked out.

Deterministic given the seed on one thread; resumable: a checkpoint (adapter, optimiser and
schedule state, position in the epoch) is written every ``checkpoint_every`` optimiser steps,
and a rerun continues from it with exactly the examples and updates it would have made.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from ups.config import SettingError, at_least, one_of
from ups.verify.adaptation.examples import Example
from ups.verify.adaptation.lora import (
    ATTENTION,
    MLP,
    LoRALinear,
    adapter_state,
    add_adapters,
    save_adapter,
)
from ups.verify.backends.base import Message
from ups.verify.backends.decoder import DTYPES
from ups.verify.backends.spec import LOCAL_DTYPES
from ups.verify.paths import ADAPTER_FILE

CHECKPOINT_FILE = "checkpoint.pt"


@dataclass(frozen=True)
class AdapterConfig:
    init_seed: int = field(default=0, metadata={"help": "seed of the adapter's initialisation"})
    top_layers: int = field(default=4, metadata={"help": "decoder layers (from the top) adapted"})
    rank: int = field(default=16, metadata={"help": "LoRA rank"})
    alpha: float = field(default=32.0, metadata={"help": "LoRA alpha (scale = alpha / rank)"})
    learning_rate: float = field(default=3e-3, metadata={"help": "peak learning rate (AdamW)"})
    epochs: int = field(default=2, metadata={"help": "passes over the examples"})
    accumulation: int = field(default=8, metadata={"help": "examples per optimiser step"})
    warmup_steps: int = field(default=10, metadata={"help": "linear warm-up, optimiser steps"})
    checkpoint_every: int = field(default=50, metadata={"help": "optimiser steps between saves"})
    dtype: str = field(
        default="bfloat16",
        metadata={
            "help": "the frozen base model's weights: bfloat16 (fast with AMX, as the shipped "
            "adapter was trained) or float32 (5-13x faster on CPUs without native bfloat16)"
        },
    )
    value_weight: float = field(
        default=1.0,
        metadata={
            "help": "loss weight of the reply's digit tokens (the reported numbers) relative "
            "to the other tokens"
        },
    )
    targets: tuple[str, ...] = ATTENTION + MLP

    def __post_init__(self) -> None:
        at_least("top_layers", self.top_layers, 1)
        at_least("rank", self.rank, 1)
        at_least("epochs", self.epochs, 1)
        at_least("accumulation", self.accumulation, 1)
        at_least("checkpoint_every", self.checkpoint_every, 1)
        for name in ("learning_rate", "value_weight"):
            if not getattr(self, name) > 0:
                raise SettingError(name, getattr(self, name), "must be positive")
        one_of("dtype", self.dtype, LOCAL_DTYPES)


@dataclass(frozen=True)
class TrainingReport:
    adapter: Path
    steps: int
    resumed_from: int
    final_loss: float
    seconds: float
    tokens_per_second: float
    losses: list[tuple[int, float]]
    """(optimiser step, mean loss over the examples of that step)."""


class EncodedExample:
    """Token ids of prompt + reply + end of turn, where the reply starts, and which reply
    tokens are digits (those that write the reported numbers)."""

    def __init__(self, ids: list[int], prompt_length: int, digits: list[bool]) -> None:
        self.ids = ids
        self.prompt_length = prompt_length
        self.digits = digits

    def loss(self, logprobs: torch.Tensor, value_weight: float) -> torch.Tensor:
        """The reply's cross-entropy, its digit tokens weighted ``value_weight``.

        Why weight them: in a probability reply only the digits carry the decision, and with
        every format token predicted for free, a model at chance between three options sits at
        a mean token loss of ln(3) / 24 = 0.046 nats, below what reads as converged.
        """
        if value_weight == 1.0:
            return -logprobs.mean()
        weights = torch.tensor([value_weight if d else 1.0 for d in self.digits])
        return -(logprobs * weights).sum() / weights.sum()


def encode_examples(tokenizer: Any, examples: Sequence[Example]) -> list[EncodedExample]:
    end = int(tokenizer.convert_tokens_to_ids("<|im_end|>"))
    encoded = []
    for example in examples:
        prompt = chat_ids(tokenizer, example.messages)
        reply = [int(i) for i in tokenizer.encode(example.answer, add_special_tokens=False)]
        digits = [tokenizer.decode([i]).strip().isdigit() for i in reply] + [False]
        encoded.append(EncodedExample(prompt + reply + [end], len(prompt), digits))
    return encoded


def chat_ids(tokenizer: Any, messages: Sequence[Message]) -> list[int]:
    """The prompt exactly as the local backend sends it (chat template, generation prompt)."""
    encoded = tokenizer.apply_chat_template(
        [m.to_dict() for m in messages], add_generation_prompt=True, return_dict=True
    )
    return [int(i) for i in encoded["input_ids"]]


class SplitModel:
    """A causal LM run in two parts: frozen lower layers, adapted upper layers."""

    def __init__(self, model: Any, split: int) -> None:
        self.model = model
        self.decoder = model.model
        self.split = split

    def _positions(self, hidden: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        positions = torch.arange(hidden.shape[1]).unsqueeze(0)
        cos, sin = self.decoder.rotary_emb(hidden, position_ids=positions)
        return cos, sin

    def _run(self, hidden: torch.Tensor, start: int, end: int) -> torch.Tensor:
        embeddings = self._positions(hidden)
        for layer in self.decoder.layers[start:end]:
            hidden = layer(hidden, attention_mask=None, position_embeddings=embeddings)
        return hidden

    @torch.no_grad()
    def lower(self, ids: list[int]) -> torch.Tensor:
        hidden = self.decoder.embed_tokens(torch.tensor([ids]))
        return self._run(hidden, 0, self.split)

    def reply_logprobs(self, lower: torch.Tensor, example: EncodedExample) -> torch.Tensor:
        """Log-probabilities of each reply token (and the end of turn) given what precedes."""
        hidden = self._run(lower, self.split, len(self.decoder.layers))
        start, end = example.prompt_length - 1, len(example.ids) - 1
        hidden = self.decoder.norm(hidden[0, start:end])
        logits = self.model.lm_head(hidden).float()
        targets = torch.tensor(example.ids[example.prompt_length :])
        logprobs = torch.log_softmax(logits, dim=-1)
        return logprobs.gather(1, targets[:, None])[:, 0]


def load_base_model(directory: Path, dtype: str = "bfloat16") -> tuple[Any, Any]:
    """The base model in ``dtype`` with every weight frozen, and its tokenizer."""
    from transformers import AutoModelForCausalLM, AutoTokenizer

    tokenizer = AutoTokenizer.from_pretrained(directory)
    model: Any = AutoModelForCausalLM.from_pretrained(directory, dtype=DTYPES[dtype])
    model.eval()
    for parameter in model.parameters():
        parameter.requires_grad_(False)
    return model, tokenizer


def _schedule(config: AdapterConfig, total: int) -> Callable[[int], float]:
    def factor(step: int) -> float:
        warm = min(1.0, (step + 1) / config.warmup_steps)
        return warm * max(0.05, 1.0 - step / total)

    return factor


def train_adapter(
    examples: Sequence[Example],
    config: AdapterConfig,
    base_directory: Path,
    out: Path,
    *,
    on_step: Callable[[int, int, float], None] | None = None,
) -> TrainingReport:
    """Train (or resume) the adapter on ``examples``; writes ``out/adapter.safetensors``.

    ``on_step(step, total, loss)`` is called after every optimiser step (progress display).
    """
    torch.manual_seed(config.init_seed)
    model, tokenizer = load_base_model(base_directory, config.dtype)
    n_layers = len(model.model.layers)
    if config.top_layers > n_layers:
        raise ValueError(f"the model has {n_layers} layers, fewer than top_layers")
    split = n_layers - config.top_layers
    adapted = add_adapters(
        model, range(split, n_layers), config.targets, config.rank, config.alpha, config.init_seed
    )
    parameters = [p for module in adapted.values() for p in (module.lora_A, module.lora_B)]
    encoded = encode_examples(tokenizer, examples)
    per_epoch = math.ceil(len(encoded) / config.accumulation)
    total = per_epoch * config.epochs
    optimiser = torch.optim.AdamW(parameters, lr=config.learning_rate, weight_decay=0.0)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimiser, _schedule(config, total))
    state = _resume(out / CHECKPOINT_FILE, adapted, optimiser, scheduler)
    resumed_from = state["step"]
    losses: list[tuple[int, float]] = state["losses"]
    split_model = SplitModel(model, split)
    cache: dict[int, torch.Tensor] = {}
    started = time.perf_counter()
    tokens = 0
    step = resumed_from
    for epoch in range(config.epochs):
        order = list(range(len(encoded)))
        random.Random(config.init_seed * 1_000 + epoch).shuffle(order)
        batches = [
            order[i : i + config.accumulation] for i in range(0, len(order), config.accumulation)
        ]
        for batch_index, batch in enumerate(batches):
            if epoch * per_epoch + batch_index < step:
                continue  # done before the interruption
            batch_losses = []
            for i in batch:
                example = encoded[i]
                if i not in cache:
                    cache[i] = split_model.lower(example.ids)
                loss = example.loss(
                    split_model.reply_logprobs(cache[i], example), config.value_weight
                )
                (loss / len(batch)).backward()  # type: ignore[no-untyped-call]
                batch_losses.append(float(loss.detach()))
                tokens += len(example.ids)
            torch.nn.utils.clip_grad_norm_(parameters, 1.0)
            optimiser.step()
            scheduler.step()
            optimiser.zero_grad()
            step += 1
            losses.append((step, sum(batch_losses) / len(batch_losses)))
            if on_step is not None:
                on_step(step, total, losses[-1][1])
            if step % config.checkpoint_every == 0 or step == total:
                _checkpoint(out / CHECKPOINT_FILE, adapted, optimiser, scheduler, step, losses)
    seconds = time.perf_counter() - started
    adapter = save_adapter(adapted, out / ADAPTER_FILE, config.rank, config.alpha)
    recent = [loss for _, loss in losses[-per_epoch:]] or [float("nan")]
    return TrainingReport(
        adapter=adapter,
        steps=step,
        resumed_from=resumed_from,
        final_loss=sum(recent) / len(recent),
        seconds=seconds,
        tokens_per_second=tokens / seconds if seconds > 0 else 0.0,
        losses=losses,
    )


def _checkpoint(
    path: Path,
    adapted: dict[str, LoRALinear],
    optimiser: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    step: int,
    losses: list[tuple[int, float]],
) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".partial")
    torch.save(
        {
            "adapter": adapter_state(adapted),
            "optimiser": optimiser.state_dict(),
            "scheduler": scheduler.state_dict(),
            "step": step,
            "losses": losses,
        },
        partial,
    )
    partial.replace(path)  # a checkpoint is whole or absent, never torn


def _resume(
    path: Path,
    adapted: dict[str, LoRALinear],
    optimiser: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
) -> dict[str, Any]:
    if not path.exists():
        return {"step": 0, "losses": []}
    saved = torch.load(path, weights_only=False)
    with torch.no_grad():
        for name, module in adapted.items():
            module.lora_A.copy_(saved["adapter"][f"{name}.lora_A"])
            module.lora_B.copy_(saved["adapter"][f"{name}.lora_B"])
    optimiser.load_state_dict(saved["optimiser"])
    scheduler.load_state_dict(saved["scheduler"])
    return {"step": int(saved["step"]), "losses": [tuple(x) for x in saved["losses"]]}
