"""Set predictors in the MAPIE style: ``fit`` on calibration episodes, then ``predict_set``.

All predictors share one interface so that the benchmarks and the steering loop can swap the
paper's uncertainty-quantification methods freely:

- :class:`SequenceConformalPredictor`: UPS's sequence-level conformal prediction (the paper's CP);
- :class:`APSPredictor`: Adaptive Prediction Sets, calibrated with the same quantile;
- :class:`SimpleSetPredictor`: the uncalibrated Simple Set (mass up to 1 - epsilon);
- :class:`ForewarnPredictor`: Forewarn's uncalibrated argmax ("none" may win).

``decide`` maps a set to the resolution strategy (:meth:`ups.types.Decision.from_set`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Self

import numpy as np
import numpy.typing as npt

from ups.conformal.batch import BoolArray, EpisodeBatch, FloatArray
from ups.conformal.quantile import check_epsilon, conformal_quantile
from ups.conformal.scores import (
    Rule,
    aps_episode_scores_batch,
    check_rule,
    episode_scores_batch,
)
from ups.conformal.sets import aps_set_mask, conformal_set_mask, simple_set_mask
from ups.types import Decision, PredictionSet, ScoredEpisode

MaskLike = npt.ArrayLike | None


class NotFittedError(RuntimeError):
    """A calibrated predictor was asked for a set before it saw calibration data."""


class SetPredictor(ABC):
    """Common interface: calibrate once, then turn probability vectors into sets."""

    name: str = "predictor"

    def fit(self, episodes: Sequence[ScoredEpisode]) -> Self:
        """Calibrate on scored episodes; uncalibrated baselines ignore them."""
        return self

    def fit_batch(self, batch: EpisodeBatch) -> Self:
        """Calibrate on episodes already packed into arrays (the fast path)."""
        return self

    @abstractmethod
    def set_masks(self, probs: npt.ArrayLike, option_mask: MaskLike = None) -> BoolArray:
        """Membership masks of the sets for probability arrays of shape ``(..., K)``."""

    def predict_set(self, probs: Sequence[float] | npt.ArrayLike) -> PredictionSet:
        p = np.asarray(probs, dtype=np.float64).ravel()
        mask = self.set_masks(p)
        return PredictionSet(frozenset(int(i) for i in np.flatnonzero(mask)), n_options=p.size)

    def decide(self, probs: Sequence[float] | npt.ArrayLike) -> Decision:
        return Decision.from_set(self.predict_set(probs))


class CalibratedPredictor(SetPredictor):
    """Shared state of predictors that calibrate a threshold on episode scores."""

    def __init__(self, epsilon: float, rule: Rule = "ups") -> None:
        self.epsilon = check_epsilon(epsilon)
        self.rule: Rule = check_rule(rule)
        self.qhat_: float | None = None
        self.calibration_scores_: FloatArray | None = None

    @abstractmethod
    def calibration_scores(self, batch: EpisodeBatch) -> FloatArray:
        """Sequence-level non-conformity scores of the calibration episodes."""

    def fit(self, episodes: Sequence[ScoredEpisode]) -> Self:
        return self.fit_batch(EpisodeBatch.from_episodes(episodes))

    def fit_batch(self, batch: EpisodeBatch) -> Self:
        scores = self.calibration_scores(batch)
        self.calibration_scores_ = scores
        self.qhat_ = conformal_quantile(scores, self.epsilon)
        return self

    def fit_scores(self, scores: npt.ArrayLike) -> Self:
        """Calibrate on precomputed sequence-level scores."""
        values = np.asarray(scores, dtype=np.float64).ravel()
        self.calibration_scores_ = values
        self.qhat_ = conformal_quantile(values, self.epsilon)
        return self

    @property
    def qhat(self) -> float:
        if self.qhat_ is None:
            raise NotFittedError(
                f"{type(self).__name__} is not calibrated: call fit(calibration_episodes) first"
            )
        return self.qhat_

    @property
    def n_calibration(self) -> int:
        return 0 if self.calibration_scores_ is None else int(self.calibration_scores_.size)


class SequenceConformalPredictor(CalibratedPredictor):
    """UPS's conformal predictor: q-hat over sequence-level scores, sets ``1 - p <= q-hat``.

    With ``rule="ups"`` every true option of every query of a test episode is in its set with
    probability at least 1 - epsilon (the paper's Theorem 1); ``rule="knowno"`` certifies only
    that one true option is.
    """

    name = "CP"

    def calibration_scores(self, batch: EpisodeBatch) -> FloatArray:
        return episode_scores_batch(batch, self.rule)

    def set_masks(self, probs: npt.ArrayLike, option_mask: MaskLike = None) -> BoolArray:
        return conformal_set_mask(probs, self.qhat, option_mask)


class APSPredictor(CalibratedPredictor):
    """Adaptive Prediction Sets calibrated at the sequence level.

    ``randomized=True`` uses the randomised last-label rule and then needs an explicit
    ``numpy.random.Generator`` (it draws one uniform per query, at calibration and at test).
    """

    name = "APS"

    def __init__(
        self,
        epsilon: float,
        rule: Rule = "ups",
        *,
        randomized: bool = False,
        rng: np.random.Generator | None = None,
    ) -> None:
        super().__init__(epsilon, rule)
        if randomized and rng is None:
            raise ValueError(
                "randomised APS needs an explicit numpy.random.Generator: pass "
                "rng=numpy.random.default_rng(seed)"
            )
        self.randomized = randomized
        self.rng = rng if randomized else None

    def calibration_scores(self, batch: EpisodeBatch) -> FloatArray:
        return aps_episode_scores_batch(batch, self.rule, self.rng)

    def set_masks(self, probs: npt.ArrayLike, option_mask: MaskLike = None) -> BoolArray:
        return aps_set_mask(probs, self.qhat, option_mask, self.rng)


class SimpleSetPredictor(SetPredictor):
    """The Simple Set baseline: no calibration, it takes the verifier's mass at face value."""

    name = "Simple Set"

    def __init__(self, epsilon: float) -> None:
        self.epsilon = check_epsilon(epsilon)

    def set_masks(self, probs: npt.ArrayLike, option_mask: MaskLike = None) -> BoolArray:
        return simple_set_mask(probs, self.epsilon, option_mask)


class ForewarnPredictor(SetPredictor):
    """Forewarn's uncalibrated rule: the single most probable option, "none" included.

    Ties go to the lowest index, as a greedy decoder would pick the first of equal letters.
    """

    name = "Forewarn"

    def set_masks(self, probs: npt.ArrayLike, option_mask: MaskLike = None) -> BoolArray:
        p = np.asarray(probs, dtype=np.float64)
        if option_mask is not None:
            p = np.where(np.asarray(option_mask, dtype=bool), p, -np.inf)
        best = np.argmax(p, axis=-1)
        mask: BoolArray = np.zeros(p.shape, dtype=bool)
        np.put_along_axis(mask, best[..., None], True, axis=-1)
        return mask
