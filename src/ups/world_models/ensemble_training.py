"""Fit the dynamics ensemble to trajectories (demos and policy rollouts), resumably."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from ups.policies.dataset import Trajectory
from ups.policies.normalizer import MinMaxNormalizer
from ups.policies.training import TrainConfig, TrainResult
from ups.world_models.ensemble import (
    EnsembleDynamics,
    EnsembleWorldModel,
    EnsembleWorldModelConfig,
    Scales,
    ensemble_transition,
    gated_transition,
    last_two,
)
from ups.world_models.training import SequenceWindows, fit_and_save

MIN_DELTA_STD = 1e-5
"""Floor of a dimension's change scale (a dimension that never moves in the data)."""

MOVING_THRESHOLD = 0.05
"""A moving group moved in a step when one of its dimensions changed by more than this many of
its typical changes (:class:`Scales`). On the simulated task an object at rest changes by about
1e-6 of them and a carried one by about 1, so the label is the same anywhere in 0.01-0.1."""


def fit_scales(trajectories: Sequence[Trajectory]) -> Scales:
    observations = np.concatenate([t.observations for t in trajectories])
    deltas = np.concatenate([np.diff(t.observations, axis=0) for t in trajectories])
    return Scales(
        MinMaxNormalizer.fit(observations),
        MinMaxNormalizer.fit(np.concatenate([t.actions for t in trajectories])),
        np.maximum(deltas.std(axis=0), MIN_DELTA_STD).astype(np.float32),
    )


def check_window(steps: int, chunk: int) -> None:
    """Refuse training windows of ``steps`` imagined steps that are not whole chunks."""
    if steps < chunk or steps % chunk:
        raise ValueError(
            f"windows of {steps} imagined steps do not split into chunks of {chunk}: make the "
            "rollout steps a positive multiple of the world model's chunk_steps"
        )


def rollout_loss(
    network: EnsembleDynamics,
    scales: Scales,
    obs: torch.Tensor,
    actions: torch.Tensor,
    one_step_scale: float = 0.0,
    moving_scale: float = 0.0,
) -> torch.Tensor:
    """Mean squared error of each member unrolled over its windows, in normalised units.

    ``obs`` ``(members, B, L + 2, D)`` and ``actions`` ``(members, B, L + 2, A)`` in raw
    units: ``obs[:, :, 0]`` is the observation before the first one the member starts from
    (``obs[:, :, 1]``); ``actions[:, :, t]`` follows ``obs[:, :, t]``. The member never sees a
    real observation after the start, so the loss is the error of imagining L steps, L a
    multiple of the model's chunk (:attr:`EnsembleWorldModelConfig.chunk_steps`).

    ``one_step_scale`` adds the error of every transition predicted from the real previous two
    observations, in units of each dimension's typical change (:class:`Scales`): there a
    0.05-degree rotation counts as much as a centimetre of travel, which the multi-step error
    in observation units, dominated by large motions, does not ask for.

    ``moving_scale`` adds the binary cross-entropy of each unrolled step's moving-group
    probabilities (:attr:`EnsembleWorldModelConfig.moving_groups`) against whether the group
    really moved in that step (:func:`moved`): the members learn when an object is at rest
    from the imagined states they reach, not only from real ones.
    """
    chunk, steps = network.config.chunk_steps, obs.shape[2] - 2
    check_window(steps, chunk)
    check_moving_scale(network.config, moving_scale)
    obs_scale = torch.from_numpy(scales.obs.scale)
    one_step = torch.tensor(0.0)
    if one_step_scale:
        one_step = _one_step_error(network, scales, obs, actions)
    previous, current = obs[:, :, 0], obs[:, :, 1]
    errors, moving_errors = [], []
    for t in range(1, steps + 1, chunk):
        predicted, logits = gated_transition(
            network, scales, previous, current, actions[:, :, t : t + chunk]
        )
        target = obs[:, :, t + 1 : t + 1 + chunk]
        errors.append((((predicted - target) * obs_scale) ** 2).sum(-1).mean())
        if moving_scale:
            labels = moved(network, scales, obs[:, :, t : t + chunk], target)
            moving_errors.append(nn.functional.binary_cross_entropy_with_logits(logits, labels))
        previous, current = last_two(current, predicted)
    loss = torch.stack(errors).mean() + one_step_scale * one_step
    if moving_errors:
        loss = loss + moving_scale * torch.stack(moving_errors).mean()
    return loss


