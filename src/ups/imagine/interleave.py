"""Interleaved generation and imagination (Section IV-A of the paper).

A policy's chunk covers only ``Ha`` steps (a few tenths of a second), too short for a verifier to
tell a left placement from a right one. So the proposer samples a chunk for each of K parallel
futures, lets the world model imagine it, hands the last ``To`` imagined observations back to
the policy for the next chunk, and repeats until the phase horizon ``T`` is covered. The K
futures stay batched throughout: one policy call and one world-model call per chunk.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ups.imagine.protocols import Observation, Policy, WorldModel


@dataclass(frozen=True)
class Proposals:
    """K imagined futures of one phase."""

    actions: np.ndarray
    """The plans, shape ``(K, T, A)``."""
    observations: np.ndarray
    """Imagined observations, shape ``(K, T, D)``: row ``t`` follows action ``t``."""

    @property
    def k(self) -> int:
        return int(self.actions.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.actions.shape[1])


def propose(
    policy: Policy,
    world_model: WorldModel,
    obs_history: Sequence[Observation],
    k: int,
    horizon: int,
    generator: np.random.Generator,
) -> Proposals:
    """Sample ``k`` plans of ``horizon`` steps from the real ``obs_history`` (oldest first).

    The history must hold at least the policy's ``obs_horizon`` observations (pad a fresh
    episode by repeating its first observation). When ``horizon`` is not a multiple of the
    action horizon, the last chunk is cut to the steps that remain.
    """
    to = policy.obs_horizon
    if k < 1 or horizon < 1:
        raise ValueError(f"k and horizon must be positive, got k={k}, horizon={horizon}")
    if len(obs_history) < to:
        raise ValueError(
            f"the policy conditions on {to} observations but the history holds "
            f"{len(obs_history)}; repeat the first observation to pad a fresh episode"
        )
    real = np.stack([np.asarray(o.low_dim) for o in obs_history[-to:]])
    history = np.broadcast_to(real, (k, *real.shape)).copy()
    state = world_model.start(list(obs_history), k)
    action_parts: list[np.ndarray] = []
    observation_parts: list[np.ndarray] = []
    remaining = horizon
    chunk_size = policy.action_horizon
    while remaining > 0:
        # One sample per future: the K histories are identical only for the first chunk.
        chunks = policy.sample(history, 1, generator)[:, 0, : min(chunk_size, remaining)]
        state, imagined = world_model.imagine(state, chunks, generator)
        if imagined.shape[:2] != chunks.shape[:2]:
            raise ValueError(
                f"the world model returned observations of shape {imagined.shape} for actions "
                f"of shape {chunks.shape}; it must return one observation per action"
            )
        action_parts.append(chunks)
        observation_parts.append(imagined)
        history = np.concatenate([history, imagined], axis=1)[:, -to:]
        remaining -= chunks.shape[1]
    return Proposals(
        actions=np.concatenate(action_parts, axis=1),
        observations=np.concatenate(observation_parts, axis=1),
    )
