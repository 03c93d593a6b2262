"""Proposals drawn in fixed shares from several policies.

After learning from interventions the paper draws K/2 samples from the combined (base +
residual) policy and K/2 from the frozen base policy. Both halves are imagined by the world
model and narrated alike, so the verifier can still pick a base behaviour where the learned
correction made things worse, and the trace records which half each sample came from. A sample
is executed (or replayed by an oracle) with the policy that drew it, on its own noise, and
imagined on (look-ahead) from the world model's state its share ended in.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.imagine.interleave import Proposals, check_samples, continue_samples, propose, realise
from ups.imagine.protocols import (
    Observation,
    Policy,
    SeededPolicy,
    SelectableState,
    WorldModel,
    WorldState,
)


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


@dataclass(frozen=True)
class MixedState:
    """Where a mix's proposals ended: each policy's share is imagined in a batch of its own, so
    there is one world-model state per share, with the rows of the proposals it holds."""

    parts: tuple[tuple[npt.NDArray[np.intp], WorldState | None], ...]

    @property
    def batch_size(self) -> int:
        return sum(len(rows) for rows, _ in self.parts)

    @property
    def selectable(self) -> bool:
        """Whether every share's state can pick samples out (to imagine on from them)."""
        return all(isinstance(state, SelectableState) for _, state in self.parts)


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
    ends = np.cumsum([p.k for p in parts])
    rows = [np.arange(end - p.k, end) for p, end in zip(parts, ends, strict=True)]
    return _joined(parts, rows, mix.sources(k))


def continue_mixed(
    mix: PolicyMix,
    world_model: WorldModel[Any],
    proposals: Proposals,
    samples: Sequence[int],
    horizon: int,
    generator: np.random.Generator,
) -> Proposals:
    """:func:`~ups.imagine.interleave.continue_samples` for proposals of :func:`propose_mixed`:
    each future goes on from the state of the share its sample came from.

    The next phase draws from every policy of the mix again, so the futures of a sample are
    drawn by the mix's policies in turn (its first by the first policy, its second by the
    second, ...); ``sources`` of the result says which policy drew each future.
    """
    final = proposals.final
    if not isinstance(final, MixedState) or not final.selectable:
        raise ValueError(
            "imagining on from a mix's proposals needs the state of every share, each able to "
            f"select samples (SelectableState); these proposals carry {type(final).__name__}"
        )
    check_samples(samples, proposals.k)
    share_of = np.empty(proposals.k, dtype=np.intp)
    local = np.empty(proposals.k, dtype=np.intp)
    for share, (rows, _) in enumerate(final.parts):
        share_of[rows] = share
        local[rows] = np.arange(len(rows))
    seen: Counter[int] = Counter()
    drawn_by = []
    for sample in samples:
        drawn_by.append(mix.names[seen[sample] % len(mix.names)])
        seen[sample] += 1
    parts: list[Proposals] = []
    positions: list[npt.NDArray[np.intp]] = []
    for share, (rows, state) in enumerate(final.parts):
        own = _rows(proposals, rows, state)
        for name in mix.names:
            futures = np.array(
                [i for i, s in enumerate(samples) if share_of[s] == share and drawn_by[i] == name],
                dtype=np.intp,
            )
            if len(futures):
                starts = [int(local[samples[i]]) for i in futures]
                policy = mix.policy(name)
                parts.append(continue_samples(policy, world_model, own, starts, horizon, generator))
                positions.append(futures)
    return _joined(parts, positions, tuple(drawn_by))


def _rows(proposals: Proposals, rows: npt.NDArray[np.intp], final: WorldState | None) -> Proposals:
    """The proposals of ``rows``, ending in ``final``."""
    return Proposals(
        actions=proposals.actions[rows],
        observations=proposals.observations[rows],
        noises=None if proposals.noises is None else proposals.noises[rows],
        uncertainty=None if proposals.uncertainty is None else proposals.uncertainty[rows],
        final=final,
    )


def _joined(
    parts: Sequence[Proposals],
    positions: Sequence[npt.NDArray[np.intp]],
    sources: tuple[str, ...],
) -> Proposals:
    """One set of proposals from ``parts``, part ``i`` at rows ``positions[i]``."""
    k = sum(len(rows) for rows in positions)

    def placed(arrays: Sequence[npt.NDArray[Any]]) -> npt.NDArray[Any]:
        out = np.empty((k, *arrays[0].shape[1:]), dtype=np.result_type(*arrays))
        for rows, array in zip(positions, arrays, strict=True):
            out[rows] = array
        return out

    def placed_if_all(arrays: Sequence[npt.NDArray[Any] | None]) -> npt.NDArray[Any] | None:
        present = [array for array in arrays if array is not None]
        return placed(present) if len(present) == len(arrays) else None

    return Proposals(
        actions=placed([p.actions for p in parts]),
        observations=placed([p.observations for p in parts]),
        noises=placed_if_all([p.noises for p in parts]),
        sources=sources,
        uncertainty=placed_if_all([p.uncertainty for p in parts]),
        final=MixedState(tuple((rows, p.final) for rows, p in zip(positions, parts, strict=True))),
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
