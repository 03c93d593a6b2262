"""Early stopping in the shared training loop: best weights kept, the stop survives a resume."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from ups.policies.training import LossFunction, TrainConfig, Validation, train
from ups.records import read_records


def _model() -> nn.Linear:
    torch.manual_seed(0)
    return nn.Linear(1, 1)


def _loss(model: nn.Linear) -> LossFunction:
    def loss(rng: np.random.Generator, generator: torch.Generator) -> torch.Tensor:
        x = torch.from_numpy(rng.normal(size=(8, 1)).astype(np.float32))
        return ((model(x) - 2 * x) ** 2).mean()

    return loss


class ScriptedValidation:
    """Returns the scripted losses in turn and remembers the weight at each evaluation."""

    def __init__(self, model: nn.Linear, losses: list[float]) -> None:
        self.model, self.losses, self.seen = model, list(losses), []

    def __call__(self) -> float:
        self.seen.append(float(self.model.weight.item()))
        return self.losses.pop(0)


CONFIG = TrainConfig(steps=100, batch_size=8, learning_rate=0.05, warmup_steps=0, log_every=10)


def test_training_stops_after_patience_evaluations_and_keeps_the_best(tmp_path: Path) -> None:
    model = _model()
    # the initial weights (step 0) first; best at step 30, then 3 without improvement: stop at 60
    scripted = ScriptedValidation(model, [4.0, 3.0, 2.0, 1.0, 1.5, 1.0, 2.0, 9.0])
    result = train(
        model,
        _loss(model),
        CONFIG,
        checkpoint=tmp_path / "ckpt.pt",
        log=tmp_path / "log.jsonl",
        validation=Validation(scripted, every=10, patience=3),
    )
    assert (result.steps, result.best_step, result.best_validation_loss) == (60, 30, 1.0)
    assert model.weight.item() == scripted.seen[3]
    logged = [
        (r["step"], r["validation_loss"])
        for r in read_records(tmp_path / "log.jsonl")
        if "validation_loss" in r
    ]
    assert logged == [(0, 4.0), (10, 3.0), (20, 2.0), (30, 1.0), (40, 1.5), (50, 1.0), (60, 2.0)]
    # resuming a stopped run trains no further and ends with the same best weights
    again = _model()
    resumed = train(
        again,
        _loss(again),
        CONFIG,
        checkpoint=tmp_path / "ckpt.pt",
        validation=Validation(ScriptedValidation(again, []), every=10, patience=3),
    )
    assert (resumed.resumed_from, resumed.best_step) == (60, 30)
    assert again.weight.item() == scripted.seen[3]


def test_a_model_no_step_improves_ends_with_its_initial_weights(tmp_path: Path) -> None:
    model = _model()
    initial = model.weight.item()
    scripted = ScriptedValidation(model, [1.0, 2.0, 3.0])
    result = train(
        model,
        _loss(model),
        CONFIG,
        checkpoint=tmp_path / "ckpt.pt",
        validation=Validation(scripted, every=10, patience=2),
    )
    assert (result.steps, result.best_step, result.best_validation_loss) == (20, 0, 1.0)
    assert scripted.seen[0] == initial != scripted.seen[1]
    assert model.weight.item() == initial


def test_validation_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="at least 1"):
        Validation(lambda: 0.0, every=0, patience=1)
