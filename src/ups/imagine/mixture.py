"""Proposals drawn in fixed shares from several policies.

After learning from interventions the paper draws K/2 samples from the combined (base +
residual) policy and K/2 from the frozen base policy. Both halves are imagined by the world
model and narrated alike, so the verifier can still pick a base behaviour where the learned
correction made things worse, and the trace records which half each sample came from. A sample
is executed (or replayed by an oracle) with the policy that drew it, on its own noise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.imagine.interleave import Proposals, propose, realise
from ups.imagine.protocols import Observation, Policy, SeededPolicy, WorldModel


@dataclass(frozen=True)
class PolicyMix:
    """Named policies and their equal shares of the K samples, in order."""

    policies: tuple[tuple[str, Policy], ...]

    def __post_init__(self) -> None:
        names = [name for name, _ in self.policies]
        if not names or len(set(names)) != len(names):
            raise ValueError(f"a policy mix needs distinct names, got {names}")
        horizons = {(p.obs_horizon, p.action_horizon) for _, p in self.policies}
        if len(horizons) > 1:
            raise ValueError(
                f"the policies of a mix must share observation and action horizons, got "
                f"{sorted(horizons)}"
            )
        seeded = {isinstance(p, SeededPolicy) for _, p in self.policies}
        if len(seeded) > 1:
            raise ValueError("mix seeded policies with seeded ones only (their plans are noises)")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.policies)

    def policy(self, name: str) -> Policy:
        for candidate, policy in self.policies:
            if candidate == name:
                return policy
        raise KeyError(f"no policy '{name}' in the mix (it has {', '.join(self.names)})")

    def shares(self, k: int) -> tuple[int, ...]:
        """Equal shares of ``k``; the first policies take the remainder (10 -> 5 + 5)."""
        n = len(self.policies)
        if k < n:
            raise ValueError(f"k = {k} cannot give each of the {n} policies a sample")
        return tuple(k // n + (1 if i < k % n else 0) for i in range(n))

    def sources(self, k: int) -> tuple[str, ...]:
        return tuple(
            name
            for name, share in zip(self.names, self.shares(k), strict=True)
            for _ in range(share)
        )


def propose_mixed(
    mix: PolicyMix,
    world_model: WorldModel[Any],
    obs_history: Sequence[Observation],
    k: int,
    horizon: int,
    generator: np.random.Generator,
) -> Proposals:
    """``k`` plans, each policy's share interleaved with the world model as :func:`propose`
    does, concatenated in the mix's order, with their sources."""
    parts = [
        propose(policy, world_model, obs_history, share, horizon, generator)
        for (_, policy), share in zip(mix.policies, mix.shares(k), strict=True)
    ]
    noises = [p.noises for p in parts]
    uncertainties = [p.uncertainty for p in parts]
    return Proposals(
        actions=np.concatenate([p.actions for p in parts]),
        observations=np.concatenate([p.observations for p in parts]),
        noises=None if any(n is None for n in noises) else np.concatenate(noises),  # type: ignore[arg-type]
        sources=mix.sources(k),
        uncertainty=(
            None if any(u is None for u in uncertainties) else np.concatenate(uncertainties)  # type: ignore[arg-type]
        ),
    )


def realise_mixed(
    mix: PolicyMix,
    world_model: WorldModel[Any],
    obs_history: Sequence[Observation],
    proposals: Proposals,
    generator: np.random.Generator,
) -> npt.NDArray[np.floating[Any]]:
    """:func:`realise` of each sample with the policy that drew it."""
    if proposals.sources is None:
        raise ValueError("these proposals were not drawn from a mix: use realise")
    sources = np.asarray(proposals.sources)
    result: npt.NDArray[np.floating[Any]] | None = None
    for name, policy in mix.policies:
        rows = np.flatnonzero(sources == name)
        if not len(rows):
            continue
        part = replace(
            proposals,
            actions=proposals.actions[rows],
            observations=proposals.observations[rows],
            noises=None if proposals.noises is None else proposals.noises[rows],
            sources=None,
        )
        real = realise(policy, world_model, obs_history, part, generator)
        if result is None:
            result = np.zeros((proposals.k, *real.shape[1:]), dtype=real.dtype)
        result[rows] = real
    assert result is not None
    return result
