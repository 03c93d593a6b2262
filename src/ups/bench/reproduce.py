"""``ups reproduce sim``: the simulated experiment from nothing to the report.

Demonstrations, policy (and its evaluation), base-policy rollouts, world model, interleaved
rollouts and the fine-tuned world model, held-out fidelity, then the simulated benchmark with
the learned world model and with the simulator as world model. Each step's summary is appended
to ``steps.jsonl`` when it finishes, so a rerun skips finished steps; an interrupted step
resumes from its own records (every stage appends or checkpoints as it goes).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from rich.console import Console

from ups.bench.sim import SimBenchConfig, SimBenchmark
from ups.policies.rollouts import ROLLOUTS_FILE
from ups.policies.runner import EvaluationSummary
from ups.records import append_record, read_records
from ups.runs import RunDir
from ups.tasks.nut_square import pipeline
from ups.tasks.nut_square.demos import DART_ACTION_NOISE

STEPS_FILE = "steps.jsonl"
REPORT_FILE = "report.md"

# First seeds of each stage, disjoint so that no initial state is reused across stages (the
# benchmark's own start at 3_000_000, see ups.bench.sim.SEED_BASE).
EVALUATION_SEED = 10_000
ROLLOUT_SEED = 100_000
INTERLEAVED_SEED = 300_000
HELD_OUT_SEED = 900_000

TINY_POLICY: dict[str, Any] = {
    "policy": {"denoiser": {"kind": "mlp", "mlp_hidden": [64, 64]}, "inference_steps": 4},
    "train": {"steps": 20, "batch_size": 16, "warmup_steps": 2, "checkpoint_every": 10},
}
TINY_WORLD_MODEL: dict[str, Any] = {
    "world_model": {"embed_dim": 16, "deter_dim": 16, "stoch_dim": 4, "hidden_dim": 16},
    "train": {"steps": 6, "batch_size": 2, "warmup_steps": 1, "checkpoint_every": 3},
    "sequence_length": 8,
}


@dataclass(frozen=True)
class ReproduceConfig:
    """Sizes of every step; the defaults are the paper's (Section V, Appendix D)."""

    n_demos: int = 120
    demo_noise: float = DART_ACTION_NOISE
    policy: dict[str, Any] = field(default_factory=dict)
    """Overrides of the shipped policy recipe (``{"policy": ..., "train": ...}``)."""
    evaluation_episodes: int = 100
    n_rollouts: int = 480
    world_model: dict[str, Any] = field(default_factory=dict)
    """Overrides of the shipped world-model recipe."""
    n_interleaved: int = 100
    finetune: dict[str, Any] = field(default_factory=dict)
    """Overrides of the shipped fine-tuning recipe."""
    n_held_out: int = 30
    fidelity_starts: int = 10
    fidelity_k: int = 10
    bench: SimBenchConfig = field(default_factory=SimBenchConfig)
    """The benchmark run with the learned world model; it is rerun with the simulator."""

    @classmethod
    def quick(cls) -> ReproduceConfig:
        """Every step on a toy scale (a few minutes): what the tests run."""
        return cls(
            n_demos=2,
            policy=TINY_POLICY,
            evaluation_episodes=1,
            n_rollouts=2,
            world_model=TINY_WORLD_MODEL,
            n_interleaved=1,
            finetune={"train": {**TINY_WORLD_MODEL["train"], "steps": 3}},
            n_held_out=1,
            fidelity_starts=1,
            fidelity_k=2,
            bench=SimBenchConfig.quick(
                k=2, n_calibration=1, methods=("base", "ups"), uq_scores=("logits",)
            ),
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Step:
    name: str
    description: str
    run: Callable[[], dict[str, Any]]
    """Runs (or resumes) the step and returns its summary (JSON-serialisable)."""


def _summary(summary: EvaluationSummary) -> dict[str, Any]:
    return {
        "episodes": summary.episodes,
        "success_rate": summary.success_rate,
        "outcomes": summary.outcomes,
    }


@dataclass
class Reproduction:
    """One reproduction in one root folder."""

    config: ReproduceConfig
    root: Path
    console: Console
    progress: bool = True

    def __post_init__(self) -> None:
        self.run = RunDir.open(self.root, kind="reproduce-sim", config=self.config.to_dict())
        self.task = pipeline.TaskRoot(self.root)

    def bench_config(self, world_model: str) -> SimBenchConfig:
        """The benchmark on the reproduced policy and the world model the fidelity step chose."""
        selected = self.finished()["fidelity"]["selected"]
        return replace(
            self.config.bench,
            world_model=world_model,
            policy_dir=str(self.task.policy),
            world_model_dir=str(selected),
        )

    def steps(self) -> list[Step]:
        config, task, progress = self.config, self.task, self.progress
        policy = str(task.policy)

        def demos() -> dict[str, Any]:
            path = pipeline.make_demos(
                task, config.n_demos, 0, config.demo_noise, progress=progress
            )
            return {"path": str(path), "demos": config.n_demos}

        def train_policy() -> dict[str, Any]:
            return _training(pipeline.train_policy(task, config.policy, progress=progress))

        def evaluate() -> dict[str, Any]:
            summary, _ = pipeline.evaluate_policy(
                task, policy, config.evaluation_episodes, EVALUATION_SEED, progress=progress
            )
            return _summary(summary)

        def rollouts() -> dict[str, Any]:
            summary, _ = pipeline.collect_policy_rollouts(
                task, policy, config.n_rollouts, ROLLOUT_SEED, progress=progress
            )
            return _summary(summary)

        def world_model() -> dict[str, Any]:
            data = [task.demos, task.rollouts / ROLLOUTS_FILE]
            return _training(
                pipeline.train_world_model(task, data, config.world_model, progress=progress)
            )

        def interleaved() -> dict[str, Any]:
            summary, _ = pipeline.collect_interleaved_rollouts(
                task,
                policy,
                str(task.world_model),
                config.n_interleaved,
                INTERLEAVED_SEED,
                progress=progress,
            )
            return _summary(summary)

        def finetune() -> dict[str, Any]:
            return _training(
                pipeline.train_world_model(
                    task,
                    [task.demos, task.rollouts / ROLLOUTS_FILE, task.interleaved / ROLLOUTS_FILE],
                    config.finetune,
                    init=task.world_model,
                    progress=progress,
                )
            )

        def held_out() -> dict[str, Any]:
            summary, _ = pipeline.collect_policy_rollouts(
                task, policy, config.n_held_out, HELD_OUT_SEED, task.held_out, progress=progress
            )
            return _summary(summary)

        def fidelity() -> dict[str, Any]:
            reports = {
                name: pipeline.measure_fidelity(
                    task, str(path), policy, None, config.fidelity_starts, config.fidelity_k, 0
                )
                for name, path in (
                    ("base", task.world_model),
                    ("finetuned", task.world_model_finetuned),
                )
            }
            # Held-out model selection: steering trusts imagined narrations, so the model
            # whose proposals narrate like their real outcomes most often is the one to use.
            best = max(reports, key=lambda name: proposal_agreement(reports[name]))
            return {
                "selected": reports[best].world_model,
                **{name: report.to_dict() for name, report in reports.items()},
            }

        def bench(world_model: str) -> Callable[[], dict[str, Any]]:
            def run() -> dict[str, Any]:
                directory = self.root / f"bench-{world_model}"
                benchmark = SimBenchmark(
                    self.bench_config(world_model),
                    directory,
                    progress=progress,
                    cache_path=self.root / "responses.sqlite3",
                )
                benchmark.run_all()
                return {"report": str(directory / "results.md")}

            return run

        return [
            Step("demos", "scripted-expert demonstrations, half per mode", demos),
            Step("policy", "diffusion policy trained on the demonstrations", train_policy),
            Step("evaluation", "closed-loop success and mode rates of the policy", evaluate),
            Step("rollouts", "base-policy rollouts for the world model", rollouts),
            Step("world_model", "latent world model on demos + rollouts", world_model),
            Step("interleaved", "executed imagined plans (fine-tuning data)", interleaved),
            Step("finetune", "world model fine-tuned on interleaved rollouts", finetune),
            Step("held_out", "held-out rollouts for the fidelity benchmark", held_out),
            Step(
                "fidelity",
                "imagined vs real outcomes; the more faithful world model is kept",
                fidelity,
            ),
            Step(
                "bench_latent", "calibration, UQ and steering, learned world model", bench("latent")
            ),
            Step(
                "bench_simulator",
                "the same with the simulator as world model (no model error)",
                bench("simulator"),
            ),
        ]

    def finished(self) -> dict[str, dict[str, Any]]:
        return {r["step"]: r for r in read_records(self.run.path / STEPS_FILE)}

    def run_all(self) -> Path:
        """Run the steps not yet finished, then write the report; returns its path."""
        done = self.finished()
        steps = self.steps()
        for number, step in enumerate(steps, start=1):
            label = f"[{number}/{len(steps)}] {step.name}: {step.description}"
            if step.name in done:
                self.console.print(f"{label} [dim](done, skipped)[/dim]")
                continue
            self.console.print(f"[bold]{label}[/bold]")
            started = time.perf_counter()
            summary = step.run()
            record = {"step": step.name, "seconds": time.perf_counter() - started, **summary}
            append_record(self.run.path / STEPS_FILE, record)
            done[step.name] = record
        report = self.run.file(REPORT_FILE)
        report.write_text(render_report(steps, done))
        self.run.record_output(STEPS_FILE, "one summary per finished step")
        self.run.record_output(REPORT_FILE, "what every step produced")
        return report


def _training(report: pipeline.TrainingReport) -> dict[str, Any]:
    return {
        "path": str(report.path),
        "trajectories": report.trajectories,
        "steps": report.steps,
        "final_loss": report.final_loss,
    }


def _outcomes_line(record: dict[str, Any]) -> str:
    outcomes = ", ".join(f"{k} {v}" for k, v in sorted(record["outcomes"].items()))
    return f"{record['episodes']} episodes, success {record['success_rate']:.0%} ({outcomes})"


def proposal_agreement(report: pipeline.FidelityReport) -> float:
    """Narration agreement of proposals, averaged over cases of all phases."""
    cases = sum(p.cases for p in report.proposals)
    agreeing = sum(p.narration_agreement * p.cases for p in report.proposals)
    return agreeing / cases if cases else 0.0


def _fidelity_lines(record: dict[str, Any]) -> list[str]:
    lines = [f"  - selected for steering: `{record['selected']}`"]
    for model in ("base", "finetuned"):
        for kind in ("replay", "proposals"):
            for phase in record[model][kind]:
                lines.append(
                    f"  - {model} world model, {kind}, {phase['phase']}: narration agreement "
                    f"{phase['narration_agreement']:.0%} over {phase['cases']} cases, final "
                    f"nut position error {phase['nut_position_error'] * 100:.1f} cm"
                )
    return lines


def render_report(steps: list[Step], done: dict[str, dict[str, Any]]) -> str:
    """Markdown: one bullet per step with its headline numbers and how long it took."""
    lines = ["# ups reproduce sim", ""]
    for step in steps:
        record = done[step.name]
        head = f"- **{step.name}** ({record['seconds'] / 60:.1f} min): {step.description}"
        if "outcomes" in record:
            lines.append(f"{head}: {_outcomes_line(record)}")
        elif "final_loss" in record:
            lines.append(
                f"{head}: {record['steps']} steps on {record['trajectories']} trajectories, "
                f"final loss {record['final_loss']:.4f}"
            )
        elif "selected" in record:
            lines.extend([head, *_fidelity_lines(record)])
        elif "report" in record:
            lines.append(f"{head}: see `{record['report']}`")
        else:
            lines.append(f"{head}: `{record['path']}`")
    return "\n".join(lines) + "\n"
