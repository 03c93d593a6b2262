"""The narration-level benchmark: the paper's UQ comparison without a simulator.

Episodes of a task are generated from its instruction table and outcome templates, scored by a
verifier, calibrated on the calibration split and evaluated on the test split for the paper's
three uncertainty-quantification methods (Simple Set, APS, CP) plus Forewarn's uncalibrated
argmax. Everything lands in a run directory: scored episodes (resumable JSONL), results JSON,
a markdown table, the Fig. 5-style bars and the calibration-score histogram.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ups.bench.collect import score_episodes
from ups.bench.episodes import generate_split
from ups.bench.figures import plot_score_histograms, plot_uq_bars
from ups.bench.policy_model import default_policy_model
from ups.bench.scorers import EpisodeScorer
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
from ups.tasks.instructions import SPLITS, Split
from ups.types import Category, ScoredEpisode


@dataclass(frozen=True)
class NarrationConfig:
    task: str
    epsilon: float = 0.15
    rule: Rule = "ups"
    seed: int = 0
    k: int = 10
    aps_randomized: bool = False

    def __post_init__(self) -> None:
        check_rule(self.rule)


@dataclass(frozen=True)
class NarrationResult:
    config: NarrationConfig
    run_dir: Path
    metrics: dict[str, dict[str, Metrics]]
    qhat: dict[str, float]
    composition: dict[str, dict[str, Any]]
    calibration_scores: list[float]
    calibration_categories: list[str]


def make_predictors(config: NarrationConfig) -> dict[str, SetPredictor]:
    """The paper's three UQ methods and the uncalibrated Forewarn reference."""
    aps_rng = np.random.default_rng([config.seed, 7]) if config.aps_randomized else None
    return {
        "Simple Set": SimpleSetPredictor(config.epsilon),
        "APS": APSPredictor(
            config.epsilon, config.rule, randomized=config.aps_randomized, rng=aps_rng
        ),
        "CP": SequenceConformalPredictor(config.epsilon, config.rule),
        "Forewarn": ForewarnPredictor(),
    }


def composition(episodes: list[ScoredEpisode], unscorable: dict[str, str]) -> dict[str, Any]:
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


def run_narration_benchmark(
    config: NarrationConfig,
    scorer: EpisodeScorer,
    run_dir: Path,
    *,
    progress: bool = True,
) -> NarrationResult:
    run = RunDir.open(
        run_dir,
        kind="bench-narration",
        config={"benchmark": asdict(config), "verifier": scorer.config(), "scorer": scorer.name},
        seeds={"episodes": config.seed},
    )
    policy = default_policy_model(config.task, config.k)
    scored: dict[Split, list[ScoredEpisode]] = {}
    unscorable: dict[Split, dict[str, str]] = {}
    for split in SPLITS:
        episodes = generate_split(config.task, split, policy, config.seed, k=config.k)
        outcome = score_episodes(
            episodes,
            scorer,
            run.file(f"scored/{split}.jsonl"),
            progress=progress,
            description=f"{config.task} {split}",
        )
        scored[split], unscorable[split] = outcome.scored, outcome.failures
    summary: dict[str, dict[str, Any]] = {
        split: composition(scored[split], unscorable[split]) for split in SPLITS
    }
    if not scored["calibration"] or not scored["test"]:
        result = NarrationResult(config, run.path, {}, {}, summary, [], [])
    else:
        result = _calibrate_and_evaluate(config, run.path, scored, summary)
    write_outputs(result, run, scorer.name)
    return result


def _calibrate_and_evaluate(
    config: NarrationConfig,
    run_dir: Path,
    scored: dict[Split, list[ScoredEpisode]],
    summary: dict[str, dict[str, Any]],
) -> NarrationResult:
    calibration = EpisodeBatch.from_episodes(scored["calibration"])
    test = EpisodeBatch.from_episodes(scored["test"])
    metrics: dict[str, dict[str, Metrics]] = {}
    qhat: dict[str, float] = {}
    predictors = make_predictors(config)
    for name, predictor in predictors.items():
        predictor.fit_batch(calibration)
        if isinstance(predictor, CalibratedPredictor):
            qhat[name] = predictor.qhat
        metrics[name] = metrics_by_category(evaluate_batch(predictor, test))
    cp = predictors["CP"]
    assert isinstance(cp, SequenceConformalPredictor) and cp.calibration_scores_ is not None
    return NarrationResult(
        config=config,
        run_dir=run_dir,
        metrics=metrics,
        qhat=qhat,
        composition=summary,
        calibration_scores=cp.calibration_scores_.tolist(),
        calibration_categories=calibration.categories.tolist(),
    )


def write_outputs(result: NarrationResult, run: RunDir, scorer_name: str) -> None:
    config = result.config
    title = f"{config.task}: {scorer_name}, 1-eps = {1 - config.epsilon:.2f}, rule {config.rule}"
    payload = {
        "config": asdict(config),
        "verifier": scorer_name,
        "qhat": result.qhat,
        "composition": result.composition,
        "metrics": {
            method: {category: m.to_dict() for category, m in by_category.items()}
            for method, by_category in result.metrics.items()
        },
        "calibration_scores": result.calibration_scores,
        "calibration_categories": result.calibration_categories,
    }
    run.file("results.json").write_text(json.dumps(payload, indent=2) + "\n")
    outputs = {
        "scored/calibration.jsonl": "scored calibration episodes (one JSON per line)",
        "scored/test.jsonl": "scored test episodes",
        "results.json": "metrics per method and category, q-hat, dataset composition",
        "results.md": "the metrics table",
    }
    unscorable = {split: c["unscorable"] for split, c in result.composition.items()}
    lines = [f"# {title}\n"]
    if any(unscorable.values()):
        lines.append(
            f"Episodes the verifier could not score (left out, reasons in "
            f"scored/<split>.failures.jsonl): {unscorable}\n"
        )
    if not result.metrics:
        lines.append("No metrics: a split has no scored episode, so nothing can be calibrated.\n")
        run.file("results.md").write_text("\n".join(lines))
    else:
        run.file("results.md").write_text(
            "\n".join(lines) + "\n" + metrics_markdown(result.metrics)
        )
        plot_uq_bars(result.metrics, config.epsilon, run.file("uq_bars.png"), title=title)
        plot_score_histograms(
            result.calibration_scores,
            result.calibration_categories,
            result.qhat["CP"],
            run.file("calibration_scores.png"),
            title=f"{config.task}: calibration scores ({scorer_name})",
        )
        outputs["uq_bars.png"] = "coverage / clarification rate / set size per category (Fig. 5)"
        outputs["calibration_scores.png"] = "calibration score histograms with q-hat (App. C)"
    for name, description in outputs.items():
        run.record_output(name, description)
