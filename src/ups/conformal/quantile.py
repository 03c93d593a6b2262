"""The exact split-conformal quantile."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import numpy.typing as npt


def check_epsilon(epsilon: float) -> float:
    """Validate an error budget; every calibrated object takes one."""
    if not isinstance(epsilon, int | float) or isinstance(epsilon, bool):
        raise TypeError(f"epsilon must be a number in (0, 1), got {epsilon!r}")
    value = float(epsilon)
    if not 0.0 < value < 1.0:
        raise ValueError(
            f"epsilon must lie strictly between 0 and 1 (it is the allowed error rate, e.g. "
            f"0.15 for 85% coverage), got {epsilon}"
        )
    return value


def quantile_rank(n: int, epsilon: float) -> int:
    """k = ceil((n + 1)(1 - epsilon)), computed exactly.

    The product is evaluated in rational arithmetic on the decimal that ``epsilon`` prints as
    (0.15 is taken as 15/100), because in floating point (n + 1) * (1 - epsilon) can land a hair
    above an integer and the ceiling then picks one order statistic too many: valid, but
    needlessly conservative, which is the very error the design notes warn about.
    """
    if n < 1:
        raise ValueError(f"the conformal quantile needs at least one score, got n={n}")
    eps = Fraction(repr(float(check_epsilon(epsilon))))
    return math.ceil((n + 1) * (1 - eps))


def conformal_quantile(scores: npt.ArrayLike, epsilon: float) -> float:
    """The split-conformal threshold q-hat of a set of calibration scores.

    With n scores and k = ceil((n+1)(1-epsilon)), q-hat is the k-th smallest score, and
    ``math.inf`` when k > n (too few calibration points to certify 1-epsilon: every option must
    then be kept). For exchangeable scores this gives P(test score <= q-hat) >= 1 - epsilon, and
    at most 1 - epsilon + 1/(n+1) when the scores have no ties.
    """
    values = np.asarray(scores, dtype=np.float64).ravel()
    if values.size == 0:
        raise ValueError("conformal_quantile needs at least one calibration score, got none")
    if not np.all(np.isfinite(values)):
        bad = values[~np.isfinite(values)][:3].tolist()
        raise ValueError(
            f"calibration scores must be finite numbers, got {bad}: check the verifier's "
            "probabilities for NaN before calibrating"
        )
    k = quantile_rank(values.size, epsilon)
    if k > values.size:
        return math.inf
    return float(np.partition(values, k - 1)[k - 1])
