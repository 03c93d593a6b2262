"""``ups bench sim``: calibration and closed-loop evaluation on the simulated square-nut task.

The paper's simulation protocol (Section V-A, Appendices C-E), end to end:

1. collect labelled episodes in the simulator: 80 calibration and 40 test (initial state,
   instruction) pairs from the paper's nut_square instruction splits, K imagined samples per
   phase, true sets from the annotator, the correct option executed between phases;
2. score them with each score function and compare Simple Set / APS / CP (Fig. 5, and the
   logits ablation of Appendix C);
3. steer the 40 test scenarios closed loop with the base policy, Forewarn and UPS with
   clarification, a simulated user holding the hidden intent (Tables, Section V-B);
4. report tables, figures and narration fidelity, all recomputed from the stored records.

Every step appends its records as it goes and resumes where it stopped.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import Progress

from ups.bench.collect import score_episodes
from ups.bench.fidelity import episode_fidelity, trace_fidelity
from ups.bench.figures import plot_steering
from ups.bench.scorers import LanguageModelScorer
from ups.bench.tables import steering_markdown
from ups.bench.uq import UQEvaluation, UQSettings, evaluate_uq, write_uq
from ups.conformal.predictors import ForewarnPredictor, SequenceConformalPredictor
from ups.conformal.scores import Rule, check_rule
from ups.imagine.protocols import Policy, WorldModel
from ups.records import append_record, read_records
from ups.runs import RunDir
from ups.steer.calibration import collect_labelled_episode
from ups.steer.clarifiers import FreeTextClarifier
from ups.steer.evaluation import summarize_by
from ups.steer.steerer import ExecutionSpec, Steerer, SteeringConfig, Verifier
from ups.steer.trace import ExecutionTrace
from ups.steer.users import SimulatedUser
from ups.tasks.instructions import SPLITS, Split, SplitSpec, split_instructions
from ups.types import Episode, ScoredEpisode
from ups.verify.backends.base import Backend

TASK = "nut_square"
METHODS = ("base", "forewarn", "ups")
WORLD_MODELS = ("latent", "simulator")
# Initial-state seeds of the benchmark, far from those of demos, training rollouts and policy
# evaluation, so that calibration and test scenarios are fresh.
SEED_BASE: dict[Split, int] = {"calibration": 3_000_000, "test": 4_000_000}


@dataclass(frozen=True)
class SimBenchConfig:
    epsilon: float = 0.15
    rule: Rule = "ups"
    seed: int = 0
    k: int = 10
    n_calibration: int = 40
    """Calibration pairs per instruction category (straightforward, ambiguous)."""
    n_test: int = 20
    world_model: str = "latent"
    """``latent`` (the learned world model) or ``simulator`` (the ablation without model error)."""
    llm: str = "local:smollm2"
    uq_scores: tuple[str, ...] = ("vanilla", "cot", "bayesian_intent", "logits")
    steering_score: str = "bayesian_intent"
    """Score function of the UPS method in closed loop."""
    methods: tuple[str, ...] = METHODS
    oracle: bool = True
    """Replay every sample's plan in the simulator to know its real outcome (TN/FN, fidelity)."""
    max_rounds: int = 2
    horizons: tuple[tuple[str, int], ...] = ()
    """Phase horizons (empty: the task's defaults)."""
    policy_dir: str = ""
    """Policy checkpoint directory (empty: the shipped policy)."""
    world_model_dir: str = ""
    """Latent world-model checkpoint directory (empty: the shipped one)."""

    def __post_init__(self) -> None:
        check_rule(self.rule)
        if self.world_model not in WORLD_MODELS:
            raise ValueError(f"world_model must be one of {WORLD_MODELS}, got {self.world_model!r}")
        unknown = set(self.methods) - set(METHODS)
        if unknown:
            raise ValueError(f"unknown methods {sorted(unknown)}: use {', '.join(METHODS)}")

    @classmethod
    def quick(cls, **overrides: Any) -> SimBenchConfig:
        """A reduced run that exercises every step in a couple of minutes."""
        settings: dict[str, Any] = {
            "k": 3,
            "n_calibration": 2,
            "n_test": 1,
            "uq_scores": ("logits",),
            "steering_score": "logits",
            "oracle": False,
            "max_rounds": 1,
            "horizons": (("grasp", 64), ("place", 96)),
        }
        settings.update(overrides)
        return cls(**settings)


