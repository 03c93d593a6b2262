"""A deterministic, resumable training loop shared by the policy and the world model.

Everything random in a step (which samples form the minibatch, the diffusion noise, the
world model's latent samples) is drawn from two generators owned by the loop: a numpy one for
the minibatch indices and a torch one for tensors. Their states go into every checkpoint with
the weights, the optimiser, the learning-rate schedule and the EMA, so a run interrupted and
resumed produces the same bytes as one that never stopped, and two runs with the same seed,
versions and thread count (1) produce the same weights.

Models trained on little data (a residual policy on a few hundred intervention steps) overfit
long before their step budget: with a :class:`Validation`, the loop evaluates a held-out loss,
keeps the best weights and stops once the loss has not improved for ``patience`` evaluations.
The initial weights are evaluated too, before the first step, so that a model no step improves
on held-out data ends as it started (for a residual whose output starts at zero: no correction)
rather than as its least bad trained state. The early-stopping state is checkpointed too, so
a stopped or interrupted run resumes exactly as well.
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
class Validation:
    """A held-out loss to stop on: evaluated every ``every`` steps (and at the last one) with the
    model in eval mode and without gradients."""

    loss: Callable[[], float]
    every: int
    patience: int
    """Evaluations without improvement after which training stops."""

    def __post_init__(self) -> None:
        if self.every < 1 or self.patience < 1:
            raise ValueError(
                f"validation every and patience must be at least 1, got {self.every}, "
                f"{self.patience}"
            )


@dataclass
class _Best:
    """Early-stopping state: the best validation loss so far, its step and weights."""

    loss: float = float("inf")
    step: int = 0
    weights: dict[str, torch.Tensor] | None = None
    stale: int = 0
    """Evaluations since the last improvement."""
    stopped: bool = False

    def update(self, step: int, loss: float, model: nn.Module, patience: int) -> None:
        if loss < self.loss:
            self.loss, self.step, self.stale = loss, step, 0
            self.weights = {k: v.detach().clone() for k, v in model.state_dict().items()}
        else:
            self.stale += 1
            self.stopped = self.stale >= patience

    def state_dict(self) -> dict[str, Any]:
        return {
            "loss": self.loss,
            "step": self.step,
            "weights": self.weights,
            "stale": self.stale,
            "stopped": self.stopped,
        }


@dataclass(frozen=True)
class TrainResult:
    steps: int
    """Steps trained (fewer than configured when validation stopped the run early)."""
    final_loss: float
    """Mean loss over the last logging interval."""
    resumed_from: int
    """Step the run resumed from (0 for a fresh run)."""
    best_step: int | None = None
    """With validation: the step whose weights the model holds at the end."""
    best_validation_loss: float | None = None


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
    validation: Validation | None = None,
) -> TrainResult:
    """Optimise ``model`` for ``config.steps`` steps, resuming from ``checkpoint`` if it exists.

    ``checkpoint`` is rewritten every ``checkpoint_every`` steps and at the end; ``log`` gets one
    JSON line per ``log_every`` steps with the mean loss (and one per validation with
    ``validation_loss``). With ``validation`` the model ends with its best validated weights,
    the initial ones (step 0) among them.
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
    best = _Best()
    if checkpoint.exists():
        start = _restore(checkpoint, model, optimizer, schedule, rng, torch_rng, ema, best)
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
    done = start
    if validation is not None and start == 0:
        _evaluate(model, validation, best, 0, log)
    try:
        for step in range(start, config.steps):
            if best.stopped:
                break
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
            if validation is not None and (done % validation.every == 0 or done == config.steps):
                _evaluate(model, validation, best, done, log)
            if done % config.checkpoint_every == 0 or done == config.steps or best.stopped:
                _save(checkpoint, done, model, optimizer, schedule, rng, torch_rng, ema, best)
            if bar is not None and task is not None:
                bar.update(task, completed=done)
    finally:
        if bar is not None:
            bar.stop()
    model.eval()
    if validation is None:
        return TrainResult(steps=done, final_loss=last_mean, resumed_from=start)
    if best.weights is not None:
        model.load_state_dict(best.weights)
    return TrainResult(
        steps=done,
        final_loss=last_mean,
        resumed_from=start,
        best_step=best.step,
        best_validation_loss=best.loss,
    )


def _evaluate(
    model: nn.Module, validation: Validation, best: _Best, step: int, log: Path | None
) -> None:
    """The held-out loss of the weights after ``step`` steps, kept if best and logged."""
    model.eval()
    with torch.no_grad():
        loss = float(validation.loss())
    model.train()
    if not np.isfinite(loss):
        raise FloatingPointError(f"the validation loss became {loss}; check the held-out data")
    best.update(step, loss, model, validation.patience)
    if log is not None:
        append_record(log, {"step": step, "validation_loss": loss})


def _save(
    path: Path,
    step: int,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    schedule: torch.optim.lr_scheduler.LRScheduler,
    rng: np.random.Generator,
    torch_rng: torch.Generator,
    ema: Ema | None,
    best: _Best,
) -> None:
    state: dict[str, Any] = {
        "step": step,
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "schedule": schedule.state_dict(),
        "numpy_rng": rng.bit_generator.state,
        "torch_rng": torch_rng.get_state(),
        "ema": ema.state_dict() if ema is not None else None,
        "best": best.state_dict(),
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
    best: _Best,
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
    for name, value in state.get("best", {}).items():
        setattr(best, name, value)
    step: int = state["step"]
    return step
