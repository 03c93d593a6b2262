"""The paper's uncertainty-quantification comparison on scored episodes (Figs. 5-7, App. C).

Shared by every benchmark that scores labelled episodes (narration-level, simulated): calibrate
Simple Set, APS and CP on the calibration split, evaluate them with Forewarn's argmax on the
test split, summarise what was scored, and say plainly whether the verifier's scores carry any
information about the true options at all.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ups.bench.figures import plot_score_histograms, plot_uq_bars
from ups.bench.tables import metrics_markdown
from ups.conformal.batch import EpisodeBatch
from ups.conformal.metrics import Metrics, evaluate_batch, metrics_by_category
from ups.conformal.predictors import (
    APSPredictor,
    CalibratedPredictor,
    ForewarnPredictor,
    SequenceConformalPredictor,
    SetPredictor,
    SimpleSetPredictor,
)
from ups.conformal.scores import Rule, check_rule
from ups.runs import RunDir
from ups.types import Category, ScoredEpisode


@dataclass(frozen=True)
class UQSettings:
    epsilon: float = 0.15
    rule: Rule = "ups"
    aps_randomized: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        check_rule(self.rule)


def make_predictors(settings: UQSettings) -> dict[str, SetPredictor]:
    """The paper's three UQ methods and the uncalibrated Forewarn reference."""
    aps_rng = np.random.default_rng([settings.seed, 7]) if settings.aps_randomized else None
    return {
        "Simple Set": SimpleSetPredictor(settings.epsilon),
        "APS": APSPredictor(
            settings.epsilon, settings.rule, randomized=settings.aps_randomized, rng=aps_rng
        ),
        "CP": SequenceConformalPredictor(settings.epsilon, settings.rule),
        "Forewarn": ForewarnPredictor(),
    }


def composition(episodes: Sequence[ScoredEpisode], unscorable: Mapping[str, str]) -> dict[str, Any]:
    """What was scored: episodes per category, phases with no correct option, episodes the
    verifier could not score, and the verifier's mean cost per query."""
    counts = {c.value: 0 for c in Category}
    phase_failures: dict[str, int] = {}
    for scored in episodes:
        episode = scored.episode
        counts[episode.category.value] += 1
        if episode.metadata.get("instruction_category") == Category.STRAIGHTFORWARD.value:
            for query, labels in zip(episode.queries, episode.true_sets, strict=True):
                phase = query.phase or "?"
                failed = labels == {query.none_index}
                phase_failures[phase] = phase_failures.get(phase, 0) + int(failed)
    queries = sum(s.episode.n_queries for s in episodes)
    cost = {
        key: sum(float(s.usage.get(key, 0.0)) for s in episodes) / queries if queries else 0.0
        for key in ("calls", "prompt_tokens", "completion_tokens")
    }
    return {
        "n": len(episodes),
        "categories": counts,
        "straightforward_phase_failures": phase_failures,
        "unscorable": len(unscorable),
        "per_query_cost": cost,
    }


def informativeness(episodes: Sequence[ScoredEpisode], phase: str | None = None) -> dict[str, Any]:
    """Does the verifier put more mass on the true options than a uniform guess would?

    Compares, per query (of ``phase`` only, when given), the probability mass on the true set
    with |true| / n (what uniform scores give) over all queries, with a standard error. A
    verifier that is not clearly above uniform gives coverage only through large sets: every
    figure built on it says so. Per phase, because a phase whose outcome does not depend on the
    instruction (a grasp) is easy and would flatter the average.
    """
    gaps = []
    for scored in episodes:
        for query, probs, labels in zip(
            scored.episode.queries, scored.probs, scored.episode.true_sets, strict=True
        ):
            if phase is None or query.phase == phase:
                mass = sum(probs[y] for y in labels)
                gaps.append(mass - len(labels) / len(probs))
    if not gaps:
        return {
            "queries": 0,
            "true_mass_over_uniform": math.nan,
            "standard_error": math.nan,
            "informative": False,
        }
    values = np.asarray(gaps)
    error = float(values.std(ddof=1) / math.sqrt(values.size)) if values.size > 1 else math.inf
    gap = float(values.mean())
    result: dict[str, Any] = {
        "queries": int(values.size),
        "true_mass_over_uniform": gap,
        "standard_error": error,
        "informative": bool(gap > 3 * error),
    }
    if phase is None:
        phases = dict.fromkeys(q.phase for e in episodes for q in e.episode.queries if q.phase)
        result["by_phase"] = {name: informativeness(episodes, name) for name in phases}
    return result


