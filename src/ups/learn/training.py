"""Training the residual policy and the gate from intervention records.

One call trains both, each with the shared deterministic loop
(:func:`ups.policies.training.train`: resumable, progress, one log line per validation) on the
same split of whole records, stopping early on the held-out loss and keeping the best
weights. The paper's settings are the defaults (batch 64, lr 1e-4, 10 000 iterations,
dropout 0.2); early stopping matters because intervention data is small (tens of
trajectories). The output folder holds ``residual/`` and ``gate/`` (model, manifest,
checkpoint, log) and ``training_curves.png``; a rerun on the same data and config loads what
is there, and a rerun on other data refuses rather than mixing the two.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ups.config import at_least, open_unit
from ups.learn.data import CorrectionData, describe
from ups.learn.metrics import gate_metrics, residual_metrics
from ups.learn.models import (
    MANIFEST_FILE,
    CorrectionModel,
    GatingClassifier,
    ResidualPolicy,
    read_manifest,
)
from ups.learn.networks import CorrectionNetworkConfig
from ups.policies.normalizer import MinMaxNormalizer
from ups.policies.training import TrainConfig, TrainResult, Validation, train
from ups.records import read_records
from ups.steer.interventions import InterventionRecord

CHECKPOINT_FILE = "checkpoint.pt"
LOG_FILE = "train_log.jsonl"
CURVES_FILE = "training_curves.png"
RESIDUAL_DIR = "residual"
GATE_DIR = "gate"


@dataclass(frozen=True)
class LearnConfig:
    batch_size: int = field(default=64, metadata={"help": "minibatch size"})
    learning_rate: float = field(default=1e-4, metadata={"help": "AdamW learning rate"})
    iterations: int = field(default=10_000, metadata={"help": "maximum optimiser steps"})
    validation_fraction: float = field(
        default=0.2, metadata={"help": "share of the records held out for early stopping"}
    )
    validate_every: int = field(default=250, metadata={"help": "steps between validations"})
    patience: int = field(
        default=8, metadata={"help": "validations without improvement before stopping"}
    )
    gate_threshold: float = field(
        default=0.5, metadata={"help": "gate probability above which the residual applies"}
    )
    gate_unmonitored: bool = field(
        default=False,
        metadata={
            "help": "the gate also learns 'no intervention' from records nobody monitored "
            "(phases the robot executed unasked), as the paper's does"
        },
    )
    training_seed: int = field(
        default=0, metadata={"help": "seed of the validation split, weights and batches"}
    )
    network: CorrectionNetworkConfig = field(default_factory=CorrectionNetworkConfig)

    def __post_init__(self) -> None:
        at_least("batch_size", self.batch_size, 1)
        at_least("iterations", self.iterations, 1)
        at_least("validate_every", self.validate_every, 1)
        at_least("patience", self.patience, 1)
        open_unit("validation_fraction", self.validation_fraction)
        open_unit("gate_threshold", self.gate_threshold)
        if self.learning_rate <= 0:
            raise ValueError(f"learning_rate must be positive, got {self.learning_rate}")

    def train_config(self, seed: int) -> TrainConfig:
        return TrainConfig(
            steps=self.iterations,
            batch_size=self.batch_size,
            learning_rate=self.learning_rate,
            weight_decay=1e-6,
            warmup_steps=0,
            grad_clip=1.0,
            seed=seed,
            checkpoint_every=self.validate_every,
            log_every=self.validate_every,
        )


@dataclass(frozen=True)
class Corrections:
    """A trained residual and gate, with what their manifests say."""

    residual: ResidualPolicy
    gate: GatingClassifier
    manifests: dict[str, dict[str, Any]]


def corrections_problem(directory: Path) -> str | None:
    """Why ``directory`` is not a residual + gate folder (None when it is), checked before
    anything is loaded so that a wrong path fails in one line."""
    for part in (RESIDUAL_DIR, GATE_DIR):
        if not (directory / part / MANIFEST_FILE).is_file():
            return f"has no {part}/{MANIFEST_FILE}: train it with `ups learn train`"
    return None


def load_corrections(directory: Path) -> Corrections:
    """The residual and gate that :func:`train_corrections` wrote to ``directory``."""
    residual = ResidualPolicy.load(directory / RESIDUAL_DIR)
    gate = GatingClassifier.load(directory / GATE_DIR)
    return Corrections(
        residual,
        gate,
        {
            RESIDUAL_DIR: read_manifest(directory / RESIDUAL_DIR),
            GATE_DIR: read_manifest(directory / GATE_DIR),
        },
    )


def check_learnable(data: CorrectionData, config: LearnConfig) -> None:
    """Fail before any training when the data cannot teach both models."""
    if not data.flags.any():
        raise ValueError(
            "no step of the records is flagged as an intervention: the residual has nothing "
            "to learn; record executions in which the human took over"
        )
    if data.gate_steps(config.gate_unmonitored).flags.all():
        raise ValueError(
            "every monitored step of the records is an intervention: the gate needs steps "
            "where a person (or a trigger) watched and let the robot act as well; record whole "
            "supervised executions, not only the person's steps"
        )


def learnable_data(records: Sequence[InterventionRecord], config: LearnConfig) -> CorrectionData:
    """The records as training data, or a ValueError saying why they cannot teach both
    models: what every caller checks before any training starts."""
    data = CorrectionData.from_records(records)
    check_learnable(data, config)
    data.split(config.validation_fraction, config.training_seed)
    return data


def train_corrections(
    records: Sequence[InterventionRecord],
    config: LearnConfig,
    out_dir: Path,
    *,
    obs_normalizer: MinMaxNormalizer | None = None,
    action_normalizer: MinMaxNormalizer | None = None,
    progress: bool = False,
) -> Corrections:
    """Train (or resume, or load) the residual and the gate on ``records``.

    ``obs_normalizer`` / ``action_normalizer``: the base policy's, when it has them (else
    fitted on the records).
    """
    data = learnable_data(records, config)
    fingerprint = data.sha256()
    _check_same_data(out_dir, fingerprint)
    training, validation = data.split(config.validation_fraction, config.training_seed)
    obs_norm = obs_normalizer or MinMaxNormalizer.fit(data.observations)
    action_norm = action_normalizer or MinMaxNormalizer.fit(data.base_actions)
    if obs_norm.dim != data.obs_dim or action_norm.dim != data.action_dim:
        raise ValueError(
            f"the normalisers are for ({obs_norm.dim}, {action_norm.dim}) but the records hold "
            f"({data.obs_dim}, {data.action_dim}) observations and actions: use the base "
            "policy the interventions were recorded with"
        )
    common = {
        "data": describe(data),
        "split": {
            "seed": config.training_seed,
            "training_records": training.n_records,
            "validation_records": validation.n_records,
        },
        "learn_config": asdict(config),
    }
    residual = ResidualPolicy.build(
        config.network,
        obs_norm,
        action_norm,
        seed=config.training_seed,
        delta_normalizer=MinMaxNormalizer.fit_about_zero(training.deltas[training.flags]),
    )
    gate = GatingClassifier.build(
        config.network,
        obs_norm,
        action_norm,
        seed=config.training_seed + 1,
        threshold=config.gate_threshold,
    )
    _fit(
        residual,
        _residual_loss(residual, training, config.batch_size),
        _residual_loss(residual, validation, None),
        lambda: residual_metrics(residual, validation),
        config,
        out_dir / RESIDUAL_DIR,
        common,
        progress,
    )
    gate_training = training.gate_steps(config.gate_unmonitored)
    gate_validation = validation.gate_steps(config.gate_unmonitored)
    weight = positive_weight(gate_training)
    _fit(
        gate,
        _gate_loss(gate, gate_training, config.batch_size, weight),
        _gate_loss(gate, gate_validation, None, weight),
        lambda: gate_metrics(gate, gate_validation),
        config,
        out_dir / GATE_DIR,
        common,
        progress,
    )
    plot_training_curves(out_dir)
    return load_corrections(out_dir)


BatchLoss = Callable[[np.random.Generator, torch.Generator], torch.Tensor]


def _residual_loss(model: ResidualPolicy, data: CorrectionData, batch: int | None) -> BatchLoss:
    """Minibatch loss (``batch``) or the whole set's (None) over the intervened steps."""
    steps = data.select(data.flags)
    obs, actions = model.inputs(steps.observations, steps.base_actions)
    targets = model.targets(steps.deltas)

    def loss(rng: np.random.Generator, generator: torch.Generator) -> torch.Tensor:
        if batch is None:
            return model.loss(obs, actions, targets)
        rows = torch.from_numpy(rng.integers(0, len(steps), batch))
        return model.loss(obs[rows], actions[rows], targets[rows], generator)

    return loss


