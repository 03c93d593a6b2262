"""``ups bench learn``: learning from interventions, then re-deployment (paper, Sections V-B/C).

1. **Collect.** On one stream of scenarios in the collection condition (a regime where the
   base policy often cannot do what the user wants), each method gathers intervention data:
   UPS steering with clarification (the human takes over a phase only when the prediction set
   is {none}), HG-DAgger (a simulated human who watches every step and takes over on a
   deviation from the intent) and EnsembleDAgger (the robot asks when an ensemble of policies
   disagrees). Every method gets the same budget: it runs the stream in order until it has
   ``budget`` trajectories with an intervention. Human effort is measured per trajectory.
2. **Learn.** A residual policy and a gate per method, trained the same way on its records.
3. **Re-deploy** on the test scenarios of every condition (nominal, so that forgetting shows,
   and the collection condition): the base policy, each DAgger method's combined policy, Forewarn,
   UPS with clarification, and UPS with clarification and its residual, whose proposals are K/2
   combined + K/2 base and whose q-hat is recalibrated on calibration episodes collected again
   with that proposer (both q-hats are kept).

Each re-deployment is a simulated benchmark run (:class:`~ups.bench.sim.SimBenchmark`) in its
own folder, so its records resume and its traces are the ones ``ups bench sim`` writes.
Collection appends one line per trajectory and resumes where it stopped; the report is
recomputed from the records.

Data: the collection stream uses the calibration split's instructions on fresh initial states
(seeds from :data:`STREAM_SEED_BASE`), the re-deployment the test split's instructions on the
benchmark's test states; calibration episodes use their own states. No test scenario is
collected on or trained on.
"""

from __future__ import annotations

import functools
import json
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import Progress

from ups import tasks
from ups.bench.figures import plot_effort, plot_success
from ups.bench.halves import render_halves, tally_halves
from ups.bench.sim import ClosedLoop, SimBenchConfig, SimBenchmark, SimScenario, scenarios
from ups.config import SettingError, all_of, at_least, one_of, open_unit
from ups.conformal.audit import coverage_audit
from ups.conformal.predictors import SequenceConformalPredictor
from ups.imagine.protocols import SeededPolicy
from ups.learn.dagger import EnsembleGate, TrajectorySummary, collect_trajectory
from ups.learn.data import load_records
from ups.learn.deploy import LearnedProposal
from ups.learn.effort import mean_effort, record_effort
from ups.learn.models import read_manifest
from ups.learn.recalibration import Recalibration
from ups.learn.training import (
    CURVES_FILE,
    GATE_DIR,
    RESIDUAL_DIR,
    LearnConfig,
    learnable_data,
    train_corrections,
)
from ups.outcomes import TaskOutcomes
from ups.parallel import SEQUENTIAL, Job, Parallelism, Workers, run_in_order
from ups.policies.diffusion import DiffusionPolicy
from ups.records import append_record, read_records
from ups.runs import RunDir
from ups.steer.config import Method, SteeringConfig
from ups.steer.evaluation import SteeringSummary, classify, human_effort, summarize
from ups.steer.interventions import InterventionRecord
from ups.steer.supervision import HumanGate
from ups.steer.trace import ExecutionTrace

UPS, HG_DAGGER, ENSEMBLE_DAGGER = "ups", "hg_dagger", "ensemble_dagger"
COLLECTORS: tuple[str, ...] = (UPS, HG_DAGGER, ENSEMBLE_DAGGER)
RESIDUAL = "+residual"
DEPLOYMENTS: tuple[str, ...] = (
    "base",
    ENSEMBLE_DAGGER + RESIDUAL,
    HG_DAGGER + RESIDUAL,
    "forewarn",
    UPS,
    UPS + RESIDUAL,
)
"""The rows of the paper's simulation table, in its order."""
LABELS = {
    "base": "Base policy",
    ENSEMBLE_DAGGER + RESIDUAL: "EnsembleDAgger + Residual",
    HG_DAGGER + RESIDUAL: "HG-DAgger + Residual",
    "forewarn": "Forewarn",
    UPS: "UPS w/ clarification",
    UPS + RESIDUAL: "UPS w/ clarification + Residual",
}

