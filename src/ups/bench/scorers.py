"""Episode scorers: what the benchmarks run to turn labelled episodes into scored ones."""

from __future__ import annotations

from typing import Any, Protocol

from ups.bench.verifier_noise import NOISE_MODEL, VerifierNoiseModel
from ups.types import Episode, ScoredEpisode


class EpisodeScorer(Protocol):
    """Scores every query of an episode; ``config`` goes into the run manifest."""

    @property
    def name(self) -> str: ...

    def config(self) -> dict[str, Any]: ...

    def score(self, episode: Episode) -> ScoredEpisode: ...


def build_episode_scorer(spec: str) -> EpisodeScorer:
    """The scorer named by a ``--verifier`` spec."""
    if spec.split(":", 1)[0] == NOISE_MODEL:
        return VerifierNoiseModel.from_spec(spec)
    raise ValueError(
        f"unknown verifier '{spec}': use '{NOISE_MODEL}[:key=value,...]' (the verifier noise "
        "model for testing calibration)"
    )