@dataclass(frozen=True)
class UQEvaluation:
    metrics: dict[str, dict[str, Metrics]]
    """Method -> category -> metrics on the test split (empty if nothing could be calibrated)."""
    qhat: dict[str, float]
    calibration_scores: list[float]
    calibration_categories: list[str]
    composition: dict[str, dict[str, Any]]
    informativeness: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return {
            "qhat": self.qhat,
            "composition": self.composition,
            "informativeness": self.informativeness,
            "metrics": {
                method: {category: m.to_dict() for category, m in by_category.items()}
                for method, by_category in self.metrics.items()
            },
            "calibration_scores": self.calibration_scores,
            "calibration_categories": self.calibration_categories,
        }


def evaluate_uq(
    calibration: Sequence[ScoredEpisode],
    test: Sequence[ScoredEpisode],
    settings: UQSettings,
    unscorable: Mapping[str, Mapping[str, str]] | None = None,
) -> UQEvaluation:
    """Calibrate on ``calibration``, evaluate on ``test`` (either may be empty: no metrics)."""
    failures = unscorable or {}
    summary = {
        "calibration": composition(calibration, failures.get("calibration", {})),
        "test": composition(test, failures.get("test", {})),
    }
    info = informativeness([*calibration, *test])
    if not calibration or not test:
        return UQEvaluation({}, {}, [], [], summary, info)
    calibration_batch = EpisodeBatch.from_episodes(calibration)
    test_batch = EpisodeBatch.from_episodes(test)
    metrics: dict[str, dict[str, Metrics]] = {}
    qhat: dict[str, float] = {}
    predictors = make_predictors(settings)
    for name, predictor in predictors.items():
        predictor.fit_batch(calibration_batch)
        if isinstance(predictor, CalibratedPredictor):
            qhat[name] = predictor.qhat
        metrics[name] = metrics_by_category(evaluate_batch(predictor, test_batch))
    cp = predictors["CP"]
    assert isinstance(cp, SequenceConformalPredictor) and cp.calibration_scores_ is not None
    return UQEvaluation(
        metrics=metrics,
        qhat=qhat,
        calibration_scores=cp.calibration_scores_.tolist(),
        calibration_categories=calibration_batch.categories.tolist(),
        composition=summary,
        informativeness=info,
    )


def uq_notes(evaluation: UQEvaluation) -> list[str]:
    """Plain statements a reader needs before looking at the numbers."""
    notes = []
    unscorable = {split: c["unscorable"] for split, c in evaluation.composition.items()}
    if any(unscorable.values()):
        notes.append(
            "Episodes the verifier could not score were left out (reasons in the "
            f"`*.failures.jsonl` files): {unscorable}."
        )
    info = evaluation.informativeness
    if info["queries"] and not info["informative"]:
        notes.append(
            "**The verifier's scores carry no measurable information about the true options**: "
            f"its mass on them exceeds a uniform guess by {info['true_mass_over_uniform']:+.3f} "
            f"(standard error {info['standard_error']:.3f}, {info['queries']} queries). Coverage "
            "below comes from large sets, not from the verifier; comparisons between score "
            "functions and UQ methods need an informative verifier to mean anything."
        )
    if info["queries"]:
        phases = ", ".join(
            f"{name} {part['true_mass_over_uniform']:+.3f}"
            for name, part in info.get("by_phase", {}).items()
        )
        notes.append(
            "Mass on the true options above a uniform guess: "
            f"{info['true_mass_over_uniform']:+.3f} over all queries ({phases})."
        )
    if not evaluation.metrics:
        notes.append("No metrics: a split has no scored episode, so nothing can be calibrated.")
    return notes


def write_uq(
    run: RunDir, evaluation: UQEvaluation, title: str, epsilon: float, prefix: str = ""
) -> tuple[str, dict[str, str]]:
    """Figures of one evaluation; returns its markdown section and the files written."""
    lines = [f"## {title}", "", *uq_notes(evaluation), ""]
    outputs: dict[str, str] = {}
    if evaluation.metrics:
        lines.append(metrics_markdown(evaluation.metrics))
        qhat = ", ".join(f"{name} {value:.3f}" for name, value in evaluation.qhat.items())
        lines.append(f"q-hat: {qhat}\n")
        bars, hist = f"{prefix}uq_bars.png", f"{prefix}calibration_scores.png"
        plot_uq_bars(evaluation.metrics, epsilon, run.file(bars), title=title)
        plot_score_histograms(
            evaluation.calibration_scores,
            evaluation.calibration_categories,
            evaluation.qhat["CP"],
            run.file(hist),
            title=f"calibration scores: {title}",
        )
        outputs[bars] = "coverage / clarification rate / set size per category (Fig. 5)"
        outputs[hist] = "calibration score histograms with q-hat (Appendix C)"
    return "\n".join(lines), outputs