def windows_loss(
    model: EnsembleWorldModel,
    windows: SequenceWindows,
    numbers: npt.NDArray[np.int64],
    one_step_scale: float = 0.0,
    moving_scale: float = 0.0,
) -> torch.Tensor:
    """:func:`rollout_loss` of the windows numbered ``numbers``, dealt out in equal consecutive
    shares to the members: how training draws each member's own minibatch, and how a held-out
    error is measured the same way."""
    members = model.config.members
    obs, actions = (
        torch.from_numpy(a).reshape(members, len(numbers) // members, *a.shape[1:])
        for a in windows.gather(numbers)
    )
    return rollout_loss(model.network, model.scales, obs, actions, one_step_scale, moving_scale)


def check_moving_scale(config: EnsembleWorldModelConfig, moving_scale: float) -> None:
    """Refuse a moving-group loss for a model without moving groups."""
    if moving_scale < 0 or (moving_scale and not config.moving_groups):
        raise ValueError(
            f"moving_scale {moving_scale} needs a model with moving_groups and must not be "
            "negative: set EnsembleWorldModelConfig.moving_groups or leave moving_scale at 0"
        )


def moved(
    network: EnsembleDynamics, scales: Scales, before: torch.Tensor, after: torch.Tensor
) -> torch.Tensor:
    """1 where one of ``network``'s moving groups really moved from ``before`` to ``after``
    (``(..., D)`` each), else 0: ``(..., groups)``, by :data:`MOVING_THRESHOLD`."""
    typical = ((after - before).abs() / torch.from_numpy(scales.delta_std)) > MOVING_THRESHOLD
    membership = network.moving_membership
    return ((typical.to(membership.dtype) @ membership) > 0).to(after.dtype)


def _one_step_error(
    network: EnsembleDynamics, scales: Scales, obs: torch.Tensor, actions: torch.Tensor
) -> torch.Tensor:
    """Error of a transition from every real pair of observations of the windows that leaves a
    whole chunk to compare with, in units of each dimension's typical change."""
    members, chunk = obs.shape[0], network.config.chunk_steps
    starts = obs.shape[2] - 1 - chunk

    def flat(x: torch.Tensor) -> torch.Tensor:
        return x.reshape(members, -1, *x.shape[3:])

    def chunks(x: torch.Tensor, first: int) -> torch.Tensor:
        # (members, B, starts, chunk, .): the chunk beginning at each of `starts` positions
        return x.unfold(2, chunk, 1)[:, :, first : first + starts].transpose(-1, -2)

    predicted = ensemble_transition(
        network,
        scales,
        flat(obs[:, :, :starts]),
        flat(obs[:, :, 1 : 1 + starts]),
        flat(chunks(actions, 1)),
    )
    delta_std = torch.from_numpy(scales.delta_std)
    return (((predicted - flat(chunks(obs, 2))) / delta_std) ** 2).mean()


def train_ensemble_world_model(
    trajectories: Sequence[Trajectory],
    config: EnsembleWorldModelConfig,
    train_config: TrainConfig,
    rollout_steps: int,
    out_dir: Path,
    *,
    one_step_scale: float = 0.0,
    moving_scale: float = 0.0,
    initial: EnsembleWorldModel | None = None,
    progress: bool = False,
) -> tuple[EnsembleWorldModel, TrainResult]:
    """Train (or, from ``initial``, fine-tune) and save the ensemble to ``out_dir``; each member
    draws its own minibatches. Fine-tuning keeps the initial model's scales, which its weights
    were fitted in."""
    if not trajectories:
        raise ValueError("no trajectories to train on")
    check_window(rollout_steps, config.chunk_steps)
    check_moving_scale(config, moving_scale)
    if initial is None:
        model = EnsembleWorldModel.create(config, fit_scales(trajectories), seed=train_config.seed)
    elif initial.config != config:
        raise ValueError("fine-tuning must keep the initial model's configuration")
    else:
        model = initial
    windows = SequenceWindows.from_trajectories(trajectories, rollout_steps + 2, front_padding=1)
    drawn = config.members * train_config.batch_size

    def loss_fn(rng: np.random.Generator, torch_rng: torch.Generator) -> torch.Tensor:
        return windows_loss(
            model, windows, rng.integers(0, len(windows), size=drawn), one_step_scale, moving_scale
        )

    result = fit_and_save(
        model,
        loss_fn,
        train_config,
        out_dir,
        trajectories=len(trajectories),
        fine_tuned=initial is not None,
        recipe={
            "rollout_steps": rollout_steps,
            "one_step_scale": one_step_scale,
            "moving_scale": moving_scale,
        },
        progress=progress,
    )
    return model, result
