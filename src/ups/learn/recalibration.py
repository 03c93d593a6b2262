"""Recalibration after learning: a new proposer needs a new q-hat.

Conformal prediction's guarantee holds for test episodes exchangeable with the calibration
episodes. Learning changes the proposals (half of the samples now come from the combined
policy), so the verifier's scores on them change too, and the old q-hat no longer certifies
anything. The calibration episodes are therefore collected again with the new proposer and
q-hat recomputed; both calibrations are kept so that reports can show what changed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from ups.conformal.predictors import SequenceConformalPredictor
from ups.conformal.scores import Rule
from ups.types import ScoredEpisode


@dataclass(frozen=True)
class Recalibration:
    """The calibration before and after learning, on the same error budget and rule."""

    epsilon: float
    rule: Rule
    before: tuple[ScoredEpisode, ...]
    after: tuple[ScoredEpisode, ...]

    def __post_init__(self) -> None:
        if not self.before or not self.after:
            raise ValueError("recalibration needs scored calibration episodes before and after")

    def predictor(self, episodes: Sequence[ScoredEpisode]) -> SequenceConformalPredictor:
        return SequenceConformalPredictor(self.epsilon, self.rule).fit(episodes)

    @property
    def q_hat_before(self) -> float:
        return self.predictor(self.before).qhat

    @property
    def q_hat_after(self) -> float:
        return self.predictor(self.after).qhat

    @property
    def current(self) -> SequenceConformalPredictor:
        """The predictor to steer with after learning (and to audit coverage on)."""
        return self.predictor(self.after)

    def to_dict(self) -> dict[str, Any]:
        return {
            "epsilon": self.epsilon,
            "rule": self.rule,
            "q_hat_before": self.q_hat_before,
            "q_hat_after": self.q_hat_after,
            "n_before": len(self.before),
            "n_after": len(self.after),
        }
