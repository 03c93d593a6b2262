"""The narration-level benchmark: the paper's UQ comparison without a simulator.

Episodes of a task are generated from its instruction table and outcome templates, scored by a
verifier, calibrated on the calibration split and evaluated on the test split for the paper's
three uncertainty-quantification methods (Simple Set, APS, CP) plus Forewarn's uncalibrated
argmax. Everything lands in a run directory: scored episodes (resumable JSONL), results JSON,
a markdown table, the Fig. 5-style bars and the calibration-score histogram.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ups import tasks
from ups.bench.collect import score_episodes
from ups.bench.episodes import generate_split
from ups.bench.policy_model import default_policy_model
from ups.bench.scorers import EpisodeScorer
from ups.bench.uq import UQEvaluation, UQSettings, evaluate_uq, write_uq
from ups.config import at_least, one_of, open_unit
from ups.conformal.scores import RULES, Rule
from ups.runs import RunDir
from ups.tasks.instructions import SPLITS, Split
from ups.types import ScoredEpisode


@dataclass(frozen=True)
class NarrationConfig:
    task: str = field(default="", metadata={"help": "a registered task (empty: the first)"})
    epsilon: float = field(
        default=0.15, metadata={"help": "error budget; the coverage target is 1 - epsilon"}
    )
    rule: Rule = field(default="ups", metadata={"help": f"coverage rule: {' | '.join(RULES)}"})
    seed: int = field(
        default=0, metadata={"help": "seed of the episodes (instruction split, samples)"}
    )
    k: int = field(default=10, metadata={"help": "policy samples per phase"})
    aps_randomized: bool = field(default=False, metadata={"help": "randomised APS last-label rule"})

    def __post_init__(self) -> None:
        if not self.task:
            object.__setattr__(self, "task", tasks.names()[0])
        one_of("task", self.task, tasks.names())
        open_unit("epsilon", self.epsilon)
        one_of("rule", self.rule, RULES)
        at_least("k", self.k, 1)

    @property
    def uq(self) -> UQSettings:
        return UQSettings(self.epsilon, self.rule, self.aps_randomized, self.seed)


@dataclass(frozen=True)
class NarrationResult:
    config: NarrationConfig
    run_dir: Path
    evaluation: UQEvaluation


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
    task = tasks.get(config.task)
    policy = default_policy_model(task, config.k)
    scored: dict[Split, list[ScoredEpisode]] = {}
    unscorable: dict[str, dict[str, str]] = {}
    for split in SPLITS:
        episodes = generate_split(task, split, policy, config.seed, k=config.k)
        outcome = score_episodes(
            episodes,
            scorer,
            run.file(f"scored/{split}.jsonl"),
            progress=progress,
            description=f"{config.task} {split}",
        )
        scored[split], unscorable[split] = outcome.scored, outcome.failures
    evaluation = evaluate_uq(scored["calibration"], scored["test"], config.uq, unscorable)
    title = f"{config.task}: {scorer.name}, 1-eps = {1 - config.epsilon:.2f}, rule {config.rule}"
    section, figures = write_uq(run, evaluation, title, config.epsilon)
    payload = {"config": asdict(config), "verifier": scorer.name, **evaluation.to_dict()}
    run.file("results.json").write_text(json.dumps(payload, indent=2) + "\n")
    run.file("results.md").write_text(section)
    outputs = {
        "scored/calibration.jsonl": "scored calibration episodes (one JSON per line)",
        "scored/test.jsonl": "scored test episodes",
        "results.json": "metrics per method and category, q-hat, dataset composition",
        "results.md": "the metrics table",
        **figures,
    }
    for name, description in outputs.items():
        run.record_output(name, description)
    return NarrationResult(config, run.path, evaluation)