def positive_weight(data: CorrectionData) -> float:
    """Negatives / positives of the training steps: with it, the missed interventions weigh
    as much in the loss, overall, as all the false alarms."""
    positives = max(int(data.flags.sum()), 1)
    return (len(data) - positives) / positives


def _gate_loss(
    model: GatingClassifier, data: CorrectionData, batch: int | None, pos_weight: float
) -> BatchLoss:
    """Weighted BCE over every step (both flags)."""
    obs, actions = model.inputs(data.observations, data.base_actions)
    flags = torch.from_numpy(data.flags.astype(np.float32))

    def loss(rng: np.random.Generator, generator: torch.Generator) -> torch.Tensor:
        if batch is None:
            return model.loss(obs, actions, flags, pos_weight)
        rows = torch.from_numpy(rng.integers(0, len(data), batch))
        return model.loss(obs[rows], actions[rows], flags[rows], pos_weight, generator)

    return loss


def _fit(
    model: CorrectionModel,
    batch_loss: BatchLoss,
    held_out_loss: BatchLoss,
    metrics: Callable[[], dict[str, float]],
    config: LearnConfig,
    directory: Path,
    common: dict[str, Any],
    progress: bool,
) -> None:
    if (directory / MANIFEST_FILE).is_file():
        return  # trained by an earlier run on the same data (checked by the caller)
    unused = np.random.default_rng(0), torch.Generator()
    result: TrainResult = train(
        model.network,
        batch_loss,
        config.train_config(common["split"]["seed"]),
        checkpoint=directory / CHECKPOINT_FILE,
        log=directory / LOG_FILE,
        progress=progress,
        description=f"training the {model.KIND}",
        validation=Validation(
            lambda: float(held_out_loss(*unused).item()), config.validate_every, config.patience
        ),
    )
    model.save(
        directory,
        {
            **common,
            "result": asdict(result),
            "validation_metrics": metrics(),
        },
    )


