"""Scored episodes packed into padded arrays, the form every vectorised computation takes.

Calibration over a million episodes cannot go through a million Python objects, so episodes are
packed once into ``(N, M, K)`` arrays: N episodes, at most M queries each, at most K options per
query. Padding is explicit: ``option_mask`` marks real options and ``query_mask`` real queries;
padded entries are never a true label and never enter a prediction set.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ups.types import ScoredEpisode

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class EpisodeBatch:
    """N scored episodes as arrays (see module docstring for the padding convention)."""

    probs: FloatArray
    true_mask: BoolArray
    option_mask: BoolArray
    query_mask: BoolArray
    categories: npt.NDArray[np.str_]

    def __post_init__(self) -> None:
        if self.probs.ndim != 3:
            raise ValueError(f"probs must have shape (N, M, K), got {self.probs.shape}")
        shape = self.probs.shape
        for name in ("true_mask", "option_mask"):
            if getattr(self, name).shape != shape:
                raise ValueError(f"{name} has shape {getattr(self, name).shape}, expected {shape}")
        if self.query_mask.shape != shape[:2]:
            raise ValueError(f"query_mask has shape {self.query_mask.shape}, expected {shape[:2]}")
        if self.categories.shape != shape[:1]:
            raise ValueError(f"categories has shape {self.categories.shape}, expected {shape[:1]}")
        if np.any(self.true_mask & ~self.option_mask):
            raise ValueError("a true label points at a padded (non-existent) option")
        if np.any(self.query_mask & ~self.true_mask.any(axis=-1)):
            raise ValueError("every real query needs at least one true label")

    @property
    def n_episodes(self) -> int:
        return int(self.probs.shape[0])

    def __len__(self) -> int:
        return self.n_episodes

    @classmethod
    def from_arrays(
        cls,
        probs: npt.ArrayLike,
        true_mask: npt.ArrayLike,
        option_mask: npt.ArrayLike | None = None,
        query_mask: npt.ArrayLike | None = None,
        categories: npt.ArrayLike | None = None,
    ) -> EpisodeBatch:
        """Wrap unpadded (or already padded) arrays; missing masks mean "everything is real"."""
        p = np.asarray(probs, dtype=np.float64)
        t = np.asarray(true_mask, dtype=bool)
        o = np.ones_like(t) if option_mask is None else np.asarray(option_mask, dtype=bool)
        q = np.ones(p.shape[:2], dtype=bool) if query_mask is None else np.asarray(query_mask)
        c = (
            np.full(p.shape[0], "", dtype=np.str_)
            if categories is None
            else np.asarray(categories, dtype=np.str_)
        )
        return cls(p, t, o, q.astype(bool), c)

    @classmethod
    def from_episodes(cls, episodes: Sequence[ScoredEpisode]) -> EpisodeBatch:
        if not episodes:
            raise ValueError("cannot pack an empty list of scored episodes")
        n = len(episodes)
        m = max(e.episode.n_queries for e in episodes)
        k = max(q.n_options for e in episodes for q in e.episode.queries)
        probs = np.zeros((n, m, k))
        true_mask = np.zeros((n, m, k), dtype=bool)
        option_mask = np.zeros((n, m, k), dtype=bool)
        query_mask = np.zeros((n, m), dtype=bool)
        for i, scored in enumerate(episodes):
            for j, (query, p, labels) in enumerate(
                zip(scored.episode.queries, scored.probs, scored.episode.true_sets, strict=True)
            ):
                probs[i, j, : query.n_options] = p
                option_mask[i, j, : query.n_options] = True
                true_mask[i, j, sorted(labels)] = True
                query_mask[i, j] = True
        categories = np.array([e.category.value for e in episodes], dtype=np.str_)
        return cls(probs, true_mask, option_mask, query_mask, categories)

    def subset(self, index: npt.ArrayLike) -> EpisodeBatch:
        """The episodes at ``index`` (an index array or boolean mask)."""
        idx = np.asarray(index)
        return EpisodeBatch(
            self.probs[idx],
            self.true_mask[idx],
            self.option_mask[idx],
            self.query_mask[idx],
            self.categories[idx],
        )