STREAM_SEED_BASE = 6_000_000
"""Initial states of the collection stream: apart from every other seed range of the project
(demos, rollouts, held-out states, the benchmark's calibration and test scenarios)."""
WATCHED_SEED_BASE = 7_000_000
"""Initial states of the watched runs (:meth:`LearnBenchmark.watched`), apart from the rest."""
STREAM_INDEX = 100_000
"""Offset of the stream's scenario indices, so its user and steering seeds are its own."""


@dataclass(frozen=True)
class LearnBenchConfig:
    task: str = field(default="", metadata={"help": "simulated task (empty: the first registered)"})
    seed: int = field(default=0, metadata={"help": "seed of the scenarios"})
    collection_condition: str = field(
        default="shifted", metadata={"help": "deployment condition interventions are collected in"}
    )
    conditions: tuple[str, ...] = field(
        default=("nominal", "shifted"), metadata={"help": "conditions re-deployed in"}
    )
    stream: int = field(default=40, metadata={"help": "scenarios in the collection stream"})
    budget: int = field(
        default=10, metadata={"help": "intervention trajectories each method may collect"}
    )
    n_calibration: int = field(default=40, metadata={"help": "calibration pairs per category"})
    n_test: int = field(default=20, metadata={"help": "test pairs per category"})
    collectors: tuple[str, ...] = field(
        default=COLLECTORS, metadata={"help": "collection methods, comma-separated"}
    )
    deployments: tuple[str, ...] = field(
        default=DEPLOYMENTS, metadata={"help": "re-deployed methods, comma-separated"}
    )
    ensemble: tuple[str, ...] = field(
        default=(),
        metadata={
            "help": "policy folders of the EnsembleDAgger members besides the base policy "
            "(empty: the task's shipped ones)"
        },
    )
    ensemble_alpha: float = field(
        default=0.05,
        metadata={"help": "EnsembleDAgger's false-alarm rate on demonstration states"},
    )
    demos: str = field(
        default="",
        metadata={
            "help": "demonstrations to calibrate the ensemble threshold on (empty: the threshold "
            "shipped for the shipped ensemble)"
        },
    )
    watched_runs: int = field(
        default=80,
        metadata={
            "help": "base-policy runs in the watched condition that the simulated person "
            "watches; those in which they never step in join every method's records as "
            "monitored steps without an intervention, so that the gate also learns where the "
            "robot needs nobody (0: each method's own records only, as in the paper)"
        },
    )
    watched_condition: str = field(
        default="nominal", metadata={"help": "deployment condition of the watched runs"}
    )
    world_model_after: str = field(
        default="",
        metadata={
            "help": "world-model folder UPS's proposer imagines with once its residual is "
            "learned, e.g. one fine-tuned on the corrected policy's rollouts (empty: the same "
            "as before)"
        },
    )
    steering: SteeringConfig = field(default_factory=SteeringConfig)
    learn: LearnConfig = field(default_factory=LearnConfig)

    def __post_init__(self) -> None:
        if not self.task:
            object.__setattr__(self, "task", tasks.default_simulated())
        one_of("task", self.task, tasks.simulated_names())
        simulated = tasks.get(self.task).simulated()
        conditions = simulated.conditions
        self.steering.resolution.check_phases(simulated.horizons)
        one_of("collection_condition", self.collection_condition, conditions)
        one_of("watched_condition", self.watched_condition, conditions)
        at_least("watched_runs", self.watched_runs, 0)
        all_of("conditions", self.conditions, conditions)
        for name, value in (("stream", self.stream), ("budget", self.budget)):
            at_least(name, value, 1)
        if self.budget > self.stream:
            raise SettingError(
                "budget",
                self.budget,
                f"must be at most the stream ({self.stream}): each trajectory is one scenario of "
                "it; lengthen the stream or lower the budget",
            )
        at_least("n_calibration", self.n_calibration, 1)
        at_least("n_test", self.n_test, 1)
        all_of("collectors", self.collectors, COLLECTORS)
        all_of("deployments", self.deployments, DEPLOYMENTS)
        open_unit("ensemble_alpha", self.ensemble_alpha)
        if self.world_model_after and not (Path(self.world_model_after) / "config.json").is_file():
            raise SettingError(
                "world_model_after",
                self.world_model_after,
                "is not a world-model folder (config.json): train one with `ups task TASK "
                "train-world-model`",
            )
        for deployment in self.deployments:
            source = deployment.removesuffix(RESIDUAL)
            if deployment.endswith(RESIDUAL) and source not in self.collectors:
                raise SettingError(
                    "deployments", deployment, f"needs {source} among the collectors"
                )

    def check_ensemble(self) -> None:
        """EnsembleDAgger's inputs exist (checked before any work, not at construction: the
        default configuration names no files)."""
        if ENSEMBLE_DAGGER not in self.collectors:
            return
        if self.ensemble and len(self.ensemble) < 2:
            raise SettingError(
                "ensemble",
                ",".join(self.ensemble),
                "EnsembleDAgger needs at least 2 more policy folders (an ensemble of >= 3)",
            )
        for folder in self.ensemble:
            if not (Path(folder) / "config.json").is_file():
                raise SettingError("ensemble", folder, "is not a policy folder (config.json)")
        if self.demos and not Path(self.demos).is_file():
            raise SettingError("demos", self.demos, "is not a file")
        custom = self.ensemble or self.steering.proposer.policy_dir
        if custom and not self.demos:
            raise SettingError(
                "demos",
                self.demos,
                "the shipped threshold holds for the shipped policies only: give the "
                "demonstrations to calibrate it for these",
            )

    @classmethod
    def quick(cls) -> LearnBenchConfig:
        """Every step at a toy size (a few trajectories, tiny residual training)."""
        sim = SimBenchConfig.quick()
        return cls(
            stream=6,
            budget=2,
            watched_runs=2,
            n_calibration=sim.n_calibration,
            n_test=sim.n_test,
            steering=sim.steering,
            learn=LearnConfig(iterations=200, validate_every=50, patience=2),
        )

    def sim(
        self,
        condition: str,
        methods: tuple[str, ...],
        learned: LearnedProposal | None = None,
        world_model_dir: str = "",
    ) -> SimBenchConfig:
        """The simulated benchmark of one re-deployment (or of the collection's calibration),
        imagined with ``world_model_dir`` if given."""
        proposer = replace(self.steering.proposer, condition=condition)
        if world_model_dir:
            proposer = replace(proposer, world_model_dir=world_model_dir)
        return SimBenchConfig(
            task=self.task,
            seed=self.seed,
            n_calibration=self.n_calibration,
            n_test=self.n_test,
            scores=(self.steering.verifier.score,),
            methods=methods,
            steering=replace(self.steering, proposer=proposer),
            learned=learned or LearnedProposal(),
        )


