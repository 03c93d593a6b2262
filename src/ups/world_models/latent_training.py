"""Fit the latent world model to trajectories (demos and policy rollouts), resumably."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from ups.policies.dataset import Trajectory
from ups.policies.normalizer import MinMaxNormalizer
from ups.policies.training import TrainConfig, TrainResult
from ups.world_models.latent import LatentWorldModel, LatentWorldModelConfig, sequence_loss
from ups.world_models.training import SequenceWindows, fit_and_save


def train_latent_world_model(
    trajectories: Sequence[Trajectory],
    config: LatentWorldModelConfig,
    train_config: TrainConfig,
    sequence_length: int,
    out_dir: Path,
    *,
    initial: LatentWorldModel | None = None,
    progress: bool = False,
) -> tuple[LatentWorldModel, TrainResult]:
    """Train (or, from ``initial``, fine-tune) and save the model to ``out_dir``.

    Fine-tuning keeps the initial model's normalizers, so its latent space stays meaningful.
    """
    if not trajectories:
        raise ValueError("no trajectories to train on")
    if initial is None:
        model = LatentWorldModel.create(
            config,
            MinMaxNormalizer.fit(np.concatenate([t.observations for t in trajectories])),
            MinMaxNormalizer.fit(np.concatenate([t.actions for t in trajectories])),
            seed=train_config.seed,
        )
    else:
        if initial.config != config:
            raise ValueError("fine-tuning must keep the initial model's configuration")
        model = initial
    windows = SequenceWindows.from_trajectories(
        trajectories, sequence_length, front_padding=config.context - 1
    )
    normalised = replace(
        windows,
        observations=model.obs_normalizer.normalize(windows.observations),
        actions=model.action_normalizer.normalize(windows.actions),
    )

    def loss_fn(rng: np.random.Generator, torch_rng: torch.Generator) -> torch.Tensor:
        obs, actions = normalised.gather(
            rng.integers(0, len(windows), size=train_config.batch_size)
        )
        return sequence_loss(
            model.network, torch.from_numpy(obs), torch.from_numpy(actions), torch_rng
        ).total

    result = fit_and_save(
        model,
        loss_fn,
        train_config,
        out_dir,
        trajectories=len(trajectories),
        fine_tuned=initial is not None,
        recipe={"sequence_length": sequence_length},
        progress=progress,
    )
    return model, result
