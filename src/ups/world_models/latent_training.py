"""Fit the latent world model to trajectories (demos and policy rollouts), resumably."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch

from ups.policies.dataset import Trajectory
from ups.policies.normalizer import MinMaxNormalizer
from ups.policies.training import TrainConfig, TrainResult, train
from ups.world_models.latent import LatentWorldModel, LatentWorldModelConfig, sequence_loss

CHECKPOINT_FILE = "checkpoint.pt"
LOG_FILE = "train_log.jsonl"


@dataclass(frozen=True)
class SequenceWindows:
    """Every window of ``length`` consecutive steps of a set of trajectories, gathered lazily.

    A trajectory shorter than ``length`` yields one window padded by repeating its last step,
    which teaches the model that a finished episode stays where it is. With ``front_padding``
    p, each trajectory also starts with p copies of its first step: that is the history a
    fresh episode gives :meth:`~ups.world_models.latent.LatentWorldModel.start` (its first
    observation repeated), which would otherwise never occur in training. The padded steps sit
    where the model's hidden actions are, so their action values never matter. Only start
    indices are stored: 600 trajectories of windows would be most of a gigabyte if
    materialised.
    """

    observations: npt.NDArray[np.float32]
    """All (front-padded) trajectories' observations concatenated, (sum L, D)."""
    actions: npt.NDArray[np.float32]
    starts: npt.NDArray[np.int64]
    """Index of each window's first step in the concatenated arrays."""
    lasts: npt.NDArray[np.int64]
    """Index of the last step of each window's trajectory (the padding value)."""
    length: int

    @classmethod
    def from_trajectories(
        cls, trajectories: Sequence[Trajectory], length: int, front_padding: int = 0
    ) -> SequenceWindows:
        starts, lasts, observations, actions = [], [], [], []
        offset = 0
        for trajectory in trajectories:
            padded = front_padding + len(trajectory)
            observations.append(_repeat_first(trajectory.observations, front_padding))
            actions.append(_repeat_first(trajectory.actions, front_padding))
            count = max(padded - length, 0) + 1
            starts.append(offset + np.arange(count))
            lasts.append(np.full(count, offset + padded - 1))
            offset += padded
        return cls(
            observations=np.concatenate(observations),
            actions=np.concatenate(actions),
            starts=np.concatenate(starts),
            lasts=np.concatenate(lasts),
            length=length,
        )

    def __len__(self) -> int:
        return int(self.starts.shape[0])

    def gather(
        self, windows: npt.NDArray[np.int64]
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
        """Observations (B, L, D) and actions (B, L, A) of the windows numbered ``windows``."""
        index = self.starts[windows, None] + np.arange(self.length)[None, :]
        index = np.minimum(index, self.lasts[windows, None])
        return self.observations[index], self.actions[index]


def _repeat_first(steps: npt.NDArray[np.float32], copies: int) -> npt.NDArray[np.float32]:
    return np.concatenate([np.repeat(steps[:1], copies, axis=0), steps])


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

    result = train(
        model.network,
        loss_fn,
        train_config,
        checkpoint=out_dir / CHECKPOINT_FILE,
        log=out_dir / LOG_FILE,
        progress=progress,
        description="world model",
    )
    model.network.eval()
    model.save(
        out_dir,
        metadata={
            "train": asdict(train_config),
            "sequence_length": sequence_length,
            "trajectories": len(trajectories),
            "final_loss": result.final_loss,
            "fine_tuned": initial is not None,
        },
    )
    return model, result
