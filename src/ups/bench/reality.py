"""Conformal coverage against what the robot would really do, not against what was imagined.

The paper calibrates on the annotator's labels of *imagined* outcomes, so its guarantee is about
narrations: when the world model imagines a placement the robot would drop, a verifier that
trusts the narration is "covered" and the robot still fails. With an oracle that replayed every
sample (``ups bench sim`` with the simulator replaying), each option's real truth is known
(:func:`ups.outcomes.realised_episode`) and three predictors can be compared on it:

- **CP, imagined labels**: the paper's predictor, calibrated as collected;
- **CP, real labels**: the same score, calibrated on the realised truth of the calibration
  episodes; split conformal then covers the *real* outcome at 1 - eps on exchangeable test
  episodes, whatever the world model's errors (the price is larger sets);
- **CP + uncertainty gate**: the paper's predictor, plus a world-model uncertainty gate that
  hands a phase to a person when the ensemble's largest per-sample spread reaches a
  threshold. The threshold is the largest one whose gated coverage against real outcomes on
  the calibration episodes reaches 1 - eps; this is an empirical rule, not a theorem.

A gated phase counts as covered (the person decides it) and as a request for help.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ups.conformal.predictors import SequenceConformalPredictor
from ups.conformal.scores import Rule
from ups.outcomes import TaskOutcomes, realised_scores
from ups.types import Category, Decision, DecisionKind, ScoredEpisode

CATEGORIES: tuple[str, ...] = ("all", *(c.value for c in Category))


def has_real_outcomes(episodes: Sequence[ScoredEpisode]) -> bool:
    """Whether every episode carries the real outcome of each of its samples."""
    return bool(episodes) and all(
        all(keys is not None for keys in s.episode.metadata.get("sample_outcomes") or [None])
        for s in episodes
    )


def phase_uncertainty(scored: ScoredEpisode) -> list[float]:
    """Per query, the world model's largest per-sample uncertainty (0 when none was recorded)."""
    recorded = scored.episode.metadata.get("sample_uncertainty") or []
    values = [max(u) if u else 0.0 for u in recorded]
    return values + [0.0] * (scored.episode.n_queries - len(values))


@dataclass(frozen=True)
class GatedOutcome:
    """One episode under a predictor (and gate): covered against each ground truth, and
    whether the robot asked for help anywhere."""

    category: str
    covered_real: bool
    covered_imagined: bool
    asked: bool
    gated: bool


def gated_outcomes(
    predictor: SequenceConformalPredictor,
    imagined: Sequence[ScoredEpisode],
    real: Sequence[ScoredEpisode],
    threshold: float = np.inf,
) -> list[GatedOutcome]:
    """Each episode's coverage with a phase gated when its uncertainty reaches ``threshold``."""
    results = []
    for seen, truth in zip(imagined, real, strict=True):
        covered_real = covered_imagined = True
        asked = gated = False
        for probs, seen_set, real_set, uncertainty in zip(
            seen.probs,
            seen.episode.true_sets,
            truth.episode.true_sets,
            phase_uncertainty(seen),
            strict=True,
        ):
            if uncertainty >= threshold:
                gated = asked = True
                continue
            members = predictor.predict_set(probs)
            covered_real &= real_set <= members.members
            covered_imagined &= seen_set <= members.members
            asked |= Decision.from_set(members).kind is not DecisionKind.EXECUTE
        results.append(
            GatedOutcome(seen.episode.category.value, covered_real, covered_imagined, asked, gated)
        )
    return results


def gate_threshold(
    predictor: SequenceConformalPredictor,
    imagined: Sequence[ScoredEpisode],
    real: Sequence[ScoredEpisode],
    epsilon: float,
) -> float:
    """The largest threshold whose gated coverage against real outcomes reaches ``1 - eps``
    on these (calibration) episodes; infinity when the predictor reaches it ungated."""
    candidates = sorted({u for s in imagined for u in phase_uncertainty(s)}, reverse=True)
    threshold = float("inf")
    for candidate in [threshold, *candidates]:
        outcomes = gated_outcomes(predictor, imagined, real, candidate)
        threshold = candidate
        if np.mean([o.covered_real for o in outcomes]) >= 1 - epsilon:
            break
    return threshold


def summarise(outcomes: Sequence[GatedOutcome]) -> dict[str, dict[str, float]]:
    """Per category (and all): coverage against real and imagined truth, help and gate rates."""
    table: dict[str, dict[str, float]] = {}
    for category in CATEGORIES:
        group = [o for o in outcomes if category in ("all", o.category)]
        if not group:
            continue
        table[category] = {
            "n": float(len(group)),
            "coverage_real": float(np.mean([o.covered_real for o in group])),
            "coverage_imagined": float(np.mean([o.covered_imagined for o in group])),
            "asks": float(np.mean([o.asked for o in group])),
            "gated": float(np.mean([o.gated for o in group])),
        }
    return table


@dataclass(frozen=True)
class RealityEvaluation:
    """The three predictors on the test episodes, against real outcomes."""

    qhat: dict[str, float]
    threshold: float
    """The uncertainty gate's threshold (infinity: never gates)."""
    metrics: dict[str, dict[str, dict[str, float]]]
    """Predictor -> category -> metric."""

    def to_dict(self) -> dict[str, Any]:
        threshold = None if np.isinf(self.threshold) else self.threshold
        return {"qhat": self.qhat, "gate_threshold": threshold, "metrics": self.metrics}

    def markdown(self) -> str:
        header = (
            "| predictor | category | n | coverage (real) | coverage (imagined) | asks | gated |"
        )
        lines = [header, "|---|---|---|---|---|---|---|"]
        for name, by_category in self.metrics.items():
            for category, m in by_category.items():
                lines.append(
                    f"| {name} | {category} | {int(m['n'])} | {m['coverage_real']:.2f} | "
                    f"{m['coverage_imagined']:.2f} | {m['asks']:.2f} | {m['gated']:.2f} |"
                )
        return "\n".join(lines) + "\n"


IMAGINED, REAL, GATED = "CP, imagined labels", "CP, real labels", "CP + uncertainty gate"


def evaluate_reality(
    calibration: Sequence[ScoredEpisode],
    test: Sequence[ScoredEpisode],
    outcomes: TaskOutcomes,
    epsilon: float,
    rule: Rule = "ups",
) -> RealityEvaluation:
    """Calibrate the three predictors on ``calibration`` and measure them on ``test``; both
    splits must carry real outcomes (:func:`has_real_outcomes`)."""
    for name, split in (("calibration", calibration), ("test", test)):
        if not has_real_outcomes(split):
            raise ValueError(
                f"the {name} episodes carry no real outcomes: collect them with an oracle "
                "(`ups bench sim` without --no-oracle)"
            )
    calibration_real = realised_scores(calibration, outcomes)
    test_real = realised_scores(test, outcomes)
    plain = SequenceConformalPredictor(epsilon, rule).fit(calibration)
    on_real = SequenceConformalPredictor(epsilon, rule).fit(calibration_real)
    threshold = gate_threshold(plain, calibration, calibration_real, epsilon)
    return RealityEvaluation(
        qhat={IMAGINED: plain.qhat, REAL: on_real.qhat},
        threshold=threshold,
        metrics={
            IMAGINED: summarise(gated_outcomes(plain, test, test_real)),
            REAL: summarise(gated_outcomes(on_real, test, test_real)),
            GATED: summarise(gated_outcomes(plain, test, test_real, threshold)),
        },
    )
