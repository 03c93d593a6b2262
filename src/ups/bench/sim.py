"""``ups bench sim``: calibration and closed-loop evaluation on a simulated task.

The paper's simulation protocol (Section V-A, Appendices C-E), end to end:

1. collect labelled episodes in the simulator: 80 calibration and 40 test (initial state,
   instruction) pairs from the task's instruction splits, K imagined samples per phase, true
   sets from the annotator, the correct option executed between phases;
2. score them with each score function and compare Simple Set / APS / CP (Fig. 5, and the
   logits ablation of Appendix C);
3. steer the 40 test scenarios closed loop with the base policy, Forewarn and UPS with
   clarification, a simulated user holding the hidden intent (Tables, Section V-B);
4. report tables, figures and narration fidelity, all recomputed from the stored records.

Every step appends its records as it goes and resumes where it stopped. Scenarios are
independent (each has its own seeds), so collection and closed-loop steering run on several
workers (:mod:`ups.parallel`) with the same records as one. :meth:`SimBenchmark.run_all`
collects both splits and steers the methods that need no q-hat in one pass, so that no worker
waits at the end of one step for the other's last scenario.
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from rich.progress import Progress

from ups import tasks
from ups.bench.collect import ScoringRecords, ScoringResult, score_one
from ups.bench.fidelity import episode_fidelity, trace_fidelity
from ups.bench.figures import plot_reality, plot_steering
from ups.bench.reality import RealityEvaluation, evaluate_reality, has_real_outcomes
from ups.bench.scorers import LanguageModelScorer
from ups.bench.tables import steering_markdown
from ups.bench.uq import UQEvaluation, UQSettings, evaluate_uq, write_uq
from ups.config import SettingError, all_of, at_least, one_of
from ups.learn.deploy import LearnedProposal
from ups.parallel import SEQUENTIAL, Job, Parallelism, Workers
from ups.records import append_record, read_records
from ups.runs import RunDir, file_sha256
from ups.steer.config import (
    SIMULATOR,
    Method,
    ProposerConfig,
    ResolutionConfig,
    SteeringConfig,
)
from ups.steer.evaluation import summarize_by
from ups.steer.factory import SteeringParts, make_parts, make_steerer, open_verifier_backend
from ups.steer.interventions import InterventionRecord
from ups.steer.steerer import ExecutionSpec
from ups.steer.trace import ExecutionTrace
from ups.tasks.base import Task
from ups.tasks.instructions import SPLITS, Split, SplitSpec
from ups.types import Episode, ScoredEpisode
from ups.users import SimulatedUser
from ups.verify.config import VerifierConfig
from ups.verify.scores import SCORE_FUNCTIONS

METHODS: tuple[str, ...] = tuple(m.value for m in Method)
# Initial-state seeds of the benchmark, far from those of demos, training rollouts and policy
# evaluation, so that calibration and test scenarios are fresh.
SEED_BASE: dict[Split, int] = {"calibration": 3_000_000, "test": 4_000_000}


@dataclass(frozen=True)
class ScenarioSeeds:
    """Every seed of one scenario, derived in one place from (run seed, split, index)."""

    initial_state: int
    collection: tuple[int, ...]
    """The generator of the labelled episode's proposals and executions."""
    user: tuple[int, ...]
    """The simulated user's phrasing."""
    steering: tuple[int, ...]
    """The generator of a closed-loop execution's proposals and executions."""


def scenario_seeds(seed: int, split: Split, index: int) -> ScenarioSeeds:
    return ScenarioSeeds(
        initial_state=SEED_BASE[split] + seed * 10_000 + index,
        collection=(seed, 1, SEED_BASE[split], index),
        user=(seed, 3, index),
        steering=(seed, 4, index),
    )