def collection_stream(config: LearnBenchConfig) -> list[SimScenario]:
    """The scenarios every method collects on, in order: the calibration split's
    (instruction, intent) pairs, alternating straightforward and ambiguous, on fresh states."""
    return _stream(
        config,
        config.collection_condition,
        config.stream,
        prefix="collect",
        split="collection",
        seed_base=STREAM_SEED_BASE,
        index_base=STREAM_INDEX,
    )


def watched_stream(config: LearnBenchConfig) -> list[SimScenario]:
    """The watched runs' scenarios: built as the collection stream, on states of their own."""
    return _stream(
        config,
        config.watched_condition,
        config.watched_runs,
        prefix="watched",
        split="watched",
        seed_base=WATCHED_SEED_BASE,
        index_base=2 * STREAM_INDEX,
    )


def save_records(folder: Path, records: list[InterventionRecord]) -> None:
    """Each record as ``folder/<execution id>-<phase>.npz`` (``load_records`` reads them all)."""
    for record in records:
        record.save(folder / f"{record.execution_id.replace('/', '-')}-{record.phase}.npz")


def _stream(
    config: LearnBenchConfig,
    condition: str,
    n: int,
    *,
    prefix: str,
    split: str,
    seed_base: int,
    index_base: int,
) -> list[SimScenario]:
    """``n`` scenarios with execution ids ``prefix/NNN``, recorded as of ``split``."""
    pairs = scenarios(config.sim(condition, (UPS,)), "calibration")
    by_category: dict[str, list[SimScenario]] = {}
    for scenario in pairs:
        by_category.setdefault(scenario.spec.category, []).append(scenario)
    alternating = [s for group in zip(*by_category.values(), strict=False) for s in group]
    stream = []
    for i in range(n):
        source = alternating[i % len(alternating)]
        spec = replace(
            source.spec,
            execution_id=f"{prefix}/{i:03d}",
            seed=seed_base + config.seed * 10_000 + i,
            metadata={**source.spec.metadata, "split": split, "scenario": i},
        )
        stream.append(replace(source, spec=spec, index=index_base + i))
    return stream


