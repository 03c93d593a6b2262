"""``ups reproduce sim``: the simulated experiment from nothing to the report.

The task's training pipeline (for the paper's simulated task: demonstrations, policy and its
evaluation, base-policy rollouts, world model, interleaved rollouts and the fine-tuned world
model, held-out fidelity) followed by the simulated benchmark with the learned world model and
with the simulator as world model. Each step's summary is appended to ``steps.jsonl`` when it
finishes, so a rerun skips finished steps; an interrupted step resumes from its own records
(every stage appends or checkpoints as it goes).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from rich.console import Console

from ups import tasks
from ups.bench.learn import LearnBenchConfig, LearnBenchmark
from ups.bench.sim import SimBenchConfig, SimBenchmark
from ups.records import append_record, read_records
from ups.runs import RunDir, Step
from ups.steer.config import LEARNED, SIMULATOR

STEPS_FILE = "steps.jsonl"
REPORT_FILE = "report.md"


@dataclass(frozen=True)
class ReproduceConfig:
    """What to reproduce: the task's pipeline at full (the paper's) or toy scale, then the
    benchmark with the learned world model and again with the simulator."""

    toy: bool = False
    """Run the task's pipeline at its toy scale instead of the paper's."""
    bench: SimBenchConfig = field(default_factory=SimBenchConfig)
    learn: LearnBenchConfig = field(default_factory=LearnBenchConfig)
    """Learning from interventions and re-deployment (its models are the reproduced ones)."""

    @classmethod
    def quick(cls) -> ReproduceConfig:
        """Every step on a toy scale (a few minutes): what the tests run."""
        quick = SimBenchConfig.quick()
        steering = quick.steering
        learn = LearnBenchConfig.quick()
        return cls(
            toy=True,
            bench=replace(
                quick,
                n_calibration=1,
                methods=("base", "ups"),
                steering=replace(steering, proposer=replace(steering.proposer, k=2)),
            ),
            learn=replace(
                learn,
                n_calibration=1,
                conditions=(learn.collection_condition,),
                steering=replace(learn.steering, proposer=replace(learn.steering.proposer, k=2)),
            ),
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Reproduction:
    """One reproduction in one root folder."""

    config: ReproduceConfig
    root: Path
    console: Console
    progress: bool = True

    def __post_init__(self) -> None:
        self.run = RunDir.open(self.root, kind="reproduce-sim", config=self.config.to_dict())
        self.simulation = tasks.get(self.config.bench.task).simulated()

    def bench_config(self, world_model: str) -> SimBenchConfig:
        """The benchmark on the models the finished pipeline produced."""
        policy, selected = self.simulation.trained_models(self.root, self.finished())
        bench = self.config.bench
        proposer = replace(
            bench.steering.proposer,
            world_model=world_model,
            policy_dir=policy,
            world_model_dir=selected,
        )
        return replace(bench, steering=replace(bench.steering, proposer=proposer))

    def learn_config(self) -> LearnBenchConfig:
        """Learning on the reproduced policy, world model and policy ensemble."""
        learned = self.bench_config(LEARNED).steering.proposer
        members, demos = self.simulation.trained_ensemble(self.root)
        learn = self.config.learn
        proposer = replace(
            learn.steering.proposer,
            policy_dir=learned.policy_dir,
            world_model_dir=learned.world_model_dir,
        )
        return replace(
            learn,
            ensemble=members,
            demos=demos,
            steering=replace(learn.steering, proposer=proposer),
        )

    def learn(self) -> dict[str, Any]:
        directory = self.root / "bench-learn"
        LearnBenchmark(
            self.learn_config(),
            directory,
            progress=self.progress,
            cache_path=self.root / "responses.sqlite3",
        ).run_all()
        return {"report": str(directory / "results.md")}

    def steps(self) -> list[Step]:
        def bench(world_model: str) -> Callable[[], dict[str, Any]]:
            def run() -> dict[str, Any]:
                directory = self.root / f"bench-{world_model}"
                benchmark = SimBenchmark(
                    self.bench_config(world_model),
                    directory,
                    progress=self.progress,
                    cache_path=self.root / "responses.sqlite3",
                )
                benchmark.run_all()
                return {"report": str(directory / "results.md")}

            return run

        return [
            *self.simulation.pipeline_steps(self.root, self.config.toy, self.progress),
            Step(
                "bench_learned", "calibration, UQ and steering, learned world model", bench(LEARNED)
            ),
            Step(
                "bench_simulator",
                "the same with the simulator as world model (no model error)",
                bench(SIMULATOR),
            ),
            Step(
                "bench_learn",
                "interventions by UPS, HG-DAgger and EnsembleDAgger, residuals, re-deployment",
                self.learn,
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


def _outcomes_line(record: dict[str, Any]) -> str:
    outcomes = ", ".join(f"{k} {v}" for k, v in sorted(record["outcomes"].items()))
    return f"{record['episodes']} episodes, success {record['success_rate']:.0%} ({outcomes})"


def _fidelity_lines(record: dict[str, Any]) -> list[str]:
    lines = [f"  - selected for steering: `{record['selected']}`"]
    for model, measure in record["measures"].items():
        for kind in ("replay", "proposals"):
            for phase in measure[kind]:
                errors = ", ".join(f"{name} {value:.3g}" for name, value in phase["errors"].items())
                lines.append(
                    f"  - {model} world model, {kind}, {phase['phase']}: narration agreement "
                    f"{phase['agreement']:.0%} over {phase['compared']} cases ({errors})"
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
