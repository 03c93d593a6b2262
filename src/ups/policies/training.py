"""A deterministic, resumable training loop shared by the policy and the world model.

Everything random in a step (which samples form the minibatch, the diffusion noise, the
world model's latent samples) is drawn from two generators owned by the loop: a numpy one for
the minibatch indices and a torch one for tensors. Their states go into every checkpoint with
the weights, the optimiser, the learning-rate schedule and the EMA, so a run interrupted and
resumed produces the same bytes as one that never stopped, and two runs with the same seed,
versions and thread count (1) produce the same weights.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from diffusers.optimization import get_cosine_schedule_with_warmup
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from torch import nn

from ups.policies.ema import Ema, EmaConfig
from ups.records import append_record, read_records

LossFunction = Callable[[np.random.Generator, torch.Generator], torch.Tensor]
"""Draws a minibatch with the numpy generator and returns its loss (noise from the torch one)."""


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 20_000
    batch_size: int = 256
    learning_rate: float = 1e-4
    weight_decay: float = 1e-6
    warmup_steps: int = 500
    grad_clip: float = 1.0
    seed: int = 0
    checkpoint_every: int = 1_000
    log_every: int = 100
    ema: EmaConfig = field(default_factory=EmaConfig)


@dataclass(frozen=True)
class TrainResult:
    steps: int
    final_loss: float
    """Mean loss over the last logging interval."""
    resumed_from: int
    """Step the run resumed from (0 for a fresh run)."""


def make_progress() -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TextColumn("{task.fields[status]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )


def train(
    model: nn.Module,
    loss_fn: LossFunction,
    config: TrainConfig,
    *,
    checkpoint: Path,
    log: Path | None = None,
    ema: Ema | None = None,
    progress: bool = False,
    description: str = "training",
) -> TrainResult:
    """Optimise ``model`` for ``config.steps`` steps, resuming from ``checkpoint`` if it exists.

    ``checkpoint`` is rewritten every ``checkpoint_every`` steps and at the end; ``log`` gets one
    JSON line per ``log_every`` steps with the mean loss.
    """
    optimizer = torch.optim.AdamW(
        model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay
    )
    schedule = get_cosine_schedule_with_warmup(
        optimizer, num_warmup_steps=config.warmup_steps, num_training_steps=config.steps
    )
    rng = np.random.default_rng(config.seed)
    torch_rng = torch.Generator().manual_seed(config.seed)
    start = 0
    if checkpoint.exists():
        start = _restore(checkpoint, model, optimizer, schedule, rng, torch_rng, ema)
        if start > config.steps:
            raise ValueError(
                f"{checkpoint} is at step {start}, beyond the {config.steps} steps asked for"
            )
    model.train()
    window: list[float] = []
    # A run resumed after its last step reports the loss it logged then.
    logged = list(read_records(log)) if log is not None and start else []
    last_mean = float(logged[-1]["loss"]) if logged else float("nan")
    bar = make_progress() if progress else None
    task = (
        bar.add_task(description, total=config.steps, completed=start, status="") if bar else None
    )
    if bar:
        bar.start()
    try:
        for step in range(start, config.steps):
            loss = loss_fn(rng, torch_rng)
            if not torch.isfinite(loss):
                raise FloatingPointError(
                    f"{description}: loss became {loss.item()} at step {step}; lower the "
                    "learning rate or check the data for extreme values"
                )
            optimizer.zero_grad(set_to_none=True)
            loss.backward()  # type: ignore[no-untyped-call]
            nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            optimizer.step()
            schedule.step()
            if ema is not None:
                ema.update(model)
            window.append(float(loss.item()))
            done = step + 1
            if done % config.log_every == 0 or done == config.steps:
                last_mean = float(np.mean(window))
                window.clear()
                if log is not None:
                    append_record(log, {"step": done, "loss": last_mean})
                if bar is not None and task is not None:
                    bar.update(task, status=f"loss {last_mean:.4f}")
            if done % config.checkpoint_every == 0 or done == config.steps:
                _save(checkpoint, done, model, optimizer, schedule, rng, torch_rng, ema)
            if bar is not None and task is not None:
                bar.update(task, completed=done)
    finally:
        if bar is not None:
            bar.stop()
    model.eval()
    return TrainResult(steps=config.steps, final_loss=last_mean, resumed_from=start)


def _save(
    path: Path,
    step: int,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    schedule: torch.optim.lr_scheduler.LRScheduler,
    rng: np.random.Generator,
    torch_rng: torch.Generator,
    ema: Ema | None,
) -> None:
    state: dict[str, Any] = {
        "step": step,
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "schedule": schedule.state_dict(),
        "numpy_rng": rng.bit_generator.state,
        "torch_rng": torch_rng.get_state(),
        "ema": ema.state_dict() if ema is not None else None,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    torch.save(state, partial)
    os.replace(partial, path)


def _restore(
    path: Path,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    schedule: torch.optim.lr_scheduler.LRScheduler,
    rng: np.random.Generator,
    torch_rng: torch.Generator,
    ema: Ema | None,
) -> int:
    state = torch.load(path, weights_only=False)
    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    schedule.load_state_dict(state["schedule"])
    rng.bit_generator.state = state["numpy_rng"]
    torch_rng.set_state(state["torch_rng"])
    if ema is not None:
        if state["ema"] is None:
            raise ValueError(f"{path} was written without EMA weights; delete it to retrain")
        ema.load_state_dict(state["ema"])
    step: int = state["step"]
    return step