@dataclass(frozen=True)
class DaggerCollection:
    """DAgger-style trajectories of one baseline, as a :class:`~ups.parallel.Job`."""

    task: str
    seed: int
    condition: str
    method: str
    policy_dir: str = ""
    ensemble: tuple[str, ...] = ()
    threshold: float = 0.0

    def start(self) -> Callable[[SimScenario], tuple[InterventionRecord, TrajectorySummary]]:
        world = tasks.get(self.task).simulated()
        env = world.interactive_env(self.condition)
        policy = world.policy(self.policy_dir)
        members = [policy, *(world.policy(d) for d in self.ensemble)]
        seeded = [m for m in members if isinstance(m, SeededPolicy)]
        if len(seeded) != len(members):
            raise ValueError("EnsembleDAgger compares members on one noise: seeded policies only")

        def run(scenario: SimScenario) -> tuple[InterventionRecord, TrajectorySummary]:
            intent = scenario.spec.user_intent
            supervisor = (
                HumanGate(world.deviation_monitor(intent))
                if self.method == HG_DAGGER
                else EnsembleGate(seeded, self.threshold, policy.action_horizon)
            )
            return collect_trajectory(
                env,
                policy,
                supervisor,
                world.human_expert(intent),
                seed=scenario.spec.seed,
                intent=intent,
                generator=np.random.default_rng(scenario.seeds(self.seed).steering),
                max_steps=world.trajectory_steps,
                execution_id=scenario.spec.execution_id,
            )

        return run


