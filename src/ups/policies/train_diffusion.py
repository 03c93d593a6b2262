"""Fit a diffusion policy to demonstrations: normalizers, windows, EMA, checkpoints."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from ups.policies.dataset import ChunkWindows, Trajectory
from ups.policies.diffusion import DiffusionPolicy, DiffusionPolicyConfig
from ups.policies.ema import Ema
from ups.policies.normalizer import MinMaxNormalizer
from ups.policies.training import TrainConfig, TrainResult, train

CHECKPOINT_FILE = "checkpoint.pt"
LOG_FILE = "train_log.jsonl"


def train_diffusion_policy(
    trajectories: Sequence[Trajectory],
    config: DiffusionPolicyConfig,
    train_config: TrainConfig,
    out_dir: Path,
    *,
    progress: bool = False,
) -> tuple[DiffusionPolicy, TrainResult]:
    """Train on ``trajectories`` and save the EMA policy to ``out_dir`` (resumes a checkpoint).

    The saved weights are a pure function of the data, the two configs and the library
    versions when torch runs on one thread.
    """
    if not trajectories:
        raise ValueError("no trajectories to train on")
    dims = {(t.observations.shape[1], t.actions.shape[1]) for t in trajectories}
    if dims != {(config.obs_dim, config.action_dim)}:
        raise ValueError(
            f"trajectories have (obs, action) sizes {sorted(dims)}, the config expects "
            f"({config.obs_dim}, {config.action_dim})"
        )
    policy = DiffusionPolicy.create(
        config,
        MinMaxNormalizer.fit(np.concatenate([t.observations for t in trajectories])),
        MinMaxNormalizer.fit(np.concatenate([t.actions for t in trajectories])),
        seed=train_config.seed,
    )
    windows = ChunkWindows.from_trajectories(
        trajectories, config.obs_horizon, config.prediction_horizon
    )
    observations = torch.from_numpy(windows.observations)
    actions = torch.from_numpy(windows.actions)
    ema = Ema(policy.denoiser, train_config.ema)

    def loss_fn(rng: np.random.Generator, torch_rng: torch.Generator) -> torch.Tensor:
        index = torch.from_numpy(rng.integers(0, len(windows), size=train_config.batch_size))
        return policy.loss(observations[index], actions[index], torch_rng)

    result = train(
        policy.denoiser,
        loss_fn,
        train_config,
        checkpoint=out_dir / CHECKPOINT_FILE,
        log=out_dir / LOG_FILE,
        ema=ema,
        progress=progress,
        description="diffusion policy",
    )
    trained = DiffusionPolicy(config, ema.model, policy.obs_normalizer, policy.action_normalizer)
    trained.save(
        out_dir,
        metadata={
            "train": asdict(train_config),
            "trajectories": len(trajectories),
            "windows": len(windows),
            "final_loss": result.final_loss,
        },
    )
    return trained, result
