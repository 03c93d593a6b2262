"""A verifier *noise model* for testing the calibration layer under known conditions.

This is not a verifier: it reads the true labels and corrupts them in controlled ways, so that
the conformal machinery can be exercised where the right answer is known. It models the two
failure modes the paper attributes to uncalibrated VLM verifiers:

- overconfidence under ambiguity: with ``collapse_rate`` it puts its mass on one of several
  true options, as if it had guessed the user's unstated intent;
- reluctance to reject: with ``none_aversion`` it backs a real option when none is correct;

plus plain mistakes (``error_rate``) and logit noise. Probabilities are a softmax of
``sharpness`` on the targeted options plus Gaussian noise of scale ``noise``.
"""

from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.types import Episode, ScoredEpisode

NOISE_MODEL = "noise-model"


@dataclass(frozen=True)
class VerifierNoiseModel:
    sharpness: float = 4.0
    noise: float = 0.8
    collapse_rate: float = 0.1
    none_aversion: float = 0.3
    error_rate: float = 0.03
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("collapse_rate", "none_aversion", "error_rate"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} is a probability, got {value}")
        if self.sharpness < 0 or self.noise < 0:
            raise ValueError("sharpness and noise must be non-negative")

    @property
    def name(self) -> str:
        return NOISE_MODEL

    @classmethod
    def from_spec(cls, spec: str) -> VerifierNoiseModel:
        """Parse ``noise-model`` or ``noise-model:sharpness=6,collapse_rate=0.9``."""
        head, _, params = spec.partition(":")
        if head != NOISE_MODEL:
            raise ValueError(f"not a noise-model spec: '{spec}'")
        known = {f.name: f.type for f in fields(cls)}
        values: dict[str, Any] = {}
        for item in filter(None, params.split(",")):
            key, sep, raw = item.partition("=")
            if not sep or key not in known:
                raise ValueError(
                    f"bad noise-model parameter '{item}': use key=value with keys "
                    f"{', '.join(known)}"
                )
            values[key] = int(raw) if key == "seed" else float(raw)
        return cls(**values)

    def config(self) -> dict[str, Any]:
        return asdict(self)

    def probabilities(
        self, n_options: int, true_set: frozenset[int], rng: np.random.Generator
    ) -> npt.NDArray[np.float64]:
        """One query's probabilities; the last option is "none of the above"."""
        none = n_options - 1
        target = np.zeros(n_options)
        labels = sorted(true_set)
        if len(labels) > 1 and rng.uniform() < self.collapse_rate:
            labels = [int(rng.choice(labels))]
        if labels == [none] and none > 0 and rng.uniform() < self.none_aversion:
            labels = [int(rng.integers(none))]
        wrong = [y for y in range(n_options) if y not in true_set]
        if wrong and rng.uniform() < self.error_rate:
            labels = [int(rng.choice(wrong))]
        target[labels] = 1.0
        logits = self.sharpness * target + self.noise * rng.standard_normal(n_options)
        weights = np.exp(logits - logits.max())
        probs: npt.NDArray[np.float64] = weights / weights.sum()
        return probs

    def score(self, episode: Episode) -> ScoredEpisode:
        # One stream per episode, so scores do not depend on the order episodes are scored in
        # (an interrupted and resumed run gives the same numbers).
        rng = np.random.default_rng([self.seed, zlib.crc32(episode.episode_id.encode())])
        probs = tuple(
            tuple(self.probabilities(q.n_options, labels, rng).tolist())
            for q, labels in zip(episode.queries, episode.true_sets, strict=True)
        )
        return ScoredEpisode(episode, probs, scorer=NOISE_MODEL, usage={"calls": 0})