@dataclass(frozen=True)
class SimScenario:
    spec: ExecutionSpec
    plausible_intents: tuple[str, ...]
    index: int


def scenarios(config: SimBenchConfig, split: Split) -> list[SimScenario]:
    """The (initial state, instruction, hidden intent) triples of one split."""
    spec = SplitSpec(config.n_calibration, config.n_test, disjoint=True)
    instructions = split_instructions(TASK, config.seed, spec)[split]
    result = []
    for i, instruction in enumerate(instructions):
        rng = np.random.default_rng([config.seed, SEED_BASE[split], i])
        intent = str(rng.choice(list(instruction.plausible_intents)))
        result.append(
            SimScenario(
                ExecutionSpec(
                    execution_id=f"{split}/{i:03d}",
                    instruction=instruction.text,
                    category=instruction.category.value,
                    user_intent=intent,
                    seed=SEED_BASE[split] + config.seed * 10_000 + i,
                    metadata={
                        "instruction_index": instruction.index,
                        "intent_label": instruction.intent_label,
                    },
                ),
                instruction.plausible_intents,
                i,
            )
        )
    return result


@dataclass
class SimBenchmark:
    """One run of the simulated benchmark in one run directory."""

    config: SimBenchConfig
    run_dir: Path
    progress: bool = True
    cache_path: Path | None = None
    _unavailable: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.run = RunDir.open(
            self.run_dir,
            kind="bench-sim",
            config=asdict(self.config),
            seeds={"seed": self.config.seed},
        )

    # ------------------------------------------------------------------ components
    @cached_property
    def policy(self) -> Policy:
        from ups.policies.diffusion import DiffusionPolicy, load_shipped_policy

        if self.config.policy_dir:
            return DiffusionPolicy.load(Path(self.config.policy_dir))
        return load_shipped_policy()

    @cached_property
    def world_model(self) -> WorldModel:
        if self.config.world_model == "simulator":
            from ups.world_models.simulator import SimulatorWorldModel

            return SimulatorWorldModel()
        from ups.world_models.latent import LatentWorldModel, load_shipped_world_model

        if self.config.world_model_dir:
            return LatentWorldModel.load(Path(self.config.world_model_dir))
        return load_shipped_world_model()

    @cached_property
    def oracle(self) -> WorldModel | None:
        # The simulator world model already imagines the real outcome: no replay needed.
        if not self.config.oracle or self.config.world_model == "simulator":
            return None
        from ups.world_models.simulator import SimulatorWorldModel

        return SimulatorWorldModel()

    @cached_property
    def env(self) -> Any:
        from ups.tasks.nut_square.steering import NutSquareSteeringEnv

        return NutSquareSteeringEnv(horizons=dict(self.config.horizons) or None)

    @cached_property
    def backend(self) -> Backend:
        from ups.verify.backends.spec import open_backend
        from ups.verify.cache import CacheMode, cached

        return cached(open_backend(self.config.llm), self.cache_path, CacheMode.READ_WRITE)

    def steerer(self, method: str, verifier: Verifier | None) -> Steerer:
        from ups.tasks.nut_square.narrator import NutSquareNarrator

        return Steerer(
            env=self.env,
            policy=self.policy,
            world_model=self.world_model,
            narrator=NutSquareNarrator(),
            verifier=verifier,
            method=method,
            config=SteeringConfig(k=self.config.k, max_rounds=self.config.max_rounds),
            oracle=self.oracle,
        )

    # ------------------------------------------------------------------ 1. labelled episodes
    def episodes(self, split: Split) -> list[Episode]:
        path = self.run.file(f"episodes/{split}.jsonl")
        stored = {r["episode_id"]: Episode.from_dict(r) for r in read_records(path)}
        todo = [s for s in scenarios(self.config, split) if s.spec.execution_id not in stored]
        if todo:
            annotator = self.steerer("annotator", None)
            with Progress(disable=not self.progress, transient=True) as bar:
                task = bar.add_task(f"collecting {split} episodes", total=len(todo))
                for scenario in todo:
                    rng = np.random.default_rng(
                        [self.config.seed, 1, SEED_BASE[split], scenario.index]
                    )
                    episode, _ = collect_labelled_episode(
                        annotator, scenario.spec, scenario.plausible_intents, rng
                    )
                    append_record(path, episode.to_dict())
                    stored[episode.episode_id] = episode
                    bar.advance(task)
        return [stored[s.spec.execution_id] for s in scenarios(self.config, split)]

    # ------------------------------------------------------------------ 2. UQ comparison
    def scored(self, score: str, split: Split) -> tuple[list[ScoredEpisode], dict[str, str]]:
        from ups.verify.scores import score_function

        scorer = LanguageModelScorer(score_function(score, self.backend), self.config.llm)
        outcome = score_episodes(
            self.episodes(split),
            scorer,
            self.run.file(f"scored/{score}/{split}.jsonl"),
            progress=self.progress,
            description=f"{score} {split}",
        )
        return outcome.scored, outcome.failures

    def uq(self, score: str) -> UQEvaluation:
        calibration, cal_failures = self.scored(score, "calibration")
        test, test_failures = self.scored(score, "test")
        settings = UQSettings(self.config.epsilon, self.config.rule, seed=self.config.seed)
        return evaluate_uq(
            calibration, test, settings, {"calibration": cal_failures, "test": test_failures}
        )

    # ------------------------------------------------------------------ 3. closed loop
    def verifier(self, method: str) -> Verifier | None:
        from ups.verify.scores import score_function

        if method == "base":
            return None
        if method == "forewarn":
            return Verifier(score_function("forewarn", self.backend), ForewarnPredictor())
        calibration, _ = self.scored(self.config.steering_score, "calibration")
        if not calibration:
            self._unavailable[method] = (
                f"{self.config.steering_score} on {self.config.llm} scored no calibration "
                "episode, so there is no q-hat to steer with"
            )
            return None
        predictor = SequenceConformalPredictor(self.config.epsilon, self.config.rule).fit(
            calibration
        )
        return Verifier(
            score_function(self.config.steering_score, self.backend),
            predictor,
            FreeTextClarifier(self.backend),
        )

    def traces(self, method: str) -> list[ExecutionTrace]:
        path = self.run.file(f"traces/{method}.jsonl")
        stored = {r["execution_id"]: ExecutionTrace.from_dict(r) for r in read_records(path)}
        todo = [s for s in scenarios(self.config, "test") if s.spec.execution_id not in stored]
        if todo:
            verifier = self.verifier(method)
            if method in self._unavailable:
                return []
            steerer = self.steerer(method, verifier)
            with Progress(disable=not self.progress, transient=True) as bar:
                task = bar.add_task(f"steering with {method}", total=len(todo))
                for scenario in todo:
                    user = SimulatedUser(
                        TASK,
                        scenario.spec.user_intent,
                        np.random.default_rng([self.config.seed, 3, scenario.index]),
                    )
                    rng = np.random.default_rng([self.config.seed, 4, scenario.index])
                    result = steerer.run(scenario.spec, user, rng)
                    for record in result.interventions:
                        name = f"{record.execution_id.replace('/', '-')}-{record.phase}.npz"
                        record.save(self.run.file(f"interventions/{method}/{name}"))
                    append_record(path, result.trace.to_dict())
                    stored[scenario.spec.execution_id] = result.trace
                    bar.advance(task)
        return [stored[s.spec.execution_id] for s in scenarios(self.config, "test")]

    # ------------------------------------------------------------------ 4. everything + report
    def run_all(self) -> dict[str, Any]:
        for split in SPLITS:
            self.episodes(split)
        uq = {score: self.uq(score) for score in self.config.uq_scores}
        traces = {method: self.traces(method) for method in self.config.methods}
        return self.report(uq, traces)

    def report(
        self, uq: dict[str, UQEvaluation], traces: dict[str, list[ExecutionTrace]]
    ) -> dict[str, Any]:
        config = self.config
        sections = [
            f"# Simulated nut_square benchmark ({config.world_model} world model, verifier "
            f"{config.llm}, 1-eps = {1 - config.epsilon:.2f})",
            "",
        ]
        outputs: dict[str, str] = {}
        for score, evaluation in uq.items():
            section, files = write_uq(
                self.run, evaluation, f"{score} ({config.llm})", config.epsilon, prefix=f"{score}_"
            )
            sections.append(section)
            outputs.update(files)
        ran = [t for method in traces.values() for t in method]
        summary = summarize_by(ran) if ran else {}
        sections.append("## Closed-loop steering on the test scenarios\n")
        for method, reason in self._unavailable.items():
            sections.append(f"- **{method} not run**: {reason}.")
        errors = sum(1 for t in ran for p in t.phases if p.verifier_error)
        if errors:
            sections.append(
                f"- {errors} verifier calls produced no scores; the robot asked for help there "
                "(see `verifier_error` in the traces)."
            )
        if summary:
            sections.append("")
            sections.append(steering_markdown(summary))
            plot_steering(summary, self.run.file("steering.png"), title="closed-loop verdicts")
            outputs["steering.png"] = "TP / TN / FP / FN per method and category"
        fidelity = {
            "collected_episodes": {
                phase: f.to_dict()
                for phase, f in episode_fidelity(
                    [*self.episodes("calibration"), *self.episodes("test")]
                ).items()
            },
            "steering_traces": {phase: f.to_dict() for phase, f in trace_fidelity(ran).items()},
        }
        sections.append("## Narration fidelity of the world model (imagined vs replayed)\n")
        for source, by_phase in fidelity.items():
            for phase, stats in by_phase.items():
                sections.append(
                    f"- {source}, {phase}: {stats['agreement']:.1%} of {stats['compared']} samples"
                )
        if config.world_model == "simulator":
            sections.append("- the simulator world model imagines the real outcome exactly")
        elif not any(fidelity.values()):
            sections.append(
                "- not measured: this run had no oracle (rerun without --no-oracle, or see "
                "`ups task nut-square fidelity`). Without an oracle, TN / FN are also judged "
                "from the imagined options, so a world model that imagines failures turns "
                "unnecessary interventions (FN) into TN."
            )
        payload = {
            "config": asdict(config),
            "uq": {score: evaluation.to_dict() for score, evaluation in uq.items()},
            "steering": {
                method: {category: s.to_dict() for category, s in by.items()}
                for method, by in summary.items()
            },
            "unavailable": self._unavailable,
            "fidelity": fidelity,
        }
        self.run.file("results.json").write_text(json.dumps(payload, indent=2) + "\n")
        self.run.file("results.md").write_text("\n".join(sections) + "\n")
        outputs.update(
            {
                "episodes/": "labelled calibration and test episodes collected in the simulator",
                "scored/": "scored episodes per score function",
                "traces/": "closed-loop execution traces per method",
                "interventions/": "intervention data (obs, base action, human action, flag)",
                "results.json": "all metrics",
                "results.md": "the report",
            }
        )
        for name, description in outputs.items():
            self.run.record_output(name, description)
        return payload


def select_methods(names: Sequence[str]) -> tuple[str, ...]:
    unknown = [n for n in names if n not in METHODS]
    if unknown:
        raise ValueError(f"unknown methods {unknown}: use {', '.join(METHODS)}")
    return tuple(names)
