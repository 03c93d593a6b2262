"""Prediction sets: calibrated (CP, APS) and the uncalibrated Simple Set baseline.

Each rule exists once, as a vectorised mask over ``(..., K)`` probability arrays; the functions
on a single probability vector call the mask version so the two can never disagree.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from ups.conformal.batch import BoolArray
from ups.conformal.quantile import check_epsilon
from ups.conformal.scores import aps_scores

# Probabilities that reach a threshold up to float round-off count as reaching it: a verifier
# reporting exactly 0.85 against a target of 1 - 0.15 must not be pushed over the edge by the
# last bit of a subtraction.
_TOLERANCE = 1e-12


def _as_probs(probs: npt.ArrayLike) -> npt.NDArray[np.float64]:
    p = np.asarray(probs, dtype=np.float64)
    if p.ndim < 1 or p.shape[-1] < 1:
        raise ValueError("a prediction set needs a probability for at least one option")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"probabilities must be finite, got {p}")
    return p


def _valid(p: npt.NDArray[np.float64], option_mask: npt.ArrayLike | None) -> BoolArray:
    if option_mask is None:
        return np.ones(p.shape, dtype=bool)
    return np.asarray(option_mask, dtype=bool)


def conformal_set_mask(
    probs: npt.ArrayLike, qhat: float, option_mask: npt.ArrayLike | None = None
) -> BoolArray:
    """Mask of ``{y : 1 - p(y) <= qhat}`` (the paper's Eq. 4)."""
    p = _as_probs(probs)
    mask: BoolArray = ((1.0 - p) <= qhat) & _valid(p, option_mask)
    return mask


def simple_set_mask(
    probs: npt.ArrayLike, epsilon: float, option_mask: npt.ArrayLike | None = None
) -> BoolArray:
    """Mask of the Simple Set: most probable options first, until their mass reaches 1 - eps."""
    target = 1.0 - check_epsilon(epsilon)
    p = _as_probs(probs)
    valid = _valid(p, option_mask)
    p = np.where(valid, p, 0.0)
    order = np.argsort(-p, axis=-1, kind="stable")
    sorted_p = np.take_along_axis(p, order, axis=-1)
    mass_before = np.cumsum(sorted_p, axis=-1) - sorted_p
    keep_sorted = mass_before < target - _TOLERANCE
    keep = np.empty_like(keep_sorted)
    np.put_along_axis(keep, order, keep_sorted, axis=-1)
    result: BoolArray = keep & valid
    return result


def aps_set_mask(
    probs: npt.ArrayLike,
    qhat: float,
    option_mask: npt.ArrayLike | None = None,
    rng: np.random.Generator | None = None,
) -> BoolArray:
    """Mask of the APS set ``{y : E(y) <= qhat}`` with the scores of :func:`aps_scores`.

    Because E is increasing along the probability ranking, the set is always a prefix of the
    ranking: the most probable options, up to the calibrated mass. Without ``rng`` the option
    that crosses q-hat is left out (the set can be empty); with ``rng`` it is kept with the
    probability that makes coverage exact.
    """
    p = _as_probs(probs)
    mask: BoolArray = (aps_scores(p, _valid(p, option_mask), rng) <= qhat + _TOLERANCE) & _valid(
        p, option_mask
    )
    return mask


def _members(mask: BoolArray) -> frozenset[int]:
    return frozenset(int(i) for i in np.flatnonzero(mask))


def prediction_set(probs: Sequence[float] | npt.ArrayLike, qhat: float) -> frozenset[int]:
    """The conformal prediction set ``{y : 1 - probs[y] <= qhat}``."""
    return _members(conformal_set_mask(np.asarray(probs, dtype=np.float64).ravel(), qhat))


def simple_set(probs: Sequence[float] | npt.ArrayLike, epsilon: float) -> frozenset[int]:
    """The paper's Simple Set: options by decreasing probability until their sum reaches
    ``1 - epsilon`` (uncalibrated: it trusts the verifier's probabilities as they are)."""
    return _members(simple_set_mask(np.asarray(probs, dtype=np.float64).ravel(), epsilon))


def aps_set(
    probs: Sequence[float] | npt.ArrayLike,
    qhat: float,
    rng: np.random.Generator | None = None,
) -> frozenset[int]:
    """The APS prediction set at a calibrated threshold (randomised when ``rng`` is given)."""
    return _members(aps_set_mask(np.asarray(probs, dtype=np.float64).ravel(), qhat, rng=rng))
