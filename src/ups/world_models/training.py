"""What fitting any learned world model to trajectories shares: training windows, and the
train -> save step with the metadata every saved model carries (resumable, via
:func:`ups.policies.training.train`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from torch import nn

from ups.policies.dataset import Trajectory
from ups.policies.training import LossFunction, TrainConfig, TrainResult, train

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


class SavableWorldModel(Protocol):
    @property
    def network(self) -> nn.Module: ...

    def save(self, directory: Path | str, metadata: dict[str, Any] | None = None) -> None: ...


def fit_and_save(
    model: SavableWorldModel,
    loss_fn: LossFunction,
    train_config: TrainConfig,
    out_dir: Path,
    *,
    trajectories: int,
    fine_tuned: bool,
    recipe: dict[str, Any],
    progress: bool = False,
) -> TrainResult:
    """Optimise ``model.network`` (resuming from ``out_dir``'s checkpoint) and save the model
    there with its training record; ``recipe`` holds what is particular to the model's loss."""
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
            **recipe,
            "trajectories": trajectories,
            "final_loss": result.final_loss,
            "fine_tuned": fine_tuned,
        },
    )
    return result