@dataclass(frozen=True)
class SimBenchConfig:
    task: str = field(default="", metadata={"help": "simulated task (empty: the first registered)"})
    seed: int = field(default=0, metadata={"help": "seed of the scenarios"})
    n_calibration: int = field(default=40, metadata={"help": "calibration pairs per category"})
    n_test: int = field(default=20, metadata={"help": "test pairs per category"})
    scores: tuple[str, ...] = field(
        default=("vanilla", "cot", "bayesian_intent", "logits"),
        metadata={"help": "score functions compared for UQ, comma-separated"},
    )
    methods: tuple[str, ...] = field(
        default=METHODS, metadata={"help": "closed-loop methods, comma-separated"}
    )
    steering: SteeringConfig = field(default_factory=SteeringConfig)
    """Proposer, verifier (its score is UPS's in closed loop), calibration, resolution; the
    method is set per closed-loop run from ``methods``."""
    learned: LearnedProposal = field(default_factory=LearnedProposal)
    """A residual policy and gate in the proposer (after learning from interventions)."""

    def __post_init__(self) -> None:
        if not self.task:
            object.__setattr__(self, "task", tasks.default_simulated())
        one_of("task", self.task, tasks.simulated_names())
        at_least("n_calibration", self.n_calibration, 1)
        at_least("n_test", self.n_test, 1)
        all_of("scores", self.scores, SCORE_FUNCTIONS)
        all_of("methods", self.methods, METHODS)
        simulated = tasks.get(self.task).simulated()
        one_of("world_model", self.steering.proposer.world_model, simulated.world_model_kinds)
        one_of("condition", self.steering.proposer.condition, simulated.conditions)
        self.steering.resolution.check_phases(simulated.horizons)
        proposer = self.steering.proposer
        if self.steering.calibration.calibrate_on == "real" and (
            not proposer.oracle or proposer.world_model == SIMULATOR
        ):
            raise SettingError(
                "calibrate_on",
                "real",
                "needs a learned world model and the oracle that replays its samples (with the "
                "simulator as world model the imagined outcomes are the real ones: use imagined)",
            )

    @classmethod
    def quick(cls) -> SimBenchConfig:
        """A reduced run that exercises every step in a couple of minutes."""
        return cls(
            n_calibration=2,
            n_test=1,
            scores=("logits",),
            steering=SteeringConfig(
                proposer=ProposerConfig(k=3, horizons=(("grasp", 64), ("place", 96)), oracle=False),
                verifier=VerifierConfig(score="logits"),
                resolution=ResolutionConfig(max_rounds=1),
            ),
        )


@dataclass(frozen=True)
class SimScenario:
    spec: ExecutionSpec
    plausible_intents: tuple[str, ...]
    split: Split
    index: int

    def seeds(self, seed: int) -> ScenarioSeeds:
        return scenario_seeds(seed, self.split, self.index)


def scenarios(config: SimBenchConfig, split: Split) -> list[SimScenario]:
    """The (initial state, instruction, hidden intent) triples of one split."""
    spec = SplitSpec(config.n_calibration, config.n_test, disjoint=True)
    instructions = tasks.get(config.task).split(config.seed, spec)[split]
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
                    seed=scenario_seeds(config.seed, split, i).initial_state,
                    metadata={
                        "instruction_index": instruction.index,
                        "intent_label": instruction.intent_label,
                        "run_seed": config.seed,
                        "split": split,
                        "scenario": i,
                    },
                ),
                instruction.plausible_intents,
                split,
                i,
            )
        )
    return result


@functools.lru_cache(maxsize=1)
def steering_parts(proposer: ProposerConfig, task: str) -> SteeringParts:
    """The environment, policy and world models of ``proposer`` on ``task``, built once per
    process and shared by the consecutive jobs of a run (building them takes seconds)."""
    return make_parts(proposer, tasks.get(task))


@dataclass(frozen=True)
class EpisodeCollection:
    """Labelled episodes of scenarios, as a :class:`~ups.parallel.Job`: each worker builds the
    annotating steerer (environment, policy, world model) once."""

    config: SimBenchConfig

    def start(self) -> Callable[[SimScenario], Episode]:
        steering = replace(self.config.steering, method=Method.BASE)
        parts = self.config.learned.apply(steering_parts(steering.proposer, self.config.task))
        annotator = make_steerer(steering, tasks.get(self.config.task), parts=parts)
        seed = self.config.seed

        def collect(scenario: SimScenario) -> Episode:
            rng = np.random.default_rng(scenario.seeds(seed).collection)
            episode, _ = annotator.collect(scenario.spec, scenario.plausible_intents, rng)
            return episode

        return collect


Executed = tuple[ExecutionTrace, list[InterventionRecord]]
"""A trace and the record of each of its phases (intervened, or executed by the robot)."""


