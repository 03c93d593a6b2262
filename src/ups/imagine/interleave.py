"""Interleaved generation and imagination (Section IV-A of the paper).

A policy's chunk covers only ``Ha`` steps (a few tenths of a second), too short for a verifier to
tell a left placement from a right one. So the proposer samples a chunk for each of K parallel
futures, lets the world model imagine it, hands the last ``To`` imagined observations back to
the policy for the next chunk, and repeats until the phase horizon ``T`` is covered. The K
futures stay batched throughout: one policy call and one world-model call per chunk (per step
for a :class:`~ups.imagine.protocols.StepAdjustedPolicy`, whose every action is adjusted at the
imagined observation it is taken at).

A plan is more than its actions: for a :class:`~ups.imagine.protocols.SeededPolicy` the
proposer keeps each sample's noise, and :func:`realise` replays it on another world model (the
simulator, the robot) with the policy in the loop, which is how a chosen sample is executed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.imagine.protocols import (
    Observation,
    Policy,
    SeededPolicy,
    SelectableState,
    StepAdjustedPolicy,
    UncertainState,
    WorldModel,
    WorldState,
    adjusted,
)


@dataclass(frozen=True)
class Proposals:
    """K imagined futures of one phase."""

    actions: npt.NDArray[np.floating[Any]]
    """The plans, shape ``(K, T, A)``."""
    observations: npt.NDArray[np.floating[Any]]
    """Imagined observations, shape ``(K, T, D)``: row ``t`` follows action ``t``."""
    noises: npt.NDArray[np.float64] | None = None
    """Per sample and chunk, the policy's noise, ``(K, chunks, *noise_shape)`` (seeded
    policies only): replaying it with :func:`realise` reproduces the plan with feedback."""
    sources: tuple[str, ...] | None = None
    """Per sample, the name of the policy that drew it, when several did
    (:mod:`ups.imagine.mixture`)."""
    uncertainty: npt.NDArray[np.float64] | None = None
    """Per sample, the world model's uncertainty about its imagined future, ``(K,)``, when
    its state reports one (:class:`~ups.imagine.protocols.UncertainState`)."""
    final: WorldState | None = field(default=None, compare=False)
    """The world model's state after the last imagined step, from which
    :func:`continue_samples` imagines on (None when the proposals were put together from
    several imaginations)."""

    @property
    def k(self) -> int:
        return int(self.actions.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.actions.shape[1])


def propose(
    policy: Policy,
    world_model: WorldModel[Any],
    obs_history: Sequence[Observation],
    k: int,
    horizon: int,
    generator: np.random.Generator,
    noises: npt.NDArray[np.float64] | None = None,
) -> Proposals:
    """Sample ``k`` plans of ``horizon`` steps from the real ``obs_history`` (oldest first).

    The history must hold at least the policy's ``obs_horizon`` observations (pad a fresh
    episode by repeating its first observation). When ``horizon`` is not a multiple of the
    action horizon, the last chunk is cut to the steps that remain. ``noises`` (from earlier
    proposals of a seeded policy) replays those plans instead of drawing new ones.
    """
    to = policy.obs_horizon
    if k < 1 or horizon < 1:
        raise ValueError(f"k and horizon must be positive, got k={k}, horizon={horizon}")
    if len(obs_history) < to:
        raise ValueError(
            f"the policy conditions on {to} observations but the history holds "
            f"{len(obs_history)}; repeat the first observation to pad a fresh episode"
        )
    chunk_size = policy.action_horizon
    n_chunks = -(-horizon // chunk_size)
    if noises is not None:
        if not isinstance(policy, SeededPolicy):
            raise ValueError("only a SeededPolicy can replay noises; execute its actions instead")
        expected = (k, n_chunks, *policy.noise_shape)
        if noises.shape != expected:
            raise ValueError(f"noises must have shape {expected}, got {noises.shape}")
    real = np.stack([np.asarray(o.low_dim) for o in obs_history[-to:]])
    history = np.broadcast_to(real, (k, *real.shape)).copy()
    state = world_model.start(list(obs_history), k)
    return _unroll(policy, world_model, state, history, horizon, generator, noises)


def check_samples(samples: Sequence[int], k: int) -> None:
    """Refuse a continuation of no samples, or of indices outside the ``k`` proposals."""
    if not samples or min(samples) < 0 or max(samples) >= k:
        raise ValueError(f"samples must be indices among the {k} proposals, got {list(samples)}")


def continue_samples(
    policy: Policy,
    world_model: WorldModel[Any],
    proposals: Proposals,
    samples: Sequence[int],
    horizon: int,
    generator: np.random.Generator,
) -> Proposals:
    """Imagine on from where ``samples`` of ``proposals`` ended: ``horizon`` more steps of
    fresh policy samples, one future per entry of ``samples`` (repeat an index to continue it
    several times), conditioned on that sample's last imagined observations.

    This is how a plan is judged by what it leaves possible afterwards (look-ahead): the world
    model goes on from its own state, which an observation need not hold in full.
    """
    final = proposals.final
    if not isinstance(final, SelectableState):
        raise ValueError(
            "imagining on needs the world model's final state, and one that can select "
            "samples (SelectableState); these proposals carry "
            f"{type(final).__name__}: use a world model whose state implements select()"
        )
    to = policy.obs_horizon
    if horizon < 1:
        raise ValueError(f"horizon must be positive, got {horizon}")
    if proposals.horizon < to:
        raise ValueError(
            f"the policy conditions on {to} observations but the proposals imagined only "
            f"{proposals.horizon} steps to continue from"
        )
    check_samples(samples, proposals.k)
    history = proposals.observations[list(samples), -to:].copy()
    return _unroll(policy, world_model, final.select(samples), history, horizon, generator)


def _unroll(
    policy: Policy,
    world_model: WorldModel[Any],
    state: Any,
    history: npt.NDArray[np.floating[Any]],
    horizon: int,
    generator: np.random.Generator,
    noises: npt.NDArray[np.float64] | None = None,
) -> Proposals:
    """The interleaved loop from ``state``, with each future's last observations
    ``history`` ``(K, To, D)``."""
    k, to = history.shape[0], policy.obs_horizon
    chunk_size = policy.action_horizon
    n_chunks = -(-horizon // chunk_size)
    action_parts: list[npt.NDArray[np.floating[Any]]] = []
    observation_parts: list[npt.NDArray[np.floating[Any]]] = []
    noise_parts: list[npt.NDArray[np.float64]] = []
    for chunk in range(n_chunks):
        steps = min(chunk_size, horizon - chunk * chunk_size)
        # One sample per future: the K histories are identical only for the first chunk.
        if isinstance(policy, SeededPolicy):
            noise = (
                noises[:, chunk]
                if noises is not None
                else generator.standard_normal((k, *policy.noise_shape))
            )
            chunks = policy.sample_from_noise(history, noise)[:, :steps]
            noise_parts.append(noise)
        else:
            chunks = policy.sample(history, 1, generator)[:, 0, :steps]
        # A step-adjusted policy takes each action at the imagined observation in front of
        # it, so its chunk is imagined one step at a time.
        step_by_step = isinstance(policy, StepAdjustedPolicy)
        for piece in np.split(chunks, steps, axis=1) if step_by_step else [chunks]:
            if step_by_step:
                piece = adjusted(policy, history[:, -1], piece[:, 0])[:, None]
            state, imagined = world_model.imagine(state, piece, generator)
            if imagined.shape[:2] != piece.shape[:2]:
                raise ValueError(
                    f"the world model returned observations of shape {imagined.shape} for "
                    f"actions of shape {piece.shape}; it must return one observation per action"
                )
            action_parts.append(piece)
            observation_parts.append(imagined)
            history = np.concatenate([history, imagined], axis=1)[:, -to:]
    return Proposals(
        actions=np.concatenate(action_parts, axis=1),
        observations=np.concatenate(observation_parts, axis=1),
        noises=np.stack(noise_parts, axis=1) if noise_parts else None,
        uncertainty=state.uncertainty if isinstance(state, UncertainState) else None,
        final=state,
    )


def realise(
    policy: Policy,
    world_model: WorldModel[Any],
    obs_history: Sequence[Observation],
    proposals: Proposals,
    generator: np.random.Generator,
) -> npt.NDArray[np.floating[Any]]:
    """What ``proposals`` do in another ``world_model`` when executed as the robot executes
    them: observations ``(K, T, D)``.

    With noises, each sample's noise is replayed with the policy observing ``world_model``'s
    outcomes (closed loop, the same behaviour with feedback); without, the actions run open
    loop. With the simulator as ``world_model`` this is the real outcome of every sample.
    """
    if proposals.noises is not None:
        return propose(
            policy,
            world_model,
            obs_history,
            proposals.k,
            proposals.horizon,
            generator,
            noises=proposals.noises,
        ).observations
    state = world_model.start(list(obs_history), proposals.k)
    return world_model.imagine(state, proposals.actions, generator)[1]