def _check_same_data(out_dir: Path, fingerprint: str) -> None:
    for name in (RESIDUAL_DIR, GATE_DIR):
        path = out_dir / name / MANIFEST_FILE
        if path.is_file():
            stored = read_manifest(path.parent)["data"]["sha256"]
            if stored != fingerprint:
                raise ValueError(
                    f"{out_dir} holds models trained on other intervention data (sha256 "
                    f"{stored[:12]}..., these records {fingerprint[:12]}...): choose another "
                    "output folder"
                )


def plot_training_curves(out_dir: Path) -> Path:
    """Training and validation loss of both models, beside them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for axis, name in zip(axes, (RESIDUAL_DIR, GATE_DIR), strict=True):
        log = list(read_records(out_dir / name / LOG_FILE))
        for key, label in (("loss", "training"), ("validation_loss", "validation")):
            points = [(r["step"], r[key]) for r in log if key in r]
            if points:
                axis.plot(*zip(*points, strict=True), label=label)
        manifest = read_manifest(out_dir / name)
        best = manifest["result"].get("best_step")
        if best is not None:
            axis.axvline(best, color="grey", linestyle=":", label=f"kept (step {best})")
        axis.set_title(f"{name} ({'MSE, normalised' if name == RESIDUAL_DIR else 'weighted BCE'})")
        axis.set_xlabel("step")
        axis.legend(fontsize=8)
    figure.tight_layout()
    path = out_dir / CURVES_FILE
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
