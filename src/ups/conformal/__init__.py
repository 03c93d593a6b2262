"""Conformal calibration of the verifier: scores, the exact quantile, sets, predictors, metrics.

The public functions keep the names other code and external checks call.
"""

from ups.conformal.audit import CoverageAudit, coverage_audit
from ups.conformal.batch import EpisodeBatch
from ups.conformal.metrics import (
    Metrics,
    SetOutcomes,
    compute_metrics,
    evaluate_batch,
    metrics_by_category,
)
from ups.conformal.predictors import (
    APSPredictor,
    CalibratedPredictor,
    ForewarnPredictor,
    NotFittedError,
    SequenceConformalPredictor,
    SetPredictor,
    SimpleSetPredictor,
)
from ups.conformal.quantile import conformal_quantile, quantile_rank
from ups.conformal.scores import (
    RULES,
    Rule,
    aps_episode_scores_batch,
    aps_scores,
    episode_score,
    episode_scores_batch,
    query_score,
    query_scores_batch,
)
from ups.conformal.sets import aps_set, prediction_set, simple_set

__all__ = [
    "RULES",
    "APSPredictor",
    "CalibratedPredictor",
    "CoverageAudit",
    "EpisodeBatch",
    "ForewarnPredictor",
    "Metrics",
    "NotFittedError",
    "Rule",
    "SequenceConformalPredictor",
    "SetOutcomes",
    "SetPredictor",
    "SimpleSetPredictor",
    "aps_episode_scores_batch",
    "aps_scores",
    "aps_set",
    "compute_metrics",
    "conformal_quantile",
    "coverage_audit",
    "episode_score",
    "episode_scores_batch",
    "evaluate_batch",
    "metrics_by_category",
    "prediction_set",
    "quantile_rank",
    "query_score",
    "query_scores_batch",
    "simple_set",
]