@dataclass
class LearnBenchmark:
    config: LearnBenchConfig
    run_dir: Path
    progress: bool = True
    cache_path: Path | None = None
    parallelism: Parallelism = SEQUENTIAL

    def __post_init__(self) -> None:
        self.config.check_ensemble()
        self.task = tasks.get(self.config.task)
        self.run = RunDir.open(
            self.run_dir,
            kind="bench-learn",
            config=asdict(self.config),
            seeds={"seed": self.config.seed},
        )
        self._benchmarks: dict[tuple[str, str], SimBenchmark] = {}
        self._unavailable: dict[str, str] = {}
        """Collectors whose records could not teach a residual and gate, and why."""
        self._trained: dict[str, Path | None] = {}
        """Each collector's residual folder once trained (None: not trainable), so that the
        re-deployments of every condition do not collect, load and check it again."""
        self._watched: list[InterventionRecord] | None = None
        """The watched runs' records once run and loaded (every collector's training adds them)."""

    # ------------------------------------------------------------------ re-deployment runs
    def benchmark(self, condition: str, variant: str) -> SimBenchmark:
        """The simulated benchmark behind one re-deployment: ``before`` (base, Forewarn, UPS),
        or a collector's name (its residual in the proposer)."""
        key = (condition, variant)
        if key not in self._benchmarks:
            if variant == "before":
                methods = tuple(
                    m for m in ("base", "forewarn", UPS) if m in self.config.deployments
                )
                config = self.config.sim(condition, methods or ("base",))
            else:
                learned = LearnedProposal(str(self.residual_dir(variant)), variant == UPS)
                config = (
                    self.config.sim(condition, (UPS,), learned, self.config.world_model_after)
                    if variant == UPS
                    else self.config.sim(condition, ("base",), learned)
                )
            self._benchmarks[key] = SimBenchmark(
                config,
                self.run.file(f"deploy/{condition}/{variant}"),
                progress=self.progress,
                cache_path=self.cache_path,
                parallelism=self.parallelism,
            )
        return self._benchmarks[key]

    def residual_dir(self, collector: str) -> Path:
        return self.run.file(f"residual/{collector}")

    # ------------------------------------------------------------------ 1. collection
    def collect(self, collector: str) -> list[dict[str, Any]]:
        """Run the stream until the budget of intervention trajectories is spent; one line per
        trajectory (its effort, success, whether the human stepped in) and its records."""
        path = self.run.file(f"collect/{collector}/trajectories.jsonl")
        stored = {r["execution_id"]: r for r in read_records(path)}
        stream = collection_stream(self.config)
        job, summarise = self._collection_job(collector)
        lines: list[dict[str, Any]] = []
        batch = max(1, self.parallelism.workers)
        with (
            Workers(self.parallelism) as workers,
            Progress(disable=not self.progress, transient=True) as bar,
        ):
            task = bar.add_task(f"collecting with {collector}", total=self.config.budget)
            for start in range(0, len(stream), batch):
                if self._spent(lines):
                    break
                chunk = stream[start : start + batch]
                todo = [s for s in chunk if s.spec.execution_id not in stored]
                results = iter(list(workers.run_in_order(job, todo)))
                for scenario in chunk:
                    if self._spent(lines):
                        break
                    line = stored.get(scenario.spec.execution_id)
                    if line is None:
                        line = summarise(scenario, next(results), collector)
                        append_record(path, line)
                    lines.append(line)
                    bar.update(task, completed=sum(1 for r in lines if r["intervened"]))
        return lines

    def _spent(self, lines: list[dict[str, Any]]) -> bool:
        return sum(1 for r in lines if r["intervened"]) >= self.config.budget

    def _collection_job(
        self, collector: str
    ) -> tuple[Job[SimScenario, Any], Callable[[SimScenario, Any, str], dict[str, Any]]]:
        config = self.config
        if collector == UPS:
            before = self.benchmark(config.collection_condition, "before")
            calibration, _ = before.scored(config.steering.verifier.score, "calibration")
            steering = replace(before.config.steering, method=Method.UPS)
            job: Job[SimScenario, Any] = ClosedLoop(
                config.task, config.seed, steering, tuple(calibration), self.cache_path
            )
            return job, self._ups_line
        threshold = self.ensemble_threshold() if collector == ENSEMBLE_DAGGER else 0.0
        job = DaggerCollection(
            config.task,
            config.seed,
            config.collection_condition,
            collector,
            config.steering.proposer.policy_dir,
            self.ensemble_members(),
            threshold,
        )
        return job, self._dagger_line

    def _ups_line(
        self,
        scenario: SimScenario,
        result: tuple[ExecutionTrace, list[InterventionRecord]],
        name: str,
    ) -> dict[str, Any]:
        trace, records = result
        save_records(self.run.file(f"collect/{name}/records"), records)
        return {
            "execution_id": trace.execution_id,
            "seed": scenario.spec.seed,
            "category": trace.category,
            "user_intent": trace.user_intent,
            "steps": trace.total_steps,
            "intervention_steps": trace.intervention_steps,
            "questions": trace.questions,
            "effort": human_effort(trace),
            "intervened": trace.intervention_steps > 0,
            "success": trace.success,
            "trace": trace.to_dict(),
        }

    def _dagger_line(
        self,
        scenario: SimScenario,
        result: tuple[InterventionRecord, TrajectorySummary],
        name: str,
    ) -> dict[str, Any]:
        record, summary = result
        save_records(self.run.file(f"collect/{name}/records"), [record])
        return {
            "execution_id": scenario.spec.execution_id,
            "seed": scenario.spec.seed,
            "category": scenario.spec.category,
            "user_intent": scenario.spec.user_intent,
            "steps": summary.steps,
            "intervention_steps": summary.intervention_steps,
            "takeovers": summary.interventions,
            "questions": 0,
            "effort": record_effort(record),
            "intervened": summary.intervention_steps > 0,
            "success": summary.success,
        }

    def ensemble_members(self) -> tuple[str, ...]:
        """EnsembleDAgger's members besides the base policy: given, or the task's shipped."""
        if self.config.ensemble:
            return self.config.ensemble
        return tuple(str(p) for p in self.task.simulated().shipped_ensemble()[0])

    def ensemble_threshold(self) -> float:
        """EnsembleDAgger's threshold: the conformal (1 - alpha) quantile of the ensemble's
        disagreement on demonstration states (computed once and kept in the run, or shipped
        with the shipped ensemble)."""
        path = self.run.file(f"collect/{ENSEMBLE_DAGGER}/threshold.json")
        if path.is_file():
            return float(json.loads(path.read_text())["threshold"])
        world = self.task.simulated()
        if not self.config.demos:
            value = world.shipped_ensemble()[1]
        else:
            policy_dir = self.config.steering.proposer.policy_dir
            members = [world.policy(d) for d in (policy_dir, *self.ensemble_members())]
            value = world.ensemble_threshold(
                members, Path(self.config.demos), self.config.ensemble_alpha, self.config.seed
            )
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(
            json.dumps(
                {
                    "threshold": value,
                    "alpha": self.config.ensemble_alpha,
                    "demos": self.config.demos,
                }
            )
            + "\n"
        )
        return value

    # ------------------------------------------------------------------ 2. learning
    def watched(self) -> list[InterventionRecord]:
        """The watched runs in which the person never stepped in (one line per run; resumes).

        The simulated person of HG-DAgger watches the base policy in the watched condition,
        each run with an intent of the collection's instructions. A run they let finish is a
        monitored record without a flag: states where the robot needs nobody. Every method's
        gate learns from the same ones, outside its intervention budget and effort (a watched
        run without a takeover costs no intervention step). Without them a gate has seen only
        the collection condition and, elsewhere, fires where it never learned anything: the
        residuals of ``shifted`` records then corrected nominal runs into failures.
        """
        if self._watched is not None:
            return self._watched
        log = self.run.file("watched/runs.jsonl")
        records = self.run.file("watched/records")
        done = {r["execution_id"] for r in read_records(log)}
        todo = [s for s in watched_stream(self.config) if s.spec.execution_id not in done]
        job = DaggerCollection(
            self.config.task,
            self.config.seed,
            self.config.watched_condition,
            HG_DAGGER,
            self.config.steering.proposer.policy_dir,
        )
        with Progress(disable=not self.progress or not todo, transient=True) as bar:
            task = bar.add_task("watched runs", total=len(todo))
            for scenario, (record, summary) in zip(
                todo, run_in_order(job, todo, self.parallelism), strict=True
            ):
                if summary.intervention_steps == 0:
                    save_records(records, [record])
                append_record(
                    log,
                    {
                        "execution_id": scenario.spec.execution_id,
                        "seed": scenario.spec.seed,
                        "steps": summary.steps,
                        "intervened": summary.intervention_steps > 0,
                        "success": summary.success,
                    },
                )
                bar.update(task, advance=1)
        self._watched = load_records(records) if any(records.glob("*.npz")) else []
        return self._watched

    def train(self, collector: str) -> Path | None:
        """The residual and gate of one collector's records (resumes; reruns load them), or
        None when its records cannot teach them (the reason goes into the report)."""
        if collector in self._trained:
            return self._trained[collector]
        self.collect(collector)
        records = load_records(self.run.file(f"collect/{collector}/records")) + self.watched()
        try:
            learnable_data(records, self.config.learn)
        except ValueError as error:
            self._unavailable[collector] = str(error)
            self._trained[collector] = None
            return None
        policy = self.task.simulated().policy(self.config.steering.proposer.policy_dir)
        normalisers = (
            (policy.obs_normalizer, policy.action_normalizer)
            if isinstance(policy, DiffusionPolicy)
            else (None, None)
        )
        out = self.residual_dir(collector)
        train_corrections(
            records,
            self.config.learn,
            out,
            obs_normalizer=normalisers[0],
            action_normalizer=normalisers[1],
            progress=self.progress,
        )
        self._trained[collector] = out
        return out

    # ------------------------------------------------------------------ 3. re-deployment
    def traces(self, condition: str, deployment: str) -> list[ExecutionTrace]:
        """The re-deployment's traces ([] when its residual could not be trained)."""
        if deployment.endswith(RESIDUAL):
            collector = deployment.removesuffix(RESIDUAL)
            if self.train(collector) is None:
                return []
            benchmark = self.benchmark(condition, collector)
            return benchmark.traces(Method(UPS if collector == UPS else "base"))
        return self.benchmark(condition, "before").traces(Method(deployment))

    def recalibration(self, condition: str) -> Recalibration:
        score = self.config.steering.verifier.score
        before, _ = self.benchmark(condition, "before").scored(score, "calibration")
        after, _ = self.benchmark(condition, UPS).scored(score, "calibration")
        calibration = self.config.steering.calibration
        return Recalibration(calibration.epsilon, calibration.rule, tuple(before), tuple(after))

    # ------------------------------------------------------------------ everything + report
    def run_all(self) -> dict[str, Any]:
        collected = {c: self.collect(c) for c in self.config.collectors}
        for collector in self.config.collectors:
            self.train(collector)
        deployed = {
            condition: {d: self.traces(condition, d) for d in self.config.deployments}
            for condition in self.config.conditions
        }
        recalibrated = (
            {c: self.recalibration(c) for c in self.config.conditions}
            if UPS + RESIDUAL in self.config.deployments and UPS not in self._unavailable
            else {}
        )
        return self.report(collected, deployed, recalibrated)

    def report(
        self,
        collected: dict[str, list[dict[str, Any]]],
        deployed: dict[str, dict[str, list[ExecutionTrace]]],
        recalibrated: dict[str, Recalibration],
    ) -> dict[str, Any]:
        config = self.config
        effort = {c: effort_summary(lines, config.budget) for c, lines in collected.items()}
        steering = {
            condition: {
                d: {c: s.to_dict() for c, s in by_category(traces, self.task.outcomes).items()}
                for d, traces in by_deployment.items()
            }
            for condition, by_deployment in deployed.items()
        }
        modes = {
            condition: {
                d: mode_balance(traces, self.task.outcomes) for d, traces in by_deployment.items()
            }
            for condition, by_deployment in deployed.items()
        }
        halves = {
            condition: {
                d: tallies
                for d, traces in by_deployment.items()
                if (tallies := tally_halves(traces)) is not None
            }
            for condition, by_deployment in deployed.items()
        }
        calibration = {}
        for condition, recal in recalibrated.items():
            predictor = functools.partial(SequenceConformalPredictor, recal.epsilon, recal.rule)
            audit = coverage_audit(
                list(recal.after),
                predictor,
                max(1, len(recal.after) // 2),
                np.random.default_rng(config.seed),
            )
            calibration[condition] = {**recal.to_dict(), "audit_after": audit.to_dict()}
        trained = [c for c in config.collectors if c not in self._unavailable]

        def held_out(collector: str, part: str) -> dict[str, Any]:
            manifest = read_manifest(self.residual_dir(collector) / part)
            metrics: dict[str, Any] = manifest["validation_metrics"]
            return metrics | {"kept_step": manifest["result"]["best_step"]}

        training = {
            c: held_out(c, RESIDUAL_DIR)
            | {"gate_" + k: v for k, v in held_out(c, GATE_DIR).items()}
            for c in trained
        }
        watched = list(read_records(self.run.file("watched/runs.jsonl")))
        payload = {
            "config": asdict(config),
            "effort": effort,
            "watched": {
                "runs": len(watched),
                "without_takeover": sum(1 for r in watched if not r["intervened"]),
                "condition": config.watched_condition,
            },
            "training": training,
            "steering": steering,
            "mode_balance": modes,
            "halves": halves,
            "recalibration": calibration,
            "not_trained": dict(self._unavailable),
        }
        self.run.file("results.json").write_text(json.dumps(payload, indent=2) + "\n")
        self.run.file("results.md").write_text(render_markdown(payload) + "\n")
        plot_effort(effort, self.run.file("effort.png"))
        plot_success(steering, self.run.file("success.png"), LABELS)
        for name, description in {
            "results.md": "effort, re-deployment table, mode balance, halves, recalibration",
            "results.json": "every number of the report",
            "effort.png": "human-effort rate per collection method",
            "success.png": "success (TP) per re-deployed method, condition and category",
            "collect/": "per method: trajectories.jsonl and the intervention records",
            "watched/": "runs.jsonl and the records of the watched runs without a takeover",
            "residual/": f"per method: residual + gate, manifests, {CURVES_FILE}",
            "deploy/": "per condition and method: the simulated-benchmark run (traces)",
        }.items():
            self.run.record_output(name, description)
        return payload


def by_category(traces: list[ExecutionTrace], outcomes: TaskOutcomes) -> dict[str, SteeringSummary]:
    table = {"overall": summarize(traces, outcomes)} if traces else {}
    for category in dict.fromkeys(t.category for t in traces):
        table[category] = summarize([t for t in traces if t.category == category], outcomes)
    return table


def effort_summary(lines: list[dict[str, Any]], budget: int) -> dict[str, Any]:
    return {
        "trajectories": len(lines),
        "intervention_trajectories": sum(1 for r in lines if r["intervened"]),
        "budget": budget,
        "effort_rate": mean_effort([r["effort"] for r in lines]),
        "success": float(np.mean([r["success"] for r in lines])) if lines else float("nan"),
        "steps": int(sum(r["steps"] for r in lines)),
        "intervention_steps": int(sum(r["intervention_steps"] for r in lines)),
    }


def mode_balance(traces: list[ExecutionTrace], outcomes: TaskOutcomes) -> dict[str, int]:
    """The robot's own successes (TP: achieved without the human taking over) per intent:
    the paper reports the DAgger baselines collapsing onto one mode."""
    reached = Counter(t.user_intent for t in traces if classify(t, outcomes) == "TP")
    return dict(sorted(reached.items()))


def _kept(step: int) -> str:
    """Which weights early stopping kept, in words (step 0: the model is left as it started)."""
    if step == 0:
        return "untrained: no step beat its initial weights on held-out records"
    return f"kept step {step}"


def render_markdown(payload: dict[str, Any]) -> str:
    config = payload["config"]
    lines = [
        f"# Learning from interventions ({config['task']}, collected in "
        f"`{config['collection_condition']}`, verifier {config['steering']['verifier']['llm']})",
        "",
        "## Human effort during collection",
        "",
        f"UPS's interventions: {config['steering']['resolution']['intervention']} "
        "(supervised: a random sample runs and the person corrects it where it fails; "
        "teleoperated: the person does the whole phase).",
        "",
        "| method | trajectories | with intervention (budget) | effort rate | collection success |",
        "|---|---|---|---|---|",
    ]
    for method, e in payload["effort"].items():
        lines.append(
            f"| {method} | {e['trajectories']} | {e['intervention_trajectories']} "
            f"({e['budget']}) | {e['effort_rate']:.3f} | {e['success']:.2f} |"
        )
    watched = payload["watched"]
    lines += ["", "## Residual and gate on held-out records", ""]
    if watched["runs"]:
        lines.append(
            f"- every method's records include {watched['without_takeover']} of "
            f"{watched['runs']} watched base-policy runs in `{watched['condition']}` in which "
            "the person never stepped in (monitored steps without an intervention)"
        )
    for method, reason in payload["not_trained"].items():
        lines.append(f"- {method}: **not trained** ({reason}); its re-deployment did not run")
    for method, m in payload["training"].items():
        lines.append(
            f"- {method}: residual ({_kept(m['kept_step'])}) explains "
            f"{m.get('explained', float('nan')):.2f} of the correction's variance; gate "
            f"({_kept(m['gate_kept_step'])}) precision {m['gate_precision']:.2f}, recall "
            f"{m['gate_recall']:.2f}, AUROC {m['gate_auroc']:.2f}"
        )
    for condition, by_deployment in payload["steering"].items():
        lines += [
            "",
            f"## Re-deployment, `{condition}` condition",
            "",
            "| method | category | n | TP | TN | FP | FN | questions | effort |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for deployment, table in by_deployment.items():
            for category, s in table.items():
                if category != "overall":
                    lines.append(
                        f"| {LABELS[deployment]} | {category} | {s['n']} | {s['tp']:.2f} | "
                        f"{s['tn']:.2f} | {s['fp']:.2f} | {s['fn']:.2f} | "
                        f"{s['questions_per_execution']:.2f} | {s['human_effort']:.3f} |"
                    )
        lines += ["", "The robot's own successes (TP) per intent (mode balance):", ""]
        for deployment, modes in payload["mode_balance"][condition].items():
            counts = ", ".join(f"{k} {v}" for k, v in modes.items()) or "none"
            lines.append(f"- {LABELS[deployment]}: {counts}")
        for deployment, tallies in payload["halves"].get(condition, {}).items():
            lines += [
                "",
                f"What each half of {LABELS[deployment]}'s proposals imagined, and what the "
                "samples it executed on its own really did (a world model judging one half "
                "worse than it acts shows here):",
                "",
                *render_halves(tallies["imagined"], tallies["executed"]),
            ]
    for condition, recal in payload["recalibration"].items():
        audit = recal["audit_after"]
        lines += [
            "",
            f"- recalibration in `{condition}`: q-hat {recal['q_hat_before']:.3f} "
            f"({recal['n_before']} episodes, base proposer) -> {recal['q_hat_after']:.3f} "
            f"({recal['n_after']} episodes, K/2 combined + K/2 base); coverage audit on the new "
            f"set: {audit['mean']:.3f} (1-eps = {1 - recal['epsilon']:.2f})",
        ]
    if config["world_model_after"]:
        lines += [
            "",
            f"- after learning, the proposer imagined with `{config['world_model_after']}`",
        ]
    return "\n".join(lines)