@dataclass(frozen=True)
class ClosedLoop:
    """Closed-loop executions of test scenarios by one method, as a :class:`~ups.parallel.Job`:
    each worker builds its steerer, and opens the verifier through the shared response cache,
    once."""

    task: str
    seed: int
    steering: SteeringConfig
    """With the method to steer with."""
    calibration: tuple[ScoredEpisode, ...] = ()
    cache_path: Path | None = None
    learned: LearnedProposal = field(default_factory=LearnedProposal)

    def start(self) -> Callable[[SimScenario], Executed]:
        task = tasks.get(self.task)
        backend = (
            None
            if self.steering.method is Method.BASE
            else open_verifier_backend(self.steering.verifier.llm, self.cache_path)
        )
        parts = self.learned.apply(steering_parts(self.steering.proposer, self.task))
        steerer = make_steerer(
            self.steering, task, calibration=self.calibration, parts=parts, backend=backend
        )
        seed = self.seed

        def execute(scenario: SimScenario) -> Executed:
            seeds = scenario.seeds(seed)
            user = SimulatedUser(
                task.outcomes, scenario.spec.user_intent, np.random.default_rng(seeds.user)
            )
            result = steerer.run(scenario.spec, user, np.random.default_rng(seeds.steering))
            return result.trace, [*result.interventions, *result.autonomous]

        return execute


@dataclass(frozen=True)
class EpisodeScoring:
    """Scores of labelled episodes by one score function, as a :class:`~ups.parallel.Job`:
    each worker opens the verifier through the shared response cache, and builds the score
    function, once (its per-instruction work is then reused across that worker's episodes)."""

    verifier: VerifierConfig
    """The backend, the score function and its readings."""
    cache_path: Path | None = None

    def start(self) -> Callable[[Episode], ScoringResult]:
        from ups.verify.scores import score_function

        verifier = self.verifier
        backend = open_verifier_backend(verifier.llm, self.cache_path)
        scorer = LanguageModelScorer(
            score_function(verifier.score, backend, verifier.settings()), verifier.llm
        )
        return functools.partial(score_one, scorer)


StepT = TypeVar("StepT")


def needs_calibration(method: Method) -> bool:
    """Whether ``method`` steers with a q-hat, so its executions wait for the calibration
    episodes to be collected and scored."""
    return method is Method.UPS


@dataclass(frozen=True)
class RecordedWork:
    """The items of one step still to run, on one job, and where each result is recorded."""

    description: str
    job: Job[Any, Any]
    items: list[Any]
    record: Callable[[Any], None]


EPISODES_MANIFEST = "manifest.json"


def weights_sha256(directory: Path) -> dict[str, str]:
    """sha256 of every weights file (``*.safetensors``) of a model folder."""
    return {path.name: file_sha256(path) for path in sorted(directory.glob("*.safetensors"))}


def command_name(task: Task) -> str:
    """The task's name as the command line spells it (``ups task <name> ...``)."""
    return task.name.replace("_", "-")


@dataclass
class SimBenchmark:
    """One run of the simulated benchmark in one run directory.

    ``parallelism`` says how many scenarios are collected or steered at once; the records do
    not depend on it, so it is not part of the run's configuration. The steps of
    :meth:`run_all` share one set of workers; a step called on its own starts its own.
    """

    config: SimBenchConfig
    run_dir: Path
    progress: bool = True
    cache_path: Path | None = None
    parallelism: Parallelism = SEQUENTIAL
    _unavailable: dict[str, str] = field(default_factory=dict)
    _workers: Workers | None = field(default=None, init=False, repr=False)
    _scoring_jobs: dict[str, EpisodeScoring] = field(default_factory=dict, init=False, repr=False)
    """One job per score function, kept so that a run's workers start each once."""
    step_seconds: dict[str, float] = field(default_factory=dict, init=False)
    """Wall seconds of each step of the last :meth:`run_all` (where a parallel run loses its
    speed-up); kept off the records, which must not depend on how fast the machine was."""

    def __post_init__(self) -> None:
        self.task = tasks.get(self.config.task)
        self.run = RunDir.open(
            self.run_dir,
            kind="bench-sim",
            config=asdict(self.config),
            seeds={"seed": self.config.seed},
        )

    # ------------------------------------------------------------------ components
    def closed_loop(self, method: Method) -> ClosedLoop | None:
        """The closed-loop executions of ``method``, or None when it cannot run (said why)."""
        config = replace(self.config.steering, method=method)
        calibration: list[ScoredEpisode] = []
        if needs_calibration(method):
            calibration, _ = self.scored(config.verifier.score, "calibration")
            if not calibration:
                self._unavailable[method.value] = (
                    f"{config.verifier.score} on {config.verifier.llm} scored no calibration "
                    "episode, so there is no q-hat to steer with"
                )
                return None
        return ClosedLoop(
            self.config.task,
            self.config.seed,
            config,
            tuple(calibration),
            self.cache_path,
            self.config.learned,
        )

    @contextmanager
    def _started(self) -> Iterator[Workers]:
        """The workers :meth:`run_all` shares between its steps, or this step's own."""
        if self._workers is not None:
            yield self._workers
            return
        with Workers(self.parallelism) as workers:
            yield workers

    def _run(self, works: list[RecordedWork]) -> None:
        """The items of every work in one pass over the workers, each result recorded as it
        comes (in item order, so each record file is what a sequential run writes)."""
        works = [work for work in works if work.items]
        if not works:
            return
        owners = [work for work in works for _ in work.items]
        tasks = [(work.job, item) for work in works for item in work.items]
        with self._started() as workers, Progress(disable=not self.progress, transient=True) as bar:
            bars = {
                id(work): bar.add_task(work.description, total=len(work.items)) for work in works
            }
            for work, result in zip(owners, workers.run_tasks_in_order(tasks), strict=True):
                work.record(result)
                bar.advance(bars[id(work)])

    # ------------------------------------------------------------------ 1. labelled episodes
    def episodes(self, split: Split) -> list[Episode]:
        stored, work = self._episode_work(split)
        self._run([work])
        return [stored[s.spec.execution_id] for s in scenarios(self.config, split)]

    def _episode_work(self, split: Split) -> tuple[dict[str, Episode], RecordedWork]:
        """The episodes of ``split`` already recorded, and the collection of the others."""
        path = self.run.file(f"episodes/{split}.jsonl")
        stored = {r["episode_id"]: Episode.from_dict(r) for r in read_records(path)}

        def record(episode: Episode) -> None:
            append_record(path, episode.to_dict())
            stored[episode.episode_id] = episode

        todo = [s for s in scenarios(self.config, split) if s.spec.execution_id not in stored]
        work = RecordedWork(
            f"collecting {split} episodes", EpisodeCollection(self.config), todo, record
        )
        return stored, work

    # ------------------------------------------------------------------ 2. UQ comparison
    def scored(self, score: str, split: Split) -> tuple[list[ScoredEpisode], dict[str, str]]:
        records, work = self._scoring_work(score, split)
        self._run([work])
        outcome = records.outcome()
        return outcome.scored, outcome.failures

    def _scoring_work(self, score: str, split: Split) -> tuple[ScoringRecords, RecordedWork]:
        """The scores of ``split``'s episodes already recorded, and the scoring of the others."""
        records = ScoringRecords(
            self.episodes(split), self.run.file(f"scored/{score}/{split}.jsonl")
        )
        verifier = replace(self.config.steering.verifier, score=score)
        job = self._scoring_jobs.setdefault(score, EpisodeScoring(verifier, self.cache_path))
        work = RecordedWork(f"scoring {split} ({score})", job, records.missing, records.record)
        return records, work

    def uq(self, score: str) -> UQEvaluation:
        calibration, cal_failures = self.scored(score, "calibration")
        test, test_failures = self.scored(score, "test")
        cp = self.config.steering.calibration
        settings = UQSettings(cp.epsilon, cp.rule, seed=self.config.seed)
        return evaluate_uq(
            calibration, test, settings, {"calibration": cal_failures, "test": test_failures}
        )

    # ------------------------------------------------------------------ 3. closed loop
    def traces(self, method: Method) -> list[ExecutionTrace]:
        stored, work = self._trace_work(method)
        if work is not None:
            self._run([work])
        ids = [s.spec.execution_id for s in scenarios(self.config, "test")]
        return [stored[i] for i in ids if i in stored]

    def _trace_work(self, method: Method) -> tuple[dict[str, ExecutionTrace], RecordedWork | None]:
        """The traces of ``method`` already recorded, and the executions of the other test
        scenarios (None: nothing left to run; no traces either when the method cannot run,
        said why)."""
        path = self.run.file(f"traces/{method.value}.jsonl")
        stored = {r["execution_id"]: ExecutionTrace.from_dict(r) for r in read_records(path)}

        def record(executed: Executed) -> None:
            trace, interventions = executed
            for intervention in interventions:
                name = f"{intervention.execution_id.replace('/', '-')}-{intervention.phase}.npz"
                intervention.save(self.run.file(f"interventions/{method.value}/{name}"))
            append_record(path, trace.to_dict())
            stored[trace.execution_id] = trace

        todo = [s for s in scenarios(self.config, "test") if s.spec.execution_id not in stored]
        if not todo:
            return stored, None
        job = self.closed_loop(method)
        if job is None:
            return {}, None
        return stored, RecordedWork(f"steering with {method.value}", job, todo, record)

    def export_episodes(self, target: Path, command: str) -> Path:
        """Write the labelled episodes to ``target`` with a manifest saying what made them: the
        ``command`` that regenerates them, the configuration and the sha256 of the learned
        models' weights (what ``ups demo --episodes-dir`` and the shipped episodes are)."""
        target.mkdir(parents=True, exist_ok=True)
        counts = {}
        for split in SPLITS:
            episodes = self.episodes(split)
            lines = "".join(json.dumps(e.to_dict(), sort_keys=True) + "\n" for e in episodes)
            (target / f"{split}.jsonl").write_text(lines)
            counts[split] = len(episodes)
        proposer = self.config.steering.proposer
        shipped = self.task.simulated().shipped_models()
        models = {"policy": Path(proposer.policy_dir or shipped["policy"])}
        if proposer.world_model != SIMULATOR:
            models["world_model"] = Path(proposer.world_model_dir or shipped["world_model"])
        manifest = {
            "command": command,
            "config": asdict(self.config),
            "git_revision": self.run.manifest.get("git_revision"),
            "episodes": counts,
            "weights_sha256": {name: weights_sha256(path) for name, path in models.items()},
        }
        path = target / EPISODES_MANIFEST
        path.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
        return path

    @staticmethod
    def _reality_section(score: str, evaluation: RealityEvaluation, epsilon: float) -> str:
        gate = (
            "never gates (CP reaches 1 - eps against real outcomes on the calibration "
            "episodes without it)"
            if np.isinf(evaluation.threshold)
            else "gates a phase when its largest sample uncertainty is "
            f">= {evaluation.threshold:.3f}"
        )
        qhat = ", ".join(f"{name} {value:.3f}" for name, value in evaluation.qhat.items())
        return "\n".join(
            [
                f"## Coverage against real outcomes ({score}, 1-eps = {1 - epsilon:.2f})\n",
                "Every sample was replayed in the simulator; an option is really true for an "
                "intent when at least half of its samples really achieve it "
                "(`ups.bench.reality`). q-hat: " + qhat + f"; the uncertainty gate {gate}.\n",
                evaluation.markdown(),
            ]
        )

    # ------------------------------------------------------------------ 4. everything + report
    def run_all(self) -> dict[str, Any]:
        """Every step, on one set of workers (each started once, not once per step), in three
        passes over them: what needs no verifier, the calibration scores that q-hat needs, then
        the test scores beside the methods that steer with q-hat."""
        self.step_seconds = {}
        methods = [Method(m) for m in self.config.methods]
        uncalibrated = [m for m in methods if not needs_calibration(m)]
        calibrated = [m for m in methods if needs_calibration(m)]
        scores = list(self.config.scores)
        steering_score = self.config.steering.verifier.score
        calibration_scores = scores + ([steering_score] if calibrated else [])
        with Workers(self.parallelism) as self._workers:
            try:
                works = [self._episode_work(split)[1] for split in SPLITS]
                self._timed(
                    f"collect, steer {'/'.join(m.value for m in uncalibrated) or 'nothing'}",
                    functools.partial(self._run, works + self._trace_works(uncalibrated)),
                )
                works = [
                    self._scoring_work(score, "calibration")[1]
                    for score in dict.fromkeys(calibration_scores)
                ]
                self._timed("score calibration", functools.partial(self._run, works))
                works = [self._scoring_work(score, "test")[1] for score in scores]
                self._timed(
                    " and steer ".join(["score test", *(m.value for m in calibrated)]),
                    functools.partial(self._run, works + self._trace_works(calibrated)),
                )
                uq = {score: self.uq(score) for score in scores}  # every score is recorded now
                traces = {method.value: self.traces(method) for method in methods}
            finally:
                self._workers = None
        return self.report(uq, traces)

    def _trace_works(self, methods: list[Method]) -> list[RecordedWork]:
        return [work for method in methods if (work := self._trace_work(method)[1])]

    def _timed(self, step: str, run: Callable[[], StepT]) -> StepT:
        started = time.perf_counter()
        result = run()
        self.step_seconds[step] = time.perf_counter() - started
        return result

    def report(
        self, uq: dict[str, UQEvaluation], traces: dict[str, list[ExecutionTrace]]
    ) -> dict[str, Any]:
        config = self.config
        steering = config.steering
        llm, world_model = steering.verifier.llm, steering.proposer.world_model
        epsilon = steering.calibration.epsilon
        sections = [
            f"# Simulated {self.task.name} benchmark ({world_model} world model, verifier "
            f"{llm}, 1-eps = {1 - epsilon:.2f})",
            "",
        ]
        outputs: dict[str, str] = {}
        for score, evaluation in uq.items():
            section, files = write_uq(
                self.run, evaluation, f"{score} ({llm})", epsilon, prefix=f"{score}_"
            )
            sections.append(section)
            outputs.update(files)
        reality: dict[str, Any] = {}
        for score in uq:
            calibration, test = self.scored(score, "calibration")[0], self.scored(score, "test")[0]
            if has_real_outcomes(calibration) and has_real_outcomes(test):
                against_real = evaluate_reality(
                    calibration, test, self.task.outcomes, epsilon, steering.calibration.rule
                )
                reality[score] = against_real.to_dict()
                sections.append(self._reality_section(score, against_real, epsilon))
                figure = f"{score}_reality.png"
                plot_reality(
                    against_real.metrics,
                    epsilon,
                    self.run.file(figure),
                    title=f"coverage against real outcomes: {score}",
                )
                outputs[figure] = "CP's coverage against the real outcomes of the options"
        ran = [t for method in traces.values() for t in method]
        summary = summarize_by(ran, self.task.outcomes) if ran else {}
        sections.append("## Closed-loop steering on the test scenarios\n")
        gate = steering.resolution.uncertainty_gate
        sections.append(
            f"- UPS's q-hat is calibrated against the {steering.calibration.calibrate_on} "
            "outcomes of the calibration episodes; "
            + (
                f"a phase whose largest sample uncertainty reaches {gate:g} goes to a person."
                if gate > 0
                else "no uncertainty gate."
            )
        )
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
        episodes = [*self.episodes("calibration"), *self.episodes("test")]
        fidelity = {
            "collected_episodes": {
                phase: f.to_dict() for phase, f in episode_fidelity(episodes).items()
            },
            "steering_traces": {phase: f.to_dict() for phase, f in trace_fidelity(ran).items()},
        }
        sections.append("## Narration fidelity of the world model (imagined vs replayed)\n")
        for source, by_phase in fidelity.items():
            for phase, stats in by_phase.items():
                sections.append(
                    f"- {source}, {phase}: {stats['agreement']:.1%} of {stats['compared']} samples"
                )
        if world_model == SIMULATOR:
            sections.append("- the simulator world model imagines the real outcome exactly")
        elif not any(fidelity.values()):
            sections.append(
                "- not measured: this run had no oracle (rerun without --no-oracle, or see "
                f"`ups task {command_name(self.task)} fidelity`). Without an oracle, TN / FN are "
                "also judged from the imagined options, so a world model that imagines failures "
                "turns unnecessary interventions (FN) into TN."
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
            "reality": reality,
        }
        self.run.file("results.json").write_text(json.dumps(payload, indent=2) + "\n")
        self.run.file("results.md").write_text("\n".join(sections) + "\n")
        outputs.update(
            {
                "episodes/": "labelled calibration and test episodes collected in the simulator",
                "scored/": "scored episodes per score function",
                "traces/": "closed-loop execution traces per method",
                "interventions/": "per phase: obs, base action, human action, intervention "
                "flag (`ups learn train --interventions` reads them)",
                "results.json": "all metrics",
                "results.md": "the report",
            }
        )
        for name, description in outputs.items():
            self.run.record_output(name, description)
        return payload
